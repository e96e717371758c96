"""Decision and perception's tracks: every plan carries them; a commit one of them is
predicted to hit is re-planned."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from schemas.planning import (
    CandidateSummary,
    Mission,
    MotionIndices,
    Progress,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from services.decision.config import DecisionConfig
from services.decision.mission import (
    MOVING_OBJECT_RETRY_S,
    MOVING_OBJECT_WAIT_LIMIT_S,
    MissionError,
    MissionRunner,
)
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


def runner_for(
    trajectory: Callable[[MotionIndices], TrajectoryResult],
    now_s: Callable[[], float] = lambda: NOW_S,
) -> MissionRunner:
    config = DecisionConfig()
    planner = HybridPlanner(grid_from_ascii(FIELD, layers=6, wall_layers=3), config, VEHICLE)
    return MissionRunner(
        lambda request, round_config, forbidden: planner.plan(request, round_config),
        config,
        trajectory,
        lambda indices: None,
        1.0,
        now_s,
        publish_commit=lambda commit: None,
        airspace=Airspace(lambda world: planner.grid, VEHICLE),
        publish_failsafe=lambda event: None,
        max_abort_replans=2,
        body_radius_m=0.8,
        stop_deceleration_m_s2=VEHICLE.ground.max_deceleration_m_s2,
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


class BlockedUntil:
    """A trajectory service that finds every candidate blocked by a walker's predicted volume
    until ``clear_s`` (s, the runner's clock), then answers as ``StraightTrajectory``;
    ``static`` adds a candidate that hits a wall instead."""

    def __init__(self, clock: list[float], clear_s: float, static: bool = False) -> None:
        self.clock, self.clear_s, self.static = clock, clear_s, static
        self.straight = StraightTrajectory()
        self.blocked_rounds = 0
        self.runner: MissionRunner | None = None
        self.starts: list[tuple[float, float, float]] = []
        """Where each blocked round's motion indices start (m)."""
        self.committed_while_planning: list[str | None] = []
        """What ``runner`` had committed at each round (its plan id), when ``runner`` is set."""

    def __call__(self, indices: MotionIndices) -> TrajectoryResult:
        if self.runner is not None:
            committed = self.runner.committed
            self.committed_while_planning.append(
                committed.trajectory.plan_id if committed is not None else None
            )
        if self.clock[0] >= self.clear_s:
            return self.straight(indices)
        self.blocked_rounds += 1
        self.starts.append(indices.segments[0].points_m[0])
        candidates = [
            CandidateSummary(
                planner="line",
                verdict="collision",
                reason="collision at t=4.0 s (10.0, 1.5, 0.0) with moving object pedestrian 1",
                is_blocked_by_moving_object=True,
            )
        ]
        if self.static:
            candidates.append(
                CandidateSummary(planner="arc", verdict="collision", reason="collision: wall")
            )
        return TrajectoryResult(
            verdict="none",
            trajectory=None,
            candidates=candidates,
            round=indices.round,
            planning_time_s=0.01,
            reason=f"no feasible trajectory among {len(candidates)} candidates",
        )


def test_a_standing_vehicle_waits_for_moving_objects_to_clear_then_goes() -> None:
    """Every candidate blocked by a walker's predicted volume (a young track predicts wide):
    the mission waits without a commit and is planned again at the first tracks a second
    later, until the way is clear."""
    clock = [NOW_S]
    blocked = BlockedUntil(clock, clear_s=NOW_S + 1.5)
    runner = runner_for(blocked, lambda: clock[0])
    runner.on_position((1.5, 1.5, 0.0))
    report = runner.start(Mission(mission_id="m", waypoints_m=[(28.5, 1.5, 0.0)]))
    assert "waiting for moving objects to clear (0 s so far)" in report.summary
    assert runner.status().state == "driving" and runner.committed is None
    rounds = blocked.blocked_rounds
    clock[0] = NOW_S + MOVING_OBJECT_RETRY_S - 0.01
    assert runner.on_objects([]) is None and blocked.blocked_rounds == rounds
    clock[0] = NOW_S + MOVING_OBJECT_RETRY_S
    report = runner.on_objects([])
    assert report is not None and "waiting for moving objects to clear (1 s so far)" in (
        report.summary
    )
    assert blocked.blocked_rounds > rounds and runner.committed is None
    clock[0] = NOW_S + 2.0
    report = runner.on_objects([])
    assert report is not None and report.summary.startswith("leg 1/1 (m.0)")
    assert runner.committed is not None and runner.status().state == "driving"


def test_waiting_for_moving_objects_ends_in_failure_at_its_limit() -> None:
    clock = [NOW_S]
    runner = runner_for(BlockedUntil(clock, clear_s=float("inf")), lambda: clock[0])
    runner.on_position((1.5, 1.5, 0.0))
    runner.start(Mission(mission_id="m", waypoints_m=[(28.5, 1.5, 0.0)]))
    clock[0] = NOW_S + MOVING_OBJECT_WAIT_LIMIT_S - 0.5
    runner.on_objects([])
    assert runner.status().state == "driving"
    clock[0] = NOW_S + MOVING_OBJECT_WAIT_LIMIT_S - 0.5 + MOVING_OBJECT_RETRY_S
    assert runner.on_objects([]) is None
    status = runner.status()
    assert status.state == "failed" and "no feasible trajectory" in status.detail


def test_a_moving_car_brakes_along_its_commit_waits_and_goes_on() -> None:
    """A walker steps onto the lane ahead of a car at 3 m/s: decision commits a stop along the
    path the car follows (the motor's 3 m/s², 1.5 m, 1 s) before it re-plans (planning takes
    seconds), and every re-planned candidate is blocked by the walker's predicted volume:
    the car stops, waits standing, and the leg is planned again from there once the way is
    clear. A moving car's failed re-plan failed its mission before."""
    clock = [NOW_S]
    blocked = BlockedUntil(clock, clear_s=NOW_S)
    runner = runner_for(blocked, lambda: clock[0])
    runner.on_position((1.5, 1.5, 0.0))
    runner.start(Mission(mission_id="m", waypoints_m=[(28.5, 1.5, 0.0)]))
    clock[0] = NOW_S + 1.0
    blocked.clear_s = math.inf
    runner.on_position((5.5, 1.5, 0.0), 0.0, (3.0, 0.0, 0.0))
    blocked.runner = runner
    report = runner.on_objects([track((10.0, 1.5, 0.0), stamp_s=clock[0])])
    assert report is not None and "stopping for moving objects to clear" in report.summary
    assert blocked.committed_while_planning[0] == "m.0.stop"  # braking while it plans
    assert blocked.starts[0][:2] == (7.5, 1.5)  # from where the stop ends (its cell), at rest
    stop = runner.committed
    assert stop is not None and stop.trajectory.plan_id == "m.0.stop"
    assert stop.leg_index == 0 and stop.trajectory.stamp_s == NOW_S  # the same time base
    samples = stop.trajectory.samples
    assert samples[0].t_s == pytest.approx(1.0) and samples[0].position_m == (5.5, 1.5, 0.0)
    assert samples[0].velocity_m_s[0] == pytest.approx(3.0)
    assert samples[-1].t_s == pytest.approx(2.0)
    assert samples[-1].position_m == pytest.approx((7.0, 1.5, 0.0))
    assert samples[-1].velocity_m_s == (0.0, 0.0, 0.0)
    speeds = [sample.velocity_m_s[0] for sample in samples]
    assert speeds == sorted(speeds, reverse=True) and all(s.mode == "drive" for s in samples)
    # Driven to its end, the stop is no arrival: the leg goes on.
    done = Progress(
        plan_id="m.0.stop", segment_index=0, distance_to_go_m=0.0, eta_s=0.0, stamp_s=NOW_S + 2.0
    )
    assert runner.on_progress(done) is None and runner.status().state == "driving"
    # Standing at the stop, still blocked: it waits without a commit.
    clock[0] = NOW_S + 2.0
    runner.on_position((7.0, 1.5, 0.0), 0.0, (0.0, 0.0, 0.0))
    report = runner.on_objects([])
    assert report is not None and "waiting for moving objects to clear (1 s so far)" in (
        report.summary
    )
    assert runner.committed is None
    # The way clear: the leg is planned again from where the car stands.
    blocked.clear_s = NOW_S + 2.5
    clock[0] = NOW_S + 3.0
    report = runner.on_objects([])
    assert report is not None and report.summary.startswith("leg 1/1 (m.0)")
    committed = runner.committed
    assert committed is not None and committed.trajectory.plan_id == "m.0"
    assert blocked.straight.rounds[-1].segments[0].points_m[0][:2] == (7.5, 1.5)


@pytest.mark.parametrize("moving, static", [(True, False), (False, True)])
def test_a_moving_vehicle_or_a_static_collision_does_not_wait(moving: bool, static: bool) -> None:
    """A moving vehicle's failed plan fails the task (which stops it) when it has no commit
    of the task to brake along (a mission sent to a car on the move); so does a round in
    which one candidate hit something that does not move away."""
    clock = [NOW_S]
    runner = runner_for(BlockedUntil(clock, clear_s=float("inf"), static=static), lambda: clock[0])
    runner.on_position((1.5, 1.5, 0.0), 0.0, (2.0, 0.0, 0.0) if moving else (0.0, 0.0, 0.0))
    with pytest.raises(MissionError) as failure:
        runner.start(Mission(mission_id="m", waypoints_m=[(28.5, 1.5, 0.0)]))
    assert failure.value.code == "no_trajectory"
    assert runner.status().state == "failed"
