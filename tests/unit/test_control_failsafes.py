"""Control's failsafe monitor: each kind raised exactly at its timeout or threshold, with its
action on the ground and in the air, latched or not, and cleared only as specified."""

from __future__ import annotations

import math
from dataclasses import replace

import msgspec
import pytest

from landlib.freshness import StampAge
from schemas.vehicle import (
    ActuatorHealth,
    FailsafeEvent,
    FlightState,
    GroundState,
    MotorHealth,
    StateEstimate,
    VehicleState,
)
from services.control.config import FailsafeSettings
from services.control.failsafes import FailsafeInputs, FailsafeMonitor

SETTINGS = FailsafeSettings(clock_drift_allowance=0.0)
"""Exact ages: no allowance for a sender's clock falling behind."""
PERIOD_S = 0.02
OFFSET_S = 64.0
"""The senders' clocks run 64 s behind control's: only their rates must agree (a power of
two, so that "exactly at the timeout" is exact in binary floating point too)."""


def vehicle(
    stamp_s: float, x_m: float = 0.0, battery: float = 0.9, z_m: float = 0.0
) -> VehicleState:
    return VehicleState(
        stamp_s=stamp_s,
        position_m=(x_m, 0.0, z_m),
        velocity_m_s=(1.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="fly" if z_m > 0 else "drive",
        is_airborne=z_m > 0,
        battery_fraction=battery,
    )


def ground(stamp_s: float, faults: tuple[str, ...] = ()) -> GroundState:
    return GroundState(
        stamp_s=stamp_s,
        speed_m_s=1.0,
        steering_angle_rad=0.0,
        gear="drive",
        is_drive_enabled=True,
        motor_rpm=100.0,
        motor_current_a=1.0,
        motor_temperature_c=30.0,
        fault_codes=list(faults),
    )


def flight(stamp_s: float, is_connected: bool = True) -> FlightState:
    return FlightState(
        stamp_s=stamp_s,
        is_connected=is_connected,
        is_armed=False,
        flight_mode="GUIDED",
        landed_state="on_ground",
        position_m=(0.0, 0.0, 0.0),
        velocity_m_s=(0.0, 0.0, 0.0),
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=0.0,
        battery_voltage_v=48.0,
        battery_fraction=0.9,
        gps_fix_type=3,
        satellites_visible=12,
        is_ekf_position_ok=True,
        is_ready_to_arm=True,
    )


def healthy(now_s: float, **changes: object) -> FailsafeInputs:
    """Every feed heard just now (stamped on its sender's clock), the loop on time."""
    stamp_s = now_s - OFFSET_S
    inputs = FailsafeInputs(
        now_s=now_s,
        loop_gap_s=PERIOD_S,
        state=vehicle(stamp_s, x_m=now_s),
        state_received_s=now_s,
        ground=ground(stamp_s),
        ground_received_s=now_s,
        flight=flight(stamp_s),
        flight_received_s=now_s,
    )
    return replace(inputs, **changes)  # type: ignore[arg-type]


def started(settings: FailsafeSettings = SETTINGS) -> FailsafeMonitor:
    monitor = FailsafeMonitor(settings, PERIOD_S)
    assert monitor.update(healthy(OFFSET_S + 1.0)) == []
    return monitor


def kinds(events: list[FailsafeEvent]) -> list[tuple[str, str]]:
    return [(event.kind, event.state) for event in events]


def test_stamp_age_is_judged_by_the_senders_clock() -> None:
    age = StampAge(drift_allowance=0.0)
    age.observe(stamp_s=5.0, received_s=105.02)  # quickest delivery: offset 100.02 s
    assert age.age_s(5.0, 105.02) == pytest.approx(0.0)
    # A backlog after a freeze: received now, stamped long ago.
    age.observe(stamp_s=6.0, received_s=109.0)
    assert age.age_s(6.0, 109.0) == pytest.approx(2.98)
    assert age.age_s(5.0, 105.52) == pytest.approx(0.5)  # silence ages too


def test_stamp_age_forgives_a_sender_that_fell_behind_for_good_but_not_a_backlog() -> None:
    age = StampAge(drift_allowance=0.01)
    age.observe(stamp_s=0.0, received_s=100.0)
    # A 3 s backlog: 3 s old but for the 1 % allowance.
    age.observe(stamp_s=1.0, received_s=104.0)
    assert age.age_s(1.0, 104.0) == pytest.approx(3.0 - 0.04)
    # The sender lost 0.5 s for good (its clock stepped back): fresh again after 50 s.
    for second in range(5, 60):
        age.observe(stamp_s=second - 0.5, received_s=100.0 + second)
    assert age.age_s(58.5, 159.0) == pytest.approx(0.0, abs=1e-9)


def test_a_healthy_cycle_raises_nothing() -> None:
    monitor = started()
    for cycle in range(1, 200):
        assert monitor.update(healthy(OFFSET_S + 1.0 + cycle * PERIOD_S)) == []
    assert monitor.kinds == [] and monitor.causes() == ()


@pytest.mark.parametrize(
    ("kind", "feed", "timeout_s"),
    [
        ("state_invalid", "state", 0.25),
        ("vcu_timeout", "ground", SETTINGS.vcu_timeout_s),
    ],
)
def test_a_feed_stale_by_its_senders_clock_raises_exactly_at_its_timeout(
    kind: str, feed: str, timeout_s: float
) -> None:
    monitor = started(msgspec.structs.replace(SETTINGS, state_timeout_s=0.25))
    last_s = OFFSET_S + 1.0
    held = healthy(last_s)
    stamped = getattr(held, feed)

    def at(now_s: float) -> FailsafeInputs:
        # The feed's newest message is the one from last_s, however recently received.
        return replace(healthy(now_s), **{feed: stamped, f"{feed}_received_s": now_s})

    assert monitor.update(at(last_s + timeout_s - 1e-6)) == []
    events = monitor.update(at(last_s + timeout_s))
    assert kinds(events) == [(kind, "raised")]
    assert f"old (timeout {timeout_s} s)" in events[0].detail


def test_a_backlog_delivered_after_a_freeze_is_stale() -> None:
    monitor = started()
    now_s = OFFSET_S + 4.0
    # Received just now, but stamped 3 s ago on the sender's clock (queued while frozen).
    events = monitor.update(
        healthy(now_s, state=vehicle(now_s - OFFSET_S - 3.0, x_m=1.0), state_received_s=now_s)
    )
    assert kinds(events) == [("state_invalid", "raised")]
    assert events[0].action == "stop" and events[0].is_latched


def test_the_vcu_and_the_state_never_heard_count_as_stale_from_the_start() -> None:
    monitor = FailsafeMonitor(SETTINGS, PERIOD_S)
    nothing = FailsafeInputs(now_s=10.0)
    assert monitor.update(nothing) == []
    events = monitor.update(FailsafeInputs(now_s=10.0 + SETTINGS.state_timeout_s))
    assert kinds(events) == [("state_invalid", "raised")]
    events = monitor.update(FailsafeInputs(now_s=10.0 + SETTINGS.vcu_timeout_s))
    assert kinds(events) == [("vcu_timeout", "raised")]
    assert "never heard" in events[0].detail
    # The flight controller and the ground station are watched only once heard.
    assert "flight_controller_loss" not in monitor.kinds
    assert "gcs_link_loss" not in monitor.kinds


def test_a_latched_failsafe_stays_until_acknowledged_once_its_cause_is_gone() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    stale = replace(healthy(now_s), ground=ground(now_s - OFFSET_S - 0.5))
    assert kinds(monitor.update(stale)) == [("vcu_timeout", "raised")]
    assert monitor.causes() == ("vcu_timeout (VCU status 0.50 s old (timeout 0.5 s))",)
    assert monitor.acknowledge(now_s, is_takeover=False) == []  # the cause persists
    # The bridge is back: the cause is gone, the failsafe stays raised and latched.
    for cycle in range(1, 100):
        assert monitor.update(healthy(now_s + cycle * PERIOD_S)) == []
    assert monitor.kinds == ["vcu_timeout"] and monitor.is_latched and monitor.causes() == ()
    events = monitor.acknowledge(now_s + 2.0, is_takeover=False)
    assert kinds(events) == [("vcu_timeout", "cleared")]
    assert monitor.kinds == [] and not monitor.is_latched


def test_a_takeover_unlatches_what_persists_and_clears_what_is_gone() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    monitor.report("transition_aborted", "takeoff step arm timed out", now_s, False)
    stale = replace(healthy(now_s), ground=ground(now_s - OFFSET_S - 0.5))
    monitor.update(stale)
    events = monitor.acknowledge(now_s, is_takeover=True)
    assert kinds(events) == [("transition_aborted", "cleared")]
    assert monitor.kinds == ["vcu_timeout"] and not monitor.is_latched
    # Unlatched, it clears with its cause.
    assert kinds(monitor.update(healthy(now_s + PERIOD_S))) == [("vcu_timeout", "cleared")]


def test_vcu_faults_must_persist_for_their_timeout() -> None:
    monitor = started()
    start_s = OFFSET_S + 2.0

    def faulty(now_s: float) -> FailsafeInputs:
        return healthy(now_s, ground=ground(now_s - OFFSET_S, ("vcu_status_e2e_error",)))

    assert monitor.update(faulty(start_s)) == []
    assert monitor.update(faulty(start_s + SETTINGS.vcu_fault_timeout_s - 1e-6)) == []
    events = monitor.update(faulty(start_s + SETTINGS.vcu_fault_timeout_s))
    assert kinds(events) == [("vcu_fault", "raised")]
    assert events[0].detail == "VCU faults: vcu_status_e2e_error"
    assert events[0].action == "stop" and events[0].is_latched


def actuators(stamp_s: float, hot_motor: int | None = None) -> ActuatorHealth:
    """Eight motors at hover, ``hot_motor`` (1-based) over its temperature limit."""
    motors = [
        MotorHealth(
            motor=number,
            name=f"motor_{number}",
            rpm=1500.0,
            temperature_c=104.0 if number == hot_motor else 50.0,
            verdict="over_temperature" if number == hot_motor else "ok",
            reason="ESC at 104 °C (limit 100 °C)" if number == hot_motor else "",
        )
        for number in range(1, 9)
    ]
    return ActuatorHealth(
        stamp_s=stamp_s,
        is_armed=True,
        motors=motors,
        faulty=[motor.name for motor in motors if motor.verdict != "ok"],
    )


def test_a_motor_fault_in_the_air_holds_after_its_persistence_and_stays_latched() -> None:
    monitor = started()
    start_s = OFFSET_S + 2.0
    persistence_s = SETTINGS.motor_fault_persistence_s

    def at(now_s: float, hot_motor: int | None = 3) -> FailsafeInputs:
        return healthy(now_s, is_airborne=True, actuators=actuators(now_s - OFFSET_S, hot_motor))

    assert monitor.update(at(start_s)) == []
    assert monitor.update(at(start_s + persistence_s - 1e-6)) == []
    (event,) = monitor.update(at(start_s + persistence_s))
    assert (event.kind, event.state, event.action, event.is_latched) == (
        "motor_fault",
        "raised",
        "hold",
        True,
    )
    assert event.detail == "motor faults: motor_3 over_temperature (ESC at 104 °C (limit 100 °C))"
    assert monitor.causes() == (f"motor_fault ({event.detail})",)
    # Its cause does not stop the failsafe landing: that landing is its remedy.
    assert monitor.causes(is_landing=True) == ()
    # The ESC cools: the cause is gone, the failsafe stays until the operator acknowledges.
    assert monitor.update(at(start_s + 1.0, hot_motor=None)) == []
    assert monitor.is_latched and monitor.causes() == ()
    assert kinds(monitor.acknowledge(start_s + 1.1, is_takeover=False)) == [
        ("motor_fault", "cleared")
    ]


def test_a_motor_fault_on_the_ground_reports_latched_without_holding() -> None:
    monitor = started()
    start_s = OFFSET_S + 2.0

    def at(now_s: float, hot_motor: int | None = 5) -> FailsafeInputs:
        return healthy(now_s, actuators=actuators(now_s - OFFSET_S, hot_motor))

    monitor.update(at(start_s))
    (event,) = monitor.update(at(start_s + SETTINGS.motor_fault_persistence_s))
    assert (event.kind, event.action, event.is_latched) == ("motor_fault", "continue", True)
    assert monitor.causes() == ()  # autonomy goes on: the wheels do not need the rotors
    assert monitor.update(at(start_s + 1.0, hot_motor=None)) == []
    assert monitor.kinds == ["motor_fault"]  # latched: still raised after its cause is gone


def test_a_motor_fault_shorter_than_its_persistence_is_nothing() -> None:
    monitor = started()
    start_s = OFFSET_S + 2.0
    hot = healthy(start_s, is_airborne=True, actuators=actuators(start_s - OFFSET_S, 2))
    assert monitor.update(hot) == []
    later_s = start_s + SETTINGS.motor_fault_persistence_s
    cool = healthy(later_s, is_airborne=True, actuators=actuators(later_s - OFFSET_S))
    assert monitor.update(cool) == []
    assert monitor.update(replace(hot, now_s=later_s + PERIOD_S)) == []  # a new episode


def test_vcu_failsafes_continue_in_the_air() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    stale = replace(healthy(now_s), ground=ground(now_s - OFFSET_S - 0.5), is_airborne=True)
    (event,) = monitor.update(stale)
    assert event.kind == "vcu_timeout" and event.action == "continue" and not event.is_latched
    assert monitor.causes() == ()
    assert kinds(monitor.update(healthy(now_s + PERIOD_S))) == [("vcu_timeout", "cleared")]


def test_flight_controller_silent_for_its_timeout() -> None:
    monitor = started()
    heard_s = OFFSET_S + 1.0
    last = healthy(heard_s)
    timeout_s = SETTINGS.flight_controller_timeout_s

    def at(now_s: float) -> FailsafeInputs:
        return replace(healthy(now_s), flight=last.flight, flight_received_s=heard_s)

    assert monitor.update(at(heard_s + timeout_s - 1e-6)) == []
    (event,) = monitor.update(at(heard_s + timeout_s))
    assert event.kind == "flight_controller_loss" and "old (timeout 1.5 s)" in event.detail


def test_flight_controller_loss_when_the_bridge_reports_it_disconnected() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    lost = healthy(now_s, flight=flight(now_s - OFFSET_S, is_connected=False), is_airborne=True)
    (event,) = monitor.update(lost)
    assert event.kind == "flight_controller_loss" and event.action == "hold" and event.is_latched
    on_the_ground = FailsafeMonitor(SETTINGS, PERIOD_S)
    on_the_ground.update(healthy(now_s))
    (event,) = on_the_ground.update(replace(lost, is_airborne=False))
    assert event.action == "continue" and not event.is_latched


def test_gcs_link_loss_only_after_its_first_heartbeat() -> None:
    settings = msgspec.structs.replace(SETTINGS, gcs_action="return")
    monitor = started(settings)
    heard_s = OFFSET_S + 2.0
    assert monitor.update(healthy(heard_s + 60.0)) == []  # never heard: not watched
    assert monitor.update(healthy(heard_s + 60.0, gcs_received_s=heard_s + 60.0)) == []
    timeout_s = SETTINGS.gcs_timeout_s
    later = heard_s + 60.0 + timeout_s
    assert monitor.update(healthy(later - 1e-6, gcs_received_s=heard_s + 60.0)) == []
    (event,) = monitor.update(healthy(later, gcs_received_s=heard_s + 60.0))
    assert event.kind == "gcs_link_loss" and event.action == "return" and not event.is_latched
    assert monitor.causes() == ()  # autonomy goes on
    (event,) = monitor.update(healthy(later + 0.1, gcs_received_s=later + 0.1))
    assert event.kind == "gcs_link_loss" and event.state == "cleared"


def test_the_default_gcs_action_is_continue() -> None:
    assert SETTINGS.gcs_action == "continue"


def test_battery_low_then_critical_on_the_ground_and_in_the_air() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0

    def battery(fraction: float, is_airborne: bool = False) -> FailsafeInputs:
        stamp_s = now_s - OFFSET_S
        return healthy(
            now_s, state=vehicle(stamp_s, x_m=now_s, battery=fraction), is_airborne=is_airborne
        )

    assert monitor.update(battery(0.2501)) == []
    (low,) = monitor.update(battery(0.25))
    assert (low.kind, low.action, low.is_latched) == ("battery_low", "return", False)
    assert monitor.causes() == ()
    (critical,) = monitor.update(battery(0.10))
    assert (critical.kind, critical.action, critical.is_latched) == (
        "battery_critical",
        "stop",
        True,
    )
    # Hysteresis: above the threshold by less than the margin, still low.
    assert monitor.update(battery(0.29)) == []
    assert kinds(monitor.update(battery(0.31))) == [("battery_low", "cleared")]
    air = FailsafeMonitor(SETTINGS, PERIOD_S)
    air.update(healthy(now_s))
    (low,) = air.update(battery(0.2, is_airborne=True))
    assert (low.action, low.is_latched) == ("land", False)  # a plan request to decision
    (critical,) = air.update(battery(0.05, is_airborne=True))
    assert (critical.action, critical.is_latched) == ("land", True)  # land now


def test_implausible_state() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    stamp_s = now_s - OFFSET_S
    fast = msgspec.structs.replace(vehicle(stamp_s, x_m=now_s), velocity_m_s=(70.0, 0.0, 0.0))
    (event,) = monitor.update(healthy(now_s, state=fast))
    assert event.kind == "state_invalid" and "speed 70.0 m/s" in event.detail
    jumped = FailsafeMonitor(SETTINGS, PERIOD_S)
    jumped.update(healthy(now_s))
    (event,) = jumped.update(
        healthy(now_s + PERIOD_S, state=vehicle(stamp_s + PERIOD_S, x_m=now_s + 5.0))
    )
    assert event.kind == "state_invalid" and "jumped 5.0 m" in event.detail


def fused(state: VehicleState, sigma_m: float) -> VehicleState:
    """``state`` as a fused estimate with a position standard deviation of ``sigma_m`` (m)
    on each axis."""
    covariance = [0.0] * 81
    for index in range(9):
        covariance[index * 10] = sigma_m**2 if index < 3 else 0.01
    estimate = StateEstimate(health="ok", covariance=covariance)
    return msgspec.structs.replace(state, estimate=estimate)


def test_a_fused_state_may_jump_by_its_own_uncertainty_but_not_further() -> None:
    """A restarted estimator's next fixes move it by about their noise (2 m in one step
    with a 0.5 m sigma on each axis: allowed, 4 sigmas of 0.87 m plus the 1.2 m that 60 m/s
    allows in a period); 5 m is a teleport; without a covariance (ground truth) no
    allowance."""
    now_s = OFFSET_S + 2.0
    stamp_s = now_s - OFFSET_S
    allowed_m = SETTINGS.state_jump_sigmas * math.sqrt(3 * 0.5**2)
    for jump_m, expected in ((2.0, []), (allowed_m - 0.01, []), (5.0, ["state_invalid"])):
        monitor = FailsafeMonitor(SETTINGS, PERIOD_S)
        monitor.update(healthy(now_s, state=fused(vehicle(stamp_s, x_m=now_s), 0.5)))
        jumped = fused(vehicle(stamp_s + PERIOD_S, x_m=now_s + jump_m), 0.5)
        events = monitor.update(healthy(now_s + PERIOD_S, state=jumped))
        assert [event.kind for event in events] == expected, jump_m
    truth = FailsafeMonitor(SETTINGS, PERIOD_S)
    truth.update(healthy(now_s))
    (event,) = truth.update(
        healthy(now_s + PERIOD_S, state=vehicle(stamp_s + PERIOD_S, x_m=now_s + 2.0))
    )
    assert event.kind == "state_invalid" and "jumped 2.0 m" in event.detail


def driving(now_s: float, remaining_m: float, speed_m_s: float = 1.0) -> FailsafeInputs:
    return healthy(
        now_s,
        is_executing=True,
        remaining_m=remaining_m,
        tracking_error_m=0.1,
        commanded_speed_m_s=speed_m_s,
    )


def test_no_progress_while_commanding_motion_raises_exactly_at_its_timeout() -> None:
    monitor = started()
    start_s = OFFSET_S + 2.0
    timeout_s = SETTINGS.no_progress_timeout_s
    assert monitor.update(driving(start_s, 50.0)) == []
    # Creeping by less than no_progress_distance_m is no progress.
    assert monitor.update(driving(start_s + 1.0, 49.95)) == []
    assert monitor.update(driving(start_s + timeout_s - 1e-6, 49.92)) == []
    (event,) = monitor.update(driving(start_s + timeout_s, 49.92))
    assert (event.kind, event.action, event.is_latched) == ("no_progress", "stop", True)
    assert "commanding 1.00 m/s without progress for 3.0 s" in event.detail


def test_standing_still_or_progressing_is_not_stuck() -> None:
    monitor = started()
    start_s = OFFSET_S + 2.0
    for cycle in range(400):
        now_s = start_s + cycle * PERIOD_S
        remaining = 50.0 - 0.02 * cycle if cycle < 200 else 46.0
        speed = 1.0 if cycle < 200 else 0.1  # then commanding (almost) nothing
        assert monitor.update(driving(now_s, remaining, speed)) == []


def test_tracking_error_over_its_hard_bound() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    bound = SETTINGS.ground_tracking_error_m
    persistence_s = SETTINGS.tracking_error_persistence_s
    assert monitor.update(replace(driving(now_s, 50.0), tracking_error_m=bound)) == []
    # Above the bound: raised once it has stayed above for the persistence, not before.
    above = replace(driving(now_s, 49.0), tracking_error_m=bound + 0.01)
    assert monitor.update(above) == []
    later = replace(driving(now_s + persistence_s - 0.02, 48.0), tracking_error_m=bound + 0.5)
    assert monitor.update(later) == []
    (event,) = monitor.update(
        replace(driving(now_s + persistence_s, 47.9), tracking_error_m=bound + 0.5)
    )
    assert (event.kind, event.action, event.is_latched) == ("tracking_error", "stop", True)
    air = started()
    air_bound = SETTINGS.air_tracking_error_m
    flying = replace(driving(now_s, 50.0), is_airborne=True)
    assert air.update(replace(flying, tracking_error_m=air_bound)) == []
    assert air.update(replace(flying, tracking_error_m=air_bound + 0.01)) == []

    def flying_at(time_s: float, error_m: float) -> FailsafeInputs:
        return replace(driving(time_s, 50.0 - time_s), is_airborne=True, tracking_error_m=error_m)

    assert air.update(flying_at(now_s + 0.5, 1.0)) == [], "back under: the persistence restarts"
    assert air.update(flying_at(now_s + 0.6, air_bound + 1.0)) == []
    (event,) = air.update(flying_at(now_s + 0.6 + persistence_s, air_bound + 1.0))
    assert event.action == "hold"


def test_loop_overrun_is_latched_at_more_than_its_periods() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    limit_s = SETTINGS.loop_overrun_periods * PERIOD_S
    assert monitor.update(replace(driving(now_s, 50.0), loop_gap_s=limit_s)) == []
    # Frozen while driving: no progress in those 3 s is the freeze's, not a wall's.
    (event,) = monitor.update(replace(driving(now_s + 3.0, 50.0), loop_gap_s=3.0))
    assert (event.kind, event.action, event.is_latched) == ("loop_overrun", "hold", True)
    assert monitor.update(healthy(now_s + 3.02)) == []
    assert monitor.kinds == ["loop_overrun"] and monitor.causes() == ()


def test_reported_failsafes_are_momentary_and_latched() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    (event,) = monitor.report("internal_error", "RuntimeError: boom", now_s, is_airborne=True)
    assert (event.kind, event.action, event.is_latched) == ("internal_error", "hold", True)
    assert monitor.causes() == ("internal_error (RuntimeError: boom)",)
    monitor.update(healthy(now_s + PERIOD_S))
    assert monitor.causes() == () and monitor.is_latched


def test_rc_loss_follows_the_gates_verdict() -> None:
    monitor = started()
    now_s = OFFSET_S + 2.0
    (event,) = monitor.update(healthy(now_s, rc_problem="RC stale (timeout 0.5 s)"))
    assert (event.kind, event.action, event.is_latched) == ("rc_loss", "hold", True)
    assert monitor.update(healthy(now_s + PERIOD_S)) == []
    assert kinds(monitor.acknowledge(now_s + 0.1, is_takeover=False)) == [("rc_loss", "cleared")]


def test_unknown_failsafe_settings_are_errors() -> None:
    with pytest.raises(msgspec.ValidationError, match="no_such_timeout_s"):
        msgspec.convert({"no_such_timeout_s": 1.0}, FailsafeSettings)
    with pytest.raises(msgspec.ValidationError, match="gcs_action"):
        msgspec.convert({"gcs_action": "land"}, FailsafeSettings)


LATCHING = {  # kind: (ground action, latched), (air action, latched); docs/failsafes.md
    "rc_loss": (("hold", True), ("hold", True)),
    "kill_switch": (("kill", True), ("kill", True)),
    "gcs_link_loss": (("continue", False), ("continue", False)),
    "flight_controller_loss": (("continue", False), ("hold", True)),
    "vcu_timeout": (("stop", True), ("continue", False)),
    "vcu_fault": (("stop", True), ("continue", False)),
    "state_invalid": (("stop", True), ("hold", True)),
    "battery_low": (("return", False), ("land", False)),
    "battery_critical": (("stop", True), ("land", True)),
    "no_progress": (("stop", True), ("hold", True)),
    "tracking_error": (("stop", True), ("hold", True)),
    "loop_overrun": (("hold", True), ("hold", True)),
    "transition_aborted": (("hold", True), ("hold", True)),
    "internal_error": (("hold", True), ("hold", True)),
    "motor_fault": (("continue", True), ("hold", True)),
}


@pytest.mark.parametrize("kind", sorted(LATCHING))
def test_what_each_kind_does_and_whether_it_latches(kind: str) -> None:
    """Every kind that holds the vehicle latches, and ``motor_fault`` whatever it does;
    report-only (continue) and plan requests (return, battery low's land) clear with their
    cause (docs/failsafes.md, "Which failsafes latch"). The default settings."""
    for is_airborne, (action, is_latched) in zip((False, True), LATCHING[kind], strict=True):
        monitor = started(FailsafeSettings())
        (event,) = monitor.report(kind, "cause", OFFSET_S + 2.0, is_airborne)  # type: ignore[arg-type]
        assert (event.action, event.is_latched) == (action, is_latched), is_airborne
        assert monitor.is_latched == is_latched
