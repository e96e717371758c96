"""``landair world show WORLD --png out.png``: check a world file and draw it."""

from __future__ import annotations

import argparse
from pathlib import Path

from landair.plotting import world_figure
from landlib.world import rasterise
from schemas.world import WorldError, decode_world


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``world show``."""
    parser = subparsers.add_parser("world", help="inspect world files")
    actions = parser.add_subparsers(dest="world_action", required=True, metavar="ACTION")
    show = actions.add_parser("show", help="validate a world, print its summary, draw it")
    show.add_argument("world", help="world JSON file")
    show.add_argument("--png", help="write a top view with heights and a side profile here")
    show.add_argument("--vehicle-radius", type=float, default=1.0, help="inflation (m)")
    show.set_defaults(handler=show_world)


def show_world(arguments: argparse.Namespace) -> int:
    """Print the world's summary and write the picture; exit 1 if it does not validate."""
    try:
        world = decode_world(Path(arguments.world).read_bytes())
    except FileNotFoundError:
        print(f"world: {arguments.world} does not exist")
        return 1
    except WorldError as error:
        print(f"world: {arguments.world}: {error}")
        return 1
    grid = rasterise(world, arguments.vehicle_radius)
    print(
        f"{world.name}: {grid.shape[0]} x {grid.shape[1]} x {grid.shape[2]} cells of "
        f"{grid.resolution_m:g} m; {len(world.obstacles)} obstacles, {len(world.no_drive)} "
        f"no-drive and {len(world.no_fly)} no-fly areas; {int(grid.drivable.sum())} drivable "
        f"ground cells"
    )
    if arguments.png:
        figure = world_figure(world, grid)
        figure.savefig(arguments.png, dpi=90)
        print(f"wrote {arguments.png}")
    return 0
