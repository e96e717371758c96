"""Property test on random small worlds: every planner's path is valid; the optimum is optimal.

The energy-optimal search minimises the joint graph's edge costs (``costs.cell_costs``); no
planner's path costs less under them. The plans' reported energies are per-segment estimates
with acceleration ramps and take-off/landing phases, which the edge costs approximate, so on
them the optimum is allowed a few per cent.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from landlib.world import Grid
from schemas.planning import PlanRequest, PlanResult
from schemas.world import Box, World
from services.decision.baselines import (
    EnergyOptimalPlanner,
    FlightOnlyPlanner,
    GroundOnlyPlanner,
)
from services.decision.config import DecisionConfig, with_overrides
from services.decision.costs import CellCosts, cell_costs, cruise_speeds
from services.decision.planner import GridPlanner, HybridPlanner, PlanError, grid_for
from tests.vehicle_support import VEHICLE

CONFIG = with_overrides(
    DecisionConfig(),
    {
        "search.takeoff_threshold": 15,
        "search.direct_flight_distance_m": 6.0,
        "search.landing_progress_m": 4.0,
        "search.max_altitude_m": 7.0,
    },
)
PLANNERS: list[type[GridPlanner]] = [
    HybridPlanner,
    GroundOnlyPlanner,
    FlightOnlyPlanner,
    EnergyOptimalPlanner,
]


@st.composite
def boxes(draw: st.DrawFn, size: tuple[int, int, int], flat: bool) -> Box:
    x0 = draw(st.integers(0, size[0] - 1))
    y0 = draw(st.integers(0, size[1] - 1))
    x1 = draw(st.integers(x0 + 1, min(size[0], x0 + 8)))
    y1 = draw(st.integers(y0 + 1, min(size[1], y0 + 8)))
    z0 = 0 if flat else draw(st.sampled_from([0, 0, 3]))
    z1 = 0 if flat else draw(st.integers(z0 + 1, size[2]))
    return Box(min_m=(float(x0), float(y0), float(z0)), max_m=(float(x1), float(y1), float(z1)))


@st.composite
def worlds(draw: st.DrawFn) -> World:
    size = (draw(st.integers(6, 18)), draw(st.integers(6, 18)), 8)
    return World(
        name="random",
        size_m=(float(size[0]), float(size[1]), float(size[2])),
        resolution_m=1.0,
        obstacles=draw(st.lists(boxes(size, False), max_size=5)),
        no_drive=draw(st.lists(boxes(size, True), max_size=2)),
        no_fly=draw(st.lists(boxes(size, False), max_size=1)),
    )


def check_path(grid: Grid, result: PlanResult) -> None:
    """Connected, in bounds, collision-free after inflation, outside no-fly, ground drivable."""
    previous: np.ndarray | None = None
    for segment in result.segments:
        cells = np.array([grid.cell_of(point) for point in segment.points_m])
        assert ((cells >= 0) & (cells < np.array(grid.shape))).all()
        assert not grid.blocked[cells[:, 0], cells[:, 1], cells[:, 2]].any()
        assert not grid.no_fly[cells[:, 0], cells[:, 1], cells[:, 2]].any()
        steps = np.abs(np.diff(cells, axis=0))
        assert (steps.max(axis=1, initial=1) <= 1).all() and (steps.sum(axis=1) > 0).all()
        if segment.mode == "drive":
            assert (cells[:, 2] == 0).all()
            assert grid.drivable[cells[:, 0], cells[:, 1]].all()
        else:
            assert (cells[1:-1, 2] > 0).all()
        if previous is not None:
            assert (previous[-1] == cells[0]).all()
        previous = cells
    for point in result.takeoff_points_m + result.landing_points_m:
        i, j, k = grid.cell_of(point)
        assert k == 0 and grid.drivable[i, j]


def edge_cost_j(grid: Grid, result: PlanResult, costs: CellCosts) -> float:
    """The plan's cost under the joint search's edge costs (its kernel's move costs)."""
    cells = np.concatenate(
        [
            np.array([grid.cell_of(point) for point in segment.points_m])
            for segment in result.segments
        ]
    )
    total = 0.0
    for first, second in zip(cells, cells[1:], strict=False):
        step = float(np.linalg.norm(second - first))
        if step == 0.0:
            continue
        if first[2] == 0 and second[2] == 0:
            total += costs.drive_j * step
        elif first[2] == 0:
            total += costs.takeoff_j + costs.fly_j + costs.climb_j
        elif second[2] == 0:
            total += costs.landing_j + costs.fly_j
        else:
            total += costs.fly_j * step + (costs.climb_j if second[2] > first[2] else 0.0)
    return total


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(world=worlds(), data=st.data())
def test_every_path_is_valid_and_the_optimum_is_never_beaten(
    world: World, data: st.DataObject
) -> None:
    grid = grid_for(world, CONFIG, VEHICLE)
    ground = np.argwhere(grid.drivable)
    if len(ground) < 2:
        return
    first, second = data.draw(
        st.lists(st.integers(0, len(ground) - 1), min_size=2, max_size=2, unique=True)
    )
    start = grid.node_position_m((int(ground[first][0]), int(ground[first][1]), 0))
    goal = grid.node_position_m((int(ground[second][0]), int(ground[second][1]), 0))
    trip = PlanRequest(start_m=start, goal_m=goal)
    energies: dict[str, float] = {}
    edge_costs: dict[str, float] = {}
    costs = cell_costs(VEHICLE, cruise_speeds(VEHICLE, CONFIG), grid.resolution_m)
    for planner in PLANNERS:
        try:
            result = planner(grid, CONFIG, VEHICLE).plan(trip)
        except PlanError as error:
            assert error.code == "unreachable"
            continue
        assert result.status == "ok"
        check_path(grid, result)
        assert result.segments[0].points_m[0] == start
        assert result.segments[-1].points_m[-1] == goal
        energies[planner.name] = result.energy_j
        edge_costs[planner.name] = edge_cost_j(grid, result, costs)
    if "energy_optimal" not in energies:
        assert not energies, "another planner found a path the joint search did not"
        return
    optimum = edge_costs["energy_optimal"]
    for name, cost in edge_costs.items():
        # float32 g in the search: a relative 1e-5 covers its rounding.
        assert optimum <= cost * (1.0 + 1e-5), (name, cost, optimum)
        assert energies["energy_optimal"] <= energies[name] * 1.05, (name, energies)
