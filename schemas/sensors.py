"""Simulated or real sensor readings (claim 2: internal and external sensing) for perception."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from schemas.base import Angle, Finite, Message, NonNegative, Positive, Stamp, Vector3


class GpsFix(Message, frozen=True, kw_only=True):
    """A GNSS fix: geodetic position (deg, deg, m above MSL) and ENU velocity (m/s)."""

    stamp_s: Stamp
    latitude_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]
    longitude_deg: Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
    altitude_m: Finite
    velocity_m_s: Vector3
    horizontal_accuracy_m: NonNegative
    fix_type: Annotated[int, msgspec.Meta(ge=0, le=8)]
    vertical_accuracy_m: NonNegative = 0.0
    """The receiver's 1-sigma altitude accuracy (m); 0: not reported."""
    speed_accuracy_m_s: NonNegative = 0.0
    """The receiver's 1-sigma accuracy of each velocity component (m/s); 0: not reported."""
    has_vertical_velocity: bool = True
    """False when the source reports only the horizontal velocity (MAVLink's GPS_RAW_INT:
    ground speed and course); the up component then reads 0 and is not to be used."""


class ImuReading(Message, frozen=True, kw_only=True):
    """One IMU sample: body-frame (forward, left, up) specific force (m/s²) and angular rate
    (rad/s), at ``stamp_s``."""

    stamp_s: Stamp
    acceleration_m_s2: Vector3
    angular_rate_rad_s: Vector3


class ImuBatch(Message, frozen=True, kw_only=True):
    """The IMU samples taken since the previous batch, oldest first (an IMU sampling faster
    than its messages are sent: 200 Hz in batches at 100 Hz). ``stamp_s``: the newest sample's
    stamp; ``sample_period_s``: the IMU's sampling period (s)."""

    stamp_s: Stamp
    sample_period_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)]
    samples: Annotated[list[ImuReading], msgspec.Meta(max_length=1000)]


class MagnetometerReading(Message, frozen=True, kw_only=True):
    """Body-frame magnetic field (microtesla)."""

    stamp_s: Stamp
    field_ut: Vector3


class BarometerReading(Message, frozen=True, kw_only=True):
    """Static pressure (Pa) and the altitude it implies (m above the world origin)."""

    stamp_s: Stamp
    pressure_pa: Annotated[float, msgspec.Meta(gt=0.0, le=200_000.0)]
    altitude_m: Finite


Matrix3 = Annotated[list[Finite], msgspec.Meta(min_length=9, max_length=9)]
"""A 3 x 3 matrix, row-major."""


class FlightControllerEstimate(Message, frozen=True, kw_only=True):
    """The flight controller's own navigation estimate (its EKF's output: MAVLink ODOMETRY)
    with its uncertainty, in the world frame (ENU, the world origin; the FCS bridge converts
    from the autopilot's local NED). ``stamp_s``: when the estimate holds, on the
    autopilot's boot clock (the clock of its sensors); ``roll_rad``, ``pitch_rad``,
    ``yaw_rad``: as in ``VehicleState`` (ZYX, body forward-left-up, yaw from east).
    Covariances are 3 x 3, row-major: of the position (m²), of the velocity ((m/s)²) and of
    (roll, pitch, yaw) (rad²); the cross terms between them are not carried.
    ``reset_count``: the estimator's reset counter (it jumped when this changes)."""

    stamp_s: Stamp
    position_m: Vector3
    velocity_m_s: Vector3
    roll_rad: Angle
    pitch_rad: Angle
    yaw_rad: Angle
    position_covariance_m2: Matrix3
    velocity_covariance_m2_s2: Matrix3
    attitude_covariance_rad2: Matrix3
    reset_count: Annotated[int, msgspec.Meta(ge=0, le=255)] = 0


class UltrasonicRanges(Message, frozen=True, kw_only=True):
    """Ranges (m) of the ultrasonic sensors, in the order of ``bearings_rad`` (body frame); a
    car has a dozen, 64 is the most a message may carry."""

    stamp_s: Stamp
    bearings_rad: Annotated[list[Finite], msgspec.Meta(max_length=64)]
    ranges_m: Annotated[list[NonNegative], msgspec.Meta(max_length=64)]
    max_range_m: NonNegative


class ObstacleDetection(Message, frozen=True, kw_only=True):
    """One static obstacle a camera sees, in the vehicle's level heading frame (forward,
    left, up; origin at the vehicle's position, rotated by its yaw only: a levelled camera).

    ``center_m``: the middle of the obstacle (its footprint's centre, half its height);
    ``yaw_rad``: the box's first axis against the heading (anticlockwise); ``size_m``: length
    along that axis, width and height (a cylinder: its diameter twice and its height)."""

    kind: Literal["box", "cylinder"]
    center_m: Vector3
    yaw_rad: Angle
    size_m: tuple[Positive, Positive, Positive]


class VisionDetections(Message, frozen=True, kw_only=True):
    """The static obstacles a camera detected at ``stamp_s``; it looks along the heading and
    sees up to ``range_m`` (m) within ``field_of_view_rad`` (rad, horizontal, centred), so
    what it does not report there it saw free."""

    stamp_s: Stamp
    range_m: Positive
    field_of_view_rad: Annotated[float, msgspec.Meta(gt=0.0, le=6.2832)]
    detections: Annotated[list[ObstacleDetection], msgspec.Meta(max_length=256)]


class AirspeedReading(Message, frozen=True, kw_only=True):
    """True airspeed (m/s)."""

    stamp_s: Stamp
    airspeed_m_s: NonNegative


class CameraImage(Message, frozen=True, kw_only=True):
    """One compressed picture of a camera (the image link to the ground station):
    ``encoding`` names the file format of ``data`` ("jpeg" or "png"), ``width_px`` x
    ``height_px`` its size; taken at ``stamp_s`` from ``position_m`` looking along ``yaw_rad``
    (rad, ENU, from east) with a horizontal ``field_of_view_rad``."""

    stamp_s: Stamp
    encoding: Literal["jpeg", "png"]
    width_px: Annotated[int, msgspec.Meta(ge=1, le=4096)]
    height_px: Annotated[int, msgspec.Meta(ge=1, le=4096)]
    position_m: Vector3
    yaw_rad: Angle
    field_of_view_rad: Annotated[float, msgspec.Meta(gt=0.0, lt=3.1416)]
    data: Annotated[bytes, msgspec.Meta(min_length=1, max_length=4_000_000)]
