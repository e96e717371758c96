"""The generate-evaluate loop of claim 1: candidates, verdicts, the best one or "none".

One call answers one round of motion indices: build ``candidate_count`` variants, evaluate
each, return the cheapest feasible one as samples, or verdict "none" with every candidate's
reason so that decision can issue new indices (more clearance, other segments). Rounds are
counted by decision in ``MotionIndices.round``; from ``max_rounds`` on the answer is "none"
without planning, so the loop always ends (and the vehicle holds).
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Literal

import msgspec
import numpy as np

from landlib.live_map import span_of, with_sensed
from landlib.world import Grid, rasterise
from schemas.planning import (
    CandidateSummary,
    MotionIndices,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from schemas.vehicle_description import VehicleDescription
from schemas.world import World
from services.trajectory.candidates import (
    Candidate,
    CandidateFailure,
    Context,
    RequestMemo,
    build_candidate,
    start_yaw,
    variants,
)
from services.trajectory.casadi_adapter import SolverCache
from services.trajectory.config import TrajectorySettings
from services.trajectory.evaluate import (
    MOVING_COLLISION,
    CollisionCounter,
    Evaluation,
    MovingObstacle,
    evaluate,
    first_moving_collision,
)
from services.trajectory.fcl_adapter import CollisionModel
from services.trajectory.occupancy import compute_clearance, with_sensed_clearance


class InputError(ValueError):
    """Motion indices that cannot be planned at all (outside the world, malformed)."""


@dataclass(frozen=True)
class WorldModel:
    """A rasterised world with everything the checks need, built once per world."""

    grid: Grid
    context: Context
    collision: CollisionModel
    size_m: tuple[float, float, float]

    @property
    def nbytes(self) -> int:
        """Bytes of the model's arrays: the grid's masks and the clearance maps (the bulk)."""
        grid = self.grid
        clearance = self.context.clearance
        arrays = (grid.occupied, grid.no_fly, grid.blocked, grid.drivable)
        return (
            sum(array.nbytes for array in arrays) + clearance.ground.nbytes + (clearance.air.nbytes)
        )


@dataclass
class Outcome:
    """A round's result plus the candidates themselves (for plots and benchmarks)."""

    result: TrajectoryResult
    candidates: list[tuple[str, Candidate | None, Evaluation]]
    winner: Candidate | None
    counter: CollisionCounter = field(default_factory=CollisionCounter)


class TrajectoryGenerator:
    """Holds the solvers and the per-world models between requests.

    ``settings`` tune the planners, timing and cost; ``vehicle`` is the car the candidates
    are made for and checked against (body box, limits, vertical phases, energy).
    """

    def __init__(self, settings: TrajectorySettings, vehicle: VehicleDescription) -> None:
        self.settings = settings
        self.vehicle = vehicle
        self._solvers = SolverCache()
        self._worlds: OrderedDict[str, WorldModel] = OrderedDict()
        self._worlds_lock = threading.Lock()

    def cached_bytes(self) -> int:
        """Bytes of the world models in the cache (``WorldModel.nbytes``)."""
        with self._worlds_lock:
            return sum(model.nbytes for model in self._worlds.values())

    def world_model(self, world: World) -> WorldModel:
        """The model of ``world``, cached by content (rasterising and FCL setup take ~0.3 s
        for the built-in map) in a least-recently-used cache of at most
        ``settings.world_cache_bytes``; a model larger than that is built but not kept.

        Safe to call from several threads: a model is built outside the cache's lock, so a
        big world being rasterised does not hold up a request on a cached one.
        """
        key = hashlib.sha1(msgspec.json.encode(world)).hexdigest()
        with self._worlds_lock:
            cached = self._worlds.get(key)
            if cached is not None:
                self._worlds.move_to_end(key)
                return cached
        model = self.build_model(world)
        budget = self.settings.world_cache_bytes
        with self._worlds_lock:
            if model.nbytes <= budget:
                self._worlds[key] = model
                total = sum(entry.nbytes for entry in self._worlds.values())
                while total > budget:
                    _, evicted = self._worlds.popitem(last=False)
                    total -= evicted.nbytes
        return model

    def build_model(self, world: World) -> WorldModel:
        """Rasterise ``world`` and build its clearance maps and collision model (not
        cached)."""
        grid = rasterise(world, 0.0)
        body = self.vehicle.body
        return WorldModel(
            grid=grid,
            context=Context(
                self.settings, self.vehicle, grid, compute_clearance(grid), self._solvers
            ),
            collision=CollisionModel(
                grid.occupied | grid.no_fly,
                grid.resolution_m,
                (body.length_m, body.width_m, body.height_m),
            ),
            size_m=world.size_m,
        )

    def sensed_model(self, world: World, sensed: np.ndarray) -> WorldModel:
        """The model of ``world`` with perception's ``sensed`` cells occupied: ``world``'s own
        (``world_model``, cached) with the sensed cells added, not rebuilt (a city's took
        3-5 s a grid update). The clearance maps are the built-in ones lowered near the
        sensed cells (``with_sensed_clearance``); the collision model checks the sensed
        cells' boxes besides the world's."""
        built_in = self.world_model(world)
        if not sensed.any():
            return built_in
        grid = with_sensed(built_in.grid, sensed, 0.0)
        box = tuple(span_of(sensed, axis, 0) for axis in range(3))
        body = self.vehicle.body
        return WorldModel(
            grid=grid,
            context=Context(
                self.settings,
                self.vehicle,
                grid,
                with_sensed_clearance(built_in.context.clearance, grid, sensed),
                self._solvers,
            ),
            collision=CollisionModel(
                sensed[box],
                grid.resolution_m,
                (body.length_m, body.width_m, body.height_m),
                offset_cells=(box[0].start, box[1].start, box[2].start),
                base=built_in.collision,
            ),
            size_m=world.size_m,
        )

    def generate(
        self, indices: MotionIndices, world: WorldModel, time_budget_s: float | None = None
    ) -> Outcome:
        """Answer one round of ``indices`` on ``world``; raise ``InputError`` on bad input."""
        started = time.perf_counter()
        _check_inside(indices, world)
        settings = self.settings
        budget = (
            time_budget_s if time_budget_s is not None else settings.planner.request_time_budget_s
        )
        maximum = settings.planner.max_rounds
        if indices.round >= maximum:
            return Outcome(
                _result(
                    "none",
                    None,
                    [],
                    indices,
                    started,
                    f"round {indices.round} reached the limit of {maximum} rounds: hold",
                ),
                [],
                None,
            )
        start = indices.segments[0].points_m[0]
        if world.collision.collides(start, start_yaw(indices)):
            reason = f"start ({start[0]:.1f}, {start[1]:.1f}, {start[2]:.1f}) is in collision"
            return Outcome(_result("none", None, [], indices, started, reason), [], None)
        counter = CollisionCounter()
        # Perception's predictions, not the world file's script: the world's moving objects
        # are the simulator's (it detects them for perception).
        moving = [MovingObstacle.of_track(track) for track in indices.moving_objects]
        entries: list[tuple[str, Candidate | None, Evaluation]] = []
        memo = RequestMemo()
        for variant in variants(settings, indices.clearance_m, indices.round):
            if time.perf_counter() - started > budget:
                entries.append(
                    (
                        variant.name,
                        None,
                        Evaluation(
                            "timeout",
                            f"request time budget of {budget:g} s exhausted before this candidate",
                        ),
                    )
                )
                continue
            try:
                candidate = build_candidate(indices, variant, world.context, memo)
            except CandidateFailure as failure:
                entries.append(
                    (
                        variant.name,
                        None,
                        Evaluation(failure.verdict, failure.reason, segment=failure.segment),
                    )
                )
                continue
            evaluation = evaluate(
                candidate, indices, world.context, world.collision, moving, counter
            )
            name = variant.name
            if MOVING_COLLISION in evaluation.reason:
                ramp_s = braking_ramp_s(candidate, self.vehicle)
                for wait_s in settings.moving_object_waits_s:
                    waiting = retimed(candidate, ramp_s, wait_s, settings.timing.sample_dt_s)
                    # The moving objects first (the path's static checks do not change):
                    # the full evaluation only for the first wait that clears them.
                    if first_moving_collision(
                        waiting, world.context, world.collision, moving, indices.stamp_s, counter
                    ):
                        continue
                    verdict = evaluate(
                        waiting, indices, world.context, world.collision, moving, counter
                    )
                    if verdict.verdict == "feasible":
                        name, candidate, evaluation = f"{name}-wait{wait_s:g}", waiting, verdict
                    break
            entries.append((name, candidate, evaluation))
        feasible = [
            (evaluation.cost, candidate, evaluation)
            for _, candidate, evaluation in entries
            if evaluation.verdict == "feasible" and candidate is not None
        ]
        summaries = [_summary(name, evaluation) for name, _, evaluation in entries]
        if not feasible:
            reason = f"no feasible trajectory among {len(entries)} candidates"
            result = _result(
                "none",
                None,
                summaries,
                indices,
                started,
                reason,
                _common_segment([evaluation for _, _, evaluation in entries]),
            )
            return Outcome(result, entries, None, counter)
        _, winner, winning = min(feasible, key=lambda entry: entry[0] or 0.0)
        trajectory = to_trajectory(winner, indices, winning.cost_terms["energy_mj"] * 1e6)
        return Outcome(
            _result("ok", trajectory, summaries, indices, started, ""), entries, winner, counter
        )


def retimed(candidate: Candidate, ramp_s: float, hold_s: float, sample_dt_s: float) -> Candidate:
    """``candidate`` along the same path, re-timed to stop and wait: its clock slows from
    full pace to a standstill over ``ramp_s`` (s), stands still for ``hold_s`` (s), and speeds
    up to full pace again over ``ramp_s`` (a time warp t(τ) with dt/dτ falling linearly from 1
    to 0 and back), sampled every ``sample_dt_s`` (s). With ``ramp_s`` 0 it waits at the
    start. The path, and so every static check, is unchanged; the limits are checked again
    by the evaluation (the braking adds v·d(pace)/dτ to the deceleration)."""
    duration = float(candidate.time_s[-1])
    total = duration + ramp_s + hold_s
    count = max(2, math.ceil(total / sample_dt_s - 1e-9) + 1)
    warped = np.linspace(0.0, total, count)
    # The pace dt/dτ: 1 → 0 over the ramp, 0 while holding, 0 → 1 over the ramp, then 1.
    corners = np.array([0.0, ramp_s, ramp_s + hold_s, 2.0 * ramp_s + hold_s, total + ramp_s])
    paces = np.array([1.0, 0.0, 0.0, 1.0, 1.0])
    if ramp_s == 0.0:
        corners, paces = np.array([0.0, hold_s, hold_s, total]), np.array([0.0, 0.0, 1.0, 1.0])
    fine = np.linspace(0.0, total, 20 * count)
    fine_pace = np.interp(fine, corners, paces)
    elapsed = np.concatenate(
        [[0.0], np.cumsum(0.5 * (fine_pace[1:] + fine_pace[:-1]) * np.diff(fine))]
    )
    original = np.minimum(np.interp(warped, fine, elapsed), duration)
    pace = np.interp(warped, corners, paces)
    times = candidate.time_s
    nearest = np.clip(np.searchsorted(times, original, side="right") - 1, 0, len(times) - 1)

    def along(values: np.ndarray) -> np.ndarray:
        return np.column_stack(
            [np.interp(original, times, values[:, axis]) for axis in range(values.shape[1])]
        )

    return replace(
        candidate,
        time_s=warped,
        position_m=along(candidate.position_m),
        velocity_m_s=along(candidate.velocity_m_s) * pace[:, None],
        yaw_rad=np.interp(original, times, np.unwrap(candidate.yaw_rad)),
        is_air=candidate.is_air[nearest],
        segment_index=candidate.segment_index[nearest],
    )


def braking_ramp_s(candidate: Candidate, vehicle: VehicleDescription) -> float:
    """How long (s) ``retimed`` slows down from the candidate's start speed: at half the
    vehicle's deceleration (on the ground; horizontal acceleration in the air)."""
    speed = float(np.linalg.norm(candidate.velocity_m_s[0]))
    deceleration = (
        vehicle.air.max_horizontal_acceleration_m_s2
        if candidate.is_air[0]
        else vehicle.ground.max_deceleration_m_s2
    )
    return speed / (0.5 * deceleration) if speed > AT_REST_M_S else 0.0


AT_REST_M_S = 0.05
"""Slower than this (m/s) a candidate is at rest: ``retimed`` waits without braking."""


def _check_inside(indices: MotionIndices, world: WorldModel) -> None:
    size = world.size_m
    for number, segment in enumerate(indices.segments):
        for point in segment.points_m:
            if not all(0.0 <= value <= limit for value, limit in zip(point, size, strict=True)):
                raise InputError(
                    f"segment {number} ({segment.mode}): point {tuple(point)} is outside the "
                    f"world [0, {size}]"
                )
        if segment.mode == "drive" and any(abs(point[2]) > 1e-6 for point in segment.points_m):
            raise InputError(f"segment {number} (drive): points must be on the ground (z = 0)")


def _summary(name: str, evaluation: Evaluation) -> CandidateSummary:
    return CandidateSummary(
        planner=name,
        verdict=evaluation.verdict,  # type: ignore[arg-type]
        reason=evaluation.reason,
        cost=evaluation.cost,
        cost_terms=evaluation.cost_terms,
        is_blocked_by_moving_object=MOVING_COLLISION in evaluation.reason,
    )


def _common_segment(evaluations: list[Evaluation]) -> int | None:
    """The segment every failed candidate failed in, if they agree (decision may forbid it)."""
    segments = {evaluation.segment for evaluation in evaluations}
    if len(segments) == 1:
        return segments.pop()
    return None


def _result(
    verdict: Literal["ok", "none"],
    trajectory: Trajectory | None,
    summaries: list[CandidateSummary],
    indices: MotionIndices,
    started: float,
    reason: str,
    failed_segment: int | None = None,
) -> TrajectoryResult:
    return TrajectoryResult(
        verdict=verdict,
        trajectory=trajectory,
        candidates=summaries,
        round=indices.round,
        planning_time_s=time.perf_counter() - started,
        reason=reason,
        failed_segment=failed_segment,
    )


def to_trajectory(candidate: Candidate, indices: MotionIndices, energy_j: float) -> Trajectory:
    """The candidate as the bus message (samples in the world frame), with the energy (J)
    its evaluation estimated."""
    samples = [
        TrajectorySample(
            t_s=float(moment),
            position_m=(float(position[0]), float(position[1]), float(position[2])),
            velocity_m_s=(float(velocity[0]), float(velocity[1]), float(velocity[2])),
            yaw_rad=float(yaw),
            mode="fly" if is_air else "drive",
        )
        for moment, position, velocity, yaw, is_air in zip(
            candidate.time_s,
            candidate.position_m,
            candidate.velocity_m_s,
            candidate.yaw_rad,
            candidate.is_air,
            strict=True,
        )
    ]
    return Trajectory(
        plan_id=indices.plan_id, samples=samples, stamp_s=indices.stamp_s, energy_j=energy_j
    )


def arrays_of(trajectory: Trajectory) -> dict[str, np.ndarray]:
    """A trajectory message as arrays: ``t_s``, ``position_m``, ``velocity_m_s``, ``yaw_rad``."""
    samples = trajectory.samples
    return {
        "t_s": np.array([sample.t_s for sample in samples]),
        "position_m": np.array([sample.position_m for sample in samples]),
        "velocity_m_s": np.array([sample.velocity_m_s for sample in samples]),
        "yaw_rad": np.array([sample.yaw_rad for sample in samples]),
        "is_air": np.array([sample.mode == "fly" for sample in samples]),
    }
