"""Simulated sensors for perception: GPS, IMU, magnetometer, barometer, ultrasonic, airspeed.

Each reading is the physics truth plus zero-mean Gaussian noise with the configured standard
deviation (units as the field names say); a seeded generator makes runs repeatable.
Ultrasonic ranges march along each body-frame bearing through the grid's obstacle cells at
the vehicle's height.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from landlib.geodesy import enu_to_geodetic
from landlib.world import Grid
from schemas.base import Positive, PositiveInteger
from schemas.sensors import (
    AirspeedReading,
    BarometerReading,
    GpsFix,
    ImuReading,
    MagnetometerReading,
    UltrasonicRanges,
)
from services.sim.physics import GRAVITY_M_S2, VehicleStateVector

_EARTH_FIELD_ENU_UT = np.array([0.0, 33.0, -35.0])
"""A mid-latitude northern-hemisphere field (east, north, up), microtesla."""


class SensorNoise(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Standard deviations of the sensor noise, and the ultrasonic geometry."""

    gps_position_m: Positive = 0.5
    gps_velocity_m_s: Positive = 0.1
    imu_acceleration_m_s2: float = 0.05
    imu_angular_rate_rad_s: Positive = 0.005
    magnetometer_ut: Positive = 0.5
    barometer_altitude_m: Positive = 0.3
    airspeed_m_s: Positive = 0.2
    ultrasonic_m: Positive = 0.02
    ultrasonic_max_range_m: Positive = 5.0
    ultrasonic_bearings_rad: tuple[float, ...] = (0.0, 0.785398, -0.785398, 3.141593)
    seed: PositiveInteger = 1


class SensorSuite:
    """Turns physics truth into sensor messages; one generator for every sensor."""

    def __init__(
        self, noise: SensorNoise, grid: Grid, origin_geodetic: tuple[float, float, float]
    ) -> None:
        self._noise = noise
        self._grid = grid
        self._origin = origin_geodetic
        self._random = np.random.default_rng(noise.seed)
        self._last_velocity = np.zeros(3)

    def _jitter(self, sigma: float, size: int = 3) -> np.ndarray:
        return self._random.normal(0.0, sigma, size) if sigma > 0 else np.zeros(size)

    def gps(self, now_s: float, state: VehicleStateVector) -> GpsFix:
        """A 3D fix with noisy position and ENU velocity."""
        position = state.position_m + self._jitter(self._noise.gps_position_m)
        latitude, longitude, altitude = enu_to_geodetic(
            (float(position[0]), float(position[1]), float(position[2])), self._origin
        )
        velocity = state.velocity_m_s + self._jitter(self._noise.gps_velocity_m_s)
        return GpsFix(
            stamp_s=now_s,
            latitude_deg=latitude,
            longitude_deg=longitude,
            altitude_m=altitude,
            velocity_m_s=(float(velocity[0]), float(velocity[1]), float(velocity[2])),
            horizontal_accuracy_m=self._noise.gps_position_m,
            fix_type=3,
        )

    def _world_to_body(self, vector: np.ndarray, state: VehicleStateVector) -> np.ndarray:
        # Yaw only, then small-angle roll/pitch: enough for a sensor model.
        c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
        forward = c * vector[0] + s * vector[1]
        left = -s * vector[0] + c * vector[1]
        up = vector[2]
        return np.array(
            [
                forward - state.pitch_rad * up,
                left + state.roll_rad * up,
                up + state.pitch_rad * forward - state.roll_rad * left,
            ]
        )

    def imu(self, now_s: float, dt_s: float, state: VehicleStateVector) -> ImuReading:
        """Body-frame specific force (gravity included) and angular rate."""
        acceleration = (state.velocity_m_s - self._last_velocity) / max(dt_s, 1e-6)
        self._last_velocity = state.velocity_m_s.copy()
        specific = acceleration + np.array([0.0, 0.0, GRAVITY_M_S2])
        body = self._world_to_body(specific, state) + self._jitter(
            self._noise.imu_acceleration_m_s2
        )
        rate = np.array([0.0, 0.0, state.yaw_rate_rad_s]) + self._jitter(
            self._noise.imu_angular_rate_rad_s
        )
        return ImuReading(
            stamp_s=now_s, acceleration_m_s2=_triple(body), angular_rate_rad_s=_triple(rate)
        )

    def magnetometer(self, now_s: float, state: VehicleStateVector) -> MagnetometerReading:
        """The Earth's field in the body frame."""
        field = self._world_to_body(_EARTH_FIELD_ENU_UT, state) + self._jitter(
            self._noise.magnetometer_ut
        )
        return MagnetometerReading(stamp_s=now_s, field_ut=_triple(field))

    def barometer(self, now_s: float, state: VehicleStateVector) -> BarometerReading:
        """Pressure from the standard atmosphere at the noisy altitude."""
        altitude = float(state.position_m[2] + self._jitter(self._noise.barometer_altitude_m, 1)[0])
        above_sea = self._origin[2] + altitude
        pressure = 101_325.0 * (1.0 - 2.25577e-5 * above_sea) ** 5.25588
        return BarometerReading(stamp_s=now_s, pressure_pa=pressure, altitude_m=altitude)

    def airspeed(self, now_s: float, state: VehicleStateVector) -> AirspeedReading:
        """True airspeed in still air: the ground speed plus noise, never negative."""
        speed = float(np.linalg.norm(state.velocity_m_s)) + float(
            self._jitter(self._noise.airspeed_m_s, 1)[0]
        )
        return AirspeedReading(stamp_s=now_s, airspeed_m_s=max(0.0, speed))

    def ultrasonic(self, now_s: float, state: VehicleStateVector) -> UltrasonicRanges:
        """Range to the first obstacle cell along each bearing, capped at the maximum range."""
        noise, grid = self._noise, self._grid
        step = grid.resolution_m / 4.0
        ranges = []
        for bearing in noise.ultrasonic_bearings_rad:
            heading = state.yaw_rad + bearing
            direction = np.array([math.cos(heading), math.sin(heading), 0.0])
            found = noise.ultrasonic_max_range_m
            distance = step
            while distance <= noise.ultrasonic_max_range_m:
                point = state.position_m + direction * distance
                cell = grid.cell_of((float(point[0]), float(point[1]), float(point[2]) + 0.1))
                if not grid.contains(cell) or grid.occupied[cell]:
                    found = distance
                    break
                distance += step
            measured = found + float(self._jitter(noise.ultrasonic_m, 1)[0])
            ranges.append(min(noise.ultrasonic_max_range_m, max(0.0, measured)))
        return UltrasonicRanges(
            stamp_s=now_s,
            bearings_rad=list(noise.ultrasonic_bearings_rad),
            ranges_m=ranges,
            max_range_m=noise.ultrasonic_max_range_m,
        )


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    return (float(vector[0]), float(vector[1]), float(vector[2]))
