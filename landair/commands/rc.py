"""``landair rc``: the virtual transmitter, playing a script into the RC gateway, or into the
simulator's remote (``--simulator``: its sticks on ``sim/transmitter``, which the simulated
receiver sends to the gateway as SBUS)."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

from landair.arguments import add_bus_arguments, open_command_bus
from runtime.bus import Publisher
from schemas import topics
from schemas.vehicle import TransmitterControl
from services.rc_gateway import transmitter


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``rc``."""
    parser = subparsers.add_parser(
        "rc",
        help="play a transmitter script as SBUS (a pty or device), the ground UDP stream, "
        "MAVLink RC override, or the simulator's remote",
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
    remote off; after the last step the sticks stay where it left them, the remote on (an
    operator who puts the transmitter down): end a script with a silent step to switch off."""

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


def run(arguments: argparse.Namespace) -> int:
    """Play the script to the target the arguments name."""
    if not arguments.simulator:
        return transmitter.run(arguments)
    bus = open_command_bus(arguments, "rc", allow_simulation_topics=True)
    if bus is None:
        return 2
    with bus:
        remote = SimulatorRemote(bus.publisher(topics.SIM_TRANSMITTER))
        return transmitter.run(arguments, lambda _: remote)
