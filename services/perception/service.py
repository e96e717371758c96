"""Perception's bus shell: load the map, publish it, keep the live grid, estimate (or relay)
the vehicle state, track the moving objects the detector reports."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from landlib.freshness import StampAge
from landlib.geodesy import DEFAULT_ORIGIN_GEODETIC
from landlib.world import rasterise
from runtime.command_authority import SequencedPublisher, new_sender_id
from runtime.service import ServiceContext
from schemas import topics
from schemas.objects import ObjectDetections
from schemas.occupancy import GridRequest, OccupancyGrid
from schemas.sensors import ImuBatch, UltrasonicRanges, VisionDetections
from schemas.vehicle import VehicleState
from schemas.world import World, decode_world
from services.perception.config import PerceptionConfig
from services.perception.estimator import StateEstimator
from services.perception.mapping import describe_map, restamped
from services.perception.occupancy import OccupancyMapper
from services.perception.tracking import Tracker

SENSOR_TOPICS = {
    "flight_controller": (
        topics.BRIDGE_IMU,
        topics.BRIDGE_GPS,
        topics.BRIDGE_MAGNETOMETER,
        topics.BRIDGE_BAROMETER,
    ),
    "simulator": (topics.SIM_IMU, topics.SIM_GPS, topics.SIM_MAGNETOMETER, topics.SIM_BAROMETER),
}
"""The IMU, GPS, magnetometer and barometer topics, by ``sensors``."""


def subscriptions(config: PerceptionConfig) -> tuple[topics.Topic, ...]:
    """The topics perception subscribes to with ``config``: the fused estimator never reads
    ``sim/truth`` (a test holds it to that)."""
    if config.source == "simulation_truth":
        return (topics.SIM_TRUTH,)
    # The flight controller's estimate is stamped on its boot clock, its sensors' clock (the
    # simulator's: its autopilot boots at simulation time 0). Heard even when not fused (the
    # estimator drops it then), so that the interface is the same either way.
    estimate = (topics.BRIDGE_FLIGHT_ESTIMATE,)
    return (
        *SENSOR_TOPICS[config.sensors],
        topics.BRIDGE_GROUND_STATE,
        topics.BRIDGE_FLIGHT_STATE,
        *estimate,
    )


GRID_SENSORS = (topics.SIM_ULTRASONIC, topics.SIM_VISION)
"""What the live grid integrates; its pose is perception's own ``perception/state``."""


def grid_subscriptions(config: PerceptionConfig) -> tuple[topics.Topic, ...]:
    """The topics the live grid subscribes to with ``config`` (never ``sim/truth``)."""
    if not config.is_simulation:
        return ()  # no ultrasonic or camera drivers outside simulation yet
    return (*GRID_SENSORS, topics.PERCEPTION_STATE)


TRACKER_SENSORS = (topics.SIM_OBJECTS,)
"""What the tracker tracks (the simulator's object detector: the only one so far); the
intents are relative to the vehicle's heading in perception's own ``perception/state``."""


def tracking_subscriptions(config: PerceptionConfig) -> tuple[topics.Topic, ...]:
    """The topics the moving-object tracker subscribes to with ``config`` (never
    ``sim/truth``)."""
    if not config.is_simulation:
        return ()  # no object detector outside simulation yet
    return (*TRACKER_SENSORS, topics.PERCEPTION_STATE)


def main(context: ServiceContext[PerceptionConfig]) -> None:
    """Publish the map description at ``map_rate_hz`` and the state as ``source`` says."""
    config = context.config
    world = decode_world(Path(config.world_file).read_bytes())
    grid = rasterise(world, context.vehicle.inflation_radius_m)
    map_publisher = context.bus.publisher(topics.PERCEPTION_MAP)
    publish_state: Callable[[], None] | None = None
    if config.source == "simulation_truth":
        _relay_truth(context)
    else:
        publish_state = _fuse(context, world)
    # Its own state, for the grid's pose and the tracker's heading: one subscription (two
    # would decode, and count, every message twice), handed to each.
    own_state: list[Callable[[VehicleState], None]] = []
    mapper = _keep_grid(context, world, own_state)
    if config.is_simulation:
        _track(context, own_state)
    if own_state:

        def on_own_state(state: VehicleState) -> None:
            for listener in own_state:
                listener(state)

        context.bus.subscribe(topics.PERCEPTION_STATE, on_own_state)
    context.log.info("map loaded", world=world.name, cells=list(grid.shape), source=config.source)
    map_period_s = 1.0 / config.map_rate_hz
    map_due_s = context.clock.now_s()
    map_info = describe_map(world, grid)

    def step() -> None:
        nonlocal map_due_s
        if publish_state is not None:
            publish_state()
        now_s = context.clock.now_s()
        if now_s >= map_due_s:
            map_publisher.put(restamped(map_info, now_s, mapper.version))
            map_due_s = max(map_due_s + map_period_s, now_s)

    # One loop: a hung estimator stops the heartbeat, and the supervisor restarts it.
    rate_hz = config.estimator.publish_rate_hz if publish_state is not None else config.map_rate_hz
    context.rate_loop(rate_hz, step)


def _keep_grid(
    context: ServiceContext[PerceptionConfig],
    world: World,
    own_state: list[Callable[[VehicleState], None]],
) -> OccupancyMapper:
    """Keep the live grid (``occupancy``) on the ultrasonic rays and the camera at the pose
    perception publishes, publish its updates from the sensors' callbacks (at most one per
    ``update_period_s``) and serve the full grid. The pose comes back over the bus (zenoh
    delivers a session's own publications to it), so the grid uses exactly the state every
    other service sees, whether relayed or fused, and the estimator's code is not involved;
    its listener joins ``own_state``."""
    mapper = OccupancyMapper(world, context.config.grid, new_sender_id("perception"))
    lock = threading.Lock()
    update_publisher = context.bus.publisher(topics.PERCEPTION_GRID_UPDATE)
    poses: list[VehicleState] = []
    published_s = [-math.inf]

    def integrate(reading: UltrasonicRanges | VisionDetections) -> None:
        if not poses:
            return  # no pose yet: nowhere to put the reading
        with lock:
            if isinstance(reading, UltrasonicRanges):
                mapper.on_ultrasonic(reading, poses[0])
            else:
                mapper.on_vision(reading, poses[0])
            now_s = context.clock.now_s()
            if now_s - published_s[0] < context.config.grid.update_period_s:
                return
            update = mapper.take_update(now_s)
            if update is None:
                return
            published_s[0] = now_s
            # Published under the lock: the versions go out in order.
            update_publisher.put(update)

    def on_pose(state: VehicleState) -> None:
        poses[:] = [state]

    def full_grid(request: GridRequest) -> OccupancyGrid:
        with lock:
            grid = mapper.full_grid(context.clock.now_s())
        context.log.info("full grid", requester=request.requester, version=grid.version)
        return grid

    handlers: dict[topics.Topic, Callable[[Any], None]] = {
        topics.SIM_ULTRASONIC: integrate,
        topics.SIM_VISION: integrate,
    }
    for topic in grid_subscriptions(context.config):
        if topic is topics.PERCEPTION_STATE:
            own_state.append(on_pose)
        else:
            context.bus.subscribe(topic, handlers[topic])
    context.bus.serve(topics.PERCEPTION_GRID, full_grid)
    return mapper


def _state_publisher(context: ServiceContext[PerceptionConfig]) -> SequencedPublisher:
    """``perception/state`` in perception's own sequence (a relayed state too: control takes
    one publisher's states, in sequence)."""
    publisher = context.bus.publisher(topics.PERCEPTION_STATE)
    return SequencedPublisher(publisher, new_sender_id("perception"))


def _relay_truth(context: ServiceContext[PerceptionConfig]) -> None:
    state_publisher = _state_publisher(context)

    def relay(state: VehicleState) -> None:
        state_publisher.put(state)

    for topic in subscriptions(context.config):
        context.bus.subscribe(topic, relay)


def _fuse(context: ServiceContext[PerceptionConfig], world: World) -> Callable[[], None]:
    """Run the estimator on the sensors (callbacks); return the step that publishes its
    state (at ``publish_rate_hz``)."""
    settings = context.config.estimator
    estimator = StateEstimator(
        settings,
        world.origin_geodetic or DEFAULT_ORIGIN_GEODETIC,
        context.vehicle.body.wheelbase_m,
    )
    lock = threading.Lock()
    # The sensors stamp with their own clock (the simulator's): the estimator judges
    # timeouts on it, at the newest IMU stamp plus how long that batch has aged since.
    # Only batches the estimator took move that clock: a stranger's far stamp does not.
    imu_age = StampAge()

    def on_imu(batch: ImuBatch) -> None:
        before_s = estimator.clock_s
        estimator.on_imu(batch)
        if estimator.clock_s < before_s:
            imu_age.reset()  # a new timeline (the simulator restarted): a new offset
        if estimator.clock_s != before_s:
            imu_age.observe(estimator.clock_s, context.clock.now_s())

    def sensor_now_s() -> float:
        """Now on the sensors' clock (-inf before the first IMU sample)."""
        newest_s = estimator.clock_s
        if newest_s == -math.inf:
            return newest_s
        return newest_s + max(0.0, imu_age.age_s(newest_s, context.clock.now_s()))

    imu, gps, magnetometer, barometer = SENSOR_TOPICS[context.config.sensors]
    handlers: dict[topics.Topic, Callable[[Any], None]] = {
        imu: on_imu,
        gps: estimator.on_gps,
        magnetometer: estimator.on_magnetometer,
        barometer: estimator.on_barometer,
        # The bridges stamp with their own clocks: judged by arrival on the sensors' clock.
        topics.BRIDGE_GROUND_STATE: lambda ground: estimator.on_ground(ground, sensor_now_s()),
        topics.BRIDGE_FLIGHT_STATE: lambda flight: estimator.on_flight(flight, sensor_now_s()),
        topics.BRIDGE_FLIGHT_ESTIMATE: estimator.on_flight_estimate,
    }

    def locked(handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def handle(message: Any) -> None:
            with lock:
                handler(message)

        return handle

    for topic in subscriptions(context.config):
        context.bus.subscribe(topic, locked(handlers[topic]))
    state_publisher = _state_publisher(context)
    last_health = ""

    def publish_state() -> None:
        nonlocal last_health
        with lock:
            now_s = sensor_now_s()
            state = estimator.state(now_s)
            health, in_use, faults = estimator.health(now_s)
            counters = estimator.counters()
        if health != last_health:
            context.log.info("state estimate", health=health, sensors=in_use, faults=faults)
            last_health = health
        if state is None or health == "invalid":
            # Withheld: control sees the state go stale and holds (its state_invalid).
            context.set_status("fault", "state invalid", faults, counters)
            return
        context.set_status(
            "ok" if health == "ok" else "degraded", ", ".join(in_use), faults, counters
        )
        state_publisher.put(state)

    return publish_state


def _track(
    context: ServiceContext[PerceptionConfig], own_state: list[Callable[[VehicleState], None]]
) -> None:
    """Track the detector's scans; publish the tracks after each scan (the vehicle's heading
    from perception's own state: its listener joins ``own_state``). The tracker's counts
    (dropped detections, births, deaths) go into the status heartbeat as ``tracking_*``."""
    tracker = Tracker(context.config.tracking)
    publisher = context.bus.publisher(topics.PERCEPTION_OBJECTS)
    lock = threading.Lock()
    heading_rad: float | None = None

    def on_state(state: VehicleState) -> None:
        nonlocal heading_rad
        heading_rad = state.yaw_rad

    def on_scan(scan: ObjectDetections) -> None:
        with lock:
            tracker.update(scan)
            tracks = tracker.published(heading_rad)
            counters = dict(tracker.counters)
        for name, count in counters.items():
            context.bus.record_highest(f"tracking_{name}", count)
        publisher.put(tracks)

    own_state.append(on_state)
    context.bus.subscribe(topics.SIM_OBJECTS, on_scan)
