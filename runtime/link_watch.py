"""Whether a client session's link to its router can carry an event right now.

Two situations lose a put that zenoh accepts without an error:

- The process was frozen (SIGSTOP, a long stall) for most of the session's lease. The router
  expired the session meanwhile; on resuming, the first puts go down the dead link before
  zenoh notices it and reconnects (within milliseconds, as it reads the closed socket).
  Measured here with a 3 s SIGSTOP and a 2 s lease: exactly the first put after the resume
  was lost, every time.
- No router is connected (it was killed and not yet restarted): the put has nowhere to go.

``LinkWatch.wait_until_usable`` is called by the bus's event thread before each event put.
It sees a freeze as a gap of at least ``freeze_fraction`` of the lease between the ticks of
its own thread (or since the last tick, checked at the call: whichever thread runs first
after the resume sees it). After a freeze it waits for zenoh's reconnection (a transport
"put" event later than the freeze's start) and ``settle_s`` more, so that the router's
declarations have come back, or ``reconnect_wait_s`` at most (a shorter freeze leaves the link
alive, and nothing reconnects). Without a router it waits up to ``router_wait_s``, for the
supervisor to restart it. It gives up after those times (the caller counts and logs it):
events are held, never forever, so that the outbox cannot fill and block a control loop.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import zenoh

Verdict = Literal["usable", "no_router", "not_reconnected"]


class LinkWatch:
    """Watches ``session``'s link for freezes and reconnections; ``close`` ends its thread.

    ``lease_s`` (s) is the session's lease. ``clock`` is monotonic seconds (a parameter for
    tests).
    """

    freeze_fraction = 0.5
    settle_s = 0.05
    reconnect_wait_s = 0.5
    router_wait_s = 5.0

    def __init__(
        self,
        session: zenoh.Session,
        lease_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._session = session
        self._clock = clock
        self._freeze_gap_s = self.freeze_fraction * lease_s
        self._lock = threading.Lock()
        self._last_tick_s = clock()
        self._frozen_since_s: float | None = None
        self._reconnected_s = -math.inf
        self._stop = threading.Event()
        self._listener: Any = session.info.declare_transport_events_listener(self._on_transport)
        self._thread = threading.Thread(
            target=self._tick_until_closed, name="bus-link", daemon=True
        )
        self._thread.start()

    def _tick(self) -> None:
        with self._lock:
            now_s = self._clock()
            if now_s - self._last_tick_s >= self._freeze_gap_s:
                self._frozen_since_s = self._last_tick_s
            self._last_tick_s = now_s

    def _tick_until_closed(self) -> None:
        # Ten ticks per freeze gap: a stall shorter than that is never taken for a freeze.
        while not self._stop.wait(self._freeze_gap_s / 10.0):
            self._tick()

    def _on_transport(self, event: Any) -> None:
        if event.kind == zenoh.SampleKind.PUT:
            with self._lock:
                self._reconnected_s = self._clock()

    def _has_router(self) -> bool:
        return bool(list(self._session.info.routers_zid()))

    def _state(self) -> Verdict | None:
        """None when an event may go now; otherwise what it waits for."""
        with self._lock:
            now_s = self._clock()
            frozen_since = self._frozen_since_s
            if frozen_since is not None:
                if self._reconnected_s <= frozen_since:
                    return "not_reconnected"
                if now_s - self._reconnected_s < self.settle_s:
                    return "not_reconnected"
        if not self._has_router():
            return "no_router"
        return None

    def wait_until_usable(self) -> Verdict:
        """Wait until an event put would reach the router; "usable", or what it gave up on."""
        self._tick()
        started_s = self._clock()
        while True:
            waiting_for = self._state()
            if waiting_for is None:
                self._forget_freeze()
                return "usable"
            limit_s = (
                self.reconnect_wait_s if waiting_for == "not_reconnected" else self.router_wait_s
            )
            if self._clock() - started_s >= limit_s or self._stop.is_set():
                self._forget_freeze()
                return waiting_for
            time.sleep(0.01)

    def _forget_freeze(self) -> None:
        with self._lock:
            self._frozen_since_s = None

    def close(self) -> None:
        """End the tick thread and the transport listener (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        try:
            self._listener.undeclare()
        except Exception:  # the session is gone already
            pass
