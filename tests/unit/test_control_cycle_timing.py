"""Control's late cycles name where the time before them went."""

from __future__ import annotations

import pytest

from services.control.cycle_timing import CycleTiming


class Clocks:
    """The machine's wall clock and the loop thread's CPU clock, moved by hand (s)."""

    def __init__(self) -> None:
        self.wall_s = 100.0
        self.cpu_s = 5.0

    def run(self, wall_s: float, cpu_s: float) -> None:
        self.wall_s += wall_s
        self.cpu_s += cpu_s


def test_a_late_cycle_after_slow_work_names_its_parts_and_its_cpu_time() -> None:
    clocks = Clocks()
    timing = CycleTiming(0.02, 2.0, lambda: clocks.wall_s, lambda: clocks.cpu_s)
    assert timing.begin(0.0) == (None, None)
    clocks.run(0.002, 0.002)
    timing.mark("inputs")
    # The execution part takes 33 ms of wall time, 3 ms of it on the loop's thread: the
    # thread did not run for 30 ms (another thread held the interpreter).
    clocks.run(0.033, 0.003)
    timing.mark("execution")
    clocks.run(0.001, 0.001)
    timing.end()
    clocks.run(0.009, 0.0)
    gap_s, late = timing.begin(0.045)
    assert gap_s == pytest.approx(0.045)
    assert late is not None
    assert late.cause == "slow_work"
    assert late.gap_ms == pytest.approx(45.0)
    assert late.work_ms == pytest.approx(36.0)
    assert late.work_cpu_ms == pytest.approx(6.0)
    assert late.wait_ms == pytest.approx(9.0)
    assert list(late.parts_ms) == ["inputs", "execution", "rest"]
    assert late.parts_ms["execution"] == pytest.approx(33.0)
    assert timing.counters == {
        "cycles": 2,
        "late_cycles": 1,
        "worst_gap_ms": 45,
        "late_cycles_slow_work": 1,
        "late_cycles_late_wake": 0,
    }


def test_short_work_and_a_late_wake_is_a_late_wake_and_on_time_is_nothing() -> None:
    clocks = Clocks()
    timing = CycleTiming(0.02, 2.0, lambda: clocks.wall_s, lambda: clocks.cpu_s)
    timing.begin(0.0)
    clocks.run(0.004, 0.004)
    timing.end()
    clocks.run(0.036, 0.0)
    assert timing.begin(0.039)[1] is None  # 39 ms: under two periods
    clocks.run(0.004, 0.004)
    timing.end()
    clocks.run(0.050, 0.0)
    _, late = timing.begin(0.093)
    assert late is not None and late.cause == "late_wake"
    assert late.work_ms == pytest.approx(4.0) and late.wait_ms == pytest.approx(50.0)
    assert timing.counters["late_cycles_late_wake"] == 1
    assert timing.counters["worst_gap_ms"] == 54
