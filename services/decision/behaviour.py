"""Behaviour decision (claim 1): from a plan to motion indices, re-issues, termination.

Decisions: *ground* when the whole plan is driven; *air* when the vehicle starts airborne;
*take-off* and *landing* at the points the graph search chose. A ``Behaviour`` runs one task:

- ``begin(request)`` plans and issues round 0 of motion indices;
- ``on_verdict(result)`` accepts a feasible trajectory, or after a "none" verdict re-plans and
  issues the next round, cycling through three remedies: more clearance
  (``clearance_step_m`` more), another take-off point (the failed take-off point is
  forbidden: the first air cell above it, which every take-off from it climbs through, is
  blocked; and ``thre`` times ``takeoff_threshold_factor``, so the ground search goes on
  longer before it takes off), and the failed segment forbidden (its interior cells
  blocked; only when the verdict names the segment). After ``max_rounds`` re-issues the
  task fails with the verdict's reasons;
- ``on_manual_takeover(reason)`` terminates the task; later verdicts are ignored.

Pure: the planner is passed in as a function, nothing here touches the bus or a clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from schemas.base import Vector3
from schemas.planning import MotionIndices, PlanRequest, PlanResult, TrajectoryResult
from services.decision.config import DecisionConfig, with_overrides
from services.decision.planner import PlanError

PlanFunction = Callable[[PlanRequest, DecisionConfig, list[Vector3]], PlanResult]
"""Plans a request under a config with extra forbidden points (m); raises ``PlanError``."""

DecisionKind = Literal["ground", "air", "takeoff", "landing"]
Remedy = Literal["clearance", "takeoff_point", "forbid_segment"]
REMEDIES: tuple[Remedy, ...] = ("clearance", "takeoff_point", "forbid_segment")


def decisions(result: PlanResult, start_airborne: bool) -> list[DecisionKind]:
    """The decisions of a plan in order, e.g. ``["ground", "takeoff", "air", "landing", ...]``."""
    kinds: list[DecisionKind] = []
    for index, segment in enumerate(result.segments):
        if segment.mode == "drive":
            kinds.append("ground")
            continue
        if segment.points_m[0][2] == 0.0 and not (index == 0 and start_airborne):
            kinds.append("takeoff")
        kinds.append("air")
        if segment.points_m[-1][2] == 0.0 and len(segment.points_m) > 1:
            kinds.append("landing")
    return kinds


@dataclass(frozen=True)
class Outcome:
    """What the behaviour decision says after an event.

    ``kind``: "indices" (send ``indices`` to trajectory), "accepted" (a feasible trajectory
    came back), "failed" (no plan, or every round failed; ``detail`` says why),
    "terminated" (manual takeover), "ignored" (an event for no running task).
    """

    kind: Literal["indices", "accepted", "failed", "terminated", "ignored"]
    indices: MotionIndices | None = None
    result: PlanResult | None = None
    decisions: list[DecisionKind] = field(default_factory=list)
    detail: str = ""
    error_code: str | None = None


class Behaviour:
    """One task of the behaviour decision; see the module docstring for the protocol."""

    def __init__(self, plan_function: PlanFunction, config: DecisionConfig) -> None:
        self.plan_function = plan_function
        self.base_config = config
        self.state: Literal["idle", "active", "done", "failed", "terminated"] = "idle"
        self.round = 0
        self.request: PlanRequest | None = None
        self.config = config
        self.forbidden_m: list[Vector3] = []
        self.last_result: PlanResult | None = None
        self.plan_id = "plan"

    def begin(self, request: PlanRequest) -> Outcome:
        """Start a task: plan ``request`` and issue round 0."""
        self.request = request
        self.round = 0
        self.config = self.base_config
        self.forbidden_m = []
        self.plan_id = request.request_id or "plan"
        self.state = "active"
        return self._issue(remedy=None)

    def on_verdict(self, verdict: TrajectoryResult) -> Outcome:
        """Take trajectory's verdict on the current round."""
        if self.state != "active":
            return Outcome("ignored", detail=f"no active task (state {self.state})")
        if verdict.verdict == "ok":
            self.state = "done"
            return Outcome("accepted", result=self.last_result)
        reasons = "; ".join(f"{c.planner}: {c.verdict} {c.reason}".strip()
                            for c in verdict.candidates) or "no candidate"
        if self.round >= self.base_config.behaviour.max_rounds:
            self.state = "failed"
            return Outcome("failed", detail=f"no feasible trajectory after {self.round + 1} "
                           f"rounds of motion indices ({reasons})", error_code="no_trajectory")
        remedy = REMEDIES[self.round % len(REMEDIES)]
        if remedy == "forbid_segment" and not self._forbid(verdict.failed_segment):
            remedy = "clearance"
        if remedy == "takeoff_point":
            self._forbid_takeoffs(verdict.failed_segment)
        self.round += 1
        return self._issue(remedy)

    def on_manual_takeover(self, reason: str) -> Outcome:
        """The driver took over: the task ends here and no more indices are issued."""
        if self.state != "active":
            return Outcome("ignored", detail=f"no active task (state {self.state})")
        self.state = "terminated"
        return Outcome("terminated", detail=f"manual takeover: {reason}")

    def _forbid(self, segment_index: int | None) -> bool:
        """Forbid the interior points of the failed segment; False if there is none to forbid."""
        result = self.last_result
        if result is None or segment_index is None or segment_index >= len(result.segments):
            return False
        points = result.segments[segment_index].points_m[1:-1]
        if not points:
            return False
        self.forbidden_m.extend(points)
        return True

    def _forbid_takeoffs(self, segment_index: int | None) -> None:
        """Forbid the take-off of the failed segment, or every take-off of the plan when the
        verdict names no flight that starts on the ground.

        Take-offs are vertical, so a flight's second point is the air cell straight above its
        take-off point: blocking it removes that point from the ground search's choice.
        """
        result = self.last_result
        if result is None:
            return
        flights = [segment for segment in result.segments
                   if segment.mode == "fly" and len(segment.points_m) > 1
                   and segment.points_m[0][2] == 0.0]
        if segment_index is not None and segment_index < len(result.segments):
            named = result.segments[segment_index]
            if any(named is flight for flight in flights):
                flights = [named]
        self.forbidden_m.extend(flight.points_m[1] for flight in flights)

    def _issue(self, remedy: Remedy | None) -> Outcome:
        """Apply ``remedy`` to the config, plan, and turn the plan into motion indices."""
        assert self.request is not None
        search = self.config.search
        if remedy == "clearance":
            step = self.base_config.behaviour.clearance_step_m
            self.config = with_overrides(self.config, {"search.clearance_m": min(
                100.0, search.clearance_m + step)})
        elif remedy == "takeoff_point":
            factor = self.base_config.behaviour.takeoff_threshold_factor
            self.config = with_overrides(self.config, {"search.takeoff_threshold": min(
                10_000_000, max(search.takeoff_threshold + 1,
                                round(search.takeoff_threshold * factor)))})
        try:
            result = self.plan_function(self.request, self.config, list(self.forbidden_m))
        except PlanError as error:
            self.state = "failed"
            return Outcome("failed", detail=f"round {self.round}: {error.detail}",
                           error_code=error.code)
        if result.status != "ok" or not result.segments:
            self.state = "failed"
            return Outcome("failed", result=result, error_code="budget",
                           detail=f"round {self.round}: the search ran out of its budget")
        self.last_result = result
        indices = MotionIndices(
            plan_id=self.plan_id,
            round=self.round,
            segments=result.segments,
            takeoff_points_m=result.takeoff_points_m,
            landing_points_m=result.landing_points_m,
            clearance_m=self.config.search.clearance_m,
        )
        return Outcome("indices", indices=indices, result=result,
                       decisions=decisions(result, self.request.start_m[2] > 0.0))
