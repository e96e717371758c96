"""Simulated sensors: truth plus the configured errors, in the right frames, units and rates."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from landlib.geodesy import geodetic_to_enu
from landlib.world import rasterise
from schemas.world import decode_world
from services.sim.physics import GRAVITY_M_S2, VehicleStateVector
from services.sim.sensors import (
    BarometerSettings,
    GpsSettings,
    ImuSettings,
    MagnetometerSettings,
    SensorOutput,
    SensorSettings,
    SensorSuite,
    attitude,
    rotation_vector,
)

WORLD = decode_world(
    b'{"name":"t","size_m":[40,40,20],"resolution_m":0.5,'
    b'"obstacles":[{"type":"box","min_m":[13,0,0],"max_m":[14,40,5]}]}'
)
ORIGIN = (31.3, 120.6, 10.0)
QUIET_GPS = GpsSettings(
    horizontal_m=0.0, vertical_m=0.0, velocity_m_s=0.0, drift_m=0.0, multipath_m=0.0
)
QUIET_IMU = ImuSettings(
    accelerometer_noise_density_m_s2_per_sqrt_hz=0.0,
    gyroscope_noise_density_rad_s_per_sqrt_hz=0.0,
    accelerometer_bias_m_s2=0.0,
    gyroscope_bias_rad_s=0.0,
    accelerometer_bias_walk_m_s3_per_sqrt_hz=0.0,
    gyroscope_bias_walk_rad_s2_per_sqrt_hz=0.0,
)


def _suite(**settings) -> SensorSuite:  # type: ignore[no-untyped-def]
    return SensorSuite(SensorSettings(**settings), rasterise(WORLD, 0.0), ORIGIN)


def _state(x: float = 5.0, y: float = 5.0, z: float = 0.0) -> VehicleStateVector:
    return VehicleStateVector(position_m=np.array([x, y, z]), velocity_m_s=np.zeros(3))


def _run(suite: SensorSuite, seconds: float, state: VehicleStateVector) -> list[SensorOutput]:
    outputs = []
    for step in range(1, int(seconds * 100) + 1):
        suite.sample(step * 0.01, 0.01, state)
        outputs.append(suite.take_due(step * 0.01))
    return outputs


def test_rates_are_the_configured_ones() -> None:
    outputs = _run(_suite(), 2.0, _state())
    imu = sum(len(output.imu.samples) for output in outputs if output.imu is not None)
    assert imu == 401  # 200 Hz from t = 0 to 2 s inclusive
    assert sum(len(output.magnetometer) for output in outputs) == 101
    assert sum(len(output.barometer) for output in outputs) == 41
    assert sum(len(output.gps) for output in outputs) == 20  # 21 drawn, the last still late


def test_gps_fixes_arrive_after_their_latency() -> None:
    suite = _suite(gps=GpsSettings(latency_s=0.1))
    for step in range(1, 31):
        now = step * 0.01
        suite.sample(now, 0.01, _state())
        for fix in suite.take_due(now).gps:
            assert now - fix.stamp_s == pytest.approx(0.1, abs=1e-6)


def test_gps_is_the_geodetic_truth_plus_white_noise_and_a_slow_drift() -> None:
    suite = _suite(gps=GpsSettings(horizontal_m=0.5, drift_m=0.0, multipath_radius_m=0.0))
    fixes = [fix for output in _run(suite, 40.0, _state()) for fix in output.gps]
    errors_m = np.array(
        [
            geodetic_to_enu((fix.latitude_deg, fix.longitude_deg, fix.altitude_m), ORIGIN)
            for fix in fixes
        ]
    ) - np.array([5.0, 5.0, 0.0])
    for axis in (0, 1):
        assert abs(float(np.mean(errors_m[:, axis]))) < 0.1
        assert float(np.std(errors_m[:, axis])) == pytest.approx(0.5, rel=0.15)
    assert fixes[0].fix_type == 3 and fixes[0].horizontal_accuracy_m == 0.5

    drifting = _suite(gps=msgspec.structs.replace(QUIET_GPS, drift_m=1.0))
    drift = [fix for output in _run(drifting, 3.0, _state()) for fix in output.gps]
    east = [
        geodetic_to_enu((f.latitude_deg, f.longitude_deg, f.altitude_m), ORIGIN)[0] for f in drift
    ]
    # Slow: consecutive fixes 0.1 s apart differ far less than the drift's 1 m sigma.
    assert float(np.max(np.abs(np.diff(east)))) < 0.2
    assert float(np.max(np.abs(np.array(east) - 5.0))) > 0.01


def test_multipath_near_a_tall_building_raises_the_error() -> None:
    suite = _suite(gps=GpsSettings(multipath_radius_m=5.0, multipath_m=2.0))
    assert suite.is_sky_blocked(np.array([10.0, 20.0, 0.0]))  # wall (5 m high) 3 m away
    assert not suite.is_sky_blocked(np.array([3.0, 20.0, 0.0]))
    assert not suite.is_sky_blocked(np.array([10.0, 20.0, 10.0]))  # flying above it
    near = [fix for output in _run(suite, 1.0, _state(x=10.0, y=20.0)) for fix in output.gps]
    assert near[0].horizontal_accuracy_m == pytest.approx(np.hypot(0.5, 2.0))


def test_imu_at_rest_reads_gravity_up_plus_its_bias() -> None:
    quiet = _run(_suite(imu=QUIET_IMU), 0.1, _state())[-1].imu
    assert quiet is not None
    assert quiet.samples[-1].acceleration_m_s2 == pytest.approx((0.0, 0.0, GRAVITY_M_S2))
    assert quiet.sample_period_s == 0.005
    biased = ImuSettings(
        accelerometer_noise_density_m_s2_per_sqrt_hz=0.0,
        gyroscope_noise_density_rad_s_per_sqrt_hz=0.0,
        accelerometer_bias_m_s2=0.1,
        gyroscope_bias_rad_s=0.01,
    )
    samples = [
        sample
        for output in _run(_suite(imu=biased), 1.0, _state())
        if output.imu is not None
        for sample in output.imu.samples
    ]
    bias = np.array(samples[-1].angular_rate_rad_s)
    assert float(np.max(np.abs(bias))) > 1e-4  # a turn-on bias
    # It walks slowly: one second changes it by far less than the bias itself.
    assert float(np.max(np.abs(bias - np.array(samples[0].angular_rate_rad_s)))) < 1e-3


def test_imu_noise_follows_its_density() -> None:
    density = 0.01
    imu = ImuSettings(
        accelerometer_noise_density_m_s2_per_sqrt_hz=density,
        accelerometer_bias_m_s2=0.0,
        accelerometer_bias_walk_m_s3_per_sqrt_hz=0.0,
    )
    forces = np.array(
        [
            sample.acceleration_m_s2
            for output in _run(_suite(imu=imu), 5.0, _state())
            if output.imu is not None
            for sample in output.imu.samples
        ]
    )
    assert float(np.std(forces[:, 0])) == pytest.approx(density * np.sqrt(200.0), rel=0.1)


def test_sensors_repeat_exactly_with_the_same_seed() -> None:
    first = _run(_suite(seed=3), 0.5, _state())
    second = _run(_suite(seed=3), 0.5, _state())
    other = _run(_suite(seed=4), 0.5, _state())
    assert first == second
    assert first != other


def test_barometer_altitude_and_pressure_fall_together() -> None:
    quiet = BarometerSettings(altitude_m=0.0, drift_m_per_sqrt_s=0.0, offset_m=0.0)
    low = _run(_suite(barometer=quiet), 0.1, _state(z=0.0))[-1].barometer[-1]
    high = _run(_suite(barometer=quiet), 0.1, _state(z=100.0))[-1].barometer[-1]
    assert high.altitude_m == pytest.approx(100.0)
    assert 1000.0 < low.pressure_pa - high.pressure_pa < 1300.0  # about 12 Pa per metre


def test_magnetometer_points_north_in_the_body_frame() -> None:
    quiet = MagnetometerSettings(noise_ut=0.0, bias_ut=0.0)
    state = _state()
    state.yaw_rad = np.pi / 2.0  # facing north: the field's horizontal part is ahead
    field = _run(_suite(magnetometer=quiet), 0.1, state)[-1].magnetometer[-1].field_ut
    assert field == pytest.approx((33.0, 0.0, -35.0))


def test_ultrasonic_sees_the_wall_ahead_and_nothing_behind() -> None:
    suite = _suite(ultrasonic_m=0.0)
    ranges = suite.ultrasonic(0.0, _state(x=10.0, y=20.0, z=0.0))
    ahead, _, _, behind = ranges.ranges_m
    assert ahead == pytest.approx(3.0, abs=0.2)  # wall face at x = 13
    assert behind == ranges.max_range_m


def test_ultrasonic_without_an_echo_reads_exactly_the_maximum() -> None:
    suite = _suite(ultrasonic_m=0.5)  # noise that would put an echo short of 5 m half the time
    for _ in range(20):
        *_, behind = suite.ultrasonic(0.0, _state(x=10.0, y=20.0, z=0.0)).ranges_m
        assert behind == 5.0


def test_the_attitude_and_its_logarithm_agree_with_scipy() -> None:
    state = _state()
    state.yaw_rad, state.pitch_rad, state.roll_rad = 0.7, -0.2, 0.3
    expected = Rotation.from_euler("ZYX", [0.7, -0.2, 0.3])
    assert attitude(state) == pytest.approx(expected.as_matrix(), abs=1e-12)
    step = Rotation.from_rotvec([0.01, -0.02, 0.03])
    assert rotation_vector(step.as_matrix()) == pytest.approx(step.as_rotvec(), abs=1e-12)
