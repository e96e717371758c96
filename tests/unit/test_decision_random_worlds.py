"""``landair plan`` on random worlds never dies from a signal and never loops (issue 9, item 4).

Hypothesis draws the cases (random boxes, floating or standing, no-drive and no-fly volumes,
walled enclosures with or without a roof around the start, start and goal anywhere, on the
ground or in the air, inside or outside the map, random search settings); one subprocess
plans them all through the CLI (``tests/unit/decision_worlds.py``'s batch runner) and reports
each outcome. Every case must end with exit 0 and a valid plan or exit 1 and
``{"error", "detail"}``; a signal fails the test naming the case. ``LANDAIR_PLAN_EXAMPLES``
sets the number of cases (default 300; the nightly-style run uses more).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgspec
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from schemas.planning import PlanResult
from schemas.world import Box, World
from tests.vehicle_support import VEHICLE

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = int(os.environ.get("LANDAIR_PLAN_EXAMPLES", "300"))


@st.composite
def volumes(draw: st.DrawFn, size: tuple[float, float, float], flat: bool) -> Box:
    x0 = draw(st.floats(0.0, size[0] - 1.0))
    y0 = draw(st.floats(0.0, size[1] - 1.0))
    x1 = draw(st.floats(x0 + 0.5, min(size[0], x0 + 10.0)))
    y1 = draw(st.floats(y0 + 0.5, min(size[1], y0 + 10.0)))
    if flat:
        return Box(min_m=(x0, y0, 0.0), max_m=(x1, y1, 0.0))
    z0 = draw(st.sampled_from([0.0, 0.0, 0.0, draw(st.floats(0.0, size[2] - 1.0))]))
    z1 = draw(st.floats(z0 + 0.5, size[2]))
    return Box(min_m=(x0, y0, z0), max_m=(x1, y1, z1))


def enclosure(
    centre: tuple[float, float],
    half_m: float,
    height_m: float,
    roofed: bool,
    size: tuple[float, float, float],
) -> list[Box]:
    """Four 1 m walls around ``centre``, optionally with a 1 m roof on top, cut to the map."""
    x, y = centre
    low_x, high_x, low_y, high_y = x - half_m, x + half_m, y - half_m, y + half_m
    walls = [
        Box(min_m=(low_x - 1, low_y - 1, 0.0), max_m=(high_x + 1, low_y, height_m)),
        Box(min_m=(low_x - 1, high_y, 0.0), max_m=(high_x + 1, high_y + 1, height_m)),
        Box(min_m=(low_x - 1, low_y - 1, 0.0), max_m=(low_x, high_y + 1, height_m)),
        Box(min_m=(high_x, low_y - 1, 0.0), max_m=(high_x + 1, high_y + 1, height_m)),
    ]
    if roofed:
        walls.append(
            Box(
                min_m=(low_x - 1, low_y - 1, height_m - 1.0),
                max_m=(high_x + 1, high_y + 1, height_m),
            )
        )

    def cut(corner: tuple[float, float, float]) -> tuple[float, float, float]:
        return tuple(
            min(max(value, 0.0), limit)  # type: ignore[return-value]
            for value, limit in zip(corner, size, strict=True)
        )

    return [Box(min_m=cut(wall.min_m), max_m=cut(wall.max_m)) for wall in walls]


@st.composite
def cases(draw: st.DrawFn) -> dict[str, Any]:
    size = (
        float(draw(st.integers(8, 48))),
        float(draw(st.integers(8, 48))),
        float(draw(st.integers(4, 16))),
    )
    resolution = draw(st.sampled_from([1.0, 1.0, 1.0, 2.0]))
    size = tuple(max(2 * resolution, resolution * round(value / resolution)) for value in size)

    def point() -> tuple[float, float, float]:
        """Mostly on the ground inside the map; sometimes in the air or outside."""
        if draw(st.integers(0, 9)) == 0:
            return (
                draw(st.floats(-1.0, size[0] + 1.0)),
                draw(st.floats(-1.0, size[1] + 1.0)),
                draw(st.floats(-1.0, size[2] + 1.0)),
            )
        height = draw(st.sampled_from([0.0] * 4 + [draw(st.floats(0.0, size[2] - 1.0))]))
        return (draw(st.floats(0.0, size[0] - 0.01)), draw(st.floats(0.0, size[1] - 0.01)), height)

    start, goal = point(), point()
    obstacles = draw(st.lists(volumes(size, False), max_size=4))
    if draw(st.booleans()):
        obstacles += enclosure(
            (start[0], start[1]),
            draw(st.floats(2.5, 8.0)),
            draw(st.floats(min(3.5, size[2]), size[2])),
            draw(st.booleans()),
            size,
        )
    world = World(
        name="random",
        size_m=size,  # type: ignore[arg-type]
        resolution_m=resolution,
        obstacles=obstacles,
        no_drive=draw(st.lists(volumes(size, True), max_size=3)),
        no_fly=draw(st.lists(volumes(size, False), max_size=2)),
    )
    max_takeoffs = draw(st.integers(1, 4))
    settings_ = [
        f"search.max_takeoffs={max_takeoffs}",
        f"search.takeoff_threshold={draw(st.integers(0, 60))}",
        f"search.direct_flight_distance_m={draw(st.floats(0.0, 20.0))}",
        f"search.improvement_time_s={draw(st.sampled_from([0.0, 0.02]))}",
    ]
    arguments = [
        f"--start={start[0]},{start[1]},{start[2]}",
        f"--goal={goal[0]},{goal[1]},{goal[2]}",
    ]
    for setting in settings_:
        arguments += ["--set", setting]
    return {
        "world": msgspec.to_builtins(world),
        "arguments": arguments,
        "max_takeoffs": max_takeoffs,
    }


def draw_cases(count: int) -> list[dict[str, Any]]:
    """``count`` cases drawn by hypothesis (generation only: the check runs on the batch)."""
    drawn: list[dict[str, Any]] = []

    @settings(
        max_examples=count,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(case=cases())
    def collect(case: dict[str, Any]) -> None:
        drawn.append(case)

    collect()
    return drawn[:count]


def check_plan(case: dict[str, Any], output: str) -> None:
    result = msgspec.json.decode(output, type=PlanResult)
    assert result.status in ("ok", "budget")
    if result.status == "budget":
        return
    assert result.segments
    takeoffs = result.takeoff_points_m
    assert len(set(takeoffs)) == len(takeoffs), f"a take-off point repeated: {takeoffs}"
    assert len(takeoffs) <= case["max_takeoffs"]
    cruise_m = VEHICLE.air.minimum_cruise_altitude_m
    for segment in result.segments:
        for first, second in zip(segment.points_m, segment.points_m[1:], strict=False):
            assert max(abs(first[0] - second[0]), abs(first[1] - second[1])) <= 2.0 * 1.01
            if segment.mode == "fly" and first[:2] != second[:2]:
                assert min(first[2], second[2]) >= cruise_m - 1e-6, (first, second)
    joined = [segment.points_m for segment in result.segments]
    for before, after in zip(joined, joined[1:], strict=False):
        assert before[-1] == after[0]


def test_random_worlds_plan_or_fail_cleanly_and_never_crash(tmp_path: Path) -> None:
    drawn = draw_cases(EXAMPLES)
    assert len(drawn) == EXAMPLES
    cases_file = tmp_path / "cases.jsonl"
    cases_file.write_text(
        "\n".join(
            json.dumps({"world": case["world"], "arguments": case["arguments"]}) for case in drawn
        )
    )
    finished = subprocess.run(
        [sys.executable, "-m", "tests.unit.decision_worlds", str(cases_file)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    reports = [json.loads(line) for line in finished.stdout.splitlines() if line.strip()]
    if finished.returncode != 0:
        culprit = drawn[len(reports)] if len(reports) < len(drawn) else None
        raise AssertionError(
            f"the batch died with {finished.returncode} at case "
            f"{len(reports)}: {json.dumps(culprit)}\n{finished.stderr[-2000:]}"
        )
    assert len(reports) == len(drawn)
    outcomes = {"plan": 0, "error": 0}
    codes: dict[str, int] = {}
    for case, report in zip(drawn, reports, strict=True):
        context = json.dumps(case)
        assert report["exit"] in (0, 1), context
        if report["exit"] == 1:
            error = json.loads(report["output"])
            assert set(error) == {"error", "detail"}, context
            assert error["error"] and error["detail"], context
            outcomes["error"] += 1
            codes[error["error"]] = codes.get(error["error"], 0) + 1
        else:
            try:
                check_plan(case, report["output"])
            except AssertionError as failure:
                raise AssertionError(f"{failure}: {context}") from None
            outcomes["plan"] += 1
    # Both kinds of outcome occur, so the cases exercise the planner and its refusals.
    assert outcomes["plan"] > EXAMPLES // 5 and outcomes["error"] > EXAMPLES // 10, (
        outcomes,
        codes,
    )
    assert codes.get("unreachable", 0) > 0, codes
