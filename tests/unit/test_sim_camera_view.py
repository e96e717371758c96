"""The simulator's forward camera picture on drawn worlds: what each pixel shows (sky, grass,
water, outside the world, a box's face or roof, a cylinder's wall), exactly, and the encoding."""

from __future__ import annotations

import io
import math

import msgspec
import numpy as np
import pytest
from PIL import Image

from schemas.world import decode_world
from services.sim.camera_view import (
    BUILDING_RGB,
    GRASS_RGB,
    OUTSIDE_RGB,
    SHADE_BY_FACE,
    SKY_RGB,
    WATER_RGB,
    CameraViewSettings,
    encode,
    render,
)
from tests.conftest import ROOT

# A river (no-drive) across the world at x 40..50; a 4 x 10 x 5 m box at x 20..24 (y 5..15);
# a cylinder (r 2, 5 m) at (20, 40).
WORLD = decode_world(
    b'{"name":"t","size_m":[100,100,30],"resolution_m":1.0,'
    b'"obstacles":[{"type":"box","min_m":[20,5,0],"max_m":[24,15,5]},'
    b'{"type":"cylinder","center_m":[20,40],"radius_m":2.0,"height_m":5.0}],'
    b'"no_drive":[{"type":"box","min_m":[40,0,0],"max_m":[50,100,0]}]}'
)
SMALL = CameraViewSettings(width_px=64, height_px=48, encoding="png")
"""90 degrees across 64 pixels: the focal length is 32 px; rows 23 and 24 straddle the
horizon, the top and bottom rows look 36 degrees up and down."""


def shaded(face: str) -> list[int]:
    return [int(value) for value in np.rint(SHADE_BY_FACE[face] * np.array(BUILDING_RGB))]


def pixel(picture: np.ndarray, row: int, column: int) -> list[int]:
    return [int(value) for value in picture[row, column]]


def test_a_box_straight_ahead_fills_the_centre_with_its_facing_wall_sky_above_grass_below() -> None:
    picture = render(WORLD, SMALL, (10.0, 10.0, 0.0), 0.0)
    assert picture.shape == (48, 64, 3) and picture.dtype == np.uint8
    # The ray along the axis meets the box's west wall (x = 20) at 1.5 m up.
    for row, column in ((23, 31), (23, 32), (24, 31), (24, 32)):
        assert pixel(picture, row, column) == shaded("-x")
    assert pixel(picture, 0, 32) == list(SKY_RGB)  # over the 5 m roof: 1.5 + 10 x 0.73 m
    assert pixel(picture, 47, 32) == list(GRASS_RGB)  # the ground 2 m ahead


def test_facing_away_the_horizon_splits_sky_from_the_ground_outside_the_world() -> None:
    picture = render(WORLD, SMALL, (10.0, 10.0, 0.0), math.pi)
    assert pixel(picture, 23, 32) == list(SKY_RGB)
    assert pixel(picture, 24, 32) == list(OUTSIDE_RGB)  # ground 96 m west: x = -86 m
    assert pixel(picture, 47, 32) == list(GRASS_RGB)


def test_each_face_has_its_shade_and_the_roof_seen_from_above_is_brightest() -> None:
    from_the_north = render(WORLD, SMALL, (22.0, 30.0, 0.0), -math.pi / 2)
    assert pixel(from_the_north, 24, 32) == shaded("+y")
    from_the_east = render(WORLD, SMALL, (34.0, 10.0, 0.0), math.pi)
    assert pixel(from_the_east, 24, 32) == shaded("+x")
    from_the_south = render(WORLD, SMALL, (22.0, 0.5, 0.0), math.pi / 2)
    assert pixel(from_the_south, 24, 32) == shaded("-y")
    # 8 m up, 6 m short of the box: the bottom row's ray clears the edge and meets the roof.
    over = render(WORLD, SMALL, (14.0, 10.0, 8.0), 0.0)
    assert pixel(over, 47, 32) == shaded("top")


def test_a_cylinder_ahead_shows_its_wall_shaded_by_its_normal() -> None:
    # An odd size puts pixel (24, 32) on the optical axis, whose hit's normal points west
    # (-1, 0): 0.75 + 0.15 = 0.9 of the building colour.
    odd = msgspec.structs.replace(SMALL, width_px=65, height_px=49)
    picture = render(WORLD, odd, (10.0, 40.0, 0.0), 0.0)
    expected = [int(value) for value in np.rint(0.9 * np.array(BUILDING_RGB))]
    assert pixel(picture, 24, 32) == expected


def test_the_river_is_water_under_a_camera_above_it_and_grass_beside() -> None:
    # 10 m over the river facing north: the bottom row meets the ground 15.7 m ahead, at
    # x = 45 m in the middle (water) and 15 m to either side at the edges (grass).
    picture = render(WORLD, SMALL, (45.0, 10.0, 10.0), math.pi / 2)
    assert pixel(picture, 47, 32) == list(WATER_RGB)
    assert pixel(picture, 47, 0) == list(GRASS_RGB)
    assert pixel(picture, 47, 63) == list(GRASS_RGB)
    assert pixel(picture, 0, 32) == list(SKY_RGB)


def test_png_keeps_every_pixel_and_jpeg_is_a_jpeg_of_the_size() -> None:
    picture = render(WORLD, SMALL, (10.0, 10.0, 0.0), 0.0)
    png = Image.open(io.BytesIO(encode(picture, SMALL)))
    assert png.format == "PNG" and np.array_equal(np.asarray(png), picture)
    jpeg_settings = msgspec.structs.replace(SMALL, encoding="jpeg")
    jpeg = Image.open(io.BytesIO(encode(picture, jpeg_settings)))
    assert jpeg.format == "JPEG" and jpeg.size == (64, 48)


def test_settings_refuse_a_slow_rate_and_unknown_keys() -> None:
    with pytest.raises(msgspec.ValidationError, match="rate_hz"):
        msgspec.convert({"rate_hz": 1.0}, CameraViewSettings)
    with pytest.raises(msgspec.ValidationError, match="colour"):
        msgspec.convert({"colour": "red"}, CameraViewSettings)


@pytest.mark.parametrize("name", ["city", "river", "walls"])
def test_culling_changes_no_pixel_of_the_shipped_worlds(name: str) -> None:
    """From 40 seeded poses in each world (on the ground and up to 40 m, every heading), the
    culled picture equals the one that casts every obstacle over every pixel."""
    world = decode_world((ROOT / "worlds" / f"{name}.json").read_bytes())
    culled = CameraViewSettings(width_px=80, height_px=60)
    everything = msgspec.structs.replace(culled, is_culled=False)
    random = np.random.default_rng(7)
    for _ in range(40):
        height = float(random.choice([0.0, random.uniform(0.0, 40.0)]))
        position = (
            float(random.uniform(0.0, world.size_m[0])),
            float(random.uniform(0.0, world.size_m[1])),
            height,
        )
        yaw = float(random.uniform(-math.pi, math.pi))
        assert np.array_equal(
            render(world, culled, position, yaw), render(world, everything, position, yaw)
        ), (position, yaw)
