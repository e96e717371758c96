"""The simulated camera: what it sees (range, field of view, any part of a footprint), in
the heading frame, with seeded noise."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from schemas.sensors import VisionDetections
from schemas.world import decode_world
from services.sim.physics import VehicleStateVector
from services.sim.vision import SimulatedCamera, VisionSettings

# A 2 x 2 x 3 m box at x 20..22 (y 9..11), a cylinder (r 1, 4 m) at (10, 25).
WORLD = decode_world(
    b'{"name":"t","size_m":[40,40,20],"resolution_m":1.0,"obstacles":['
    b'{"type":"box","min_m":[20,9,0],"max_m":[22,11,3]},'
    b'{"type":"cylinder","center_m":[10,25],"radius_m":1.0,"height_m":4.0}]}'
)
EXACT = VisionSettings(
    range_m=20.0, detection_probability=1.0, position_m=0.0, position_per_m=0.0, size_m=0.0,
    yaw_rad=0.0,
)


def state(x: float, y: float, yaw_rad: float) -> VehicleStateVector:
    vector = VehicleStateVector(position_m=np.array([x, y, 0.0]), velocity_m_s=np.zeros(3))
    vector.yaw_rad = yaw_rad
    return vector


def test_a_box_ahead_is_reported_in_the_heading_frame() -> None:
    camera = SimulatedCamera(EXACT, WORLD, seed=1)
    seen = camera.detect(1.0, state(10.0, 10.0, 0.0))
    assert msgspec.json.decode(msgspec.json.encode(seen), type=VisionDetections) == seen
    (box,) = seen.detections  # the cylinder: to the left
    assert box.kind == "box"
    assert box.center_m == pytest.approx((11.0, 0.0, 1.5))
    assert box.size_m == pytest.approx((2.0, 2.0, 3.0)) and box.yaw_rad == pytest.approx(0.0)
    # Facing north from (21, 2): the box is 8 m ahead; its axes turned -90 degrees from ours.
    (north,) = camera.detect(1.0, state(21.0, 2.0, math.pi / 2.0)).detections
    assert north.center_m == pytest.approx((8.0, 0.0, 1.5))
    assert north.yaw_rad == pytest.approx(-math.pi / 2.0)


def test_range_and_field_of_view_decide_what_is_seen() -> None:
    camera = SimulatedCamera(EXACT, WORLD, seed=1)
    assert camera.detect(0.0, state(10.0, 10.0, math.pi)).detections == [], "behind"
    assert camera.detect(0.0, state(-1.0, 10.0, 0.0)).detections == [], "21 m: out of range"
    # From (10, -2) the box's centre is 47.5 degrees left of the heading, out of view, but its
    # corner (22, 9) is 42.5 degrees left and 16.3 m away: seen.
    (corner,) = camera.detect(0.0, state(10.0, -2.0, 0.0)).detections
    assert corner.kind == "box"
    assert math.degrees(math.atan2(corner.center_m[1], corner.center_m[0])) > 45.0
    # A cylinder 5 m to the left, turned to: seen; its diameter twice, its height.
    (cylinder,) = camera.detect(0.0, state(10.0, 20.0, math.pi / 2.0)).detections
    assert cylinder.kind == "cylinder" and cylinder.size_m == pytest.approx((2.0, 2.0, 4.0))


def test_noise_is_seeded_and_misses_follow_the_probability() -> None:
    noisy = VisionSettings(detection_probability=0.5)
    runs = [
        [SimulatedCamera(noisy, WORLD, seed=3).detect(0.0, state(10.0, 10.0, 0.0))]
        for _ in range(2)
    ]
    assert runs[0] == runs[1], "same seed, same detections"
    camera = SimulatedCamera(noisy, WORLD, seed=3)
    counts = [len(camera.detect(0.0, state(10.0, 10.0, 0.0)).detections) for _ in range(400)]
    assert 0.4 < sum(counts) / 400 < 0.6
    centres = [
        detection.center_m[0]
        for detection in SimulatedCamera(VisionSettings(detection_probability=1.0), WORLD, 5)
        .detect(0.0, state(10.0, 10.0, 0.0)).detections
    ]
    assert centres[0] != 11.0 and centres[0] == pytest.approx(11.0, abs=0.5)


def test_in_the_city_the_buildings_reported_are_those_with_a_corner_or_edge_in_view() -> None:
    """From the city demo's start (a crossing, heading east; 30 m, 90 degrees): the buildings
    reported are exactly those a dense check of their footprints' points finds in range and
    in view, and the far ones the camera skips without testing their points are not among
    them."""
    city = decode_world(
        (Path(__file__).resolve().parents[2] / "worlds" / "city.json").read_bytes()
    )
    settings = msgspec.structs.replace(EXACT, range_m=30.0)
    camera = SimulatedCamera(settings, city, seed=1)
    detections = camera.detect(0.0, state(105.5, 55.5, 0.0))
    expected = []
    for shape in city.obstacles:
        x, y = np.meshgrid(
            np.linspace(shape.min_m[0], shape.max_m[0], 401),
            np.linspace(shape.min_m[1], shape.max_m[1], 401),
        )
        distance = np.hypot(x - 105.5, y - 55.5)
        bearing = np.arctan2(y - 55.5, x - 105.5)
        if ((distance <= 30.0) & (np.abs(bearing) <= math.pi / 4)).any():
            expected.append(((shape.min_m[0] + shape.max_m[0]) / 2 - 105.5,
                             (shape.min_m[1] + shape.max_m[1]) / 2 - 55.5))
    seen = [(round(d.center_m[0], 6), round(d.center_m[1], 6)) for d in detections.detections]
    assert sorted(seen) == sorted(expected) and len(expected) == 2
