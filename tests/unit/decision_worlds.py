"""Worlds drawn for the decision tests: small ASCII maps rasterised straight into a Grid, and
town shapes as world files.

Legend: ``.`` drivable ground, ``#`` a wall from the ground to ``wall_layers`` cells high,
``~`` water (free air, not drivable), ``T`` a wall to the top of the grid, ``N`` no-fly from
the ground to the top (a geofence that closes the road too). The first line is
the far (highest y) row, as on a map; x runs to the right. Cells are 1 m.
"""

from __future__ import annotations

import numpy as np

from landlib.world import Grid
from schemas.world import Box, World


def grid_from_ascii(drawing: str, layers: int, wall_layers: int) -> Grid:
    """The Grid of ``drawing`` with ``layers`` layers (layer 0 is the ground)."""
    rows = [line.strip() for line in drawing.strip().splitlines()]
    ny, nx = len(rows), len(rows[0])
    blocked = np.zeros((nx, ny, layers), dtype=np.bool_)
    water = np.zeros((nx, ny), dtype=np.bool_)
    no_fly = np.zeros_like(blocked)
    for row_index, row in enumerate(rows):
        j = ny - 1 - row_index
        for i, symbol in enumerate(row):
            if symbol == "#":
                blocked[i, j, :wall_layers] = True
            elif symbol == "T":
                blocked[i, j, :] = True
            elif symbol == "~":
                water[i, j] = True
            elif symbol == "N":
                no_fly[i, j, :] = True
    occupied = blocked.copy()
    blocked |= no_fly
    drivable = ~blocked[:, :, 0] & ~water
    return Grid(1.0, (nx, ny, layers), occupied, no_fly, blocked, drivable)


# Drawn worlds of town shapes (issue 9 item 5), as world files (design §5) so that they go
# through the real rasterisation with the vehicle's inflation. Sketches: north is up, x to
# the right; "~" water (no-drive), "#" buildings, "N" no-fly, "S" start, "G" goal.


def box(low: tuple[float, float, float], high: tuple[float, float, float]) -> Box:
    """A box from ``low`` to ``high`` (m)."""
    return Box(min_m=low, max_m=high)


LOOP = World(
    name="loop",
    size_m=(200.0, 120.0, 30.0),
    resolution_m=1.0,
    obstacles=[],
    no_drive=[box((95.0, 0.0, 0.0), (105.0, 120.0, 0.0))],
    no_fly=[box((85.0, 60.0, 0.0), (115.0, 120.0, 30.0))],
)
"""A canal across the map, its northern half under a no-fly block; start and goal north::

      S          NNN~NNN          G      y 100
                 NNN~NNN
                    ~                    y 60 .. 0: fly across here
                    ~
"""
LOOP_TRIP = ((20.0, 100.0, 0.0), (180.0, 100.0, 0.0))

ENCLOSED = World(
    name="enclosed",
    size_m=(60.0, 60.0, 20.0),
    resolution_m=1.0,
    obstacles=[
        box((20.0, 20.0, 0.0), (40.0, 21.0, 10.0)),
        box((20.0, 39.0, 0.0), (40.0, 40.0, 10.0)),
        box((20.0, 20.0, 0.0), (21.0, 40.0, 10.0)),
        box((39.0, 20.0, 0.0), (40.0, 40.0, 10.0)),
        box((20.0, 20.0, 9.0), (40.0, 40.0, 10.0)),  # the roof
    ],
)
"""A roofed, walled courtyard (walls and roof 10 m high); the start inside, the goal out."""
ENCLOSED_TRIP = ((30.0, 30.0, 0.0), (50.0, 50.0, 0.0))

BRIDGE = World(
    name="bridge",
    size_m=(200.0, 120.0, 30.0),
    resolution_m=1.0,
    obstacles=[],
    no_drive=[
        box((95.0, 0.0, 0.0), (110.0, 56.0, 0.0)),
        box((95.0, 66.0, 0.0), (110.0, 120.0, 0.0)),
    ],
)
"""A river with a 10 m road bridge at y 56..66; start and goal south, on either bank::

                    ~~~
                    ===     bridge, y 56..66
                    ~~~
      S             ~~~             G   y 20
"""
BRIDGE_TRIP = ((20.0, 20.0, 0.0), (180.0, 20.0, 0.0))

UNDERPASS = World(
    name="underpass",
    size_m=(200.0, 120.0, 30.0),
    resolution_m=1.0,
    obstacles=[
        box((95.0, 0.0, 0.0), (105.0, 55.0, 25.0)),
        box((95.0, 65.0, 0.0), (105.0, 120.0, 25.0)),
        box((95.0, 55.0, 5.0), (105.0, 65.0, 25.0)),  # over the 5 m high underpass
    ],
    no_fly=[box((90.0, 0.0, 6.0), (110.0, 120.0, 30.0))],
)
"""A 25 m block of buildings across the map with a 10 m wide, 5 m high underpass at
y 55..65, no-fly airspace over the block from 6 m up: the only way is the underpass::

      S             #N#              G   y 20
                    =N=   underpass, y 55..65
"""
UNDERPASS_TRIP = ((20.0, 20.0, 0.0), (180.0, 20.0, 0.0))

DEAD_END = World(
    name="dead_end",
    size_m=(100.0, 130.0, 30.0),
    resolution_m=1.0,
    obstacles=[
        box((30.0, 10.0, 0.0), (40.0, 100.0, 15.0)),
        box((50.0, 10.0, 0.0), (60.0, 100.0, 15.0)),
        box((30.0, 100.0, 0.0), (60.0, 104.0, 15.0)),  # the street's closed end
    ],
)
"""A street between two 15 m blocks, closed at its northern end; the start in the street,
the goal just beyond the closed end::

                  G          y 115
               #######       y 100..104
               ##   ##
               ## S ##       y 20
               ##   ##       y 10: the street opens south
"""
DEAD_END_TRIP = ((45.0, 20.0, 0.0), (45.0, 115.0, 0.0))

CAR_PARK = World(
    name="car_park",
    size_m=(200.0, 120.0, 30.0),
    resolution_m=1.0,
    obstacles=[box((20.0, 40.0, 4.0), (60.0, 80.0, 5.0))],  # the roof, 4 m up
    no_drive=[box((100.0, 0.0, 0.0), (110.0, 120.0, 0.0))],
)
"""A car park roofed at 4 m (no take-off below it); the goal across a river::

      +-------+
      |   S   |          ~          G   y 60
      +-------+          ~
"""
CAR_PARK_TRIP = ((40.0, 60.0, 0.0), (160.0, 60.0, 0.0))


def plan_batch(cases_file: str) -> int:
    """Run ``landair plan ... --json`` for every case of ``cases_file`` in this process.

    A case is a JSON line ``{"world": <world document>, "arguments": [...]}`` (the CLI
    arguments after ``--world FILE``). Prints one JSON line per case, ``{"index", "exit",
    "output"}``, flushed before the next case starts, so a case that kills the process with a
    signal is the one after the last line printed. The CLI is run in-process (``landair.cli``)
    so that hundreds of cases pay the interpreter and JIT start once.
    """
    import contextlib
    import io
    import json
    import tempfile
    from pathlib import Path

    from landair.cli import main

    with tempfile.TemporaryDirectory() as directory:
        world_file = Path(directory) / "world.json"
        for index, line in enumerate(Path(cases_file).read_text().splitlines()):
            case = json.loads(line)
            world_file.write_text(json.dumps(case["world"]))
            output = io.StringIO()
            with contextlib.redirect_stdout(output):
                code = main(["plan", "--world", str(world_file), *case["arguments"], "--json"])
            print(
                json.dumps({"index": index, "exit": code, "output": output.getvalue()}), flush=True
            )
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(plan_batch(sys.argv[1]))
