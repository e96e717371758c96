"""Benchmark of the failsafes: time to the safe state per fault, worst of N.

Runs the fault-injection suite's episodes (``tests/faults/stack.py``) on the whole sim stack
as ``deploy/up sim`` runs it: each fault ``--repeats`` times during an autonomous mission
round river.json's west bank. Prints per fault the worst and median time from the injection
to the first safe command the simulated VCU receives on its CAN wire (a stop frame, control's
hold, or its own 100 ms command timeout when no command comes), the anchor's bound (0.5 s,
issue 11) and the worst's ratio to it, how the VCU got safe, and what followed; then the
machine it ran on. "never" means the vehicle kept driving (the operator held after 1 s).

    .venv/bin/python bench/faults.py                  # --repeats N (default 3),
                                                      # --fault NAME (repeatable)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from machine import describe_machine  # noqa: E402

from tests.faults.stack import FAULTS, FaultStack, run_repeats, summary  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fault", action="append", choices=sorted(FAULTS), default=[])
    arguments = parser.parse_args()
    machine = describe_machine(["eclipse-zenoh", "python-can", "pymavlink"])
    names = arguments.fault or list(FAULTS)
    started = time.monotonic()
    episodes = []
    with tempfile.TemporaryDirectory(prefix="landair-faults-") as directory:
        stack = FaultStack(Path(directory))
        try:
            stack.start()
            for name in names:
                episodes.extend(run_repeats(stack, FAULTS[name], arguments.repeats))
        finally:
            stack.stop()
    print(summary(episodes))
    print(f"{len(episodes)} episodes in {time.monotonic() - started:.0f} s")
    print(f"machine: {machine}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
