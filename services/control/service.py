"""Control's bus shell: inputs into the mode gate and execution, commands out at 50 Hz.

Callbacks (zenoh threads) only store the latest message with its receive time on control's
clock; the rate loop does everything else, so the gate and execution run on one thread.
Commits from ``decision/trajectory`` go through a checker thread first: it asks decision
(``decision/committed``) whether it stands behind each one, and only a confirmed commit
becomes the trajectory the loop follows (``authority``); the others are counted
(``trajectories_ignored`` in the status counters) and logged.

Every actuation command goes out stamped (``CommandPublisher``) with control's ``sender``
id, drawn at random at start (so a restarted control is a new sender, and the bridges let
it take over only once the old one's ownership has timed out), a ``sequence`` per topic and
the mode it was issued in (``source``): the bridges obey only their owner, in sequence.
"""

from __future__ import annotations

import queue
import secrets
import threading
from dataclasses import dataclass
from typing import Any, TypeVar

import msgspec

from runtime.bus import Publisher, QueryFailed
from runtime.service import ServiceContext
from schemas import topics
from schemas.planning import CommitQuery, CommittedTrajectory, Progress, TaskCommand, Trajectory
from schemas.vehicle import (
    CommandMode,
    FlightAction,
    FlightCommand,
    FlightSetpoint,
    FlightState,
    GroundCommand,
    GroundState,
    ModeStatus,
    OperatorModeCommand,
    RcInput,
    VehicleState,
)
from services.control.authority import MissionAuthority
from services.control.config import ControlConfig
from services.control.execution import ExecutionOutput, Executor
from services.control.mode_gate import (
    AirSetpointShaper,
    GateDecision,
    GateInputs,
    GroundCommandShaper,
    ModeGate,
    route,
)
from services.control.transitions import TransitionInputs

PROGRESS_PERIOD_S = 0.5
MODE_PERIOD_S = 0.1
PHASES = {"idle": "idle", "finished": "idle", "aborted": "hold"}
"""Execution phases that ModeStatus names differently (the rest map to themselves)."""


Command = TypeVar("Command", GroundCommand, FlightSetpoint, FlightCommand)


class CommandPublisher:
    """Publishes control's commands on one topic, stamped with ``sender``, the next sequence
    number (from 1) and the mode they were issued in."""

    def __init__(self, publisher: Publisher, sender: str) -> None:
        self._publisher = publisher
        self._sender = sender
        self._sequence = 0

    def put(self, command: Command, mode: CommandMode) -> None:
        """Stamp ``command`` and publish it."""
        self._sequence += 1
        self._publisher.put(
            msgspec.structs.replace(
                command, sender=self._sender, sequence=self._sequence, source=mode
            )
        )


@dataclass
class Latest:
    """The last message of one input and when it arrived (control's clock, s)."""

    message: Any = None
    received_s: float | None = None


class Inputs:
    """Thread-safe store of the latest inputs and the queue of operator requests.

    ``trajectory`` is the trajectory of the active mission's accepted commit (None: none,
    or the mission ended); ``authority`` decides which commits are accepted.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.state = Latest()
        self.ground = Latest()
        self.flight = Latest()
        self.rc = Latest()
        self.trajectory: Trajectory | None = None
        self.requests: list[OperatorModeCommand] = []
        self.authority = MissionAuthority()

    def keep(self, slot: Latest, message: Any, now_s: float) -> None:
        with self.lock:
            slot.message, slot.received_s = message, now_s

    def end_mission(self) -> None:
        """The active mission ended (terminate): its trajectory is no longer followed."""
        with self.lock:
            self.authority.end()
            self.trajectory = None


def main(context: ServiceContext[ControlConfig]) -> None:
    """Wire the gate and execution to the bus and run them at ``ground_rate_hz``."""
    config = context.config
    bus, clock, log = context.bus, context.clock, context.log
    inputs = Inputs()
    state_topic = (
        topics.SIM_TRUTH if config.state_source == "simulation_truth" else topics.PERCEPTION_STATE
    )

    commits: queue.Queue[tuple[CommittedTrajectory, int]] = queue.Queue()

    def on_commit(commit: CommittedTrajectory) -> None:
        with inputs.lock:
            generation = inputs.authority.generation
        commits.put((commit, generation))

    def on_task(command: TaskCommand) -> None:
        if command.action == "terminate":
            inputs.end_mission()

    def check_commits() -> None:
        while not context.stop_event.is_set():
            try:
                commit, generation = commits.get(timeout=0.2)
            except queue.Empty:
                continue
            check_commit(commit, generation)

    def check_commit(commit: CommittedTrajectory, generation: int) -> None:
        confirmed: CommittedTrajectory | None = None
        refusal = ""
        try:
            confirmed = bus.request(
                topics.DECISION_COMMITTED,
                CommitQuery(mission_id=commit.mission_id, leg_index=commit.leg_index),
                config.commit_check_timeout_s,
            )
        except QueryFailed as failure:
            refusal = f"{failure.code}: {failure.detail}"
        with inputs.lock:
            verdict = inputs.authority.consider(commit, confirmed, refusal, generation)
            if verdict.is_accepted:
                inputs.trajectory = commit.trajectory
        about = {
            "mission_id": commit.mission_id,
            "leg_index": commit.leg_index,
            "plan_id": commit.trajectory.plan_id,
            "reason": verdict.reason,
        }
        if verdict.is_accepted:
            log.info("trajectory committed", **about)
        else:
            bus.count("trajectories_ignored")
            log.warning("trajectory ignored", **about)

    def on_request(command: OperatorModeCommand) -> None:
        with inputs.lock:
            inputs.requests.append(command)

    bus.subscribe(state_topic, lambda m: inputs.keep(inputs.state, m, clock.now_s()))
    bus.subscribe(
        topics.BRIDGE_GROUND_STATE, lambda m: inputs.keep(inputs.ground, m, clock.now_s())
    )
    bus.subscribe(
        topics.BRIDGE_FLIGHT_STATE, lambda m: inputs.keep(inputs.flight, m, clock.now_s())
    )
    bus.subscribe(topics.RC_INPUT, lambda m: inputs.keep(inputs.rc, m, clock.now_s()))
    bus.subscribe(topics.DECISION_TRAJECTORY, on_commit)
    bus.subscribe(topics.DECISION_TASK, on_task)
    bus.subscribe(topics.CONTROL_MODE_REQUEST, on_request)
    bus.count("trajectories_ignored", 0)  # in the status from the start: zero is news too

    checker = threading.Thread(target=check_commits, name="commit-check", daemon=True)
    checker.start()
    loop = ControlLoop(config, context)
    log.info("control up", state_topic=state_topic.key(config.vehicle_id), sender=loop.sender)
    context.rate_loop(config.ground_rate_hz, lambda: loop.step(inputs))
    checker.join(timeout=config.commit_check_timeout_s + 1.0)


class ControlLoop:
    """One cycle: gate decision, the active source's commands, status and progress."""

    def __init__(self, config: ControlConfig, context: ServiceContext[ControlConfig]) -> None:
        self.config = config
        self.context = context
        bus = context.bus
        self.sender = f"control-{secrets.token_hex(8)}"
        self.ground_publisher = CommandPublisher(
            bus.publisher(topics.CONTROL_GROUND_COMMAND), self.sender
        )
        self.setpoint_publisher = CommandPublisher(
            bus.publisher(topics.CONTROL_FLIGHT_SETPOINT), self.sender
        )
        self.command_publisher = CommandPublisher(
            bus.publisher(topics.CONTROL_FLIGHT_COMMAND), self.sender
        )
        self.mode_publisher = bus.publisher(topics.CONTROL_MODE)
        self.progress_publisher = bus.publisher(topics.CONTROL_PROGRESS)
        self.task_publisher = bus.publisher(topics.DECISION_TASK)
        self.gate = ModeGate(config.gate)
        self.vehicle = context.vehicle
        self.executor = Executor(config, context.vehicle)
        self.ground_shaper = GroundCommandShaper(context.vehicle, config.gate)
        self.air_shaper = AirSetpointShaper(config.gate)
        self.trajectory: Trajectory | None = None
        self.previous_s: float | None = None
        self.next_progress_s = 0.0
        self.next_mode_s = 0.0
        self.next_setpoint_s = 0.0
        self.command_id = 1_000_000  # apart from execution's own command ids
        self.phase = "idle"

    def step(self, inputs: Inputs) -> None:
        """Run one control cycle on the latest inputs; an internal error fails to hold."""
        try:
            self._step(inputs)
        except Exception as error:
            self.context.log.error("control cycle failed: holding", exc_info=True)
            self.gate.latch_failsafe(f"internal error: {type(error).__name__}: {error}"[:500])
            now_s = self.context.clock.now_s()
            with inputs.lock:
                state: VehicleState | None = inputs.state.message
            is_airborne = bool(state and state.is_airborne)
            self.ground_publisher.put(self._standstill(now_s, "hold", is_airborne), "hold")
            self._send("hold", "hold", now_s)
            self.context.set_status("fault", f"internal error: {error}"[:200])

    def _step(self, inputs: Inputs) -> None:
        now_s = self.context.clock.now_s()
        dt_s = 0.0 if self.previous_s is None else now_s - self.previous_s
        self.previous_s = now_s
        with inputs.lock:
            state: VehicleState | None = inputs.state.message
            state_received_s = inputs.state.received_s
            ground: GroundState | None = inputs.ground.message
            flight: FlightState | None = inputs.flight.message
            rc: RcInput | None = inputs.rc.message
            rc_received_s = inputs.rc.received_s
            trajectory = inputs.trajectory
            active = inputs.authority.active
            requests, inputs.requests = inputs.requests, []
        if trajectory is None and self.trajectory is not None:
            self.trajectory = None
            self.executor.clear_trajectory()
            self.context.log.info("trajectory dropped: the mission ended")
        if trajectory is not None and trajectory is not self.trajectory:
            # A re-sent copy of the current trajectory must not restart its execution.
            is_new = trajectory != self.trajectory
            self.trajectory = trajectory
            if is_new:
                self._take_trajectory(trajectory)
        for request in requests:
            self.gate.request(request)
        gate_inputs = GateInputs(
            state_received_s=state_received_s,
            rc=rc,
            rc_received_s=rc_received_s,
            trajectory_end_s=self.executor.trajectory_end_s,
            trajectory_offset_m=self.executor.offset_m(state) if state is not None else None,
            is_flight_controller_manual=bool(flight and flight.is_manual_takeover),
        )
        decision = self.gate.step(now_s, gate_inputs)
        if decision.is_changed:
            self._on_mode_change(decision, state, now_s)
        output: ExecutionOutput | None = None
        if decision.mode == "autonomous" and state is not None:
            output = self.executor.step(now_s, state, transition_inputs(state, ground, flight))
            if output.phase == "aborted":
                self.gate.latch_failsafe(output.abort_reason or "execution aborted")
                decision = self.gate.step(now_s, gate_inputs)
                self._on_mode_change(decision, state, now_s)
                output = None
        if decision.terminate_task is not None:
            self.task_publisher.put(decision.terminate_task)
            inputs.end_mission()
        is_airborne = bool(state and state.is_airborne)
        commands = route(
            decision,
            {
                "autonomous": lambda: self._autonomous(output, now_s, dt_s, decision),
                "manual": lambda: self._manual(rc, is_airborne, now_s),
                "hold": lambda: self._hold(is_airborne, now_s),
            },
        )
        ground_command, setpoint = commands
        if ground_command is not None:
            self.ground_publisher.put(ground_command, decision.mode)
        if setpoint is not None and now_s >= self.next_setpoint_s:
            self.next_setpoint_s = now_s + 1.0 / self.config.air_tracking.rate_hz
            self.setpoint_publisher.put(setpoint, decision.mode)
        if output is not None:
            self._publish_execution(output, now_s)
        self.phase = "hold" if decision.mode == "hold" else self._phase_name(output)
        if decision.is_changed or now_s >= self.next_mode_s:
            self.next_mode_s = now_s + MODE_PERIOD_S
            self.mode_publisher.put(
                ModeStatus(
                    stamp_s=now_s,
                    mode=decision.mode,
                    phase=self.phase,  # type: ignore[arg-type]
                    reason=decision.reason[:4000],
                    is_failsafe_latched=decision.is_failsafe_latched,
                )
            )
        following = (
            f"following mission {active.mission_id} leg {active.leg_index}"
            if active is not None
            else "no committed trajectory"
        )
        self.context.set_status(
            "degraded" if decision.is_failsafe_latched else "ok",
            f"{decision.reason[:200]}; {following}",
        )

    def _phase_name(self, output: ExecutionOutput | None) -> str:
        if output is None:
            return "idle"
        return PHASES.get(output.phase, output.phase)

    def _take_trajectory(self, trajectory: Trajectory) -> None:
        try:
            self.executor.set_trajectory(trajectory)
        except ValueError as error:
            self.context.log.warning(
                "trajectory refused", plan_id=trajectory.plan_id, error=str(error)
            )
            return
        self.context.log.info(
            "trajectory", plan_id=trajectory.plan_id, samples=len(trajectory.samples)
        )

    def _on_mode_change(
        self, decision: GateDecision, state: VehicleState | None, now_s: float
    ) -> None:
        self.context.log.info("mode", mode=decision.mode, reason=decision.reason)
        if decision.mode == "autonomous" and state is not None:
            self.executor.engage(state)
            self.air_shaper.reset(state.position_m)
            if state.is_airborne:
                # Back from a pilot takeover in the air: the bridge commands again after GUIDED.
                self._send("guided", decision.mode, now_s)
            return
        self.executor.disengage()
        # Manual: the pilot flies the flight controller directly; hold: it holds. On the
        # ground too: either cancels a take-off's arm the bridge may still be working on.
        self._send("release" if decision.mode == "manual" else "hold", decision.mode, now_s)

    def _send(self, action: FlightAction, mode: CommandMode, now_s: float) -> None:
        self.command_id += 1
        self.command_publisher.put(
            FlightCommand(
                stamp_s=now_s,
                action=action,
                command_id=self.command_id,
                deadline_s=now_s + self.config.gate.mode_command_deadline_s,
            ),
            mode,
        )

    def _autonomous(
        self, output: ExecutionOutput | None, now_s: float, dt_s: float, decision: GateDecision
    ) -> tuple[GroundCommand | None, FlightSetpoint | None]:
        if output is None:
            return self._standstill(now_s, "autonomous", is_airborne=False), None
        ground = output.ground
        if ground is None:
            # In the air the wheels stay parked; the VCU bridge still needs fresh commands.
            ground = self._standstill(now_s, "autonomous", is_airborne=True)
        else:
            ground = self.ground_shaper.shape(ground, dt_s, decision.is_ramping)
        setpoint = output.setpoint
        if setpoint is not None:
            setpoint = self.air_shaper.shape(setpoint, dt_s, decision.is_ramping)
        if output.flight_command is not None:
            self.command_publisher.put(output.flight_command, decision.mode)
        return ground, setpoint

    def _manual(
        self, rc: RcInput | None, is_airborne: bool, now_s: float
    ) -> tuple[GroundCommand | None, FlightSetpoint | None]:
        if rc is None or is_airborne:
            return self._standstill(now_s, "manual", is_airborne), None
        limits = self.vehicle.ground
        speed = rc.throttle * self.config.gate.manual_full_throttle_speed_m_s
        command = GroundCommand(
            stamp_s=now_s,
            target_speed_m_s=min(speed, limits.max_speed_m_s),
            steering_angle_rad=rc.steering * limits.max_steering_rad,
            source="manual",
        )
        return self.ground_shaper.shape(command, 0.0, False), None

    def _hold(
        self, is_airborne: bool, now_s: float
    ) -> tuple[GroundCommand | None, FlightSetpoint | None]:
        command = self._standstill(now_s, "hold", is_airborne)
        return self.ground_shaper.shape(command, 0.0, False), None

    def _standstill(self, now_s: float, source: str, is_airborne: bool) -> GroundCommand:
        return GroundCommand(
            stamp_s=now_s,
            target_speed_m_s=0.0,
            steering_angle_rad=0.0,
            gear="park" if is_airborne else "drive",
            is_drive_enabled=not is_airborne,
            brake_fraction=1.0,
            source=source,  # type: ignore[arg-type]
        )

    def _publish_execution(self, output: ExecutionOutput, now_s: float) -> None:
        if output.replan is not None:
            self.context.log.warning("re-plan requested", reason=output.replan.reason)
            self.task_publisher.put(output.replan)
        progress: Progress | None = output.progress
        if progress is not None and now_s >= self.next_progress_s:
            self.next_progress_s = now_s + PROGRESS_PERIOD_S
            self.progress_publisher.put(progress)
        if output.phase != self.phase:
            self.context.log.info("phase", phase=output.phase, detail=output.detail)


def transition_inputs(
    state: VehicleState, ground: GroundState | None, flight: FlightState | None
) -> TransitionInputs:
    """What the transitions watch: the state, and the bridges' reports where there are any."""
    return TransitionInputs(
        position_m=state.position_m,
        velocity_m_s=state.velocity_m_s,
        gear=ground.gear if ground is not None else None,
        is_drive_enabled=ground.is_drive_enabled if ground is not None else None,
        flight_mode=flight.flight_mode if flight is not None else None,
        is_armed=flight.is_armed if flight is not None else None,
        landed_state=flight.landed_state if flight is not None else None,
    )
