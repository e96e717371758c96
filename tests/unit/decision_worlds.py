"""Small worlds drawn in ASCII for the decision tests, rasterised straight into a Grid.

Legend: ``.`` drivable ground, ``#`` a wall from the ground to ``wall_layers`` cells high,
``~`` water (free air, not drivable), ``T`` a wall to the top of the grid. The first line is
the far (highest y) row, as on a map; x runs to the right. Cells are 1 m.
"""

from __future__ import annotations

import numpy as np

from landlib.world import Grid


def grid_from_ascii(drawing: str, layers: int, wall_layers: int) -> Grid:
    """The Grid of ``drawing`` with ``layers`` layers (layer 0 is the ground)."""
    rows = [line.strip() for line in drawing.strip().splitlines()]
    ny, nx = len(rows), len(rows[0])
    blocked = np.zeros((nx, ny, layers), dtype=np.bool_)
    water = np.zeros((nx, ny), dtype=np.bool_)
    for row_index, row in enumerate(rows):
        j = ny - 1 - row_index
        for i, symbol in enumerate(row):
            if symbol == "#":
                blocked[i, j, :wall_layers] = True
            elif symbol == "T":
                blocked[i, j, :] = True
            elif symbol == "~":
                water[i, j] = True
    no_fly = np.zeros_like(blocked)
    drivable = ~blocked[:, :, 0] & ~water
    return Grid(1.0, (nx, ny, layers), blocked.copy(), no_fly, blocked, drivable)
