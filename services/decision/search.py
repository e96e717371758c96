"""Compiled graph searches on the rasterised grid (claim 1 s2/s3, figs. 3 and 4) and baselines.

All searches work in *cell units* (one unit = one resolution step); the planner converts
metres to cells. Node index ``n = (i * ny + j) * nz + k`` is the flat index of
``Grid.blocked``; ground nodes are those with ``k = 0``.

Speed: every kernel is ``numba.njit(cache=True, nogil=True)`` (without the GIL, so that a
long search of an inline world on decision's worker thread does not starve the live map's
queries and the mission loop of the interpreter), works on arrays that a ``SearchSpace``
allocates once per grid and reuses for every query (a generation stamp replaces clearing),
and keeps its open list in a binary heap of packed ``int64`` keys: the high 32 bits are the
IEEE bits of ``float32(f)`` (monotonic for f >= 0), the low 32 bits the node index, so no
Python object exists per node. Kernels run in chunks of expansions and return ``PAUSED`` so
that the caller can check the wall-clock budget (numba has no clock); their state lives in two
small arrays, so a paused search resumes exactly where it stopped.

Move rules, shared by every search so that their costs are comparable:

- on the ground, 8-connected over drivable cells; a diagonal step needs both orthogonal
  cells drivable (no cutting corners of obstacles);
- in the air (k >= 1, k <= k_max), 26-connected over cells that are not blocked; only the
  target cell is tested (obstacles are inflated by the vehicle radius, rounded outward);
- below the lowest cruise layer ``k_min`` (the vehicle's ``minimum_cruise_altitude_m``,
  at least layer 1) only vertically: take-off climbs straight up from ``(i, j, 0)`` to
  ``(i, j, k_min)`` and landing descends straight down onto a drivable ``(i, j, 0)``.
  *Reading:* the patent's 3D A* would move diagonally off the ground, but the vehicle takes
  off and lands vertically (design §7) and cruises no lower than its minimum altitude, and a
  "flight" along layer 0 would be driving, so the air searches never move along layer 0;
- a take-off needs the ground cell's ``takeoff_allowed`` flag (its column is free up to
  ``k_min`` and the plan has not used it yet, see ``planner``).

Readings of the patent taken here (see also ``docs/decision.md``):

- fig. 3, ``H_new`` is the smallest heuristic among the neighbours generated (or improved) in
  this loop; a loop that generates no neighbour counts as not improving (``H_new = inf``).
  The tie ``H_new == H_min`` resets the count (the pseudo-code's ``else`` branch).
- fig. 3, the take-off point is the node of H_min among the nodes with free air above them
  (a node under a bridge or a forbidden column cannot take off); in the open the two agree.
  The count itself follows fig. 3 over all generated nodes.
- fig. 3, when the ground open list runs empty before ``count > thre`` (a closed courtyard)
  the search also decides to take off at the ``H_min`` node: the patent does not cover it
  and that node is the best place to leave from.
- fig. 4, ``H = H_2D + |z_dummy - z|`` with ``z_curr`` the height of the node being expanded
  and ``z`` the neighbour's (line 12 writes ``z_curr``, which would make the vertical term
  the same for every neighbour and the stages meaningless). ``H_2D0`` starts at the take-off
  node's ``H_2D`` and is raised by every *expanded* node whose ``H_2D`` is larger ("the
  node being searched", [0068]); raising it on every generated neighbour would count the
  neighbours behind the take-off point as progress and land before the obstacle is passed.
  A neighbour's ``ΔH`` may then be negative, which is the climb stage. The gap
  ``ΔH = C_landing`` that lines 7 and 9 both leave out belongs to the landing stage.
- fig. 4, the landing point is the first drivable ground node *popped* from the open list
  (ground nodes are pushed only in the landing stage, and only in a ground component whose
  ``landing_allowed`` flag is set), so landing competes on F like any other node. The
  patent's searches are greedy (Manhattan over Euclidean steps, a state-dependent H); a
  closed node is never reopened.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

from landlib.world import Grid

FOUND = 1
"""The goal node was popped."""
TAKEOFF = 2
"""The ground search decided to take off (fig. 3); the node is the take-off point."""
LANDED = 3
"""The modified 3D search popped a drivable ground node (fig. 4); the node is the landing point."""
EXHAUSTED = 4
"""The open list ran empty: no path under the move rules."""
PAUSED = 5
"""The chunk of expansions is used up; call again to resume."""
GROW = 6
"""The heap is nearly full; grow it and call again to resume."""
BUDGET = 7
"""Reported by ``SearchSpace`` (not a kernel): the node or time budget ran out."""

GROUND_PATENT = 0
"""Ground search of s2: Manhattan H (formula [0065]) with the take-off decision of fig. 3."""
GROUND_SHORTEST = 1
"""Ground-only baseline: octile H (admissible), no take-off decision."""
AIR_PLAIN = 0
"""Plain 26-connected 3D A*, Euclidean H, to the goal."""
AIR_MODIFIED = 1
"""The modified 3D A* of fig. 4, ending at the first drivable ground node of the landing stage."""

BoolArray = npt.NDArray[np.bool_]
"""Per node or per ground cell: ``blocked``, ``drivable`` (flattened ``Grid`` arrays)."""
FlagArray = npt.NDArray[np.uint8]
"""Per ground cell or per component label: ``takeoff_allowed``, ``landing_allowed`` (0 or 1)."""
Int32Array = npt.NDArray[np.int32]
"""Per node or per ground cell: ``parent``, ``stamp``, component labels; the key buffer."""
Int64Array = npt.NDArray[np.int64]
"""The heap of packed keys, the integer search state, paths of flat node indices."""
Float32Array = npt.NDArray[np.float32]
"""Per node: ``g`` (cost so far, cells or J); the key buffer."""
Float64Array = npt.NDArray[np.float64]
"""The floating search state (heuristics in cells)."""
Integer = int | np.int64
"""A node index or cell offset: a Python ``int`` from a caller, ``np.int64`` when computed
from the heap's keys (inside a compiled kernel both are int64)."""
KernelArgument = npt.NDArray[Any] | int | float
"""One leading argument of a kernel, the part that ``SearchSpace.run`` passes through."""
Kernel = Callable[..., int]
"""A search kernel: ``kernel(*arguments, heap, g, parent, stamp, generation, state_int,
state_float, chunk, float_buffer, int_buffer) -> status``. ``Callable[..., int]`` because the
leading arguments differ per kernel and a parameter list cannot be typed by its tail."""

_SQRT2 = np.sqrt(2.0)
_LOW32 = np.int64(0xFFFFFFFF)

# State array layout (int64 ``state_int`` and float64 ``state_float``), kept between chunks.
_STARTED, _HEAP_SIZE, _EXPANDED, _COUNT, _TAKEOFF_NODE, _RESULT_NODE = 0, 1, 2, 3, 4, 5
_H_MIN, _H_2D0, _H_TAKEOFF = 0, 1, 2


@njit(cache=True, nogil=True, inline="always")
def _key(f: float, node: Integer, float_buffer: Float32Array, int_buffer: Int32Array) -> np.int64:
    float_buffer[0] = f
    return (np.int64(int_buffer[0]) << 32) | np.int64(node)


@njit(cache=True, nogil=True)
def _push(heap: Int64Array, size: int, key: np.int64) -> int:
    position = size
    while position > 0:
        up = (position - 1) >> 1
        if heap[up] <= key:
            break
        heap[position] = heap[up]
        position = up
    heap[position] = key
    return size + 1


@njit(cache=True, nogil=True)
def _pop(heap: Int64Array, size: int) -> tuple[np.int64, int]:
    top = heap[0]
    size -= 1
    last = heap[size]
    position = 0
    while True:
        child = 2 * position + 1
        if child >= size:
            break
        if child + 1 < size and heap[child + 1] < heap[child]:
            child += 1
        if heap[child] >= last:
            break
        heap[position] = heap[child]
        position = child
    if size > 0:
        heap[position] = last
    return top, size


@njit(cache=True, nogil=True)
def ground_search(drivable: BoolArray, takeoff_allowed: FlagArray, nx: int, ny: int, nz: int,
                  start: int, goal: int, goal_k: int, direct_cells: float, kind: int,
                  threshold: int, bound: float, heap: Int64Array, g: Float32Array,
                  parent: Int32Array, stamp: Int32Array, generation: int, state_int: Int64Array,
                  state_float: Float64Array, chunk: int, float_buffer: Float32Array,
                  int_buffer: Int32Array) -> int:
    """2D A* over drivable ground nodes from ``start`` toward ``goal`` (flat node indices).

    ``kind`` GROUND_PATENT: Manhattan H, fig. 3 take-off decision with ``threshold`` loops;
    a goal in the air (``goal_k > 0``) is approached on the ground until a popped node is
    closer than ``direct_cells`` to it, where the vehicle takes off for the direct flight.
    GROUND_SHORTEST: octile H, ends only at the goal; nodes whose F would exceed ``bound``
    (cells) are not generated, so a goal dearer than that is EXHAUSTED. A take-off point is
    a node whose ``takeoff_allowed[i * ny + j]`` is set. Returns a status code.
    """
    open_mark = 2 * generation
    closed_mark = open_mark + 1
    goal_cell = goal // nz
    goal_i = goal_cell // ny
    goal_j = goal_cell % ny
    if state_int[_STARTED] == 0:
        g[start] = 0.0
        parent[start] = -1
        stamp[start] = open_mark
        start_cell = start // nz
        # Annotated because the loop below reassigns them from heap nodes (np.int64).
        dx: Integer = abs(goal_i - start_cell // ny)
        dy: Integer = abs(goal_j - start_cell % ny)
        state_int[_HEAP_SIZE] = _push(heap, 0, _key(0.0, start, float_buffer, int_buffer))
        state_int[_STARTED] = 1
        state_int[_COUNT] = 0
        state_float[_H_MIN] = dx + dy
        state_int[_TAKEOFF_NODE] = -1
        state_float[_H_TAKEOFF] = np.inf
        if takeoff_allowed[start // nz]:
            state_int[_TAKEOFF_NODE] = start
            state_float[_H_TAKEOFF] = dx + dy
    size = state_int[_HEAP_SIZE]
    row = ny * nz
    done = 0
    status = EXHAUSTED
    while size > 0:
        if done >= chunk:
            status = PAUSED
            break
        if size + 9 > heap.shape[0]:
            status = GROW
            break
        key, size = _pop(heap, size)
        node = key & _LOW32
        if stamp[node] == closed_mark:
            continue
        stamp[node] = closed_mark
        done += 1
        cell = node // nz
        i = cell // ny
        j = cell % ny
        if node == goal:
            state_int[_RESULT_NODE] = node
            status = FOUND
            break
        if goal_k > 0 and kind == GROUND_PATENT:
            dx = goal_i - i
            dy = goal_j - j
            if (np.sqrt(dx * dx + dy * dy + goal_k * goal_k) < direct_cells
                    and takeoff_allowed[cell]):
                state_int[_RESULT_NODE] = node
                status = TAKEOFF
                break
        g_node = g[node]
        h_new = np.inf
        for di in range(-1, 2):
            ii = i + di
            if ii < 0 or ii >= nx:
                continue
            for dj in range(-1, 2):
                if di == 0 and dj == 0:
                    continue
                jj = j + dj
                if jj < 0 or jj >= ny:
                    continue
                if not drivable[ii * ny + jj]:
                    continue
                step = 1.0
                if di != 0 and dj != 0:
                    if not drivable[ii * ny + j] or not drivable[i * ny + jj]:
                        continue
                    step = _SQRT2
                neighbour = node + di * row + dj * nz
                mark = stamp[neighbour]
                if mark == closed_mark:
                    continue
                g_new = g_node + step
                if mark == open_mark and g_new >= g[neighbour]:
                    continue
                dx = abs(goal_i - ii)
                dy = abs(goal_j - jj)
                if kind == GROUND_PATENT:
                    h = float(dx + dy)
                else:
                    h = dx + dy + (_SQRT2 - 2.0) * min(dx, dy)
                    if g_new + h > bound:
                        continue
                g[neighbour] = g_new
                parent[neighbour] = node
                stamp[neighbour] = open_mark
                size = _push(heap, size, _key(g_new + h, neighbour, float_buffer, int_buffer))
                h_new = min(h_new, h)
                if h < state_float[_H_TAKEOFF] and takeoff_allowed[ii * ny + jj]:
                    state_float[_H_TAKEOFF] = h
                    state_int[_TAKEOFF_NODE] = neighbour
        if kind == GROUND_PATENT:
            # Fig. 3: count loops whose new heuristic does not beat the best so far.
            if h_new > state_float[_H_MIN]:
                state_int[_COUNT] += 1
            else:
                state_int[_COUNT] = 0
                state_float[_H_MIN] = h_new
            if state_int[_COUNT] > threshold:
                state_int[_RESULT_NODE] = state_int[_TAKEOFF_NODE]
                status = TAKEOFF
                break
    if status == EXHAUSTED and kind == GROUND_PATENT:
        state_int[_RESULT_NODE] = state_int[_TAKEOFF_NODE]
        status = TAKEOFF
    if status == TAKEOFF and state_int[_RESULT_NODE] < 0:
        status = EXHAUSTED
    state_int[_HEAP_SIZE] = size
    state_int[_EXPANDED] += done
    return status


@njit(cache=True, nogil=True)
def air_search(blocked: BoolArray, drivable: BoolArray, component: Int32Array,
               landing_allowed: FlagArray, nx: int, ny: int, nz: int, k_min: int, k_max: int,
               start: int, goal: int, kind: int, escape_cells: float, landing_cells: float,
               climb_bias_cells: float, heap: Int64Array, g: Float32Array, parent: Int32Array,
               stamp: Int32Array, generation: int, state_int: Int64Array,
               state_float: Float64Array, chunk: int, float_buffer: Float32Array,
               int_buffer: Int32Array) -> int:
    """3D A* in the air from ``start`` (flat index, on the ground or in the air).

    ``kind`` AIR_PLAIN: Euclidean H, path length cost, ends at ``goal``.
    AIR_MODIFIED: the H of fig. 4 with stages set by ``escape_cells`` (C_escape) and
    ``landing_cells`` (C_landing) and the climb bias ``climb_bias_cells`` (ε); ends at the
    goal or at the first drivable ground node popped (LANDED) whose ground component
    (``component[i * ny + j]``) has ``landing_allowed`` set. Horizontal moves only at layers
    ``k_min`` to ``k_max``. Returns a status code.
    """
    open_mark = 2 * generation
    closed_mark = open_mark + 1
    goal_k = goal % nz
    goal_cell = goal // nz
    goal_i = goal_cell // ny
    goal_j = goal_cell % ny
    if state_int[_STARTED] == 0:
        g[start] = 0.0
        parent[start] = -1
        stamp[start] = open_mark
        start_cell = start // nz
        state_float[_H_2D0] = abs(goal_i - start_cell // ny) + abs(goal_j - start_cell % ny)
        state_int[_HEAP_SIZE] = _push(heap, 0, _key(0.0, start, float_buffer, int_buffer))
        state_int[_STARTED] = 1
    size = state_int[_HEAP_SIZE]
    row = ny * nz
    done = 0
    status = EXHAUSTED
    while size > 0:
        if done >= chunk:
            status = PAUSED
            break
        if size + 27 > heap.shape[0]:
            status = GROW
            break
        key, size = _pop(heap, size)
        node = key & _LOW32
        if stamp[node] == closed_mark:
            continue
        stamp[node] = closed_mark
        done += 1
        if node == goal:
            state_int[_RESULT_NODE] = node
            status = FOUND
            break
        k = node % nz
        cell = node // nz
        i = cell // ny
        j = cell % ny
        if k == 0 and node != start:
            state_int[_RESULT_NODE] = node
            status = LANDED
            break
        if kind == AIR_MODIFIED:
            # Fig. 4 lines 1-3: expanding a node behind H_2D0 (flying backwards) raises it.
            h_2d_node = abs(goal_i - i) + abs(goal_j - j)
            if h_2d_node > state_float[_H_2D0]:
                state_float[_H_2D0] = h_2d_node
        g_node = g[node]
        for dk in range(-1, 2):
            kk = k + dk
            if kk < 0 or kk > k_max:
                continue
            for di in range(-1, 2):
                ii = i + di
                if ii < 0 or ii >= nx:
                    continue
                for dj in range(-1, 2):
                    jj = j + dj
                    if jj < 0 or jj >= ny:
                        continue
                    if di == 0 and dj == 0 and dk == 0:
                        continue
                    # Vertical only below the lowest cruise layer.
                    if (k < k_min or kk < k_min) and (di != 0 or dj != 0):
                        continue
                    neighbour = node + di * row + dj * nz + dk
                    if blocked[neighbour]:
                        continue
                    mark = stamp[neighbour]
                    if mark == closed_mark:
                        continue
                    h_2d = abs(goal_i - ii) + abs(goal_j - jj)
                    if kind == AIR_MODIFIED:
                        # Fig. 4: the stage follows the progress ΔH since take-off.
                        progress = state_float[_H_2D0] - h_2d
                        is_landing_stage = progress >= landing_cells
                        if progress < escape_cells:
                            z_dummy: float = k + climb_bias_cells
                        elif not is_landing_stage:
                            z_dummy = float(k)
                        else:
                            z_dummy = 0.0
                        if kk == 0 and neighbour != goal:
                            if not (is_landing_stage and drivable[cell]
                                    and landing_allowed[component[cell]]):
                                continue
                        h = h_2d + abs(z_dummy - kk)
                    else:
                        if kk == 0 and neighbour != goal:
                            continue
                        dz = goal_k - kk
                        dx = goal_i - ii
                        dy = goal_j - jj
                        h = np.sqrt(dx * dx + dy * dy + dz * dz)
                    g_new = g_node + np.sqrt(di * di + dj * dj + dk * dk)
                    if mark == open_mark and g_new >= g[neighbour]:
                        continue
                    g[neighbour] = g_new
                    parent[neighbour] = node
                    stamp[neighbour] = open_mark
                    size = _push(heap, size, _key(g_new + h, neighbour, float_buffer, int_buffer))
    state_int[_HEAP_SIZE] = size
    state_int[_EXPANDED] += done
    return status


@njit(cache=True, nogil=True)
def joint_search(blocked: BoolArray, drivable: BoolArray, nx: int, ny: int, nz: int, k_min: int,
                 k_max: int, start: int, goal: int, drive_cost: float, fly_cost: float,
                 climb_cost: float, takeoff_cost: float, landing_cost: float,
                 heap: Int64Array, g: Float32Array, parent: Int32Array, stamp: Int32Array,
                 generation: int, state_int: Int64Array, state_float: Float64Array, chunk: int,
                 float_buffer: Float32Array, int_buffer: Int32Array) -> int:
    """Energy-optimal A* over the joint ground + air graph (costs in J; per cell step).

    Drive steps cost ``drive_cost`` per cell, air steps ``fly_cost`` per cell of length plus
    ``climb_cost`` per cell of ascent, take-off adds ``takeoff_cost`` and landing
    ``landing_cost``. The heuristic (cheapest rate times the 3D distance, plus the climb to
    the goal and the one landing or take-off the goal still needs) is admissible and
    consistent, so the first time the goal is popped its energy is minimal. Below ``k_min``
    only vertical moves, as in ``air_search``.
    """
    open_mark = 2 * generation
    closed_mark = open_mark + 1
    goal_k = goal % nz
    goal_cell = goal // nz
    goal_i = goal_cell // ny
    goal_j = goal_cell % ny
    rate = min(drive_cost, fly_cost)
    if state_int[_STARTED] == 0:
        g[start] = 0.0
        parent[start] = -1
        stamp[start] = open_mark
        state_int[_HEAP_SIZE] = _push(heap, 0, _key(0.0, start, float_buffer, int_buffer))
        state_int[_STARTED] = 1
    size = state_int[_HEAP_SIZE]
    row = ny * nz
    done = 0
    status = EXHAUSTED
    while size > 0:
        if done >= chunk:
            status = PAUSED
            break
        if size + 27 > heap.shape[0]:
            status = GROW
            break
        key, size = _pop(heap, size)
        node = key & _LOW32
        if stamp[node] == closed_mark:
            continue
        stamp[node] = closed_mark
        done += 1
        if node == goal:
            state_int[_RESULT_NODE] = node
            status = FOUND
            break
        k = node % nz
        cell = node // nz
        i = cell // ny
        j = cell % ny
        g_node = g[node]
        for dk in range(-1, 2):
            kk = k + dk
            if kk < 0 or kk > k_max:
                continue
            for di in range(-1, 2):
                ii = i + di
                if ii < 0 or ii >= nx:
                    continue
                for dj in range(-1, 2):
                    jj = j + dj
                    if jj < 0 or jj >= ny:
                        continue
                    if di == 0 and dj == 0 and dk == 0:
                        continue
                    horizontal = di != 0 or dj != 0
                    if horizontal and (k < k_min or kk < k_min) and (k > 0 or kk > 0):
                        continue
                    if k == 0 and kk == 0:
                        if not drivable[cell + di * ny + dj]:
                            continue
                        if di != 0 and dj != 0:
                            if not drivable[cell + di * ny] or not drivable[cell + dj]:
                                continue
                        cost = drive_cost * np.sqrt(di * di + dj * dj)
                    elif k == 0:
                        if horizontal:
                            continue
                        cost = takeoff_cost + fly_cost + climb_cost
                    elif kk == 0:
                        if horizontal or not drivable[cell]:
                            continue
                        cost = landing_cost + fly_cost
                    else:
                        cost = fly_cost * np.sqrt(di * di + dj * dj + dk * dk)
                        if dk > 0:
                            cost += climb_cost
                    neighbour = node + di * row + dj * nz + dk
                    if blocked[neighbour]:
                        continue
                    mark = stamp[neighbour]
                    if mark == closed_mark:
                        continue
                    g_new = g_node + cost
                    if mark == open_mark and g_new >= g[neighbour]:
                        continue
                    g[neighbour] = g_new
                    parent[neighbour] = node
                    stamp[neighbour] = open_mark
                    dx = goal_i - ii
                    dy = goal_j - jj
                    dz = goal_k - kk
                    h = rate * np.sqrt(dx * dx + dy * dy + dz * dz)
                    if dz > 0:
                        h += climb_cost * dz
                    if kk > 0 and goal_k == 0:
                        h += landing_cost
                    elif kk == 0 and goal_k > 0:
                        h += takeoff_cost
                    size = _push(heap, size, _key(g_new + h, neighbour, float_buffer, int_buffer))
    state_int[_HEAP_SIZE] = size
    state_int[_EXPANDED] += done
    return status


@njit(cache=True, nogil=True)
def label_components(drivable: BoolArray, nx: int, ny: int, labels: Int32Array,
                     stack: Int32Array) -> int:
    """Label the ground components: cells connected by 4-neighbour steps over drivable cells.

    An 8-connected drive step may not cut a corner (both orthogonal cells drivable), so the
    cells one drive can reach are exactly a 4-connected component. ``labels`` (``nx * ny``)
    gets 0 for cells that are not drivable and 1..n for the components; returns n. ``stack``
    is scratch of ``nx * ny`` entries.
    """
    count = 0
    for seed in range(nx * ny):
        labels[seed] = 0
    for seed in range(nx * ny):
        if not drivable[seed] or labels[seed] != 0:
            continue
        count += 1
        labels[seed] = count
        top = 0
        stack[0] = seed
        top = 1
        while top > 0:
            top -= 1
            cell = stack[top]
            i = cell // ny
            j = cell % ny
            for step in range(4):
                ii = i + (1 if step == 0 else -1 if step == 1 else 0)
                jj = j + (1 if step == 2 else -1 if step == 3 else 0)
                if ii < 0 or ii >= nx or jj < 0 or jj >= ny:
                    continue
                neighbour = ii * ny + jj
                if drivable[neighbour] and labels[neighbour] == 0:
                    labels[neighbour] = count
                    stack[top] = neighbour
                    top += 1
    return count


@njit(cache=True, nogil=True)
def trace(parent: Int32Array, node: int) -> Int64Array:
    """The path from the search's start to ``node`` as flat indices, start first."""
    count = 1
    cursor = node
    while parent[cursor] >= 0:
        cursor = parent[cursor]
        count += 1
    path = np.empty(count, dtype=np.int64)
    cursor = node
    for position in range(count - 1, -1, -1):
        path[position] = cursor
        cursor = parent[cursor]
    return path


@dataclass(frozen=True)
class SearchOutcome:
    """What one search run returned: status code, end node, its path and the expansions."""

    status: int
    node: int
    path: Int64Array
    expanded: int


class Scratch:
    """The arrays every search on a grid of one shape writes: 12 bytes per grid node
    (float32 g, int32 parent, int32 stamp), a heap that grows on demand, and the generation
    whose stamp marks the nodes of the search under way.

    The arrays are zeroed by the OS as the searches first touch them (calloc), not filled
    here: for a city's 16 M nodes filling took 0.8 s an array with the GIL held, which
    starved the service's heartbeat until the supervisor killed it. Stamp 0 is "never
    generated" (generations start at 1); g and parent are read only for nodes generated in
    the search under way, and each search sets its start's parent to -1. One scratch may
    serve the search spaces of successive maps of one shape (``SearchSpace``'s ``scratch``),
    whose searches then must not run at once.
    """

    def __init__(self, shape: tuple[int, int, int]) -> None:
        count = shape[0] * shape[1] * shape[2]
        self.shape = shape
        self.g = np.zeros(count, dtype=np.float32)
        self.parent = np.zeros(count, dtype=np.int32)
        self.stamp = np.zeros(count, dtype=np.int32)
        self.heap = np.empty(1 << 16, dtype=np.int64)
        self.state_int = np.zeros(8, dtype=np.int64)
        self.state_float = np.zeros(4, dtype=np.float64)
        self.float_buffer = np.zeros(1, dtype=np.float32)
        self.int_buffer = self.float_buffer.view(np.int32)
        self.generation = 0

    def next_generation(self) -> int:
        """The generation of a new search (its nodes' stamps are ``2 g`` open, ``2 g + 1``
        closed); the stamps are cleared when the counter would overflow."""
        self.generation += 1
        if 2 * self.generation + 1 >= 2**31 - 1:
            self.stamp[:] = 0
            self.generation = 1
        return self.generation


class SearchSpace:
    """One grid's search arrays: its blocked and drivable flags, its ground components
    (``components``, ``component_count``; see ``label_components``: 4 bytes per ground cell)
    and the ``Scratch`` its searches write.

    Every node index a kernel receives is checked here (``ValueError`` outside the grid), and
    a kernel's result node is used only with a status that sets it, so no kernel indexes with
    a negative or out-of-range node.
    """

    chunk_expansions = 65_536
    """Expansions per kernel call between two clock checks (about 30 ms at 2 M/s)."""

    def __init__(self, grid: Grid, scratch: Scratch | None = None) -> None:
        """``scratch``: another space's of the same shape to reuse (a new map of the same
        world: no new 12 bytes a node, whose first touches the first searches would pay);
        the searches of the two spaces must not run at once."""
        nx, ny, nz = grid.shape
        if nx * ny * nz >= 2**31:
            raise ValueError("grid has more than 2**31 nodes; the packed heap key cannot hold it")
        self.shape = (nx, ny, nz)
        if scratch is not None and scratch.shape != self.shape:
            raise ValueError(f"scratch of {scratch.shape} nodes for a grid of {self.shape}")
        self.scratch = scratch or Scratch(self.shape)
        self.blocked = np.ascontiguousarray(grid.blocked).reshape(-1)
        self.drivable = np.ascontiguousarray(grid.drivable).reshape(-1)
        self.components = np.zeros(nx * ny, dtype=np.int32)
        self.component_count = int(label_components(
            self.drivable, nx, ny, self.components, np.empty(nx * ny, dtype=np.int32)))

    def component_of(self, node: int) -> int:
        """Ground component label (1..n) of the column of ``node``; 0 if not drivable."""
        return int(self.components[node // self.shape[2]])

    def _check(self, *nodes: int) -> None:
        count = self.shape[0] * self.shape[1] * self.shape[2]
        for node in nodes:
            if not 0 <= node < count:
                raise ValueError(f"node {node} is outside the grid of {count} nodes")

    def run(self, kernel: Kernel, arguments: tuple[KernelArgument, ...], node_budget: int,
            deadline_s: float, chunk_expansions: int | None = None) -> SearchOutcome:
        """Run ``kernel(*arguments, <scratch>)`` to the end or until a budget runs out.

        ``node_budget`` bounds the expansions, ``deadline_s`` is a ``time.perf_counter``
        instant checked every ``chunk_expansions`` (default ``self.chunk_expansions``). A
        budget hit gives status BUDGET with the expansions made so far.
        """
        scratch = self.scratch
        generation = scratch.next_generation()
        scratch.state_int[:] = 0
        scratch.state_float[:] = 0.0
        step = chunk_expansions or self.chunk_expansions
        while True:
            expanded = int(scratch.state_int[_EXPANDED])
            chunk = min(step, node_budget - expanded)
            if chunk <= 0 or time.perf_counter() > deadline_s:
                return SearchOutcome(BUDGET, -1, np.empty(0, np.int64), expanded)
            status = kernel(*arguments, scratch.heap, scratch.g, scratch.parent, scratch.stamp,
                            int(generation), scratch.state_int, scratch.state_float, chunk,
                            scratch.float_buffer, scratch.int_buffer)
            if status == PAUSED:
                continue
            if status == GROW:
                grown = np.empty(2 * scratch.heap.shape[0], dtype=np.int64)
                grown[: scratch.heap.shape[0]] = scratch.heap
                scratch.heap = grown
                continue
            expanded = int(scratch.state_int[_EXPANDED])
            node = int(scratch.state_int[_RESULT_NODE])
            if status == EXHAUSTED or node < 0:
                return SearchOutcome(EXHAUSTED, -1, np.empty(0, np.int64), expanded)
            self._check(node)
            return SearchOutcome(status, node, trace(scratch.parent, node), expanded)

    def ground(self, start: int, goal: int, kind: int, threshold: int, direct_cells: float,
               takeoff_allowed: FlagArray, bound_cells: float, node_budget: int,
               deadline_s: float, chunk_expansions: int | None = None) -> SearchOutcome:
        """Run ``ground_search`` (see there) from ``start`` to ``goal``.

        ``takeoff_allowed``: ``uint8`` per ground cell (``nx * ny``); ``bound_cells``: the
        GROUND_SHORTEST cost bound (``inf`` for none).
        """
        self._check(start, goal)
        nx, ny, nz = self.shape
        if takeoff_allowed.shape != (nx * ny,):
            raise ValueError("takeoff_allowed needs one flag per ground cell")
        # Fixed argument types: the signatures compiled by warm_up, never a new compilation.
        arguments = (self.drivable, takeoff_allowed, nx, ny, nz, int(start), int(goal),
                     int(goal) % nz, float(direct_cells), int(kind), int(threshold),
                     float(bound_cells))
        return self.run(ground_search, arguments, node_budget, deadline_s, chunk_expansions)

    def air(self, start: int, goal: int, kind: int, k_min: int, k_max: int, escape_cells: float,
            landing_cells: float, climb_bias_cells: float, landing_allowed: FlagArray,
            node_budget: int, deadline_s: float) -> SearchOutcome:
        """Run ``air_search`` (see there) from ``start`` to ``goal`` or a landing point.

        ``landing_allowed``: ``uint8`` per component label (``component_count + 1``).
        """
        self._check(start, goal)
        if landing_allowed.shape != (self.component_count + 1,):
            raise ValueError("landing_allowed needs one flag per component label")
        nx, ny, nz = self.shape
        arguments = (self.blocked, self.drivable, self.components, landing_allowed, nx, ny, nz,
                     int(k_min), int(k_max), int(start), int(goal), int(kind),
                     float(escape_cells), float(landing_cells), float(climb_bias_cells))
        return self.run(air_search, arguments, node_budget, deadline_s)

    def joint(self, start: int, goal: int, k_min: int, k_max: int,
              costs: tuple[float, float, float, float, float], node_budget: int,
              deadline_s: float) -> SearchOutcome:
        """Run ``joint_search``; ``costs`` = (drive, fly, climb per cell; take-off, landing) J."""
        self._check(start, goal)
        nx, ny, nz = self.shape
        arguments: tuple[KernelArgument, ...] = (
            self.blocked, self.drivable, nx, ny, nz, int(k_min), int(k_max), int(start),
            int(goal), *(float(cost) for cost in costs))
        return self.run(joint_search, arguments, node_budget, deadline_s)


_warmed = False


def warm_up() -> None:
    """Compile (or load from the cache) every kernel on a tiny grid, once per process."""
    global _warmed
    if _warmed:
        return
    shape = (4, 4, 3)
    blocked = np.zeros(shape, dtype=np.bool_)
    grid = Grid(1.0, shape, blocked, blocked, blocked, np.ones(shape[:2], dtype=np.bool_))
    space = SearchSpace(grid)
    start, goal = 0, (3 * 4 + 3) * 3
    takeoff_allowed = np.ones(16, dtype=np.uint8)
    landing_allowed = np.ones(space.component_count + 1, dtype=np.uint8)
    for kind in (GROUND_PATENT, GROUND_SHORTEST):
        space.ground(start, goal, kind, 10, 2.0, takeoff_allowed, np.inf, 1000, float("inf"))
    for kind in (AIR_PLAIN, AIR_MODIFIED):
        space.air(start, goal, kind, 1, 2, 1.0, 2.0, 1.0, landing_allowed, 1000, float("inf"))
    space.joint(start, goal, 1, 2, (1.0, 5.0, 1.0, 10.0, 10.0), 1000, float("inf"))
    _warmed = True
