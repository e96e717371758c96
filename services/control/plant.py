"""A kinematic bicycle with actuator lag, and the standard route: for the bench and tests.

Not the simulator (``services/sim`` has its own physics): a small, independent plant to
close the loop around the ground controllers without the bus. Speed follows the target
through a first-order lag with acceleration and deceleration limits, steering follows its
command through a first-order lag with a rate limit; the bicycle is integrated with small
Euler steps. ``BicyclePlant.of`` builds it from the vehicle description, with lags that may
differ from it on purpose (the MPC's model is the description's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landlib.frames import wrap_angle
from schemas.planning import Trajectory, TrajectorySample
from schemas.vehicle import VehicleState
from schemas.vehicle_description import VehicleDescription


@dataclass
class BicyclePlant:
    """State ``x_m, y_m, yaw_rad, speed_m_s, steering_rad``; ``step`` advances it."""

    wheelbase_m: float
    speed_time_constant_s: float
    steering_time_constant_s: float
    max_acceleration_m_s2: float
    max_deceleration_m_s2: float
    max_steering_rad: float
    max_steering_rate_rad_s: float
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0
    steering_rad: float = 0.0

    @classmethod
    def of(
        cls,
        vehicle: VehicleDescription,
        speed_time_constant_s: float | None = None,
        steering_time_constant_s: float | None = None,
        y_m: float = 0.0,
    ) -> BicyclePlant:
        """The plant of ``vehicle`` at (0, ``y_m``) heading east; a lag given here (s)
        replaces the description's, so the plant differs from the MPC's model."""
        ground = vehicle.ground
        return cls(
            wheelbase_m=vehicle.body.wheelbase_m,
            speed_time_constant_s=speed_time_constant_s or ground.motor_time_constant_s,
            steering_time_constant_s=steering_time_constant_s or ground.steering_time_constant_s,
            max_acceleration_m_s2=ground.max_acceleration_m_s2,
            max_deceleration_m_s2=ground.max_deceleration_m_s2,
            max_steering_rad=ground.max_steering_rad,
            max_steering_rate_rad_s=ground.max_steering_rate_rad_s,
            y_m=y_m,
        )

    @property
    def state(self) -> np.ndarray:
        """``[x, y, yaw, speed, steering]``."""
        return np.array([self.x_m, self.y_m, self.yaw_rad, self.speed_m_s, self.steering_rad])

    def vehicle_state(self, now_s: float) -> VehicleState:
        """The plant as the ``VehicleState`` control receives at ``now_s`` (s): on the ground."""
        return VehicleState(
            stamp_s=now_s,
            position_m=(self.x_m, self.y_m, 0.0),
            velocity_m_s=(
                self.speed_m_s * math.cos(self.yaw_rad),
                self.speed_m_s * math.sin(self.yaw_rad),
                0.0,
            ),
            yaw_rad=wrap_angle(self.yaw_rad),
            steering_angle_rad=self.steering_rad,
            mode="drive",
            is_airborne=False,
        )

    def step(
        self, target_speed_m_s: float, steering_command_rad: float, dt_s: float, substeps: int = 4
    ) -> None:
        """Hold the commands for ``dt_s`` (s)."""
        h = dt_s / substeps
        for _ in range(substeps):
            acceleration = (target_speed_m_s - self.speed_m_s) / self.speed_time_constant_s
            acceleration = float(
                np.clip(acceleration, -self.max_deceleration_m_s2, self.max_acceleration_m_s2)
            )
            target = float(
                np.clip(steering_command_rad, -self.max_steering_rad, self.max_steering_rad)
            )
            rate = (target - self.steering_rad) / self.steering_time_constant_s
            rate = float(np.clip(rate, -self.max_steering_rate_rad_s, self.max_steering_rate_rad_s))
            self.x_m += self.speed_m_s * np.cos(self.yaw_rad) * h
            self.y_m += self.speed_m_s * np.sin(self.yaw_rad) * h
            self.yaw_rad += self.speed_m_s * np.tan(self.steering_rad) / self.wheelbase_m * h
            self.speed_m_s += acceleration * h
            self.steering_rad += rate * h


STANDARD_ROUTE = (
    (25.0, 0.0),
    (15.0 * math.pi / 2, 1 / 15.0),
    (20.0, 0.0),
    (10.0 * math.pi / 3, -1 / 10.0),
    (10.0 * math.pi / 3, 1 / 10.0),
    (15.0, 0.0),
    (8.0 * math.pi / 2, -1 / 8.0),
    (15.0, 0.0),
)
"""The standard ground route: (length m, curvature 1/m) pieces — straights, a 90° left
turn (R 15 m), an S-bend (R 10 m, 60° each way), a 90° right turn (R 8 m)."""


def route_trajectory(
    pieces: tuple[tuple[float, float], ...] = STANDARD_ROUTE,
    max_speed_m_s: float = 6.0,
    max_lateral_acceleration_m_s2: float = 2.0,
    max_acceleration_m_s2: float = 1.5,
    sample_period_s: float = 0.1,
    plan_id: str = "standard_route",
) -> Trajectory:
    """A drive trajectory along ``pieces`` from (0, 0) heading east, from rest to rest:
    speed capped by the lateral acceleration in curves and by the acceleration limit."""
    step_m = 0.05
    curvatures = np.concatenate(
        [np.full(max(1, round(length / step_m)), curvature) for length, curvature in pieces]
    )
    yaws = np.concatenate([[0.0], np.cumsum(curvatures * step_m)])
    xs = np.concatenate([[0.0], np.cumsum(np.cos(yaws[:-1]) * step_m)])
    ys = np.concatenate([[0.0], np.cumsum(np.sin(yaws[:-1]) * step_m)])
    curvature_at = np.concatenate([curvatures, curvatures[-1:]])
    speeds = np.minimum(
        max_speed_m_s,
        np.sqrt(max_lateral_acceleration_m_s2 / np.maximum(np.abs(curvature_at), 1e-9)),
    )
    speeds[0] = speeds[-1] = 0.0
    for index in range(1, len(speeds)):  # accelerate forwards, brake backwards
        speeds[index] = min(
            speeds[index], math.sqrt(speeds[index - 1] ** 2 + 2 * max_acceleration_m_s2 * step_m)
        )
    for index in range(len(speeds) - 2, -1, -1):
        speeds[index] = min(
            speeds[index], math.sqrt(speeds[index + 1] ** 2 + 2 * max_acceleration_m_s2 * step_m)
        )
    mean_speeds = np.maximum((speeds[1:] + speeds[:-1]) / 2, 1e-3)
    times = np.concatenate([[0.0], np.cumsum(step_m / mean_speeds)])
    sample_times = np.arange(0.0, times[-1], sample_period_s)
    sample_times = np.append(sample_times, times[-1])
    samples = []
    for t_s in sample_times:
        x, y = float(np.interp(t_s, times, xs)), float(np.interp(t_s, times, ys))
        yaw, speed = float(np.interp(t_s, times, yaws)), float(np.interp(t_s, times, speeds))
        samples.append(
            TrajectorySample(
                t_s=float(t_s),
                position_m=(x, y, 0.0),
                velocity_m_s=(speed * math.cos(yaw), speed * math.sin(yaw), 0.0),
                yaw_rad=yaw,
                mode="drive",
            )
        )
    return Trajectory(plan_id=plan_id, samples=samples, stamp_s=0.0)
