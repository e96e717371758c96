"""The MAVLink tap's cable (``tests.mavlink_tap.MavlinkTap``): a process of its own that
relays UDP datagrams between the FCS bridge and the simulated autopilot
(``tests/cable_process.py`` says why and how it talks to the test).

``python -m tests.mavlink_cable [report]`` binds two loopback sockets and is ``ready URL``
(the bridge's ``udpout`` URL). The bridge's datagrams go to the autopilot from the other socket,
the autopilot's answers back to the bridge's last address. Commands:

- ``attach URL``: relay to the autopilot at ``udpin:HOST:PORT``; answered ``attached``;
- ``silent on|off``: drop the autopilot's datagrams (to the bridge the flight controller
  has gone quiet) or relay them again; answered ``silent on|off``.

Events: ``bridge TIME HEX`` (with ``report``: each datagram the bridge sent, with its
arrival time on the monotonic clock), ``dropped`` (an autopilot datagram dropped while silent).
"""

from __future__ import annotations

import socket
import sys
import time

from tests.cable_process import Relay


class MavlinkCable(Relay):
    """The two sockets, both peers' addresses and the silence."""

    def __init__(self, is_reporting: bool) -> None:
        super().__init__()
        self.is_reporting = is_reporting
        self.bridge_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.bridge_side.bind(("127.0.0.1", 0))
        self.autopilot_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.autopilot_side.bind(("127.0.0.1", 0))
        self.url = f"udpout:127.0.0.1:{self.bridge_side.getsockname()[1]}"
        self.autopilot: tuple[str, int] | None = None
        self.bridge: tuple[str, int] | None = None
        self.is_silent = False

    def descriptors(self) -> list[int]:
        return [self.bridge_side.fileno(), self.autopilot_side.fileno()]

    def on_readable(self, descriptor: int) -> None:
        if descriptor == self.bridge_side.fileno():
            data, self.bridge = self.bridge_side.recvfrom(65536)
            arrived_s = time.monotonic()
            if self.autopilot is not None:
                self.autopilot_side.sendto(data, self.autopilot)
            if self.is_reporting:
                self.say(f"bridge {arrived_s!r} {data.hex()}")
            return
        data, _ = self.autopilot_side.recvfrom(65536)
        if self.is_silent:
            self.say("dropped")
        elif self.bridge is not None:
            self.bridge_side.sendto(data, self.bridge)

    def on_command(self, verb: str, argument: str) -> None:
        if verb == "attach":
            host, port = argument.split(":", 1)[1].rsplit(":", 1)
            self.autopilot = (host, int(port))
            self.answer("attached")
        elif verb == "silent" and argument in ("on", "off"):
            self.is_silent = argument == "on"
            self.answer(f"silent {argument}")
        else:
            print(f"mavlink_cable: unknown command {verb} {argument}", file=sys.stderr)


if __name__ == "__main__":
    cable = MavlinkCable(is_reporting=sys.argv[1:] == ["report"])
    sys.exit(cable.run(cable.url))
