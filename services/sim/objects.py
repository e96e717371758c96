"""The simulated object detector: the world's moving objects as a detector would report them.

Each scan (``rate_hz``, simulation time) sees every moving object (pedestrians, cars, drones
in the air) whose centre lies within ``range_m`` of the vehicle, with probability
``detection_probability``, at its true position plus white noise of ``position_sigma_m`` per
axis; it adds a Poisson number (mean ``false_detections_per_scan``) of false detections,
uniform over the range's disc on the ground. Positions are in the world frame, as a detector
whose boxes were already placed with the vehicle's pose would give them. The generator is the
detector's own (seeded from the sensors' ``seed``), so the other sensors' draws are the same
with or without it.
"""

from __future__ import annotations

import math
from typing import Annotated, get_args

import msgspec
import numpy as np

from schemas.base import NonNegative, Positive
from schemas.objects import ObjectDetection, ObjectDetections, ObjectKind
from schemas.world import World

Rate = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]

FALSE_DETECTION_RADIUS_M = 0.5
"""The size a false detection is reported with (a clutter blob about a person's size)."""


class ObjectDetectorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[simulator.sensors.objects]``: scan rate (Hz), range (m), 1-sigma position noise per
    axis (m), the probability that an object in range is seen in a scan, and the mean number of
    false detections per scan."""

    rate_hz: Rate = 10.0
    range_m: Positive = 40.0
    position_sigma_m: Positive = 0.15
    detection_probability: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.9
    false_detections_per_scan: NonNegative = 0.2


class ObjectDetector:
    """Scans ``world``'s moving objects (constant velocity from ``start_m`` at time 0).

    ``sample`` is called after every physics step with the vehicle's position; it draws the
    scans due by then; ``take_due`` hands them out, oldest first.
    """

    def __init__(self, settings: ObjectDetectorSettings, world: World, seed: int) -> None:
        self._settings = settings
        objects = world.moving_objects
        self._kinds: list[ObjectKind] = [item.kind for item in objects]
        self._radii = [item.radius_m for item in objects]
        self._start_m = np.array([item.start_m for item in objects]).reshape(-1, 3)
        self._velocity_m_s = np.array([item.velocity_m_s for item in objects]).reshape(-1, 3)
        # Its own stream (a child of the sensors' seed): the other sensors draw as before.
        self._random = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self._next_s = 0.0
        self._pending: list[ObjectDetections] = []

    def positions_m(self, time_s: float) -> np.ndarray:
        """The true centres of the moving objects at ``time_s`` (s), one row each."""
        return self._start_m + time_s * self._velocity_m_s

    def sample(self, now_s: float, vehicle_position_m: np.ndarray) -> None:
        """Draw the scans due by ``now_s`` (s) from the vehicle at ``vehicle_position_m``."""
        period = 1.0 / self._settings.rate_hz
        while self._next_s <= now_s + 1e-9:
            self._pending.append(self._scan(self._next_s, vehicle_position_m))
            self._next_s += period

    def take_due(self) -> list[ObjectDetections]:
        """The scans drawn so far, oldest first."""
        scans, self._pending = self._pending, []
        return scans

    def _scan(self, stamp_s: float, vehicle_position_m: np.ndarray) -> ObjectDetections:
        settings = self._settings
        random = self._random
        truth = self.positions_m(stamp_s)
        in_range = np.linalg.norm(truth - vehicle_position_m, axis=1) <= settings.range_m
        seen = in_range & (random.random(len(truth)) < settings.detection_probability)
        noise = random.normal(0.0, settings.position_sigma_m, truth.shape)
        detections = [
            ObjectDetection(
                position_m=_triple(truth[index] + noise[index]),
                kind=self._kinds[index],
                radius_m=self._radii[index],
            )
            for index in np.flatnonzero(seen)
        ]
        kinds: tuple[ObjectKind, ...] = get_args(ObjectKind)
        for _ in range(int(random.poisson(settings.false_detections_per_scan))):
            distance = settings.range_m * math.sqrt(random.random())
            bearing = 2.0 * math.pi * random.random()
            detections.append(
                ObjectDetection(
                    position_m=(
                        float(vehicle_position_m[0]) + distance * math.cos(bearing),
                        float(vehicle_position_m[1]) + distance * math.sin(bearing),
                        0.0,
                    ),
                    kind=kinds[int(random.integers(len(kinds)))],
                    radius_m=FALSE_DETECTION_RADIUS_M,
                )
            )
        order = random.permutation(len(detections))  # a detector's list has no order
        return ObjectDetections(
            stamp_s=stamp_s,
            position_sigma_m=settings.position_sigma_m,
            range_m=settings.range_m,
            detections=[detections[index] for index in order],
        )


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    return (float(vector[0]), float(vector[1]), float(vector[2]))
