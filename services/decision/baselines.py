"""The planners the hybrid search is measured against, on the same grid and move rules.

- ``GroundOnlyPlanner``: shortest 8-connected drive (2D A*, octile heuristic).
- ``FlightOnlyPlanner``: plain 26-connected 3D A* from start to goal, flying all the way
  (vertical take-off at a ground start, vertical landing at a ground goal).
- ``EnergyOptimalPlanner``: A* over the joint ground + air graph with move costs from the
  shared energy model (``costs.cell_costs``: steady-state drive and flight energy per metre
  at the cruise speeds, climb, take-off and landing phases) and an admissible, consistent
  heuristic: its energy is the optimum every other planner is compared with. The plans'
  reported energies are the per-segment estimates (``costs.segment_cost``, with the
  acceleration ramps), so another planner can come out a few per cent below it.

They share ``GridPlanner`` (and so the compiled kernels, scratch arrays and budgets) with the
hybrid planner, so a comparison measures the algorithms and not the plumbing.
"""

from __future__ import annotations

import numpy as np

from schemas.planning import Mode
from services.decision import search
from services.decision.config import DecisionConfig
from services.decision.costs import cell_costs, cruise_speeds
from services.decision.planner import GridPlanner, Piece, PlanError, Query


class GroundOnlyPlanner(GridPlanner):
    """Shortest drive on the ground; refuses goals in the air."""

    name = "ground_only"

    def search(self, start: tuple[int, int, int], goal: tuple[int, int, int], query: Query,
               config: DecisionConfig) -> list[Piece]:
        if start[2] != 0 or goal[2] != 0:
            raise PlanError("unreachable", "the ground-only planner needs start and goal on "
                            "the ground")
        outcome = query.account(self.space.ground(
            self.node_of(start), self.node_of(goal), search.GROUND_SHORTEST, 0, 0.0,
            self.takeoff_cells, np.inf, query.remaining_nodes, query.deadline_s))
        if outcome.status != search.FOUND:
            raise self.unreachable(goal)
        return [Piece("drive", self.cells_of(outcome.path))]


class FlightOnlyPlanner(GridPlanner):
    """Plain 3D A* everywhere: the shortest flight from start to goal."""

    name = "flight_only"

    def search(self, start: tuple[int, int, int], goal: tuple[int, int, int], query: Query,
               config: DecisionConfig) -> list[Piece]:
        landing_allowed = np.zeros(self.space.component_count + 1, dtype=np.uint8)
        outcome = query.account(self.space.air(
            self.node_of(start), self.node_of(goal), search.AIR_PLAIN, self.k_min,
            self.k_max(config), 0.0, 0.0, 0.0, landing_allowed, query.remaining_nodes,
            query.deadline_s))
        if outcome.status != search.FOUND:
            raise self.unreachable(goal)
        return [Piece("fly", self.cells_of(outcome.path))]


class EnergyOptimalPlanner(GridPlanner):
    """Minimum-energy path over the joint ground + air graph."""

    name = "energy_optimal"

    def search(self, start: tuple[int, int, int], goal: tuple[int, int, int], query: Query,
               config: DecisionConfig) -> list[Piece]:
        costs = cell_costs(self.vehicle, cruise_speeds(self.vehicle, config),
                           self.grid.resolution_m)
        outcome = query.account(self.space.joint(
            self.node_of(start), self.node_of(goal), self.k_min, self.k_max(config), costs,
            query.remaining_nodes, query.deadline_s))
        if outcome.status != search.FOUND:
            raise self.unreachable(goal)
        return split_modes(self.cells_of(outcome.path))


def split_modes(cells: np.ndarray) -> list[Piece]:
    """Cut a joint-graph path into drive and fly pieces.

    A step between two ground cells is driving; every other step is flying; a fly piece
    keeps its take-off and landing cells so that it pays for both.
    """
    if len(cells) == 1:
        return [Piece("fly" if cells[0, 2] > 0 else "drive", cells)]
    is_drive_step = (cells[:-1, 2] == 0) & (cells[1:, 2] == 0)
    pieces: list[Piece] = []
    first = 0
    for step in range(1, len(is_drive_step) + 1):
        if step == len(is_drive_step) or is_drive_step[step] != is_drive_step[first]:
            mode: Mode = "drive" if is_drive_step[first] else "fly"
            pieces.append(Piece(mode, cells[first: step + 1]))
            first = step
    return pieces


PLANNERS: dict[str, type[GridPlanner]] = {
    "ground_only": GroundOnlyPlanner,
    "flight_only": FlightOnlyPlanner,
    "energy_optimal": EnergyOptimalPlanner,
}
"""The baselines by name (the hybrid planner lives in ``planner``)."""
