"""One kinodynamic candidate trajectory from decision's motion indices and one variant.

A candidate realises every segment in order, carrying the vehicle's pose from one to the next
so that position, velocity and heading are continuous at every joint. Every limit, the body
and the vertical phases are the ``VehicleDescription``'s (``Context.vehicle``):

- drive: OMPL Dubins path in the corridor (the vehicle's minimum turning radius), curvature
  smoothed over a steering window (a Dubins path switches curvature instantly, which no
  steering servo can follow) and the smoothed path bent back onto the planner's end, then the
  CasADi minimum-time speed profile under speed, longitudinal and lateral acceleration and
  steering-rate limits; the car stops at the end of a segment, at its end point (joints with
  flight are at rest);
- fly: a vertical take-off phase at the take-off point, an OMPL R^3 path between the hover
  points above take-off and landing (as far above the vertical phases as the climb needs to
  stop, and the descent to start), a vertical landing phase; the speed profile along the
  whole flight gives the minimum time under speed and acceleration limits, then a CasADi
  minimum-jerk QP tracks it (in ``air_time_stretch`` times that time, longer on retries)
  under velocity, acceleration and jerk limits, with the vertical phases pinned to their
  columns and the car above them while it moves sideways.

Trajectory positions are the bottom centre of the vehicle's box (the ground contact point).
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar, cast

import numpy as np

from landlib.frames import wrap_angle
from landlib.world import Grid
from schemas.planning import MotionIndices, Segment
from schemas.vehicle_description import VehicleDescription
from services.trajectory.aliases import BoolArray, FloatArray, IndexArray, StateCheck
from services.trajectory.casadi_adapter import AxisBounds, JerkSmoother, SolverCache, SolverFailure
from services.trajectory.config import TrajectorySettings
from services.trajectory.occupancy import (
    Clearance,
    PointMask,
    air_mask,
    body_discs,
    body_sphere_radius_m,
    densify,
    ground_mask,
    ground_validity,
)
from services.trajectory.ompl_adapter import (
    Bounds,
    PlannerCall,
    PlannerTimeout,
    plan_drive_path,
    plan_fly_path,
)

AIRBORNE_HEIGHT_M = 0.5
"""A fly segment starting (ending) above this height starts (ends) without a vertical phase."""
VERTICAL_PHASE_TOLERANCE_M = 0.05
"""How far below the vertical phases' top a flight's knots may be while it moves sideways."""

_Made = TypeVar("_Made")


@dataclass(frozen=True)
class Variant:
    """What makes candidates differ: planners, extra clearance (m), fraction of speed limits."""

    index: int
    drive_planner: str
    fly_planner: str
    extra_clearance_m: float
    speed_scale: float

    @property
    def name(self) -> str:
        """A short label for summaries and plots."""
        return (
            f"{self.index}-{self.drive_planner}_{self.fly_planner}"
            f"-c{self.extra_clearance_m:g}-s{self.speed_scale:g}"
        )


def variants(
    settings: TrajectorySettings, base_clearance_m: float, round_index: int
) -> list[Variant]:
    """The candidate variants of one request (``candidate_count`` of them).

    Planners cycle fastest, speed scales alternate per pair, clearance steps per group of
    ``len(fly_planners)``; later rounds start further along the clearance steps so that a
    re-issued request does not repeat the failed set.
    """
    planner = settings.planner
    result = []
    for index in range(planner.candidate_count):
        group = index // len(planner.fly_planners)
        step = (group + round_index) % len(planner.clearance_steps_m)
        result.append(
            Variant(
                index=index,
                drive_planner=planner.drive_planners[index % len(planner.drive_planners)],
                fly_planner=planner.fly_planners[index % len(planner.fly_planners)],
                extra_clearance_m=base_clearance_m + planner.clearance_steps_m[step],
                speed_scale=planner.speed_scales[(index // 2) % len(planner.speed_scales)],
            )
        )
    return result


class CandidateFailure(Exception):
    """A candidate that could not be built; ``verdict`` is "timeout", "collision" or "failed"."""

    def __init__(self, verdict: str, reason: str) -> None:
        super().__init__(reason)
        self.verdict = verdict
        self.reason = reason
        self.segment: int | None = None
        """Index of the segment that could not be realised (set by ``build_candidate``)."""


@dataclass
class Candidate:
    """A time-parametrised candidate: arrays over samples (SI units, world frame)."""

    variant: Variant
    time_s: FloatArray
    position_m: FloatArray
    velocity_m_s: FloatArray
    yaw_rad: FloatArray
    is_air: BoolArray
    segment_index: IndexArray
    planning_time_s: float
    geometric_paths: list[FloatArray] = field(default_factory=list)
    """The planners' raw paths (for plots)."""


@dataclass(frozen=True)
class Context:
    """The collaborators of candidate generation: settings, vehicle, grid, clearance, solvers."""

    settings: TrajectorySettings
    vehicle: VehicleDescription
    grid: Grid
    clearance: Clearance
    solvers: SolverCache


class RequestMemo:
    """Masks and geometric paths shared by the candidates of one request.

    Candidates that differ only in their speed scale drive and fly the same geometric path
    (same planner, clearance and start pose), so each path is planned once per request; the
    corridor masks depend on the clearance and start pose only and are shared by planners.
    """

    def __init__(self) -> None:
        self._entries: dict[tuple[object, ...], object] = {}

    def get(self, key: tuple[object, ...], make: Callable[[], _Made]) -> _Made:
        """The value under ``key``, made by ``make()`` the first time (failures too).

        A key's first word names what it holds, so every ``get`` with that key makes the same
        type.
        """
        if key not in self._entries:
            try:
                self._entries[key] = make()
            except CandidateFailure as failure:
                self._entries[key] = failure
        value = self._entries[key]
        if isinstance(value, CandidateFailure):
            raise value
        return cast(_Made, value)


@dataclass
class _Phase:
    """One time-parametrised piece; samples start at local time 0."""

    time_s: FloatArray
    position_m: FloatArray
    velocity_m_s: FloatArray
    yaw_rad: FloatArray
    is_air: bool
    segment_index: int


def build_candidate(
    indices: MotionIndices, variant: Variant, context: Context, memo: RequestMemo | None = None
) -> Candidate:
    """Realise every segment of ``indices`` with ``variant``; raise ``CandidateFailure``."""
    memo = memo or RequestMemo()
    started = time.perf_counter()
    position = np.array(indices.segments[0].points_m[0], dtype=float)
    velocity = np.array(indices.start_velocity_m_s, dtype=float)
    yaw = start_yaw(indices)
    phases: list[_Phase] = []
    paths: list[FloatArray] = []
    segments = indices.segments
    for number, segment in enumerate(segments):
        following = segments[number + 1] if number + 1 < len(segments) else None
        realise = _drive if segment.mode == "drive" else _fly
        try:
            new_phases, path = realise(
                number, segment, following, position, velocity, yaw, variant, context, memo
            )
        except CandidateFailure as failure:
            failure.segment = number
            raise
        if path is not None:
            paths.append(path)
        for phase in new_phases:
            phases.append(phase)
            position = phase.position_m[-1]
            velocity = phase.velocity_m_s[-1]
            yaw = float(phase.yaw_rad[-1])
    if not phases:
        raise CandidateFailure("failed", "failed: motion indices hold no distance to travel")
    return _concatenate(phases, variant, time.perf_counter() - started, paths)


def start_yaw(indices: MotionIndices) -> float:
    """Heading (rad) at the start: the vehicle's (``start_yaw_rad``) when given, else along
    the start velocity, else along the first segment's first points."""
    if indices.start_yaw_rad is not None:
        return indices.start_yaw_rad
    velocity = indices.start_velocity_m_s
    if math.hypot(velocity[0], velocity[1]) > 0.1:
        return math.atan2(velocity[1], velocity[0])
    return _heading_along(indices.segments[0].points_m, from_end=False)


def _heading_along(
    points: Sequence[Sequence[float]], from_end: bool, reach_m: float = 2.0
) -> float:
    """Horizontal heading along ``points`` over about ``reach_m`` at its start (or end)."""
    ordered = list(points)[::-1] if from_end else list(points)
    anchor = np.array(ordered[0][:2], dtype=float)
    for point in ordered[1:]:
        offset = np.array(point[:2], dtype=float) - anchor
        if np.hypot(*offset) >= reach_m or point is ordered[-1]:
            if np.hypot(*offset) < 1e-6:
                break
            heading = math.atan2(offset[1], offset[0])
            return heading + math.pi if from_end else heading
    return 0.0


# --- drive ---------------------------------------------------------------------------------


def _pose_key(position: FloatArray, yaw: float) -> tuple[float, ...]:
    """A pose rounded for memo keys (mm, 0.1 mrad)."""
    return (
        round(float(position[0]), 3),
        round(float(position[1]), 3),
        round(float(position[2]), 3),
        round(yaw, 4),
    )


def _drive(
    number: int,
    segment: Segment,
    following: Segment | None,
    position: FloatArray,
    velocity: FloatArray,
    yaw: float,
    variant: Variant,
    context: Context,
    memo: RequestMemo,
) -> tuple[list[_Phase], FloatArray | None]:
    """The drive phase of one segment (or none when already at its end) and its path."""
    key = (
        "drive",
        number,
        variant.drive_planner,
        variant.extra_clearance_m,
        _pose_key(position, yaw),
    )
    pieces = memo.get(
        key,
        lambda: _plan_drive(number, segment, following, position, yaw, variant, context, memo),
    )
    if pieces is None:
        return [], None
    start_speed = float(np.dot(velocity[:2], (math.cos(yaw), math.sin(yaw))))
    phase = _time_parametrise_drive(
        pieces, segment, max(0.0, start_speed), variant, context, number
    )
    return [phase], _joined(pieces)


def _joined(pieces: list[FloatArray]) -> FloatArray:
    """Consecutive paths (x, y, yaw) as one: each after the first starts where the one
    before ends, so its first row is left out, and its yaw is shifted by whole turns to go on
    from the one before's (unwrapped)."""
    joined = [pieces[0]]
    for piece in pieces[1:]:
        turns = round((joined[-1][-1, 2] - piece[0, 2]) / (2.0 * math.pi))
        shifted = piece.copy()
        shifted[:, 2] += 2.0 * math.pi * turns
        joined.append(shifted[1:])
    return np.concatenate(joined)


def _planner_call(
    settings: TrajectorySettings, planner: str, mode: str, number: int, variant: Variant
) -> PlannerCall:
    """The call of ``planner`` for segment ``number`` (``mode``) of ``variant``, with its seed.

    The seed is a function of the configured ``random_seed`` and of what is planned, not of
    the order of the calls, so a request's candidates are reproducible one by one.
    """
    label = f"{mode}/{number}/{planner}/{variant.extra_clearance_m:g}".encode()
    sequence = np.random.SeedSequence([settings.planner.random_seed, zlib.crc32(label)])
    return PlannerCall(
        planner=planner,
        time_limit_s=settings.planner.segment_time_limit_s,
        simplify_steps=settings.planner.simplify_steps,
        step_m=settings.planner.path_step_m,
        check_step_m=settings.planner.check_step_m,
        # OMPL takes 0 for "seed from the clock".
        seed=max(1, int(sequence.generate_state(1)[0]) >> 1),
    )


def _plan_drive(
    number: int,
    segment: Segment,
    following: Segment | None,
    position: FloatArray,
    yaw: float,
    variant: Variant,
    context: Context,
    memo: RequestMemo,
) -> list[FloatArray] | None:
    """The Dubins paths of a drive segment, piece by piece (None when already at its
    end)."""
    settings = context.settings
    offsets, disc_radius = body_discs(context.vehicle.body.length_m, context.vehicle.body.width_m)
    points = [tuple(position)] + [tuple(point) for point in segment.points_m]
    start_room_m = turning_room_m(context.vehicle, yaw, points)
    mask = memo.get(
        ("drive mask", number, variant.extra_clearance_m, _pose_key(position, yaw)),
        lambda: ground_mask(
            context.clearance,
            points,
            settings.planner.corridor_half_width_m,
            disc_radius + variant.extra_clearance_m,
            start_room_m,
        ),
    )
    is_valid = ground_validity(mask, offsets)
    label = f"segment {number} (drive)"
    if not is_valid(position[0], position[1], yaw):
        raise CandidateFailure(
            "collision",
            f"collision: {label}: start ({position[0]:.1f}, {position[1]:.1f}) has no room "
            "for the vehicle "
            f"with {variant.extra_clearance_m:.2f} m extra clearance",
        )
    goal = _drive_goal(segment, following, is_valid, label, variant)
    if math.dist(goal[:2], position[:2]) < 0.5:
        return None
    start = (float(position[0]), float(position[1]), yaw)
    ends = _drive_waypoints(points, is_valid, settings.planner.drive_piece_m)
    ends.append((goal, len(points) - 1))
    whole = _mask_bounds(mask, two_dimensional=True)
    pieces: list[FloatArray] = []
    first_index = 0
    for piece, (pose, last_index) in enumerate(ends):
        stretch = points[first_index : last_index + 1]
        half_width_m = settings.planner.corridor_half_width_m
        room_m = start_room_m if piece == 0 else 0.0
        bounds = whole if len(ends) == 1 else _piece_bounds(stretch, half_width_m, room_m, whole)
        # The first piece keeps the seed of an undivided segment: short drives plan as before.
        mode = "drive" if piece == 0 else f"drive.{piece}"
        try:
            path = plan_drive_path(
                start,
                pose,
                bounds,
                context.vehicle.min_turning_radius_m,
                is_valid,
                _planner_call(settings, variant.drive_planner, mode, number, variant),
            )
        except PlannerTimeout as error:
            raise CandidateFailure("timeout", f"planner timeout: {label}: {error}") from None
        pieces.append(path)
        start, first_index = pose, last_index
    return pieces


def _drive_waypoints(
    points: Sequence[Sequence[float]], is_valid: StateCheck, piece_m: float
) -> list[tuple[tuple[float, float, float], int]]:
    """Poses on decision's path (with their point's index) about every ``piece_m`` (m) where
    a long drive is cut into pieces, each planned on its own: OMPL's sampling planners find a
    path through a 40 m stretch of street in milliseconds but not through a city's 500 m of
    turns in seconds (their state space is the corridor's bounding box, mostly walls). A
    waypoint sits where the path runs straight (its heading 2 m behind and ahead agree within
    ``STRAIGHT_RAD``) with room for the vehicle, so that a piece never ends in a corner; none
    for a segment shorter than two pieces."""
    lengths = np.concatenate(
        [[0.0], np.cumsum(np.hypot(*np.diff(np.array(points)[:, :2], axis=0).T))]
    )
    total = float(lengths[-1])
    waypoints: list[tuple[tuple[float, float, float], int]] = []
    next_m = piece_m
    index = 1
    while next_m <= total - piece_m and index < len(points) - 1:
        if lengths[index] < next_m:
            index += 1
            continue
        ahead = _heading_along(points[index:], from_end=False)
        behind = _heading_along(points[: index + 1], from_end=True)
        x, y = float(points[index][0]), float(points[index][1])
        if abs(wrap_angle(ahead - behind)) <= STRAIGHT_RAD and is_valid(x, y, ahead):
            waypoints.append(((x, y, ahead), index))
            next_m = float(lengths[index]) + piece_m
        index += 1
    return waypoints


STRAIGHT_RAD = math.radians(10.0)
"""How much the path may turn at a waypoint between drive pieces (rad)."""

TURN_ROUND_RAD = math.radians(100.0)
"""A drive whose start heading differs from its path's first direction by more than this
(rad) starts by turning round. Turning through an angle θ at the minimum radius R takes the
car R·(1 - cos θ) to the side: decision's corridor, 6 m either side of the path less the
car's half width, holds that up to about 115° (R = 3.66 m); at 135°, the threshold before,
the city's way back (its grid path's first step diagonal, 135° off a car facing east or
north) had no room to turn round."""


def turning_room_m(
    vehicle: VehicleDescription, yaw_rad: float, points: Sequence[Sequence[float]]
) -> float:
    """Room (m) round a drive's start beyond decision's corridor for a forward-only car that
    faces away from its path (sent back the way it came): its turning circle and its width,
    where the map has room (decision's corridor, 6 m either side of the path, holds no
    turning circle); 0 otherwise."""
    if len(points) < 2:
        return 0.0
    off_rad = abs(wrap_angle(yaw_rad - _heading_along(points, from_end=False)))
    if off_rad <= TURN_ROUND_RAD:
        return 0.0
    return 2.0 * vehicle.min_turning_radius_m + vehicle.body.width_m


def _piece_bounds(
    points: Sequence[Sequence[float]], half_width_m: float, start_room_m: float, whole: Bounds
) -> Bounds:
    """The planner's bounds for one drive piece: its stretch of path grown by the corridor's
    ``half_width_m`` (m), and its start by ``start_room_m`` (m), inside the ``whole``
    corridor's."""
    xy = np.array(points, dtype=float)[:, :2]
    low = np.maximum(np.minimum(xy.min(axis=0) - half_width_m, xy[0] - start_room_m), whole[0])
    high = np.minimum(np.maximum(xy.max(axis=0) + half_width_m, xy[0] + start_room_m), whole[1])
    return (tuple(float(value) for value in low), tuple(float(value) for value in high))


def _drive_goal(
    segment: Segment,
    following: Segment | None,
    is_valid: StateCheck,
    label: str,
    variant: Variant,
) -> tuple[float, float, float]:
    """The segment's end pose; a take-off point without room moves back along the path."""
    points = [tuple(point) for point in segment.points_m]
    heading = _heading_along(points, from_end=True)
    end = points[-1]
    if is_valid(end[0], end[1], heading):
        return (float(end[0]), float(end[1]), heading)
    if following is not None and following.mode == "fly":
        for back in range(2, min(len(points), 8) + 1):
            candidate = points[-back]
            heading_there = _heading_along(points[: len(points) - back + 1], from_end=True)
            if is_valid(candidate[0], candidate[1], heading_there):
                return (float(candidate[0]), float(candidate[1]), heading_there)
    raise CandidateFailure(
        "collision",
        f"collision: {label}: end ({end[0]:.1f}, {end[1]:.1f}) has no room for the vehicle with "
        f"{variant.extra_clearance_m:.2f} m extra clearance",
    )


def _mask_bounds(mask: PointMask, two_dimensional: bool) -> Bounds:
    """The crop of ``mask`` in metres: the planner's state-space bounds."""
    low = [cell * mask.resolution_m for cell in mask.origin_cell]
    high = [
        (cell + size) * mask.resolution_m
        for cell, size in zip(mask.origin_cell, mask.shape, strict=True)
    ]
    if two_dimensional:
        return (tuple(low[:2]), tuple(high[:2]))
    return (tuple(low), tuple(high))


def _arc_length(points: FloatArray) -> FloatArray:
    """Cumulative length (m) along a polyline, starting at 0."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _smooth_drive_path(
    path: FloatArray, step_m: float, window_m: float, max_curvature: float
) -> FloatArray:
    """Resample at ``step_m`` and spread every curvature change over ``window_m``; end where
    ``path`` ends.

    Re-integrating the smoothed curvature from the start pose cuts every turn a little, so the
    re-integrated end misses the planner's (by metres after a few turns at cruise speed). That
    miss is taken out by ``_close_end``, which bends the path toward the planner's end without
    moving the start pose or changing either end's heading, and within ``max_curvature``
    (1/m) where the turns leave room for it.
    """
    arc = _arc_length(path[:, :2])
    length = float(arc[-1])
    count = max(3, math.ceil(length / step_m) + 1)
    grid = np.linspace(0.0, length, count)
    yaw = np.interp(grid, arc, np.unwrap(path[:, 2]))
    step = length / (count - 1)
    curvature = np.diff(yaw) / step
    width = max(1, round(window_m / step))
    if width > 1:
        padded = np.concatenate(
            [np.full(width, curvature[0]), curvature, np.full(width, curvature[-1])]
        )
        kernel = np.ones(width) / width
        curvature = np.convolve(padded, kernel, mode="same")[width:-width]
    smoothed_yaw = np.concatenate([[yaw[0]], yaw[0] + np.cumsum(curvature) * step])
    middle_yaw = 0.5 * (smoothed_yaw[1:] + smoothed_yaw[:-1])
    x = path[0, 0] + np.concatenate([[0.0], np.cumsum(np.cos(middle_yaw) * step)])
    y = path[0, 1] + np.concatenate([[0.0], np.cumsum(np.sin(middle_yaw) * step)])
    return _close_end(np.column_stack([x, y, smoothed_yaw]), path[-1, :2], max_curvature)


def _close_end(smooth: FloatArray, end_m: FloatArray, max_curvature: float) -> FloatArray:
    """``smooth`` (x, y, yaw) bent so that it ends at ``end_m``.

    The miss is added in proportion to a weight that rises from 0 at the start to 1 at the
    end with zero slope at both, so the start pose and both headings stay; the heading is
    recomputed from the bent tangent. The weight rises as the smoothstep ``3u² - 2u³`` of the
    fraction ``u`` of the arc length does, but only where the path's curvature leaves room
    under ``max_curvature`` (1/m): its slope is the smoothstep's times that room, squared.
    Where the weight rises, the tangent gains the miss times its slope, and through a turn
    that sharpens the turn by up to the ratio of the two (a 5 m miss over a 43 m piece took
    a turn at the minimum radius 18 % past it, at the city's crossings); a weight that stays
    flat through the turns leaves them as they are and bends the straights instead. A path
    without turns is bent by the plain smoothstep.
    """
    miss = np.asarray(end_m, dtype=float) - smooth[-1, :2]
    arc = _arc_length(smooth[:, :2])
    if arc[-1] <= 0.0 or np.hypot(*miss) < 1e-9:
        return smooth
    fraction = arc / arc[-1]
    turning = np.abs(np.gradient(np.unwrap(smooth[:, 2]), arc))
    room = np.clip(1.0 - turning / max_curvature, 0.0, 1.0) ** 2
    rate = fraction * (1.0 - fraction) * room
    if not np.any(rate > 0.0):
        rate = fraction * (1.0 - fraction)  # turning all along: the plain smoothstep
    # The weight is the rate's integral (trapezoids), scaled to end at 1; its slope per metre.
    weight = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(arc))])
    total = weight[-1]
    weight /= total
    slope = rate / total
    positions = smooth[:, :2] + weight[:, None] * miss
    tangent = np.column_stack([np.cos(smooth[:, 2]), np.sin(smooth[:, 2])]) + slope[:, None] * miss
    # Add the wrapped change of direction, so the heading keeps its turns of 2π (unwrapped).
    change = np.arctan2(tangent[:, 1], tangent[:, 0]) - smooth[:, 2]
    heading = smooth[:, 2] + wrap_angle(change)
    return np.column_stack([positions, heading])


def _time_parametrise_drive(
    pieces: list[FloatArray],
    segment: Segment,
    start_speed: float,
    variant: Variant,
    context: Context,
    number: int,
) -> _Phase:
    """Smooth the planner's Dubins paths and drive them in minimum time. Each piece is
    smoothed on its own, so that it still ends at its pose: smoothed as one, a city's drive of
    several pieces and turns was bent back onto its end over its whole length and strayed
    2.5 m across a 10 m street on the way."""
    settings = context.settings
    vehicle = context.vehicle
    ground = vehicle.ground
    margin = settings.timing.limit_margin
    speed_limit = min(segment.speed_limit_m_s, ground.max_speed_m_s) * variant.speed_scale * margin
    # A curvature change spread over this window is steered through at the speed limit.
    window = (
        speed_limit
        * math.atan(vehicle.body.wheelbase_m / vehicle.min_turning_radius_m)
        / ground.max_steering_rate_rad_s
    )
    smooth = _joined(
        [
            _smooth_drive_path(
                piece, settings.planner.path_step_m, window, 1.0 / vehicle.min_turning_radius_m
            )
            for piece in pieces
        ]
    )
    return _drive_along(smooth, speed_limit, start_speed, context, number)


def _drive_along(
    smooth: FloatArray, speed_limit: float, start_speed: float, context: Context, number: int
) -> _Phase:
    """The minimum-time drive along a dense path (x, y, unwrapped yaw), stopping at its end."""
    settings = context.settings
    ground = context.vehicle.ground
    margin = settings.timing.limit_margin
    arc = _arc_length(smooth[:, :2])
    dense_caps = _drive_caps(smooth, arc, speed_limit, context)
    count = settings.timing.ground_profile_points
    length = float(arc[-1])
    grid = np.linspace(0.0, length, count)
    step = length / (count - 1)
    # Each profile point takes the tightest cap of the dense points around it, then of its
    # neighbours: v² is linear between points, so both ends of an interval must obey it.
    edges = np.searchsorted(arc, np.concatenate([[0.0], 0.5 * (grid[1:] + grid[:-1])]))
    caps = np.minimum.reduceat(dense_caps, np.minimum(edges, len(arc) - 1))
    neighbours = np.minimum(caps[1:], caps[:-1])
    caps[1:] = np.minimum(caps[1:], neighbours)
    caps[:-1] = np.minimum(caps[:-1], neighbours)
    try:
        speeds = context.solvers.speed_profile(count).solve(
            step,
            caps,
            ground.max_acceleration_m_s2 * margin,
            ground.max_deceleration_m_s2 * margin,
            min(start_speed, float(caps[0])),
            0.0,
        )
    except SolverFailure as error:
        raise CandidateFailure("failed", f"failed: segment {number} (drive): {error}") from None
    times, arcs, speeds_at = _sample_profile(grid, speeds, settings.timing.sample_dt_s)
    headings = np.interp(arcs, arc, smooth[:, 2])
    x = np.interp(arcs, arc, smooth[:, 0])
    y = np.interp(arcs, arc, smooth[:, 1])
    positions = np.column_stack([x, y, np.zeros_like(x)])
    velocities = np.column_stack(
        [speeds_at * np.cos(headings), speeds_at * np.sin(headings), np.zeros_like(x)]
    )
    return _Phase(times, positions, velocities, headings, False, number)


def _drive_caps(
    smooth: FloatArray, arc: FloatArray, speed_limit: float, context: Context
) -> FloatArray:
    """Speed cap (m/s) at each dense path point: speed, lateral acceleration, steering rate."""
    settings = context.settings
    ground = context.vehicle.ground
    margin = settings.timing.limit_margin
    step = np.maximum(np.diff(arc), 1e-9)
    curvature_between = np.diff(smooth[:, 2]) / step
    curvature = np.concatenate([[curvature_between[0]], curvature_between])
    caps = np.full(len(arc), speed_limit)
    lateral = ground.max_lateral_acceleration_m_s2 * margin
    caps = np.minimum(caps, np.sqrt(lateral / np.maximum(np.abs(curvature), 1e-9)))
    steering = np.arctan(context.vehicle.body.wheelbase_m * curvature)
    steering_change = np.abs(np.diff(steering)) / step
    steering_cap = ground.max_steering_rate_rad_s * margin / np.maximum(steering_change, 1e-9)
    caps[:-1] = np.minimum(caps[:-1], steering_cap)
    caps[1:] = np.minimum(caps[1:], steering_cap)
    return caps


def _profile_times(arcs: FloatArray, speeds: FloatArray) -> FloatArray:
    """Time at each profile point, constant acceleration between points."""
    steps = np.diff(arcs)
    mean = 0.5 * (speeds[1:] + speeds[:-1])
    with np.errstate(divide="ignore"):
        durations = np.where(mean > 1e-9, steps / np.maximum(mean, 1e-12), np.inf)
    if np.isinf(durations).any():
        raise CandidateFailure(
            "failed", "failed: speed profile stalls (zero speed inside the path)"
        )
    return np.concatenate([[0.0], np.cumsum(durations)])


def _sample_profile(
    arcs: FloatArray, speeds: FloatArray, dt_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Arc length and speed at uniform times (step at most ``dt_s``) along a speed profile."""
    times_at_points = _profile_times(arcs, speeds)
    total = float(times_at_points[-1])
    count = max(1, math.ceil(total / dt_s))
    times = np.linspace(0.0, total, count + 1)
    interval = np.clip(np.searchsorted(times_at_points, times, side="right") - 1, 0, len(arcs) - 2)
    local = times - times_at_points[interval]
    duration = times_at_points[interval + 1] - times_at_points[interval]
    acceleration = (speeds[interval + 1] - speeds[interval]) / duration
    speed = speeds[interval] + acceleration * local
    arc = arcs[interval] + speeds[interval] * local + 0.5 * acceleration * local**2
    return times, np.minimum(arc, arcs[-1]), np.maximum(speed, 0.0)


# --- fly -----------------------------------------------------------------------------------


def _fly(
    number: int,
    segment: Segment,
    following: Segment | None,
    position: FloatArray,
    velocity: FloatArray,
    yaw: float,
    variant: Variant,
    context: Context,
    memo: RequestMemo,
) -> tuple[list[_Phase], FloatArray]:
    """The flight phase of one segment and its planner path."""
    key = ("fly", number, variant.fly_planner, variant.extra_clearance_m, _pose_key(position, yaw))
    cruise, path, is_takeoff, is_landing = memo.get(
        key, lambda: _plan_fly(number, segment, following, position, variant, context, memo)
    )
    try:
        phase = _time_parametrise_flight(
            path, is_takeoff, is_landing, position, velocity, yaw, segment, variant, context, number
        )
    except SolverFailure as error:
        raise CandidateFailure("failed", f"failed: segment {number} (fly): {error}") from None
    return [phase], cruise


def _plan_fly(
    number: int,
    segment: Segment,
    following: Segment | None,
    position: FloatArray,
    variant: Variant,
    context: Context,
    memo: RequestMemo,
) -> tuple[FloatArray, FloatArray, bool, bool]:
    """The flight's geometry: the OMPL cruise path and the whole path with vertical phases."""
    settings = context.settings
    air = context.vehicle.air
    label = f"segment {number} (fly)"
    half_height = 0.5 * context.vehicle.body.height_m
    sphere = body_sphere_radius_m(context.vehicle)
    end = np.array(segment.points_m[-1], dtype=float)
    is_takeoff = bool(position[2] < AIRBORNE_HEIGHT_M)
    is_landing = bool(end[2] < AIRBORNE_HEIGHT_M)
    if is_landing:
        end = _landing_point(end, following, variant, context, label)
    # Above its vertical phase the climb still has to stop (and the descent has to start), so
    # the hover points sit that much higher: the car moves sideways while it does.
    stopping_m = 0.5 / air.max_vertical_acceleration_m_s2
    top = air.vertical_phase_height_m
    start_hover = position.copy()
    if is_takeoff:
        start_hover[2] = max(
            top + stopping_m * air.takeoff_speed_m_s**2, air.minimum_cruise_altitude_m
        )
    end_hover = end.copy()
    if is_landing:
        end_hover[2] = max(
            top + stopping_m * air.landing_speed_m_s**2, air.minimum_cruise_altitude_m
        )
    corridor_points = [tuple(position)] + [tuple(p) for p in segment.points_m]
    mask = memo.get(
        ("fly mask", number, variant.extra_clearance_m, _pose_key(position, 0.0)),
        lambda: air_mask(
            context.clearance,
            corridor_points,
            settings.planner.corridor_half_width_m,
            sphere + variant.extra_clearance_m,
            air.minimum_cruise_altitude_m,
        ),
    )
    is_valid = mask.point_check(z_offset_m=half_height)
    for name, point in (("start", start_hover), ("end", end_hover)):
        if not is_valid(*point):
            raise CandidateFailure(
                "collision",
                f"collision: {label}: {name} hover point "
                f"({point[0]:.1f}, {point[1]:.1f}, {point[2]:.1f}) "
                f"has no room with {variant.extra_clearance_m:.2f} m extra clearance",
            )
    try:
        cruise = plan_fly_path(
            tuple(start_hover),
            tuple(end_hover),
            _mask_bounds(mask, two_dimensional=False),
            is_valid,
            _planner_call(settings, variant.fly_planner, "fly", number, variant),
        )
    except PlannerTimeout as error:
        raise CandidateFailure("timeout", f"planner timeout: {label}: {error}") from None
    pieces = [position[None, :]] if is_takeoff else []
    pieces.append(cruise)
    if is_landing:
        pieces.append(end[None, :])
    return cruise, np.concatenate(pieces), is_takeoff, is_landing


def _landing_point(
    end: FloatArray, following: Segment | None, variant: Variant, context: Context, label: str
) -> FloatArray:
    """The landing point; one without room for the car moves on along the next drive."""
    settings = context.settings
    offsets, disc_radius = body_discs(context.vehicle.body.length_m, context.vehicle.body.width_m)
    ahead = [tuple(end)]
    if following is not None and following.mode == "drive":
        ahead += [tuple(point) for point in following.points_m[:8]]
    mask = ground_mask(
        context.clearance,
        ahead,
        settings.planner.corridor_half_width_m,
        disc_radius + variant.extra_clearance_m,
    )
    is_valid = ground_validity(mask, offsets)
    for number, point in enumerate(ahead):
        heading = _heading_along(ahead[number:], from_end=False) if number + 1 < len(ahead) else 0.0
        if is_valid(point[0], point[1], heading):
            return np.array([point[0], point[1], 0.0])
    raise CandidateFailure(
        "collision",
        f"collision: {label}: landing point ({end[0]:.1f}, {end[1]:.1f}) has no room "
        "for the vehicle "
        f"with {variant.extra_clearance_m:.2f} m extra clearance",
    )


def _flight_caps(
    path: FloatArray,
    grid: FloatArray,
    arc: FloatArray,
    is_vertical_takeoff: BoolArray,
    is_vertical_landing: BoolArray,
    speed_limit: float,
    context: Context,
) -> tuple[FloatArray, FloatArray]:
    """Speed cap (m/s) at each arc length of the flight path from direction and curvature."""
    air = context.vehicle.air
    margin = context.settings.timing.limit_margin
    points = np.column_stack([np.interp(grid, arc, path[:, axis]) for axis in range(3)])
    direction = np.gradient(points, axis=0)
    norms = np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    direction = direction / norms
    horizontal = np.hypot(direction[:, 0], direction[:, 1])
    vertical = direction[:, 2]
    low = points[:, 2] < air.vertical_phase_height_m - 1e-6
    climb = np.where(low & is_vertical_takeoff, air.takeoff_speed_m_s, air.max_climb_speed_m_s)
    descent = np.where(low & is_vertical_landing, air.landing_speed_m_s, air.max_descent_speed_m_s)
    caps = np.full(len(grid), speed_limit)
    caps = np.minimum(caps, air.max_horizontal_speed_m_s / np.maximum(horizontal, 1e-9))
    vertical_limit = np.where(vertical > 0, climb, descent)
    caps = np.minimum(caps, vertical_limit / np.maximum(np.abs(vertical), 1e-9))
    step = grid[1] - grid[0]
    turning = np.linalg.norm(np.gradient(direction, axis=0), axis=1) / step
    acceleration = min(air.max_horizontal_acceleration_m_s2, air.max_vertical_acceleration_m_s2)
    caps = np.minimum(caps, np.sqrt(acceleration / np.maximum(turning, 1e-9)))
    return caps * margin, points


def _path_acceleration(
    path: FloatArray, grid: FloatArray, arc: FloatArray, context: Context
) -> FloatArray:
    """Acceleration (m/s²) along the flight path on each interval of ``grid``: as much as
    keeps both its horizontal and its vertical component within the vehicle's limits."""
    air = context.vehicle.air
    points = np.column_stack([np.interp(grid, arc, path[:, axis]) for axis in range(3)])
    steps = np.diff(points, axis=0)
    length = np.maximum(np.linalg.norm(steps, axis=1), 1e-12)
    horizontal = np.hypot(steps[:, 0], steps[:, 1]) / length
    vertical = np.abs(steps[:, 2]) / length
    return np.minimum(
        air.max_horizontal_acceleration_m_s2 / np.maximum(horizontal, 1e-9),
        air.max_vertical_acceleration_m_s2 / np.maximum(vertical, 1e-9),
    )


def _time_parametrise_flight(
    path: FloatArray,
    is_takeoff: bool,
    is_landing: bool,
    start: FloatArray,
    start_velocity: FloatArray,
    start_yaw: float,
    segment: Segment,
    variant: Variant,
    context: Context,
    number: int,
) -> _Phase:
    """Minimum-time reference along the flight path, then the jerk-limited QP."""
    settings = context.settings
    air = context.vehicle.air
    timing = settings.timing
    margin = timing.limit_margin
    arc = _arc_length(path)
    count = timing.ground_profile_points
    grid = np.linspace(0.0, float(arc[-1]), count)
    speed_limit = min(segment.speed_limit_m_s, air.max_horizontal_speed_m_s) * variant.speed_scale
    is_vertical_takeoff = np.zeros(count, dtype=bool)
    is_vertical_landing = np.zeros(count, dtype=bool)
    if is_takeoff:
        is_vertical_takeoff = grid <= arc[1] + 1e-6
    if is_landing:
        is_vertical_landing = grid >= arc[-2] - 1e-6
    caps, _ = _flight_caps(
        path, grid, arc, is_vertical_takeoff, is_vertical_landing, speed_limit, context
    )
    acceleration = _path_acceleration(path, grid, arc, context) * margin
    start_speed = min(float(np.linalg.norm(start_velocity)), float(caps[0]))
    speeds = context.solvers.speed_profile(count).solve(
        grid[1] - grid[0], caps, acceleration, acceleration, start_speed, 0.0
    )
    profile_times = _profile_times(grid, speeds)
    minimum_time = float(profile_times[-1])
    knots = timing.air_knots
    smoother = context.solvers.jerk_smoother(knots)
    track = math.atan2(path[-1, 1] - path[0, 1], path[-1, 0] - path[0, 0])
    rotation = np.array([[math.cos(track), math.sin(track)], [-math.sin(track), math.cos(track)]])
    # The vertical phases are the parts of the columns below ``vertical_phase_height_m``.
    top = air.vertical_phase_height_m
    takeoff_top_arc = top - path[0, 2] + 1e-6 if is_takeoff else -1.0
    landing_top_arc = arc[-1] - (top - path[-1, 2]) - 1e-6 if is_landing else np.inf
    stretch = timing.air_time_stretch
    for _ in range(timing.air_retries + 1):
        duration = stretch * minimum_time
        step = duration / knots
        knot_times = np.linspace(0.0, duration, knots + 1)
        reference_arc = np.interp(knot_times / stretch, profile_times, grid)
        reference = np.column_stack(
            [np.interp(reference_arc, arc, path[:, axis]) for axis in range(3)]
        )
        in_takeoff = reference_arc <= takeoff_top_arc
        in_landing = reference_arc >= landing_top_arc
        try:
            jerks = _solve_axes(
                smoother,
                step,
                start,
                start_velocity,
                reference,
                rotation,
                in_takeoff,
                in_landing,
                speed_limit,
                context,
            )
            break
        except SolverFailure:
            stretch *= timing.air_retry_stretch
    else:
        raise SolverFailure(
            "jerk-limited QP infeasible up to "
            f"{stretch / timing.air_retry_stretch:.2f} times the minimum time"
        )
    return _sample_flight(jerks, step, start, start_velocity, rotation, start_yaw, number, context)


def _axis_share(reference_rates: FloatArray, limit: float) -> tuple[float, float]:
    """Split a horizontal norm limit between the track axes by what the reference needs."""
    need = np.maximum(np.abs(reference_rates).max(axis=0), 0.1 * limit)
    share = need / np.linalg.norm(need)
    return float(limit * share[0]), float(limit * share[1])


def _solve_axes(
    smoother: JerkSmoother,
    step: float,
    start: FloatArray,
    start_velocity: FloatArray,
    reference: FloatArray,
    rotation: FloatArray,
    in_takeoff: BoolArray,
    in_landing: BoolArray,
    speed_limit: float,
    context: Context,
) -> FloatArray:
    """Jerks (3 × knots, track frame) of the flight; vertical phases hold x and y still.

    ``speed_limit`` (m/s) is the horizontal one: the segment's, scaled by the variant.

    The take-off phase starts at rest, so zero horizontal jerk keeps it on its column; the
    landing phase holds still from its first knot, which must reach the landing column at
    rest, and zero jerk keeps it there.
    """
    settings = context.settings
    air = context.vehicle.air
    margin = settings.timing.limit_margin
    knots = smoother.knot_count
    local_reference = np.column_stack([reference[:, :2] @ rotation.T, reference[:, 2]])
    local_start = np.concatenate([rotation @ start[:2], [start[2]]])
    local_velocity = np.concatenate([rotation @ start_velocity[:2], [start_velocity[2]]])
    rates = np.gradient(local_reference[:, :2], step, axis=0)
    accelerations = np.gradient(rates, step, axis=0)
    speed_x, speed_y = _axis_share(rates, speed_limit * margin)
    accel_x, accel_y = _axis_share(accelerations, air.max_horizontal_acceleration_m_s2 * margin)
    end = local_reference[-1]
    # The jerk norm is split between the axes by what the reference asks of each, except in
    # the vertical phases (the intervals that end in the take-off or start in the landing),
    # where the horizontal axes are held still and the vertical one has all of it.
    jerk_norm = air.max_jerk_m_s3 * margin
    need = np.abs(np.gradient(np.gradient(local_reference, step, axis=0), step, axis=0)).max(axis=0)
    need = np.maximum(need, 0.1 * max(float(need.max()), 1e-9))
    jerk_share = need / np.linalg.norm(need)
    is_vertical_interval = in_takeoff[1:] | in_landing[:-1]
    climb = np.where(in_takeoff, air.takeoff_speed_m_s, air.max_climb_speed_m_s) * margin
    descent = np.where(in_landing, air.landing_speed_m_s, air.max_descent_speed_m_s) * margin
    landing_knots = np.flatnonzero(in_landing)
    takeoff_knots = np.flatnonzero(in_takeoff)
    jerks = np.zeros((3, knots))
    for axis in range(3):
        position_low = np.full(knots + 1, -np.inf)
        position_high = np.full(knots + 1, np.inf)
        jerk_high = np.full(knots, jerk_norm * jerk_share[axis])
        if axis == 2:
            jerk_high[is_vertical_interval] = jerk_norm
        jerk_low = -jerk_high
        if axis < 2:
            speed = (speed_x, speed_y)[axis]
            accel = np.full(knots + 1, (accel_x, accel_y)[axis])
            velocity_low, velocity_high = np.full(knots + 1, -speed), np.full(knots + 1, speed)
            arrival = int(landing_knots[0]) if len(landing_knots) else knots
            if len(takeoff_knots):
                jerk_low[: takeoff_knots[-1]] = jerk_high[: takeoff_knots[-1]] = 0.0
            jerk_low[arrival:] = jerk_high[arrival:] = 0.0
        else:
            accel = np.full(knots + 1, air.max_vertical_acceleration_m_s2 * margin)
            velocity_low, velocity_high = -descent, climb.copy()
            position_low[:] = 0.0
            # Between the vertical phases the car moves sideways, so it keeps above them.
            cruise = ~(in_takeoff | in_landing)
            if (in_takeoff.any() or in_landing.any()) and cruise.any():
                floor = min(
                    context.vehicle.air.vertical_phase_height_m,
                    float(local_reference[cruise, 2].min()),
                )
                position_low[cruise] = floor - VERTICAL_PHASE_TOLERANCE_M
            arrival = knots
        acceleration_low, acceleration_high = -accel, accel.copy()
        position_low[arrival] = position_high[arrival] = end[axis]
        for bound in (velocity_low, velocity_high, acceleration_low, acceleration_high):
            bound[arrival] = 0.0
        bounds = AxisBounds(
            position_low,
            position_high,
            velocity_low,
            velocity_high,
            acceleration_low,
            acceleration_high,
            jerk_low,
            jerk_high,
        )
        initial = np.array([local_start[axis], local_velocity[axis], 0.0])
        jerks[axis] = smoother.solve(step, initial, local_reference[:, axis], bounds, 1.0, 0.05)
    return jerks


def _sample_flight(
    jerks: FloatArray,
    step: float,
    start: FloatArray,
    start_velocity: FloatArray,
    rotation: FloatArray,
    start_yaw: float,
    number: int,
    context: Context,
) -> _Phase:
    """Samples (step at most ``sample_dt_s``) of the QP's piecewise-cubic motion."""
    settings = context.settings
    knots = jerks.shape[1]
    duration = step * knots
    count = max(1, math.ceil(duration / settings.timing.sample_dt_s))
    times = np.linspace(0.0, duration, count + 1)
    local_start = np.concatenate([rotation @ start[:2], [start[2]]])
    local_velocity = np.concatenate([rotation @ start_velocity[:2], [start_velocity[2]]])
    interval = np.minimum((times / step).astype(int), knots - 1)
    tau = times - interval * step
    positions = np.zeros((len(times), 3))
    velocities = np.zeros((len(times), 3))
    smoother = context.solvers.jerk_smoother(knots)
    for axis in range(3):
        # Knot states by exact integration of the piecewise-constant jerk (the QP's own map).
        offset, matrix = smoother.condensed(
            step, np.array([local_start[axis], local_velocity[axis], 0.0])
        )
        knot_states = (offset + matrix @ jerks[axis]).reshape(3, knots + 1)
        p0, v0, a0 = knot_states[:, interval]
        j = jerks[axis, interval]
        positions[:, axis] = p0 + v0 * tau + a0 * tau**2 / 2 + j * tau**3 / 6
        velocities[:, axis] = v0 + a0 * tau + j * tau**2 / 2
    inverse = rotation.T
    positions[:, :2] = positions[:, :2] @ inverse.T
    velocities[:, :2] = velocities[:, :2] @ inverse.T
    positions[:, 2] = np.maximum(positions[:, 2], 0.0)
    yaws = _follow_heading(times, velocities, start_yaw, context.vehicle.air.max_yaw_rate_rad_s)
    return _Phase(times, positions, velocities, yaws, True, number)


def _follow_heading(
    times: FloatArray, velocities: FloatArray, start_yaw: float, yaw_rate: float
) -> FloatArray:
    """Yaw that turns toward the horizontal velocity at most at ``yaw_rate`` (rad/s)."""
    yaws = np.empty(len(times))
    current = start_yaw
    for index, (moment, velocity) in enumerate(zip(times, velocities, strict=True)):
        if index > 0:
            if math.hypot(velocity[0], velocity[1]) > 0.5:
                target = math.atan2(velocity[1], velocity[0])
                error = wrap_angle(target - current)
                limit = yaw_rate * (moment - times[index - 1])
                current += max(-limit, min(limit, error))
        yaws[index] = current
    return yaws


def _concatenate(
    phases: list[_Phase], variant: Variant, planning_time_s: float, paths: list[FloatArray]
) -> Candidate:
    """Join the phases into one candidate (time offsets, joint samples kept once)."""
    times, positions, velocities, yaws, is_air, segment_indices = [], [], [], [], [], []
    offset = 0.0
    for number, phase in enumerate(phases):
        # The first sample of a phase is the last of the previous one: keep it once.
        skip = 1 if number > 0 else 0
        times.append(phase.time_s[skip:] + offset)
        positions.append(phase.position_m[skip:])
        velocities.append(phase.velocity_m_s[skip:])
        yaws.append(phase.yaw_rad[skip:])
        is_air.append(np.full(len(phase.time_s) - skip, phase.is_air))
        segment_indices.append(np.full(len(phase.time_s) - skip, phase.segment_index))
        offset += float(phase.time_s[-1])
    yaw = np.concatenate(yaws)
    return Candidate(
        variant=variant,
        time_s=np.concatenate(times),
        position_m=np.concatenate(positions),
        velocity_m_s=np.concatenate(velocities),
        yaw_rad=wrap_angle(yaw),
        is_air=np.concatenate(is_air),
        segment_index=np.concatenate(segment_indices),
        planning_time_s=planning_time_s,
        geometric_paths=paths,
    )


# --- baseline ------------------------------------------------------------------------------


def baseline_candidate(indices: MotionIndices, context: Context) -> Candidate:
    """Decision's grid path time-parametrised as it is: the benchmark's baseline.

    No planner, no smoothing, no jerk QP: the polyline of each segment's points with the
    minimum-time speed profile under the same limits (so the car slows to a crawl at every
    45° corner of the grid path, where its steering must turn at once).
    """
    started = time.perf_counter()
    settings = context.settings
    variant = Variant(0, "grid", "grid", indices.clearance_m, 1.0)
    phases: list[_Phase] = []
    for number, segment in enumerate(indices.segments):
        points = densify(np.array(segment.points_m, dtype=float), settings.planner.path_step_m)
        if len(points) < 2:
            continue
        if segment.mode == "drive":
            steps = np.diff(points[:, :2], axis=0)
            yaw = np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))
            dense = np.column_stack([points[:, :2], np.concatenate([yaw[:1], yaw])])
            limit = min(segment.speed_limit_m_s, context.vehicle.ground.max_speed_m_s)
            phases.append(
                _drive_along(dense, limit * settings.timing.limit_margin, 0.0, context, number)
            )
        else:
            phases.append(
                _fly_polyline(
                    points, segment, context, number, phases[-1].yaw_rad[-1] if phases else 0.0
                )
            )
    return _concatenate(phases, variant, time.perf_counter() - started, [])


def _fly_polyline(
    points: FloatArray, segment: Segment, context: Context, number: int, start_yaw: float
) -> _Phase:
    """The minimum-time flight along a polyline (speed and acceleration limits only)."""
    settings = context.settings
    air = context.vehicle.air
    arc = _arc_length(points)
    count = settings.timing.ground_profile_points
    grid = np.linspace(0.0, float(arc[-1]), count)
    flags = np.zeros(count, dtype=bool)
    limit = min(segment.speed_limit_m_s, air.max_horizontal_speed_m_s)
    caps, _ = _flight_caps(points, grid, arc, flags, flags, limit, context)
    acceleration = min(air.max_horizontal_acceleration_m_s2, air.max_vertical_acceleration_m_s2)
    speeds = context.solvers.speed_profile(count).solve(
        grid[1] - grid[0], caps, acceleration, acceleration, 0.0, 0.0
    )
    times, arcs, speeds_at = _sample_profile(grid, speeds, settings.timing.sample_dt_s)
    positions = np.column_stack([np.interp(arcs, arc, points[:, axis]) for axis in range(3)])
    direction = np.gradient(positions, axis=0)
    norms = np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    velocities = direction / norms * speeds_at[:, None]
    yaws = _follow_heading(times, velocities, start_yaw, air.max_yaw_rate_rad_s)
    return _Phase(times, positions, velocities, yaws, True, number)
