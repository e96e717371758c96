"""The control service's cycle without the bus: a fake bus records what would be published."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import msgspec
import pytest

from runtime.clock import SimulationClock
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import Trajectory, TrajectorySample
from schemas.vehicle import (
    FlightState,
    GroundCommand,
    GroundState,
    OperatorModeCommand,
    RcInput,
    VehicleState,
)
from services.control.config import ControlConfig
from services.control.execution import Executor
from services.control.service import ControlLoop, Inputs, _watch
from services.control.transitions import TransitionInputs
from tests.unit.test_control_execution import hybrid_trajectory
from tests.unit.test_control_failsafes import actuators, flight
from tests.vehicle_support import VEHICLE


class RecordingPublisher:
    def __init__(self, sink: list[Any]) -> None:
        self.sink = sink

    def put(self, message: Any) -> None:
        self.sink.append(message)


class FakeBus:
    def __init__(self) -> None:
        self.published: dict[str, list[Any]] = defaultdict(list)

    def publisher(self, topic: topics.Topic) -> RecordingPublisher:
        return RecordingPublisher(self.published[topic.key_template])


class FakeContext:
    def __init__(self) -> None:
        self.bus = FakeBus()
        self.clock = SimulationClock()
        self.log = EventLogger("control-test", "warning")
        self.status: tuple[str, str] = ("starting", "")
        self.counters: dict[str, int] = {}
        self.vehicle = VEHICLE

    def set_status(
        self,
        state: str,
        detail: str = "",
        faults: object = (),
        counters: dict[str, int] | None = None,
    ) -> None:
        self.status = (state, detail)
        if counters is not None:
            self.counters = dict(counters)


def state(now_s: float, x_m: float = 0.0, z_m: float = 0.0, y_m: float = 0.0) -> VehicleState:
    return VehicleState(
        stamp_s=now_s,
        position_m=(x_m, y_m, z_m),
        velocity_m_s=(0.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="fly" if z_m > 0 else "drive",
        is_airborne=z_m > 0,
    )


def rc(switch: str) -> RcInput:
    return RcInput(stamp_s=0.0, throttle=0.5, steering=0.0, mode_switch=switch, is_signal_ok=True)


STANDING_STILL = msgspec.structs.replace(
    ControlConfig(),
    failsafes=msgspec.structs.replace(ControlConfig().failsafes, no_progress_timeout_s=3600.0),
)
"""The vehicle of these tests never moves: commanding motion, it would make no progress."""


def setup(
    z_m: float = 0.0, x_m: float = 0.0, y_m: float = 0.0, config: ControlConfig = STANDING_STILL
) -> tuple[FakeContext, ControlLoop, Inputs]:
    context = FakeContext()
    loop = ControlLoop(config, context)  # type: ignore[arg-type]
    inputs = Inputs(ControlConfig().gate)
    inputs.trajectory = hybrid_trajectory()
    inputs.keep(inputs.state, state(0.0, x_m, z_m, y_m), 0.0)
    inputs.keep(inputs.rc, rc("auto"), 0.0)
    inputs.keep(inputs.ground, ground_state(), 0.0)
    inputs.requests.append(
        OperatorModeCommand(stamp_s=0.0, requested_mode="autonomous", operator="test")
    )
    return context, loop, inputs


def ground_state(gear: str = "drive", is_drive_enabled: bool = True) -> GroundState:
    return GroundState(
        stamp_s=0.0,
        speed_m_s=0.0,
        steering_angle_rad=0.0,
        gear=gear,  # type: ignore[arg-type]
        is_drive_enabled=is_drive_enabled,
        motor_rpm=0.0,
        motor_current_a=0.0,
        motor_temperature_c=30.0,
    )


def restamp(inputs: Inputs, now_s: float) -> None:
    """Every input heard again at ``now_s``, stamped then by its sender."""
    for slot in (inputs.state, inputs.ground, inputs.flight, inputs.rc):
        if slot.message is not None:
            inputs.keep(slot, msgspec.structs.replace(slot.message, stamp_s=now_s), now_s)


def cycle(context: FakeContext, loop: ControlLoop, inputs: Inputs, now_s: float) -> None:
    context.clock.advance_to(now_s)
    restamp(inputs, now_s)
    loop.step(inputs)


def published(context: FakeContext, topic: topics.Topic) -> list[Any]:
    return context.bus.published[topic.key_template]


def test_rc_takeover_switches_the_very_next_command_to_manual() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    ground = published(context, topics.CONTROL_GROUND_COMMAND)
    assert ground[-1].source == "autonomous"
    inputs.keep(inputs.rc, rc("manual"), 0.04)
    cycle(context, loop, inputs, 0.04)
    assert ground[-1].source == "manual"
    tasks = published(context, topics.DECISION_TASK)
    assert [task.action for task in tasks] == ["terminate"]
    modes = published(context, topics.CONTROL_MODE)
    assert modes[-1].mode == "manual" and "takeover" in modes[-1].reason


def test_the_takeover_ends_the_mission_and_autonomy_waits_for_a_new_commit() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    inputs.keep(inputs.rc, rc("manual"), 0.04)
    cycle(context, loop, inputs, 0.04)
    cycle(context, loop, inputs, 0.06)
    assert inputs.trajectory is None and loop.executor.reference is None
    assert context.status[1].endswith("; no committed trajectory")
    inputs.keep(inputs.rc, rc("auto"), 0.08)
    cycle(context, loop, inputs, 0.08)
    assert loop.gate.mode == "manual" and loop.gate.reason == "autonomous refused: no trajectory"
    inputs.trajectory = hybrid_trajectory()  # decision committed again
    inputs.requests.append(
        OperatorModeCommand(stamp_s=0.1, requested_mode="autonomous", operator="test")
    )
    cycle(context, loop, inputs, 0.1)
    assert published(context, topics.CONTROL_MODE)[-1].mode == "autonomous"


def test_the_switch_back_after_a_takeover_asks_decision_to_resume_then_engages() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    inputs.keep(inputs.rc, rc("manual"), 0.04)
    cycle(context, loop, inputs, 0.04)
    inputs.keep(inputs.rc, rc("auto"), 0.06)
    cycle(context, loop, inputs, 0.06)  # refused: the takeover ended the mission
    tasks = published(context, topics.DECISION_TASK)
    assert [task.action for task in tasks] == ["terminate", "resume"]
    cycle(context, loop, inputs, 0.08)
    assert loop.gate.mode == "manual" and len(tasks) == 2, "one resume per request"
    inputs.trajectory = hybrid_trajectory()  # decision's plan from here, confirmed
    cycle(context, loop, inputs, 0.1)
    cycle(context, loop, inputs, 0.12)
    assert published(context, topics.CONTROL_MODE)[-1].mode == "autonomous"


def test_a_resume_lapses_without_a_plan_and_a_hold_cancels_it() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    inputs.keep(inputs.rc, rc("manual"), 0.04)
    cycle(context, loop, inputs, 0.04)
    inputs.keep(inputs.rc, rc("auto"), 0.06)
    cycle(context, loop, inputs, 0.06)
    inputs.requests.append(OperatorModeCommand(stamp_s=0.08, requested_mode="hold", operator="t"))
    cycle(context, loop, inputs, 0.08)
    inputs.trajectory = hybrid_trajectory()
    cycle(context, loop, inputs, 0.1)
    cycle(context, loop, inputs, 0.12)
    assert loop.gate.mode == "hold", "the hold cancelled the resume"
    wait = loop.config.gate.resume_wait_s
    # Another takeover and switch back, and no plan within the wait: it lapses.
    inputs.trajectory = None
    inputs.keep(inputs.rc, rc("manual"), 0.14)
    cycle(context, loop, inputs, 0.14)
    inputs.keep(inputs.rc, rc("auto"), 0.16)
    cycle(context, loop, inputs, 0.16)
    assert [t.action for t in published(context, topics.DECISION_TASK)][-1] == "resume"
    cycle(context, loop, inputs, 0.16 + wait + 0.02)
    inputs.trajectory = hybrid_trajectory()
    cycle(context, loop, inputs, 0.16 + wait + 0.04)
    cycle(context, loop, inputs, 0.16 + wait + 0.06)
    assert loop.gate.mode == "manual"


def shifted(trajectory: Trajectory, y_m: float) -> Trajectory:
    """``trajectory`` moved ``y_m`` (m) to the left: the same plan from elsewhere."""
    samples = [
        msgspec.structs.replace(
            sample,
            position_m=(sample.position_m[0], sample.position_m[1] + y_m, sample.position_m[2]),
        )
        for sample in trajectory.samples
    ]
    return msgspec.structs.replace(trajectory, samples=samples)


def test_a_request_away_from_the_trajectory_asks_decision_for_a_plan_from_here() -> None:
    # The vehicle stopped 5 m off its trajectory (a stop from speed after a re-plan from
    # ahead of it): the request is refused, decision is asked once, and its plan engages.
    context, loop, inputs = setup(y_m=5.0)
    cycle(context, loop, inputs, 0.02)
    assert loop.gate.mode == "hold"
    assert "trajectory does not start at the vehicle (offset 5.0 m > 2.0 m)" in loop.gate.reason
    tasks = published(context, topics.DECISION_TASK)
    assert [task.action for task in tasks] == ["replan"]
    inputs.requests.append(
        OperatorModeCommand(stamp_s=0.04, requested_mode="autonomous", operator="test")
    )
    cycle(context, loop, inputs, 0.04)
    assert loop.gate.mode == "hold" and len(tasks) == 1, "one re-plan per open request"
    inputs.trajectory = shifted(hybrid_trajectory(), 5.0)  # decision's plan from here
    cycle(context, loop, inputs, 0.06)
    cycle(context, loop, inputs, 0.08)
    assert published(context, topics.CONTROL_MODE)[-1].mode == "autonomous"
    assert len(tasks) == 1


def test_a_request_refused_for_a_failsafe_asks_decision_nothing() -> None:
    # A plan from here would not answer a stale state: nothing is sent.
    context, loop, inputs = setup(y_m=5.0)
    context.clock.advance_to(1.0)
    loop.step(inputs)
    assert loop.gate.mode == "hold" and "state_invalid" in loop.gate.reason
    assert published(context, topics.DECISION_TASK) == []


def test_stale_state_holds_and_brakes() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    context.clock.advance_to(1.0)
    inputs.keep(inputs.rc, inputs.rc.message, 1.0)
    inputs.keep(inputs.ground, inputs.ground.message, 1.0)
    loop.step(inputs)  # the state was last received at 0.02 s
    command = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    assert command.source == "hold" and command.brake_fraction == 1.0
    assert published(context, topics.CONTROL_MODE)[-1].phase == "hold"


def test_a_transition_abort_latches_the_failsafe() -> None:
    context, loop, inputs = setup(x_m=20.0)  # at the take-off point: the take-off starts
    for step in range(1, 700):
        cycle(context, loop, inputs, step * 0.02)  # no bridge feedback: "park" times out
    modes = published(context, topics.CONTROL_MODE)
    assert modes[-1].mode == "hold" and modes[-1].is_failsafe_latched
    assert "park timed out" in modes[-1].reason
    assert context.status[0] == "degraded"


def test_manual_in_the_air_releases_the_flight_controller() -> None:
    context, loop, inputs = setup(z_m=8.0, x_m=35.0, y_m=2.5)
    cycle(context, loop, inputs, 0.02)
    assert published(context, topics.CONTROL_FLIGHT_SETPOINT)[-1].source == "autonomous"
    inputs.keep(inputs.rc, rc("manual"), 0.04)
    cycle(context, loop, inputs, 0.04)
    actions = [command.action for command in published(context, topics.CONTROL_FLIGHT_COMMAND)]
    assert actions[-1] == "release"
    ground = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    assert ground.source == "manual" and ground.gear == "park"


def test_an_internal_error_fails_to_hold() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)

    def broken(*_: object) -> None:
        raise RuntimeError("solver exploded")

    loop.executor.step = broken  # type: ignore[method-assign, assignment]
    cycle(context, loop, inputs, 0.04)
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "hold"
    assert context.status[0] == "fault"
    loop.executor.step = Executor(ControlConfig(), VEHICLE).step  # type: ignore[method-assign]
    cycle(context, loop, inputs, 0.06)
    modes = published(context, topics.CONTROL_MODE)
    assert modes[-1].mode == "hold" and modes[-1].is_failsafe_latched
    assert "solver exploded" in modes[-1].reason


def test_an_arm_that_times_out_is_given_a_deadline_then_cancelled_by_hold() -> None:
    # On the ground at the take-off point: stopped, parked, GUIDED; the autopilot never arms.
    context, loop, inputs = setup(x_m=20.0)
    parked = ground_state("park", is_drive_enabled=False)
    guided = msgspec.structs.replace(
        flight(0.0),
        position_m=(20.0, 0.0, 0.0),
        is_ekf_position_ok=False,
        is_ready_to_arm=False,
    )
    inputs.keep(inputs.ground, parked, 0.0)
    inputs.keep(inputs.flight, guided, 0.0)
    commands = published(context, topics.CONTROL_FLIGHT_COMMAND)
    step = 1
    while not any(command.action == "hold" for command in commands) and step < 1000:
        cycle(context, loop, inputs, step * 0.02)
        step += 1
    by_action = {command.action: command for command in commands}
    arm, hold = by_action["arm"], by_action["hold"]
    timeout_s = loop.config.transitions.arm_timeout_s
    assert arm.deadline_s == pytest.approx(arm.stamp_s + timeout_s)
    # Control gives up exactly at the arm's deadline and tells the bridge at once.
    assert hold.stamp_s == pytest.approx(arm.deadline_s)
    assert hold.deadline_s == pytest.approx(hold.stamp_s + loop.config.gate.mode_command_deadline_s)
    assert hold.command_id != arm.command_id
    assert "arm timed out" in published(context, topics.CONTROL_MODE)[-1].reason


def test_commands_carry_controls_id_a_sequence_per_topic_and_the_mode() -> None:
    context, loop, inputs = setup(z_m=8.0, x_m=35.0, y_m=2.5)
    cycle(context, loop, inputs, 0.02)
    inputs.keep(inputs.rc, rc("manual"), 0.04)
    cycle(context, loop, inputs, 0.04)
    other = ControlLoop(ControlConfig(), FakeContext())  # type: ignore[arg-type]
    assert loop.sender.startswith("control-") and other.sender != loop.sender  # drawn at start
    for topic in (
        topics.CONTROL_GROUND_COMMAND,
        topics.CONTROL_FLIGHT_SETPOINT,
        topics.CONTROL_FLIGHT_COMMAND,
    ):
        commands = published(context, topic)
        assert {command.sender for command in commands} == {loop.sender}
        assert [command.sequence for command in commands] == list(range(1, len(commands) + 1))
    ground = published(context, topics.CONTROL_GROUND_COMMAND)
    assert [command.source for command in ground] == ["autonomous", "manual"]
    release = published(context, topics.CONTROL_FLIGHT_COMMAND)[-1]
    assert release.action == "release" and release.source == "manual"


def failsafe_events(context: FakeContext) -> list[tuple[str, str]]:
    return [(event.kind, event.state) for event in published(context, topics.CONTROL_FAILSAFE)]


def test_a_started_control_never_moves_before_an_explicit_request() -> None:
    # A restarted control: fresh inputs and a committed trajectory, but no request.
    context = FakeContext()
    loop = ControlLoop(ControlConfig(), context)  # type: ignore[arg-type]
    inputs = Inputs(ControlConfig().gate)
    inputs.trajectory = hybrid_trajectory()
    inputs.keep(inputs.state, state(0.0), 0.0)
    inputs.keep(inputs.rc, rc("auto"), 0.0)
    inputs.keep(inputs.ground, ground_state(), 0.0)
    for step in range(1, 250):
        cycle(context, loop, inputs, step * 0.02)
    commands = published(context, topics.CONTROL_GROUND_COMMAND)
    assert len(commands) == 249
    assert all(command.source == "hold" and command.target_speed_m_s == 0.0 for command in commands)
    assert all(command.brake_fraction == 1.0 for command in commands)
    modes = published(context, topics.CONTROL_MODE)
    assert {status.mode for status in modes} == {"hold"}
    assert {status.sender for status in modes} == {loop.sender}
    assert published(context, topics.CONTROL_FLIGHT_SETPOINT) == []


def test_a_stale_vcu_holds_tells_decision_and_stays_held_until_a_request() -> None:
    context, loop, inputs = setup()
    for step in range(1, 10):
        cycle(context, loop, inputs, step * 0.02)
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "autonomous"
    frozen = inputs.ground.message  # the bridge died: its last state stays the newest
    step = 10
    while loop.gate.mode == "autonomous":
        inputs.keep(inputs.ground, frozen, inputs.ground.received_s)
        context.clock.advance_to(step * 0.02)
        for slot in (inputs.state, inputs.rc):
            inputs.keep(
                slot, msgspec.structs.replace(slot.message, stamp_s=step * 0.02), step * 0.02
            )
        loop.step(inputs)
        step += 1
    # Raised in the cycle its age reached 0.5 s: the last state was stamped at 0.18 s.
    assert context.clock.now_s() == pytest.approx(0.18 + loop.config.failsafes.vcu_timeout_s)
    assert failsafe_events(context) == [("vcu_timeout", "raised")]
    event = published(context, topics.CONTROL_FAILSAFE)[0]
    assert event.action == "stop" and event.is_latched and event.service == "control"
    (task,) = published(context, topics.DECISION_TASK)
    assert task.action == "abort" and task.reason.startswith("vcu_timeout: VCU status")
    command = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    assert command.source == "hold" and command.brake_fraction == 1.0
    status = published(context, topics.CONTROL_MODE)[-1]
    assert status.failsafes == ["vcu_timeout"] and status.is_failsafe_latched
    # The bridge is back: still held, nothing moves.
    for later in range(step, step + 100):
        cycle(context, loop, inputs, later * 0.02)
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "hold"
    assert published(context, topics.CONTROL_MODE)[-1].failsafes == ["vcu_timeout"]
    inputs.requests.append(
        OperatorModeCommand(stamp_s=0.0, requested_mode="autonomous", operator="test")
    )
    cycle(context, loop, inputs, (step + 100) * 0.02)
    assert failsafe_events(context) == [("vcu_timeout", "raised"), ("vcu_timeout", "cleared")]
    status = published(context, topics.CONTROL_MODE)[-1]
    assert status.mode == "autonomous" and status.failsafes == [] and not status.is_failsafe_latched


def test_a_request_is_refused_while_the_cause_persists() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    inputs.ground.message = None
    inputs.ground.received_s = None
    loop_two = ControlLoop(ControlConfig(), context)  # type: ignore[arg-type]
    for step in range(2, 40):
        cycle(context, loop_two, inputs, step * 0.02)
    inputs.requests.append(
        OperatorModeCommand(stamp_s=0.0, requested_mode="autonomous", operator="test")
    )
    cycle(context, loop_two, inputs, 0.8)
    assert loop_two.gate.mode == "hold"
    assert loop_two.gate.reason.startswith(
        "autonomous refused: failsafe vcu_timeout (VCU status never heard"
    )


def test_a_gap_in_the_loop_latches_a_hold_and_the_limiter_does_not_step() -> None:
    context, loop, inputs = setup()
    for step in range(1, 10):
        cycle(context, loop, inputs, step * 0.02)
    cycle(context, loop, inputs, 3.18)  # frozen for 3 s (SIGSTOP, SIGCONT)
    assert failsafe_events(context) == [("loop_overrun", "raised")]
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "hold"
    for step in range(160, 200):
        cycle(context, loop, inputs, step * 0.02)
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "hold"
    assert published(context, topics.CONTROL_MODE)[-1].failsafes == ["loop_overrun"]


def test_the_status_counts_cycles_late_ones_and_the_longest_gap() -> None:
    context, loop, inputs = setup()
    for step in range(1, 6):
        cycle(context, loop, inputs, step * 0.02)
    cycle(context, loop, inputs, 0.135)  # 35 ms: under two periods, on time still
    cycle(context, loop, inputs, 0.205)  # 70 ms: late
    assert context.counters == {
        "cycles": 7,
        "late_cycles": 1,
        "worst_gap_ms": 70,
        "late_cycles_slow_work": 0,
        "late_cycles_late_wake": 1,
    }


def test_the_rate_limiter_steps_by_at_most_two_periods_after_a_gap() -> None:
    config = msgspec.structs.replace(
        ControlConfig(),
        failsafes=msgspec.structs.replace(ControlConfig().failsafes, loop_overrun_periods=1000.0),
    )
    context = FakeContext()
    loop = ControlLoop(config, context)  # type: ignore[arg-type]
    inputs = Inputs(ControlConfig().gate)
    inputs.trajectory = hybrid_trajectory()
    inputs.keep(inputs.state, state(0.0, x_m=1.0), 0.0)
    inputs.keep(inputs.rc, rc("auto"), 0.0)
    inputs.keep(inputs.ground, ground_state(), 0.0)
    inputs.requests.append(
        OperatorModeCommand(stamp_s=0.0, requested_mode="autonomous", operator="test")
    )
    cycle(context, loop, inputs, 0.02)
    before = published(context, topics.CONTROL_GROUND_COMMAND)[-1].target_speed_m_s
    cycle(context, loop, inputs, 3.02)
    after = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    assert after.source == "autonomous"
    # Ramping after the engage: at most reengage_acceleration_m_s2 over two periods.
    assert after.target_speed_m_s - before <= config.gate.reengage_acceleration_m_s2 * 0.04 + 1e-9


def test_battery_low_on_the_ground_asks_decision_to_return_and_drives_on() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    low = msgspec.structs.replace(inputs.state.message, battery_fraction=0.2)
    inputs.keep(inputs.state, low, 0.04)
    cycle(context, loop, inputs, 0.04)
    assert failsafe_events(context) == [("battery_low", "raised")]
    (task,) = published(context, topics.DECISION_TASK)
    assert task.action == "return" and "battery at 0.20" in task.reason
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "autonomous"
    assert published(context, topics.CONTROL_MODE)[-1].failsafes == ["battery_low"]


def test_battery_critical_in_the_air_lands_now() -> None:
    context, loop, inputs = setup(z_m=8.0, x_m=35.0, y_m=2.5)
    cycle(context, loop, inputs, 0.02)
    critical = msgspec.structs.replace(inputs.state.message, battery_fraction=0.05)
    inputs.keep(inputs.state, critical, 0.04)
    cycle(context, loop, inputs, 0.04)
    assert failsafe_events(context) == [("battery_low", "raised"), ("battery_critical", "raised")]
    assert [task.action for task in published(context, topics.DECISION_TASK)] == ["land", "abort"]
    actions = [command.action for command in published(context, topics.CONTROL_FLIGHT_COMMAND)]
    assert actions[-2:] == ["hold", "land"]
    assert published(context, topics.CONTROL_MODE)[-1].mode == "hold"


def test_battery_low_in_the_air_lands_straight_down_without_a_landing_plan() -> None:
    context, loop, inputs = setup(z_m=8.0, x_m=35.0, y_m=2.5)
    cycle(context, loop, inputs, 0.02)
    low = msgspec.structs.replace(inputs.state.message, battery_fraction=0.2)
    inputs.keep(inputs.state, low, 0.04)
    cycle(context, loop, inputs, 0.04)
    assert [task.action for task in published(context, topics.DECISION_TASK)] == ["land"]
    timeout_s = loop.config.failsafes.land_plan_timeout_s
    step = 3
    while published(context, topics.CONTROL_MODE)[-1].mode == "autonomous":
        cycle(context, loop, inputs, step * 0.02)
        step += 1
    assert context.clock.now_s() == pytest.approx(0.04 + timeout_s)
    actions = [command.action for command in published(context, topics.CONTROL_FLIGHT_COMMAND)]
    assert actions[-2:] == ["hold", "land"]


def test_commanding_motion_without_progress_aborts_and_tells_decision() -> None:
    context, loop, inputs = setup(config=ControlConfig())  # the vehicle stands against a wall
    cycle(context, loop, inputs, 0.02)
    step = 2
    while loop.gate.mode == "autonomous":
        cycle(context, loop, inputs, step * 0.02)
        step += 1
    assert failsafe_events(context) == [("no_progress", "raised")]
    (task,) = published(context, topics.DECISION_TASK)
    assert task.action == "abort" and task.reason.startswith("no_progress: commanding")
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "hold"
    # Commanding motion from the first cycles (the ramp), stuck for exactly the timeout.
    timeout_s = ControlConfig().failsafes.no_progress_timeout_s
    assert timeout_s < context.clock.now_s() < timeout_s + 0.5


def test_a_hold_while_moving_is_a_controlled_stop_then_the_full_brake() -> None:
    context, loop, inputs = setup()
    inputs.requests.clear()
    moving = msgspec.structs.replace(state(0.0), velocity_m_s=(6.0, 0.0, 0.0))
    inputs.keep(inputs.state, moving, 0.0)
    cycle(context, loop, inputs, 0.02)
    command = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    # 5 m/s² in all: the motor's 3 m/s² and a third of the brake's 6 m/s².
    assert command.source == "hold" and command.target_speed_m_s == 0.0
    assert command.brake_fraction == pytest.approx((5.0 - 3.0) / 6.0)
    inputs.keep(inputs.state, state(0.02), 0.02)  # stopped
    cycle(context, loop, inputs, 0.04)
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].brake_fraction == 1.0


def test_manual_steering_follows_the_pilots_right_and_the_brake_stick() -> None:
    context, loop, inputs = setup()
    inputs.requests[:] = [OperatorModeCommand(stamp_s=0.0, requested_mode="manual", operator="t")]
    right = RcInput(
        stamp_s=0.0, throttle=0.0, steering=0.5, brake=0.4, mode_switch="auto", is_signal_ok=True
    )
    inputs.keep(inputs.rc, right, 0.0)
    cycle(context, loop, inputs, 0.02)
    command = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    assert command.source == "manual"
    # Stick right: a clockwise (negative) steering angle, half the vehicle's limit.
    assert command.steering_angle_rad == pytest.approx(-0.5 * VEHICLE.ground.max_steering_rad)
    assert command.brake_fraction == 0.4


def test_a_controller_standing_still_where_the_plan_moves_counts_as_commanding_motion() -> None:
    # The MPC stall found by the fault suite: ~0 m/s at full lock at a leg's start across
    # the heading. The plan's speed just ahead makes the no-progress failsafe judge it.
    executor = Executor(ControlConfig(), VEHICLE)
    executor.set_trajectory(hybrid_trajectory())
    output = executor.step(
        0.0, state(0.0), TransitionInputs(position_m=(0.0, 0.0, 0.0), velocity_m_s=(0.0, 0.0, 0.0))
    )
    assert output.phase == "ground" and output.planned_speed_ahead_m_s > 1.0
    crawl = GroundCommand(stamp_s=0.0, target_speed_m_s=0.001, steering_angle_rad=0.7)
    watch = _watch(output, crawl, None)
    assert watch.is_executing and watch.commanded_speed_m_s == output.planned_speed_ahead_m_s


def test_a_hold_keeps_the_wheels_where_they_were() -> None:
    """Steering at half the pilot's right, then a hold (the RC switch to auto is refused:
    no trajectory): the stop keeps that steering angle, it does not straighten the wheels."""
    context, loop, inputs = setup()
    inputs.requests[:] = [OperatorModeCommand(stamp_s=0.0, requested_mode="manual", operator="t")]
    right = RcInput(
        stamp_s=0.0, throttle=0.3, steering=0.5, brake=0.0, mode_switch="auto", is_signal_ok=True
    )
    inputs.keep(inputs.rc, right, 0.0)
    cycle(context, loop, inputs, 0.02)
    steered = published(context, topics.CONTROL_GROUND_COMMAND)[-1].steering_angle_rad
    assert steered == pytest.approx(-0.5 * VEHICLE.ground.max_steering_rad)
    inputs.requests[:] = [OperatorModeCommand(stamp_s=0.02, requested_mode="hold", operator="t")]
    moving = msgspec.structs.replace(state(0.02), velocity_m_s=(3.0, 0.0, 0.0))
    inputs.keep(inputs.state, moving, 0.02)
    for number in range(2, 6):
        cycle(context, loop, inputs, 0.02 * number)
        command = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
        assert command.source == "hold" and command.target_speed_m_s == 0.0
        assert command.steering_angle_rad == steered


TICK_S = 2.0**-6
"""The cycle period of the hover tests: exact in binary floating point, so that "exactly at
the timeout" is exact (5 s is 320 cycles)."""
HOVER_S = ControlConfig().failsafes.air_hold_land_after_s


def airborne_flight() -> FlightState:
    return msgspec.structs.replace(
        flight(0.0), position_m=(35.0, 2.5, 8.0), is_armed=True, landed_state="in_air"
    )


def in_the_air(config: ControlConfig = STANDING_STILL) -> tuple[FakeContext, ControlLoop, Inputs]:
    """Autonomous over the river, 8 m up on ``hybrid_trajectory``'s flight."""
    context, loop, inputs = setup(z_m=8.0, x_m=35.0, y_m=2.5, config=config)
    inputs.keep(inputs.flight, airborne_flight(), 0.0)
    return context, loop, inputs


def tick(
    context: FakeContext, loop: ControlLoop, inputs: Inputs, now_s: float, kind: str = ""
) -> None:
    """One cycle at ``now_s`` with ``kind``'s fault: the state frozen (state_invalid), or
    drifting sideways at 16 m/s (tracking_error); every other input heard again."""
    context.clock.advance_to(now_s)
    for slot in (inputs.state, inputs.ground, inputs.flight, inputs.rc):
        if slot.message is None or (kind == "state_invalid" and slot is inputs.state):
            continue
        message = msgspec.structs.replace(slot.message, stamp_s=now_s)
        if kind == "tracking_error" and slot is inputs.state:
            x_m, y_m, z_m = message.position_m
            message = msgspec.structs.replace(message, position_m=(x_m, y_m + 0.25, z_m))
        inputs.keep(slot, message, now_s)
    loop.step(inputs)


def until_raised(context: FakeContext, loop: ControlLoop, inputs: Inputs, kind: str) -> float:
    """Cycle with ``kind``'s fault until it is raised (a loop overrun: a 1 s gap at the 10th
    cycle); when it was (s)."""
    step = 1
    while (kind, "raised") not in failsafe_events(context):
        assert step < 2000, f"{kind} never raised"
        gap = 64 if kind == "loop_overrun" and step >= 10 else 0
        now_s = (step + gap) * TICK_S
        tick(context, loop, inputs, now_s, kind)
        step += 1
    return now_s


def land_tasks(context: FakeContext) -> list[Any]:
    return [task for task in published(context, topics.DECISION_TASK) if task.action == "land"]


def flight_actions(context: FakeContext) -> list[str]:
    return [command.action for command in published(context, topics.CONTROL_FLIGHT_COMMAND)]


def hover(
    context: FakeContext,
    loop: ControlLoop,
    inputs: Inputs,
    from_s: float,
    to_s: float,
    kind: str = "",
) -> None:
    """Cycle every ``TICK_S`` after ``from_s`` up to ``to_s`` (s), both multiples of it."""
    for step in range(round(from_s / TICK_S) + 1, round(to_s / TICK_S) + 1):
        tick(context, loop, inputs, step * TICK_S, kind)


@pytest.mark.parametrize("kind", ["no_progress", "tracking_error", "loop_overrun", "state_invalid"])
def test_a_holding_failsafe_in_the_air_hovers_then_asks_for_a_landing_at_the_timeout(
    kind: str,
) -> None:
    """Each holding failsafe in the air: hover (FlightCommand hold), and still latched after
    exactly ``air_hold_land_after_s`` a land request to decision, as battery low's. The
    state back before then (state_invalid's cause gone) can be planned from."""
    context, loop, inputs = in_the_air(ControlConfig() if kind == "no_progress" else STANDING_STILL)
    raised_s = until_raised(context, loop, inputs, kind)
    assert loop.gate.mode == "hold" and flight_actions(context)[-1] == "hold"
    assert [task.action for task in published(context, topics.DECISION_TASK)][-1] == "abort"
    hover(context, loop, inputs, raised_s, raised_s + HOVER_S - TICK_S)
    assert land_tasks(context) == [] and loop.gate.mode == "hold"
    hover(context, loop, inputs, raised_s + HOVER_S - TICK_S, raised_s + HOVER_S)
    (task,) = land_tasks(context)
    assert task.failsafe == kind and task.stamp_s == raised_s + HOVER_S
    assert task.reason == f"{kind} latched after {HOVER_S} s of hover: landing"
    assert "land" not in flight_actions(context)  # no straight down while a plan may come
    modes = published(context, topics.CONTROL_MODE)
    assert modes[-1].mode == "hold" and modes[-1].is_failsafe_latched


def landing_plan() -> Trajectory:
    """Decision's landing plan from where the vehicle hovers: straight down, 1 m/s."""
    samples = [
        TrajectorySample(
            t_s=float(second),
            position_m=(35.0, 2.5, 8.0 - second),
            velocity_m_s=(0.0, 0.0, -1.0 if second < 8 else 0.0),
            yaw_rad=0.0,
            mode="fly",
        )
        for second in range(9)
    ]
    return Trajectory(plan_id="mission.landing", samples=samples, stamp_s=0.0)


def test_the_landing_plan_is_flown_latched_and_holds_on_the_ground() -> None:
    context, loop, inputs = in_the_air()
    raised_s = until_raised(context, loop, inputs, "loop_overrun")
    hover(context, loop, inputs, raised_s, raised_s + HOVER_S)
    assert len(land_tasks(context)) == 1
    inputs.trajectory = landing_plan()  # decision's answer, confirmed
    before = len(flight_actions(context))
    now_s = raised_s + HOVER_S + TICK_S
    tick(context, loop, inputs, now_s)
    status = published(context, topics.CONTROL_MODE)[-1]
    assert status.mode == "autonomous" and status.is_failsafe_latched
    assert status.reason.startswith("failsafe landing: loop_overrun latched after 5.0 s")
    assert status.failsafes == ["loop_overrun"]
    # The bridge commands again (GUIDED); over the landing point already: LAND at once.
    assert flight_actions(context)[before:] == ["guided", "land"]
    assert published(context, topics.CONTROL_FLIGHT_COMMAND)[-1].source == "autonomous"
    # The autopilot descends (at 9.6 m/s, to be quick), lands and disarms.
    z_m = 8.0
    while z_m > 0.0:
        z_m = max(0.0, z_m - 0.15)
        inputs.keep(inputs.state, state(now_s, x_m=35.0, y_m=2.5, z_m=z_m), now_s)
        now_s += TICK_S
        tick(context, loop, inputs, now_s)
        assert loop.gate.is_failsafe_landing  # down, but still landing (disarm, drive)
    landed = msgspec.structs.replace(airborne_flight(), landed_state="on_ground", is_armed=False)
    inputs.keep(inputs.flight, landed, now_s)
    for _ in range(5):
        now_s += TICK_S
        tick(context, loop, inputs, now_s)
    status = published(context, topics.CONTROL_MODE)[-1]
    assert status.mode == "hold" and status.is_failsafe_latched
    assert status.reason == "failsafe: loop_overrun: landed by the failsafe landing"
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "hold"
    assert not loop.gate.is_failsafe_landing


def test_a_motor_fault_in_the_air_hovers_then_flies_the_landing_plan_while_it_persists() -> None:
    """An ESC over its temperature limit stays hot: its cause persists through the hover and
    does not stop the failsafe landing (``LANDING_KINDS``), which is its remedy."""
    context, loop, inputs = in_the_air()
    inputs.keep(inputs.actuators, actuators(0.0, hot_motor=3), 0.0)
    raised_s = until_raised(context, loop, inputs, "motor_fault")
    # Seen from the first cycle (1/64 s), raised once 0.2 s have passed: 13 cycles later.
    assert raised_s == 14 * TICK_S
    assert loop.gate.mode == "hold" and flight_actions(context)[-1] == "hold"
    hover(context, loop, inputs, raised_s, raised_s + HOVER_S)
    (task,) = land_tasks(context)
    assert task.failsafe == "motor_fault" and task.stamp_s == raised_s + HOVER_S
    inputs.trajectory = landing_plan()
    tick(context, loop, inputs, raised_s + HOVER_S + TICK_S)
    status = published(context, topics.CONTROL_MODE)[-1]
    assert status.mode == "autonomous" and status.is_failsafe_latched
    assert status.reason.startswith("failsafe landing: motor_fault latched after 5.0 s")
    assert flight_actions(context)[-2:] == ["guided", "land"]
    assert loop.monitor.raised["motor_fault"].is_cause_present


@pytest.mark.parametrize("operator", ["takeover", "reengage"])
def test_a_takeover_or_a_reengage_during_the_hover_cancels_the_landing(operator: str) -> None:
    context, loop, inputs = in_the_air()
    raised_s = until_raised(context, loop, inputs, "loop_overrun")
    hover(context, loop, inputs, raised_s, raised_s + 1.0)
    if operator == "takeover":
        inputs.keep(inputs.rc, rc("manual"), raised_s + 1.0)
    else:
        inputs.requests.append(
            OperatorModeCommand(stamp_s=0.0, requested_mode="autonomous", operator="test")
        )
    hover(context, loop, inputs, raised_s + 1.0, raised_s + 3 * HOVER_S)
    assert loop.gate.mode == ("manual" if operator == "takeover" else "autonomous")
    assert land_tasks(context) == [] and "land" not in flight_actions(context)


def test_a_state_invalid_that_persists_lands_straight_down_on_the_flight_controller() -> None:
    context, loop, inputs = in_the_air()
    raised_s = until_raised(context, loop, inputs, "state_invalid")
    hover(context, loop, inputs, raised_s, raised_s + HOVER_S - TICK_S, "state_invalid")
    assert "land" not in flight_actions(context)
    hover(context, loop, inputs, raised_s + HOVER_S - TICK_S, raised_s + HOVER_S, "state_invalid")
    command = published(context, topics.CONTROL_FLIGHT_COMMAND)[-1]
    assert command.action == "land" and command.stamp_s == raised_s + HOVER_S
    assert land_tasks(context) == []  # nobody knows where the vehicle is: no plan
    assert published(context, topics.CONTROL_MODE)[-1].is_failsafe_latched


def test_no_landing_plan_in_time_lands_straight_down() -> None:
    context, loop, inputs = in_the_air()
    raised_s = until_raised(context, loop, inputs, "loop_overrun")
    asked_s = raised_s + HOVER_S
    timeout_s = loop.config.failsafes.land_plan_timeout_s
    hover(context, loop, inputs, raised_s, asked_s + timeout_s - TICK_S)
    assert "land" not in flight_actions(context)
    hover(context, loop, inputs, asked_s + timeout_s - TICK_S, asked_s + timeout_s)
    command = published(context, topics.CONTROL_FLIGHT_COMMAND)[-1]
    assert command.action == "land" and command.stamp_s == asked_s + timeout_s
    # Once straight down, a late plan is not flown: the gate stays in its latched hold.
    inputs.trajectory = landing_plan()
    hover(context, loop, inputs, asked_s + timeout_s, asked_s + timeout_s + 1.0)
    assert loop.gate.mode == "hold" and flight_actions(context).count("land") == 1


def test_a_refused_landing_plan_lands_straight_down() -> None:
    context, loop, inputs = in_the_air()
    raised_s = until_raised(context, loop, inputs, "loop_overrun")
    hover(context, loop, inputs, raised_s, raised_s + HOVER_S)
    far = landing_plan()
    far = msgspec.structs.replace(
        far,
        samples=[
            msgspec.structs.replace(sample, position_m=(55.0, 2.5, sample.position_m[2]))
            for sample in far.samples
        ],
    )
    inputs.trajectory = far  # starts 20 m away: the gate refuses it as it would a re-engage
    tick(context, loop, inputs, raised_s + HOVER_S + TICK_S)
    assert loop.gate.mode == "hold" and flight_actions(context)[-1] == "land"
    assert loop.gate.reason.startswith("failsafe landing refused: trajectory does not start")


@pytest.mark.parametrize("kind", ["no_progress", "loop_overrun", "state_invalid"])
def test_on_the_ground_a_holding_failsafe_only_holds(kind: str) -> None:
    context, loop, inputs = setup(
        config=ControlConfig() if kind == "no_progress" else STANDING_STILL
    )
    raised_s = until_raised(context, loop, inputs, kind)
    hover(context, loop, inputs, raised_s, raised_s + 3 * HOVER_S, kind)
    assert loop.gate.mode == "hold"
    assert land_tasks(context) == [] and "land" not in flight_actions(context)
    assert published(context, topics.CONTROL_GROUND_COMMAND)[-1].source == "hold"
