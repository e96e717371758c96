"""Frames and angles: world ENU <-> MAVLink local NED, FLU <-> FRD body, and angle wrapping.

The one place in the stack that converts between the world frame and MAVLink's, used by both
ends of the FCS link (the bridge and the simulated autopilot), and the one angle-wrapping
function every service uses.

- World ENU: x east, y north, z up; yaw counter-clockwise from east.
- Local NED: x north, y east, z down; yaw clockwise from north. ``origin_m`` is where the
  autopilot's local (EKF) origin lies in the world frame (ENU metres): positions shift by it,
  velocities do not.
- Body: FLU (x forward, y left, z up) with the world ENU, FRD (x forward, y right, z down)
  with NED. Roll keeps its sign, pitch and yaw flip (rotations about an axis that flips).
- Angles are wrapped to [-π, π): π itself maps to -π.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
from numpy.typing import NDArray

Triple = tuple[float, float, float]
FULL_TURN_RAD = 2.0 * math.pi


@overload
def wrap_angle(angle_rad: float) -> float: ...
@overload
def wrap_angle(angle_rad: NDArray[np.float64]) -> NDArray[np.float64]: ...
def wrap_angle(angle_rad: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
    """``angle_rad`` (a number or an array, element-wise) wrapped to [-π, π)."""
    wrapped = (angle_rad + math.pi) % FULL_TURN_RAD - math.pi
    # A tiny negative angle + π rounds to exactly one full turn under %, i.e. to +π: fold it.
    if isinstance(wrapped, np.ndarray):
        return np.where(wrapped >= math.pi, wrapped - FULL_TURN_RAD, wrapped)
    return float(wrapped - FULL_TURN_RAD if wrapped >= math.pi else wrapped)


def enu_to_ned(vector: Triple, origin_m: Triple = (0.0, 0.0, 0.0)) -> Triple:
    """A world ENU position (minus the origin) or velocity (origin zero) as local NED."""
    east, north, up = (float(vector[i]) - origin_m[i] for i in range(3))
    return (north, east, -up)


def ned_to_enu(vector: Triple, origin_m: Triple = (0.0, 0.0, 0.0)) -> Triple:
    """A local NED position (plus the origin) or velocity (origin zero) as world ENU."""
    north, east, down = (float(value) for value in vector)
    return (east + origin_m[0], north + origin_m[1], -down + origin_m[2])


def yaw_enu_to_ned(yaw_rad: float) -> float:
    """ENU yaw (from east, counter-clockwise) as NED yaw (from north, clockwise), wrapped."""
    return wrap_angle(math.pi / 2.0 - yaw_rad)


def yaw_ned_to_enu(yaw_rad: float) -> float:
    """NED yaw as ENU yaw, wrapped; the conversion is its own inverse."""
    return wrap_angle(math.pi / 2.0 - yaw_rad)


def attitude_frd_to_flu(roll_rad: float, pitch_rad: float) -> tuple[float, float]:
    """Roll and pitch from the FRD body convention to FLU: roll keeps its sign, pitch flips
    (nose up is positive pitch in FRD and a negative rotation about FLU's left-pointing y)."""
    return roll_rad, -pitch_rad


def attitude_flu_to_frd(roll_rad: float, pitch_rad: float) -> tuple[float, float]:
    """Roll and pitch from FLU to FRD; the inverse of ``attitude_frd_to_flu`` (the same map)."""
    return roll_rad, -pitch_rad


def body_flu_frd(vector: Triple) -> Triple:
    """A body-frame vector (angular rates, specific force, magnetic field) from FLU to FRD,
    or back (the same map): y and z flip."""
    return (float(vector[0]), -float(vector[1]), -float(vector[2]))


ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""The axes' map between world ENU and local NED (its own inverse): ned = ENU_NED @ enu."""
FLU_FRD_ATTITUDE = np.diag([1.0, -1.0, -1.0])
"""The (roll, pitch, yaw) increments' map between FLU/ENU and FRD/NED (its own inverse):
roll keeps its sign, pitch and yaw flip (yaw's offset of π/2 does not change a covariance)."""


def covariance_enu_ned(covariance: NDArray[np.float64]) -> NDArray[np.float64]:
    """A 3 x 3 position or velocity covariance from ENU to NED, or back (the same map)."""
    return ENU_NED @ covariance @ ENU_NED.T


def attitude_covariance_flu_frd(covariance: NDArray[np.float64]) -> NDArray[np.float64]:
    """A 3 x 3 covariance of (roll, pitch, yaw) from FLU/ENU to FRD/NED, or back."""
    return FLU_FRD_ATTITUDE @ covariance @ FLU_FRD_ATTITUDE.T
