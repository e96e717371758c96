"""The simulation clock moves only when driven and wakes its waiters."""

from __future__ import annotations

import threading

from runtime.clock import MonotonicClock, SimulationClock


def test_simulation_clock_is_monotonic_and_driven_from_outside() -> None:
    clock = SimulationClock(start_s=5.0)
    clock.advance_to(7.0)
    clock.advance_to(6.0)
    assert clock.now_s() == 7.0


def test_wait_until_returns_when_time_reaches_the_deadline() -> None:
    clock = SimulationClock()
    stop = threading.Event()
    woke = threading.Event()

    def waiter() -> None:
        if clock.wait_until(10.0, stop):
            woke.set()

    thread = threading.Thread(target=waiter)
    thread.start()
    clock.advance_to(9.0)
    assert not woke.wait(0.1)
    clock.advance_to(10.0)
    assert woke.wait(2.0)
    thread.join(2.0)


def test_wait_until_returns_false_when_stopped() -> None:
    stop = threading.Event()
    stop.set()
    assert SimulationClock().wait_until(1.0, stop) is False
    assert MonotonicClock().wait_until(MonotonicClock().now_s() + 10.0, stop) is False
