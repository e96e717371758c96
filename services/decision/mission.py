"""Missions: visit waypoints leg by leg, each leg the behaviour decision's task (claim 1).

A leg is planned from where the vehicle is to its waypoint; the behaviour decision issues
rounds of motion indices until trajectory accepts one or the rounds run out. Trajectory only
answers; decision authorises the winner ([0057]): it commits it for control
(``CommittedTrajectory``: mission id, leg, trajectory) and stands behind it (``committed``)
until the next commit or the end of the task. The runner then waits until control reports
the leg's trajectory driven to within ``arrival_tolerance_m`` and starts the next leg. A
manual takeover (``TaskCommand`` "terminate") ends the mission and withdraws the commit;
"replan" plans the current leg again from the vehicle's position and commits anew.

Pure: planning, trajectory generation and publishing are collaborators passed in; the bus
shell calls every method from one thread, except ``commit_for`` (safe from any thread).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import msgspec

from schemas.base import Vector3
from schemas.planning import (
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionState,
    MotionIndices,
    PlanRequest,
    Progress,
    TaskCommand,
    Trajectory,
    TrajectoryResult,
)
from services.decision.behaviour import Behaviour, Outcome, PlanFunction
from services.decision.config import DecisionConfig

Generate = Callable[[MotionIndices], TrajectoryResult]
"""Asks trajectory for a verdict on one round of motion indices; raises ``MissionError``."""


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



class MissionRunner:
    """Runs one mission at a time; ``state`` says where it is, ``detail`` why.

    ``arrival_tolerance_m``: a leg is done when control reports less than this to go (m);
    ``now_s``: the service's clock (s), which stamps the motion indices and commits;
    ``publish_commit``: hands an authorised trajectory to control.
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
    ) -> None:
        self.plan_function = plan_function
        self.now_s = now_s
        self.config = config
        self.generate = generate
        self.publish_indices = publish_indices
        self.publish_commit = publish_commit
        self.committed: CommittedTrajectory | None = None
        """The trajectory decision stands behind (None: none, or the task ended)."""
        self.arrival_tolerance_m = arrival_tolerance_m
        self.state: MissionState = "idle"
        self.detail = ""
        self.mission: Mission | None = None
        self.leg = 0
        self.position_m: Vector3 | None = None

    @property
    def leg_id(self) -> str:
        """The id of the current leg: the plan id its motion indices and trajectory carry."""
        assert self.mission is not None
        return f"{self.mission.mission_id}.{self.leg}"

    def on_position(self, position_m: Vector3) -> None:
        """The vehicle's latest position (m, world frame)."""
        self.position_m = position_m

    def start(self, mission: Mission) -> LegReport:
        """Start ``mission`` with its first leg; raise ``MissionError`` if it cannot start.

        A mission already running is replaced (the operator's latest word counts).
        """
        if self.position_m is None:
            raise MissionError("no_state", "the vehicle's position is not known yet")
        self.mission = mission
        self.leg = 0
        return self._plan_leg()

    def _reached(self, waypoint_m: Vector3) -> bool:
        """True when the vehicle is within the arrival tolerance of ``waypoint_m``."""
        assert self.position_m is not None
        return math.dist(self.position_m, waypoint_m) <= self.arrival_tolerance_m

    def on_progress(self, progress: Progress) -> LegReport | None:
        """Control's progress; at the end of a leg start the next (its report, or None)."""
        if self.state != "driving" or self.mission is None or progress.plan_id != self.leg_id:
            return None
        if progress.distance_to_go_m > self.arrival_tolerance_m:
            return None
        if self.leg + 1 >= len(self.mission.waypoints_m):
            self.state = "done"
            self.detail = f"mission {self.mission.mission_id} done"
            return None
        self.leg += 1
        try:
            return self._plan_leg()
        except MissionError:
            return None  # state and detail say why

    def on_task(self, command: TaskCommand) -> LegReport | None:
        """A task command from control: terminate the mission, or plan the leg again."""
        if self.state != "driving":
            return None
        if command.action == "terminate":
            self.state = "terminated"
            self.detail = f"terminated: {command.reason}"
            self.committed = None
            return None
        try:
            return self._plan_leg()
        except MissionError:
            return None

    def _plan_leg(self) -> LegReport:
        """Plan the current leg from the vehicle's position through every round.

        Waypoints the vehicle is already at are passed; with all of them passed the mission
        is done at once.
        """
        assert self.mission is not None and self.position_m is not None
        waypoints = self.mission.waypoints_m
        while self.leg < len(waypoints) and self._reached(waypoints[self.leg]):
            self.leg += 1
        if self.leg == len(waypoints):
            self.leg -= 1
            self.state = "done"
            self.detail = f"mission {self.mission.mission_id} done: already at its waypoints"
            return LegReport(self.leg_id, 0, self.detail)
        behaviour = Behaviour(self.plan_function, self.config)
        request = PlanRequest(
            start_m=self.position_m,
            goal_m=self.mission.waypoints_m[self.leg],
            world=self.mission.world,
            request_id=self.leg_id,
        )
        outcome: Outcome = behaviour.begin(request)
        verdict: TrajectoryResult | None = None
        while outcome.kind == "indices" and outcome.indices is not None:
            # Stamped now: control refuses a trajectory whose stamp is older than its timeout.
            indices = msgspec.structs.replace(
                outcome.indices, stamp_s=self.now_s(), world=self.mission.world
            )
            self.publish_indices(indices)
            try:
                verdict = self.generate(indices)
            except MissionError as error:
                raise self._failure(error.code, error.detail) from None
            outcome = behaviour.on_verdict(verdict)
        if outcome.kind != "accepted" or outcome.result is None:
            raise self._failure(outcome.error_code or "no_trajectory", outcome.detail)
        assert verdict is not None and verdict.trajectory is not None  # accepted: an "ok" verdict
        self._commit(verdict.trajectory)
        self.state = "driving"
        result = outcome.result
        self.detail = f"leg {self.leg + 1}/{len(self.mission.waypoints_m)} ({self.leg_id})"
        summary = (
            f"{self.detail}: drive {result.length_m.drive_m:.0f} m, fly "
            f"{result.length_m.fly_m:.0f} m, {len(result.takeoff_points_m)} take-off(s), "
            f"{result.energy_j / 1000:.1f} kJ, {result.duration_s:.0f} s, "
            f"{behaviour.round + 1} round(s)"
        )
        return LegReport(self.leg_id, behaviour.round + 1, summary)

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
        self.state = "failed"
        self.detail = f"leg {self.leg + 1} ({self.leg_id}): {detail}"
        return MissionError(code, self.detail)
