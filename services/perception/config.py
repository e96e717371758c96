"""Perception's config."""

from __future__ import annotations

from typing import Annotated

import msgspec

from runtime.config import ServiceConfig


class PerceptionConfig(ServiceConfig):
    """``world_file``: the built-in map (JSON world, design §5); ``vehicle_radius_m``: obstacle
    inflation (m); ``map_rate_hz``: how often the map description is published."""

    world_file: str = "worlds/river.json"
    vehicle_radius_m: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 1.0
    map_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.0
