"""Perception's config."""

from __future__ import annotations

from typing import Annotated

import msgspec

from runtime.config import ServiceConfig


class PerceptionConfig(ServiceConfig, frozen=True, kw_only=True):
    """``world_file``: the built-in map (JSON world, design §5); ``map_rate_hz``: how often the
    map description is published. Obstacles are inflated by the vehicle's
    ``inflation_radius_m`` (half its width, ``deploy/vehicle.toml``), as decision's are."""

    world_file: str = "worlds/river.json"
    map_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.0
