"""Follow perception's live grid from another service (decision, trajectory).

``GridFollower`` asks ``perception/grid`` for the full grid, retrying every ``retry_s`` until
perception answers, then applies the ``perception/grid_update`` messages in version order:
updates that arrive before the full grid wait (up to ``MAX_PENDING``), those it already has
are skipped, and a gap (a version missed) or a malformed update makes it ask for the full
grid again. After every change it calls ``on_change(live_map, region)`` with the region that
changed (None: a full grid replaced the map) on the thread that applied it (the follower's own
for full grids, zenoh's for updates); the callback must not keep ``live_map`` beyond the call
without copying what it needs.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from landlib.live_map import GridMessageError, LiveMap, VersionGap
from runtime.bus import Bus, QueryFailed
from runtime.logging import EventLogger
from schemas import topics
from schemas.occupancy import GridRequest, GridUpdate

MAX_PENDING = 100
"""Most updates kept while the full grid is awaited; past it the oldest are dropped (the
full grid that follows covers them)."""

OnChange = Callable[[LiveMap, tuple[slice, slice, slice] | None], None]


class GridFollower:
    """Keeps a ``LiveMap`` in step with perception's (module docstring)."""

    def __init__(
        self,
        bus: Bus,
        log: EventLogger,
        on_change: OnChange,
        requester: str,
        retry_s: float = 0.5,
        query_timeout_s: float = 2.0,
    ) -> None:
        self._bus = bus
        self._requester = requester
        self._log = log
        self._on_change = on_change
        self._retry_s = retry_s
        self._query_timeout_s = query_timeout_s
        self._lock = threading.Lock()
        self._map: LiveMap | None = None
        self._version: int | None = None
        """The version of ``_map`` once ``on_change`` has been called with it."""
        self._pending: list[GridUpdate] = []
        self._wanted = threading.Event()
        self._wanted.set()
        self._stop = threading.Event()
        self.counters = {"grid_queries": 0, "grid_updates": 0, "grid_gaps": 0, "grid_errors": 0}
        bus.subscribe(topics.PERCEPTION_GRID_UPDATE, self._on_update)
        self._thread = threading.Thread(target=self._run, name="grid-follower", daemon=True)
        self._thread.start()

    @property
    def version(self) -> int | None:
        """The version held (None before the first full grid). Read without the lock: the
        owner's loop asks it every cycle, and the lock is held while ``on_change`` runs,
        which for a city's grid takes seconds on a loaded machine (decision rebuilds its
        planner): waiting for it stopped decision's heartbeat and the supervisor killed it."""
        return self._version

    def _run(self) -> None:
        """Fetch the full grid whenever it is wanted, retrying until perception answers."""
        while not self._stop.is_set():
            self._wanted.wait(self._retry_s)
            if self._stop.is_set() or not self._wanted.is_set():
                continue
            self.counters["grid_queries"] += 1
            try:
                grid = self._bus.request(topics.PERCEPTION_GRID,
                                         GridRequest(requester=self._requester),
                                         self._query_timeout_s)
                live_map = LiveMap.from_message(grid)
            except (QueryFailed, GridMessageError) as error:
                if self.counters["grid_queries"] == 1:  # the first time only: it retries
                    self._log.info("waiting for perception's grid", detail=str(error)[:300])
                self._stop.wait(self._retry_s)
                continue
            with self._lock:
                self._wanted.clear()
                self._map = live_map
                self._on_change(live_map, None)
                pending, self._pending = self._pending, []
                self._version = live_map.version
                for update in sorted(pending, key=lambda item: item.version):
                    if not self._apply(update):
                        break
            self._log.info("live grid", world=live_map.world.name, version=live_map.version)

    def _on_update(self, update: GridUpdate) -> None:
        with self._lock:
            if self._map is None or self._wanted.is_set():
                self._pending = [*self._pending, update][-MAX_PENDING:]
                return
            self._apply(update)

    def _apply(self, update: GridUpdate) -> bool:
        """Apply ``update`` (the lock held); False when the full grid is wanted again."""
        assert self._map is not None
        try:
            region = self._map.apply(update)
        except VersionGap as gap:
            self.counters["grid_gaps"] += 1
            self._log.warning("grid update gap: asking for the full grid", detail=str(gap))
            self._want_full()
            return False
        except GridMessageError as error:
            self.counters["grid_errors"] += 1
            self._log.warning("malformed grid update: asking for the full grid",
                              version=update.version, detail=str(error)[:300])
            self._want_full()
            return False
        if region is not None:
            self.counters["grid_updates"] += 1
            self._on_change(self._map, region)
        self._version = self._map.version
        return True

    def _want_full(self) -> None:
        self._pending = []
        self._wanted.set()

    def close(self) -> None:
        """Stop the fetching thread."""
        self._stop.set()
        self._wanted.set()
        self._thread.join(timeout=self._query_timeout_s + 1.0)
