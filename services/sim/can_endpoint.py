"""The simulated VCU's end of the CAN link: an SLCAN device on a pseudo-terminal, or vcan.

Where the kernel has no CAN (this machine), the simulator opens a pseudo-terminal and plays
an SLCAN (Lawicel) USB-CAN adapter on its master side: the bridge opens the slave path with
python-can's ``slcan`` interface exactly as it would open ``/dev/ttyACM0``. The text
protocol handled here is the subset python-can speaks: ``O``/``L`` open, ``C`` close,
``S0``..``S8`` bit rate, ``V``/``N`` version and serial, ``t<id:3><dlc><data>`` standard data
frames; each command is answered with CR (ok) or BEL (error), as adapters do. Frame payloads
themselves are DBC-packed by the caller; this file only moves them.

The simulator never waits for its peer: writes to the pty are non-blocking, what the kernel
does not take waits in a small bounded buffer, and a frame that does not fit is dropped and
counted (``overflow``) — a dead bridge is a dead CAN peer, as on a real bus, not a stalled
simulation. The slave side stays open in the simulator, so the master never sees the hang-up
(EIO on read) when the bridge dies, and a restarted bridge opens the same path and works.

Where ``vcan0`` exists, ``SocketCanEndpoint`` uses it through python-can instead.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import tty
from collections.abc import Callable
from typing import Protocol

FrameHandler = Callable[[int, bytes], None]

_OK = b"\r"
_ERROR = b"\a"
_MAX_LINE = 64
PENDING_CAPACITY_BYTES = 2048
"""What the pty device keeps beyond the kernel's own buffer (about 20 KiB, 6 s of status
frames) while its peer does not read: about 90 status lines, 0.6 s more."""


class CanEndpoint(Protocol):
    """What the simulated VCU needs from its transport."""

    def send(self, frame_id: int, data: bytes) -> bool:
        """Put one standard data frame on the bus without waiting; False when it was dropped
        (channel closed, transmit buffer full)."""
        ...

    @property
    def counters(self) -> dict[str, int]:
        """The transport's counts; ``overflow``: frames dropped because the peer did not take
        them (transmit buffer full)."""
        ...

    def close(self) -> None:
        """Release the transport."""
        ...


def parse_frame_line(line: bytes) -> tuple[int, bytes]:
    """Decode an SLCAN standard data frame line (without its CR); raise ValueError if bad."""
    text = line.decode("ascii")
    if len(text) < 5 or text[0] != "t":
        raise ValueError(f"not an SLCAN standard data frame: {text!r}")
    frame_id = int(text[1:4], 16)
    length = int(text[4])
    if length > 8 or len(text) != 5 + 2 * length:
        raise ValueError(f"SLCAN frame length does not match its DLC: {text!r}")
    return frame_id, bytes.fromhex(text[5:])


def format_frame_line(frame_id: int, data: bytes) -> bytes:
    """Encode a standard data frame as an SLCAN line, CR included."""
    if not 0 <= frame_id <= 0x7FF or len(data) > 8:
        raise ValueError(f"not a standard CAN frame: id 0x{frame_id:X}, {len(data)} bytes")
    return f"t{frame_id:03X}{len(data)}{data.hex().upper()}\r".encode("ascii")


class BoundedWriter:
    """Writes whole records to a non-blocking file descriptor, never waiting for it.

    What the descriptor does not take at once (a full pty buffer, a partial write) waits in a
    buffer of at most ``capacity_bytes`` and goes out on the next ``write`` or ``drain``; a
    record that does not fit is dropped whole (so the line framing survives) and counted in
    ``overflow_count``. A write error other than "would block" drops what is pending and is
    counted in ``error_count``. Not thread-safe: the caller serialises.
    """

    def __init__(self, descriptor: int, capacity_bytes: int) -> None:
        if capacity_bytes <= 0:
            raise ValueError(f"capacity_bytes must be positive, got {capacity_bytes}")
        os.set_blocking(descriptor, False)
        self._descriptor = descriptor
        self._capacity_bytes = capacity_bytes
        self._pending = bytearray()
        self.overflow_count = 0
        self.error_count = 0

    @property
    def pending_bytes(self) -> int:
        """Bytes written by the caller that the descriptor has not taken yet."""
        return len(self._pending)

    def write(self, record: bytes) -> bool:
        """Queue ``record`` and send what the descriptor takes; False when it was dropped (no
        room, or a write error)."""
        self.drain()
        if len(self._pending) + len(record) > self._capacity_bytes:
            self.overflow_count += 1
            return False
        errors_before = self.error_count
        self._pending += record
        self.drain()
        return self.error_count == errors_before

    def drain(self) -> None:
        """Send as much of the pending bytes as the descriptor takes now."""
        while self._pending:
            try:
                written = os.write(self._descriptor, self._pending)
            except BlockingIOError:
                return
            except OSError:
                self.error_count += 1
                self._pending.clear()
                return
            if written == 0:
                return
            del self._pending[:written]

    def discard(self) -> None:
        """Forget the pending bytes (a peer that reopens wants no stale frames)."""
        self._pending.clear()


class SlcanPtyDevice:
    """An SLCAN adapter on a new pseudo-terminal; ``path`` is what the bridge opens.

    Owns the pty's both ends (keeping the slave open means the master never sees the hang-up
    when the bridge closes, dies or reopens) and one reader thread; ``close`` releases all of
    them. ``counters``: ``bad_lines``, ``frames_in``, ``frames_out`` (taken for sending),
    ``dropped_closed`` (frames while the adapter was closed), ``overflow`` (frames dropped
    because the peer did not read), ``write_errors``.
    """

    def __init__(self, on_frame: FrameHandler) -> None:
        self._on_frame = on_frame
        self._master, self._slave = os.openpty()
        # Raw mode before anyone opens it: no echo, no CR->LF translation of our lines.
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._write_lock = threading.Lock()
        self._writer = BoundedWriter(self._master, PENDING_CAPACITY_BYTES)
        self._stop = threading.Event()
        self.is_open = False
        self.bitrate_code = ""
        self._counters = {"bad_lines": 0, "frames_in": 0, "frames_out": 0, "dropped_closed": 0}
        self._thread = threading.Thread(target=self._read_loop, name="slcan-pty", daemon=True)
        self._thread.start()

    @property
    def counters(self) -> dict[str, int]:
        """The device's counts (see the class)."""
        with self._write_lock:
            return self._counters | {
                "overflow": self._writer.overflow_count,
                "write_errors": self._writer.error_count,
            }

    def _write(self, data: bytes) -> bool:
        with self._write_lock:
            return self._writer.write(data)

    def _forget_unread(self) -> None:
        # Whatever the previous peer left unread (a killed bridge: seconds of status frames)
        # is stale for the one that opens now: drop the kernel's queue and our own.
        with self._write_lock:
            termios.tcflush(self._slave, termios.TCIFLUSH)
            self._writer.discard()

    def _handle_line(self, line: bytes) -> None:
        if not line:
            self._write(_OK)  # python-can sends an empty command for "no data bit rate"
            return
        command = line[:1]
        if command in (b"O", b"L"):
            self.is_open = True
            self._write(_OK)
        elif command == b"C":
            # python-can sends C first when it opens the adapter (and last when it shuts
            # down): a new peer starts at a line boundary without stale frames.
            self.is_open = False
            self._forget_unread()
            self._write(_OK)
        elif command == b"S" and len(line) == 2 and line[1:2] in b"012345678":
            self.bitrate_code = line.decode("ascii")
            self._write(_OK)
        elif command == b"V":
            self._write(b"V1013\r")
        elif command == b"N":
            self._write(b"NSIM0\r")
        elif command == b"t":
            try:
                frame_id, data = parse_frame_line(line)
            except ValueError:
                self._count("bad_lines")
                self._write(_ERROR)
                return
            if not self.is_open:
                self._count("dropped_closed")
                self._write(_ERROR)
                return
            self._count("frames_in")
            # SLCAN acknowledges a transmit with "z"; python-can skips the reply line.
            self._write(b"z\r")
            self._on_frame(frame_id, data)
        else:
            self._count("bad_lines")
            self._write(_ERROR)

    def _count(self, name: str) -> None:
        with self._write_lock:
            self._counters[name] += 1

    def _read_loop(self) -> None:
        buffer = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.05)
            with self._write_lock:
                self._writer.drain()  # what a slow peer left pending, without waiting
            if not ready:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                if self._stop.is_set():
                    return
                self._stop.wait(0.01)
                continue
            buffer += chunk
            while b"\r" in buffer:
                line, buffer = buffer.split(b"\r", 1)
                self._handle_line(line.strip(b"\n"))
            if len(buffer) > _MAX_LINE:
                # Garbage without a line end: drop it rather than grow without bound.
                self._count("bad_lines")
                buffer = b""

    def send(self, frame_id: int, data: bytes) -> bool:
        """Send a frame to the bridge, as an adapter forwards bus traffic while open; never
        waits (False when closed or the peer has not read the buffer's worth)."""
        if not self.is_open:
            self._count("dropped_closed")
            return False
        if not self._write(format_frame_line(frame_id, data)):
            return False
        self._count("frames_out")
        return True

    def inject_raw(self, data: bytes) -> None:
        """Write ``data`` to the bridge unframed: fault injection (line noise, bad frames)."""
        self._write(data)

    def close(self) -> None:
        """Stop the reader and close both ends of the pseudo-terminal."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self._master)
        os.close(self._slave)


class SocketCanEndpoint:
    """The simulated VCU on a Linux CAN interface (``vcan0``) through python-can."""

    def __init__(self, channel: str, on_frame: FrameHandler) -> None:
        import can  # only here: the pty device needs no python-can

        self.path = channel
        self._overflow_count = 0
        self._bus = can.Bus(interface="socketcan", channel=channel)
        self._notifier = can.Notifier(self._bus, [self._receive])
        self._on_frame = on_frame
        self._message_type = can.Message

    def _receive(self, message: object) -> None:
        frame_id = getattr(message, "arbitration_id", None)
        data = getattr(message, "data", None)
        if isinstance(frame_id, int) and data is not None:
            self._on_frame(frame_id, bytes(data))

    def send(self, frame_id: int, data: bytes) -> bool:
        """Send one frame without waiting; False (counted) when the kernel refuses it (its
        transmit queue full: nobody acknowledges)."""
        try:
            self._bus.send(
                self._message_type(arbitration_id=frame_id, data=data, is_extended_id=False),
                timeout=0.0,
            )
        except Exception:  # python-can raises CanError subclasses and OSError
            self._overflow_count += 1
            return False
        return True

    @property
    def counters(self) -> dict[str, int]:
        """``overflow``: frames the kernel refused (transmit queue full)."""
        return {"overflow": self._overflow_count}

    def close(self) -> None:
        """Stop the notifier and shut the bus down."""
        self._notifier.stop()
        self._bus.shutdown()


def vcan_exists(channel: str = "vcan0") -> bool:
    """True when the kernel has the CAN interface ``channel`` up."""
    return os.path.exists(f"/sys/class/net/{channel}")
