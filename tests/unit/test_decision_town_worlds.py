"""Plans worth flying on drawn town worlds (issue 9, item 5): expectations from the drawings.

The worlds and their sketches are in ``tests/unit/decision_worlds.py``; each runs through the
real rasterisation with the vehicle's inflation and the default config (the patent's search
and the anytime improvement).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from schemas.planning import PlanRequest, PlanResult
from schemas.world import World
from services.decision.config import DecisionConfig, with_overrides
from services.decision.planner import HybridPlanner, PlanError, grid_for
from tests.unit import decision_worlds as drawn
from tests.vehicle_support import VEHICLE

ROOT = Path(__file__).resolve().parents[2]
CONFIG = DecisionConfig()


def plan_on(
    world: World, trip: tuple[tuple[float, float, float], ...], config: DecisionConfig = CONFIG
) -> PlanResult:
    planner = HybridPlanner(grid_for(world, config, VEHICLE), config, VEHICLE)
    return planner.plan(PlanRequest(start_m=trip[0], goal_m=trip[1]))


def length_m(result: PlanResult) -> float:
    return result.length_m.drive_m + result.length_m.fly_m


def test_loop_world_crosses_the_canal_once_south_of_the_no_fly_block() -> None:
    result = plan_on(drawn.LOOP, drawn.LOOP_TRIP)
    assert result.status == "ok"
    assert len(result.takeoff_points_m) == 1 and len(result.landing_points_m) == 1
    (takeoff,), (landing,) = result.takeoff_points_m, result.landing_points_m
    assert takeoff[0] < 95.0 and landing[0] > 105.0  # from the west bank to the east bank
    assert takeoff[1] < 60.0 and landing[1] < 60.0  # south of the no-fly block
    # The straight line is 160 m; down to y 60 and back costs about 40 m more.
    assert length_m(result) < 300.0


def test_loop_world_patent_search_alone_does_not_loop_either() -> None:
    patent = with_overrides(CONFIG, {"search.improvement_time_s": 0.0})
    result = plan_on(drawn.LOOP, drawn.LOOP_TRIP, patent)
    assert result.status == "ok"
    assert len(result.takeoff_points_m) == 1
    assert length_m(result) < 300.0


def test_enclosed_start_is_unreachable_and_the_cli_says_so(tmp_path: Path) -> None:
    with pytest.raises(PlanError) as caught:
        plan_on(drawn.ENCLOSED, drawn.ENCLOSED_TRIP)
    assert caught.value.code == "unreachable"
    world_file = tmp_path / "enclosed.json"
    world_file.write_bytes(msgspec.json.encode(drawn.ENCLOSED))
    start, goal = drawn.ENCLOSED_TRIP
    finished = subprocess.run(
        [
            sys.executable,
            "-m",
            "landair.cli",
            "plan",
            "--world",
            str(world_file),
            "--start",
            ",".join(map(str, start)),
            "--goal",
            ",".join(map(str, goal)),
            "--json",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert finished.returncode == 1, finished.stderr  # not 139: no segmentation fault
    assert json.loads(finished.stdout)["error"] == "unreachable"


def test_bridge_is_driven_not_flown() -> None:
    result = plan_on(drawn.BRIDGE, drawn.BRIDGE_TRIP)
    assert [segment.mode for segment in result.segments] == ["drive"]
    assert result.takeoff_points_m == []
    points = result.segments[0].points_m
    crossing = [point for point in points if 95.0 <= point[0] <= 110.0]
    assert crossing and all(56.0 <= point[1] <= 66.0 for point in crossing)
    # 75 m to the bridge, 15 m over it, 70 m back down: about 190 m.
    assert length_m(result) < 210.0


def test_underpass_below_the_no_fly_zone_is_driven() -> None:
    result = plan_on(drawn.UNDERPASS, drawn.UNDERPASS_TRIP)
    assert [segment.mode for segment in result.segments] == ["drive"]
    crossing = [point for point in result.segments[0].points_m if 95.0 <= point[0] <= 105.0]
    assert crossing and all(55.0 <= point[1] <= 65.0 for point in crossing)
    assert length_m(result) < 210.0


def test_dead_end_street_is_left_by_its_open_end_on_the_ground() -> None:
    result = plan_on(drawn.DEAD_END, drawn.DEAD_END_TRIP)
    assert result.takeoff_points_m == []
    points = result.segments[0].points_m
    assert min(point[1] for point in points) < 10.0  # out of the street's open end
    # 11 m out, round the 30 m wide block (about 96 m up its side), 20 m back: about 145 m.
    assert length_m(result) < 170.0


def test_car_park_roof_is_left_before_taking_off() -> None:
    result = plan_on(drawn.CAR_PARK, drawn.CAR_PARK_TRIP)
    assert len(result.takeoff_points_m) == 1
    x, y, _ = result.takeoff_points_m[0]
    inflation = VEHICLE.inflation_radius_m
    under_roof = 20.0 - inflation <= x <= 60.0 + inflation and (
        40.0 - inflation <= y <= 80.0 + inflation
    )
    assert not under_roof, (x, y)
    assert 90.0 < x < 100.0  # at the river, where the ground ends
    assert result.segments[0].mode == "drive"
    assert length_m(result) < 140.0  # 120 m straight; a vertical take-off and landing
