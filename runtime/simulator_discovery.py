"""Where the simulator's vehicle interfaces are: its ``SIM_REPORT`` on the bus.

In the sim profile the pty paths and the autopilot's port are chosen at start-up, so a bridge
or the RC gateway configured with ``from_simulator = true`` waits for one report and uses what
it says.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from runtime.service import ServiceContext
from schemas import topics
from schemas.vehicle import SimulatorReport


def wait_for_simulator(context: ServiceContext[Any], timeout_s: float) -> SimulatorReport | None:
    """The first simulator report within ``timeout_s`` (s), or None (stopped or timed out)."""
    if not context.config.is_simulation:
        context.log.error("from_simulator needs is_simulation=true (the report is sim-only)")
        return None
    received: list[SimulatorReport] = []
    arrived = threading.Event()

    def on_report(report: SimulatorReport) -> None:
        if not received:  # the subscription stays: later reports (1 Hz) are not kept
            received.append(report)
        arrived.set()

    context.bus.subscribe(topics.SIM_REPORT, on_report)
    context.log.info("waiting for the simulator's report", timeout_s=timeout_s)
    deadline = time.monotonic() + timeout_s
    while not arrived.is_set() and not context.stop_event.is_set():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        arrived.wait(min(0.2, remaining))
    return received[0] if received else None
