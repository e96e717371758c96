"""OMPL adapter: geometric path planning for drive and fly segments (all OMPL idioms live here).

Drive segments are planned in OMPL's Dubins space (forward-only car, curvature bounded by the
minimum turning radius), fly segments in R^3. The validity callbacks receive plain floats and
return a Python ``bool`` (OMPL 2.0.1's nanobind bindings raise ``std::bad_cast`` on
``numpy.bool_``). Every call has a time limit; a planner that finds no exact path in time is
reported as ``PlannerTimeout``. ``oc.SST``/``oc.PDST`` have no Python constructor in 2.0.1,
so the geometric planners (RRTConnect, RRT, KPIECE1, LBKPIECE1, BKPIECE1) are the menu.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

# Planner chatter would flood the service log at 8 candidates per request; failures come back
# as return values instead.
ou.setLogLevel(ou.LOG_NONE)

_PLANNERS = {
    "RRTConnect": og.RRTConnect,
    "RRT": og.RRT,
    "KPIECE1": og.KPIECE1,
    "LBKPIECE1": og.LBKPIECE1,
    "BKPIECE1": og.BKPIECE1,
}


class PlannerTimeout(Exception):
    """The planner found no exact path within its time limit."""


Bounds = tuple[tuple[float, ...], tuple[float, ...]]


def _set_bounds(space, bounds: Bounds) -> None:
    low, high = bounds
    real_bounds = ob.RealVectorBounds(len(low))
    for axis, (lower, upper) in enumerate(zip(low, high, strict=True)):
        real_bounds.setLow(axis, float(lower))
        real_bounds.setHigh(axis, float(upper))
    space.setBounds(real_bounds)


def _solve(
    setup,
    planner: str,
    bounds: Bounds,
    step_m: float,
    check_step_m: float,
    time_limit_s: float,
    simplify_time_s: float,
    what: str,
):
    """Run ``planner`` on ``setup``; return the simplified path interpolated every ``step_m``.

    Motions are checked every ``check_step_m`` (m), a fraction of a cell so that no wall is
    jumped over.
    """
    information = setup.getSpaceInformation()
    extent = max(1e-6, math.dist(bounds[0], bounds[1]))
    information.setStateValidityCheckingResolution(min(0.5, check_step_m / extent))
    setup.setPlanner(_PLANNERS[planner](information))
    setup.solve(time_limit_s)
    if not setup.haveExactSolutionPath():
        raise PlannerTimeout(f"{planner} found no {what} path in {time_limit_s:g} s")
    setup.simplifySolution(simplify_time_s)
    path = setup.getSolutionPath()
    path.interpolate(max(2, math.ceil(path.length() / step_m) + 1))
    return path.getStates()


def plan_drive_path(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    bounds: Bounds,
    turning_radius_m: float,
    is_valid: Callable[[float, float, float], bool],
    planner: str,
    time_limit_s: float,
    simplify_time_s: float,
    step_m: float,
    check_step_m: float,
) -> np.ndarray:
    """A Dubins path from ``start`` to ``goal`` poses (x m, y m, yaw rad) as an N×3 array."""
    space = ob.DubinsStateSpace(turning_radius_m)
    _set_bounds(space, bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(
        lambda state: bool(is_valid(state.getX(), state.getY(), state.getYaw()))
    )
    start_state = space.allocState()
    start_state.setXY(*start[:2])
    start_state.setYaw(start[2])
    goal_state = space.allocState()
    goal_state.setXY(*goal[:2])
    goal_state.setYaw(goal[2])
    setup.setStartAndGoalStates(start_state, goal_state, 0.05)
    states = _solve(
        setup, planner, bounds, step_m, check_step_m, time_limit_s, simplify_time_s, "drive"
    )
    return np.array([(state.getX(), state.getY(), state.getYaw()) for state in states])


def plan_fly_path(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    bounds: Bounds,
    is_valid: Callable[[float, float, float], bool],
    planner: str,
    time_limit_s: float,
    simplify_time_s: float,
    step_m: float,
    check_step_m: float,
) -> np.ndarray:
    """A path in R^3 from ``start`` to ``goal`` (m) as an N×3 array of points."""
    space = ob.RealVectorStateSpace(3)
    _set_bounds(space, bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(lambda state: bool(is_valid(state[0], state[1], state[2])))
    start_state = space.allocState()
    goal_state = space.allocState()
    for axis in range(3):
        start_state[axis] = float(start[axis])
        goal_state[axis] = float(goal[axis])
    setup.setStartAndGoalStates(start_state, goal_state, 1e-6)
    states = _solve(
        setup, planner, bounds, step_m, check_step_m, time_limit_s, simplify_time_s, "fly"
    )
    return np.array([(state[0], state[1], state[2]) for state in states])
