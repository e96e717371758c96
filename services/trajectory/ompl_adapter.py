"""OMPL adapter: geometric path planning for drive and fly segments (all OMPL idioms live here).

Drive segments are planned in OMPL's Dubins space (forward-only car, curvature bounded by the
minimum turning radius), fly segments in R^3. The validity callbacks receive plain floats and
return a Python ``bool`` (OMPL 2.0.1's nanobind bindings raise ``std::bad_cast`` on
``numpy.bool_``). A valid direct motion (Dubins curve, straight line) is taken without
planning; otherwise every call has a time limit, and a planner that finds no exact path in
time is reported as ``PlannerTimeout``. Each call re-seeds OMPL's seed generator
(``ou.RNG.setSeed``) and simplifies by a fixed number of vertex reductions instead of for a
time, so the same call gives the same path. ``oc.SST``/``oc.PDST`` have no Python
constructor in 2.0.1, so the geometric planners (RRTConnect, RRT, KPIECE1, LBKPIECE1,
BKPIECE1) are the menu.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from landlib.frames import wrap_angle
from services.trajectory.aliases import FloatArray, StateCheck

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

# OMPL's Python bindings have no type information mypy reads (no ``py.typed``), so its objects
# are ``Any`` under the name of what they are.
StateSpace = Any
"""An ``ob.StateSpace`` (Dubins or R^n)."""
State = Any
"""An ``ob.State`` allocated by its state space."""
SimpleSetup = Any
"""An ``og.SimpleSetup``."""
PathGeometric = Any
"""An ``og.PathGeometric`` (valid while its setup lives)."""


def _set_bounds(space: StateSpace, bounds: Bounds) -> None:
    low, high = bounds
    real_bounds = ob.RealVectorBounds(len(low))
    for axis, (lower, upper) in enumerate(zip(low, high, strict=True)):
        real_bounds.setLow(axis, float(lower))
        real_bounds.setHigh(axis, float(upper))
    space.setBounds(real_bounds)


@dataclass(frozen=True)
class PlannerCall:
    """How one planner call runs: which planner, its limits and resolutions, its seed."""

    planner: str
    time_limit_s: float
    simplify_steps: int
    """Vertex-reduction attempts after planning (fixed work, so the result is reproducible)."""
    step_m: float
    """Spacing (m) of the returned path's states."""
    check_step_m: float
    """Spacing (m) of the validity checks along a motion: a fraction of a cell."""
    seed: int
    """OMPL's root seed (> 0) for this call: the same call gives the same path."""


def _solve(
    setup: SimpleSetup, start: State, goal: State, bounds: Bounds, call: PlannerCall, what: str
) -> PathGeometric:
    """The path from ``start`` to ``goal`` with states ``call.step_m`` apart (the caller
    reads its states while it holds the path: they belong to it).

    The direct motion (a Dubins curve, a straight line) is taken when it is valid: it is the
    shortest path, the one an open field calls for, and needs no random sampling. Otherwise
    ``call.planner`` plans within its time limit and the path is simplified by a fixed number
    of vertex reductions. The planners stop at their first exact solution, so with the seeded
    ``setup`` (``_seeded_setup``) the path depends on the seed alone as long as the time limit
    is not reached.
    """
    information = setup.getSpaceInformation()
    extent = max(1e-6, math.dist(bounds[0], bounds[1]))
    information.setStateValidityCheckingResolution(min(0.5, call.check_step_m / extent))
    setup.setPlanner(_PLANNERS[call.planner](information))
    setup.setup()
    if information.checkMotion(start, goal):
        path = og.PathGeometric(information, start, goal)
    else:
        setup.solve(call.time_limit_s)
        if not setup.haveExactSolutionPath():
            raise PlannerTimeout(f"{call.planner} found no {what} path in {call.time_limit_s:g} s")
        path = setup.getSolutionPath()
        if call.simplify_steps:
            simplifier = setup.getPathSimplifier()
            simplifier.reduceVertices(path, call.simplify_steps)
            simplifier.collapseCloseVertices(path, call.simplify_steps)
    path.interpolate(max(2, math.ceil(path.length() / call.step_m) + 1))
    return path


def _seeded_setup(space: StateSpace, call: PlannerCall) -> SimpleSetup:
    """A ``SimpleSetup`` on ``space`` after re-seeding OMPL's seed generator with ``call.seed``.

    Every random number generator OMPL creates from here on (simplifier, planner, samplers)
    draws its seed from that generator, so the same call seeds them the same way each time.
    (OMPL logs that re-seeding after the first draw is not deterministic across threads; this
    adapter plans on one thread, and its log is off.)
    """
    ou.RNG.setSeed(call.seed)
    return og.SimpleSetup(space)


def plan_drive_path(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    bounds: Bounds,
    turning_radius_m: float,
    is_valid: StateCheck,
    call: PlannerCall,
) -> FloatArray:
    """A Dubins path from ``start`` to ``goal`` poses (x m, y m, yaw rad) as an N×3 array."""
    space = ob.DubinsStateSpace(turning_radius_m)
    _set_bounds(space, bounds)
    setup = _seeded_setup(space, call)
    setup.setStateValidityChecker(
        lambda state: bool(is_valid(state.getX(), state.getY(), state.getYaw()))
    )
    # OMPL's SO2 bounds are [-pi, pi): a heading of exactly +pi (a grid path heading west,
    # atan2(0, -1)) is out of bounds, and the planners drop such a start as invalid at once.
    start_state = space.allocState()
    start_state.setXY(*start[:2])
    start_state.setYaw(wrap_angle(start[2]))
    goal_state = space.allocState()
    goal_state.setXY(*goal[:2])
    goal_state.setYaw(wrap_angle(goal[2]))
    setup.setStartAndGoalStates(start_state, goal_state, 0.05)
    path = _solve(setup, start_state, goal_state, bounds, call, "drive")
    return np.array([(state.getX(), state.getY(), state.getYaw()) for state in path.getStates()])


def plan_fly_path(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    bounds: Bounds,
    is_valid: StateCheck,
    call: PlannerCall,
) -> FloatArray:
    """A path in R^3 from ``start`` to ``goal`` (m) as an N×3 array of points."""
    space = ob.RealVectorStateSpace(3)
    _set_bounds(space, bounds)
    setup = _seeded_setup(space, call)
    setup.setStateValidityChecker(lambda state: bool(is_valid(state[0], state[1], state[2])))
    start_state = space.allocState()
    goal_state = space.allocState()
    for axis in range(3):
        start_state[axis] = float(start[axis])
        goal_state[axis] = float(goal[axis])
    setup.setStartAndGoalStates(start_state, goal_state, 1e-6)
    path = _solve(setup, start_state, goal_state, bounds, call, "fly")
    return np.array([(state[0], state[1], state[2]) for state in path.getStates()])
