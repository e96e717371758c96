"""The simulator and both bridges as service processes on a real router: the bus end to end.

The bridges find the simulator's pty and MAVLink port from its report (``from_simulator``).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.status import ServiceStatus
from schemas.vehicle import FlightState, GroundCommand, GroundState, SimulatorReport
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until


def _latest(bus: Bus, topic: topics.Topic) -> list[object]:
    box: list[object] = []
    bus.subscribe(topic, lambda message: box.append(message))
    return box


def test_sim_and_bridges_as_services(router_endpoint: str, tmp_path: Path) -> None:
    processes = [
        start_simulated_service(
            "services.sim",
            router_endpoint,
            tmp_path,
            "--set",
            "simulator.autopilot.ekf_ready_delay_s=1.0",
        ),
        start_simulated_bridge("services.bridges.vcu_service", router_endpoint, tmp_path),
        start_simulated_bridge("services.bridges.fcs_service", router_endpoint, tmp_path),
    ]
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            reports = _latest(bus, topics.SIM_REPORT)
            ground = _latest(bus, topics.BRIDGE_GROUND_STATE)
            flight = _latest(bus, topics.BRIDGE_FLIGHT_STATE)
            truth = _latest(bus, topics.SIM_TRUTH)
            vcu_status = _latest(bus, topics.status_topic("vcu_bridge"))
            gps = _latest(bus, topics.SIM_GPS)
            wait_until(lambda: reports, 20.0, "the simulator's report")
            report = reports[-1]
            assert isinstance(report, SimulatorReport)
            print(
                f"simulator: CAN {report.can_interface} {report.can_channel},"
                f" MAVLink {report.mavlink_url}"
            )
            wait_until(lambda: gps, 5.0, "simulated GPS")
            wait_until(
                lambda: (
                    ground and isinstance(ground[-1], GroundState) and not ground[-1].fault_codes
                ),
                20.0,
                "ground state without faults",
            )
            assert ground[-1].is_stop_commanded  # nobody commands yet: the stop frame
            commands = bus.publisher(topics.CONTROL_GROUND_COMMAND)
            stop = threading.Event()

            def control() -> None:
                sequence = 0
                while not stop.is_set():
                    sequence += 1
                    commands.put(
                        GroundCommand(
                            stamp_s=time.monotonic(),
                            target_speed_m_s=2.0,
                            steering_angle_rad=0.0,
                            sender="test",
                            sequence=sequence,
                        )
                    )
                    stop.wait(0.02)

            controller = threading.Thread(target=control, daemon=True)
            controller.start()
            try:
                wait_until(lambda: ground[-1].speed_m_s > 1.0, 10.0, "speed over the bus")  # type: ignore[attr-defined]
                wait_until(lambda: truth[-1].position_m[0] > 6.0, 5.0, "the vehicle moving")  # type: ignore[attr-defined]
            finally:
                stop.set()
                controller.join()
            wait_until(lambda: ground[-1].is_stop_commanded, 3.0, "stop frame after commands stop")  # type: ignore[attr-defined]
            # The bridge's E2E check statuses are in its status heartbeat.
            wait_until(
                lambda: vcu_status and vcu_status[-1].counters.get("e2e_ok", 0) > 50,  # type: ignore[attr-defined]
                5.0,
                "E2E counters in the VCU bridge's status",
            )
            latest_status = vcu_status[-1]
            assert isinstance(latest_status, ServiceStatus)
            e2e_counters = {
                key: count
                for key, count in latest_status.counters.items()
                if key.startswith("e2e_")
            }
            print(f"VCU bridge E2E counters: {e2e_counters}")
            assert e2e_counters["e2e_initial"] == 3
            assert e2e_counters["e2e_wrong_crc"] == e2e_counters["e2e_wrong_sequence"] == 0
            wait_until(
                lambda: (
                    flight
                    and isinstance(flight[-1], FlightState)
                    and flight[-1].is_connected
                    and flight[-1].is_ready_to_arm
                ),
                20.0,
                "flight state over the bus",
            )
    finally:
        # Bridges first, then the simulator whose pty they hold.
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-1500:] for path in tmp_path.glob("*.log")}
    assert codes == [0, 0, 0], logs
