"""``landair rc``: the virtual transmitter, playing a script, the keys of the terminal
(``--keyboard``) or a gamepad (``--gamepad``) into the RC gateway, or into the simulator's
remote (``--simulator``: its sticks on ``sim/transmitter``, which the simulated receiver
sends to the gateway as SBUS). The keys and the gamepad are bound by ``--controls FILE.toml``
(``[keyboard]``, ``[gamepad]``) and ``--set``; docs/rc_gateway.md has the defaults."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence

import msgspec

from landair.arguments import add_bus_arguments, open_command_bus
from runtime.bus import Publisher
from runtime.config import Settings, build_config, read_toml
from schemas import topics
from schemas.vehicle import TransmitterControl
from services.rc_gateway import transmitter
from services.rc_gateway.gamepad import GamepadConfig, play_gamepad
from services.rc_gateway.keyboard import KeyBindings, KeyboardSticks
from services.rc_gateway.terminal import STDIN, play_keyboard, status_writer


class RcControls(Settings, frozen=True, kw_only=True):
    """The bindings of the live inputs."""

    keyboard: KeyBindings = msgspec.field(default_factory=KeyBindings)
    gamepad: GamepadConfig = msgspec.field(default_factory=GamepadConfig)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``rc``."""
    parser = subparsers.add_parser(
        "rc",
        help="play a transmitter script, the keys or a gamepad as SBUS (a pty or device), the "
        "ground UDP stream, MAVLink RC override, or the simulator's remote",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--script", help="TOML script ([[steps]])")
    source.add_argument("--keyboard", action="store_true", help="the keys of this terminal")
    source.add_argument(
        "--gamepad",
        nargs="?",
        const="",
        metavar="DEVICE",
        help="a gamepad on the Linux joystick API (default gamepad.device, /dev/input/js0)",
    )
    parser.add_argument("--controls", help="TOML bindings of the keys and the gamepad")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="a binding override"
    )
    targets = transmitter.add_arguments(parser)
    targets.add_argument(
        "--simulator",
        action="store_true",
        help="move the simulator's remote (sim/transmitter on the router of --endpoint)",
    )
    add_bus_arguments(parser)
    parser.set_defaults(handler=run)


class SimulatorRemote:
    """A script's frames as the simulator's remote positions. A silent step switches the
    remote off; after the last step the sticks stay where it left them until the command
    exits and the simulator's transmitter timeout (1 s) switches the remote off: end a script
    with a silent step to switch off at once."""

    def __init__(self, publisher: Publisher) -> None:
        self._publisher = publisher

    def send(self, pulses: Sequence[int], is_failsafe: bool) -> None:
        """Move the sticks and switches to ``pulses`` (µs)."""
        self._publisher.put(
            TransmitterControl(
                stamp_s=time.monotonic(), channels_us=list(pulses), is_failsafe=is_failsafe
            )
        )

    def silence(self) -> None:
        """Switch the remote off: the receiver loses the link."""
        self._publisher.put(
            TransmitterControl(stamp_s=time.monotonic(), channels_us=[1500] * 18, is_powered=False)
        )

    def close(self) -> None:
        """Nothing to release: the bus session is the command's."""


def live_player(arguments: argparse.Namespace) -> transmitter.Player:
    """The player of the keys (``--keyboard``) or the gamepad (``--gamepad``); raise
    ``ConfigError`` on bad bindings, ``OSError`` for the keys without a terminal on stdin."""
    controls = build_config(
        RcControls, read_toml(arguments.controls) if arguments.controls else {}, arguments.set
    )
    if arguments.gamepad is not None:
        gamepad = controls.gamepad
        if arguments.gamepad:
            gamepad = msgspec.structs.replace(gamepad, device=arguments.gamepad)
        return lambda mapping, send, on_silent: play_gamepad(
            gamepad, mapping, send, on_silent, status_writer(sys.stdout)
        )
    if not os.isatty(STDIN):
        raise OSError("--keyboard needs a terminal on stdin")
    sticks = KeyboardSticks(controls.keyboard)
    return lambda mapping, send, on_silent: play_keyboard(sticks, mapping, send, on_silent)


def run(arguments: argparse.Namespace) -> int:
    """Play the script or the live input to the target the arguments name."""
    make_player = transmitter.script_player if arguments.script else live_player
    if not arguments.simulator:
        return transmitter.run(arguments, make_player=make_player)
    bus = open_command_bus(arguments, "rc", allow_simulation_topics=True)
    if bus is None:
        return 2
    with bus:
        remote = SimulatorRemote(bus.publisher(topics.SIM_TRANSMITTER))
        return transmitter.run(arguments, lambda _: remote, make_player)
