"""The FCS bridge's one pymavlink adapter: a MAVLink 2 link that yields plain values.

``MavlinkLink`` opens the connection URL from config (``udpin:``/``udpout:``/``tcp:``/a serial
device) and turns the messages the bridge uses into the small frozen records below. What it
does not use is counted by kind, never mixed up: a valid message of the dialect that the
bridge has no use for (``unused_messages``), a valid message from another system or component
(``foreign_messages``), a byte sequence that fails to parse or has an id the dialect does not
define (``parse_failures``). With signing (a ``SigningGuard``), every frame sent is signed
and a received one the guard refuses (unsigned, another key, replayed) is counted by the
guard only (``signing_counters``). Sending goes through pymavlink's generated encoders, never
by hand.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from landlib.mavlink_dialect import (
    LANDED_STATE_NAMES,
    RESULT_NAMES,
    is_corrupt,
    mavlink,
    mavutil,
)
from landlib.mavlink_signing import SigningGuard, is_refused
from schemas.vehicle import LandedStateName

PREARM_CHECK_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK
EKF_POSITION_FLAGS = mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_VELOCITY_HORIZ
EKF_CONST_POS_MODE = mavlink.EKF_CONST_POS_MODE

COMMAND_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
COMMAND_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
COMMAND_LAND = mavlink.MAV_CMD_NAV_LAND
COMMAND_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
COMMAND_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
CUSTOM_MODE_FLAG = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

COMPANION_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

TELEMETRY_MESSAGE_IDS = {
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "GPS_RAW_INT": mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "BATTERY_STATUS": mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    "EKF_STATUS_REPORT": mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
}

ESC_TELEMETRY_MESSAGE_ID = mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4
"""What asks ArduPilot for its ESCs' telemetry: it answers with every group of four."""
_ESC_GROUP_FIRST_MOTOR = {
    "ESC_TELEMETRY_1_TO_4": 1,
    "ESC_TELEMETRY_5_TO_8": 5,
    "ESC_TELEMETRY_9_TO_12": 9,
}

ODOMETRY_MESSAGE_ID = mavlink.MAVLINK_MSG_ID_ODOMETRY
"""The autopilot's estimate with its covariance: asked for only to relay it (PX4 streams it;
ArduPilot does not, and a bridge on one relays nothing)."""

HIGHRES_IMU_MESSAGE_ID = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
"""The flight controller's IMU, magnetometer and barometer: asked for only to relay them."""

# Position and velocity used, acceleration, yaw rate ignored: ArduPilot's GUIDED convention.
_TYPE_MASK_POSITION_VELOCITY_YAW = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


@dataclass(frozen=True)
class Heartbeat:
    """HEARTBEAT of the autopilot: ``custom_mode`` is the Copter mode number."""

    system_id: int
    component_id: int
    vehicle_type: int
    autopilot: int
    is_armed: bool
    custom_mode: int


@dataclass(frozen=True)
class CommandAck:
    """COMMAND_ACK: ``result`` is the MAV_RESULT name (ACCEPTED, DENIED, ...)."""

    command: int
    result: str


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED: metres and m/s in the autopilot's local NED frame."""

    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class Attitude:
    """ATTITUDE: FRD body, NED yaw (rad)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True)
class SystemStatus:
    """SYS_STATUS: battery and whether the pre-arm checks pass (None: not reported)."""

    battery_voltage_v: float
    battery_fraction: float | None
    is_prearm_ok: bool | None


@dataclass(frozen=True)
class GpsStatus:
    """GPS_RAW_INT: fix type (3 = 3D), satellites, and the fix: ``time_usec`` as sent (boot
    or UNIX time), degrees, metres above MSL, ground speed (m/s), course (deg from north,
    None: unknown), HDOP, and the receiver's 1-sigma accuracies (m, m, m/s; None: not
    reported)."""

    fix_type: int
    satellites_visible: int
    time_usec: int = 0
    latitude_deg: float = 0.0
    longitude_deg: float = 0.0
    altitude_m: float = 0.0
    ground_speed_m_s: float | None = None
    course_deg: float | None = None
    hdop: float | None = None
    horizontal_accuracy_m: float | None = None
    vertical_accuracy_m: float | None = None
    speed_accuracy_m_s: float | None = None


@dataclass(frozen=True)
class HighresImu:
    """HIGHRES_IMU: ``time_usec`` (the autopilot's boot clock), FRD body specific force
    (m/s²), rates (rad/s), field (gauss), absolute pressure (hPa), pressure altitude (m);
    ``fields_updated``: which of them are new in this message (HIGHRES_IMU_UPDATED_*)."""

    time_usec: int
    acceleration_m_s2: tuple[float, float, float]
    angular_rate_rad_s: tuple[float, float, float]
    magnetic_field_gauss: tuple[float, float, float]
    pressure_hpa: float
    pressure_altitude_m: float
    fields_updated: int


@dataclass(frozen=True)
class Odometry:
    """ODOMETRY as sent: ``time_usec`` (boot or UNIX time), the pose in ``frame_id``
    (MAV_FRAME; metres), the attitude quaternion (w, x, y, z: body FRD in NED), the velocity
    in ``child_frame_id`` (m/s), and the 21-number upper triangles of the pose's (x, y, z,
    roll, pitch, yaw) and the velocity's (vx, vy, vz, body rates) covariances (NaN first:
    unknown)."""

    time_usec: int
    frame_id: int
    child_frame_id: int
    position_m: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    velocity_m_s: tuple[float, float, float]
    pose_covariance: tuple[float, ...]
    velocity_covariance: tuple[float, ...]
    reset_counter: int


@dataclass(frozen=True)
class EkfStatus:
    """EKF_STATUS_REPORT: True when it has an absolute horizontal position."""

    has_position: bool


@dataclass(frozen=True)
class LandedState:
    """EXTENDED_SYS_STATE: ``unknown``/``on_ground``/``in_air``/``takeoff``/``landing``."""

    name: LandedStateName


@dataclass(frozen=True)
class EscTelemetry:
    """ESC_TELEMETRY_1_TO_4 (or _5_TO_8, _9_TO_12): four ESCs from ``first_motor`` (1-based)
    in SI units: °C, V, A, mAh consumed, rpm, and each ESC's packet count."""

    first_motor: int
    temperature_c: tuple[float, ...]
    voltage_v: tuple[float, ...]
    current_a: tuple[float, ...]
    consumed_mah: tuple[float, ...]
    rpm: tuple[float, ...]
    count: tuple[int, ...]


@dataclass(frozen=True)
class StatusText:
    """STATUSTEXT from the autopilot (pre-arm failures, failsafes)."""

    severity: int
    text: str


Event = (
    Heartbeat
    | CommandAck
    | LocalPosition
    | Attitude
    | SystemStatus
    | GpsStatus
    | HighresImu
    | EkfStatus
    | Odometry
    | LandedState
    | EscTelemetry
    | StatusText
)


class MavlinkLink:
    """A MAVLink 2 connection as the vehicle's companion computer: the vehicle's own system id
    (``system_id``, SYSID_THISMAV; 1 by default) and component 191
    (MAV_COMP_ID_ONBOARD_COMPUTER), talking to its autopilot (component 1). The ground
    station's identity (system 255, which ArduPilot's GCS failsafe watches) is not ours.

    Owns the pymavlink connection; ``close`` releases it. ``receive`` is for one thread,
    the send methods for any thread (a lock serialises them).
    """

    def __init__(
        self,
        url: str,
        system_id: int = 1,
        component_id: int = COMPANION_COMPONENT_ID,
        signing: SigningGuard | None = None,
    ) -> None:
        self._connection: Any = mavutil.mavlink_connection(
            url,
            source_system=system_id,
            source_component=component_id,
            dialect="ardupilotmega",
            autoreconnect=True,
        )
        self._send_lock = threading.Lock()
        self._signing: SigningGuard | None = None
        if signing is not None:
            self.use_signing(signing)
        self.target_system = system_id
        self.target_component = AUTOPILOT_COMPONENT_ID
        self.parse_failures = 0
        self.unused_messages = 0
        self.foreign_messages = 0
        self.send_failures = 0
        self.last_send_error = ""

    def use_signing(self, signing: SigningGuard) -> None:
        """Sign what is sent and check what arrives with ``signing`` from now on."""
        with self._send_lock:
            self._signing = signing
            signing.attach(self._connection.mav)

    @property
    def signing_counters(self) -> dict[str, int]:
        """The signing guard's counters (empty without signing)."""
        return {} if self._signing is None else dict(self._signing.counters)

    @property
    def bound_port(self) -> int | None:
        """The local UDP port of a ``udpin:`` link (port 0 picks one), else None."""
        port = getattr(self._connection, "port", None)
        name = getattr(port, "getsockname", None)
        return int(name()[1]) if callable(name) and self._connection.udp_server else None

    def receive(self, timeout_s: float) -> Event | None:
        """The next useful event from the target system, or None after ``timeout_s``."""
        try:
            message = self._connection.recv_match(blocking=True, timeout=timeout_s)
        except Exception:  # pymavlink raises for some broken input; count and go on
            self.parse_failures += 1
            return None
        if message is None or is_refused(message):
            return None
        if is_corrupt(message):
            self.parse_failures += 1
            return None
        if (
            message.get_srcSystem() != self.target_system
            or message.get_srcComponent() != self.target_component
        ):
            self.foreign_messages += 1
            return None
        try:
            event = _translate(message)
        except (AttributeError, TypeError, ValueError):
            self.parse_failures += 1
            return None
        if event is None:
            self.unused_messages += 1
        return event

    def _send(self, method: str, *arguments: Any) -> bool:
        with self._send_lock:
            if self._signing is not None:
                self._signing.stamp(self._connection.mav)
            try:
                getattr(self._connection.mav, method)(*arguments)
            except (OSError, ValueError) as error:
                # udpout before the peer is up, or a serial port unplugged: count, retry later.
                self.send_failures += 1
                self.last_send_error = str(error)
                return False
        return True

    def send_heartbeat(self) -> bool:
        """HEARTBEAT as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER, no autopilot)."""
        return self._send(
            "heartbeat_send",
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
        )

    def send_command(self, command: int, parameters: tuple[float, ...], confirmation: int) -> bool:
        """COMMAND_LONG with up to seven parameters (missing ones are 0)."""
        values = list(parameters) + [0.0] * (7 - len(parameters))
        return self._send(
            "command_long_send",
            self.target_system,
            self.target_component,
            command,
            confirmation,
            *values[:7],
        )

    def send_position_target(
        self,
        time_boot_ms: int,
        position_ned_m: tuple[float, float, float],
        velocity_ned_m_s: tuple[float, float, float],
        yaw_ned_rad: float,
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED with position, velocity feed-forward and yaw."""
        return self._send(
            "set_position_target_local_ned_send",
            time_boot_ms & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            mavlink.MAV_FRAME_LOCAL_NED,
            _TYPE_MASK_POSITION_VELOCITY_YAW,
            *position_ned_m,
            *velocity_ned_m_s,
            0.0,
            0.0,
            0.0,
            yaw_ned_rad,
            0.0,
        )

    def send_rc_override(self, channels_us: tuple[int, ...]) -> bool:
        """RC_CHANNELS_OVERRIDE with the 18 ``chanN_raw`` values (µs, or the message's ignore
        and release values: ``rc_override``)."""
        return self._send(
            "rc_channels_override_send",
            self.target_system,
            self.target_component,
            *channels_us,
        )

    def send_setup_signing(self, key: bytes, initial_timestamp: int) -> bool:
        """SETUP_SIGNING: the autopilot's new key, in plain text (send it over a wire only)."""
        return self._send(
            "setup_signing_send",
            self.target_system,
            self.target_component,
            list(key),
            initial_timestamp,
        )

    def close(self) -> None:
        """Close the connection."""
        self._connection.close()


def _translate(message: Any) -> Event | None:
    kind = message.get_type()
    if kind == "HEARTBEAT":
        if (
            message.type == mavlink.MAV_TYPE_GCS
            or message.autopilot == mavlink.MAV_AUTOPILOT_INVALID
        ):
            return None  # another ground station or companion, not the autopilot
        return Heartbeat(
            system_id=message.get_srcSystem(),
            component_id=message.get_srcComponent(),
            vehicle_type=int(message.type),
            autopilot=int(message.autopilot),
            is_armed=bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=int(message.custom_mode),
        )
    if kind == "COMMAND_ACK":
        return CommandAck(int(message.command), RESULT_NAMES.get(message.result, "UNKNOWN"))
    if kind == "LOCAL_POSITION_NED":
        return LocalPosition(
            (float(message.x), float(message.y), float(message.z)),
            (float(message.vx), float(message.vy), float(message.vz)),
        )
    if kind == "ATTITUDE":
        return Attitude(float(message.roll), float(message.pitch), float(message.yaw))
    if kind == "SYS_STATUS":
        present = message.onboard_control_sensors_present & PREARM_CHECK_BIT
        remaining = int(message.battery_remaining)
        return SystemStatus(
            battery_voltage_v=max(0.0, message.voltage_battery / 1000.0)
            if message.voltage_battery != 65535
            else 0.0,
            battery_fraction=None if remaining < 0 else min(1.0, remaining / 100.0),
            is_prearm_ok=bool(message.onboard_control_sensors_health & PREARM_CHECK_BIT)
            if present
            else None,
        )
    if kind == "GPS_RAW_INT":
        satellites = int(message.satellites_visible)

        def known(value: int, unknown: int, scale: float) -> float | None:
            return None if value == unknown else value * scale

        # h_acc, v_acc, vel_acc are MAVLink 2 extensions: 0 when not reported.
        return GpsStatus(
            int(message.fix_type),
            0 if satellites == 255 else satellites,
            time_usec=int(message.time_usec),
            latitude_deg=message.lat * 1e-7,
            longitude_deg=message.lon * 1e-7,
            altitude_m=message.alt / 1000.0,
            ground_speed_m_s=known(int(message.vel), 65535, 0.01),
            course_deg=known(int(message.cog), 65535, 0.01),
            hdop=known(int(message.eph), 65535, 0.01),
            horizontal_accuracy_m=known(int(message.h_acc), 0, 0.001),
            vertical_accuracy_m=known(int(message.v_acc), 0, 0.001),
            speed_accuracy_m_s=known(int(message.vel_acc), 0, 0.001),
        )
    if kind == "HIGHRES_IMU":
        return HighresImu(
            time_usec=int(message.time_usec),
            acceleration_m_s2=(float(message.xacc), float(message.yacc), float(message.zacc)),
            angular_rate_rad_s=(float(message.xgyro), float(message.ygyro), float(message.zgyro)),
            magnetic_field_gauss=(float(message.xmag), float(message.ymag), float(message.zmag)),
            pressure_hpa=float(message.abs_pressure),
            pressure_altitude_m=float(message.pressure_alt),
            fields_updated=int(message.fields_updated),
        )
    if kind == "EKF_STATUS_REPORT":
        flags = int(message.flags)
        has_position = (flags & EKF_POSITION_FLAGS) == EKF_POSITION_FLAGS
        return EkfStatus(has_position and not flags & EKF_CONST_POS_MODE)
    if kind == "ODOMETRY":
        return Odometry(
            time_usec=int(message.time_usec),
            frame_id=int(message.frame_id),
            child_frame_id=int(message.child_frame_id),
            position_m=(float(message.x), float(message.y), float(message.z)),
            quaternion=tuple(float(value) for value in message.q),  # type: ignore[arg-type]
            velocity_m_s=(float(message.vx), float(message.vy), float(message.vz)),
            pose_covariance=tuple(float(value) for value in message.pose_covariance),
            velocity_covariance=tuple(float(value) for value in message.velocity_covariance),
            reset_counter=int(message.reset_counter),
        )
    if kind == "EXTENDED_SYS_STATE":
        return LandedState(LANDED_STATE_NAMES.get(int(message.landed_state), "unknown"))
    if kind in _ESC_GROUP_FIRST_MOTOR:
        return EscTelemetry(
            first_motor=_ESC_GROUP_FIRST_MOTOR[kind],
            temperature_c=tuple(float(value) for value in message.temperature),
            voltage_v=tuple(value / 100.0 for value in message.voltage),
            current_a=tuple(value / 100.0 for value in message.current),
            consumed_mah=tuple(float(value) for value in message.totalcurrent),
            rpm=tuple(float(value) for value in message.rpm),
            count=tuple(int(value) for value in message.count),
        )
    if kind == "STATUSTEXT":
        return StatusText(int(message.severity), str(message.text))
    return None
