"""Trajectory's bus shell: the ``trajectory/generate`` queryable.

Each request is one round of motion indices; the reply is the ``TrajectoryResult`` (winner
or verdict "none" with every reason). The query is pure: it publishes nothing, so a what-if
request cannot move the vehicle; decision authorises a winner for control ([0057]). Motion
indices that cannot be planned at all (points outside the map, drive points in the air, an
invalid inline world, no map) are refused with ``reply_err``; an inline world of more cells
than ``max_inline_world_cells`` with ``world_too_large``, before anything is rasterised.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from runtime.bus import RequestError
from runtime.logging import EventLogger
from runtime.service import ServiceContext
from schemas import topics
from schemas.planning import MotionIndices, TrajectoryResult
from schemas.world import World, WorldError, WorldTooLarge, decode_world, world_from_object
from services.trajectory.config import TrajectoryServiceConfig
from services.trajectory.generate import InputError, TrajectoryGenerator


class GenerateHandler:
    """Answers generate requests one at a time (the solvers and the OMPL RNG are shared).

    Requests with an inline world run on a worker thread of their own, one at a time (so at
    most one inline world is being built at once), and their world model is built before they
    take their turn at the solvers: a big inline world being rasterised holds up neither the
    queryable nor the requests on the map. ``max_inline_world_cells`` is the cell budget of
    inline worlds (count). Every "none" verdict is logged on ``log`` with where the first
    segment starts and at which heading: what an operator needs to see why a leg failed.
    """

    def __init__(
        self,
        generator: TrajectoryGenerator,
        world: World | None,
        max_inline_world_cells: int,
        log: EventLogger,
    ) -> None:
        self.log = log
        self.generator = generator
        self.world = world
        self.max_inline_world_cells = max_inline_world_cells
        self.lock = threading.Lock()
        self.inline_worker = ThreadPoolExecutor(1, thread_name_prefix="trajectory-inline-world")
        if world is not None:
            generator.world_model(world)  # rasterise and build FCL before the first request

    def __call__(self, indices: MotionIndices) -> TrajectoryResult | Future[TrajectoryResult]:
        """The verdict on ``indices``, or for an inline world the future of it on the worker
        (``Bus.serve`` answers when it is done); ``RequestError`` for indices that cannot be
        planned."""
        if indices.world is not None:
            try:
                world = world_from_object(indices.world, self.max_inline_world_cells)
            except WorldTooLarge as error:
                raise RequestError("world_too_large", str(error)) from None
            except WorldError as error:
                raise RequestError("invalid_world", str(error)) from None
            return self.inline_worker.submit(self.generate, indices, world)
        if self.world is None:
            raise RequestError("bad_request", "no world: the request has none and no map is loaded")
        return self.generate(indices, self.world)

    def generate(self, indices: MotionIndices, world: World) -> TrajectoryResult:
        """The verdict on ``indices`` on ``world``; ``RequestError`` for bad indices."""
        model = self.generator.world_model(world)
        with self.lock:
            try:
                outcome = self.generator.generate(indices, model, indices.time_budget_s)
            except InputError as error:
                raise RequestError("bad_request", str(error)) from None
        result = outcome.result
        if result.verdict == "none":
            self.log.warning(
                "no trajectory",
                plan_id=indices.plan_id,
                round=indices.round,
                start_m=[round(value, 2) for value in indices.segments[0].points_m[0]],
                start_yaw_rad=indices.start_yaw_rad,
                reason=result.reason,
            )
        return result


def main(context: ServiceContext[TrajectoryServiceConfig]) -> None:
    """Load the map, serve ``trajectory/generate`` until stopped."""
    config = context.config
    world = decode_world(Path(config.world_file).read_bytes()) if config.world_file else None
    handler = GenerateHandler(
        TrajectoryGenerator(config.trajectory, context.vehicle),
        world,
        config.max_inline_world_cells,
        context.log,
    )
    context.bus.serve(topics.TRAJECTORY_GENERATE, handler)
    context.log.info("serving trajectories", world=world.name if world else None)
    context.spin()
    handler.inline_worker.shutdown(wait=False, cancel_futures=True)
