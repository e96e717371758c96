"""``landair record --out FILE|FOLDER [--duration S]``: record every topic of the vehicle to MCAP.

Every declared topic and every service's status heartbeat (``runtime.recording``), each
message as it went over the bus, until ``--duration`` has passed or the command is stopped
(Ctrl-C, SIGTERM); then the file is finished (its summary and index written) and the
messages recorded per topic are printed. ``--out`` naming an existing folder writes a new
file ``VEHICLE-UTCTIME.mcap`` in it (as the vehicle's systemd recorder unit does at every
start). Exit 0 recorded, 1 nothing heard, 2 no router or a file that cannot be written.
"""

from __future__ import annotations

import argparse
import time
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
    parser.add_argument(
        "--out",
        required=True,
        type=Path,
        help="the MCAP file to write, or a folder to write VEHICLE-UTCTIME.mcap into",
    )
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
    path = arguments.out
    if path.is_dir():
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        path = path / f"{arguments.vehicle_id}-{stamp}.mcap"
    try:
        try:
            output = path.open("wb")
        except OSError as error:
            print(f"record: cannot write {path}: {error.strerror}")
            return 2
        with output:
            recorder = McapRecorder(output, channels)
            try:
                print(f"recording {len(channels)} topics to {path}", flush=True)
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
