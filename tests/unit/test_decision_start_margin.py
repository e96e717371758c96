"""A start inside an obstacle's inflated margin, not inside the obstacle, leaves it by the
straight way to the nearest free cell (a car re-planning from where a tracking error left
it next to a wall); inside the obstacle it is still refused."""

from __future__ import annotations

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.planning import PlanRequest
from schemas.world import Box, World
from services.decision.config import DecisionConfig
from services.decision.planner import PlanError, grid_for, plan
from tests.vehicle_support import VEHICLE

# One 2 x 3 m block, 5 m tall; with 2 m of clearance on the vehicle's 0.8 m the searches see
# it grown by 2.8 m on every side (cells x 7-14, y 2-10 on the ground).
BLOCK = Box(min_m=(10.0, 5.0, 0.0), max_m=(12.0, 8.0, 5.0))
WORLD = World(name="margin", size_m=(30.0, 20.0, 10.0), resolution_m=1.0, obstacles=[BLOCK])
CLEARANCE = {"search.clearance_m": 2.0}


def planned(
    start: tuple[float, float, float], goal: tuple[float, float, float]
) -> list[tuple[str, list[tuple[float, float, float]]]]:
    request = PlanRequest(
        start_m=start, goal_m=goal, world=msgspec.to_builtins(WORLD), parameters=CLEARANCE
    )
    result = plan(None, request, DecisionConfig(), VEHICLE)
    assert result.status == "ok"
    return [(segment.mode, segment.points_m) for segment in result.segments]


def test_a_car_next_to_a_wall_drives_straight_out_of_the_margin_first() -> None:
    # 1.4 m west of the block's face: cells 8 and 7 are in the margin, cell 6 is free.
    segments = planned((8.6, 6.5, 0.0), (25.5, 6.5, 0.0))
    mode, points = segments[0]
    assert mode == "drive"
    assert points[:3] == [(8.5, 6.5, 0.0), (7.5, 6.5, 0.0), (6.5, 6.5, 0.0)]
    assert segments[-1][1][-1] == (25.5, 6.5, 0.0)


def test_a_vehicle_in_the_air_leaves_the_margin_on_its_own_level() -> None:
    segments = planned((8.6, 6.5, 3.0), (25.5, 6.5, 0.0))
    mode, points = segments[0]
    assert mode == "fly"
    assert points[:3] == [(8.5, 6.5, 3.0), (7.5, 6.5, 3.0), (6.5, 6.5, 3.0)]


def test_inside_the_block_or_with_no_way_out_is_still_in_an_obstacle() -> None:
    with pytest.raises(PlanError) as inside:
        planned((11.0, 6.5, 0.0), (25.5, 6.5, 0.0))
    assert inside.value.code == "in_obstacle"
    # A 1 m gap between the block and a wall 1 m west of it: the gap's cells are margin,
    # and every straight way out crosses the wall or ends in margin.
    walled = msgspec.structs.replace(
        WORLD, obstacles=[BLOCK, Box(min_m=(8.0, 0.0, 0.0), max_m=(9.0, 20.0, 10.0))]
    )
    request = PlanRequest(
        start_m=(9.5, 6.5, 0.0),
        goal_m=(25.5, 6.5, 0.0),
        world=msgspec.to_builtins(walled),
        parameters=CLEARANCE,
    )
    with pytest.raises(PlanError) as shut_in:
        plan(None, request, DecisionConfig(), VEHICLE)
    assert shut_in.value.code == "in_obstacle"


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.0, 20.0),
    st.floats(0.0, 12.0),
    st.floats(1.0, 6.0),
    st.floats(1.0, 6.0),
    st.floats(0.0, 3.0),
    st.floats(0.0, 2.0 * 3.14159),
    st.floats(0.0, 1.0),
)
def test_any_start_in_a_margin_plans_through_no_obstacle_or_is_refused(
    x: float, y: float, width: float, depth: float, clearance: float, bearing: float, reach: float
) -> None:
    block = Box(min_m=(x, y, 0.0), max_m=(x + width, y + depth, 4.0))
    world = msgspec.structs.replace(WORLD, obstacles=[block])
    parameters = {"search.clearance_m": clearance}
    config = DecisionConfig()
    grid = grid_for(
        world,
        msgspec.structs.replace(
            config, search=msgspec.structs.replace(config.search, clearance_m=clearance)
        ),
        VEHICLE,
    )
    # A start just outside the block, up to the inflation away from its centre's box.
    centre = (x + width / 2, y + depth / 2)
    distance = math.hypot(width, depth) / 2 + reach * (0.8 + clearance)
    start = (
        min(29.9, max(0.0, centre[0] + distance * math.cos(bearing))),
        min(19.9, max(0.0, centre[1] + distance * math.sin(bearing))),
        0.0,
    )
    request = PlanRequest(
        start_m=start,
        goal_m=(29.5, 19.5, 0.0),
        world=msgspec.to_builtins(world),
        parameters=parameters,
    )
    try:
        result = plan(None, request, config, VEHICLE)
    except PlanError as error:
        assert error.code in {"in_obstacle", "not_drivable", "unreachable"}
        return
    if result.status != "ok":
        return
    points = [point for segment in result.segments for point in segment.points_m]
    assert grid.cell_of(points[0]) == grid.cell_of(start)
    assert not any(grid.occupied[grid.cell_of(point)] for point in points)
