"""Describe a rasterised world as the ``MapInfo`` message."""

from __future__ import annotations

import msgspec

from landlib.world import Grid
from schemas.status import MapInfo
from schemas.world import World


def describe_map(world: World, grid: Grid) -> MapInfo:
    """The ``MapInfo`` of ``grid`` built from ``world``, stamped 0 at version 0: the built-in
    map does not change, so its counts are taken once (on a city's 16 M cells they took
    80 ms of perception's loop a second on a loaded machine); ``restamped`` gives each
    publication its stamp and the live grid's version."""
    return MapInfo(
        stamp_s=0.0,
        world_name=world.name,
        size_m=world.size_m,
        resolution_m=grid.resolution_m,
        cells=grid.shape,
        occupied_cells=int(grid.occupied.sum()),
        drivable_cells=int(grid.drivable.sum()),
        version=0,
    )


def restamped(info: MapInfo, stamp_s: float, version: int) -> MapInfo:
    """``info`` at ``stamp_s`` (s) and the live grid's ``version``."""
    return msgspec.structs.replace(info, stamp_s=stamp_s, version=version)
