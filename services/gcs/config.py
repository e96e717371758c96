"""The ground station's config: the world it shows, where the page is served, timeouts."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from landlib.rc_channels import ChannelMapping
from runtime.config import ServiceConfig, Settings
from schemas import topics
from schemas.base import Name, Positive


class RemoteConfig(Settings, frozen=True, kw_only=True):
    """The page as a stand-in remote (``remote``): ``rc_gateway``: the gateway's ground
    stream as ``HOST:PORT`` ("": the address the gateway publishes on
    ``rc_gateway/ground_stream``, a gateway on this bus); ``period_s`` (s): one packet per
    period while a page drives; ``page_timeout_s`` (s): a driving page silent this long no
    longer drives (the stream stops); ``mapping``: the gateway's channel mapping (the
    default is the gateway's default)."""

    rc_gateway: Annotated[str, msgspec.Meta(pattern=r"^$|^[^\s:]+:[0-9]{1,5}$")] = ""
    period_s: Annotated[float, msgspec.Meta(ge=0.005, le=0.1)] = 0.02
    page_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.3
    mapping: ChannelMapping = msgspec.field(default_factory=ChannelMapping)


class GcsConfig(ServiceConfig, frozen=True, kw_only=True):
    """``world_file``: the world drawn on the map (the one perception and decision use);
    ``http_host`` / ``http_port``: where the page is served, a loopback address only (the
    page can command the vehicle: reach it from elsewhere through an SSH tunnel, never an
    open port); port 0 picks a free one (the URL is in the status detail and the log).
    ``operator``: the name mode requests carry; ``plan_timeout_s`` / ``mission_timeout_s``
    (s): how long a plan or a mission may take decision; ``mode_answer_timeout_s`` (s): how
    long the page waits for the mode gate's answer; ``client_queue_length``: messages that may
    wait for a slow browser before the oldest are dropped; ``remote``: the page's sticks to
    the RC gateway; ``vehicles_period_s`` (s): how often the vehicles on the bus are
    listed for the page's picker."""

    world_file: str = "worlds/river.json"
    http_host: Literal["127.0.0.1", "::1", "localhost"] = "127.0.0.1"
    http_port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 8470
    operator: Name = "gcs"
    heartbeat_rate_hz: Annotated[float, msgspec.Meta(ge=1.0, le=50.0)] = (
        topics.GCS_HEARTBEAT.rate_hz * 2
    )
    plan_timeout_s: Positive = 60.0
    mission_timeout_s: Positive = 120.0
    mode_answer_timeout_s: Positive = 3.0
    trail_length: Annotated[int, msgspec.Meta(ge=2, le=100_000)] = 5000
    event_log_length: Annotated[int, msgspec.Meta(ge=1, le=10_000)] = 200
    client_queue_length: Annotated[int, msgspec.Meta(ge=16, le=100_000)] = 1000
    remote: RemoteConfig = msgspec.field(default_factory=RemoteConfig)
    vehicles_period_s: Annotated[float, msgspec.Meta(ge=0.5, le=60.0)] = 2.0
