"""The VCU bridge's bus shell: ground commands in, CAN frames at the DBC rate (and at once
on a change of the commands' mode: ``VcuBridge.on_command``), state out.

``python -m services.bridges.vcu_service --config FILE``. The CAN transport comes from
``can`` (socketcan/slcan/virtual); with ``from_simulator`` the simulator's report names it.
Only the owner's ground commands reach the bridge (``command_authority``: the commander
control announces on ``control/mode``, in sequence, fresh); the others are counted in the
status and logged once per episode.
"""

from __future__ import annotations

import threading

import msgspec

from landlib.can_e2e import E2ECheckSettings
from landlib.vcu_dbc import VcuDatabase
from runtime.command_authority import (
    AuthoritySettings,
    CommandAuthority,
    SequencedPublisher,
    log_verdict,
    new_sender_id,
)
from runtime.config import ServiceConfig
from runtime.service import ServiceContext, run_service
from runtime.simulator_discovery import wait_for_simulator
from schemas import topics
from schemas.base import Positive
from schemas.vehicle import GroundCommand, GroundState, ModeStatus
from services.bridges.can_transport import CanTransport, CanTransportConfig, open_bus
from services.bridges.vcu_bridge import VcuBridge, VcuBridgeSettings

TRANSPORT_FAULT_HOLD_S = 2.0


class VcuServiceConfig(ServiceConfig, frozen=True, kw_only=True):
    """``command_timeout_s`` (s): no fresh command for this long -> the stop frame; ``e2e``:
    the AUTOSAR E2E profile 1 receive parameters of the status frames; ``from_simulator``:
    take the CAN interface and channel from the simulator's report instead of ``can``;
    ``authority``: whose commands are obeyed (``command_authority``)."""

    can: CanTransportConfig = msgspec.field(default_factory=CanTransportConfig)
    command_timeout_s: Positive = 0.2
    e2e: E2ECheckSettings = msgspec.field(default_factory=E2ECheckSettings)
    from_simulator: bool = False
    simulator_timeout_s: Positive = 30.0
    authority: AuthoritySettings = msgspec.field(default_factory=AuthoritySettings)


def is_stop(command: GroundCommand) -> bool:
    """True for a command that holds the vehicle: issued in hold, or drive disabled."""
    return command.source == "hold" or not command.is_drive_enabled


def main(context: ServiceContext[VcuServiceConfig]) -> None:
    """Open the CAN bus, bridge until stopped, close it."""
    config = context.config
    can_config = config.can
    if config.from_simulator:
        report = wait_for_simulator(context, config.simulator_timeout_s)
        if report is None:
            context.log.error("no simulator report: cannot find the CAN channel")
            raise SystemExit(1)
        can_config = msgspec.structs.replace(
            can_config, interface=report.can_interface, channel=report.can_channel
        )
    database = VcuDatabase()
    bridge = VcuBridge(
        database, VcuBridgeSettings(command_timeout_s=config.command_timeout_s, e2e=config.e2e)
    )
    authority = CommandAuthority(config.authority)
    lock = threading.Lock()
    clock = context.clock

    def on_frame(frame_id: int, data: bytes, now_s: float) -> None:
        with lock:
            bridge.on_frame(frame_id, data, now_s)

    # One frame on the wire at a time, in the order of their E2E counters: the period's and
    # a mode change's (sent from the command's callback) never interleave.
    transmit_lock = threading.Lock()

    def transmit() -> GroundState:
        with transmit_lock:
            with lock:
                now_s = clock.now_s()
                frame_id, data = bridge.next_command_frame(now_s)
                state = bridge.ground_state(now_s)
            transport.send(frame_id, data)
        return state

    def on_command(command: GroundCommand) -> None:
        is_mode_change = False
        with lock:
            now_s = clock.now_s()
            verdict = authority.admit(
                command.sender, command.sequence, command.stamp_s, is_stop(command), now_s
            )
            if verdict.is_taken:
                is_mode_change = bridge.on_command(command, now_s)
        log_verdict(context.log, verdict, command.sender, "ground command")
        if is_mode_change:
            transmit()

    try:
        bus = open_bus(can_config)
    except Exception as error:  # python-can raises many types for a missing device
        context.log.error("cannot open CAN", interface=can_config.interface, detail=str(error))
        raise SystemExit(1) from None
    transport = CanTransport(bus, on_frame, clock.now_s)
    context.log.info("CAN open", interface=can_config.interface, channel=can_config.channel)
    publisher = SequencedPublisher(
        context.bus.publisher(topics.BRIDGE_GROUND_STATE), new_sender_id("vcu_bridge")
    )

    def on_mode(mode: ModeStatus) -> None:
        with lock:
            authority.announce(mode.sender, clock.now_s())

    context.bus.subscribe(topics.CONTROL_MODE, on_mode)
    context.bus.subscribe(topics.CONTROL_GROUND_COMMAND, on_command)

    held_faults: list[str] = []
    held_until = [-1.0]

    def step() -> None:
        now = clock.now_s()
        state = transmit()
        with lock:
            counters = bridge.counters | authority.counters
        publisher.put(state)
        transport_faults = transport.faults()
        if transport_faults:
            # Keep a transport fault visible for a while: the status heartbeat is slower
            # than this loop, and one failed send must not vanish before it is seen.
            held_faults[:] = transport_faults
            held_until[0] = now + TRANSPORT_FAULT_HOLD_S
            transport.clear_last_fault()
        counters |= transport.counters
        if now <= held_until[0]:
            faults = held_faults + state.fault_codes
            context.set_status("fault", "CAN transport failing", faults, counters)
        elif state.fault_codes:
            context.set_status("degraded", "VCU reports faults", state.fault_codes, counters)
        else:
            detail = "stop frame: no fresh command" if state.is_stop_commanded else "commanding"
            context.set_status("ok", detail, counters=counters)

    try:
        context.rate_loop(1.0 / bridge.command_period_s, step)
    finally:
        transport.close()


if __name__ == "__main__":
    raise SystemExit(run_service("vcu_bridge", VcuServiceConfig, main))
