"""The simulated autopilot's MAVLink 2 face (the one pymavlink adapter of the simulator).

Serves a loopback endpoint as ArduPilot SITL does, from config: ``tcpin:127.0.0.1:PORT`` (a
TCP server, like SITL's ``tcp:5760``; every client that connects is served, any number at
once, and may reconnect) or ``udpin:127.0.0.1:PORT`` (every address that sent a datagram
within ``UDP_PEER_TIMEOUT_S``); port 0 picks a free one (``connection_url`` says which).
Every client gets every message, as from a SITL serial port; packets are framed and parsed by
pymavlink (one parser per client), the sockets are this module's because pymavlink's
``tcpin`` serves one client once.

It speaks as ArduPilot Copter: HEARTBEAT at 1 Hz (type QUADROTOR, autopilot ARDUPILOTMEGA,
the armed flag in ``base_mode``, the Copter mode number in ``custom_mode``), and no other
telemetry until asked by MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE or
REQUEST_DATA_STREAM. Commands are answered with COMMAND_ACK. The rotors' ESCs report as
ArduPilot's do (``AP_ESC_Telem``): asking for ESC_TELEMETRY_1_TO_4 (or the EXTRA3 stream)
sends every ESC in groups of four, ESC_TELEMETRY_1_TO_4, then _5_TO_8 and _9_TO_12 as far as
there are rotors; BATTERY_STATUS carries the pack's voltage (split over the cell fields in
65.534 V pieces above 65.535 V, as ArduPilot does), its current and what was consumed.
It flies on the physics' truth, and LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ATTITUDE say
what it flies on (the frame of the bridge's setpoints and holds); its EKF's estimate, with
its own errors and their covariance (``autopilot_estimate``), is ODOMETRY, sent once asked
for (as PX4 does: ArduPilot streams no message with a covariance). Its
local NED frame has its origin at the world origin (its EKF origin); conversions are
``landlib.frames``. Received messages are counted apart: handled, valid but unused by the
simulation, corrupt (including ids the dialect does not define).

With MAVLink 2 signing (a ``SigningGuard``, from ``simulator.mavlink_signing``) it signs what it
sends and every client's parser checks what arrives with the same guard, as ArduPilot does with
a key installed: frames unsigned (where signing is required), signed with another key or
replayed are dropped before the simulation sees them, counted by the guard
(``signing_counters``). SETUP_SIGNING installs a key (or, all zero with timestamp 0, turns
signing off) as ArduPilot's ``handle_setup_signing`` does: at once, on every client, unsigned
frames refused from then on; with a key installed, only a SETUP_SIGNING signed with it gets
through to change it; an all-zero key turns signing off. The key lives in memory only
(ArduPilot keeps it in its storage).
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from landlib import frames
from landlib.geodesy import enu_to_geodetic
from landlib.mavlink_dialect import (
    COPTER_MODE_NUMBERS,
    FORCE_ARM_MAGIC,
    HIGHRES_IMU_BAROMETER_FIELDS,
    HIGHRES_IMU_MAGNETOMETER_FIELDS,
    HIGHRES_IMU_SAMPLE_FIELDS,
    LANDED_STATE_NUMBERS,
    RESULT_NUMBERS,
    copter_mode_name,
    is_corrupt,
    mavlink,
    upper_triangle,
)
from landlib.mavlink_signing import SigningGuard, is_refused
from schemas.sensors import BarometerReading, MagnetometerReading
from services.sim.autopilot_estimate import AutopilotEstimate
from services.sim.copter import CommandResult, SimulatedCopter
from services.sim.escs import EscBank
from services.sim.sensors import SensorOutput, SensorSuite

UDP_PEER_TIMEOUT_S = 10.0
"""A UDP client that sent nothing for this long (s) is no longer sent to."""
TCP_OUTBOX_LIMIT_BYTES = 65536
"""A TCP client that does not read loses whole packets beyond this backlog (as a full UART)."""

_TELEMETRY_STREAMS = {
    # REQUEST_DATA_STREAM stream id -> the messages ArduPilot puts in it.
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4,
    ),
}
_TELEMETRY_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(
    message_id for stream in _TELEMETRY_STREAMS.values() for message_id in stream
)
_POSITION_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_VELOCITY_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
_ESC_GROUPS = (
    # Four ESCs a message; ArduPilot sends the groups that have an ESC.
    "esc_telemetry_1_to_4_send",
    "esc_telemetry_5_to_8_send",
    "esc_telemetry_9_to_12_send",
)
_UINT16_MAX = 65535
_GCS_MESSAGES = frozenset({"HEARTBEAT", "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL"})
"""What resets ArduPilot's GCS failsafe when it comes from SYSID_MYGCS."""


@dataclass
class _Peer:
    """One client: its parser (partial packets survive between reads) and what it was sent."""

    parser: Any
    connection: socket.socket | None = None
    """TCP: the accepted connection; UDP: None (the server socket sends)."""
    address: tuple[str, int] = ("", 0)
    heard_s: float = 0.0
    outbox: bytearray = field(default_factory=bytearray)


class _LoopbackServer:
    """The sockets: accepts TCP clients or hears UDP peers, parses what they send, and
    writes every packet pymavlink's encoder hands it to all of them (``write``)."""

    def __init__(self, url: str, signing: SigningGuard | None) -> None:
        scheme, host, port = _parse_url(url)
        self.is_tcp = scheme == "tcpin"
        kind = socket.SOCK_STREAM if self.is_tcp else socket.SOCK_DGRAM
        self._socket = socket.socket(socket.AF_INET, kind)
        try:
            self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._socket.bind((host, port))
            if self.is_tcp:
                self._socket.listen(8)
        except OSError:
            self._socket.close()
            raise
        self._socket.setblocking(False)
        self._signing = signing
        self.port = int(self._socket.getsockname()[1])
        self._peers: dict[object, _Peer] = {}
        self._lock = threading.Lock()
        self.dropped_packets = 0

    def set_signing(self, signing: SigningGuard | None) -> None:
        """Check every client's frames with ``signing`` from now on (None: signing off)."""
        with self._lock:
            self._signing = signing
            for peer in self._peers.values():
                if signing is None:
                    SigningGuard.detach(peer.parser)
                else:
                    signing.attach(peer.parser)

    def _parser(self) -> Any:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True  # garbage becomes BAD_DATA messages, never an exception
        if self._signing is not None:
            self._signing.attach(parser)
        return parser

    @property
    def peer_count(self) -> int:
        """Clients served now (TCP: connected; UDP: heard from recently)."""
        with self._lock:
            return len(self._peers)

    def receive(self, timeout_s: float) -> list[tuple[Any, int]]:
        """What arrived within ``timeout_s``: (message, sender system id) pairs, where a
        message may be pymavlink's BAD_DATA."""
        with self._lock:
            connections = [peer.connection for peer in self._peers.values() if peer.connection]
        readable, _, _ = select.select([self._socket, *connections], [], [], timeout_s)
        received: list[tuple[Any, int]] = []
        for ready in readable:
            if ready is self._socket and self.is_tcp:
                self._accept()
                continue
            peer, data = self._read(ready)
            if peer is None or not data:
                continue
            try:
                messages = peer.parser.parse_buffer(data) or []
            except Exception:  # a pymavlink decoder raising on a malformed payload
                peer.parser = self._parser()
                messages = [mavlink.MAVLink_bad_data(bytearray(data), "undecodable")]
            received.extend((message, int(message.get_srcSystem())) for message in messages)
        self._flush()
        return received

    def _accept(self) -> None:
        try:
            connection, address = self._socket.accept()
        except OSError:
            return
        connection.setblocking(False)
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._peers[connection] = _Peer(self._parser(), connection, address, time.monotonic())

    def _read(self, ready: socket.socket) -> tuple[_Peer | None, bytes]:
        return self._read_tcp(ready) if self.is_tcp else self._read_udp()

    def _read_udp(self) -> tuple[_Peer | None, bytes]:
        try:
            data, address = self._socket.recvfrom(65536)
        except OSError:
            return None, b""
        now = time.monotonic()
        with self._lock:
            for key, old in list(self._peers.items()):
                if now - old.heard_s > UDP_PEER_TIMEOUT_S:
                    del self._peers[key]
            peer = self._peers.get(address)
            if peer is None:
                peer = self._peers[address] = _Peer(self._parser(), None, address)
            peer.heard_s = now
        return peer, data

    def _read_tcp(self, connection: socket.socket) -> tuple[_Peer | None, bytes]:
        try:
            data = connection.recv(65536)
        except BlockingIOError:
            return None, b""
        except OSError:
            data = b""
        with self._lock:
            peer = self._peers.get(connection)
        if peer is None:
            return None, b""
        if not data:  # the client closed the connection (or it broke)
            self._drop(connection)
            return None, b""
        peer.heard_s = time.monotonic()
        return peer, data

    def _drop(self, connection: socket.socket) -> None:
        with self._lock:
            self._drop_locked(connection)

    def _drop_locked(self, connection: socket.socket) -> None:
        self._peers.pop(connection, None)
        connection.close()

    def write(self, packet: bytes) -> None:
        """Send one packed message to every client (called by pymavlink's encoder; from the
        simulator loop and the receive thread, hence the lock around the whole send)."""
        with self._lock:
            for peer in self._peers.values():
                if peer.connection is None:
                    try:
                        self._socket.sendto(packet, peer.address)
                    except OSError:
                        self.dropped_packets += 1  # a peer that went away: as a radio would
                elif len(peer.outbox) + len(packet) > TCP_OUTBOX_LIMIT_BYTES:
                    self.dropped_packets += 1
                else:
                    peer.outbox.extend(packet)
            self._flush_locked()

    def _flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        """Hand the TCP clients' backlogs to their sockets as far as they take them (never
        blocks: what a full socket does not take waits for the next flush)."""
        for peer in list(self._peers.values()):
            if peer.connection is None or not peer.outbox:
                continue
            try:
                sent = peer.connection.send(peer.outbox)
            except BlockingIOError:
                continue
            except OSError:
                self._drop_locked(peer.connection)
                continue
            del peer.outbox[:sent]

    def close(self) -> None:
        """Close every client connection and the server socket."""
        with self._lock:
            connections = [peer.connection for peer in self._peers.values() if peer.connection]
            self._peers.clear()
        for connection in connections:
            connection.close()
        self._socket.close()


def _parse_url(url: str) -> tuple[str, str, int]:
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in ("udpin", "tcpin") or host != "127.0.0.1" or not port.isdigit():
        raise ValueError(
            f"autopilot URL must be udpin:127.0.0.1:PORT or tcpin:127.0.0.1:PORT, got {url!r}"
        )
    return scheme, host, int(port)


class MavlinkAutopilot:
    """Owns the MAVLink endpoint and its receive thread; ``close`` releases both.

    ``tick`` (from the simulator loop) sends the heartbeat and the requested telemetry.
    """

    def __init__(
        self,
        copter: SimulatedCopter,
        sensors: SensorSuite,
        escs: EscBank,
        estimate: AutopilotEstimate,
        url: str,
        now_s: Callable[[], float],
        origin_geodetic: tuple[float, float, float],
        lock: threading.Lock,
        signing: SigningGuard | None = None,
    ) -> None:
        self._copter = copter
        self._sensors = sensors
        self._escs = escs
        self._estimate = estimate
        self._now_s = now_s
        self._origin = origin_geodetic
        self._lock = lock
        self._server = _LoopbackServer(url, signing)
        self.system_id = copter.settings.system_id
        self._mav: Any = mavlink.MAVLink(
            self._server, srcSystem=self.system_id, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        self._signing = signing
        if signing is not None:
            signing.attach(self._mav)
        self.port = self._server.port
        self._intervals_s: dict[int, float] = {}
        self._next_send_s: dict[int, float] = {}
        self._next_heartbeat_s = 0.0
        self._is_imu_streamed = False
        self._pending_magnetometer: list[MagnetometerReading] = []
        self._pending_barometer: list[BarometerReading] = []
        self._stop = threading.Event()
        self.counters = {
            "messages_in": 0,
            "unused_messages": 0,
            "bad_data": 0,
            "commands": 0,
            "rc_overrides": 0,
            "signing_setups": 0,
        }
        """Received: handled or unused valid messages, corrupt packets, COMMAND_LONGs,
        RC_CHANNELS_OVERRIDEs and SETUP_SIGNINGs for this system."""
        self._telemetry: dict[int, Callable[[float], None]] = {
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._send_system_status,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self._send_gps,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._send_attitude,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._send_local_position,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._send_global_position,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._send_battery,
            mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: self._send_ekf_status,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._send_home,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_landed_state,
            mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4: self._send_escs,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: self._send_odometry,
        }
        self._thread = threading.Thread(target=self._receive_loop, name="sim-mavlink", daemon=True)
        self._thread.start()

    @property
    def connection_url(self) -> str:
        """What a bridge or ground station connects to (``udpout:``/``tcp:``)."""
        scheme = "tcp" if self._server.is_tcp else "udpout"
        return f"{scheme}:127.0.0.1:{self.port}"

    @property
    def client_count(self) -> int:
        """Clients served now (TCP: connected; UDP: heard from recently)."""
        return self._server.peer_count

    @property
    def signing_counters(self) -> dict[str, int]:
        """The signing guard's counters (empty without signing)."""
        return {} if self._signing is None else dict(self._signing.counters)

    @property
    def dropped_packets(self) -> int:
        """Packets not delivered: to a TCP client that stopped reading, or a UDP peer gone."""
        return self._server.dropped_packets

    # --- receive ---------------------------------------------------------------------------
    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                received = self._server.receive(0.05)
            except (OSError, ValueError):
                # A socket closed under select: the endpoint is stopping, or a client left.
                self._stop.wait(0.01)
                continue
            for message, system_id in received:
                if is_refused(message):
                    continue  # counted by the signing guard
                if is_corrupt(message):
                    self.counters["bad_data"] += 1
                    continue
                self.counters["messages_in"] += 1
                with self._lock:
                    if not self._handle(message, system_id):
                        self.counters["unused_messages"] += 1

    def _is_for_me(self, message: Any) -> bool:
        return int(message.target_system) in (0, self.system_id)

    def _handle(self, message: Any, system_id: int) -> bool:
        """Act on one valid message; False when the simulation has no use for it."""
        kind = message.get_type()
        now = self._now_s()
        copter = self._copter
        if kind in _GCS_MESSAGES:
            copter.on_gcs_message(system_id, now)
            if kind == "RC_CHANNELS_OVERRIDE" and self._is_for_me(message):
                copter.on_rc_override(
                    tuple(int(getattr(message, f"chan{n}_raw")) for n in range(1, 19)), now
                )
                self.counters["rc_overrides"] += 1
            return True
        if kind == "COMMAND_LONG" and self._is_for_me(message):
            self._command(message, now)
        elif kind == "SET_MODE" and self._is_for_me(message):
            copter.set_mode(copter_mode_name(int(message.custom_mode)), now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and self._is_for_me(message):
            self._position_target(message, now)
        elif kind == "REQUEST_DATA_STREAM" and self._is_for_me(message):
            rate = float(message.req_message_rate)
            for message_id in _TELEMETRY_STREAMS.get(message.req_stream_id, ()):
                self._set_interval(
                    message_id, 1.0 / rate if message.start_stop and rate > 0 else -1
                )
        elif kind == "PARAM_REQUEST_LIST" and self._is_for_me(message):
            self._send_parameters()
        elif kind == "SETUP_SIGNING" and self._is_for_me(message):
            self._setup_signing(bytes(message.secret_key), int(message.initial_timestamp))
        else:
            return False
        return True

    def _setup_signing(self, key: bytes, initial_timestamp: int) -> None:
        """ArduPilot's ``handle_setup_signing``: the new key on every client at once (the
        counts go on); an all-zero key turns signing off (ArduPilot's needs timestamp 0 as
        well, and would take the all-zero key otherwise: a key anyone knows)."""
        self.counters["signing_setups"] += 1
        previous = self._signing
        if not any(key):
            signing = None
            SigningGuard.detach(self._mav)
        else:
            link_id = previous.link_id if previous is not None else 0
            signing = SigningGuard(key, link_id=link_id)
            if previous is not None:
                signing.counters = previous.counters
            signing.attach(self._mav)
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, initial_timestamp)
        self._signing = signing
        self._server.set_signing(signing)

    def _set_interval(self, message_id: int, interval_s: float) -> bool:
        if message_id == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU:
            # Sent per IMU sample as the sensors release them (``take_sensors``), not on a
            # timer: any interval turns the stream on, -1 off.
            self._is_imu_streamed = interval_s >= 0
            return True
        if message_id not in self._telemetry:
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
        result: CommandResult = "UNSUPPORTED"
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            interval_us = float(message.param2)
            interval_s = 1.0 if interval_us == 0 else interval_us / 1e6
            ok = self._set_interval(int(message.param1), interval_s if interval_us >= 0 else -1)
            result = "ACCEPTED" if ok else "DENIED"
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            send = self._telemetry.get(int(message.param1))
            result = "DENIED" if send is None else "ACCEPTED"
            if send is not None:
                send(now)
        elif command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(message.param2) == FORCE_ARM_MAGIC
            result = copter.arm(message.param1 > 0.5, force, now)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            result = copter.set_mode(copter_mode_name(int(message.param2)), now)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = copter.takeoff(float(message.param7))
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = copter.land()
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = copter.return_to_launch()
        self._mav.command_ack_send(command, RESULT_NUMBERS[result])

    def _position_target(self, message: Any, now: float) -> None:
        if message.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return
        mask = int(message.type_mask)
        position = velocity = None
        if not mask & _POSITION_IGNORED:
            position = frames.ned_to_enu((message.x, message.y, message.z))
        if not mask & _VELOCITY_IGNORED:
            velocity = frames.ned_to_enu((message.vx, message.vy, message.vz))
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
            "SYSID_THISMAV": settings.system_id,
            "SYSID_MYGCS": settings.gcs_system_id,
            "FS_GCS_ENABLE": {"off": 0, "rtl": 1, "land": 5}[settings.gcs_failsafe],
            "FS_GCS_TIMEOUT": settings.gcs_timeout_s,
            "GUID_TIMEOUT": settings.guided_timeout_s,
            "RTL_ALT": settings.rtl_altitude_m * 100.0,
        }
        for index, (name, value) in enumerate(parameters.items()):
            self._mav.param_value_send(
                name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32, len(parameters), index
            )

    # --- send ------------------------------------------------------------------------------
    def tick(self) -> None:
        """Send the heartbeat (1 Hz), status texts and the telemetry whose interval is due."""
        now = self._now_s()
        copter = self._copter
        if self._signing is not None:
            self._signing.stamp(self._mav)
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + 1.0
            base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if copter.is_armed:
                base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink.MAV_STATE_ACTIVE if copter.is_armed else mavlink.MAV_STATE_STANDBY
            self._mav.heartbeat_send(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode,
                COPTER_MODE_NUMBERS[copter.mode],
                status,
            )
        while copter.messages:
            severity, text = copter.messages.pop(0)
            self._mav.statustext_send(severity, text.encode()[:50])
        for message_id, interval in list(self._intervals_s.items()):
            if now >= self._next_send_s.get(message_id, 0.0):
                self._next_send_s[message_id] = now + interval
                self._telemetry[message_id](now)

    def take_sensors(self, readings: SensorOutput) -> None:
        """The simulated sensors' readings just released (the simulator's lock held), as the
        flight controller's own: once HIGHRES_IMU is requested, one per IMU sample (FRD body,
        its stamp as ``time_usec``), each magnetometer and barometer reading folded into the
        first sample at or after it (``fields_updated`` says which). (GPS_RAW_INT reports
        the receiver's newest fix by itself: ``SensorSuite.newest_fix``.)"""
        if not self._is_imu_streamed:
            return
        self._pending_magnetometer += readings.magnetometer
        self._pending_barometer += readings.barometer
        if readings.imu is None:
            return
        for sample in readings.imu.samples:
            fields = HIGHRES_IMU_SAMPLE_FIELDS
            magnetic_gauss = (0.0, 0.0, 0.0)
            pressure_hpa = altitude_m = 0.0
            pending_field = self._pending_magnetometer
            if pending_field and pending_field[0].stamp_s <= sample.stamp_s + 1e-9:
                reading = pending_field.pop(0)
                forward, left, up = reading.field_ut  # µT, FLU: gauss, FRD
                magnetic_gauss = frames.body_flu_frd((forward / 100, left / 100, up / 100))
                fields |= HIGHRES_IMU_MAGNETOMETER_FIELDS
            pending_pressure = self._pending_barometer
            if pending_pressure and pending_pressure[0].stamp_s <= sample.stamp_s + 1e-9:
                barometer = pending_pressure.pop(0)
                pressure_hpa, altitude_m = barometer.pressure_pa / 100.0, barometer.altitude_m
                fields |= HIGHRES_IMU_BAROMETER_FIELDS | mavlink.HIGHRES_IMU_UPDATED_TEMPERATURE
            self._mav.highres_imu_send(
                int(round(sample.stamp_s * 1e6)),
                *frames.body_flu_frd(sample.acceleration_m_s2),
                *frames.body_flu_frd(sample.angular_rate_rad_s),
                *magnetic_gauss,
                pressure_hpa,
                0.0,
                altitude_m,
                20.0,
                fields,
            )

    def _boot_ms(self, now: float) -> int:
        return int(max(0.0, now - self._copter.boot_s) * 1000) & 0xFFFFFFFF

    def _geodetic_e7(self, position_m: frames.Triple) -> tuple[int, int, int]:
        """Latitude and longitude (1e-7 degrees) and altitude (mm) of a world position."""
        latitude, longitude, altitude = enu_to_geodetic(position_m, self._origin)
        return int(latitude * 1e7), int(longitude * 1e7), int(altitude * 1000)

    def _send_system_status(self, now: float) -> None:
        copter = self._copter
        sensors = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        healthy = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
        if not copter.prearm_failure(now):
            healthy |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        remaining = int(round(copter.physics.battery_fraction * 100))
        self._mav.sys_status_send(
            sensors, sensors, healthy, 200, 48000, 1000, remaining, 0, 0, 0, 0, 0, 0
        )

    def _send_gps(self, now: float) -> None:
        """The newest fix of the simulated receiver (no fix before the autopilot's EKF is
        ready: the simulator's stand-in for a GPS still acquiring)."""
        ekf_ready = self._copter.is_ekf_ready(now)
        fix = self._sensors.newest_fix(now)
        if fix is None or not ekf_ready:
            self._mav.gps_raw_int_send(
                int(now * 1e6), mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 3
            )
            return
        east, north = fix.velocity_m_s[0], fix.velocity_m_s[1]
        speed = math.hypot(east, north)
        # Course over ground: centidegrees clockwise from north, unknown (65535) standing.
        course = int(round(math.degrees(math.atan2(east, north)) * 100)) % 36000
        self._mav.gps_raw_int_send(
            int(round(fix.stamp_s * 1e6)),
            min(fix.fix_type, mavlink.GPS_FIX_TYPE_RTK_FIXED),
            int(round(fix.latitude_deg * 1e7)),
            int(round(fix.longitude_deg * 1e7)),
            int(round(fix.altitude_m * 1000)),
            80,
            120,
            int(round(speed * 100)),
            course if speed > 0.0 else 65535,
            14,
            0,
            int(round(fix.horizontal_accuracy_m * 1000)),
            int(round(fix.vertical_accuracy_m * 1000)),
            int(round(fix.speed_accuracy_m_s * 1000)),
        )

    def _send_attitude(self, now: float) -> None:
        state = self._copter.physics.state
        roll, pitch = frames.attitude_flu_to_frd(state.roll_rad, state.pitch_rad)
        rates = frames.body_flu_frd((0.0, 0.0, state.yaw_rate_rad_s))
        self._mav.attitude_send(
            self._boot_ms(now), roll, pitch, frames.yaw_enu_to_ned(state.yaw_rad), *rates
        )

    def _send_local_position(self, now: float) -> None:
        state = self._copter.physics.state
        self._mav.local_position_ned_send(
            self._boot_ms(now),
            *frames.enu_to_ned(_triple(state.position_m)),
            *frames.enu_to_ned(_triple(state.velocity_m_s)),
        )

    def _send_global_position(self, now: float) -> None:
        state = self._copter.physics.state
        position = _triple(state.position_m)
        latitude, longitude, altitude = self._geodetic_e7(position)
        velocity_cm_s = (
            int(value * 100) for value in frames.enu_to_ned(_triple(state.velocity_m_s))
        )
        # hdg: centidegrees in [0, 36000), the message's own convention.
        heading = int(round(math.degrees(frames.yaw_enu_to_ned(state.yaw_rad)) * 100)) % 36000
        self._mav.global_position_int_send(
            self._boot_ms(now),
            latitude,
            longitude,
            altitude,
            int(position[2] * 1000),
            *velocity_cm_s,
            heading,
        )

    def _send_odometry(self, now: float) -> None:
        """ODOMETRY (common dialect; PX4 streams it, ArduPilot does not): the estimate with
        its covariance, local NED, the velocity in NED too (child frame LOCAL_NED). Not sent
        before the EKF has a position."""
        if not self._copter.is_ekf_ready(now):
            return
        estimate = self._estimate.at(now, self._copter.physics.state)
        roll, pitch = frames.attitude_flu_to_frd(estimate.roll_rad, estimate.pitch_rad)
        yaw = frames.yaw_enu_to_ned(estimate.yaw_rad)
        x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        pose = np.zeros((6, 6))
        pose[0:3, 0:3] = frames.covariance_enu_ned(estimate.position_covariance_m2)
        pose[3:6, 3:6] = frames.attitude_covariance_flu_frd(estimate.attitude_covariance_rad2)
        twist = np.zeros((6, 6))
        twist[0:3, 0:3] = frames.covariance_enu_ned(estimate.velocity_covariance_m2_s2)
        twist[3:6, 3:6] = np.nan  # the body rates' are not estimated
        self._mav.odometry_send(
            int(round(now * 1e6)),
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_LOCAL_NED,
            *frames.enu_to_ned(_triple(estimate.position_m)),
            [float(w), float(x), float(y), float(z)],
            *frames.enu_to_ned(_triple(estimate.velocity_m_s)),
            *frames.body_flu_frd((0.0, 0.0, self._copter.physics.state.yaw_rate_rad_s)),
            upper_triangle(pose),
            upper_triangle(twist),
            0,
            mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
            100,
        )

    def _send_battery(self, now: float) -> None:
        physics, escs = self._copter.physics, self._escs
        remaining = int(round(physics.battery_fraction * 100))
        voltages = [_UINT16_MAX] * 10  # UINT16_MAX: no such cell
        left_mv = int(round(escs.pack_voltage_v * 1000))
        for index in range(len(voltages)):
            if left_mv <= 0:
                break
            voltages[index] = min(left_mv, _UINT16_MAX - 1)
            left_mv -= voltages[index]
        # int16 centiamperes: a hover's 450 A saturates the field at 327.67 A;
        # the consumed charge and energy carry the rest.
        current_ca = min(32767, int(round(escs.pack_current_a * 100)))
        consumed_mah = int(escs.pack_consumed_mah)
        energy_hj = int(physics.state.energy_used_j / 100)
        self._mav.battery_status_send(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            32767,  # INT16_MAX: temperature unknown
            voltages,
            current_ca,
            min(consumed_mah, 2**31 - 1),
            min(energy_hj, 2**31 - 1),
            remaining,
        )

    def _send_escs(self, now: float) -> None:
        escs = self._escs.escs
        for first, encoder in zip(range(0, len(escs), 4), _ESC_GROUPS, strict=False):
            group = escs[first : first + 4]
            padding = [0] * (4 - len(group))
            getattr(self._mav, encoder)(
                [min(255, max(0, int(round(esc.temperature_c)))) for esc in group] + padding,
                [min(_UINT16_MAX, int(round(esc.voltage_v * 100))) for esc in group] + padding,
                [min(_UINT16_MAX, int(round(esc.current_a * 100))) for esc in group] + padding,
                [int(esc.consumed_mah) & _UINT16_MAX for esc in group] + padding,
                [min(_UINT16_MAX, int(round(esc.rpm))) for esc in group] + padding,
                [esc.count & _UINT16_MAX for esc in group] + padding,
            )

    def _send_ekf_status(self, now: float) -> None:
        flags = mavlink.EKF_ATTITUDE
        if self._copter.is_ekf_ready(now):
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
        self._mav.ekf_status_report_send(flags, 0.1, 0.1, 0.1, 0.1, 0.0)

    def _send_home(self, now: float) -> None:
        home = _triple(self._copter.home_m)
        latitude, longitude, altitude = self._geodetic_e7(home)
        self._mav.home_position_send(
            latitude, longitude, altitude, *frames.enu_to_ned(home), [1, 0, 0, 0], 0, 0, 0
        )

    def _send_landed_state(self, now: float) -> None:
        self._mav.extended_sys_state_send(
            mavlink.MAV_VTOL_STATE_UNDEFINED, LANDED_STATE_NUMBERS[self._copter.landed_state]
        )

    def close(self) -> None:
        """Stop the receive thread and close the sockets."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._server.close()


def _triple(values: Any) -> frames.Triple:
    return (float(values[0]), float(values[1]), float(values[2]))
