"""No-go areas (drawn on the ground station's page): plans, missions and trajectory's
candidates keep out of them as out of buildings, and a malformed or misplaced one is
refused with a clear error."""

from __future__ import annotations

import msgspec
import pytest

from runtime.bus import RequestError
from runtime.logging import EventLogger
from schemas.planning import MAX_NO_GO_AREAS, Mission, NoGoArea, PlanRequest, TrajectoryResult
from schemas.world import World
from services.decision.config import DecisionConfig
from services.decision.mission import MissionRunner
from services.decision.planner import (
    Airspace,
    HybridPlanner,
    PlanError,
    behaviour_plan_function,
    grid_for,
    plan,
)
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import TrajectoryGenerator
from services.trajectory.service import GenerateHandler
from tests.unit.test_decision_mission import Trajectory_
from tests.unit.trajectory_support import drive_indices, passage_world
from tests.vehicle_support import VEHICLE

# An open field, 40 x 12 m, 6 m high (the grid's top: nothing flies over a full-height area).
FIELD = World(name="field", size_m=(40.0, 12.0, 6.0), resolution_m=1.0)
START_M, GOAL_M = (2.5, 3.5, 0.0), (37.5, 3.5, 0.0)
# Across the straight line, leaving a lane at y 8..12 (the vehicle's 0.8 m inflation fits).
AREA = NoGoArea(min_m=(15.0, 0.0, 0.0), max_m=(25.0, 8.0, 6.0))
CONFIG = DecisionConfig()


def points(result: object) -> list[tuple[float, float, float]]:
    return [point for segment in result.segments for point in segment.points_m]  # type: ignore[attr-defined]


def inside(point: tuple[float, float, float], area: NoGoArea, margin_m: float) -> bool:
    return all(
        low - margin_m < value < high + margin_m
        for value, low, high in zip(point, area.min_m, area.max_m, strict=True)
    )


def test_a_plan_goes_around_a_no_go_area_that_its_straight_line_crosses() -> None:
    straight = plan(FIELD, PlanRequest(start_m=START_M, goal_m=GOAL_M), CONFIG, VEHICLE)
    assert {point[1] for point in points(straight)} == {3.5}, "a straight drive without it"
    around = plan(
        FIELD,
        PlanRequest(start_m=START_M, goal_m=GOAL_M, no_go_areas=[AREA]),
        CONFIG,
        VEHICLE,
    )
    path = points(around)
    assert path[0] == START_M and path[-1] == GOAL_M
    # No node within the area grown by the vehicle's inflation radius: through the lane.
    assert not [point for point in path if inside(point, AREA, VEHICLE.inflation_radius_m)]
    assert max(point[1] for point in path if 15.0 <= point[0] <= 25.0) >= 8.5
    assert straight.length_m.drive_m == 35.0
    assert around.length_m.fly_m == 0.0 and around.length_m.drive_m > 35.0 + 4.0  # the lane


def test_a_mission_keeps_its_no_go_areas_in_every_plan_and_a_replacement_goes_around() -> None:
    planner = HybridPlanner(grid_for(FIELD, CONFIG, VEHICLE), CONFIG, VEHICLE)
    trajectory, published = Trajectory_(), []
    runner = MissionRunner(
        behaviour_plan_function(FIELD, planner),
        CONFIG,
        trajectory,
        published.append,
        1.0,
        lambda: 42.0,
        publish_commit=lambda commit: None,
        airspace=Airspace(lambda world: planner.grid, VEHICLE),
        publish_failsafe=lambda event: None,
        max_abort_replans=2,
    )
    runner.on_position(START_M)
    runner.start(Mission(mission_id="m1", waypoints_m=[GOAL_M]))
    assert {point[1] for segment in published[-1].segments for point in segment.points_m} == {3.5}
    # The operator draws the area: the mission sent again with it replaces the first.
    runner.start(Mission(mission_id="m2", waypoints_m=[GOAL_M], no_go_areas=[AREA]))
    assert runner.state == "driving" and runner.leg_id == "m2.0"
    path = [point for segment in published[-1].segments for point in segment.points_m]
    assert path[-1] == GOAL_M
    assert not [point for point in path if inside(point, AREA, VEHICLE.inflation_radius_m)]


def test_malformed_or_misplaced_no_go_areas_are_refused_naming_the_problem() -> None:
    request = b'{"start_m":[1,1,0],"goal_m":[2,2,0],"no_go_areas":[%s]}'
    with pytest.raises(msgspec.ValidationError, match=r"max_m\[1\] = 4.0 must exceed min_m\[1\]"):
        msgspec.json.decode(request % b'{"min_m":[1,5,0],"max_m":[3,4,6]}', type=PlanRequest)
    with pytest.raises(msgspec.ValidationError, match="no_go_areas"):
        msgspec.json.decode(request % b'{"min_m":[1,5,0]}', type=PlanRequest)
    too_many = b",".join([b'{"min_m":[1,1,0],"max_m":[2,2,1]}'] * (MAX_NO_GO_AREAS + 1))
    with pytest.raises(msgspec.ValidationError, match=f"length <= {MAX_NO_GO_AREAS}"):
        msgspec.json.decode(request % too_many, type=PlanRequest)
    outside = NoGoArea(min_m=(50.0, 0.0, 0.0), max_m=(60.0, 5.0, 6.0))
    with pytest.raises(PlanError, match=r"no_go_areas\[0\] .* outside the map .* on x") as error:
        plan(
            FIELD,
            PlanRequest(start_m=START_M, goal_m=GOAL_M, no_go_areas=[outside]),
            CONFIG,
            VEHICLE,
        )
    assert error.value.code == "bad_no_go_area"
    # A goal inside an area: the planner's own refusal (an obstacle there).
    with pytest.raises(PlanError) as goal_error:
        plan(
            FIELD,
            PlanRequest(start_m=START_M, goal_m=(20.5, 3.5, 0.0), no_go_areas=[AREA]),
            CONFIG,
            VEHICLE,
        )
    assert goal_error.value.code in {"in_obstacle", "not_drivable"}


def test_trajectory_refuses_candidates_through_a_no_go_area_of_the_indices() -> None:
    # A straight drive along y = 15 through the passage world's gap, and an area across it.
    handler = GenerateHandler(
        TrajectoryGenerator(TrajectorySettings(), VEHICLE),
        passage_world(),
        10_000_000,
        EventLogger("trajectory"),
    )
    clear = handler(drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0)))
    assert isinstance(clear, TrajectoryResult) and clear.verdict == "ok"
    blocked_area = NoGoArea(min_m=(40.0, 10.0, 0.0), max_m=(44.0, 20.0, 16.0))
    blocked = handler(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), no_go_areas=[blocked_area])
    )
    assert isinstance(blocked, TrajectoryResult) and blocked.verdict == "none"
    assert "feasible" not in {candidate.verdict for candidate in blocked.candidates}
    outside = NoGoArea(min_m=(70.0, 10.0, 0.0), max_m=(74.0, 20.0, 16.0))
    with pytest.raises(RequestError) as refused:
        handler(drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), no_go_areas=[outside]))
    assert refused.value.code == "bad_no_go_area" and "outside the map" in refused.value.detail
