"""The plan query: World or Grid + PlanRequest + config -> PlanResult (claim 1 s1–s4).

``HybridPlanner`` holds one grid's ``SearchSpace`` so that repeated queries on the same map
reuse its arrays; ``plan`` is the one-shot form. The alternation (design §6):

1. on the ground, the 2D A* of s2 runs toward the goal; it ends at the goal (done) or with a
   take-off decision (fig. 3) at the H_min node;
2. in the air (a take-off, or an airborne start) s3: closer than
   ``direct_flight_distance_m`` to the goal, plain 3D A* flies there (done); otherwise the
   modified 3D A* of fig. 4 searches a landing point and step 1 continues from it.

*Readings* (the patent does not cover these; ``docs/decision.md`` gives the reasons):

- a landing point lies in a ground component (cells one drive connects) the plan has not
  driven in yet, or in the goal's: a flight never lands back where it could have driven
  from, so the alternation cannot loop between components; a take-off point is used once
  per plan and needs a free column up to the minimum cruise altitude (hops within the
  goal's component, the patent's hop over a block, are bounded by that and
  ``max_takeoffs``);
- the plan's ``max_takeoffs``-th take-off flies straight to the goal with plain 3D A*; a
  flight that cannot go on from its take-off point (the air above it leads nowhere) is
  dropped and the ground search goes on from where it started, without that point;
- an empty ground open list without a take-off point, or no flight left, is
  ``unreachable``; the distance of s3 is the 3D Euclidean distance to the goal.

With ``improvement_time_s`` > 0 (the default), energy decides (see ``docs/decision.md``):

- start and goal in one ground component: the shortest drive (ground-only A*) first; if it
  costs less than a take-off and a landing alone, no plan that flies can beat it and it is
  the answer (driving costs about 1/100 of flying per metre for this vehicle, so a drive
  round a block beats a hop over it unless the detour is kilometres long);
- otherwise the patent's search, then the anytime ``Improvement`` of its plan.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from landlib.energy import landing_estimate, takeoff_estimate
from landlib.live_map import with_sensed
from landlib.world import Grid, rasterise
from landlib.world import with_no_go_areas as world_with_no_go_areas
from schemas.base import Vector3
from schemas.planning import Mode, NoGoArea, PathLength, PlanRequest, PlanResult, Segment
from schemas.vehicle_description import VehicleDescription
from schemas.world import World, WorldError, WorldTooLarge, world_from_object
from services.decision import search
from services.decision.config import ConfigError, DecisionConfig, with_overrides
from services.decision.costs import (
    SegmentCost,
    cruise_speeds,
    drive_length_bound_m,
    segment_cost,
)


class PlanError(Exception):
    """A plan query that cannot be answered: ``code`` for programs, ``detail`` for people.

    Codes: ``outside_map``, ``in_obstacle``, ``in_no_fly``, ``not_drivable`` (start or goal
    on the ground layer where the vehicle cannot stand), ``unreachable``, ``bad_parameters``,
    ``invalid_world``, ``world_too_large`` (an inline world over the service's cell budget),
    ``bad_request``, ``invalid_vehicle`` (the CLI's ``--vehicle`` file), ``no_map`` (the
    service's live grid has not arrived from perception yet), ``bad_no_go_area`` (one that
    lies outside the map).
    """

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


@dataclass(frozen=True)
class Piece:
    """A stretch of path in one mode as grid cells (``N x 3`` int array)."""

    mode: Mode
    cells: np.ndarray


class BudgetHit(Exception):
    """A sub-search ran out of the query's node or time budget."""


class Query:
    """The bookkeeping of one plan query: budgets and expansions over its sub-searches."""

    def __init__(self, config: DecisionConfig) -> None:
        self.started_s = time.perf_counter()
        self.deadline_s = self.started_s + config.search.time_budget_s
        self.node_budget = config.search.node_budget
        self.expanded = 0

    def account(self, outcome: search.SearchOutcome) -> search.SearchOutcome:
        """Count the expansions of ``outcome``; raise ``BudgetHit`` if it hit a budget."""
        self.expanded += outcome.expanded
        if outcome.status == search.BUDGET:
            raise BudgetHit
        return outcome

    @property
    def remaining_nodes(self) -> int:
        """Expansions left for the next sub-search."""
        return max(0, self.node_budget - self.expanded)


def cruise_layer(grid: Grid, vehicle: VehicleDescription) -> int:
    """The lowest cruise layer of ``vehicle`` on ``grid``: below it a flight moves only
    vertically (``air.minimum_cruise_altitude_m`` in cells, at least 1)."""
    return max(1, math.ceil(vehicle.air.minimum_cruise_altitude_m / grid.resolution_m - 1e-9))


def takeoff_columns(grid: Grid, k_min: int) -> np.ndarray:
    """``nx x ny`` bool: drivable ground cells with a free column up to layer ``k_min``, where
    the vehicle may take off and land."""
    top = min(k_min, grid.shape[2] - 1)
    if top < 1:
        return np.zeros(grid.shape[:2], dtype=np.bool_)
    return grid.drivable & ~grid.blocked[:, :, 1: top + 1].any(axis=2)


class GridPlanner:
    """What every planner on one grid shares: the search space and the query checks."""

    name = "grid"

    def __init__(
        self,
        grid: Grid,
        config: DecisionConfig,
        vehicle: VehicleDescription,
        space: search.SearchSpace | None = None,
    ) -> None:
        """Plan on ``grid`` for ``vehicle``; pass the ``space`` of another planner on it to
        share its arrays."""
        search.warm_up()
        self.grid = grid
        self.config = config
        self.vehicle = vehicle
        self.space = space or search.SearchSpace(grid)
        self.k_min = cruise_layer(grid, vehicle)
        """Lowest cruise layer: below it a flight moves only vertically."""
        self.takeoff_cells = np.ascontiguousarray(
            takeoff_columns(grid, self.k_min).reshape(-1), dtype=np.uint8)
        """1 per ground cell with a free column up to ``k_min``: where a take-off may be."""

    def node_of(self, cell: tuple[int, int, int]) -> int:
        """Flat node index of ``cell``."""
        _, ny, nz = self.grid.shape
        return (cell[0] * ny + cell[1]) * nz + cell[2]

    def cells_of(self, path: np.ndarray) -> np.ndarray:
        """``N x 3`` cells of flat node indices ``path``."""
        _, ny, nz = self.grid.shape
        return np.stack([path // (ny * nz), (path // nz) % ny, path % nz], axis=1)

    def k_max(self, config: DecisionConfig) -> int:
        """Highest air layer under the altitude limit and the grid top."""
        top = self.grid.shape[2] - 1
        return max(1, min(top, math.floor(config.search.max_altitude_m / self.grid.resolution_m)))

    def endpoint(
        self, position_m: tuple[float, float, float], role: str, config: DecisionConfig
    ) -> tuple[int, int, int]:
        """The cell of a start or goal position; ``PlanError`` if the vehicle cannot be there."""
        grid = self.grid
        cell = grid.cell_of(position_m)
        if not grid.contains(cell):
            raise PlanError(
                "outside_map",
                f"{role} {list(position_m)} m is outside the map "
                f"[0, {[s * grid.resolution_m for s in grid.shape]}] m",
            )
        if cell[2] > self.k_max(config):
            raise PlanError(
                "outside_map",
                f"{role} {list(position_m)} m is above the maximum "
                f"altitude {config.search.max_altitude_m} m",
            )
        if grid.no_fly[cell]:
            raise PlanError("in_no_fly", f"{role} {list(position_m)} m is in no-fly airspace")
        if grid.blocked[cell]:
            raise PlanError(
                "in_obstacle",
                f"{role} {list(position_m)} m is inside an obstacle "
                "(inflated by the vehicle's inflation radius and the clearance)",
            )
        if cell[2] == 0 and not grid.drivable[cell[0], cell[1]]:
            raise PlanError(
                "not_drivable",
                f"{role} {list(position_m)} m is on ground that cannot be driven (no_drive area)",
            )
        return cell

    def start_of(
        self, position_m: tuple[float, float, float], config: DecisionConfig
    ) -> tuple[tuple[int, int, int], np.ndarray | None]:
        """The cell the search starts from, and the way there (``N x 3`` cells from the
        start's own; None when the start's cell is free). A start inside an obstacle's
        inflated margin but not inside the obstacle (a car a tracking error took close to a
        wall, planning again from where it stands) leaves the margin by the straight way to
        the nearest free cell of its layer (drivable on the ground), within the inflation
        and one cell; ``PlanError`` (``endpoint``'s) when there is none."""
        grid = self.grid
        cell = grid.cell_of(position_m)
        if (
            grid.contains(cell)
            and cell[2] <= self.k_max(config)
            and grid.blocked[cell]
            and not grid.occupied[cell]
            and not grid.no_fly[cell]
        ):
            way = self.way_out(cell, config)
            if way is not None:
                last = way[-1]
                return (int(last[0]), int(last[1]), int(last[2])), way
        return self.endpoint(position_m, "start", config), None

    def way_out(self, cell: tuple[int, int, int], config: DecisionConfig) -> np.ndarray | None:
        """The cells (``N x 3``) of the straight way from ``cell`` to the nearest free cell
        of its layer within the inflation plus one cell, through no obstacle, no-fly or
        no-drive cell (None: no such way)."""
        grid = self.grid
        reach_m = inflation_m(config, self.vehicle) + grid.resolution_m
        reach = math.ceil(reach_m / grid.resolution_m)
        i, j, k = cell
        xs = np.arange(max(0, i - reach), min(grid.shape[0], i + reach + 1))
        ys = np.arange(max(0, j - reach), min(grid.shape[1], j + reach + 1))
        distance_m = np.hypot(*np.meshgrid(xs - i, ys - j, indexing="ij")) * grid.resolution_m
        free = ~grid.blocked[xs[:, None], ys[None, :], k] & (distance_m <= reach_m)
        passable = ~grid.occupied[:, :, k] & ~grid.no_fly[:, :, k]
        if k == 0:
            free &= grid.drivable[xs[:, None], ys[None, :]]
            # Not drivable and not blocked: a no-drive area, which the way must not cross.
            passable &= grid.drivable | grid.blocked[:, :, 0]
        candidates = np.argwhere(free)
        for index in np.argsort(distance_m[free], kind="stable"):
            target = (int(xs[candidates[index][0]]), int(ys[candidates[index][1]]))
            line = cells_on_line((i, j), target)
            if all(passable[a, b] for a, b in line):
                return np.array([(a, b, k) for a, b in line], dtype=np.int64)
        return None

    def piece_costs(self, pieces: list[Piece], config: DecisionConfig) -> list[SegmentCost]:
        """Length, energy and duration of every piece (``landlib.energy`` at cruise speed)."""
        speeds = cruise_speeds(self.vehicle, config)
        return [
            segment_cost(piece.mode, piece.cells, self.grid.resolution_m, self.vehicle, speeds)
            for piece in pieces
        ]

    def result(
        self,
        pieces: list[Piece],
        query: Query,
        config: DecisionConfig,
        status: str = "ok",
        request_id: str | None = None,
    ) -> PlanResult:
        """The PlanResult of ``pieces``: segments, points, lengths, energy and time."""
        if len(pieces) > 1:
            pieces = [piece for piece in pieces if len(piece.cells) >= 2]
        speeds = cruise_speeds(self.vehicle, config)
        segments: list[Segment] = []
        takeoffs: list[tuple[float, float, float]] = []
        landings: list[tuple[float, float, float]] = []
        drive_m = fly_m = energy = duration = 0.0
        for piece, cost in zip(pieces, self.piece_costs(pieces, config), strict=True):
            points = [
                self.grid.node_position_m((int(i), int(j), int(k))) for i, j, k in piece.cells
            ]
            if piece.mode == "drive":
                drive_m += cost.length_m
                speed = speeds.drive_m_s
            else:
                fly_m += cost.length_m
                speed = speeds.fly_m_s
                if piece.cells[0, 2] == 0:
                    takeoffs.append(points[0])
                if piece.cells[-1, 2] == 0:
                    landings.append(points[-1])
            energy += cost.energy_j
            duration += cost.duration_s
            segments.append(
                Segment(
                    mode=piece.mode,
                    points_m=points,
                    length_m=cost.length_m,
                    speed_limit_m_s=speed,
                )
            )
        return PlanResult(
            status=status,  # type: ignore[arg-type]
            segments=segments,
            takeoff_points_m=takeoffs,
            landing_points_m=landings,
            length_m=PathLength(drive_m=drive_m, fly_m=fly_m),
            energy_j=energy,
            duration_s=duration,
            expanded_nodes=query.expanded,
            planning_time_s=time.perf_counter() - query.started_s,
            planner=self.name,
            request_id=request_id,
        )

    def plan(self, request: PlanRequest, config: DecisionConfig | None = None) -> PlanResult:
        """Plan ``request`` on this grid; ``PlanError`` for bad input or no path."""
        config = configured(config or self.config, request)
        start, way_out = self.start_of(request.start_m, config)
        goal = self.endpoint(request.goal_m, "goal", config)
        query = Query(config)
        try:
            pieces = self.search(start, goal, query, config)
        except BudgetHit:
            return self.result([], query, config, status="budget", request_id=request.request_id)
        return self.result(
            leaving_by(way_out, pieces), query, config, request_id=request.request_id
        )

    def search(
        self,
        start: tuple[int, int, int],
        goal: tuple[int, int, int],
        query: Query,
        config: DecisionConfig,
    ) -> list[Piece]:
        """The pieces of the path from ``start`` to ``goal``; each planner defines it."""
        raise NotImplementedError

    def unreachable(self, goal: tuple[int, int, int], why: str = "") -> PlanError:
        """The error for a goal no search reached."""
        position = list(self.grid.node_position_m(goal))
        return PlanError(
            "unreachable", f"no {self.name} path reaches the goal {position} m{why}"
        )


class HybridPlanner(GridPlanner):
    """The patent's take-off/landing graph search (claim 1 s2–s4, figs. 2–4), then the
    anytime improvement (module docstring)."""

    name = "hybrid"

    def search(
        self,
        start: tuple[int, int, int],
        goal: tuple[int, int, int],
        query: Query,
        config: DecisionConfig,
    ) -> list[Piece]:
        if config.search.improvement_time_s <= 0.0:
            return self.patent_search(start, goal, query, config)
        # Every plan that flies from the ground to the ground pays a take-off and a landing:
        # a drive cheaper than those two phases beats whatever the patent's search returns.
        phases_j = takeoff_estimate(self.vehicle).energy_j + landing_estimate(
            self.vehicle).energy_j
        shortest = Improvement(self, query, config, query.deadline_s)
        start_node, goal_node = self.node_of(start), self.node_of(goal)
        driven = shortest.drive(start_node, goal_node, phases_j)
        if driven is not None and shortest.energy_j([driven]) < phases_j:
            return [driven]
        try:
            pieces = self.patent_search(start, goal, query, config)
        except PlanError:
            driven = driven or shortest.drive(start_node, goal_node, math.inf)
            if driven is None:
                raise
            return [driven]
        return Improvement(self, query, config).improve(pieces)

    def patent_search(
        self,
        start: tuple[int, int, int],
        goal: tuple[int, int, int],
        query: Query,
        config: DecisionConfig,
    ) -> list[Piece]:
        """The s2 <-> s3 alternation of the patent with the readings of the module docstring."""
        settings = config.search
        cell_m = self.grid.resolution_m
        nz = self.grid.shape[2]
        k_max = self.k_max(config)
        goal_node = self.node_of(goal)
        direct_cells = settings.direct_flight_distance_m / cell_m
        takeoff_allowed = self.takeoff_cells.copy()
        landing_allowed = np.ones(self.space.component_count + 1, dtype=np.uint8)
        landing_allowed[0] = 0
        goal_label = self.space.component_of(goal_node) if goal[2] == 0 else 0
        current = self.node_of(start)
        pieces: list[Piece] = []
        takeoffs = failed_flights = 0
        while True:
            drive_from = current
            if current % nz == 0:
                label = self.space.component_of(current)
                if label != goal_label:
                    landing_allowed[label] = 0
                ground = query.account(self.space.ground(
                    current, goal_node, search.GROUND_PATENT, settings.takeoff_threshold,
                    direct_cells, takeoff_allowed, math.inf, query.remaining_nodes,
                    query.deadline_s))
                if ground.status == search.EXHAUSTED:
                    raise self.unreachable(goal, ": no drive reaches it and no take-off point "
                                           "is left on the ground the vehicle can reach")
                pieces.append(Piece("drive", self.cells_of(ground.path)))
                if ground.status == search.FOUND:
                    return pieces
                current = ground.node
                takeoff_allowed[current // nz] = 0
                takeoffs += 1
            here = self.cells_of(np.array([current]))[0]
            distance = float(np.linalg.norm(here - np.array(goal)))
            is_last = takeoffs >= settings.max_takeoffs
            kind = search.AIR_PLAIN if distance < direct_cells or is_last else search.AIR_MODIFIED
            flight = query.account(self.space.air(
                current, goal_node, kind, self.k_min, k_max,
                settings.escape_progress_m / cell_m, settings.landing_progress_m / cell_m,
                settings.climb_bias_m / cell_m, landing_allowed, query.remaining_nodes,
                query.deadline_s))
            if flight.status in (search.FOUND, search.LANDED):
                pieces.append(Piece("fly", self.cells_of(flight.path)))
                if flight.status == search.FOUND:
                    return pieces
                current = flight.node
                continue
            # No flight goes on from here: drop the drive to this take-off point and search
            # the ground again from where it started, without this point.
            failed_flights += 1
            if current % nz != 0 or failed_flights > settings.max_takeoffs:
                raise self.unreachable(goal, ": no flight from the take-off points tried "
                                       "reaches it")
            pieces.pop()
            takeoffs -= 1
            current = drive_from


class Improvement:
    """The anytime improvement of a patent plan, within ``improvement_time_s``.

    Candidates, each kept only when the whole plan's energy drops:

    1. start and goal in one ground component: the shortest drive (ground-only A*, pruned
       at the length whose cheapest drive would already cost the plan's energy);
    2. for every flight that takes off and lands: the shortest hop along its ground track,
       from the last cell of the take-off's component it passes over to the first cell of
       the landing's component after it, with the drives before and after re-planned to it
       (the patent takes off where the ground search got stuck, which may be well before
       the river or block it must cross, and lands where the landing stage pulls it down).

    Each sub-search gets the time left; one that runs out leaves the plan as it is.
    """

    def __init__(
        self,
        planner: HybridPlanner,
        query: Query,
        config: DecisionConfig,
        deadline_s: float | None = None,
    ) -> None:
        """Improve within ``improvement_time_s`` from now, or until ``deadline_s``."""
        self.planner = planner
        self.query = query
        self.config = config
        self.deadline_s = deadline_s if deadline_s is not None else min(
            query.deadline_s, time.perf_counter() + config.search.improvement_time_s
        )

    def energy_j(self, pieces: list[Piece]) -> float:
        """The plan's energy (J) under the shared model."""
        return sum(cost.energy_j for cost in self.planner.piece_costs(pieces, self.config))

    def drive(
        self, start: int, goal: int, energy_j: float, greedy: bool = False
    ) -> Piece | None:
        """The shortest drive from ``start`` to ``goal`` (flat ground nodes), if one costs
        less than ``energy_j`` and is found in time; ``greedy``: s2's Manhattan search
        without its take-off decision instead (a few per cent longer, far fewer expansions:
        for drives next to a hop, where a metre driven costs 1/100 of one flown)."""
        planner = self.planner
        space = planner.space
        nz = planner.grid.shape[2]
        if start % nz != 0 or goal % nz != 0:
            return None
        label = space.component_of(start)
        if label == 0 or label != space.component_of(goal):
            return None
        speeds = cruise_speeds(planner.vehicle, self.config)
        bound_cells = drive_length_bound_m(planner.vehicle, speeds, energy_j) / (
            planner.grid.resolution_m
        )
        kind, threshold = (
            (search.GROUND_PATENT, 10_000_000) if greedy else (search.GROUND_SHORTEST, 0)
        )
        outcome = space.ground(start, goal, kind, threshold, 0.0, planner.takeoff_cells,
                               bound_cells, self.query.remaining_nodes, self.deadline_s,
                               chunk_expansions=4096)
        self.query.expanded += outcome.expanded
        if outcome.status != search.FOUND:
            return None
        return Piece("drive", planner.cells_of(outcome.path))

    def hop(self, start: int, goal: int) -> Piece | None:
        """The shortest flight (plain 3D A*) from ground node ``start`` to ``goal``."""
        planner = self.planner
        landing_allowed = np.zeros(planner.space.component_count + 1, dtype=np.uint8)
        outcome = planner.space.air(start, goal, search.AIR_PLAIN, planner.k_min,
                                    planner.k_max(self.config), 0.0, 0.0, 0.0, landing_allowed,
                                    self.query.remaining_nodes, self.deadline_s)
        self.query.expanded += outcome.expanded
        if outcome.status != search.FOUND:
            return None
        return Piece("fly", planner.cells_of(outcome.path))

    def improve(self, pieces: list[Piece]) -> list[Piece]:
        """``pieces`` or a cheaper plan from the candidates of the class docstring."""
        planner = self.planner
        energy = self.energy_j(pieces)
        first, last = pieces[0].cells[0], pieces[-1].cells[-1]
        driven = self.drive(planner.node_of(tuple(first)), planner.node_of(tuple(last)), energy)
        if driven is not None and self.energy_j([driven]) < energy:
            return [driven]
        index = 0
        while index < len(pieces) and time.perf_counter() < self.deadline_s:
            flight = pieces[index]
            if flight.mode == "fly" and flight.cells[0, 2] == 0 == flight.cells[-1, 2]:
                # The drives next to the flight are replaced too (re-planned to the new hop).
                first = index - 1 if index > 0 and pieces[index - 1].mode == "drive" else index
                last = index + 1 if index + 1 < len(pieces) and pieces[
                    index + 1].mode == "drive" else index
                shorter = self.shorter_hop(pieces[first].cells[0], flight, pieces[last].cells[-1])
                if shorter is not None:
                    candidate = pieces[:first] + shorter + pieces[last + 1:]
                    candidate_energy = self.energy_j(candidate)
                    if candidate_energy < energy:
                        pieces, energy = candidate, candidate_energy
                        index = first + 1
            index += 1
        return pieces

    def shorter_hop(
        self, begin: np.ndarray, flight: Piece, end: np.ndarray
    ) -> list[Piece] | None:
        """Drive from ``begin``, hop, drive to ``end`` (ground cells) replacing ``flight`` and
        the drives next to it (see the class docstring); None if the track offers no
        shorter hop or a sub-search fails."""
        planner = self.planner
        _, ny, _ = planner.grid.shape
        columns = flight.cells[:, 0] * ny + flight.cells[:, 1]
        labels = planner.space.components[columns]
        usable = planner.takeoff_cells[columns].astype(bool)
        leaving = np.flatnonzero((labels == labels[0]) & usable)
        arriving = np.flatnonzero((labels == labels[-1]) & usable)
        if not len(leaving):
            return None
        arriving = arriving[arriving > leaving[-1]]
        if not len(arriving):
            return None
        takeoff_index, landing_index = int(leaving[-1]), int(arriving[0])
        if takeoff_index == 0 and landing_index == len(columns) - 1:
            return None
        takeoff_x, takeoff_y = (int(value) for value in flight.cells[takeoff_index, :2])
        landing_x, landing_y = (int(value) for value in flight.cells[landing_index, :2])
        takeoff = planner.node_of((takeoff_x, takeoff_y, 0))
        landing = planner.node_of((landing_x, landing_y, 0))
        to_takeoff = self.drive(planner.node_of(tuple(begin)), takeoff, math.inf, greedy=True)
        hop = self.hop(takeoff, landing) if to_takeoff is not None else None
        from_landing = (
            self.drive(landing, planner.node_of(tuple(end)), math.inf, greedy=True)
            if hop is not None else None
        )
        if to_takeoff is None or hop is None or from_landing is None:
            return None
        return [to_takeoff, hop, from_landing]


def configured(config: DecisionConfig, request: PlanRequest) -> DecisionConfig:
    """``config`` with the request's parameter overrides; ``PlanError`` if they are bad."""
    if not request.parameters:
        return config
    try:
        return with_overrides(config, request.parameters)
    except ConfigError as error:
        raise PlanError("bad_parameters", str(error)) from None


def cells_on_line(start: tuple[int, int], end: tuple[int, int]) -> list[tuple[int, int]]:
    """The cells (i, j) the straight line between the centres of ``start`` and ``end``
    passes, in order (sampled every quarter cell: a corner it grazes may be missed)."""
    count = 4 * max(abs(end[0] - start[0]), abs(end[1] - start[1]), 1)
    cells: list[tuple[int, int]] = []
    for step in range(count + 1):
        fraction = step / count
        cell = (
            math.floor(start[0] + 0.5 + fraction * (end[0] - start[0])),
            math.floor(start[1] + 0.5 + fraction * (end[1] - start[1])),
        )
        if not cells or cells[-1] != cell:
            cells.append(cell)
    return cells


def leaving_by(way: np.ndarray | None, pieces: list[Piece]) -> list[Piece]:
    """``pieces`` searched from the end of ``way`` (``GridPlanner.start_of``), with the way
    from the start before them: in the first piece when it is in the way's mode, as a piece
    of its own when not (a take-off at the way's end)."""
    if way is None or len(way) < 2 or not pieces:
        return pieces
    mode: Mode = "drive" if way[0, 2] == 0 else "fly"
    first = pieces[0]
    if first.mode == mode:
        return [Piece(mode, np.concatenate([way[:-1], first.cells])), *pieces[1:]]
    return [Piece(mode, way), *pieces]


def inflation_m(config: DecisionConfig, vehicle: VehicleDescription) -> float:
    """How far (m) obstacles are grown for the searches: the vehicle's inflation radius
    plus the configured clearance."""
    return vehicle.inflation_radius_m + config.search.clearance_m


def grid_for(
    world: World,
    config: DecisionConfig,
    vehicle: VehicleDescription,
    sensed: np.ndarray | None = None,
) -> Grid:
    """Rasterise ``world`` with the vehicle's inflation radius plus the clearance (claim 1
    s1), with perception's ``sensed`` cells (the live grid's sensed layer) inflated alike."""
    radius_m = inflation_m(config, vehicle)
    grid = rasterise(world, radius_m)
    return grid if sensed is None else with_sensed(grid, sensed, radius_m)


def with_no_go_areas(world: World, areas: list[NoGoArea]) -> World:
    """``world`` with the no-go ``areas`` as obstacles (``landlib.world.with_no_go_areas``);
    ``PlanError`` "bad_no_go_area" naming one outside the world."""
    try:
        return world_with_no_go_areas(world, areas)
    except WorldError as error:
        raise PlanError("bad_no_go_area", str(error)) from None


def inline_world(document: object, max_cells: int | None = None) -> World:
    """The inline world ``document`` validated (and, with ``max_cells``, checked against that
    cell budget before anything is rasterised); ``PlanError`` "invalid_world" or
    "world_too_large" naming the problem."""
    try:
        return world_from_object(document, max_cells)
    except WorldTooLarge as error:
        raise PlanError("world_too_large", str(error)) from None
    except WorldError as error:
        raise PlanError("invalid_world", str(error)) from None


def decode_request(data: bytes | str) -> PlanRequest:
    """Decode a JSON plan request; ``PlanError("bad_request")`` naming the problem."""
    try:
        return msgspec.json.decode(data, type=PlanRequest)
    except (msgspec.ValidationError, msgspec.DecodeError) as error:
        raise PlanError("bad_request", f"malformed plan request: {error}") from None


def plan(
    world: World | Grid | None,
    request: PlanRequest,
    config: DecisionConfig | None,
    vehicle: VehicleDescription,
    planner: type[GridPlanner] = HybridPlanner,
) -> PlanResult:
    """Plan ``request`` once: on ``request.world`` if given, else on ``world``.

    Builds a fresh planner (and search space) per call; keep a ``HybridPlanner`` for repeated
    queries on one map.
    """
    config = configured(config or DecisionConfig(), request)
    if request.world is not None:
        world = inline_world(request.world)
    if world is None:
        raise PlanError("bad_request", "no world: the request has none and no map is loaded")
    if request.no_go_areas:
        if isinstance(world, Grid):
            raise PlanError("bad_request", "no-go areas need a world to add them to, not a grid")
        world = with_no_go_areas(world, request.no_go_areas)
    grid = world if isinstance(world, Grid) else grid_for(world, config, vehicle)
    request = msgspec.structs.replace(request, parameters={})
    return planner(grid, config, vehicle).plan(request, config)


def with_forbidden(grid: Grid, points_m: list[tuple[float, float, float]]) -> Grid:
    """A copy of ``grid`` in which the cells of ``points_m`` are blocked (and not drivable).

    Behaviour uses it to forbid a segment that trajectory could not realise.
    """
    blocked = grid.blocked.copy()
    drivable = grid.drivable.copy()
    for point in points_m:
        cell = grid.cell_of(point)
        if grid.contains(cell):
            blocked[cell] = True
            if cell[2] == 0:
                drivable[cell[0], cell[1]] = False
    return Grid(grid.resolution_m, grid.shape, grid.occupied, grid.no_fly, blocked, drivable)


def behaviour_plan_function(
    world: World, planner: HybridPlanner, sensed: np.ndarray | None = None
) -> Callable[[PlanRequest, DecisionConfig, list[Vector3]], PlanResult]:
    """Decision's planner as the behaviour decision calls it: request, config, forbidden points.

    ``planner`` (already built on ``world`` and the ``sensed`` layer with its config) answers
    when the round changes nothing the grid depends on; a round with more clearance,
    forbidden points or no-go areas rasterises ``world`` (with the areas) and ``sensed`` anew.
    """

    def plan_round(
        request: PlanRequest, config: DecisionConfig, forbidden_m: list[Vector3]
    ) -> PlanResult:
        vehicle = planner.vehicle
        areas = request.no_go_areas
        if request.world is not None:
            grid = grid_for(
                with_no_go_areas(inline_world(request.world), areas), config, vehicle
            )
        elif (
            not forbidden_m
            and not areas
            and config.search.clearance_m == planner.config.search.clearance_m
        ):
            return planner.plan(request, config)
        else:
            grid = grid_for(with_no_go_areas(world, areas), config, vehicle, sensed)
        if forbidden_m:
            grid = with_forbidden(grid, forbidden_m)
        return HybridPlanner(grid, config, vehicle).plan(request, config)

    return plan_round


class Airspace:
    """Where the vehicle is allowed to be, for the missions' failsafes: the geofence check,
    the nearest way out of a no-fly volume and the nearest landing point.

    ``grid_of`` gives the grid of a mission's world (None: the live map; an inline world
    document otherwise), rasterised for ``vehicle``.
    """

    def __init__(
        self, grid_of: Callable[[dict[str, Any] | None], Grid], vehicle: VehicleDescription
    ) -> None:
        self.grid_of = grid_of
        self.vehicle = vehicle

    def in_no_fly(self, position_m: Vector3, world: dict[str, Any] | None) -> bool:
        """True when ``position_m`` (m) lies in a no-fly cell of ``world`` (the geofence)."""
        grid = self.grid_of(world)
        cell = grid.cell_of(position_m)
        return grid.contains(cell) and bool(grid.no_fly[cell])

    def exit_point_m(self, position_m: Vector3, world: dict[str, Any] | None) -> Vector3 | None:
        """The node nearest to ``position_m`` (3D distance, m) where the vehicle may be: a
        free air cell or a drivable ground cell, on the ground only the latter (a vehicle on
        its wheels leaves a fence that closes the road by driving); None if there is none."""
        grid = self.grid_of(world)
        free = ~grid.blocked
        free[:, :, 0] = grid.drivable
        if grid.cell_of(position_m)[2] <= 0:
            free[:, :, 1:] = False
        return self._nearest(grid, free, position_m)

    def landing_point_m(
        self, position_m: Vector3, world: dict[str, Any] | None
    ) -> Vector3 | None:
        """The nearest landing point (m) to ``position_m`` by horizontal distance: the node of
        a drivable ground cell with a free column up to the cruise layer (where the patent's
        search lands too) and up to the vehicle's own layer, so that no roof or overhang
        lies between the vehicle's altitude and the point; None if the world has none."""
        grid = self.grid_of(world)
        top = max(cruise_layer(grid, self.vehicle), grid.cell_of(position_m)[2])
        free = np.zeros(grid.shape, dtype=np.bool_)
        free[:, :, 0] = takeoff_columns(grid, top)
        return self._nearest(grid, free, (position_m[0], position_m[1], 0.0))

    @staticmethod
    def _nearest(grid: Grid, free: np.ndarray, position_m: Vector3) -> Vector3 | None:
        """The node of the ``free`` cell nearest to ``position_m``; None if none is free.

        Searched in cubes of growing half-width around the position's cell: a nearest node
        within the half-width is the nearest of all, and the usual case (a fence just
        crossed, a landing point close by) looks at a few thousand cells, not the grid.
        """
        r = grid.resolution_m
        centre = np.clip(np.array(grid.cell_of(position_m)), 0, np.array(grid.shape) - 1)
        position = np.array(position_m)
        half_width = 4
        while True:
            low = np.maximum(centre - half_width, 0)
            high = np.minimum(centre + half_width + 1, grid.shape)
            block = free[low[0]:high[0], low[1]:high[1], low[2]:high[2]]
            cells = np.argwhere(block) + low
            covers_grid = bool((low == 0).all() and (high == np.array(grid.shape)).all())
            if len(cells):
                nodes = (cells + np.array([0.5, 0.5, 0.0])) * r
                distances = np.sqrt(((nodes - position) ** 2).sum(axis=1))
                index = int(np.argmin(distances))
                if distances[index] <= half_width * r or covers_grid:
                    i, j, k = (int(value) for value in cells[index])
                    return grid.node_position_m((i, j, k))
            if covers_grid:
                return None
            half_width *= 4
