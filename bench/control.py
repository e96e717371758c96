"""Benchmark of ground tracking: the LTV-MPC against pure pursuit on the standard route.

Both controllers run in the same process, through the same execution code as the service
(``services.control.execution``), at 50 Hz, for the vehicle of ``deploy/vehicle.toml``, on
the same plant: the kinematic bicycle with actuator lag of ``services.control.plant``,
deliberately *not* equal to the MPC's model (steering lag 0.2 s instead of the description's
0.15 s, speed lag 0.5 s instead of 0.4 s) and with the command applied one control cycle late
(bus and CAN latency). Prints per controller: MPC
solve time p50/p95/max (wall clock, the whole solve: linearisation, QP update, OSQP) and
its p95 in CPU time (without the time the process was preempted), the
whole control step p50/p95, RMS and max cross-track error, distance to the goal at the end,
and the time to finish, with the machine it ran on.

    .venv/bin/python bench/control.py     # also: --laps N (repeat the route N times),
                                          # --max-speed V (the route's cruise, m/s)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402
from machine import describe_machine  # noqa: E402

from runtime.config import load_vehicle  # noqa: E402
from schemas.vehicle_description import VehicleDescription  # noqa: E402
from services.control.config import ControlConfig  # noqa: E402
from services.control.execution import Executor  # noqa: E402
from services.control.plant import STANDARD_ROUTE, BicyclePlant, route_trajectory  # noqa: E402
from services.control.transitions import TransitionInputs  # noqa: E402

PERIOD_S = 0.02
PLANT_SPEED_LAG_S = 0.5
PLANT_STEERING_LAG_S = 0.2
"""The bench plant's lags (s): deliberately not the MPC model's (0.4 s, 0.15 s)."""


def run(
    vehicle: VehicleDescription, controller: str, laps: int, max_speed_m_s: float
) -> dict[str, float]:
    """Drive the standard route ``laps`` times with ``controller``; the numbers."""
    config = msgspec.structs.replace(ControlConfig(), ground_controller=controller)
    executor = Executor(config, vehicle)
    trajectory = route_trajectory(
        STANDARD_ROUTE * laps,
        max_speed_m_s=max_speed_m_s,
        max_lateral_acceleration_m_s2=vehicle.ground.max_lateral_acceleration_m_s2,
    )
    executor.set_trajectory(trajectory)
    plant = BicyclePlant.of(
        vehicle,
        speed_time_constant_s=PLANT_SPEED_LAG_S,
        steering_time_constant_s=PLANT_STEERING_LAG_S,
    )
    pending = (0.0, 0.0)
    errors: list[float] = []
    solve_times: list[float] = []
    solve_cpu_times: list[float] = []
    step_times: list[float] = []
    now_s = 0.0
    for cycle in range(int(trajectory.samples[-1].t_s * 3 / PERIOD_S)):
        now_s = cycle * PERIOD_S
        state = plant.vehicle_state(now_s)
        started = time.perf_counter()
        output = executor.step(now_s, state, TransitionInputs(state.position_m, state.velocity_m_s))
        step_times.append(time.perf_counter() - started)
        if output.phase == "finished" or output.ground is None:
            break
        if output.tracking_error_m is not None:
            errors.append(output.tracking_error_m)
        if output.solve_time_s is not None and output.solve_cpu_time_s is not None:
            solve_times.append(output.solve_time_s)
            solve_cpu_times.append(output.solve_cpu_time_s)
        plant.step(*pending, PERIOD_S)  # the previous cycle's command: one cycle of latency
        pending = (output.ground.target_speed_m_s, output.ground.steering_angle_rad)
    goal = trajectory.samples[-1].position_m
    solve_ms = np.array(solve_times) * 1e3 if solve_times else np.array([math.nan])
    solve_cpu_ms = np.array(solve_cpu_times) * 1e3 if solve_cpu_times else np.array([math.nan])
    return {
        "cycles": float(len(step_times)),
        "solve_p50_ms": float(np.percentile(solve_ms, 50)),
        "solve_p95_ms": float(np.percentile(solve_ms, 95)),
        "solve_max_ms": float(np.max(solve_ms)),
        "solve_cpu_p95_ms": float(np.percentile(solve_cpu_ms, 95)),
        "step_p50_ms": float(np.percentile(step_times, 50) * 1e3),
        "step_p95_ms": float(np.percentile(step_times, 95) * 1e3),
        "rms_m": float(np.sqrt(np.mean(np.square(errors)))),
        "max_m": float(np.max(errors)),
        "goal_m": math.hypot(plant.x_m - goal[0], plant.y_m - goal[1]),
        "finished_s": now_s if output.phase == "finished" else math.inf,
        "planned_s": trajectory.samples[-1].t_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laps", type=int, default=3, help="repeat the route this many times")
    parser.add_argument(
        "--max-speed", type=float, default=9.0, help="the route's cruise speed (m/s)"
    )
    arguments = parser.parse_args()
    vehicle = load_vehicle()
    print("machine: " + describe_machine(["numpy", "casadi", "osqp"]))
    length = sum(length for length, _ in STANDARD_ROUTE) * arguments.laps
    limits = vehicle.ground
    print(
        f"route: standard route x{arguments.laps} ({length:.0f} m; straights, R 15/10/8 m "
        f"turns, S-bend) at up to {arguments.max_speed} m/s and "
        f"{limits.max_lateral_acceleration_m_s2} m/s² lateral, vehicle {vehicle.name} "
        f"(wheelbase {vehicle.body.wheelbase_m} m, steering ±{limits.max_steering_rad} rad), "
        f"50 Hz, plant lags {PLANT_SPEED_LAG_S}/{PLANT_STEERING_LAG_S} s vs "
        f"model {limits.motor_time_constant_s}/{limits.steering_time_constant_s} s, "
        "1 cycle latency"
    )
    header = (
        "| controller | cycles | solve p50 ms | solve p95 ms | solve max ms | solve CPU p95 ms "
        "| step p50 ms "
        "| step p95 ms | cross-track RMS m | cross-track max m | goal error m | finished s "
        "(planned) |"
    )
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for controller in ("mpc", "pure_pursuit"):
        r = run(vehicle, controller, arguments.laps, arguments.max_speed)
        print(
            f"| {controller} | {r['cycles']:.0f} | {solve(r['solve_p50_ms'])} | "
            f"{solve(r['solve_p95_ms'])} | {solve(r['solve_max_ms'])} | "
            f"{solve(r['solve_cpu_p95_ms'])} | "
            f"{r['step_p50_ms']:.2f} | "
            f"{r['step_p95_ms']:.2f} | {r['rms_m']:.3f} | {r['max_m']:.3f} | {r['goal_m']:.2f} | "
            f"{r['finished_s']:.1f} ({r['planned_s']:.1f}) |"
        )


def solve(milliseconds: float) -> str:
    """A solve time for the table; "—" for a controller that solves nothing (pure pursuit)."""
    return "—" if math.isnan(milliseconds) else f"{milliseconds:.2f}"


if __name__ == "__main__":
    main()
