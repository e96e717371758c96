"""Simulated sensors: truth plus noise, in the right frames and units."""

from __future__ import annotations

import numpy as np
import pytest

from landlib.geodesy import geodetic_to_enu
from landlib.world import rasterise
from schemas.world import decode_world
from services.sim.physics import GRAVITY_M_S2, VehicleStateVector
from services.sim.sensors import SensorNoise, SensorSuite

WORLD = decode_world(
    b'{"name":"t","size_m":[40,40,20],"resolution_m":0.5,'
    b'"obstacles":[{"type":"box","min_m":[13,0,0],"max_m":[14,40,5]}]}'
)
ORIGIN = (31.3, 120.6, 10.0)


def _suite(**noise) -> SensorSuite:  # type: ignore[no-untyped-def]
    return SensorSuite(SensorNoise(**noise), rasterise(WORLD, 0.0), ORIGIN)


def _state(x: float = 10.0, y: float = 10.0, z: float = 0.0) -> VehicleStateVector:
    return VehicleStateVector(position_m=np.array([x, y, z]), velocity_m_s=np.zeros(3))


def test_gps_is_the_geodetic_truth_plus_noise() -> None:
    suite = _suite(gps_position_m=0.5)
    fixes = [suite.gps(1.0, _state()) for _ in range(400)]
    positions_m = [
        geodetic_to_enu((fix.latitude_deg, fix.longitude_deg, fix.altitude_m), ORIGIN)
        for fix in fixes
    ]
    north_error_m = [position_m[1] - 10.0 for position_m in positions_m]
    east_error_m = [position_m[0] - 10.0 for position_m in positions_m]
    for error_m in (north_error_m, east_error_m):
        assert abs(float(np.mean(error_m))) < 0.1
        assert float(np.std(error_m)) == pytest.approx(0.5, rel=0.15)
    assert fixes[0].fix_type == 3


def test_imu_at_rest_reads_gravity_up() -> None:
    suite = _suite(imu_acceleration_m_s2=0.0, imu_angular_rate_rad_s=0.0)
    reading = suite.imu(0.01, 0.01, _state())
    assert reading.acceleration_m_s2 == pytest.approx((0.0, 0.0, GRAVITY_M_S2))


def test_barometer_altitude_and_pressure_fall_together() -> None:
    suite = _suite(barometer_altitude_m=0.0)
    low, high = suite.barometer(0.0, _state(z=0.0)), suite.barometer(0.0, _state(z=100.0))
    assert high.altitude_m == pytest.approx(100.0)
    assert 1000.0 < low.pressure_pa - high.pressure_pa < 1300.0  # about 12 Pa per metre


def test_ultrasonic_sees_the_wall_ahead_and_nothing_behind() -> None:
    suite = _suite(ultrasonic_m=0.0)
    ranges = suite.ultrasonic(0.0, _state(x=10.0, y=20.0, z=0.0))
    ahead, _, _, behind = ranges.ranges_m
    assert ahead == pytest.approx(3.0, abs=0.2)  # wall face at x = 13
    assert behind == ranges.max_range_m
