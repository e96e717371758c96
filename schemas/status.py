"""Messages every service shares: its status heartbeat, error replies, the map's description."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from schemas.base import Message, Name, NonNegative, Stamp, Text, Vector3

KeyTemplate = Annotated[str, msgspec.Meta(min_length=1, max_length=200)]


class DeclaredKeys(Message, frozen=True, kw_only=True):
    """The key templates a service has used on the bus, by role (``schemas.interfaces``)."""

    publishes: list[KeyTemplate] = []
    subscribes: list[KeyTemplate] = []
    serves: list[KeyTemplate] = []
    queries: list[KeyTemplate] = []


class ServiceStatus(Message, frozen=True, kw_only=True):
    """A service's heartbeat (>= 1 Hz): health, faults, counters of what it dropped, and the
    keys it has declared (to check against its interface)."""

    service: Name
    stamp_s: Stamp
    state: Literal["starting", "ok", "degraded", "fault", "stopping"]
    detail: Text = ""
    faults: list[Text] = []
    counters: dict[Name, Annotated[int, msgspec.Meta(ge=0)]] = {}
    uptime_s: NonNegative = 0.0
    declared: DeclaredKeys = DeclaredKeys()


class ErrorReply(Message, frozen=True, kw_only=True):
    """The body of every ``reply_err``: a machine-readable code and a sentence for a person."""

    error: Name
    detail: Text


class MapInfo(Message, frozen=True, kw_only=True):
    """Perception -> bus: the grid decision plans on (its world and its size)."""

    stamp_s: Stamp
    world_name: Name
    size_m: Vector3
    resolution_m: Annotated[float, msgspec.Meta(gt=0.0)]
    cells: tuple[int, int, int]
    occupied_cells: Annotated[int, msgspec.Meta(ge=0)]
    drivable_cells: Annotated[int, msgspec.Meta(ge=0)]
    version: Annotated[int, msgspec.Meta(ge=0)] = 0


class ClockTick(Message, frozen=True, kw_only=True):
    """The simulator's clock (s), for services that run on simulation time."""

    stamp_s: Stamp
    speed_factor: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 1.0


class GcsHeartbeat(Message, frozen=True, kw_only=True):
    """The ground station's link heartbeat (>= 1 Hz): control watches it once it has been
    heard, and raises ``gcs_link_loss`` when it stops."""

    stamp_s: Stamp
    operator: Name
