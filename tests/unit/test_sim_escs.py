"""The simulated ESCs, motors and pack (``services/sim/escs.py``): exact figures of the model."""

from __future__ import annotations

import math

import pytest

from runtime.config import load_vehicle
from services.sim.escs import EscBank, EscSettings, MotorFault

VEHICLE = load_vehicle()
WEIGHT_N = VEHICLE.weight_n
ELECTRONICS_W = VEHICLE.energy.electronics_power_w


def _run(bank: EscBank, seconds: float, thrust_n: float, power_w: float, start_s: float = 0.0):
    dt = 0.01
    for step in range(round(seconds / dt)):
        bank.step(start_s + (step + 1) * dt, dt, thrust_n, power_w, WEIGHT_N, 1.0)


def test_hover_on_eight_rotors_settles_at_the_hover_figures() -> None:
    bank = EscBank(EscSettings(), VEHICLE)
    assert len(bank.escs) == VEHICLE.air.rotor_count == 8
    hover_w = 175_206.0
    _run(bank, 600.0, WEIGHT_N, hover_w)
    # Pack: 403.2 V open circuit less 0.03 ohm times the 450 A it delivers.
    current = hover_w / bank.pack_voltage_v
    assert bank.pack_voltage_v == pytest.approx(403.2 - 0.03 * current, abs=1e-3)
    each_w = (hover_w - ELECTRONICS_W) / 8
    for esc in bank.escs:
        assert esc.rpm == pytest.approx(1500.0, rel=1e-6)
        assert esc.current_a == pytest.approx(each_w / bank.pack_voltage_v, rel=1e-6)
        # 10 % of 21.9 kW lost through 0.015 K/W: 32.8 K above the ambient 20 °C (after ten
        # time constants, within 1.5 mK).
        assert esc.temperature_c == pytest.approx(20.0 + 0.1 * each_w * 0.015, abs=2e-3)
        assert esc.count == 60_000


def test_twice_the_thrust_turns_root_two_faster() -> None:
    bank = EscBank(EscSettings(), VEHICLE)
    _run(bank, 5.0, 2.0 * WEIGHT_N, 400_000.0)
    assert [esc.rpm for esc in bank.escs] == pytest.approx([1500.0 * math.sqrt(2.0)] * 8)


def test_an_overheat_fault_heats_one_esc_from_its_time_powered_or_not() -> None:
    settings = EscSettings(
        thermal_time_constant_s=10.0, faults=[MotorFault(motor=2, kind="overheat", at_s=1.0)]
    )
    bank = EscBank(settings, VEHICLE)
    _run(bank, 0.99, 0.0, ELECTRONICS_W)
    assert [esc.temperature_c for esc in bank.escs] == [20.0] * 8
    _run(bank, 10.0, 0.0, ELECTRONICS_W, start_s=0.99)
    # One time constant toward 6 kW x 0.015 K/W = 90 K above ambient: 63.2 % of it.
    assert bank.escs[1].temperature_c == pytest.approx(20.0 + 90.0 * (1 - math.exp(-1)), abs=0.2)
    assert [esc.temperature_c for index, esc in enumerate(bank.escs) if index != 1] == [20.0] * 7


def test_a_stuck_motor_stops_and_the_others_carry_its_share() -> None:
    bank = EscBank(EscSettings(), VEHICLE)
    bank.inject(5, "stuck")
    assert bank.working_fraction == pytest.approx(7 / 8)
    _run(bank, 5.0, WEIGHT_N, 175_206.0)
    assert bank.escs[4].rpm == 0.0 and bank.escs[4].current_a == 0.0
    others = [esc.rpm for index, esc in enumerate(bank.escs) if index != 4]
    assert others == pytest.approx([1500.0 * math.sqrt(8 / 7)] * 7)


def test_bad_fault_settings_are_refused_clearly() -> None:
    with pytest.raises(ValueError, match="motor fault on motor 9: the vehicle has 8"):
        EscBank(EscSettings(faults=[MotorFault(motor=9, kind="stuck")]), VEHICLE)
    with pytest.raises(ValueError, match="no motor 0: the vehicle has 8"):
        EscBank(EscSettings(), VEHICLE).inject(0, "stuck")
    with pytest.raises(ValueError, match="pack_empty_v must be below pack_full_v"):
        EscBank(EscSettings(pack_empty_v=500.0), VEHICLE)
