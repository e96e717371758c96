"""Moving-object tracking and behaviour prediction (claim 1's behaviour prediction node), pure.

One constant-velocity Kalman filter per track (filterpy; state [x, y, z, vx, vy, vz] in the
world frame, white-acceleration process noise), scans of detections associated by global
nearest neighbour (scipy's ``linear_sum_assignment`` on squared Mahalanobis distances) inside
a chi-square gate, tracks born tentative and confirmed after ``confirm_hits`` hits within
their first ``confirm_window`` scans, deleted after ``max_missed_scans`` scans in a row
without a detection. Each confirmed track gets an intent and predicted spheres over the
horizon (docs/perception.md, "Moving objects").
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Annotated

import msgspec
import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from schemas.objects import (
    Intent,
    ObjectDetection,
    ObjectDetections,
    ObjectKind,
    PredictedPosition,
    TrackedObject,
    TrackedObjects,
)

Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
Count = Annotated[int, msgspec.Meta(ge=1, le=1000)]
Probability = Annotated[float, msgspec.Meta(gt=0.5, lt=1.0)]

MEASUREMENT = np.hstack([np.eye(3), np.zeros((3, 3))])
"""The detector measures the position: H of every filter."""
AIRCRAFT: frozenset[ObjectKind] = frozenset({"drone"})
"""Kinds that move vertically (their vertical noise is the horizontal one; their intents may
be climbing or descending)."""
DEFAULT_ACCELERATION_NOISE_M2_S3: dict[ObjectKind, float] = {
    "pedestrian": 0.05,
    "cyclist": 0.5,
    "animal": 1.0,
    "vehicle": 1.0,
    "drone": 1.0,
    "other": 1.0,
}
UNASSIGNABLE = 1e12
"""The cost of a pairing outside the gate or across kinds (never chosen below the gate)."""


class TrackingSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[tracking]``: the filters, the gate, track birth and death, intents, prediction.

    ``acceleration_noise_m2_s3``: by kind, the white-acceleration spectral density of the
    constant-velocity model (per horizontal axis; a walker's 0.05 is a 0.2 m/s² change of pace
    over a second, a car's 1.0 a 1 m/s² one), also vertical for a drone; kinds left out
    keep their defaults;
    ``ground_vertical_noise_m2_s3``: vertically for everything else (it stays on the ground);
    ``initial_speed_sigma_m_s``: the velocity's 1 sigma at a track's birth (per axis: a
    single detection says nothing about it); ``gate_probability``: a detection is a
    candidate for a track when its squared Mahalanobis distance is below this chi-square
    quantile (3 dof: 0.999 → 16.3); a detection left over that lies inside the wider
    ``birth_gate_probability`` quantile of a track (0.99999 → 25.9) starts no track (it is the
    rare outlier of that track, not a new object); ``confirm_hits`` of the first
    ``confirm_window`` scans (M of N) confirm a track, a tentative track that can no longer
    make it is dropped;
    ``max_missed_scans``: a confirmed track missed this many scans in a row is deleted;
    ``max_scan_gap_s``: a scan further than this (s) from the last one, before or after it,
    starts the tracks again (their ids go on counting).
    Intents (horizontal speed, vertical speed, the angle to the vehicle's heading):
    ``stopped_speed_m_s``, ``vertical_speed_m_s``, ``crossing_angle_rad`` (crossing when the
    track's course is at least this far from the heading's line, either way).
    Prediction: every ``prediction_step_s`` from 0 to ``horizon_s``; each sphere holds the
    object with ``confidence`` (its radius plus the chi-square radius of the covariance's
    largest axis).
    """

    acceleration_noise_m2_s3: dict[ObjectKind, Positive] = msgspec.field(
        default_factory=lambda: dict(DEFAULT_ACCELERATION_NOISE_M2_S3)
    )
    ground_vertical_noise_m2_s3: Positive = 0.01
    initial_speed_sigma_m_s: Positive = 3.0
    gate_probability: Probability = 0.999
    birth_gate_probability: Probability = 0.99999
    confirm_hits: Count = 3
    confirm_window: Count = 5
    max_missed_scans: Count = 5
    max_scan_gap_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 2.0
    stopped_speed_m_s: Positive = 0.3
    vertical_speed_m_s: Positive = 0.3
    crossing_angle_rad: Annotated[float, msgspec.Meta(gt=0.0, lt=1.5708)] = 0.785398
    horizon_s: Annotated[float, msgspec.Meta(gt=0.0, le=30.0)] = 3.0
    prediction_step_s: Annotated[float, msgspec.Meta(gt=0.0, le=30.0)] = 0.25
    confidence: Probability = 0.95


class TrackingError(ValueError):
    """Settings that cannot track (a window shorter than the hits it needs)."""


@dataclass
class Track:
    """One track's filter and bookkeeping (scans are counted from its birth)."""

    filter: KalmanFilter
    kinds: Counter[ObjectKind]
    radius_m: float
    born_s: float
    history: list[bool]
    """Hit (True) or miss of each of its first scans (up to the confirmation window)."""
    hits: int = 1
    track_id: int | None = None
    """Given at confirmation: only confirmed tracks are published."""
    missed_in_a_row: int = 0

    @property
    def kind(self) -> ObjectKind:
        return self.kinds.most_common(1)[0][0]

    def record(self, is_hit: bool, window: int) -> None:
        """Count a scan's hit or miss."""
        if len(self.history) < window:
            self.history.append(is_hit)
        self.hits += is_hit
        self.missed_in_a_row = 0 if is_hit else self.missed_in_a_row + 1


class Tracker:
    """The tracks of one detector's scans; ``update`` with each scan, ``published`` to send.

    Bad input is dropped and counted, never raised: a detection that is not finite
    (``detections_not_finite``), a scan not newer than the last (``scans_out_of_order``), a
    filter that stopped being finite (``tracks_diverged``), a jump of the scans' stamps
    (``restarts``). ``TrackingError`` for settings that cannot confirm a track.
    """

    def __init__(self, settings: TrackingSettings) -> None:
        if settings.confirm_hits > settings.confirm_window:
            raise TrackingError(
                f"confirm_hits {settings.confirm_hits} > confirm_window {settings.confirm_window}"
            )
        self.settings = settings
        self.tracks: list[Track] = []
        self.counters: Counter[str] = Counter()
        self.stamp_s: float | None = None
        self._next_id = 1
        self.gate = float(chi2.ppf(settings.gate_probability, 3))
        self.birth_gate = float(chi2.ppf(settings.birth_gate_probability, 3))
        self.sphere_scale = math.sqrt(float(chi2.ppf(settings.confidence, 3)))

    def update(self, scan: ObjectDetections) -> None:
        """Predict every track to the scan, associate, update, give birth, confirm, delete.

        A scan whose stamp is more than ``max_scan_gap_s`` from the last one's, either way,
        starts the tracks again from it (a restarted detector or clock, or a hostile stamp:
        otherwise one scan stamped far ahead would make every later one look old)."""
        if self.stamp_s is not None and abs(scan.stamp_s - self.stamp_s) > (
            self.settings.max_scan_gap_s
        ):
            self.counters["restarts"] += 1
            self.tracks = []
            self.stamp_s = None
        if self.stamp_s is not None and not scan.stamp_s > self.stamp_s:
            self.counters["scans_out_of_order"] += 1
            return
        detections = [item for item in scan.detections if _is_finite(item)]
        self.counters["detections_not_finite"] += len(scan.detections) - len(detections)
        self.counters["scans"] += 1
        previous_s = self.stamp_s
        self.stamp_s = scan.stamp_s
        if previous_s is not None:
            dt = scan.stamp_s - previous_s
            for track in self.tracks:
                transition, noise = self._model(dt, track.kind)
                track.filter.predict(F=transition, Q=noise)
        measurement_noise = np.eye(3) * scan.position_sigma_m**2
        pairs, distances = self._associate(detections, measurement_noise)
        assigned = {track_index: detection_index for track_index, detection_index in pairs}
        for index, track in enumerate(self.tracks):
            detection_index = assigned.get(index)
            if detection_index is None:
                track.record(False, self.settings.confirm_window)
                continue
            detection = detections[detection_index]
            track.filter.update(np.array(detection.position_m), R=measurement_noise)
            track.kinds[detection.kind] += 1
            track.radius_m += (detection.radius_m - track.radius_m) / (track.hits + 1)
            track.record(True, self.settings.confirm_window)
        used = set(assigned.values())
        for index, detection in enumerate(detections):
            if index in used:
                continue
            if distances.size and distances[:, index].min() < self.birth_gate:
                self.counters["births_suppressed"] += 1
                continue
            self.tracks.append(self._born(detection, scan.stamp_s, measurement_noise))
        self._confirm_and_delete()

    def _model(self, dt: float, kind: ObjectKind) -> tuple[np.ndarray, np.ndarray]:
        """The constant-velocity transition and process noise of a ``kind`` over ``dt`` (s)."""
        transition = np.eye(6)
        transition[:3, 3:] = np.eye(3) * dt
        densities = self._densities(kind)
        unit = Q_continuous_white_noise(2, dt, 1.0)  # [[dt³/3, dt²/2], [dt²/2, dt]]
        noise = np.zeros((6, 6))
        for row in range(2):
            for column in range(2):
                noise[3 * row : 3 * row + 3, 3 * column : 3 * column + 3] = np.diag(
                    densities * unit[row, column]
                )
        return transition, noise

    def _densities(self, kind: ObjectKind) -> np.ndarray:
        """The white-acceleration spectral densities (m²/s³) of a ``kind`` on x, y, z."""
        settings = self.settings
        horizontal = settings.acceleration_noise_m2_s3.get(
            kind, DEFAULT_ACCELERATION_NOISE_M2_S3[kind]
        )
        vertical = horizontal if kind in AIRCRAFT else settings.ground_vertical_noise_m2_s3
        return np.array([horizontal, horizontal, vertical])

    def _associate(
        self, detections: list[ObjectDetection], measurement_noise: np.ndarray
    ) -> tuple[list[tuple[int, int]], np.ndarray]:
        """Global nearest neighbour: the pairing of least total squared Mahalanobis distance
        among pairs of the same kind inside the gate; and every track's squared distance to
        every detection of its kind (tracks x detections, inf across kinds)."""
        squared = np.full((len(self.tracks), len(detections)), np.inf)
        if not self.tracks or not detections:
            return [], squared
        cost = np.full((len(self.tracks), len(detections)), UNASSIGNABLE)
        positions = np.array([item.position_m for item in detections])
        for row, track in enumerate(self.tracks):
            kf = track.filter
            innovation = positions - kf.x[:3, 0]
            covariance = kf.P[:3, :3] + measurement_noise
            distance = np.einsum("ij,jk,ik->i", innovation, np.linalg.inv(covariance), innovation)
            same_kind = np.array([item.kind == track.kind for item in detections])
            squared[row] = np.where(same_kind, distance, np.inf)
            cost[row] = np.where(same_kind & (distance < self.gate), distance, UNASSIGNABLE)
        rows, columns = linear_sum_assignment(cost)
        inside = cost[rows, columns] < UNASSIGNABLE
        self.counters["gated_out"] += int(np.sum(~inside))
        pairs = [
            (int(row), int(column))
            for row, column in zip(rows[inside], columns[inside], strict=True)
        ]
        return pairs, squared

    def _born(
        self, detection: ObjectDetection, stamp_s: float, measurement_noise: np.ndarray
    ) -> Track:
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.array([[*detection.position_m, 0.0, 0.0, 0.0]]).T
        kf.P = np.diag(
            [*np.diag(measurement_noise), *[self.settings.initial_speed_sigma_m_s**2] * 3]
        )
        kf.H = MEASUREMENT
        return Track(kf, Counter({detection.kind: 1}), detection.radius_m, stamp_s, [True])

    def _confirm_and_delete(self) -> None:
        settings = self.settings
        kept = []
        for track in self.tracks:
            if not (np.all(np.isfinite(track.filter.x)) and np.all(np.isfinite(track.filter.P))):
                self.counters["tracks_diverged"] += 1
                continue
            if track.track_id is None:
                window = track.history
                if sum(window) >= settings.confirm_hits:
                    track.track_id = self._next_id
                    self._next_id += 1
                    self.counters["tracks_confirmed"] += 1
                elif len(window) - sum(window) > settings.confirm_window - settings.confirm_hits:
                    self.counters["tentative_dropped"] += 1
                    continue
            elif track.missed_in_a_row >= settings.max_missed_scans:
                self.counters["tracks_deleted"] += 1
                continue
            kept.append(track)
        self.tracks = kept

    def published(self, heading_rad: float | None) -> TrackedObjects:
        """The confirmed tracks at the newest scan, with intents relative to the vehicle's
        ``heading_rad`` (rad, ENU; None when unknown) and predictions over the horizon."""
        stamp = self.stamp_s if self.stamp_s is not None else 0.0
        return TrackedObjects(
            stamp_s=stamp,
            confidence=self.settings.confidence,
            tracks=[
                self._message(track, stamp, heading_rad)
                for track in self.tracks
                if track.track_id is not None
            ],
        )

    def _message(self, track: Track, stamp_s: float, heading_rad: float | None) -> TrackedObject:
        settings = self.settings
        kf = track.filter
        state = kf.x[:, 0]
        sigma = np.sqrt(np.maximum(np.diag(kf.P), 0.0))
        count = int(math.floor(settings.horizon_s / settings.prediction_step_s + 1e-9)) + 1
        ahead = np.arange(count) * settings.prediction_step_s
        # The position block of F P Fᵀ + Q for every step ahead at once (F: constant velocity).
        covariance = kf.P
        cross = covariance[:3, 3:] + covariance[3:, :3]
        positions = (
            covariance[:3, :3]
            + ahead[:, None, None] * cross
            + ahead[:, None, None] ** 2 * covariance[3:, 3:]
            + ahead[:, None, None] ** 3 / 3.0 * np.diag(self._densities(track.kind))
        )
        largest = np.linalg.eigvalsh(positions)[:, -1]
        radii = track.radius_m + self.sphere_scale * np.sqrt(np.maximum(largest, 0.0))
        means = state[:3] + ahead[:, None] * state[3:]
        predictions = [
            PredictedPosition(
                stamp_s=stamp_s + float(ahead_s),
                position_m=_triple(mean),
                radius_m=float(radius),
            )
            for ahead_s, mean, radius in zip(ahead, means, radii, strict=True)
        ]
        return TrackedObject(
            track_id=track.track_id or 0,
            kind=track.kind,
            position_m=_triple(state[:3]),
            velocity_m_s=_triple(state[3:]),
            position_sigma_m=_triple(sigma[:3]),
            velocity_sigma_m_s=_triple(sigma[3:]),
            radius_m=track.radius_m,
            intent=intent(state[3:], track.kind, heading_rad, settings),
            hits=track.hits,
            age_s=max(0.0, stamp_s - track.born_s),
            predictions=predictions,
        )


def intent(
    velocity_m_s: np.ndarray,
    kind: ObjectKind,
    heading_rad: float | None,
    settings: TrackingSettings,
) -> Intent:
    """The rule: a drone climbing or descending faster than ``vertical_speed_m_s`` does so;
    slower than ``stopped_speed_m_s`` horizontally is stopped; otherwise crossing when its
    course is at least ``crossing_angle_rad`` off the line of the vehicle's heading (either
    direction: it crosses the vehicle's path), moving along when closer to it (ahead of or
    towards the vehicle). Without the vehicle's heading a moving object is moving along."""
    vertical = float(velocity_m_s[2])
    if kind in AIRCRAFT and abs(vertical) > settings.vertical_speed_m_s:
        return "climbing" if vertical > 0.0 else "descending"
    speed = math.hypot(float(velocity_m_s[0]), float(velocity_m_s[1]))
    if speed < settings.stopped_speed_m_s:
        return "stopped"
    if heading_rad is None:
        return "moving_along"
    course = math.atan2(float(velocity_m_s[1]), float(velocity_m_s[0]))
    off_line = abs(math.sin(course - heading_rad))
    return "crossing" if off_line >= math.sin(settings.crossing_angle_rad) else "moving_along"


def _is_finite(detection: ObjectDetection) -> bool:
    return all(math.isfinite(value) for value in (*detection.position_m, detection.radius_m))


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    return (float(vector[0]), float(vector[1]), float(vector[2]))
