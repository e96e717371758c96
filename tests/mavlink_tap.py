"""A MAVLink UDP tap between the FCS bridge and the simulated autopilot, for process-level
tests: it relays both ways (in a process of its own, ``tests/mavlink_cable.py``), can
silence the autopilot, and hands the bridge's datagrams to a test (the fault suite, the RC
tests); ``MavlinkRelay`` parses what the bridge sends."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from landlib.mavlink_dialect import mavlink
from tests.cable_process import CableProcess


class MavlinkTap:
    """A UDP relay between the FCS bridge (``url``) and the simulated autopilot, run in a
    process of its own (``tests/mavlink_cable.py``).

    The bridge sends to ``url``'s port; the cable forwards each datagram to the autopilot from
    a socket of its own and the autopilot's answers back to the bridge's last address. While
    ``is_silent`` the autopilot's datagrams (heartbeats, telemetry, acknowledgements) are
    dropped (``dropped`` counts them): to the bridge the flight controller has gone quiet.
    ``on_bridge_datagram`` (if given) is called with each datagram the bridge sends and its
    arrival time at the cable (monotonic s), from the tap's thread, for a test to parse what
    reaches the autopilot.
    """

    def __init__(self, on_bridge_datagram: Callable[[bytes, float], None] | None = None) -> None:
        self._on_bridge_datagram = on_bridge_datagram
        self._is_silent = False
        self.dropped = 0
        arguments = ["report"] if on_bridge_datagram is not None else []
        self._cable = CableProcess("tests.mavlink_cable", arguments, self._on_event)
        self.url = self._cable.address

    @property
    def is_silent(self) -> bool:
        """True while the autopilot's datagrams are dropped."""
        return self._is_silent

    @is_silent.setter
    def is_silent(self, is_silent: bool) -> None:
        word = "on" if is_silent else "off"
        self._cable.ask(f"silent {word}", f"silent {word}")
        self._is_silent = is_silent

    def attach(self, autopilot_url: str) -> None:
        """Relay to the autopilot at ``autopilot_url`` (``udpin:127.0.0.1:PORT``)."""
        self._cable.ask(f"attach {autopilot_url}", "attached")

    def close(self) -> None:
        self._cable.close()

    def _on_event(self, event: str, values: list[str]) -> None:
        if event == "dropped":
            self.dropped += 1
        elif event == "bridge" and self._on_bridge_datagram is not None:
            self._on_bridge_datagram(bytes.fromhex(values[1]), float(values[0]))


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
