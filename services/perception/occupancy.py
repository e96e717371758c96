"""The live grid (claim 1 step s1): the built-in map plus what the ultrasonic rays and the
camera find, as log-odds of occupancy per cell (pure: no bus, no clock).

The grid's cells are the world's (``landlib.world`` convention). Every cell starts at log-odds
0 (unknown, p = 0.5); the built-in map's obstacles are occupied by the survey and never
cleared (a sensor that sees through a wall is wrong, not the map). What the sensors add:

- an ultrasonic ray (horizontal, from the vehicle's position ``ultrasonic_height_m`` up, at
  its bearing from the heading) lowers every cell it passes through up to its range, and
  with an echo (a range below the sensor's maximum) raises the cell ``hit_depth_m`` beyond the
  range, unless that cell is a built-in one or next to one: the echo is the map's obstacle,
  seen with the pose's error; the cells are those the segment passes through (Amanatides &
  Woo's traversal);
- a vision detection raises every cell whose centre lies inside the detected shape grown by
  ``vision_margin_m``, unless at least half of those cells are the built-in map's (it is the
  map's obstacle, seen with the pose's error, which would otherwise grow a layer of sensed
  cells on one of its sides); a cell with evidence (log-odds above 0) inside the camera's range and
  field of view that no detection covers is lowered (the camera saw free space there; there
  is no occlusion in this model, as in the simulated camera).

Log-odds are clamped to [``minimum_log_odds``, ``maximum_log_odds``]. The *sensed layer* is
the cells at ``occupied_log_odds`` or above that the built-in map does not have; its changes
since the last update make the next ``GridUpdate`` (the bounding box of the changed cells,
one version up).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from landlib.live_map import grid_message, region_message
from landlib.world import rasterise
from schemas.occupancy import GridUpdate, OccupancyGrid
from schemas.sensors import ObstacleDetection, UltrasonicRanges, VisionDetections
from schemas.vehicle import VehicleState
from schemas.world import World
from services.perception.config import GridSettings

Cell = tuple[int, int, int]


def ray_cells(
    start_m: np.ndarray, end_m: np.ndarray, resolution_m: float, shape: tuple[int, int, int]
) -> list[Cell]:
    """The cells the segment from ``start_m`` to ``end_m`` (m) passes through, in order, from
    the start's cell to the end's, cut where it leaves the grid (Amanatides & Woo)."""
    cell = [math.floor(float(value) / resolution_m) for value in start_m]
    last = [math.floor(float(value) / resolution_m) for value in end_m]
    direction = end_m - start_m
    steps, next_t, delta_t = [], [], []
    for axis in range(3):
        d = float(direction[axis])
        if d > 0.0:
            steps.append(1)
            next_t.append(((cell[axis] + 1) * resolution_m - float(start_m[axis])) / d)
            delta_t.append(resolution_m / d)
        elif d < 0.0:
            steps.append(-1)
            next_t.append((cell[axis] * resolution_m - float(start_m[axis])) / d)
            delta_t.append(-resolution_m / d)
        else:
            steps.append(0)
            next_t.append(math.inf)
            delta_t.append(math.inf)
    cells: list[Cell] = []
    limit = sum(abs(b - a) for a, b in zip(cell, last, strict=True)) + 1
    for _ in range(limit):
        if not all(0 <= cell[axis] < shape[axis] for axis in range(3)):
            break
        cells.append((cell[0], cell[1], cell[2]))
        if cell == last:
            break
        axis = int(np.argmin(next_t))
        if next_t[axis] > 1.0:
            break  # rounding at the end point: the segment ends in this cell
        cell[axis] += steps[axis]
        next_t[axis] += delta_t[axis]
    return cells


def _heading_rotation(yaw_rad: float) -> np.ndarray:
    """The 2D rotation from the level heading frame to the world (anticlockwise by yaw)."""
    cosine, sine = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[cosine, -sine], [sine, cosine]])


class OccupancyMapper:
    """The live grid of ``world`` (module docstring): sensor readings in, versioned updates
    and the full grid out; ``grid_id`` names this grid (a new one at every start)."""

    def __init__(self, world: World, settings: GridSettings, grid_id: str) -> None:
        self.grid_id = grid_id
        self.world = world
        self.settings = settings
        prior = rasterise(world, 0.0)
        self.resolution_m = prior.resolution_m
        self.shape = prior.shape
        self.built_in = prior.occupied
        """The built-in map's obstacles (uninflated): occupied whatever the sensors say."""
        self.near_built_in = ndimage.binary_dilation(
            prior.occupied, structure=np.ones((3, 3, 3), dtype=np.bool_)
        )
        """The built-in cells and their neighbours: an echo there is the map's obstacle."""
        self.log_odds = np.zeros(self.shape, dtype=np.float32)
        self.sensed = np.zeros(self.shape, dtype=np.bool_)
        self.version = 0
        self._changed_low: np.ndarray | None = None
        self._changed_high: np.ndarray | None = None
        self._positive: set[int] = set()
        """The cells (flat indices) with log-odds above 0: the evidence the camera can clear."""

    # --- evidence ----------------------------------------------------------------------

    def _flat(self, cells: list[Cell] | np.ndarray) -> np.ndarray:
        """The flat indices of ``cells`` (``N x 3``), each once."""
        if len(cells) == 0:
            return np.zeros(0, dtype=np.int64)
        array = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
        return np.unique(np.ravel_multi_index(array.T, self.shape))

    def _add(self, flat: np.ndarray, amount: float) -> None:
        """Add ``amount`` to the log-odds of the cells ``flat`` (flat indices, each once),
        clamp, and record where the sensed layer changed. The built-in map's cells keep no
        evidence: they are occupied whatever a sensor says."""
        flat = flat[~self.built_in.reshape(-1)[flat]]
        if len(flat) == 0:
            return
        settings = self.settings
        log_odds, sensed = self.log_odds.reshape(-1), self.sensed.reshape(-1)
        values = np.clip(
            log_odds[flat] + amount, settings.minimum_log_odds, settings.maximum_log_odds
        )
        log_odds[flat] = values
        positive = values > 0.0
        self._positive.update(flat[positive].tolist())
        self._positive.difference_update(flat[~positive].tolist())
        occupied = values >= settings.occupied_log_odds
        flipped = occupied != sensed[flat]
        if not flipped.any():
            return
        sensed[flat] = occupied
        changed = np.stack(np.unravel_index(flat[flipped], self.shape), axis=1)
        low, high = changed.min(axis=0), changed.max(axis=0)
        if self._changed_low is None or self._changed_high is None:
            self._changed_low, self._changed_high = low, high
        else:
            self._changed_low = np.minimum(self._changed_low, low)
            self._changed_high = np.maximum(self._changed_high, high)

    def on_ultrasonic(self, ranges: UltrasonicRanges, pose: VehicleState) -> None:
        """Integrate one set of ultrasonic ranges taken at ``pose`` (module docstring)."""
        if len(ranges.ranges_m) != len(ranges.bearings_rad):
            raise ValueError(
                f"{len(ranges.ranges_m)} ranges for {len(ranges.bearings_rad)} bearings"
            )
        settings = self.settings
        origin = np.array(pose.position_m, dtype=float)
        origin[2] += settings.ultrasonic_height_m
        free: list[Cell] = []
        hits: list[Cell] = []
        for bearing, measured in zip(ranges.bearings_rad, ranges.ranges_m, strict=True):
            heading = pose.yaw_rad + bearing
            direction = np.array([math.cos(heading), math.sin(heading), 0.0])
            reach = min(measured, ranges.max_range_m)
            passed = ray_cells(origin, origin + direction * reach, self.resolution_m, self.shape)
            if measured < ranges.max_range_m:
                end = origin + direction * (measured + settings.hit_depth_m)
                hit = tuple(math.floor(float(value) / self.resolution_m) for value in end)
                inside = all(0 <= hit[axis] < self.shape[axis] for axis in range(3))
                if inside and not self.near_built_in[hit]:
                    hits.append((hit[0], hit[1], hit[2]))
                passed = [cell for cell in passed if cell != hit]
            free += passed
        hit_set = set(hits)
        self._add(self._flat([cell for cell in free if cell not in hit_set]),
                  settings.miss_log_odds)
        self._add(self._flat(hits), settings.hit_log_odds)

    def detection_cells(self, detection: ObstacleDetection, pose: VehicleState) -> np.ndarray:
        """The cells (``N x 3``) whose centres lie inside ``detection`` (seen from ``pose``)
        grown by ``vision_margin_m``."""
        rotation = _heading_rotation(pose.yaw_rad)
        centre_xy = np.array(pose.position_m[:2]) + rotation @ np.array(detection.center_m[:2])
        centre_z = pose.position_m[2] + detection.center_m[2]
        half = np.array(detection.size_m) / 2.0 + self.settings.vision_margin_m
        yaw = pose.yaw_rad + detection.yaw_rad
        # The cells of the shape's bounding box, then the test on their centres.
        if detection.kind == "box":
            corners = np.array([[sx * half[0], sy * half[1]] for sx in (-1, 1) for sy in (-1, 1)])
            extent = np.abs(corners @ _heading_rotation(yaw).T).max(axis=0)
        else:
            extent = np.array([half[0], half[0]])
        r = self.resolution_m
        low = np.array([*(centre_xy - extent), centre_z - half[2]])
        high = np.array([*(centre_xy + extent), centre_z + half[2]])
        first = np.maximum(np.floor(low / r).astype(int), 0)
        last = np.minimum(np.floor(high / r).astype(int), np.array(self.shape) - 1)
        if (last < first).any():
            return np.zeros((0, 3), dtype=np.int64)
        axes = [np.arange(first[axis], last[axis] + 1) for axis in range(3)]
        i, j, k = np.meshgrid(*axes, indexing="ij")
        cells = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)
        centres = (cells + 0.5) * r
        offset = centres[:, :2] - centre_xy
        vertical = np.abs(centres[:, 2] - centre_z) <= half[2]
        if detection.kind == "box":
            local = offset @ _heading_rotation(yaw)  # world -> the box's own axes
            inside = (np.abs(local[:, 0]) <= half[0]) & (np.abs(local[:, 1]) <= half[1])
        else:
            inside = (offset**2).sum(axis=1) <= half[0] ** 2
        return cells[inside & vertical]

    def on_vision(self, vision: VisionDetections, pose: VehicleState) -> None:
        """Integrate one frame of vision detections taken at ``pose`` (module docstring)."""
        settings = self.settings
        detected = [
            cells
            for cells in (self.detection_cells(detection, pose) for detection in vision.detections)
            if len(cells) and self.built_in[cells[:, 0], cells[:, 1], cells[:, 2]].mean() < 0.5
        ]
        hits = self._flat(np.concatenate(detected)) if detected else np.zeros(0, dtype=np.int64)
        # Cells with evidence that the camera sees and no detection covers: seen free.
        if self._positive:
            evidence = np.fromiter(self._positive, dtype=np.int64, count=len(self._positive))
            i, j, _ = np.unravel_index(evidence, self.shape)
            east = (i + 0.5) * self.resolution_m - pose.position_m[0]
            north = (j + 0.5) * self.resolution_m - pose.position_m[1]
            bearing = np.arctan2(north, east) - pose.yaw_rad
            bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
            seen = (np.hypot(east, north) <= vision.range_m) & (
                np.abs(bearing) <= vision.field_of_view_rad / 2.0
            )
            evidence = evidence[seen & ~np.isin(evidence, hits)]
            self._add(evidence, settings.vision_miss_log_odds)
        self._add(hits, settings.vision_hit_log_odds)

    # --- output ------------------------------------------------------------------------

    def take_update(self, stamp_s: float) -> GridUpdate | None:
        """The update of what changed since the last one (one version up), or None."""
        if self._changed_low is None or self._changed_high is None:
            return None
        low, high = self._changed_low, self._changed_high
        self._changed_low = self._changed_high = None
        self.version += 1
        cells = self.sensed[low[0] : high[0] + 1, low[1] : high[1] + 1, low[2] : high[2] + 1]
        return GridUpdate(
            stamp_s=stamp_s,
            grid_id=self.grid_id,
            world_name=self.world.name,
            version=self.version,
            region=region_message(cells, (int(low[0]), int(low[1]), int(low[2]))),
        )

    def full_grid(self, stamp_s: float) -> OccupancyGrid:
        """The full grid at the latest published version (changes not yet in an update
        follow in the next one, which replaces their region)."""
        return grid_message(self.grid_id, self.world, self.version, self.sensed, stamp_s)
