"""``landair trajectory``: plan with decision's search, then generate and pick a trajectory.

    landair trajectory --world worlds/river.json --start 60,50,0 --goal 150,60,0 \\
        [--vehicle deploy/vehicle.toml] [--png out.png] [--json]

Runs the loop of claim 1 in one process: decision's behaviour plans and issues motion indices,
trajectory generates and evaluates its candidates, a "none" verdict makes decision re-issue,
until a trajectory is found or the rounds run out (exit 1). The PNG shows every candidate of
the final round over the world (winner highlighted) and its speed and altitude over time.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import msgspec
import numpy as np
from matplotlib.figure import Figure

from landair.arguments import point_m
from landair.plotting import draw_top_view
from landlib.world import Grid
from runtime.config import ConfigError, load_vehicle
from schemas.planning import PlanRequest
from schemas.world import World, WorldError, decode_world
from services.decision.behaviour import Behaviour
from services.decision.config import DecisionConfig
from services.decision.planner import HybridPlanner, behaviour_plan_function, grid_for
from services.trajectory.config import TrajectorySettings
from services.trajectory.generate import InputError, Outcome, TrajectoryGenerator


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``trajectory``."""
    parser = subparsers.add_parser(
        "trajectory", help="plan a path, then generate and evaluate trajectory candidates"
    )
    parser.add_argument("--world", required=True, help="world JSON file (design §5)")
    parser.add_argument("--start", required=True, type=point_m, help="X,Y,Z start (m)")
    parser.add_argument("--goal", required=True, type=point_m, help="X,Y,Z goal (m)")
    parser.add_argument(
        "--vehicle", help="vehicle description TOML (default: the project's deploy/vehicle.toml)"
    )
    parser.add_argument("--json", action="store_true", help="print the TrajectoryResult as JSON")
    parser.add_argument("--png", help="draw the candidates and the winner's speed and altitude")
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Plan, generate round by round, print; exit 0 with a trajectory, 1 without."""
    try:
        world = decode_world(Path(arguments.world).read_bytes())
    except (OSError, WorldError) as error:
        print(json.dumps({"error": "invalid_world", "detail": str(error)}))
        return 1
    try:
        vehicle = load_vehicle(arguments.vehicle)
    except ConfigError as error:
        print(json.dumps({"error": "invalid_vehicle", "detail": str(error)}))
        return 1
    config = DecisionConfig()
    planner = HybridPlanner(grid_for(world, config, vehicle), config, vehicle)
    behaviour = Behaviour(behaviour_plan_function(world, planner), config)
    generator = TrajectoryGenerator(TrajectorySettings(), vehicle)
    model = generator.world_model(world)
    decision = behaviour.begin(PlanRequest(start_m=arguments.start, goal_m=arguments.goal))
    last: Outcome | None = None
    while decision.kind == "indices" and decision.indices is not None:
        try:
            last = generator.generate(decision.indices, model)
        except InputError as error:
            print(json.dumps({"error": "bad_request", "detail": str(error)}))
            return 1
        if not arguments.json:
            print(round_summary(last))
        decision = behaviour.on_verdict(last.result)
    if arguments.json and last is not None:
        print(msgspec.json.encode(last.result).decode())
    if arguments.png and last is not None:
        draw(world, model.grid, last).savefig(arguments.png, dpi=90)
        if not arguments.json:
            print(f"wrote {arguments.png}")
    if decision.kind != "accepted":
        code = decision.error_code or "no_trajectory"
        print(json.dumps({"error": code, "detail": decision.detail}))
        return 1
    return 0


def round_summary(outcome: Outcome) -> str:
    """A few lines for a person: the round's verdict and every candidate's."""
    result = outcome.result
    lines = [
        f"round {result.round}: {result.verdict} in {result.planning_time_s * 1000:.0f} ms"
        + (f" ({result.reason})" if result.reason else "")
    ]
    winner = outcome.winner.variant.name if outcome.winner is not None else None
    for summary in result.candidates:
        cost = f"{summary.cost:8.1f}" if summary.cost is not None else "       -"
        mark = "*" if summary.planner == winner else " "
        lines.append(f" {mark} {summary.planner:32s} {summary.verdict:9s} {cost}  {summary.reason}")
    if outcome.winner is not None:
        duration = outcome.winner.time_s[-1]
        lines.append(f"  winner {winner}: {duration:.1f} s, {len(outcome.winner.time_s)} samples")
    return "\n".join(lines)


def draw(world: World, grid: Grid, outcome: Outcome) -> Figure:
    """Top view with every candidate (winner thick), then speed and altitude over time."""
    figure = Figure(figsize=(10, 11), layout="constrained")
    top, speed, altitude = figure.subplots(3, 1, gridspec_kw={"height_ratios": [3, 1, 1]})
    draw_top_view(top, world, grid)
    for _, candidate, evaluation in outcome.candidates:
        if candidate is None or candidate is outcome.winner:
            continue
        colour = "tab:gray" if evaluation.verdict == "feasible" else "tab:purple"
        top.plot(
            candidate.position_m[:, 0],
            candidate.position_m[:, 1],
            color=colour,
            linewidth=0.8,
            alpha=0.7,
        )
        horizontal = np.hypot(candidate.velocity_m_s[:, 0], candidate.velocity_m_s[:, 1])
        speed.plot(candidate.time_s, horizontal, color=colour, linewidth=0.6, alpha=0.6)
        altitude.plot(
            candidate.time_s, candidate.position_m[:, 2], color=colour, linewidth=0.6, alpha=0.6
        )
    winner = outcome.winner
    title = f"round {outcome.result.round}: verdict {outcome.result.verdict}"
    if winner is not None:
        top.plot(
            winner.position_m[:, 0],
            winner.position_m[:, 1],
            color="tab:red",
            linewidth=2.5,
            label=f"winner {winner.variant.name}",
        )
        for number, path in enumerate(winner.geometric_paths):
            top.plot(
                path[:, 0],
                path[:, 1],
                color="black",
                linewidth=0.8,
                linestyle="--",
                label="winner's planner paths" if number == 0 else None,
            )
        velocity = winner.velocity_m_s
        speed.plot(
            winner.time_s,
            np.linalg.norm(velocity, axis=1),
            color="tab:red",
            linewidth=2,
            label="speed",
        )
        altitude.plot(winner.time_s, winner.position_m[:, 2], color="tab:red", linewidth=2)
        speed.fill_between(
            winner.time_s,
            0,
            np.where(winner.is_air, 1, 0),
            transform=speed.get_xaxis_transform(),
            color="tab:orange",
            alpha=0.15,
            label="flying",
        )
        speed.legend(loc="upper right")
        top.legend(loc="upper left")
        title += f", winner {winner.time_s[-1]:.0f} s"
    top.plot([], [], color="tab:gray", label="other feasible")
    top.plot([], [], color="tab:purple", label="rejected")
    top.legend(loc="upper left")
    top.set_title(f"trajectory candidates on {world.name} ({title})")
    speed.set_ylabel("speed (m/s)")
    altitude.set_ylabel("altitude (m)")
    altitude.set_xlabel("time (s)")
    return figure
