"""The RC gateway's bus shell: open the configured input, publish ``RcInput`` at its rate.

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
from services.rc_gateway.config import RcGatewayConfig
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.gateway import RcGateway
from services.rc_gateway.inputs import open_input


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
    gateway = RcGateway(config.mapping, config.rc_timeout_s)
    lock = threading.Lock()

    def take(frame: RcFrame) -> None:
        with lock:
            gateway.on_frame(frame, clock.now_s())

    transport = open_input(config, take, clock.now_s)
    where = {
        "sbus": config.sbus.port,
        "mavlink": config.mavlink.url,
        "ground_stream": f"udp {config.ground_stream.host}:{getattr(transport, 'bound_port', '')}",
    }[config.input]
    context.log.info("input", input=config.input, where=where)
    publisher = SequencedPublisher(
        context.bus.publisher(topics.RC_INPUT), new_sender_id("rc_gateway")
    )
    context.log.info("RC gateway up", sender=publisher.sender)
    previous_reason = ["not started"]

    def step() -> None:
        now_s = clock.now_s()
        with lock:
            message = gateway.output(now_s)
            counters = gateway.counters | transport.counters()
            rejection = gateway.last_rejection
        publisher.put(message)
        if message.loss_reason != previous_reason[0]:
            if message.is_signal_ok:
                context.log.info("RC signal ok", source=message.source)
            else:
                context.log.warning("RC lost", reason=message.loss_reason)
            previous_reason[0] = message.loss_reason
        faults = [fault for fault in (transport.fault,) if fault]
        state: State = "ok" if message.is_signal_ok and not faults else "degraded"
        detail = message.loss_reason or (f"last bad frame: {rejection}" if rejection else "")
        context.set_status(state, detail, faults, counters)

    transport.start()
    try:
        context.rate_loop(config.publish_rate_hz, step)
    finally:
        transport.close()
