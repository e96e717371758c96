"""The virtual transmitter: plays a script of timed stick positions as SBUS, the UDP stream
or MAVLink RC override.

For tests and the simulator. A script is a list of steps; each step holds from its ``at_s``
(s after the start) until the next one. A step gives raw stick positions (before the
gateway's dead band and expo) per function, the three switches, and whether the transmitter
is ``silent`` (sends nothing: a lost link) or the receiver reports ``failsafe``. Functions
that share a channel (throttle, brake and climb on one stick) may not both be given in one
step. The pulses come from the same ``ChannelMapping`` the gateway reads, so a script means
the same on any mapping.

``landair rc`` (or ``python -m services.rc_gateway.transmitter``) ``--script FILE.toml
(--sbus-pty | --sbus-port PATH | --udp HOST:PORT | --mavlink URL) [--config GATEWAY.toml]``
plays a TOML script (``[[steps]]``); ``--sbus-pty`` opens a pseudo-terminal and prints the
path for the gateway's ``sbus.port``.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from typing import Annotated, Any, Literal, Protocol

import msgspec

from landlib.ground_rc import GroundRcPacket, encode_packet
from landlib.mavlink_dialect import mavlink, mavutil
from landlib.rc_channels import AXIS_FUNCTIONS, CHANNELS, ChannelMapping, pulses_for
from landlib.sbus import SbusPtySender
from runtime.config import ConfigError, Settings, build_config, read_toml
from services.rc_gateway.config import RcGatewayConfig

Stick = Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)]
GROUND_STATION_SYSTEM = 255
GROUND_STATION_COMPONENT = mavlink.MAV_COMP_ID_MISSIONPLANNER
SBUS_PERIOD_S = 0.014
"""FrSky receivers send a frame every 9 ms (high speed) or 14 ms (normal); 14 ms here."""


class StickStep(Settings, frozen=True, kw_only=True):
    """One step of a script; unset sticks are centred (throttle, brake: released)."""

    at_s: Annotated[float, msgspec.Meta(ge=0.0)]
    throttle: Stick | None = None
    brake: Stick | None = None
    steering: Stick | None = None
    roll: Stick | None = None
    pitch: Stick | None = None
    yaw: Stick | None = None
    climb: Stick | None = None
    mode: Literal["auto", "manual"] = "auto"
    flight: Literal["ground", "air"] = "ground"
    is_kill: bool = False
    is_silent: bool = False
    is_failsafe: bool = False


class TransmitterScript(Settings, frozen=True, kw_only=True):
    """``steps`` in increasing ``at_s``; ``period_s`` (s) between frames."""

    steps: list[StickStep]
    period_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = SBUS_PERIOD_S

    def __post_init__(self) -> None:
        times = [step.at_s for step in self.steps]
        if not times or times != sorted(times):
            raise ValueError("steps must be given, in increasing at_s")

    def step_at(self, elapsed_s: float) -> StickStep | None:
        """The step in force ``elapsed_s`` (s) after the start; None before the first."""
        current = None
        for step in self.steps:
            if step.at_s > elapsed_s:
                break
            current = step
        return current


def channels_for(step: StickStep, mapping: ChannelMapping) -> list[int]:
    """The 18 channel pulses (µs) of ``step`` on ``mapping``; unmapped channels centred."""
    return pulses_for(
        {name: getattr(step, name) for name in AXIS_FUNCTIONS},
        mapping,
        is_manual=step.mode == "manual",
        is_air=step.flight == "air",
        is_kill=step.is_kill,
    )


class Sender(Protocol):
    """Where a script's frames go: SBUS on a pty or device, the UDP stream, MAVLink. A
    sender that must be told of a silent step (the simulator's remote, whose sticks hold
    until moved) also has ``silence()``."""

    def send(self, pulses: Sequence[int], is_failsafe: bool) -> None:
        """Send one frame of 18 ``pulses`` (µs)."""

    def close(self) -> None:
        """Release the target."""


class GroundStreamSender:
    """Sends the ground station's UDP stream to ``address`` as one sender (a fresh id)."""

    def __init__(self, address: tuple[str, int], now_s: Callable[[], float]) -> None:
        self._address = address
        self._now_s = now_s
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sender = f"gcs-{uuid.uuid4().hex[:8]}"
        self.sequence = 0

    def send(self, pulses: Sequence[int], is_failsafe: bool) -> None:
        """One packet of ``pulses`` (µs)."""
        self.sequence += 1
        packet = GroundRcPacket(
            sender=self.sender,
            sequence=self.sequence,
            stamp_s=self._now_s(),
            channels_us=list(pulses),
            is_failsafe=is_failsafe,
        )
        self._socket.sendto(encode_packet(packet), self._address)

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()


class MavlinkRcSender:
    """Sends RC_CHANNELS_OVERRIDE as a ground station (system 255) on a pymavlink ``url``
    (e.g. ``udpout:127.0.0.1:14560``). MAVLink has no failsafe flag: a failsafe step sends
    nothing, which the gateway sees as silence."""

    def __init__(self, url: str, target_system: int = 1) -> None:
        self._connection: Any = mavutil.mavlink_connection(
            url, source_system=GROUND_STATION_SYSTEM, source_component=GROUND_STATION_COMPONENT
        )
        self._target_system = target_system

    def send(self, pulses: Sequence[int], is_failsafe: bool) -> None:
        """One RC_CHANNELS_OVERRIDE with the 18 ``pulses`` (µs)."""
        if not is_failsafe:
            self._connection.mav.rc_channels_override_send(
                self._target_system, mavlink.MAV_COMP_ID_AUTOPILOT1, *list(pulses)[:CHANNELS]
            )

    def close(self) -> None:
        """Close the connection."""
        self._connection.close()


def play(
    script: TransmitterScript,
    mapping: ChannelMapping,
    send: Callable[[list[int], bool], None],
    stop: threading.Event,
    repeat_last_s: float = 0.0,
    on_silent: Callable[[], None] | None = None,
) -> None:
    """Send a frame every ``script.period_s`` (s) per the step in force, until
    ``repeat_last_s`` (s) after the last step starts (that step at least once), or ``stop``.
    In a silent step nothing is sent; ``on_silent`` (if given) is called instead, for a
    target that must be told."""
    start_s = time.monotonic()
    end_s = script.steps[-1].at_s + repeat_last_s
    next_s = start_s
    while not stop.is_set():
        elapsed_s = time.monotonic() - start_s
        _send_step(script.step_at(elapsed_s), mapping, send, on_silent)
        if elapsed_s > end_s:
            return  # the last step was sent at least once
        # A late frame is not made up: no burst of old positions after a stall.
        next_s = max(next_s + script.period_s, time.monotonic())
        stop.wait(max(0.0, next_s - time.monotonic()))


class LiveSource(Protocol):
    """Sticks moved live (keys, a gamepad): a file to wait on and what it means."""

    def fileno(self) -> int | None:
        """The descriptor whose input moves the sticks; None while there is none (a gamepad
        unplugged)."""

    def read(self, now_s: float) -> bool:
        """Take what the descriptor has at ``now_s`` (s); False to stop (quit, end of
        input)."""

    def step(self, now_s: float) -> StickStep:
        """The frame to send at ``now_s`` (s); a silent one sends nothing."""

    def status(self, now_s: float) -> str:
        """A one-line display of the state at ``now_s`` (s)."""


def play_live(
    source: LiveSource,
    mapping: ChannelMapping,
    send: Callable[[list[int], bool], None],
    period_s: float = SBUS_PERIOD_S,
    on_silent: Callable[[], None] | None = None,
    show: Callable[[str], None] | None = None,
    show_period_s: float = 0.1,
) -> None:
    """Send ``source``'s step every ``period_s`` (s) until it says stop; between frames wait
    on its descriptor, so a key moves the sticks in the next frame. ``on_silent`` as in
    ``play``; ``show`` gets the status line every ``show_period_s`` (s) when it changed."""
    next_s = next_show_s = time.monotonic()
    shown = ""
    while True:
        descriptor = source.fileno()
        wait_s = max(0.0, next_s - time.monotonic())
        if descriptor is None:
            time.sleep(wait_s)
        elif select.select([descriptor], [], [], wait_s)[0] and not source.read(time.monotonic()):
            return
        now_s = time.monotonic()
        if now_s < next_s:
            continue
        step = source.step(now_s)
        _send_step(step, mapping, send, on_silent)
        next_s = max(next_s + period_s, now_s)
        if show is not None and now_s >= next_show_s:
            line = source.status(now_s)
            if line != shown:
                show(line)
                shown = line
            next_show_s = now_s + show_period_s


def _send_step(
    step: StickStep | None,
    mapping: ChannelMapping,
    send: Callable[[list[int], bool], None],
    on_silent: Callable[[], None] | None,
) -> None:
    """One frame of ``step`` (before the first step, nothing)."""
    if step is not None and not step.is_silent:
        send(channels_for(step, mapping), step.is_failsafe)
    elif step is not None and on_silent is not None:
        on_silent()


Player = Callable[
    [ChannelMapping, Callable[[list[int], bool], None], Callable[[], None] | None], None
]
"""Plays sticks into a sender: ``player(mapping, send, on_silent)`` until done or
``KeyboardInterrupt``."""


def add_arguments(parser: argparse.ArgumentParser) -> argparse._MutuallyExclusiveGroup:
    """The transmitter's arguments but the source of the sticks (this module's command line
    and ``landair rc``); the group of targets, to which ``landair rc`` adds the simulator."""
    parser.add_argument("--config", help="the gateway's TOML config (for its mapping)")
    target = parser.add_mutually_exclusive_group(required=True)
    target.add_argument("--sbus-pty", action="store_true", help="open a pty, print its path")
    target.add_argument("--sbus-port", help="write SBUS to this device")
    target.add_argument("--udp", help="send the ground stream to HOST:PORT")
    target.add_argument("--mavlink", help="send RC_CHANNELS_OVERRIDE on this pymavlink URL")
    return target


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="rc-transmitter", description=__doc__)
    parser.add_argument("--script", required=True, help="TOML script ([[steps]])")
    add_arguments(parser)
    return run(parser.parse_args(argv))


def script_player(arguments: argparse.Namespace) -> Player:
    """The player of ``arguments.script``; raise ``ConfigError`` on a bad script."""
    script = build_config(TransmitterScript, read_toml(arguments.script))

    def player(
        mapping: ChannelMapping,
        send: Callable[[list[int], bool], None],
        on_silent: Callable[[], None] | None,
    ) -> None:
        play(script, mapping, send, threading.Event(), on_silent=on_silent)

    return player


def _interrupt(signal_number: int, frame: object) -> None:
    raise KeyboardInterrupt


def run(
    arguments: argparse.Namespace,
    open_target: Callable[[argparse.Namespace], Sender] | None = None,
    make_player: Callable[[argparse.Namespace], Player] = script_player,
) -> int:
    """Play ``make_player``'s sticks (default: the script of ``arguments``) to
    ``open_target``'s sender (default: the target the arguments name); 0 when it ended or
    was stopped (Ctrl-C, SIGTERM, SIGHUP), 2 on a bad script, config, target or input
    device."""
    try:
        player = make_player(arguments)
        gateway = build_config(
            RcGatewayConfig, read_toml(arguments.config) if arguments.config else {}
        )
        sender = (open_target or open_sender)(arguments)
    except (ConfigError, OSError, ValueError) as error:
        print(f"rc: {error}")
        return 2
    # SIGTERM and SIGHUP (the terminal closed) end the playing as Ctrl-C does, so the
    # sender and a raw terminal are released on the way out.
    previous = {
        number: signal.signal(number, _interrupt) for number in (signal.SIGTERM, signal.SIGHUP)
    }
    try:
        player(gateway.mapping, sender.send, getattr(sender, "silence", None))
    except KeyboardInterrupt:
        pass
    except OSError as error:  # a live input's device or terminal
        print(f"\r\nrc: {error}")
        return 2
    finally:
        sender.close()
        for number, handler in previous.items():
            signal.signal(number, handler)
    return 0


def open_sender(arguments: argparse.Namespace) -> Sender:
    """The target the arguments name; raise ``ValueError``/``OSError`` naming the problem."""
    if arguments.udp:
        host, _, port = arguments.udp.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"--udp {arguments.udp!r} is not HOST:PORT")
        return GroundStreamSender((host, int(port)), time.monotonic)
    if arguments.mavlink:
        return MavlinkRcSender(arguments.mavlink)
    if arguments.sbus_pty:
        sender = SbusPtySender.open_pty()
        print(sender.path, flush=True)
        return sender
    try:
        descriptor = os.open(arguments.sbus_port, os.O_WRONLY | os.O_NOCTTY)
    except OSError as error:
        raise OSError(f"cannot open {arguments.sbus_port}: {error.strerror}") from None
    return SbusPtySender(descriptor)


if __name__ == "__main__":
    raise SystemExit(main())
