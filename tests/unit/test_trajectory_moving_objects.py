"""Trajectory against perception's predicted tracks: walkers crossing the route."""

from __future__ import annotations

import math

import numpy as np

from schemas.objects import TrackedObjects
from services.decision.moving_objects import conflict, restamped
from services.trajectory.evaluate import MovingObstacle
from services.trajectory.generate import arrays_of
from tests.unit.trajectory_support import drive_indices, generator, model, passage_world, track
from tests.vehicle_support import VEHICLE


def box_to_sphere_m(position, yaw, centre) -> float:
    """Distance (m) from the vehicle's yawed box (bottom centre ``position``) to ``centre``."""
    body = VEHICLE.body
    offset = np.subtract(centre, position)
    cos, sin = math.cos(yaw), math.sin(yaw)
    local = np.array(
        [cos * offset[0] + sin * offset[1], -sin * offset[0] + cos * offset[1], offset[2]]
    )
    low = np.array([-body.length_m / 2, -body.width_m / 2, 0.0])
    high = np.array([body.length_m / 2, body.width_m / 2, body.height_m])
    return float(np.linalg.norm(local - np.clip(local, low, high)))


def test_predicted_volumes_interpolate_and_grow_past_the_horizon() -> None:
    walker = MovingObstacle.of_track(track((10.0, 0.0, 0.0), (0.0, 1.0, 0.0), growth_m_s=0.2))
    centres, radii = walker.at(np.array([-1.0, 1.5, 3.0, 5.0]), 0.3, 2.0)
    np.testing.assert_allclose(centres[:, 1], [0.0, 1.5, 3.0, 5.0])
    np.testing.assert_allclose(radii, [0.4, 0.7, 1.0, 1.6])


def test_a_route_through_two_walkers_paths_is_retimed_clear_of_their_volumes() -> None:
    # Two walkers cross the gap's lane (y = 15) at x = 20 and x = 24, northwards; the car
    # drives east through the gap from rest. Going at once it would meet them.
    world = passage_world()
    walkers = [
        track((20.0, 12.0, 0.0), (0.0, 1.2, 0.0), track_id=1, growth_m_s=0.3),
        track((24.0, 10.0, 0.0), (0.0, 1.2, 0.0), track_id=2, growth_m_s=0.3),
    ]
    plain = generator().generate(drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0)), model(world))
    indices = drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), moving_objects=walkers)
    outcome = generator().generate(indices, model(world))
    assert outcome.result.verdict == "ok", outcome.result.reason
    trajectory = outcome.result.trajectory
    assert trajectory is not None
    samples = arrays_of(trajectory)
    hits_before = [
        summary for summary in plain.result.candidates if summary.verdict == "feasible"
    ]
    assert hits_before  # without the walkers the direct drive is fine
    obstacles = [MovingObstacle.of_track(item) for item in walkers]
    settings = generator().settings
    clearances = []
    for obstacle in obstacles:
        centres, radii = obstacle.at(
            samples["t_s"],
            settings.moving_object_growth_m_s,
            settings.moving_object_max_growth_m,
        )
        for position, yaw, centre, radius in zip(
            samples["position_m"], samples["yaw_rad"], centres, radii, strict=True
        ):
            clearances.append(box_to_sphere_m(position, yaw, centre) - radius)
    print(f"closest approach to a predicted volume: {min(clearances):.2f} m")
    assert min(clearances) > 0.0
    winner = [item for item in outcome.result.candidates if item.cost == min(
        candidate.cost for candidate in outcome.result.candidates if candidate.cost is not None
        and candidate.verdict == "feasible"
    )][0]
    print(f"winner {winner.planner}: {trajectory.samples[-1].t_s:.1f} s against "
          f"{plain.result.trajectory.samples[-1].t_s:.1f} s without the walkers")
    assert "-wait" in winner.planner  # re-timed: it waits for them at the start
    assert conflict(trajectory, walkers, 0.0, 0.5 * VEHICLE.body.width_m) is None


def test_decision_sees_a_predicted_volume_on_its_commit() -> None:
    plain = generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0)), model(passage_world())
    )
    trajectory = plain.result.trajectory
    assert trajectory is not None
    samples = arrays_of(trajectory)
    at_2_s = samples["position_m"][np.argmin(np.abs(samples["t_s"] - 2.0))]
    # A walker who will stand where the car is 2 s from now, and one well clear of it.
    standing = track(tuple(float(value) for value in at_2_s), track_id=3)
    clear = track((float(at_2_s[0]), 28.0, 0.0), track_id=4)
    reason = conflict(trajectory, [clear, standing], 0.0, 0.5 * VEHICLE.body.width_m)
    assert reason is not None and reason.startswith("pedestrian 3 (stopped)")
    assert conflict(trajectory, [clear], 0.0, 0.5 * VEHICLE.body.width_m) is None
    # Predictions already past are not held against it.
    assert conflict(trajectory, [standing], 3.5, 0.5 * VEHICLE.body.width_m) is None


def test_decision_restamps_tracks_onto_its_clock() -> None:
    message = TrackedObjects(
        stamp_s=100.0, confidence=0.95, tracks=[track((1.0, 2.0, 0.0), stamp_s=100.0)]
    )
    (moved,) = restamped(message, received_s=7.5)
    assert moved.predictions[0].stamp_s == 7.5
    assert moved.predictions[-1].stamp_s == 10.5
