"""``landair plan``: plan a hybrid drive/fly path on a world file, print it, draw it.

    landair plan --world worlds/river.json --start 20,60,0 --goal 185,40,0 \\
        [--set search.takeoff_threshold=100] [--planner hybrid] [--vehicle deploy/vehicle.toml]
        [--json] [--png out.png]

The plan is the same as the ``decision/plan`` query's for the same world, request and vehicle
description (default: the project's ``deploy/vehicle.toml``); an error prints the query's
``{"error": code, "detail": text}`` and exits 1.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import msgspec
from matplotlib.figure import Figure

from landair.arguments import point_m
from landair.plotting import draw_side_profile, draw_top_view
from landlib.world import Grid
from runtime.config import ConfigError, load_vehicle
from schemas.planning import PlanRequest, PlanResult
from schemas.world import World, WorldError, decode_world
from services.decision.baselines import PLANNERS
from services.decision.config import DecisionConfig
from services.decision.planner import HybridPlanner, PlanError, configured, grid_for


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``plan``."""
    parser = subparsers.add_parser("plan", help="plan a hybrid drive/fly path on a world")
    parser.add_argument("--world", required=True, help="world JSON file (design §5)")
    parser.add_argument("--start", required=True, type=point_m, help="X,Y,Z start (m)")
    parser.add_argument("--goal", required=True, type=point_m, help="X,Y,Z goal (m)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a decision parameter, e.g. search.takeoff_threshold=40",
    )
    parser.add_argument(
        "--planner",
        default="hybrid",
        choices=["hybrid", *PLANNERS],
        help="the patent's search (default) or a baseline",
    )
    parser.add_argument(
        "--vehicle", help="vehicle description TOML (default: the project's deploy/vehicle.toml)"
    )
    parser.add_argument("--json", action="store_true", help="print the PlanResult as JSON")
    parser.add_argument("--png", help="draw the path over the world's top view and profile")
    parser.set_defaults(handler=run)


def _overrides(pairs: list[str]) -> dict[str, object]:
    """``key=value`` strings to a mapping; values are JSON where they parse, else text."""
    parsed: dict[str, object] = {}
    for pair in pairs:
        name, separator, value = pair.partition("=")
        if not separator:
            raise PlanError("bad_parameters", f"--set expects KEY=VALUE, got {pair!r}")
        try:
            parsed[name] = json.loads(value)
        except json.JSONDecodeError:
            parsed[name] = value
    return parsed


def run(arguments: argparse.Namespace) -> int:
    """Plan and print; exit 0 with a plan (status "ok" or "budget"), 1 on an error."""
    try:
        try:
            world = decode_world(Path(arguments.world).read_bytes())
        except OSError as error:
            raise PlanError("invalid_world", f"cannot read {arguments.world}: {error}") from None
        except WorldError as error:
            raise PlanError("invalid_world", str(error)) from None
        try:
            vehicle = load_vehicle(arguments.vehicle)
        except ConfigError as error:
            raise PlanError("invalid_vehicle", str(error)) from None
        request = PlanRequest(
            start_m=arguments.start,
            goal_m=arguments.goal,
            parameters=_overrides(arguments.overrides),
        )
        config = configured(DecisionConfig(), request)
        grid = grid_for(world, config, vehicle)
        planner_type = (
            HybridPlanner if arguments.planner == "hybrid" else PLANNERS[arguments.planner]
        )
        result = planner_type(grid, config, vehicle).plan(
            msgspec.structs.replace(request, parameters={})
        )
    except PlanError as error:
        print(json.dumps({"error": error.code, "detail": error.detail}))
        return 1
    if arguments.json:
        print(msgspec.json.encode(result).decode())
    else:
        print(summary(result))
    if arguments.png:
        draw(world, grid, result).savefig(arguments.png, dpi=90)
        if not arguments.json:
            print(f"wrote {arguments.png}")
    return 0


def summary(result: PlanResult) -> str:
    """A few lines for a person: status, segments, take-off/landing points, costs."""
    lines = [
        f"{result.planner}: {result.status}, {len(result.segments)} segments, drive "
        f"{result.length_m.drive_m:.1f} m, fly {result.length_m.fly_m:.1f} m, "
        f"{result.energy_j / 1000:.1f} kJ, {result.duration_s:.0f} s; {result.expanded_nodes} "
        f"nodes expanded in {result.planning_time_s * 1000:.1f} ms",
    ]
    for index, segment in enumerate(result.segments):
        first, last = segment.points_m[0], segment.points_m[-1]
        lines.append(
            f"  {index}: {segment.mode:5s} {segment.length_m:7.1f} m  "
            f"{_text(first)} -> {_text(last)}"
        )
    for point in result.takeoff_points_m:
        lines.append(f"  take-off at {_text(point)}")
    for point in result.landing_points_m:
        lines.append(f"  landing at  {_text(point)}")
    return "\n".join(lines)


def _text(point: tuple[float, float, float]) -> str:
    return "(" + ", ".join(f"{value:.1f}" for value in point) + ")"


def draw(world: World, grid: Grid, result: PlanResult) -> Figure:
    """Top view with the path (drive blue, fly orange), take-offs ▲, landings ▼; profile."""
    figure = Figure(figsize=(9, 10), layout="constrained")
    top, side = figure.subplots(2, 1, gridspec_kw={"height_ratios": [3, 1]})
    draw_top_view(top, world, grid)
    colours = {"drive": "tab:blue", "fly": "tab:orange"}
    for segment in result.segments:
        xs = [point[0] for point in segment.points_m]
        ys = [point[1] for point in segment.points_m]
        top.plot(xs, ys, color=colours[segment.mode], linewidth=2, label=segment.mode)
    for points, marker, colour, label in (
        (result.takeoff_points_m, "^", "green", "take-off"),
        (result.landing_points_m, "v", "red", "landing"),
    ):
        if points:
            top.scatter(
                [p[0] for p in points],
                [p[1] for p in points],
                marker=marker,
                s=90,
                color=colour,
                edgecolor="black",
                zorder=5,
                label=label,
            )
    handles, labels = top.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    if unique:
        top.legend(unique.values(), unique.keys(), loc="upper left")
    top.set_title(
        f"{result.planner} plan on {world.name}: drive {result.length_m.drive_m:.0f} m, "
        f"fly {result.length_m.fly_m:.0f} m, {result.energy_j / 1000:.1f} kJ"
    )
    path = [point for segment in result.segments for point in segment.points_m]
    draw_side_profile(side, world, grid, path)
    if len(path) > 1:
        distance = [0.0]
        for previous, point in zip(path, path[1:], strict=False):
            step = sum((a - b) ** 2 for a, b in zip(point, previous, strict=True)) ** 0.5
            distance.append(distance[-1] + step)
        first = 0
        for segment in result.segments:
            last = first + len(segment.points_m)
            side.plot(
                distance[first:last],
                [point[2] for point in path[first:last]],
                color=colours[segment.mode],
                linewidth=2,
            )
            first = last
    return figure
