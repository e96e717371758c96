"""Perception's bus shell: load the map, publish it, relay the simulated state."""

from __future__ import annotations

from pathlib import Path

from landlib.world import rasterise
from runtime.service import ServiceContext
from schemas import topics
from schemas.vehicle import VehicleState
from schemas.world import decode_world
from services.perception.config import PerceptionConfig
from services.perception.mapping import describe_map


def main(context: ServiceContext[PerceptionConfig]) -> None:
    """Publish the map description at ``map_rate_hz``; in simulation relay ground truth."""
    config = context.config
    world = decode_world(Path(config.world_file).read_bytes())
    grid = rasterise(world, context.vehicle.inflation_radius_m)
    map_publisher = context.bus.publisher(topics.PERCEPTION_MAP)
    if config.is_simulation:
        state_publisher = context.bus.publisher(topics.PERCEPTION_STATE)

        def relay(state: VehicleState) -> None:
            state_publisher.put(state)

        context.bus.subscribe(topics.SIM_TRUTH, relay)
    else:
        context.set_status("degraded", "no state estimate: sensor fusion is not built yet")
    context.log.info("map loaded", world=world.name, cells=list(grid.shape))

    def publish_map() -> None:
        map_publisher.put(describe_map(world, grid, context.clock.now_s(), version=0))

    context.rate_loop(config.map_rate_hz, publish_map)
