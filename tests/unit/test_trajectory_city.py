"""The city mission's trajectory (issue 15, the main job): decision's route through the streets
of ``worlds/city.json`` is hundreds of metres of turns, which OMPL's drive planners cannot
find in one call within their time limit; trajectory plans it in pieces cut where the route
runs straight (``planner.drive_piece_m``), smooths each piece on its own (smoothed as one the
drive strayed 2.5 m across a 10 m street into a wall) and answers in the first round."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import msgspec
import numpy as np
import pytest

from landair.demo import SITES
from schemas.planning import PlanRequest
from schemas.world import World, decode_world
from services.decision.behaviour import Behaviour
from services.decision.config import DecisionConfig
from services.decision.planner import HybridPlanner, behaviour_plan_function, grid_for
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import TrajectoryGenerator, arrays_of
from tests.vehicle_support import VEHICLE

CITY_TRAJECTORY = Path(__file__).resolve().parents[2] / "deploy/overlays/city/trajectory.toml"
"""The city overlay's trajectory settings, which the tests plan with."""
TRACKING_MARGIN_M = 0.4
"""What the city overlay's extra clearance (0.5 m, measured on the body's discs) leaves between
the planned drive and the simulator's keep-out for the car's centre (its half width): room
for the tracking error (it was 0.15 m, and the soak's way back stopped against a wall)."""
START = (105.5, 55.5, 0.0)
"""Where the city overlay starts the car (deploy/overlays/city/sim.toml)."""


def city() -> tuple[World, Behaviour, TrajectoryGenerator, tuple[float, ...]]:
    """The city's world, decision's behaviour on it, trajectory as the city overlay configures
    it (deploy/overlays/city/trajectory.toml) and the demo's goal."""
    site = SITES["city"]
    world = decode_world(site.world.read_bytes())
    config = DecisionConfig()
    planner = HybridPlanner(grid_for(world, config, VEHICLE), config, VEHICLE)
    behaviour = Behaviour(behaviour_plan_function(world, planner), config)
    overlay = tomllib.loads(CITY_TRAJECTORY.read_text())["trajectory"]["planner"]
    planner_settings = msgspec.convert(
        {**msgspec.to_builtins(TrajectorySettings().planner), **overlay},
        type(TrajectorySettings().planner),
    )
    generator = TrajectoryGenerator(
        msgspec.structs.replace(TrajectorySettings(), planner=planner_settings), VEHICLE
    )
    return world, behaviour, generator, tuple(float(value) for value in site.goal.split(","))


def test_the_city_demos_route_gets_a_trajectory_in_the_first_round() -> None:
    world, behaviour, generator, goal = city()
    decision = behaviour.begin(PlanRequest(start_m=START, goal_m=goal))
    assert decision.kind == "indices" and decision.indices is not None
    modes = [segment.mode for segment in decision.indices.segments]
    assert modes == ["drive", "fly", "drive"]
    # 169 m with 3 turns to the bank, then 194 m along a street: both longer than two pieces.
    assert [round(segment.length_m) for segment in decision.indices.segments][::2] == [169, 194]
    # From the car as the city overlay starts it: at the crossing, heading north up the
    # street the route takes (deploy/overlays/city/sim.toml).
    indices = msgspec.structs.replace(decision.indices, start_yaw_rad=math.pi / 2.0)
    outcome = generator.generate(indices, generator.world_model(world))
    assert outcome.result.round == 0 and outcome.result.verdict == "ok"
    assert outcome.result.trajectory is not None
    positions = arrays_of(outcome.result.trajectory)["position_m"]
    assert np.linalg.norm(positions[-1][:2] - np.array(goal[:2])) < 0.5
    # On the ground the car's centre keeps half its width and a tracking margin off every
    # building and the river (the exact distance to their footprints: the grid's inflation
    # is conservative at corners).
    on_ground = positions[positions[:, 2] < 0.05][:, :2]
    for shape in [*world.obstacles, *world.no_drive]:
        low, high = np.array(shape.min_m[:2]), np.array(shape.max_m[:2])
        outside = np.maximum(np.maximum(low - on_ground, on_ground - high), 0.0)
        distance = np.hypot(outside[:, 0], outside[:, 1])
        assert distance.min() >= VEHICLE.inflation_radius_m + TRACKING_MARGIN_M, (
            shape,
            distance.min(),
        )


@pytest.mark.parametrize("yaw_rad", [0.0, math.pi / 2.0, -math.pi / 2.0, math.pi])
def test_the_way_back_from_the_city_demos_goal_gets_a_trajectory_in_the_first_round(
    yaw_rad: float,
) -> None:
    # The soak's second mission: from the goal back to the start, the car standing at the
    # goal however it arrived. Its route leaves west along a street and turns left at the
    # next crossing. Before: no round found it, facing east or north (the route's first step
    # is diagonal, 135 deg off, and no room to turn round was given) or after any piece
    # heading exactly west (a heading OMPL's bounds exclude).
    world, behaviour, generator, goal = city()
    decision = behaviour.begin(PlanRequest(start_m=goal, goal_m=START))
    assert decision.kind == "indices" and decision.indices is not None
    indices = msgspec.structs.replace(decision.indices, start_yaw_rad=yaw_rad)
    outcome = generator.generate(indices, generator.world_model(world))
    assert outcome.result.round == 0 and outcome.result.verdict == "ok", outcome.result.reason
    assert outcome.result.trajectory is not None
    positions = arrays_of(outcome.result.trajectory)["position_m"]
    assert np.linalg.norm(positions[-1][:2] - np.array(START[:2])) < 0.5


def test_no_candidate_of_the_city_demos_route_or_its_way_back_turns_tighter_than_the_car() -> None:
    # Smoothing a Dubins path cuts its turns, and bending the miss back in through a turn at
    # the minimum radius sharpened it up to 18 % past the car's curvature: half the route's
    # candidates, and every candidate of the way back from the car as the soak stopped it
    # (facing 0.0058 rad), failed the limits check at the crossings.
    world, behaviour, generator, goal = city()
    model = generator.world_model(world)
    for start, end, yaw_rad in ((START, goal, math.pi / 2.0), (goal, START, 0.0058)):
        decision = behaviour.begin(PlanRequest(start_m=start, goal_m=end))
        assert decision.indices is not None
        indices = msgspec.structs.replace(decision.indices, start_yaw_rad=yaw_rad)
        outcome = generator.generate(indices, model)
        assert outcome.result.verdict == "ok", outcome.result.reason
        limits = [evaluation.reason for _, _, evaluation in outcome.candidates]
        assert not any("ground curvature" in reason for reason in limits), limits
