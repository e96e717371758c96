"""Clearance maps and corridor masks that the planners and the checkers share.

The planners see the vehicle as discs (on the ground) or a sphere (in the air) and ask a
cheap question per state: is the clearance at this point at least the disc radius plus the
requested extra clearance, and is the point inside decision's corridor? Both are answered by
one lookup in a precomputed byte mask, because OMPL calls back into Python for every state
(about 1 µs per call). FCL with the vehicle's real yawed box is the final word (``evaluate``).

Clearance is the Euclidean distance transform of the obstacle cells, from cell centre to the
nearest obstacle cell centre, minus half a cell: a cell-resolution estimate of the distance to
the obstacle's surface, good enough to steer the planners.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from landlib.live_map import span_of
from landlib.world import Grid
from schemas.vehicle_description import VehicleDescription
from services.trajectory.aliases import BoolArray, FloatArray, StateCheck

ClearanceMap = npt.NDArray[np.float32]
"""Clearance (m) per cell, in single precision (a million cells per map)."""


@dataclass(frozen=True)
class Clearance:
    """Clearance maps of one grid (m): ``ground[i, j]`` on layer 0, ``air[i, j, k]`` in 3D.

    Ground clearance counts obstacles and every non-drivable cell (river, no-fly) as an
    obstacle; air clearance counts obstacles and no-fly cells.
    """

    grid: Grid
    ground: ClearanceMap
    air: ClearanceMap


def compute_clearance(grid: Grid) -> Clearance:
    """Distance transforms of ``grid`` (about 0.1 s for a million cells; cache the result)."""
    resolution = grid.resolution_m
    ground_obstacle = grid.occupied[:, :, 0] | ~grid.drivable
    air_obstacle = grid.occupied | grid.no_fly
    return Clearance(
        grid=grid,
        ground=_clearance_m(ground_obstacle, resolution),
        air=_clearance_m(air_obstacle, resolution),
    )


SENSED_REACH_M = 20.0
"""How far (m) from perception's sensed cells ``with_sensed_clearance`` works out their
clearance; beyond it a cell keeps the built-in map's. Exact for every use, each of which
compares a clearance with a few metres at most (the planners' disc radius plus the requested
clearance, the evaluation's sphere test, the cost's ``clearance_target_m`` plus half the
width): a cell farther than the reach from every sensed cell has more than that clearance
from them, and its verdicts are the same whichever clearance it is given above it."""


def with_sensed_clearance(built_in: Clearance, grid: Grid, sensed: BoolArray) -> Clearance:
    """The clearance of ``grid`` (``built_in``'s grid with the ``sensed`` cells occupied,
    ``landlib.live_map.with_sensed`` at radius 0) from ``built_in``'s: the distance to the
    nearest of two sets of cells is the smaller of the distances to each, so only the
    sensed cells' transform is new, and only within ``SENSED_REACH_M`` of them (a city's
    two transforms of 16 M cells took 2 s a grid update)."""
    if not sensed.any():
        return Clearance(grid=grid, ground=built_in.ground, air=built_in.air)
    resolution = grid.resolution_m
    reach = math.ceil(SENSED_REACH_M / resolution)
    box = tuple(span_of(sensed, axis, reach) for axis in range(3))
    air = built_in.air.copy()
    air[box] = np.minimum(air[box], _clearance_m(sensed[box], resolution))
    ground = built_in.ground
    if sensed[:, :, 0].any():
        ground = ground.copy()
        flat = box[:2]
        ground[flat] = np.minimum(ground[flat], _clearance_m(sensed[flat + (0,)], resolution))
    return Clearance(grid=grid, ground=ground, air=air)


def _clearance_m(obstacle: BoolArray, resolution: float) -> ClearanceMap:
    if not obstacle.any():
        return np.full(obstacle.shape, 1e6, dtype=np.float32)
    distance = ndimage.distance_transform_edt(~obstacle).astype(np.float32)
    return np.maximum(distance * resolution - 0.5 * resolution, 0.0)


def corridor_cells(
    grid: Grid,
    points_m: Sequence[Sequence[float]],
    half_width_m: float,
    start_room_m: float = 0.0,
) -> tuple[slice, slice, BoolArray]:
    """Cells within ``half_width_m`` (horizontally) of the polyline ``points_m``, and within
    ``start_room_m`` of its first point.

    Returns the x and y slices of the crop that holds the corridor and its boolean mask.
    """
    resolution = grid.resolution_m
    nx, ny, _ = grid.shape
    points = np.asarray(points_m, dtype=float)[:, :2]
    margin = half_width_m + resolution
    room_low, room_high = points[0] - start_room_m, points[0] + start_room_m
    low = np.floor(np.minimum(points.min(axis=0) - margin, room_low) / resolution).astype(int)
    high = np.ceil(np.maximum(points.max(axis=0) + margin, room_high) / resolution).astype(int)
    xs = slice(max(0, int(low[0])), min(nx, int(high[0])))
    ys = slice(max(0, int(low[1])), min(ny, int(high[1])))
    on_path = np.zeros((xs.stop - xs.start, ys.stop - ys.start), dtype=bool)
    dense = densify(points, 0.5 * resolution)
    cells = np.floor(dense / resolution).astype(int) - np.array([xs.start, ys.start])
    inside = (
        (cells[:, 0] >= 0)
        & (cells[:, 0] < on_path.shape[0])
        & (cells[:, 1] >= 0)
        & (cells[:, 1] < on_path.shape[1])
    )
    on_path[cells[inside, 0], cells[inside, 1]] = True
    distance = ndimage.distance_transform_edt(~on_path) * resolution
    corridor = distance <= half_width_m
    if start_room_m > 0.0:
        centres_x = (np.arange(xs.start, xs.stop) + 0.5) * resolution - points[0, 0]
        centres_y = (np.arange(ys.start, ys.stop) + 0.5) * resolution - points[0, 1]
        corridor |= np.hypot(centres_x[:, None], centres_y[None, :]) <= start_room_m
    return xs, ys, corridor


def densify(points: FloatArray, step_m: float) -> FloatArray:
    """The polyline through ``points`` resampled at ``step_m`` or finer."""
    pieces = [points[:1]]
    for start, end in zip(points[:-1], points[1:], strict=True):
        count = max(1, math.ceil(float(np.linalg.norm(end - start)) / step_m))
        fractions = np.linspace(0.0, 1.0, count + 1)[1:, None]
        pieces.append(start + fractions * (end - start))
    return np.concatenate(pieces)


@dataclass(frozen=True)
class PointMask:
    """A boolean mask over a crop of the grid, flattened to bytes for O(1) Python lookups."""

    flat: bytes
    origin_cell: tuple[int, int, int]
    shape: tuple[int, int, int]
    resolution_m: float

    def point_check(self, z_offset_m: float = 0.0) -> StateCheck:
        """``is_free(x, y, z)``: the cell of the point ``z_offset_m`` above is in and allowed.

        A closure over plain locals: OMPL calls it for every state it checks.
        """
        inverse = 1.0 / self.resolution_m
        origin_i, origin_j, origin_k = self.origin_cell
        nx, ny, nz = self.shape
        flat = self.flat
        floor = math.floor

        def is_free(x_m: float, y_m: float, z_m: float) -> bool:
            i = floor(x_m * inverse) - origin_i
            j = floor(y_m * inverse) - origin_j
            k = floor((z_m + z_offset_m) * inverse + 1e-9) - origin_k
            if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                return flat[(i * ny + j) * nz + k] != 0
            return False

        return is_free


def make_point_mask(
    allowed: BoolArray, origin_cell: tuple[int, int, int], resolution_m: float
) -> PointMask:
    """Pack a 3D boolean array (a crop starting at ``origin_cell``) into a ``PointMask``."""
    allowed3 = allowed if allowed.ndim == 3 else allowed[:, :, None]
    shape = (int(allowed3.shape[0]), int(allowed3.shape[1]), int(allowed3.shape[2]))
    return PointMask(
        flat=np.ascontiguousarray(allowed3, dtype=np.uint8).tobytes(),
        origin_cell=origin_cell,
        shape=shape,
        resolution_m=resolution_m,
    )


def ground_mask(
    clearance: Clearance,
    points_m: Sequence[Sequence[float]],
    half_width_m: float,
    required_clearance_m: float,
    start_room_m: float = 0.0,
) -> PointMask:
    """Layer-0 cells in the corridor (with ``start_room_m`` round its start: ``corridor_cells``)
    with at least ``required_clearance_m`` ground clearance."""
    xs, ys, corridor = corridor_cells(clearance.grid, points_m, half_width_m, start_room_m)
    allowed = corridor & (clearance.ground[xs, ys] >= required_clearance_m)
    return make_point_mask(allowed, (xs.start, ys.start, 0), clearance.grid.resolution_m)


def air_mask(
    clearance: Clearance,
    points_m: Sequence[Sequence[float]],
    half_width_m: float,
    required_clearance_m: float,
    minimum_altitude_m: float,
) -> PointMask:
    """Cells in the corridor, at or above ``minimum_altitude_m``, with enough air clearance.

    The mask is looked up at the vehicle box's centre.
    """
    grid = clearance.grid
    xs, ys, corridor = corridor_cells(grid, points_m, half_width_m)
    allowed = corridor[:, :, None] & (clearance.air[xs, ys, :] >= required_clearance_m)
    lowest = math.ceil(minimum_altitude_m / grid.resolution_m - 1e-9)
    allowed[:, :, :lowest] = False
    return make_point_mask(allowed, (xs.start, ys.start, 0), grid.resolution_m)


def body_discs(length_m: float, width_m: float) -> tuple[tuple[float, ...], float]:
    """Three discs along the heading that cover a ``length_m`` × ``width_m`` box.

    Returns the discs' offsets along the heading (m) and their common radius (m).
    """
    offset = length_m / 3.0
    radius = math.hypot(length_m / 6.0, width_m / 2.0)
    return (-offset, 0.0, offset), radius


def body_sphere_radius_m(vehicle: VehicleDescription) -> float:
    """Radius (m) of the sphere around the vehicle's box."""
    body = vehicle.body
    return 0.5 * math.sqrt(body.length_m**2 + body.width_m**2 + body.height_m**2)


def ground_validity(mask: PointMask, offsets_m: Sequence[float]) -> StateCheck:
    """``is_valid(x, y, yaw)``: every body disc centre lies on an allowed cell of ``mask``."""
    inverse = 1.0 / mask.resolution_m
    origin_i, origin_j, _ = mask.origin_cell
    nx, ny, nz = mask.shape
    flat = mask.flat
    floor = math.floor
    offsets = tuple(offsets_m)

    def is_valid(x_m: float, y_m: float, yaw_rad: float) -> bool:
        cosine = math.cos(yaw_rad)
        sine = math.sin(yaw_rad)
        for offset in offsets:
            i = floor((x_m + offset * cosine) * inverse) - origin_i
            j = floor((y_m + offset * sine) * inverse) - origin_j
            if not (0 <= i < nx and 0 <= j < ny and flat[(i * ny + j) * nz]):
                return False
        return True

    return is_valid


def sample_clearance(
    clearance_map: ClearanceMap, resolution_m: float, points_m: FloatArray
) -> FloatArray:
    """Clearance (m) at each of ``points_m`` (N×2 or N×3); 0 outside the map."""
    cells = np.floor(points_m / resolution_m + 1e-9).astype(int)
    shape = np.array(clearance_map.shape)
    inside = np.all((cells >= 0) & (cells < shape), axis=1)
    values = np.zeros(len(points_m), dtype=float)
    index = tuple(cells[inside].T)
    values[inside] = clearance_map[index]
    return values
