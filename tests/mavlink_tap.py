"""A MAVLink UDP tap between the FCS bridge and the simulated autopilot, for process-level
tests: it relays both ways, can silence the autopilot, and hands the bridge's datagrams to a
test (the fault suite, the RC tests); ``MavlinkRelay`` parses what the bridge sends."""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from landlib.mavlink_dialect import mavlink


class MavlinkTap:
    """A UDP relay between the FCS bridge (``url``) and the simulated autopilot.

    The bridge sends to ``url``'s port; the tap forwards each datagram to the autopilot from
    a socket of its own and the autopilot's answers back to the bridge's last address. While
    ``is_silent`` the autopilot's datagrams (heartbeats, telemetry, acknowledgements) are
    dropped: to the bridge the flight controller has gone quiet. ``on_bridge_datagram`` (if
    given) is called with each datagram the bridge sends and its arrival time (monotonic s),
    from the tap's thread, for a test to parse what reaches the autopilot.
    """

    def __init__(self, on_bridge_datagram: Callable[[bytes, float], None] | None = None) -> None:
        self._on_bridge_datagram = on_bridge_datagram
        self._bridge_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._bridge_side.bind(("127.0.0.1", 0))
        self._autopilot_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._autopilot_side.bind(("127.0.0.1", 0))
        self.url = f"udpout:127.0.0.1:{self._bridge_side.getsockname()[1]}"
        self._autopilot: tuple[str, int] | None = None
        self._bridge: tuple[str, int] | None = None
        self.is_silent = False
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-tap", daemon=True)
        self._thread.start()

    def attach(self, autopilot_url: str) -> None:
        """Relay to the autopilot at ``autopilot_url`` (``udpin:127.0.0.1:PORT``)."""
        host, port = autopilot_url.split(":", 1)[1].rsplit(":", 1)
        self._autopilot = (host, int(port))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._bridge_side.close()
        self._autopilot_side.close()

    def _run(self) -> None:
        sides = [self._bridge_side, self._autopilot_side]
        while not self._stop.is_set():
            readable, _, _ = select.select(sides, [], [], 0.05)
            for side in readable:
                data, address = side.recvfrom(65536)
                if side is self._bridge_side:
                    arrived_s = time.monotonic()
                    self._bridge = address
                    if self._autopilot is not None:
                        self._autopilot_side.sendto(data, self._autopilot)
                    if self._on_bridge_datagram is not None:
                        self._on_bridge_datagram(data, arrived_s)
                elif self.is_silent:
                    self.dropped += 1
                elif self._bridge is not None:
                    self._bridge_side.sendto(data, self._bridge)


class MavlinkRelay:
    """A ``MavlinkTap`` that parses what the FCS bridge sends (pymavlink) and keeps, with its
    arrival time at the tap (monotonic s): each RC_CHANNELS_OVERRIDE's 18 channels, each
    COMMAND_LONG, and the arrival of each SET_POSITION_TARGET_LOCAL_NED (the setpoint
    stream), i.e. every command that reaches the autopilot."""

    def __init__(self) -> None:
        self._parser: Any = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.lock = threading.Lock()
        self.overrides: list[tuple[float, tuple[int, ...]]] = []
        self.commands: list[tuple[float, Any]] = []
        self.setpoints: list[float] = []
        self.tap = MavlinkTap(self._record)
        self.url = self.tap.url

    def attach(self, autopilot_url: str) -> None:
        self.tap.attach(autopilot_url)

    def close(self) -> None:
        self.tap.close()

    def _record(self, data: bytes, now_s: float) -> None:
        for message in self._parser.parse_buffer(data) or []:
            kind = message.get_type()
            with self.lock:
                if kind == "RC_CHANNELS_OVERRIDE":
                    channels = tuple(int(getattr(message, f"chan{n}_raw")) for n in range(1, 19))
                    self.overrides.append((now_s, channels))
                elif kind == "COMMAND_LONG":
                    self.commands.append((now_s, message))
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append(now_s)
