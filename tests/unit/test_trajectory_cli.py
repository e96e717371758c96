"""``landair trajectory`` on the shipped river world: decision's plan, a winner, a picture."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import msgspec
import pytest

from landair.commands import trajectory as trajectory_command
from schemas.planning import TrajectoryResult

RIVER = Path(__file__).resolve().parents[2] / "worlds" / "river.json"


def run(*arguments: str) -> int:
    parser = argparse.ArgumentParser()
    trajectory_command.register(parser.add_subparsers(dest="command"))
    parsed = parser.parse_args(["trajectory", *arguments])
    return int(parsed.handler(parsed))


def test_river_crossing_gives_a_two_mode_trajectory_and_a_png(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    picture = tmp_path / "trajectory.png"
    code = run(
        "--world",
        str(RIVER),
        "--start",
        "60,50,0",
        "--goal",
        "150,60,0",
        "--json",
        "--png",
        str(picture),
    )
    assert code == 0
    result = msgspec.json.decode(capsys.readouterr().out, type=TrajectoryResult)
    assert result.verdict == "ok"
    assert {sample.mode for sample in result.trajectory.samples} == {"drive", "fly"}
    assert picture.stat().st_size > 10_000


def test_unreadable_world_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = run("--world", str(tmp_path / "missing.json"), "--start", "1,1,0", "--goal", "2,2,0")
    assert code == 1
    assert json.loads(capsys.readouterr().out)["error"] == "invalid_world"
