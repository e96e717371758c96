"""The pure-pursuit baseline: steer onto the arc through a point one lookahead ahead.

Lookahead distance l = max(minimum_lookahead_m, lookahead_gain_s × speed); the goal point
is the first point of the path ahead of the vehicle's projection at least l away; the
steering angle is atan(2 L sin α / l) with α the goal's bearing from the heading. Speed is
the planned speed at the projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.vehicle_description import VehicleDescription
from services.control.config import PurePursuitSettings


@dataclass(frozen=True)
class PursuitCommand:
    """Target speed (m/s) and steering angle (rad)."""

    target_speed_m_s: float
    steering_rad: float


def pure_pursuit(
    state: np.ndarray,
    path_m: np.ndarray,
    planned_speed_m_s: float,
    vehicle: VehicleDescription,
    settings: PurePursuitSettings,
) -> PursuitCommand:
    """Steer ``state`` ``[x, y, yaw, speed, …]`` along ``path_m`` (k×2 or k×3, from the
    vehicle's projection onwards) within ``vehicle``'s steering and speed limits."""
    limits = vehicle.ground
    if len(path_m) == 0:
        raise ValueError("pure pursuit needs a path")
    x, y, yaw, speed = (float(value) for value in state[:4])
    lookahead = max(settings.minimum_lookahead_m, settings.lookahead_gain_s * abs(speed))
    offsets = path_m[:, :2] - np.array([x, y])
    distances = np.hypot(offsets[:, 0], offsets[:, 1])
    ahead = np.flatnonzero(distances >= lookahead)
    goal = offsets[ahead[0]] if len(ahead) else offsets[-1]
    distance = float(np.hypot(*goal))
    if distance < 1e-6:
        return PursuitCommand(planned_speed_m_s, 0.0)
    bearing = float(np.arctan2(goal[1], goal[0])) - yaw
    steering = float(np.arctan2(2.0 * vehicle.body.wheelbase_m * np.sin(bearing), distance))
    steering = float(np.clip(steering, -limits.max_steering_rad, limits.max_steering_rad))
    speed_command = float(np.clip(planned_speed_m_s, 0.0, limits.max_speed_m_s))
    return PursuitCommand(speed_command, steering)
