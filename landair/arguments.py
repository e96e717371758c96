"""What several subcommands share: point arguments, and the bus a command talks over."""

from __future__ import annotations

import argparse
import threading

import zenoh

from runtime.bus import Bus, open_session
from runtime.config import BusConfig
from runtime.logging import EventLogger
from runtime.signals import SignalStop


def point_m(text: str) -> tuple[float, float, float]:
    """Parse ``X,Y,Z`` (m, world frame) for argparse."""
    try:
        x, y, z = (float(value) for value in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from None
    return (x, y, z)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--endpoint`` and ``--vehicle-id`` of a command that talks to the stack."""
    parser.add_argument("--endpoint", default="tcp/127.0.0.1:7447", help="router endpoint")
    parser.add_argument("--vehicle-id", default="car1")


def open_command_bus(
    arguments: argparse.Namespace, command: str, allow_simulation_topics: bool = False
) -> Bus | None:
    """A client session to the router of ``arguments``; None (said on stdout) if none is there.
    ``allow_simulation_topics`` for a command that talks to the simulator itself."""
    try:
        return Bus.open(
            BusConfig(connect=(arguments.endpoint,), connect_timeout_s=2.0),
            arguments.vehicle_id,
            EventLogger("cli", "warning"),
            allow_simulation_topics,
        )
    except ConnectionError:
        print(f"{command}: no router at {arguments.endpoint}")
        return None


def open_raw_session(endpoint: str, command: str) -> zenoh.Session | None:
    """A plain zenoh session to the router at ``endpoint``, for a command that handles raw
    payloads (record, replay); None (said on stdout) if no router is there."""
    try:
        return open_session(BusConfig(connect=(endpoint,), connect_timeout_s=2.0))
    except ConnectionError:
        print(f"{command}: no router at {endpoint}")
        return None


def stop_on_signals() -> threading.Event:
    """An event that Ctrl-C (SIGINT) or SIGTERM sets, for a command that runs until then
    (its handlers stay until the process ends)."""
    stop = threading.Event()
    SignalStop(stop)
    return stop
