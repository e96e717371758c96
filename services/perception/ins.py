"""An error-state extended Kalman filter of an inertial navigation system (pure).

The nominal state integrates the IMU: position p and velocity v (world ENU, m, m/s), the
body-to-world attitude R (body forward, left, up), the accelerometer and gyroscope biases,
the GPS's slow error g (m), the barometer's drift d (m) and the magnetometer's heading
error h (rad: what its hard-iron residue does to the heading, which changes as the vehicle
turns, so a slow Gauss-Markov error rather than a constant) and the flight controller's
estimate's slow error f (m, Gauss-Markov as g: an EKF follows its own GNSS's slow error, so
its errors at 10 Hz are far from independent). The filter (filterpy's
``ExtendedKalmanFilter``: covariance prediction and the Joseph-form update) estimates the
23-dimensional error of it,

    [δp, δv, δθ (body-frame attitude error, R_true = R · Exp(δθ)), δb_a, δb_g, δg, δd, δh,
     δf],

which is folded into the nominal state after every update and reset to zero. Measurements:
GPS position (p + g) and velocity, barometric altitude (p_z + d), magnetometer heading (the
yaw of R plus h), the wheels' body-frame velocity (speed forward, no sideslip, no vertical speed)
and yaw rate (speed and steering through the bicycle model) and, on the wheels, the
ground's height (z = 0), and the flight controller's own estimate (position p + f and
velocity, with the covariance it reports less f's part),
each gated by its innovation's squared Mahalanobis distance against a chi-square quantile.
A GPS fix is stamped when it was measured and arrives later: its innovation is formed with
the nominal state kept in a short history at that stamp, and the correction applies now (the
error state changes slowly over a latency of a tenth of a second).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from schemas.vehicle_description import GRAVITY_M_S2
from services.perception.config import EstimatorSettings

POSITION, VELOCITY, ATTITUDE = slice(0, 3), slice(3, 6), slice(6, 9)
ACCELEROMETER_BIAS, GYROSCOPE_BIAS, GPS_DRIFT = slice(9, 12), slice(12, 15), slice(15, 18)
BAROMETER_DRIFT = 18
HEADING_BIAS = 19
FLIGHT_CONTROLLER_DRIFT = slice(20, 23)
STATE_SIZE = 23
HISTORY_SIZE = 256
"""Nominal states kept for delayed fixes: 1.28 s of a 200 Hz IMU."""
_GRAVITY = np.array([0.0, 0.0, -GRAVITY_M_S2])


def skew(vector: np.ndarray) -> np.ndarray:
    """The cross-product matrix of ``vector``: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def yaw_of(matrix: np.ndarray) -> float:
    """The yaw (rad, about up, from east) of a body-to-world rotation matrix."""
    return math.atan2(matrix[1, 0], matrix[0, 0])


def exp_rotation(rotation_vector: np.ndarray) -> np.ndarray:
    """The rotation matrix of ``rotation_vector`` (axis times angle, rad): Rodrigues'
    formula, for the per-sample steps (scipy's ``Rotation`` for the rest)."""
    angle = math.sqrt(float(rotation_vector @ rotation_vector))
    cross = skew(rotation_vector)
    if angle < 1e-9:
        return np.eye(3) + cross
    return (
        np.eye(3)
        + math.sin(angle) / angle * cross
        + (1.0 - math.cos(angle)) / (angle * angle) * (cross @ cross)
    )


def wrap(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Initial:
    """Where the filter starts: position, velocity, attitude and their 1-sigma errors, and
    the barometer's offset from the GPS altitude (m) with the 1-sigma of the barometer's own
    reading (the altitude's error adds to it)."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    attitude: Rotation
    position_sigma_m: np.ndarray
    velocity_sigma_m_s: float
    tilt_sigma_rad: float
    yaw_sigma_rad: float
    barometer_offset_m: float
    barometer_offset_sigma_m: float


@dataclass(frozen=True)
class UpdateResult:
    """One measurement's fate: accepted or gated out, with its squared Mahalanobis distance."""

    is_accepted: bool
    distance_squared: float


class InertialFilter:
    """The error-state EKF; ``predict`` per IMU sample, ``update_*`` per measurement."""

    def __init__(self, settings: EstimatorSettings, initial: Initial, stamp_s: float) -> None:
        self.settings = settings
        self.position_m = initial.position_m.astype(float).copy()
        self.velocity_m_s = initial.velocity_m_s.astype(float).copy()
        self.rotation = initial.attitude.as_matrix()
        """The attitude R as a matrix: scipy's ``Rotation`` costs tens of µs a call, too
        much 200 times a second; it serves the start, the output and the corrections."""
        self.accelerometer_bias_m_s2 = np.zeros(3)
        self.gyroscope_bias_rad_s = np.zeros(3)
        self.gps_drift_m = np.zeros(3)
        self.barometer_drift_m = float(initial.barometer_offset_m)
        self.heading_bias_rad = 0.0
        self.flight_controller_drift_m = np.zeros(3)
        self.stamp_s = stamp_s
        self.angular_rate_rad_s = np.zeros(3)
        """The latest bias-corrected body rate (rad/s)."""
        self._filter = ExtendedKalmanFilter(dim_x=STATE_SIZE, dim_z=1)
        drift = self._drift_sigma_m()
        variances = np.zeros(STATE_SIZE)
        variances[POSITION] = initial.position_sigma_m**2 + drift**2
        variances[VELOCITY] = initial.velocity_sigma_m_s**2
        variances[ATTITUDE] = (initial.tilt_sigma_rad**2,) * 2 + (initial.yaw_sigma_rad**2,)
        variances[ACCELEROMETER_BIAS] = settings.initial_accelerometer_bias_m_s2**2
        variances[GYROSCOPE_BIAS] = settings.initial_gyroscope_bias_rad_s**2
        variances[GPS_DRIFT] = drift**2
        variances[FLIGHT_CONTROLLER_DRIFT] = self._flight_controller_drift_sigma_m() ** 2
        # The barometer's offset is taken against the first fix's altitude: it carries the
        # altitude's error, with the opposite sign (their sum is the barometer's reading).
        variances[BAROMETER_DRIFT] = initial.barometer_offset_sigma_m**2 + variances[2]
        covariance = np.diag(variances)
        # The first fix holds the drift: the position's error is minus the drift's.
        covariance[POSITION, GPS_DRIFT] = covariance[GPS_DRIFT, POSITION] = -np.diag(drift**2)
        covariance[2, BAROMETER_DRIFT] = covariance[BAROMETER_DRIFT, 2] = -variances[2]
        covariance[GPS_DRIFT.start + 2, BAROMETER_DRIFT] = drift[2] ** 2
        covariance[BAROMETER_DRIFT, GPS_DRIFT.start + 2] = drift[2] ** 2
        # The heading came from the magnetometer: its error is minus the magnetometer's.
        heading = settings.magnetometer_bias_rad**2
        covariance[HEADING_BIAS, HEADING_BIAS] = heading
        covariance[ATTITUDE.start + 2, HEADING_BIAS] = -heading
        covariance[HEADING_BIAS, ATTITUDE.start + 2] = -heading
        self._filter.P = covariance
        self._gates = {
            size: float(chi2.ppf(settings.gate_probability, size)) for size in range(1, 7)
        }
        self._history_stamps_s = np.full(HISTORY_SIZE, -np.inf)
        self._history_positions_m = np.zeros((HISTORY_SIZE, 3))
        self._history_velocities_m_s = np.zeros((HISTORY_SIZE, 3))
        self._history_next = 0
        self._remember()

    def _drift_sigma_m(self) -> np.ndarray:
        drift = self.settings.gps_drift_m
        return np.array([drift, drift, 1.5 * drift])

    def _flight_controller_drift_sigma_m(self) -> np.ndarray:
        drift = self.settings.flight_controller_drift_m
        return np.array([drift, drift, 1.5 * drift])

    @property
    def attitude(self) -> Rotation:
        """The attitude R (body to world)."""
        return Rotation.from_matrix(self.rotation)

    @property
    def covariance(self) -> np.ndarray:
        """The error state's covariance (23 x 23)."""
        return np.asarray(self._filter.P)

    def world_covariance(self) -> np.ndarray:
        """The 9 x 9 covariance of (position, velocity, attitude error about world axes)."""
        transform = np.zeros((9, STATE_SIZE))
        transform[0:3, POSITION] = np.eye(3)
        transform[3:6, VELOCITY] = np.eye(3)
        transform[6:9, ATTITUDE] = self.rotation
        covariance = transform @ self.covariance @ transform.T
        return 0.5 * (covariance + covariance.T)

    def is_finite(self) -> bool:
        """Whether every number of the state and its covariance is finite."""
        return bool(
            np.all(np.isfinite(self.covariance))
            and np.all(np.isfinite(self.position_m))
            and np.all(np.isfinite(self.velocity_m_s))
            and np.all(np.isfinite(self.rotation))
        )

    # --- prediction ----------------------------------------------------------------------

    def predict(self, samples: list[tuple[float, np.ndarray, np.ndarray]]) -> None:
        """Integrate IMU samples (stamp s, body-frame specific force m/s², angular rate
        rad/s; oldest first), each into the nominal state, then the covariance once over
        them all with their mean force and rate (first order over the batch's 10-30 ms:
        the covariance costs most, and the nominal state carries the accuracy)."""
        start_s, start_rotation = self.stamp_s, self.rotation
        force_sum, rate_sum, count = np.zeros(3), np.zeros(3), 0
        for stamp_s, specific_force_m_s2, rate_rad_s in samples:
            dt = stamp_s - self.stamp_s
            if dt <= 0.0:
                continue
            force = specific_force_m_s2 - self.accelerometer_bias_m_s2
            rate = rate_rad_s - self.gyroscope_bias_rad_s
            rotation = self.rotation
            acceleration = rotation @ force + _GRAVITY
            self.position_m = (
                self.position_m + self.velocity_m_s * dt + 0.5 * acceleration * dt * dt
            )
            self.velocity_m_s = self.velocity_m_s + acceleration * dt
            self.rotation = rotation @ exp_rotation(rate * dt)
            self.angular_rate_rad_s = rate
            self.stamp_s = stamp_s
            self._remember()
            force_sum += force
            rate_sum += rate
            count += 1
        if count:
            self._propagate(
                self.stamp_s - start_s, start_rotation, force_sum / count, rate_sum / count
            )

    def _propagate(
        self, dt: float, rotation: np.ndarray, force: np.ndarray, rate: np.ndarray
    ) -> None:
        """The error state's covariance over ``dt`` (s) at ``rotation`` with the bias-
        corrected ``force`` and ``rate``; the GPS drift decays with it."""
        settings = self.settings
        decay = math.exp(-dt / settings.gps_drift_time_constant_s)
        self.gps_drift_m = self.gps_drift_m * decay
        heading_decay = math.exp(-dt / settings.magnetometer_bias_time_constant_s)
        self.heading_bias_rad *= heading_decay
        flight_decay = math.exp(-dt / settings.flight_controller_drift_time_constant_s)
        self.flight_controller_drift_m = self.flight_controller_drift_m * flight_decay
        transition = np.eye(STATE_SIZE)
        transition[POSITION, VELOCITY] = np.eye(3) * dt
        transition[VELOCITY, ATTITUDE] = -rotation @ skew(force) * dt
        transition[VELOCITY, ACCELEROMETER_BIAS] = -rotation * dt
        transition[ATTITUDE, ATTITUDE] = exp_rotation(-rate * dt)
        transition[ATTITUDE, GYROSCOPE_BIAS] = -np.eye(3) * dt
        transition[GPS_DRIFT, GPS_DRIFT] = np.eye(3) * decay
        transition[HEADING_BIAS, HEADING_BIAS] = heading_decay
        transition[FLIGHT_CONTROLLER_DRIFT, FLIGHT_CONTROLLER_DRIFT] = np.eye(3) * flight_decay
        noise = np.zeros(STATE_SIZE)
        noise[VELOCITY] = settings.accelerometer_noise_density_m_s2_per_sqrt_hz**2 * dt
        noise[ATTITUDE] = settings.gyroscope_noise_density_rad_s_per_sqrt_hz**2 * dt
        noise[ACCELEROMETER_BIAS] = settings.accelerometer_bias_walk_m_s3_per_sqrt_hz**2 * dt
        noise[GYROSCOPE_BIAS] = settings.gyroscope_bias_walk_rad_s2_per_sqrt_hz**2 * dt
        noise[GPS_DRIFT] = self._drift_sigma_m() ** 2 * (1.0 - decay * decay)
        noise[BAROMETER_DRIFT] = settings.barometer_drift_m_per_sqrt_s**2 * dt
        noise[HEADING_BIAS] = settings.magnetometer_bias_rad**2 * (1.0 - heading_decay**2)
        noise[FLIGHT_CONTROLLER_DRIFT] = self._flight_controller_drift_sigma_m() ** 2 * (
            1.0 - flight_decay**2
        )
        self._filter.F = transition
        self._filter.Q = np.diag(noise)
        self._filter.x = np.zeros((STATE_SIZE, 1))
        self._filter.predict()

    def _remember(self) -> None:
        index = self._history_next
        self._history_stamps_s[index] = self.stamp_s
        self._history_positions_m[index] = self.position_m
        self._history_velocities_m_s[index] = self.velocity_m_s
        self._history_next = (index + 1) % HISTORY_SIZE

    def _at(self, stamp_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The nominal position and velocity at ``stamp_s`` (the closest kept; now if the
        stamp is newer than the state)."""
        if stamp_s >= self.stamp_s:
            return self.position_m, self.velocity_m_s
        index = int(np.argmin(np.abs(self._history_stamps_s - stamp_s)))
        return self._history_positions_m[index], self._history_velocities_m_s[index]

    # --- updates -------------------------------------------------------------------------

    def _update(
        self, innovation: np.ndarray, jacobian: np.ndarray, noise: np.ndarray
    ) -> UpdateResult:
        """Gate, then update with ``innovation`` (measured minus predicted), its Jacobian in
        the error state and its noise covariance; fold the correction into the state."""
        covariance = self.covariance
        system = jacobian @ covariance @ jacobian.T + noise
        try:
            distance = float(innovation @ np.linalg.solve(system, innovation))
        except np.linalg.LinAlgError:
            return UpdateResult(False, math.inf)
        if not math.isfinite(distance) or distance > self._gates[len(innovation)]:
            return UpdateResult(False, distance)
        ekf = self._filter
        ekf.x = np.zeros((STATE_SIZE, 1))
        ekf.update(
            innovation.reshape(-1, 1),
            HJacobian=lambda _x: jacobian,
            Hx=lambda _x: np.zeros((len(innovation), 1)),
            R=noise,
        )
        self._inject(np.asarray(ekf.x).ravel())
        return UpdateResult(True, distance)

    def _inject(self, correction: np.ndarray) -> None:
        self.position_m = self.position_m + correction[POSITION]
        self.velocity_m_s = self.velocity_m_s + correction[VELOCITY]
        rotation = self.rotation @ exp_rotation(correction[ATTITUDE])
        # One step towards the nearest rotation matrix: rounding must not build up.
        self.rotation = rotation @ (1.5 * np.eye(3) - 0.5 * rotation.T @ rotation)
        self.accelerometer_bias_m_s2 = self.accelerometer_bias_m_s2 + correction[ACCELEROMETER_BIAS]
        self.gyroscope_bias_rad_s = self.gyroscope_bias_rad_s + correction[GYROSCOPE_BIAS]
        self.gps_drift_m = self.gps_drift_m + correction[GPS_DRIFT]
        self.barometer_drift_m += float(correction[BAROMETER_DRIFT])
        self.heading_bias_rad += float(correction[HEADING_BIAS])
        self.flight_controller_drift_m = (
            self.flight_controller_drift_m + correction[FLIGHT_CONTROLLER_DRIFT]
        )
        # The kept states move with the estimate, so later delayed fixes compare alike.
        self._history_positions_m += correction[POSITION]
        self._history_velocities_m_s += correction[VELOCITY]

    def update_gps_position(
        self, stamp_s: float, position_m: np.ndarray, sigma_m: np.ndarray
    ) -> UpdateResult:
        """A fix's ENU position (m) measured at ``stamp_s``, 1-sigma per axis (m)."""
        past_position, _ = self._at(stamp_s)
        innovation = position_m - (past_position + self.gps_drift_m)
        jacobian = np.zeros((3, STATE_SIZE))
        jacobian[:, POSITION] = np.eye(3)
        jacobian[:, GPS_DRIFT] = np.eye(3)
        return self._update(innovation, jacobian, np.diag(sigma_m**2))

    def update_gps_velocity(
        self, stamp_s: float, velocity_m_s: np.ndarray, sigma_m_s: float
    ) -> UpdateResult:
        """A fix's ENU velocity (m/s) measured at ``stamp_s``, 1-sigma per axis: all three
        components, or only east and north when ``velocity_m_s`` has two."""
        _, past_velocity = self._at(stamp_s)
        axes = len(velocity_m_s)
        jacobian = np.zeros((axes, STATE_SIZE))
        jacobian[:, VELOCITY] = np.eye(3)[:axes]
        innovation = velocity_m_s - past_velocity[:axes]
        return self._update(innovation, jacobian, np.eye(axes) * sigma_m_s**2)

    def update_barometer(self, altitude_m: float) -> UpdateResult:
        """A barometric altitude (m above the world origin, drift included)."""
        jacobian = np.zeros((1, STATE_SIZE))
        jacobian[0, 2] = 1.0
        jacobian[0, BAROMETER_DRIFT] = 1.0
        predicted = self.position_m[2] + self.barometer_drift_m
        sigma = self.settings.barometer_altitude_m
        return self._update(np.array([altitude_m - predicted]), jacobian, np.array([[sigma**2]]))

    def update_heading(self, yaw_rad: float) -> UpdateResult:
        """A magnetic heading (rad, the yaw it implies): the yaw plus the magnetometer's
        heading error."""
        matrix = self.rotation
        horizontal = matrix[0, 0] ** 2 + matrix[1, 0] ** 2
        jacobian = np.zeros((1, STATE_SIZE))
        for axis in range(3):
            # d(yaw)/d(δθ_axis) of R · Exp(δθ), from yaw = atan2(R10, R00).
            derivative = matrix @ skew(np.eye(3)[axis])
            jacobian[0, 6 + axis] = (
                matrix[0, 0] * derivative[1, 0] - matrix[1, 0] * derivative[0, 0]
            ) / max(horizontal, 1e-9)
        jacobian[0, HEADING_BIAS] = 1.0
        innovation = np.array([wrap(yaw_rad - yaw_of(self.rotation) - self.heading_bias_rad)])
        sigma = self.settings.magnetometer_heading_rad
        return self._update(innovation, jacobian, np.array([[sigma**2]]))

    def reset_yaw(self, yaw_rad: float, sigma_rad: float) -> None:
        """Set the yaw to ``yaw_rad`` (rad, from east; the tilt kept), its 1-sigma to
        ``sigma_rad`` and its correlations to nothing: the heading the filter held was wrong
        with a confidence it did not deserve (the magnetometer gated out for long)."""
        turn = wrap(yaw_rad - yaw_of(self.rotation))
        cosine, sine = math.cos(turn), math.sin(turn)
        about_up = np.array([[cosine, -sine, 0.0], [sine, cosine, 0.0], [0.0, 0.0, 1.0]])
        self.rotation = about_up @ self.rotation
        # The attitude error is in the body frame: in world axes its third row is the yaw's.
        to_world = np.eye(STATE_SIZE)
        to_world[ATTITUDE, ATTITUDE] = self.rotation
        covariance = to_world @ self.covariance @ to_world.T
        yaw = ATTITUDE.start + 2
        covariance[yaw, :] = covariance[:, yaw] = 0.0
        covariance[yaw, yaw] = sigma_rad**2
        covariance = to_world.T @ covariance @ to_world
        self._filter.P = 0.5 * (covariance + covariance.T)

    def reset_position_velocity(
        self,
        stamp_s: float,
        position_m: np.ndarray,
        velocity_m_s: np.ndarray,
        position_sigma_m: np.ndarray,
        velocity_sigma_m_s: float,
        attitude_growth_rad: float,
    ) -> None:
        """Set the position and velocity to a GPS fix's (ENU, m and m/s, measured at
        ``stamp_s``, s, carried to now by what the IMU integrated since; the GPS's slow
        error taken off, as the fix carries it), with their 1-sigma (per axis), and widen
        the attitude's 1-sigma by ``attitude_growth_rad`` about every axis: after the IMU
        was lost for long, what was integrated across the gap is not worth keeping, while
        the attitude and the biases still are (PX4's EKF2 resets its position and velocity
        to the GPS alike). The position's error is then the fix's noise less the slow
        error's: its correlations are minus the slow error's."""
        covariance = self.covariance.copy()
        drift_rows = covariance[GPS_DRIFT, :].copy()
        covariance[POSITION, :] = -drift_rows
        covariance[:, POSITION] = -drift_rows.T
        covariance[POSITION, POSITION] = (
            np.diag(position_sigma_m**2) + covariance[GPS_DRIFT, GPS_DRIFT]
        )
        covariance[VELOCITY, :] = 0.0
        covariance[:, VELOCITY] = 0.0
        covariance[VELOCITY, VELOCITY] = np.eye(3) * velocity_sigma_m_s**2
        covariance[ATTITUDE, ATTITUDE] += np.eye(3) * attitude_growth_rad**2
        self._filter.P = 0.5 * (covariance + covariance.T)
        past_position, past_velocity = self._at(stamp_s)
        position = position_m - self.gps_drift_m + (self.position_m - past_position)
        velocity_m_s = velocity_m_s + (self.velocity_m_s - past_velocity)
        # The kept states move with the estimate, as after an update (``_inject``).
        self._history_positions_m += position - self.position_m
        self._history_velocities_m_s += velocity_m_s - self.velocity_m_s
        self.position_m = position.astype(float)
        self.velocity_m_s = velocity_m_s.astype(float).copy()

    def update_wheels(
        self, speed_m_s: float, yaw_rate_rad_s: float, yaw_rate_sigma_rad_s: float
    ) -> UpdateResult:
        """The wheels on the ground, in one update: body velocity (forward ``speed_m_s``, no
        sideslip, no climb); the yaw rate (rad/s) speed and steering give through the
        bicycle model against the gyroscope's latest rate about up less its bias
        (``yaw_rate_sigma_rad_s`` includes the gyroscope sample's own noise); and the
        height, the world's ground at z = 0 (design §5)."""
        matrix = self.rotation
        body_velocity = matrix.T @ self.velocity_m_s
        jacobian = np.zeros((5, STATE_SIZE))
        jacobian[0:3, VELOCITY] = matrix.T
        jacobian[0:3, ATTITUDE] = skew(body_velocity)
        jacobian[3, GYROSCOPE_BIAS.start + 2] = -1.0
        jacobian[4, 2] = 1.0
        settings = self.settings
        sideslip = settings.wheel_sideslip_m_s**2
        noise = np.diag(
            [
                settings.wheel_speed_m_s**2,
                sideslip,
                sideslip,
                yaw_rate_sigma_rad_s**2,
                settings.ground_height_m**2,
            ]
        )
        innovation = np.concatenate(
            [
                np.array([speed_m_s, 0.0, 0.0]) - body_velocity,
                [yaw_rate_rad_s - self.angular_rate_rad_s[2], -self.position_m[2]],
            ]
        )
        return self._update(innovation, jacobian, noise)

    def update_flight_controller(
        self,
        stamp_s: float,
        position_m: np.ndarray,
        velocity_m_s: np.ndarray,
        position_covariance_m2: np.ndarray,
        velocity_covariance_m2_s2: np.ndarray,
    ) -> UpdateResult:
        """The flight controller's estimate of position (m) and velocity (m/s) at
        ``stamp_s``, with the covariances it reports (3 x 3 each). The position measures p + f:
        its covariance less f's stationary part is the white rest (its eigenvalues floored
        at ``flight_controller_noise_floor_m`` squared: an autopilot's reported covariance is
        its belief, and one below f's would otherwise be no covariance at all)."""
        past_position, past_velocity = self._at(stamp_s)
        innovation = np.concatenate(
            [
                position_m - (past_position + self.flight_controller_drift_m),
                velocity_m_s - past_velocity,
            ]
        )
        jacobian = np.zeros((6, STATE_SIZE))
        jacobian[0:3, POSITION] = np.eye(3)
        jacobian[0:3, FLIGHT_CONTROLLER_DRIFT] = np.eye(3)
        jacobian[3:6, VELOCITY] = np.eye(3)
        white = position_covariance_m2 - np.diag(self._flight_controller_drift_sigma_m() ** 2)
        values, vectors = np.linalg.eigh(0.5 * (white + white.T))
        floor = self.settings.flight_controller_noise_floor_m**2
        noise = np.zeros((6, 6))
        noise[0:3, 0:3] = vectors @ np.diag(np.maximum(values, floor)) @ vectors.T
        noise[3:6, 3:6] = 0.5 * (velocity_covariance_m2_s2 + velocity_covariance_m2_s2.T)
        return self._update(innovation, jacobian, noise)
