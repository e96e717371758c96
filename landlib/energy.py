"""The energy model of the vehicle, from physics (design §11): one for every service.

Ground: the wheels push against rolling resistance ``C_rr·m·g``, aerodynamic drag
``½·ρ·C_dA·v²`` and the acceleration ``m·a``; the battery pays that traction power over the
drivetrain efficiency (no regeneration: braking power is lost) plus the electronics.

Air: the rotors carry the thrust vector that balances gravity, parasitic drag
``½·ρ·C_dA·|v|·v`` and the acceleration. Momentum theory gives the induced velocity: hover
``v_h = √(T / 2ρA)``, and in forward and climbing flight Glauert's
``v_i = v_h² / √(V_h² + (V_c + v_i)²)``. The shaft power is the induced power
``T·v_i / FM`` (the figure of merit carries the profile losses) plus the work the thrust does
on the body, ``max(T⃗·v⃗, 0)`` (climb, drag and acceleration; descending recovers nothing),
paid over the rotor drive's efficiency, plus the electronics.

Take-off and landing: ``spin_up_s`` at hover power on the ground, then the vertical phase
(``vertical_phase_height_m`` at the take-off or landing speed, from rest to rest at the
vertical acceleration limit); on landing the same spin-down. A flight's cruise is a
rest-to-rest run at the horizontal acceleration limit, stretched by ``a / j`` for the jerk
limit.

The estimates for a planned path (``drive_estimate``, ``flight_estimate``) use the same power
functions on a trapezoidal speed profile at the planner's cruise speeds, so a grid plan's
energy and a time-parametrised trajectory's integrated energy can be compared.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from schemas.vehicle_description import GRAVITY_M_S2, VehicleDescription

FloatArray = npt.NDArray[np.float64]


class Estimate(NamedTuple):
    """Energy (J) and duration (s) of one phase or segment."""

    energy_j: float
    duration_s: float


def ground_power_w(
    vehicle: VehicleDescription, speed_m_s: npt.ArrayLike, acceleration_m_s2: npt.ArrayLike
) -> FloatArray:
    """Electric power (W) driving at ``speed_m_s`` while accelerating at ``acceleration_m_s2``."""
    energy = vehicle.energy
    speed = np.abs(np.asarray(speed_m_s, dtype=np.float64))
    acceleration = np.asarray(acceleration_m_s2, dtype=np.float64)
    force_n = (
        energy.mass_kg * GRAVITY_M_S2 * energy.rolling_resistance
        + 0.5 * energy.air_density_kg_m3 * energy.ground_drag_area_m2 * speed**2
        + energy.mass_kg * acceleration
    )
    traction_w = np.maximum(force_n * speed, 0.0)
    return traction_w / energy.drivetrain_efficiency + energy.electronics_power_w


def induced_velocity_m_s(
    vehicle: VehicleDescription,
    thrust_n: npt.ArrayLike,
    horizontal_speed_m_s: npt.ArrayLike,
    climb_speed_m_s: npt.ArrayLike,
) -> FloatArray:
    """Glauert's induced velocity (m/s) of the rotors carrying ``thrust_n``.

    Only climbing reduces it here (``climb_speed_m_s`` below zero counts as level flight):
    a descending rotor's vortex-ring state is nothing to bank energy on.
    """
    energy = vehicle.energy
    thrust = np.maximum(np.asarray(thrust_n, dtype=np.float64), 0.0)
    hover_squared = thrust / (2.0 * energy.air_density_kg_m3 * energy.rotor_disc_area_m2)
    forward = np.asarray(horizontal_speed_m_s, dtype=np.float64)
    climb = np.maximum(np.asarray(climb_speed_m_s, dtype=np.float64), 0.0)
    induced = np.sqrt(hover_squared)
    # The fixed point is a contraction for these speeds; damped, 30 steps give < 1e-6 m/s.
    for _ in range(30):
        target = hover_squared / np.maximum(np.sqrt(forward**2 + (climb + induced) ** 2), 1e-9)
        induced = 0.5 * (induced + target)
    return induced


def thrust_vector_n(
    vehicle: VehicleDescription, velocity_m_s: npt.ArrayLike, acceleration_m_s2: npt.ArrayLike
) -> FloatArray:
    """The rotors' total thrust vector (N, ``N x 3``, world ENU) that balances gravity and
    parasitic drag and gives the acceleration, at ``velocity_m_s`` (``N x 3`` or 3)."""
    energy = vehicle.energy
    velocity = np.atleast_2d(np.asarray(velocity_m_s, dtype=np.float64))
    acceleration = np.atleast_2d(np.asarray(acceleration_m_s2, dtype=np.float64))
    speed = np.linalg.norm(velocity, axis=1)
    drag_n = -0.5 * energy.air_density_kg_m3 * energy.air_drag_area_m2 * speed[:, None] * velocity
    gravity = np.array([0.0, 0.0, GRAVITY_M_S2])
    result: FloatArray = energy.mass_kg * (acceleration + gravity) - drag_n
    return result


def air_power_w(
    vehicle: VehicleDescription, velocity_m_s: npt.ArrayLike, acceleration_m_s2: npt.ArrayLike
) -> FloatArray:
    """Electric power (W) flying at ``velocity_m_s`` (``N x 3`` or 3, world ENU) while
    accelerating at ``acceleration_m_s2`` (same shape)."""
    energy = vehicle.energy
    velocity = np.atleast_2d(np.asarray(velocity_m_s, dtype=np.float64))
    thrust_vector = thrust_vector_n(vehicle, velocity, acceleration_m_s2)
    thrust = np.linalg.norm(thrust_vector, axis=1)
    induced = induced_velocity_m_s(
        vehicle, thrust, np.linalg.norm(velocity[:, :2], axis=1), velocity[:, 2]
    )
    work_w = np.maximum(np.einsum("ij,ij->i", thrust_vector, velocity), 0.0)
    shaft_w = thrust * induced / energy.rotor_figure_of_merit + work_w
    power = shaft_w / energy.rotor_drive_efficiency + energy.electronics_power_w
    if np.ndim(velocity_m_s) == 1:
        return power[:1]
    return power


def hover_power_w(vehicle: VehicleDescription) -> float:
    """Electric power (W) hovering in still air."""
    return float(air_power_w(vehicle, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))[0])


def takeoff_estimate(vehicle: VehicleDescription) -> Estimate:
    """Spin-up on the ground, then the vertical climb of the take-off phase, from rest to
    rest at the take-off speed and the vertical acceleration limit."""
    air = vehicle.air
    climb = air_power_w(vehicle, (0.0, 0.0, air.takeoff_speed_m_s), (0.0, 0.0, 0.0))[0]
    climb_s = _vertical_phase_s(vehicle, air.takeoff_speed_m_s)
    hover = hover_power_w(vehicle)
    return Estimate(hover * air.spin_up_s + float(climb) * climb_s, air.spin_up_s + climb_s)


def landing_estimate(vehicle: VehicleDescription) -> Estimate:
    """The vertical descent of the landing phase (rest to rest at the landing speed), then
    spin-down on the ground."""
    air = vehicle.air
    descent_s = _vertical_phase_s(vehicle, air.landing_speed_m_s)
    hover = hover_power_w(vehicle)
    return Estimate(hover * (descent_s + air.spin_up_s), descent_s + air.spin_up_s)


def _vertical_phase_s(vehicle: VehicleDescription, speed_m_s: float) -> float:
    """Duration (s) of a vertical phase flown rest to rest at ``speed_m_s``."""
    air = vehicle.air
    duration_s, _ = _trapezoid_time_s(
        air.vertical_phase_height_m,
        speed_m_s,
        air.max_vertical_acceleration_m_s2,
        air.max_vertical_acceleration_m_s2,
    )
    return duration_s


def _trapezoid_time_s(
    length_m: float, speed_m_s: float, acceleration_m_s2: float, deceleration_m_s2: float
) -> tuple[float, float]:
    """Duration (s) and top speed (m/s) of a rest-to-rest run of ``length_m``."""
    if length_m <= 0.0:
        return 0.0, 0.0
    ramps_m = 0.5 * speed_m_s**2 * (1.0 / acceleration_m_s2 + 1.0 / deceleration_m_s2)
    if ramps_m >= length_m:  # never reaches the cruise speed: a triangle
        top = math.sqrt(2.0 * length_m / (1.0 / acceleration_m_s2 + 1.0 / deceleration_m_s2))
        return top / acceleration_m_s2 + top / deceleration_m_s2, top
    ramp_s = speed_m_s / acceleration_m_s2 + speed_m_s / deceleration_m_s2
    return ramp_s + (length_m - ramps_m) / speed_m_s, speed_m_s


def drive_estimate(
    vehicle: VehicleDescription, length_m: float, cruise_speed_m_s: float
) -> Estimate:
    """A drive of ``length_m`` from rest to rest at up to ``cruise_speed_m_s``."""
    ground = vehicle.ground
    duration_s, top = _trapezoid_time_s(
        length_m, cruise_speed_m_s, ground.max_acceleration_m_s2, ground.max_deceleration_m_s2
    )
    if duration_s == 0.0:
        return Estimate(0.0, 0.0)
    # Resistance at the mean speed over the run, plus the kinetic energy put in once.
    mean_speed = length_m / duration_s
    resistance_w = float(ground_power_w(vehicle, mean_speed, 0.0)) - (
        vehicle.energy.electronics_power_w
    )
    kinetic_j = 0.5 * vehicle.energy.mass_kg * top**2 / vehicle.energy.drivetrain_efficiency
    return Estimate(
        resistance_w * duration_s + kinetic_j + vehicle.energy.electronics_power_w * duration_s,
        duration_s,
    )


def flight_estimate(
    vehicle: VehicleDescription,
    horizontal_m: float,
    ascent_m: float,
    descent_m: float,
    cruise_speed_m_s: float,
    *,
    takes_off: bool,
    lands: bool,
) -> Estimate:
    """A flight of ``horizontal_m`` with ``ascent_m`` / ``descent_m`` of height change in the
    air (the vertical phases excluded), at up to ``cruise_speed_m_s`` horizontally; with the
    take-off and landing phases when ``takes_off`` / ``lands``."""
    air = vehicle.air
    cruise_s, top = _trapezoid_time_s(
        horizontal_m,
        cruise_speed_m_s,
        air.max_horizontal_acceleration_m_s2,
        air.max_horizontal_acceleration_m_s2,
    )
    if horizontal_m > 0.0:
        # The jerk limit stretches a rest-to-rest run by a/j (its S-curve ramps).
        cruise_s += air.max_horizontal_acceleration_m_s2 / air.max_jerk_m_s3
    vertical_s = ascent_m / air.max_climb_speed_m_s + descent_m / air.max_descent_speed_m_s
    duration_s = max(cruise_s, vertical_s)
    mean_speed = horizontal_m / duration_s if duration_s > 0.0 else 0.0
    level_w = float(air_power_w(vehicle, (mean_speed, 0.0, 0.0), (0.0, 0.0, 0.0))[0])
    climb_j = vehicle.weight_n * ascent_m / vehicle.energy.rotor_drive_efficiency
    kinetic_j = 0.5 * vehicle.energy.mass_kg * top**2 / vehicle.energy.rotor_drive_efficiency
    total = Estimate(level_w * duration_s + climb_j + kinetic_j, duration_s)
    for phase, is_included in ((takeoff_estimate, takes_off), (landing_estimate, lands)):
        if is_included:
            extra = phase(vehicle)
            total = Estimate(total.energy_j + extra.energy_j, total.duration_s + extra.duration_s)
    return total


__all__ = [
    "Estimate",
    "air_power_w",
    "drive_estimate",
    "flight_estimate",
    "ground_power_w",
    "hover_power_w",
    "induced_velocity_m_s",
    "landing_estimate",
    "takeoff_estimate",
]
