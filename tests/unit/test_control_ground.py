"""Ground tracking in closed loop on the kinematic-bicycle plant; the MPC's QP and limits."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from schemas.planning import Trajectory, TrajectorySample
from services.control.config import ControlConfig, GroundMpcSettings
from services.control.execution import Executor
from services.control.ground_mpc import GroundMpc
from services.control.plant import STANDARD_ROUTE, BicyclePlant, route_trajectory
from services.control.reference import TrajectoryReference, ground_preview
from services.control.transitions import TransitionInputs
from tests.vehicle_support import VEHICLE

FAST_ROUTE = ((100.0, 0.0), (15.0 * math.pi / 2, 1 / 15.0), (60.0, 0.0))
"""A 100 m straight, a 90° left turn (R 15 m) and 60 m: room to reach 9 m/s and brake."""


def drive(
    controller: str,
    start_offset_m: float = 0.0,
    max_speed_m_s: float = 6.0,
    pieces: tuple[tuple[float, float], ...] = STANDARD_ROUTE,
    max_acceleration_m_s2: float = 1.5,
) -> dict[str, float]:
    """Follow ``pieces`` at 50 Hz on the vehicle's plant; errors, goal distance, the top
    speed and the worst limit use."""
    config = msgspec.structs.replace(ControlConfig(), ground_controller=controller)
    executor = Executor(config, VEHICLE)
    trajectory = route_trajectory(
        pieces,
        max_speed_m_s=max_speed_m_s,
        max_lateral_acceleration_m_s2=VEHICLE.ground.max_lateral_acceleration_m_s2,
        max_acceleration_m_s2=max_acceleration_m_s2,
    )
    executor.set_trajectory(trajectory)
    plant = BicyclePlant.of(VEHICLE, y_m=start_offset_m)
    limits = VEHICLE.ground
    errors, steering_over, speed_over, top_speed = [], 0.0, 0.0, 0.0
    now_s, period_s = 0.0, 0.02
    for cycle in range(4000):
        now_s = cycle * period_s
        state = plant.vehicle_state(now_s)
        output = executor.step(now_s, state, TransitionInputs(state.position_m, state.velocity_m_s))
        if output.phase == "finished":
            break
        assert output.ground is not None and output.phase == "ground"
        if output.tracking_error_m is not None:
            errors.append(output.tracking_error_m)
        command = output.ground
        steering_over = max(
            steering_over, abs(command.steering_angle_rad) - limits.max_steering_rad
        )
        speed_over = max(speed_over, command.target_speed_m_s - limits.max_speed_m_s)
        plant.step(command.target_speed_m_s, command.steering_angle_rad, period_s)
        top_speed = max(top_speed, plant.speed_m_s)
    goal = trajectory.samples[-1].position_m
    return {
        "finished_s": now_s if output.phase == "finished" else math.inf,
        "rms_m": float(np.sqrt(np.mean(np.square(errors)))),
        "goal_m": math.hypot(plant.x_m - goal[0], plant.y_m - goal[1]),
        "steering_over_rad": steering_over,
        "speed_over_m_s": speed_over,
        "top_speed_m_s": top_speed,
        "planned_s": trajectory.samples[-1].t_s,
    }


def test_mpc_tracks_the_standard_route_better_than_pure_pursuit() -> None:
    mpc, pursuit = drive("mpc"), drive("pure_pursuit")
    assert mpc["finished_s"] < 40.0 and pursuit["finished_s"] < 40.0
    assert mpc["rms_m"] < 0.1
    assert mpc["rms_m"] < pursuit["rms_m"]
    assert mpc["goal_m"] < 0.5
    assert mpc["steering_over_rad"] <= 1e-9 and mpc["speed_over_m_s"] <= 1e-9


def test_mpc_tracks_the_standard_route_at_the_fast_trajectories_speed() -> None:
    # Trajectory cruises at up to 9 m/s on the ground now (issue 9).
    result = drive("mpc", max_speed_m_s=9.0, pieces=FAST_ROUTE, max_acceleration_m_s2=2.0)
    assert result["top_speed_m_s"] > 8.8
    assert result["finished_s"] < result["planned_s"] + 2.0
    assert result["rms_m"] < 0.15
    assert result["goal_m"] < 0.5
    assert result["steering_over_rad"] <= 1e-9 and result["speed_over_m_s"] <= 1e-9


def test_mpc_recovers_from_a_lateral_offset() -> None:
    result = drive("mpc", start_offset_m=1.0)
    assert result["finished_s"] < 40.0 and result["goal_m"] < 0.5


def straight_preview(mpc: GroundMpc, speed_m_s: float) -> tuple[np.ndarray, object]:
    samples = [
        TrajectorySample(
            t_s=float(t),
            position_m=(speed_m_s * t, 0.0, 0.0),
            velocity_m_s=(speed_m_s, 0.0, 0.0),
            yaw_rad=0.0,
            mode="drive",
        )
        for t in np.arange(0.0, 10.0, 0.1)
    ]
    reference = TrajectoryReference(Trajectory(plan_id="line", samples=samples, stamp_s=0.0))
    preview = ground_preview(
        reference, 0.0, 9.9, mpc.steps, 0.1, VEHICLE.body.wheelbase_m, 0.0, schedule_t_s=0.0
    )
    return np.array([0.0, 0.0, 0.0, 0.0, 0.0]), preview


def test_mpc_respects_acceleration_and_steering_rate_limits() -> None:
    limits = VEHICLE.ground
    mpc = GroundMpc(VEHICLE, GroundMpcSettings())
    measured, preview = straight_preview(mpc, 8.0)
    measured[1] = 3.0  # far to the left of the line: wants hard steering and full speed
    result = mpc.solve(measured, preview)  # type: ignore[arg-type]
    assert result.is_solved, result.status
    speed_step = limits.max_acceleration_m_s2 * limits.motor_time_constant_s
    steering_step = limits.max_steering_rate_rad_s * limits.steering_time_constant_s
    assert result.target_speed_m_s <= speed_step + 1e-3
    assert abs(result.steering_rad) <= steering_step + 1e-3
    assert result.steering_rad < 0.0  # towards the line
    predicted = result.predicted_states
    assert np.all(np.abs(predicted[:, 4]) <= limits.max_steering_rad + 1e-3)


def test_mpc_refuses_a_bad_state() -> None:
    mpc = GroundMpc(VEHICLE, GroundMpcSettings())
    measured, preview = straight_preview(mpc, 5.0)
    measured[0] = math.nan
    with pytest.raises(ValueError, match="finite"):
        mpc.solve(measured, preview)  # type: ignore[arg-type]


def test_mpc_solves_fast() -> None:
    mpc = GroundMpc(VEHICLE, GroundMpcSettings())
    measured, preview = straight_preview(mpc, 5.0)
    times = [mpc.solve(measured, preview).solve_time_s for _ in range(50)]  # type: ignore[arg-type]
    # The target is p95 <= 5 ms (bench/control.py); a loaded CI box gets some slack.
    assert float(np.percentile(times, 95)) < 0.02


def test_projection_is_monotone_and_segments_are_found() -> None:
    samples = [
        TrajectorySample(
            t_s=float(t),
            position_m=(float(t), 0.0, 0.0 if t < 5 else 1.0),
            velocity_m_s=(1.0, 0.0, 0.0),
            yaw_rad=0.0,
            mode="drive" if t < 5 else "fly",
        )
        for t in range(10)
    ]
    reference = TrajectoryReference(Trajectory(plan_id="p", samples=samples, stamp_s=2.0))
    assert [(s.mode, s.first, s.last) for s in reference.segments] == [
        ("drive", 0, 4),
        ("fly", 5, 9),
    ]
    projection = reference.project(np.array([2.5, 0.3, 0.0]), 0.0, 9.0, is_horizontal=True)
    assert projection.t_s == pytest.approx(2.5) and projection.distance_m == pytest.approx(0.3)
    # Never behind the window's start, even when the vehicle is.
    assert reference.project(np.array([1.0, 0.0, 0.0]), 3.0, 5.0).t_s >= 3.0
    with pytest.raises(ValueError, match="strictly increase"):
        TrajectoryReference(Trajectory(plan_id="p", samples=[samples[1], samples[0]], stamp_s=0.0))


def test_the_casadi_linearisation_matches_finite_differences() -> None:
    from services.control.casadi_model import BicycleModel

    model = BicycleModel(2.6, 0.3, 0.15, 0.1, horizon_steps=2)
    states = np.array([[0.0, 0.0, 0.1, 5.0, 0.1], [1.0, 2.0, 0.5, 3.0, -0.2]])
    controls = np.array([[5.0, 0.1], [2.0, 0.3]])
    a, b, offset = model.linearise(states, controls)
    for k in range(2):
        following = model.step(states[k], controls[k])
        step = 1e-6
        numeric_a = np.column_stack(
            [(model.step(states[k] + step * e, controls[k]) - following) / step for e in np.eye(5)]
        )
        numeric_b = np.column_stack(
            [(model.step(states[k], controls[k] + step * e) - following) / step for e in np.eye(2)]
        )
        assert np.allclose(a[k], numeric_a, atol=1e-5)
        assert np.allclose(b[k], numeric_b, atol=1e-5)
        assert np.allclose(a[k] @ states[k] + b[k] @ controls[k] + offset[k], following)
