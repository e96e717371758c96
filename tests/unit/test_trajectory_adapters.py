"""The adapters on their own: FCL box checks, the grid broad phase, the CasADi problems."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.trajectory.casadi_adapter import AxisBounds, JerkSmoother, SpeedProfileSolver
from services.trajectory.fcl_adapter import CollisionModel
from services.trajectory.occupancy import body_discs, body_sphere_radius_m, sample_clearance
from services.trajectory.ompl_adapter import PlannerCall, plan_drive_path, plan_fly_path
from tests.unit.trajectory_support import generator, model, passage_world

BODY = (3.0, 1.6, 1.2)


def wall_model() -> CollisionModel:
    occupied = np.zeros((40, 20, 10), dtype=bool)
    occupied[20:22, 0:20, 0:5] = True
    return CollisionModel(occupied, 1.0, BODY)


def test_box_merging_keeps_a_wall_to_a_few_boxes():
    assert wall_model().box_count == 2


def test_yawed_box_against_a_wall():
    checker = wall_model()
    assert not checker.collides((18.0, 10.0, 0.0), 0.0)  # front at 19.5
    assert checker.collides((19.0, 10.0, 0.0), 0.0)  # front at 20.5
    assert not checker.collides((19.0, 10.0, 0.0), math.pi / 2)  # turned: half width 0.8
    assert not checker.collides((21.0, 10.0, 5.01), 0.0)  # above the wall
    assert checker.collides((21.0, 10.0, 4.9), 0.0)


def test_sphere_check():
    checker = wall_model()
    assert checker.collides_with_sphere((5.0, 5.0, 0.0), 0.0, (6.8, 5.0, 0.6), 0.4)
    assert not checker.collides_with_sphere((5.0, 5.0, 0.0), 0.0, (7.0, 5.0, 0.6), 0.4)


def test_body_discs_cover_the_box():
    offsets, radius = body_discs(3.0, 1.6)
    corners = [(1.5, 0.8), (1.5, -0.8), (-1.5, 0.8), (-1.5, -0.8), (0.5, 0.8)]
    for x, y in corners:
        assert min(math.hypot(x - offset, y) for offset in offsets) <= radius + 1e-9


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(20.0, 40.0),
    y=st.floats(5.0, 25.0),
    z=st.floats(0.0, 12.0),
    yaw=st.floats(-math.pi, math.pi),
)
def test_grid_broad_phase_never_skips_a_collision(x, y, z, yaw):
    world_model = model(passage_world())
    resolution = world_model.grid.resolution_m
    centre = np.array([[x, y, z + BODY[2] / 2]])
    clearance = sample_clearance(world_model.context.clearance.air, resolution, centre)[0]
    is_skipped = clearance - 1.24 * resolution > body_sphere_radius_m(generator().vehicle)
    if is_skipped:
        assert not world_model.collision.collides((x, y, z), yaw)


def test_speed_profile_respects_caps_and_accelerations():
    solver = SpeedProfileSolver(100)
    caps = np.full(100, 6.0)
    caps[50] = 1.0
    step = 0.5
    speeds = solver.solve(step, caps, 1.5, 2.0, 0.0, 0.0)
    assert speeds[0] == 0.0 and speeds[-1] == 0.0
    assert np.all(speeds <= caps + 1e-6)
    acceleration = np.diff(speeds**2) / (2 * step)
    assert acceleration.max() <= 1.5 + 1e-6
    assert acceleration.min() >= -2.0 - 1e-6
    assert speeds.max() > 5.9  # it is the fastest profile, not just a feasible one


def test_jerk_smoother_moves_rest_to_rest_within_limits():
    knots = 40
    smoother = JerkSmoother(knots)
    step = 0.5
    reference = np.linspace(0.0, 20.0, knots + 1)
    free = np.full(knots + 1, np.inf)
    position_low, position_high = -free.copy(), free.copy()
    position_low[-1] = position_high[-1] = 20.0
    velocity = np.full(knots + 1, 3.0)
    acceleration = np.full(knots + 1, 1.0)
    for bound in (velocity, acceleration):
        bound[-1] = 0.0
    bounds = AxisBounds(
        position_low,
        position_high,
        -velocity,
        velocity,
        -acceleration,
        acceleration,
        np.full(knots, -1.0),
        np.full(knots, 1.0),
    )
    jerks = smoother.solve(step, np.zeros(3), reference, bounds, 1.0, 0.05)
    offset, matrix = smoother.condensed(step, np.zeros(3))
    states = (offset + matrix @ jerks).reshape(3, knots + 1)
    assert abs(states[0, -1] - 20.0) < 1e-6
    assert abs(states[1, -1]) < 1e-6 and abs(states[2, -1]) < 1e-6
    assert np.abs(states[1]).max() <= 3.0 + 1e-6
    assert np.abs(states[2]).max() <= 1.0 + 1e-6
    assert np.abs(jerks).max() <= 1.0 + 1e-6


def planner_call(seed: int) -> PlannerCall:
    return PlannerCall("RRT", 0.5, 20, 0.1, 0.1, seed)


def wall_with_a_gap(x: float, y: float, z: float) -> bool:
    """Free space except a wall across x = 4..6 below y = 8."""
    return not (4.0 < x < 6.0 and y < 8.0)


def test_a_free_straight_line_is_flown_directly_without_sampling():
    path = plan_fly_path(
        (1.0, 1.0, 1.0), (9.0, 9.0, 1.0), ((0, 0, 0), (10, 10, 2)), lambda *_: True, planner_call(3)
    )
    assert np.allclose(path[0], (1.0, 1.0, 1.0)) and np.allclose(path[-1], (9.0, 9.0, 1.0))
    direction = (path[-1] - path[0]) / np.linalg.norm(path[-1] - path[0])
    offsets = path - path[0]
    assert np.abs(offsets - np.outer(offsets @ direction, direction)).max() < 1e-9


def test_the_same_seed_plans_the_same_path_another_seed_another():
    def plan(seed: int) -> np.ndarray:
        return plan_fly_path(
            (1.0, 1.0, 1.0),
            (9.0, 1.0, 1.0),
            ((0, 0, 0), (10, 10, 2)),
            wall_with_a_gap,
            planner_call(seed),
        )

    first = plan(5)
    assert np.array_equal(plan(5), first)
    assert not np.array_equal(plan(6), first)
    assert first[:, 1].max() > 8.0  # around the wall


def test_a_drive_ends_at_its_goal_pose():
    path = plan_drive_path(
        (1.0, 5.0, 0.0),
        (19.0, 8.0, 0.0),
        ((0, 0), (20, 12)),
        4.0,
        lambda *_: True,
        planner_call(1),
    )
    assert math.dist(path[-1, :2], (19.0, 8.0)) < 1e-6
    assert abs(path[-1, 2]) < 1e-6


def test_a_drive_heading_exactly_west_is_planned():
    # A grid path heading west has the heading atan2(0, -1) = +pi, which OMPL's SO2 bounds
    # ([-pi, pi)) exclude: the planners dropped such a start as invalid at once (the city's
    # way back, every piece after a westward one). A wall across the way forces sampling.
    def wall_with_a_gap_west(x: float, y: float, yaw: float) -> bool:
        return not (14.0 < x < 16.0 and y < 12.0)

    path = plan_drive_path(
        (25.0, 5.0, math.pi),
        (5.0, 5.0, math.pi),
        ((0, 0), (30, 20)),
        3.66,
        wall_with_a_gap_west,
        planner_call(1),
    )
    assert math.dist(path[0, :2], (25.0, 5.0)) < 1e-6
    assert math.dist(path[-1, :2], (5.0, 5.0)) < 1e-6
    assert all(wall_with_a_gap_west(*state) for state in path)
    assert path[:, 1].max() > 12.0  # round the wall
