"""The simulated autopilot's behaviour: pre-arm, modes, GUID_TIMEOUT and the failsafes."""

from __future__ import annotations

import numpy as np
import pytest

from landlib.energy import hover_power_w
from landlib.mavlink_dialect import COPTER_MODE_NUMBERS
from landlib.world import rasterise
from runtime.config import load_vehicle
from schemas.vehicle_description import VehicleDescription
from schemas.world import decode_world
from services.sim.copter import SIMULATED_MODES, AutopilotSettings, SimulatedCopter
from services.sim.physics import Physics, PlantDeviation
from tests.vehicle_support import VEHICLE

WORLD = decode_world(b'{"name":"t","size_m":[100,100,40],"resolution_m":1.0}')


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0


def _copter(  # type: ignore[no-untyped-def]
    vehicle: VehicleDescription = VEHICLE, **overrides
) -> tuple[SimulatedCopter, Clock]:
    settings = AutopilotSettings(ekf_ready_delay_s=2.0, **overrides)
    physics = Physics(vehicle, PlantDeviation(), rasterise(WORLD, 0.0), (50.0, 50.0), 0.0)
    return SimulatedCopter(settings, physics, boot_s=0.0), Clock()


def _run(copter: SimulatedCopter, clock: Clock, seconds: float) -> None:
    for _ in range(int(seconds * 100)):
        clock.now_s += 0.01
        copter.step(clock.now_s, 0.01)


def _airborne(  # type: ignore[no-untyped-def]
    altitude: float = 5.0, vehicle: VehicleDescription = VEHICLE, **overrides
) -> tuple[SimulatedCopter, Clock]:
    copter, clock = _copter(vehicle, **overrides)
    clock.now_s = 3.0
    assert copter.set_mode("GUIDED", clock.now_s) == "ACCEPTED"
    assert copter.arm(True, False, clock.now_s) == "ACCEPTED"
    assert copter.takeoff(altitude) == "ACCEPTED"
    _run(copter, clock, 10.0)
    assert copter.landed_state == "in_air"
    return copter, clock


def test_arming_is_refused_until_the_ekf_has_a_position() -> None:
    copter, clock = _copter()
    assert copter.arm(True, False, 1.0) == "FAILED"
    assert "PreArm" in copter.messages[-1][1]
    assert copter.set_mode("GUIDED", 1.0) == "DENIED"
    assert copter.set_mode("GUIDED", 2.5) == "ACCEPTED"
    assert copter.arm(True, False, 2.5) == "ACCEPTED"


def test_take_off_reaches_the_altitude_and_position_targets_are_held() -> None:
    copter, clock = _airborne(5.0)
    assert abs(copter.physics.state.position_m[2] - 5.0) < 0.3
    assert copter.set_target(np.array([60.0, 55.0, 8.0]), None, clock.now_s)
    _run(copter, clock, 12.0)  # far longer than GUID_TIMEOUT: a position target is held
    assert np.linalg.norm(copter.physics.state.position_m - [60.0, 55.0, 8.0]) < 0.3


def test_take_off_spins_up_on_the_ground_then_climbs_at_the_take_off_speed() -> None:
    copter, clock = _copter()
    clock.now_s = 3.0
    copter.set_mode("GUIDED", clock.now_s)
    copter.arm(True, False, clock.now_s)
    assert copter.takeoff(20.0) == "ACCEPTED"
    air = VEHICLE.air
    energy_before = copter.physics.state.energy_used_j
    _run(copter, clock, air.spin_up_s - 0.05)
    state = copter.physics.state
    assert not state.is_airborne and state.position_m[2] == 0.0
    assert copter.landed_state == "takeoff"
    spun_j = state.energy_used_j - energy_before
    assert spun_j == pytest.approx(hover_power_w(VEHICLE) * (air.spin_up_s - 0.05), rel=0.01)
    _run(copter, clock, 1.5)  # lifted off: the vertical phase climbs at takeoff_speed_m_s
    assert state.is_airborne and state.position_m[2] < air.vertical_phase_height_m
    assert state.velocity_m_s[2] == pytest.approx(air.takeoff_speed_m_s, abs=0.05)
    _run(copter, clock, 3.0)  # above the vertical phase: the vehicle's climb speed
    assert state.velocity_m_s[2] == pytest.approx(air.max_climb_speed_m_s, abs=0.05)


def test_land_slows_to_the_landing_speed_and_spins_down_after_touch_down() -> None:
    copter, clock = _airborne(12.0)
    air = VEHICLE.air
    copter.land()
    _run(copter, clock, 3.0)
    state = copter.physics.state
    assert state.velocity_m_s[2] == pytest.approx(-air.max_descent_speed_m_s, abs=0.05)
    while state.position_m[2] > air.vertical_phase_height_m - 2.0:
        _run(copter, clock, 0.1)
    assert state.velocity_m_s[2] == pytest.approx(-air.landing_speed_m_s, abs=0.05)
    while state.is_airborne:
        _run(copter, clock, 0.01)
    energy_before = state.energy_used_j
    # Spinning down: the rotors draw hover power and the ground physics is not stepped.
    assert copter.step(clock.now_s + 0.01, 0.01)
    _run(copter, clock, air.spin_up_s - 0.05)
    assert state.energy_used_j - energy_before == pytest.approx(
        hover_power_w(VEHICLE) * (air.spin_up_s - 0.04), rel=0.01
    )
    _run(copter, clock, 0.1)
    assert not copter.step(clock.now_s + 0.01, 0.01)  # spun down: the wheels again


def test_velocity_targets_stop_after_guided_timeout() -> None:
    copter, clock = _airborne(guided_timeout_s=1.0)
    copter.set_target(None, np.array([2.0, 0.0, 0.0]), clock.now_s)
    _run(copter, clock, 0.8)
    assert copter.physics.state.velocity_m_s[0] > 1.0
    _run(copter, clock, 4.0)
    assert abs(copter.physics.state.velocity_m_s[0]) < 0.1


def test_land_descends_and_disarms_on_touch_down() -> None:
    copter, clock = _airborne()
    copter.land()
    _run(copter, clock, 8.0)
    assert not copter.physics.state.is_airborne
    assert not copter.is_armed
    assert copter.landed_state == "on_ground"


def test_gcs_heartbeat_loss_lands_when_enabled() -> None:
    copter, clock = _airborne(gcs_failsafe="land", gcs_timeout_s=2.0)
    copter.on_gcs_message(255, clock.now_s)
    copter.on_gcs_message(1, clock.now_s + 1.9)  # the companion computer: not the GCS
    _run(copter, clock, 1.0)
    assert copter.mode == "GUIDED"
    _run(copter, clock, 1.5)
    assert copter.mode == "LAND"


def test_rc_loss_returns_to_launch_and_battery_critical_lands() -> None:
    copter, clock = _airborne(rc_failsafe="rtl")
    copter.set_rc_signal(False)
    _run(copter, clock, 0.1)
    assert copter.mode == "RTL"
    copter, clock = _airborne()
    copter.physics.state.energy_used_j = VEHICLE.energy.battery_capacity_j * 0.95
    _run(copter, clock, 0.1)
    assert copter.mode == "LAND"


def test_battery_low_returns_home_and_lands_there() -> None:
    fast_landing = load_vehicle(overrides=["air.landing_speed_m_s=2.0"])
    copter, clock = _airborne(vehicle=fast_landing, rtl_altitude_m=8.0)
    copter.set_target(np.array([70.0, 50.0, 5.0]), None, clock.now_s)
    _run(copter, clock, 8.0)
    copter.physics.state.energy_used_j = VEHICLE.energy.battery_capacity_j * 0.85
    _run(copter, clock, 25.0)
    assert copter.mode == "RTL"
    assert not copter.physics.state.is_airborne
    assert np.linalg.norm(copter.physics.state.position_m[:2] - [50.0, 50.0]) < 0.7


def test_unknown_mode_is_denied() -> None:
    copter, _ = _copter()
    assert copter.set_mode("MODE_99", 5.0) == "DENIED"
    assert copter.set_mode("AUTO", 5.0) == "DENIED"  # a Copter mode, but not simulated
    assert copter.mode == "STABILIZE"


def test_simulated_modes_are_pymavlink_copter_modes() -> None:
    assert SIMULATED_MODES <= set(COPTER_MODE_NUMBERS)


def test_gcs_failsafe_waits_for_the_gcs_to_be_heard_once() -> None:
    # ArduPilot's never-seen guard: without a GCS ever heard, losing it cannot be detected.
    copter, clock = _airborne(gcs_failsafe="land", gcs_timeout_s=1.0)
    copter.on_gcs_message(1, clock.now_s)  # only the companion computer talks
    _run(copter, clock, 3.0)
    assert copter.mode == "GUIDED"
    copter.on_gcs_message(255, clock.now_s)
    _run(copter, clock, 1.5)
    assert copter.mode == "LAND"


def _override(
    roll_us: int = 1500, pitch_us: int = 1500, throttle_us: int = 1500, yaw_us: int = 1500
) -> tuple[int, ...]:
    return (roll_us, pitch_us, throttle_us, yaw_us) + (65535,) * 14


def _fly_sticks(
    copter: SimulatedCopter, clock: Clock, channels: tuple[int, ...], seconds: float
) -> None:
    for _ in range(int(seconds * 100)):
        copter.on_rc_override(channels, clock.now_s)
        clock.now_s += 0.01
        copter.step(clock.now_s, 0.01)


def test_in_loiter_the_roll_stick_flies_right_of_the_heading() -> None:
    copter, clock = _airborne(5.0)
    copter.physics.state.yaw_rad = np.pi / 2  # heading north (ENU): its right is east
    assert copter.set_mode("LOITER", clock.now_s) == "ACCEPTED"
    start = copter.physics.state.position_m.copy()
    _fly_sticks(copter, clock, _override(roll_us=2000), 3.0)
    moved = copter.physics.state.position_m - start
    assert moved[0] > 3.0 and abs(moved[1]) < 0.3 and abs(moved[2]) < 0.3
    # Sticks centred: it stops and holds where they left it.
    _fly_sticks(copter, clock, _override(), 4.0)
    held = copter.physics.state.position_m.copy()
    _fly_sticks(copter, clock, _override(), 2.0)
    assert np.linalg.norm(copter.physics.state.position_m - held) < 0.2


def test_pitch_forward_is_the_low_pulse_and_flies_along_the_heading() -> None:
    copter, clock = _airborne(5.0)
    copter.physics.state.yaw_rad = 0.0  # heading east
    copter.set_mode("LOITER", clock.now_s)
    start = copter.physics.state.position_m.copy()
    _fly_sticks(copter, clock, _override(pitch_us=1000), 2.0)
    moved = copter.physics.state.position_m - start
    assert moved[0] > 2.0 and abs(moved[1]) < 0.3


def test_the_throttle_stick_is_a_climb_rate_with_a_dead_band_and_yaw_turns_clockwise() -> None:
    copter, clock = _airborne(5.0)
    copter.set_mode("ALT_HOLD", clock.now_s)
    _fly_sticks(copter, clock, _override(throttle_us=1600), 2.0)  # inside THR_DZ (100 µs)
    assert abs(copter.physics.state.position_m[2] - 5.0) < 0.3
    _fly_sticks(copter, clock, _override(throttle_us=2000), 2.0)
    assert copter.physics.state.position_m[2] > 7.0
    yaw_before = copter.physics.state.yaw_rad
    _fly_sticks(copter, clock, _override(yaw_us=1750), 0.5)
    turned = float(np.angle(np.exp(1j * (copter.physics.state.yaw_rad - yaw_before))))
    # Half stick right (after RCn_DZ's 30 µs): clockwise, a falling ENU yaw.
    assert turned == pytest.approx(-0.5 * (220 / 470) * 3.534, rel=0.05)


def test_overrides_that_stop_in_a_pilot_mode_are_the_radio_failsafe() -> None:
    copter, clock = _airborne(5.0)
    copter.set_mode("LOITER", clock.now_s)
    _fly_sticks(copter, clock, _override(), 1.0)
    _run(copter, clock, 2.9)
    assert copter.mode == "LOITER"
    _run(copter, clock, 0.3)
    assert copter.mode == "RTL" and "radio lost" in copter.messages[-1][1]


def test_a_force_disarm_in_flight_stops_the_motors_and_it_falls() -> None:
    copter, clock = _airborne(5.0)
    assert copter.arm(False, False, clock.now_s) == "DENIED"
    assert copter.arm(False, True, clock.now_s) == "ACCEPTED"
    _run(copter, clock, 0.5)
    assert copter.physics.state.velocity_m_s[2] < -1.0 and copter.is_killed_in_air
    _run(copter, clock, 5.0)
    assert not copter.physics.state.is_airborne and not copter.is_armed
    assert copter.landed_state == "on_ground"
