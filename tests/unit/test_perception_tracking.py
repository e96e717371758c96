"""Perception's moving-object tracker: drawn scans with exact expectations, the simulator's
detector for the acceptance figures (docs/perception.md, "Moving objects")."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from schemas.objects import ObjectDetection, ObjectDetections, TrackedObjects
from schemas.world import World, world_from_object
from services.perception.tracking import Tracker, TrackingError, TrackingSettings, intent
from services.sim.objects import ObjectDetector, ObjectDetectorSettings

SIGMA_M = 0.15


def scan(stamp_s: float, *positions: tuple[float, float, float], kind="pedestrian"):
    """A scan of detections at ``positions`` (all of ``kind``)."""
    return ObjectDetections(
        stamp_s=stamp_s,
        position_sigma_m=SIGMA_M,
        range_m=40.0,
        detections=[
            ObjectDetection(position_m=position, kind=kind, radius_m=0.4) for position in positions
        ],
    )


def confirmed(tracker: Tracker) -> TrackedObjects:
    return tracker.published(0.0)


def test_a_track_is_born_after_m_hits_in_n_scans() -> None:
    tracker = Tracker(TrackingSettings(confirm_hits=3, confirm_window=5))
    tracker.update(scan(0.1, (10.0, 5.0, 0.0)))
    tracker.update(scan(0.2))
    tracker.update(scan(0.3, (10.0, 5.0, 0.0)))
    tracker.update(scan(0.4))
    assert confirmed(tracker).tracks == []
    tracker.update(scan(0.5, (10.0, 5.0, 0.0)))  # the third hit of the first five scans
    (track,) = confirmed(tracker).tracks
    assert track.track_id == 1 and track.hits == 3 and track.kind == "pedestrian"
    assert math.dist(track.position_m, (10.0, 5.0, 0.0)) < 0.05
    assert track.intent == "stopped"


def test_a_tentative_track_that_cannot_reach_m_hits_is_dropped() -> None:
    tracker = Tracker(TrackingSettings(confirm_hits=3, confirm_window=5))
    tracker.update(scan(0.1, (10.0, 5.0, 0.0)))
    tracker.update(scan(0.2))
    tracker.update(scan(0.3))
    assert len(tracker.tracks) == 1
    tracker.update(scan(0.4))  # three misses: at most 2 of 5 hits now
    assert tracker.tracks == []
    assert tracker.counters["tentative_dropped"] == 1


def test_a_confirmed_track_dies_after_max_missed_scans() -> None:
    tracker = Tracker(TrackingSettings(max_missed_scans=5))
    for step in range(1, 6):
        tracker.update(scan(0.1 * step, (10.0, 5.0, 0.0)))
    assert len(confirmed(tracker).tracks) == 1
    for step in range(6, 10):
        tracker.update(scan(0.1 * step))
    assert len(confirmed(tracker).tracks) == 1  # four misses: still there
    tracker.update(scan(1.0))
    assert confirmed(tracker).tracks == []
    assert tracker.counters["tracks_deleted"] == 1


def test_the_gate_rejects_an_outlier() -> None:
    tracker = Tracker(TrackingSettings())
    for step in range(1, 11):
        tracker.update(scan(0.1 * step, (10.0, 5.0, 0.0)))
    # 2 m off a track known to ~0.1 m: far outside both gates; it starts its own track.
    tracker.update(scan(1.1, (12.0, 5.0, 0.0)))
    (track,) = confirmed(tracker).tracks
    assert math.dist(track.position_m, (10.0, 5.0, 0.0)) < 0.05
    assert tracker.tracks[0].missed_in_a_row == 1
    assert len(tracker.tracks) == 2  # the outlier's tentative track
    assert tracker.counters["gated_out"] == 1


def test_association_keeps_identities_where_nearest_neighbour_would_swap() -> None:
    # Two walkers pass 0.6 m apart at 1.5 m/s each way. At the passing scan each detection
    # lies nearer the other track's last position; the predictions pair them right.
    tracker = Tracker(TrackingSettings())
    for step in range(1, 31):
        t = 0.1 * step
        a = (5.0 + 1.5 * t, 10.0, 0.0)
        b = (14.0 - 1.5 * t, 10.6, 0.0)
        tracker.update(scan(t, a, b))
        if step >= 3:
            by_id = {track.track_id: track for track in confirmed(tracker).tracks}
            assert set(by_id) == {1, 2}
            assert math.dist(by_id[1].position_m, a) < 0.3, step
            assert math.dist(by_id[2].position_m, b) < 0.3, step


def test_kinds_do_not_associate_across() -> None:
    tracker = Tracker(TrackingSettings())
    for step in range(1, 4):
        tracker.update(scan(0.1 * step, (10.0, 5.0, 0.0)))
    tracker.update(scan(0.4, (10.0, 5.0, 0.0), kind="vehicle"))
    assert tracker.tracks[0].missed_in_a_row == 1


def test_bad_input_is_dropped_and_counted() -> None:
    tracker = Tracker(TrackingSettings())
    tracker.update(scan(0.1, (math.nan, 5.0, 0.0), (10.0, 5.0, 0.0)))
    tracker.update(scan(0.1, (10.0, 5.0, 0.0)))  # not newer than the last
    tracker.update(scan(0.05, (10.0, 5.0, 0.0)))
    assert tracker.counters["detections_not_finite"] == 1
    assert tracker.counters["scans_out_of_order"] == 2
    assert len(tracker.tracks) == 1
    # The bus never gets that far: the schema refuses non-finite numbers and unknown fields.
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(
            b'{"stamp_s": 1.0, "position_sigma_m": 0.1, "range_m": 40.0, "detections": '
            b'[{"position_m": [1e300, 0.0, 0.0], "kind": "pedestrian", "radius_m": 0.4}]}',
            type=ObjectDetections,
        )
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(b'{"stamp_s": 1.0, "speed": 3}', type=ObjectDetections)


def test_a_scan_stamped_far_off_restarts_the_tracks_instead_of_blinding_them() -> None:
    tracker = Tracker(TrackingSettings(max_scan_gap_s=2.0))
    for step in range(1, 6):
        tracker.update(scan(0.1 * step, (10.0, 5.0, 0.0)))
    assert [track.track_id for track in confirmed(tracker).tracks] == [1]
    tracker.update(scan(1.0e9, (50.0, 5.0, 0.0)))  # a hostile stamp: the tracks start again
    tracker.update(scan(0.6, (10.0, 5.0, 0.0)))  # and again from the real clock
    assert tracker.counters["restarts"] == 2
    for step in range(7, 9):
        tracker.update(scan(0.1 * step, (10.0, 5.0, 0.0)))
    assert [track.track_id for track in confirmed(tracker).tracks] == [2]
    assert tracker.counters["scans_out_of_order"] == 0


def test_settings_that_cannot_confirm_are_refused() -> None:
    with pytest.raises(TrackingError):
        Tracker(TrackingSettings(confirm_hits=6, confirm_window=5))


def test_intents_follow_the_rule() -> None:
    rule = TrackingSettings()
    heading = 0.0  # the vehicle faces east
    assert intent(np.array([0.0, 1.2, 0.0]), "pedestrian", heading, rule) == "crossing"
    assert intent(np.array([-8.0, 0.5, 0.0]), "vehicle", heading, rule) == "moving_along"
    assert intent(np.array([0.1, 0.1, 0.0]), "pedestrian", heading, rule) == "stopped"
    assert intent(np.array([3.0, 3.1, 0.0]), "cyclist", heading, rule) == "crossing"
    assert intent(np.array([3.0, 2.9, 0.0]), "cyclist", heading, rule) == "moving_along"
    assert intent(np.array([2.0, 0.0, 1.0]), "drone", heading, rule) == "climbing"
    assert intent(np.array([0.0, 0.0, -0.5]), "drone", heading, rule) == "descending"
    assert intent(np.array([0.0, 2.0, 0.1]), "drone", heading, rule) == "crossing"
    assert intent(np.array([0.0, 1.2, 0.0]), "pedestrian", None, rule) == "moving_along"


@settings(max_examples=30, deadline=None)
@example(objects=[(2.0, 0.0, "pedestrian"), (-2.0, 0.0, "pedestrian")], seed=0)
@given(
    st.lists(
        st.tuples(
            st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.sampled_from(["pedestrian", "vehicle"])
        ),
        min_size=1,
        max_size=4,
    ),
    st.integers(0, 2**31),
)
def test_separated_objects_get_one_track_each_that_follows_them(objects, seed) -> None:
    # Objects 20 m apart, any constant velocity up to 2 m/s per axis, noisy detections every
    # scan: after 3 s each has exactly one track, within 0.5 m, keeping its id. (10 m apart,
    # two walkers heading for each other at 2 m/s met at 2.5 s and hypothesis found their ids
    # swapped: not separated any more. 20 m keeps them 8 m apart at the closest.)
    random = np.random.default_rng(seed)
    tracker = Tracker(TrackingSettings())
    ids: dict[int, int] = {}
    for step in range(1, 31):
        t = 0.1 * step
        truth = [(20.0 * n + vx * t, vy * t, 0.0) for n, (vx, vy, _) in enumerate(objects)]
        detections = [
            ObjectDetection(
                position_m=tuple(float(v) for v in np.add(p, random.normal(0, SIGMA_M, 3))),
                kind=kind,
                radius_m=0.4,
            )
            for p, (_, _, kind) in zip(truth, objects, strict=True)
        ]
        tracker.update(
            ObjectDetections(
                stamp_s=t, position_sigma_m=SIGMA_M, range_m=100.0, detections=detections
            )
        )
        for track in confirmed(tracker).tracks:
            nearest = int(np.argmin([math.dist(track.position_m, p) for p in truth]))
            assert ids.setdefault(track.track_id, nearest) == nearest
    tracks = confirmed(tracker).tracks
    assert len(tracks) == len(objects)
    for track in tracks:
        assert math.dist(track.position_m, truth[ids[track.track_id]]) < 0.5


def street(*objects: dict) -> World:
    return world_from_object(
        {
            "name": "street",
            "size_m": [60.0, 40.0, 20.0],
            "resolution_m": 1.0,
            "moving_objects": list(objects),
        }
    )


def walker(name, start, velocity, kind="pedestrian"):
    return {"id": name, "kind": kind, "start_m": start, "velocity_m_s": velocity, "radius_m": 0.4}


def run_detector(world: World, seed: int, duration_s: float, vehicle=(10.0, 20.0, 0.0)):
    """The simulator's detector (its defaults: 10 Hz, 0.15 m, 90 % seen, 0.2 false a scan)
    and the tracker; yields (scan stamp, published tracks, true positions)."""
    detector = ObjectDetector(ObjectDetectorSettings(), world, seed)
    tracker = Tracker(TrackingSettings())
    for step in range(1, int(round(duration_s * 100)) + 1):
        detector.sample(0.01 * step, np.array(vehicle))
        for detections in detector.take_due():
            tracker.update(detections)
            yield detections.stamp_s, tracker.published(0.0), detector, tracker


def prediction_rms_m(seed: int, ahead_s: float = 2.0, settle_s: float = 3.0) -> float:
    """RMS error (m, 3D) of the walker's prediction ``ahead_s`` ahead, over the scans from
    ``settle_s`` after its first appearance to 25 s (truth at the predicted stamp)."""
    world = street(walker("walker", [30.0, 5.0, 0.0], [0.0, 1.2, 0.0]))
    errors = []
    for stamp, published, detector, _ in run_detector(world, seed, 25.0):
        if stamp < settle_s:
            continue
        # The walker's track: the oldest (a false detection's track is young, and dies).
        track = max(published.tracks, key=lambda item: item.age_s)
        (predicted,) = [
            item for item in track.predictions if abs(item.stamp_s - stamp - ahead_s) < 1e-6
        ]
        errors.append(math.dist(predicted.position_m, detector.positions_m(predicted.stamp_s)[0]))
    return float(np.sqrt(np.mean(np.square(errors))))


def test_a_crossing_pedestrian_is_predicted_2_s_ahead_within_half_a_metre_rms() -> None:
    figures = [prediction_rms_m(seed) for seed in range(1, 11)]
    pooled = float(np.sqrt(np.mean(np.square(figures))))
    print(f"2 s prediction RMS per seed (m): {[round(value, 3) for value in figures]}")
    print(f"pooled over 10 seeds: {pooled:.3f} m")
    assert pooled <= 0.5
    assert max(figures) <= 0.5


def test_a_crossing_pedestrian_is_crossing_and_its_spheres_hold_the_truth() -> None:
    world = street(walker("walker", [30.0, 5.0, 0.0], [0.0, 1.2, 0.0]))
    inside = total = 0
    tracker = None
    for stamp, published, detector, tracker in run_detector(world, 1, 20.0):  # noqa: B007
        if stamp < 3.0:
            continue
        track = max(published.tracks, key=lambda item: item.age_s)
        assert track.intent == "crossing"  # east-facing vehicle, walker going north
        for item in track.predictions:
            total += 1
            distance = math.dist(item.position_m, detector.positions_m(item.stamp_s)[0])
            inside += distance <= item.radius_m - 0.4
    print(f"truth inside the predicted 95 % spheres: {inside / total:.1%}")
    assert inside / total >= 0.95
    assert tracker.counters["tracks_confirmed"] >= 1


def test_two_crossing_objects_keep_their_identities() -> None:
    # Two walkers' paths cross at (30, 20), one a second after the other (they pass 0.85 m
    # apart, centre to centre), with the detector's misses, noise and false detections.
    world = street(
        walker("north", [30.0, 14.0, 0.0], [0.0, 1.2, 0.0]),
        walker("east", [25.2, 20.0, 0.0], [1.2, 0.0, 0.0]),
    )
    # Who is who by where each goes (at the meeting they stand in the same place).
    velocities = np.array([[0.0, 1.2, 0.0], [1.2, 0.0, 0.0]])
    for seed in range(1, 6):
        owner: dict[int, int] = {}
        for stamp, published, detector, _ in run_detector(world, seed, 10.0):
            truth = detector.positions_m(stamp)
            for track in published.tracks:
                if track.age_s < 1.0:
                    continue  # false detections' tracks are young and die
                near = np.linalg.norm(truth - track.position_m, axis=1) < 1.0
                if not near.any():
                    continue
                going = np.linalg.norm(velocities - track.velocity_m_s, axis=1)
                follows = int(np.argmin(np.where(near, going, np.inf)))
                assert owner.setdefault(track.track_id, follows) == follows, (seed, stamp)
        assert sorted(owner.values()) == [0, 1], seed


def test_a_climbing_drone_is_tracked_in_the_air() -> None:
    world = street(walker("quad", [20.0, 20.0, 5.0], [1.0, 0.0, 0.8], kind="drone"))
    last = None
    for _, published, _, _ in run_detector(world, 3, 6.0):
        drones = [item for item in published.tracks if item.kind == "drone"]
        if drones:
            last = drones[0]
    assert last is not None and last.intent == "climbing"
    assert abs(last.velocity_m_s[2] - 0.8) < 0.3
