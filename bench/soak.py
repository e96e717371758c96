"""The soak run (issue 15 item 4; not in ``make test``): city missions back and forth for
``--minutes`` on the sim profile, as ``make demo`` runs one.

Brings up ``deploy/up sim --overlay deploy/overlays/city``, then sends the demo's mission
across the city and, from there, one back to the start, again and again (``landair mission``,
``landair mode autonomous``, ``landair mission --wait``), until the time is up; then brings
the stack down. Prints a table per service: its resident memory after the first mission
(the baseline, measured in the same run: what a warmed-up stack holds) and at the end, the
growth and the ratio; then the missions run and failed, and control's loop timing from its
status counters (cycles, cycles more than 2 periods after the previous one, the longest gap),
and the machine. Exit 1 when a mission failed, memory grew by 50 MB or more in a service, or
control missed a deadline.

    .venv/bin/python bench/soak.py              # 30 minutes; --minutes N for a shorter run
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from machine import describe_machine  # noqa: E402

from landair.cli import main as landair_main  # noqa: E402
from landair.demo import SITES  # noqa: E402
from runtime.bus import Bus  # noqa: E402
from runtime.config import BusConfig  # noqa: E402
from runtime.deploy import Deployment, load_stack  # noqa: E402
from runtime.logging import EventLogger  # noqa: E402
from schemas import topics  # noqa: E402
from schemas.status import ServiceStatus  # noqa: E402

START = "105.5,55.5,0"
"""The city overlay's start (``deploy/overlays/city/sim.toml``): the missions' other end."""
MISSION_WAIT_S = 300.0
GROWTH_LIMIT_MB = 50.0


def resident_mb(pid: int) -> float:
    """The resident memory (MB) of process ``pid`` (``/proc``; 0 when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def memory(deployment: Deployment) -> dict[str, float]:
    """Each running service's resident memory (MB), by name."""
    sizes = {}
    for service in deployment.profile.services:
        pid = deployment.running_pid(service)
        if pid is not None:
            sizes[service] = resident_mb(pid)
    return sizes


def one_mission(goal: str, number: int) -> bool:
    """Send the mission to ``goal``, engage, follow it; True when done."""
    if landair_main(["mission", "--goal", goal, "--id", f"soak{number}"]):
        return False
    if landair_main(["mode", "autonomous"]):
        return False
    return landair_main(["mission", "--wait", str(MISSION_WAIT_S)]) == 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--minutes", type=float, default=30.0)
    arguments = parser.parse_args()
    machine = describe_machine(["eclipse-zenoh", "numpy"])
    site = SITES["city"]
    assert site.overlay is not None
    deployment = Deployment(
        load_stack(ROOT / "deploy" / "stack.toml"), "sim", ROOT / "run" / "sim", None
    )
    up = [str(ROOT / "deploy" / "up"), "sim", "--overlay", str(site.overlay)]
    if subprocess.run(up, cwd=ROOT, check=False).returncode:
        return 1
    control: list[ServiceStatus] = []
    results: list[tuple[str, bool, float]] = []
    baseline: dict[str, float] = {}
    try:
        with Bus.open(
            BusConfig(connect=(deployment.endpoint,)), "car1", EventLogger("soak", "warning")
        ) as bus:
            bus.subscribe(topics.status_topic("control"), control.append)
            deadline = time.monotonic() + 60.0 * arguments.minutes
            goals = [site.goal, START]
            while time.monotonic() < deadline:
                goal = goals[len(results) % 2]
                started = time.monotonic()
                is_done = one_mission(goal, len(results))
                results.append((goal, is_done, time.monotonic() - started))
                if not baseline:
                    baseline = memory(deployment)
                if not is_done:
                    break
            final = memory(deployment)
    finally:
        subprocess.run([str(ROOT / "deploy" / "down"), "sim"], cwd=ROOT, check=False)
    print()
    print(machine)
    print(f"{len(results)} missions in {arguments.minutes:g} min (city, back and forth)")
    print()
    print(
        "| service | after the first mission (baseline, MB) | at the end (MB) | growth (MB) |"
        " ratio |"
    )
    print("|---|---|---|---|---|")
    worst_growth = 0.0
    for service, start_mb in sorted(baseline.items()):
        end_mb = final.get(service, 0.0)
        growth = end_mb - start_mb
        worst_growth = max(worst_growth, growth)
        print(
            f"| {service} | {start_mb:.1f} | {end_mb:.1f} | {growth:+.1f} | "
            f"{end_mb / start_mb if start_mb else 0.0:.2f} |"
        )
    failed = [result for result in results if not result[1]]
    times = [seconds for _, is_done, seconds in results if is_done]
    print()
    print(
        f"missions: {len(results)} run, {len(failed)} failed; "
        + (f"{min(times):.0f}-{max(times):.0f} s each" if times else "none done")
    )
    counters = control[-1].counters if control else {}
    late = counters.get("late_cycles", -1)
    print(
        f"control: {counters.get('cycles', 0)} cycles, {late} more than 2 periods late, "
        f"longest gap {counters.get('worst_gap_ms', 0)} ms"
    )
    return 1 if failed or worst_growth >= GROWTH_LIMIT_MB or late != 0 else 0


if __name__ == "__main__":
    sys.exit(main())
