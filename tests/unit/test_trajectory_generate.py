"""The generate-evaluate loop on drawn worlds: narrow passage, none-then-replan, two modes."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from landlib.frames import wrap_angle
from schemas.planning import MotionIndices, TrajectoryResult
from services.trajectory.generate import arrays_of
from tests.unit.trajectory_support import (
    drive_indices,
    generator,
    grid_collisions,
    hybrid_indices,
    line,
    model,
    passage_world,
    river_world,
    segment,
    track,
)
from tests.vehicle_support import VEHICLE

REJECTION_PREFIXES = ("collision", "limit exceeded", "planner timeout")


@pytest.fixture(scope="module")
def passage_outcome():
    world = passage_world()
    return world, generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0)), model(world)
    )


@pytest.fixture(scope="module")
def hybrid_outcome():
    world = river_world()
    return world, generator().generate(hybrid_indices(), model(world))


def test_winner_threads_the_narrow_passage(passage_outcome):
    world, outcome = passage_outcome
    assert outcome.result.verdict == "ok", outcome.result
    arrays = arrays_of(outcome.result.trajectory)
    positions = arrays["position_m"]
    in_wall = (positions[:, 0] > 27.0) & (positions[:, 0] < 33.0)
    assert in_wall.any()
    assert np.all((positions[in_wall, 1] > 12.0) & (positions[in_wall, 1] < 18.0))
    assert math.dist(positions[-1], (55.0, 15.0, 0.0)) <= 0.3
    assert not grid_collisions(model(world).grid, arrays, generator().vehicle)


def test_every_rejected_candidate_says_why(passage_outcome):
    _, outcome = passage_outcome
    assert len(outcome.result.candidates) == 8
    for summary in outcome.result.candidates:
        if summary.verdict != "feasible":
            assert summary.reason.startswith(REJECTION_PREFIXES), summary


def test_extra_clearance_that_does_not_fit_the_gap_is_a_collision_reason():
    world = passage_world(13.5, 16.5)
    outcome = generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), clearance_m=0.3), model(world)
    )
    assert outcome.result.verdict == "none"
    assert outcome.result.failed_segment == 0
    for summary in outcome.result.candidates:
        assert summary.verdict in ("collision", "timeout"), summary
        assert summary.reason.startswith(REJECTION_PREFIXES), summary


def test_none_when_every_candidate_collides_then_the_reissued_round_succeeds():
    # A parked van (perception's track) fills the gap. The occupancy does not hold it, so
    # the planners go through the gap and the evaluation finds every candidate hitting the
    # van's predicted volume, waiting at the start or not.
    world = passage_world()
    van = track((30.0, 15.0, 0.0), radius_m=2.5, kind="vehicle", track_id=7)
    first = generator().generate(
        drive_indices(
            (5.0, 15.0, 0.0), (55.0, 15.0, 0.0), plan_id="hybrid", moving_objects=[van]
        ),
        model(world),
    )
    assert first.result.verdict == "none"
    assert first.result.round == 0
    assert first.result.reason
    assert first.result.failed_segment == 0
    for summary in first.result.candidates:
        assert summary.verdict == "collision", summary
        assert summary.reason.startswith("collision at t="), summary
        assert "moving object vehicle 7" in summary.reason
    # Decision re-issues: round 1 drives aside and flies over the wall, clear of the van.
    takeoff, landing = (18.0, 25.0, 0.0), (42.0, 25.0, 0.0)
    reissued = MotionIndices(
        plan_id="hybrid",
        round=1,
        segments=[
            segment(
                "drive",
                line((5.0, 15.0, 0.0), (10.0, 15.0, 0.0)) + line((10.0, 15.0, 0.0), takeoff)[1:],
            ),
            segment(
                "fly",
                line(takeoff, (19.0, 25.0, 10.0))
                + line((19.0, 25.0, 10.0), (41.0, 25.0, 10.0))[1:]
                + line((41.0, 25.0, 10.0), landing)[1:],
                6.0,
            ),
            segment("drive", line(landing, (55.0, 25.0, 0.0))),
        ],
        takeoff_points_m=[takeoff],
        landing_points_m=[landing],
        moving_objects=[van],
    )
    second = generator().generate(reissued, model(world))
    assert second.result.verdict == "ok", second.result
    assert second.result.round == 1


def test_two_mode_trajectory_flies_over_the_wall(hybrid_outcome):
    world, outcome = hybrid_outcome
    result = outcome.result
    assert result.verdict == "ok", result
    arrays = arrays_of(result.trajectory)
    modes = arrays["is_air"]
    # drive, fly, drive in this order
    changes = np.flatnonzero(np.diff(modes.astype(int)))
    assert len(changes) == 2
    positions = arrays["position_m"]
    over_wall = (positions[:, 0] > 28.5) & (positions[:, 0] < 32.5)
    assert positions[over_wall, 2].min() > 6.0
    assert math.dist(positions[-1], (72.0, 15.0, 0.0)) <= 0.3
    assert np.linalg.norm(arrays["velocity_m_s"][-1]) <= 1e-6
    assert not grid_collisions(model(world).grid, arrays, generator().vehicle)
    # the reply survives the bus encoding
    encoded = msgspec.json.encode(result)
    assert msgspec.json.decode(encoded, type=TrajectoryResult) == result


def test_take_off_and_landing_are_vertical(hybrid_outcome):
    _, outcome = hybrid_outcome
    arrays = arrays_of(outcome.result.trajectory)
    settings = generator().settings
    positions = arrays["position_m"]
    low_air = arrays["is_air"] & (positions[:, 2] < VEHICLE.air.vertical_phase_height_m - 0.5)
    horizontal_speed = np.hypot(
        arrays["velocity_m_s"][low_air, 0], arrays["velocity_m_s"][low_air, 1]
    )
    assert low_air.sum() > 10
    assert horizontal_speed.max() < 0.05
    vertical = arrays["velocity_m_s"][low_air, 2]
    tolerance = 1.0 + settings.timing.check_tolerance
    assert vertical.max() <= VEHICLE.air.takeoff_speed_m_s * tolerance
    assert -vertical.min() <= VEHICLE.air.landing_speed_m_s * tolerance


def test_joints_are_continuous(hybrid_outcome):
    _, outcome = hybrid_outcome
    arrays = arrays_of(outcome.result.trajectory)
    settings = generator().settings
    times = arrays["t_s"]
    steps = np.diff(times)
    assert steps.min() > 0.0 and steps.max() <= settings.timing.sample_dt_s + 1e-9
    jumps = np.linalg.norm(np.diff(arrays["position_m"], axis=0), axis=1)
    fastest = max(VEHICLE.ground.max_speed_m_s, VEHICLE.air.max_horizontal_speed_m_s)
    assert np.all(jumps <= fastest * steps + 1e-6)
    velocity_jumps = np.linalg.norm(np.diff(arrays["velocity_m_s"], axis=0), axis=1)
    strongest = max(
        VEHICLE.ground.max_deceleration_m_s2, VEHICLE.air.max_horizontal_acceleration_m_s2
    )
    assert np.all(velocity_jumps <= strongest * steps * 1.1 + 1e-6)
    yaw_jumps = np.abs(wrap_angle(np.diff(arrays["yaw_rad"])))
    assert yaw_jumps.max() < 0.2
    for joint in np.flatnonzero(np.diff(arrays["is_air"].astype(int))):
        # the car stops to take off and lands at rest
        assert np.linalg.norm(arrays["velocity_m_s"][joint]) < 1e-6
        assert np.linalg.norm(arrays["velocity_m_s"][joint + 1]) < 0.5


def test_limits_hold_at_every_sample(hybrid_outcome, passage_outcome):
    settings = generator().settings
    tolerance = 1.0 + settings.timing.check_tolerance
    for _, outcome in (hybrid_outcome, passage_outcome):
        arrays = arrays_of(outcome.result.trajectory)
        velocity = arrays["velocity_m_s"]
        ground = ~arrays["is_air"]
        speed = np.linalg.norm(velocity, axis=1)
        assert speed[ground].max() <= min(5.0, VEHICLE.ground.max_speed_m_s) * tolerance
        horizontal = np.hypot(velocity[:, 0], velocity[:, 1])
        assert horizontal[~ground].max(initial=0.0) <= 6.0 * tolerance
        steps = np.diff(arrays["t_s"])
        both_ground = ground[1:] & ground[:-1]
        acceleration = np.diff(speed) / steps
        assert acceleration[both_ground].max() <= VEHICLE.ground.max_acceleration_m_s2 * tolerance
        assert -acceleration[both_ground].min() <= VEHICLE.ground.max_deceleration_m_s2 * tolerance
        distance = np.linalg.norm(np.diff(arrays["position_m"][:, :2], axis=0), axis=1)
        turning = np.abs(wrap_angle(np.diff(arrays["yaw_rad"])))
        moving = both_ground & (distance > 0.05)
        curvature = turning[moving] / distance[moving]
        assert curvature.max(initial=0.0) <= tolerance / VEHICLE.min_turning_radius_m
        lateral = turning / steps * 0.5 * (speed[1:] + speed[:-1])
        assert (
            lateral[both_ground].max() <= VEHICLE.ground.max_lateral_acceleration_m_s2 * tolerance
        )
        air_pairs = ~ground[1:] & ~ground[:-1]
        air_acceleration = np.diff(velocity, axis=0) / steps[:, None]
        horizontal_acceleration = np.hypot(air_acceleration[:, 0], air_acceleration[:, 1])
        assert horizontal_acceleration[air_pairs].max(initial=0.0) <= (
            VEHICLE.air.max_horizontal_acceleration_m_s2 * tolerance
        )
        assert np.abs(air_acceleration[air_pairs, 2]).max(initial=0.0) <= (
            VEHICLE.air.max_vertical_acceleration_m_s2 * tolerance
        )


def test_winner_is_the_cheapest_feasible(hybrid_outcome):
    _, outcome = hybrid_outcome
    feasible = [s for s in outcome.result.candidates if s.verdict == "feasible"]
    assert feasible
    best = min(s.cost for s in feasible)
    winner = outcome.winner
    assert winner is not None
    winner_summary = next(s for s in outcome.result.candidates if s.planner == winner.variant.name)
    assert winner_summary.cost == best
    assert set(winner_summary.cost_terms) == {
        "time_s",
        "energy_mj",
        "jerk_m2_s5",
        "clearance_deficit_m_s",
    }


def test_a_leg_that_starts_across_the_vehicles_heading_leaves_along_it():
    """At a corner of a loop the vehicle stands heading north (+y) and the next leg runs east:
    the first curve leaves northwards and turns, it does not start sideways."""
    world = passage_world(gap_low_m=0.0, gap_high_m=30.0)  # no wall: open ground
    heading_north = math.pi / 2
    outcome = generator().generate(
        drive_indices((5.0, 10.0, 0.0), (25.0, 10.0, 0.0), start_yaw_rad=heading_north),
        model(world),
    )
    assert outcome.result.verdict == "ok", outcome.result
    arrays = arrays_of(outcome.result.trajectory)
    assert arrays["yaw_rad"][0] == pytest.approx(heading_north, abs=1e-6)
    # Forward-only at a 3.66 m minimum radius: it gains northing before it heads east.
    positions = arrays["position_m"]
    assert positions[:, 1].max() > 10.0 + 0.8 * VEHICLE.min_turning_radius_m
    assert math.dist(positions[-1], (25.0, 10.0, 0.0)) <= 0.3
    assert not grid_collisions(model(world).grid, arrays, generator().vehicle)
    # Without the vehicle's heading the leg would start along the path instead.
    along = generator().generate(drive_indices((5.0, 10.0, 0.0), (25.0, 10.0, 0.0)), model(world))
    assert arrays_of(along.result.trajectory)["yaw_rad"][0] == pytest.approx(0.0, abs=1e-6)
