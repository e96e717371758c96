"""The RC gateway's config: which input, its transport, the channel mapping, the timeout."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from runtime.config import ServiceConfig, Settings
from schemas import topics
from schemas.base import Positive
from services.rc_gateway.mapping import ChannelMapping

SystemId = Annotated[int, msgspec.Meta(ge=1, le=255)]


class SbusInputConfig(Settings, frozen=True, kw_only=True):
    """An SBUS receiver on ``port`` (a serial device, or the simulator's pseudo-terminal).
    The line is 100 000 baud 8E2; SBUS is inverted, which a USB adapter's inverter (or its
    FTDI setting) undoes before the bytes reach the port. A pty ignores the line settings."""

    port: str = "/dev/ttyUSB0"
    baudrate: Annotated[int, msgspec.Meta(ge=1200, le=4_000_000)] = 100_000


class MavlinkInputConfig(Settings, frozen=True, kw_only=True):
    """MAVLink RC on its own link ``url`` (pymavlink: ``udpin:``, ``udpout:``, ``tcp:`` or a
    serial device); only messages of ``ground_system_id`` count (None: any system).
    ``system_id`` is the vehicle's (SYSID_THISMAV), what the gateway sends as."""

    url: str = "udpin:127.0.0.1:14560"
    ground_system_id: SystemId | None = 255
    system_id: SystemId = 1


class GroundStreamInputConfig(Settings, frozen=True, kw_only=True):
    """The ground station's UDP stream (``ground_stream``): the local ``host`` and ``port``
    to listen on (0: ephemeral, logged and published on ``rc_gateway/ground_stream``);
    ``max_age_s`` (s): how late after its stamp a packet may arrive (by the sender's clock);
    ``sender_timeout_s`` (s): silence after which another sender may take over;
    ``handback_s`` (s, with ``ground_stream_overrides``): how long the stream's loss is
    published before the primary input is the RC again (``override``)."""

    host: str = "127.0.0.1"
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 14600
    max_age_s: Positive = 0.2
    sender_timeout_s: Positive = 1.0
    handback_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.0


class RcGatewayConfig(ServiceConfig, frozen=True, kw_only=True):
    """``input`` picks one of the three inputs; ``rc_timeout_s`` (s): no valid frame for
    this long is RC loss; ``publish_rate_hz``: how often ``RcInput`` is published;
    ``from_simulator``: take ``sbus.port`` from the simulator's report (its receiver's pty),
    waiting up to ``simulator_timeout_s`` (s) for it; ``ground_stream_overrides``: listen to
    the ground station's stream (``[ground_stream]``) beside ``input``, the stream's sticks
    taking over while it is heard (``override``)."""

    input: Literal["sbus", "mavlink", "ground_stream"] = "sbus"
    ground_stream_overrides: bool = False
    sbus: SbusInputConfig = msgspec.field(default_factory=SbusInputConfig)
    mavlink: MavlinkInputConfig = msgspec.field(default_factory=MavlinkInputConfig)
    ground_stream: GroundStreamInputConfig = msgspec.field(default_factory=GroundStreamInputConfig)
    mapping: ChannelMapping = msgspec.field(default_factory=ChannelMapping)
    rc_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.5
    publish_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=500.0)] = topics.RC_INPUT.rate_hz
    from_simulator: bool = False
    simulator_timeout_s: Positive = 30.0

    def __post_init__(self) -> None:
        if self.from_simulator and self.input != "sbus":
            raise ValueError(
                f"from_simulator needs input 'sbus' (the simulator's), not {self.input!r}"
            )
        if self.ground_stream_overrides and self.input == "ground_stream":
            raise ValueError("ground_stream_overrides needs another input to override")
