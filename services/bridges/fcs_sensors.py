"""The flight controller's own sensors as the bus's sensor messages (pure): HIGHRES_IMU and
GPS_RAW_INT in, ``ImuBatch``, ``MagnetometerReading``, ``BarometerReading`` and ``GpsFix`` out.

On the vehicle the IMU, magnetometer, barometer and GNSS receiver are the flight
controller's; the FCS bridge owns its MAVLink link, so it relays them to perception. Stamps
are the autopilot's boot clock (HIGHRES_IMU's ``time_usec``), so that perception judges
every sensor on one clock. GPS_RAW_INT's ``time_usec`` may be UNIX time (ArduPilot sends
the fix's GPS time) or boot time (as MAVLink allows; the magnitude tells): a UNIX-time fix
is stamped with the newest IMU sample's boot time when it arrives, a boot-time fix with its
own. Out-of-range or non-finite values are dropped and counted, never relayed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec

from landlib import frames
from landlib.mavlink_dialect import (
    HIGHRES_IMU_BAROMETER_FIELDS,
    HIGHRES_IMU_MAGNETOMETER_FIELDS,
    HIGHRES_IMU_SAMPLE_FIELDS,
)
from schemas.sensors import BarometerReading, GpsFix, ImuBatch, ImuReading, MagnetometerReading
from services.bridges.mavlink_link import GpsStatus, HighresImu

SensorMessage = ImuBatch | MagnetometerReading | BarometerReading | GpsFix

UNIX_TIME_USEC = 10**15
"""``time_usec`` above this (31 years in µs) is UNIX time, below it time since boot."""
USER_EQUIVALENT_RANGE_ERROR_M = 3.0
"""Horizontal 1 sigma per unit of HDOP (m), when the receiver reports no accuracy."""
SPEED_ACCURACY_M_S = 0.3
"""The velocity's 1 sigma (m/s) when the receiver reports none."""


def checked(message: SensorMessage) -> SensorMessage:
    """``message`` as its schema admits it (a Struct's constructor checks nothing): raises
    ``msgspec.ValidationError`` naming the field out of range or not finite."""
    return msgspec.json.decode(msgspec.json.encode(message), type=type(message))


@dataclass
class SensorRelay:
    """Turns the autopilot's sensor messages into bus messages for ``sink``: IMU samples in
    batches of ``batch_size`` (``sample_period_s`` apart: the rate the bridge asked for), the
    magnetometer and barometer as they are updated, each new GPS fix once."""

    sink: Callable[[SensorMessage], None]
    sample_period_s: float
    batch_size: int = 2
    _samples: list[ImuReading] = field(default_factory=list)
    _newest_imu_s: float | None = None
    _last_fix_usec: int | None = None
    counters: dict[str, int] = field(
        default_factory=lambda: {"imu_samples": 0, "gps_fixes": 0, "sensor_values_dropped": 0}
    )

    def on_imu(self, event: HighresImu) -> None:
        """One HIGHRES_IMU: its IMU sample (batched) and its new field and pressure."""
        stamp_s = event.time_usec / 1e6
        updated = event.fields_updated
        if updated & HIGHRES_IMU_SAMPLE_FIELDS == HIGHRES_IMU_SAMPLE_FIELDS:
            sample = ImuReading(
                stamp_s=stamp_s,
                acceleration_m_s2=frames.body_flu_frd(event.acceleration_m_s2),
                angular_rate_rad_s=frames.body_flu_frd(event.angular_rate_rad_s),
            )
            if all(map(math.isfinite, (*sample.acceleration_m_s2, *sample.angular_rate_rad_s))):
                self._samples.append(sample)
                self.counters["imu_samples"] += 1
                self._newest_imu_s = stamp_s
            else:
                self.counters["sensor_values_dropped"] += 1
        if updated & HIGHRES_IMU_MAGNETOMETER_FIELDS == HIGHRES_IMU_MAGNETOMETER_FIELDS:
            forward, right, down = event.magnetic_field_gauss  # gauss, FRD: µT, FLU
            field_ut = frames.body_flu_frd((forward * 100, right * 100, down * 100))
            self._send(MagnetometerReading(stamp_s=stamp_s, field_ut=field_ut))
        if updated & HIGHRES_IMU_BAROMETER_FIELDS == HIGHRES_IMU_BAROMETER_FIELDS:
            self._send(
                BarometerReading(
                    stamp_s=stamp_s,
                    pressure_pa=event.pressure_hpa * 100.0,
                    altitude_m=event.pressure_altitude_m,
                )
            )
        if len(self._samples) >= self.batch_size:
            samples, self._samples = self._samples, []
            self._send(
                ImuBatch(
                    stamp_s=samples[-1].stamp_s,
                    sample_period_s=self.sample_period_s,
                    samples=samples,
                )
            )

    def _send(self, message: SensorMessage) -> bool:
        """Hand ``message`` to the sink if its schema admits it; count it dropped if not."""
        try:
            self.sink(checked(message))
        except msgspec.ValidationError:
            self.counters["sensor_values_dropped"] += 1
            return False
        return True

    def on_gps(self, event: GpsStatus) -> None:
        """One GPS_RAW_INT: a ``GpsFix`` when it carries a fix not relayed yet."""
        if event.time_usec == self._last_fix_usec or event.fix_type < 2:
            return
        if event.time_usec >= UNIX_TIME_USEC:
            if self._newest_imu_s is None:
                return  # no boot clock yet to put it on
            stamp_s = self._newest_imu_s
        else:
            stamp_s = event.time_usec / 1e6
        self._last_fix_usec = event.time_usec
        speed = event.ground_speed_m_s or 0.0
        course = event.course_deg
        if course is None and speed > 0.0:
            east = north = 0.0  # moving, direction unknown: only the accuracy says so
            speed_sigma = max(speed, event.speed_accuracy_m_s or SPEED_ACCURACY_M_S)
        else:
            heading = math.radians(course or 0.0)
            east, north = speed * math.sin(heading), speed * math.cos(heading)
            speed_sigma = event.speed_accuracy_m_s or SPEED_ACCURACY_M_S
        horizontal = event.horizontal_accuracy_m
        if horizontal is None:
            horizontal = (event.hdop or 99.0) * USER_EQUIVALENT_RANGE_ERROR_M
        fix = GpsFix(
            stamp_s=stamp_s,
            latitude_deg=event.latitude_deg,
            longitude_deg=event.longitude_deg,
            altitude_m=event.altitude_m,
            velocity_m_s=(east, north, 0.0),
            horizontal_accuracy_m=horizontal,
            vertical_accuracy_m=event.vertical_accuracy_m or 1.5 * horizontal,
            speed_accuracy_m_s=speed_sigma,
            fix_type=min(8, event.fix_type),
            has_vertical_velocity=False,
        )
        if self._send(fix):
            self.counters["gps_fixes"] += 1
