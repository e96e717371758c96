"""Control obeys one RC gateway (docs/rc_gateway.md, "Whose RC control obeys").

Router, simulator (its remote's receiver on a pty), VCU bridge, control (RC required) and
the RC gateway as the sim profile runs it, as processes. Before, any process publishing a
fresh, valid ``RcInput`` with the mode switch at manual took the car. Now: a stranger's
manual input at full throttle, at the gateway's 50 Hz, and replays of the gateway's own
messages are refused and counted (``rc_inputs_foreign``, ``rc_inputs_out_of_sequence``),
control stays in hold and the car stands; the gateway SIGKILLed and started again (a new
instance id) is RC loss, then the new gateway is obeyed: the pilot's switch on the simulated
remote takes the car to manual.
"""

from __future__ import annotations

import math
import subprocess
import threading
import time
from pathlib import Path

import msgspec
import zenoh

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.status import ServiceStatus
from schemas.vehicle import GroundCommand, ModeStatus, RcInput, VehicleState
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import StickStep
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until
from tests.stand_ins import Remote

STRANGER = "rc_gateway-stranger"
STRANGER_INPUTS = 100
"""Two seconds of a stranger's manual input at the gateway's rate."""
REPLAYS = 5


def counters(statuses: list[ServiceStatus]) -> dict[str, int]:
    return dict(statuses[-1].counters) if statuses else {}


def start_gateway(endpoint: str, tmp_path: Path) -> subprocess.Popen[bytes]:
    return start_simulated_service(
        "services.rc_gateway", endpoint, tmp_path, "--config", "deploy/profiles/sim/rc_gateway.toml"
    )


def test_control_obeys_one_gateway_and_takes_a_restarted_one(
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
            "gate.is_rc_required=true",
        ),
    ]
    gateway = start_gateway(router_endpoint, tmp_path)
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            truth: list[VehicleState] = []
            modes: list[ModeStatus] = []
            rc: list[RcInput] = []
            commands: list[GroundCommand] = []
            control_status: list[ServiceStatus] = []
            bus.subscribe(topics.SIM_TRUTH, truth.append)
            bus.subscribe(topics.CONTROL_MODE, modes.append)
            bus.subscribe(topics.RC_INPUT, rc.append)
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, commands.append)
            bus.subscribe(topics.status_topic("control"), control_status.append)
            wait_until(
                lambda: (
                    len(rc) >= 10  # the gateway's last ten: its sequence, and the replays
                    and rc[-1].is_signal_ok
                    and counters(control_status).get("rc_owner_changes") == 1
                    and modes
                ),
                30.0,
                "control obeying the gateway's live RC",
            )
            owner = rc[-1].sender
            assert owner.startswith("rc_gateway-") and rc[-1].sequence > 0
            sequences = [message.sequence for message in rc[-10:]]
            assert len(sequences) == 10 and sequences == sorted(set(sequences)), sequences
            replays = rc[-REPLAYS:]
            before = counters(control_status)
            truth_from, modes_from, commands_from = len(truth), len(modes), len(commands)
            # Blocking on congestion, unlike the bus's stream publisher (which drops): every
            # message the test sends reaches control, so control's counts are exact.
            publisher = bus.session.declare_publisher(
                topics.RC_INPUT.key("car1"),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )

            def put(message: RcInput) -> None:
                publisher.put(msgspec.json.encode(message))

            def stranger() -> None:
                for sequence in range(1, STRANGER_INPUTS + 1):
                    put(
                        RcInput(
                            stamp_s=time.monotonic(),
                            throttle=1.0,
                            steering=0.5,
                            mode_switch="manual",
                            is_signal_ok=True,
                            source="sbus",
                            link_quality=1.0,
                            sender=STRANGER,
                            sequence=sequence,
                        )
                    )
                    time.sleep(0.02)
                for replay in replays:  # the gateway's own messages again: out of sequence
                    put(msgspec.structs.replace(replay, mode_switch="manual", throttle=1.0))

            thread = threading.Thread(target=stranger, daemon=True)
            thread.start()
            thread.join(30.0)
            try:
                wait_until(
                    lambda: (
                        counters(control_status).get("rc_inputs_foreign", 0)
                        >= before["rc_inputs_foreign"] + STRANGER_INPUTS
                        and counters(control_status).get("rc_inputs_out_of_sequence", 0)
                        >= before["rc_inputs_out_of_sequence"] + REPLAYS
                    ),
                    10.0,
                    "control counting the stranger's input",
                )
            except AssertionError as error:
                now_counts = counters(control_status)
                last = control_status[-1]
                raise AssertionError(
                    f"{error}: before {before}, now {now_counts}; {len(control_status)} "
                    f"statuses, the last at uptime {last.uptime_s:.2f} s; {len(modes)} modes, "
                    f"{len(truth)} truth, {len(rc)} rc; replays {[m.sequence for m in replays]}"
                ) from None
            after = counters(control_status)
            speeds = [math.hypot(*state.velocity_m_s[:2]) for state in truth[truth_from:]]
            stranger_modes = {status.mode for status in modes[modes_from:]}
            stranger_sources = {command.source for command in commands[commands_from:]}

            # The gateway killed and started again: RC loss, then the new instance is obeyed.
            gateway.kill()
            gateway.wait(5.0)
            wait_until(
                lambda: "rc_loss" in modes[-1].failsafes, 5.0, "control's rc_loss after the kill"
            )
            gateway = start_gateway(router_endpoint, tmp_path)
            wait_until(
                lambda: (
                    rc
                    and rc[-1].sender not in (owner, STRANGER)
                    and rc[-1].is_signal_ok
                    and counters(control_status).get("rc_owner_changes") == 2
                ),
                30.0,
                "control obeying the restarted gateway",
            )
            restarted = rc[-1].sender
            remote = Remote(bus, ChannelMapping())
            try:
                remote.move(StickStep(at_s=0.0, mode="manual"))
                wait_until(
                    lambda: modes[-1].mode == "manual", 5.0, "manual by the restarted gateway"
                )
            finally:
                remote.move(StickStep(at_s=0.0, mode="auto"), is_powered=False)
                remote.close()
            reason = modes[-1].reason
    finally:
        codes = [stop_process(process) for process in [gateway, *reversed(processes)]]
    logs = {path.name: path.read_text()[-3000:] for path in tmp_path.glob("*.log")}
    assert codes[1:] == [0, 0, 0], logs
    print(
        f"stranger: {STRANGER_INPUTS} manual RcInputs at full throttle + {REPLAYS} replays; "
        f"truth speed max {max(speeds):.4f} m/s over {len(speeds)} samples; control counters: "
        + ", ".join(
            f"{key}={after[key] - before.get(key, 0)}" for key in sorted(after) if "rc_" in key
        )
    )
    counts = f"before {before}, after {after}"
    assert stranger_modes == {"hold"}, stranger_modes
    assert stranger_sources == {"hold"}, stranger_sources
    assert len(speeds) > 20 and max(speeds) < 0.05, speeds
    assert after["rc_inputs_foreign"] - before["rc_inputs_foreign"] == STRANGER_INPUTS, counts
    assert after["rc_inputs_out_of_sequence"] - before["rc_inputs_out_of_sequence"] == REPLAYS, (
        counts
    )
    # Not asserted: rc_inputs_stale. The gateway's own input may be refused as stale when a
    # loaded machine delivers it more than 0.2 s late, which is the rule working.
    assert after["rc_owner_changes"] == 1, counts
    assert "RC switch to manual" in reason, reason
    control_log = (tmp_path / "services.control.log").read_text()
    assert owner in control_log and restarted in control_log  # "RC input owner", once each
    assert control_log.count("RC input owner") == 2, control_log[-3000:]
    # One line for the stranger's whole episode. (A gateway restarted within the RC timeout
    # of the old one's last message is refused, and logged, until that timeout has passed.)
    stranger_lines = [
        line
        for line in control_log.splitlines()
        if "RC inputs dropped: foreign" in line and f"from '{STRANGER}'" in line
    ]
    assert len(stranger_lines) == 1, control_log[-3000:]
