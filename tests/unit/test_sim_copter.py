"""The simulated autopilot's behaviour: pre-arm, modes, GUID_TIMEOUT and the failsafes."""

from __future__ import annotations

import numpy as np

from landlib.mavlink_dialect import COPTER_MODE_NUMBERS
from landlib.world import rasterise
from schemas.world import decode_world
from services.sim.copter import SIMULATED_MODES, AutopilotSettings, SimulatedCopter
from services.sim.physics import Physics, VehicleParameters

WORLD = decode_world(b'{"name":"t","size_m":[100,100,40],"resolution_m":1.0}')


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0


def _copter(**overrides) -> tuple[SimulatedCopter, Clock]:  # type: ignore[no-untyped-def]
    settings = AutopilotSettings(ekf_ready_delay_s=2.0, **overrides)
    physics = Physics(VehicleParameters(), rasterise(WORLD, 0.0), (50.0, 50.0), 0.0)
    return SimulatedCopter(settings, physics, boot_s=0.0), Clock()


def _run(copter: SimulatedCopter, clock: Clock, seconds: float) -> None:
    for _ in range(int(seconds * 100)):
        clock.now_s += 0.01
        copter.step(clock.now_s, 0.01)


def _airborne(altitude: float = 5.0, **overrides) -> tuple[SimulatedCopter, Clock]:  # type: ignore[no-untyped-def]
    copter, clock = _copter(**overrides)
    clock.now_s = 3.0
    assert copter.set_mode("GUIDED", clock.now_s) == "ACCEPTED"
    assert copter.arm(True, False, clock.now_s) == "ACCEPTED"
    assert copter.takeoff(altitude) == "ACCEPTED"
    _run(copter, clock, 6.0)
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
    copter.physics.state.energy_used_j = copter.physics.parameters.battery_capacity_j * 0.95
    _run(copter, clock, 0.1)
    assert copter.mode == "LAND"


def test_battery_low_returns_home_and_lands_there() -> None:
    copter, clock = _airborne(rtl_altitude_m=8.0, land_speed_m_s=2.0)
    copter.set_target(np.array([70.0, 50.0, 5.0]), None, clock.now_s)
    _run(copter, clock, 8.0)
    copter.physics.state.energy_used_j = copter.physics.parameters.battery_capacity_j * 0.85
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
