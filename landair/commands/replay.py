"""``landair replay FILE [--speed X] [--topics KEY ...]``: play a recording onto the bus;
``landair replay --process control FILE``: replay control's loop on it, without the bus.

Every message of a ``landair record`` file (or the ones whose key ends with one of
``--topics``, e.g. ``sim/truth``), with its topic's encoding, at the recorded pace times
``--speed`` (``runtime.recording.replay``). Services on the simulation clock follow the
recording's ``sim/clock``. Exit 0 played, 1 nothing to play, 2 no router or not a recording.

``--process control`` runs control's loop on the recorded inputs of a file written for a
process replay (``bench/process_replay_reference.py``, ``landair.process_replay``) and prints,
against the live run's outputs and against the reference replay's, the exact share of every
output, the largest deviation of every output field beside its tolerance, and the first
mismatches. Exit 0 both match, 1 they do not, 2 not such a recording.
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
    parser.add_argument(
        "--process",
        choices=["control"],
        help="replay this service's loop on the recorded inputs and compare its outputs",
    )
    parser.set_defaults(handler=run)


def run_process(arguments: argparse.Namespace) -> int:
    """Replay control's loop on the file; print the comparison."""
    # Imported here: control's loop (CasADi) is not needed to play a file onto the bus.
    from landair.process_replay import format_replay, replay_recording

    try:
        with arguments.file.open("rb") as stream:
            replayed = replay_recording(stream)
    except OSError as error:
        print(f"replay: cannot read {arguments.file}: {error.strerror}")
        return 2
    except RecordingError as error:
        print(f"replay: {arguments.file}: {error}")
        return 2
    print(format_replay(replayed))
    return 0 if replayed.is_match else 1


def run(arguments: argparse.Namespace) -> int:
    """Replay the file; print what was published per key."""
    if arguments.process is not None:
        return run_process(arguments)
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
