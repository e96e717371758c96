"""``landair motor`` against the simulator and the FCS bridge as processes on a real router:
the fault reaches the simulated ESC, and the bridge's verdict names the motor."""

from __future__ import annotations

from pathlib import Path

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.vehicle import ActuatorHealth
from tests.conftest import (
    landair,
    start_simulated_bridge,
    start_simulated_service,
    stop_process,
    wait_until,
)


def test_an_overheat_sent_from_the_command_line_is_named_by_the_bridge(
    router_endpoint: str, tmp_path: Path
) -> None:
    processes = [
        start_simulated_service(
            "services.sim",
            router_endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/sim.toml",
            "--set",
            "simulator.escs.thermal_time_constant_s=0.5",
        ),
        start_simulated_bridge("services.bridges.fcs_service", router_endpoint, tmp_path),
    ]
    try:
        seen: list[ActuatorHealth] = []
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            bus.subscribe(topics.BRIDGE_ACTUATORS, seen.append)
            wait_until(lambda: seen and seen[-1].motors[0].age_s is not None, 30.0, "ESC telemetry")
            assert seen[-1].faulty == []
        # 6 kW through 0.015 K/W: past 100 °C after 1.1 time constants of 0.5 s.
        result = landair("motor", "4", "overheat", "--endpoint", router_endpoint, "--timeout", "10")
        assert result.returncode == 0, result.stdout + result.stderr
        lines = result.stdout.splitlines()
        assert lines[0] == "motor: motor_4 overheat sent"
        assert lines[1].startswith("motor: motor_4 over_temperature ESC at ")
        refused = landair("motor", "13", "stuck", "--endpoint", router_endpoint)
        assert refused.returncode == 2 and "invalid choice" in refused.stderr
    finally:
        for process in reversed(processes):
            stop_process(process)


def test_motor_without_a_router() -> None:
    result = landair("motor", "1", "stuck", "--endpoint", "tcp/127.0.0.1:1")
    assert result.returncode == 2 and result.stdout.strip() == "motor: no router at tcp/127.0.0.1:1"
