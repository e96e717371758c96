"""The FCS bridge as a service process: flight commands over the bus, with ids and deadlines,
against the simulator process (its autopilot served over TCP, as ArduPilot SITL), results
reported in FlightState."""

from __future__ import annotations

import time
from pathlib import Path

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.vehicle import FlightAction, FlightCommand, FlightState
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until


def _command(action: FlightAction, command_id: int, budget_s: float) -> FlightCommand:
    now = time.monotonic()
    return FlightCommand(
        stamp_s=now,
        action=action,
        command_id=command_id,
        deadline_s=now + budget_s,
        sender="test",
        sequence=command_id,
    )


def test_flight_commands_over_the_bus_report_their_id_result_and_reason(
    router_endpoint: str, tmp_path: Path
) -> None:
    processes = [
        start_simulated_service(
            "services.sim",
            router_endpoint,
            tmp_path,
            "--set",
            "simulator.mavlink_url='tcpin:127.0.0.1:0'",
            "--set",
            "simulator.autopilot.ekf_ready_delay_s=8.0",
        ),
        start_simulated_bridge("services.bridges.fcs_service", router_endpoint, tmp_path),
    ]
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            states: list[FlightState] = []
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, states.append)
            commands = bus.publisher(topics.CONTROL_FLIGHT_COMMAND)
            wait_until(lambda: states and states[-1].is_connected, 20.0, "the autopilot over TCP")
            assert not states[-1].is_ready_to_arm  # its EKF has no position yet
            # A take-off's arm, given up 1.5 s later: it ends expired and never arms.
            commands.put(_command("arm", 1, 1.5))
            wait_until(
                lambda: states[-1].command_id == 1 and states[-1].command_result == "expired",
                5.0,
                "the arm past its deadline",
            )
            print(f"arm #1: {states[-1].command_reason}")
            assert states[-1].command_action == "arm"
            assert states[-1].command_reason.startswith("arm #1: past its deadline")
            wait_until(lambda: states[-1].is_ready_to_arm, 20.0, "the autopilot ready to arm")
            ready_at = states[-1].stamp_s
            wait_until(lambda: states[-1].stamp_s >= ready_at + 5.0, 10.0, "5 s of readiness")
            assert not any(state.is_armed for state in states)
            commands.put(_command("release", 2, 2.0))
            wait_until(
                lambda: states[-1].command_id == 2 and states[-1].command_result == "succeeded",
                5.0,
                "the release",
            )
            assert states[-1].command_reason == "released"
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-1500:] for path in tmp_path.glob("*.log")}
    assert codes == [0, 0], logs
