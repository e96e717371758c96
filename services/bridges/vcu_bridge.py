"""The VCU bridge's core: ground commands -> CAN command frames, status frames -> GroundState.

No sockets or threads here: the service feeds it commands and frames with their receive
times, asks it for the next command frame at the DBC rate, and publishes its state.

Safety behaviour:
- a command older than ``command_timeout_s`` (by receive time) or none at all -> the stop
  frame: speed 0, full brake, drive disabled, ``StopRequest`` set; ``is_stop_commanded`` in
  the state says so;
- status frames run through AUTOSAR E2E profile 1's check state machine (``landlib.can_e2e``)
  and only OK / OKSOMELOST frames are used; every check status is counted; a stream without
  a usable frame for the DBC's missed periods is stale; stale streams and frames with an
  E2E error show up in ``fault_codes``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from landlib.can_e2e import CheckStatus, E2ECheckSettings, status_counters
from landlib.vcu_dbc import (
    COMMAND,
    MCU_STATUS,
    STATUS_FRAMES,
    STEERING_STATUS,
    VCU_STATUS,
    FrameError,
    VcuDatabase,
)
from schemas.base import Positive
from schemas.vehicle import GroundCommand, GroundState

E2E_FAULT_HOLD_S = 1.0
"""A rejected status frame shows as a fault for this long (s), so a 1 Hz status sees it."""

_FAULT_SIGNALS = {
    VCU_STATUS: {
        "FaultCommandTimeout": "vcu_command_timeout",
        "FaultCommandE2E": "vcu_command_e2e",
        "FaultMcu": "vcu_mcu_fault",
        "FaultSteering": "vcu_steering_fault",
    },
    MCU_STATUS: {
        "FaultOvercurrent": "mcu_overcurrent",
        "FaultOvertemperature": "mcu_overtemperature",
        "FaultUndervoltage": "mcu_undervoltage",
        "FaultEncoder": "mcu_encoder",
    },
    STEERING_STATUS: {
        "FaultServoOverload": "steering_servo_overload",
        "FaultServoPosition": "steering_servo_position",
    },
}


@dataclass(frozen=True)
class VcuBridgeSettings:
    """``command_timeout_s``: how old (s) the last command may be before the stop frame;
    ``e2e``: the receive check parameters of the status frames."""

    command_timeout_s: Positive = 0.2
    e2e: E2ECheckSettings = field(default_factory=E2ECheckSettings)


@dataclass
class _Received:
    signals: dict[str, float | int | str] = field(default_factory=dict)


class VcuBridge:
    """Translate between GroundCommand/GroundState and the DBC's frames."""

    def __init__(self, database: VcuDatabase, settings: VcuBridgeSettings) -> None:
        self._database = database
        self._settings = settings
        self._protector = database.protector(COMMAND)
        self._receivers = {name: database.receiver(name, settings.e2e) for name in STATUS_FRAMES}
        self._received = {name: _Received() for name in STATUS_FRAMES}
        self._last_rejected_s = {name: -math.inf for name in STATUS_FRAMES}
        self._command: GroundCommand | None = None
        self._command_received_s = -math.inf
        self._is_stop_commanded = True
        self._counters: dict[str, int] = {
            "commands_in": 0,
            "commands_out_of_order": 0,
            "command_frames": 0,
            "mode_change_frames": 0,
            "stop_frames": 0,
            "status_frames": 0,
            "unknown_frames": 0,
            "undecodable_frames": 0,
        }

    @property
    def counters(self) -> dict[str, int]:
        """What the bridge counted (``status_frames``: used ones), and ``e2e_<status>``: each
        E2E check status of the status frames, over all three messages."""
        return self._counters | status_counters(self._receivers.values())

    @property
    def command_frame_id(self) -> int:
        """The CAN id of the command frame."""
        return self._database.frame_id(COMMAND)

    @property
    def command_period_s(self) -> float:
        """The command frame's period (s) from the DBC."""
        return self._database.cycle_time_s(COMMAND)

    def on_command(self, command: GroundCommand, now_s: float) -> bool:
        """Take a command received at ``now_s`` (s); an older stamp than the last is dropped.

        True when it changes the mode it was issued in (``source``: a takeover, a hold, a
        re-engage): its frame is to go out at once rather than at the next period (the
        "mixed" transmission of AUTOSAR COM: cyclic, and on this event), so the switch
        reaches the VCU within control's cycle, not a frame period later.
        """
        if self._command is not None and command.stamp_s < self._command.stamp_s:
            self._counters["commands_out_of_order"] += 1
            return False
        self._counters["commands_in"] += 1
        is_mode_change = self._command is not None and command.source != self._command.source
        self._command = command
        self._command_received_s = now_s
        if is_mode_change:
            self._counters["mode_change_frames"] += 1
        return is_mode_change

    def is_command_fresh(self, now_s: float) -> bool:
        """True when the last command arrived within the timeout."""
        return now_s - self._command_received_s <= self._settings.command_timeout_s

    def next_command_frame(self, now_s: float) -> tuple[int, bytes]:
        """The (CAN id, data) to send now: the last fresh command, or the stop command."""
        command = self._command
        if command is not None and self.is_command_fresh(now_s):
            self._is_stop_commanded = False
            self._counters["command_frames"] += 1
            signals = {
                "Gear": command.gear,
                "DriveEnable": int(command.is_drive_enabled),
                "StopRequest": 0,
                "TargetSpeed": command.target_speed_m_s,
                "SteeringAngle": command.steering_angle_rad,
                "BrakeRequest": command.brake_fraction * 100.0,
            }
        else:
            self._is_stop_commanded = True
            self._counters["stop_frames"] += 1
            signals = {
                "Gear": command.gear if command is not None else "park",
                "DriveEnable": 0,
                "StopRequest": 1,
                "TargetSpeed": 0.0,
                "SteeringAngle": 0.0,
                "BrakeRequest": 100.0,
            }
        data = self._database.encode(COMMAND, signals, self._protector)
        return self.command_frame_id, data

    def on_frame(self, frame_id: int, data: bytes, now_s: float) -> CheckStatus | None:
        """Take one frame received at ``now_s`` (s); returns its E2E check status (None when
        it is not a status frame)."""
        name = self._database.name_of(frame_id)
        if name is None or name not in self._receivers:
            self._counters["unknown_frames"] += 1
            return None
        try:
            frame = self._database.decode(frame_id, data)
        except FrameError:
            self._counters["undecodable_frames"] += 1
            return None
        status = self._receivers[name].on_frame(data, frame.counter, now_s)
        if status.is_error:
            self._last_rejected_s[name] = now_s
        if status.is_usable:
            self._counters["status_frames"] += 1
            self._received[name].signals = frame.signals
        return status

    def fault_codes(self, now_s: float) -> list[str]:
        """Stale status streams and the faults the VCU, MCU and servo report."""
        faults = []
        for name in STATUS_FRAMES:
            if now_s - self._last_rejected_s[name] <= E2E_FAULT_HOLD_S:
                faults.append(f"{name.lower()}_e2e_error")
            if not self._receivers[name].is_fresh(now_s):
                faults.append(f"{name.lower()}_timeout")
                continue
            signals = self._received[name].signals
            for signal, code in _FAULT_SIGNALS[name].items():
                if signals.get(signal):
                    faults.append(code)
        return faults

    def ground_state(self, now_s: float) -> GroundState:
        """The state to publish; values of a stale stream read 0 and its timeout is a fault.

        Also runs the E2E check once for each status receive cycle that ended without a frame
        (NONEWDATA), so the state machine and its counts are current at ``now_s`` (s).
        """
        for receiver in self._receivers.values():
            receiver.catch_up(now_s)
        faults = self.fault_codes(now_s)
        vcu = self._fresh_signals(VCU_STATUS, now_s)
        mcu = self._fresh_signals(MCU_STATUS, now_s)
        gear = str(vcu.get("Gear", "park"))
        return GroundState(
            stamp_s=max(0.0, now_s),
            speed_m_s=float(vcu.get("VehicleSpeed", 0.0)),
            steering_angle_rad=float(vcu.get("SteeringAngle", 0.0)),
            gear=gear if gear in ("park", "drive", "reverse", "neutral") else "park",  # type: ignore[arg-type]
            is_drive_enabled=bool(vcu.get("DriveEnabled", 0)),
            motor_rpm=float(mcu.get("MotorRpm", 0.0)),
            motor_current_a=float(mcu.get("MotorCurrent", 0.0)),
            motor_temperature_c=float(mcu.get("MotorTemperature", 0.0)),
            fault_codes=faults,
            is_stop_commanded=self._is_stop_commanded,
        )

    def _fresh_signals(self, name: str, now_s: float) -> dict[str, float | int | str]:
        return self._received[name].signals if self._receivers[name].is_fresh(now_s) else {}

    def status_signals(self, name: str) -> dict[str, float | int | str]:
        """The last valid signals of status frame ``name`` (for the self-test printout)."""
        return dict(self._received[name].signals)
