"""Air tracking: position setpoints with velocity feed-forward from the trajectory.

The flight controller closes its own position, velocity and attitude loops (they are not
duplicated here); control tells it where to be and how fast that point moves. The setpoint
is the trajectory ``lead_s`` ahead of the vehicle's projection (clamped to the end of the
fly segment), its velocity the planned velocity there; yaw points along the horizontal
path and is held where the path is vertical or the plan hovers.
"""

from __future__ import annotations

import math

from landlib.frames import wrap_angle
from schemas.vehicle import FlightSetpoint
from services.control.config import AirSettings
from services.control.reference import TrajectoryReference


def air_setpoint(
    reference: TrajectoryReference,
    projection_t_s: float,
    segment_end_t_s: float,
    previous_yaw_rad: float,
    settings: AirSettings,
    stamp_s: float,
) -> FlightSetpoint:
    """The setpoint for a vehicle projected at trajectory time ``projection_t_s`` (s)."""
    t_s = min(projection_t_s + settings.lead_s, segment_end_t_s)
    position = reference.position_at(t_s)[0]
    velocity = reference.velocity_at(t_s)[0] if t_s < segment_end_t_s else 0.0 * position
    horizontal_speed = math.hypot(float(velocity[0]), float(velocity[1]))
    if horizontal_speed >= settings.minimum_yaw_speed_m_s:
        yaw = math.atan2(float(velocity[1]), float(velocity[0]))
    else:
        yaw = previous_yaw_rad
    return FlightSetpoint(
        stamp_s=stamp_s,
        position_m=(float(position[0]), float(position[1]), float(position[2])),
        velocity_m_s=(float(velocity[0]), float(velocity[1]), float(velocity[2])),
        yaw_rad=wrap_angle(yaw),
        source="autonomous",
    )
