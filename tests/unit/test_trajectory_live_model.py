"""Trajectory's model of the live map: the world's own model with perception's sensed cells
added, not rebuilt, answers every check as a model built whole from the same grid would."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from landlib.live_map import with_sensed
from landlib.world import rasterise
from schemas.world import Box, Cylinder, World
from services.trajectory.config import TrajectorySettings
from services.trajectory.fcl_adapter import CollisionModel
from services.trajectory.generate import TrajectoryGenerator
from services.trajectory.occupancy import SENSED_REACH_M, compute_clearance
from tests.vehicle_support import VEHICLE

# 60 x 12 x 8 cells of 1 m: a building in the west, a post and a no-fly box in the east, so
# that sensed cells in the west lie beyond the reach from the east end.
WORLD = World(
    name="street",
    size_m=(60.0, 12.0, 8.0),
    resolution_m=1.0,
    obstacles=[
        Box(min_m=(4.0, 0.0, 0.0), max_m=(9.0, 3.0, 6.0)),
        Cylinder(center_m=(50.0, 9.0), radius_m=1.0, height_m=4.0),
    ],
    no_fly=[Box(min_m=(40.0, 0.0, 5.0), max_m=(46.0, 4.0, 8.0))],
)
GENERATOR = TrajectoryGenerator(TrajectorySettings(), VEHICLE)
BODY = (VEHICLE.body.length_m, VEHICLE.body.width_m, VEHICLE.body.height_m)


@settings(max_examples=25, deadline=None)
@given(
    st.sets(st.tuples(st.integers(0, 59), st.integers(0, 11), st.integers(0, 7)), max_size=8),
    st.lists(
        st.tuples(
            st.floats(0.0, 60.0),
            st.floats(0.0, 12.0),
            st.floats(0.0, 6.0),
            st.floats(-math.pi, math.pi),
        ),
        min_size=20,
        max_size=20,
    ),
)
def test_the_sensed_model_checks_as_one_built_whole(
    cells: set[tuple[int, int, int]], poses: list[tuple[float, float, float, float]]
) -> None:
    sensed = np.zeros((60, 12, 8), dtype=bool)
    for cell in cells:
        sensed[cell] = True
    live = GENERATOR.sensed_model(WORLD, sensed)
    whole = with_sensed(rasterise(WORLD, 0.0), sensed, 0.0)
    for mask in ("occupied", "no_fly", "blocked", "drivable"):
        assert np.array_equal(getattr(live.grid, mask), getattr(whole, mask)), mask
    # The clearances agree up to the reach (every check compares with less than it).
    clearance = compute_clearance(whole)
    for layer in ("ground", "air"):
        ours = np.minimum(getattr(live.context.clearance, layer), SENSED_REACH_M)
        theirs = np.minimum(getattr(clearance, layer), SENSED_REACH_M)
        assert np.allclose(ours, theirs, atol=1e-5), layer
    reference = CollisionModel(whole.occupied | whole.no_fly, 1.0, BODY)
    for x, y, z, yaw in poses:
        assert live.collision.collides((x, y, z), yaw) == reference.collides((x, y, z), yaw)


def test_a_sensed_layer_reuses_the_worlds_model_and_an_empty_one_is_it() -> None:
    built_in = GENERATOR.world_model(WORLD)
    assert GENERATOR.sensed_model(WORLD, np.zeros((60, 12, 8), dtype=bool)) is built_in
    sensed = np.zeros((60, 12, 8), dtype=bool)
    sensed[30, 6, 0:3] = True  # a post in the middle of the street
    live = GENERATOR.sensed_model(WORLD, sensed)
    assert live.collision.box_count == built_in.collision.box_count + 1
    assert live.collision.collides((30.5, 6.5, 0.0), 0.0)
    assert not built_in.collision.collides((30.5, 6.5, 0.0), 0.0)
    # Beyond the reach the world's clearance stands: the east end is 29 m from the post.
    assert live.context.clearance.air[59, 6, 2] == built_in.context.clearance.air[59, 6, 2]
    assert live.context.clearance.ground[31, 6] == 0.5  # one cell from the post's centre
