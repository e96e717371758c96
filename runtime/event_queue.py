"""The bus's outbox for event topics: published in order from its own thread, never dropped.

Event topics (a trajectory, a task or mode command, a flight command) are published with
zenoh congestion control BLOCK, so a zenoh ``put`` can wait while a link or a subscriber in
the same session does not take the sample (up to zenoh's ``wait_before_close``, 5 s, before
it closes the link). A control loop must not wait with it: ``EventQueue.submit`` only appends
to a bounded queue, and one thread owned by the bus does the zenoh puts, in submission
order across all event topics of the bus.

When the queue is full the caller waits for room: events are never dropped, and blocking is
the last resort, reached only after ``capacity`` events are already waiting (seconds of
events at any rate a loop publishes them). Filling is an alarm: an error log line, the
``event_queue_full`` counter, and a fault in ``faults()`` (the service status) until the
queue has drained empty.

Counters (through the bus's ``count``/``record_highest``): ``events_queued``,
``events_published``, ``event_publish_errors`` (zenoh refused the put; logged),
``event_queue_depth_max`` (the highest depth, counting the event being sent),
``event_queue_full`` (submissions that found the queue full and waited),
``events_unpublished`` (still waiting when the bus closed after its flush time) and
``events_sent_unsure`` (sent although ``link_ready`` gave up waiting for the link: it may be
lost).

``link_ready`` (``runtime.link_watch.LinkWatch.wait_until_usable``) runs before each put and
holds the event while the session's link is known to be down (after a freeze, or without a
router), for a bounded time.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

from runtime.logging import EventLogger

Send = Callable[[bytes], None]
"""One topic's zenoh put of an encoded payload."""


class EventQueue:
    """A bounded FIFO of encoded events and the thread that publishes them; ``close`` ends it."""

    def __init__(
        self,
        capacity: int,
        log: EventLogger,
        count: Callable[[str, int], None],
        record_highest: Callable[[str, int], None],
        link_ready: Callable[[], str] | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"event queue capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self._log = log
        self._count = count
        self._record_highest = record_highest
        self._link_ready = link_ready
        self._waiting: deque[tuple[str, Send, bytes]] = deque()
        self._sending = 0
        self._condition = threading.Condition()
        self._is_closing = False
        self._is_congested = False
        for name in (
            "events_queued",
            "events_published",
            "event_publish_errors",
            "event_queue_full",
            "events_unpublished",
            "events_sent_unsure",
        ):
            count(name, 0)
        record_highest("event_queue_depth_max", 0)
        # Daemon: a put that zenoh never returns from must not keep the process alive.
        self._thread = threading.Thread(target=self._publish_all, name="bus-events", daemon=True)
        self._thread.start()

    @property
    def depth(self) -> int:
        """Events waiting, counting the one being published."""
        with self._condition:
            return len(self._waiting) + self._sending

    def faults(self) -> list[str]:
        """The alarm for the service status: present from a fill until the queue is empty."""
        with self._condition:
            if not self._is_congested:
                return []
            depth = len(self._waiting) + self._sending
        return [f"event queue filled ({self.capacity}): {depth} events waiting to be published"]

    def submit(self, key: str, send: Send, payload: bytes) -> None:
        """Queue ``payload`` for ``send``; waits only while the queue is full.

        Raises ``RuntimeError`` when the bus is closed (or closes while waiting for room).
        """
        with self._condition:
            self._check_open(key)
            # The publishing thread itself (a same-session subscriber callback that publishes)
            # must never wait for room only it can make.
            if self._is_full() and threading.current_thread() is not self._thread:
                self._count("event_queue_full", 1)
                if not self._is_congested:
                    self._is_congested = True
                    self._log.error(
                        "event queue full: publishing waits for room",
                        key=key,
                        capacity=self.capacity,
                    )
                while self._is_full() and not self._is_closing:
                    self._condition.wait()
                self._check_open(key)
            self._waiting.append((key, send, payload))
            self._count("events_queued", 1)
            self._record_highest("event_queue_depth_max", len(self._waiting) + self._sending)
            self._condition.notify_all()

    def close(self, flush_timeout_s: float) -> int:
        """Refuse new events, publish the waiting ones for up to ``flush_timeout_s``, abandon
        the rest (logged and counted); return how many were abandoned.

        The thread ends after its current put; ``join`` waits for it (after the session is
        closed, which ends a put zenoh is still blocking).
        """
        deadline = time.monotonic() + flush_timeout_s
        with self._condition:
            self._is_closing = True
            self._condition.notify_all()
            while self._waiting or self._sending:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    break
                self._condition.wait(remaining)
            # The event being sent, if any, ends as published or as a publish error.
            abandoned = len(self._waiting)
            self._waiting.clear()
            self._condition.notify_all()
        if abandoned:
            self._count("events_unpublished", abandoned)
            self._log.error(
                "bus closed with events not published", events=abandoned, waited_s=flush_timeout_s
            )
        return abandoned

    def join(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the thread to end; True if it has."""
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _is_full(self) -> bool:
        return len(self._waiting) + self._sending >= self.capacity

    def _check_open(self, key: str) -> None:
        if self._is_closing:
            raise RuntimeError(f"{key}: the bus is closed, the event was not published")

    def _publish_all(self) -> None:
        while True:
            with self._condition:
                while not self._waiting and not self._is_closing:
                    self._condition.wait()
                if not self._waiting:
                    return
                key, send, payload = self._waiting.popleft()
                self._sending = 1
            if self._link_ready is not None:
                verdict = self._link_ready()
                if verdict != "usable":
                    self._count("events_sent_unsure", 1)
                    self._log.warning("event sent on a doubtful link", key=key, link=verdict)
            try:
                send(payload)
            except Exception:
                self._count("event_publish_errors", 1)
                self._log.error("event publish failed", key=key, exc_info=True)
            else:
                self._count("events_published", 1)
            with self._condition:
                self._sending = 0
                if not self._waiting and self._is_congested:
                    self._is_congested = False
                    self._log.info("event queue drained", capacity=self.capacity)
                self._condition.notify_all()
