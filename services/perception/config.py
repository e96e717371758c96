"""Perception's config."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from runtime.config import ServiceConfig
from services.perception.tracking import TrackingSettings

NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
Seconds = Annotated[float, msgspec.Meta(gt=0.0, le=600.0)]


class EstimatorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The fused state estimator (docs/perception.md): the filter's noise model, the fault
    rules and the output rate.

    Noise model (1 sigma): IMU noise densities and bias random walks (as the sensors' data
    sheets give them), the turn-on biases the filter starts uncertain by, the GPS's slow error
    (stationary per horizontal axis, 1.5x vertically) and its time constant, the barometer's
    drift density, the magnetometer heading, the wheel speed / sideslip / yaw-rate noise and
    the height of the vehicle on its wheels. A fix's own
    accuracy (``horizontal_accuracy_m`` ...) is used when larger than the floors here.

    Fault rules: a sensor is lost after its timeout without an accepted reading; a reading
    whose values repeat exactly ``frozen_repeats`` times, whose stamp does not advance, or
    which is not finite is refused; so is one stamped more than ``stamp_leap_s`` from its
    sensor's last (ahead or behind) until the sensor's next reading continues from it (a
    lone far stamp is a stranger's or a glitch; a clock reset or a long gap is taken at its
    second reading), and a GPS, magnetometer or barometer reading stamped more than
    ``max_lead_over_imu_s`` ahead of the newest IMU sample (the estimator's clock); one
    stamped after that sample but within it waits until the IMU gets there (a backlog after a
    freeze arrives topic by topic) and is fused in the order measured; a
    measurement whose innovation's squared Mahalanobis
    distance exceeds the chi-square quantile ``gate_probability`` is rejected. Without an
    accepted GPS fix the state dead-reckons; after ``dead_reckoning_limit_s``, or once the
    horizontal position's 1-sigma exceeds ``max_position_sigma_m``, or without IMU for
    ``imu_gap_limit_s``, the state is invalid and is not published (control then holds) and
    the next GPS fix sets it again: position and velocity from the fix, the attitude and the
    biases kept (widened by ``imu_gap_attitude_rate_rad_s`` times the IMU's gap), unless
    that fix's forerunner was rejected by the gate (the filter disagreed with the GPS): then
    the filter starts again, levelled on the accelerometer. A shorter IMU pause leaves the
    state ``degraded`` with its stamp standing still (control judges its age).
    """

    publish_rate_hz: Annotated[float, msgspec.Meta(ge=50.0, le=200.0)] = 60.0
    """Above the 50 Hz control needs: a loop never makes up a late step, so it averages a
    little under its rate."""
    accelerometer_noise_density_m_s2_per_sqrt_hz: Positive = 0.012
    gyroscope_noise_density_rad_s_per_sqrt_hz: Positive = 0.0006
    accelerometer_bias_walk_m_s3_per_sqrt_hz: Positive = 0.001
    gyroscope_bias_walk_rad_s2_per_sqrt_hz: Positive = 0.00004
    initial_accelerometer_bias_m_s2: Positive = 0.1
    initial_gyroscope_bias_rad_s: Positive = 0.004
    gps_horizontal_floor_m: Positive = 0.3
    gps_vertical_floor_m: Positive = 0.5
    gps_velocity_floor_m_s: Positive = 0.05
    gps_drift_m: NonNegative = 0.2
    gps_drift_time_constant_s: Positive = 60.0
    barometer_altitude_m: Positive = 0.3
    barometer_drift_m_per_sqrt_s: Positive = 0.02
    magnetometer_heading_rad: Positive = 0.03
    magnetometer_bias_rad: Positive = 0.015
    """The heading error (stationary 1 sigma, rad) a magnetometer's hard-iron residue leaves;
    it changes with the vehicle's heading, as a Gauss-Markov error of the time constant."""
    magnetometer_bias_time_constant_s: Positive = 60.0
    yaw_reset_after_s: Seconds = 2.0
    """A magnetometer rejected by the gate this long (s) while the GPS is in use means the
    filter's heading is wrong, not the magnetometer (as after a start on a braking vehicle,
    whose levelling took the deceleration for tilt): the yaw is reset to the magnetometer's
    heading, uncertain by 3 of its sigmas (ArduPilot's EKF3 resets its yaw alike)."""
    wheel_speed_m_s: Positive = 0.05
    wheel_sideslip_m_s: Positive = 0.1
    wheel_yaw_rate_rad_s: Positive = 0.02
    ground_height_m: Positive = 0.05
    """How closely (1 sigma, m) the vehicle on its wheels is at the ground's height, z = 0."""
    gate_probability: Annotated[float, msgspec.Meta(gt=0.5, lt=1.0)] = 0.999
    frozen_repeats: Annotated[int, msgspec.Meta(ge=2, le=1000)] = 5
    imu_timeout_s: Seconds = 0.1
    imu_gap_limit_s: Seconds = 0.5
    """A pause of the IMU up to this long (s) is integrated across when it resumes; a longer
    one makes the state invalid until the next GPS fix resets position and velocity."""
    imu_gap_attitude_rate_rad_s: Positive = 0.3
    """How fast (rad/s) the vehicle may have turned, unseen, while the IMU was lost: after a
    gap longer than ``imu_gap_limit_s`` the attitude's 1-sigma widens by this times the gap
    (about every axis), and the magnetometer and the GPS bring it back."""
    stamp_leap_s: Seconds = 1.0
    max_lead_over_imu_s: Seconds = 2.0
    gps_timeout_s: Seconds = 0.5
    magnetometer_timeout_s: Seconds = 0.5
    barometer_timeout_s: Seconds = 0.5
    wheels_timeout_s: Seconds = 0.3
    flight_state_timeout_s: Seconds = 1.0
    dead_reckoning_limit_s: Seconds = 10.0
    max_position_sigma_m: Positive = 5.0
    lift_off_height_m: Positive = 0.3
    """Above this estimated height (m) a vehicle taking off counts as airborne."""
    is_flight_controller_estimate_fused: bool = True
    """Fuse the flight controller's own estimate (``bridges/flight_estimate``) in the air.
    Only where its errors are its own: an autopilot whose estimate comes from the very IMU
    and GNSS perception fuses (``sensors = "flight_controller"``) would be counted twice."""
    flight_controller_drift_m: NonNegative = 0.3
    """The flight controller's estimate's slow error (stationary 1 sigma per horizontal axis,
    1.5x vertically, m): the part of its reported covariance that does not average out."""
    flight_controller_drift_time_constant_s: Positive = 60.0
    flight_controller_noise_floor_m: Positive = 0.03
    """The least 1 sigma (m) of the estimate's white part, whatever the covariance says."""
    flight_controller_estimate_timeout_s: Seconds = 0.5


class GridSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The live grid (docs/perception.md, "The live grid"): log-odds of occupancy per cell,
    raised at the ultrasonic rays' echoes and in the cells of vision detections, lowered
    along the rays up to their echo and, for cells with evidence, where the camera sees no
    obstacle. A cell is in the sensed layer (published) at ``occupied_log_odds`` or above and
    when the built-in map does not have it; the built-in map's obstacles are never cleared.

    ``hit_depth_m``: an echo marks the cell this far (m) beyond the measured range (the face
    of an obstacle plus the range's noise); ``ultrasonic_height_m``: the rays' height (m)
    above the vehicle's position; ``vision_margin_m``: a cell is in a detection when its
    centre lies inside the detected shape grown by this (m; smaller than half a cell, so that
    noise around a face on a cell boundary does not take in the cell beyond);
    ``update_period_s``: at most one update is published per this (s)."""

    hit_log_odds: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.85
    miss_log_odds: Annotated[float, msgspec.Meta(ge=-10.0, lt=0.0)] = -0.4
    vision_hit_log_odds: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.85
    vision_miss_log_odds: Annotated[float, msgspec.Meta(ge=-10.0, lt=0.0)] = -0.4
    occupied_log_odds: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.2
    """Two hits (0.85 each) make a cell occupied, one does not: a single noisy reading never
    changes the plan."""
    minimum_log_odds: Annotated[float, msgspec.Meta(ge=-20.0, lt=0.0)] = -2.0
    maximum_log_odds: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 3.5
    """The clamp: an obstacle that left is cleared after a few misses, not after as many as
    it was ever hit."""
    hit_depth_m: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1
    ultrasonic_height_m: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1
    vision_margin_m: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.25
    update_period_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1


class PerceptionConfig(ServiceConfig, frozen=True, kw_only=True):
    """``world_file``: the built-in map (JSON world, design §5); ``map_rate_hz``: how often the
    map description is published. Obstacles are inflated by the vehicle's
    ``inflation_radius_m`` (half its width, ``deploy/vehicle.toml``), as decision's are.

    ``source``: where ``perception/state`` comes from: "fused" (the estimator on the IMU,
    GPS, magnetometer, barometer, the VCU's wheel speed and the flight controller's state;
    never the simulator's truth) or "simulation_truth" (the simulator's ground truth relayed,
    simulation only). ``sensors``: where the fused estimator's IMU, GPS, magnetometer and
    barometer come from: "flight_controller" (its own sensors, relayed by the FCS bridge from
    MAVLink: the vehicle) or "simulator" (the simulator's sensor topics, simulation only).
    ``estimator``: the fused estimator's settings; ``grid``: the live grid's (built on
    ``world_file`` from the simulated ultrasonic rays and vision); ``tracking``: the
    moving-object tracker's (``services/perception/tracking.py``; simulation only, on the
    simulator's object detector).
    """

    world_file: str = "worlds/river.json"
    map_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.0
    source: Literal["fused", "simulation_truth"] = "fused"
    sensors: Literal["flight_controller", "simulator"] = "flight_controller"
    estimator: EstimatorSettings = msgspec.field(default_factory=EstimatorSettings)
    grid: GridSettings = msgspec.field(default_factory=GridSettings)
    tracking: TrackingSettings = msgspec.field(default_factory=TrackingSettings)

    def __post_init__(self) -> None:
        if not self.is_simulation and (
            self.source == "simulation_truth" or self.sensors == "simulator"
        ):
            raise ValueError(
                "source = 'simulation_truth' and sensors = 'simulator' read simulation-only "
                "topics: they need is_simulation = true"
            )
