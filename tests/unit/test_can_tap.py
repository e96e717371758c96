"""The fault suite's CAN tap (tests/can_tap.py, its cable tests/can_cable.py): slcan lines
relayed both ways between two pseudo-terminals by a process of its own, command frames
recorded with their kind, the cable cut and the command frames corrupted on request, and
the relay going on while the test's process is held up."""

from __future__ import annotations

import os
import select
import time
import tty
from collections.abc import Iterator

import pytest

from landlib.vcu_dbc import COMMAND, VCU_STATUS, VcuDatabase
from tests.can_tap import CanTap, now

DATABASE = VcuDatabase()
COMMAND_PROTECTOR = DATABASE.protector(COMMAND)
MOVE = {
    "Gear": "drive",
    "DriveEnable": 1,
    "StopRequest": 0,
    "TargetSpeed": 2.5,
    "SteeringAngle": 0.1,
    "BrakeRequest": 0.0,
}


def line(name: str, signals: dict[str, object], protector: object) -> bytes:
    """One slcan transmit line of DBC message ``name``."""
    data = DATABASE.encode(name, signals, protector)  # type: ignore[arg-type]
    return f"t{DATABASE.frame_id(name):03X}{len(data)}{data.hex().upper()}\r".encode()


def status_line() -> bytes:
    """A VCU_Status line (the cable relays the VCU's frames without decoding them)."""
    return f"t{DATABASE.frame_id(VCU_STATUS):03X}8{'00' * 8}\r".encode()


def read_until(descriptor: int, count: int, timeout_s: float = 5.0) -> bytes:
    """Bytes from ``descriptor`` until ``count`` CR-ended lines came, or the timeout."""
    received = b""
    deadline = time.monotonic() + timeout_s
    while received.count(b"\r") < count and time.monotonic() < deadline:
        ready, _, _ = select.select([descriptor], [], [], 0.05)
        if ready:
            received += os.read(descriptor, 4096)
    return received


def wait_for(condition: object, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


class Ends:
    """The bridge's end (the tap's path) and the VCU's end (a pty of the test's)."""

    def __init__(self, tap: CanTap) -> None:
        self.bridge = os.open(tap.path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.bridge)
        self.vcu_master, vcu_slave = os.openpty()
        tty.setraw(vcu_slave)
        tty.setraw(self.vcu_master)
        self.vcu_path = os.ttyname(vcu_slave)
        self._vcu_slave = vcu_slave

    def close(self) -> None:
        for descriptor in (self.bridge, self.vcu_master, self._vcu_slave):
            os.close(descriptor)


@pytest.fixture
def wired() -> Iterator[tuple[CanTap, Ends]]:
    tap = CanTap()
    ends = Ends(tap)
    try:
        yield tap, ends
    finally:
        tap.close()
        ends.close()


def test_setup_lines_reach_the_vcu_and_frames_pass_both_ways(
    wired: tuple[CanTap, Ends],
) -> None:
    tap, ends = wired
    # slcan's bitrate and open, before the VCU is there: held, then replayed on the attach
    # (or, when the cable reads the attach first, relayed: the VCU gets them either way).
    os.write(ends.bridge, b"S6\rO\r")
    tap.attach(ends.vcu_path)
    assert read_until(ends.vcu_master, 2) == b"S6\rO\r"
    sent_s = now()
    command = line(COMMAND, MOVE, COMMAND_PROTECTOR)
    os.write(ends.bridge, command)
    assert read_until(ends.vcu_master, 1) == command
    status = status_line()
    os.write(ends.vcu_master, status)
    assert read_until(ends.bridge, 1) == status
    wait_for(lambda: tap.frames and tap.status_times)
    [frame] = tap.frames
    assert frame.kind == "move"
    assert frame.signals["TargetSpeed"] == pytest.approx(2.5)
    assert sent_s <= frame.time_s <= now()
    assert len(tap.status_times) == 1
    assert tap.counters == {"relayed": 1, "cut": 0, "corrupted": 0, "dropped": 0}


def test_a_cut_cable_passes_no_frame_and_a_corrupting_one_damages_the_commands(
    wired: tuple[CanTap, Ends],
) -> None:
    tap, ends = wired
    tap.attach(ends.vcu_path)
    tap.mode = "cut"
    os.write(ends.bridge, line(COMMAND, MOVE, COMMAND_PROTECTOR))
    os.write(ends.vcu_master, status_line())
    wait_for(lambda: tap.counters["cut"] == 2)
    tap.mode = "corrupt"
    command = line(COMMAND, MOVE, COMMAND_PROTECTOR)
    os.write(ends.bridge, command)
    received = read_until(ends.vcu_master, 1)
    assert len(received) == len(command) and received != command
    assert received[:5] == command[:5] and received[7:] == command[7:]  # only the CRC byte
    tap.mode = "pass"
    os.write(ends.bridge, command)
    assert read_until(ends.vcu_master, 1) == command
    wait_for(lambda: tap.counters["relayed"] == 2)
    assert tap.counters == {"relayed": 2, "cut": 2, "corrupted": 1, "dropped": 0}
    assert [frame.kind for frame in tap.frames] == ["move"]


def test_the_relay_goes_on_while_the_tests_process_is_held_up(
    wired: tuple[CanTap, Ends],
) -> None:
    """A garbage collection of a big heap holds every thread of the test's process (0.3 s
    seen in the full suite, when the tap relayed on a thread there): the cable relays on."""
    tap, ends = wired
    tap.attach(ends.vcu_path)
    command = line(COMMAND, MOVE, COMMAND_PROTECTOR)
    sent_s = now()
    os.write(ends.bridge, command)
    sum(range(30_000_000))  # holds the interpreter lock: no thread of this process runs
    held_s = now() - sent_s
    assert held_s > 0.2, "the hold was too short to show anything"
    assert read_until(ends.vcu_master, 1) == command
    wait_for(lambda: tap.frames)
    assert tap.frames[0].time_s - sent_s < held_s / 2  # relayed during the hold
