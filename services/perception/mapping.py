"""Describe a rasterised world as the ``MapInfo`` message."""

from __future__ import annotations

from landlib.world import Grid
from schemas.status import MapInfo
from schemas.world import World


def describe_map(world: World, grid: Grid, stamp_s: float, version: int) -> MapInfo:
    """The ``MapInfo`` of ``grid`` built from ``world`` at ``stamp_s`` (s)."""
    return MapInfo(
        stamp_s=stamp_s,
        world_name=world.name,
        size_m=world.size_m,
        resolution_m=grid.resolution_m,
        cells=grid.shape,
        occupied_cells=int(grid.occupied.sum()),
        drivable_cells=int(grid.drivable.sum()),
        version=version,
    )
