"""The mode gate: takeover, re-engage preconditions, staleness at exactly the timeout."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.vehicle import FlightSetpoint, GroundCommand, OperatorModeCommand, RcInput
from services.control.config import GateSettings
from services.control.mode_gate import (
    AirSetpointShaper,
    GateInputs,
    GroundCommandShaper,
    ModeGate,
    route,
)
from tests.vehicle_support import VEHICLE

SETTINGS = GateSettings(rc_timeout_s=0.5, trajectory_timeout_s=5.0, reengage_ramp_s=2.0)
CAUSE = ("vcu_timeout (VCU status 0.52 s old (timeout 0.5 s))",)


def rc(switch: str = "auto", is_signal_ok: bool = True) -> RcInput:
    return RcInput(
        stamp_s=0.0, throttle=0.0, steering=0.0, mode_switch=switch, is_signal_ok=is_signal_ok
    )


def fresh(now_s: float, **changes: object) -> GateInputs:
    """Inputs that allow autonomy at ``now_s``: trajectory ends 10 s later, vehicle on it."""
    inputs = GateInputs(
        rc=rc(),
        rc_received_s=now_s,
        trajectory_end_s=now_s + 10.0,
        trajectory_offset_m=0.2,
    )
    return replace(inputs, **changes)  # type: ignore[arg-type]


def request(mode: str) -> OperatorModeCommand:
    return OperatorModeCommand(stamp_s=0.0, requested_mode=mode, operator="gcs")


def engaged(now_s: float = 0.0) -> ModeGate:
    gate = ModeGate(SETTINGS)
    gate.request(request("autonomous"))
    decision = gate.step(now_s, fresh(now_s))
    assert decision.mode == "autonomous", decision.reason
    return gate


def test_starts_in_hold_and_needs_an_explicit_request() -> None:
    gate = ModeGate(SETTINGS)
    assert gate.step(0.0, fresh(0.0)).mode == "hold"
    gate.request(request("autonomous"))
    decision = gate.step(0.02, fresh(0.02))
    assert decision.mode == "autonomous" and decision.is_changed and decision.is_ramping


def test_rc_takeover_stops_autonomy_in_the_same_cycle_and_terminates_the_task() -> None:
    gate = engaged()
    decision = gate.step(0.02, fresh(0.02, rc=rc("manual")))
    assert decision.mode == "manual"
    assert decision.terminate_task is not None and decision.terminate_task.action == "terminate"
    # The task is terminated once, not every cycle of manual driving.
    assert gate.step(0.04, fresh(0.04, rc=rc("manual"))).terminate_task is None


def test_flight_controller_takeover_and_gcs_takeover() -> None:
    gate = engaged()
    decision = gate.step(0.02, fresh(0.02, is_flight_controller_manual=True))
    assert decision.mode == "manual" and "flight controller" in decision.reason
    gate = engaged()
    gate.request(request("manual"))
    assert gate.step(0.02, fresh(0.02)).mode == "manual"


def test_takeover_without_rc_holds() -> None:
    gate = engaged()
    gate.request(request("manual"))
    decision = gate.step(0.02, fresh(0.02, rc=None, rc_received_s=None))
    assert decision.mode == "hold" and decision.terminate_task is not None


@pytest.mark.parametrize(
    ("changes", "why"),
    [
        ({"rc": rc(is_signal_ok=False)}, "signal lost"),
        ({"rc_received_s": -0.5}, "RC stale"),
        ({"failsafe_causes": CAUSE}, "failsafe vcu_timeout (VCU status 0.52 s old"),
        ({"trajectory_end_s": None}, "no trajectory"),
        ({"trajectory_offset_m": 2.5}, "does not start at the vehicle"),
    ],
)
def test_reengage_is_refused_while_a_precondition_fails(
    changes: dict[str, object], why: str
) -> None:
    gate = ModeGate(SETTINGS)
    gate.request(request("autonomous"))
    decision = gate.step(0.0, fresh(0.0, **changes))
    assert decision.mode == "hold"
    assert why in decision.reason


def test_a_latched_failsafe_holds_until_a_request_once_its_cause_is_gone() -> None:
    gate = engaged()
    gate.latch_failsafe("vcu_timeout: VCU status 0.52 s old")
    decision = gate.step(0.02, fresh(0.02, failsafe_causes=CAUSE))
    assert decision.mode == "hold" and decision.is_failsafe_latched
    assert decision.reason == "failsafe: vcu_timeout: VCU status 0.52 s old"
    gate.request(request("autonomous"))
    decision = gate.step(0.04, fresh(0.04, failsafe_causes=CAUSE))
    assert decision.mode == "hold" and decision.is_failsafe_latched
    assert decision.reason.startswith("autonomous refused: failsafe vcu_timeout")
    # The cause is gone: still held, nothing moves by itself.
    for cycle in range(3, 50):
        decision = gate.step(cycle * 0.02, fresh(cycle * 0.02))
        assert decision.mode == "hold" and decision.is_failsafe_latched
    gate.request(request("autonomous"))
    decision = gate.step(1.0, fresh(1.0))
    assert decision.mode == "autonomous" and not decision.is_failsafe_latched
    assert decision.is_failsafe_acknowledged and not decision.is_takeover


def test_a_manual_takeover_clears_a_latched_failsafe() -> None:
    gate = engaged()
    gate.latch_failsafe("takeoff step arm timed out after 5.0 s")
    assert gate.step(0.02, fresh(0.02)).is_failsafe_latched
    # The switch to manual clears the latch; back to auto is then an explicit re-engage.
    decision = gate.step(0.06, fresh(0.06, rc=rc("manual")))
    assert decision.mode == "manual" and decision.is_failsafe_acknowledged
    assert decision.is_takeover
    decision = gate.step(0.08, fresh(0.08, rc=rc("auto")))
    assert decision.mode == "autonomous" and not decision.is_failsafe_latched


def latched_hovering() -> ModeGate:
    gate = engaged()
    gate.latch_failsafe("loop_overrun: control's loop stalled for 1.000 s")
    assert gate.step(0.02, fresh(0.02)).mode == "hold"
    return gate


def test_a_failsafe_landing_engages_from_hold_and_stays_latched() -> None:
    gate = latched_hovering()
    gate.engage_failsafe_landing("loop_overrun latched after 5.0 s of hover: landing")
    decision = gate.step(5.02, fresh(5.02))
    assert decision.mode == "autonomous" and decision.is_changed and decision.is_ramping
    assert decision.is_failsafe_landing and decision.is_failsafe_latched
    assert not decision.is_failsafe_acknowledged and decision.landing_refused is None
    assert decision.reason == (
        "failsafe landing: loop_overrun latched after 5.0 s of hover: landing"
    )
    # Asked once: a later cause holds it again, and it does not engage by itself.
    decision = gate.step(5.04, fresh(5.04, failsafe_causes=CAUSE))
    assert decision.mode == "hold" and not decision.is_failsafe_landing
    assert gate.step(5.06, fresh(5.06)).mode == "hold"


def test_a_failsafe_landing_is_refused_like_a_reengage_and_says_why() -> None:
    gate = latched_hovering()
    gate.engage_failsafe_landing("landing")
    decision = gate.step(5.02, fresh(5.02, trajectory_offset_m=9.0))
    assert decision.mode == "hold" and decision.is_failsafe_latched
    assert decision.landing_refused is not None
    assert decision.landing_refused.startswith("trajectory does not start at the vehicle")
    assert decision.reason.startswith("failsafe landing refused: trajectory does not start")


def test_a_takeover_or_a_request_wins_over_a_failsafe_landing() -> None:
    gate = latched_hovering()
    gate.engage_failsafe_landing("landing")
    decision = gate.step(5.02, fresh(5.02, rc=rc("manual")))
    assert decision.mode == "manual" and not decision.is_failsafe_landing
    gate = latched_hovering()
    gate.engage_failsafe_landing("landing")
    gate.request(request("autonomous"))
    decision = gate.step(5.02, fresh(5.02))
    assert decision.mode == "autonomous" and not decision.is_failsafe_landing
    assert decision.is_failsafe_acknowledged and not decision.is_failsafe_latched
    # During the landing, a request is the operator's acknowledgement: the landing goes on
    # as their autonomy.
    gate = latched_hovering()
    gate.engage_failsafe_landing("landing")
    assert gate.step(5.02, fresh(5.02)).is_failsafe_landing
    gate.request(request("autonomous"))
    decision = gate.step(5.04, fresh(5.04))
    assert decision.mode == "autonomous" and not decision.is_changed
    assert decision.is_failsafe_acknowledged and not decision.is_failsafe_landing


def test_the_kill_switch_drops_a_failsafe_landing() -> None:
    gate = latched_hovering()
    gate.engage_failsafe_landing("landing")
    decision = gate.step(5.02, fresh(5.02, rc=msgspec.structs.replace(rc(), is_kill=True)))
    assert decision.mode == "hold" and not decision.is_failsafe_landing
    assert gate.step(5.04, fresh(5.04)).mode == "hold"


def test_rc_switch_at_manual_refuses_a_gcs_request() -> None:
    gate = engaged()
    gate.step(0.02, fresh(0.02, rc=rc("manual")))
    gate.request(request("autonomous"))
    decision = gate.step(0.04, fresh(0.04, rc=rc("manual")))
    assert decision.mode == "manual" and "RC switch at manual" in decision.reason


def test_rc_lost_in_manual_holds_and_latches() -> None:
    gate = engaged()
    gate.step(0.02, fresh(0.02, rc=rc("manual")))
    lost = fresh(0.04, rc=rc("manual", is_signal_ok=False))
    assert gate.rc_loss(lost, 0.04) == "RC receiver reports signal lost"
    decision = gate.step(0.04, lost)
    assert decision.mode == "hold" and decision.is_failsafe_latched


def test_rc_loss_is_the_manual_rule_in_manual() -> None:
    gate = ModeGate(msgspec.structs.replace(SETTINGS, is_rc_required=False))
    assert gate.rc_loss(fresh(0.0, rc=None, rc_received_s=None), 0.0) is None
    gate.request(request("manual"))
    gate.step(0.0, fresh(0.0))
    assert gate.mode == "manual"
    assert gate.rc_loss(fresh(0.02, rc=None, rc_received_s=None), 0.02) == "RC never heard"


@pytest.mark.parametrize(
    ("field", "timeout_s"),
    [("rc_received_s", 0.5), ("trajectory_end_s", 5.0)],
)
def test_a_stale_input_holds_at_exactly_its_timeout(field: str, timeout_s: float) -> None:
    gate = engaged()
    last_s = 1.0
    just_before = timeout_s - 1e-6

    def inputs(now_s: float) -> GateInputs:
        return replace(fresh(now_s), **{field: last_s})  # type: ignore[arg-type]

    assert gate.step(last_s + just_before, inputs(last_s + just_before)).mode == "autonomous"
    decision = gate.step(last_s + timeout_s, inputs(last_s + timeout_s))
    assert decision.mode == "hold"


def test_rc_not_required_is_watched_once_heard() -> None:
    gate = ModeGate(msgspec.structs.replace(SETTINGS, is_rc_required=False))
    gate.request(request("autonomous"))
    assert gate.step(0.0, fresh(0.0, rc=None, rc_received_s=None)).mode == "autonomous"
    assert gate.step(0.02, fresh(0.02, rc=rc(), rc_received_s=-1.0)).mode == "hold"


def test_hold_request() -> None:
    gate = engaged()
    gate.request(request("hold"))
    decision = gate.step(0.02, fresh(0.02))
    assert decision.mode == "hold" and "hold requested" in decision.reason


def _kill(switch: str = "auto", is_kill: bool = True) -> RcInput:
    return msgspec.structs.replace(rc(switch), is_kill=is_kill)


@pytest.mark.parametrize("start", ["autonomous", "manual"])
def test_the_kill_switch_holds_latched_in_any_mode_and_blocks_every_request(start: str) -> None:
    gate = engaged()
    if start == "manual":
        assert gate.step(0.02, fresh(0.02, rc=rc("manual"))).mode == "manual"
    switch = "manual" if start == "manual" else "auto"
    decision = gate.step(0.04, fresh(0.04, rc=_kill(switch)))
    assert decision.mode == "hold" and decision.is_failsafe_latched
    assert decision.reason == "failsafe: kill_switch: kill switch on (motors stopped)"
    # While it is on: an autonomous request, and a flip auto -> manual, are both ignored.
    gate.request(request("autonomous"))
    assert gate.step(0.06, fresh(0.06, rc=_kill("auto"))).mode == "hold"
    assert gate.step(0.08, fresh(0.08, rc=_kill("manual"))).mode == "hold"
    # Off: still latched; the flip made while it was on is not remembered.
    decision = gate.step(0.10, fresh(0.10, rc=rc("manual")))
    assert decision.mode == "hold" and decision.is_failsafe_latched
    # The operator's explicit action: the switch to auto and back to manual.
    gate.step(0.12, fresh(0.12, rc=rc("auto")))
    decision = gate.step(0.14, fresh(0.14, rc=rc("manual")))
    assert decision.mode == "manual" and not decision.is_failsafe_latched


def _producer(source: str, now_s: float, built: list[str]) -> Callable[[], GroundCommand]:
    """A command source that records that it was asked to build a command."""

    def produce() -> GroundCommand:
        built.append(source)
        return GroundCommand(
            stamp_s=now_s, target_speed_m_s=0.0, steering_angle_rad=0.0, source=source
        )

    return produce


EVENTS = st.sampled_from(
    [
        "switch_manual",
        "switch_auto",
        "gcs_auto",
        "gcs_manual",
        "gcs_hold",
        "fcs_manual",
        "fcs_auto",
        "rc_lost",
        "rc_back",
        "cause",
        "cause_gone",
        "latch",
        "tick",
    ]
)


@settings(max_examples=200, deadline=None)
@given(st.lists(EVENTS, min_size=1, max_size=60))
def test_a_random_sequence_never_yields_a_command_from_an_inactive_source(
    events: list[str],
) -> None:
    gate = ModeGate(SETTINGS)
    switch, signal_ok, fcs_manual, state_fresh = "auto", True, False, True
    for cycle, event in enumerate(events):
        now_s = cycle * 0.02
        takeover = False
        if event == "switch_manual":
            takeover = switch != "manual"
            switch = "manual"
        elif event == "switch_auto":
            switch = "auto"
        elif event == "gcs_auto":
            gate.request(request("autonomous"))
        elif event == "gcs_manual":
            gate.request(request("manual"))
            takeover = True
        elif event == "gcs_hold":
            gate.request(request("hold"))
        elif event == "fcs_manual":
            takeover = not fcs_manual
            fcs_manual = True
        elif event == "fcs_auto":
            fcs_manual = False
        elif event in ("rc_lost", "rc_back"):
            signal_ok = event == "rc_back"
        elif event in ("cause", "cause_gone"):
            state_fresh = event == "cause_gone"
        elif event == "latch":
            gate.latch_failsafe("test")
        inputs = fresh(
            now_s,
            rc=rc(switch, signal_ok),
            is_flight_controller_manual=fcs_manual,
            failsafe_causes=() if state_fresh else CAUSE,
        )
        decision = gate.step(now_s, inputs)
        built: list[str] = []
        command = route(
            decision,
            {mode: _producer(mode, now_s, built) for mode in ("autonomous", "manual", "hold")},
        )
        assert command.source == decision.mode == gate.mode
        assert built == [decision.mode]
        if takeover:
            assert decision.mode != "autonomous"
        if decision.mode == "autonomous":
            assert state_fresh and signal_ok and switch == "auto"
            assert not decision.is_failsafe_latched


def test_ground_shaper_limits_steps_tighter_while_ramping() -> None:
    limits = VEHICLE.ground
    shaper = GroundCommandShaper(VEHICLE, SETTINGS)
    hold = GroundCommand(stamp_s=0.0, target_speed_m_s=0.0, steering_angle_rad=0.0, source="hold")
    shaper.shape(hold, 0.02, False)
    wanted = GroundCommand(stamp_s=0.02, target_speed_m_s=5.0, steering_angle_rad=0.5)
    ramped = shaper.shape(wanted, 0.1, True)
    assert ramped.target_speed_m_s == pytest.approx(SETTINGS.reengage_acceleration_m_s2 * 0.1)
    assert ramped.steering_angle_rad == pytest.approx(SETTINGS.reengage_steering_rate_rad_s * 0.1)
    normal = shaper.shape(wanted, 0.1, False)
    assert normal.target_speed_m_s == pytest.approx(
        ramped.target_speed_m_s + limits.max_acceleration_m_s2 * 0.1
    )
    # Slowing down follows the motor's deceleration, not its acceleration.
    slower = GroundCommand(stamp_s=0.2, target_speed_m_s=0.0, steering_angle_rad=0.5)
    assert shaper.shape(slower, 0.1, False).target_speed_m_s == pytest.approx(
        normal.target_speed_m_s - limits.max_deceleration_m_s2 * 0.1
    )
    # A hold command brakes at once, unshaped.
    assert shaper.shape(hold, 0.02, False) == hold


def test_air_shaper_starts_from_the_vehicle_while_ramping() -> None:
    shaper = AirSetpointShaper(SETTINGS)
    shaper.reset((0.0, 0.0, 10.0))
    far = FlightSetpoint(stamp_s=0.0, position_m=(10.0, 0.0, 10.0))
    step = shaper.shape(far, 0.1, True)
    assert step.position_m[0] == pytest.approx(SETTINGS.reengage_air_speed_m_s * 0.1)
    assert shaper.shape(far, 0.1, False) == far


def test_each_decision_names_the_newest_request_it_decided() -> None:
    """The status a requester waits for names its request (operator and stamp): before any
    none, then the last one of a cycle's queue, kept until the next is decided."""
    gate = ModeGate(SETTINGS)
    assert gate.step(0.0, fresh(0.0)).answered is None
    first = OperatorModeCommand(stamp_s=5.0, requested_mode="autonomous", operator="cli")
    second = OperatorModeCommand(stamp_s=5.2, requested_mode="hold", operator="gcs")
    gate.request(first)
    gate.request(second)
    decided = gate.step(0.02, fresh(0.02))
    assert decided.answered is second and decided.reason == "hold requested by gcs"
    assert gate.step(0.04, fresh(0.04)).answered is second
