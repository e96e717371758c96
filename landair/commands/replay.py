"""``landair replay FILE [--speed X] [--topics KEY ...]``: play a recording onto the bus.

Every message of a ``landair record`` file (or the ones whose key ends with one of
``--topics``, e.g. ``sim/truth``), with its topic's encoding, at the recorded pace times
``--speed`` (``runtime.recording.replay``). Services on the simulation clock follow the
recording's ``sim/clock``. Exit 0 played, 1 nothing to play, 2 no router or not a recording.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from landair.arguments import open_raw_session, stop_on_signals
from runtime.recording import RecordingError, read_recording, replay


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a speed factor, got {text!r}") from None
    if not 0.01 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"the speed must be within 0.01 to 1000, got {value}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``replay``."""
    parser = subparsers.add_parser("replay", help="play an MCAP recording onto the bus")
    parser.add_argument("file", type=Path, help="a landair record file")
    parser.add_argument("--speed", type=_speed, default=1.0, help="times the recorded pace")
    parser.add_argument(
        "--topics", nargs="+", metavar="KEY", help="only keys ending so (e.g. sim/truth)"
    )
    parser.add_argument("--endpoint", default="tcp/127.0.0.1:7447", help="router endpoint")
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Replay the file; print what was published per key."""
    suffixes = [suffix.strip("/") for suffix in arguments.topics or []]

    def selects(key: str) -> bool:
        return not suffixes or any(
            key == suffix or key.endswith("/" + suffix) for suffix in suffixes
        )

    try:
        stream = arguments.file.open("rb")
    except OSError as error:
        print(f"replay: cannot read {arguments.file}: {error.strerror}")
        return 2
    with stream:
        session = open_raw_session(arguments.endpoint, "replay")
        if session is None:
            return 2
        stop = stop_on_signals()
        try:
            published = replay(session, read_recording(stream), stop, arguments.speed, selects)
        except RecordingError as error:
            print(f"replay: {arguments.file}: {error}")
            return 2
        finally:
            session.close()
    skipped = published.pop("skipped", 0)
    for key in sorted(published):
        print(f"  {key:<48} {published[key]:>8}")
    total = sum(published.values())
    print(f"{total} messages on {len(published)} topics replayed ({skipped} skipped: not declared)")
    return 0 if total else 1
