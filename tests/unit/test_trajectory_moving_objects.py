"""Trajectory against perception's predicted tracks: walkers crossing the route."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from schemas.objects import TrackedObjects
from schemas.world import MovingObject
from services.decision.moving_objects import conflict, restamped
from services.perception.tracking import Tracker, TrackingSettings
from services.sim.objects import ObjectDetector, ObjectDetectorSettings
from services.trajectory.evaluate import MovingObstacle
from services.trajectory.generate import arrays_of, retimed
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


def clearance_m(trajectory, walkers) -> float:
    """The least distance (m) from the vehicle's box to a walker's predicted sphere, over
    the trajectory's samples (independent of FCL)."""
    samples = arrays_of(trajectory)
    settings = generator().settings
    clearances = []
    for obstacle in [MovingObstacle.of_track(item) for item in walkers]:
        centres, radii = obstacle.at(
            trajectory.stamp_s + samples["t_s"],
            settings.moving_object_growth_m_s,
            settings.moving_object_max_growth_m,
        )
        for position, yaw, centre, radius in zip(
            samples["position_m"], samples["yaw_rad"], centres, radii, strict=True
        ):
            clearances.append(box_to_sphere_m(position, yaw, centre) - radius)
    return min(clearances)


def winner_of(outcome):
    feasible = [item for item in outcome.result.candidates if item.verdict == "feasible"]
    return min(feasible, key=lambda item: item.cost)


@pytest.mark.parametrize(
    ("case", "crossing_x_m", "start_velocity_m_s"),
    [("from rest", 20.0, (0.0, 0.0, 0.0)), ("driving at 5 m/s", 34.0, (5.0, 0.0, 0.0))],
)
def test_a_route_through_two_walkers_paths_is_retimed_clear_of_their_volumes(
    case, crossing_x_m, start_velocity_m_s
) -> None:
    # Two walkers cross the gap's lane (y = 15) 4 m apart, northwards; the car drives east
    # through the gap. Going at full pace it would meet them.
    world = passage_world()
    walkers = [
        track((crossing_x_m, 12.0, 0.0), (0.0, 1.2, 0.0), track_id=1, growth_m_s=0.3),
        track((crossing_x_m + 4.0, 10.0, 0.0), (0.0, 1.2, 0.0), track_id=2, growth_m_s=0.3),
    ]
    route = {"start_velocity_m_s": start_velocity_m_s, "start_yaw_rad": 0.0}
    plain = generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), **route), model(world)
    )
    assert plain.result.trajectory is not None
    assert clearance_m(plain.result.trajectory, walkers) < 0.0  # full pace meets them
    outcome = generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), moving_objects=walkers, **route),
        model(world),
    )
    assert outcome.result.verdict == "ok", outcome.result.reason
    trajectory = outcome.result.trajectory
    assert trajectory is not None
    closest = clearance_m(trajectory, walkers)
    winner = winner_of(outcome)
    print(
        f"{case}: winner {winner.planner}, {trajectory.samples[-1].t_s:.1f} s against "
        f"{plain.result.trajectory.samples[-1].t_s:.1f} s at full pace; closest approach to "
        f"a predicted volume {closest:.2f} m"
    )
    assert closest > 0.0
    assert "-wait" in winner.planner or "-s0.8" in winner.planner  # re-timed
    waited = [item for item in outcome.candidates if "-wait" in item[0]]
    assert waited, "full-pace candidates are re-timed by braking and waiting"
    for _, candidate, evaluation in waited:
        assert evaluation.verdict == "feasible" and candidate is not None
        # The re-timed motion leaves at the vehicle's speed: it brakes, it does not jump.
        np.testing.assert_allclose(candidate.velocity_m_s[0], start_velocity_m_s, atol=0.1)
    assert conflict(trajectory, walkers, 0.0, 0.5 * VEHICLE.body.width_m) is None


def test_retiming_keeps_the_path_and_adds_the_ramp_and_the_wait() -> None:
    plain = generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0)), model(passage_world())
    )
    candidate = plain.winner
    assert candidate is not None
    waited = retimed(candidate, 0.0, 2.0, 0.1)
    assert np.all(waited.time_s[waited.time_s <= 2.0] >= 0.0)
    held = waited.time_s <= 2.0
    start = candidate.position_m[:1].repeat(held.sum(), 0)
    np.testing.assert_allclose(waited.position_m[held], start)
    assert waited.time_s[-1] == pytest.approx(candidate.time_s[-1] + 2.0)
    braked = retimed(candidate, 1.5, 2.0, 0.1)
    assert braked.time_s[-1] == pytest.approx(candidate.time_s[-1] + 3.5)
    np.testing.assert_allclose(braked.position_m[-1], candidate.position_m[-1])
    # Every re-timed position lies on the original path (a straight drive along y = 15).
    np.testing.assert_allclose(braked.position_m[:, 1], 15.0, atol=1e-6)
    assert np.all(np.diff(braked.position_m[:, 0]) >= -1e-9)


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


def test_the_trackers_predictions_keep_the_car_clear_of_the_true_walkers() -> None:
    # The simulator's detector and perception's tracker watch two walkers for 3 s; their
    # tracks go into the indices (same clock: stamp_s is the newest scan's). The winner must
    # keep its box clear of where the walkers truly are, not only of the predictions.
    walkers = [
        {"id": "a", "kind": "pedestrian", "start_m": [20.0, 8.4, 0.0],
         "velocity_m_s": [0.0, 1.2, 0.0], "radius_m": 0.4},
        {"id": "b", "kind": "pedestrian", "start_m": [24.0, 6.4, 0.0],
         "velocity_m_s": [0.0, 1.2, 0.0], "radius_m": 0.4},
    ]
    world = passage_world()
    detected = msgspec.structs.replace(
        world, moving_objects=msgspec.convert(walkers, list[MovingObject])
    )
    detector = ObjectDetector(ObjectDetectorSettings(), detected, 1)
    tracker = Tracker(TrackingSettings())
    for step in range(1, 301):
        detector.sample(0.01 * step, np.array([5.0, 15.0, 0.0]))
        for detections in detector.take_due():
            tracker.update(detections)
    published = tracker.published(0.0)
    tracks = [item for item in published.tracks if item.age_s > 1.0]
    assert len(tracks) == 2
    outcome = generator().generate(
        drive_indices(
            (5.0, 15.0, 0.0), (55.0, 15.0, 0.0), moving_objects=tracks, stamp_s=published.stamp_s
        ),
        model(world),
    )
    assert outcome.result.verdict == "ok", outcome.result.reason
    trajectory = outcome.result.trajectory
    assert trajectory is not None
    samples = arrays_of(trajectory)
    truth = [
        detector.positions_m(published.stamp_s + t_s) for t_s in samples["t_s"]
    ]
    closest = min(
        box_to_sphere_m(position, yaw, centre) - 0.4
        for position, yaw, centres in zip(
            samples["position_m"], samples["yaw_rad"], truth, strict=True
        )
        for centre in centres
    )
    print(f"winner {winner_of(outcome).planner}: closest to a true walker {closest:.2f} m")
    assert closest > 0.0
    assert clearance_m(trajectory, tracks) > 0.0


def test_candidates_no_wait_clears_are_reported_blocked_by_the_moving_object() -> None:
    """A walker standing in the gap's lane: no wait clears the route, the verdict is "none"
    and every candidate says a moving object blocked it (decision then waits for it to go);
    the same route without the walker is not blocked."""
    standing = [track((30.0, 15.0, 0.0), (0.0, 0.0, 0.0), track_id=1, growth_m_s=0.3)]
    route = {"start_velocity_m_s": (0.0, 0.0, 0.0), "start_yaw_rad": 0.0}
    blocked = generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), moving_objects=standing, **route),
        model(passage_world()),
    )
    assert blocked.result.verdict == "none"
    summaries = blocked.result.candidates
    assert summaries and all(summary.is_blocked_by_moving_object for summary in summaries)
    clear = generator().generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), **route), model(passage_world())
    )
    assert not any(summary.is_blocked_by_moving_object for summary in clear.result.candidates)
