"""Benchmark of perception's fused state estimate against the raw GPS it starts from.

The simulator's physics and sensors (``services/sim``, default errors) drive and fly the
scripted manoeuvre of ``tests/estimator_scenario.py`` (30 s of S-bends at 6 m/s past a
building, a stop, a 4 m take-off, a 20 s circle, a descent): 70 s, once per sensor seed, all
in one process. Per seed: the fused position's 3D RMS error against the truth (after the
first 5 s), the raw GPS fixes' 3D RMS error (the baseline, measured in the same run), their
ratio, and the shares of steps whose NEES (position, velocity, and the whole published
9-dimensional state) are inside their two-sided 95 % chi-square bounds; then the pooled
figures and the estimator's CPU time per simulated second, with the machine it ran on.

    .venv/bin/python bench/estimator.py     # also: --seeds N (default 20)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from machine import describe_machine  # noqa: E402

from services.sim.sensors import SensorSettings  # noqa: E402
from tests.estimator_scenario import run  # noqa: E402

DURATION_S = 70.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    arguments = parser.parse_args()
    print("machine: " + describe_machine(["numpy", "scipy", "filterpy"]))
    print(
        "| seed | fused RMS (m) | raw GPS RMS (m) | GPS / fused "
        "| NEES inside 95 % bounds: position | velocity | state (9) |"
    )
    print("|---|---|---|---|---|---|---|")
    fused, raw, inside, velocity_inside, state_inside, cpu_s = [], [], [], [], [], 0.0
    for seed in range(1, arguments.seeds + 1):
        result = run(DURATION_S, sensors=SensorSettings(seed=seed))
        fused.append(result.position_rms_m(start_s=5.0))
        raw.append(result.gps_rms_m())
        inside.append(result.nees_inside_share(start_s=5.0))
        velocity_inside.append(result.nees_inside_share(start_s=5.0, of="velocity"))
        state_inside.append(result.nees_inside_share(start_s=5.0, of="state"))
        cpu_s += result.estimator_cpu_s
        print(
            f"| {seed} | {fused[-1]:.3f} | {raw[-1]:.3f} | {raw[-1] / fused[-1]:.1f} "
            f"| {100 * inside[-1]:.1f} % | {100 * velocity_inside[-1]:.1f} % "
            f"| {100 * state_inside[-1]:.1f} % |"
        )
    fused_rms = float(np.sqrt(np.mean(np.square(fused))))
    raw_rms = float(np.sqrt(np.mean(np.square(raw))))
    print(
        f"| all | {fused_rms:.3f} | {raw_rms:.3f} | {raw_rms / fused_rms:.1f} "
        f"| {100 * float(np.mean(inside)):.1f} % | {100 * float(np.mean(velocity_inside)):.1f} % "
        f"| {100 * float(np.mean(state_inside)):.1f} % |"
    )
    per_second_ms = 1000.0 * cpu_s / (DURATION_S * arguments.seeds)
    print(
        f"estimator CPU: {per_second_ms:.1f} ms per simulated second "
        f"({per_second_ms / 10:.1f} % of one core at real time; 200 Hz IMU, 10 Hz GPS, "
        f"50 Hz magnetometer and wheels, 20 Hz barometer, 50 Hz output)"
    )


if __name__ == "__main__":
    main()
