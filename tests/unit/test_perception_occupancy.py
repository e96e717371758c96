"""The live grid: rays through cells, log-odds on a small drawn world with exact numbers,
versioned updates a reader follows, and bad messages refused with a clear error."""

from __future__ import annotations

import base64
import math
import zlib

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from landlib.live_map import (
    GridMessageError,
    LiveMap,
    VersionGap,
    decode_cells,
    encode_cells,
    inflation_offsets,
    with_sensed,
)
from landlib.world import rasterise
from schemas.occupancy import GridRegion, GridUpdate
from schemas.sensors import ObstacleDetection, UltrasonicRanges, VisionDetections
from schemas.vehicle import VehicleState
from schemas.world import Box, World
from services.perception.config import GridSettings
from services.perception.occupancy import OccupancyMapper, ray_cells

# 10 x 6 x 3 cells of 1 m; a built-in wall fills x = 8..9 (cells i = 8).
WORLD = World(
    name="drawn",
    size_m=(10.0, 6.0, 3.0),
    resolution_m=1.0,
    obstacles=[Box(min_m=(8.0, 0.0, 0.0), max_m=(9.0, 6.0, 3.0))],
)
SETTINGS = GridSettings()  # hit +0.85, miss -0.4, occupied at 1.2, clamp [-2, 3.5]


def pose(x: float, y: float, yaw_rad: float = 0.0, z: float = 0.0) -> VehicleState:
    return VehicleState(
        stamp_s=0.0,
        position_m=(x, y, z),
        velocity_m_s=(0.0, 0.0, 0.0),
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=yaw_rad,
        yaw_rate_rad_s=0.0,
        steering_angle_rad=0.0,
        mode="drive",
        is_airborne=False,
        battery_fraction=1.0,
        energy_used_j=0.0,
        source="simulation_truth",
    )


def ranges(*values: float, bearings: tuple[float, ...] = (0.0,)) -> UltrasonicRanges:
    return UltrasonicRanges(
        stamp_s=0.0, bearings_rad=list(bearings), ranges_m=list(values), max_range_m=5.0
    )


def box_seen(forward: float, left: float, size: tuple[float, float, float]) -> VisionDetections:
    detection = ObstacleDetection(
        kind="box", center_m=(forward, left, size[2] / 2.0), yaw_rad=0.0, size_m=size
    )
    return VisionDetections(stamp_s=0.0, range_m=6.0, field_of_view_rad=1.5708,
                            detections=[detection])


def nothing_seen() -> VisionDetections:
    return VisionDetections(stamp_s=0.0, range_m=6.0, field_of_view_rad=1.5708, detections=[])


def evidence(mapper: OccupancyMapper) -> dict[tuple[int, int, int], float]:
    """The cells with log-odds other than 0, rounded to 1e-6."""
    return {
        (int(i), int(j), int(k)): round(float(mapper.log_odds[i, j, k]), 6)
        for i, j, k in np.argwhere(mapper.log_odds != 0.0)
    }


def sensed_cells(mapper: OccupancyMapper) -> set[tuple[int, int, int]]:
    return {(int(i), int(j), int(k)) for i, j, k in np.argwhere(mapper.sensed)}


# --- rays ------------------------------------------------------------------------------


def test_a_ray_passes_through_exactly_the_cells_it_crosses() -> None:
    shape = (10, 6, 3)
    along_x = ray_cells(np.array([0.5, 0.5, 0.1]), np.array([3.2, 0.5, 0.1]), 1.0, shape)
    assert along_x == [(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)]
    diagonal = ray_cells(np.array([0.5, 0.5, 0.1]), np.array([2.5, 2.0, 0.1]), 1.0, shape)
    assert diagonal == [(0, 0, 0), (1, 0, 0), (1, 1, 0), (2, 1, 0), (2, 2, 0)]
    leaving = ray_cells(np.array([2.5, 0.5, 0.1]), np.array([-1.5, 0.5, 0.1]), 1.0, shape)
    assert leaving == [(2, 0, 0), (1, 0, 0), (0, 0, 0)], "cut where it leaves the grid"


# --- ultrasonic ------------------------------------------------------------------------


def test_an_echo_raises_its_cell_and_lowers_the_cells_before_it() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    # From the middle of cell (1, 2), an echo at 3.0 m ahead: x = 4.5, the hit 0.1 m on.
    mapper.on_ultrasonic(ranges(3.0), pose(1.5, 2.5))
    assert evidence(mapper) == {(1, 2, 0): -0.4, (2, 2, 0): -0.4, (3, 2, 0): -0.4,
                                (4, 2, 0): 0.85}
    assert sensed_cells(mapper) == set(), "one hit (0.85) is below 1.2"
    assert mapper.take_update(1.0) is None
    mapper.on_ultrasonic(ranges(3.0), pose(1.5, 2.5))
    assert evidence(mapper)[(4, 2, 0)] == 1.7
    assert evidence(mapper)[(1, 2, 0)] == -0.8
    assert sensed_cells(mapper) == {(4, 2, 0)}
    update = mapper.take_update(2.0)
    assert update is not None and update.version == 1 and update.grid_id == "grid-1"
    assert update.region.first_cell == (4, 2, 0) and update.region.cell_counts == (1, 1, 1)
    assert decode_cells(update.region.occupied, (1, 1, 1)).tolist() == [[[True]]]
    assert mapper.take_update(3.0) is None, "nothing changed since"


def test_no_echo_clears_the_whole_ray_and_the_clamp_bounds_it() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    for _ in range(2):
        mapper.on_ultrasonic(ranges(3.0), pose(1.5, 2.5))
    assert sensed_cells(mapper) == {(4, 2, 0)}
    # The obstacle went: no echo within 5 m (the maximum) lowers every cell to x = 6.5.
    mapper.on_ultrasonic(ranges(5.0), pose(1.5, 2.5))
    assert evidence(mapper)[(4, 2, 0)] == pytest.approx(1.3, abs=1e-6)
    assert sensed_cells(mapper) == {(4, 2, 0)}, "1.3 is still >= 1.2"
    mapper.on_ultrasonic(ranges(5.0), pose(1.5, 2.5))
    assert sensed_cells(mapper) == set()
    cleared = mapper.take_update(1.0)
    assert cleared is not None and cleared.version == 1
    assert decode_cells(cleared.region.occupied, (1, 1, 1)).tolist() == [[[False]]]
    for _ in range(10):
        mapper.on_ultrasonic(ranges(5.0), pose(1.5, 2.5))
    assert set(evidence(mapper).values()) == {-2.0}, "clamped at the minimum"
    assert sorted(evidence(mapper)) == [(i, 2, 0) for i in range(1, 7)]


def test_the_built_in_map_is_never_cleared() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    # A ray that claims to see through the built-in wall at x = 8 (no echo to 5.5 + 5): the
    # wall's cell keeps no evidence, the cell behind it is lowered like any other.
    for _ in range(5):
        mapper.on_ultrasonic(ranges(5.0), pose(5.5, 2.5))
    assert evidence(mapper) == {(5, 2, 0): -2.0, (6, 2, 0): -2.0, (7, 2, 0): -2.0,
                                (9, 2, 0): -2.0}
    assert sensed_cells(mapper) == set()
    assert mapper.take_update(1.0) is None
    # Echoes off the wall are not news either: the built-in map has the cell.
    for _ in range(3):
        mapper.on_ultrasonic(ranges(2.4), pose(5.5, 2.5))
    assert sensed_cells(mapper) == set()
    planned = with_sensed(rasterise(WORLD, 0.8), mapper.sensed, 0.8)
    assert planned.blocked[8, 2, 0] and planned.occupied[8, 2, 0]


def test_the_built_in_map_seen_with_a_pose_error_adds_nothing() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    # The wall's face is at x = 8; the pose is 0.6 m short of the truth (x 5.5, not 6.1):
    # the echo (1.9 m) lands at x = 7.5, in the cell before the wall, and the camera's wall
    # (x 8..9 seen 2.5 m ahead) covers the centres of cells 7 and 8.
    wall = ObstacleDetection(kind="box", center_m=(3.0, 0.0, 1.5), yaw_rad=0.0,
                             size_m=(1.0, 6.0, 3.0))
    for _ in range(3):
        mapper.on_ultrasonic(ranges(1.9), pose(5.5, 2.5))
        mapper.on_vision(VisionDetections(stamp_s=0.0, range_m=6.0, field_of_view_rad=1.5708,
                                          detections=[wall]), pose(5.0, 3.0))
    assert sensed_cells(mapper) == set()
    assert mapper.take_update(1.0) is None


def test_rays_turn_with_the_heading_and_start_at_the_sensors_height() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    # Facing north (+y), bearings 0 (ahead) and pi/2 (left: -x); 1.95 m up: layer 2.
    north = pose(4.5, 0.5, yaw_rad=math.pi / 2.0, z=1.85)
    mapper.on_ultrasonic(ranges(2.0, 1.0, bearings=(0.0, math.pi / 2.0)), north)
    assert evidence(mapper) == {
        (4, 0, 1): -0.4, (4, 1, 1): -0.4, (4, 2, 1): 0.85,  # ahead: y = 0.5 .. 2.6
        (3, 0, 1): 0.85,  # left: x = 4.5 .. 3.4; the start cell (4, 0) is lowered once
    }


# --- vision -----------------------------------------------------------------------------


def test_a_detected_box_takes_the_cells_whose_centres_it_covers() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    # A 2 x 2 x 2 m box seen 3.5 m ahead of (1.5, 2.5): x 4..6, y 1.5..3.5 (off the cell
    # boundaries in y), z 0..2. Centres inside the box grown by 0.25 m: i 4, 5; j 1, 2, 3; k 0, 1.
    seen = box_seen(3.5, 0.0, (2.0, 2.0, 2.0))
    mapper.on_vision(seen, pose(1.5, 2.5))
    expected = {(i, j, k) for i in (4, 5) for j in (1, 2, 3) for k in (0, 1)}
    assert evidence(mapper) == {cell: 0.85 for cell in expected}
    mapper.on_vision(seen, pose(1.5, 2.5))
    assert sensed_cells(mapper) == expected
    update = mapper.take_update(1.0)
    assert update is not None
    assert update.region.first_cell == (4, 1, 0) and update.region.cell_counts == (2, 3, 2)


def test_a_box_on_cell_boundaries_does_not_spill_into_the_next_cells() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    # x 4..6, y 2..4: noise of 0.2 m would not take in cells 3 or 6 (margin 0.25 m).
    seen = box_seen(3.5 - 0.2, 0.5 + 0.2, (2.0, 2.0, 1.0))
    mapper.on_vision(seen, pose(1.5, 2.5))
    assert set(evidence(mapper)) == {(i, j, 0) for i in (4, 5) for j in (2, 3)}


def test_cells_the_camera_sees_free_are_cleared_and_those_out_of_view_are_kept() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    seen = box_seen(3.5, 0.0, (1.0, 1.0, 1.0))  # x 4.5..5.5 y 2..3: cells (4|5, 2, 0)
    for _ in range(2):
        mapper.on_vision(seen, pose(1.5, 2.5))
    assert sensed_cells(mapper) == {(4, 2, 0), (5, 2, 0)}
    mapper.take_update(1.0)
    # Looking away (south): out of the field of view, nothing changes.
    mapper.on_vision(nothing_seen(), pose(1.5, 2.5, yaw_rad=-math.pi / 2.0))
    assert evidence(mapper) == {(4, 2, 0): 1.7, (5, 2, 0): 1.7}
    # Looking at it and seeing nothing: 1.7 -> 1.3 -> 0.9, cleared at the second look.
    mapper.on_vision(nothing_seen(), pose(1.5, 2.5))
    assert sensed_cells(mapper) == {(4, 2, 0), (5, 2, 0)}
    mapper.on_vision(nothing_seen(), pose(1.5, 2.5))
    assert sensed_cells(mapper) == set()
    update = mapper.take_update(2.0)
    assert update is not None and update.version == 2
    assert not decode_cells(update.region.occupied, update.region.cell_counts).any()


# --- the reader's side ------------------------------------------------------------------


def test_a_reader_follows_the_updates_and_sees_gaps_and_other_grids() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    reader = LiveMap.from_message(mapper.full_grid(0.0))
    assert reader.version == 0 and not reader.sensed.any()
    updates = []
    for distance in (1.0, 2.0, 3.0):  # each echo further on: the last one's cell cleared
        for _ in range(2):
            mapper.on_ultrasonic(ranges(distance), pose(1.5, 2.5))
        update = mapper.take_update(1.0)
        assert update is not None
        updates.append(update)
    assert reader.apply(updates[0]) == (slice(2, 3), slice(2, 3), slice(0, 1))
    assert reader.apply(updates[0]) is None, "a version it has: skipped"
    with pytest.raises(VersionGap, match="update 3 after version 1"):
        reader.apply(updates[2])
    reader.apply(updates[1])
    reader.apply(updates[2])
    assert np.array_equal(reader.sensed, mapper.sensed) and reader.version == 3
    restarted = msgspec.structs.replace(updates[0], grid_id="grid-2", version=4)
    with pytest.raises(VersionGap, match="grid 'grid-2'"):
        reader.apply(restarted)


def test_the_planners_grid_blocks_the_sensed_cells_inflated_like_a_box_of_the_map() -> None:
    # A box with its faces on cell boundaries, sensed, blocks what the same box in the world
    # file blocks after the vehicle's inflation (0.8 m: one cell all round).
    box = Box(min_m=(3.0, 2.0, 0.0), max_m=(5.0, 3.0, 2.0))
    mapped = rasterise(msgspec.structs.replace(WORLD, obstacles=[*WORLD.obstacles, box]), 0.8)
    sensed = rasterise(msgspec.structs.replace(WORLD, obstacles=[box]), 0.0).occupied
    live = with_sensed(rasterise(WORLD, 0.8), sensed, 0.8)
    assert np.array_equal(live.blocked, mapped.blocked)
    assert np.array_equal(live.drivable, mapped.drivable)
    assert np.array_equal(live.occupied, mapped.occupied)


@settings(max_examples=60, deadline=None)
@given(
    st.sets(st.tuples(st.integers(0, 9), st.integers(0, 5), st.integers(0, 2)), max_size=6),
    st.sampled_from([0.0, 0.5, 0.8, 1.5, 2.5]),
)
def test_sensed_cells_inflate_as_a_dilation_of_the_whole_grid(
    cells: set[tuple[int, int, int]], radius_m: float
) -> None:
    # The inflation works on the box round the sensed cells only; what it blocks is what
    # dilating the whole layer blocks, at the grid's edges too.
    sensed = np.zeros((10, 6, 3), dtype=bool)
    for cell in cells:
        sensed[cell] = True
    built_in = rasterise(WORLD, radius_m)
    live = with_sensed(built_in, sensed, radius_m)
    inflated = sensed
    if radius_m > 0.0 and sensed.any():
        offsets = inflation_offsets(radius_m, 1.0)
        inflated = ndimage.binary_dilation(sensed, structure=offsets)
    assert np.array_equal(live.blocked, built_in.blocked | inflated)
    assert np.array_equal(live.drivable, built_in.drivable & ~live.blocked[:, :, 0])
    assert np.array_equal(live.occupied, built_in.occupied | sensed)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(0.5, 7.5), st.floats(0.5, 5.5), st.floats(-math.pi, math.pi),
            st.floats(0.0, 5.0), st.booleans(),
        ),
        min_size=1,
        max_size=12,
    )
)
def test_full_grid_plus_updates_is_the_mappers_layer(
    readings: list[tuple[float, float, float, float, bool]],
) -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    reader = LiveMap.from_message(mapper.full_grid(0.0))
    late_reader = None
    for index, (x, y, yaw, distance, is_vision) in enumerate(readings):
        at = pose(x, y, yaw)
        if is_vision:
            mapper.on_vision(box_seen(distance + 0.5, 0.0, (1.0, 1.0, 1.0)), at)
        else:
            mapper.on_ultrasonic(ranges(distance), at)
        if index == len(readings) // 2:
            late_reader = LiveMap.from_message(mapper.full_grid(0.0))  # pending changes in it
        update = mapper.take_update(float(index))
        if update is not None:
            reader.apply(update)
            if late_reader is not None:
                late_reader.apply(update)
    assert np.array_equal(reader.sensed, mapper.sensed)
    assert late_reader is not None and np.array_equal(late_reader.sensed, mapper.sensed)
    assert not (mapper.sensed & mapper.built_in).any()


# --- bad input --------------------------------------------------------------------------


def update_with(region: GridRegion, version: int = 1, world_name: str = "drawn") -> GridUpdate:
    return GridUpdate(stamp_s=0.0, grid_id="grid-1", world_name=world_name, version=version,
                      region=region)


def reader() -> LiveMap:
    return LiveMap.from_message(OccupancyMapper(WORLD, SETTINGS, "grid-1").full_grid(0.0))


def test_malformed_updates_are_refused_naming_the_problem_and_change_nothing() -> None:
    live = reader()
    one = encode_cells(np.ones((1, 1, 1), dtype=np.bool_))
    cases = {
        "outside the grid's 0..9": GridRegion(first_cell=(9, 0, 0), cell_counts=(2, 1, 1),
                                              occupied=encode_cells(np.ones((2, 1, 1), bool))),
        "not base64": GridRegion(first_cell=(0, 0, 0), cell_counts=(1, 1, 1), occupied="%%%"),
        "not zlib": GridRegion(first_cell=(0, 0, 0), cell_counts=(1, 1, 1),
                               occupied=base64.b64encode(b"plain").decode()),
        "more than the 1 bytes of": GridRegion(first_cell=(0, 0, 0), cell_counts=(2, 2, 2),
                                               occupied=encode_cells(np.ones(20, bool))),
        r"holds 1 bytes, not the 2 of": GridRegion(first_cell=(0, 0, 0), cell_counts=(3, 2, 2),
                                                   occupied=encode_cells(np.ones(8, bool))),
        "truncated": GridRegion(first_cell=(0, 0, 0), cell_counts=(1, 1, 1),
                                occupied=base64.b64encode(zlib.compress(b"\x80")[:-2]).decode()),
        "more than the 1 bytes": GridRegion(  # a zip bomb: inflates far past its region
            first_cell=(0, 0, 0), cell_counts=(1, 1, 1),
            occupied=base64.b64encode(zlib.compress(bytes(10_000_000))).decode()),
    }
    for expected, region in cases.items():
        with pytest.raises(GridMessageError, match=expected):
            live.apply(update_with(region))
    with pytest.raises(GridMessageError, match="world 'other'"):
        live.apply(update_with(GridRegion(first_cell=(0, 0, 0), cell_counts=(1, 1, 1),
                                          occupied=one), world_name="other"))
    assert live.version == 0 and not live.sensed.any()


def test_a_full_grid_whose_layer_does_not_fit_its_world_is_refused() -> None:
    grid = OccupancyMapper(WORLD, SETTINGS, "grid-1").full_grid(0.0)
    short = msgspec.structs.replace(grid, sensed=GridRegion(
        first_cell=(0, 0, 0), cell_counts=(10, 6, 2), occupied=encode_cells(np.zeros((10, 6, 2)))))
    with pytest.raises(GridMessageError, match=r"spans \[10, 6, 2\] cells"):
        LiveMap.from_message(short)


def test_ranges_without_their_bearings_are_refused() -> None:
    mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
    with pytest.raises(ValueError, match="2 ranges for 1 bearings"):
        mapper.on_ultrasonic(ranges(1.0, 2.0), pose(1.5, 2.5))
