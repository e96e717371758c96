"""Resource bounds (issue 11, item 7): inline worlds over the cell budget are refused before
anything is rasterised, and trajectory's world cache is bounded by bytes, least recently used
first."""

from __future__ import annotations

import time

import msgspec
import pytest

from runtime.bus import RequestError
from runtime.logging import EventLogger
from schemas.planning import MotionIndices, Segment
from schemas.world import WorldTooLarge, check_cell_budget, world_from_object
from services.decision.planner import PlanError, inline_world
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import TrajectoryGenerator
from services.trajectory.service import GenerateHandler
from tests.vehicle_support import VEHICLE

BUDGET = 500


def line_world(cells_along_x: int, name: str = "line") -> dict[str, object]:
    """A world one cell wide and high, ``cells_along_x`` cells of 1 m long."""
    return {"name": name, "size_m": [float(cells_along_x), 1.0, 1.0], "resolution_m": 1.0}


def test_a_world_of_exactly_the_budget_is_accepted():
    world = world_from_object(line_world(BUDGET))
    assert check_cell_budget(world, BUDGET) is world
    assert world_from_object(line_world(BUDGET), BUDGET) == world


def test_one_cell_over_the_budget_is_refused_with_the_sum():
    with pytest.raises(WorldTooLarge) as refused:
        world_from_object(line_world(BUDGET + 1), BUDGET)
    assert str(refused.value) == (
        "world 'line' has 501 cells > budget 500 "
        "(size_m [501.0, 1.0, 1.0] / resolution_m 1.0 = 501 x 1 x 1 cells)"
    )


def test_decision_refuses_an_inline_world_over_the_budget_as_world_too_large():
    assert inline_world(line_world(BUDGET), BUDGET).size_m == (500.0, 1.0, 1.0)
    with pytest.raises(PlanError) as refused:
        inline_world(line_world(BUDGET + 1), BUDGET)
    assert refused.value.code == "world_too_large"
    assert "501 cells > budget 500" in refused.value.detail
    with pytest.raises(PlanError) as invalid:
        inline_world({"name": "bad", "size_m": [10.0, 10.0, 10.0], "resolution_m": 3.0}, BUDGET)
    assert invalid.value.code == "invalid_world"


def test_a_600_million_cell_world_is_refused_in_microseconds_not_rasterised():
    huge = {"name": "huge", "size_m": [2_000.0, 2_000.0, 150.0], "resolution_m": 1.0}
    started = time.perf_counter()
    with pytest.raises(PlanError) as refused:
        inline_world(huge, 10_000_000)
    assert time.perf_counter() - started < 0.05
    assert refused.value.code == "world_too_large"
    assert refused.value.detail == (
        "world 'huge' has 600000000 cells > budget 10000000 "
        "(size_m [2000.0, 2000.0, 150.0] / resolution_m 1.0 = 2000 x 2000 x 150 cells)"
    )


def indices_on(world: dict[str, object]) -> MotionIndices:
    return MotionIndices(
        plan_id="bounds",
        round=0,
        segments=[
            Segment(
                mode="drive",
                points_m=[(0.5, 0.5, 0.0), (3.5, 0.5, 0.0)],
                length_m=3.0,
                speed_limit_m_s=2.0,
            )
        ],
        takeoff_points_m=[],
        landing_points_m=[],
        world=world,
    )


def test_trajectory_refuses_an_inline_world_over_the_budget_before_rasterising():
    generator = TrajectoryGenerator(TrajectorySettings(), VEHICLE)
    handler = GenerateHandler(generator, None, BUDGET, EventLogger("trajectory"))
    with pytest.raises(RequestError) as refused:
        handler(indices_on(line_world(BUDGET + 1)))
    assert refused.value.code == "world_too_large"
    assert "501 cells > budget 500" in refused.value.detail
    assert generator.cached_bytes() == 0


def square_world(name: str) -> dict[str, object]:
    return {"name": name, "size_m": [20.0, 20.0, 10.0], "resolution_m": 1.0}


def test_world_model_bytes_are_its_masks_and_clearance_maps():
    model = TrajectoryGenerator(TrajectorySettings(), VEHICLE).world_model(
        world_from_object(square_world("a"))
    )
    # Three boolean 20 x 20 x 10 masks, the 20 x 20 drivable mask, float32 ground and air maps.
    assert model.nbytes == 3 * 4000 + 400 + 4 * 400 + 4 * 4000


def test_world_cache_evicts_the_least_recently_used_by_bytes():
    one_model = 3 * 4000 + 400 + 4 * 400 + 4 * 4000
    settings = msgspec.structs.replace(TrajectorySettings(), world_cache_bytes=2 * one_model)
    generator = TrajectoryGenerator(settings, VEHICLE)
    first, second, third = (world_from_object(square_world(name)) for name in "abc")
    first_model = generator.world_model(first)
    second_model = generator.world_model(second)
    assert generator.cached_bytes() == 2 * one_model
    assert generator.world_model(first) is first_model  # used: the second is now the oldest
    third_model = generator.world_model(third)
    assert generator.cached_bytes() == 2 * one_model
    assert generator.world_model(first) is first_model
    assert generator.world_model(third) is third_model
    assert generator.world_model(second) is not second_model  # evicted, built anew


def test_a_world_larger_than_the_whole_cache_is_served_but_not_kept():
    settings = msgspec.structs.replace(TrajectorySettings(), world_cache_bytes=1000)
    generator = TrajectoryGenerator(settings, VEHICLE)
    world = world_from_object(square_world("a"))
    model = generator.world_model(world)
    assert model.grid.shape == (20, 20, 10)
    assert generator.cached_bytes() == 0
