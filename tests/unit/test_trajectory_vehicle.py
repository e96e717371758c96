"""Trajectories for the project's vehicle: its speeds, arrival at the goal, the same energy as
decision's estimate (landlib.energy), and the same answer to the same request."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from landlib import energy
from schemas.planning import MotionIndices
from schemas.world import World, world_from_object
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import Outcome, TrajectoryGenerator, arrays_of
from tests.unit.trajectory_support import generator, line, model, passage_world, segment
from tests.vehicle_support import VEHICLE

GROUND_CRUISE_M_S = 9.0
"""Decision's default cruise fraction (0.6) of the vehicle's 15 m/s on the ground."""
AIR_CRUISE_M_S = 7.2
"""The same fraction of its 12 m/s in the air."""


def open_field() -> World:
    """140 × 40 × 20 m with nothing on it."""
    return world_from_object({"name": "field", "size_m": [140.0, 40.0, 20.0], "resolution_m": 1.0})


def drive(start, goal, speed_m_s: float = GROUND_CRUISE_M_S) -> MotionIndices:
    return MotionIndices(
        plan_id="drive",
        round=0,
        segments=[segment("drive", line(start, goal), speed_m_s)],
        takeoff_points_m=[],
        landing_points_m=[],
    )


def flight_40_m() -> MotionIndices:
    """Take off at x = 20 m, fly 40 m along y = 20 m at the vertical phases' top, land."""
    takeoff, landing = (20.0, 20.0, 0.0), (60.0, 20.0, 0.0)
    top = VEHICLE.air.vertical_phase_height_m
    points = (
        line(takeoff, (20.0, 20.0, top))
        + line((20.0, 20.0, top), (60.0, 20.0, top))[1:]
        + line((60.0, 20.0, top), landing)[1:]
    )
    return MotionIndices(
        plan_id="flight",
        round=0,
        segments=[segment("fly", points, AIR_CRUISE_M_S)],
        takeoff_points_m=[takeoff],
        landing_points_m=[landing],
    )


def winner_energy_j(outcome: Outcome) -> float:
    assert outcome.winner is not None, outcome.result
    summary = next(
        item for item in outcome.result.candidates if item.planner == outcome.winner.variant.name
    )
    return summary.cost_terms["energy_mj"] * 1e6


@pytest.fixture(scope="module")
def straight_drive() -> Outcome:
    return generator().generate(drive((10.0, 20.0, 0.0), (110.0, 20.0, 0.0)), model(open_field()))


@pytest.fixture(scope="module")
def flight() -> Outcome:
    return generator().generate(flight_40_m(), model(open_field()))


def test_open_straight_drive_cruises_near_the_speed_limit(straight_drive):
    arrays = arrays_of(straight_drive.result.trajectory)
    speed = np.hypot(arrays["velocity_m_s"][:, 0], arrays["velocity_m_s"][:, 1])
    assert speed.max() >= 5.0
    assert speed.max() <= GROUND_CRUISE_M_S
    # Rest to rest on 100 m at 9 m/s, 2.5 m/s² up and 3 m/s² down: 14.4 s at best.
    assert arrays["t_s"][-1] < 15.0


def test_forty_metre_flight_cruises_at_over_three_metres_a_second(flight):
    arrays = arrays_of(flight.result.trajectory)
    horizontal = np.hypot(arrays["velocity_m_s"][:, 0], arrays["velocity_m_s"][:, 1])
    assert arrays["is_air"].all()
    assert horizontal.max() >= 3.0
    assert horizontal.max() <= AIR_CRUISE_M_S


@pytest.mark.parametrize(
    "start, goal",
    [
        ((10.0, 20.0, 0.0), (110.0, 20.0, 0.0)),  # straight ahead
        ((10.0, 10.0, 0.0), (60.0, 30.0, 0.0)),  # diagonal
        ((10.0, 10.0, 0.0), (40.0, 14.0, 0.0)),  # sideways offset: an S-bend
    ],
)
def test_a_drive_ends_at_the_goal_at_rest(start, goal):
    outcome = generator().generate(drive(start, goal), model(open_field()))
    last = outcome.result.trajectory.samples[-1]
    assert math.dist(last.position_m, goal) <= 0.3
    assert math.hypot(*last.velocity_m_s) <= 1e-6


def test_a_flight_lands_at_the_goal_at_rest(flight):
    last = flight.result.trajectory.samples[-1]
    assert math.dist(last.position_m, (60.0, 20.0, 0.0)) <= 0.3
    assert math.hypot(*last.velocity_m_s) <= 1e-6


def test_drive_energy_agrees_with_decisions_estimate(straight_drive):
    estimate = energy.drive_estimate(VEHICLE, 100.0, GROUND_CRUISE_M_S)
    assert winner_energy_j(straight_drive) == pytest.approx(estimate.energy_j, rel=0.10)


def test_flight_energy_agrees_with_decisions_estimate(flight):
    # The cruise stays at the vertical phases' top: no ascent or descent in the air.
    estimate = energy.flight_estimate(
        VEHICLE, 40.0, 0.0, 0.0, AIR_CRUISE_M_S, takes_off=True, lands=True
    )
    assert winner_energy_j(flight) == pytest.approx(estimate.energy_j, rel=0.10)


def test_spin_up_and_spin_down_are_counted_once_per_take_off_and_landing(flight):
    candidate = flight.winner
    samples = winner_energy_j(flight)
    spin_j = 2 * energy.hover_power_w(VEHICLE) * VEHICLE.air.spin_up_s
    middle = 0.5 * (candidate.velocity_m_s[1:] + candidate.velocity_m_s[:-1])
    acceleration = np.diff(candidate.velocity_m_s, axis=0) / np.diff(candidate.time_s)[:, None]
    integrated = float(
        np.sum(energy.air_power_w(VEHICLE, middle, acceleration) * np.diff(candidate.time_s))
    )
    assert samples == pytest.approx(integrated + spin_j, rel=1e-9)


def detour() -> tuple[World, MotionIndices]:
    """The passage world with its gap off the straight line: the planners must find a way."""
    world = passage_world(20.0, 27.0)
    points = (
        line((5.0, 12.0, 0.0), (22.0, 23.5, 0.0))
        + line((22.0, 23.5, 0.0), (38.0, 23.5, 0.0))[1:]
        + line((38.0, 23.5, 0.0), (55.0, 12.0, 0.0))[1:]
    )
    indices = MotionIndices(
        plan_id="detour",
        round=0,
        segments=[segment("drive", points, GROUND_CRUISE_M_S)],
        takeoff_points_m=[],
        landing_points_m=[],
    )
    return world, indices


def patient(**planner: object) -> TrajectoryGenerator:
    """A generator whose planners cannot run out of time on a loaded machine: the result is
    reproducible as long as every planner finds its first solution within its limit."""
    limits = {"segment_time_limit_s": 5.0, "request_time_budget_s": 120.0, **planner}
    return TrajectoryGenerator(msgspec.convert({"planner": limits}, TrajectorySettings), VEHICLE)


def test_the_same_request_gives_the_same_trajectory():
    world, indices = detour()
    first_generator = patient()
    first = first_generator.generate(indices, first_generator.world_model(world))
    assert first.result.verdict == "ok", first.result
    again = first_generator.generate(indices, first_generator.world_model(world))
    fresh = patient()
    elsewhere = fresh.generate(indices, fresh.world_model(world))
    assert again.result.trajectory.samples == first.result.trajectory.samples
    assert elsewhere.result.trajectory.samples == first.result.trajectory.samples
    assert [item.cost for item in again.result.candidates] == [
        item.cost for item in first.result.candidates
    ]
    last = first.result.trajectory.samples[-1]
    assert math.dist(last.position_m, (55.0, 12.0, 0.0)) <= 0.3


def test_the_seed_is_config():
    world, indices = detour()
    seeded = patient(random_seed=7)
    first = seeded.generate(indices, seeded.world_model(world))
    again = seeded.generate(indices, seeded.world_model(world))
    assert first.result.verdict == "ok", first.result
    assert again.result.trajectory.samples == first.result.trajectory.samples
    # No direct Dubins curve gets through the gap, so the planners sampled: another seed,
    # another trajectory.
    default_seed = patient()
    default = default_seed.generate(indices, default_seed.world_model(world))
    assert default.result.trajectory.samples != first.result.trajectory.samples


def back_the_way_it_came(world: World) -> Outcome:
    """A drive from (60, 20) to (20, 20), west along decision's path, with the car facing
    east (it arrived there driving east, at the end of an earlier mission)."""
    indices = msgspec.structs.replace(
        drive((60.0, 20.0, 0.0), (20.0, 20.0, 0.0)), start_yaw_rad=0.0
    )
    return generator().generate(indices, model(world))


def test_a_car_sent_back_the_way_it_came_turns_round_where_the_map_has_room():
    # Forward only, the car turns round on its turning circle (radius 3.66 m): 7.3 m aside,
    # beyond decision's corridor (6 m either side of the path), within the start's room.
    outcome = back_the_way_it_came(open_field())
    assert outcome.result.verdict == "ok" and outcome.result.round == 0, outcome.result
    samples = arrays_of(outcome.result.trajectory)
    positions = samples["position_m"]
    aside_m = np.abs(positions[:, 1] - 20.0).max()
    room_m = 2.0 * VEHICLE.min_turning_radius_m + VEHICLE.body.width_m
    assert 2.0 * VEHICLE.min_turning_radius_m - 0.1 < aside_m <= room_m
    assert positions[:, 0].max() > 60.0, "it turns round ahead of where it stood"
    assert np.linalg.norm(positions[-1][:2] - np.array([20.0, 20.0])) < 0.5


def test_a_car_sent_back_along_a_street_too_narrow_to_turn_in_gets_no_trajectory():
    # Walls 4 m either side of the path: no turning circle fits, and the answer says so.
    street = world_from_object(
        {
            "name": "street",
            "size_m": [140.0, 40.0, 20.0],
            "resolution_m": 1.0,
            "obstacles": [
                {"type": "box", "min_m": [0.0, 0.0, 0.0], "max_m": [140.0, 16.0, 10.0]},
                {"type": "box", "min_m": [0.0, 24.0, 0.0], "max_m": [140.0, 40.0, 10.0]},
            ],
        }
    )
    outcome = back_the_way_it_came(street)
    assert outcome.result.verdict == "none" and outcome.result.trajectory is None
    assert all("found no drive path" in c.reason for c in outcome.result.candidates)
