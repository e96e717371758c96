"""The trajectory as arrays: interpolation, projection of the vehicle, segments, previews.

Control follows a trajectory by *path progress*, held to the plan's clock on the ground:
each cycle the vehicle is projected onto the trajectory (searching only a window ahead of
the last projection, so that the projection never jumps back or across a loop), and the
reference runs from that point on at the planned speeds, but never ahead of the plan's
schedule (``t_s`` after the trajectory's epoch on control's clock: when control received
it, less the planning time its commit says had passed): a vehicle ahead of it is held
where it is until the schedule comes by, and a planned wait (samples standing still while
the time runs) is waited through until its planned end. A vehicle behind the schedule does
not hurry to catch up; it follows at the planned speeds and a wait whose end has passed is
not waited (the moving objects a plan waits for have passed by then). Take-off and landing
take as long as the flight controller needs; in the air the shape and the speeds are kept,
not the times.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from schemas.planning import Trajectory

Mode = Literal["drive", "fly"]
PROJECTION_TIE_M = 0.01
"""Projections closer than this (m) to the closest one are as close (a wait's samples)."""


@dataclass(frozen=True)
class Projection:
    """Where the vehicle is along the trajectory: trajectory time (s), distance to it (m)."""

    t_s: float
    distance_m: float


@dataclass(frozen=True)
class Segment:
    """A run of samples in one mode: sample indices [first, last] and their times (s)."""

    index: int
    mode: Mode
    first: int
    last: int
    start_t_s: float
    end_t_s: float


class TrajectoryReference:
    """One trajectory message as arrays, with the queries control needs.

    ``epoch_s`` is when its time 0 is on control's clock (s); None: its ``stamp_s`` (the
    planner's clock is control's). Raises ``ValueError`` for a trajectory control cannot
    follow (times not increasing).
    """

    def __init__(self, trajectory: Trajectory, epoch_s: float | None = None) -> None:
        samples = trajectory.samples
        self.plan_id = trajectory.plan_id
        self.epoch_s = trajectory.stamp_s if epoch_s is None else epoch_s
        self.t_s = np.array([sample.t_s for sample in samples], dtype=float)
        self.position_m = np.array([sample.position_m for sample in samples], dtype=float)
        self.velocity_m_s = np.array([sample.velocity_m_s for sample in samples], dtype=float)
        self.yaw_rad = np.array([sample.yaw_rad for sample in samples], dtype=float)
        self.is_fly = np.array([sample.mode == "fly" for sample in samples])
        if len(self.t_s) > 1 and not np.all(np.diff(self.t_s) > 0.0):
            raise ValueError(f"trajectory {self.plan_id}: sample times must strictly increase")
        steps = np.linalg.norm(np.diff(self.position_m, axis=0), axis=1)
        self.arc_length_m = np.concatenate([[0.0], np.cumsum(steps)])
        self.segments = self._find_segments()

    @property
    def end_t_s(self) -> float:
        """The last sample's time (s, trajectory time)."""
        return float(self.t_s[-1])

    def _find_segments(self) -> list[Segment]:
        changes = np.flatnonzero(self.is_fly[1:] != self.is_fly[:-1]) + 1
        starts = [0, *changes.tolist()]
        ends = [*(changes - 1).tolist(), len(self.t_s) - 1]
        return [
            Segment(
                index=number,
                mode="fly" if self.is_fly[first] else "drive",
                first=first,
                last=last,
                start_t_s=float(self.t_s[first]),
                end_t_s=float(self.t_s[last]),
            )
            for number, (first, last) in enumerate(zip(starts, ends, strict=True))
        ]

    def segment_at(self, t_s: float) -> Segment:
        """The segment that holds trajectory time ``t_s`` (s); the later one at a boundary."""
        for segment in reversed(self.segments):
            if t_s >= segment.start_t_s:
                return segment
        return self.segments[0]

    def _interpolate(self, values: np.ndarray, t_s: np.ndarray | float) -> np.ndarray:
        times = np.atleast_1d(np.asarray(t_s, dtype=float))
        return np.stack([np.interp(times, self.t_s, values[:, axis]) for axis in range(3)], axis=1)

    def position_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """Positions (k×3, m) at trajectory times ``t_s`` (clamped to the ends)."""
        return self._interpolate(self.position_m, t_s)

    def velocity_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """Planned velocities (k×3, m/s) at ``t_s``; zero before the start and after the end."""
        times = np.atleast_1d(np.asarray(t_s, dtype=float))
        velocity = self._interpolate(self.velocity_m_s, times)
        velocity[(times < self.t_s[0]) | (times > self.t_s[-1])] = 0.0
        return velocity

    def arc_length_at(self, t_s: float) -> float:
        """Path length (m) from the start to trajectory time ``t_s``."""
        return float(np.interp(t_s, self.t_s, self.arc_length_m))

    def project(
        self,
        position_m: np.ndarray,
        from_t_s: float,
        to_t_s: float,
        is_horizontal: bool = False,
        prefer_t_s: float | None = None,
    ) -> Projection:
        """The closest point to ``position_m`` among the samples' segments that overlap
        trajectory times [from_t_s, to_t_s]; horizontal distance only if ``is_horizontal``.

        Where the plan stands still (a wait) every time of it is as close: of the points
        within ``PROJECTION_TIE_M`` of the closest, the one whose time is nearest
        ``prefer_t_s`` (s, the schedule's) is taken, else the earliest."""
        if len(self.t_s) == 1:
            offset = position_m - self.position_m[0]
            return Projection(float(self.t_s[0]), _norm(offset, is_horizontal))
        count = len(self.t_s)
        first = min(max(int(np.searchsorted(self.t_s, from_t_s, side="right")) - 1, 0), count - 2)
        last = min(int(np.searchsorted(self.t_s, to_t_s, side="left")), count - 1)
        last = max(last, first + 1)
        starts = self.position_m[first:last]
        directions = self.position_m[first + 1 : last + 1] - starts
        point = np.asarray(position_m, dtype=float)
        if is_horizontal:
            starts, directions, point = starts[:, :2], directions[:, :2], point[:2]
        lengths = np.einsum("ij,ij->i", directions, directions)
        safe = np.where(lengths > 1e-12, lengths, 1.0)
        fractions = np.clip(np.einsum("ij,ij->i", point - starts, directions) / safe, 0.0, 1.0)
        fractions = np.where(lengths > 1e-12, fractions, 0.0)
        closest = starts + fractions[:, None] * directions
        distances = np.linalg.norm(closest - point, axis=1)
        times = self.t_s[first : last + 1]
        candidate_times = times[:-1] + fractions * np.diff(times)
        best = int(np.argmin(distances))
        if prefer_t_s is not None:
            ties = np.flatnonzero(distances <= distances[best] + PROJECTION_TIE_M)
            best = int(ties[np.argmin(np.abs(candidate_times[ties] - prefer_t_s))])
            if self.t_s[first + best] <= prefer_t_s <= self.t_s[first + best + 1] and (
                lengths[best] <= PROJECTION_TIE_M**2
            ):
                # Within a standing-still interval: its whole span is as close.
                candidate_times[best] = prefer_t_s
        t_s = candidate_times[best]
        return Projection(float(max(t_s, from_t_s)), float(distances[best]))


def _norm(vector: np.ndarray, is_horizontal: bool) -> float:
    return float(np.linalg.norm(vector[:2] if is_horizontal else vector))


@dataclass(frozen=True)
class GroundPreview:
    """The MPC's reference over its horizon: states (N+1)×5 ``[x, y, yaw, speed, steering]``
    and inputs N×2 ``[target speed, steering command]`` (m, rad, m/s)."""

    states: np.ndarray
    inputs: np.ndarray


def scheduled_times(
    from_t_s: float, schedule_t_s: float, offsets_s: np.ndarray, end_t_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory times ``offsets_s`` (s) ahead of the progress ``from_t_s``, never ahead of
    the schedule ``schedule_t_s`` + offset (a vehicle ahead of it is held at ``from_t_s``),
    stopped at ``end_t_s``; and whether each time advances with the offset (1.0) or is held
    (0.0), which scales the planned velocity there."""
    base_s = min(from_t_s, schedule_t_s)
    times = np.maximum(from_t_s, base_s + offsets_s)
    pace = (base_s + offsets_s >= from_t_s).astype(float)
    return np.minimum(times, end_t_s), pace


def ground_preview(
    reference: TrajectoryReference,
    from_t_s: float,
    end_t_s: float,
    steps: int,
    step_s: float,
    wheelbase_m: float,
    initial_yaw_rad: float,
    schedule_t_s: float,
) -> GroundPreview:
    """Reference states every ``step_s`` (s) from trajectory time ``from_t_s``, held to the
    schedule ``schedule_t_s`` (``scheduled_times``) and stopped at ``end_t_s`` (the end of
    the drive segment: the vehicle stands there at zero speed).

    Yaw is the direction of the planned velocity (of the path where the plan stands still),
    unwrapped to be continuous and within π of ``initial_yaw_rad``; the steering reference is
    the bicycle's angle for the path's curvature.
    """
    times, pace = scheduled_times(from_t_s, schedule_t_s, step_s * np.arange(steps + 1), end_t_s)
    positions = reference.position_at(times)
    velocities = reference.velocity_at(times) * pace[:, None]
    velocities[times >= end_t_s] = 0.0
    speeds = np.hypot(velocities[:, 0], velocities[:, 1])
    # Where the plan stands still the heading is the last one while moving (forward fill).
    is_moving = speeds > 0.1
    headings = np.where(is_moving, np.arctan2(velocities[:, 1], velocities[:, 0]), initial_yaw_rad)
    last_moving = np.maximum.accumulate(np.where(is_moving, np.arange(steps + 1), -1))
    yaws = np.where(last_moving >= 0, headings[np.maximum(last_moving, 0)], initial_yaw_rad)
    yaws = np.unwrap(yaws)
    yaws += 2.0 * np.pi * np.round((initial_yaw_rad - yaws[0]) / (2.0 * np.pi))
    distances = np.linalg.norm(np.diff(positions[:, :2], axis=0), axis=1)
    curvature = np.where(distances > 1e-3, np.diff(yaws) / np.maximum(distances, 1e-3), 0.0)
    steering = np.arctan(wheelbase_m * curvature)
    steering = np.concatenate([steering, steering[-1:]])
    states = np.column_stack([positions[:, 0], positions[:, 1], yaws, speeds, steering])
    inputs = np.column_stack([speeds[1:], steering[:-1]])
    return GroundPreview(states=states, inputs=inputs)
