"""A stop along a committed ground trajectory (pure): what decision commits when a moving car
must wait for moving objects to clear ("brake, wait, go on", docs/decision.md).

The car keeps to the path it was following, from the point on it nearest to where the car is,
and brakes along it at a planned stop's deceleration (the motor's, without the friction brake:
``GroundLimits.max_deceleration_m_s2``) to a standstill, sooner if the path's ground part ends
first. The stop keeps the trajectory's time base (its ``stamp_s``), so that control's reference
time goes on where it was.
"""

from __future__ import annotations

import math

import numpy as np

from schemas.planning import Trajectory, TrajectorySample

STEP_S = 0.1
"""The stop's samples are this far apart in time (s), as trajectory's are."""
STANDING_M_S = 0.05
"""At or below this speed (m/s) the car stands: there is nothing to brake."""


def stop_along(
    trajectory: Trajectory,
    now_t_s: float,
    position_m: tuple[float, float, float],
    speed_m_s: float,
    deceleration_m_s2: float,
    plan_id: str,
    ahead_m: float = 0.0,
) -> Trajectory | None:
    """The stop along ``trajectory``'s ground path for a car at ``position_m`` (m) going at
    ``speed_m_s`` (m/s) at ``now_t_s`` (s, on the trajectory's time base), braking at
    ``deceleration_m_s2`` (m/s²), named ``plan_id``; ``ahead_m``: how far (m) along the
    path from ``position_m`` the car is by now (its position is that old). None when there
    is nothing to brake on the ground: the car stands, or the trajectory does not drive
    where the car is, or its ground part ends before ``ahead_m``."""
    drive = _ground_prefix(trajectory.samples)
    if len(drive) < 2 or speed_m_s <= STANDING_M_S:
        return None
    points = np.array([sample.position_m for sample in drive])
    start, segment = _nearest_on(points, np.array(position_m))
    path = np.vstack([start, points[segment + 1 :]])
    yaws = np.unwrap([_yaw_at(drive, segment, start), *(s.yaw_rad for s in drive[segment + 1 :])])
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    kept = np.concatenate([[True], steps > 1e-9])  # a point repeated is no segment
    path, yaws = path[kept], yaws[kept]
    lengths = np.concatenate([[0.0], np.cumsum(steps[steps > 1e-9])])
    if ahead_m > 0.0:
        path, yaws, lengths = _from(path, yaws, lengths, ahead_m)
    remaining_m = float(lengths[-1])
    if remaining_m <= 0.0:
        return None
    deceleration = max(deceleration_m_s2, speed_m_s * speed_m_s / (2.0 * remaining_m))
    duration_s = speed_m_s / deceleration
    count = math.ceil(duration_s / STEP_S - 1e-6)
    times = [0.0, *(step * STEP_S for step in range(1, count) if duration_s - step * STEP_S > 1e-3)]
    times.append(duration_s)
    samples = []
    for elapsed_s in times:
        travelled_m = min(speed_m_s * elapsed_s - 0.5 * deceleration * elapsed_s**2, remaining_m)
        speed = 0.0 if elapsed_s >= duration_s else max(0.0, speed_m_s - deceleration * elapsed_s)
        position = [float(np.interp(travelled_m, lengths, path[:, axis])) for axis in range(3)]
        yaw = math.remainder(float(np.interp(travelled_m, lengths, yaws)), math.tau)
        direction = _direction(path, lengths, travelled_m)
        samples.append(
            TrajectorySample(
                t_s=max(0.0, now_t_s) + elapsed_s,
                position_m=(position[0], position[1], position[2]),
                velocity_m_s=(speed * direction[0], speed * direction[1], 0.0),
                yaw_rad=yaw,
                mode="drive",
            )
        )
    return Trajectory(plan_id=plan_id, samples=samples, stamp_s=trajectory.stamp_s)


def _ground_prefix(samples: list[TrajectorySample]) -> list[TrajectorySample]:
    """The samples up to the first that is not driving (a take-off ends the ground path)."""
    prefix = []
    for sample in samples:
        if sample.mode != "drive":
            break
        prefix.append(sample)
    return prefix


def _nearest_on(points: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, int]:
    """The point of the polyline ``points`` nearest ``position`` (horizontally) and the index
    of the segment it lies on."""
    starts, ends = points[:-1], points[1:]
    along = ends[:, :2] - starts[:, :2]
    squared = np.maximum(np.sum(along * along, axis=1), 1e-12)
    share = np.clip(np.sum((position[:2] - starts[:, :2]) * along, axis=1) / squared, 0.0, 1.0)
    nearest = starts + share[:, None] * (ends - starts)
    segment = int(np.argmin(np.linalg.norm(nearest[:, :2] - position[:2], axis=1)))
    return nearest[segment], segment


def _yaw_at(drive: list[TrajectorySample], segment: int, point: np.ndarray) -> float:
    """The heading (rad) at ``point`` on ``segment``: its ends' headings, interpolated."""
    first, second = drive[segment], drive[segment + 1]
    length = math.dist(first.position_m[:2], second.position_m[:2])
    share = 0.0 if length == 0.0 else math.dist(first.position_m[:2], point[:2]) / length
    turn = math.remainder(second.yaw_rad - first.yaw_rad, math.tau)
    return first.yaw_rad + share * turn


def _direction(path: np.ndarray, lengths: np.ndarray, travelled_m: float) -> tuple[float, float]:
    """The unit horizontal direction of the path's segment ``travelled_m`` (m) along it (the
    segment that leads on from a corner; the last one at the end)."""
    segment = int(
        np.clip(np.searchsorted(lengths, travelled_m, side="right") - 1, 0, len(path) - 2)
    )
    along = path[segment + 1, :2] - path[segment, :2]
    norm = float(np.hypot(along[0], along[1]))
    return (0.0, 0.0) if norm == 0.0 else (float(along[0] / norm), float(along[1] / norm))


def _from(
    path: np.ndarray, yaws: np.ndarray, lengths: np.ndarray, start_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The polyline ``path`` (with its headings and arc ``lengths``, m) from ``start_m`` along
    it on; a single point at its end when it is shorter."""
    if start_m >= lengths[-1]:
        return path[-1:], yaws[-1:], np.zeros(1)
    later = lengths > start_m
    start = [np.interp(start_m, lengths, path[:, axis]) for axis in range(3)]
    path = np.vstack([start, path[later]])
    yaws = np.concatenate([[np.interp(start_m, lengths, yaws)], yaws[later]])
    return path, yaws, np.concatenate([[0.0], lengths[later] - start_m])
