"""A CAN tap for the tests: a pseudo-terminal cable between the VCU bridge's slcan port and
the simulated VCU's, which relays every byte both ways (in a process of its own,
``tests/can_cable.py``) and records every command frame the VCU receives, decoded with the
DBC, so a test sees what the vehicle is told on its wire, independently of the bus and the
router. The fault suite (``tests/faults/stack.py``) also
cuts the cable or corrupts the command frames with it; the manual-override test
(``tests/integration/test_rc_manual_override.py``) times the switch to the sticks on it.

Wiring: the bridge's CAN channel is ``CanTap.path`` (``can.interface = "slcan"``, ``channel``
the path, not ``from_simulator``), and the tap is ``attach``-ed to the simulator's
``SimulatorReport.can_channel``.
"""

from __future__ import annotations

import collections
import time
from typing import NamedTuple

from landlib.vcu_dbc import COMMAND, FrameError, VcuDatabase
from tests.cable_process import CableProcess

Signals = dict[str, float | int | str]
"""A decoded frame's physical signal values by DBC name (``landlib.vcu_dbc.DecodedFrame``)."""

STATUS_HISTORY = 15_000
"""How many of the VCU's status frames the tap keeps the times of (three streams at 50 Hz:
about 100 s)."""

VCU_TIMEOUT_S = 0.1
"""The VCU's command timeout: the DBC's 5 missed 20 ms periods (docs/vehicle.md); after it
the VCU stops the vehicle by itself."""


def now() -> float:
    """The tap's clock (s): the monotonic clock, system-wide, as the tests' and the services'."""
    return time.monotonic()


class CommandFrame(NamedTuple):
    """One command frame delivered to the VCU."""

    time_s: float
    """When the tap relayed it to the VCU (``now``)."""
    kind: str
    """Its ``command_kind``."""
    signals: Signals
    """Its decoded signals (``TargetSpeed`` m/s, ``SteeringAngle`` rad, ``BrakeRequest`` %,
    ``Gear``, ``DriveEnable``, ``StopRequest``: schemas/vcu.dbc)."""


def command_kind(signals: Signals) -> str:
    """What a VCU_Command tells the vehicle: "stop frame" (the stop request: the VCU bridge's
    own, without a fresh command), "hold" (target 0: control's hold, a controlled stop with
    the brake the speed needs, full once stopped) or "move"."""
    if int(signals["StopRequest"]):
        return "stop frame"
    if abs(float(signals["TargetSpeed"])) < 0.01:
        return "hold"
    return "move"


class CanTap:
    """A pty cable between the VCU bridge (``path``) and the simulated VCU's slcan device.

    The relay runs in a process of its own (``tests/can_cable.py``); this object keeps what
    the cable reports.

    ``frames`` holds every command frame delivered intact to the VCU (``CommandFrame``: its
    time, its ``command_kind`` and its decoded signals); ``status_times`` when each frame from
    the VCU reached the bridge; ``counters`` the frames relayed, cut, corrupted and dropped.
    ``mode``: "pass"; "cut" (no frame either way: a cable cut; slcan's setup commands still
    pass); "corrupt" (command frames reach the VCU with a wrong CRC). Lines the bridge sends
    before ``attach`` (slcan setup) are held and replayed; its frames are dropped meanwhile.
    """

    def __init__(self) -> None:
        self.database = VcuDatabase()
        self.command_id = self.database.frame_id(COMMAND)
        self.frames: list[CommandFrame] = []
        self.status_times: collections.deque[float] = collections.deque(maxlen=STATUS_HISTORY)
        self.counters = {"relayed": 0, "cut": 0, "corrupted": 0, "dropped": 0}
        self._mode = "pass"
        self._cable = CableProcess("tests.can_cable", [f"{self.command_id:X}"], self._on_event)
        self.path = self._cable.address

    @property
    def mode(self) -> str:
        """The cable's mode: "pass", "cut" or "corrupt"."""
        return self._mode

    @mode.setter
    def mode(self, mode: str) -> None:
        self._cable.ask(f"mode {mode}", f"mode {mode}")
        self._mode = mode

    def attach(self, device_path: str) -> None:
        """Connect to the simulated VCU's pty at ``device_path``."""
        self._cable.ask(f"attach {device_path}", "attached")

    def close(self) -> None:
        self._cable.close()

    def _on_event(self, event: str, values: list[str]) -> None:
        if event == "status":
            self.status_times.append(float(values[0]))
        elif event == "command":
            self.counters["relayed"] += 1
            self._record(float(values[0]), bytes.fromhex(values[1]))
        elif event == "corrupted":
            self.counters["relayed"] += 1
            self.counters["corrupted"] += 1
        elif event in self.counters:
            self.counters[event] += 1

    def _record(self, time_s: float, data: bytes) -> None:
        try:
            signals = self.database.decode(self.command_id, data).signals
        except FrameError:
            return
        self.frames.append(CommandFrame(time_s, command_kind(signals), signals))

    def safe_time(self, after_s: float) -> tuple[float, str] | None:
        """When the VCU was first safe after ``after_s``, and how: a stop frame or a hold
        delivered, or its own command timeout (no frame for ``VCU_TIMEOUT_S``, counted from
        the later of ``after_s`` and its last frame: an upper bound). None while it drives."""
        previous = after_s
        for time_s, kind, _ in list(self.frames):
            if time_s < after_s:
                previous = time_s
                continue
            if time_s - max(previous, after_s) > VCU_TIMEOUT_S:
                return max(previous, after_s) + VCU_TIMEOUT_S, "VCU command timeout"
            if kind != "move":
                return time_s, kind
            previous = time_s
        if now() - max(previous, after_s) > VCU_TIMEOUT_S + 0.05:
            return max(previous, after_s) + VCU_TIMEOUT_S, "VCU command timeout"
        return None

    def first_stop(self, start_s: float, end_s: float) -> float | None:
        """The time of the first hold or stop frame the VCU received in [start, end)."""
        frames = list(self.frames)
        return next((t for t, kind, _ in frames if start_s <= t < end_s and kind != "move"), None)

    def moves(self, start_s: float, end_s: float) -> list[float]:
        """Times of the move (not safe) command frames the VCU received in [start, end)."""
        frames = list(self.frames)
        return [t for t, kind, _ in frames if start_s <= t < end_s and kind == "move"]
