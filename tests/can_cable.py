"""The CAN tap's cable: a process of its own that relays slcan lines between two
pseudo-terminals, so that the test's process (its garbage collector, its threads, its
zenoh callbacks) can never hold up a frame on the wire, as nothing on a real cable can.

Run by ``tests.can_tap.CanTap`` as ``python -m tests.can_cable COMMAND_ID`` (the command
frame's CAN id, hex). It opens the bridge's end (a pty whose path it prints first,
``path PATH``) and takes commands on stdin, one a line:

- ``attach PATH``: connect to the simulated VCU's pty (slcan setup lines the bridge sent
  before are replayed to it; its frames meanwhile are dropped); answered ``attached``;
- ``mode pass|cut|corrupt``: relay; cut the cable (no frame either way; slcan's setup
  commands still pass); damage every command frame's first byte (a wrong CRC); answered
  ``mode MODE`` once in force;
- ``quit`` (or stdin closed): exit.

It reports on stdout, a line each, stamped with the monotonic clock (system-wide, the
tests' and the services' clock): ``command TIME HEX`` (a command frame relayed intact to
the VCU), ``corrupted``, ``cut``, ``dropped`` (a write a peer did not take), ``status TIME``
(a frame relayed from the VCU to the bridge). Its stdout never blocks the relay: lines wait
in a buffer while the reader is slow.
"""

from __future__ import annotations

import os
import select
import sys
import time
import tty

MODES = ("pass", "cut", "corrupt")


class Cable:
    """The relay's state: both ends, the mode, the partial lines, the report buffer."""

    def __init__(self, command_id: int) -> None:
        self.command_id = command_id
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.device: int | None = None
        self.mode = "pass"
        self.held: list[bytes] = []
        self.from_bridge = bytearray()
        self.from_device = bytearray()
        self.from_test = bytearray()
        self.report = bytearray()
        self.is_running = True

    def say(self, text: str) -> None:
        self.report += text.encode() + b"\n"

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

    def on_test_line(self, line: str) -> None:
        verb, _, argument = line.partition(" ")
        if verb == "attach":
            self.attach(argument)
            self.say("attached")
        elif verb == "mode" and argument in MODES:
            self.mode = argument
            self.say(f"mode {argument}")
        elif verb == "quit":
            self.is_running = False
        else:
            print(f"can_cable: unknown command {line!r}", file=sys.stderr)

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

    def run(self, test_in: int, test_out: int) -> None:
        """Relay until told to quit or the test's end closes."""
        print(f"path {os.ttyname(self.slave)}", flush=True)
        os.set_blocking(test_out, False)
        while self.is_running:
            readable = [self.master, test_in] + ([self.device] if self.device is not None else [])
            writable = [test_out] if self.report else []
            ready, can_write, _ = select.select(readable, writable, [], 0.05)
            for descriptor in ready:
                try:
                    data = os.read(descriptor, 4096)
                except (BlockingIOError, OSError):
                    continue
                if descriptor == test_in:
                    if not data:
                        return  # the test has gone
                    self.from_test += data
                    while b"\n" in self.from_test:
                        line, _, rest = self.from_test.partition(b"\n")
                        self.from_test = bytearray(rest)
                        self.on_test_line(line.decode().strip())
                elif descriptor == self.master:
                    self.from_bridge += data
                    self.relay_from_bridge()
                else:
                    self.from_device += data
                    self.relay_from_device()
            if can_write:
                try:
                    written = os.write(test_out, self.report)
                except BlockingIOError:
                    written = 0
                del self.report[:written]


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
    cable = Cable(int(sys.argv[1], 16))
    try:
        cable.run(sys.stdin.fileno(), sys.stdout.fileno())
    except BrokenPipeError:
        pass  # the test's end closed: nobody to report to
    return 0


if __name__ == "__main__":
    sys.exit(main())
