"""The simulator refuses what it cannot load, and its SLCAN line codec rejects bad lines."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.sim.can_endpoint import format_frame_line, parse_frame_line
from services.sim.simulation import Simulation, SimulatorError, SimulatorSettings, load_world
from tests.vehicle_support import VEHICLE


def test_missing_world_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(SimulatorError, match="cannot read world file .*nope.json"):
        load_world(tmp_path / "nope.json")


def test_world_that_is_not_json_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text("{ not json")
    with pytest.raises(SimulatorError, match="bad.json: world is not valid JSON"):
        load_world(path)


def test_world_with_an_unknown_key_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "typo.json"
    path.write_text('{"name":"x","size_m":[10,10,10],"resolution_m":1.0,"obstacels":[]}')
    with pytest.raises(SimulatorError, match="obstacels"):
        Simulation(SimulatorSettings(world_path=str(path)), VEHICLE)


def test_start_outside_drivable_ground_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "small.json"
    path.write_text('{"name":"x","size_m":[10,10,10],"resolution_m":1.0}')
    with pytest.raises(SimulatorError, match="not on drivable ground"):
        Simulation(SimulatorSettings(world_path=str(path), start_m=(20.0, 20.0)), VEHICLE)


def test_world_placed_on_a_pole_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "pole.json"
    path.write_text(
        '{"name":"x","size_m":[10,10,10],"resolution_m":1.0,"origin_geodetic":[90,0,0]}'
    )
    with pytest.raises(SimulatorError, match="world 'x': origin_geodetic latitude must be in"):
        Simulation(SimulatorSettings(world_path=str(path)), VEHICLE)


def test_slcan_line_round_trip_and_errors() -> None:
    line = format_frame_line(0x100, bytes(range(8)))
    assert line == b"t10080001020304050607\r"
    assert parse_frame_line(line[:-1]) == (0x100, bytes(range(8)))
    for bad in (b"t1008000102", b"t10090011223344556677889900", b"x", b"tZZZ0", b"t1001GG"):
        with pytest.raises(ValueError):
            parse_frame_line(bad)
    with pytest.raises(ValueError):
        format_frame_line(0x800, b"")
