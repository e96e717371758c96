"""Benchmark of the pilot's latencies on the river mission: worst of N runs, one stack.

Runs the scenario of ``tests/integration/test_rc_river_mission.py`` (``tests/rc_river.py``)
``--runs`` times on one whole sim stack (router, simulator, bridges, perception, decision,
trajectory, control, the RC gateway as processes; the VCU's CAN and the autopilot's MAVLink
seen through the tests' taps), each run across the river and the next back: the switch to
manual on the ground (to the first stick frame at the VCU) and over the river (to the first
RC override at the autopilot), the resume, RC loss in manual in the air (hover, land). Prints
per measurement the worst, median and best and the baseline it is judged against (control's
20 ms cycle; the cycle plus the transport for the wire; the 2 s hover), then the machine.
A run that fails (an assertion: on a loaded machine a stalled stack) is reported with its
reason and the next run starts on a fresh stack, up to ``--attempts`` runs in all and no
run starting after ``--minutes``.

    .venv/bin/python bench/rc_latency.py                  # --runs N (default 10)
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

from tests.conftest import start_router, stop_process  # noqa: E402
from tests.rc_river import RiverStack, RunNumbers, river_run, summary  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--attempts", type=int, default=15, help="runs tried at most")
    parser.add_argument("--minutes", type=float, default=60.0, help="no run starts after")
    arguments = parser.parse_args()
    machine = describe_machine(["eclipse-zenoh", "python-can", "pymavlink"])
    started = time.monotonic()
    runs: list[RunNumbers] = []
    failures: list[str] = []
    with tempfile.TemporaryDirectory(prefix="landair-rc-") as directory:
        router, endpoint = start_router(Path(directory))
        try:
            deadline_s = started + 60.0 * arguments.minutes

            def go_on() -> bool:
                return len(runs) < arguments.runs and time.monotonic() < deadline_s

            while go_on() and len(runs) + len(failures) < arguments.attempts:
                # A failed run leaves the vehicle anywhere: the next starts a fresh stack.
                stack_directory = Path(directory) / f"stack{len(failures)}"
                stack_directory.mkdir()
                stack = RiverStack(endpoint, stack_directory)
                try:
                    stack.start()
                    while go_on():
                        runs.append(river_run(stack))
                        print(f"run {len(runs)} at {time.monotonic() - started:.0f} s", flush=True)
                except AssertionError as failure:
                    failures.append(f"{failure}".splitlines()[0][:300])
                    print(f"failed: {failures[-1]}", flush=True)
                finally:
                    stack.stop()
        finally:
            stop_process(router)
            if runs:  # also when interrupted
                print(summary(runs))
            print(
                f"{len(runs)} runs, {len(failures)} failed, in {time.monotonic() - started:.0f} s"
            )
            for failure in failures:
                print(f"  failed: {failure}")
            print(f"machine: {machine}")
    return 0 if len(runs) == arguments.runs else 1


if __name__ == "__main__":
    raise SystemExit(main())
