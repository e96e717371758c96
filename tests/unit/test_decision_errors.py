"""Bad plan queries: each gets its own error code and a detail a person understands."""

from __future__ import annotations

import msgspec
import pytest

from schemas.planning import PlanRequest
from schemas.world import Box, World
from services.decision.config import DecisionConfig
from services.decision.planner import PlanError, decode_request, plan
from tests.vehicle_support import VEHICLE

WORLD = World(
    name="errors",
    size_m=(40.0, 20.0, 10.0),
    resolution_m=1.0,
    obstacles=[
        Box(min_m=(10.0, 5.0, 0.0), max_m=(12.0, 8.0, 5.0)),
        # A closed room up to the top: its inside is unreachable.
        Box(min_m=(30.0, 10.0, 0.0), max_m=(38.0, 11.0, 10.0)),
        Box(min_m=(30.0, 17.0, 0.0), max_m=(38.0, 18.0, 10.0)),
        Box(min_m=(30.0, 10.0, 0.0), max_m=(31.0, 18.0, 10.0)),
        Box(min_m=(37.0, 10.0, 0.0), max_m=(38.0, 18.0, 10.0)),
    ],
    no_drive=[Box(min_m=(20.0, 0.0, 0.0), max_m=(24.0, 20.0, 0.0))],
    no_fly=[Box(min_m=(0.0, 15.0, 0.0), max_m=(6.0, 20.0, 10.0))],
)
DOCUMENT = msgspec.to_builtins(WORLD)


def code_of(
    start: tuple[float, float, float], goal: tuple[float, float, float], **extra: object
) -> PlanError:
    request = PlanRequest(start_m=start, goal_m=goal, world=DOCUMENT, **extra)  # type: ignore[arg-type]
    with pytest.raises(PlanError) as caught:
        plan(None, request, DecisionConfig(), VEHICLE)
    return caught.value


@pytest.mark.parametrize(
    ("start", "goal", "code", "words"),
    [
        ((-1.0, 2.0, 0.0), (5.0, 2.0, 0.0), "outside_map", "start"),
        ((5.0, 2.0, 0.0), (5.0, 2.0, 12.0), "outside_map", "goal"),
        ((11.0, 6.0, 0.0), (5.0, 2.0, 0.0), "in_obstacle", "start"),
        ((5.0, 2.0, 0.0), (2.0, 18.0, 3.0), "in_no_fly", "goal"),
        ((22.0, 2.0, 0.0), (5.0, 2.0, 0.0), "not_drivable", "start"),
        ((5.0, 2.0, 0.0), (34.0, 14.0, 0.0), "unreachable", "goal"),
    ],
)
def test_each_bad_endpoint_has_its_code(
    start: tuple[float, float, float], goal: tuple[float, float, float], code: str, words: str
) -> None:
    error = code_of(start, goal)
    assert error.code == code
    assert words in error.detail


def test_bad_parameters() -> None:
    error = code_of((5.0, 2.0, 0.0), (8.0, 2.0, 0.0), parameters={"search.takeoff_threshold": -3})
    assert error.code == "bad_parameters" and "takeoff_threshold" in error.detail
    error = code_of((5.0, 2.0, 0.0), (8.0, 2.0, 0.0), parameters={"search.nonsense": 1})
    assert error.code == "bad_parameters" and "nonsense" in error.detail


def test_invalid_world() -> None:
    broken = dict(DOCUMENT, resolution_m=0.0)
    request = PlanRequest(start_m=(5.0, 2.0, 0.0), goal_m=(8.0, 2.0, 0.0), world=broken)
    with pytest.raises(PlanError) as caught:
        plan(None, request, None, VEHICLE)
    assert caught.value.code == "invalid_world"


def test_malformed_request_and_missing_world() -> None:
    with pytest.raises(PlanError) as caught:
        decode_request(b'{"start_m": [1, 2], "goal_m": [0, 0, 0]}')
    assert caught.value.code == "bad_request"
    with pytest.raises(PlanError) as caught:
        plan(None, PlanRequest(start_m=(1.0, 1.0, 0.0), goal_m=(2.0, 2.0, 0.0)), None, VEHICLE)
    assert caught.value.code == "bad_request"


def test_good_request_on_the_same_world_plans() -> None:
    request = PlanRequest(start_m=(5.0, 2.0, 0.0), goal_m=(28.0, 2.0, 0.0), world=DOCUMENT)
    result = plan(None, request, None, VEHICLE)
    assert result.status == "ok"
    assert result.takeoff_points_m and result.landing_points_m
