"""Trajectory's bus shell: the ``trajectory/generate`` queryable.

Each request is one round of motion indices; the reply is the ``TrajectoryResult`` (winner
or verdict "none" with every reason). The query is pure: it publishes nothing, so a what-if
request cannot move the vehicle; decision authorises a winner for control ([0057]). Motion
indices that cannot be planned at all (points outside the map, drive points in the air, an
invalid inline world, no map) are refused with ``reply_err``.
"""

from __future__ import annotations

import threading
from pathlib import Path

from runtime.bus import RequestError
from runtime.service import ServiceContext
from schemas import topics
from schemas.planning import MotionIndices, TrajectoryResult
from schemas.world import World, WorldError, decode_world, world_from_object
from services.trajectory.config import TrajectoryServiceConfig
from services.trajectory.generate import InputError, TrajectoryGenerator


class GenerateHandler:
    """Answers generate requests one at a time (the solvers and the OMPL RNG are shared)."""

    def __init__(self, generator: TrajectoryGenerator, world: World | None) -> None:
        self.generator = generator
        self.world = world
        self.lock = threading.Lock()
        if world is not None:
            generator.world_model(world)  # rasterise and build FCL before the first request

    def __call__(self, indices: MotionIndices) -> TrajectoryResult:
        """The verdict on ``indices``; ``RequestError`` for indices that cannot be planned."""
        world = self.world
        if indices.world is not None:
            try:
                world = world_from_object(indices.world)
            except WorldError as error:
                raise RequestError("invalid_world", str(error)) from None
        if world is None:
            raise RequestError("bad_request", "no world: the request has none and no map is loaded")
        with self.lock:
            try:
                outcome = self.generator.generate(
                    indices, self.generator.world_model(world), indices.time_budget_s
                )
            except InputError as error:
                raise RequestError("bad_request", str(error)) from None
        return outcome.result


def main(context: ServiceContext[TrajectoryServiceConfig]) -> None:
    """Load the map, serve ``trajectory/generate`` until stopped."""
    config = context.config
    world = decode_world(Path(config.world_file).read_bytes()) if config.world_file else None
    handler = GenerateHandler(TrajectoryGenerator(config.trajectory, context.vehicle), world)
    context.bus.serve(topics.TRAJECTORY_GENERATE, handler)
    context.log.info("serving trajectories", world=world.name if world else None)
    context.spin()
