"""The fused state estimator: sensor messages in, checked, fused; a ``VehicleState`` out (pure).

Every reading passes the fault rules before it reaches the filter (``ins.InertialFilter``):
its numbers must be finite, its stamp must advance, its values must not repeat exactly
``frozen_repeats`` times (a frozen sensor; the wheels are exempt, a car at rest reads 0 m/s),
and its innovation must pass the chi-square gate. A sensor is in use while its newest accepted
reading is younger than its timeout; ``faults`` says why one is not. The filter starts once
the IMU, a GPS fix and a magnetometer reading have been heard (attitude levelled from the
accelerometer, heading from the magnetometer); it starts again from the next GPS fix after
the state went invalid. Times are the sensors' stamps (simulation time in the sim profile).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from landlib.geodesy import geodetic_to_enu
from schemas.sensors import (
    BarometerReading,
    FlightControllerEstimate,
    GpsFix,
    ImuBatch,
    MagnetometerReading,
)
from schemas.vehicle import (
    EstimatedSensor,
    EstimateHealth,
    FlightState,
    GroundState,
    StateEstimate,
    VehicleState,
)
from services.perception.config import EstimatorSettings
from services.perception.ins import InertialFilter, Initial, UpdateResult, wrap, yaw_of

MAGNETIC_NORTH_AZIMUTH_RAD = math.pi / 2.0
"""Where the horizontal field points, from east (rad): north, no declination (the
simulator's field; a real vehicle's declination goes here)."""
AIRBORNE_LANDED_STATES = ("in_air", "landing")
START_VELOCITY_SIGMA_M_S = 0.3
"""The velocity's 1-sigma (m/s) a start or a reset takes from a fix: its own accuracy and
what the vehicle's acceleration changes over the fix's latency."""
WAITING_LIMIT = 256
"""Readings held for the IMU to catch up at most (about 2 s of every sensor but the IMU)."""


@dataclass
class SensorTrack:
    """What the fault rules remember of one sensor (stamps in s)."""

    name: EstimatedSensor
    timeout_s: float
    checks_frozen: bool = True
    last_stamp_s: float = -math.inf
    accepted_s: float = -math.inf
    last_values: tuple[float, ...] = ()
    repeats: int = 0
    fault: str = ""
    is_gated: bool = False
    """Whether the newest reading judged by the filter was rejected by the gate."""
    leap_candidate_s: float | None = None
    """The stamp of a reading refused for leaping: the next one continues it or not."""
    refusals: dict[str, int] = field(default_factory=dict)
    """Readings refused since start, by rule (``not_finite``, ``stamp``, ``leap``,
    ``ahead_of_imu``, ``frozen``, ``gated``, ``no_fix``, ``vcu_fault``)."""

    def continues(self, stamp_s: float, leap_s: float) -> bool:
        """Whether a reading stamped ``stamp_s`` stays on the sensor's timeline: within
        ``leap_s`` (s) of the last stamp, or the second reading of a new timeline (a clock
        reset, a long gap), which then replaces the old one. A lone far stamp is refused."""
        if not math.isfinite(stamp_s):
            return self.refuse("not_finite", "not finite")
        if self.last_stamp_s == -math.inf or abs(stamp_s - self.last_stamp_s) <= leap_s:
            self.leap_candidate_s = None
            return True
        candidate = self.leap_candidate_s
        if candidate is not None and candidate < stamp_s <= candidate + leap_s:
            self.leap_candidate_s = None
            self.last_stamp_s = -math.inf  # the new timeline starts here
            return True
        self.leap_candidate_s = stamp_s
        leap = stamp_s - self.last_stamp_s
        return self.refuse("leap", f"stamp leapt {leap:+.3g} s from the last")

    def admit(self, stamp_s: float, values: tuple[float, ...], frozen_repeats: int) -> bool:
        """Whether a reading passes the finite, advancing-stamp and frozen rules."""
        if not all(math.isfinite(value) for value in (stamp_s, *values)):
            return self.refuse("not_finite", "not finite")
        if stamp_s <= self.last_stamp_s:
            return self.refuse("stamp", "stamp not advancing")
        self.last_stamp_s = stamp_s
        if self.checks_frozen and values == self.last_values:
            self.repeats += 1
            if self.repeats + 1 >= frozen_repeats:
                return self.refuse("frozen", "frozen (values repeat)")
        else:
            self.repeats = 0
        self.last_values = values
        return True

    def refuse(self, rule: str, why: str) -> bool:
        """Count a reading refused by ``rule``; ``why`` is the fault shown while the sensor is
        out of use. Always False (refused)."""
        self.fault = why
        self.refusals[rule] = self.refusals.get(rule, 0) + 1
        return False

    def judge(self, result: UpdateResult, stamp_s: float) -> None:
        """Record an update's fate."""
        self.is_gated = not result.is_accepted
        if result.is_accepted:
            self.accepted_s = max(self.accepted_s, stamp_s)
            self.fault = ""
        else:
            distance = min(result.distance_squared, 1e9)
            self.refuse("gated", f"rejected by the gate (d2 {distance:.1f})")

    def is_in_use(self, now_s: float) -> bool:
        """Whether an accepted reading is younger than the timeout."""
        return now_s - self.accepted_s < self.timeout_s


class StateEstimator:
    """Feeds checked readings to the filter and builds the published state."""

    def __init__(
        self,
        settings: EstimatorSettings,
        origin_geodetic: tuple[float, float, float],
        wheelbase_m: float,
    ) -> None:
        """``origin_geodetic``: the world's origin (GPS fixes to ENU); ``wheelbase_m``: the
        vehicle's (the wheels' yaw rate)."""
        self.settings = settings
        self.origin = origin_geodetic
        self.wheelbase_m = wheelbase_m
        self._imu_period_s = 0.005
        self.filter: InertialFilter | None = None
        self.tracks: dict[EstimatedSensor, SensorTrack] = {
            "imu": SensorTrack("imu", settings.imu_timeout_s),
            "gps": SensorTrack("gps", settings.gps_timeout_s),
            "magnetometer": SensorTrack("magnetometer", settings.magnetometer_timeout_s),
            "barometer": SensorTrack("barometer", settings.barometer_timeout_s),
            "wheels": SensorTrack("wheels", settings.wheels_timeout_s, checks_frozen=False),
            "flight_controller": SensorTrack(
                "flight_controller", settings.flight_state_timeout_s, checks_frozen=False
            ),
            "flight_controller_estimate": SensorTrack(
                "flight_controller_estimate", settings.flight_controller_estimate_timeout_s
            ),
        }
        self._recent_forces: deque[np.ndarray] = deque(maxlen=50)
        self._heading_field: np.ndarray | None = None
        self._last_barometer_m: float | None = None
        self._ground: GroundState | None = None
        self._flight: FlightState | None = None
        self._is_invalid_latched = False
        self.reset_count = 0
        self.position_resets = 0
        self._unseen_s = 0.0
        """The longest IMU gap (s) since the state went invalid (the attitude's widening)."""
        self._resumed_s = -math.inf
        """The stamp (s) of the first IMU sample after the newest such gap."""
        self.yaw_resets = 0
        self._waiting: list[tuple[float, int, Callable[[Any], None], Any]] = []
        """Readings stamped after the newest IMU sample (a heap by stamp; see on_imu)."""
        self._arrivals = itertools.count()
        self.waiting_dropped = 0

    @property
    def clock_s(self) -> float:
        """The estimator's clock: the newest accepted IMU sample's stamp (s; -inf before)."""
        return self.tracks["imu"].accepted_s

    # --- readings in -------------------------------------------------------------------------

    def on_imu(self, batch: ImuBatch) -> None:
        """Predict with every sample of ``batch`` that passes the rules."""
        track = self.tracks["imu"]
        settings = self.settings
        if not batch.samples:
            return
        had_timeline = track.last_stamp_s != -math.inf
        if not track.continues(batch.samples[0].stamp_s, settings.stamp_leap_s):
            return
        if had_timeline and track.last_stamp_s == -math.inf:
            self._new_timeline()
        self._imu_period_s = batch.sample_period_s
        admitted = []
        for sample in batch.samples:
            force, rate = sample.acceleration_m_s2, sample.angular_rate_rad_s
            if not track.admit(sample.stamp_s, (*force, *rate), self.settings.frozen_repeats):
                continue
            force_array = np.array(force)
            self._recent_forces.append(force_array)
            gap_s = sample.stamp_s - track.accepted_s
            track.accepted_s = sample.stamp_s
            if self.filter is not None and gap_s > self.settings.imu_gap_limit_s:
                # Too long unpropagated (health said so meanwhile): position and velocity
                # start again from the next fix.
                self._is_invalid_latched = True
                self._unseen_s = max(self._unseen_s, gap_s)
                self._resumed_s = sample.stamp_s
            admitted.append((sample.stamp_s, force_array, np.array(rate)))
        if self.filter is not None and admitted:
            self.filter.predict(admitted)
            self._check_filter()
        # The readings that came before the IMU samples of their time (a backlog after a
        # freeze is delivered topic by topic): fused now, in the order they were measured.
        while self._waiting and self._waiting[0][0] <= self.clock_s:
            _, _, handler, reading = heapq.heappop(self._waiting)
            handler(reading)

    def _waits_for_imu(self, stamp_s: float, handler: Callable[[Any], None], reading: Any) -> bool:
        """Whether a reading stamped ``stamp_s`` (s) after the newest IMU sample, but within
        ``max_lead_over_imu_s``, was put aside for ``handler`` until the IMU gets there."""
        clock_s = self.clock_s
        lead = stamp_s - clock_s
        if clock_s == -math.inf or not 0.0 < lead <= self.settings.max_lead_over_imu_s:
            return False
        if len(self._waiting) >= WAITING_LIMIT:
            heapq.heappop(self._waiting)  # the oldest: the IMU has been silent for long
            self.waiting_dropped += 1
        heapq.heappush(self._waiting, (stamp_s, next(self._arrivals), handler, reading))
        return True

    def _new_timeline(self) -> None:
        """The IMU's clock was reset (or resumed after a long gap): what was estimated and
        when each sensor was last accepted belong to the old timeline. Start again."""
        self.filter = None
        for track in self.tracks.values():
            track.accepted_s = -math.inf
        self._recent_forces.clear()
        self._waiting.clear()

    def _on_imu_clock(self, track: SensorTrack, stamp_s: float) -> bool:
        """Whether a GPS, magnetometer or barometer reading's stamp is on the estimator's
        clock: not ahead of the newest IMU sample by more than ``max_lead_over_imu_s``, and
        on its sensor's timeline (``SensorTrack.continues``)."""
        settings = self.settings
        lead = stamp_s - self.tracks["imu"].accepted_s
        if lead > settings.max_lead_over_imu_s and self.tracks["imu"].accepted_s != -math.inf:
            return track.refuse("ahead_of_imu", f"stamped {lead:.3g} s ahead of the IMU")
        return track.continues(stamp_s, settings.stamp_leap_s)

    def on_gps(self, fix: GpsFix) -> None:
        """Update with a fix's position and velocity (or start the filter from it)."""
        if not self._waits_for_imu(fix.stamp_s, self._on_gps, fix):
            self._on_gps(fix)

    def _on_gps(self, fix: GpsFix) -> None:
        track = self.tracks["gps"]
        values = (fix.latitude_deg, fix.longitude_deg, fix.altitude_m, *fix.velocity_m_s)
        if not self._on_imu_clock(track, fix.stamp_s):
            return
        if not track.admit(fix.stamp_s, values, self.settings.frozen_repeats) or fix.fix_type < 3:
            if fix.fix_type < 3:
                track.refuse("no_fix", f"no 3D fix (type {fix.fix_type})")
            return
        position = np.array(
            geodetic_to_enu((fix.latitude_deg, fix.longitude_deg, fix.altitude_m), self.origin)
        )
        velocity = np.array(fix.velocity_m_s)
        measured_velocity = velocity if fix.has_vertical_velocity else velocity[:2]
        settings = self.settings
        sigma = np.array(
            [
                max(fix.horizontal_accuracy_m, settings.gps_horizontal_floor_m),
                max(fix.horizontal_accuracy_m, settings.gps_horizontal_floor_m),
                max(fix.vertical_accuracy_m, settings.gps_vertical_floor_m),
            ]
        )
        speed_sigma = max(fix.speed_accuracy_m_s, settings.gps_velocity_floor_m_s)
        if self.filter is not None and self._is_invalid_latched and not track.is_gated:
            self._reset_to_fix(fix.stamp_s, position, velocity, sigma)
            return
        if self.filter is None or self._is_invalid_latched:
            self._start(fix.stamp_s, position, velocity, sigma)
            return
        result = self.filter.update_gps_position(fix.stamp_s, position, sigma)
        if result.is_accepted:
            result = self.filter.update_gps_velocity(fix.stamp_s, measured_velocity, speed_sigma)
        track.judge(result, fix.stamp_s)
        self._check_filter()

    def on_magnetometer(self, reading: MagnetometerReading) -> None:
        """Update the heading from the tilt-compensated field."""
        if not self._waits_for_imu(reading.stamp_s, self._on_magnetometer, reading):
            self._on_magnetometer(reading)

    def _on_magnetometer(self, reading: MagnetometerReading) -> None:
        track = self.tracks["magnetometer"]
        if not self._on_imu_clock(track, reading.stamp_s):
            return
        if not track.admit(reading.stamp_s, reading.field_ut, self.settings.frozen_repeats):
            return
        field_ut = np.array(reading.field_ut)
        self._heading_field = field_ut
        if self.filter is None:
            track.accepted_s = reading.stamp_s
            return
        # Levelled: R = Rz(yaw) · Ry(pitch) · Rx(roll), so Ry · Rx · field = Rz(yaw)ᵀ · R · field.
        rotation = self.filter.rotation
        world_yaw = yaw_of(rotation)
        cosine, sine = math.cos(world_yaw), math.sin(world_yaw)
        in_world = rotation @ field_ut
        level = np.array(
            [cosine * in_world[0] + sine * in_world[1], -sine * in_world[0] + cosine * in_world[1]]
        )
        yaw = heading_of(level)
        result = self.filter.update_heading(yaw)
        settings = self.settings
        if (
            not result.is_accepted
            and reading.stamp_s - track.accepted_s > settings.yaw_reset_after_s
            and self.tracks["gps"].is_in_use(reading.stamp_s)
        ):
            self.filter.reset_yaw(
                yaw - self.filter.heading_bias_rad, 3.0 * settings.magnetometer_heading_rad
            )
            self.yaw_resets += 1
            result = UpdateResult(True, result.distance_squared)
        track.judge(result, reading.stamp_s)
        self._check_filter()

    def on_barometer(self, reading: BarometerReading) -> None:
        """Update the altitude."""
        if not self._waits_for_imu(reading.stamp_s, self._on_barometer, reading):
            self._on_barometer(reading)

    def _on_barometer(self, reading: BarometerReading) -> None:
        track = self.tracks["barometer"]
        if not self._on_imu_clock(track, reading.stamp_s):
            return
        if not track.admit(reading.stamp_s, (reading.altitude_m,), self.settings.frozen_repeats):
            return
        self._last_barometer_m = reading.altitude_m
        if self.filter is None:
            track.accepted_s = reading.stamp_s
            return
        track.judge(self.filter.update_barometer(reading.altitude_m), reading.stamp_s)
        self._check_filter()

    def on_ground(self, ground: GroundState, received_s: float) -> None:
        """The VCU's wheel speed and steering: a body-velocity update while on the ground.
        ``received_s``: when it arrived, on the sensors' clock (the VCU bridge stamps with
        its own)."""
        track = self.tracks["wheels"]
        if not track.continues(ground.stamp_s, self.settings.stamp_leap_s):
            return
        if not track.admit(ground.stamp_s, (ground.speed_m_s, ground.steering_angle_rad), 0):
            return
        if ground.fault_codes:
            # A stale VCU stream reads 0 m/s, with its timeout among the faults.
            track.refuse("vcu_fault", "VCU faults: " + ", ".join(ground.fault_codes))
            return
        self._ground = ground
        if self.filter is None or self._is_airborne():
            return
        settings = self.settings
        yaw_rate = ground.speed_m_s * math.tan(ground.steering_angle_rad) / self.wheelbase_m
        gyroscope_sample = settings.gyroscope_noise_density_rad_s_per_sqrt_hz / math.sqrt(
            self._imu_period_s
        )
        result = self.filter.update_wheels(
            ground.speed_m_s, yaw_rate, math.hypot(settings.wheel_yaw_rate_rad_s, gyroscope_sample)
        )
        track.judge(result, received_s)
        self._check_filter()

    def on_flight_estimate(self, estimate: FlightControllerEstimate) -> None:
        """The flight controller's own estimate: a position and velocity update with its
        covariance, in the air only (``is_flight_controller_estimate_fused``)."""
        if not self._waits_for_imu(estimate.stamp_s, self._on_flight_estimate, estimate):
            self._on_flight_estimate(estimate)

    def _on_flight_estimate(self, estimate: FlightControllerEstimate) -> None:
        track = self.tracks["flight_controller_estimate"]
        if not self.settings.is_flight_controller_estimate_fused:
            return
        if not self._on_imu_clock(track, estimate.stamp_s):
            return
        values = (
            *estimate.position_m,
            *estimate.velocity_m_s,
            *estimate.position_covariance_m2,
            *estimate.velocity_covariance_m2_s2,
        )
        if not track.admit(estimate.stamp_s, values, self.settings.frozen_repeats):
            return
        # On the wheels the GPS, the wheels and the ground's height do better; on the ground a
        # flight controller's EKF (disarmed, on a driving car) is not what it was tuned for.
        if self.filter is None or not self._is_airborne():
            return
        result = self.filter.update_flight_controller(
            estimate.stamp_s,
            np.array(estimate.position_m),
            np.array(estimate.velocity_m_s),
            np.array(estimate.position_covariance_m2).reshape(3, 3),
            np.array(estimate.velocity_covariance_m2_s2).reshape(3, 3),
        )
        track.judge(result, estimate.stamp_s)
        self._check_filter()

    def on_flight(self, flight: FlightState, received_s: float) -> None:
        """The flight controller's state: armed, landed state and battery (its estimate comes
        apart: ``on_flight_estimate``). ``received_s``: as for ``on_ground``."""
        track = self.tracks["flight_controller"]
        if not track.continues(flight.stamp_s, self.settings.stamp_leap_s):
            return
        if track.admit(flight.stamp_s, (), 0) and flight.is_connected:
            self._flight = flight
            track.accepted_s = received_s

    # --- the filter's life -------------------------------------------------------------------

    def _start(
        self, stamp_s: float, position: np.ndarray, velocity: np.ndarray, sigma: np.ndarray
    ) -> None:
        imu = self.tracks["imu"]
        if (
            len(self._recent_forces) < 10
            or self._heading_field is None
            or abs(imu.accepted_s - stamp_s) > self.settings.imu_gap_limit_s
        ):
            return  # the fix is carried to the newest IMU sample: they must be close
        force = np.mean(np.array(self._recent_forces), axis=0)
        roll = math.atan2(force[1], force[2])
        pitch = math.atan2(-force[0], math.hypot(force[1], force[2]))
        tilt = Rotation.from_euler("ZYX", [0.0, pitch, roll])
        yaw = heading_of(tilt.apply(self._heading_field))
        now_s = imu.accepted_s
        barometer_offset = (
            self._last_barometer_m - position[2] if self._last_barometer_m is not None else 0.0
        )
        initial = Initial(
            position_m=position + velocity * (now_s - stamp_s),
            velocity_m_s=velocity,
            attitude=Rotation.from_euler("ZYX", [yaw, pitch, roll]),
            position_sigma_m=sigma,
            velocity_sigma_m_s=START_VELOCITY_SIGMA_M_S,
            tilt_sigma_rad=0.05,
            yaw_sigma_rad=0.1,
            barometer_offset_m=barometer_offset,
            barometer_offset_sigma_m=self.settings.barometer_altitude_m,
        )
        self.filter = InertialFilter(self.settings, initial, now_s)
        self.tracks["gps"].accepted_s = stamp_s
        self._is_invalid_latched = False
        self._unseen_s = 0.0
        self.reset_count += 1

    def _reset_to_fix(
        self, stamp_s: float, position: np.ndarray, velocity: np.ndarray, sigma: np.ndarray
    ) -> None:
        """Position and velocity again from a fix (ENU m, m/s, measured at ``stamp_s``, s),
        the attitude and the biases kept, widened for the IMU's gap: the filter agreed with
        the GPS when it went invalid. A start would level on forces that hold whatever the
        vehicle was doing (braking, turning) and be wrong with a confidence it cannot have."""
        filter_ = self.filter
        assert filter_ is not None
        if stamp_s < self._resumed_s or stamp_s > filter_.stamp_s:
            return  # the fix is carried to now by what the IMU integrated since it
        filter_.reset_position_velocity(
            stamp_s,
            position,
            velocity,
            sigma,
            START_VELOCITY_SIGMA_M_S,
            self.settings.imu_gap_attitude_rate_rad_s * self._unseen_s,
        )
        self.tracks["gps"].accepted_s = stamp_s
        self._is_invalid_latched = False
        self._unseen_s = 0.0
        self.position_resets += 1

    def _check_filter(self) -> None:
        if self.filter is not None and not self.filter.is_finite():
            self.filter = None  # never publish numbers that are not; start again from GPS

    def _euler(self) -> tuple[float, float, float]:
        """(yaw, pitch, roll) of the estimated attitude (rad, intrinsic ZYX)."""
        assert self.filter is not None
        rotation = self.filter.rotation
        pitch = -math.asin(max(-1.0, min(1.0, float(rotation[2, 0]))))
        return yaw_of(rotation), pitch, math.atan2(rotation[2, 1], rotation[2, 2])

    def _is_airborne(self) -> bool:
        flight = self._flight
        assert self.filter is not None
        height = float(self.filter.position_m[2])
        if flight is None or not self.tracks["flight_controller"].is_in_use(self.filter.stamp_s):
            return height > 2.0 * self.settings.lift_off_height_m
        if flight.landed_state in AIRBORNE_LANDED_STATES:
            return True
        return flight.landed_state == "takeoff" and height > self.settings.lift_off_height_m

    # --- the state out -----------------------------------------------------------------------

    def counters(self) -> dict[str, int]:
        """Readings refused since start, as ``<sensor>_<rule>`` (for the status heartbeat),
        and how often the filter (re)started."""
        counts = {
            f"{name}_{rule}": count
            for name, track in self.tracks.items()
            for rule, count in track.refusals.items()
        }
        counts["filter_starts"] = self.reset_count
        counts["position_resets"] = self.position_resets
        counts["yaw_resets"] = self.yaw_resets
        counts["waiting_for_imu_dropped"] = self.waiting_dropped
        return counts

    def health(self, now_s: float) -> tuple[EstimateHealth, list[EstimatedSensor], list[str]]:
        """The health at ``now_s`` (s), the sensors in use, the faults of the others."""
        in_use: list[EstimatedSensor] = []
        faults: list[str] = []
        for name, track in self.tracks.items():
            if track.is_in_use(now_s):
                in_use.append(name)
            elif track.fault:
                faults.append(f"{name}: {track.fault}")
            elif name in ("imu", "gps", "magnetometer", "barometer"):
                faults.append(f"{name}: lost (nothing accepted for {track.timeout_s} s)")
        if self.filter is None:
            return (
                "invalid",
                in_use,
                ["not started: waiting for IMU, GPS and magnetometer", *faults],
            )
        settings = self.settings
        horizontal_sigma = math.sqrt(
            max(self.filter.covariance[0, 0], self.filter.covariance[1, 1])
        )
        dead_reckoning = now_s - self.tracks["gps"].accepted_s
        reasons = []
        # Without IMU the state's stamp stops: its readers see it age (control holds on a
        # stale state by itself). A pause is bridged when the IMU resumes; a long one is not.
        imu_silence = now_s - self.tracks["imu"].accepted_s
        if imu_silence > settings.imu_gap_limit_s:
            reasons.append(f"no IMU for {imu_silence:.1f} s")
        if dead_reckoning > settings.dead_reckoning_limit_s:
            reasons.append(f"dead reckoning for {dead_reckoning:.1f} s")
        if horizontal_sigma > settings.max_position_sigma_m:
            reasons.append(f"position sigma {horizontal_sigma:.1f} m")
        if reasons:
            # Lost position: start again from the next GPS fix.
            self._is_invalid_latched = True
        if self._is_invalid_latched:
            reasons.append("waiting for a GPS fix to start again")
        if reasons:
            return "invalid", in_use, reasons + faults
        needed = {"imu", "gps", "magnetometer", "barometer"}
        return ("ok" if needed <= set(in_use) else "degraded"), in_use, faults

    def state(self, now_s: float) -> VehicleState | None:
        """The fused state at the newest IMU sample, judged at ``now_s`` (s); None while not
        started (its health then says why)."""
        estimator = self.filter
        if estimator is None:
            return None
        health, in_use, faults = self.health(now_s)
        yaw, pitch, roll = self._euler()
        yaw_rate = float((estimator.rotation @ estimator.angular_rate_rad_s)[2])
        flight, ground = self._flight, self._ground
        is_airborne = self._is_airborne()
        is_armed = flight is not None and flight.is_armed
        return VehicleState(
            stamp_s=max(0.0, estimator.stamp_s),
            # Nothing is below the ground (z = 0): the filter's noise may put it a little under.
            position_m=_triple(
                estimator.position_m * (1.0, 1.0, 0.0)
                + (0.0, 0.0, max(0.0, estimator.position_m[2]))
            ),
            velocity_m_s=_triple(estimator.velocity_m_s),
            roll_rad=float(roll),
            pitch_rad=float(pitch),
            yaw_rad=float(yaw),
            yaw_rate_rad_s=max(-50.0, min(50.0, yaw_rate)),
            steering_angle_rad=ground.steering_angle_rad if ground is not None else 0.0,
            mode="fly" if is_airborne or is_armed else "drive",
            is_airborne=is_airborne,
            battery_fraction=flight.battery_fraction if flight is not None else 1.0,
            source="fused",
            estimate=StateEstimate(
                health=health,
                covariance=[float(value) for value in estimator.world_covariance().ravel()],
                sensors_in_use=in_use,
                faults=[fault[:4000] for fault in faults[:16]],
                dead_reckoning_s=max(0.0, now_s - self.tracks["gps"].accepted_s),
            ),
        )


def heading_of(level_field_ut: np.ndarray) -> float:
    """The yaw (rad, from east) implied by a field in the levelled body frame."""
    return wrap(MAGNETIC_NORTH_AZIMUTH_RAD - math.atan2(level_field_ut[1], level_field_ut[0]))


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    return (float(vector[0]), float(vector[1]), float(vector[2]))
