"""Missions: visit waypoints leg by leg, each leg the behaviour decision's task (claim 1).

A leg is planned from where the vehicle is, at its heading and velocity, to its waypoint;
from a moving vehicle, from where it will be ``replan_lead_s`` later (carried on at its
velocity and yaw rate), about when the plan reaches control, so that a mission replaced
while driving does not start behind it. The next leg of a finished one starts where that
one's trajectory stops, at its final heading, which is where the vehicle stops while the
next is planned. The behaviour decision issues rounds of motion
indices until trajectory accepts one or the rounds run out. Trajectory only
answers; decision authorises the winner ([0057]): it commits it for control
(``CommittedTrajectory``: mission id, leg, trajectory) and stands behind it (``committed``)
until the next commit or the end of the task. The runner then waits until control reports
the leg's trajectory driven to within ``arrival_tolerance_m`` and starts the next leg.

What becomes of the task (``TaskCommand`` from control, issue 11):

- "terminate" (a manual takeover) ends the mission and withdraws the commit;
- "resume" (the operator asks for autonomy again after that takeover) plans the task the
  takeover ended (a leg, a return or a landing) again from where the vehicle is now and
  commits it: the mission goes on from there;
- "replan" (a deviation) plans the current task again from the vehicle's position;
- "abort" (control went to its safe state: stuck, collision, tracking error, stale
  feedback) re-plans the current task from the vehicle's position and commits it, for the
  operator to re-engage; when the plan itself could not be followed (``PLAN_FAULTS``, or an
  abort that names no failsafe) at most ``max_abort_replans`` times per task, then (or when
  the re-plan fails) the mission is "failed" with the reason and the commit withdrawn. An
  abort for a fault of the plant or the stack (a stale state, a VCU timeout, ...) is not the
  plan's failure and is not counted: the operator's re-engage after each one already keeps
  it from looping;
- "return" (battery low) plans back to where the mission started: state "returning", then
  "done" with "returned to start";
- "land" (a failsafe in the air) plans to the nearest landing point: state "landing", then
  "done" with "landed".

When the live map gains obstacles (``on_new_obstacles``: perception's grid found what the
built-in map does not have) that block the rest of the committed trajectory, from the sample
nearest the vehicle on, the task under way is re-planned from where the vehicle is and
committed (not counted as an abort: the plan was right for the map it was made on); if no
plan goes around them the mission fails and the commit is withdrawn, so control holds.
When every candidate of a re-plan is blocked by moving objects' predicted volumes (a walker
on the lane), the task waits for them to clear: a standing vehicle stands, a moving one
brakes to a stop along its commit (``<task>.stop``, ``stopping.stop_along``), and the task
is planned again every ``MOVING_OBJECT_RETRY_S`` until a plan passes or the wait's limit.

A mission's ``no_go_areas`` (boxes the operator drew on the ground station's page) are
kept out of by every plan of the mission, its legs, re-plans, return and landing, as
buildings are; a mission sent with a new area while another runs replaces it, planned from
where the vehicle will be (the lead above): the running mission is re-planned around it.

A restarted control (``ModeStatus.sender`` changes during a mission) gets the current task
re-planned and committed again, so that it can be re-engaged. A vehicle inside a no-fly
volume during a mission raises the "geofence" failsafe and returns to the start from the
nearest point outside the volume.

Pure: planning, trajectory generation, the airspace and publishing are collaborators passed
in; the bus shell calls every method from one thread, except ``commit_for`` (safe from any
thread).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import msgspec

from landlib.frames import wrap_angle
from schemas.base import Vector3
from schemas.objects import TrackedObject
from schemas.planning import (
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionState,
    MissionStatus,
    MotionIndices,
    PlanRequest,
    Progress,
    TaskCommand,
    Trajectory,
    TrajectoryResult,
)
from schemas.vehicle import FailsafeEvent, FailsafeKind, ModeStatus
from services.decision.behaviour import Behaviour, Outcome, PlanFunction
from services.decision.config import DecisionConfig
from services.decision.moving_objects import conflict
from services.decision.planner import Airspace
from services.decision.stopping import stop_along

Generate = Callable[[MotionIndices], TrajectoryResult]
"""Asks trajectory for a verdict on one round of motion indices; raises ``MissionError``."""

ACTIVE_STATES: tuple[MissionState, ...] = ("driving", "returning", "landing")
MOVING_OBJECT_REPLAN_INTERVAL_S = 1.0
"""At most one re-plan around a moving object per this long (s): tracks flickering at the
edge of a commit must not make decision plan at every scan (10 Hz)."""
MOVING_M_S = 0.2
"""Above this horizontal speed (m/s) a plan from the vehicle starts ``replan_lead_s`` ahead."""
MOVING_OBJECT_RETRY_S = 1.0
"""A task that every candidate found blocked by moving objects' predicted volumes is planned
again this long (s) later, at the next tracks, the vehicle standing or braking along its
commit meanwhile (module docstring)."""
MOVING_OBJECT_WAIT_LIMIT_S = 60.0
"""How long (s) a task waits for moving objects to clear before it fails."""
PLAN_FAULTS: frozenset[FailsafeKind] = frozenset(
    {"no_progress", "tracking_error", "transition_aborted"}
)
"""Failsafes that say the plan could not be followed: their aborts count toward
``max_abort_replans`` (a plan that keeps failing must not be re-planned for ever)."""
"""The states in which decision stands behind a task and acts on task commands."""


class MissionError(Exception):
    """A mission that cannot be carried out: ``code`` for programs, ``detail`` for people."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


@dataclass(frozen=True)
class LegReport:
    """How a leg was planned: its id, the rounds it took and the accepted plan's summary."""

    leg_id: str
    rounds: int
    summary: str


def _rotated(vector: Vector3, angle_rad: float) -> tuple[float, float]:
    """The horizontal part of ``vector`` turned anticlockwise by ``angle_rad``."""
    cosine, sine = math.cos(angle_rad), math.sin(angle_rad)
    return (vector[0] * cosine - vector[1] * sine, vector[0] * sine + vector[1] * cosine)


def _position(position_m: Vector3) -> str:
    """A position for people: ``[x, y, z] m`` to 0.1 m."""
    return "[" + ", ".join(f"{value:.1f}" for value in position_m) + "] m"


class MissionRunner:
    """Runs one mission at a time; ``state`` says where it is, ``detail`` why.

    ``arrival_tolerance_m``: a leg is done when control reports less than this to go (m);
    ``now_s``: the service's clock (s), which stamps the motion indices and commits;
    ``publish_commit``: hands an authorised trajectory to control; ``airspace``: the
    geofence and the landing points of the mission's world; ``publish_failsafe``: raises
    decision's failsafe events; ``max_abort_replans``: re-plans after control's aborts per
    task (count); ``replan_lead_s``: how far ahead (s) a plan from a moving vehicle starts,
    about the time the plan takes to reach control (module docstring); ``body_radius_m``:
    the vehicle's radius (m) the commit is checked against the predicted tracks with;
    ``stop_deceleration_m_s2``: a planned stop's (m/s², the vehicle's motor deceleration):
    a moving car that must wait for moving objects brakes at it along its commit (0: it
    does not wait, its failed plan fails the task).
    """

    def __init__(
        self,
        plan_function: PlanFunction,
        config: DecisionConfig,
        generate: Generate,
        publish_indices: Callable[[MotionIndices], None],
        arrival_tolerance_m: float,
        now_s: Callable[[], float],
        *,
        publish_commit: Callable[[CommittedTrajectory], None],
        airspace: Airspace,
        publish_failsafe: Callable[[FailsafeEvent], None],
        max_abort_replans: int,
        replan_lead_s: float = 0.0,
        body_radius_m: float = 0.0,
        stop_deceleration_m_s2: float = 0.0,
    ) -> None:
        self.plan_function = plan_function
        self.body_radius_m = body_radius_m
        self.stop_deceleration_m_s2 = stop_deceleration_m_s2
        self.moving_objects: list[TrackedObject] = []
        """Perception's newest tracks, predictions on this runner's clock: every plan's
        motion indices carry them, and a commit one of them will hit is re-planned."""
        self.moving_replan_s = -math.inf
        """When (``now_s``) the last re-plan around a moving object was."""
        self.replan_lead_s = replan_lead_s
        self.waiting_since_s: float | None = None
        """Since when (``now_s``) the task under way waits for moving objects to clear (None:
        it does not); it is planned again at the first tracks after ``retry_at_s``."""
        self.retry_at_s = math.inf
        self.now_s = now_s
        self.config = config
        self.generate = generate
        self.publish_indices = publish_indices
        self.publish_commit = publish_commit
        self.airspace = airspace
        self.publish_failsafe = publish_failsafe
        self.max_abort_replans = max_abort_replans
        self.committed: CommittedTrajectory | None = None
        """The trajectory decision stands behind (None: none, or the task ended)."""
        self.arrival_tolerance_m = arrival_tolerance_m
        self.state: MissionState = "idle"
        self.detail = ""
        self.failure_code = ""
        """The error code of a failed mission ("" otherwise)."""
        self.mission: Mission | None = None
        self.leg = 0
        self.position_m: Vector3 | None = None
        self.position_s = -math.inf
        """When (``now_s``) ``position_m`` was heard: a stop decided after a long plan
        starts where the car will have got to since."""
        self.yaw_rad: float | None = None
        """The vehicle's heading (rad, ENU), where known: the start heading of every plan."""
        self.velocity_m_s: Vector3 = (0.0, 0.0, 0.0)
        """The vehicle's velocity (m/s): a plan from where it is starts at its speed."""
        self.yaw_rate_rad_s = 0.0
        self.start_m: Vector3 | None = None
        """Where the vehicle was when the mission started: the goal of a return (m)."""
        self.goal_m: Vector3 | None = None
        """The goal of the task under way: the leg's waypoint, the start or a landing point."""
        self.reason = ""
        """Why the return or landing under way was asked for."""
        self.abort_replans = 0
        """Re-plans after an abort in the task under way (count)."""
        self.terminated_from: MissionState | None = None
        """The state a takeover terminated (what "resume" goes back to; None: nothing)."""
        self.control_sender: str | None = None
        """Control's instance id in the latest mode status (None: none seen yet)."""
        self.past_senders: deque[str] = deque(maxlen=16)
        """Control instance ids seen before the current one (the newest 16)."""
        self.is_in_no_fly = False

    @property
    def is_active(self) -> bool:
        """True while a task runs (driving a leg, returning or landing)."""
        return self.mission is not None and self.state in ACTIVE_STATES

    @property
    def leg_id(self) -> str:
        """The id of the current task: the plan id its motion indices and trajectory carry
        (``<mission>.<leg>`` for a leg, ``<mission>.return`` and ``<mission>.land``)."""
        assert self.mission is not None
        if self.state == "returning":
            return f"{self.mission.mission_id}.return"
        if self.state == "landing":
            return f"{self.mission.mission_id}.land"
        return f"{self.mission.mission_id}.{self.leg}"

    def status(self) -> MissionStatus:
        """Where the mission stands, for ``decision/mission_status``; a failed mission's
        detail starts with its error code."""
        mission = self.mission
        detail = f"{self.failure_code}: {self.detail}" if self.state == "failed" else self.detail
        return MissionStatus(
            stamp_s=self.now_s(),
            mission_id=mission.mission_id if mission is not None else "",
            state=self.state,
            leg_index=self.leg,
            leg_count=len(mission.waypoints_m) if mission is not None else 0,
            detail=detail,
        )

    def on_position(
        self,
        position_m: Vector3,
        yaw_rad: float | None = None,
        velocity_m_s: Vector3 = (0.0, 0.0, 0.0),
        yaw_rate_rad_s: float = 0.0,
    ) -> LegReport | None:
        """The vehicle's latest position (m, world frame), heading (rad, ENU; None: unknown),
        velocity (m/s) and yaw rate (rad/s); inside a no-fly volume during a mission it
        raises the geofence failsafe and returns (the return's report, or None)."""
        self.position_m = position_m
        self.position_s = self.now_s()
        self.yaw_rad = yaw_rad
        self.velocity_m_s = velocity_m_s
        self.yaw_rate_rad_s = yaw_rate_rad_s
        if not self.is_active:
            return None
        assert self.mission is not None
        inside = self.airspace.in_no_fly(position_m, self.mission.world)
        if inside == self.is_in_no_fly:
            return None
        self.is_in_no_fly = inside
        if not inside:
            self._geofence_event("cleared", f"vehicle at {_position(position_m)} left the "
                                 "no-fly volume")
            return None
        if self.state == "landing":
            # Landing is the graver failsafe: it goes on (its plan leaves the volume first).
            self._geofence_event("raised", f"vehicle at {_position(position_m)} is inside a "
                                 "no-fly volume while landing")
            return None
        self._geofence_event("raised", f"vehicle at {_position(position_m)} is inside a "
                             "no-fly volume: returning to the mission's start")
        try:
            return self._begin_return("geofence breached")
        except MissionError:
            return None  # state and detail say why

    def on_objects(self, tracks: list[TrackedObject]) -> LegReport | None:
        """Perception's newest ``tracks`` (predictions on this runner's clock); when one's
        predicted volume crosses the committed trajectory, the task under way is planned
        again from where the vehicle is (its report; None when clear, idle, or the re-plan
        failed: state and detail say why)."""
        self.moving_objects = tracks
        now_s = self.now_s()
        if self.is_active and self.waiting_since_s is not None and now_s >= self.retry_at_s:
            try:
                return self._plan_current(why="after waiting for moving objects")
            except MissionError:
                return None
        committed = self.committed
        if not self.is_active or committed is None:
            return None
        if now_s - self.moving_replan_s < MOVING_OBJECT_REPLAN_INTERVAL_S:
            return None
        hit = conflict(committed.trajectory, tracks, now_s, self.body_radius_m)
        if hit is None:
            return None
        self.moving_replan_s = now_s
        # Brake first: the re-plan takes seconds, in which a car on the move would drive on
        # towards the walker. It plans from where the stop ends, and replaces the stop.
        stop = self._stop() if self._is_moving() else None
        start = None
        if stop is not None:
            self._commit(stop)
            end = stop.samples[-1]
            start = (end.position_m, end.yaw_rad)
        try:
            return self._plan_current(why=f"re-plan: {hit}", start=start)
        except MissionError:
            return None

    def _geofence_event(self, state: Literal["raised", "cleared"], detail: str) -> None:
        """Publish decision's geofence failsafe event (its action: return to the start)."""
        self.publish_failsafe(FailsafeEvent(
            stamp_s=self.now_s(),
            service="decision",
            kind="geofence",
            state=state,
            action="return",
            detail=detail,
            is_latched=False,
        ))

    def start(self, mission: Mission) -> LegReport:
        """Start ``mission`` with its first leg; raise ``MissionError`` if it cannot start.

        A mission already running is replaced (the operator's latest word counts).
        """
        if self.position_m is None:
            raise MissionError("no_state", "the vehicle's position is not known yet")
        self.mission = mission
        self.leg = 0
        self.start_m = self.position_m
        self.abort_replans = 0
        self.terminated_from = None
        self.is_in_no_fly = False
        self.failure_code = ""
        self.state = "driving"
        self.waiting_since_s = None
        return self._plan_leg()

    def _reached(self, waypoint_m: Vector3) -> bool:
        """True when the vehicle is within the arrival tolerance of ``waypoint_m``."""
        assert self.position_m is not None
        return math.dist(self.position_m, waypoint_m) <= self.arrival_tolerance_m

    def on_progress(self, progress: Progress) -> LegReport | None:
        """Control's progress; at the end of a leg start the next (its report, or None)."""
        if not self.is_active or progress.plan_id != self.leg_id:
            return None
        assert self.mission is not None
        if progress.distance_to_go_m > self.arrival_tolerance_m:
            return None
        mission_id = self.mission.mission_id
        if self.state == "returning":
            self._finish(f"mission {mission_id} returned to start")
            return None
        if self.state == "landing":
            assert self.goal_m is not None
            self._finish(f"mission {mission_id} landed at {_position(self.goal_m)}")
            return None
        if self.leg + 1 >= len(self.mission.waypoints_m):
            self._finish(f"mission {mission_id} done")
            return None
        # The next leg starts where this one's trajectory ends, at its final heading: control
        # follows it to that stop while the next is planned, so a leg planned from where the
        # vehicle was when it arrived would start up to the arrival tolerance behind it, with
        # its first curve already turning away from where the vehicle stops.
        assert self.committed is not None
        end = self.committed.trajectory.samples[-1]
        self.leg += 1
        self.abort_replans = 0
        try:
            return self._plan_leg(start=(end.position_m, end.yaw_rad))
        except MissionError:
            return None  # state and detail say why

    def _finish(self, detail: str) -> None:
        """The mission is done, saying ``detail``."""
        self.state = "done"
        self.detail = detail
        self.waiting_since_s = None

    def on_task(self, command: TaskCommand) -> LegReport | None:
        """A task command from control (module docstring); the new task's report, or None
        (ignored with no task under way, or it failed: state and detail say why)."""
        if command.action == "resume":
            return self._resume(command.reason)
        if not self.is_active:
            return None
        if command.action == "terminate":
            self.terminated_from = self.state
            self.state = "terminated"
            self.detail = f"terminated: {command.reason}"
            self.committed = None
            self.waiting_since_s = None
            return None
        try:
            if command.action == "replan":
                return self._plan_current()
            if command.action == "abort":
                return self._replan_after_abort(command.reason, command.failsafe)
            if command.action == "return":
                if self.state == "landing":
                    return None  # landing is the graver failsafe: it goes on
                return self._begin_return(command.reason)
            return self._begin_landing(command.reason)
        except MissionError:
            return None

    def _resume(self, reason: str) -> LegReport | None:
        """Go on with the task a takeover terminated, planned from the vehicle's position."""
        if self.mission is None or self.state != "terminated" or self.terminated_from is None:
            return None
        self.state, self.terminated_from = self.terminated_from, None
        self.abort_replans = 0
        try:
            return self._plan_current(withdraw_on_failure=True, why=f"resumed ({reason})")
        except MissionError:
            return None

    def on_mode(self, status: ModeStatus) -> LegReport | None:
        """Control's mode status: a new ``sender`` during a mission is a restarted control,
        which gets the current task re-planned and committed again (its report, or None).

        The first sender seen is not a restart; an empty one (no identity) is ignored, and so
        is one seen before: an instance id is new at every start, so an old one is a late
        message of a dead control (or a stranger), and two senders taking turns cost one
        re-plan, not one per message.
        """
        if not status.sender or status.sender == self.control_sender:
            return None
        if status.sender in self.past_senders:
            return None
        previous, self.control_sender = self.control_sender, status.sender
        if previous is not None:
            self.past_senders.append(previous)
        if previous is None or not self.is_active:
            return None
        restart = f"control restarted ({previous} -> {status.sender})"
        try:
            report = self._plan_current(withdraw_on_failure=True, why=f"re-plan: {restart}")
        except MissionError:
            return None  # state and detail say why
        note = f"re-sent after {restart}"
        self.detail = f"{self.detail}, {note}"
        return LegReport(report.leg_id, report.rounds, f"{report.summary}, {note}")

    def on_new_obstacles(self, blocks: Callable[[list[Vector3]], bool]) -> LegReport | None:
        """The live map gained obstacles; ``blocks(points)`` is True when one of ``points`` (m)
        lies in a cell they block. Re-plans the task under way when the rest of its committed
        trajectory is blocked (module docstring): the new task's report, or None (nothing
        blocked, no task, a mission on its own inline world, or the re-plan failed: state and
        detail say why)."""
        if not self.is_active or self.committed is None or self.position_m is None:
            return None
        assert self.mission is not None
        if self.mission.world is not None:
            return None  # planned on its own world, which the live map does not change
        points = [sample.position_m for sample in self.committed.trajectory.samples]
        position = self.position_m
        nearest = min(range(len(points)), key=lambda index: math.dist(points[index], position))
        if not blocks(points[nearest:]):
            return None
        try:
            report = self._plan_current(
                withdraw_on_failure=True, why="re-plan: a new obstacle blocks the path"
            )
        except MissionError:
            return None
        note = "re-planned around a new obstacle"
        self.detail = f"{self.detail}, {note}"
        return LegReport(report.leg_id, report.rounds, f"{report.summary}, {note}")

    def _replan_after_abort(self, reason: str, failsafe: FailsafeKind | None) -> LegReport:
        """Re-plan the current task after control aborted it for ``failsafe``; fail past the
        limit of aborts the plan is to blame for (module docstring)."""
        is_counted = failsafe is None or failsafe in PLAN_FAULTS
        if is_counted and self.abort_replans >= self.max_abort_replans:
            self.committed = None
            raise self._failure(
                "abort_limit",
                f"{self.abort_replans + 1} abort(s) by control, {self.max_abort_replans} "
                f"re-plan(s) allowed: {reason}",
            )
        if is_counted:
            self.abort_replans += 1
        report = self._plan_current(
            withdraw_on_failure=True, why=f"re-plan after control's abort ({reason})"
        )
        count = f" {self.abort_replans}/{self.max_abort_replans}" if is_counted else ""
        note = f"re-planned after abort{count}: {reason}"
        self.detail = f"{self.detail}, {note}"
        return LegReport(report.leg_id, report.rounds, f"{report.summary}, {note}")

    def _plan_current(
        self,
        withdraw_on_failure: bool = False,
        why: str = "",
        start: tuple[Vector3, float | None] | None = None,
    ) -> LegReport:
        """Plan the task under way again from the vehicle's position, or from ``start``
        (position m, heading rad, at rest)."""
        try:
            if self.state == "driving":
                return self._plan_leg(why, start)
            assert self.goal_m is not None
            return self._plan_to(self.goal_m, why, start)
        except MissionError:
            if withdraw_on_failure:
                self.committed = None
            raise

    def _begin_return(self, reason: str) -> LegReport | None:
        """Plan back to where the mission started: state "returning"."""
        assert self.mission is not None and self.position_m is not None
        assert self.start_m is not None
        self.state = "returning"
        self.goal_m = self.start_m
        self.reason = reason
        self.abort_replans = 0
        if self._reached(self.start_m):
            self.committed = None
            self._finish(f"mission {self.mission.mission_id} returned to start: already there "
                         f"({reason})")
            return None
        try:
            return self._plan_to(self.start_m, "return")
        except MissionError:
            self.committed = None
            raise

    def _begin_landing(self, reason: str) -> LegReport | None:
        """Plan to the nearest landing point: state "landing"."""
        assert self.mission is not None and self.position_m is not None
        self.state = "landing"
        self.reason = reason
        self.abort_replans = 0
        point = self.airspace.landing_point_m(self.position_m, self.mission.world)
        if point is None:
            self.committed = None
            raise self._failure("no_landing_point", "the map has no ground to land on "
                                f"({reason})")
        self.goal_m = point
        if self._reached(point):
            self.committed = None
            self._finish(f"mission {self.mission.mission_id} landed at {_position(point)}: "
                         f"already on the ground ({reason})")
            return None
        try:
            return self._plan_to(point, "landing")
        except MissionError:
            self.committed = None
            raise

    def _plan_leg(
        self, why: str = "", start: tuple[Vector3, float | None] | None = None
    ) -> LegReport:
        """Plan the current leg through every round, from ``start`` (position m, heading rad)
        or else from the vehicle's position and heading.

        Waypoints the vehicle is already at are passed; with all of them passed the mission
        is done at once.
        """
        assert self.mission is not None and self.position_m is not None
        waypoints = self.mission.waypoints_m
        while self.leg < len(waypoints) and self._reached(waypoints[self.leg]):
            self.leg += 1
        if self.leg == len(waypoints):
            self.leg -= 1
            self._finish(f"mission {self.mission.mission_id} done: already at its waypoints")
            return LegReport(self.leg_id, 0, self.detail)
        return self._plan_to(waypoints[self.leg], why, start)

    def _plan_to(
        self, goal_m: Vector3, why: str = "", start: tuple[Vector3, float | None] | None = None
    ) -> LegReport:
        """Plan the task under way (``state``) to ``goal_m`` through every round and commit
        the winner, from ``start`` (position m, heading rad) or else from the vehicle's
        position and heading; ``why`` says what the plan is for (in a failure's detail)."""
        assert self.mission is not None and self.position_m is not None
        self.goal_m = goal_m
        # From where the vehicle will be when the plan reaches control, at its speed (a
        # mission replaced while driving must not start from a standstill behind it); from
        # a finished leg's end: at rest there.
        if start is None:
            start_m, start_yaw_rad, start_velocity_m_s = self._lead_start()
        else:
            (start_m, start_yaw_rad), start_velocity_m_s = start, (0.0, 0.0, 0.0)
        if self.airspace.in_no_fly(start_m, self.mission.world):
            # No plan starts inside a geofence: leave it by the nearest point outside.
            exit_m = self.airspace.exit_point_m(start_m, self.mission.world)
            if exit_m is None:
                raise self._failure("in_no_fly", f"{why or 'plan'}: no way out of the no-fly "
                                    f"volume at {_position(start_m)}")
            start_m = exit_m
        behaviour = Behaviour(self.plan_function, self.config)
        request = PlanRequest(
            start_m=start_m,
            goal_m=goal_m,
            world=self.mission.world,
            request_id=self.leg_id,
            no_go_areas=self.mission.no_go_areas,
        )
        outcome: Outcome = behaviour.begin(request)
        verdict: TrajectoryResult | None = None
        while outcome.kind == "indices" and outcome.indices is not None:
            # Stamped now: control refuses a trajectory whose stamp is older than its timeout.
            # The vehicle's heading: a leg that starts where the last one turned away (a
            # corner, a resume after manual driving) must leave along it, not across it.
            indices = msgspec.structs.replace(
                outcome.indices,
                stamp_s=self.now_s(),
                world=self.mission.world,
                start_yaw_rad=start_yaw_rad,
                start_velocity_m_s=start_velocity_m_s,
                moving_objects=self.moving_objects,
                no_go_areas=self.mission.no_go_areas,
            )
            self.publish_indices(indices)
            try:
                verdict = self.generate(indices)
            except MissionError as error:
                raise self._failure(error.code, self._about(error.detail, why)) from None
            outcome = behaviour.on_verdict(verdict)
        if outcome.kind != "accepted" or outcome.result is None:
            if self._waits_for_moving_objects(verdict):
                return self._wait_for_moving_objects(self._about(outcome.detail, why),
                                                     behaviour.round + 1)
            raise self._failure(outcome.error_code or "no_trajectory",
                                self._about(outcome.detail, why))
        assert verdict is not None and verdict.trajectory is not None  # accepted: an "ok" verdict
        self.waiting_since_s = None
        self._commit(verdict.trajectory)
        result = outcome.result
        count = len(self.mission.waypoints_m)
        if self.state == "returning":
            self.detail = (
                f"returning to the start {_position(goal_m)} ({self.leg_id}): {self.reason}"
            )
        elif self.state == "landing":
            self.detail = f"landing at {_position(goal_m)} ({self.leg_id}): {self.reason}"
        else:
            self.detail = f"leg {self.leg + 1}/{count} ({self.leg_id})"
        summary = (
            f"{self.detail}: drive {result.length_m.drive_m:.0f} m, fly "
            f"{result.length_m.fly_m:.0f} m, {len(result.takeoff_points_m)} take-off(s), "
            f"{result.energy_j / 1000:.1f} kJ, {result.duration_s:.0f} s, "
            f"{behaviour.round + 1} round(s)"
        )
        return LegReport(self.leg_id, behaviour.round + 1, summary)

    def _waits_for_moving_objects(self, verdict: TrajectoryResult | None) -> bool:
        """Whether a task that found no trajectory waits for moving objects to clear: every
        candidate of the last round was blocked by a predicted volume (young tracks predict
        wide: a walker first seen 20 m off can block a lane for a few scans), the vehicle
        stands or can brake along the task's commit on the ground (``_stop``), and it has
        waited less than ``MOVING_OBJECT_WAIT_LIMIT_S``. Otherwise the failed plan fails the
        task, which stops the vehicle."""
        if verdict is None or not verdict.candidates:
            return False
        if not all(candidate.is_blocked_by_moving_object for candidate in verdict.candidates):
            return False
        if self._is_moving() and self._stop() is None:
            return False
        since_s = self.waiting_since_s
        return since_s is None or self.now_s() - since_s < MOVING_OBJECT_WAIT_LIMIT_S

    def _is_moving(self) -> bool:
        return math.hypot(self.velocity_m_s[0], self.velocity_m_s[1]) >= MOVING_M_S

    def _stop(self) -> Trajectory | None:
        """The moving vehicle's stop along the task's commit (``stopping.stop_along``,
        plan ``<task>.stop``), or None: no commit of this task, none on the ground where the
        vehicle is, or no stop deceleration."""
        committed = self.committed
        if (
            committed is None
            or self.mission is None
            or committed.mission_id != self.mission.mission_id
            or self.position_m is None
            or self.stop_deceleration_m_s2 <= 0.0
        ):
            return None
        trajectory = committed.trajectory
        plan_id = f"{self.leg_id}.stop"
        if trajectory.plan_id == plan_id:
            return trajectory  # braking already: the car is on it
        now_s = self.now_s()
        speed = math.hypot(self.velocity_m_s[0], self.velocity_m_s[1])
        return stop_along(
            trajectory,
            now_s - trajectory.stamp_s,
            self.position_m,
            speed,
            self.stop_deceleration_m_s2,
            plan_id,
            ahead_m=speed * max(0.0, now_s - self.position_s),
        )

    def _wait_for_moving_objects(self, detail: str, rounds: int) -> LegReport:
        """Stand, or brake along the commit to a stop (committed as ``<task>.stop``, which
        is no task's arrival), and plan the task again after ``MOVING_OBJECT_RETRY_S``."""
        now_s = self.now_s()
        if self.waiting_since_s is None:
            self.waiting_since_s = now_s
        self.retry_at_s = now_s + MOVING_OBJECT_RETRY_S
        stop = self._stop() if self._is_moving() else None
        task = {"returning": "return", "landing": "landing"}.get(self.state, f"leg {self.leg + 1}")
        waited_s = now_s - self.waiting_since_s
        doing = "stopping" if stop is not None else "waiting"
        self.detail = (f"{task} ({self.leg_id}): {doing} for moving objects to clear "
                       f"({waited_s:.0f} s so far): {detail}")
        if stop is None:
            self.committed = None
        elif self.committed is None or stop is not self.committed.trajectory:
            self._commit(stop)
        return LegReport(self.leg_id, rounds, self.detail)

    @staticmethod
    def _about(detail: str, why: str) -> str:
        """``detail`` prefixed with what the plan was for, if anything."""
        return f"{why}: {detail}" if why else detail

    def _lead_start(self) -> tuple[Vector3, float | None, Vector3]:
        """The vehicle's position (m), heading (rad) and velocity (m/s) ``replan_lead_s``
        from now, carried on at its velocity and yaw rate; where it is when it stands.
        A fixed lead: one learnt from slow plans (up to 5 s) put the start of a plan from a
        car at 4 m/s 20 m ahead, inside a building (the fault suite's loop)."""
        assert self.position_m is not None
        position, velocity, lead = self.position_m, self.velocity_m_s, self.replan_lead_s
        if lead == 0.0 or math.hypot(velocity[0], velocity[1]) < MOVING_M_S:
            return position, self.yaw_rad, velocity
        turn = self.yaw_rate_rad_s * lead
        # Along the chord of the arc the yaw rate bends the path into (its midpoint heading).
        chord = _rotated(velocity, turn / 2.0)
        ahead = (
            position[0] + chord[0] * lead,
            position[1] + chord[1] * lead,
            max(0.0, position[2] + velocity[2] * lead),
        )
        turned = (*_rotated(velocity, turn), velocity[2])
        yaw = None if self.yaw_rad is None else wrap_angle(self.yaw_rad + turn)
        return ahead, yaw, turned

    def _commit(self, trajectory: Trajectory) -> None:
        """Authorise ``trajectory`` for the current leg and hand it to control."""
        assert self.mission is not None
        commit = CommittedTrajectory(
            mission_id=self.mission.mission_id,
            leg_index=self.leg,
            trajectory=trajectory,
            stamp_s=self.now_s(),
        )
        # Stand behind it before control can ask (control checks every commit it receives).
        self.committed = commit
        self.publish_commit(commit)

    def commit_for(self, query: CommitQuery) -> CommittedTrajectory:
        """The commit decision stands behind for ``query``'s mission and leg, for control's
        check; raises ``MissionError`` "not_committed" naming what decision has instead.

        Safe from any thread: it reads ``committed`` once.
        """
        committed = self.committed
        if committed is None:
            raise MissionError("not_committed", "decision has no committed trajectory")
        if (committed.mission_id, committed.leg_index) != (query.mission_id, query.leg_index):
            raise MissionError(
                "not_committed",
                f"decision's commit is mission {committed.mission_id!r} leg "
                f"{committed.leg_index}, not mission {query.mission_id!r} leg {query.leg_index}",
            )
        return committed

    def _failure(self, code: str, detail: str) -> MissionError:
        """Mark the mission failed; the error to raise."""
        task = {"returning": "return", "landing": "landing"}.get(self.state, f"leg {self.leg + 1}")
        self.detail = f"{task} ({self.leg_id}): {detail}"
        self.state = "failed"
        self.failure_code = code
        self.waiting_since_s = None
        return MissionError(code, self.detail)
