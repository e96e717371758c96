"""The python-can adapter: opens the bus that config names and runs its receive loop.

``interface`` picks the hardware end: ``socketcan`` (``can0`` on the vehicle, ``vcan0`` on a
Linux box), ``slcan`` (a USB-serial adapter, or the simulator's pseudo-terminal), ``virtual``
(in-process unit tests only). Every python-can failure (a receive or send error, an error
frame, the receive thread dying) is counted and kept as a fault text, never swallowed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Literal

import can
import msgspec

from schemas.base import PositiveInteger

SEND_TIMEOUT_S = 0.2
"""How long (s) one frame's send may take before it counts as failed: the VCU bridge's
command timeout, after which the VCU has stopped by itself anyway. Not shorter: pyserial
(slcan) raises its write timeout after a complete write whenever the writing thread was held
up past the timeout between the two (a full test run's self-test failed so at 0.05 s)."""

FrameHandler = Callable[[int, bytes, float], None]
"""Called with (arbitration id, data, receive time from the transport's clock) per frame."""


class CanTransportConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Which CAN bus to open. ``bitrate`` (bit/s) is set on slcan adapters only: socketcan
    links get theirs from ``ip link``, and the virtual bus has none."""

    interface: Literal["socketcan", "slcan", "virtual"] = "socketcan"
    channel: str = "can0"
    bitrate: PositiveInteger = 500_000


def open_bus(config: CanTransportConfig) -> can.BusABC:
    """Open the python-can bus of ``config``; raise ``can.CanError`` with the reason."""
    if not config.channel:
        raise ValueError("CAN channel must not be empty")
    if config.interface == "slcan":
        # A pseudo-terminal or USB adapter needs no settling time; python-can's default is 2 s.
        return can.Bus(
            interface="slcan", channel=config.channel, bitrate=config.bitrate, sleep_after_open=0
        )
    if config.interface == "socketcan":
        return can.Bus(interface="socketcan", channel=config.channel)
    return can.Bus(interface="virtual", channel=config.channel, receive_own_messages=False)


class CanTransport:
    """Owns one python-can bus and its receive thread; ``close`` releases both.

    ``now_s`` stamps received frames on the caller's clock (the runtime clock in services).
    """

    def __init__(self, bus: can.BusABC, on_frame: FrameHandler, now_s: Callable[[], float]) -> None:
        self._bus = bus
        self._on_frame = on_frame
        self._now_s = now_s
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.counters = {"receive_errors": 0, "send_errors": 0, "error_frames": 0, "frames_in": 0}
        self._last_fault = ""
        self._thread = threading.Thread(target=self._receive_loop, name="can-rx", daemon=True)
        self._thread.start()

    def _count(self, name: str, fault: str = "") -> None:
        with self._lock:
            self.counters[name] += 1
            if fault:
                self._last_fault = fault

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                message = self._bus.recv(timeout=0.05)
            except Exception as error:  # python-can and its backends raise many types
                if self._stop.is_set():
                    return
                self._count("receive_errors", f"CAN receive error: {error}")
                # python-can's slcan keeps undecodable bytes in its line buffer and fails on
                # every later read; flushing it resynchronises on the next line.
                flush = getattr(self._bus, "flush", None)
                if callable(flush):
                    try:
                        flush()
                    except Exception as flush_error:
                        self._count("receive_errors", f"CAN flush failed: {flush_error}")
                # A dead adapter raises on every call: do not spin on it.
                self._stop.wait(0.01)
                continue
            if message is None:
                continue
            if message.is_error_frame:
                self._count("error_frames", "CAN error frame on the bus")
                continue
            if message.is_remote_frame or message.is_extended_id:
                continue
            self._count("frames_in")
            try:
                self._on_frame(message.arbitration_id, bytes(message.data), self._now_s())
            except Exception as error:  # the handler is ours; a bug there must not kill rx
                self._count("receive_errors", f"frame handler failed: {error!r}")

    def send(self, frame_id: int, data: bytes) -> bool:
        """Send one standard-ID data frame; False (and a fault) when python-can refuses."""
        try:
            self._bus.send(
                can.Message(arbitration_id=frame_id, data=data, is_extended_id=False),
                timeout=SEND_TIMEOUT_S,
            )
        except Exception as error:
            self._count("send_errors", f"CAN send failed: {error}")
            return False
        return True

    def faults(self) -> list[str]:
        """Current transport faults: a dead receive thread, and the last error seen."""
        faults = []
        if not self._thread.is_alive() and not self._stop.is_set():
            faults.append("CAN receive thread stopped")
        with self._lock:
            if self._last_fault:
                faults.append(self._last_fault)
        return faults

    def clear_last_fault(self) -> None:
        """Forget the last error text (the counters keep the history)."""
        with self._lock:
            self._last_fault = ""

    def close(self) -> None:
        """Stop the receive thread and shut the bus down."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self._bus.shutdown()
        except Exception as error:
            # The far end may be gone already (an unplugged adapter, a closed pty): the
            # bus is released either way, so record it rather than fail the shutdown.
            self._count("send_errors", f"CAN shutdown: {error}")
