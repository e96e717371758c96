"""The three inputs' transports: each runs in its own thread and hands ``RcFrame``s on.

A transport that cannot be opened (no such serial port yet, a port in use) or that fails is
retried every ``RETRY_S`` and reported as ``fault``; meanwhile no frames arrive, which the
gateway's timeout turns into RC loss.
"""

from __future__ import annotations

import socket
import termios
import threading
from collections.abc import Callable

import serial

from landlib.sbus import SbusStreamDecoder
from services.rc_gateway.config import (
    GroundStreamInputConfig,
    MavlinkInputConfig,
    RcGatewayConfig,
    SbusInputConfig,
)
from services.rc_gateway.frames import RcFrame, frame_from_sbus
from services.rc_gateway.ground_stream import PacketGate
from services.rc_gateway.mavlink_input import MavlinkRcLink

FrameSink = Callable[[RcFrame], None]
RETRY_S = 0.5
READ_TIMEOUT_S = 0.02
OPEN_BAUDRATE = 115_200
"""A standard rate to open a serial port at before setting SBUS's 100 000 baud (below)."""
_DATAGRAM_LIMIT = 4096


class RcTransport:
    """Base of the inputs: a receive thread, counters, the last fault; ``close`` stops it."""

    name = "input"

    def __init__(self, sink: FrameSink) -> None:
        self._sink = sink
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.fault = ""
        self._thread = threading.Thread(target=self._run, name=f"rc-{self.name}", daemon=True)

    def start(self) -> None:
        """Start the receive thread."""
        self._thread.start()

    def _run(self) -> None:
        raise NotImplementedError

    def _deliver(self, frame: RcFrame) -> None:
        try:
            self._sink(frame)
        except Exception as error:  # the sink is ours; a bug there must not end the input
            self._set_fault(f"frame handler failed: {error!r}")

    def _set_fault(self, text: str) -> None:
        with self._lock:
            self.fault = text

    def counters(self) -> dict[str, int]:
        """The transport's own counts (decoder, parser, gate)."""
        return {}

    def close(self) -> None:
        """Stop the receive thread and release the transport."""
        self._stop.set()
        self._thread.join(timeout=2.0)


class SbusSerialInput(RcTransport):
    """SBUS bytes from a serial port or pty (pyserial), cut into frames by the stream
    decoder."""

    name = "sbus"

    def __init__(self, config: SbusInputConfig, sink: FrameSink) -> None:
        super().__init__(sink)
        self._config = config
        self.decoder = SbusStreamDecoder()
        self._open_failures = 0

    def _open(self) -> serial.Serial:
        # Opened at a standard rate, then set to the configured one: a port its last user
        # (a gateway that was killed) left at a custom rate such as SBUS's 100 000 baud reads
        # back as BOTHER, and pyserial's open straight at a custom rate then fails in
        # tcsetattr (EINVAL) on every try; from a standard rate the change works (found by
        # restarting the gateway on the simulator's pty, tests/integration/test_rc_authority.py).
        port = serial.serial_for_url(
            self._config.port,
            baudrate=OPEN_BAUDRATE,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_EVEN,
            stopbits=serial.STOPBITS_TWO,
            timeout=READ_TIMEOUT_S,
        )
        try:
            port.baudrate = self._config.baudrate
        except BaseException:
            port.close()
            raise
        return port

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                port = self._open()
            except (serial.SerialException, OSError, ValueError, termios.error) as error:
                self._open_failures += 1
                self._set_fault(f"SBUS port {self._config.port}: {error}")
                self._stop.wait(RETRY_S)
                continue
            self._set_fault("")
            try:
                # What waited in the port before it was opened is old: never sticks to obey.
                port.reset_input_buffer()
                while not self._stop.is_set():
                    data = port.read(port.in_waiting or 1)
                    for frame in self.decoder.feed(data):
                        self._deliver(frame_from_sbus(frame))
            except (serial.SerialException, OSError) as error:
                self._set_fault(f"SBUS port {self._config.port} failed: {error}")
                self._stop.wait(RETRY_S)
            finally:
                port.close()

    def counters(self) -> dict[str, int]:
        return {
            "sbus_frames": self.decoder.frames,
            "sbus_bad_frames": self.decoder.bad_frames,
            "sbus_skipped_bytes": self.decoder.skipped_bytes,
            "sbus_open_failures": self._open_failures,
        }


class MavlinkInput(RcTransport):
    """RC_CHANNELS / RC_CHANNELS_OVERRIDE / MANUAL_CONTROL on a pymavlink link."""

    name = "mavlink"

    def __init__(self, config: MavlinkInputConfig, sink: FrameSink) -> None:
        super().__init__(sink)
        self._config = config
        self.link = MavlinkRcLink(config.url, config.ground_system_id, config.system_id)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.link.receive(READ_TIMEOUT_S * 5)
            except OSError as error:
                self._set_fault(f"MAVLink {self._config.url}: {error}")
                self._stop.wait(RETRY_S)
                continue
            if frame is not None:
                self._deliver(frame)

    def counters(self) -> dict[str, int]:
        return {f"mavlink_{name}": count for name, count in self.link.counters.items()}

    def close(self) -> None:
        super().close()
        self.link.close()


class GroundStreamInput(RcTransport):
    """The ground station's UDP stream, judged by ``PacketGate`` on the gateway's clock."""

    name = "ground_stream"

    def __init__(
        self, config: GroundStreamInputConfig, sink: FrameSink, now_s: Callable[[], float]
    ) -> None:
        super().__init__(sink)
        self._now_s = now_s
        self.gate = PacketGate(config.max_age_s, config.sender_timeout_s)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.bind((config.host, config.port))
        except OSError as error:
            self._socket.close()
            raise OSError(
                f"ground stream: cannot listen on {config.host}:{config.port}: {error}"
            ) from None
        self._socket.settimeout(READ_TIMEOUT_S * 5)

    @property
    def bound_port(self) -> int:
        """The UDP port it listens on."""
        return int(self._socket.getsockname()[1])

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._socket.recv(_DATAGRAM_LIMIT)
            except TimeoutError:
                continue
            except OSError as error:
                if self._stop.is_set():
                    return
                self._set_fault(f"ground stream socket: {error}")
                self._stop.wait(RETRY_S)
                continue
            # Rejections are counted by the gate (``packets_<kind>`` in the status).
            _, frame, _ = self.gate.admit(data, self._now_s())
            if frame is not None:
                self._deliver(frame)

    def counters(self) -> dict[str, int]:
        return dict(self.gate.counters)

    def close(self) -> None:
        super().close()
        self._socket.close()


def open_input(config: RcGatewayConfig, sink: FrameSink, now_s: Callable[[], float]) -> RcTransport:
    """The transport ``config.input`` names, not yet started; ``now_s`` is the gateway's
    clock (s)."""
    if config.input == "sbus":
        return SbusSerialInput(config.sbus, sink)
    if config.input == "mavlink":
        return MavlinkInput(config.mavlink, sink)
    return GroundStreamInput(config.ground_stream, sink, now_s)
