"""World ENU <-> MAVLink local NED: the only place in the stack that converts between them.

ENU: x east, y north, z up; yaw counter-clockwise from east. NED: x north, y east, z down;
yaw clockwise from north. ``origin_m`` is where the autopilot's local (EKF) origin lies in the
world frame (ENU metres): positions shift by it, velocities do not.
"""

from __future__ import annotations

import math

Triple = tuple[float, float, float]


def enu_to_ned(vector: Triple, origin_m: Triple = (0.0, 0.0, 0.0)) -> Triple:
    """A world ENU position (minus the origin) or velocity (origin zero) as local NED."""
    east, north, up = (vector[i] - origin_m[i] for i in range(3))
    return (north, east, -up)


def ned_to_enu(vector: Triple, origin_m: Triple = (0.0, 0.0, 0.0)) -> Triple:
    """A local NED position (plus the origin) or velocity (origin zero) as world ENU."""
    north, east, down = vector
    return (east + origin_m[0], north + origin_m[1], -down + origin_m[2])


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` wrapped to [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def yaw_enu_to_ned(yaw_rad: float) -> float:
    """ENU yaw (from east, counter-clockwise) as NED yaw (from north, clockwise)."""
    return wrap_angle(math.pi / 2.0 - yaw_rad)


def yaw_ned_to_enu(yaw_rad: float) -> float:
    """NED yaw as ENU yaw; the conversion is its own inverse."""
    return wrap_angle(math.pi / 2.0 - yaw_rad)


def attitude_ned_to_enu(roll_rad: float, pitch_rad: float) -> tuple[float, float]:
    """Roll and pitch from the FRD body convention to FLU: roll keeps its sign, pitch flips
    (nose up is positive pitch in FRD and negative rotation about FLU's left-pointing y)."""
    return roll_rad, -pitch_rad
