"""A drive and a flight of the simulator's physics and sensors, fed to perception's estimator
in-process (pure logic, no bus), with the truth kept beside for judging.

The wheels' and the flight controller's states are built from the physics as the VCU and the
autopilot report them (speed and steering with a little noise; the landed state), and the
flight controller's own estimate as the simulated autopilot draws it (10 Hz, its own errors).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from landlib.geodesy import geodetic_to_enu
from landlib.world import rasterise
from schemas.sensors import FlightControllerEstimate, GpsFix
from schemas.vehicle import FlightState, GroundState, VehicleState
from schemas.world import World, decode_world
from services.perception.config import EstimatorSettings
from services.perception.estimator import StateEstimator
from services.sim.autopilot_estimate import AutopilotEstimate, EstimateErrorSettings
from services.sim.physics import Physics, PlantDeviation
from services.sim.sensors import SensorOutput, SensorSettings, SensorSuite, attitude
from tests.vehicle_support import VEHICLE

ORIGIN = (31.3, 120.6, 10.0)
WORLD: World = decode_world(
    b'{"name":"open","size_m":[300,200,40],"resolution_m":1.0,'
    b'"obstacles":[{"type":"box","min_m":[60,70,0],"max_m":[80,80,15]}]}'
)
"""Open ground with one building, which the drive passes (GPS multipath)."""
PHYSICS_RATE_HZ = 100.0
OUTPUT_RATE_HZ = 50.0

Fault = Callable[[float, SensorOutput], SensorOutput]
"""Changes what the estimator hears at a time (s): drop or corrupt readings."""
EstimateFault = Callable[[float, FlightControllerEstimate], FlightControllerEstimate]
"""Changes the flight controller's estimate at a time (s)."""


@dataclass
class Run:
    """What one scenario produced: the estimates and the truth beside them at 50 Hz, every
    GPS fix's error (m) against the truth at its stamp."""

    times_s: list[float] = field(default_factory=list)
    estimates: list[VehicleState | None] = field(default_factory=list)
    truths: list[np.ndarray] = field(default_factory=list)
    truth_velocities: list[np.ndarray] = field(default_factory=list)
    truth_attitudes: list[np.ndarray] = field(default_factory=list)
    """Body-to-world rotation matrices."""
    truth_airborne: list[bool] = field(default_factory=list)
    gps_errors_m: list[np.ndarray] = field(default_factory=list)
    estimator_cpu_s: float = 0.0
    counters: dict[str, int] = field(default_factory=dict)
    """The estimator's counters at the end (refused readings by sensor and rule)."""
    """CPU time (s) spent in the estimator (readings in, states out)."""

    def at(self, time_s: float) -> VehicleState | None:
        """The estimate published nearest ``time_s`` (None: none, or invalid)."""
        index = int(np.argmin(np.abs(np.array(self.times_s) - time_s)))
        return self.estimates[index]

    def errors_m(
        self, start_s: float = 0.0, end_s: float = math.inf, is_air_only: bool = False
    ) -> np.ndarray:
        """Position errors (estimate minus truth, m) of the published estimates in the span
        (``is_air_only``: of those while the vehicle flew)."""
        return np.array(
            [
                np.array(estimate.position_m) - truth
                for time_s, estimate, truth, airborne in zip(
                    self.times_s, self.estimates, self.truths, self.truth_airborne, strict=True
                )
                if estimate is not None
                and start_s <= time_s <= end_s
                and (airborne or not is_air_only)
            ]
        )

    def position_rms_m(self, start_s: float = 0.0, is_air_only: bool = False) -> float:
        """3D position RMS error (m) from ``start_s``."""
        errors = self.errors_m(start_s, is_air_only=is_air_only)
        return float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))

    def gps_rms_m(self) -> float:
        """The raw GPS fixes' 3D RMS error (m)."""
        errors = np.array(self.gps_errors_m)
        return float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))

    def nees_inside_share(
        self, start_s: float = 0.0, of: str = "position", is_air_only: bool = False
    ) -> float:
        """The share of estimates whose NEES of ``of`` lies inside its two-sided 95 %
        chi-square bounds: "position" or "velocity" (3 degrees of freedom), or "state" (the
        published 9: position, velocity, attitude error about the world's axes);
        ``is_air_only``: of the estimates while the vehicle flew."""
        blocks = {"position": slice(0, 3), "velocity": slice(3, 6), "state": slice(0, 9)}
        block = blocks[of]
        size = block.stop - block.start
        low, high = chi2.ppf(0.025, size), chi2.ppf(0.975, size)
        inside = []
        for index, estimate in enumerate(self.estimates):
            if estimate is None or estimate.estimate is None or self.times_s[index] < start_s:
                continue
            if is_air_only and not self.truth_airborne[index]:
                continue
            estimated = Rotation.from_euler(
                "ZYX", [estimate.yaw_rad, estimate.pitch_rad, estimate.roll_rad]
            )
            attitude_error = (
                Rotation.from_matrix(self.truth_attitudes[index]) * estimated.inv()
            ).as_rotvec()
            error = np.concatenate(
                [
                    np.array(estimate.position_m) - self.truths[index],
                    np.array(estimate.velocity_m_s) - self.truth_velocities[index],
                    attitude_error,
                ]
            )[block]
            covariance = np.array(estimate.estimate.covariance).reshape(9, 9)[block, block]
            nees = float(error @ np.linalg.solve(covariance, error))
            inside.append(low <= nees <= high)
        return float(np.mean(inside))


def drive_then_fly(time_s: float) -> tuple[str, float, float, np.ndarray]:
    """The scripted manoeuvre: (phase, target speed m/s, steering rad, air acceleration)."""
    if time_s < 4.0:
        return "drive", 0.0, 0.0, np.zeros(3)
    if time_s < 34.0:
        steering = 0.04 * math.sin(2.0 * math.pi * (time_s - 4.0) / 15.0)
        return "drive", 6.0, steering, np.zeros(3)
    if time_s < 40.0:
        return "drive", 0.0, 0.0, np.zeros(3)
    flight_s = time_s - 40.0
    if flight_s < 4.0:
        return "fly", 0.0, 0.0, np.array([0.0, 0.0, 1.0 if flight_s < 2.0 else -1.0])
    if flight_s < 24.0:
        phase = 2.0 * math.pi * (flight_s - 4.0) / 20.0
        return "fly", 0.0, 0.0, np.array([1.2 * math.sin(phase), 1.2 * math.cos(phase), 0.0])
    return "fly", 0.0, 0.0, np.array([0.0, 0.0, -0.3])


def run(
    duration_s: float = 70.0,
    fault: Fault | None = None,
    sensors: SensorSettings | None = None,
    settings: EstimatorSettings | None = None,
    sensor_clock: Callable[[float], float] = lambda now_s: now_s,
    frozen: tuple[float, float] | None = None,
    flight_estimate: EstimateErrorSettings | None = None,
    flight_estimate_fault: EstimateFault | None = None,
) -> Run:
    """Step the physics and sensors, feed the estimator, and record estimates and truth.
    ``sensor_clock``: the time the estimator is judged at, given the physics' (a fault that
    restamps the sensors moves it too). ``frozen``: (start, end) s of a frozen estimator: the
    readings wait, and at the end arrive as a backlog does, topic by topic, the IMU's last.
    ``flight_estimate``: the errors of the flight controller's estimate (10 Hz, seeded by
    the sensors' seed); ``flight_estimate_fault``: changes each estimate at a time (s)."""
    grid = rasterise(WORLD, 0.0)
    physics = Physics(VEHICLE, PlantDeviation(), grid, (20.0, 88.0), 0.0)
    sensor_settings = sensors or SensorSettings()
    suite = SensorSuite(sensor_settings, grid, ORIGIN)
    autopilot = AutopilotEstimate(flight_estimate or EstimateErrorSettings(), sensor_settings.seed)
    estimator = StateEstimator(settings or EstimatorSettings(), ORIGIN, VEHICLE.body.wheelbase_m)
    truth_at: dict[int, np.ndarray] = {}
    result = Run()
    dt = 1.0 / PHYSICS_RATE_HZ
    random = np.random.default_rng(7)
    steps_per_output = round(PHYSICS_RATE_HZ / OUTPUT_RATE_HZ)
    backlog: list[SensorOutput] = []
    for step in range(1, int(duration_s * PHYSICS_RATE_HZ) + 1):
        now = step * dt
        phase, speed, steering, acceleration = drive_then_fly(now)
        state = physics.state
        if phase == "drive" and not state.is_airborne:
            physics.step_ground(dt, speed, steering, 0.0, True)
        else:
            physics.step_air(dt, acceleration, 0.05)
        truth_at[step] = state.position_m.copy()
        suite.sample(now, dt, state)
        output = suite.take_due(now)
        result.gps_errors_m += [_fix_error(fix, truth_at) for fix in output.gps]
        if fault is not None:
            output = fault(now, output)
        cpu_started_s = time.process_time()
        if frozen is not None and frozen[0] <= now < frozen[1]:
            backlog.append(output)
            continue
        for held in backlog:
            for fix in held.gps:
                estimator.on_gps(fix)
            for reading in held.magnetometer:
                estimator.on_magnetometer(reading)
            for reading in held.barometer:
                estimator.on_barometer(reading)
        for held in backlog:
            if held.imu is not None:
                estimator.on_imu(held.imu)
        backlog.clear()
        if output.imu is not None:
            estimator.on_imu(output.imu)
        for fix in output.gps:
            estimator.on_gps(fix)
        for reading in output.magnetometer:
            estimator.on_magnetometer(reading)
        for reading in output.barometer:
            estimator.on_barometer(reading)
        if step % 2 == 0:
            estimator.on_ground(_ground_state(now, physics, random), now)
        if step % 10 == 0:
            estimator.on_flight(_flight_state(now, physics), now)
            estimate = _flight_estimate(autopilot, now, physics)
            if flight_estimate_fault is not None:
                estimate = flight_estimate_fault(now, estimate)
            estimator.on_flight_estimate(estimate)
        if step % steps_per_output == 0:
            estimate = estimator.state(sensor_clock(now))
            if estimate is not None and estimate.estimate is not None:
                if estimate.estimate.health == "invalid":
                    estimate = None
            result.times_s.append(now)
            result.estimates.append(estimate)
            # The estimate is of its newest IMU sample: the truth of that physics step.
            result.truths.append(truth_at[step])
            result.truth_velocities.append(state.velocity_m_s.copy())
            result.truth_attitudes.append(attitude(state))
            result.truth_airborne.append(state.is_airborne)
        result.estimator_cpu_s += time.process_time() - cpu_started_s
    result.counters = estimator.counters()
    return result


def _fix_error(fix: GpsFix, truth_at: dict[int, np.ndarray]) -> np.ndarray:
    position = np.array(
        geodetic_to_enu((fix.latitude_deg, fix.longitude_deg, fix.altitude_m), ORIGIN)
    )
    step = max(1, round(fix.stamp_s * PHYSICS_RATE_HZ))
    return position - truth_at[step]


def _ground_state(now_s: float, physics: Physics, random: np.random.Generator) -> GroundState:
    state = physics.state
    return GroundState(
        stamp_s=now_s,
        speed_m_s=state.speed_m_s + float(random.normal(0.0, 0.02)),
        steering_angle_rad=state.steering_angle_rad,
        gear="drive",
        is_drive_enabled=True,
        motor_rpm=0.0,
        motor_current_a=0.0,
        motor_temperature_c=30.0,
    )


def _flight_estimate(
    autopilot: AutopilotEstimate, now_s: float, physics: Physics
) -> FlightControllerEstimate:
    sample = autopilot.at(now_s, physics.state)
    return FlightControllerEstimate(
        stamp_s=now_s,
        position_m=_triple(sample.position_m),
        velocity_m_s=_triple(sample.velocity_m_s),
        roll_rad=sample.roll_rad,
        pitch_rad=sample.pitch_rad,
        yaw_rad=sample.yaw_rad,
        position_covariance_m2=sample.position_covariance_m2.ravel().tolist(),
        velocity_covariance_m2_s2=sample.velocity_covariance_m2_s2.ravel().tolist(),
        attitude_covariance_rad2=sample.attitude_covariance_rad2.ravel().tolist(),
    )


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    return (float(vector[0]), float(vector[1]), float(vector[2]))


def _flight_state(now_s: float, physics: Physics) -> FlightState:
    state = physics.state
    return FlightState(
        stamp_s=now_s,
        is_connected=True,
        is_armed=state.is_airborne,
        flight_mode="GUIDED",
        landed_state="in_air" if state.is_airborne else "on_ground",
        position_m=(0.0, 0.0, 0.0),
        velocity_m_s=(0.0, 0.0, 0.0),
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=0.0,
        battery_voltage_v=400.0,
        battery_fraction=physics.battery_fraction,
        gps_fix_type=3,
        satellites_visible=12,
        is_ekf_position_ok=True,
        is_ready_to_arm=True,
    )
