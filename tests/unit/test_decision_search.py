"""The take-off/landing graph search on worlds drawn in ASCII (issue 3 acceptance)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from landlib import energy
from schemas.planning import PlanRequest, PlanResult
from schemas.world import decode_world
from services.decision.baselines import EnergyOptimalPlanner, FlightOnlyPlanner
from services.decision.config import DecisionConfig, with_overrides
from services.decision.planner import HybridPlanner, grid_for
from tests.unit.decision_worlds import grid_from_ascii
from tests.vehicle_support import VEHICLE

ROOT = Path(__file__).resolve().parents[2]

# A wall across the whole map at x = 20; start at x = 3, goal at x = 56 on row y = 5.
WALL_ACROSS = "\n".join(["." * 20 + "#" + "." * 39] * 11)
# The same wall with a one-cell gap at the top row (y = 10).
WALL_WITH_GAP = "\n".join(["." * 60] + ["." * 20 + "#" + "." * 39] * 10)

# The patent's search alone (no anytime improvement), as claim 1 describes it.
CONFIG = with_overrides(
    DecisionConfig(),
    {
        "search.direct_flight_distance_m": 5.0,
        "search.takeoff_threshold": 20,
        "search.improvement_time_s": 0.0,
    },
)


def request(start: tuple[float, float, float], goal: tuple[float, float, float]) -> PlanRequest:
    return PlanRequest(start_m=start, goal_m=goal)


def modes(result: PlanResult) -> list[str]:
    return [segment.mode for segment in result.segments]


def test_wall_across_forces_one_takeoff_at_h_min_node_and_one_landing() -> None:
    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    result = HybridPlanner(grid, CONFIG, VEHICLE).plan(request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0)))
    assert result.status == "ok"
    assert modes(result) == ["drive", "fly", "drive"]
    # Fig. 3: the smallest Manhattan heuristic on the near side is the cell before the wall
    # on the goal's row, H = 56 - 19 = 37.
    assert result.takeoff_points_m == [(19.5, 5.5, 0.0)]
    assert len(result.landing_points_m) == 1
    landing_x = result.landing_points_m[0][0]
    # Fig. 4: the landing stage starts beyond the wall (H_2D0 >= 37 is raised by the nodes
    # expanded behind the take-off point while climbing), on the near side of the goal.
    assert 20.5 < landing_x < 56.0
    assert result.landing_points_m[0][2] == 0.0
    fly = result.segments[1]
    assert max(point[2] for point in fly.points_m) >= 6.0  # cleared the 6 m wall
    assert result.segments[0].points_m[0] == (3.5, 5.5, 0.0)
    assert result.segments[-1].points_m[-1] == (56.5, 5.5, 0.0)


def test_large_threshold_detours_through_the_gap_on_the_ground() -> None:
    grid = grid_from_ascii(WALL_WITH_GAP, layers=12, wall_layers=6)
    trip = request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0))
    eager = HybridPlanner(grid, CONFIG, VEHICLE).plan(trip)
    assert "fly" in modes(eager)
    patient = with_overrides(CONFIG, {"search.takeoff_threshold": 100_000})
    detour = HybridPlanner(grid, patient, VEHICLE).plan(trip)
    assert modes(detour) == ["drive"]
    assert detour.takeoff_points_m == [] and detour.landing_points_m == []
    assert (20.5, 10.5, 0.0) in detour.segments[0].points_m  # through the gap


def test_anytime_improvement_drives_through_the_gap_instead_of_hopping_the_wall() -> None:
    grid = grid_from_ascii(WALL_WITH_GAP, layers=12, wall_layers=6)
    trip = request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0))
    patent = HybridPlanner(grid, CONFIG, VEHICLE).plan(trip)
    improving = with_overrides(CONFIG, {"search.improvement_time_s": 0.02})
    improved = HybridPlanner(grid, improving, VEHICLE).plan(trip)
    assert modes(improved) == ["drive"]
    assert (20.5, 10.5, 0.0) in improved.segments[0].points_m
    # A 53 m hop costs a take-off, a flight and a landing (megajoules); the 63 m drive
    # round the wall's end costs tens of kilojoules.
    assert improved.energy_j < 0.1 * patent.energy_j
    assert improved.takeoff_points_m == []


def test_goal_reachable_on_the_ground_gives_no_flight() -> None:
    grid = grid_from_ascii("\n".join(["." * 30] * 10), layers=8, wall_layers=4)
    result = HybridPlanner(grid, CONFIG, VEHICLE).plan(request((1.5, 1.5, 0.0), (28.5, 8.5, 0.0)))
    assert modes(result) == ["drive"]
    assert result.length_m.fly_m == 0.0
    cruise = 0.6 * VEHICLE.ground.max_speed_m_s
    expected = energy.drive_estimate(VEHICLE, result.length_m.drive_m, cruise)
    assert result.energy_j == pytest.approx(expected.energy_j)
    assert result.duration_s == pytest.approx(expected.duration_s)
    assert result.segments[0].speed_limit_m_s == pytest.approx(cruise)


def test_start_in_the_air_near_the_goal_flies_directly() -> None:
    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    config = with_overrides(CONFIG, {"search.direct_flight_distance_m": 30.0})
    result = HybridPlanner(grid, config, VEHICLE).plan(request((15.5, 5.5, 8.0), (30.5, 5.5, 0.0)))
    assert modes(result) == ["fly"]
    assert result.takeoff_points_m == []
    assert result.landing_points_m == [(30.5, 5.5, 0.0)]
    # Plain 3D A* is optimal in length: the same as the flight-only baseline.
    baseline = FlightOnlyPlanner(grid, config, VEHICLE).plan(
        request((15.5, 5.5, 8.0), (30.5, 5.5, 0.0))
    )
    assert result.length_m.fly_m == pytest.approx(baseline.length_m.fly_m)


def test_river_landing_point_is_drivable_on_the_far_bank() -> None:
    world = decode_world((ROOT / "worlds" / "river.json").read_bytes())
    config = DecisionConfig()
    grid = grid_for(world, config, VEHICLE)
    trip = request((20.5, 60.5, 0.0), (185.5, 40.5, 0.0))
    result = HybridPlanner(grid, config, VEHICLE).plan(trip)
    assert result.status == "ok"
    assert len(result.takeoff_points_m) >= 1
    takeoff = result.takeoff_points_m[0]
    assert takeoff[0] < 95.0
    far_bank = [point for point in result.landing_points_m if point[0] > 115.0]
    assert far_bank, result.landing_points_m
    for x, y, _ in result.landing_points_m:
        assert grid.drivable[int(x), int(y)]
    assert result.segments[-1].mode == "drive"


def test_repeated_queries_on_one_planner_give_the_same_plan() -> None:
    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    planner = HybridPlanner(grid, CONFIG, VEHICLE)
    optimal = EnergyOptimalPlanner(grid, CONFIG, VEHICLE)
    trip = request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0))
    first = planner.plan(trip)
    optimal.plan(trip)
    second = planner.plan(trip)
    assert first.segments == second.segments
    assert first.expanded_nodes == second.expanded_nodes


def test_energy_optimal_hops_the_wall_and_beats_the_hybrid() -> None:
    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    trip = request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0))
    optimal = EnergyOptimalPlanner(grid, CONFIG, VEHICLE).plan(trip)
    hybrid = HybridPlanner(grid, CONFIG, VEHICLE).plan(trip)
    assert modes(optimal) == ["drive", "fly", "drive"]
    assert optimal.energy_j <= hybrid.energy_j
    # The optimum flies as little as possible: up 6 m over the wall and down again.
    assert optimal.length_m.fly_m < 25.0


def test_node_budget_hit_is_reported() -> None:
    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    tight = with_overrides(CONFIG, {"search.node_budget": 10})
    result = HybridPlanner(grid, tight, VEHICLE).plan(request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0)))
    assert result.status == "budget"
    assert result.expanded_nodes <= 10
    assert result.segments == []


def test_layer_zero_only_entered_vertically() -> None:
    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    trip = request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0))
    result = FlightOnlyPlanner(grid, CONFIG, VEHICLE).plan(trip)
    points = np.array(result.segments[0].points_m)
    assert points[1, :2].tolist() == points[0, :2].tolist()
    assert points[-2, :2].tolist() == points[-1, :2].tolist()
    assert (points[1:-1, 2] > 0).all()


def test_first_query_compiles_nothing() -> None:
    from services.decision import search

    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    planners = [
        HybridPlanner(grid, CONFIG, VEHICLE),
        FlightOnlyPlanner(grid, CONFIG, VEHICLE),
        EnergyOptimalPlanner(grid, CONFIG, VEHICLE),
    ]
    kernels = (search.ground_search, search.air_search, search.joint_search, search.trace)
    compiled = [len(kernel.signatures) for kernel in kernels]
    for planner in planners:
        planner.plan(request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0)))
    assert [len(kernel.signatures) for kernel in kernels] == compiled


OPEN_WATER = "\n".join(["." * 10 + "~" * 40 + "." * 10] * 11)


def test_flights_cruise_no_lower_than_the_vehicle_minimum_altitude() -> None:
    grid = grid_from_ascii(OPEN_WATER, layers=20, wall_layers=6)
    result = HybridPlanner(grid, CONFIG, VEHICLE).plan(request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0)))
    (flight,) = [segment for segment in result.segments if segment.mode == "fly"]
    points = np.array(flight.points_m)
    cruise = VEHICLE.air.minimum_cruise_altitude_m
    horizontal = np.any(points[1:, :2] != points[:-1, :2], axis=1)
    assert horizontal.any()
    assert (np.minimum(points[1:, 2], points[:-1, 2])[horizontal] >= cruise).all()
    # Straight up from the take-off point to the cruise altitude, straight down to land.
    climb = int(cruise / grid.resolution_m) + 1
    assert (points[:climb, :2] == points[0, :2]).all()
    assert (points[-climb:, :2] == points[-1, :2]).all()


@pytest.mark.parametrize(("climb_bias_m", "cruise_m"), [(0.0, 3.0), (2.0, 4.0)])
def test_climb_bias_lifts_the_flight_above_the_minimum_in_the_climb_stage(
    climb_bias_m: float, cruise_m: float
) -> None:
    grid = grid_from_ascii(OPEN_WATER, layers=20, wall_layers=6)
    config = with_overrides(
        CONFIG,
        {
            "search.climb_bias_m": climb_bias_m,
            "search.escape_progress_m": 2.0,
            "search.landing_progress_m": 12.0,
        },
    )
    result = HybridPlanner(grid, config, VEHICLE).plan(request((3.5, 5.5, 0.0), (56.5, 5.5, 0.0)))
    (flight,) = [segment for segment in result.segments if segment.mode == "fly"]
    assert max(point[2] for point in flight.points_m) == cruise_m


def test_search_space_refuses_node_indices_outside_the_grid() -> None:
    from services.decision import search

    grid = grid_from_ascii(WALL_ACROSS, layers=12, wall_layers=6)
    planner = HybridPlanner(grid, CONFIG, VEHICLE)
    space, inside = planner.space, planner.node_of((3, 5, 0))
    flags = planner.takeoff_cells
    for node in (-1, grid.shape[0] * grid.shape[1] * grid.shape[2]):
        with pytest.raises(ValueError, match="outside the grid"):
            space.ground(node, inside, search.GROUND_PATENT, 10, 1.0, flags, np.inf, 100, np.inf)
        with pytest.raises(ValueError, match="outside the grid"):
            space.air(
                inside,
                node,
                search.AIR_PLAIN,
                3,
                11,
                0.0,
                0.0,
                0.0,
                np.ones(space.component_count + 1, np.uint8),
                100,
                np.inf,
            )
