"""The simulated VCU, MCU and steering servo: the far end of the VCU bridge's CAN link.

Receives ``VCU_Command`` frames and checks them as a real VCU must (AUTOSAR E2E profile 1's
check state machine, the same ``landlib.can_e2e`` as the bridge, so only OK / OKSOMELOST
commands are used; its own command timeout -> stop and ``FaultCommandTimeout``); sends
``VCU_Status``, ``MCU_Status`` and ``Steering_Status`` at their DBC rates from the physics
state. For tests it can damage its own status frames on purpose (wrong CRC, repeated
counter, silence) so the bridge's receive checks can be exercised over the real transport.
"""

from __future__ import annotations

import enum
import math
import threading
from dataclasses import dataclass
from typing import Any

from landlib.can_e2e import E2ECheckSettings, E2EProtector, status_counters
from landlib.vcu_dbc import (
    COMMAND,
    MCU_STATUS,
    STATUS_FRAMES,
    STEERING_STATUS,
    VCU_STATUS,
    FrameError,
    VcuDatabase,
)
from schemas.vehicle_description import VehicleDescription
from services.sim.can_endpoint import CanEndpoint
from services.sim.physics import VehicleStateVector


class Damage(enum.Enum):
    """Deliberate faults in the status frames the device sends (test and bench use)."""

    NONE = "none"
    WRONG_CRC = "wrong_crc"
    REPEATED_COUNTER = "repeated_counter"
    SILENCE = "silence"


@dataclass(frozen=True)
class GroundInput:
    """What the VCU makes of the last valid command: the physics' ground input."""

    target_speed_m_s: float
    steering_angle_rad: float
    brake_fraction: float
    is_drive_enabled: bool
    gear: str
    is_stop_active: bool


_STOPPED = GroundInput(0.0, 0.0, 1.0, False, "park", True)


class SimulatedVcu:
    """Thread-safe: ``on_frame`` runs on the transport's thread, ``tick`` on the sim loop."""

    def __init__(self, database: VcuDatabase, vehicle: VehicleDescription) -> None:
        self._database = database
        self._vehicle = vehicle
        self._lock = threading.Lock()
        self._endpoint: CanEndpoint | None = None
        # The bridge's default receive parameters: a VCU configured like its peer.
        self._receiver = database.receiver(COMMAND, E2ECheckSettings())
        self._protectors: dict[str, E2EProtector] = {
            name: database.protector(name) for name in STATUS_FRAMES
        }
        self._command = _STOPPED
        self._command_fault_e2e = False
        self._next_status_s = 0.0
        self._damage = Damage.NONE
        self._damage_frames_left = 0
        self._counters = {"commands": 0, "stop_requests": 0, "undecodable": 0}
        self.last_stop_request_s: float | None = None
        """Simulation time (s) of the latest command frame with ``StopRequest`` set."""
        self._now_s = 0.0

    @property
    def counters(self) -> dict[str, int]:
        """Commands used, stop requests among them, undecodable frames, and ``e2e_<status>``:
        each E2E check status of the command frames."""
        with self._lock:
            return self._counters | status_counters([self._receiver])

    def attach(self, endpoint: CanEndpoint) -> None:
        """Send status frames through ``endpoint`` from now on."""
        with self._lock:
            self._endpoint = endpoint

    def damage(self, kind: Damage, frames: int) -> None:
        """Damage the next ``frames`` status frames of every message as ``kind`` says."""
        with self._lock:
            self._damage = kind
            self._damage_frames_left = frames

    def on_frame(self, frame_id: int, data: bytes) -> None:
        """Take a frame from the bus (transport thread)."""
        if frame_id != self._database.frame_id(COMMAND):
            return
        try:
            frame = self._database.decode(frame_id, data)
        except FrameError:
            with self._lock:
                self._counters["undecodable"] += 1
            return
        with self._lock:
            status = self._receiver.on_frame(data, frame.counter, self._now_s)
            if status.is_error:
                self._command_fault_e2e = True
            if not status.is_usable:
                return
            self._command_fault_e2e = False
            self._counters["commands"] += 1
            signals = frame.signals
            is_stop = bool(signals["StopRequest"])
            if is_stop:
                self._counters["stop_requests"] += 1
                self.last_stop_request_s = self._now_s
            self._command = GroundInput(
                target_speed_m_s=0.0 if is_stop else float(signals["TargetSpeed"]),
                steering_angle_rad=float(signals["SteeringAngle"]),
                brake_fraction=1.0 if is_stop else float(signals["BrakeRequest"]) / 100.0,
                is_drive_enabled=bool(signals["DriveEnable"]) and not is_stop,
                gear=str(signals["Gear"]),
                is_stop_active=is_stop,
            )

    def ground_input(self, now_s: float) -> GroundInput:
        """The input to drive the physics with at ``now_s`` (s): stopped when stale."""
        with self._lock:
            self._now_s = now_s
            if not self._receiver.is_fresh(now_s):
                return _STOPPED
            command = self._command
        if command.gear == "reverse":
            return GroundInput(
                -abs(command.target_speed_m_s),
                command.steering_angle_rad,
                command.brake_fraction,
                command.is_drive_enabled,
                command.gear,
                command.is_stop_active,
            )
        if command.gear in ("park", "neutral"):
            return GroundInput(0.0, command.steering_angle_rad, 1.0, False, command.gear, True)
        return command

    def tick(self, now_s: float, state: VehicleStateVector, steering_target_rad: float) -> None:
        """Send the status frames when their period is due (sim loop)."""
        with self._lock:
            self._now_s = now_s
            if now_s < self._next_status_s or self._endpoint is None:
                return
            period = self._database.cycle_time_s(VCU_STATUS)
            # Catch up without bursts after a pause: schedule from now when far behind.
            self._next_status_s = max(self._next_status_s + period, now_s - period)
            is_fresh = self._receiver.is_fresh(now_s)
            command = self._command if is_fresh else _STOPPED
            fault_e2e = self._command_fault_e2e
            damage = self._damage if self._damage_frames_left > 0 else Damage.NONE
            if damage is not Damage.NONE:
                self._damage_frames_left -= 1
            endpoint = self._endpoint
        if damage is Damage.SILENCE:
            return
        wheel_radius_m, gear_ratio = (
            self._vehicle.body.wheel_radius_m,
            self._vehicle.ground.gear_ratio,
        )
        motor_rpm = state.speed_m_s / wheel_radius_m * gear_ratio * 60.0 / (2.0 * math.pi)
        values: dict[str, dict[str, Any]] = {
            VCU_STATUS: {
                "Gear": command.gear,
                "DriveEnabled": int(command.is_drive_enabled),
                "StopActive": int(command.is_stop_active),
                "VehicleSpeed": _clamp(state.speed_m_s, 50.0),
                "SteeringAngle": _clamp(state.steering_angle_rad, 3.0),
                "FaultCommandTimeout": int(not is_fresh),
                "FaultCommandE2E": int(fault_e2e),
                "FaultMcu": 0,
                "FaultSteering": 0,
            },
            MCU_STATUS: {
                "MotorRpm": _clamp(motor_rpm, 30000.0),
                "MotorCurrent": _clamp(state.motor_current_a, 1000.0),
                "MotorTemperature": 40.0 + min(100.0, abs(state.motor_current_a) * 0.1),
                "FaultOvercurrent": 0,
                "FaultOvertemperature": 0,
                "FaultUndervoltage": 0,
                "FaultEncoder": 0,
            },
            STEERING_STATUS: {
                "SteeringAngleActual": _clamp(state.steering_angle_rad, 3.0),
                "SteeringAngleTarget": _clamp(steering_target_rad, 3.0),
                "ServoCurrent": min(25.0, abs(steering_target_rad - state.steering_angle_rad) * 20),
                "FaultServoOverload": 0,
                "FaultServoPosition": 0,
            },
        }
        for name, signals in values.items():
            protector = self._protectors[name]
            if damage is Damage.REPEATED_COUNTER:
                protector.rewind()
            data = self._database.encode(name, signals, protector)
            if damage is Damage.WRONG_CRC:
                data = bytes([data[0] ^ 0x5A]) + data[1:]
            endpoint.send(self._database.frame_id(name), data)


def _clamp(value: float, limit: float) -> float:
    return min(limit, max(-limit, value))
