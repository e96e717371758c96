"""The soak run (issue 15 item 4; not in ``make test``): city missions back and forth for
``--minutes`` on the sim profile, as ``make demo`` runs one.

Brings up ``deploy/up sim --overlay deploy/overlays/city``, then sends the demo's mission
across the city and, from there, one back to the start, again and again (``landair mission``,
``landair mode autonomous``, then following decision's mission status), until the time is
up; then brings the stack down. It is the operator, too: when control holds on a latched
failsafe during a mission it engages autonomy again (``landair mode autonomous``, as a pilot
would after a look), at most ``MOST_REENGAGES`` times a mission, and says why each time.

Prints a table per service: its resident memory after the first mission (the baseline,
measured in the same run: what a warmed-up stack holds) and at the end, the growth and the
ratio, and its longest garbage-collector pause (its status counters); then the missions run,
failed and re-engaged, and control's loop timing from its status counters (cycles, cycles
more than 2 periods after the previous one, the longest gap) beside the machine's own stalls:
a process doing nothing but sleep 2 ms at a time reports every gap of more than 2 control
periods (``STALL_S``) and, every half second, the time the hypervisor took from the
machine's CPUs (steal). Each late control cycle is put against them: a late cycle in a
heartbeat interval where the machine stalled, or where the hypervisor took ``STEAL_MS`` or
more of a half second, is the machine's. Then control's own account of each (its log's
"late cycle" lines: the work before it, part by part, with its CPU time, and the wait).
Exit 1 when a mission failed, memory grew by 50 MB or more in a service, or control missed a
deadline while the machine neither stalled nor lost its CPUs to the hypervisor.

    .venv/bin/python bench/soak.py              # 30 minutes; --minutes N for a shorter run
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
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
from schemas.planning import MissionStatus  # noqa: E402
from schemas.status import ServiceStatus  # noqa: E402
from schemas.vehicle import ModeStatus  # noqa: E402

START = "105.5,55.5,0"
"""The city overlay's start (``deploy/overlays/city/sim.toml``): the missions' other end."""
MISSION_WAIT_S = 300.0
GROWTH_LIMIT_MB = 50.0
MOST_REENGAGES = 2
"""Re-engages per mission after a latched hold; one more and the mission counts as failed."""
REENGAGE_AFTER_S = 1.0
"""How long (s) the operator looks at a hold before engaging again."""
LATE_LINES_SHOWN = 40
"""Control's late cycles printed with where their time went (its log's lines)."""
STALL_S = 0.04
"""A machine stall: the probe's 2 ms sleep took longer than this (two control periods)."""
STEAL_PERIOD_S = 0.5
STEAL_MS = 20.0
"""Hypervisor steal that counts (ms, both CPUs together) in one ``STEAL_PERIOD_S``."""
STALL_PROBE = (
    "import os, time\n"
    "tick_ms = 1000.0 / os.sysconf('SC_CLK_TCK')\n"
    "def steal():\n"
    "    with open('/proc/stat') as stat:\n"
    "        return int(stat.readline().split()[8])\n"
    "last = time.monotonic()\n"
    "steal_s, stolen = last, steal()\n"
    "while True:\n"
    "    time.sleep(0.002)\n"
    "    now = time.monotonic()\n"
    f"    if now - last > {STALL_S}:\n"
    "        print(f'stall {last:.4f} {now:.4f}', flush=True)\n"
    "    last = now\n"
    f"    if now - steal_s >= {STEAL_PERIOD_S}:\n"
    "        count = steal()\n"
    "        print(f'steal {steal_s:.4f} {now:.4f} {(count - stolen) * tick_ms:.0f}', flush=True)\n"
    "        steal_s, stolen = now, count\n"
)
"""The machine-stall probe: a process that sleeps and prints every gap it overslept, and
every half second the time the hypervisor took from this virtual machine's CPUs
(``/proc/stat``'s steal: time a CPU was ready to run the guest and ran another)."""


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


class Watch:
    """What the soak hears on the bus: decision's mission status, control's mode, every
    service's status heartbeat (with control's loop counters by arrival time)."""

    def __init__(self) -> None:
        self.mission: MissionStatus | None = None
        self.mode: ModeStatus | None = None
        self.statuses: dict[str, ServiceStatus] = {}
        self.control_timing: list[tuple[float, int]] = []
        """(monotonic s at arrival, control's ``late_cycles``) per control heartbeat."""

    def on_status(self, status: ServiceStatus) -> None:
        self.statuses[status.service] = status
        if status.service == "control" and "late_cycles" in status.counters:
            self.control_timing.append((time.monotonic(), status.counters["late_cycles"]))


def one_mission(goal: str, number: int, watch: Watch, reengages: list[str]) -> bool:
    """Send the mission to ``goal``, engage, follow it to its end, engaging again after a
    latched hold (each reason appended to ``reengages``); True when done."""
    mission_id = f"soak{number}"
    if landair_main(["mission", "--goal", goal, "--id", mission_id]):
        return False
    if landair_main(["mode", "autonomous"]):
        return False
    deadline = time.monotonic() + MISSION_WAIT_S
    held_since: float | None = None
    count = 0
    while time.monotonic() < deadline:
        time.sleep(0.2)
        mission, mode = watch.mission, watch.mode
        if mission is None or mission.mission_id != mission_id:
            continue
        if mission.state == "done":
            return True
        if mission.state in ("failed", "terminated", "idle"):
            print(f"soak: mission {mission_id} {mission.state}: {mission.detail}")
            return False
        if mode is None or not (mode.mode == "hold" and mode.is_failsafe_latched):
            held_since = None
            continue
        held_since = held_since or time.monotonic()
        if time.monotonic() - held_since < REENGAGE_AFTER_S:
            continue
        if count == MOST_REENGAGES:
            print(f"soak: mission {mission_id} held a {count + 1}th time: {mode.reason}")
            return False
        count += 1
        reengages.append(f"{mission_id}: {mode.reason}")
        print(f"soak: re-engaging {mission_id} after: {mode.reason}")
        landair_main(["mode", "autonomous"])
        held_since = None
    print(f"soak: mission {mission_id} not done within {MISSION_WAIT_S} s")
    return False


class StallProbe:
    """The machine-stall probe's process (``STALL_PROBE``): the stalls it reported and the
    intervals with ``STEAL_MS`` or more of steal, as (start, end) monotonic s, and the total
    steal (ms); ``close`` ends it."""

    def __init__(self) -> None:
        self.stalls: list[tuple[float, float]] = []
        self.steals: list[tuple[float, float]] = []
        self.steal_ms = 0.0
        self._process = subprocess.Popen(
            [sys.executable, "-c", STALL_PROBE], stdout=subprocess.PIPE, text=True
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self._process.stdout is not None
        for line in self._process.stdout:
            kind, start, end, *stolen = line.split()
            if kind == "stall":
                self.stalls.append((float(start), float(end)))
            elif stolen:
                self.steal_ms += float(stolen[0])
                if float(stolen[0]) >= STEAL_MS:
                    self.steals.append((float(start), float(end)))

    def close(self) -> None:
        self._process.terminate()
        self._process.wait(5.0)
        self._reader.join(5.0)


def late_cycles_judged(
    timing: list[tuple[float, int]], stalls: list[tuple[float, float]]
) -> tuple[int, int]:
    """Control's late cycles (from its heartbeats' counters, arrival times in monotonic s):
    all of them, and those in a heartbeat interval in which the machine stalled (a stall
    overlapping it, from 0.1 s before its start: the heartbeat's own transit)."""
    late = explained = 0
    for (earlier_s, earlier_count), (later_s, later_count) in zip(timing, timing[1:], strict=False):
        added = later_count - earlier_count
        if added <= 0:
            continue
        late += added
        if any(start < later_s and end > earlier_s - 0.1 for start, end in stalls):
            explained += added
    return late, explained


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
    control_log = deployment.log_file("control")
    control_log_start = control_log.stat().st_size if control_log.exists() else 0
    if subprocess.run(up, cwd=ROOT, check=False).returncode:
        return 1
    watch = Watch()
    results: list[tuple[str, bool, float]] = []
    reengages: list[str] = []
    baseline: dict[str, float] = {}
    probe = StallProbe()
    try:
        with Bus.open(
            BusConfig(connect=(deployment.endpoint,)), "car1", EventLogger("soak", "warning")
        ) as bus:
            for service in deployment.profile.services:
                bus.subscribe(topics.status_topic(service), watch.on_status)
            bus.subscribe(
                topics.DECISION_MISSION_STATUS, lambda status: setattr(watch, "mission", status)
            )
            bus.subscribe(topics.CONTROL_MODE, lambda mode: setattr(watch, "mode", mode))
            deadline = time.monotonic() + 60.0 * arguments.minutes
            goals = [site.goal, START]
            while time.monotonic() < deadline:
                goal = goals[len(results) % 2]
                started = time.monotonic()
                is_done = one_mission(goal, len(results), watch, reengages)
                results.append((goal, is_done, time.monotonic() - started))
                if not baseline:
                    baseline = memory(deployment)
                if not is_done:
                    break
            final = memory(deployment)
    finally:
        probe.close()
        subprocess.run([str(ROOT / "deploy" / "down"), "sim"], cwd=ROOT, check=False)
    print()
    print(machine)
    print(f"{len(results)} missions in {arguments.minutes:g} min (city, back and forth)")
    print()
    print(
        "| service | after the first mission (baseline, MB) | at the end (MB) | growth (MB) |"
        " ratio | longest collector pause (ms) | full collections |"
    )
    print("|---|---|---|---|---|---|---|")
    worst_growth = 0.0
    for service, start_mb in sorted(baseline.items()):
        end_mb = final.get(service, 0.0)
        growth = end_mb - start_mb
        worst_growth = max(worst_growth, growth)
        status = watch.statuses.get(service)
        counters = status.counters if status is not None else {}
        print(
            f"| {service} | {start_mb:.1f} | {end_mb:.1f} | {growth:+.1f} | "
            f"{end_mb / start_mb if start_mb else 0.0:.2f} | "
            f"{counters.get('collector_longest_pause_ms', '-')} | "
            f"{counters.get('collector_full_collections', '-')} |"
        )
    failed = [result for result in results if not result[1]]
    times = [seconds for _, is_done, seconds in results if is_done]
    print()
    print(
        f"missions: {len(results)} run, {len(failed)} failed, {len(reengages)} re-engage(s); "
        + (f"{min(times):.0f}-{max(times):.0f} s each" if times else "none done")
    )
    for reason in reengages:
        print(f"  re-engaged after {reason}")
    control = watch.statuses.get("control")
    counters = control.counters if control is not None else {}
    late, explained = late_cycles_judged(watch.control_timing, probe.stalls)
    _, stolen = late_cycles_judged(watch.control_timing, probe.steals)
    _, either = late_cycles_judged(watch.control_timing, probe.stalls + probe.steals)
    longest_stall_ms = max((1000.0 * (end - start) for start, end in probe.stalls), default=0.0)
    print(
        f"control: {counters.get('cycles', 0)} cycles, {counters.get('late_cycles', -1)} more "
        f"than 2 periods late, longest gap {counters.get('worst_gap_ms', 0)} ms; of the late "
        f"ones {explained} of {late} came while the machine stalled, {stolen} while the "
        f"hypervisor took {STEAL_MS:.0f} ms or more of a half second, {either} in either"
    )
    print(
        f"  by cause: {counters.get('late_cycles_slow_work', '-')} after work longer than a "
        f"period, {counters.get('late_cycles_late_wake', '-')} after a late wake"
    )
    for line in late_cycle_lines(control_log, control_log_start)[:LATE_LINES_SHOWN]:
        print(f"  {line}")
    print(
        f"machine: {len(probe.stalls)} stalls of the probe over {1000 * STALL_S:.0f} ms, "
        f"longest {longest_stall_ms:.0f} ms; hypervisor steal {probe.steal_ms:.0f} ms in all, "
        f"{len(probe.steals)} half seconds with {STEAL_MS:.0f} ms or more"
    )
    return 1 if failed or worst_growth >= GROWTH_LIMIT_MB or late > either else 0


def late_cycle_lines(log: Path, start: int) -> list[str]:
    """Control's "late cycle" log lines written after byte ``start`` of its log."""
    if not log.exists():
        return []
    with open(log, "rb") as file:
        file.seek(start)
        text = file.read().decode(errors="replace")
    return [line for line in text.splitlines() if "late cycle" in line]


if __name__ == "__main__":
    sys.exit(main())
