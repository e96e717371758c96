"""Perception's fused estimator on the simulator's physics and sensors, in-process: accuracy
against truth, consistency, and the fault rules (GPS lost, frozen, a jump, NaN, IMU lost)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.perception.config import EstimatorSettings
from services.sim.sensors import SensorOutput
from tests.estimator_scenario import Run, run


@pytest.fixture(scope="module")
def nominal() -> Run:
    return run(70.0)


def _without_gps(start_s: float, end_s: float):  # type: ignore[no-untyped-def]
    def fault(now_s: float, output: SensorOutput) -> SensorOutput:
        if start_s <= now_s < end_s:
            output.gps = []
        return output

    return fault


def test_fused_position_is_at_least_twice_as_good_as_raw_gps(nominal: Run) -> None:
    fused, raw = nominal.position_rms_m(start_s=5.0), nominal.gps_rms_m()
    assert raw > 0.8  # the sensors really are noisy
    assert 2.0 * fused <= raw, (fused, raw)


def test_fused_covariance_is_consistent(nominal: Run) -> None:
    # NEES inside its two-sided 95 % chi-square bounds. The velocity (observed by the wheels
    # and the GPS) for >= 90 % of the steps. The position's error is mostly the GPS's slow
    # error, one draw per run (60 s time constant): a single run's share swings with that
    # draw (78-100 % over seeds), so one seed is held to 80 % and the 90 % is the pooled
    # figure of bench/estimator.py (91.6 % over 20 seeds, docs/perception.md).
    assert nominal.nees_inside_share(start_s=5.0, of="velocity") >= 0.9
    assert nominal.nees_inside_share(start_s=5.0) >= 0.8


def test_in_the_air_the_flight_controllers_estimate_is_fused_and_stays_consistent(
    nominal: Run,
) -> None:
    # Fused in the air only (sensors_in_use says so), with the position and velocity NEES
    # inside their 95 % bounds for >= 90 % of the air steps (seed 1; 10 seeds pooled in
    # docs/perception.md, bench/flight_estimate.py).
    # (After the touch-down at 69 s it stays in use for its 0.5 s timeout.)
    uses = {True: [], False: []}  # type: ignore[var-annotated]
    for time_s, estimate, airborne in zip(
        nominal.times_s, nominal.estimates, nominal.truth_airborne, strict=True
    ):
        if estimate is not None and estimate.estimate is not None and time_s < 69.0:
            uses[airborne].append("flight_controller_estimate" in estimate.estimate.sensors_in_use)
    assert not any(uses[False]) and len(uses[False]) > 1000
    assert sum(uses[True]) >= 0.95 * len(uses[True]) > 1000
    assert nominal.nees_inside_share(of="position", is_air_only=True) >= 0.9
    assert nominal.nees_inside_share(of="velocity", is_air_only=True) >= 0.9
    assert nominal.position_rms_m(is_air_only=True) < 0.25


def test_the_estimate_is_published_ok_on_the_ground_and_in_the_air(nominal: Run) -> None:
    assert all(estimate is not None for estimate in nominal.estimates[5:])
    healths = {estimate.estimate.health for estimate in nominal.estimates[5:] if estimate}  # type: ignore[union-attr]
    assert healths == {"ok"}
    airborne = [estimate.is_airborne for estimate in nominal.estimates if estimate is not None]
    assert any(airborne) and not all(airborne)


def test_gps_lost_for_5_s_stays_bounded_and_is_flagged() -> None:
    result = run(35.0, fault=_without_gps(20.0, 25.0))
    during = [
        estimate
        for time_s, estimate in zip(result.times_s, result.estimates, strict=True)
        if 20.6 <= time_s < 25.0
    ]
    assert all(estimate is not None for estimate in during)
    for estimate in during:
        assert estimate is not None and estimate.estimate is not None
        assert estimate.estimate.health == "degraded"
        assert "gps" not in estimate.estimate.sensors_in_use
    errors = result.errors_m(20.0, 25.5)
    assert float(np.max(np.linalg.norm(errors, axis=1))) < 2.0
    after = result.estimates[-1]
    assert after is not None and after.estimate is not None and after.estimate.health == "ok"


def test_gps_lost_past_the_limit_makes_the_state_invalid_until_it_returns() -> None:
    settings = EstimatorSettings(dead_reckoning_limit_s=3.0)
    result = run(30.0, fault=_without_gps(15.0, 22.0), settings=settings)
    assert result.at(17.5) is not None  # dead reckoning, inside the limit
    assert result.at(18.5) is None  # past 3 s (the last fix was measured at 14.9 s)
    assert result.at(21.5) is None
    assert result.at(23.0) is not None  # started again from the returned GPS


def _corrupt(now_s: float, output: SensorOutput) -> SensorOutput:
    """NaN in every sensor's reading now and then."""
    if int(now_s * 100) % 37 == 0:
        nan = math.nan
        if output.imu is not None:
            samples = list(output.imu.samples)
            samples[0] = msgspec.structs.replace(samples[0], acceleration_m_s2=(nan, 0.0, 9.8))
            output.imu = msgspec.structs.replace(output.imu, samples=samples)
        output.gps = [msgspec.structs.replace(fix, latitude_deg=nan) for fix in output.gps]
        output.magnetometer = [
            msgspec.structs.replace(reading, field_ut=(nan, nan, nan))
            for reading in output.magnetometer
        ]
        output.barometer = [
            msgspec.structs.replace(reading, altitude_m=math.inf) for reading in output.barometer
        ]
    return output


def test_nan_from_any_sensor_never_reaches_the_state() -> None:
    result = run(30.0, fault=_corrupt)
    published = [estimate for estimate in result.estimates if estimate is not None]
    assert len(published) >= len(result.estimates) - 10
    for estimate in published:
        assert all(math.isfinite(value) for value in estimate.position_m + estimate.velocity_m_s)
        assert estimate.estimate is not None
        assert all(math.isfinite(value) for value in estimate.estimate.covariance)
    assert result.position_rms_m(start_s=5.0) < 0.5
    for sensor in ("imu", "gps", "magnetometer", "barometer"):
        assert result.counters[f"{sensor}_not_finite"] > 0, sensor
    assert result.counters["filter_starts"] == 1


def test_a_frozen_gps_is_refused_and_flagged() -> None:
    frozen = {}

    def freeze(now_s: float, output: SensorOutput) -> SensorOutput:
        if now_s >= 15.0 and output.gps:
            held = frozen.setdefault("fix", output.gps[0])
            output.gps = [msgspec.structs.replace(held, stamp_s=fix.stamp_s) for fix in output.gps]
        return output

    result = run(20.0, fault=freeze)
    last = result.estimates[-1]
    assert last is not None and last.estimate is not None
    assert last.estimate.health == "degraded"
    assert "gps: frozen (values repeat)" in last.estimate.faults
    assert float(np.max(np.linalg.norm(result.errors_m(15.0), axis=1))) < 2.0


def test_a_gps_jump_is_gated_out() -> None:
    def jump(now_s: float, output: SensorOutput) -> SensorOutput:
        if 15.0 <= now_s < 17.0:
            output.gps = [
                msgspec.structs.replace(fix, latitude_deg=fix.latitude_deg + 2e-4)  # 22 m north
                for fix in output.gps
            ]
        return output

    result = run(20.0, fault=jump)
    during = result.at(16.5)
    assert during is not None and during.estimate is not None
    assert any("gps: rejected by the gate" in fault for fault in during.estimate.faults)
    assert result.counters["gps_gated"] >= 18  # 20 fixes jumped
    assert float(np.max(np.linalg.norm(result.errors_m(15.0), axis=1))) < 2.0


def test_without_imu_the_state_stands_still_then_is_invalid() -> None:
    def stop_imu(now_s: float, output: SensorOutput) -> SensorOutput:
        if now_s >= 10.0:
            output.imu = None
        return output

    result = run(11.0, fault=stop_imu)
    before, pause = result.at(9.98), result.at(10.3)
    assert before is not None and before.estimate is not None
    assert before.estimate.health == "ok"
    # A pause: degraded, and the stamp stays at the last sample (readers see it age).
    assert pause is not None and pause.estimate is not None
    assert pause.estimate.health == "degraded"
    assert "imu" not in pause.estimate.sensors_in_use
    assert pause.stamp_s < 10.0
    assert result.at(10.55) is None  # past imu_gap_limit_s (0.5 s): withheld


def _restamped(output: SensorOutput, shift_s: float) -> SensorOutput:
    """Every reading of ``output`` stamped ``shift_s`` later (s)."""
    if output.imu is not None:
        output.imu = msgspec.structs.replace(
            output.imu,
            stamp_s=output.imu.stamp_s + shift_s,
            samples=[
                msgspec.structs.replace(sample, stamp_s=sample.stamp_s + shift_s)
                for sample in output.imu.samples
            ],
        )
    for name in ("gps", "magnetometer", "barometer"):
        readings = getattr(output, name)
        setattr(
            output,
            name,
            [msgspec.structs.replace(item, stamp_s=item.stamp_s + shift_s) for item in readings],
        )
    return output


def test_a_lone_far_stamp_on_any_sensor_is_refused_and_the_estimate_carries_on() -> None:
    """A stranger's (or a glitch's) reading stamped far ahead neither moves the estimator's
    clock nor locks the sensor out: the next true reading is taken."""

    def stray(now_s: float, output: SensorOutput) -> SensorOutput:
        if abs(now_s - 15.0) < 1e-9:
            future = _restamped(
                SensorOutput(
                    imu=output.imu,
                    gps=list(output.gps),
                    magnetometer=list(output.magnetometer),
                    barometer=list(output.barometer),
                ),
                1.0e6,
            )
            # The true IMU batch is replaced (lost); the others arrive beside the stray ones.
            output.imu = future.imu
            output.gps += future.gps
            output.magnetometer += future.magnetometer
            output.barometer += future.barometer
        return output

    result = run(20.0, fault=stray)
    assert result.counters["imu_leap"] == 1
    assert result.counters["magnetometer_ahead_of_imu"] >= 1
    assert result.counters["barometer_ahead_of_imu"] >= 1
    assert result.counters["filter_starts"] == 1
    assert all(estimate is not None for estimate in result.estimates[len(result.estimates) // 2 :])
    last = result.estimates[-1]
    assert last is not None and last.estimate is not None and last.estimate.health == "ok"
    assert float(np.max(np.linalg.norm(result.errors_m(15.0), axis=1))) < 1.0


def test_a_clock_reset_starts_the_filter_again_on_the_new_timeline() -> None:
    """The simulator restarted (every sensor's clock 14 s back): the old timeline's stamps
    no longer advance, so the estimator takes the new one at its second reading and starts
    the filter again from the next fix instead of refusing every reading for ever."""
    shift_s = -14.0

    def reset(now_s: float, output: SensorOutput) -> SensorOutput:
        return _restamped(output, shift_s) if now_s >= 15.0 else output

    result = run(
        22.0, fault=reset, sensor_clock=lambda now_s: now_s + (shift_s if now_s >= 15.0 else 0.0)
    )
    assert result.counters["imu_leap"] == 1
    assert result.counters["filter_starts"] == 2
    last = result.estimates[-1]
    assert last is not None and last.estimate is not None and last.estimate.health == "ok"
    assert float(np.max(np.linalg.norm(result.errors_m(17.0), axis=1))) < 1.0


def _attitude_error_deg(result: Run, index: int) -> float:
    """The angle (degrees) between the estimated and the true attitude at ``index``."""
    estimate = result.estimates[index]
    assert estimate is not None
    estimated = Rotation.from_euler(
        "ZYX", [estimate.yaw_rad, estimate.pitch_rad, estimate.roll_rad]
    )
    error = Rotation.from_matrix(result.truth_attitudes[index]) * estimated.inv()
    return math.degrees(float(np.linalg.norm(error.as_rotvec())))


def test_the_imu_lost_while_braking_resets_position_and_velocity_and_keeps_the_attitude() -> None:
    """The IMU lost for 0.7 s while the car brakes from 6 m/s (34.3 s): the next fix after
    it returns sets position and velocity, the attitude and the biases are kept. Levelling
    again on forces that hold the deceleration made the pitch 0.3 rad off with a sigma of
    0.05: every fix was then gated out and the estimate ran 33 m away before it started
    again."""

    def lose_imu(now_s: float, output: SensorOutput) -> SensorOutput:
        if 34.3 <= now_s < 35.0:
            output.imu = None
        return output

    result = run(40.0, fault=lose_imu)
    assert result.counters["filter_starts"] == 1
    assert result.counters["position_resets"] == 1
    assert result.counters["gps_gated"] <= 6, result.counters
    back = result.at(35.2)
    assert back is not None and back.estimate is not None and back.estimate.health == "ok"
    assert float(np.max(np.linalg.norm(result.errors_m(35.05), axis=1))) < 1.0
    assert max(_attitude_error_deg(result, index) for index in range(-240, 0)) < 2.0


def test_a_start_on_a_braking_vehicle_gets_its_heading_back_from_the_magnetometer() -> None:
    """Every sensor's clock reset just after the car braked from 6 m/s (35.5 s): the filter
    starts again on the new timeline, levelled on forces that still hold the deceleration,
    so its heading is off with a sigma it does not deserve and the magnetometer is gated
    out. After ``yaw_reset_after_s`` of that the yaw is reset to the magnetometer's
    heading."""
    shift_s = -14.0

    def reset(now_s: float, output: SensorOutput) -> SensorOutput:
        return _restamped(output, shift_s) if now_s >= 35.5 else output

    result = run(
        43.0, fault=reset, sensor_clock=lambda now_s: now_s + (shift_s if now_s >= 35.5 else 0.0)
    )
    assert result.counters["filter_starts"] == 2
    assert result.counters["yaw_resets"] >= 1
    last = result.estimates[-1]
    assert last is not None and last.estimate is not None and last.estimate.health == "ok"
    assert _attitude_error_deg(result, -1) < 3.0


def test_a_frozen_estimator_catches_up_on_its_backlog_in_the_order_measured() -> None:
    """Perception frozen 1 s on the drive at 6 m/s: the backlog then arrives topic by topic,
    every GPS fix, field and pressure before the IMU samples of their time. They wait for the
    IMU and are fused in order: none is refused, the filter does not start again, and the
    estimate comes back where the car is."""
    result = run(20.0, frozen=(15.0, 16.0))
    for sensor in ("gps", "magnetometer", "barometer"):
        assert result.counters.get(f"{sensor}_ahead_of_imu", 0) == 0, result.counters
        assert result.counters.get(f"{sensor}_gated", 0) <= 2, result.counters
    assert result.counters["filter_starts"] == 1
    assert result.counters["waiting_for_imu_dropped"] == 0
    after = result.at(16.0)
    assert after is not None and after.estimate is not None and after.estimate.health == "ok"
    assert float(np.max(np.linalg.norm(result.errors_m(16.0), axis=1))) < 0.5
