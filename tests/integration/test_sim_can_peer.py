"""A dead VCU bridge is a dead CAN peer: the simulator goes on, and a new bridge finds it again.

The simulator and the VCU bridge run as service processes on a real router; the bridge finds
the simulator's pty from its report (``from_simulator``), is SIGKILLed, and a new one is
started on the same path.
"""

from __future__ import annotations

import itertools
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.status import ServiceStatus
from schemas.vehicle import GroundState, SimulatorReport, VehicleState
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until

WATCH_S = 10.0
MAX_GAP_S = 0.5


def _start_bridge(router_endpoint: str, tmp_path: Path) -> subprocess.Popen[bytes]:
    return start_simulated_bridge("services.bridges.vcu_service", router_endpoint, tmp_path)


def test_simulator_outlives_a_killed_vcu_bridge_and_a_new_one_finds_it(
    router_endpoint: str, tmp_path: Path
) -> None:
    simulator = start_simulated_service("services.sim", router_endpoint, tmp_path)
    bridges = [_start_bridge(router_endpoint, tmp_path)]
    lock = threading.Lock()
    truth_arrivals_s: list[float] = []
    truth_stamps_s: list[float] = []
    reports: list[SimulatorReport] = []
    ground: list[GroundState] = []
    bridge_status: list[ServiceStatus] = []

    def keep(box: list[Any], message: object) -> None:
        with lock:
            box.append(message)

    def on_truth(truth: VehicleState) -> None:
        with lock:
            truth_arrivals_s.append(time.monotonic())
            truth_stamps_s.append(truth.stamp_s)

    def fresh_ground() -> bool:
        with lock:
            return bool(ground) and not ground[-1].fault_codes

    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            bus.subscribe(topics.SIM_TRUTH, on_truth)
            bus.subscribe(topics.SIM_REPORT, lambda message: keep(reports, message))
            bus.subscribe(topics.BRIDGE_GROUND_STATE, lambda message: keep(ground, message))
            bus.subscribe(
                topics.status_topic("vcu_bridge"), lambda message: keep(bridge_status, message)
            )
            wait_until(fresh_ground, 30.0, "the first bridge's ground state without faults")
            assert reports[-1].can_overflow_count == 0

            bridges[0].kill()
            bridges[0].wait(5.0)
            killed_s = time.monotonic()
            with lock:
                truth_arrivals_s.clear()
                truth_stamps_s.clear()
            wait_until(lambda: time.monotonic() > killed_s + WATCH_S, WATCH_S + 1, "10 s")
            with lock:
                arrivals = [killed_s, *truth_arrivals_s]
                simulated_s = truth_stamps_s[-1] - truth_stamps_s[0]
                last_report = reports[-1]
            gaps_s = [later - earlier for earlier, later in itertools.pairwise(arrivals)]
            rate_hz = (len(arrivals) - 1) / (arrivals[-1] - killed_s)
            print(
                f"after SIGKILL of the bridge: sim/truth at {rate_hz:.1f} Hz for {WATCH_S:.0f} s,"
                f" largest gap {max(gaps_s) * 1000:.0f} ms, simulated {simulated_s:.2f} s,"
                f" CAN overflow {last_report.can_overflow_count} frames"
            )
            assert max(gaps_s) < MAX_GAP_S
            assert simulated_s > WATCH_S - 2 * MAX_GAP_S  # the simulation itself goes on
            assert rate_hz > 0.9 * topics.SIM_TRUTH.rate_hz
            assert arrivals[-1] > time.monotonic() - MAX_GAP_S  # still arriving
            assert last_report.can_overflow_count > 0  # nobody reads the pty
            wait_until(
                lambda: reports[-1].can_overflow_count > last_report.can_overflow_count,
                3.0,
                "the overflow count still rising",
            )

            with lock:
                ground.clear()
                bridge_status.clear()
            restarted_s = time.monotonic()
            bridges.append(_start_bridge(router_endpoint, tmp_path))
            wait_until(fresh_ground, 20.0, "the new bridge's ground state without faults")
            fresh_after_s = time.monotonic() - restarted_s
            wait_until(
                lambda: bridge_status and bridge_status[-1].counters.get("e2e_ok", 0) > 50,
                5.0,
                "E2E OK status frames at the new bridge",
            )
            counters = bridge_status[-1].counters
            e2e = {key: count for key, count in counters.items() if key.startswith("e2e_")}
            print(f"new bridge fresh {fresh_after_s:.1f} s after its start; E2E {e2e}")
            # A clean start on the same pty: one initial frame per status message, nothing
            # stale, no broken line from the dead bridge's backlog.
            assert e2e["e2e_initial"] == 3
            assert e2e["e2e_wrong_crc"] == e2e["e2e_wrong_sequence"] == 0
            assert counters["undecodable_frames"] == counters["unknown_frames"] == 0
            assert counters["status_frames"] > 50
            assert counters["receive_errors"] == 0
            assert not ground[-1].fault_codes
    finally:
        codes = [stop_process(process) for process in [*reversed(bridges), simulator]]
    logs = {path.name: path.read_text()[-1500:] for path in tmp_path.glob("*.log")}
    assert codes == [0, -9, 0], logs
