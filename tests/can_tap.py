"""A CAN tap for the tests: a pseudo-terminal cable between the VCU bridge's slcan port and
the simulated VCU's, which relays every byte both ways and records every command frame the
VCU receives, decoded with the DBC, so a test sees what the vehicle is told on its wire,
independently of the bus and the router. The fault suite (``tests/faults/stack.py``) also
cuts the cable or corrupts the command frames with it; the manual-override test
(``tests/integration/test_rc_manual_override.py``) times the switch to the sticks on it.

Wiring: the bridge's CAN channel is ``CanTap.path`` (``can.interface = "slcan"``, ``channel``
the path, not ``from_simulator``), and the tap is ``attach``-ed to the simulator's
``SimulatorReport.can_channel``.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from typing import NamedTuple

from landlib.vcu_dbc import COMMAND, FrameError, VcuDatabase

Signals = dict[str, float | int | str]
"""A decoded frame's physical signal values by DBC name (``landlib.vcu_dbc.DecodedFrame``)."""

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

    ``frames`` holds every command frame delivered intact to the VCU (``CommandFrame``: its
    time, its ``command_kind`` and its decoded signals).
    ``mode``: "pass"; "cut" (no frame either way: a cable cut; slcan's setup commands still
    pass); "corrupt" (command frames reach the VCU with a wrong CRC). Lines the bridge sends
    before ``attach`` (slcan setup) are held and replayed; its frames are dropped meanwhile.
    """

    def __init__(self) -> None:
        self.database = VcuDatabase()
        self.command_id = self.database.frame_id(COMMAND)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._device: int | None = None
        self.mode = "pass"
        self.frames: list[CommandFrame] = []
        self.counters = {"relayed": 0, "cut": 0, "corrupted": 0, "dropped": 0}
        self._held: list[bytes] = []
        self._from_bridge = bytearray()
        self._from_device = bytearray()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="can-tap", daemon=True)
        self._thread.start()

    def attach(self, device_path: str) -> None:
        """Connect to the simulated VCU's pty at ``device_path``."""
        device = os.open(device_path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(device)
        os.set_blocking(device, False)
        for line in self._held:
            self._write(device, line)
        self._held.clear()
        self._device = device

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for descriptor in (self._master, self._slave, self._device):
            if descriptor is not None:
                os.close(descriptor)

    def _write(self, descriptor: int, data: bytes) -> None:
        try:
            os.write(descriptor, data)
        except (BlockingIOError, OSError):
            self.counters["dropped"] += 1  # a peer that does not read: a dead bridge

    def _run(self) -> None:
        while not self._stop.is_set():
            descriptors = [self._master] + ([self._device] if self._device is not None else [])
            readable, _, _ = select.select(descriptors, [], [], 0.05)
            for descriptor in readable:
                try:
                    data = os.read(descriptor, 4096)
                except (BlockingIOError, OSError):
                    continue
                if descriptor == self._master:
                    self._from_bridge += data
                    self._relay_from_bridge()
                else:
                    self._from_device += data
                    self._relay_from_device()

    def _lines(self, buffer: bytearray) -> list[bytes]:
        lines: list[bytes] = []
        while True:
            cut = min((i for i in (buffer.find(b"\r"), buffer.find(b"\a")) if i >= 0), default=-1)
            if cut < 0:
                return lines
            lines.append(bytes(buffer[: cut + 1]))
            del buffer[: cut + 1]

    def _relay_from_bridge(self) -> None:
        for line in self._lines(self._from_bridge):
            if not line.startswith(b"t"):
                if self._device is None:
                    self._held.append(line)
                else:
                    self._write(self._device, line)
                continue
            if self._device is None:
                continue
            if self.mode == "cut":
                self.counters["cut"] += 1
                continue
            frame_id, data = int(line[1:4], 16), bytes.fromhex(line[5:-1].decode())
            if frame_id == self.command_id:
                if self.mode == "corrupt":
                    self.counters["corrupted"] += 1
                    data = bytes([data[0] ^ 0x5A]) + data[1:]
                    line = f"t{frame_id:03X}{len(data)}{data.hex().upper()}\r".encode()
                else:
                    try:
                        signals = self.database.decode(frame_id, data).signals
                    except FrameError:
                        signals = None
                    if signals is not None:
                        self.frames.append(CommandFrame(now(), command_kind(signals), signals))
            self.counters["relayed"] += 1
            self._write(self._device, line)

    def _relay_from_device(self) -> None:
        for line in self._lines(self._from_device):
            if line.startswith(b"t") and self.mode == "cut":
                self.counters["cut"] += 1
                continue
            self._write(self._master, line)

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
