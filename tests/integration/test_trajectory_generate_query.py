"""``trajectory/generate`` over a real zenoh router: a winner replied and published, bad input
refused with an error body, "none" verdicts replied (not errors)."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import msgspec
import pytest

from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import MotionIndices, Trajectory, TrajectoryResult
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import TrajectoryGenerator
from services.trajectory.service import GenerateHandler
from tests.unit.trajectory_support import drive_indices, hybrid_indices, passage_world, river_world
from tests.vehicle_support import VEHICLE


@pytest.fixture
def buses(router_endpoint: str) -> Iterator[tuple[Bus, list[Trajectory], threading.Event]]:
    config = BusConfig(connect=(router_endpoint,))
    received: list[Trajectory] = []
    arrived = threading.Event()
    with Bus.open(config, "car1", EventLogger("trajectory")) as server:
        chosen = server.publisher(topics.TRAJECTORY_CHOSEN)
        handler = GenerateHandler(
            TrajectoryGenerator(TrajectorySettings(), VEHICLE), river_world(), chosen.put
        )
        server.serve(topics.TRAJECTORY_GENERATE, handler)
        with Bus.open(config, "car1", EventLogger("client")) as caller:

            def on_trajectory(trajectory: Trajectory) -> None:
                received.append(trajectory)
                arrived.set()

            caller.subscribe(topics.TRAJECTORY_CHOSEN, on_trajectory)
            yield caller, received, arrived


def ask(client: Bus, indices: MotionIndices) -> TrajectoryResult:
    return client.request(topics.TRAJECTORY_GENERATE, indices, timeout_s=20.0)  # type: ignore[no-any-return]


def test_winner_is_replied_and_published(buses) -> None:  # type: ignore[no-untyped-def]
    client, received, arrived = buses
    result = ask(client, hybrid_indices())
    assert result.verdict == "ok"
    assert arrived.wait(5.0)
    assert received[0] == result.trajectory


def test_inline_world_replaces_the_map_and_none_is_a_reply(buses) -> None:  # type: ignore[no-untyped-def]
    client, _, _ = buses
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
    client, _, _ = buses
    with pytest.raises(QueryFailed) as failure:
        ask(client, indices)
    assert failure.value.code == code
