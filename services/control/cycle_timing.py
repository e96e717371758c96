"""Control's own timing: which cycles came late, and where the time before them went.

A cycle is late when it starts more than ``late_periods`` periods after the one before (the
soak's deadline, issue 15). The gap between two starts is the previous cycle's work plus the
wait until the next start (the loop's sleep and heartbeat). For each late cycle this keeps
both, and for the work the time of each named part and the CPU time the loop's thread spent
on it (``time.thread_time``): work near its CPU time is computation; work far above it is
the thread not running (another thread holding the interpreter, or the machine giving the
core to another process). So a late cycle names its cause: ``slow_work`` (the previous
cycle's work alone was longer than a period) or ``late_wake`` (the work was short, the wake
came late).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class LateCycle:
    """One late cycle: the gap (ms) since the previous start, that cycle's work (ms, wall and
    its thread's CPU), its parts (ms, in order), the rest of the gap (ms), and the cause."""

    gap_ms: float
    work_ms: float
    work_cpu_ms: float
    parts_ms: dict[str, float]
    wait_ms: float
    cause: str


class CycleTiming:
    """Counts cycles, judges their gaps on the loop's clock, and times their work on the
    machine's clocks (wall ``now_wall_s``, the thread's CPU ``now_cpu_s``).

    Per cycle: ``begin(now_s)`` at its start (returns the ``LateCycle`` when it came late),
    ``mark(part)`` after each part, ``end()`` at its end."""

    def __init__(
        self,
        period_s: float,
        late_periods: float,
        now_wall_s: Callable[[], float] = time.perf_counter,
        now_cpu_s: Callable[[], float] = time.thread_time,
    ) -> None:
        self._late_gap_s = late_periods * period_s
        self._period_s = period_s
        self._now_wall_s = now_wall_s
        self._now_cpu_s = now_cpu_s
        self._previous_s: float | None = None
        self._work_started = (0.0, 0.0)
        self._part_started_s = 0.0
        self._parts_ms: dict[str, float] = {}
        self._last_work: tuple[float, float, dict[str, float]] | None = None
        self._last_work_end_s = 0.0
        self.counters = {
            "cycles": 0,
            "late_cycles": 0,
            "worst_gap_ms": 0,
            "late_cycles_slow_work": 0,
            "late_cycles_late_wake": 0,
        }
        """What the status reports: cycles run, late ones by cause, the longest gap (ms)."""

    def begin(self, now_s: float) -> tuple[float | None, LateCycle | None]:
        """Start a cycle at ``now_s`` (s, the loop's clock): the gap (s) since the previous
        start (None for the first) and, when the cycle came late, what took the time."""
        wall_s, cpu_s = self._now_wall_s(), self._now_cpu_s()
        gap_s = None if self._previous_s is None else now_s - self._previous_s
        self._previous_s = now_s
        self.counters["cycles"] += 1
        late: LateCycle | None = None
        if gap_s is not None:
            self.counters["worst_gap_ms"] = max(
                self.counters["worst_gap_ms"], round(1000.0 * gap_s)
            )
            if gap_s > self._late_gap_s:
                late = self._judge(gap_s, wall_s)
        self._work_started = (wall_s, cpu_s)
        self._part_started_s = wall_s
        self._parts_ms = {}
        return gap_s, late

    def mark(self, part: str) -> None:
        """The part of the cycle named ``part`` ends now."""
        wall_s = self._now_wall_s()
        self._parts_ms[part] = 1000.0 * (wall_s - self._part_started_s)
        self._part_started_s = wall_s

    def end(self) -> None:
        """The cycle's work ends now (what came after the last ``mark`` is its part "rest")."""
        wall_s, cpu_s = self._now_wall_s(), self._now_cpu_s()
        self._parts_ms["rest"] = 1000.0 * (wall_s - self._part_started_s)
        started_wall_s, started_cpu_s = self._work_started
        self._last_work = (
            1000.0 * (wall_s - started_wall_s),
            1000.0 * (cpu_s - started_cpu_s),
            self._parts_ms,
        )
        self._last_work_end_s = wall_s

    def _judge(self, gap_s: float, wall_s: float) -> LateCycle:
        self.counters["late_cycles"] += 1
        work_ms, work_cpu_ms, parts_ms = self._last_work or (0.0, 0.0, {})
        wait_ms = 1000.0 * (wall_s - self._last_work_end_s) if self._last_work else 0.0
        cause = "slow_work" if work_ms > 1000.0 * self._period_s else "late_wake"
        self.counters[f"late_cycles_{cause}"] += 1
        return LateCycle(
            gap_ms=1000.0 * gap_s,
            work_ms=work_ms,
            work_cpu_ms=work_cpu_ms,
            parts_ms=dict(parts_ms),
            wait_ms=wait_ms,
            cause=cause,
        )
