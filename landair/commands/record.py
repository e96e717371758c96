"""``landair record --out FILE [--duration S]``: record every topic of the vehicle to MCAP.

Every declared topic and every service's status heartbeat (``runtime.recording``), each
message as it went over the bus, until ``--duration`` has passed or the command is stopped
(Ctrl-C, SIGTERM); then the file is finished (its summary and index written) and the
messages recorded per topic are printed. Exit 0 recorded, 1 nothing heard, 2 no router or a
file that cannot be written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from landair.arguments import add_bus_arguments, open_raw_session, stop_on_signals
from runtime.recording import McapRecorder, record_bus, recorded_topics


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"the duration must be positive, got {value}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``record``."""
    parser = subparsers.add_parser("record", help="record every topic to an MCAP file")
    parser.add_argument("--out", required=True, type=Path, help="the MCAP file to write")
    parser.add_argument(
        "--duration", type=_positive_seconds, metavar="S", help="stop after S s (default: Ctrl-C)"
    )
    add_bus_arguments(parser)
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Record until the duration or a stop signal; print the counts."""
    session = open_raw_session(arguments.endpoint, "record")
    if session is None:
        return 2
    stop = stop_on_signals()
    channels = recorded_topics(arguments.vehicle_id)
    try:
        try:
            output = arguments.out.open("wb")
        except OSError as error:
            print(f"record: cannot write {arguments.out}: {error.strerror}")
            return 2
        with output:
            recorder = McapRecorder(output, channels)
            try:
                print(f"recording {len(channels)} topics to {arguments.out}", flush=True)
                record_bus(session, recorder, channels, stop, arguments.duration)
            finally:
                recorder.close()
    finally:
        session.close()
    counts = recorder.counts
    for key in sorted(counts):
        print(f"  {key:<48} {counts[key]:>8}")
    total = sum(counts.values())
    print(f"{total} messages on {len(counts)} topics")
    return 0 if total else 1
