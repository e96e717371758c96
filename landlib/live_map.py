"""The live grid's reader side: packed cells, the built-in map plus the sensed layer, and the
grid the planners search (``schemas.occupancy`` describes the messages).

``LiveMap`` is what decision and trajectory keep: the built-in map (a ``World``) and the
sensed layer at a version. It is built from a full grid (``OccupancyGrid``) and moved on by
updates (``GridUpdate``) in version order; ``apply`` says when an update is one it already
has, and raises ``VersionGap`` when one is missing (or perception restarted), after which
the reader asks for the full grid again. A malformed message (undecodable cells, a region
outside the grid, another world) raises ``GridMessageError`` naming the problem and changes
nothing.
"""

from __future__ import annotations

import base64
import binascii
import math
import zlib
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from landlib.world import Grid
from schemas.occupancy import GridRegion, GridUpdate, OccupancyGrid
from schemas.world import World, cell_counts


class GridMessageError(ValueError):
    """A grid message that cannot be applied; the message names the problem."""


class VersionGap(Exception):
    """An update that does not follow the reader's version: versions were missed."""


def encode_cells(cells: np.ndarray) -> str:
    """The packed form of boolean ``cells`` (C order, packed bits, zlib, base64)."""
    packed = np.packbits(np.ascontiguousarray(cells, dtype=np.bool_).reshape(-1))
    return base64.b64encode(zlib.compress(packed.tobytes(), 6)).decode("ascii")


def decode_cells(text: str, counts: tuple[int, int, int]) -> np.ndarray:
    """The boolean cells of shape ``counts`` packed in ``text``; ``GridMessageError`` if it is
    not base64, not zlib, or not exactly that many cells' bits."""
    cell_total = counts[0] * counts[1] * counts[2]
    expected = math.ceil(cell_total / 8)
    try:
        compressed = base64.b64decode(text.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError) as error:
        raise GridMessageError(f"occupied is not base64: {error}") from None
    inflater = zlib.decompressobj()
    try:
        # Bounded: a small payload that inflates to gigabytes is refused, not unpacked.
        packed = inflater.decompress(compressed, expected + 1)
    except zlib.error as error:
        raise GridMessageError(f"occupied is not zlib data: {error}") from None
    if len(packed) > expected or inflater.unconsumed_tail:
        raise GridMessageError(
            f"occupied inflates to more than the {expected} bytes of {list(counts)} cells"
        )
    if not inflater.eof:
        raise GridMessageError("occupied is truncated zlib data")
    if len(packed) < expected:
        raise GridMessageError(
            f"occupied holds {len(packed)} bytes, not the {expected} of {list(counts)} cells"
        )
    bits = np.unpackbits(np.frombuffer(packed, dtype=np.uint8), count=cell_total)
    return bits.astype(np.bool_).reshape(counts)


def region_message(cells: np.ndarray, first_cell: tuple[int, int, int]) -> GridRegion:
    """The ``GridRegion`` of ``cells`` (a 3D bool array) placed at ``first_cell``."""
    i, j, k = cells.shape
    return GridRegion(first_cell=first_cell, cell_counts=(i, j, k), occupied=encode_cells(cells))


def grid_message(
    grid_id: str, world: World, version: int, sensed: np.ndarray, stamp_s: float
) -> OccupancyGrid:
    """The full grid ``grid_id``: ``world`` (the built-in map) and its whole sensed layer at
    ``version``."""
    return OccupancyGrid(
        stamp_s=stamp_s,
        grid_id=grid_id,
        version=version,
        world=world,
        sensed=region_message(sensed, (0, 0, 0)),
    )


def region_slices(
    region: GridRegion, shape: tuple[int, int, int]
) -> tuple[slice, slice, slice]:
    """The slices of ``region`` in a grid of ``shape``; ``GridMessageError`` if it does not
    fit inside."""
    slices = []
    for axis, (first, count, limit) in enumerate(
        zip(region.first_cell, region.cell_counts, shape, strict=True)
    ):
        if first + count > limit:
            raise GridMessageError(
                f"region cells {first}..{first + count - 1} on {'xyz'[axis]} are outside the "
                f"grid's 0..{limit - 1}"
            )
        slices.append(slice(first, first + count))
    return (slices[0], slices[1], slices[2])


@dataclass
class LiveMap:
    """The built-in map (``world``) and the sensed layer (``sensed``, bool, the world's cells)
    of grid ``grid_id`` at ``version`` (module docstring)."""

    grid_id: str
    world: World
    version: int
    sensed: np.ndarray

    @classmethod
    def from_message(cls, grid: OccupancyGrid) -> LiveMap:
        """The live map of a full grid; ``GridMessageError`` if its layer does not match the
        world's cells."""
        counts = cell_counts(grid.world)
        region = grid.sensed
        if region.first_cell != (0, 0, 0) or region.cell_counts != counts:
            raise GridMessageError(
                f"the sensed layer spans {list(region.cell_counts)} cells from "
                f"{list(region.first_cell)}, not the world's {list(counts)} from [0, 0, 0]"
            )
        return cls(grid.grid_id, grid.world, grid.version, decode_cells(region.occupied, counts))

    def apply(self, update: GridUpdate) -> tuple[slice, slice, slice] | None:
        """Apply ``update``: the region it changed, or None for a version already here.

        Raises ``VersionGap`` when it is more than one version ahead or of another grid (a
        restarted perception) and ``GridMessageError`` when it is malformed (nothing changes
        then).
        """
        if update.grid_id != self.grid_id:
            raise VersionGap(f"update of grid {update.grid_id!r}, the map is {self.grid_id!r}")
        if update.world_name != self.world.name:
            raise GridMessageError(
                f"update of world {update.world_name!r}, the map is {self.world.name!r}"
            )
        if update.version <= self.version:
            return None
        if update.version != self.version + 1:
            raise VersionGap(f"update {update.version} after version {self.version}")
        region = region_slices(update.region, self.sensed.shape)
        cells = decode_cells(update.region.occupied, update.region.cell_counts)
        self.sensed[region] = cells
        self.version = update.version
        return region


def inflation_offsets(radius_m: float, resolution_m: float) -> np.ndarray:
    """The structuring element of inflating cells by ``radius_m``: a cell is blocked when the
    gap between its cube and an occupied one is below the radius (as ``landlib.world``
    inflates a box whose faces lie on cell boundaries: one cell for 0 < r <= 1 cell, with
    rounded edges instead of square ones beyond)."""
    reach = math.ceil(radius_m / resolution_m)
    steps = np.arange(-reach, reach + 1)
    gaps = np.maximum(np.abs(steps) - 1, 0) * resolution_m
    squared = gaps[:, None, None] ** 2 + gaps[None, :, None] ** 2 + gaps[None, None, :] ** 2
    return np.asarray(squared < radius_m**2)


def span_of(cells: np.ndarray, axis: int, reach: int) -> slice:
    """The indices along ``axis`` of the set ``cells`` (some must be), widened by ``reach``
    cells on each side (clipped at 0; slicing clips the end)."""
    others = tuple(other for other in range(cells.ndim) if other != axis)
    indices = np.flatnonzero(cells.any(axis=others))
    return slice(max(0, int(indices[0]) - reach), int(indices[-1]) + reach + 1)


def with_sensed(grid: Grid, sensed: np.ndarray, radius_m: float) -> Grid:
    """``grid`` with the ``sensed`` cells occupied and, inflated by ``radius_m`` (m),
    blocked and not drivable; the built-in cells stay as they are."""
    if sensed.shape != grid.shape:
        raise GridMessageError(
            f"sensed layer of {list(sensed.shape)} cells, grid {list(grid.shape)}"
        )
    if not sensed.any():
        return grid
    blocked = grid.blocked | sensed
    if radius_m > 0.0:
        offsets = inflation_offsets(radius_m, grid.resolution_m)
        reach = offsets.shape[0] // 2
        # Only the box round the sensed cells can change: dilating the whole grid took 0.9 s
        # for a city's 16 M cells where the sensed ones (near the vehicle) span a few metres.
        box = tuple(span_of(sensed, axis, reach) for axis in range(3))
        blocked[box] |= ndimage.binary_dilation(sensed[box], structure=offsets)
    return Grid(
        resolution_m=grid.resolution_m,
        shape=grid.shape,
        occupied=grid.occupied | sensed,
        no_fly=grid.no_fly,
        blocked=blocked,
        drivable=grid.drivable & ~blocked[:, :, 0],
    )
