"""``landair plan``: the same plan as the query API; errors as the query's code and detail."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import msgspec
import pytest

from landair.commands import plan as plan_command
from runtime.config import DEFAULT_VEHICLE_FILE
from schemas.planning import PlanRequest, PlanResult
from schemas.world import decode_world
from services.decision.planner import plan
from tests.vehicle_support import VEHICLE

RIVER = Path(__file__).resolve().parents[2] / "worlds" / "river.json"


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    plan_command.register(parser.add_subparsers(dest="command", required=True))
    arguments = parser.parse_args(argv)
    code = arguments.handler(arguments)
    return code, capsys.readouterr().out


def test_cli_and_api_give_the_same_plan(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    picture = tmp_path / "plan.png"
    code, out = run(
        [
            "plan",
            "--world",
            str(RIVER),
            "--start",
            "20,60,0",
            "--goal",
            "185,40,0",
            "--set",
            "search.takeoff_threshold=300",
            "--json",
            "--png",
            str(picture),
        ],
        capsys,
    )
    assert code == 0
    from_cli = msgspec.json.decode(out, type=PlanResult)
    request = PlanRequest(
        start_m=(20.0, 60.0, 0.0),
        goal_m=(185.0, 40.0, 0.0),
        parameters={"search.takeoff_threshold": 300},
    )
    from_api = plan(decode_world(RIVER.read_bytes()), request, None, VEHICLE)
    assert from_cli.segments == from_api.segments
    assert from_cli.energy_j == from_api.energy_j
    assert picture.stat().st_size > 10_000


def test_cli_error_is_the_query_error(capsys: pytest.CaptureFixture[str]) -> None:
    code, out = run(
        ["plan", "--world", str(RIVER), "--start", "100,60,0", "--goal", "185,40,0"], capsys
    )
    assert code == 1
    assert json.loads(out)["error"] == "not_drivable"
    code, out = run(
        ["plan", "--world", "/nonexistent.json", "--start", "1,1,0", "--goal", "2,2,0"], capsys
    )
    assert code == 1 and json.loads(out)["error"] == "invalid_world"


def test_cli_plans_for_the_vehicle_file_it_is_given(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    trip = ["plan", "--world", str(RIVER), "--start", "20,60,0", "--goal", "60,60,0", "--json"]
    code, out = run(trip, capsys)
    assert code == 0
    default = msgspec.json.decode(out, type=PlanResult)
    assert default.segments[0].speed_limit_m_s == pytest.approx(0.6 * 15.0)
    slower = tmp_path / "vehicle.toml"
    text = Path(DEFAULT_VEHICLE_FILE).read_text()
    slower.write_text(text.replace("max_speed_m_s = 15.0", "max_speed_m_s = 5.0"))
    code, out = run([*trip, "--vehicle", str(slower)], capsys)
    assert code == 0
    assert msgspec.json.decode(out, type=PlanResult).segments[0].speed_limit_m_s == (
        pytest.approx(0.6 * 5.0)
    )
    broken = tmp_path / "broken.toml"
    broken.write_text(text.replace("max_speed_m_s = 15.0", "max_speed_m_s = -1.0"))
    code, out = run([*trip, "--vehicle", str(broken)], capsys)
    assert code == 1
    error = json.loads(out)
    assert error["error"] == "invalid_vehicle" and "max_speed_m_s" in error["detail"]
