"""Decision's bus shell: the ``decision/plan`` queryable on the built-in map.

The map is the world file of the config (the same built-in map perception loads; live sensor
updates are not merged yet). A request with an inline ``world`` is planned on that world
instead. ``PlanError`` becomes ``reply_err`` with ``{"error": code, "detail": text}``.
"""

from __future__ import annotations

import threading
from pathlib import Path

import msgspec

from runtime.bus import RequestError
from runtime.config import ServiceConfig
from runtime.service import ServiceContext
from schemas import topics
from schemas.planning import PlanRequest, PlanResult
from schemas.world import World, decode_world
from services.decision.config import DecisionConfig
from services.decision.planner import HybridPlanner, PlanError, configured, grid_for, plan


class DecisionServiceConfig(ServiceConfig):
    """``world_file``: the built-in map (JSON world, design §5); ``decision``: the search,
    vehicle, energy and behaviour settings (``services.decision.config``)."""

    world_file: str = "worlds/river.json"
    decision: DecisionConfig = msgspec.field(default_factory=DecisionConfig)


class PlanHandler:
    """Answers plan requests; one at a time, since a planner's scratch arrays are shared."""

    def __init__(self, world: World, config: DecisionConfig) -> None:
        """Rasterise ``world`` and warm the JIT, so the first query pays neither."""
        self.world = world
        self.config = config
        self.planner = HybridPlanner(grid_for(world, config), config)
        self.lock = threading.Lock()

    def __call__(self, request: PlanRequest) -> PlanResult:
        """The plan of ``request``; raises ``RequestError`` with the planner's error code."""
        try:
            with self.lock:
                if request.world is not None:
                    return plan(None, request, self.config)
                config = configured(self.config, request)
                if (config.vehicle, config.search.clearance_m) != (
                        self.config.vehicle, self.config.search.clearance_m):
                    # The inflation changed: the live grid does not fit, rasterise anew.
                    return HybridPlanner(grid_for(self.world, config), config).plan(
                        msgspec.structs.replace(request, parameters={}), config)
                return self.planner.plan(request)
        except PlanError as error:
            raise RequestError(error.code, error.detail) from None


def main(context: ServiceContext[DecisionServiceConfig]) -> None:
    """Load the map, serve ``decision/plan`` until stopped."""
    world = decode_world(Path(context.config.world_file).read_bytes())
    handler = PlanHandler(world, context.config.decision)
    context.bus.serve(topics.DECISION_PLAN, handler)
    context.log.info("serving plans", world=world.name, cells=list(handler.planner.grid.shape))
    context.spin()
