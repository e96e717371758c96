"""The RC gateway's bus shell: open the configured input, publish ``RcInput`` at its rate.

With ``ground_stream_overrides`` the ground station's stream is a second transport beside
the input (``override``). Wherever a ground stream listens, its address is published on
``rc_gateway/ground_stream`` once a second, so a ground station finds an ephemeral port.

Every ``RcInput`` carries the gateway's ``sender`` id, drawn at random at start (a
restarted gateway is a new sender), and a ``sequence`` from 1: control obeys one gateway
instance, in sequence (docs/rc_gateway.md, "Whose RC control obeys").
"""

from __future__ import annotations

import threading

import msgspec

from runtime.command_authority import SequencedPublisher, new_sender_id
from runtime.service import ServiceContext, State
from runtime.simulator_discovery import wait_for_simulator
from schemas import topics
from schemas.vehicle import GroundStreamAddress
from services.rc_gateway.config import RcGatewayConfig
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.gateway import RcGateway
from services.rc_gateway.inputs import GroundStreamInput, RcTransport, open_input
from services.rc_gateway.override import GroundOverride


def main(context: ServiceContext[RcGatewayConfig]) -> None:
    """Receive frames on the input's thread; publish ``RcInput`` every cycle, as loss when
    the gateway says so; log each loss and each recovery once."""
    config = context.config
    if config.from_simulator:
        report = wait_for_simulator(context, config.simulator_timeout_s)
        if report is None or not report.rc_sbus_port:
            context.log.error(
                "no simulated RC receiver: cannot find the SBUS port",
                report_received=report is not None,
            )
            raise SystemExit(1)
        config = msgspec.structs.replace(
            config, sbus=msgspec.structs.replace(config.sbus, port=report.rc_sbus_port)
        )
    clock = context.clock
    gateway: RcGateway | GroundOverride = (
        GroundOverride(config.mapping, config.rc_timeout_s, config.ground_stream.handback_s)
        if config.ground_stream_overrides
        else RcGateway(config.mapping, config.rc_timeout_s)
    )
    lock = threading.Lock()

    def take(frame: RcFrame) -> None:
        with lock:
            gateway.on_frame(frame, clock.now_s())

    transports: list[RcTransport] = [open_input(config, take, clock.now_s)]
    if config.ground_stream_overrides:
        transports.append(GroundStreamInput(config.ground_stream, take, clock.now_s))
    ground = next((t for t in transports if isinstance(t, GroundStreamInput)), None)
    listening = f"udp {config.ground_stream.host}:{ground.bound_port}" if ground else ""
    where = {"sbus": config.sbus.port, "mavlink": config.mavlink.url, "ground_stream": listening}
    context.log.info("input", input=config.input, where=where[config.input])
    if config.ground_stream_overrides:
        context.log.info("ground stream overrides the input", where=listening)
    publisher = SequencedPublisher(
        context.bus.publisher(topics.RC_INPUT), new_sender_id("rc_gateway")
    )
    address_publisher = context.bus.publisher(topics.RC_GROUND_STREAM)
    next_address_s = [0.0]
    context.log.info("RC gateway up", sender=publisher.sender)
    previous_reason = ["not started"]

    def step() -> None:
        now_s = clock.now_s()
        with lock:
            message = gateway.output(now_s)
            counters = dict(gateway.counters)
            rejection = gateway.last_rejection
        for transport in transports:
            counters |= transport.counters()
        if ground is not None and now_s >= next_address_s[0]:
            address_publisher.put(
                GroundStreamAddress(
                    stamp_s=now_s, host=config.ground_stream.host, port=ground.bound_port
                )
            )
            next_address_s[0] = now_s + 1.0 / topics.RC_GROUND_STREAM.rate_hz
        publisher.put(message)
        if message.loss_reason != previous_reason[0]:
            if message.is_signal_ok:
                context.log.info("RC signal ok", source=message.source)
            else:
                context.log.warning("RC lost", reason=message.loss_reason)
            previous_reason[0] = message.loss_reason
        faults = [transport.fault for transport in transports if transport.fault]
        state: State = "ok" if message.is_signal_ok and not faults else "degraded"
        detail = message.loss_reason or (f"last bad frame: {rejection}" if rejection else "")
        context.set_status(state, detail, faults, counters)

    for transport in transports:
        transport.start()
    try:
        context.rate_loop(config.publish_rate_hz, step)
    finally:
        for transport in transports:
            transport.close()
