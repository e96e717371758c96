"""The simulated autopilot's own navigation estimate (pure): the truth plus its EKF's errors.

A flight controller reports what its EKF believes, not the truth: here, per axis, a slow
drift (a Gauss-Markov error of ``drift_time_constant_s``, as an EKF follows its own GNSS's
slow error) plus white noise on the position, white noise on the velocity and the attitude,
and the covariance that describes exactly those errors (the stationary variances: a
consistent EKF's). The drift is drawn exactly for any interval between two samples, so the
estimate is sampled only when the autopilot sends it. Its generator is its own
(``default_rng([seed, ESTIMATE_STREAM])``, the sensors' seed): the other simulated sensors
draw as before, and these errors are independent of theirs (an autopilot with a receiver of
its own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from schemas.base import NonNegative, Positive
from services.sim.physics import VehicleStateVector

ESTIMATE_STREAM = 2
"""The estimate's generator is ``default_rng([seed, ESTIMATE_STREAM])``."""


class EstimateErrorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The autopilot's estimate errors (1 sigma; "horizontal" per axis): the position's slow
    drift and its time constant, the position's, velocity's and attitude's white noise."""

    horizontal_drift_m: NonNegative = 0.3
    vertical_drift_m: NonNegative = 0.45
    drift_time_constant_s: Positive = 60.0
    horizontal_noise_m: NonNegative = 0.1
    vertical_noise_m: NonNegative = 0.15
    horizontal_velocity_noise_m_s: NonNegative = 0.05
    vertical_velocity_noise_m_s: NonNegative = 0.08
    tilt_noise_rad: NonNegative = 0.01
    yaw_noise_rad: NonNegative = 0.02


@dataclass(frozen=True)
class EstimateSample:
    """One estimate (world ENU; attitude as ``VehicleState``'s) and its covariances."""

    stamp_s: float
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    position_covariance_m2: np.ndarray
    velocity_covariance_m2_s2: np.ndarray
    attitude_covariance_rad2: np.ndarray


class AutopilotEstimate:
    """The estimate at any time, from the physics state then (``at``)."""

    def __init__(self, settings: EstimateErrorSettings, seed: int) -> None:
        self.settings = settings
        self._random = np.random.default_rng([seed, ESTIMATE_STREAM])
        s = settings
        self._drift_sigma_m = np.array([s.horizontal_drift_m] * 2 + [s.vertical_drift_m])
        self._noise_sigma_m = np.array([s.horizontal_noise_m] * 2 + [s.vertical_noise_m])
        self._velocity_sigma_m_s = np.array(
            [s.horizontal_velocity_noise_m_s] * 2 + [s.vertical_velocity_noise_m_s]
        )
        self._attitude_sigma_rad = np.array([s.tilt_noise_rad] * 2 + [s.yaw_noise_rad])
        self._drift_m = self._random.normal(0.0, 1.0, 3) * self._drift_sigma_m
        self._drift_s: float | None = None

    def at(self, now_s: float, state: VehicleStateVector) -> EstimateSample:
        """The estimate at ``now_s`` (s, not before the previous one) of the physics
        ``state``."""
        if self._drift_s is not None and now_s > self._drift_s:
            decay = math.exp(-(now_s - self._drift_s) / self.settings.drift_time_constant_s)
            step = self._random.normal(0.0, 1.0, 3) * self._drift_sigma_m
            self._drift_m = self._drift_m * decay + step * math.sqrt(1.0 - decay * decay)
        self._drift_s = now_s
        noise = self._random.normal(0.0, 1.0, 9)
        position = state.position_m + self._drift_m + noise[0:3] * self._noise_sigma_m
        velocity = state.velocity_m_s + noise[3:6] * self._velocity_sigma_m_s
        roll, pitch, yaw = (
            np.array([state.roll_rad, state.pitch_rad, state.yaw_rad])
            + noise[6:9] * self._attitude_sigma_rad
        )
        return EstimateSample(
            stamp_s=now_s,
            position_m=position,
            velocity_m_s=velocity,
            roll_rad=float(roll),
            pitch_rad=float(pitch),
            yaw_rad=math.remainder(float(yaw), 2.0 * math.pi),
            position_covariance_m2=np.diag(self._drift_sigma_m**2 + self._noise_sigma_m**2),
            velocity_covariance_m2_s2=np.diag(self._velocity_sigma_m_s**2),
            attitude_covariance_rad2=np.diag(self._attitude_sigma_rad**2),
        )
