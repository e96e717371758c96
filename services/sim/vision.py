"""The simulated camera's static-obstacle detections (``VisionDetections``), pure.

The camera is levelled and looks along the vehicle's heading. An obstacle of the simulator's
world (a box or a cylinder) is seen when any point of its footprint lies within ``range_m``
and inside the horizontal ``field_of_view_rad``; there is no occlusion (perception's grid
assumes the same). A seen obstacle is reported with probability ``detection_probability``
as its centre in the heading frame (forward, left, up), its yaw against the heading and its
size, each with Gaussian noise: the position's grows with the distance
(``position_m + position_per_m`` x distance). The camera draws from a generator of its own,
seeded from the sensors' ``seed``, so adding it changed no other sensor's draws.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from landlib.world import footprint_distance_m
from schemas.base import NonNegative, Positive
from schemas.sensors import ObstacleDetection, VisionDetections
from schemas.world import Box, Shape, World
from services.sim.physics import VehicleStateVector

FOOTPRINT_STEP_M = 0.25
"""Spacing (m) of the points a footprint is tested by: the field of view's edge and the
range are exact to about this."""
CAMERA_STREAM = 7
"""The camera's generator is ``default_rng([seed, CAMERA_STREAM])``: its own stream."""


class VisionSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The camera's static-obstacle detector: range (m), horizontal field of view (rad),
    the chance a seen obstacle is reported, and the noise (1 sigma): position (m, plus m per
    m of distance), size (m per dimension), yaw (rad)."""

    is_enabled: bool = True
    range_m: Positive = 30.0
    field_of_view_rad: Positive = 1.5708
    detection_probability: NonNegative = 0.97
    position_m: NonNegative = 0.05
    position_per_m: NonNegative = 0.003
    size_m: NonNegative = 0.05
    yaw_rad: NonNegative = 0.01


def _footprint_points(shape: Shape) -> np.ndarray:
    """Points (``N x 2``, m) covering ``shape``'s footprint, edges included, at most
    ``FOOTPRINT_STEP_M`` apart."""
    if isinstance(shape, Box):
        axes = [
            np.linspace(low, high, max(2, math.ceil((high - low) / FOOTPRINT_STEP_M) + 1))
            for low, high in zip(shape.min_m[:2], shape.max_m[:2], strict=True)
        ]
        x, y = np.meshgrid(*axes, indexing="ij")
        return np.stack([x.ravel(), y.ravel()], axis=1)
    radius = shape.radius_m
    count = max(2, math.ceil(2.0 * radius / FOOTPRINT_STEP_M) + 1)
    x, y = np.meshgrid(*(np.linspace(-radius, radius, count),) * 2, indexing="ij")
    inside = x**2 + y**2 <= radius**2
    ring_count = max(8, math.ceil(2.0 * math.pi * radius / FOOTPRINT_STEP_M))
    angles = np.linspace(0.0, 2.0 * math.pi, ring_count, endpoint=False)
    points = np.concatenate([
        np.stack([x[inside], y[inside]], axis=1),
        np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1),
    ])
    return points + np.array(shape.center_m)


def _centre_and_size(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """The middle (m) and size (length, width, height; m) of ``shape`` in the world."""
    if isinstance(shape, Box):
        low, high = np.array(shape.min_m), np.array(shape.max_m)
        return (low + high) / 2.0, np.maximum(high - low, 1e-3)
    diameter = 2.0 * shape.radius_m
    centre = np.array([shape.center_m[0], shape.center_m[1], shape.height_m / 2.0])
    return centre, np.array([diameter, diameter, shape.height_m])


class SimulatedCamera:
    """Detects ``world``'s obstacles as the module docstring says."""

    def __init__(self, settings: VisionSettings, world: World, seed: int) -> None:
        self.settings = settings
        self._obstacles = [
            (shape, _footprint_points(shape), *_centre_and_size(shape))
            for shape in world.obstacles
        ]
        self._random = np.random.default_rng([seed, CAMERA_STREAM])

    def detect(self, now_s: float, state: VehicleStateVector) -> VisionDetections:
        """The detections at ``now_s`` from the vehicle in ``state``."""
        settings = self.settings
        position = np.asarray(state.position_m, dtype=float)
        yaw = float(state.yaw_rad)
        cosine, sine = math.cos(yaw), math.sin(yaw)
        detections: list[ObstacleDetection] = []
        for shape, footprint, centre, size in self._obstacles:
            # No point of it in range: the same as the test below, far cheaper (a city's 63
            # buildings of 40 x 40 m are 1.6 million footprint points a picture).
            x_m, y_m = float(position[0]), float(position[1])
            if footprint_distance_m(shape, x_m, y_m) > settings.range_m:
                continue
            offset = footprint - position[:2]
            distance = np.hypot(offset[:, 0], offset[:, 1])
            bearing = np.arctan2(offset[:, 1], offset[:, 0]) - yaw
            bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
            seen = (distance <= settings.range_m) & (
                np.abs(bearing) <= settings.field_of_view_rad / 2.0
            )
            if not seen.any() or self._random.random() >= settings.detection_probability:
                continue
            relative = centre - position
            forward = float(cosine * relative[0] + sine * relative[1])
            left = float(-sine * relative[0] + cosine * relative[1])
            sigma = settings.position_m + settings.position_per_m * float(distance[seen].min())
            noise = self._random.normal(0.0, 1.0, 7)
            detections.append(ObstacleDetection(
                kind="box" if isinstance(shape, Box) else "cylinder",
                center_m=(
                    forward + sigma * float(noise[0]),
                    left + sigma * float(noise[1]),
                    float(relative[2]) + sigma * float(noise[2]),
                ),
                yaw_rad=math.remainder(-yaw + settings.yaw_rad * float(noise[3]), 2.0 * math.pi),
                size_m=(
                    max(1e-3, float(size[0]) + settings.size_m * float(noise[4])),
                    max(1e-3, float(size[1]) + settings.size_m * float(noise[5])),
                    max(1e-3, float(size[2]) + settings.size_m * float(noise[6])),
                ),
            ))
        return VisionDetections(
            stamp_s=now_s,
            range_m=settings.range_m,
            field_of_view_rad=min(settings.field_of_view_rad, 6.2832),
            detections=detections[:256],
        )
