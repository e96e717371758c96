"""The FCS bridge's bus shell: setpoints and flight commands in, MAVLink out, state out.

``python -m services.bridges.fcs_service --config FILE``. Discrete commands (arm, take-off,
land, ...) block on their COMMAND_ACK, so a worker thread runs them one at a time while the
main loop keeps heartbeats and setpoints flowing.
"""

from __future__ import annotations

import queue
import threading

import msgspec

from runtime.config import ServiceConfig
from runtime.service import ServiceContext, run_service
from schemas import topics
from schemas.base import Positive, PositiveInteger
from schemas.vehicle import FlightCommand, FlightSetpoint
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import MavlinkLink
from services.bridges.simulator_discovery import wait_for_simulator

LOOP_RATE_HZ = 20.0


class FcsServiceConfig(ServiceConfig):
    """``url``: the MAVLink connection (``udpout:``/``udpin:``/``tcp:``/serial device);
    ``system_id`` 255 makes the autopilot's GCS failsafe watch this bridge; ``ready_timeout_s``:
    how long an ``arm`` waits for the EKF; ``from_simulator``: take the URL from the simulator."""

    url: str = "udpout:127.0.0.1:14550"
    system_id: PositiveInteger = 255
    component_id: PositiveInteger = 191
    target_system: PositiveInteger = 1
    ready_timeout_s: Positive = 90.0
    fcs: FcsBridgeSettings = msgspec.field(default_factory=FcsBridgeSettings)
    from_simulator: bool = False
    simulator_timeout_s: Positive = 30.0


def _execute(bridge: FcsBridge, command: FlightCommand, config: FcsServiceConfig) -> None:
    action = command.action
    if action == "arm":
        if bridge.wait_until_ready(config.ready_timeout_s):
            bridge.arm()
    elif action == "disarm":
        bridge.disarm()
    elif action == "guided":
        bridge.set_mode("GUIDED")
    elif action == "takeoff":
        bridge.takeoff(command.altitude_m)
    elif action == "land":
        bridge.land()
    elif action == "hold":
        bridge.hold(0.0)
    elif action == "release":
        bridge.release()


def main(context: ServiceContext[FcsServiceConfig]) -> None:
    """Connect, bridge until stopped, close the link."""
    config = context.config
    url = config.url
    if config.from_simulator:
        report = wait_for_simulator(context, config.simulator_timeout_s)
        if report is None:
            context.log.error("no simulator report: cannot find the autopilot")
            raise SystemExit(1)
        url = report.mavlink_url
    clock = context.clock
    try:
        link = MavlinkLink(url, config.system_id, config.component_id, config.target_system)
    except Exception as error:  # pymavlink raises OSError, ValueError, SerialException ...
        context.log.error("cannot open MAVLink", url=url, detail=str(error))
        raise SystemExit(1) from None
    bridge = FcsBridge(link, config.fcs, clock.now_s, lambda text: context.log.info(text))
    bridge.start()
    commands: queue.Queue[FlightCommand] = queue.Queue(maxsize=16)

    def on_command(command: FlightCommand) -> None:
        try:
            commands.put_nowait(command)
        except queue.Full:
            context.bus.count("flight_commands_dropped")

    def on_setpoint(setpoint: FlightSetpoint) -> None:
        if not bridge.set_setpoint(setpoint, clock.now_s()):
            context.bus.count("setpoints_ignored")

    def work() -> None:
        while not context.stop_event.is_set():
            try:
                command = commands.get(timeout=0.1)
            except queue.Empty:
                continue
            context.log.info("flight command", action=command.action, id=command.command_id)
            _execute(bridge, command, config)

    worker = threading.Thread(target=work, name="fcs-commands", daemon=True)
    worker.start()
    publisher = context.bus.publisher(topics.BRIDGE_FLIGHT_STATE)
    context.bus.subscribe(topics.CONTROL_FLIGHT_COMMAND, on_command)
    context.bus.subscribe(topics.CONTROL_FLIGHT_SETPOINT, on_setpoint)
    every = max(1, round(LOOP_RATE_HZ / topics.BRIDGE_FLIGHT_STATE.rate_hz))
    tick = 0

    def step() -> None:
        nonlocal tick
        now = clock.now_s()
        bridge.tick(now)
        tick += 1
        if tick % every:
            return
        state = bridge.flight_state(now)
        publisher.put(state)
        if not bridge.is_receiving:
            context.set_status("fault", "MAVLink receive thread stopped")
        elif not state.is_connected:
            context.set_status("degraded", f"no heartbeat from the autopilot at {url}")
        elif state.is_manual_takeover:
            context.set_status("degraded", state.last_command_result)
        else:
            context.set_status("ok", f"{state.flight_mode}, {state.last_command_result}")

    try:
        context.rate_loop(LOOP_RATE_HZ, step)
    finally:
        bridge.close()
        worker.join(timeout=5.0)
        link.close()


if __name__ == "__main__":
    raise SystemExit(run_service("fcs_bridge", FcsServiceConfig, main))
