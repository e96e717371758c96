"""Decision and perception's tracks: every plan carries them; a commit one of them is
predicted to hit is re-planned."""

from __future__ import annotations

from schemas.planning import (
    CandidateSummary,
    Mission,
    MotionIndices,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from services.decision.config import DecisionConfig
from services.decision.mission import MissionRunner
from services.decision.planner import Airspace, HybridPlanner
from tests.unit.decision_worlds import grid_from_ascii
from tests.unit.trajectory_support import track
from tests.vehicle_support import VEHICLE

FIELD = """
..............................
..............................
..............................
"""
NOW_S = 42.0


class StraightTrajectory:
    """A trajectory service answering every round with a 10 s straight line, start to end."""

    def __init__(self) -> None:
        self.rounds: list[MotionIndices] = []

    def __call__(self, indices: MotionIndices) -> TrajectoryResult:
        self.rounds.append(indices)
        start = indices.segments[0].points_m[0]
        end = indices.segments[-1].points_m[-1]
        samples = [
            TrajectorySample(
                t_s=t_s,
                position_m=tuple(  # type: ignore[arg-type]
                    a + (b - a) * t_s / 10.0 for a, b in zip(start, end, strict=True)
                ),
                velocity_m_s=(0.0, 0.0, 0.0),
                yaw_rad=0.0,
                mode="drive",
            )
            for t_s in (0.0, 5.0, 10.0)
        ]
        return TrajectoryResult(
            verdict="ok",
            trajectory=Trajectory(plan_id=indices.plan_id, samples=samples, stamp_s=NOW_S),
            candidates=[CandidateSummary(planner="line", verdict="feasible")],
            round=indices.round,
            planning_time_s=0.01,
        )


def runner_for(trajectory: StraightTrajectory) -> MissionRunner:
    config = DecisionConfig()
    planner = HybridPlanner(grid_from_ascii(FIELD, layers=6, wall_layers=3), config, VEHICLE)
    return MissionRunner(
        lambda request, round_config, forbidden: planner.plan(request, round_config),
        config,
        trajectory,
        lambda indices: None,
        1.0,
        lambda: NOW_S,
        publish_commit=lambda commit: None,
        airspace=Airspace(lambda world: planner.grid, VEHICLE),
        publish_failsafe=lambda event: None,
        max_abort_replans=2,
        body_radius_m=0.8,
    )


def test_plans_carry_the_tracks_and_a_predicted_hit_replans() -> None:
    trajectory = StraightTrajectory()
    runner = runner_for(trajectory)
    runner.on_position((1.5, 1.5, 0.0))
    clear = track((20.0, 2.5, 0.0), track_id=1, stamp_s=NOW_S)  # beside the line, 1 m off
    assert runner.on_objects([clear]) is None  # no mission yet
    runner.start(Mission(mission_id="m", waypoints_m=[(28.5, 1.5, 0.0)]))
    assert len(trajectory.rounds) == 1
    assert runner.on_objects([clear]) is None
    assert len(trajectory.rounds) == 1, "clear of the commit: no re-plan"
    # A walker who will stand on the line 3 s from now (the car is 30 % along it then).
    committed = runner.committed
    assert committed is not None
    at_3_s = committed.trajectory.samples[0].position_m[0] * 0.7 + (
        committed.trajectory.samples[-1].position_m[0] * 0.3
    )
    walker = track((at_3_s, 1.5, 0.0), track_id=2, stamp_s=NOW_S)
    report = runner.on_objects([clear, walker])
    assert report is not None and len(trajectory.rounds) == 2
    assert trajectory.rounds[-1].moving_objects == [clear, walker]
    # Within a second of it, the same hit does not plan again (the clock stands at 42 s).
    assert runner.on_objects([clear, walker]) is None and len(trajectory.rounds) == 2
