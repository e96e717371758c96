"""Perception's fused estimate over a real router: the simulator and the VCU bridge as
processes, perception in fused mode; its state is fused, at >= 50 Hz, near the truth, and it
never subscribes to the simulator's truth."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.status import ServiceStatus
from schemas.vehicle import GroundCommand, VehicleState
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until


def test_fused_state_over_the_bus(router_endpoint: str, tmp_path: Path) -> None:
    processes = [
        start_simulated_service("services.sim", router_endpoint, tmp_path),
        start_simulated_bridge("services.bridges.vcu_service", router_endpoint, tmp_path),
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
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            states: list[tuple[float, VehicleState]] = []
            truths: list[VehicleState] = []
            statuses: list[ServiceStatus] = []
            bus.subscribe(
                topics.PERCEPTION_STATE, lambda state: states.append((time.monotonic(), state))
            )
            bus.subscribe(topics.SIM_TRUTH, truths.append)
            bus.subscribe(topics.status_topic("perception"), statuses.append)
            wait_until(lambda: states, 30.0, "perception's state")
            wait_until(
                lambda: states[-1][1].estimate is not None
                and states[-1][1].estimate.health == "ok",
                20.0,
                "a healthy fused state",
            )
            commands = bus.publisher(topics.CONTROL_GROUND_COMMAND)
            stop = threading.Event()

            def drive() -> None:
                sequence = 0
                while not stop.is_set():
                    sequence += 1
                    commands.put(
                        GroundCommand(
                            stamp_s=time.monotonic(),
                            target_speed_m_s=3.0,
                            steering_angle_rad=0.05,
                            sender="test",
                            sequence=sequence,
                        )
                    )
                    stop.wait(0.02)

            driver = threading.Thread(target=drive, daemon=True)
            driver.start()
            try:
                start = len(states)
                started_s = time.monotonic()
                wait_until(lambda: time.monotonic() - started_s > 6.0, 10.0, "six seconds")
                window = states[start:]
            finally:
                stop.set()
                driver.join()
            elapsed_s = window[-1][0] - window[0][0]
            rate_hz = (len(window) - 1) / elapsed_s
            print(f"perception/state at {rate_hz:.1f} Hz over {elapsed_s:.1f} s")
            assert rate_hz >= 50.0
            assert all(state.source == "fused" for _, state in window)
            truth_stamps = np.array([truth.stamp_s for truth in truths])
            errors_m, nees = [], []
            for _, state in window:
                assert state.estimate is not None and state.estimate.health == "ok"
                truth = truths[int(np.argmin(np.abs(truth_stamps - state.stamp_s)))]
                error = np.subtract(state.position_m, truth.position_m)
                covariance = np.array(state.estimate.covariance).reshape(9, 9)[:3, :3]
                errors_m.append(float(np.linalg.norm(error)))
                nees.append(float(error @ np.linalg.solve(covariance, error)))
            print(f"position error: max {max(errors_m):.2f} m, mean {np.mean(errors_m):.2f} m")
            # Within its own covariance: a 3-dof chi-square quantile of 0.9999 (21.1).
            assert max(nees) < chi2.ppf(0.9999, 3), max(nees)
            assert float(np.mean(errors_m)) < 1.0
            assert truths[-1].position_m[0] > 10.0  # it did drive
            assert max(errors_m) < 1.5
            wait_until(lambda: statuses, 5.0, "perception's status")
            declared = statuses[-1].declared.subscribes
            assert topics.SIM_TRUTH.key_template not in declared
            assert topics.SIM_IMU.key_template in declared
            assert statuses[-1].counters["filter_starts"] == 1
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-1500:] for path in tmp_path.glob("*.log")}
    assert codes == [0, 0, 0], logs
