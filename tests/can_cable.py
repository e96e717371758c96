"""The CAN tap's cable (``tests.can_tap.CanTap``): a process of its own that relays slcan
lines between the VCU bridge's pseudo-terminal and the simulated VCU's
(``tests/cable_process.py`` says why and how it talks to the test).

``python -m tests.can_cable COMMAND_ID`` (the command frame's CAN id, hex) opens the
bridge's end and is ``ready PATH``. Commands:

- ``attach PATH``: connect to the simulated VCU's pty (slcan setup lines the bridge sent
  before are replayed to it; its frames meanwhile are dropped); answered ``attached``;
- ``mode pass|cut|corrupt``: relay; cut the cable (no frame either way; slcan's setup
  commands still pass); damage every command frame's first byte (a wrong CRC); answered
  ``mode MODE``.

Events, stamped with the monotonic clock (system-wide: the tests' and the services'):
``command TIME HEX`` (a command frame relayed intact to the VCU), ``corrupted``, ``cut``,
``dropped`` (a write a peer did not take), ``status TIME`` (a frame relayed from the VCU to
the bridge).
"""

from __future__ import annotations

import os
import sys
import time
import tty

from tests.cable_process import Relay

MODES = ("pass", "cut", "corrupt")


class CanCable(Relay):
    """Both ends, the mode and the partial lines of each direction."""

    def __init__(self, command_id: int) -> None:
        super().__init__()
        self.command_id = command_id
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.device: int | None = None
        self.mode = "pass"
        self.held: list[bytes] = []
        self.from_bridge = bytearray()
        self.from_device = bytearray()

    def descriptors(self) -> list[int]:
        return [self.master] + ([self.device] if self.device is not None else [])

    def on_readable(self, descriptor: int) -> None:
        try:
            data = os.read(descriptor, 4096)
        except (BlockingIOError, OSError):
            return
        if descriptor == self.master:
            self.from_bridge += data
            self.relay_from_bridge()
        else:
            self.from_device += data
            self.relay_from_device()

    def on_command(self, verb: str, argument: str) -> None:
        if verb == "attach":
            self.attach(argument)
            self.answer("attached")
        elif verb == "mode" and argument in MODES:
            self.mode = argument
            self.answer(f"mode {argument}")
        else:
            print(f"can_cable: unknown command {verb} {argument}", file=sys.stderr)

    def write(self, descriptor: int, data: bytes) -> None:
        try:
            os.write(descriptor, data)
        except (BlockingIOError, OSError):
            self.say("dropped")  # a peer that does not read: a dead bridge

    def attach(self, device_path: str) -> None:
        device = os.open(device_path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(device)
        os.set_blocking(device, False)
        for line in self.held:
            self.write(device, line)
        self.held.clear()
        self.device = device

    def relay_from_bridge(self) -> None:
        for line in lines(self.from_bridge):
            if not line.startswith(b"t"):
                if self.device is None:
                    self.held.append(line)
                else:
                    self.write(self.device, line)
                continue
            if self.device is None:
                continue
            if self.mode == "cut":
                self.say("cut")
                continue
            frame_id = int(line[1:4], 16)
            if frame_id == self.command_id:
                if self.mode == "corrupt":
                    self.say("corrupted")
                    data = bytes.fromhex(line[5:-1].decode())
                    data = bytes([data[0] ^ 0x5A]) + data[1:]
                    line = f"t{frame_id:03X}{len(data)}{data.hex().upper()}\r".encode()
                else:
                    self.say(f"command {time.monotonic()!r} {line[5:-1].decode()}")
            self.write(self.device, line)

    def relay_from_device(self) -> None:
        for line in lines(self.from_device):
            if line.startswith(b"t"):
                if self.mode == "cut":
                    self.say("cut")
                    continue
                self.say(f"status {time.monotonic()!r}")
            self.write(self.master, line)


def lines(buffer: bytearray) -> list[bytes]:
    """The complete slcan lines (ended by CR, or BEL for an error) taken off ``buffer``."""
    taken: list[bytes] = []
    while True:
        cut = min((i for i in (buffer.find(b"\r"), buffer.find(b"\a")) if i >= 0), default=-1)
        if cut < 0:
            return taken
        taken.append(bytes(buffer[: cut + 1]))
        del buffer[: cut + 1]


def main() -> int:
    if len(sys.argv) != 2:
        print("usage: python -m tests.can_cable COMMAND_ID_HEX", file=sys.stderr)
        return 2
    cable = CanCable(int(sys.argv[1], 16))
    return cable.run(os.ttyname(cable.slave))


if __name__ == "__main__":
    sys.exit(main())
