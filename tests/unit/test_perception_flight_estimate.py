"""The flight controller's estimate in perception's filter: its weight against the state's
(the exact posterior of a simple case), and bad estimates (not finite, a jump) refused and
flagged in the air."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from schemas.sensors import FlightControllerEstimate
from services.perception.config import EstimatorSettings
from services.perception.ins import (
    FLIGHT_CONTROLLER_DRIFT,
    POSITION,
    VELOCITY,
    InertialFilter,
    Initial,
)
from tests.estimator_scenario import run


def _filter(settings: EstimatorSettings) -> InertialFilter:
    initial = Initial(
        position_m=np.array([10.0, 20.0, 5.0]),
        velocity_m_s=np.array([1.0, 0.0, 0.0]),
        attitude=Rotation.identity(),
        position_sigma_m=np.array([1.0, 1.0, 1.0]),
        velocity_sigma_m_s=0.3,
        tilt_sigma_rad=0.05,
        yaw_sigma_rad=0.1,
        barometer_offset_m=0.0,
        barometer_offset_sigma_m=0.3,
    )
    return InertialFilter(settings, initial, 0.0)


def test_the_estimate_pulls_position_and_velocity_by_their_variances() -> None:
    # No GPS drift: the position's variance is its 1 m² alone. The estimate's slow error f
    # has 0.5² (0.75² up); it reports f's part plus a white 0.1 m (0.2 m up), and its
    # velocity 0.1 m/s. Position and velocity start uncorrelated, so each axis is a scalar
    # Kalman update of p + f: gain P_pp / (P_pp + P_ff + R).
    settings = EstimatorSettings(gps_drift_m=0.0, flight_controller_drift_m=0.5)
    ins = _filter(settings)
    prior = ins.covariance.copy()
    drift = np.array([0.25, 0.25, 0.5625])
    white = np.array([0.01, 0.01, 0.04])
    position_innovation = np.array([0.6, -0.3, 0.2])
    velocity_innovation = np.array([0.2, 0.1, -0.05])
    result = ins.update_flight_controller(
        0.0,
        np.array([10.0, 20.0, 5.0]) + position_innovation,
        np.array([1.0, 0.0, 0.0]) + velocity_innovation,
        np.diag(drift + white),
        np.eye(3) * 0.01,
    )
    assert result.is_accepted
    position_gain = 1.0 / (1.0 + drift + white)
    velocity_gain = 0.09 / (0.09 + 0.01)
    assert ins.position_m == pytest.approx(
        [10.0, 20.0, 5.0] + position_gain * position_innovation, abs=1e-12
    )
    assert ins.velocity_m_s == pytest.approx(
        [1.0, 0.0, 0.0] + velocity_gain * velocity_innovation, abs=1e-12
    )
    drift_gain = drift / (1.0 + drift + white)
    assert ins.flight_controller_drift_m == pytest.approx(
        drift_gain * position_innovation, abs=1e-12
    )
    posterior = ins.covariance
    assert np.diag(posterior[POSITION, POSITION]) == pytest.approx(1.0 - position_gain, abs=1e-12)
    assert np.diag(posterior[VELOCITY, VELOCITY]) == pytest.approx(
        0.09 * (1.0 - velocity_gain), abs=1e-12
    )
    # p and f now anticorrelated: the estimate measured their sum.
    assert np.diag(posterior[POSITION, FLIGHT_CONTROLLER_DRIFT]) == pytest.approx(
        -drift / (1.0 + drift + white), abs=1e-12
    )
    assert np.diag(prior[FLIGHT_CONTROLLER_DRIFT, FLIGHT_CONTROLLER_DRIFT]) == pytest.approx(
        drift, abs=1e-15
    )


def test_a_reported_covariance_below_the_slow_error_is_floored() -> None:
    # An autopilot claiming 0.1 m while f alone is 0.5 m: the white part is floored at
    # flight_controller_noise_floor_m (0.03 m), not zero or negative.
    settings = EstimatorSettings(gps_drift_m=0.0, flight_controller_drift_m=0.5)
    ins = _filter(settings)
    ins.update_flight_controller(
        0.0, np.array([11.0, 20.0, 5.0]), np.array([1.0, 0.0, 0.0]), np.eye(3) * 0.01, np.eye(3)
    )
    floor = 0.03**2
    assert ins.position_m[0] == pytest.approx(10.0 + 1.0 / (1.0 + 0.25 + floor), abs=1e-12)


def test_bad_estimates_in_the_air_are_refused_and_flagged_and_never_reach_the_state() -> None:
    # The flight starts at 40 s (tests/estimator_scenario.py). From 45 s every third estimate
    # is NaN; from 50 to 51 s they jump 20 m east.
    seen = {"count": 0}

    def corrupt(now_s: float, estimate: FlightControllerEstimate) -> FlightControllerEstimate:
        if 50.0 <= now_s < 51.0:
            x, y, z = estimate.position_m
            return msgspec.structs.replace(estimate, position_m=(x + 20.0, y, z))
        if now_s >= 45.0:
            seen["count"] += 1
            if seen["count"] % 3 == 0:
                return msgspec.structs.replace(estimate, velocity_m_s=(math.nan, 0.0, 0.0))
        return estimate

    result = run(52.0, flight_estimate_fault=corrupt)
    assert result.counters["flight_controller_estimate_not_finite"] >= 10
    assert result.counters["flight_controller_estimate_gated"] >= 9
    for estimate in result.estimates[5:]:
        assert estimate is not None and estimate.estimate is not None
        assert all(math.isfinite(value) for value in estimate.estimate.covariance)
    jumped = result.at(50.95)
    assert jumped is not None and jumped.estimate is not None
    assert "flight_controller_estimate" not in jumped.estimate.sensors_in_use
    assert any(
        fault.startswith("flight_controller_estimate: rejected by the gate")
        for fault in jumped.estimate.faults
    )
    assert float(np.max(np.linalg.norm(result.errors_m(45.0), axis=1))) < 0.6
    flying = result.at(47.0)
    assert flying is not None and flying.estimate is not None
    assert "flight_controller_estimate" in flying.estimate.sensors_in_use
