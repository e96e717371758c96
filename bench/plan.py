"""Benchmark of the plan query: the hybrid search of the patent against the baselines.

Runs every planner (hybrid, ground-only 2D A*, flight-only 3D A*, energy-optimal joint
search) for the vehicle description (``deploy/vehicle.toml``, or ``--vehicle``) on the shipped
worlds (``worlds/*.json``) and on generated city worlds of growing size, with the same
start/goal pairs (fixed seed), and prints per world and planner: solved pairs, p50/p95
planning time, median expansions, energy relative to the energy-optimal plan (p50/p95, both
plans' energies from ``landlib.energy``), median length, median take-offs, the speed-up of
the median time over the energy-optimal search, and the process's peak RSS after that
planner ran (planners run in table order, so the hybrid row is the memory the hybrid search
needs). All planners of a world share one search space (the arrays are allocated once per
grid).

    .venv/bin/python bench/plan.py            # full run (minutes)
    .venv/bin/python bench/plan.py --quick    # small worlds, few pairs
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from machine import describe_machine  # noqa: E402

from landlib.world import Grid  # noqa: E402
from runtime.config import load_vehicle  # noqa: E402
from schemas.planning import PlanRequest, PlanResult  # noqa: E402
from schemas.vehicle_description import VehicleDescription  # noqa: E402
from schemas.world import Box, World, decode_world  # noqa: E402
from services.decision.baselines import PLANNERS  # noqa: E402
from services.decision.config import DecisionConfig, with_overrides  # noqa: E402
from services.decision.planner import GridPlanner, HybridPlanner, PlanError, grid_for  # noqa: E402
from services.decision.search import SearchSpace  # noqa: E402

SEED = 20231
ORDER: list[type[GridPlanner]] = [HybridPlanner, *PLANNERS.values()]


def city_world(side: int, height: int, seed: int) -> World:
    """A city of ``side`` x ``side`` x ``height`` 1 m cells: blocks of buildings between
    streets, parks, a river across the map without bridges (a no-drive band), and a no-fly
    zone; deterministic for a seed."""
    generator = np.random.default_rng(seed)
    block, street = 32, 8
    obstacles: list[Box] = []
    river_at = int(side * generator.uniform(0.4, 0.6))
    river_width = max(6, side // 40)
    for x0 in range(street, side - block, block + street):
        for y0 in range(street, side - block, block + street):
            if abs(x0 + block / 2 - river_at) < block or generator.random() < 0.15:
                continue  # river banks and parks stay open
            parts = int(generator.integers(1, 4))
            widths = np.diff(np.sort(np.concatenate(
                [[0, block], generator.choice(np.arange(8, block - 8), parts - 1, replace=False)]
            )))
            x = x0
            for width in widths:
                top = float(generator.integers(6, max(7, height - 6)))
                obstacles.append(Box(min_m=(float(x), float(y0), 0.0),
                                     max_m=(float(x + width - 2), float(y0 + block), top)))
                x += int(width)
    no_drive = [Box(min_m=(float(river_at), 0.0, 0.0),
                    max_m=(float(river_at + river_width), float(side), 0.0))]
    zone = side // 8
    no_fly = [Box(min_m=(float(side - zone), float(side - zone), 0.0),
                  max_m=(float(side), float(side), float(height)))]
    return World(name=f"city{side}", size_m=(float(side), float(side), float(height)),
                 resolution_m=1.0, obstacles=obstacles, no_drive=no_drive, no_fly=no_fly)


def pairs(grid: Grid, count: int, seed: int) -> list[tuple[tuple[float, float, float], ...]]:
    """``count`` start/goal pairs on drivable ground at least a quarter of the map apart."""
    generator = np.random.default_rng(seed)
    ground = np.argwhere(grid.drivable)
    span = max(grid.shape[0], grid.shape[1]) * grid.resolution_m
    found: list[tuple[tuple[float, float, float], ...]] = []
    while len(found) < count:
        first, second = ground[generator.integers(0, len(ground), 2)]
        start = grid.node_position_m((int(first[0]), int(first[1]), 0))
        goal = grid.node_position_m((int(second[0]), int(second[1]), 0))
        if np.hypot(start[0] - goal[0], start[1] - goal[1]) >= span / 4:
            found.append((start, goal))
    return found


def run_world(name: str, world: World, count: int, config: DecisionConfig,
              baseline_config: DecisionConfig, vehicle: VehicleDescription) -> list[str]:
    """Plan every pair with every planner; the table rows of this world."""
    grid = grid_for(world, config, vehicle)
    space = SearchSpace(grid)
    trips = pairs(grid, count, SEED)
    results: dict[str, list[PlanResult | None]] = {}
    memory_mb: dict[str, float] = {}
    for planner_type in ORDER:
        planner = planner_type(grid, config if planner_type is HybridPlanner
                               else baseline_config, vehicle, space)
        outcomes: list[PlanResult | None] = []
        for start, goal in trips:
            try:
                outcomes.append(planner.plan(PlanRequest(start_m=start, goal_m=goal)))
            except PlanError:
                outcomes.append(None)
        results[planner_type.name] = outcomes
        memory_mb[planner_type.name] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    optimum = results["energy_optimal"]
    optimal_times = [r.planning_time_s * 1000.0 for r in optimum
                     if r is not None and r.status == "ok"]
    rows = []
    shape = "x".join(str(value) for value in grid.shape)
    for planner_name, outcomes in results.items():
        solved = [r for r in outcomes if r is not None and r.status == "ok"]
        budget = sum(1 for r in outcomes if r is not None and r.status == "budget")
        times = np.array([r.planning_time_s for r in solved]) * 1000.0
        ratios = [r.energy_j / o.energy_j for r, o in zip(outcomes, optimum, strict=True)
                  if r is not None and o is not None and r.status == o.status == "ok"
                  and o.energy_j > 0]
        speedup = (np.median(optimal_times) / np.median(times)
                   if len(times) and optimal_times else float("nan"))
        flights = [float(len(r.takeoff_points_m)) for r in solved]

        def percentile(values: list[float] | np.ndarray, q: float) -> str:
            return f"{np.percentile(values, q):.2f}" if len(values) else "-"

        rows.append(
            f"| {name} {shape} | {planner_name} | {len(solved)}/{len(outcomes)}"
            f"{f' ({budget} budget)' if budget else ''} | {percentile(times, 50)} | "
            f"{percentile(times, 95)} | "
            f"{int(np.median([r.expanded_nodes for r in solved])) if solved else '-'} | "
            f"{percentile(ratios, 50)} | {percentile(ratios, 95)} | "
            f"{percentile([r.length_m.drive_m + r.length_m.fly_m for r in solved], 50)} | "
            f"{percentile(flights, 50)} | {speedup:.1f}x | {memory_mb[planner_name]:.0f} |"
        )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small worlds and 8 pairs")
    parser.add_argument("--pairs", type=int, help="start/goal pairs per world (default 20)")
    parser.add_argument("--vehicle", help="vehicle description TOML (default deploy/vehicle.toml)")
    arguments = parser.parse_args()
    vehicle = load_vehicle(arguments.vehicle)
    count = arguments.pairs or (8 if arguments.quick else 20)
    config = DecisionConfig()
    # Baselines get room to finish: their searches are the reference, not the product.
    baseline_config = with_overrides(config, {"search.time_budget_s": 120.0,
                                              "search.node_budget": 1_500_000_000})
    sizes = [(128, 32), (256, 48)] if arguments.quick else [
        (128, 32), (256, 48), (512, 64), (1024, 64)]
    print("machine: " + describe_machine(["numba", "numpy"]))
    print(f"seed {SEED}, {count} pairs per world; times are the plan query alone (warm JIT, "
          "grid rasterised beforehand)\n")
    print("| world | planner | solved | p50 ms | p95 ms | p50 expanded | energy/opt p50 | "
          "energy/opt p95 | p50 length m | p50 take-offs | speed-up vs opt | peak RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    worlds: list[tuple[str, World]] = []
    for path in sorted((ROOT / "worlds").glob("*.json")):
        worlds.append((f"worlds/{path.stem}", decode_world(path.read_bytes())))
    for side, height in sizes:
        worlds.append((f"city{side}", city_world(side, height, SEED + side)))
    for name, world in worlds:
        began = time.perf_counter()
        for row in run_world(name, world, count, config, baseline_config, vehicle):
            print(row, flush=True)
        print(f"<!-- {name}: {time.perf_counter() - began:.1f} s -->", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
