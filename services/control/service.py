"""Control's bus shell: inputs into the mode gate and execution, commands out at 50 Hz.

Callbacks (zenoh threads) only store the latest message with its receive time on control's
clock; the rate loop does everything else, so the gate and execution run on one thread.
Commits from ``decision/trajectory`` go through a checker thread first: it asks decision
(``decision/committed``) whether it stands behind each one, and only a confirmed commit
becomes the trajectory the loop follows (``authority``); the others are counted
(``trajectories_ignored`` in the status counters) and logged.

In manual in the air the sticks go to the FCS bridge (``control/flight_sticks``, every
cycle), which flies them in the flight controller's pilot mode; the flight switch's edges
take off and land (``manual_flight``). The kill switch sends FlightCommand ``kill`` at once.

Every actuation command goes out stamped (``CommandPublisher``) with control's ``sender``
id, drawn at random at start (so a restarted control is a new sender, and the bridges let
it take over only once the old one's ownership has timed out), a ``sequence`` per topic and
the mode it was issued in (``source``): the bridges obey only their owner, in sequence.
The same rule guards ``rc_gateway/input`` the other way: control obeys one RC gateway
instance, in sequence and fresh (``Inputs.take_rc``); the rest are counted
(``rc_inputs_<drop>`` in the status counters) and logged once per episode.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal, TypeVar

import msgspec
import numpy as np

from runtime.bus import Publisher, QueryFailed
from runtime.command_authority import (
    AuthoritySettings,
    CommandAuthority,
    SequencedPublisher,
    Verdict,
    log_verdict,
    new_sender_id,
)
from runtime.service import ServiceContext
from schemas import topics
from schemas.planning import (
    CommitQuery,
    CommittedTrajectory,
    MissionStatus,
    Progress,
    TaskCommand,
    Trajectory,
)
from schemas.vehicle import (
    ActuatorHealth,
    CommandMode,
    FailsafeEvent,
    FailsafeKind,
    FlightAction,
    FlightCommand,
    FlightSetpoint,
    FlightState,
    FlightSticks,
    GroundCommand,
    GroundState,
    ModeStatus,
    OperatorModeCommand,
    RcInput,
    VehicleState,
)
from services.control.authority import MissionAuthority
from services.control.authority import Verdict as CommitVerdict
from services.control.config import ControlConfig, FailsafeSettings, GateSettings
from services.control.cycle_timing import CycleTiming, LateCycle
from services.control.execution import ExecutionOutput, Executor, signed_speed, standstill
from services.control.failsafes import FailsafeInputs, FailsafeMonitor
from services.control.manual_flight import (
    FlightSwitch,
    FlightSwitchEdge,
    ManualFlight,
    ManualOutput,
    flight_sticks,
)
from services.control.mode_gate import (
    AirSetpointShaper,
    GateDecision,
    GateInputs,
    GroundCommandShaper,
    ModeGate,
    route,
)
from services.control.resume import Resume
from services.control.transitions import TransitionInputs

PROGRESS_PERIOD_S = 0.5
MODE_PERIOD_S = 0.1
MAX_SHAPING_PERIODS = 2.0
"""The rate limiters step by at most this many loop periods, however long the cycle was."""
RC_DROP_COUNTERS = ("rc_inputs_foreign", "rc_inputs_out_of_sequence", "rc_inputs_stale")
"""The ``RcInput`` drops control counts (never "overridden": an RcInput is not a stop)."""
StateFeedName = Literal["vehicle_state", "ground_state", "flight_state", "actuator_health"]
STATE_FEEDS: dict[StateFeedName, str] = {
    "vehicle_state": "vehicle state",
    "ground_state": "ground state",
    "flight_state": "flight state",
    "actuator_health": "actuator report",
}
"""The state feeds control acts on (their counters' prefix), and what a log line calls one."""
STATE_DROPS = ("foreign", "out_of_sequence")
"""The drops of a state feed (its age is the failsafes' to judge, and a state is no stop)."""
PHASES = {"idle": "idle", "finished": "idle", "aborted": "hold"}
"""Execution phases that ModeStatus names differently (the rest map to themselves)."""


Command = TypeVar("Command", GroundCommand, FlightSetpoint, FlightCommand, FlightSticks)


LATE_PERIODS = 2.0
"""A cycle later than this many periods after the previous one missed its deadline."""


class CommandPublisher:
    """Publishes control's commands on one topic, stamped with ``sender``, the next sequence
    number (from 1) and the mode they were issued in."""

    def __init__(self, publisher: Publisher, sender: str) -> None:
        self._sequenced = SequencedPublisher(publisher, sender)

    def put(self, command: Command, mode: CommandMode) -> None:
        """Stamp ``command`` and publish it."""
        self._sequenced.put(msgspec.structs.replace(command, source=mode))


@dataclass
class Latest:
    """The last message of one input and when it arrived (control's clock, s)."""

    message: Any = None
    received_s: float | None = None


@dataclass(frozen=True)
class Watch:
    """What the failsafe monitor watches of execution, from the previous cycle: whether it
    tracked (ground or air phase), its distance to go (m), tracking error (m) and the speed
    commanded (m/s), or the plan's just ahead when that is higher (a controller standing
    still where the plan moves is stuck too)."""

    is_executing: bool = False
    remaining_m: float | None = None
    tracking_error_m: float | None = None
    commanded_speed_m_s: float = 0.0


def _watch(
    output: ExecutionOutput | None,
    ground: GroundCommand | None,
    setpoint: FlightSetpoint | None,
) -> Watch:
    if output is None or output.phase not in ("ground", "air"):
        return Watch()
    if output.phase == "ground":
        speed = abs(ground.target_speed_m_s) if ground is not None else 0.0
    else:
        speed = float(np.linalg.norm(setpoint.velocity_m_s)) if setpoint is not None else 0.0
    return Watch(
        is_executing=True,
        remaining_m=output.progress.distance_to_go_m if output.progress is not None else None,
        tracking_error_m=output.tracking_error_m,
        commanded_speed_m_s=max(speed, output.planned_speed_ahead_m_s),
    )


@dataclass(frozen=True)
class HoverLanding:
    """A landing due after a hover: at ``due_s`` (control's clock, s), for the failsafe
    ``kind`` that started the hover."""

    due_s: float
    kind: FailsafeKind


BLIND_KINDS: tuple[FailsafeKind, ...] = ("state_invalid", "flight_controller_loss")
"""Failsafes whose cause rules out a planned landing: without a valid state neither decision
nor control knows where the vehicle is, and without the flight controller no setpoint
reaches it. The flight controller's own LAND (its own estimate) is all there is then."""


class Inputs:
    """Thread-safe store of the latest inputs and the queue of operator requests.

    ``trajectory`` is the trajectory of the active mission's accepted commit (None: none,
    or the mission ended), and ``trajectory_epoch_s`` when its time 0 is on control's clock
    (s): when its commit arrived, less the planning time between the trajectory's stamp and
    the commit's (both decision's clock, which need not be control's); ``authority``
    decides which commits are accepted, ``rc_authority`` which ``RcInput`` messages
    (``take_rc``), and ``state_authorities`` which states of each feed (``take_state``).
    """

    def __init__(self, gate: GateSettings, failsafes: FailsafeSettings | None = None) -> None:
        """``failsafes``: the feeds' timeouts (None: the defaults)."""
        failsafes = failsafes or FailsafeSettings()
        self.lock = threading.Lock()
        self.state = Latest()
        self.ground = Latest()
        self.flight = Latest()
        self.actuators = Latest()
        self.rc = Latest()
        self.gcs = Latest()
        self.trajectory: Trajectory | None = None
        self.trajectory_epoch_s = 0.0
        self.requests: list[OperatorModeCommand] = []
        self.authority = MissionAuthority()
        # One gateway instance: the first taken, kept while it is heard within the RC
        # timeout; after that silence (RC loss already) a restarted gateway is taken. No
        # commander announces itself, and an RcInput is never a stop: no holds-first rule.
        self.rc_authority = CommandAuthority(
            AuthoritySettings(
                ownership_timeout_s=gate.rc_timeout_s,
                max_age_s=gate.rc_max_age_s,
                hold_priority_s=0.0,
            )
        )
        # One publisher per state feed (perception or the simulator, a bridge), in sequence:
        # a stranger's states, and replays of the publisher's own, are dropped. Another
        # sender is taken once the publisher has been silent for ``feed_owner_timeout_s``
        # (its failsafe raised long before): a restarted publisher is a new sender. Their
        # age is the failsafes' to judge (by the sender's clock, drift allowed).
        self.state_slots: dict[StateFeedName, Latest] = {
            "vehicle_state": self.state,
            "ground_state": self.ground,
            "flight_state": self.flight,
            "actuator_health": self.actuators,
        }
        owner = AuthoritySettings(
            ownership_timeout_s=failsafes.feed_owner_timeout_s, max_age_s=None, hold_priority_s=0.0
        )
        self.state_authorities = {feed: CommandAuthority(owner, "state") for feed in STATE_FEEDS}

    def take_state(
        self,
        feed: StateFeedName,
        message: VehicleState | GroundState | FlightState | ActuatorHealth,
        now_s: float,
    ) -> Verdict:
        """Keep ``message`` (received at ``now_s``, control's clock) as the feed's latest when
        its authority takes it: from the feed's publisher, in sequence."""
        with self.lock:
            verdict = self.state_authorities[feed].admit(
                message.sender, message.sequence, message.stamp_s, False, now_s
            )
            if verdict.is_taken:
                slot = self.state_slots[feed]
                slot.message, slot.received_s = message, now_s
        return verdict

    def take_rc(self, message: RcInput, now_s: float) -> Verdict:
        """Keep ``message`` (received at ``now_s``, control's clock) as the RC input when
        ``rc_authority`` takes it: from the gateway control obeys, in sequence, fresh."""
        with self.lock:
            verdict = self.rc_authority.admit(
                message.sender, message.sequence, message.stamp_s, False, now_s
            )
            if verdict.is_taken:
                self.rc.message, self.rc.received_s = message, now_s
        return verdict

    def keep(self, slot: Latest, message: Any, now_s: float) -> None:
        with self.lock:
            slot.message, slot.received_s = message, now_s

    def end_mission(self) -> None:
        """The active mission ended (terminate): its trajectory is no longer followed."""
        with self.lock:
            self.authority.end()
            self.trajectory = None

    def commit_generation(self) -> int:
        """The authority's generation now: what a commit arriving now is checked against."""
        with self.lock:
            return self.authority.generation

    def take_commit(
        self,
        commit: CommittedTrajectory,
        confirmed: CommittedTrajectory | None,
        refusal: str,
        generation: int,
        received_s: float,
    ) -> CommitVerdict:
        """Follow ``commit`` (received at ``received_s``, control's clock, when the
        authority's generation was ``generation``) when the authority accepts it given
        decision's answer (``confirmed``, or None and ``refusal``)."""
        with self.lock:
            verdict = self.authority.consider(commit, confirmed, refusal, generation)
            if verdict.is_accepted:
                self.trajectory = commit.trajectory
                planning_s = max(0.0, commit.stamp_s - commit.trajectory.stamp_s)
                self.trajectory_epoch_s = received_s - planning_s
        return verdict

    def take_task(self, command: TaskCommand) -> None:
        """A terminate (a manual takeover) ends the active mission."""
        if command.action == "terminate":
            self.end_mission()

    def take_mission_status(self, status: MissionStatus) -> bool:
        """Decision gave up on the mission control follows (a re-plan around a new obstacle
        or a moving object found no way): its last commit no longer stands, so it is not
        driven on into what made the re-plan necessary; whether that ended the mission.
        Without a trajectory control stands still on the ground and the flight controller
        holds in the air."""
        if status.state != "failed":
            return False
        with self.lock:
            following = self.authority.active_mission_id
        if following is None or following != status.mission_id:
            return False
        self.end_mission()
        return True

    def request(self, command: OperatorModeCommand) -> None:
        """Queue an operator's mode request for the next cycle."""
        with self.lock:
            self.requests.append(command)


def main(context: ServiceContext[ControlConfig]) -> None:
    """Wire the gate and execution to the bus and run them at ``ground_rate_hz``."""
    config = context.config
    bus, clock, log = context.bus, context.clock, context.log
    inputs = Inputs(config.gate, config.failsafes)
    state_topic = (
        topics.SIM_TRUTH if config.state_source == "simulation_truth" else topics.PERCEPTION_STATE
    )

    commits: queue.Queue[tuple[CommittedTrajectory, int, float]] = queue.Queue()

    def on_commit(commit: CommittedTrajectory) -> None:
        received_s = clock.now_s()
        commits.put((commit, inputs.commit_generation(), received_s))

    def on_mission_status(status: MissionStatus) -> None:
        if inputs.take_mission_status(status):
            log.warning(
                "mission failed in decision: its trajectory is dropped", detail=status.detail
            )
            bus.count("missions_failed_while_following")

    def check_commits() -> None:
        while not context.stop_event.is_set():
            try:
                commit, generation, received_s = commits.get(timeout=0.2)
            except queue.Empty:
                continue
            check_commit(commit, generation, received_s)

    def check_commit(commit: CommittedTrajectory, generation: int, received_s: float) -> None:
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
        verdict = inputs.take_commit(commit, confirmed, refusal, generation, received_s)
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

    def on_rc(message: RcInput) -> None:
        verdict = inputs.take_rc(message, clock.now_s())
        if not verdict.is_taken:
            bus.count(f"rc_inputs_{verdict.outcome}")
        elif verdict.is_new_owner:
            bus.count("rc_owner_changes")
        log_verdict(log, verdict, message.sender, "RC input")

    def on_state(feed: StateFeedName) -> Callable[[Any], None]:
        def take(message: VehicleState | GroundState | FlightState | ActuatorHealth) -> None:
            verdict = inputs.take_state(feed, message, clock.now_s())
            if not verdict.is_taken:
                bus.count(f"{feed}_{verdict.outcome}")
            elif verdict.is_new_owner:
                bus.count(f"{feed}_owner_changes")
            log_verdict(log, verdict, message.sender, STATE_FEEDS[feed])

        return take

    bus.subscribe(state_topic, on_state("vehicle_state"))
    bus.subscribe(topics.BRIDGE_GROUND_STATE, on_state("ground_state"))
    bus.subscribe(topics.BRIDGE_FLIGHT_STATE, on_state("flight_state"))
    bus.subscribe(topics.BRIDGE_ACTUATORS, on_state("actuator_health"))
    bus.subscribe(topics.RC_INPUT, on_rc)
    bus.subscribe(topics.GCS_HEARTBEAT, lambda m: inputs.keep(inputs.gcs, m, clock.now_s()))
    bus.subscribe(topics.DECISION_TRAJECTORY, on_commit)
    bus.subscribe(topics.DECISION_TASK, inputs.take_task)
    bus.subscribe(topics.DECISION_MISSION_STATUS, on_mission_status)
    bus.subscribe(topics.CONTROL_MODE_REQUEST, inputs.request)
    # In the status from the start: zero is news too.
    state_counters = [
        f"{feed}_{kind}" for feed in STATE_FEEDS for kind in (*STATE_DROPS, "owner_changes")
    ]
    for name in ("trajectories_ignored", "rc_owner_changes", *RC_DROP_COUNTERS, *state_counters):
        bus.count(name, 0)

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
        self.sender = new_sender_id("control")
        self.ground_publisher = CommandPublisher(
            bus.publisher(topics.CONTROL_GROUND_COMMAND), self.sender
        )
        self.setpoint_publisher = CommandPublisher(
            bus.publisher(topics.CONTROL_FLIGHT_SETPOINT), self.sender
        )
        self.command_publisher = CommandPublisher(
            bus.publisher(topics.CONTROL_FLIGHT_COMMAND), self.sender
        )
        self.sticks_publisher = CommandPublisher(
            bus.publisher(topics.CONTROL_FLIGHT_STICKS), self.sender
        )
        self.mode_publisher = bus.publisher(topics.CONTROL_MODE)
        self.progress_publisher = bus.publisher(topics.CONTROL_PROGRESS)
        self.task_publisher = bus.publisher(topics.DECISION_TASK)
        self.gate = ModeGate(config.gate)
        self.vehicle = context.vehicle
        self.executor = Executor(config, context.vehicle)
        self.ground_shaper = GroundCommandShaper(context.vehicle, config.gate)
        self.air_shaper = AirSetpointShaper(config.gate)
        self.monitor = FailsafeMonitor(config.failsafes, 1.0 / config.ground_rate_hz)
        self.resume = Resume(config.gate.resume_wait_s)
        self.failsafe_publisher = bus.publisher(topics.CONTROL_FAILSAFE)
        self.watch = Watch()
        self.reported_failsafes: list[FailsafeKind] = []
        self.reported_answer: OperatorModeCommand | None = None
        self.land_request_s: float | None = None
        """When a land request went to decision (None: none waiting)."""
        self.land_now_reason: str | None = None
        """Why control lands straight down this cycle (None: it does not)."""
        self.hover_landing: HoverLanding | None = None
        """The landing due after a failsafe's hover in the air (None: none due)."""
        self.landing_to_engage: str | None = None
        """Why decision was asked for a failsafe landing that control will fly from hold
        once its plan comes (None: none asked for)."""
        self.flight_switch = FlightSwitch()
        self.manual_flight: ManualFlight | None = None
        """The manual phases while the gate is in manual (None: not manual)."""
        self.trajectory: Trajectory | None = None
        self.timing = CycleTiming(1.0 / config.ground_rate_hz, LATE_PERIODS)
        """The loop's own timing, in the status counters: cycles run, cycles that came more
        than ``LATE_PERIODS`` periods after the previous one (by cause), and the longest gap
        (ms) (what ``bench/soak.py`` judges deadlines by); each late cycle is logged with
        where the time went."""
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
            now_s = self.context.clock.now_s()
            with inputs.lock:
                state: VehicleState | None = inputs.state.message
            is_airborne = bool(state and state.is_airborne)
            detail = f"{type(error).__name__}: {error}"[:500]
            events = self.monitor.report("internal_error", detail, now_s, is_airborne)
            self._act_on(events, now_s, is_airborne)
            self.ground_publisher.put(self._standstill(now_s, "hold", is_airborne), "hold")
            self._send("hold", "hold", now_s)
            self.context.set_status(
                "fault", f"internal error: {error}"[:200], counters=self.timing.counters
            )
        finally:
            self.timing.end()

    def _log_late(self, late: LateCycle) -> None:
        parts = ", ".join(f"{name} {ms:.1f}" for name, ms in late.parts_ms.items())
        self.context.log.warning(
            "late cycle",
            cause=late.cause,
            gap_ms=round(late.gap_ms, 1),
            work_ms=round(late.work_ms, 1),
            work_cpu_ms=round(late.work_cpu_ms, 1),
            wait_ms=round(late.wait_ms, 1),
            parts_ms=parts,
        )

    def _step(self, inputs: Inputs) -> None:
        now_s = self.context.clock.now_s()
        gap_s, late = self.timing.begin(now_s)
        if late is not None:
            self._log_late(late)
        # The rate limiters step by the cycle's time: after a gap (a freeze) they must not
        # allow a step as large as the gap.
        dt_s = min(gap_s or 0.0, MAX_SHAPING_PERIODS / self.config.ground_rate_hz)
        with inputs.lock:
            state: VehicleState | None = inputs.state.message
            state_received_s = inputs.state.received_s
            ground: GroundState | None = inputs.ground.message
            ground_received_s = inputs.ground.received_s
            flight: FlightState | None = inputs.flight.message
            flight_received_s = inputs.flight.received_s
            actuators: ActuatorHealth | None = inputs.actuators.message
            gcs_received_s = inputs.gcs.received_s
            rc: RcInput | None = inputs.rc.message
            rc_received_s = inputs.rc.received_s
            trajectory, epoch_s = inputs.trajectory, inputs.trajectory_epoch_s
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
                is_taken = self._take_trajectory(trajectory, epoch_s)
                if is_taken:
                    self.resume.on_new_trajectory()
                self.land_request_s = None  # decision answered a land request
                self._on_landing_plan(is_taken)
        for request in requests:
            if request.requested_mode != "autonomous":
                self.resume.on_other_request()
            self.gate.request(request)
        self.timing.mark("inputs")
        resumed = self.resume.step(now_s)
        if resumed is not None:
            self.context.log.info("the plan from here is in: autonomy requested again")
            self.gate.request(resumed)
        is_airborne = bool(state and state.is_airborne)
        gate_inputs = GateInputs(
            rc=rc,
            rc_received_s=rc_received_s,
            trajectory_end_s=self.executor.trajectory_end_s,
            trajectory_offset_m=self.executor.offset_m(state) if state is not None else None,
            is_flight_controller_manual=bool(flight and flight.is_manual_takeover),
        )
        watch = self.watch
        events = self.monitor.update(
            FailsafeInputs(
                now_s=now_s,
                is_airborne=is_airborne,
                loop_gap_s=gap_s,
                state=state,
                state_received_s=state_received_s,
                ground=ground,
                ground_received_s=ground_received_s,
                flight=flight,
                flight_received_s=flight_received_s,
                gcs_received_s=gcs_received_s,
                rc_problem=self.gate.rc_loss(gate_inputs, now_s),
                is_manual=self.gate.mode == "manual",
                is_kill=bool(rc and rc.is_kill),
                is_executing=watch.is_executing,
                remaining_m=watch.remaining_m,
                tracking_error_m=watch.tracking_error_m,
                commanded_speed_m_s=watch.commanded_speed_m_s,
                actuators=actuators,
            )
        )
        self.timing.mark("failsafes")
        flight_edge = self.flight_switch.edge(rc)
        self._act_on(events, now_s, is_airborne)
        self._check_land_request(now_s, is_airborne)
        is_landing = self.gate.is_failsafe_landing or self.gate.is_landing_pending
        gate_inputs = replace(gate_inputs, failsafe_causes=self.monitor.causes(is_landing))
        decision = self.gate.step(now_s, gate_inputs)
        if decision.is_failsafe_acknowledged:
            events = self.monitor.acknowledge(now_s, decision.is_takeover)
            self._act_on(events, now_s, is_airborne)
        if decision.is_changed:
            self._on_mode_change(decision, state, now_s)
        self.timing.mark("gate")
        output: ExecutionOutput | None = None
        if decision.mode == "autonomous" and state is not None:
            watched = transition_inputs(state, ground, flight, self.monitor)
            output = self.executor.step(now_s, state, watched)
            if output.phase == "aborted":
                reason = output.abort_reason or "execution aborted"
                events = self.monitor.report("transition_aborted", reason, now_s, is_airborne)
                self._act_on(events, now_s, is_airborne)
                decision = self.gate.step(now_s, gate_inputs)
                self._on_mode_change(decision, state, now_s)
                output = None
        self.timing.mark("execution")
        manual: ManualOutput | None = None
        if decision.mode == "manual" and state is not None:
            if self.manual_flight is None:
                self.manual_flight = ManualFlight(
                    self.config.transitions,
                    self.config.gate.manual_takeoff_altitude_m,
                    is_airborne,
                )
            manual = self._manual_flight(
                self.manual_flight, now_s, flight_edge, state, ground, flight
            )
        else:
            self.manual_flight = None
            self._on_flight_switch_outside_manual(decision, flight_edge, is_airborne, now_s)
        if decision.landing_refused is not None:
            self.land_now_reason = (
                f"failsafe landing refused ({decision.landing_refused}): landing straight down"
            )
        self._check_hover_landing(decision, is_airborne, now_s)
        if self.land_now_reason is not None:
            self._land_now(now_s)
        if decision.terminate_task is not None:
            self.task_publisher.put(decision.terminate_task)
            inputs.end_mission()
            self.resume.on_takeover()
        if decision.refusal is not None:
            resume = self.resume.on_refused(now_s, decision.refusal)
            if resume is not None:
                self.context.log.info("asking decision for a plan from here", action=resume.action)
                self.task_publisher.put(resume)
        commands = route(
            decision,
            {
                "autonomous": lambda: self._autonomous(output, now_s, dt_s, decision),
                "manual": lambda: self._manual(rc, state, now_s, manual),
                "hold": lambda: self._hold(state, now_s),
            },
        )
        ground_command, setpoint = commands
        if ground_command is not None:
            self.ground_publisher.put(ground_command, decision.mode)
        if setpoint is not None and now_s >= self.next_setpoint_s:
            self.next_setpoint_s = now_s + 1.0 / self.config.air_tracking.rate_hz
            self.setpoint_publisher.put(setpoint, decision.mode)
        self.watch = _watch(output, ground_command, setpoint)
        if (
            decision.is_failsafe_landing
            and not is_airborne
            and output is not None
            and output.phase in ("finished", "ground", "idle")
        ):
            # Down: the failsafe is still latched, and nothing moves until the operator acts.
            latched = ", ".join(self.monitor.kinds) or "failsafe landing"
            self.gate.latch_failsafe(f"{latched}: landed by the failsafe landing")
        if output is not None:
            self._publish_execution(output, now_s)
        if decision.mode == "hold":
            self.phase = "hold"
        elif manual is not None:
            self.phase = manual.phase
        else:
            self.phase = self._phase_name(output)
        is_latched = decision.is_failsafe_latched or self.monitor.is_latched
        failsafes = self.monitor.kinds
        answered = decision.answered
        # A decided request is answered at once: its requester waits for this status.
        is_answer = answered is not self.reported_answer
        self.reported_answer = answered
        if (
            decision.is_changed
            or is_answer
            or failsafes != self.reported_failsafes
            or now_s >= self.next_mode_s
        ):
            self.next_mode_s = now_s + MODE_PERIOD_S
            self.reported_failsafes = failsafes
            self.mode_publisher.put(
                ModeStatus(
                    stamp_s=now_s,
                    mode=decision.mode,
                    phase=self.phase,  # type: ignore[arg-type]
                    reason=decision.reason[:4000],
                    is_failsafe_latched=is_latched,
                    sender=self.sender,
                    failsafes=failsafes[:32],
                    answered_operator=answered.operator if answered else "",
                    answered_request_s=answered.stamp_s if answered else 0.0,
                )
            )
        following = (
            f"following mission {active.mission_id} leg {active.leg_index}"
            if active is not None
            else "no committed trajectory"
        )
        self.timing.mark("publish")
        self.context.set_status(
            "degraded" if is_latched or failsafes else "ok",
            f"{decision.reason[:200]}; {following}",
            counters=self.timing.counters,
        )

    def _act_on(self, events: list[FailsafeEvent], now_s: float, is_airborne: bool) -> None:
        """Publish and log each failsafe event, and do what a raised one asks: latch the gate
        (holding kinds; the pilot stays in charge in manual), tell decision (abort when it
        stops an autonomous leg, return or land when it asks for a plan), land now, or hover
        and land later (``_check_hover_landing``)."""
        for event in events:
            self.failsafe_publisher.put(event)
            about = {"kind": event.kind, "action": event.action, "latched": event.is_latched}
            if event.state == "cleared":
                self.context.log.info("failsafe cleared", detail=event.detail, **about)
                continue
            self.context.log.warning("failsafe raised", detail=event.detail, **about)
            raised = self.monitor.raised[event.kind]
            reason = f"{event.kind}: {event.detail}"[:4000]
            if raised.is_holding:
                # The kill switch latches the gate in every mode (the gate does it itself).
                if self.gate.mode != "manual" and event.kind != "kill_switch":
                    self.gate.latch_failsafe(reason)
                if self.gate.mode == "autonomous":
                    self.task_publisher.put(
                        TaskCommand(
                            action="abort", reason=reason, stamp_s=now_s, failsafe=event.kind
                        )
                    )
                if event.kind == "kill_switch":
                    # The motors stop before anything else goes out: FlightCommand kill.
                    # No landing after it either: a plan still to come must not engage.
                    self.hover_landing = None
                    self.land_request_s = None
                    self.landing_to_engage = None
                    self.context.log.warning("KILL SWITCH: motor emergency stop")
                    self._send("kill", "hold", now_s)
                elif event.kind == "rc_loss" and event.action == "land":
                    hover_s = self.config.failsafes.rc_loss_air_hover_s
                    self.hover_landing = HoverLanding(now_s + hover_s, event.kind)
                    self.context.log.warning(
                        f"RC lost in manual in the air: hover {hover_s} s, then land"
                    )
                elif event.action == "land":
                    self.land_now_reason = reason
                elif (
                    is_airborne
                    and event.action == "hold"
                    and self.gate.mode != "manual"
                    and self.hover_landing is None
                ):
                    # Hovering is no end state in the air (the battery runs down): land if
                    # nobody acts within the hover.
                    hover_s = self.config.failsafes.air_hold_land_after_s
                    self.hover_landing = HoverLanding(now_s + hover_s, event.kind)
                    self.context.log.warning(
                        f"{event.kind} in the air: hover {hover_s} s, then land", reason=reason
                    )
            elif event.action in ("return", "land"):
                self.task_publisher.put(
                    TaskCommand(
                        action=event.action, reason=reason, stamp_s=now_s, failsafe=event.kind
                    )
                )
                if event.action == "land":
                    self.land_request_s = now_s

    def _check_hover_landing(self, decision: GateDecision, is_airborne: bool, now_s: float) -> None:
        """A failsafe's hover in the air is over: land, unless the operator took over or
        re-engaged meanwhile (the gate left hold or is no longer latched) or the vehicle is
        down. RC lost in manual (after ``rc_loss_air_hover_s``) and a blind failsafe
        (``BLIND_KINDS`` with their cause present) land straight down; any other holding
        failsafe (after ``air_hold_land_after_s``) asks decision for a landing plan, as
        battery low does (straight down when none comes within ``land_plan_timeout_s``)."""
        landing = self.hover_landing
        if landing is None:
            return
        if decision.mode != "hold" or not decision.is_failsafe_latched or not is_airborne:
            self.hover_landing = None
            return
        if now_s < landing.due_s:
            return
        self.hover_landing = None
        if landing.kind == "rc_loss":
            hover_s = self.config.failsafes.rc_loss_air_hover_s
            self.land_now_reason = f"RC lost in manual: hovered {hover_s} s, landing straight down"
            return
        hover_s = self.config.failsafes.air_hold_land_after_s
        latched = ", ".join(self.monitor.kinds) or landing.kind
        blind = [
            kind
            for kind in BLIND_KINDS
            if kind in self.monitor.raised and self.monitor.raised[kind].is_cause_present
        ]
        if blind:
            self.land_now_reason = (
                f"{latched} latched after {hover_s} s of hover, {', '.join(blind)} persists: "
                "landing straight down on the flight controller's own estimate"
            )
            return
        reason = f"{latched} latched after {hover_s} s of hover: landing"
        self.context.log.warning("asking decision for a landing plan", reason=reason)
        self.task_publisher.put(
            TaskCommand(action="land", reason=reason, stamp_s=now_s, failsafe=landing.kind)
        )
        self.land_request_s = now_s
        self.landing_to_engage = reason

    def _on_landing_plan(self, is_taken: bool) -> None:
        """A new trajectory came: if it answers a failsafe's land request, fly it from hold
        (the gate checks it as a re-engage), or land straight down if it was refused."""
        reason, self.landing_to_engage = self.landing_to_engage, None
        if reason is None:
            return
        if is_taken:
            self.gate.engage_failsafe_landing(reason)
        else:
            self.land_now_reason = f"landing plan refused ({reason}): landing straight down"

    def _manual_flight(
        self,
        manual_flight: ManualFlight,
        now_s: float,
        edge: FlightSwitchEdge | None,
        state: VehicleState,
        ground: GroundState | None,
        flight: FlightState | None,
    ) -> ManualOutput:
        """One cycle of the manual phases: the flight action it asks for goes out now; a
        failed take-off or landing is reported (the pilot stays in charge)."""
        phase = manual_flight.phase
        watched = transition_inputs(state, ground, flight, self.monitor)
        output = manual_flight.step(now_s, edge, state.is_airborne, watched)
        if output.phase != phase or output.flight_action is not None:
            self.context.log.info(
                "manual phase",
                phase=output.phase,
                action=output.flight_action,
                detail=output.detail,
            )
        if output.flight_action is not None:
            self.command_id += 1
            self.command_publisher.put(
                FlightCommand(
                    stamp_s=now_s,
                    action=output.flight_action,
                    altitude_m=output.altitude_m,
                    command_id=self.command_id,
                    deadline_s=max(output.deadline_s, now_s + 0.1),
                ),
                "manual",
            )
        if output.abort_reason is not None:
            events = self.monitor.report(
                "transition_aborted", output.abort_reason, now_s, state.is_airborne
            )
            self._act_on(events, now_s, state.is_airborne)
        return output

    def _on_flight_switch_outside_manual(
        self,
        decision: GateDecision,
        edge: FlightSwitchEdge | None,
        is_airborne: bool,
        now_s: float,
    ) -> None:
        """The flight switch outside manual: in autonomous, air -> ground while airborne asks
        decision to land (straight down when no plan comes within ``land_plan_timeout_s``);
        every other edge is ignored and the mode's reason says so."""
        if edge is None:
            return
        if decision.mode == "autonomous" and edge == "ground" and is_airborne:
            reason = "flight switch to ground: the operator asks to land"
            self.context.log.info(reason)
            self.task_publisher.put(TaskCommand(action="land", reason=reason, stamp_s=now_s))
            self.land_request_s = now_s
            return
        why = (
            "decision decides take-offs"
            if decision.mode == "autonomous"
            else "only manual flies the switch"
        )
        text = f"flight switch to {edge} ignored in {decision.mode}: {why}"
        self.context.log.info(text)
        self.gate.note(text)

    def _check_land_request(self, now_s: float, is_airborne: bool) -> None:
        """A land request to decision that brought no new trajectory within
        ``land_plan_timeout_s`` lands straight down (on the ground it is done)."""
        if self.land_request_s is None:
            return
        if not is_airborne:
            self.land_request_s = None
            return
        timeout = self.config.failsafes.land_plan_timeout_s
        if now_s - self.land_request_s >= timeout:
            self.land_request_s = None
            reason = f"no landing plan from decision within {timeout} s: landing straight down"
            self.context.log.warning(reason)
            self.gate.latch_failsafe(reason)
            self.land_now_reason = reason

    def _land_now(self, now_s: float) -> None:
        """Hover, then FlightCommand land: the flight controller descends where it is. It
        ends every landing still pending: a hover's, a plan's still to come."""
        self.context.log.warning("landing now", reason=self.land_now_reason)
        self.land_now_reason = None
        self.hover_landing = None
        self.land_request_s = None
        self.landing_to_engage = None
        self._send("land", "hold", now_s)

    def _phase_name(self, output: ExecutionOutput | None) -> str:
        if output is None:
            return "idle"
        return PHASES.get(output.phase, output.phase)

    def _take_trajectory(self, trajectory: Trajectory, epoch_s: float) -> bool:
        """Give execution ``trajectory`` (its schedule's epoch ``epoch_s``); whether it took
        it."""
        try:
            self.executor.set_trajectory(trajectory, epoch_s)
        except ValueError as error:
            self.context.log.warning(
                "trajectory refused", plan_id=trajectory.plan_id, error=str(error)
            )
            return False
        self.context.log.info(
            "trajectory", plan_id=trajectory.plan_id, samples=len(trajectory.samples)
        )
        return True

    def _on_mode_change(
        self, decision: GateDecision, state: VehicleState | None, now_s: float
    ) -> None:
        self.context.log.info("mode", mode=decision.mode, reason=decision.reason)
        if decision.mode != "hold":
            # The pilot (or autonomy) has the vehicle again: no landing after the hover, and
            # a landing plan still to come is not engaged from hold.
            self.hover_landing = None
            self.landing_to_engage = None
        if decision.mode == "manual":
            self.land_request_s = None  # the pilot took over: no straight-down landing later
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
        self,
        rc: RcInput | None,
        state: VehicleState | None,
        now_s: float,
        manual: ManualOutput | None,
    ) -> tuple[GroundCommand | None, FlightSetpoint | None]:
        """The ground sticks drive; in the air the air sticks go to the FCS bridge; during the
        flight switch's take-off and landing the wheels stand as the phase demands."""
        is_airborne = bool(state and state.is_airborne)
        if manual is not None and manual.ground is not None:
            command = standstill(now_s, manual.ground, "manual")
            setpoint = None
            if manual.hover_position_m is not None:
                setpoint = FlightSetpoint(
                    stamp_s=now_s,
                    position_m=manual.hover_position_m,
                    yaw_rad=state.yaw_rad if state is not None else 0.0,
                    source="manual",
                )
            if manual.is_flying_sticks and rc is not None:
                self.sticks_publisher.put(flight_sticks(rc, now_s), "manual")
            return self.ground_shaper.shape(command, 0.0, False), setpoint
        if rc is None or is_airborne:
            return self._standstill(now_s, "manual", is_airborne), None
        limits = self.vehicle.ground
        speed = rc.throttle * self.config.gate.manual_full_throttle_speed_m_s
        command = GroundCommand(
            stamp_s=now_s,
            target_speed_m_s=min(speed, limits.max_speed_m_s),
            # The stick's right is the pilot's right: a negative (clockwise) steering angle.
            steering_angle_rad=-rc.steering * limits.max_steering_rad,
            brake_fraction=rc.brake,
            source="manual",
        )
        return self.ground_shaper.shape(command, 0.0, False), None

    def _hold(
        self, state: VehicleState | None, now_s: float
    ) -> tuple[GroundCommand | None, FlightSetpoint | None]:
        is_airborne = bool(state and state.is_airborne)
        command = self._standstill(now_s, "hold", is_airborne)
        if state is not None and not is_airborne:
            speed = abs(signed_speed(state))
            # The wheels stay where they were: a controlled stop in a curve keeps its line
            # (straightened wheels run wide, and a re-engage, whose steering ramps slowly,
            # would then start off the trajectory).
            steering = self.ground_shaper.steering_angle_rad
            if "kill_switch" in self.monitor.raised:
                # The emergency stop: full brake, drive off at once, park once standing.
                is_standing = speed <= self.config.transitions.stopped_speed_m_s
                command = msgspec.structs.replace(
                    command,
                    brake_fraction=1.0,
                    is_drive_enabled=False,
                    gear="park" if is_standing else "drive",
                    steering_angle_rad=steering,
                )
            else:
                command = msgspec.structs.replace(
                    command,
                    brake_fraction=self._controlled_stop_brake(speed),
                    steering_angle_rad=steering,
                )
        return self.ground_shaper.shape(command, 0.0, False), None

    def _controlled_stop_brake(self, speed_m_s: float) -> float:
        """The brake (fraction) of a controlled stop at ``speed_m_s`` (m/s): the motor's
        deceleration and the brake's share of ``stop_deceleration_m_s2``; full once stopped."""
        if speed_m_s <= self.config.transitions.stopped_speed_m_s:
            return 1.0
        limits = self.vehicle.ground
        extra = self.config.gate.stop_deceleration_m_s2 - limits.max_deceleration_m_s2
        return float(np.clip(extra / limits.max_braking_m_s2, 0.0, 1.0))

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
        # self.phase holds the ModeStatus name ("finished" is "idle" there): compare alike, or
        # "finished" is logged every cycle until the next trajectory.
        if self._phase_name(output) != self.phase:
            self.context.log.info("phase", phase=output.phase, detail=output.detail)


def transition_inputs(
    state: VehicleState,
    ground: GroundState | None,
    flight: FlightState | None,
    monitor: FailsafeMonitor,
) -> TransitionInputs:
    """What the transitions watch: the state, the bridges' reports where there are any, and
    a raised motor fault (latched or present), which refuses a take-off before arming."""
    motor_fault = monitor.raised.get("motor_fault")
    return TransitionInputs(
        takeoff_refusal=None if motor_fault is None else f"motor_fault ({motor_fault.detail})",
        position_m=state.position_m,
        velocity_m_s=state.velocity_m_s,
        gear=ground.gear if ground is not None else None,
        is_drive_enabled=ground.is_drive_enabled if ground is not None else None,
        flight_mode=flight.flight_mode if flight is not None else None,
        is_armed=flight.is_armed if flight is not None else None,
        landed_state=flight.landed_state if flight is not None else None,
    )
