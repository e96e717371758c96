"""The flight controller's own estimate as the bus's ``FlightControllerEstimate`` (pure).

MAVLink ODOMETRY in: the pose in the autopilot's local NED (``frame_id`` MAV_FRAME_LOCAL_NED),
the velocity in NED (``child_frame_id`` LOCAL_NED) or in the body (BODY_FRD, as PX4 sends it:
rotated into NED with the message's own attitude), and the covariances as 21-number upper
triangles. Out: world ENU (``landlib.frames``; the autopilot's origin in the world is the
bridge's ``origin_m``), covariances in m², (m/s)² and rad². ArduPilot streams no message with
a covariance (its EKF_STATUS_REPORT's "variances" are normalised innovation test ratios); a
bridge on one relays nothing. Stamps are the autopilot's boot clock (``time_usec``), the
clock of its sensors; a UNIX-time stamp (≥ 10¹⁵ µs) has no place on it and is dropped, as is
an estimate whose covariance is unknown (NaN first, as MAVLink says) or anything not finite
or out of the schema's range. Every drop is counted by reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec
import numpy as np
from scipy.spatial.transform import Rotation

from landlib import frames
from landlib.mavlink_dialect import from_upper_triangle, mavlink
from schemas.sensors import FlightControllerEstimate
from services.bridges.fcs_sensors import UNIX_TIME_USEC
from services.bridges.mavlink_link import Odometry


class EstimateRefused(ValueError):
    """An ODOMETRY that cannot be relayed; ``reason`` names the counter."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def flight_estimate(
    odometry: Odometry, origin_m: frames.Triple = (0.0, 0.0, 0.0)
) -> FlightControllerEstimate:
    """``odometry`` in the world frame; raises ``EstimateRefused``."""
    if odometry.time_usec >= UNIX_TIME_USEC:
        raise EstimateRefused("unix_time")
    if odometry.frame_id != mavlink.MAV_FRAME_LOCAL_NED or odometry.child_frame_id not in (
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_BODY_FRD,
    ):
        raise EstimateRefused("frame")
    if math.isnan(odometry.pose_covariance[0]) or math.isnan(odometry.velocity_covariance[0]):
        raise EstimateRefused("no_covariance")
    w, x, y, z = odometry.quaternion
    try:
        attitude = Rotation.from_quat([x, y, z, w])  # body FRD to NED
    except ValueError:  # a zero or non-finite quaternion
        raise EstimateRefused("not_finite") from None
    pose = from_upper_triangle(odometry.pose_covariance)
    velocity_covariance = from_upper_triangle(odometry.velocity_covariance)[0:3, 0:3]
    velocity = np.array(odometry.velocity_m_s)
    if odometry.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:
        to_ned = attitude.as_matrix()
        velocity = to_ned @ velocity
        velocity_covariance = to_ned @ velocity_covariance @ to_ned.T
    yaw, pitch, roll = attitude.as_euler("ZYX")
    roll_flu, pitch_flu = frames.attitude_frd_to_flu(float(roll), float(pitch))
    estimate = FlightControllerEstimate(
        stamp_s=odometry.time_usec / 1e6,
        position_m=frames.ned_to_enu(odometry.position_m, origin_m),
        velocity_m_s=frames.ned_to_enu(_triple(velocity)),
        roll_rad=roll_flu,
        pitch_rad=pitch_flu,
        yaw_rad=frames.yaw_ned_to_enu(float(yaw)),
        position_covariance_m2=_flat(frames.covariance_enu_ned(pose[0:3, 0:3])),
        velocity_covariance_m2_s2=_flat(frames.covariance_enu_ned(velocity_covariance)),
        attitude_covariance_rad2=_flat(frames.attitude_covariance_flu_frd(pose[3:6, 3:6])),
        reset_count=odometry.reset_counter,
    )
    try:
        # A Struct's constructor checks nothing: NaN and out-of-range values are refused here.
        return msgspec.json.decode(msgspec.json.encode(estimate), type=FlightControllerEstimate)
    except msgspec.ValidationError:
        raise EstimateRefused("not_finite") from None


@dataclass
class EstimateRelay:
    """Hands each relayable ODOMETRY to ``sink`` as a ``FlightControllerEstimate``."""

    sink: Callable[[FlightControllerEstimate], None]
    origin_m: frames.Triple = (0.0, 0.0, 0.0)
    counters: dict[str, int] = field(default_factory=lambda: {"estimates": 0})
    """Relayed, and dropped as ``estimates_<reason>``."""

    def on_odometry(self, odometry: Odometry) -> None:
        """One ODOMETRY from the autopilot."""
        try:
            estimate = flight_estimate(odometry, self.origin_m)
        except EstimateRefused as refusal:
            name = f"estimates_{refusal.reason}"
            self.counters[name] = self.counters.get(name, 0) + 1
            return
        self.sink(estimate)
        self.counters["estimates"] += 1


def _flat(matrix: np.ndarray) -> list[float]:
    return [float(value) for value in matrix.ravel()]


def _triple(vector: np.ndarray) -> frames.Triple:
    return (float(vector[0]), float(vector[1]), float(vector[2]))
