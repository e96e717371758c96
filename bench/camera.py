"""Benchmark of the simulator's camera picture (``services/sim/camera_view.py``): the culled
render against, as the baseline measured in the same run, the same picture with every obstacle
cast over every pixel (``is_culled = False``, which the tests check gives the same pixels).

Poses: the river demo's bank and flight, and the city demo's streets (on the ground at the
start, along the route to the river, and flying over it at 5 m); the default 320 x 240
picture. Prints the median CPU time per picture (process time, so that other work on the
machine counts less) for each, the ratio, the share of a core at the default 4 Hz, and the
machine.

    .venv/bin/python bench/camera.py     # also: --repeats N (default 20)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402
from machine import describe_machine  # noqa: E402

from schemas.world import World, decode_world  # noqa: E402
from services.sim.camera_view import CameraViewSettings, render  # noqa: E402

POSES: dict[str, list[tuple[str, tuple[float, float, float], float]]] = {
    "river": [
        ("start, heading east", (20.0, 60.0, 0.0), 0.0),
        ("bank, heading east", (93.0, 60.0, 0.0), 0.0),
        ("over the river at 5 m", (105.0, 60.0, 5.0), 0.0),
    ],
    "city": [
        ("start, heading east", (105.5, 55.5, 0.0), 0.0),
        ("street, heading north", (105.5, 80.0, 0.0), 1.5708),
        ("bank, heading east", (227.5, 105.5, 0.0), 0.0),
        ("over the river at 5 m", (245.0, 105.5, 5.0), 0.0),
        ("east street, heading east", (300.0, 105.5, 0.0), 0.0),
    ],
}


def median_cpu_ms(
    world: World,
    settings: CameraViewSettings,
    pose: tuple[float, float, float],
    yaw_rad: float,
    repeats: int,
) -> float:
    """Median process time (ms) of ``repeats`` renders."""
    times = []
    for _ in range(repeats):
        start = time.process_time()
        render(world, settings, pose, yaw_rad)
        times.append(time.process_time() - start)
    return 1000.0 * statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    arguments = parser.parse_args()
    culled = CameraViewSettings()
    baseline = msgspec.structs.replace(culled, is_culled=False)
    print(describe_machine(["numpy"]))
    print(f"picture {culled.width_px} x {culled.height_px}, {culled.rate_hz:g} Hz")
    print()
    print(
        "| world | pose | culled (ms) | every obstacle, every pixel (baseline, ms) | ratio |"
        " core at the rate |"
    )
    print("|---|---|---|---|---|---|")
    for name, poses in POSES.items():
        world = decode_world((ROOT / "worlds" / f"{name}.json").read_bytes())
        for label, position, yaw in poses:
            ours = median_cpu_ms(world, culled, position, yaw, arguments.repeats)
            theirs = median_cpu_ms(world, baseline, position, yaw, arguments.repeats)
            share = ours * culled.rate_hz / 10.0
            print(
                f"| {name} ({len(world.obstacles)} obstacles) | {label} | {ours:.1f} | "
                f"{theirs:.1f} | {theirs / ours:.2f} | {share:.1f} % |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
