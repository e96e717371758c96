"""Perception's live grid (claim 1 step s1): the built-in map plus what the sensors found.

The grid has two parts. The built-in map is the world file perception loads (``World``: its
obstacles, no-drive and no-fly shapes), which the planners rasterise exactly as before. The
*sensed layer* is a boolean voxel grid over the same cells (``landlib.world`` convention):
the cells perception's ultrasonic rays and vision detections found occupied that the
built-in map does not have. The sensed layer never removes a built-in obstacle (the surveyed
map); it is kept by log-odds in perception and published as thresholded occupancy.

Cell occupancy travels packed: the cells of a region in C order (i slowest, k fastest), one
bit each (``numpy.packbits``, most significant bit first), zlib-compressed, base64-encoded
(``landlib.live_map`` encodes and decodes it). Any language reads it with its zlib and
base64 libraries.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from schemas.base import Message, Name, Stamp
from schemas.world import World

CellIndex = Annotated[int, msgspec.Meta(ge=0, le=1_000_000)]
CellCount = Annotated[int, msgspec.Meta(ge=1, le=1_000_000)]
Version = Annotated[int, msgspec.Meta(ge=0, le=2**53)]
PackedCells = Annotated[str, msgspec.Meta(max_length=64_000_000)]
"""base64 of the zlib-compressed packed bits (module docstring)."""


class GridRegion(Message, frozen=True, kw_only=True):
    """A box of cells from ``first_cell`` (i, j, k; inclusive) spanning ``cell_counts`` cells
    along x, y and z, with the sensed layer's occupancy of every cell in it (``occupied``,
    packed as the module docstring says)."""

    first_cell: tuple[CellIndex, CellIndex, CellIndex]
    cell_counts: tuple[CellCount, CellCount, CellCount]
    occupied: PackedCells


class GridUpdate(Message, frozen=True, kw_only=True):
    """Perception -> bus, on change: the sensed layer in ``region`` replaces what a reader has
    there; it takes the reader from ``version - 1`` to ``version`` of the grid ``grid_id``.
    A reader that missed a version (a gap), or holds another grid (perception restarted),
    asks for the full grid (``perception/grid``) again."""

    stamp_s: Stamp
    grid_id: Name
    """The perception instance keeping the grid (new at every start): versions count in it."""
    world_name: Name
    version: Annotated[int, msgspec.Meta(ge=1, le=2**53)]
    region: GridRegion


class GridRequest(Message, frozen=True, kw_only=True):
    """A request to ``perception/grid``: the full live grid as it is now, for ``requester``
    (the asking service's name, which perception logs)."""

    requester: Name


class OccupancyGrid(Message, frozen=True, kw_only=True):
    """Reply of ``perception/grid``: the built-in map (``world``), the sensed layer over the
    whole grid (``sensed``: ``first_cell`` (0, 0, 0), ``cell_counts`` the world's cells) and
    the ``version`` of grid ``grid_id`` the updates continue from (0: nothing sensed yet)."""

    stamp_s: Stamp
    grid_id: Name
    version: Version
    world: World
    sensed: GridRegion
