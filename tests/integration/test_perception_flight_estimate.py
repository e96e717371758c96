"""The flight controller's estimate over the bus: the simulator, the FCS bridge and perception
as processes on a real router; a plain pymavlink ground station flies the simulated copter
up; in the air perception fuses the autopilot's ODOMETRY, relayed by the bridge on
``bridges/flight_estimate``, and its state stays inside its own covariance."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from landlib.mavlink_dialect import COPTER_MODE_NUMBERS, mavlink, mavutil
from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.sensors import FlightControllerEstimate
from schemas.status import ServiceStatus
from schemas.vehicle import SimulatorReport, VehicleState
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until

TAKE_OFF_M = 3.0


def _heartbeat(station: Any) -> None:
    """The ground station's heartbeat: the autopilot's GCS failsafe watches system 255."""
    station.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def _command(station: Any, command: int, *parameters: float) -> bool:
    """COMMAND_LONG to the autopilot; True when it answers ACCEPTED."""
    _heartbeat(station)
    values = [*parameters, *(0.0,) * (7 - len(parameters))]
    station.mav.command_long_send(1, 1, command, 0, *values)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        ack = station.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if ack is not None and ack.command == command:
            return bool(ack.result == mavlink.MAV_RESULT_ACCEPTED)
    return False


def test_in_the_air_perception_fuses_the_autopilots_estimate(
    router_endpoint: str, tmp_path: Path
) -> None:
    processes = [
        start_simulated_service("services.sim", router_endpoint, tmp_path),
        start_simulated_bridge("services.bridges.fcs_service", router_endpoint, tmp_path),
        start_simulated_service(
            "services.perception",
            router_endpoint,
            tmp_path,
            "--set",
            "source=fused",
            "--set",
            "sensors=simulator",
        ),
    ]
    station = None
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            states: list[VehicleState] = []
            truths: list[VehicleState] = []
            reports: list[SimulatorReport] = []
            relayed: list[FlightControllerEstimate] = []
            statuses: list[ServiceStatus] = []
            bus.subscribe(topics.PERCEPTION_STATE, states.append)
            bus.subscribe(topics.SIM_TRUTH, truths.append)
            bus.subscribe(topics.SIM_REPORT, reports.append)
            bus.subscribe(topics.BRIDGE_FLIGHT_ESTIMATE, relayed.append)
            bus.subscribe(topics.status_topic("fcs_bridge"), statuses.append)
            wait_until(lambda: reports, 30.0, "the simulator's report")
            station = mavutil.mavlink_connection(
                reports[-1].mavlink_url, source_system=255, dialect="ardupilotmega"
            )
            wait_until(lambda: states, 30.0, "perception's state")
            wait_until(
                lambda: states[-1].estimate and states[-1].estimate.health == "ok",
                20.0,
                "a healthy fused state",
            )
            wait_until(lambda: relayed, 10.0, "the autopilot's estimate on the bus")
            guided = COPTER_MODE_NUMBERS["GUIDED"]
            wait_until(
                lambda: _command(
                    station,
                    mavlink.MAV_CMD_DO_SET_MODE,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    guided,
                ),
                10.0,
                "GUIDED",
            )
            wait_until(
                lambda: _command(station, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
                15.0,
                "armed (its EKF ready)",
            )
            assert _command(station, mavlink.MAV_CMD_NAV_TAKEOFF, *(0.0,) * 6, TAKE_OFF_M)

            def fused_in_the_air() -> bool:
                _heartbeat(station)
                flying = [
                    state
                    for state in states[-60:]
                    if state.is_airborne
                    and state.estimate is not None
                    and "flight_controller_estimate" in state.estimate.sensors_in_use
                ]
                return len(flying) == 60

            try:
                wait_until(fused_in_the_air, 30.0, "one second fused in the air")
            except AssertionError as error:
                last = states[-1]
                raise AssertionError(
                    f"{error}: truth {truths[-1].position_m}, airborne {last.is_airborne}, "
                    f"estimate {last.estimate}"
                ) from None
            window = states[-60:]
            truth_stamps = np.array([truth.stamp_s for truth in truths])
            for state in window:
                # (degraded is allowed: on a loaded machine the IMU's stream stalls a tenth of
                # a second now and then, which its 0.1 s timeout reports)
                assert state.estimate is not None and state.estimate.health != "invalid"
                truth = truths[int(np.argmin(np.abs(truth_stamps - state.stamp_s)))]
                error = np.subtract(state.position_m, truth.position_m)
                covariance = np.array(state.estimate.covariance).reshape(9, 9)[:3, :3]
                assert float(error @ np.linalg.solve(covariance, error)) < chi2.ppf(0.9999, 3)
            assert truths[-1].position_m[2] > 1.0  # it flew (and climbs on to 3 m)
            wait_until(lambda: statuses, 5.0, "the bridge's status")
            assert statuses[-1].counters["estimates"] >= 10
    finally:
        if station is not None:
            station.close()
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-1500:] for path in tmp_path.glob("*.log")}
    assert codes == [0, 0, 0], logs
