"""Decision on the live map: a new obstacle on the rest of the committed path re-plans the
task around it; one elsewhere (or behind the vehicle) does not."""

from __future__ import annotations

import numpy as np

from landlib.live_map import with_sensed
from schemas.planning import (
    CandidateSummary,
    CommittedTrajectory,
    Mission,
    MotionIndices,
    PlanRequest,
    PlanResult,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from services.decision.config import DecisionConfig
from services.decision.mission import MissionRunner
from services.decision.planner import Airspace, HybridPlanner, grid_for
from services.decision.service import PlanHandler, in_cells
from tests.unit.decision_worlds import LOOP, LOOP_TRIP, grid_from_ascii
from tests.vehicle_support import VEHICLE

FIELD = "\n".join(["." * 30] * 9)
"""Open ground, 30 x 9 cells of 1 m."""


def along_the_path(indices: MotionIndices) -> TrajectoryResult:
    """A verdict "ok" whose samples are the motion indices' points."""
    samples = [
        TrajectorySample(t_s=float(index), position_m=point, velocity_m_s=(0.0, 0.0, 0.0),
                         yaw_rad=0.0, mode="drive")
        for index, point in enumerate(p for segment in indices.segments for p in segment.points_m)
    ]
    return TrajectoryResult(
        verdict="ok",
        trajectory=Trajectory(plan_id=indices.plan_id, samples=samples, stamp_s=0.0),
        candidates=[CandidateSummary(planner="dubins", verdict="feasible", reason="")],
        round=indices.round,
        planning_time_s=0.01,
    )


class LiveMap_:
    """Decision's live map: a planner rebuilt when sensed cells arrive."""

    def __init__(self) -> None:
        self.config = DecisionConfig()
        self.planner = HybridPlanner(grid_from_ascii(FIELD, layers=4, wall_layers=3),
                                     self.config, VEHICLE)

    def sense(self, cells: list[tuple[int, int, int]]) -> np.ndarray:
        """Add ``cells`` to the sensed layer; the cells newly blocked."""
        previous = self.planner.grid
        sensed = np.zeros(previous.shape, dtype=np.bool_)
        for cell in cells:
            sensed[cell] = True
        grid = with_sensed(previous, sensed, VEHICLE.inflation_radius_m)
        self.planner = HybridPlanner(grid, self.config, VEHICLE)
        return np.argwhere(grid.blocked & ~previous.blocked)


def started() -> tuple[MissionRunner, LiveMap_, list[CommittedTrajectory]]:
    live, commits = LiveMap_(), []
    runner = MissionRunner(
        lambda request, config, forbidden: live.planner.plan(request, config),
        live.config,
        along_the_path,
        lambda indices: None,
        1.0,
        lambda: 0.0,
        publish_commit=commits.append,
        airspace=Airspace(lambda world: live.planner.grid, VEHICLE),
        publish_failsafe=lambda event: None,
        max_abort_replans=2,
    )
    runner.on_position((1.5, 4.5, 0.0))
    runner.start(Mission(mission_id="m", waypoints_m=[(27.5, 4.5, 0.0)]))
    assert {sample.position_m[1] for sample in commits[-1].trajectory.samples} == {4.5}
    return runner, live, commits


def test_a_new_obstacle_on_the_path_ahead_is_planned_around() -> None:
    runner, live, commits = started()
    runner.on_position((5.5, 4.5, 0.0))
    wall = [(14, j, k) for j in (3, 4, 5) for k in (0, 1)]
    newly_blocked = live.sense(wall)
    report = runner.on_new_obstacles(in_cells(live.planner.grid, newly_blocked))
    assert report is not None and "re-planned around a new obstacle" in report.summary
    assert len(commits) == 2 and runner.state == "driving"
    replanned = commits[-1].trajectory.samples
    assert replanned[0].position_m[0] >= 5.5, "from where the vehicle is"
    blocked = live.planner.grid.blocked
    assert not any(blocked[live.planner.grid.cell_of(s.position_m)] for s in replanned)
    assert replanned[-1].position_m == (27.5, 4.5, 0.0)


def test_an_obstacle_off_the_path_or_behind_the_vehicle_changes_nothing() -> None:
    runner, live, commits = started()
    runner.on_position((16.5, 4.5, 0.0))
    assert runner.on_new_obstacles(in_cells(live.planner.grid, live.sense([(20, 8, 0)]))) is None
    behind = live.sense([(8, 4, 0)])
    assert runner.on_new_obstacles(in_cells(live.planner.grid, behind)) is None
    assert len(commits) == 1


def test_no_way_around_fails_the_mission_and_withdraws_the_commit() -> None:
    runner, live, commits = started()
    runner.on_position((5.5, 4.5, 0.0))
    closed = live.sense([(14, j, k) for j in range(9) for k in range(4)])
    assert runner.on_new_obstacles(in_cells(live.planner.grid, closed)) is None
    assert runner.state == "failed" and runner.committed is None
    assert "a new obstacle blocks the path" in runner.detail


def test_each_sensed_layer_plans_as_a_map_built_whole_and_keeps_the_search_scratch() -> None:
    # Decision's handler moves from one sensed layer to the next on the world's raster and
    # the previous map's scratch; its plans are those of a planner built from nothing, and
    # the stamps of the earlier searches do not leak into later ones.
    config = DecisionConfig()
    handler = PlanHandler(LOOP, config, VEHICLE, 10_000_000)
    request = PlanRequest(start_m=LOOP_TRIP[0], goal_m=LOOP_TRIP[1])
    scratch = handler.planner.space.scratch
    sensed = np.zeros(handler.planner.grid.shape, dtype=np.bool_)
    energies = []
    for wall_x in (40, 60, 150):  # walls 4 m high across the map, one after another
        sensed[wall_x, :, 0:4] = True
        assert len(handler.set_map(LOOP, sensed.copy())) > 0
        assert handler.planner.space.scratch is scratch
        fresh = HybridPlanner(grid_for(LOOP, config, VEHICLE, sensed), config, VEHICLE)
        assert np.array_equal(handler.planner.grid.blocked, fresh.grid.blocked)
        assert np.array_equal(handler.planner.grid.drivable, fresh.grid.drivable)
        planned, expected = handler(request), fresh.plan(request)
        assert isinstance(planned, PlanResult)
        assert [s.points_m for s in planned.segments] == [s.points_m for s in expected.segments]
        assert planned.energy_j == expected.energy_j
        energies.append(planned.energy_j)
    assert energies == sorted(set(energies)), "each wall costs a flight more"
