"""The FCS bridge's core: a companion computer for an ArduPilot-Copter-style autopilot.

Runs over a ``MavlinkLink`` (or anything with its methods). It keeps the autopilot's
telemetry (converted to world ENU by ``landlib.frames``), sends heartbeats from the caller's
loop, asks for telemetry (ArduPilot streams nothing but HEARTBEAT until asked), runs commands
against their COMMAND_ACK with a timeout and retries, streams position targets, and watches
the mode: a mode change it did not ask for to a pilot mode (STABILIZE, LOITER, ...) is a
manual takeover, after which it commands nothing until an explicit ``guided`` request.

Safe state: setpoints older than ``setpoint_timeout_s`` -> hold (a position target where the
vehicle is, which ArduPilot holds indefinitely); still none after ``hover_then_land_s`` while
airborne -> LAND.

The pilot in the air (``fly_sticks``): control's ``FlightSticks`` are flown in the pilot mode
``pilot_mode`` (LOITER, or ALT_HOLD) as RC_CHANNELS_OVERRIDE (``rc_override``), never as
motor commands; the first sticks switch the autopilot to that mode, which, being asked for,
is not a pilot takeover. Sticks older than ``sticks_timeout_s`` release the override (the
autopilot's own RC failsafe applies); ``hold`` while piloting switches to BRAKE (the sticks
released: stop and hold position); ``land``, ``kill`` and GUIDED release it too.
``kill`` force-disarms (MAV_CMD_COMPONENT_ARM_DISARM param2 21196): in flight the vehicle
falls. Mode names are pymavlink's (``mavutil.mode_mapping_acm``). Which command
runs when, and for how long, is ``fcs_commands``' business.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import msgspec

from landlib import frames
from landlib.mavlink_dialect import COPTER_MODE_NUMBERS, FORCE_ARM_MAGIC, copter_mode_name
from schemas.base import Positive, PositiveInteger
from schemas.vehicle import (
    ActuatorHealth,
    FlightSetpoint,
    FlightState,
    FlightSticks,
    LandedStateName,
)
from services.bridges.actuator_health import ActuatorMonitor
from services.bridges.fcs_estimate import EstimateRelay
from services.bridges.fcs_sensors import SensorRelay
from services.bridges.frame_alignment import FrameAlignment
from services.bridges.mavlink_link import (
    COMMAND_ARM_DISARM,
    COMMAND_LAND,
    COMMAND_SET_MESSAGE_INTERVAL,
    COMMAND_SET_MODE,
    COMMAND_TAKEOFF,
    CUSTOM_MODE_FLAG,
    ESC_TELEMETRY_MESSAGE_ID,
    HIGHRES_IMU_MESSAGE_ID,
    ODOMETRY_MESSAGE_ID,
    TELEMETRY_MESSAGE_IDS,
    Attitude,
    CommandAck,
    EkfStatus,
    EscTelemetry,
    Event,
    GpsStatus,
    Heartbeat,
    HighresImu,
    LandedState,
    LocalPosition,
    Odometry,
    StatusText,
    SystemStatus,
)
from services.bridges.rc_override import override_channels, release_channels

PILOT_MODES = frozenset({"STABILIZE", "ACRO", "ALT_HOLD", "LOITER", "DRIFT", "SPORT", "POSHOLD"})
"""Modes a pilot selects on the RC; switching to one of them is a manual takeover."""
NEVER_S = -1e9
"""A time (s) long before any clock's now: "not yet"."""
STOPPED = "STOPPED"
"""``command``'s result when the caller stopped waiting (cancelled, or past its deadline)."""


def never() -> bool:
    """The default ``should_stop``: wait until done or timed out."""
    return False


class Link(Protocol):
    """What the bridge needs from a MAVLink link (``MavlinkLink`` is the real one)."""

    parse_failures: int
    send_failures: int

    def receive(self, timeout_s: float) -> Event | None: ...
    def send_heartbeat(self) -> bool: ...
    def send_command(
        self, command: int, parameters: tuple[float, ...], confirmation: int
    ) -> bool: ...
    def send_position_target(
        self,
        time_boot_ms: int,
        position_ned_m: tuple[float, float, float],
        velocity_ned_m_s: tuple[float, float, float],
        yaw_ned_rad: float,
    ) -> bool: ...
    def send_rc_override(self, channels_us: tuple[int, ...]) -> bool: ...


class FcsBridgeSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Timing (s), rates (Hz) and the autopilot's local origin in the world (ENU m).

    ``pilot_mode``: the Copter mode the pilot's sticks fly in (LOITER holds position and
    altitude with the sticks centred; ALT_HOLD only the altitude); ``sticks_timeout_s``: no
    fresh sticks for this long releases the RC override."""

    command_timeout_s: Positive = 1.5
    command_attempts: PositiveInteger = 3
    telemetry_rate_hz: Positive = 10.0
    setpoint_rate_hz: Positive = 20.0
    setpoint_timeout_s: Positive = 0.5
    hover_then_land_s: Positive = 10.0
    heartbeat_period_s: Positive = 1.0
    link_timeout_s: Positive = 3.0
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pilot_mode: Literal["LOITER", "ALT_HOLD"] = "LOITER"
    sticks_timeout_s: Positive = 0.3


@dataclass
class _Telemetry:
    heartbeat_s: float | None = None
    telemetry_s: float | None = None
    is_armed: bool = False
    mode_number: int = -1
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    battery_voltage_v: float = 0.0
    battery_fraction: float = 0.0
    is_prearm_ok: bool | None = None
    gps_fix_type: int = 0
    satellites_visible: int = 0
    is_ekf_position_ok: bool = False
    landed_state: LandedStateName = "unknown"
    has_position: bool = False
    position_s: float | None = None
    """When the last LOCAL_POSITION_NED arrived (the bridge's clock, s)."""


class FcsBridge:
    """Thread-safe; ``start`` runs the receive thread, the owner's loop calls ``tick``.

    The blocking commands (``command``, ``set_mode``, ``arm``, ...) take ``should_stop``, a
    predicate checked at least every 0.1 s and whenever ``wake`` is called: when it turns
    True they stop retrying and waiting and return failure. Each leaves what happened in
    ``last_command_detail``; the receive thread and ``tick`` leave theirs in ``last_event``.
    """

    def __init__(
        self,
        link: Link,
        settings: FcsBridgeSettings,
        now_s: Callable[[], float] = time.monotonic,
        log: Callable[[str], None] = lambda text: None,
        sensors: SensorRelay | None = None,
        actuators: ActuatorMonitor | None = None,
        estimates: EstimateRelay | None = None,
        alignment: FrameAlignment | None = None,
    ) -> None:
        """``sensors``: relays the autopilot's own sensors (HIGHRES_IMU, GPS_RAW_INT), which
        the bridge then asks for; ``actuators``: judges its ESCs and motors from
        ESC_TELEMETRY, which the bridge then asks for at ``telemetry_rate_hz``;
        ``estimates``: relays its estimate with its covariance (ODOMETRY), asked for at
        ``telemetry_rate_hz``; ``alignment``: maps control's position targets from
        perception's frame into the autopilot's (``frame_alignment``; fed by
        ``observe_estimate``); None: none of them."""
        self._link = link
        self._alignment = alignment
        self._sensors = sensors
        self._estimates = estimates
        self._actuators = actuators
        self._settings = settings
        self._now_s = now_s
        self._log = log
        self._changed = threading.Condition()
        self._telemetry = _Telemetry()
        self._acks: dict[int, tuple[int, str]] = {}
        self._ack_sequence = 0
        self._requested_mode: str | None = None
        self._is_commanding = False
        self.is_manual_takeover = False
        self.last_event = ""
        self.last_command_detail = ""
        self._setpoint: FlightSetpoint | None = None
        self._setpoint_received_s = 0.0
        self._hold_position_m: tuple[float, float, float] | None = None
        self._is_holding = False
        self._next_heartbeat_s = 0.0
        self._next_setpoint_s = 0.0
        self._next_telemetry_request_s = 0.0
        self._is_piloting = False
        self._sticks_received_s = 0.0
        self._pilot_mode_requested_s = NEVER_S
        self.counters = {
            "heartbeats_in": 0,
            "acks_in": 0,
            "setpoints_out": 0,
            "hold_setpoints_out": 0,
            "command_retries": 0,
            "telemetry_requests": 0,
            "late_arms_undone": 0,
            "overrides_out": 0,
            "override_releases": 0,
        }
        self.status_texts: list[str] = []
        self._status_text_count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive_loop, name="fcs-rx", daemon=True)

    # --- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Start the receive thread."""
        self._thread.start()

    def close(self) -> None:
        """Stop the receive thread (the link's owner closes the link)."""
        self._stop.set()
        self.wake()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    @property
    def is_receiving(self) -> bool:
        """False when the receive thread has died (a fault)."""
        return self._thread.is_alive()

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            event = self._link.receive(0.05)
            if event is not None:
                self.handle(event, self._now_s())

    # --- inbound ---------------------------------------------------------------------------
    def handle(self, event: Event, now_s: float) -> None:
        """Take one event from the link (the receive thread; tests call it directly)."""
        with self._changed:
            telemetry = self._telemetry
            if isinstance(event, Heartbeat):
                self.counters["heartbeats_in"] += 1
                telemetry.heartbeat_s = now_s
                telemetry.is_armed = event.is_armed
                if event.custom_mode != telemetry.mode_number:
                    self._on_mode_change(telemetry.mode_number, event.custom_mode)
                    telemetry.mode_number = event.custom_mode
            elif isinstance(event, CommandAck):
                self.counters["acks_in"] += 1
                self._ack_sequence += 1
                self._acks[event.command] = (self._ack_sequence, event.result)
            elif isinstance(event, HighresImu):
                if self._sensors is not None:
                    self._sensors.on_imu(event)
            elif isinstance(event, Odometry):
                if self._estimates is not None:
                    self._estimates.on_odometry(event)
            elif isinstance(event, EscTelemetry):
                if self._actuators is not None:
                    self._actuators.on_telemetry(event, now_s)
            elif isinstance(event, StatusText):
                self.status_texts.append(event.text)
                del self.status_texts[:-20]
                self._status_text_count += 1
                self._log(f"autopilot: {event.text}")
            else:
                telemetry.telemetry_s = now_s
                if isinstance(event, LocalPosition):
                    telemetry.position_s = now_s
                self._take_telemetry(event)
                if isinstance(event, GpsStatus) and self._sensors is not None:
                    self._sensors.on_gps(event)
            self._changed.notify_all()

    def _take_telemetry(self, event: Event) -> None:
        telemetry, origin = self._telemetry, self._settings.origin_m
        if isinstance(event, LocalPosition):
            telemetry.position_m = frames.ned_to_enu(event.position_ned_m, origin)
            telemetry.velocity_m_s = frames.ned_to_enu(event.velocity_ned_m_s)
            telemetry.has_position = True
        elif isinstance(event, Attitude):
            telemetry.roll_rad, telemetry.pitch_rad = frames.attitude_frd_to_flu(
                event.roll_rad, event.pitch_rad
            )
            telemetry.yaw_rad = frames.yaw_ned_to_enu(event.yaw_rad)
        elif isinstance(event, SystemStatus):
            telemetry.battery_voltage_v = event.battery_voltage_v
            if event.battery_fraction is not None:
                telemetry.battery_fraction = event.battery_fraction
            telemetry.is_prearm_ok = event.is_prearm_ok
        elif isinstance(event, GpsStatus):
            telemetry.gps_fix_type = min(8, max(0, event.fix_type))
            telemetry.satellites_visible = event.satellites_visible
        elif isinstance(event, EkfStatus):
            telemetry.is_ekf_position_ok = event.has_position
        elif isinstance(event, LandedState):
            telemetry.landed_state = event.name

    def _on_mode_change(self, old_number: int, new_number: int) -> None:
        new_name = copter_mode_name(new_number)
        if old_number < 0 or new_name == self._requested_mode:
            return
        was_commanding = self._is_commanding
        self._is_commanding = False
        self._setpoint = None
        if new_name in PILOT_MODES:
            if was_commanding or self._requested_mode is not None:
                self.is_manual_takeover = True
                self.last_event = f"manual takeover: pilot selected {new_name}"
        else:
            self.last_event = f"autopilot changed mode to {new_name} on its own"
        self._log(self.last_event)

    # --- queries ---------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        """The autopilot's current mode name ("UNKNOWN" before the first heartbeat)."""
        with self._changed:
            number = self._telemetry.mode_number
        return "UNKNOWN" if number < 0 else copter_mode_name(number)

    @property
    def is_armed(self) -> bool:
        """The armed flag of the last heartbeat."""
        with self._changed:
            return self._telemetry.is_armed

    def is_connected(self, now_s: float) -> bool:
        """True when a heartbeat arrived within the link timeout."""
        with self._changed:
            last = self._telemetry.heartbeat_s
        return last is not None and now_s - last <= self._settings.link_timeout_s

    def is_ready_to_arm(self) -> bool:
        """Pre-arm checks pass (when reported) and the EKF has an absolute position."""
        with self._changed:
            telemetry = self._telemetry
            prearm = telemetry.is_prearm_ok
            return (
                telemetry.is_ekf_position_ok
                and telemetry.gps_fix_type >= 3
                and (prearm is None or prearm)
            )

    def flight_state(self, now_s: float) -> FlightState:
        """The telemetry as a FlightState (world ENU); the command report is the executor's."""
        connected = self.is_connected(now_s)
        ready = self.is_ready_to_arm()
        mode = self.mode
        with self._changed:
            t = self._telemetry
            return FlightState(
                stamp_s=max(0.0, now_s),
                is_connected=connected,
                is_armed=t.is_armed,
                flight_mode=mode,
                landed_state=t.landed_state,
                position_m=t.position_m,
                velocity_m_s=t.velocity_m_s,
                roll_rad=t.roll_rad,
                pitch_rad=t.pitch_rad,
                yaw_rad=t.yaw_rad,
                battery_voltage_v=t.battery_voltage_v,
                battery_fraction=t.battery_fraction,
                gps_fix_type=t.gps_fix_type,
                satellites_visible=min(255, t.satellites_visible),
                is_ekf_position_ok=t.is_ekf_position_ok,
                is_ready_to_arm=ready,
                is_manual_takeover=self.is_manual_takeover,
                last_event=self.last_event[:4000],
            )

    def actuator_health(self, now_s: float) -> ActuatorHealth | None:
        """The ESCs and motors with their verdicts (None: not watched)."""
        with self._changed:
            if self._actuators is None:
                return None
            return self._actuators.health(now_s, self._telemetry.is_armed)

    def wait_for(
        self,
        predicate: Callable[[], bool],
        timeout_s: float,
        should_stop: Callable[[], bool] = never,
    ) -> bool:
        """Block until ``predicate()`` holds (checked on each telemetry change, on ``wake``,
        and at least every 0.1 s) or the timeout, or until ``should_stop()``; True when the
        predicate held."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._stop.is_set() or should_stop():
                return False
            with self._changed:
                self._changed.wait(min(remaining, 0.1))
        return True

    def wake(self) -> None:
        """Make every ``wait_for`` check its predicates now (a caller's ``should_stop``
        changed)."""
        with self._changed:
            self._changed.notify_all()

    # --- outbound: the owner's loop ----------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Heartbeat, telemetry requests, and the setpoint stream; call at >= 20 Hz."""
        settings = self._settings
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + settings.heartbeat_period_s
            self._link.send_heartbeat()
        with self._changed:
            telemetry_s = self._telemetry.telemetry_s
            heartbeat_s = self._telemetry.heartbeat_s
        is_telemetry_stale = telemetry_s is None or now_s - telemetry_s > settings.link_timeout_s
        if (
            heartbeat_s is not None
            and is_telemetry_stale
            and now_s >= self._next_telemetry_request_s
        ):
            # Ask again while none arrives: the autopilot may have rebooted and forgotten.
            self._next_telemetry_request_s = now_s + 2.0
            self.request_telemetry()
        if now_s >= self._next_setpoint_s:
            self._next_setpoint_s = now_s + 1.0 / settings.setpoint_rate_hz
            self._stream_setpoint(now_s)
        with self._changed:
            age_s = now_s - self._sticks_received_s
            is_stale = self._is_piloting and age_s > settings.sticks_timeout_s
        if is_stale:
            self.last_event = f"no fresh sticks for {age_s:.2f} s: RC override released"
            self.stop_piloting(self.last_event)

    def request_telemetry(self) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each telemetry message (fire and forget: the
        stream itself is the acknowledgement, and ``tick`` asks again while it is missing)."""
        self.counters["telemetry_requests"] += 1
        interval_us = 1e6 / self._settings.telemetry_rate_hz
        for message_id in TELEMETRY_MESSAGE_IDS.values():
            self._link.send_command(COMMAND_SET_MESSAGE_INTERVAL, (message_id, interval_us), 0)
        if self._actuators is not None:
            self._link.send_command(
                COMMAND_SET_MESSAGE_INTERVAL, (ESC_TELEMETRY_MESSAGE_ID, interval_us), 0
            )
        if self._estimates is not None:
            self._link.send_command(
                COMMAND_SET_MESSAGE_INTERVAL, (ODOMETRY_MESSAGE_ID, interval_us), 0
            )
        if self._sensors is not None:
            imu_interval_us = self._sensors.sample_period_s * 1e6
            self._link.send_command(
                COMMAND_SET_MESSAGE_INTERVAL, (HIGHRES_IMU_MESSAGE_ID, imu_interval_us), 0
            )

    def _stream_setpoint(self, now_s: float) -> None:
        with self._changed:
            if not self._is_commanding or self._setpoint is None:
                return
            setpoint = self._setpoint
            age = now_s - self._setpoint_received_s
            position_now = self._telemetry.position_m
            is_airborne = self._telemetry.landed_state in ("in_air", "takeoff")
        if self._is_holding and self._hold_position_m is not None:
            position, velocity, yaw = self._hold_position_m, (0.0, 0.0, 0.0), setpoint.yaw_rad
            self.counters["hold_setpoints_out"] += 1
        elif age <= self._settings.setpoint_timeout_s:
            self._hold_position_m = None
            position, velocity, yaw = setpoint.position_m, setpoint.velocity_m_s, setpoint.yaw_rad
            if self._alignment is not None:
                with self._changed:
                    position = self._alignment.to_autopilot(position)
            self.counters["setpoints_out"] += 1
        else:
            if self._hold_position_m is None:
                self._hold_position_m = position_now
                self._log(f"no fresh setpoint for {age:.2f} s: holding position")
            position, velocity, yaw = self._hold_position_m, (0.0, 0.0, 0.0), setpoint.yaw_rad
            self.counters["hold_setpoints_out"] += 1
            if age > self._settings.hover_then_land_s and is_airborne:
                self._log("no setpoint for the hover time: landing")
                with self._changed:
                    self._is_commanding = False
                    self._requested_mode = "LAND"
                    self.last_event = "setpoint timeout: LAND"
                self._link.send_command(COMMAND_LAND, (), 0)
                return
        self._link.send_position_target(
            int(now_s * 1000),
            frames.enu_to_ned(position, self._settings.origin_m),
            frames.enu_to_ned(velocity),
            frames.yaw_enu_to_ned(yaw),
        )

    def observe_estimate(self, position_m: tuple[float, float, float], now_s: float) -> None:
        """Pair perception's position (world ENU m, arrived at ``now_s``, the bridge's clock)
        with the autopilot's latest, for the frame alignment (nothing without one, or before
        the autopilot's first position)."""
        with self._changed:
            telemetry = self._telemetry
            if self._alignment is None or telemetry.position_s is None:
                return
            self._alignment.observe(
                position_m,
                telemetry.position_m,
                telemetry.velocity_m_s,
                now_s - telemetry.position_s,
                now_s,
            )

    @property
    def frame_offset_m(self) -> tuple[float, float, float]:
        """The offset added to control's position targets (ENU m; zero without alignment)."""
        with self._changed:
            return (0.0, 0.0, 0.0) if self._alignment is None else self._alignment.offset_m

    def set_setpoint(self, setpoint: FlightSetpoint, now_s: float) -> bool:
        """Take a setpoint to stream; False (ignored) while not commanding (takeover, not
        GUIDED)."""
        with self._changed:
            if not self._is_commanding:
                return False
            self._setpoint = setpoint
            self._setpoint_received_s = now_s
            self._is_holding = False
            return True

    # --- the pilot's sticks ----------------------------------------------------------------
    @property
    def is_piloting(self) -> bool:
        """True while the sticks are flown as RC override."""
        with self._changed:
            return self._is_piloting

    def fly_sticks(self, sticks: FlightSticks, now_s: float) -> bool:
        """Fly ``sticks`` (received at ``now_s``, the bridge's clock) as RC override at once;
        switch the autopilot to ``pilot_mode`` when it is not there (asked again every
        ``command_timeout_s`` until its heartbeat shows it, without waiting: the override must
        not wait for a mode change). False (ignored) while a pilot flies the flight controller
        directly (a takeover on its own RC)."""
        pilot_mode = self._settings.pilot_mode
        with self._changed:
            if self.is_manual_takeover:
                self.last_command_detail = "sticks: refused, a pilot flies the flight controller"
                return False
            self._is_piloting = True
            self._is_commanding = False
            self._setpoint = None
            self._sticks_received_s = now_s
            current = copter_mode_name(self._telemetry.mode_number)
            is_mode_due = (
                current != pilot_mode
                and now_s - self._pilot_mode_requested_s >= self._settings.command_timeout_s
            )
            refusal = self._acks.get(COMMAND_SET_MODE, (0, ""))[1]
            is_refused = (
                is_mode_due
                and self._pilot_mode_requested_s != NEVER_S
                and refusal not in ("", "ACCEPTED", "IN_PROGRESS")
            )
            refused_text = (
                f"pilot mode {pilot_mode} refused ({refusal}): the sticks fly in {current}"
            )
            is_new_refusal = is_refused and self.last_event != refused_text
            if is_refused:
                # Said where the operator looks (FlightState.last_event, the status).
                self.last_event = refused_text
            if is_mode_due:
                self._pilot_mode_requested_s = now_s
                self._requested_mode = pilot_mode
        self._link.send_rc_override(
            override_channels(sticks.roll, sticks.pitch, sticks.yaw, sticks.climb)
        )
        self.counters["overrides_out"] += 1
        if is_new_refusal:
            self._log(refused_text)
        if is_mode_due:
            self._log(f"pilot sticks: switching the autopilot to {pilot_mode}")
            parameters = (CUSTOM_MODE_FLAG, COPTER_MODE_NUMBERS[pilot_mode])
            self._link.send_command(COMMAND_SET_MODE, parameters, 0)
        return True

    def stop_piloting(self, reason: str) -> bool:
        """Release the RC override (channels 1..4 back to the radio) if the sticks were being
        flown; True when they were."""
        with self._changed:
            was_piloting, self._is_piloting = self._is_piloting, False
            self._pilot_mode_requested_s = NEVER_S
        if was_piloting:
            self._link.send_rc_override(release_channels())
            self.counters["override_releases"] += 1
            self._log(f"RC override released: {reason}")
        return was_piloting

    def kill(self, should_stop: Callable[[], bool] = never) -> bool:
        """The motor emergency stop: force disarm (MAV_CMD_COMPONENT_ARM_DISARM, param2
        21196), which ArduPilot obeys even in flight: the rotors stop and the vehicle falls.
        True once the heartbeat shows it disarmed."""
        self.stop_piloting("kill")
        with self._changed:
            self._is_commanding = False
            self._setpoint = None
        self._log("KILL: force disarm")
        result = self.command(COMMAND_ARM_DISARM, (0.0, FORCE_ARM_MAGIC), "kill", should_stop)
        return result == "ACCEPTED" and self.wait_for(lambda: not self.is_armed, 3.0, should_stop)

    def hold(self, now_s: float, should_stop: Callable[[], bool] = never) -> bool:
        """Hold where the vehicle is (a position target, kept until the next setpoint, with no
        hover-then-land timeout: holding was asked for). While the sticks are flown (or the
        autopilot is in ``pilot_mode`` without a pilot of its own): the override released and
        BRAKE, which stops and holds position. False only when BRAKE failed; not commanding
        otherwise leaves nothing to hold."""
        was_piloting = self.stop_piloting("hold")
        with self._changed:
            is_in_pilot_mode = (
                copter_mode_name(self._telemetry.mode_number) == self._settings.pilot_mode
                and not self.is_manual_takeover
                and self._telemetry.is_armed
            )
        if was_piloting or is_in_pilot_mode:
            is_braking = self.set_mode("BRAKE", self._settings.command_timeout_s * 2, should_stop)
            self.last_command_detail = f"hold: BRAKE {'on' if is_braking else 'failed'}"
            return is_braking
        with self._changed:
            if not self._is_commanding:
                self.last_command_detail = "hold: nothing to hold, not commanding"
                return True
            position = self._telemetry.position_m
            self._setpoint = FlightSetpoint(stamp_s=max(0.0, now_s), position_m=position)
            self._setpoint_received_s = now_s
            self._hold_position_m = position
            self._is_holding = True
        self.last_command_detail = "hold: holding position"
        return True

    # --- commands (block the caller; not for the receive thread) -----------------------------
    def command(
        self,
        command: int,
        parameters: tuple[float, ...],
        name: str,
        should_stop: Callable[[], bool] = never,
    ) -> str:
        """Send COMMAND_LONG until its COMMAND_ACK arrives: the MAV_RESULT name, "TIMEOUT"
        after every attempt, or ``STOPPED`` when ``should_stop`` turned True first."""
        return self._command(command, parameters, name, should_stop)[0]

    def _command(
        self,
        command: int,
        parameters: tuple[float, ...],
        name: str,
        should_stop: Callable[[], bool],
    ) -> tuple[str, int]:
        """``command``'s result, and the acknowledgement sequence number before the last
        attempt (an acknowledgement after it answers that attempt; -1: nothing was sent)."""
        settings = self._settings
        sequence_before = -1
        for attempt in range(settings.command_attempts):
            if should_stop():
                return STOPPED, sequence_before
            with self._changed:
                sequence_before = self._acks.get(command, (0, ""))[0]
            if attempt:
                self.counters["command_retries"] += 1
            self._link.send_command(command, parameters, min(attempt, 255))
            if self.wait_for(
                functools.partial(self._is_answered, command, sequence_before),
                settings.command_timeout_s,
                should_stop,
            ):
                with self._changed:
                    result = self._acks[command][1]
                self.last_command_detail = f"{name}: {result}"
                return result, sequence_before
            if should_stop():
                return STOPPED, sequence_before
        self.last_command_detail = f"{name}: no COMMAND_ACK after {settings.command_attempts} tries"
        return "TIMEOUT", sequence_before

    def _is_answered(self, command: int, sequence_before: int) -> bool:
        with self._changed:
            entry = self._acks.get(command)
            return entry is not None and entry[0] > sequence_before and entry[1] != "IN_PROGRESS"

    def _refuse_during_takeover(self, name: str) -> bool:
        if self.is_manual_takeover:
            self.last_command_detail = f"{name}: refused, manual takeover (request guided)"
            return True
        return False

    def set_mode(
        self, name: str, timeout_s: float = 5.0, should_stop: Callable[[], bool] = never
    ) -> bool:
        """Change mode and wait until the heartbeat shows it. GUIDED clears a takeover."""
        if name not in COPTER_MODE_NUMBERS:
            raise ValueError(f"unknown Copter mode {name!r}")
        if name != self._settings.pilot_mode:
            self.stop_piloting(f"mode {name} requested")
        with self._changed:
            self._requested_mode = name
        parameters = (CUSTOM_MODE_FLAG, COPTER_MODE_NUMBERS[name])
        result = self.command(COMMAND_SET_MODE, parameters, f"mode {name}", should_stop)
        if result != "ACCEPTED":
            return False
        if not self.wait_for(lambda: self.mode == name, timeout_s, should_stop):
            self.last_command_detail = f"mode {name}: accepted, but the heartbeat shows {self.mode}"
            return False
        with self._changed:
            if name == "GUIDED":
                self.is_manual_takeover = False
                self._is_commanding = True
        return True

    def wait_until_ready(self, timeout_s: float, should_stop: Callable[[], bool] = never) -> bool:
        """Wait for a heartbeat, then for the pre-arm checks and EKF position."""
        if not self.wait_for(lambda: self.is_connected(self._now_s()), timeout_s, should_stop):
            self.last_command_detail = "no heartbeat from the autopilot"
            return False
        if not self.wait_for(self.is_ready_to_arm, timeout_s, should_stop):
            self.last_command_detail = f"not ready to arm{self._latest_status_text(0)}"
            return False
        return True

    def _latest_status_text(self, count_before: int) -> str:
        """ ": <the autopilot's last STATUSTEXT>" when one arrived after ``count_before``."""
        with self._changed:
            if self._status_text_count > count_before and self.status_texts:
                return f": {self.status_texts[-1]}"
        return ""

    def arm(self, timeout_s: float = 60.0, should_stop: Callable[[], bool] = never) -> bool:
        """Arm, retrying with back-off (0.5 s doubling to 4 s) while the autopilot refuses.

        An arm the caller gave up on (``should_stop``) must not arm the vehicle later: when
        its last attempt is still unanswered, the answer is awaited, and an ACCEPTED one is
        undone at once with a disarm (the vehicle is on the ground: it has just armed).
        """
        if self._refuse_during_takeover("arm"):
            return False
        if self.is_armed:
            self.last_command_detail = "arm: already armed"
            return True
        deadline = time.monotonic() + timeout_s
        delay = 0.5
        texts_before = self._status_text_count
        result, sequence_before = "TIMEOUT", -1
        while time.monotonic() < deadline and not self._stop.is_set():
            result, sequence_before = self._command(COMMAND_ARM_DISARM, (1.0,), "arm", should_stop)
            if result == "ACCEPTED":
                if self.wait_for(lambda: self.is_armed, 3.0, should_stop):
                    return True
                break
            if result == STOPPED:
                break
            self.last_command_detail = f"arm: {result}{self._latest_status_text(texts_before)}"
            pause = min(delay, max(0.0, deadline - time.monotonic()))
            if self.wait_for(should_stop, pause) or should_stop():
                result = STOPPED
                break
            delay = min(delay * 2.0, 4.0)
        if (
            result == STOPPED
            and sequence_before >= 0
            and self.wait_for(
                lambda: self._is_answered(COMMAND_ARM_DISARM, sequence_before),
                self._settings.command_timeout_s,
            )
        ):
            with self._changed:
                result = self._acks[COMMAND_ARM_DISARM][1]
        if result == "ACCEPTED":
            # Accepted after the caller gave up, or never shown armed: it must not stay armed.
            self.undo_arm()
        return False

    def undo_arm(self) -> None:
        """Disarm after an arm that was accepted once its caller had given up on it (the
        vehicle is on the ground: it has only just armed). Not interruptible."""
        self.counters["late_arms_undone"] += 1
        self._log("arm accepted after it was given up: disarming")
        disarmed = self._command(COMMAND_ARM_DISARM, (0.0,), "disarm", never)[0]
        self.last_command_detail = f"arm: accepted after it was given up; disarm {disarmed}"

    def disarm(self, should_stop: Callable[[], bool] = never) -> bool:
        """Disarm (the autopilot refuses while flying); True once the heartbeat shows it."""
        result = self.command(COMMAND_ARM_DISARM, (0.0,), "disarm", should_stop)
        return result == "ACCEPTED" and self.wait_for(lambda: not self.is_armed, 3.0, should_stop)

    def takeoff(self, altitude_m: float, should_stop: Callable[[], bool] = never) -> bool:
        """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above the take-off point (GUIDED, armed)."""
        if self._refuse_during_takeover("takeoff"):
            return False
        parameters = (0, 0, 0, 0, 0, 0, altitude_m)
        return self.command(COMMAND_TAKEOFF, parameters, "takeoff", should_stop) == "ACCEPTED"

    def land(self, should_stop: Callable[[], bool] = never) -> bool:
        """MAV_CMD_NAV_LAND where the vehicle is; the bridge stops streaming setpoints (and
        flying sticks)."""
        self.stop_piloting("land")
        with self._changed:
            self._requested_mode = "LAND"
            self._is_commanding = False
            self._setpoint = None
        return self.command(COMMAND_LAND, (), "land", should_stop) == "ACCEPTED"

    def release(self) -> None:
        """Stop commanding (hand the vehicle to the pilot or another GCS) without a mode change.
        The sticks are not touched: control releases on the change to manual, and its sticks
        may already be flying by the time the release is run."""
        with self._changed:
            self._is_commanding = False
            self._setpoint = None
        self.last_command_detail = "released"
