"""Trajectory's bus shell: the ``trajectory/generate`` queryable.

Each request is one round of motion indices; the reply is the ``TrajectoryResult`` (winner
or verdict "none" with every reason). The query is pure: it publishes nothing, so a what-if
request cannot move the vehicle; decision authorises a winner for control ([0057]). Motion
indices that cannot be planned at all (points outside the map, drive points in the air, an
invalid inline world, no map) are refused with ``reply_err``; an inline world of more cells
than ``max_inline_world_cells`` with ``world_too_large``, before anything is rasterised.

The map is perception's live grid (``map_source = "perception"``, ``runtime.live_grid``): its
model (the built-in map with the sensed layer occupied) is built on a worker thread when the
map changes (a request that comes first waits for it); a request without an inline world
that comes before the grid waits for it up to ``MAP_WAIT_S`` and is then refused with
``no_map``; ``map_source = "world_file"`` checks against ``world_file`` alone.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import msgspec
import numpy as np

from landlib.live_map import LiveMap
from landlib.world import with_no_go_areas
from runtime.bus import RequestError
from runtime.live_grid import GridFollower
from runtime.logging import EventLogger
from runtime.service import ServiceContext
from schemas import topics
from schemas.planning import MotionIndices, NoGoArea, TrajectoryResult
from schemas.world import World, WorldError, WorldTooLarge, decode_world, world_from_object
from services.trajectory.config import TrajectoryServiceConfig
from services.trajectory.generate import InputError, TrajectoryGenerator, WorldModel

MAP_WAIT_S = 10.0
"""How long (s) a request waits for perception's first grid (as decision's plans do)."""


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
        follows_perception: bool = False,
    ) -> None:
        self.log = log
        self.follows_perception = follows_perception
        self.generator = generator
        self.world = world
        self.max_inline_world_cells = max_inline_world_cells
        self.lock = threading.Lock()
        self.inline_worker = ThreadPoolExecutor(1, thread_name_prefix="trajectory-inline-world")
        if world is not None:
            generator.world_model(world)  # rasterise and build FCL before the first request
        self._live: tuple[str, World, np.ndarray] | None = None
        """The live map's latest (grid id and version, world, sensed layer)."""
        self._live_models: list[tuple[str, WorldModel] | None] = [None, None]
        """The live map's model without no-go areas, and the latest with them (by key)."""
        self._live_lock = threading.Lock()
        self._has_live = threading.Event()
        self.live_builder = ThreadPoolExecutor(1, thread_name_prefix="trajectory-live-map")

    def set_map(self, live_map: LiveMap) -> None:
        """Check against ``live_map`` from the next request on; its model is built now on the
        builder's thread (the world's once, 0.2-0.3 s on the river world and 3-5 s on the
        city's; a new sensed layer on it in tens of ms: a re-plan after a new obstacle then
        does not wait for it; builds queued behind a newer map find it built)."""
        key = f"{live_map.grid_id}:{live_map.version}"
        self._live = (key, live_map.world, live_map.sensed.copy())
        self._has_live.set()
        self.live_builder.submit(self.live_model)

    def live_model(self, no_go_areas: list[NoGoArea] | None = None) -> WorldModel | None:
        """The live map's model (with ``no_go_areas`` as obstacles), built if the map or the
        areas changed since the last one was built; None before the live grid arrived (and
        without it, the world file's model is used). The model without areas and the latest
        one with them are kept: a mission's rounds and re-plans share its areas."""
        live = self._live
        if live is None:
            return None
        key, world, sensed = live
        if no_go_areas:
            key += ":" + msgspec.json.encode(no_go_areas).decode()
            try:
                world = with_no_go_areas(world, no_go_areas)
            except WorldError as error:
                raise RequestError("bad_no_go_area", str(error)) from None
        slot = 1 if no_go_areas else 0
        with self._live_lock:
            kept = self._live_models[slot]
            if kept is None or kept[0] != key:
                kept = (key, self.generator.sensed_model(world, sensed))
                self._live_models[slot] = kept
            return kept[1]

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
            return self.inline_worker.submit(
                self.generate, indices, self.with_areas(world, indices)
            )
        if self.follows_perception:
            self._has_live.wait(MAP_WAIT_S)
        live = self.live_model(indices.no_go_areas)
        if live is not None:
            return self.generate(indices, live)
        if self.world is None:
            if self.follows_perception:
                raise RequestError("no_map", "no map yet: perception's live grid has not arrived")
            raise RequestError("bad_request", "no world: the request has none and no map is loaded")
        return self.generate(indices, self.with_areas(self.world, indices))

    @staticmethod
    def with_areas(world: World, indices: MotionIndices) -> World:
        """``world`` with the indices' no-go areas as obstacles; ``RequestError``
        "bad_no_go_area" naming one outside it."""
        try:
            return with_no_go_areas(world, indices.no_go_areas)
        except WorldError as error:
            raise RequestError("bad_no_go_area", str(error)) from None

    def generate(self, indices: MotionIndices, world: World | WorldModel) -> TrajectoryResult:
        """The verdict on ``indices`` on ``world`` (or its model); ``RequestError`` for bad
        indices."""
        model = world if isinstance(world, WorldModel) else self.generator.world_model(world)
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
    follows_perception = config.map_source == "perception"
    world = (
        decode_world(Path(config.world_file).read_bytes())
        if config.world_file and not follows_perception else None
    )
    handler = GenerateHandler(
        TrajectoryGenerator(config.trajectory, context.vehicle),
        world,
        config.max_inline_world_cells,
        context.log,
        follows_perception,
    )
    context.bus.serve(topics.TRAJECTORY_GENERATE, handler)
    follower = (
        GridFollower(context.bus, context.log, lambda live_map, _region: handler.set_map(live_map),
                     "trajectory")
        if follows_perception else None
    )
    context.log.info("serving trajectories", map_source=config.map_source,
                     world=world.name if world else None)
    context.spin()
    if follower is not None:
        follower.close()
    handler.inline_worker.shutdown(wait=False, cancel_futures=True)
    handler.live_builder.shutdown(wait=False, cancel_futures=True)
