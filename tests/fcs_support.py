"""The FCS bridge ticking on its own thread as the FCS service ticks it, for the tests that
drive a bridge against the simulated autopilot without the bus."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from services.bridges.fcs_bridge import FcsBridge

TICK_S = 0.05
"""The bridge's tick period in these tests (s)."""


@contextmanager
def ticking(bridge: FcsBridge) -> Iterator[threading.Event]:
    """Start ``bridge`` and tick it every ``TICK_S`` on a thread until the block ends (or the
    yielded event is set); then stop the thread and close the bridge."""
    bridge.start()
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            bridge.tick(time.monotonic())
            stop.wait(TICK_S)

    thread = threading.Thread(target=tick, name="fcs-bridge-tick", daemon=True)
    thread.start()
    try:
        yield stop
    finally:
        stop.set()
        thread.join(timeout=2.0)
        bridge.close()
