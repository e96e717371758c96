"""``decision/plan`` over a real zenoh router: same plan as the CLI, every bad input refused."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from landair.commands import plan as plan_command
from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import PlanRequest, PlanResult
from schemas.world import decode_world
from services.decision.config import DecisionConfig
from services.decision.service import PlanHandler
from tests.vehicle_support import VEHICLE

ROOT = Path(__file__).resolve().parents[2]
RIVER = ROOT / "worlds" / "river.json"


@pytest.fixture(scope="module")
def handler() -> PlanHandler:
    return PlanHandler(decode_world(RIVER.read_bytes()), DecisionConfig(), VEHICLE, 10_000_000)


@pytest.fixture
def client(router_endpoint: str, handler: PlanHandler) -> Iterator[Bus]:
    config = BusConfig(connect=(router_endpoint,))
    with Bus.open(config, "car1", EventLogger("decision")) as server:
        server.serve(topics.DECISION_PLAN, handler)
        with Bus.open(config, "car1", EventLogger("client")) as caller:
            yield caller


def ask(client: Bus, request: PlanRequest) -> PlanResult:
    return client.request(topics.DECISION_PLAN, request, timeout_s=20.0)  # type: ignore[no-any-return]


def test_query_and_cli_give_the_same_plan(client: Bus, capsys: pytest.CaptureFixture[str]) -> None:
    request = PlanRequest(start_m=(20.0, 60.0, 0.0), goal_m=(185.0, 40.0, 0.0))
    from_query = ask(client, request)
    parser = argparse.ArgumentParser()
    plan_command.register(parser.add_subparsers(dest="command"))
    arguments = parser.parse_args(
        ["plan", "--world", str(RIVER), "--start", "20,60,0", "--goal", "185,40,0", "--json"]
    )
    assert arguments.handler(arguments) == 0
    from_cli = msgspec.json.decode(capsys.readouterr().out, type=PlanResult)
    assert from_query.segments == from_cli.segments
    assert from_query.landing_points_m == from_cli.landing_points_m
    assert from_query.landing_points_m[0][0] > 115.0


def test_inline_world_is_planned_instead_of_the_map(client: Bus) -> None:
    world = msgspec.json.decode((ROOT / "worlds" / "walls.json").read_bytes())
    request = PlanRequest(start_m=(20.0, 100.0, 0.0), goal_m=(180.0, 100.0, 0.0), world=world)
    result = ask(client, request)
    assert result.status == "ok"
    assert result.segments[-1].points_m[-1] == (180.5, 100.5, 0.0)


@pytest.mark.parametrize(
    ("request_fields", "code"),
    [
        ({"start_m": (-5.0, 10.0, 0.0), "goal_m": (20.0, 10.0, 0.0)}, "outside_map"),
        ({"start_m": (40.0, 30.0, 0.0), "goal_m": (20.0, 10.0, 0.0)}, "in_obstacle"),
        ({"start_m": (20.0, 10.0, 0.0), "goal_m": (180.0, 110.0, 5.0)}, "in_no_fly"),
        ({"start_m": (100.0, 10.0, 0.0), "goal_m": (20.0, 10.0, 0.0)}, "not_drivable"),
        (
            {
                "start_m": (20.0, 10.0, 0.0),
                "goal_m": (20.0, 30.0, 0.0),
                "parameters": {"search.max_altitude_m": "high"},
            },
            "bad_parameters",
        ),
        (
            {
                "start_m": (20.0, 10.0, 0.0),
                "goal_m": (20.0, 30.0, 0.0),
                "world": {"name": "bad", "size_m": [10, 10, 10], "resolution_m": 3.0},
            },
            "invalid_world",
        ),
        (
            {
                "start_m": (2.0, 2.0, 0.0),
                "goal_m": (15.0, 15.0, 0.0),
                "world": {
                    "name": "courtyard",
                    "size_m": [20, 20, 5],
                    "resolution_m": 1.0,
                    "obstacles": [
                        {"type": "box", "min_m": [10, 10, 0], "max_m": [20, 11, 5]},
                        {"type": "box", "min_m": [10, 10, 0], "max_m": [11, 20, 5]},
                    ],
                },
            },
            "unreachable",
        ),
    ],
)
def test_each_bad_input_gets_its_error_code(
    client: Bus, request_fields: dict[str, object], code: str
) -> None:
    with pytest.raises(QueryFailed) as caught:
        ask(client, PlanRequest(**request_fields))  # type: ignore[arg-type]
    assert caught.value.code == code
    assert caught.value.detail


def test_malformed_request_is_refused(client: Bus) -> None:
    replies = client.session.get(
        topics.DECISION_PLAN.key("car1"), payload=b'{"start_m": [1, 2]}', timeout=10.0
    )
    reply = next(iter(replies))
    assert reply.err is not None
    body = msgspec.json.decode(reply.err.payload.to_bytes())
    assert body["error"] == "bad_request"
