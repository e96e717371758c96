"""``landair rc``: the virtual transmitter, playing a script into the RC gateway."""

from __future__ import annotations

import argparse

from services.rc_gateway import transmitter


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``rc``."""
    parser = subparsers.add_parser(
        "rc",
        help="play a transmitter script as SBUS (a pty or device) or the ground UDP stream",
    )
    transmitter.add_arguments(parser)
    parser.set_defaults(handler=transmitter.run)
