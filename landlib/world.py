"""Rasterise a world (design §5) into the 3D occupancy grid of claim 1 step s1.

Grid convention, used by every planner and checker:

- cell ``(i, j, k)`` covers ``[i·r, (i+1)·r) × [j·r, (j+1)·r) × [k·r, (k+1)·r)`` with ``r`` the
  resolution in metres; its *node* (where a path passes) is at
  ``((i + 0.5)·r, (j + 0.5)·r, k·r)``, so layer ``k = 0`` is the ground (z = 0);
- a cell is *occupied* when a (possibly inflated) obstacle overlaps its interior;
- a cell is *no-fly* when a ``no_fly`` shape overlaps it; no-fly cells are never entered,
  on the ground layer either (a geofence that reaches z = 0 also closes the road; draw it from
  z = 1 m to fence only the air);
- a ground cell is *drivable* when layer 0 is free, not no-fly, and not under ``no_drive``
  grown by the vehicle radius: the car's body stays on land as it stays off walls (a path
  along a river bank keeps half the car's width from the water, and so does a take-off
  point).

Obstacles are inflated by the vehicle radius as a Minkowski sum rounded outward: boxes grow by
the radius sideways and on top (not below the ground), cylinders by the radius in radius and
height. This is conservative at box corners, which is the safe side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from schemas.planning import NoGoArea
from schemas.world import Box, Cylinder, Shape, World, WorldError


@dataclass(frozen=True)
class Grid:
    """The rasterised world.

    ``blocked[i, j, k]`` is True where the vehicle (its centre) may not be: inflated obstacle
    or no-fly. ``occupied`` is the uninflated obstacle occupancy (for collision checkers that
    model the vehicle's own shape). ``drivable[i, j]`` marks ground cells.
    """

    resolution_m: float
    shape: tuple[int, int, int]
    occupied: np.ndarray
    no_fly: np.ndarray
    blocked: np.ndarray
    drivable: np.ndarray

    def node_position_m(self, index: tuple[int, int, int]) -> tuple[float, float, float]:
        """World position (m) of the node of cell ``index``."""
        i, j, k = index
        r = self.resolution_m
        return ((i + 0.5) * r, (j + 0.5) * r, k * r)

    def cell_of(self, position_m: tuple[float, float, float]) -> tuple[int, int, int]:
        """The cell holding ``position_m`` (m); may lie outside the grid (see ``contains``)."""
        r = self.resolution_m
        return (
            math.floor(position_m[0] / r),
            math.floor(position_m[1] / r),
            math.floor(position_m[2] / r + 1e-9),
        )

    def contains(self, index: tuple[int, int, int]) -> bool:
        """True when ``index`` is inside the grid."""
        return all(0 <= value < limit for value, limit in zip(index, self.shape, strict=True))


def _axis_range(low: float, high: float, resolution: float, count: int) -> slice:
    """Cells whose interval [c·r, (c+1)·r) overlaps [low, high] (a degenerate interval counts)."""
    first = max(0, math.floor(low / resolution))
    last = min(count, math.ceil(high / resolution))
    if last <= first and first < count and high >= low:
        last = first + 1
    return slice(first, max(first, last))


def _paint(target: np.ndarray, shape: Shape, resolution: float, grow_m: float, flat: bool) -> None:
    """Set the cells of ``target`` that ``shape`` grown by ``grow_m`` overlaps.

    ``flat`` paints a 2D ``target`` (x-y footprint only).
    """
    nx, ny = target.shape[0], target.shape[1]
    if isinstance(shape, Box):
        xs = _axis_range(shape.min_m[0] - grow_m, shape.max_m[0] + grow_m, resolution, nx)
        ys = _axis_range(shape.min_m[1] - grow_m, shape.max_m[1] + grow_m, resolution, ny)
        if flat:
            target[xs, ys] = True
            return
        low_z = shape.min_m[2] - grow_m if shape.min_m[2] > 0.0 else shape.min_m[2]
        zs = _axis_range(low_z, shape.max_m[2] + grow_m, resolution, target.shape[2])
        target[xs, ys, zs] = True
        return
    assert isinstance(shape, Cylinder)
    radius = shape.radius_m + grow_m
    cx, cy = shape.center_m
    xs = _axis_range(cx - radius, cx + radius, resolution, nx)
    ys = _axis_range(cy - radius, cy + radius, resolution, ny)
    ii = np.arange(xs.start, xs.stop)
    jj = np.arange(ys.start, ys.stop)
    # Distance from the centre to the nearest point of each cell's square.
    near_x = np.clip(cx, ii * resolution, (ii + 1) * resolution) - cx
    near_y = np.clip(cy, jj * resolution, (jj + 1) * resolution) - cy
    inside = near_x[:, None] ** 2 + near_y[None, :] ** 2 < radius**2
    if flat:
        target[xs, ys] |= inside
        return
    zs = _axis_range(0.0, shape.height_m + grow_m, resolution, target.shape[2])
    target[xs, ys, zs] |= inside[:, :, None]


def footprint_distance_m(shape: Shape, x_m: float, y_m: float) -> float:
    """The horizontal distance (m) from (``x_m``, ``y_m``) to the nearest point of
    ``shape``'s footprint (0 inside it)."""
    if isinstance(shape, Box):
        dx = max(shape.min_m[0] - x_m, 0.0, x_m - shape.max_m[0])
        dy = max(shape.min_m[1] - y_m, 0.0, y_m - shape.max_m[1])
        return math.hypot(dx, dy)
    centre_x, centre_y = shape.center_m
    return max(0.0, math.hypot(x_m - centre_x, y_m - centre_y) - shape.radius_m)


def ground_keep_outs(world: World, vehicle_radius_m: float) -> list[tuple[Shape, float]]:
    """What keeps a vehicle of ``vehicle_radius_m`` (m) off the ground, as ``rasterise``
    blocks the ground layer, in exact geometry: each shape with the distance (m) its
    footprint keeps the vehicle's centre away. The ``no_drive`` areas and the obstacles that
    reach the ground layer once grown keep the radius; the ``no_fly`` volumes down to the
    ground keep the centre out of their footprint (they are not grown)."""
    layer_top_m = world.resolution_m
    keep_outs: list[tuple[Shape, float]] = [(area, vehicle_radius_m) for area in world.no_drive]
    keep_outs += [
        (obstacle, vehicle_radius_m) for obstacle in world.obstacles
        if isinstance(obstacle, Cylinder) or obstacle.min_m[2] - vehicle_radius_m < layer_top_m
    ]
    keep_outs += [
        (area, 0.0) for area in world.no_fly
        if isinstance(area, Cylinder) or area.min_m[2] < layer_top_m
    ]
    return keep_outs


def rasterise(world: World, vehicle_radius_m: float) -> Grid:
    """Build the grid of ``world`` with obstacles and ``no_drive`` areas inflated by
    ``vehicle_radius_m`` (m)."""
    if vehicle_radius_m < 0.0:
        raise ValueError(f"vehicle_radius_m must be >= 0, got {vehicle_radius_m}")
    r = world.resolution_m
    shape = tuple(round(length / r) for length in world.size_m)
    nx, ny, nz = shape
    occupied = np.zeros(shape, dtype=np.bool_)
    inflated = np.zeros(shape, dtype=np.bool_)
    no_fly = np.zeros(shape, dtype=np.bool_)
    no_drive = np.zeros((nx, ny), dtype=np.bool_)
    for obstacle in world.obstacles:
        _paint(occupied, obstacle, r, 0.0, flat=False)
        _paint(inflated, obstacle, r, vehicle_radius_m, flat=False)
    for area in world.no_fly:
        _paint(no_fly, area, r, 0.0, flat=False)
    for area in world.no_drive:
        _paint(no_drive, area, r, vehicle_radius_m, flat=True)
    blocked = inflated | no_fly
    drivable = ~blocked[:, :, 0] & ~no_drive
    return Grid(
        resolution_m=r,
        shape=(nx, ny, nz),
        occupied=occupied,
        no_fly=no_fly,
        blocked=blocked,
        drivable=drivable,
    )


def with_no_go_areas(world: World, areas: list[NoGoArea]) -> World:
    """``world`` with ``areas`` added to its obstacles, so that they are rasterised and
    inflated as buildings are (blocked in the air, not drivable on the ground): the no-go
    areas an operator draws (decision plans around them, trajectory checks against them);
    ``WorldError`` naming one that lies outside the world."""
    if not areas:
        return world
    for index, area in enumerate(areas):
        for axis, (low, high) in enumerate(zip(area.min_m, area.max_m, strict=True)):
            if high < 0.0 or low > world.size_m[axis]:
                raise WorldError(
                    f"no_go_areas[{index}] {list(area.min_m)}..{list(area.max_m)} m lies "
                    f"outside the map {list(world.size_m)} m on {'xyz'[axis]}"
                )
    boxes = [Box(min_m=area.min_m, max_m=area.max_m) for area in areas]
    return msgspec.structs.replace(world, obstacles=[*world.obstacles, *boxes])
