"""The FCS bridge's sensor relay on hand-made MAVLink records: batches, the GPS fix's clock,
repeats, no fix, and values the bus's schemas refuse."""

from __future__ import annotations

import math

import pytest

from landlib.mavlink_dialect import mavlink
from schemas.sensors import BarometerReading, GpsFix, ImuBatch, MagnetometerReading
from services.bridges.fcs_sensors import SensorMessage, SensorRelay
from services.bridges.mavlink_link import GpsStatus, HighresImu

EVERYTHING = 0x1FFF  # every HIGHRES_IMU_UPDATED_* bit up to the temperature's


def imu(time_usec: int, fields: int = EVERYTHING, zacc: float = -9.81) -> HighresImu:
    return HighresImu(
        time_usec=time_usec,
        acceleration_m_s2=(0.5, 0.25, zacc),
        angular_rate_rad_s=(0.01, 0.02, 0.03),
        magnetic_field_gauss=(0.2, 0.1, 0.4),
        pressure_hpa=1000.0,
        pressure_altitude_m=110.0,
        fields_updated=fields,
    )


def gps(time_usec: int, fix_type: int = 3) -> GpsStatus:
    return GpsStatus(
        fix_type,
        12,
        time_usec=time_usec,
        latitude_deg=47.0,
        longitude_deg=8.0,
        altitude_m=400.0,
        ground_speed_m_s=2.0,
        course_deg=90.0,
        hdop=0.8,
        horizontal_accuracy_m=0.7,
        vertical_accuracy_m=1.1,
        speed_accuracy_m_s=0.1,
    )


@pytest.fixture
def relayed() -> tuple[SensorRelay, list[SensorMessage]]:
    messages: list[SensorMessage] = []
    return SensorRelay(messages.append, 0.005), messages


def test_imu_samples_go_in_pairs_in_flu_with_field_and_pressure_as_updated(relayed) -> None:  # type: ignore[no-untyped-def]
    relay, messages = relayed
    only_imu = EVERYTHING & ~(
        mavlink.HIGHRES_IMU_UPDATED_XMAG
        | mavlink.HIGHRES_IMU_UPDATED_YMAG
        | mavlink.HIGHRES_IMU_UPDATED_ZMAG
        | mavlink.HIGHRES_IMU_UPDATED_ABS_PRESSURE
        | mavlink.HIGHRES_IMU_UPDATED_PRESSURE_ALT
    )
    relay.on_imu(imu(1_000_000))
    relay.on_imu(imu(1_005_000, only_imu))
    (field, pressure, batch) = messages
    assert field == MagnetometerReading(stamp_s=1.0, field_ut=(20.0, -10.0, -40.0))
    assert pressure == BarometerReading(stamp_s=1.0, pressure_pa=100_000.0, altitude_m=110.0)
    assert isinstance(batch, ImuBatch) and batch.stamp_s == 1.005
    assert [sample.stamp_s for sample in batch.samples] == [1.0, 1.005]
    assert batch.samples[0].acceleration_m_s2 == (0.5, -0.25, 9.81)
    assert batch.samples[0].angular_rate_rad_s == (0.01, -0.02, -0.03)


def test_a_not_finite_sample_is_dropped_and_counted(relayed) -> None:  # type: ignore[no-untyped-def]
    relay, messages = relayed
    only_imu = 0x3F
    relay.on_imu(imu(1_000_000, only_imu, zacc=math.nan))
    relay.on_imu(imu(1_005_000, only_imu))
    assert messages == [] and relay.counters["sensor_values_dropped"] == 1


def test_a_fix_goes_once_on_its_boot_time_or_on_the_imus_when_unix(relayed) -> None:  # type: ignore[no-untyped-def]
    relay, messages = relayed
    relay.on_gps(gps(2_000_000))
    relay.on_gps(gps(2_000_000))  # GPS_RAW_INT repeats the newest fix at its stream rate
    relay.on_gps(gps(2_100_000, fix_type=1))  # no fix
    unix_usec = 1_766_000_000_000_000
    relay.on_gps(gps(unix_usec))  # no IMU heard yet: no boot clock to put it on
    relay.on_imu(imu(2_150_000, 0x3F))
    relay.on_gps(gps(unix_usec))
    fixes = [message for message in messages if isinstance(message, GpsFix)]
    assert [fix.stamp_s for fix in fixes] == [2.0, 2.15]
    first = fixes[0]
    assert first.velocity_m_s == pytest.approx((2.0, 0.0, 0.0))  # east, course 90 deg
    assert not first.has_vertical_velocity
    assert (first.horizontal_accuracy_m, first.vertical_accuracy_m) == (0.7, 1.1)
    assert relay.counters["gps_fixes"] == 2


def test_a_fix_out_of_range_is_dropped_and_counted(relayed) -> None:  # type: ignore[no-untyped-def]
    relay, messages = relayed
    bad = GpsStatus(3, 9, time_usec=3_000_000, latitude_deg=123.0, longitude_deg=8.0)
    relay.on_gps(bad)
    assert messages == [] and relay.counters["sensor_values_dropped"] == 1
