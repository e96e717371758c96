"""Clocks: monotonic for real time, and a simulation clock the simulator drives.

Services never call ``time`` directly: they take a ``Clock``. With the simulation clock the
simulator can run faster than real time and every timeout scales with it.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """A source of time in seconds that can wait for a deadline or a stop request."""

    def now_s(self) -> float:
        """Seconds since an arbitrary start (monotonic: never steps backwards)."""
        ...

    def wait_until(self, deadline_s: float, stop: threading.Event) -> bool:
        """Block until ``now_s() >= deadline_s``; False if ``stop`` was set first."""
        ...


class MonotonicClock:
    """Real time from ``time.monotonic``."""

    def now_s(self) -> float:
        """Monotonic seconds."""
        return time.monotonic()

    def wait_until(self, deadline_s: float, stop: threading.Event) -> bool:
        """Sleep until the deadline or the stop request, whichever comes first."""
        remaining = deadline_s - time.monotonic()
        if remaining > 0.0:
            stop.wait(remaining)
        return not stop.is_set()


class SimulationClock:
    """Time set from outside (the simulator's clock topic, or a test), never by itself.

    ``advance_to`` moves it forward and wakes the waiters; a time that goes backwards is
    ignored, so the clock stays monotonic even when ticks arrive out of order.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s
        self._changed = threading.Condition()

    def now_s(self) -> float:
        """The simulation time (s)."""
        with self._changed:
            return self._now_s

    def advance_to(self, time_s: float) -> None:
        """Set the time to ``time_s`` (s) if it is later than now, and wake the waiters."""
        with self._changed:
            if time_s > self._now_s:
                self._now_s = time_s
                self._changed.notify_all()

    def wait_until(self, deadline_s: float, stop: threading.Event) -> bool:
        """Block until simulation time reaches ``deadline_s``; False if stopped first."""
        with self._changed:
            while self._now_s < deadline_s and not stop.is_set():
                # Wake now and then to notice a stop request; the clock may never move again.
                self._changed.wait(0.05)
        return not stop.is_set()
