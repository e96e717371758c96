"""The one description of the vehicle (design §11): what every service knows about the car.

Loaded from one file, ``deploy/vehicle.toml`` (like Autoware's ``vehicle_info``), by the
entry points; decision (inflation, energy, speed limits), trajectory (body, limits, energy),
control (model, limits), perception and the simulator receive it. No service config repeats
one of its fields, and the struct has no defaults: the file is the only source of numbers.
Units are SI and in the names.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec

GRAVITY_M_S2 = 9.80665

class Description(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A frozen, keyword-only table of the description; unknown keys are errors (subclasses
    repeat ``frozen=True, kw_only=True``, as ``schemas.base.Message`` explains)."""


Length = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
Speed = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
Acceleration = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
Rate = Annotated[float, msgspec.Meta(gt=0.0, le=20.0)]
TimeConstant = Annotated[float, msgspec.Meta(gt=0.0, le=10.0)]
Efficiency = Annotated[float, msgspec.Meta(gt=0.0, le=1.0)]


class Body(Description, frozen=True, kw_only=True):
    """The body as a box (m); positions are the box's bottom centre, at the rear axle."""

    length_m: Length
    width_m: Length
    height_m: Length
    wheelbase_m: Length
    """Front-to-rear axle distance of the kinematic bicycle."""
    wheel_radius_m: Length


class GroundLimits(Description, frozen=True, kw_only=True):
    """What the wheels can do."""

    max_speed_m_s: Speed
    max_reverse_speed_m_s: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
    max_acceleration_m_s2: Acceleration
    max_deceleration_m_s2: Acceleration
    """Deceleration the motor gives without the friction brake (m/s²): planned stops use it."""
    max_braking_m_s2: Acceleration
    """What full brake adds to the motor's deceleration (m/s²): the emergency reserve."""
    max_lateral_acceleration_m_s2: Acceleration
    max_steering_rad: Annotated[float, msgspec.Meta(gt=0.0, le=1.2)]
    max_steering_rate_rad_s: Rate
    steering_time_constant_s: TimeConstant
    """First-order lag (s) from steering command to steering angle."""
    motor_time_constant_s: TimeConstant
    """First-order lag (s) from target speed to speed."""
    gear_ratio: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
    motor_torque_constant_nm_a: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]


class AirLimits(Description, frozen=True, kw_only=True):
    """What the rotors can do, horizontally and vertically apart."""

    max_horizontal_speed_m_s: Speed
    max_climb_speed_m_s: Speed
    max_descent_speed_m_s: Speed
    max_horizontal_acceleration_m_s2: Acceleration
    max_vertical_acceleration_m_s2: Acceleration
    max_jerk_m_s3: Acceleration
    """Limit on the norm of the jerk vector (m/s³)."""
    max_tilt_rad: Annotated[float, msgspec.Meta(gt=0.0, le=1.2)]
    thrust_to_weight: Annotated[float, msgspec.Meta(gt=1.0, le=10.0)]
    rotor_count: Annotated[int, msgspec.Meta(ge=4, le=12)]
    """Lifting rotors, each with its own ESC and motor (the flight controller reports each:
    ArduPilot's ESC telemetry carries up to 12)."""
    max_yaw_rate_rad_s: Rate
    takeoff_speed_m_s: Speed
    """Vertical speed of the take-off phase (below ``vertical_phase_height_m``)."""
    landing_speed_m_s: Speed
    """Vertical speed of the landing phase (below ``vertical_phase_height_m``)."""
    vertical_phase_height_m: Length
    """Height of the purely vertical take-off and landing phases above the ground (m)."""
    minimum_cruise_altitude_m: Length
    """Lowest altitude above the ground of a flight outside its vertical phases (m)."""
    spin_up_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)]
    """Rotors at hover power on the ground before lift-off, and again after touch-down (s)."""


class Energy(Description, frozen=True, kw_only=True):
    """Mass and what turns electric energy into motion, for the energy model and the plant."""

    mass_kg: Annotated[float, msgspec.Meta(gt=0.0, le=100_000.0)]
    rolling_resistance: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)]
    """Rolling-resistance coefficient C_rr (force / weight)."""
    ground_drag_area_m2: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
    """C_d·A of the body driving (m²)."""
    drivetrain_efficiency: Efficiency
    """Battery to wheel (motor, inverter, gears); no regeneration is assumed."""
    rotor_disc_area_m2: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)]
    """Total disc area of the lifting rotors (m²): sets the induced (hover) power."""
    rotor_figure_of_merit: Efficiency
    """Ideal induced power over actual rotor shaft power (profile losses)."""
    rotor_drive_efficiency: Efficiency
    """Battery to rotor shaft (ESCs and motors)."""
    air_drag_area_m2: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
    """C_d·A of the body flying (m²): parasitic drag."""
    electronics_power_w: Annotated[float, msgspec.Meta(ge=0.0, le=1e5)]
    """Computers, sensors, cooling: drawn in both modes (W)."""
    battery_capacity_j: Annotated[float, msgspec.Meta(gt=0.0, le=1e10)]
    air_density_kg_m3: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)]


class VehicleDescription(Description, frozen=True, kw_only=True):
    """The whole car; ``deploy/vehicle.toml`` is its one instance."""

    name: Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
    body: Body
    ground: GroundLimits
    air: AirLimits
    energy: Energy

    @property
    def min_turning_radius_m(self) -> float:
        """Tightest turn of the kinematic bicycle at full steering (m)."""
        return self.body.wheelbase_m / math.tan(self.ground.max_steering_rad)

    @property
    def inflation_radius_m(self) -> float:
        """How far (m) a search on the grid keeps the path from obstacles: half the width.

        The grid searches plan the reference point of a body that travels along its path, so
        what must clear the obstacles beside it is half its width; the exact box is checked
        by trajectory's FCL evaluation.
        """
        return 0.5 * self.body.width_m

    @property
    def weight_n(self) -> float:
        """m·g (N)."""
        return self.energy.mass_kg * GRAVITY_M_S2


__all__ = ["GRAVITY_M_S2", "AirLimits", "Body", "Energy", "GroundLimits", "VehicleDescription"]
