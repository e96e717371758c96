"""The simulated autopilot's MAVLink 2 face (the one pymavlink adapter of the simulator).

Listens on a loopback UDP (``udpin:127.0.0.1:PORT``, port 0 = ephemeral) or TCP
(``tcpin:127.0.0.1:PORT``) endpoint and speaks as ArduPilot Copter does: HEARTBEAT at 1 Hz
(type QUADROTOR, autopilot ARDUPILOTMEGA, the armed flag in ``base_mode``, the Copter mode
number in ``custom_mode``), and no other telemetry until asked by MAV_CMD_SET_MESSAGE_INTERVAL
or REQUEST_DATA_STREAM. Commands are answered with COMMAND_ACK. Its local NED frame has its
origin at the world origin (its EKF origin), so world ENU (x east, y north, z up) maps to
NED as (north = y, east = x, down = -z).
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink loads: speak MAVLink 2

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from landlib.geodesy import enu_to_geodetic  # noqa: E402
from services.sim.copter import CommandResult, SimulatedCopter  # noqa: E402

_STREAM_MESSAGES = {
    # REQUEST_DATA_STREAM stream id -> the messages ArduPilot puts in it.
    mavlink.MAV_DATA_STREAM_ALL: (1, 24, 30, 32, 33, 147, 193, 245),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (1, 24, 193),
    mavlink.MAV_DATA_STREAM_POSITION: (32, 33),
    mavlink.MAV_DATA_STREAM_EXTRA1: (30,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (147, 245),
}
_SUPPORTED_TELEMETRY = {1, 24, 30, 32, 33, 147, 193, 242, 245}


class MavlinkAutopilot:
    """Owns the MAVLink endpoint and its receive thread; ``close`` releases both.

    ``tick`` (from the simulator loop) sends the heartbeat and the requested telemetry.
    """

    def __init__(
        self,
        copter: SimulatedCopter,
        url: str,
        now_s: Callable[[], float],
        origin_geodetic: tuple[float, float, float],
        lock: threading.Lock,
    ) -> None:
        if not url.startswith(("udpin:127.0.0.1:", "tcpin:127.0.0.1:")):
            raise ValueError(f"autopilot URL must be udpin:/tcpin: on 127.0.0.1, got {url!r}")
        self._copter = copter
        self._now_s = now_s
        self._origin = origin_geodetic
        self._lock = lock
        self._connection: Any = mavutil.mavlink_connection(
            url, source_system=1, source_component=1, dialect="ardupilotmega"
        )
        # udpin binds ``port``; tcpin binds ``listen`` and accepts one client on it.
        bound = getattr(self._connection, "listen", None) or self._connection.port
        self.port = int(bound.getsockname()[1])
        self.url = url.rsplit(":", 1)[0] + f":{self.port}"
        self._intervals_s: dict[int, float] = {}
        self._next_send_s: dict[int, float] = {}
        self._next_heartbeat_s = 0.0
        self._stop = threading.Event()
        self.counters = {"messages_in": 0, "bad_data": 0, "commands": 0}
        self._thread = threading.Thread(target=self._receive_loop, name="sim-mavlink", daemon=True)
        self._thread.start()

    @property
    def connection_url(self) -> str:
        """What a bridge or ground station connects to (``udpout:``/``tcp:``)."""
        scheme = "udpout" if self.url.startswith("udpin") else "tcp"
        return f"{scheme}:127.0.0.1:{self.port}"

    # --- receive ---------------------------------------------------------------------------
    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                message = self._connection.recv_match(blocking=True, timeout=0.05)
            except Exception:  # pymavlink raises on some broken input and on a closed socket
                self.counters["bad_data"] += 1
                self._stop.wait(0.01)
                continue
            if message is None:
                continue
            if message.get_type() == "BAD_DATA":
                self.counters["bad_data"] += 1
                continue
            self.counters["messages_in"] += 1
            with self._lock:
                self._handle(message)

    def _handle(self, message: Any) -> None:
        kind = message.get_type()
        now = self._now_s()
        copter = self._copter
        if kind == "HEARTBEAT":
            copter.on_heartbeat(message.get_srcSystem(), now)
        elif kind == "COMMAND_LONG":
            if message.target_system in (0, 1):
                self._command(message, now)
        elif kind == "SET_MODE":
            if message.target_system in (0, 1):
                copter.set_mode(int(message.custom_mode), now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(message, now)
        elif kind == "REQUEST_DATA_STREAM":
            rate = float(message.req_message_rate)
            for message_id in _STREAM_MESSAGES.get(message.req_stream_id, ()):
                self._set_interval(
                    message_id, 1.0 / rate if message.start_stop and rate > 0 else -1
                )
        elif kind == "PARAM_REQUEST_LIST":
            self._send_parameters()

    def _set_interval(self, message_id: int, interval_s: float) -> bool:
        if message_id not in _SUPPORTED_TELEMETRY:
            return False
        if interval_s < 0:
            self._intervals_s.pop(message_id, None)
        else:
            self._intervals_s[message_id] = max(interval_s, 0.01)
            self._next_send_s[message_id] = 0.0
        return True

    def _command(self, message: Any, now: float) -> None:
        copter, command = self._copter, int(message.command)
        self.counters["commands"] += 1
        result = CommandResult.UNSUPPORTED
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            interval_us = float(message.param2)
            interval_s = 1.0 if interval_us == 0 else interval_us / 1e6
            ok = self._set_interval(int(message.param1), interval_s if interval_us >= 0 else -1)
            result = CommandResult.ACCEPTED if ok else CommandResult.DENIED
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            message_id = int(message.param1)
            result = (
                CommandResult.ACCEPTED
                if message_id in _SUPPORTED_TELEMETRY
                else (CommandResult.DENIED)
            )
            if result is CommandResult.ACCEPTED:
                self._send_telemetry(message_id, now)
        elif command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result = copter.arm(message.param1 > 0.5, int(message.param2) == 21196, now)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            result = copter.set_mode(int(message.param2), now)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = copter.takeoff(float(message.param7))
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = copter.land()
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = copter.return_to_launch()
        self._connection.mav.command_ack_send(command, result.value)

    def _position_target(self, message: Any, now: float) -> None:
        if message.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return
        mask = int(message.type_mask)
        position = None
        velocity = None
        if not mask & 0b111:
            position = (float(message.y), float(message.x), -float(message.z))
        if not mask & 0b111000:
            velocity = (float(message.vy), float(message.vx), -float(message.vz))
        if position is None and velocity is None:
            return
        self._copter.set_target(
            None if position is None else np.array(position),
            None if velocity is None else np.array(velocity),
            now,
        )

    def _send_parameters(self) -> None:
        settings = self._copter.settings
        parameters = {
            "FS_GCS_ENABLE": {"off": 0, "rtl": 1, "land": 5}[settings.gcs_failsafe],
            "FS_GCS_TIMEOUT": settings.gcs_timeout_s,
            "GUID_TIMEOUT": settings.guided_timeout_s,
            "SYSID_MYGCS": settings.gcs_system_id,
            "RTL_ALT": settings.rtl_altitude_m * 100.0,
        }
        for index, (name, value) in enumerate(parameters.items()):
            self._connection.mav.param_value_send(
                name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32, len(parameters), index
            )

    # --- send ------------------------------------------------------------------------------
    def tick(self) -> None:
        """Send the heartbeat (1 Hz), status texts and the telemetry whose interval is due."""
        now = self._now_s()
        copter = self._copter
        mav = self._connection.mav
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + 1.0
            base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if copter.is_armed:
                base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink.MAV_STATE_ACTIVE if copter.is_armed else mavlink.MAV_STATE_STANDBY
            mav.heartbeat_send(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode,
                int(copter.mode),
                status,
            )
        while copter.messages:
            severity, text = copter.messages.pop(0)
            mav.statustext_send(severity, text.encode()[:50])
        for message_id, interval in list(self._intervals_s.items()):
            if now >= self._next_send_s.get(message_id, 0.0):
                self._next_send_s[message_id] = now + interval
                self._send_telemetry(message_id, now)

    def _send_telemetry(self, message_id: int, now: float) -> None:
        copter = self._copter
        state = copter.physics.state
        mav = self._connection.mav
        x, y, z = (float(value) for value in state.position_m)
        vx, vy, vz = (float(value) for value in state.velocity_m_s)
        boot_ms = int(max(0.0, now - copter.boot_s) * 1000) & 0xFFFFFFFF
        ekf_ready = copter.is_ekf_ready(now)
        # NED yaw is clockwise from north; ENU yaw counter-clockwise from east.
        yaw_ned = _wrap(1.5707963267948966 - state.yaw_rad)
        if message_id == 1:
            sensors = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_PREARM_CHECK
            healthy = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            if not copter.prearm_failure(now):
                healthy |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
            remaining = int(round(copter.physics.battery_fraction * 100))
            mav.sys_status_send(
                sensors, sensors, healthy, 200, 48000, 1000, remaining, 0, 0, 0, 0, 0, 0
            )
        elif message_id == 24:
            latitude, longitude, altitude = enu_to_geodetic((x, y, z), self._origin)
            mav.gps_raw_int_send(
                int(now * 1e6),
                3 if ekf_ready else 1,
                int(latitude * 1e7),
                int(longitude * 1e7),
                int(altitude * 1000),
                80,
                120,
                int(((vx**2 + vy**2) ** 0.5) * 100),
                65535,
                14 if ekf_ready else 3,
            )
        elif message_id == 30:
            mav.attitude_send(
                boot_ms, state.roll_rad, -state.pitch_rad, yaw_ned, 0.0, 0.0, -state.yaw_rate_rad_s
            )
        elif message_id == 32:
            mav.local_position_ned_send(boot_ms, y, x, -z, vy, vx, -vz)
        elif message_id == 33:
            latitude, longitude, altitude = enu_to_geodetic((x, y, z), self._origin)
            heading = int(((yaw_ned * 57.29577951308232) % 360.0) * 100)
            mav.global_position_int_send(
                boot_ms,
                int(latitude * 1e7),
                int(longitude * 1e7),
                int(altitude * 1000),
                int(z * 1000),
                int(vy * 100),
                int(vx * 100),
                int(-vz * 100),
                heading,
            )
        elif message_id == 147:
            remaining = int(round(copter.physics.battery_fraction * 100))
            voltages = [4000] * 10
            mav.battery_status_send(0, 0, 0, 32767, voltages, 1000, -1, -1, remaining)
        elif message_id == 193:
            flags = mavlink.EKF_ATTITUDE
            if ekf_ready:
                flags |= (
                    mavlink.EKF_VELOCITY_HORIZ
                    | mavlink.EKF_VELOCITY_VERT
                    | mavlink.EKF_POS_HORIZ_REL
                    | mavlink.EKF_POS_HORIZ_ABS
                    | mavlink.EKF_POS_VERT_ABS
                    | mavlink.EKF_PRED_POS_HORIZ_REL
                    | mavlink.EKF_PRED_POS_HORIZ_ABS
                )
            else:
                flags |= mavlink.EKF_CONST_POS_MODE
            mav.ekf_status_report_send(flags, 0.1, 0.1, 0.1, 0.1, 0.0)
        elif message_id == 242:
            hx, hy, hz = (float(value) for value in copter.home_m)
            latitude, longitude, altitude = enu_to_geodetic((hx, hy, hz), self._origin)
            mav.home_position_send(
                int(latitude * 1e7),
                int(longitude * 1e7),
                int(altitude * 1000),
                hy,
                hx,
                -hz,
                [1, 0, 0, 0],
                0,
                0,
                0,
            )
        elif message_id == 245:
            mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, int(copter.landed_state))

    def close(self) -> None:
        """Stop the receive thread and close the socket."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._connection.close()


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))
