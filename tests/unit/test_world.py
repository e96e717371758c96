"""World files validate with messages that name the problem; rasterisation is exact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from landlib.world import rasterise
from schemas.world import WorldError, decode_world

ROOT = Path(__file__).resolve().parents[2]


def world_document(**changes: object) -> str:
    document: dict[str, object] = {
        "name": "tiny",
        "size_m": [10.0, 6.0, 4.0],
        "resolution_m": 1.0,
        "obstacles": [],
    }
    document.update(changes)
    return json.dumps(document)


def test_unknown_key_is_rejected_by_name() -> None:
    with pytest.raises(WorldError, match="unknown field `colour`"):
        decode_world(world_document(colour="red"))


def test_box_with_negative_size_is_rejected() -> None:
    box = {"type": "box", "min_m": [5.0, 0.0, 0.0], "max_m": [4.0, 2.0, 2.0]}
    with pytest.raises(WorldError, match=r"obstacles\[0\]: box has negative size on x"):
        decode_world(world_document(obstacles=[box]))


def test_cell_size_of_zero_is_rejected() -> None:
    with pytest.raises(WorldError, match=r"resolution_m"):
        decode_world(world_document(resolution_m=0.0))


def test_size_not_a_whole_number_of_cells_is_rejected() -> None:
    with pytest.raises(WorldError, match=r"size_m\[0\] = 10.5 is not a whole number"):
        decode_world(world_document(size_m=[10.5, 6.0, 4.0]))


def test_unknown_shape_type_is_rejected() -> None:
    with pytest.raises(WorldError, match="Invalid value 'sphere'"):
        decode_world(world_document(obstacles=[{"type": "sphere"}]))


def test_not_json_is_rejected() -> None:
    with pytest.raises(WorldError, match="not valid JSON"):
        decode_world("{name: tiny")


def test_box_rasterises_to_its_cells_and_inflates_sideways_and_up() -> None:
    box = {"type": "box", "min_m": [3.0, 2.0, 0.0], "max_m": [5.0, 4.0, 2.0]}
    world = decode_world(world_document(obstacles=[box]))
    bare = rasterise(world, 0.0)
    assert bare.shape == (10, 6, 4)
    assert np.argwhere(bare.occupied[:, :, 0]).tolist() == [[3, 2], [3, 3], [4, 2], [4, 3]]
    assert bare.occupied[3, 2, :].tolist() == [True, True, False, False]
    inflated = rasterise(world, 1.0)
    # one cell wider on each side, one cell higher, uninflated occupancy unchanged
    assert np.argwhere(inflated.blocked[:, 3, 0]).ravel().tolist() == [2, 3, 4, 5]
    assert inflated.blocked[3, 2, :].tolist() == [True, True, True, False]
    assert (inflated.occupied == bare.occupied).all()


def test_cylinder_no_drive_and_no_fly() -> None:
    world = decode_world(
        world_document(
            obstacles=[
                {"type": "cylinder", "center_m": [5.0, 3.0], "radius_m": 0.9, "height_m": 1.0}
            ],
            no_drive=[{"type": "box", "min_m": [0.0, 0.0, 0.0], "max_m": [2.0, 6.0, 0.0]}],
            no_fly=[{"type": "box", "min_m": [8.0, 0.0, 1.0], "max_m": [10.0, 6.0, 4.0]}],
        )
    )
    grid = rasterise(world, 0.0)
    assert np.argwhere(grid.occupied[:, :, 0]).tolist() == [[4, 2], [4, 3], [5, 2], [5, 3]]
    assert grid.occupied[4, 2, :].tolist() == [True, False, False, False]
    assert not grid.drivable[0:2, :].any() and grid.drivable[2, 0]
    assert not grid.blocked[:2, :, 1:].any(), "no-drive is free in the air"
    assert grid.no_fly[8:, :, 1:].all() and not grid.no_fly[8:, :, 0].any()
    assert grid.drivable[9, 0], "a geofence from z = 1 m leaves the road open"


@pytest.mark.parametrize("name", ["river", "walls", "city"])
def test_shipped_worlds_load(name: str) -> None:
    world = decode_world((ROOT / "worlds" / f"{name}.json").read_bytes())
    grid = rasterise(world, 1.0)
    assert grid.drivable.sum() > 0


def test_river_has_no_bridge() -> None:
    world = decode_world((ROOT / "worlds" / "river.json").read_bytes())
    grid = rasterise(world, 1.0)
    river_columns = [i for i in range(grid.shape[0]) if not grid.drivable[i, :].any()]
    # The river's cells 95..114, and the cell either side within the 1 m radius of its banks.
    assert river_columns == list(range(94, 116))


def test_a_no_drive_area_grows_by_the_vehicle_radius_as_an_obstacle_does() -> None:
    # A river at x 4..6 m across a 10 x 6 m world: with a 1.5 m radius the car's centre keeps
    # off the cells that reach within 1.5 m of it (x 2.5..7.5 m: cells 2..7).
    world = decode_world(
        world_document(
            no_drive=[{"type": "box", "min_m": [4.0, 0.0, 0.0], "max_m": [6.0, 6.0, 0.0]}]
        )
    )
    assert [i for i in range(10) if not rasterise(world, 0.0).drivable[i, 0]] == [4, 5]
    grid = rasterise(world, 1.5)
    assert [i for i in range(10) if not grid.drivable[i, 0]] == [2, 3, 4, 5, 6, 7]
    assert not grid.blocked.any(), "the grown river stays open in the air"
