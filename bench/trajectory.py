"""Benchmark of trajectory generation: time per request, candidates/s, cost against the grid
path, collision-check throughput.

Routes come from decision's search (the patent's hybrid planner) on the shipped
``worlds/river.json`` and on generated river worlds (random obstacles, a river across the
map, seeded). Every route is answered ``--requests`` times with the default settings
(8 candidates per request) in one process; the first request per world pays the world
model (rasterising, distance transforms, FCL boxes) and is not counted. Prints per route:
length by mode, time per request p50/p95/max (wall clock) and p95 in CPU time (without the
time the process was preempted: the machine may be shared), candidates evaluated per second,
feasible candidates, the winner's cost against the baseline (decision's grid path
time-parametrised as it is, same limits, same cost), the winner's cruise speeds (maximum and
mean horizontal speed on the ground and in the air, the mean over the samples in motion) and
the distance of its last sample from the goal, and the collision check throughput: poses/s
of the evaluation's check (grid broad phase, FCL for the near poses) and of plain FCL on
every pose; with the machine it ran on. The vehicle is ``deploy/vehicle.toml``. The motion
indices' speed limits are ``--cruise-fraction`` (0.6, decision's default under issue 9) of
the vehicle's limits, in place of the ones decision's plan carries (``--decision-speeds``
keeps those: decision's old energy model sends 1.5 m/s driving, 1.0 m/s flying).

    .venv/bin/python bench/trajectory.py            # --quick: 5 requests, 2 routes
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402
from machine import describe_machine  # noqa: E402

from runtime.config import load_vehicle  # noqa: E402
from schemas.planning import MotionIndices, PlanRequest  # noqa: E402
from schemas.vehicle_description import VehicleDescription  # noqa: E402
from schemas.world import Box, Cylinder, World, decode_world  # noqa: E402
from services.decision.config import DecisionConfig  # noqa: E402
from services.decision.planner import plan  # noqa: E402
from services.trajectory.candidates import baseline_candidate  # noqa: E402
from services.trajectory.config import TrajectorySettings  # noqa: E402
from services.trajectory.evaluate import (  # noqa: E402
    CollisionCounter,
    cost_terms,
    first_collision,
    weighted_cost,
)
from services.trajectory.generate import TrajectoryGenerator, WorldModel  # noqa: E402

SEED = 11


def generated_river(seed: int) -> World:
    """200 × 120 × 40 m with a river across it, random boxes and cylinders on both banks."""
    generator = np.random.default_rng(seed)
    river_at = float(generator.integers(80, 110))
    width = float(generator.integers(8, 20))
    obstacles: list[Box | Cylinder] = []
    for _ in range(14):
        x = float(generator.uniform(5, 195))
        if river_at - 8 < x < river_at + width + 8:
            continue
        y = float(generator.uniform(5, 115))
        if generator.random() < 0.5:
            obstacles.append(
                Cylinder(
                    center_m=(x, y),
                    radius_m=float(generator.uniform(1, 4)),
                    height_m=float(generator.uniform(5, 25)),
                )
            )
        else:
            size = [float(value) for value in generator.uniform(3, 12, 2)]
            obstacles.append(
                Box(
                    min_m=(x, y, 0.0),
                    max_m=(
                        min(200.0, x + size[0]),
                        min(120.0, y + size[1]),
                        float(generator.uniform(4, 20)),
                    ),
                )
            )
    return World(
        name=f"generated-river-{seed}",
        size_m=(200.0, 120.0, 40.0),
        resolution_m=1.0,
        obstacles=obstacles,
        no_drive=[Box(min_m=(river_at, 0.0, 0.0), max_m=(river_at + width, 120.0, 0.0))],
    )


Route = tuple[str, World, tuple[float, float, float], tuple[float, float, float]]


def routes(quick: bool) -> list[Route]:
    """(label, world, start, goal): the 100 m two-mode river route first."""
    river = decode_world((ROOT / "worlds" / "river.json").read_bytes())
    chosen: list[Route] = [
        ("river 100 m", river, (60.0, 50.0, 0.0), (150.0, 60.0, 0.0)),
        ("river 170 m", river, (20.0, 60.0, 0.0), (185.0, 40.0, 0.0)),
    ]
    if not quick:
        for seed in (SEED, SEED + 1):
            world = generated_river(seed)
            chosen.append((world.name, world, (10.5, 60.5, 0.0), (190.5, 60.5, 0.0)))
    return chosen


def indices_for(  # type: ignore[no-untyped-def]
    world: World, start, goal, vehicle: VehicleDescription, cruise_fraction: float | None
) -> MotionIndices:
    """Decision's hybrid plan as round-0 motion indices; with ``cruise_fraction``, its
    segments' speed limits are that fraction of the vehicle's."""
    result = plan(world, PlanRequest(start_m=start, goal_m=goal), DecisionConfig(), vehicle)
    segments = result.segments
    if cruise_fraction is not None:
        limits = {
            "drive": vehicle.ground.max_speed_m_s,
            "fly": vehicle.air.max_horizontal_speed_m_s,
        }
        segments = [
            msgspec.structs.replace(segment, speed_limit_m_s=cruise_fraction * limits[segment.mode])
            for segment in segments
        ]
    return MotionIndices(
        plan_id="bench",
        round=0,
        segments=segments,
        takeoff_points_m=result.takeoff_points_m,
        landing_points_m=result.landing_points_m,
    )


def collision_rates(model: WorldModel, winner, repeats: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Poses/s of the evaluation's collision check and of plain FCL on every pose."""
    counter = CollisionCounter()
    started = time.perf_counter()
    for _ in range(repeats):
        first_collision(winner, model.context, model.collision, model.moving, 0.0, counter)
    checked = counter.poses / (time.perf_counter() - started)
    started = time.perf_counter()
    for _ in range(repeats):
        for position, yaw in zip(winner.position_m, winner.yaw_rad, strict=True):
            model.collision.collides(position, float(yaw))
    plain = repeats * len(winner.time_s) / (time.perf_counter() - started)
    return checked, plain


MOVING_M_S = 0.1
"""Samples slower than this (m/s) are stops, not cruise, for the mean speeds."""


def cruise_speeds(winner) -> str:  # type: ignore[no-untyped-def]
    """``max/mean`` horizontal speed (m/s) on the ground and in the air, as table cells."""
    horizontal = np.hypot(winner.velocity_m_s[:, 0], winner.velocity_m_s[:, 1])
    cells = []
    for in_mode in (~winner.is_air, winner.is_air):
        moving = horizontal[in_mode & (horizontal > MOVING_M_S)]
        cells.append(f"{moving.max():.1f}/{moving.mean():.1f}" if len(moving) else "-")
    return " | ".join(cells)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="5 requests, river routes only")
    parser.add_argument("--requests", type=int, default=20, help="requests per route")
    parser.add_argument(
        "--cruise-fraction",
        type=float,
        default=0.6,
        help="speed limits as this fraction of the vehicle's (default 0.6)",
    )
    parser.add_argument(
        "--decision-speeds", action="store_true", help="keep the speed limits decision sends"
    )
    arguments = parser.parse_args()
    requests = 5 if arguments.quick else arguments.requests
    settings = TrajectorySettings()
    vehicle = load_vehicle()
    generator = TrajectoryGenerator(settings, vehicle)
    fraction = None if arguments.decision_speeds else arguments.cruise_fraction
    print("machine: " + describe_machine(["ompl", "casadi", "python-fcl", "numpy"]))
    speeds = (
        "decision's speed limits"
        if fraction is None
        else f"speed limits {fraction:g} of the vehicle's "
        f"({fraction * vehicle.ground.max_speed_m_s:g} m/s driving, "
        f"{fraction * vehicle.air.max_horizontal_speed_m_s:g} m/s flying)"
    )
    print(
        f"{requests} requests per route, {settings.planner.candidate_count} candidates each, "
        f"{speeds}\n"
    )
    print(
        "| route | drive/fly m | request p50 ms | p95 ms | max ms | CPU p95 ms | candidates/s | "
        "feasible "
        "| winner cost | baseline cost | winner/baseline | ground max/mean m/s "
        "| air max/mean m/s | goal miss m | check poses/s | FCL poses/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for label, world, start, goal in routes(arguments.quick):
        indices = indices_for(world, start, goal, vehicle, fraction)
        model = generator.world_model(world)
        generator.generate(indices, model)  # warm: solvers of this size, caches
        times, cpu_times, counts, feasible, costs = [], [], 0, [], []
        outcome = None
        for _ in range(requests):
            started = time.perf_counter()
            started_cpu = time.process_time()
            outcome = generator.generate(indices, model)
            times.append(time.perf_counter() - started)
            cpu_times.append(time.process_time() - started_cpu)
            counts += len(outcome.result.candidates)
            feasible.append(sum(s.verdict == "feasible" for s in outcome.result.candidates))
            winner_costs = [
                s.cost
                for s in outcome.result.candidates
                if s.verdict == "feasible" and s.cost is not None
            ]
            if winner_costs:
                costs.append(min(winner_costs))
        baseline = baseline_candidate(indices, model.context)
        baseline_cost = weighted_cost(cost_terms(baseline, model.context), settings)
        assert outcome is not None
        winner = outcome.winner
        checked, plain = collision_rates(model, winner, 20) if winner else (0, 0)
        speeds = cruise_speeds(winner) if winner else "- | -"
        # From the goal trajectory was given: the last point of the motion indices.
        target = np.asarray(indices.segments[-1].points_m[-1])
        miss = f"{np.linalg.norm(winner.position_m[-1] - target):.2f}" if winner else "-"
        milliseconds = np.array(times) * 1000.0
        drive = sum(s.length_m for s in indices.segments if s.mode == "drive")
        fly = sum(s.length_m for s in indices.segments if s.mode == "fly")
        winner_cost = float(np.median(costs)) if costs else float("nan")
        print(
            f"| {label} | {drive:.0f}/{fly:.0f} | {np.percentile(milliseconds, 50):.0f} | "
            f"{np.percentile(milliseconds, 95):.0f} | {milliseconds.max():.0f} | "
            f"{np.percentile(np.array(cpu_times) * 1000.0, 95):.0f} | "
            f"{counts / sum(times):.0f} | {np.median(feasible):.0f}/"
            f"{settings.planner.candidate_count} | {winner_cost:.1f} | {baseline_cost:.1f} | "
            f"{winner_cost / baseline_cost:.2f} | {speeds} | {miss} | "
            f"{checked / 1000:.0f}k | {plain / 1000:.0f}k |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
