"""Benchmark: perception's estimate in the air with and without the flight controller's own.

The scripted drive and flight of ``tests/estimator_scenario.py`` (70 s; the flight from 40 s:
a 4 m take-off, a 20 s circle, a descent), once per sensor seed with the flight
controller's estimate fused (``is_flight_controller_estimate_fused``, the default) and once
without, on the same draws. Per seed, over the steps in the air: the fused position's 3D RMS
error against the truth, and the shares of steps whose position and velocity NEES lie inside
their two-sided 95 % chi-square bounds; then the pooled figures.

    .venv/bin/python bench/flight_estimate.py     # also: --seeds N (default 10)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from machine import describe_machine  # noqa: E402

from services.perception.config import EstimatorSettings  # noqa: E402
from services.sim.sensors import SensorSettings  # noqa: E402
from tests.estimator_scenario import run  # noqa: E402

DURATION_S = 70.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    arguments = parser.parse_args()
    print("machine: " + describe_machine(["numpy", "scipy", "filterpy"]))
    print(
        "| seed | air RMS without (m) | with (m) | position NEES inside: without | with "
        "| velocity NEES inside: without | with |"
    )
    print("|---|---|---|---|---|---|---|")
    rms: dict[bool, list[float]] = {False: [], True: []}
    position: dict[bool, list[float]] = {False: [], True: []}
    velocity: dict[bool, list[float]] = {False: [], True: []}
    for seed in range(1, arguments.seeds + 1):
        for is_fused in (False, True):
            result = run(
                DURATION_S,
                sensors=SensorSettings(seed=seed),
                settings=EstimatorSettings(is_flight_controller_estimate_fused=is_fused),
            )
            rms[is_fused].append(result.position_rms_m(start_s=5.0, is_air_only=True))
            position[is_fused].append(result.nees_inside_share(5.0, "position", True))
            velocity[is_fused].append(result.nees_inside_share(5.0, "velocity", True))
        print(
            f"| {seed} | {rms[False][-1]:.3f} | {rms[True][-1]:.3f} "
            f"| {100 * position[False][-1]:.1f} % | {100 * position[True][-1]:.1f} % "
            f"| {100 * velocity[False][-1]:.1f} % | {100 * velocity[True][-1]:.1f} % |",
            flush=True,
        )

    def pooled_rms(is_fused: bool) -> float:
        return float(np.sqrt(np.mean(np.square(rms[is_fused]))))

    def share(values: dict[bool, list[float]], is_fused: bool) -> str:
        return f"{100 * float(np.mean(values[is_fused])):.1f} %"

    print(
        f"| all | {pooled_rms(False):.3f} | {pooled_rms(True):.3f} "
        f"| {share(position, False)} | {share(position, True)} "
        f"| {share(velocity, False)} | {share(velocity, True)} |"
    )


if __name__ == "__main__":
    main()
