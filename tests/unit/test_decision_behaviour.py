"""Behaviour decision: decisions, motion indices, re-issue rounds, failure, manual takeover."""

from __future__ import annotations

from schemas.base import Vector3
from schemas.planning import CandidateSummary, PlanRequest, PlanResult, TrajectoryResult
from services.decision.behaviour import Behaviour
from services.decision.config import DecisionConfig, with_overrides
from services.decision.planner import HybridPlanner, PlanError, with_forbidden
from tests.unit.decision_worlds import grid_from_ascii
from tests.vehicle_support import VEHICLE

# A 6 m wall across the map at x = 20: every trip across it flies.
GRID = grid_from_ascii("\n".join(["." * 20 + "#" + "." * 39] * 11), 12, 6)
CONFIG = with_overrides(
    DecisionConfig(),
    {
        "search.takeoff_threshold": 20,
        "search.direct_flight_distance_m": 5.0,
        "behaviour.max_rounds": 3,
    },
)
TRIP = PlanRequest(start_m=(3.5, 5.5, 0.0), goal_m=(56.5, 5.5, 0.0), request_id="trip")
NONE = TrajectoryResult(
    verdict="none",
    trajectory=None,
    round=0,
    planning_time_s=0.1,
    candidates=[CandidateSummary(planner="ompl", verdict="collision", reason="hits the wall")],
    failed_segment=1,
)


class Recorder:
    """A plan function that records the configs it was called with."""

    def __init__(self) -> None:
        self.calls: list[tuple[DecisionConfig, list[Vector3]]] = []

    def __call__(
        self, request: PlanRequest, config: DecisionConfig, forbidden: list[Vector3]
    ) -> PlanResult:
        self.calls.append((config, forbidden))
        return HybridPlanner(with_forbidden(GRID, forbidden), config, VEHICLE).plan(request)


def test_first_round_issues_the_plan_with_its_decisions() -> None:
    behaviour = Behaviour(Recorder(), CONFIG)
    outcome = behaviour.begin(TRIP)
    assert outcome.kind == "indices" and outcome.indices is not None
    assert outcome.indices.round == 0 and outcome.indices.plan_id == "trip"
    assert outcome.decisions == ["ground", "takeoff", "air", "landing", "ground"]
    assert outcome.indices.takeoff_points_m == [(19.5, 5.5, 0.0)]


def test_ground_only_plan_is_a_ground_decision_and_airborne_start_an_air_one() -> None:
    behaviour = Behaviour(Recorder(), CONFIG)
    near = PlanRequest(start_m=(3.5, 5.5, 0.0), goal_m=(10.5, 2.5, 0.0))
    assert behaviour.begin(near).decisions == ["ground"]
    airborne = PlanRequest(start_m=(18.5, 5.5, 8.0), goal_m=(22.5, 5.5, 0.0))
    assert behaviour.begin(airborne).decisions == ["air", "landing"]


def test_none_verdicts_cycle_remedies_then_fail_clearly() -> None:
    recorder = Recorder()
    behaviour = Behaviour(recorder, CONFIG)
    behaviour.begin(TRIP)
    first = behaviour.on_verdict(NONE)
    assert first.kind == "indices" and first.indices is not None
    assert first.indices.round == 1 and first.indices.clearance_m == 0.5
    second = behaviour.on_verdict(NONE)
    assert second.indices is not None and second.indices.round == 2
    assert recorder.calls[2][0].search.takeoff_threshold == 40
    # "Another take-off point" really is another one: the failed one is forbidden.
    assert first.indices.takeoff_points_m == [(19.5, 5.5, 0.0)]
    assert second.indices.takeoff_points_m and (19.5, 5.5, 0.0) not in (
        second.indices.takeoff_points_m
    )
    assert (19.5, 5.5, 1.0) in recorder.calls[2][1]
    third = behaviour.on_verdict(NONE)
    assert third.indices is not None and third.indices.round == 3
    assert recorder.calls[3][1], "the failed fly segment is forbidden"
    assert third.result is not None and third.result.segments != first.result.segments  # type: ignore[union-attr]
    failed = behaviour.on_verdict(NONE)
    assert failed.kind == "failed" and failed.error_code == "no_trajectory"
    assert "hits the wall" in failed.detail and "4 rounds" in failed.detail
    assert behaviour.on_verdict(NONE).kind == "ignored"


def test_feasible_verdict_accepts() -> None:
    behaviour = Behaviour(Recorder(), CONFIG)
    behaviour.begin(TRIP)
    ok = TrajectoryResult(
        verdict="ok", trajectory=None, candidates=[], round=0, planning_time_s=0.1
    )
    assert behaviour.on_verdict(ok).kind == "accepted"


def test_manual_takeover_terminates_the_task() -> None:
    behaviour = Behaviour(Recorder(), CONFIG)
    behaviour.begin(TRIP)
    outcome = behaviour.on_manual_takeover("RC switch to manual")
    assert outcome.kind == "terminated" and "RC switch" in outcome.detail
    assert behaviour.on_verdict(NONE).kind == "ignored"
    assert behaviour.on_manual_takeover("again").kind == "ignored"


def test_planning_error_fails_the_task_with_its_code() -> None:
    def refuse(
        request: PlanRequest, config: DecisionConfig, forbidden: list[Vector3]
    ) -> PlanResult:
        raise PlanError("unreachable", "no path")

    outcome = Behaviour(refuse, CONFIG).begin(TRIP)
    assert outcome.kind == "failed" and outcome.error_code == "unreachable"
