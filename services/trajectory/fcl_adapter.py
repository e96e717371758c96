"""FCL adapter: the vehicle's yawed box against the occupancy and moving objects (FCL lives here).

The occupancy becomes a broad-phase manager (dynamic AABB tree) of boxes: each run of occupied
cells up a column is one box, and neighbouring columns with the same run along y are merged,
so a wall of thousands of cells is a handful of boxes. Moving objects are spheres placed at
their predicted positions for each sample time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import fcl
import numpy as np

from services.trajectory.aliases import BoolArray


def _column_runs(occupied: BoolArray) -> list[tuple[int, int, int, int, int]]:
    """Boxes ``(i, j_first, j_last, k_first, k_last)`` of vertical runs merged along y."""
    boxes = []
    nx, ny, _ = occupied.shape
    for i in range(nx):
        open_runs: dict[tuple[int, int], int] = {}
        for j in range(ny + 1):
            runs = set()
            if j < ny:
                column = occupied[i, j]
                if column.any():
                    padded = np.concatenate([[False], column, [False]])
                    edges = np.flatnonzero(padded[1:] != padded[:-1])
                    runs = {(int(edges[n]), int(edges[n + 1]) - 1) for n in range(0, len(edges), 2)}
            for run in list(open_runs):
                if run not in runs:
                    boxes.append((i, open_runs.pop(run), j - 1, run[0], run[1]))
            for run in runs:
                open_runs.setdefault(run, j)
    return boxes


class CollisionModel:
    """The static occupancy as FCL boxes plus the vehicle body (``length × width × height`` m)."""

    def __init__(
        self,
        occupied: BoolArray,
        resolution_m: float,
        body_size_m: tuple[float, float, float],
        offset_cells: tuple[int, int, int] = (0, 0, 0),
        base: CollisionModel | None = None,
    ) -> None:
        """Boxes of the ``occupied`` cells (whose first cell is the grid's cell
        ``offset_cells``), checked together with ``base``'s when given: a few sensed cells
        added to a city's hundred thousand boxes without building those again."""
        self._manager = fcl.DynamicAABBTreeCollisionManager()
        objects = []
        r = resolution_m
        di, dj, dk = offset_cells
        for i, j_first, j_last, k_first, k_last in _column_runs(occupied):
            size = (r, (j_last - j_first + 1) * r, (k_last - k_first + 1) * r)
            centre = (
                (i + di + 0.5) * r,
                (j_first + j_last + 1 + 2 * dj) * 0.5 * r,
                (k_first + k_last + 1 + 2 * dk) * 0.5 * r,
            )
            objects.append(fcl.CollisionObject(fcl.Box(*size), fcl.Transform(np.array(centre))))
        self._objects = objects  # FCL keeps raw pointers: the objects must outlive the manager.
        if objects:
            self._manager.registerObjects(objects)
            self._manager.setup()
        # The base's managers (and, through the base, their objects) stay alive with this one.
        self._base = base
        self._managers: list[fcl.DynamicAABBTreeCollisionManager] = (
            [self._manager] if objects else []
        ) + (base._managers if base is not None else [])
        self.box_count: int = len(objects) + (base.box_count if base is not None else 0)
        self._body = fcl.CollisionObject(fcl.Box(*body_size_m), fcl.Transform())
        self._request = fcl.CollisionRequest()
        self._half_height = 0.5 * body_size_m[2]

    def _place(self, position_m: Iterable[float], yaw_rad: float) -> None:
        x, y, z = position_m
        half = 0.5 * yaw_rad
        self._body.setTranslation(np.array([x, y, z + self._half_height]))
        self._body.setQuatRotation(np.array([math.cos(half), 0.0, 0.0, math.sin(half)]))

    def collides(self, position_m: Iterable[float], yaw_rad: float) -> bool:
        """True when the body at ``position_m`` (bottom centre, m) and yaw touches an obstacle."""
        if not self._managers:
            return False
        self._place(position_m, yaw_rad)
        for manager in self._managers:
            # A fresh result per query: FCL results accumulate contacts.
            data = fcl.CollisionData(self._request, fcl.CollisionResult())
            manager.collide(self._body, data, fcl.defaultCollisionCallback)
            if data.result.is_collision:
                return True
        return False

    def collides_with_sphere(
        self,
        position_m: Iterable[float],
        yaw_rad: float,
        centre_m: Iterable[float],
        radius_m: float,
    ) -> bool:
        """True when the body touches a sphere (a moving object's predicted volume)."""
        self._place(position_m, yaw_rad)
        sphere = fcl.CollisionObject(
            fcl.Sphere(radius_m), fcl.Transform(np.asarray(centre_m, float))
        )
        return fcl.collide(self._body, sphere, self._request, fcl.CollisionResult()) > 0
