"""Missions leg by leg: planning rounds until trajectory accepts, the commit of the winner,
arrival, takeover, re-plan."""

from __future__ import annotations

import pytest

from schemas.planning import (
    CandidateSummary,
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MotionIndices,
    Progress,
    TaskCommand,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from services.decision.config import DecisionConfig
from services.decision.mission import MissionError, MissionRunner
from services.decision.planner import Airspace, HybridPlanner
from tests.unit.decision_worlds import grid_from_ascii
from tests.vehicle_support import VEHICLE

# A river (~) across the map: every leg from the left bank to the right one flies.
RIVER = """
..........~~~.....................................
..........~~~.....................................
..........~~~.....................................
..........~~~.....................................
..........~~~.....................................
"""


def verdict(indices: MotionIndices, feasible: bool) -> TrajectoryResult:
    end = indices.segments[-1].points_m[-1]
    sample = TrajectorySample(
        t_s=0.0, position_m=end, velocity_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0, mode="drive"
    )
    trajectory = Trajectory(plan_id=indices.plan_id, samples=[sample], stamp_s=0.0)
    return TrajectoryResult(
        verdict="ok" if feasible else "none",
        trajectory=trajectory if feasible else None,
        candidates=[
            CandidateSummary(
                planner="dubins",
                verdict="feasible" if feasible else "collision",
                reason="" if feasible else "collision at t=3",
            )
        ],
        round=indices.round,
        planning_time_s=0.01,
    )


class Trajectory_:
    """A trajectory service that refuses the first ``refusals`` rounds of each leg."""

    def __init__(self, refusals: int = 0) -> None:
        self.refusals = refusals
        self.rounds: list[MotionIndices] = []

    def __call__(self, indices: MotionIndices) -> TrajectoryResult:
        self.rounds.append(indices)
        return verdict(indices, feasible=indices.round >= self.refusals)


def runner_for(
    trajectory: Trajectory_,
    published: list[MotionIndices],
    commits: list[CommittedTrajectory] | None = None,
) -> MissionRunner:
    config = DecisionConfig()
    planner = HybridPlanner(grid_from_ascii(RIVER, layers=6, wall_layers=3), config, VEHICLE)

    def plan_round(request, round_config, forbidden):  # type: ignore[no-untyped-def]
        assert forbidden == [] or round_config is not None
        return planner.plan(request, round_config)

    return MissionRunner(
        plan_round,
        config,
        trajectory,
        published.append,
        1.0,
        lambda: 42.0,
        publish_commit=(commits if commits is not None else []).append,
        airspace=Airspace(lambda world: planner.grid, VEHICLE),
        publish_failsafe=lambda event: None,
        max_abort_replans=2,
    )


def progress(plan_id: str, to_go_m: float) -> Progress:
    return Progress(
        plan_id=plan_id, segment_index=0, distance_to_go_m=to_go_m, eta_s=1.0, stamp_s=0.0
    )


def test_two_legs_run_one_after_the_other() -> None:
    trajectory, published = Trajectory_(), []
    runner = runner_for(trajectory, published)
    runner.on_position((1.5, 2.5, 0.0))
    report = runner.start(Mission(mission_id="m", waypoints_m=[(45.5, 2.5, 0.0), (45.5, 0.5, 0.0)]))
    assert report.leg_id == "m.0" and report.rounds == 1
    assert published[0].stamp_s == 42.0
    assert "1 take-off(s)" in report.summary
    assert [segment.mode for segment in published[0].segments] == ["drive", "fly", "drive"]
    assert runner.state == "driving"
    assert runner.on_progress(progress("m.0", 5.0)) is None, "not there yet"
    assert runner.on_progress(progress("other", 0.0)) is None, "not this leg's progress"
    runner.on_position((45.5, 2.5, 0.0))
    second = runner.on_progress(progress("m.0", 0.4))
    assert second is not None and second.leg_id == "m.1"
    assert published[-1].segments[0].points_m[0] == (45.5, 2.5, 0.0)
    assert [segment.mode for segment in published[-1].segments] == ["drive"]
    runner.on_progress(progress("m.1", 0.2))
    assert runner.state == "done"


def not_committed(runner: MissionRunner, mission_id: str, leg_index: int) -> str:
    """The detail of decision's refusal to confirm ``mission_id`` leg ``leg_index``."""
    with pytest.raises(MissionError) as refused:
        runner.commit_for(CommitQuery(mission_id=mission_id, leg_index=leg_index))
    assert refused.value.code == "not_committed"
    return refused.value.detail


def test_each_accepted_leg_is_committed_and_stood_behind_until_the_task_ends() -> None:
    trajectory, published, commits = Trajectory_(refusals=1), [], []
    runner = runner_for(trajectory, published, commits)
    runner.on_position((1.5, 2.5, 0.0))
    assert not_committed(runner, "m", 0) == "decision has no committed trajectory"
    runner.start(Mission(mission_id="m", waypoints_m=[(45.5, 2.5, 0.0), (45.5, 0.5, 0.0)]))
    # Two rounds, one commit: the refused round commits nothing; the winner of the accepted
    # one is committed with the mission, the leg and decision's clock.
    assert len(published) == 2 and len(commits) == 1
    first = commits[0]
    assert (first.mission_id, first.leg_index, first.stamp_s) == ("m", 0, 42.0)
    assert first.trajectory == verdict(published[-1], feasible=True).trajectory
    assert runner.commit_for(CommitQuery(mission_id="m", leg_index=0)) == first
    assert not_committed(runner, "stranger", 0) == (
        "decision's commit is mission 'm' leg 0, not mission 'stranger' leg 0"
    )
    assert "not mission 'm' leg 1" in not_committed(runner, "m", 1)
    runner.on_position((45.5, 2.5, 0.0))
    runner.on_progress(progress("m.0", 0.4))
    assert [(commit.leg_index, commit.trajectory.plan_id) for commit in commits] == [
        (0, "m.0"),
        (1, "m.1"),
    ]
    assert "not mission 'm' leg 0" in not_committed(runner, "m", 0), "the next leg replaces it"
    assert runner.commit_for(CommitQuery(mission_id="m", leg_index=1)) == commits[1]
    runner.on_task(TaskCommand(action="replan", reason="deviation", stamp_s=1.0))
    assert len(commits) == 3, "a re-plan commits anew"
    assert runner.commit_for(CommitQuery(mission_id="m", leg_index=1)) == commits[2]
    runner.on_task(TaskCommand(action="terminate", reason="manual takeover", stamp_s=2.0))
    assert not_committed(runner, "m", 1) == "decision has no committed trajectory"
    assert len(commits) == 3


def test_none_verdicts_are_answered_with_new_rounds() -> None:
    trajectory, published = Trajectory_(refusals=2), []
    runner = runner_for(trajectory, published)
    runner.on_position((1.5, 2.5, 0.0))
    report = runner.start(Mission(mission_id="m", waypoints_m=[(45.5, 2.5, 0.0)]))
    assert report.rounds == 3
    assert [indices.round for indices in published] == [0, 1, 2]
    assert published[1].clearance_m > published[0].clearance_m, "round 1 asks for clearance"


def test_every_round_refused_fails_clearly() -> None:
    trajectory, published = Trajectory_(refusals=100), []
    runner = runner_for(trajectory, published)
    runner.on_position((1.5, 2.5, 0.0))
    with pytest.raises(MissionError) as failure:
        runner.start(Mission(mission_id="m", waypoints_m=[(45.5, 2.5, 0.0)]))
    assert failure.value.code == "no_trajectory"
    assert "no feasible trajectory after 5 rounds" in failure.value.detail
    assert "collision at t=3" in failure.value.detail
    assert runner.state == "failed"


def test_manual_takeover_terminates_and_replan_plans_from_where_the_vehicle_is() -> None:
    trajectory, published = Trajectory_(), []
    runner = runner_for(trajectory, published)
    runner.on_position((1.5, 2.5, 0.0))
    runner.start(Mission(mission_id="m", waypoints_m=[(45.5, 2.5, 0.0)]))
    runner.on_position((5.5, 4.5, 0.0))
    replanned = runner.on_task(TaskCommand(action="replan", reason="deviation", stamp_s=1.0))
    assert replanned is not None and published[-1].segments[0].points_m[0] == (5.5, 4.5, 0.0)
    runner.on_task(TaskCommand(action="terminate", reason="manual takeover", stamp_s=2.0))
    assert runner.state == "terminated" and "manual takeover" in runner.detail
    assert runner.on_progress(progress("m.0", 0.0)) is None
    assert runner.state == "terminated"


def test_no_state_and_an_impossible_goal_are_refused_with_codes() -> None:
    trajectory, published = Trajectory_(), []
    runner = runner_for(trajectory, published)
    with pytest.raises(MissionError) as no_state:
        runner.start(Mission(mission_id="m", waypoints_m=[(45.5, 2.5, 0.0)]))
    assert no_state.value.code == "no_state"
    runner.on_position((1.5, 2.5, 0.0))
    with pytest.raises(MissionError) as outside:
        runner.start(Mission(mission_id="m", waypoints_m=[(99.0, 2.5, 0.0)]))
    assert outside.value.code == "outside_map"
    assert published == []


def test_waypoints_already_reached_are_passed() -> None:
    trajectory, published = Trajectory_(), []
    runner = runner_for(trajectory, published)
    runner.on_position((45.2, 2.5, 0.0))
    report = runner.start(Mission(mission_id="m", waypoints_m=[(45.5, 2.5, 0.0)]))
    assert runner.state == "done" and report.rounds == 0 and published == []
    report = runner.start(Mission(mission_id="n", waypoints_m=[(45.5, 2.5, 0.0), (1.5, 2.5, 0.0)]))
    assert report.leg_id == "n.1" and runner.state == "driving"
