"""Issue 11, finding 1: a stranger's ground commands do not move the car while control holds.

Router, simulator (its VCU on an slcan pty), VCU bridge and control as processes. Before the
command authority the bridge executed whichever command arrived last, and a process sending
5 m/s at 50 Hz drove the car at 4.95 m/s while control was in hold.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.status import ServiceStatus
from schemas.vehicle import GroundCommand, GroundState, ModeStatus, VehicleState
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until

STRANGER_PERIOD_S = 0.02
FOREIGN_COMMANDS = 150
"""Enough 5 m/s commands (3 s at 50 Hz) for the car to reach 4.95 m/s, as it did."""


def _counters(statuses: list[ServiceStatus]) -> dict[str, int]:
    return dict(statuses[-1].counters) if statuses else {}


def test_a_strangers_commands_do_not_move_the_car_while_control_holds(
    router_endpoint: str, tmp_path: Path
) -> None:
    processes = [
        start_simulated_service("services.sim", router_endpoint, tmp_path),
        start_simulated_bridge("services.bridges.vcu_service", router_endpoint, tmp_path),
        start_simulated_service(
            "services.control",
            router_endpoint,
            tmp_path,
            "--set",
            "state_source='simulation_truth'",
            "--set",
            "gate.is_rc_required=false",
        ),
    ]
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            truth: list[VehicleState] = []
            ground: list[GroundState] = []
            modes: list[ModeStatus] = []
            control_commands: list[GroundCommand] = []
            bridge_status: list[ServiceStatus] = []
            bus.subscribe(topics.SIM_TRUTH, truth.append)
            bus.subscribe(topics.BRIDGE_GROUND_STATE, ground.append)
            bus.subscribe(topics.CONTROL_MODE, modes.append)
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, control_commands.append)
            bus.subscribe(topics.status_topic("vcu_bridge"), bridge_status.append)
            wait_until(
                lambda: (
                    ground
                    and not ground[-1].fault_codes
                    and not ground[-1].is_stop_commanded  # control's holds are obeyed
                    and modes
                    and modes[-1].mode == "hold"
                ),
                30.0,
                "control holding the car through the VCU bridge",
            )
            wait_until(
                lambda: _counters(bridge_status).get("owner_changes") == 1,
                5.0,
                "control owning the ground commands",
            )
            wait_until(lambda: len(control_commands) >= 20, 5.0, "20 of control's commands")
            owner = control_commands[-1].sender
            assert owner.startswith("control-") and control_commands[-1].source == "hold"
            sequences = [command.sequence for command in control_commands[-20:]]
            assert sequences == list(range(sequences[0], sequences[0] + 20))
            replays = control_commands[-5:]
            before = _counters(bridge_status)
            watched_from = len(truth)

            publisher = bus.publisher(topics.CONTROL_GROUND_COMMAND)
            stop = threading.Event()

            def stranger() -> None:
                for sequence in range(1, FOREIGN_COMMANDS + 1):
                    if stop.is_set():
                        return
                    publisher.put(
                        GroundCommand(
                            stamp_s=time.monotonic(),
                            target_speed_m_s=5.0,
                            steering_angle_rad=0.0,
                            sender="stranger",
                            sequence=sequence,
                        )
                    )
                    stop.wait(STRANGER_PERIOD_S)
                for replay in replays:  # control's own commands again: out of sequence
                    publisher.put(replay)

            thread = threading.Thread(target=stranger, daemon=True)
            thread.start()
            try:
                wait_until(
                    lambda: (
                        _counters(bridge_status).get("commands_foreign", 0)
                        >= before["commands_foreign"] + FOREIGN_COMMANDS
                        and _counters(bridge_status).get("commands_out_of_sequence", 0)
                        >= before["commands_out_of_sequence"] + len(replays)
                    ),
                    FOREIGN_COMMANDS * STRANGER_PERIOD_S + 10.0,
                    f"the bridge counting the stranger's commands (status: {bridge_status[-1:]})",
                )
            finally:
                stop.set()
                thread.join()
            speeds = [math.hypot(*state.velocity_m_s[:2]) for state in truth[watched_from:]]
            after = _counters(bridge_status)
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-2000:] for path in tmp_path.glob("*.log")}
    assert codes == [0, 0, 0], logs
    print(
        f"stranger: {FOREIGN_COMMANDS} commands at 5 m/s; truth speed max {max(speeds):.4f} m/s"
        f" over {len(speeds)} samples; bridge counters: "
        + ", ".join(
            f"{key}={after[key] - before[key]}" for key in sorted(after) if "command" in key
        )
    )
    assert len(speeds) > 20
    assert max(speeds) < 0.05
    assert after["commands_foreign"] - before["commands_foreign"] == FOREIGN_COMMANDS
    assert after["commands_out_of_sequence"] - before["commands_out_of_sequence"] == len(replays)
    assert after["owner_changes"] == 1
    assert after["commands_stale"] == after["commands_overridden"] == 0
    bridge_log = (tmp_path / "services.bridges.vcu_service.log").read_text()
    assert "ground command owner" in bridge_log and owner in bridge_log
    # One line per episode, not one per command.
    assert bridge_log.count("ground commands dropped: foreign") == 1
    assert bridge_log.count("ground commands dropped: out_of_sequence") == 1
