"""A bus client that publishes numbered events until it is killed (for the freeze test).

``python -m tests.integration.event_publisher ENDPOINT LEASE_S``: a ``TaskCommand`` on
``decision/task`` every 50 ms, its reason "event N" with N from 1.
"""

from __future__ import annotations

import sys
import time

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import TaskCommand


def main(endpoint: str, lease_s: float) -> None:
    """Publish until killed."""
    config = BusConfig(connect=(endpoint,), lease_s=lease_s)
    with Bus.open(config, "car1", EventLogger("event-publisher")) as bus:
        publisher = bus.publisher(topics.DECISION_TASK)
        number = 0
        while True:
            number += 1
            publisher.put(TaskCommand(action="replan", reason=f"event {number}", stamp_s=1.0))
            time.sleep(0.05)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
