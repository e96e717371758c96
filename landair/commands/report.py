"""``landair report FILE --world WORLD [--out DIR]``: the mission report of a recording.

From a ``landair record`` file (``landair.report``): ``mission.png`` (planned and driven
paths over the world, take-offs and landings), ``plots.png`` (altitude, speed, energy and
tracking error over time) and ``summary.json`` (energy, time, distance per mode, take-offs,
landings, tracking errors against the truth, failsafes raised) in ``--out``. Exit 0 written,
1 nothing to report, 2 not a recording or a bad world.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import msgspec

from landair.report import MissionRecord, draw_report, summarise
from runtime.recording import RecordingError, read_recording
from schemas.world import decode_world


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``report``."""
    parser = subparsers.add_parser("report", help="the mission report of a recording")
    parser.add_argument("file", type=Path, help="a landair record file")
    parser.add_argument("--world", required=True, type=Path, help="the world it ran on")
    parser.add_argument("--out", type=Path, default=Path("out/report"), help="report folder")
    parser.add_argument("--vehicle-id", default="car1")
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Write the report; print the summary."""
    try:
        world = decode_world(arguments.world.read_bytes())
    except (OSError, msgspec.DecodeError, msgspec.ValidationError, ValueError) as error:
        print(f"report: world {arguments.world}: {error}")
        return 2
    try:
        with arguments.file.open("rb") as stream:
            record = MissionRecord.of(read_recording(stream), arguments.vehicle_id)
    except OSError as error:
        print(f"report: cannot read {arguments.file}: {error.strerror}")
        return 2
    except (RecordingError, msgspec.ValidationError, msgspec.DecodeError) as error:
        print(f"report: {arguments.file}: {error}")
        return 2
    try:
        summary = summarise(record)
    except ValueError as error:
        print(f"report: {error}")
        return 1
    written = draw_report(record, world, arguments.out)
    summary_path = arguments.out / "summary.json"
    summary_path.write_bytes(msgspec.json.format(msgspec.json.encode(summary), indent=2) + b"\n")
    print(msgspec.json.format(msgspec.json.encode(summary), indent=2).decode())
    for path in [*written, summary_path]:
        print(f"wrote {path}")
    return 0
