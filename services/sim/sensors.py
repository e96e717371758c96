"""Simulated sensors for perception: IMU, GPS, magnetometer, barometer, ultrasonic, airspeed.

The four sensors perception fuses have the errors of real ones (docs/perception.md lists the
defaults), all drawn from one seeded numpy generator so that a run repeats exactly:

- IMU (200 Hz): white noise of the configured noise densities (per sample: density x
  sqrt(rate)) plus biases that start at a turn-on value and random-walk (accelerometer and
  gyroscope). Sampled inside the physics loop, many samples per step in one vectorised draw,
  and sent in batches (``ImuBatch``).
- GPS (5-10 Hz): white noise, a slow error (first-order Gauss-Markov: a random walk pulled
  back to zero with the time constant), a latency (a fix is released ``latency_s`` after its
  stamp, as a receiver's fix arrives after its measurement time), and multipath: extra noise
  while a building taller than the antenna stands within ``multipath_radius_m``.
- Barometer (20 Hz): white noise and a drift (random walk) of the altitude it reports.
- Magnetometer (50 Hz): white noise and a constant bias (the hard-iron residue left after a
  calibration).

The body frame is forward, left, up; attitude is yaw about up, then pitch, then roll
(intrinsic "ZYX"), as the physics reports it. Ultrasonic ranges march along each body-frame
bearing through the grid's obstacle cells at the vehicle's height. The camera's detections of
static obstacles are ``services/sim/vision.py``'s.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Annotated

import msgspec
import numpy as np

from landlib.geodesy import enu_to_geodetic
from landlib.world import Grid
from schemas.base import NonNegative, Positive, PositiveInteger
from schemas.sensors import (
    AirspeedReading,
    BarometerReading,
    GpsFix,
    ImuBatch,
    ImuReading,
    MagnetometerReading,
    UltrasonicRanges,
)
from services.sim.objects import ObjectDetectorSettings
from services.sim.physics import GRAVITY_M_S2, VehicleStateVector
from services.sim.vision import VisionSettings

EARTH_FIELD_ENU_UT = np.array([0.0, 33.0, -35.0])
"""A mid-latitude northern-hemisphere field (east, north, up), microtesla: no declination."""

Rate = Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)]


class ImuSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The IMU: sampling rate (Hz), noise densities, turn-on biases (1 sigma per axis) and the
    biases' random-walk densities. The defaults are an automotive MEMS IMU with the vehicle's
    vibration folded into the accelerometer's noise."""

    rate_hz: Rate = 200.0
    accelerometer_noise_density_m_s2_per_sqrt_hz: NonNegative = 0.01
    gyroscope_noise_density_rad_s_per_sqrt_hz: NonNegative = 0.0005
    accelerometer_bias_m_s2: NonNegative = 0.05
    gyroscope_bias_rad_s: NonNegative = 0.002
    accelerometer_bias_walk_m_s3_per_sqrt_hz: NonNegative = 0.0005
    gyroscope_bias_walk_rad_s2_per_sqrt_hz: NonNegative = 0.00002


class GpsSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The GPS receiver: rate (Hz), white noise (1 sigma: each horizontal axis, vertical,
    each velocity axis), latency (s), the slow error (stationary 1 sigma per horizontal axis,
    1.5x vertically, and its time constant) and multipath (extra 1 sigma per axis while a
    building taller than the antenna stands within the radius; 0 m switches it off)."""

    rate_hz: Annotated[float, msgspec.Meta(ge=1.0, le=20.0)] = 10.0
    horizontal_m: NonNegative = 0.5
    vertical_m: NonNegative = 0.8
    velocity_m_s: NonNegative = 0.1
    latency_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.1
    drift_m: NonNegative = 0.2
    drift_time_constant_s: Positive = 60.0
    multipath_radius_m: NonNegative = 10.0
    multipath_m: NonNegative = 1.5
    antenna_height_m: NonNegative = 1.2


class MagnetometerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The magnetometer: rate (Hz), white noise and constant bias (1 sigma per axis, µT)."""

    rate_hz: Rate = 50.0
    noise_ut: NonNegative = 0.5
    bias_ut: NonNegative = 0.3


class BarometerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The barometer: rate (Hz), white altitude noise (m), the drift's random-walk density
    (m per sqrt(s)) and its offset at start (1 sigma, m)."""

    rate_hz: Rate = 20.0
    altitude_m: NonNegative = 0.3
    drift_m_per_sqrt_s: NonNegative = 0.01
    offset_m: NonNegative = 0.5


class SensorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Every simulated sensor; one ``seed`` for all of their errors (``objects``: the object
    detector of the world's moving objects, ``services/sim/objects.py``)."""

    imu: ImuSettings = msgspec.field(default_factory=ImuSettings)
    gps: GpsSettings = msgspec.field(default_factory=GpsSettings)
    magnetometer: MagnetometerSettings = msgspec.field(default_factory=MagnetometerSettings)
    barometer: BarometerSettings = msgspec.field(default_factory=BarometerSettings)
    objects: ObjectDetectorSettings = msgspec.field(default_factory=ObjectDetectorSettings)
    airspeed_m_s: Positive = 0.2
    ultrasonic_m: Positive = 0.02
    ultrasonic_max_range_m: Positive = 5.0
    ultrasonic_bearings_rad: tuple[float, ...] = (0.0, 0.785398, -0.785398, 3.141593)
    vision: VisionSettings = msgspec.field(default_factory=VisionSettings)
    """The camera's static-obstacle detections (``services/sim/vision.py``)."""
    seed: PositiveInteger = 1


@dataclass
class SensorOutput:
    """The readings released up to a time: at most one IMU batch, the rest oldest first."""

    imu: ImuBatch | None = None
    gps: list[GpsFix] = field(default_factory=list)
    magnetometer: list[MagnetometerReading] = field(default_factory=list)
    barometer: list[BarometerReading] = field(default_factory=list)


def attitude(state: VehicleStateVector) -> np.ndarray:
    """The body-to-world rotation matrix of ``state``: Rz(yaw) · Ry(pitch) · Rx(roll), as
    scipy's ``Rotation.from_euler("ZYX", ...)`` (written out: that call costs tens of µs,
    and the physics loop needs it at every step)."""
    cy, sy = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
    cp, sp = math.cos(state.pitch_rad), math.sin(state.pitch_rad)
    cr, sr = math.cos(state.roll_rad), math.sin(state.roll_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotation_vector(matrix: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle, rad) of a rotation matrix of less than half a
    turn: the logarithm map, for the small rotation between two physics steps."""
    angle = math.acos(max(-1.0, min(1.0, (float(np.trace(matrix)) - 1.0) / 2.0)))
    vee = np.array(
        [matrix[2, 1] - matrix[1, 2], matrix[0, 2] - matrix[2, 0], matrix[1, 0] - matrix[0, 1]]
    )
    if angle < 1e-9:
        return vee / 2.0
    return vee * angle / (2.0 * math.sin(angle))


def sky_blocking_heights_m(grid: Grid) -> np.ndarray:
    """The top (m) of the highest obstacle in each (i, j) column of ``grid`` (0: none)."""
    occupied = grid.occupied
    levels = np.arange(1, occupied.shape[2] + 1)
    return (occupied * levels).max(axis=2) * grid.resolution_m


class SensorSuite:
    """Turns physics truth into sensor messages; one generator for every sensor.

    ``sample`` is called after every physics step (simulation time ``now_s``, the step
    ``dt_s``): it draws every sample due in the step; ``take_due`` hands out the readings
    released by ``now_s`` (GPS fixes after their latency).
    """

    def __init__(
        self, settings: SensorSettings, grid: Grid, origin_geodetic: tuple[float, float, float]
    ) -> None:
        self._settings = settings
        self._grid = grid
        self._origin = origin_geodetic
        self._random = np.random.default_rng(settings.seed)
        self._last_velocity: np.ndarray | None = None
        self._last_attitude: np.ndarray | None = None
        imu, gps = settings.imu, settings.gps
        self._accelerometer_bias = self._random.normal(0.0, imu.accelerometer_bias_m_s2, 3)
        self._gyroscope_bias = self._random.normal(0.0, imu.gyroscope_bias_rad_s, 3)
        self._magnetometer_bias = self._random.normal(0.0, settings.magnetometer.bias_ut, 3)
        self._barometer_drift_m = float(self._random.normal(0.0, settings.barometer.offset_m))
        drift_sigma = np.array([gps.drift_m, gps.drift_m, 1.5 * gps.drift_m])
        self._gps_drift_sigma_m = drift_sigma
        self._gps_drift_m = self._random.normal(0.0, 1.0, 3) * drift_sigma
        self._sky_heights_m = sky_blocking_heights_m(grid)
        self._next_s = {"imu": 0.0, "gps": 0.0, "magnetometer": 0.0, "barometer": 0.0}
        self._pending_imu: list[ImuReading] = []
        self._pending_gps: list[GpsFix] = []
        self._recent_fixes: deque[GpsFix] = deque(maxlen=8)
        """The latest fixes drawn, whether released or not (the autopilot's receiver)."""
        self._pending_magnetometer: list[MagnetometerReading] = []
        self._pending_barometer: list[BarometerReading] = []

    # --- the physics loop's side ---------------------------------------------------------

    def _due_times(self, sensor: str, rate_hz: float, now_s: float) -> np.ndarray:
        """The sample times of ``sensor`` up to ``now_s``; the schedule moves past them."""
        period = 1.0 / rate_hz
        first = self._next_s[sensor]
        if first > now_s + 1e-9:
            return np.zeros(0)
        count = int(math.floor((now_s - first) / period + 1e-9)) + 1
        self._next_s[sensor] = first + count * period
        return first + period * np.arange(count)

    def sample(self, now_s: float, dt_s: float, state: VehicleStateVector) -> None:
        """Draw the samples due in the physics step that ended at ``now_s`` (s)."""
        settings = self._settings
        rotation = attitude(state)
        self._sample_imu(now_s, dt_s, state, rotation)
        for stamp in self._due_times("gps", settings.gps.rate_hz, now_s):
            fix = self._gps_fix(float(stamp), state)
            self._pending_gps.append(fix)
            self._recent_fixes.append(fix)
        for stamp in self._due_times("magnetometer", settings.magnetometer.rate_hz, now_s):
            self._pending_magnetometer.append(self._magnetometer(float(stamp), rotation))
        for stamp in self._due_times("barometer", settings.barometer.rate_hz, now_s):
            self._pending_barometer.append(self._barometer(float(stamp), state))
        self._last_velocity = state.velocity_m_s.copy()
        self._last_attitude = rotation

    def _sample_imu(
        self, now_s: float, dt_s: float, state: VehicleStateVector, rotation: np.ndarray
    ) -> None:
        imu = self._settings.imu
        stamps = self._due_times("imu", imu.rate_hz, now_s)
        count = len(stamps)
        if count == 0:
            return
        # Truth over the step: the physics holds acceleration and turn rate constant in it.
        if self._last_velocity is None or self._last_attitude is None or dt_s <= 0.0:
            acceleration = np.zeros(3)
            rate = np.zeros(3)
        else:
            acceleration = (state.velocity_m_s - self._last_velocity) / dt_s
            rate = rotation_vector(self._last_attitude.T @ rotation) / dt_s
        specific_force = rotation.T @ (acceleration + np.array([0.0, 0.0, GRAVITY_M_S2]))
        period = 1.0 / imu.rate_hz
        random = self._random
        walk = random.normal(0.0, 1.0, (2, count, 3)) * math.sqrt(period)
        accelerometer_bias = self._accelerometer_bias + np.cumsum(
            walk[0] * imu.accelerometer_bias_walk_m_s3_per_sqrt_hz, axis=0
        )
        gyroscope_bias = self._gyroscope_bias + np.cumsum(
            walk[1] * imu.gyroscope_bias_walk_rad_s2_per_sqrt_hz, axis=0
        )
        self._accelerometer_bias = accelerometer_bias[-1]
        self._gyroscope_bias = gyroscope_bias[-1]
        per_sample = math.sqrt(imu.rate_hz)
        white = random.normal(0.0, 1.0, (2, count, 3)) * per_sample
        accelerations = (
            specific_force
            + accelerometer_bias
            + white[0] * imu.accelerometer_noise_density_m_s2_per_sqrt_hz
        )
        rates = rate + gyroscope_bias + white[1] * imu.gyroscope_noise_density_rad_s_per_sqrt_hz
        for index in range(count):
            self._pending_imu.append(
                ImuReading(
                    stamp_s=float(stamps[index]),
                    acceleration_m_s2=_triple(accelerations[index]),
                    angular_rate_rad_s=_triple(rates[index]),
                )
            )

    def is_sky_blocked(self, position_m: np.ndarray) -> bool:
        """True when an obstacle taller than the antenna stands within the multipath radius."""
        gps, grid = self._settings.gps, self._grid
        radius = gps.multipath_radius_m
        if radius <= 0.0:
            return False
        resolution = grid.resolution_m
        i, j, _ = grid.cell_of((float(position_m[0]), float(position_m[1]), 0.0))
        reach = int(math.ceil(radius / resolution))
        low_i, low_j = max(0, i - reach), max(0, j - reach)
        window = self._sky_heights_m[low_i : i + reach + 1, low_j : j + reach + 1]
        if window.size == 0:
            return False
        centres_i = (np.arange(low_i, low_i + window.shape[0]) + 0.5) * resolution
        centres_j = (np.arange(low_j, low_j + window.shape[1]) + 0.5) * resolution
        near = (
            (centres_i[:, None] - position_m[0]) ** 2 + (centres_j[None, :] - position_m[1]) ** 2
        ) <= radius**2
        antenna_m = float(position_m[2]) + gps.antenna_height_m
        return bool(np.any(window[near] > antenna_m))

    def _gps_fix(self, stamp_s: float, state: VehicleStateVector) -> GpsFix:
        gps = self._settings.gps
        period = 1.0 / gps.rate_hz
        decay = math.exp(-period / gps.drift_time_constant_s)
        self._gps_drift_m = self._gps_drift_m * decay + self._random.normal(
            0.0, 1.0, 3
        ) * self._gps_drift_sigma_m * math.sqrt(1.0 - decay * decay)
        horizontal, vertical = gps.horizontal_m, gps.vertical_m
        if self.is_sky_blocked(state.position_m):
            horizontal = math.hypot(horizontal, gps.multipath_m)
            vertical = math.hypot(vertical, gps.multipath_m)
        white = self._random.normal(0.0, 1.0, 6)
        position = (
            state.position_m + self._gps_drift_m + white[:3] * (horizontal, horizontal, vertical)
        )
        latitude, longitude, altitude = enu_to_geodetic(_triple(position), self._origin)
        velocity = state.velocity_m_s + white[3:] * gps.velocity_m_s
        return GpsFix(
            stamp_s=stamp_s,
            latitude_deg=latitude,
            longitude_deg=longitude,
            altitude_m=altitude,
            velocity_m_s=_triple(velocity),
            horizontal_accuracy_m=horizontal,
            vertical_accuracy_m=vertical,
            speed_accuracy_m_s=gps.velocity_m_s,
            fix_type=3,
        )

    def _magnetometer(self, stamp_s: float, rotation: np.ndarray) -> MagnetometerReading:
        settings = self._settings.magnetometer
        field_ut = (
            rotation.T @ EARTH_FIELD_ENU_UT
            + self._magnetometer_bias
            + self._random.normal(0.0, 1.0, 3) * settings.noise_ut
        )
        return MagnetometerReading(stamp_s=stamp_s, field_ut=_triple(field_ut))

    def _barometer(self, stamp_s: float, state: VehicleStateVector) -> BarometerReading:
        settings = self._settings.barometer
        period = 1.0 / settings.rate_hz
        steps = self._random.normal(0.0, 1.0, 2)
        self._barometer_drift_m += float(steps[0]) * settings.drift_m_per_sqrt_s * math.sqrt(period)
        altitude = float(state.position_m[2]) + self._barometer_drift_m
        altitude += float(steps[1]) * settings.altitude_m
        above_sea = self._origin[2] + altitude
        pressure = 101_325.0 * (1.0 - 2.25577e-5 * above_sea) ** 5.25588
        return BarometerReading(stamp_s=stamp_s, pressure_pa=pressure, altitude_m=altitude)

    # --- the publisher's side --------------------------------------------------------------

    def take_due(self, now_s: float) -> SensorOutput:
        """The readings released by ``now_s`` (s): every IMU sample drawn so far in one batch,
        GPS fixes whose latency has passed, the other readings drawn so far."""
        output = SensorOutput()
        if self._pending_imu:
            samples, self._pending_imu = self._pending_imu, []
            output.imu = ImuBatch(
                stamp_s=samples[-1].stamp_s,
                sample_period_s=1.0 / self._settings.imu.rate_hz,
                samples=samples[-1000:],
            )
        latency = self._settings.gps.latency_s
        released = [fix for fix in self._pending_gps if fix.stamp_s + latency <= now_s + 1e-9]
        self._pending_gps = self._pending_gps[len(released) :]
        output.gps = released
        output.magnetometer, self._pending_magnetometer = self._pending_magnetometer, []
        output.barometer, self._pending_barometer = self._pending_barometer, []
        return output

    def newest_fix(self, now_s: float) -> GpsFix | None:
        """The newest fix whose latency has passed by ``now_s`` (s), released or not: what
        the flight controller's receiver reports (None before the first)."""
        latency = self._settings.gps.latency_s
        ready = [fix for fix in self._recent_fixes if fix.stamp_s + latency <= now_s + 1e-9]
        return ready[-1] if ready else None

    def airspeed(self, now_s: float, state: VehicleStateVector) -> AirspeedReading:
        """True airspeed in still air: the ground speed plus noise, never negative."""
        speed = float(np.linalg.norm(state.velocity_m_s)) + float(
            self._random.normal(0.0, self._settings.airspeed_m_s)
        )
        return AirspeedReading(stamp_s=now_s, airspeed_m_s=max(0.0, speed))

    def ultrasonic(self, now_s: float, state: VehicleStateVector) -> UltrasonicRanges:
        """Range to the first obstacle cell along each bearing (noisy), or exactly the
        maximum range where there is none within it."""
        settings, grid = self._settings, self._grid
        step = grid.resolution_m / 4.0
        ranges = []
        for bearing in settings.ultrasonic_bearings_rad:
            heading = state.yaw_rad + bearing
            direction = np.array([math.cos(heading), math.sin(heading), 0.0])
            found: float | None = None
            distance = step
            while distance <= settings.ultrasonic_max_range_m:
                point = state.position_m + direction * distance
                cell = grid.cell_of((float(point[0]), float(point[1]), float(point[2]) + 0.1))
                if not grid.contains(cell) or grid.occupied[cell]:
                    found = distance
                    break
                distance += step
            measured = settings.ultrasonic_max_range_m
            # No echo reads the maximum exactly (as a real sensor's "nothing in range"):
            # noise on it would look like an echo just short of the maximum.
            if found is not None:
                measured = found + float(self._random.normal(0.0, settings.ultrasonic_m))
            ranges.append(min(settings.ultrasonic_max_range_m, max(0.0, measured)))
        return UltrasonicRanges(
            stamp_s=now_s,
            bearings_rad=list(settings.ultrasonic_bearings_rad),
            ranges_m=ranges,
            max_range_m=settings.ultrasonic_max_range_m,
        )


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    return (float(vector[0]), float(vector[1]), float(vector[2]))
