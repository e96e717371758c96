"""``trajectory/generate`` over a real zenoh router: a winner replied and nothing published
(the query is pure), bad input refused with an error body, "none" verdicts replied (not
errors)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import msgspec
import pytest
import zenoh

from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import MotionIndices, TrajectoryResult
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import TrajectoryGenerator
from services.trajectory.service import GenerateHandler
from tests.conftest import wait_until
from tests.unit.trajectory_support import drive_indices, hybrid_indices, passage_world, river_world
from tests.vehicle_support import VEHICLE

VEHICLE_KEYS = topics.KEY_PREFIX.format(vehicle_id="car1")
MARKER_KEY = f"{VEHICLE_KEYS}/test/marker"
"""Not a stack key: the test's own end-of-stream marker."""


@pytest.fixture
def buses(router_endpoint: str) -> Iterator[tuple[Bus, Bus, list[str]]]:
    """The server's bus (the handler serving), the caller's bus, and the key of every
    sample the caller sees under ``landair/car1/``."""
    config = BusConfig(connect=(router_endpoint,))
    seen: list[str] = []
    with Bus.open(config, "car1", EventLogger("trajectory")) as server:
        handler = GenerateHandler(
            TrajectoryGenerator(TrajectorySettings(), VEHICLE),
            river_world(),
            10_000_000,
            EventLogger("trajectory"),
        )
        server.serve(topics.TRAJECTORY_GENERATE, handler)
        with Bus.open(config, "car1", EventLogger("client")) as caller:

            def on_sample(sample: zenoh.Sample) -> None:
                seen.append(str(sample.key_expr))

            subscriber = caller.session.declare_subscriber(f"{VEHICLE_KEYS}/**", on_sample)
            try:
                yield server, caller, seen
            finally:
                subscriber.undeclare()


def ask(client: Bus, indices: MotionIndices) -> TrajectoryResult:
    return client.request(topics.TRAJECTORY_GENERATE, indices, timeout_s=20.0)  # type: ignore[no-any-return]


def test_winner_is_replied_and_nothing_is_published(buses) -> None:  # type: ignore[no-untyped-def]
    server, client, seen = buses
    result = ask(client, hybrid_indices())
    assert result.verdict == "ok" and result.trajectory is not None
    # Samples of one session arrive in order: once the server's marker is in, anything the
    # handler had published would be in too.
    server.session.put(MARKER_KEY, b"end")
    wait_until(lambda: MARKER_KEY in seen, 5.0, "the server's marker")
    # (the router's heartbeat on router/status is the only other traffic)
    assert [key for key in seen if not key.endswith("/status")] == [MARKER_KEY]


def test_inline_world_replaces_the_map_and_none_is_a_reply(buses) -> None:  # type: ignore[no-untyped-def]
    _, client, _ = buses
    closed = msgspec.to_builtins(passage_world(15.0, 15.0))
    result = ask(client, drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), world=closed))
    assert result.verdict == "none"
    assert all(summary.reason for summary in result.candidates)


@pytest.mark.parametrize(
    ("indices", "code"),
    [
        (drive_indices((5.0, 15.0, 0.0), (95.0, 15.0, 0.0)), "bad_request"),
        (
            drive_indices(
                (5.0, 15.0, 0.0),
                (20.0, 15.0, 0.0),
                world={"name": "bad", "size_m": [10, 10, 10], "resolution_m": 3.0},
            ),
            "invalid_world",
        ),
    ],
)
def test_bad_input_is_refused_with_a_code(buses, indices: MotionIndices, code: str) -> None:  # type: ignore[no-untyped-def]
    _, client, _ = buses
    with pytest.raises(QueryFailed) as failure:
        ask(client, indices)
    assert failure.value.code == code


def test_a_600_million_cell_inline_world_is_refused_at_once(buses) -> None:  # type: ignore[no-untyped-def]
    _, client, _ = buses
    huge = {"name": "huge", "size_m": [2000.0, 2000.0, 150.0], "resolution_m": 1.0}
    started = time.monotonic()
    with pytest.raises(QueryFailed) as failure:
        ask(client, drive_indices((5.0, 15.0, 0.0), (20.0, 15.0, 0.0), world=huge))
    assert time.monotonic() - started < 1.0
    assert (failure.value.code, failure.value.detail) == (
        "world_too_large",
        "world 'huge' has 600000000 cells > budget 10000000 "
        "(size_m [2000.0, 2000.0, 150.0] / resolution_m 1.0 = 2000 x 2000 x 150 cells)",
    )
    # Still answering, on the map.
    assert ask(client, hybrid_indices()).verdict == "ok"
