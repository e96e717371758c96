"""Drawn worlds, hand-made motion indices and independent checks for the trajectory tests."""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from landlib.world import Grid
from schemas.objects import PredictedPosition, TrackedObject
from schemas.planning import MotionIndices, Segment
from schemas.vehicle_description import VehicleDescription
from schemas.world import World, world_from_object
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import TrajectoryGenerator, WorldModel
from tests.vehicle_support import VEHICLE


def passage_world(gap_low_m: float = 12.0, gap_high_m: float = 18.0) -> World:
    """60 × 30 × 16 m; a wall across x = 28..32 with a gap from ``gap_low_m`` to ``gap_high_m``."""
    return world_from_object(
        {
            "name": "passage",
            "size_m": [60.0, 30.0, 16.0],
            "resolution_m": 1.0,
            "obstacles": [
                {"type": "box", "min_m": [28.0, 0.0, 0.0], "max_m": [32.0, gap_low_m, 8.0]},
                {"type": "box", "min_m": [28.0, gap_high_m, 0.0], "max_m": [32.0, 30.0, 8.0]},
            ],
        }
    )


def river_world() -> World:
    """80 × 30 × 16 m; a river across x = 35..45 and a 6 m wall on its near bank."""
    return world_from_object(
        {
            "name": "small-river",
            "size_m": [80.0, 30.0, 16.0],
            "resolution_m": 1.0,
            "obstacles": [{"type": "box", "min_m": [30.0, 0.0, 0.0], "max_m": [31.0, 30.0, 6.0]}],
            "no_drive": [{"type": "box", "min_m": [35.0, 0.0, 0.0], "max_m": [45.0, 30.0, 0.0]}],
        }
    )


def line(start: tuple[float, float, float], end: tuple[float, float, float], step_m: float = 1.0):
    """Points from ``start`` to ``end`` about ``step_m`` apart (both included)."""
    count = max(1, math.ceil(math.dist(start, end) / step_m))
    return [
        tuple(float(a + (b - a) * n / count) for a, b in zip(start, end, strict=True))
        for n in range(count + 1)
    ]


def segment(mode: str, points, speed_m_s: float = 5.0) -> Segment:
    """A segment over ``points`` with its length."""
    length = sum(math.dist(a, b) for a, b in zip(points[:-1], points[1:], strict=True))
    return Segment(mode=mode, points_m=list(points), length_m=length, speed_limit_m_s=speed_m_s)


def drive_indices(
    start, goal, plan_id: str = "drive", round_index: int = 0, **extra
) -> MotionIndices:
    """One straight drive segment."""
    return MotionIndices(
        plan_id=plan_id,
        round=round_index,
        segments=[segment("drive", line(start, goal))],
        takeoff_points_m=[],
        landing_points_m=[],
        **extra,
    )


def hybrid_indices(
    round_index: int = 0,
    takeoff_x_m: float = 25.0,
    landing_x_m: float = 50.0,
    goal_x_m: float = 72.0,
    **extra,
) -> MotionIndices:
    """Drive, take off, fly over what lies between, land, drive on, all along y = 15 m."""
    takeoff = (takeoff_x_m, 15.0, 0.0)
    landing = (landing_x_m, 15.0, 0.0)
    climb = (takeoff_x_m + 1.0, 15.0, 10.0)
    descend = (landing_x_m - 1.0, 15.0, 10.0)
    fly = line(takeoff, climb) + line(climb, descend)[1:] + line(descend, landing)[1:]
    return MotionIndices(
        plan_id="hybrid",
        round=round_index,
        segments=[
            segment("drive", line((5.0, 15.0, 0.0), takeoff)),
            segment("fly", fly, 6.0),
            segment("drive", line(landing, (goal_x_m, 15.0, 0.0))),
        ],
        takeoff_points_m=[takeoff],
        landing_points_m=[landing],
        **extra,
    )


@cache
def generator() -> TrajectoryGenerator:
    """One generator for all tests (its solvers and world models are reused)."""
    return TrajectoryGenerator(TrajectorySettings(), VEHICLE)


def model(world: World) -> WorldModel:
    """The generator's model of ``world``."""
    return generator().world_model(world)


def box_points(length_m: float, width_m: float, height_m: float, step_m: float = 0.2) -> np.ndarray:
    """Points filling the vehicle box (body frame, origin at the bottom centre)."""
    xs = np.arange(-length_m / 2, length_m / 2 + 1e-9, step_m)
    ys = np.arange(-width_m / 2, width_m / 2 + 1e-9, step_m)
    zs = np.arange(0.0, height_m + 1e-9, step_m)
    return np.array(np.meshgrid(xs, ys, zs, indexing="ij")).reshape(3, -1).T


def grid_collisions(
    grid: Grid, arrays: dict[str, np.ndarray], vehicle: VehicleDescription, substeps: int = 5
) -> list[float]:
    """Times at which the box, interpolated ``substeps`` times finer, touches an occupied cell.

    Independent of FCL: points inside the box against the uninflated grid. Points on a cell's
    far face are nudged inward so that touching is not counted as overlap.
    """
    times = arrays["t_s"]
    fine = np.linspace(times[0], times[-1], (len(times) - 1) * substeps + 1)
    positions = np.column_stack(
        [np.interp(fine, times, arrays["position_m"][:, axis]) for axis in range(3)]
    )
    yaw = np.interp(fine, times, np.unwrap(arrays["yaw_rad"]))
    body = vehicle.body
    local = box_points(body.length_m - 0.02, body.width_m - 0.02, body.height_m - 0.02)
    local[:, 2] += 0.01
    hits = []
    r = grid.resolution_m
    for moment, position, heading in zip(fine, positions, yaw, strict=True):
        cosine, sine = math.cos(heading), math.sin(heading)
        world_points = np.column_stack(
            [
                position[0] + cosine * local[:, 0] - sine * local[:, 1],
                position[1] + sine * local[:, 0] + cosine * local[:, 1],
                position[2] + local[:, 2],
            ]
        )
        cells = np.floor(world_points / r).astype(int)
        inside = np.all((cells >= 0) & (cells < np.array(grid.shape)), axis=1)
        if not inside.all() or grid.occupied[tuple(cells.T)].any():
            hits.append(float(moment))
    return hits


def track(
    position_m: tuple[float, float, float],
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    radius_m: float = 0.4,
    track_id: int = 1,
    kind: str = "pedestrian",
    growth_m_s: float = 0.0,
    horizon_s: float = 3.0,
    stamp_s: float = 0.0,
) -> TrackedObject:
    """A track at ``position_m`` at ``stamp_s`` moving at ``velocity_m_s``, predicted every
    0.25 s over ``horizon_s`` with its radius growing by ``growth_m_s`` per second ahead."""
    steps = int(round(horizon_s / 0.25)) + 1
    predictions = [
        PredictedPosition(
            stamp_s=stamp_s + 0.25 * step,
            position_m=tuple(  # type: ignore[arg-type]
                p + v * 0.25 * step for p, v in zip(position_m, velocity_m_s, strict=True)
            ),
            radius_m=radius_m + growth_m_s * 0.25 * step,
        )
        for step in range(steps)
    ]
    return TrackedObject(
        track_id=track_id,
        kind=kind,  # type: ignore[arg-type]
        position_m=position_m,
        velocity_m_s=velocity_m_s,
        position_sigma_m=(0.1, 0.1, 0.1),
        velocity_sigma_m_s=(0.1, 0.1, 0.1),
        radius_m=radius_m,
        intent="stopped" if velocity_m_s == (0.0, 0.0, 0.0) else "crossing",
        hits=10,
        age_s=1.0,
        predictions=predictions,
    )
