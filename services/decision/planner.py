"""The plan query: World or Grid + PlanRequest + config -> PlanResult (claim 1 s1–s4).

``HybridPlanner`` holds one grid's ``SearchSpace`` so that repeated queries on the same map
reuse its arrays; ``plan`` is the one-shot form. The alternation (design §6):

1. on the ground, the 2D A* of s2 runs toward the goal; it ends at the goal (done) or with a
   take-off decision (fig. 3) at the H_min node;
2. in the air (a take-off, or an airborne start) s3: closer than
   ``direct_flight_distance_m`` to the goal, plain 3D A* flies there (done); otherwise the
   modified 3D A* of fig. 4 searches a landing point and step 1 continues from it.

*Readings:* if the modified search finds no landing point (no drivable ground ahead) or the
alternation has switched ``max_mode_switches`` times, the vehicle flies straight to the goal
with plain 3D A*; only when that fails too is the goal unreachable. The distance of s3 is the
3D Euclidean distance from the take-off point to the goal.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import msgspec
import numpy as np

from landlib.world import Grid, rasterise
from schemas.base import Vector3
from schemas.planning import PathLength, PlanRequest, PlanResult, Segment
from schemas.world import World, WorldError, world_from_object
from services.decision import search
from services.decision.config import ConfigError, DecisionConfig, with_overrides
from services.decision.energy import segment_cost


class PlanError(Exception):
    """A plan query that cannot be answered: ``code`` for programs, ``detail`` for people.

    Codes: ``outside_map``, ``in_obstacle``, ``in_no_fly``, ``not_drivable`` (start or goal
    on the ground layer where the vehicle cannot stand), ``unreachable``, ``bad_parameters``,
    ``invalid_world``, ``bad_request``.
    """

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


@dataclass(frozen=True)
class Piece:
    """A stretch of path in one mode as grid cells (``N x 3`` int array)."""

    mode: str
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


class GridPlanner:
    """What every planner on one grid shares: the search space and the query checks."""

    name = "grid"

    def __init__(
        self,
        grid: Grid,
        config: DecisionConfig | None = None,
        space: search.SearchSpace | None = None,
    ) -> None:
        """Plan on ``grid``; pass the ``space`` of another planner on it to share its arrays."""
        search.warm_up()
        self.grid = grid
        self.config = config or DecisionConfig()
        self.space = space or search.SearchSpace(grid)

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
                "(inflated by the vehicle radius and clearance)",
            )
        if cell[2] == 0 and not grid.drivable[cell[0], cell[1]]:
            raise PlanError(
                "not_drivable",
                f"{role} {list(position_m)} m is on ground that cannot be driven (no_drive area)",
            )
        return cell

    def result(
        self,
        pieces: list[Piece],
        query: Query,
        config: DecisionConfig,
        status: str = "ok",
        request_id: str | None = None,
    ) -> PlanResult:
        """The PlanResult of ``pieces``: segments, points, lengths, energy and time."""
        resolution = self.grid.resolution_m
        model = config.energy
        segments: list[Segment] = []
        takeoffs: list[tuple[float, float, float]] = []
        landings: list[tuple[float, float, float]] = []
        drive_m = fly_m = energy = duration = 0.0
        for piece in pieces:
            if len(piece.cells) < 2 and len(pieces) > 1:
                continue
            length, piece_energy, piece_duration = segment_cost(
                piece.mode, piece.cells, resolution, model
            )
            points = [
                self.grid.node_position_m((int(i), int(j), int(k))) for i, j, k in piece.cells
            ]
            if piece.mode == "drive":
                drive_m += length
                speed = model.drive_speed_m_s
            else:
                fly_m += length
                speed = model.fly_speed_m_s
                if piece.cells[0, 2] == 0:
                    takeoffs.append(points[0])
                if piece.cells[-1, 2] == 0:
                    landings.append(points[-1])
            energy += piece_energy
            duration += piece_duration
            segments.append(
                Segment(
                    mode=piece.mode,
                    points_m=points,
                    length_m=length,  # type: ignore[arg-type]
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
        start = self.endpoint(request.start_m, "start", config)
        goal = self.endpoint(request.goal_m, "goal", config)
        query = Query(config)
        try:
            pieces = self.search(start, goal, query, config)
        except BudgetHit:
            return self.result([], query, config, status="budget", request_id=request.request_id)
        return self.result(pieces, query, config, request_id=request.request_id)

    def search(
        self,
        start: tuple[int, int, int],
        goal: tuple[int, int, int],
        query: Query,
        config: DecisionConfig,
    ) -> list[Piece]:
        """The pieces of the path from ``start`` to ``goal``; each planner defines it."""
        raise NotImplementedError

    def unreachable(self, goal: tuple[int, int, int]) -> PlanError:
        """The error for a goal no search reached."""
        position = list(self.grid.node_position_m(goal))
        return PlanError("unreachable", f"no {self.name} path reaches the goal {position} m")


class HybridPlanner(GridPlanner):
    """The patent's take-off/landing graph search (claim 1 s2–s4, figs. 2–4)."""

    name = "hybrid"

    def search(
        self,
        start: tuple[int, int, int],
        goal: tuple[int, int, int],
        query: Query,
        config: DecisionConfig,
    ) -> list[Piece]:
        settings = config.search
        cell_m = self.grid.resolution_m
        k_max = self.k_max(config)
        goal_node = self.node_of(goal)
        direct_cells = settings.direct_flight_distance_m / cell_m
        current = self.node_of(start)
        pieces: list[Piece] = []
        switches = 0
        while True:
            if current % self.grid.shape[2] == 0:
                ground = query.account(
                    self.space.ground(
                        current,
                        goal_node,
                        search.GROUND_PATENT,
                        settings.takeoff_threshold,
                        direct_cells,
                        query.remaining_nodes,
                        query.deadline_s,
                    )
                )
                pieces.append(Piece("drive", self.cells_of(ground.path)))
                if ground.status == search.FOUND:
                    return pieces
                current = ground.node
            here = self.cells_of(np.array([current]))[0]
            distance = float(np.linalg.norm(here - np.array(goal)))
            if distance >= direct_cells and switches < settings.max_mode_switches:
                flight = query.account(
                    self.space.air(
                        current,
                        goal_node,
                        search.AIR_MODIFIED,
                        k_max,
                        settings.escape_progress_m / cell_m,
                        settings.landing_progress_m / cell_m,
                        settings.climb_bias_m / cell_m,
                        query.remaining_nodes,
                        query.deadline_s,
                    )
                )
                if flight.status in (search.FOUND, search.LANDED):
                    pieces.append(Piece("fly", self.cells_of(flight.path)))
                    if flight.status == search.FOUND:
                        return pieces
                    current = flight.node
                    switches += 1
                    continue
            direct = query.account(
                self.space.air(
                    current,
                    goal_node,
                    search.AIR_PLAIN,
                    k_max,
                    0.0,
                    0.0,
                    0.0,
                    query.remaining_nodes,
                    query.deadline_s,
                )
            )
            if direct.status != search.FOUND:
                raise self.unreachable(goal)
            pieces.append(Piece("fly", self.cells_of(direct.path)))
            return pieces


def configured(config: DecisionConfig, request: PlanRequest) -> DecisionConfig:
    """``config`` with the request's parameter overrides; ``PlanError`` if they are bad."""
    if not request.parameters:
        return config
    try:
        return with_overrides(config, request.parameters)
    except ConfigError as error:
        raise PlanError("bad_parameters", str(error)) from None


def grid_for(world: World, config: DecisionConfig) -> Grid:
    """Rasterise ``world`` with the vehicle radius plus the clearance (claim 1 s1)."""
    return rasterise(world, config.vehicle.radius_m + config.search.clearance_m)


def decode_request(data: bytes | str) -> PlanRequest:
    """Decode a JSON plan request; ``PlanError("bad_request")`` naming the problem."""
    try:
        return msgspec.json.decode(data, type=PlanRequest)
    except (msgspec.ValidationError, msgspec.DecodeError) as error:
        raise PlanError("bad_request", f"malformed plan request: {error}") from None


def plan(
    world: World | Grid | None,
    request: PlanRequest,
    config: DecisionConfig | None = None,
    planner: type[GridPlanner] = HybridPlanner,
) -> PlanResult:
    """Plan ``request`` once: on ``request.world`` if given, else on ``world``.

    Builds a fresh planner (and search space) per call; keep a ``HybridPlanner`` for repeated
    queries on one map.
    """
    config = configured(config or DecisionConfig(), request)
    if request.world is not None:
        try:
            world = world_from_object(request.world)
        except WorldError as error:
            raise PlanError("invalid_world", str(error)) from None
    if world is None:
        raise PlanError("bad_request", "no world: the request has none and no map is loaded")
    grid = world if isinstance(world, Grid) else grid_for(world, config)
    request = msgspec.structs.replace(request, parameters={})
    return planner(grid, config).plan(request, config)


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
    world: World, planner: HybridPlanner
) -> Callable[[PlanRequest, DecisionConfig, list[Vector3]], PlanResult]:
    """Decision's planner as the behaviour decision calls it: request, config, forbidden points.

    ``planner`` (already built on ``world`` with its config) answers when the round changes
    nothing the grid depends on; a round with more clearance or forbidden points rasterises
    ``world`` anew.
    """

    def plan_round(
        request: PlanRequest, config: DecisionConfig, forbidden_m: list[Vector3]
    ) -> PlanResult:
        if request.world is not None:
            try:
                grid = grid_for(world_from_object(request.world), config)
            except WorldError as error:
                raise PlanError("invalid_world", str(error)) from None
        elif not forbidden_m and _same_inflation(config, planner.config):
            return planner.plan(request, config)
        else:
            grid = grid_for(world, config)
        if forbidden_m:
            grid = with_forbidden(grid, forbidden_m)
        return HybridPlanner(grid, config).plan(request, config)

    return plan_round


def _same_inflation(first: DecisionConfig, second: DecisionConfig) -> bool:
    return (first.vehicle, first.search.clearance_m) == (second.vehicle, second.search.clearance_m)
