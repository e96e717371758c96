"""Decision's bus shell: the ``decision/plan``, ``decision/mission`` and
``decision/committed`` queryables, and the commits on ``decision/trajectory``.

The map is perception's live grid (``map_source = "perception"``: the built-in map and the
sensed layer, fetched by ``perception/grid`` until perception answers and kept up to date by
``perception/grid_update``; ``runtime.live_grid``); a plan or mission that comes before it
waits for it up to ``MAP_WAIT_S`` and is then refused with ``no_map``. ``map_source =
"world_file"`` plans on ``world_file`` alone, for tests that run decision without
perception. A request with an inline ``world`` is planned on that world instead. When the
live grid gains obstacles that block the rest of the committed trajectory, the task under
way is re-planned (``MissionRunner.on_new_obstacles``). ``PlanError`` and ``MissionError``
become ``reply_err`` with ``{"error": code, "detail": text}``.

An inline world is refused with ``world_too_large`` before anything is rasterised when it has
more cells than ``max_inline_world_cells``. Plan queries with an inline world run on their own
worker thread, one at a time (so at most one inline world's grid and search space is in memory)
and outside the lock of the live map's planner, which the missions share: a long what-if query
on a big world never delays a mission.

Missions run in the service's loop, not on zenoh's threads: a mission query is queued and
answered once its first leg has a trajectory (or cannot have one). The loop also takes the
vehicle state (``perception/state``), control's progress (``control/progress``), task
commands (``decision/task``: terminate, replan, abort, return, land) and control's mode
status (``control/mode``: a new sender is a restarted control, which gets the task re-sent).
Perception's tracks (``perception/objects``) go into every plan's motion indices, and a
commit one of them is predicted to hit is re-planned (``MissionRunner.on_objects``).
It publishes the mission's ``MissionStatus`` on ``decision/mission_status`` on every change
and at 1 Hz, and the geofence failsafe on ``decision/failsafe``.

Decision authorises trajectories ([0057]): each leg's winner is published on
``decision/trajectory`` (a ``CommittedTrajectory``), and ``decision/committed`` answers
control's check of a commit it received with the commit decision stands behind (or
``not_committed``), so that control follows decision's trajectories and nobody else's.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from landlib.live_map import LiveMap, with_sensed
from landlib.world import Grid
from runtime.bus import QueryFailed, RequestError
from runtime.config import ServiceConfig
from runtime.live_grid import GridFollower
from runtime.service import ServiceContext
from schemas import topics
from schemas.base import Vector3
from schemas.planning import (
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionReply,
    MissionStatus,
    MotionIndices,
    PlanRequest,
    PlanResult,
    TrajectoryResult,
)
from schemas.vehicle import FailsafeEvent, ModeStatus, VehicleState
from schemas.vehicle_description import VehicleDescription
from schemas.world import World, decode_world
from services.decision import search
from services.decision.config import DecisionConfig
from services.decision.mission import MissionError, MissionRunner
from services.decision.moving_objects import restamped
from services.decision.planner import (
    Airspace,
    HybridPlanner,
    PlanError,
    behaviour_plan_function,
    configured,
    grid_for,
    inflation_m,
    inline_world,
    plan,
    with_no_go_areas,
)

MAP_WAIT_S = 10.0
"""How long (s) a plan or mission waits for perception's first grid: perception started with
decision answers within a second or two; much longer and it is not coming."""


class DecisionServiceConfig(ServiceConfig, frozen=True, kw_only=True):
    """``map_source``: where the map comes from: "perception" (its live grid) or
    "world_file" (``world_file`` alone, the built-in map as a JSON world, design §5; for
    tests and tools that run decision without perception); ``decision``: the search,
    motion and behaviour settings (``services.decision.config``; the vehicle is the harness's
    ``context.vehicle``);
    ``arrival_tolerance_m``: a leg is done when control reports less than this to go (m);
    ``generate_timeout_s``: how long one round waits for trajectory's verdict (s);
    ``mission_reply_timeout_s``: how long a mission query waits for its first leg (s);
    ``max_abort_replans``: how often one task (leg, return or landing) is re-planned after
    control aborted it because its plan could not be followed (stuck, tracking error) before
    the mission fails (count; aborts for faults of the plant or the stack do not count);
    ``replan_lead_s``: a plan from a moving vehicle starts where it will be this much later
    (s): about the time a plan takes to reach control (planning, trajectory's verdict, the
    commit's check; 0.2-0.6 s on the sim stack);
    ``max_inline_world_cells``: the most cells (count) an inline world of a plan or mission
    may have; larger ones are refused with ``world_too_large``. 10 M cells (1 km x 200 m x
    50 m at 1 m) peak at 0.4 GB and plan in 0.9 s here, and trajectory builds them in 2.5 s,
    within ``generate_timeout_s`` (docs/decision.md);
    ``busy_step_limit_s``: how long (s) one step of the mission loop (a leg planned, its
    rounds waiting for trajectory's verdicts) keeps the heartbeat; a step that takes longer
    is taken for hung: the heartbeat stops and the supervisor restarts decision."""

    map_source: Literal["perception", "world_file"] = "perception"
    world_file: str = "worlds/river.json"
    decision: DecisionConfig = msgspec.field(default_factory=DecisionConfig)
    arrival_tolerance_m: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 1.0
    generate_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 5.0
    mission_reply_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)] = 60.0
    max_abort_replans: Annotated[int, msgspec.Meta(ge=0, le=100)] = 2
    replan_lead_s: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.5
    max_inline_world_cells: Annotated[int, msgspec.Meta(ge=1, le=600_000_000)] = 10_000_000
    busy_step_limit_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 30.0


class PlanHandler:
    """Answers plan requests: those on the live map one at a time, since its planner's scratch
    arrays are shared; those with an inline world one at a time on their own worker thread.

    ``max_inline_world_cells`` is the cell budget of inline worlds (count). The live map is
    ``world`` with the sensed layer ``sensed`` (None: nothing sensed); without a world (the
    live grid not arrived yet) plans on it are refused with ``no_map``.
    """

    def __init__(
        self,
        world: World | None,
        config: DecisionConfig,
        vehicle: VehicleDescription,
        max_inline_world_cells: int,
    ) -> None:
        """Rasterise ``world`` and warm the JIT, so the first query pays neither."""
        self.world = world
        self.sensed: np.ndarray | None = None
        self.config = config
        self.vehicle = vehicle
        self.max_inline_world_cells = max_inline_world_cells
        search.warm_up()
        self._planner = (
            HybridPlanner(grid_for(world, config, vehicle), config, vehicle)
            if world is not None else None
        )
        self.has_map = threading.Event()
        if world is not None:
            self.has_map.set()
        self.lock = threading.Lock()
        self.inline_worker = ThreadPoolExecutor(1, thread_name_prefix="decision-inline-world")
        self.inline_grid: tuple[dict[str, Any], Grid] | None = None
        """The latest mission's inline world document and its grid (missions' loop only)."""
        self._built_in: tuple[World, Grid] | None = None
        """The live map's world and its raster without the sensed layer."""

    @property
    def planner(self) -> HybridPlanner:
        """The live map's planner; ``PlanError`` "no_map" before the live grid arrived."""
        planner = self._planner
        if planner is None:
            raise PlanError("no_map", "no map yet: perception's live grid has not arrived")
        return planner

    def set_map(self, world: World, sensed: np.ndarray) -> np.ndarray:
        """Plan on ``world`` with the sensed layer ``sensed`` from now on; the cells (``N x
        3``) blocked now that were free on the previous live map of the same world.

        A new sensed layer of the same world (perception's updates) reuses the world's
        raster and the previous map's search scratch: per update only the sensed cells are
        inflated (a city's 16 M cells took 1.1 s a map rebuilt whole)."""
        if self._built_in is None or self._built_in[0] is not world:
            self._built_in = (world, grid_for(world, self.config, self.vehicle))
        grid = with_sensed(self._built_in[1], sensed, inflation_m(self.config, self.vehicle))
        previous_planner = self._planner
        scratch = (
            previous_planner.space.scratch
            if previous_planner is not None and previous_planner.grid.shape == grid.shape
            else None
        )
        # The searches of the two planners share the scratch: they run under self.lock only.
        planner = HybridPlanner(grid, self.config, self.vehicle, search.SearchSpace(grid, scratch))
        with self.lock:
            previous = self._planner
            self.world, self.sensed, self._planner = world, sensed, planner
        self.has_map.set()
        if previous is None or previous.grid.shape != grid.shape:
            return np.zeros((0, 3), dtype=np.int64)
        return np.argwhere(grid.blocked & ~previous.grid.blocked)

    def __call__(self, request: PlanRequest) -> PlanResult | Future[PlanResult]:
        """The plan of ``request``, or for an inline world the future of it on the worker
        (``Bus.serve`` answers when it is done); ``RequestError`` with the planner's error
        code."""
        try:
            if request.world is not None:
                world = inline_world(request.world, self.max_inline_world_cells)
                return self.inline_worker.submit(
                    self.plan_inline, world, msgspec.structs.replace(request, world=None)
                )
            self.has_map.wait(MAP_WAIT_S)
            with self.lock:
                config = configured(self.config, request)
                planner = self.planner
                if (
                    config.search.clearance_m != self.config.search.clearance_m
                    or request.no_go_areas
                ):
                    # The inflation changed or no-go areas are added: the live grid does not
                    # fit, rasterise anew.
                    assert self.world is not None  # there is a planner
                    world = with_no_go_areas(self.world, request.no_go_areas)
                    grid = grid_for(world, config, self.vehicle, self.sensed)
                    space = search.SearchSpace(grid, planner.space.scratch)
                    return HybridPlanner(grid, config, self.vehicle, space).plan(
                        msgspec.structs.replace(request, parameters={}), config
                    )
                return planner.plan(request)
        except PlanError as error:
            raise RequestError(error.code, error.detail) from None

    def plan_inline(self, world: World, request: PlanRequest) -> PlanResult:
        """The plan of ``request`` on the inline ``world`` (on the worker thread)."""
        try:
            return plan(world, request, self.config, self.vehicle)
        except PlanError as error:
            raise RequestError(error.code, error.detail) from None

    def plan_round(
        self, request: PlanRequest, config: DecisionConfig, forbidden_m: list[Vector3]
    ) -> PlanResult:
        """One round of the behaviour decision, under the same lock as the plan queries."""
        with self.lock:
            planner = self.planner
            assert self.world is not None  # there is a planner
            return behaviour_plan_function(self.world, planner, self.sensed)(
                request, config, forbidden_m
            )

    def mission_grid(self, document: dict[str, Any] | None) -> Grid:
        """The grid of a mission's world: the live map's, or its inline world's (the latest
        one rasterised once and kept: the airspace asks at every loop step)."""
        if document is None:
            return self.planner.grid
        if self.inline_grid is None or self.inline_grid[0] is not document:
            world = inline_world(document, self.max_inline_world_cells)
            self.inline_grid = (document, grid_for(world, self.config, self.vehicle))
        return self.inline_grid[1]


def in_cells(grid: Grid, cells: np.ndarray) -> Callable[[list[Vector3]], bool]:
    """A test of points (m): True when one of them lies in one of ``cells`` (``N x 3``) of
    ``grid``."""
    members = {(int(i), int(j), int(k)) for i, j, k in cells.tolist()}

    def any_inside(points_m: list[Vector3]) -> bool:
        return any(grid.cell_of(point) in members for point in points_m)

    return any_inside


def main(context: ServiceContext[DecisionServiceConfig]) -> None:
    """Load the map, serve plans and missions until stopped."""
    config = context.config
    bus = context.bus
    world = (
        decode_world(Path(config.world_file).read_bytes())
        if config.map_source == "world_file" else None
    )
    handler = PlanHandler(
        world, config.decision, context.vehicle, config.max_inline_world_cells
    )
    bus.serve(topics.DECISION_PLAN, handler)
    indices_publisher = bus.publisher(topics.DECISION_MOTION_INDICES)
    commit_publisher = bus.publisher(topics.DECISION_TRAJECTORY)
    status_publisher = bus.publisher(topics.DECISION_MISSION_STATUS)
    failsafe_publisher = bus.publisher(topics.DECISION_FAILSAFE)

    def publish_failsafe(event: FailsafeEvent) -> None:
        context.log.warning("failsafe", kind=event.kind, state=event.state,
                            action=event.action, detail=event.detail)
        failsafe_publisher.put(event)

    def generate(indices: MotionIndices) -> TrajectoryResult:
        try:
            result: TrajectoryResult = bus.request(
                topics.TRAJECTORY_GENERATE, indices, config.generate_timeout_s
            )
        except QueryFailed as failure:
            raise MissionError(f"trajectory_{failure.code}", failure.detail) from None
        return result

    runner = MissionRunner(
        handler.plan_round,
        config.decision,
        generate,
        indices_publisher.put,
        config.arrival_tolerance_m,
        context.clock.now_s,
        publish_commit=commit_publisher.put,
        airspace=Airspace(handler.mission_grid, context.vehicle),
        publish_failsafe=publish_failsafe,
        max_abort_replans=config.max_abort_replans,
        replan_lead_s=config.replan_lead_s,
        # The inscribed radius: a re-plan only for a sure hit, so that a commit trajectory
        # found clear (its box against the same spheres) is not re-planned at once.
        body_radius_m=0.5 * context.vehicle.body.width_m,
        stop_deceleration_m_s2=context.vehicle.ground.max_deceleration_m_s2,
    )
    events: queue.Queue[tuple[str, Any]] = queue.Queue()
    latest_state: list[VehicleState] = []

    def on_map(live_map: LiveMap, _region: tuple[slice, slice, slice] | None) -> None:
        newly_blocked = handler.set_map(live_map.world, live_map.sensed.copy())
        if len(newly_blocked):
            events.put(("obstacles", (live_map.version, newly_blocked, context.clock.now_s())))

    follower = (
        GridFollower(bus, context.log, on_map, "decision")
        if config.map_source == "perception" else None
    )

    def on_state(state: VehicleState) -> None:
        latest_state[:] = [state]

    control_sender = [""]

    def on_mode(status: ModeStatus) -> None:
        # At 10 Hz: only a change of sender is news for the loop.
        if status.sender != control_sender[0]:
            control_sender[0] = status.sender
            events.put(("mode", status))

    def on_mission(mission: Mission) -> MissionReply:
        if mission.world is None and not handler.has_map.wait(MAP_WAIT_S):
            raise RequestError("no_map", "no map: perception's live grid has not arrived")
        # Refused before it replaces the mission under way: a bad inline world or a no-go
        # area outside the map.
        try:
            mission_world = (
                inline_world(mission.world, config.max_inline_world_cells)
                if mission.world is not None else handler.world
            )
            if mission_world is not None:
                with_no_go_areas(mission_world, mission.no_go_areas)
        except PlanError as error:
            raise RequestError(error.code, error.detail) from None
        answer: Future[MissionReply] = Future()
        events.put(("mission", (mission, answer)))
        try:
            return answer.result(timeout=config.mission_reply_timeout_s)
        except FutureTimeout:
            raise RequestError(
                "timeout",
                f"mission {mission.mission_id} not planned within "
                f"{config.mission_reply_timeout_s} s",
            ) from None
        except MissionError as error:
            raise RequestError(error.code, error.detail) from None

    bus.subscribe(topics.PERCEPTION_STATE, on_state)
    bus.subscribe(topics.CONTROL_PROGRESS, lambda progress: events.put(("progress", progress)))
    bus.subscribe(topics.DECISION_TASK, lambda command: events.put(("task", command)))
    bus.subscribe(
        topics.PERCEPTION_OBJECTS,
        lambda tracks: events.put(("objects", restamped(tracks, context.clock.now_s()))),
    )
    bus.subscribe(topics.CONTROL_MODE, on_mode)
    bus.serve(topics.DECISION_MISSION, on_mission)

    def on_commit_query(query: CommitQuery) -> CommittedTrajectory:
        try:
            return runner.commit_for(query)
        except MissionError as error:
            raise RequestError(error.code, error.detail) from None

    bus.serve(topics.DECISION_COMMITTED, on_commit_query)

    last_reported = [""]
    last_status: list[tuple[MissionStatus, float]] = []

    def publish_status() -> None:
        """The mission status on every change and at 1 Hz."""
        status = runner.status()
        if last_status:
            previous, sent_s = last_status[0]
            changed = msgspec.structs.replace(previous, stamp_s=status.stamp_s) != status
            if not changed and status.stamp_s - sent_s < 1.0:
                return
        status_publisher.put(status)
        last_status[:] = [(status, status.stamp_s)]

    def step() -> None:
        if latest_state:
            state = latest_state[0]
            runner.on_position(
                state.position_m, state.yaw_rad, state.velocity_m_s, state.yaw_rate_rad_s
            )
        while True:
            try:
                kind, payload = events.get_nowait()
            except queue.Empty:
                break
            if kind == "mission":
                mission, answer = payload
                try:
                    report = runner.start(mission)
                    answer.set_result(
                        MissionReply(
                            mission_id=mission.mission_id, accepted=True, detail=report.summary
                        )
                    )
                except MissionError as error:
                    answer.set_exception(error)
            elif kind == "progress":
                runner.on_progress(payload)
            elif kind == "obstacles":
                version, cells, applied_s = payload
                taken_s = context.clock.now_s()
                replanned = runner.on_new_obstacles(in_cells(handler.planner.grid, cells))
                if replanned is not None:
                    context.log.info("re-planned: a new obstacle blocks the path",
                                     grid_version=version, cells=len(cells),
                                     waited_s=round(taken_s - applied_s, 3),
                                     planned_s=round(context.clock.now_s() - taken_s, 3),
                                     summary=replanned.summary)
            elif kind == "mode":
                previous = runner.control_sender
                resent = runner.on_mode(payload)
                if previous is not None and runner.control_sender not in (previous, None):
                    context.log.warning("control restarted", sender=payload.sender,
                                        previous=previous, is_replanned=resent is not None,
                                        state=runner.state, detail=runner.detail)
            elif kind == "objects":
                replanned = runner.on_objects(payload)
                if replanned is not None:
                    context.log.info("re-planned around a moving object",
                                     detail=replanned.summary)
            else:
                context.log.info("task", action=payload.action, reason=payload.reason,
                                 state=runner.state)
                runner.on_task(payload)
        summary = f"mission {runner.state}: {runner.detail}".strip()
        if summary != last_reported[0]:
            context.log.info("mission", state=runner.state, detail=runner.detail)
            last_reported[0] = summary
        if follower is not None and follower.version is None:
            context.set_status("degraded", f"waiting for perception's grid; {summary}",
                               counters=follower.counters)
        else:
            context.set_status("ok", summary, counters=follower.counters if follower else None)
        publish_status()

    context.log.info("serving plans", map_source=config.map_source,
                     world=world.name if world is not None else None)
    # A step may plan a mission's leg and wait for trajectory's candidates (up to
    # generate_timeout_s a round): it keeps the heartbeat while it does, within a bound.
    context.rate_loop(20.0, lambda: context.beating(step, config.busy_step_limit_s))
    if follower is not None:
        follower.close()
    # Stopping: answer the missions still queued, so that no query thread waits for them.
    handler.inline_worker.shutdown(wait=False, cancel_futures=True)
    while not events.empty():
        kind, payload = events.get_nowait()
        if kind == "mission":
            payload[1].set_exception(MissionError("stopping", "decision is stopping"))
