"""The live grid's reader (``runtime.live_grid.GridFollower``): the full grid retried until
perception answers, updates in version order, a gap or a malformed update answered by a new
full grid (a stand-in bus: no sockets)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import msgspec

from landlib.live_map import LiveMap
from runtime.bus import QueryFailed
from runtime.live_grid import GridFollower
from runtime.logging import EventLogger
from schemas import topics
from schemas.occupancy import GridUpdate
from services.perception.occupancy import OccupancyMapper
from tests.conftest import wait_until
from tests.unit.test_perception_occupancy import SETTINGS, WORLD, pose, ranges


class Perception:
    """Perception's side: a mapper, its full grid by request (refused ``refusals`` times
    first, as before perception is up), and the updates it publishes."""

    def __init__(self, refusals: int) -> None:
        self.mapper = OccupancyMapper(WORLD, SETTINGS, "grid-1")
        self.refusals = refusals
        self.requests = 0
        self.lock = threading.Lock()
        self.deliver: Callable[[GridUpdate], None] | None = None

    # The two Bus methods the follower uses.
    def subscribe(self, topic: topics.Topic, callback: Callable[[Any], None]) -> None:
        assert topic is topics.PERCEPTION_GRID_UPDATE
        self.deliver = callback

    def request(self, query: topics.Query, message: Any, timeout_s: float) -> Any:
        assert query is topics.PERCEPTION_GRID and message.requester == "test"
        with self.lock:
            self.requests += 1
            if self.requests <= self.refusals:
                raise QueryFailed("timeout", "no reply")
            return self.mapper.full_grid(0.0)

    def sense(self, distance_m: float) -> GridUpdate:
        """Two echoes at ``distance_m`` ahead of (1.5, 2.5): the update they make."""
        with self.lock:
            for _ in range(2):
                self.mapper.on_ultrasonic(ranges(distance_m), pose(1.5, 2.5))
            update = self.mapper.take_update(0.0)
        assert update is not None
        return update


def follow(perception: Perception) -> tuple[GridFollower, list[tuple[int, bool]]]:
    changes: list[tuple[int, bool]] = []

    def on_change(live: LiveMap, region: tuple[slice, slice, slice] | None) -> None:
        changes.append((live.version, region is None))

    follower = GridFollower(perception, EventLogger("test", "error"), on_change,  # type: ignore[arg-type]
                            "test", retry_s=0.01, query_timeout_s=0.1)
    return follower, changes


def test_it_retries_until_perception_answers_then_follows_the_updates() -> None:
    perception = Perception(refusals=3)
    follower, changes = follow(perception)
    try:
        assert perception.deliver is not None
        early = perception.sense(1.0)  # before the full grid: kept, then skipped (in it)
        perception.deliver(early)
        wait_until(lambda: follower.version == 1, 5.0, "the full grid after three refusals")
        assert perception.requests == 4
        perception.deliver(perception.sense(2.0))
        perception.deliver(perception.sense(3.0))
        assert follower.version == 3
        assert changes == [(1, True), (2, False), (3, False)]
    finally:
        follower.close()


def test_a_gap_or_a_malformed_update_fetches_the_full_grid_again() -> None:
    perception = Perception(refusals=0)
    follower, changes = follow(perception)
    try:
        wait_until(lambda: follower.version == 0, 5.0, "the full grid")
        assert perception.deliver is not None
        perception.sense(1.0)  # version 1 lost on the way
        perception.deliver(perception.sense(2.0))
        wait_until(lambda: follower.counters["grid_gaps"] == 1 and follower.version == 2, 5.0,
                   "the full grid after the gap")
        bad = msgspec.structs.replace(
            perception.sense(3.0),
            region=msgspec.structs.replace(perception.sense(4.0).region, first_cell=(9, 5, 2),
                                           cell_counts=(5, 5, 5)),
        )
        perception.deliver(bad)
        wait_until(lambda: follower.counters["grid_errors"] == 1 and follower.version == 4, 5.0,
                   "the full grid after the malformed update")
        assert follower.counters["grid_queries"] == 3
        assert [full for _, full in changes] == [True, True, True]
    finally:
        follower.close()


def test_its_version_answers_while_a_slow_change_is_being_taken() -> None:
    """The owner's loop reads ``version`` every cycle while ``on_change`` may be rebuilding a
    planner for seconds (decision, on a city's grid): the read does not wait for it, and the
    version counts once the change is taken."""
    perception = Perception(refusals=0)
    entered, release = threading.Event(), threading.Event()

    def slow_change(live: LiveMap, region: tuple[slice, slice, slice] | None) -> None:
        entered.set()
        release.wait(5.0)

    follower = GridFollower(perception, EventLogger("test", "error"), slow_change,  # type: ignore[arg-type]
                            "test", retry_s=0.01, query_timeout_s=0.1)
    try:
        assert entered.wait(5.0)
        answers: list[int | None] = []
        reader = threading.Thread(target=lambda: answers.append(follower.version))
        reader.start()
        reader.join(1.0)
        assert answers == [None], "the read waited for the change"
        release.set()
        wait_until(lambda: follower.version == 0, 5.0, "the full grid taken")
    finally:
        release.set()
        follower.close()
