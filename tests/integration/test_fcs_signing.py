"""MAVLink 2 signing on the FCS link over real loopback sockets: the bridge and the simulated
autopilot share a key (written by ``landair fcs signing-key`` in the test's tmp dir, never
committed); strangers are plain pymavlink senders, unsigned or with another key, and a replay
is a signed frame sent twice.
"""

from __future__ import annotations

import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from landair.cli import main as landair_main
from landlib.mavlink_dialect import FORCE_ARM_MAGIC, mavlink, mavutil
from landlib.mavlink_signing import SigningGuard, SigningSettings, read_key
from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.status import ServiceStatus
from schemas.vehicle import FlightState, SimulatorReport
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import COMMAND_ARM_DISARM, MavlinkLink
from services.sim.simulation import RunningSimulation, Simulation, SimulatorSettings
from tests.conftest import (
    start_process,
    start_simulated_bridge,
    start_simulated_service,
    stop_process,
    wait_until,
)
from tests.fcs_support import ticking
from tests.integration.test_fcs_link import FAST_AUTOPILOT, FAST_VEHICLE, FLAT


def _key_file(directory: Path, name: str) -> Path:
    path = directory / name
    assert landair_main(["fcs", "signing-key", str(path)]) == 0
    assert path.stat().st_mode & 0o777 == 0o600
    return path


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    return _key_file(tmp_path, "signing.key")


def _signed_simulator(key_file: Path) -> RunningSimulation:
    settings = SimulatorSettings(
        start_m=(20.0, 20.0),
        mavlink_url="tcpin:127.0.0.1:0",
        autopilot=FAST_AUTOPILOT,
        mavlink_signing=SigningSettings(key_file=str(key_file), required=True),
    )
    return RunningSimulation(Simulation(settings, FAST_VEHICLE, FLAT))


@pytest.fixture
def signed_flight(key_file: Path) -> Iterator[tuple[Simulation, FcsBridge, MavlinkLink]]:
    running = _signed_simulator(key_file)
    guard = SigningGuard(read_key(key_file), link_id=1)
    link = MavlinkLink(running.simulation.autopilot.connection_url, signing=guard)
    bridge = FcsBridge(link, FcsBridgeSettings())
    try:
        with ticking(bridge):
            yield running.simulation, bridge, link
    finally:
        link.close()
        running.close()


def _force_disarm(connection: Any) -> None:
    connection.mav.command_long_send(1, 1, COMMAND_ARM_DISARM, 0, 0, FORCE_ARM_MAGIC, 0, 0, 0, 0, 0)


def test_signed_link_arms_and_strangers_unsigned_wrong_key_and_replayed_commands_are_refused(
    signed_flight: tuple[Simulation, FcsBridge, MavlinkLink], tmp_path: Path
) -> None:
    simulation, bridge, link = signed_flight
    autopilot = simulation.autopilot
    url = autopilot.connection_url
    assert bridge.wait_until_ready(15.0), bridge.last_command_detail
    assert bridge.set_mode("GUIDED"), bridge.last_command_detail
    assert bridge.arm(timeout_s=15.0), bridge.last_command_detail
    assert simulation.copter.is_armed
    refused_before = dict(autopilot.signing_counters)

    # An unsigned stranger, then one with another key, each force-disarming the armed vehicle.
    unsigned = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    other = mavutil.mavlink_connection(url, source_system=254, source_component=190)
    other.setup_signing(read_key(_key_file(tmp_path, "other.key")), link_id=5)
    try:
        for _ in range(3):
            _force_disarm(unsigned)
            _force_disarm(other)
        wait_until(
            lambda: (
                autopilot.signing_counters["unsigned_refused"]
                == refused_before["unsigned_refused"] + 3
                and autopilot.signing_counters["bad_signatures"]
                == refused_before["bad_signatures"] + 3
            ),
            5.0,
            "3 unsigned and 3 wrong-key commands refused",
        )
        # A frame signed with the key (as if taken off the wire), sent twice: once taken.
        captured = mavlink.MAVLink(None, srcSystem=253, srcComponent=190)
        SigningGuard(read_key(tmp_path / "signing.key"), link_id=6).attach(captured)
        frame = captured.command_long_encode(
            1,
            1,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            0,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION,
            0,
            0,
            0,
            0,
            0,
            0,
        ).pack(captured)
        unsigned.write(frame)
        unsigned.write(frame)
        wait_until(
            lambda: autopilot.signing_counters["replays"] == refused_before["replays"] + 1,
            5.0,
            "the replay refused",
        )
    finally:
        unsigned.close()
        other.close()
    assert simulation.copter.is_armed  # no stranger disarmed it
    print(f"autopilot: {autopilot.signing_counters}\nbridge: {link.signing_counters}")
    assert link.signing_counters["signed_accepted"] > 10
    assert link.signing_counters["unsigned_refused"] == link.signing_counters["replays"] == 0
    assert link.parse_failures == 0
    assert bridge.disarm()


def test_the_bridge_end_takes_only_its_autopilots_signed_frames(key_file: Path) -> None:
    """Over UDP to the bridge: an unsigned or wrong-key HEARTBEAT "from the autopilot" does
    not connect it; the signed one does; that frame again is a replay."""
    key = read_key(key_file)
    link = MavlinkLink("udpin:127.0.0.1:0", signing=SigningGuard(key))
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.start()
    port = link.bound_port
    assert port is not None

    def heartbeat(signing_key: bytes | None) -> bytes:
        autopilot = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        if signing_key is not None:
            SigningGuard(signing_key).attach(autopilot)
        return bytes(autopilot.heartbeat_encode(2, 3, 0, 4, 3).pack(autopilot))

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        try:
            for frame in (heartbeat(None), heartbeat(bytes(32))) * 3:
                sender.sendto(frame, ("127.0.0.1", port))
            wait_until(
                lambda: (
                    link.signing_counters["unsigned_refused"] == 3
                    and link.signing_counters["bad_signatures"] == 3
                ),
                5.0,
                "3 unsigned and 3 wrong-key heartbeats refused",
            )
            assert not bridge.is_connected(time.monotonic())
            signed = heartbeat(key)
            sender.sendto(signed, ("127.0.0.1", port))
            wait_until(lambda: bridge.is_connected(time.monotonic()), 5.0, "the signed one")
            sender.sendto(signed, ("127.0.0.1", port))
            wait_until(lambda: link.signing_counters["replays"] == 1, 5.0, "the replay refused")
            assert link.signing_counters["signed_accepted"] == 1
            assert link.parse_failures == 0  # refusals are not counted twice
        finally:
            bridge.close()
            link.close()


def test_fcs_selftest_passes_signed_against_the_signed_simulator(
    key_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    running = _signed_simulator(key_file)
    url = running.simulation.autopilot.connection_url
    try:
        code = landair_main(["fcs", "selftest", "--url", url, "--key-file", str(key_file)])
        counters = running.simulation.autopilot.signing_counters
    finally:
        running.close()
    output = capsys.readouterr().out
    print(output)
    assert code == 0, output
    assert "fcs selftest: PASS" in output
    assert "'unsigned_refused': 0, 'bad_signatures': 0, 'replays': 0}" in output
    assert counters["signed_accepted"] > 100
    assert counters["unsigned_refused"] == counters["bad_signatures"] == counters["replays"] == 0


def test_fcs_selftest_refuses_a_malformed_key_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    assert (
        landair_main(["fcs", "selftest", "--url", "tcp:127.0.0.1:9", "--key-file", str(bad)]) == 2
    )
    assert "must hold 64 hexadecimal digits" in capsys.readouterr().out


def test_the_bridge_service_refuses_to_start_without_a_good_key_and_runs_signed_in_the_stack(
    router_endpoint: str, tmp_path: Path, key_file: Path
) -> None:
    malformed = tmp_path / "malformed.key"
    malformed.write_text(key_file.read_text()[:40])
    refusals = {
        "no key file": ("--set", "signing.required=true"),
        "missing": ("--set", f"signing.key_file='{tmp_path / 'missing.key'}'"),
        "malformed": ("--set", f"signing.key_file='{malformed}'", "--set", "signing.required=true"),
    }
    refused = {
        name: start_process(
            "services.bridges.fcs_service",
            "--set",
            f"bus.connect=['{router_endpoint}']",
            "--set",
            "is_simulation=true",
            *extra,
            log_path=tmp_path / f"refused {name}.log",
        )
        for name, extra in refusals.items()
    }
    codes = {name: process.wait(30.0) for name, process in refused.items()}
    logs = {name: (tmp_path / f"refused {name}.log").read_text() for name in refused}
    assert codes == {name: 2 for name in refusals}, logs
    assert "required but no key_file is set" in logs["no key file"]
    assert "No such file or directory" in logs["missing"]
    assert "must hold 64 hexadecimal digits" in logs["malformed"]
    for log in logs.values():
        assert "cannot set up MAVLink signing" in log

    signing = [f"key_file='{key_file}'", "required=true"]
    processes: list[subprocess.Popen[bytes]] = [
        start_simulated_service(
            "services.sim",
            router_endpoint,
            tmp_path,
            "--set",
            "simulator.mavlink_url='tcpin:127.0.0.1:0'",
            *(f"--set=simulator.mavlink_signing.{setting}" for setting in signing),
        ),
    ]

    def start_bridge(key: Path) -> None:
        processes.append(
            start_simulated_bridge(
                "services.bridges.fcs_service",
                router_endpoint,
                tmp_path,
                f"--set=signing.key_file='{key}'",
                "--set=signing.required=true",
            )
        )

    start_bridge(_key_file(tmp_path, "other.key"))
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            states: list[FlightState] = []
            reports: list[SimulatorReport] = []
            bridge_statuses: list[ServiceStatus] = []
            sim_statuses: list[ServiceStatus] = []
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, states.append)
            bus.subscribe(topics.SIM_REPORT, reports.append)
            bus.subscribe(topics.status_topic("fcs_bridge"), bridge_statuses.append)
            bus.subscribe(topics.status_topic("sim"), sim_statuses.append)

            def counters(statuses: list[ServiceStatus]) -> dict[str, int]:
                return dict(statuses[-1].counters) if statuses else {}

            # A bridge with another key hears nothing it can trust, and says why.
            wait_until(
                lambda: (
                    bridge_statuses
                    and "frames refused by MAVLink signing" in bridge_statuses[-1].detail
                ),
                20.0,
                "the wrong-key bridge's status",
            )
            print(bridge_statuses[-1].detail)
            assert bridge_statuses[-1].state == "degraded"
            assert counters(bridge_statuses)["signing_bad_signatures"] > 0
            assert not any(state.is_connected for state in states)
            assert stop_process(processes.pop()) == 0
            bridge_statuses.clear()
            start_bridge(key_file)
            wait_until(lambda: states and states[-1].is_connected, 20.0, "the signed link")
            wait_until(
                lambda: counters(bridge_statuses).get("signing_signed_accepted", 0) > 0,
                5.0,
                "signed frames counted in the bridge's status",
            )
            stranger = mavutil.mavlink_connection(
                reports[-1].mavlink_url, source_system=255, source_component=190
            )
            try:
                for _ in range(3):
                    _force_disarm(stranger)
                wait_until(
                    lambda: counters(sim_statuses).get("mavlink_signing_unsigned_refused") == 3,
                    5.0,
                    "the stranger's 3 commands refused in the simulator's status",
                )
            finally:
                stranger.close()
            bridge = counters(bridge_statuses)
            print({name: count for name, count in bridge.items() if name.startswith("signing")})
            assert bridge["signing_unsigned_refused"] == bridge["signing_bad_signatures"] == 0
            assert bridge["signing_replays"] == 0
            assert counters(sim_statuses)["mavlink_signing_signed_accepted"] > 0
            assert states[-1].is_connected
    finally:
        stopped = [stop_process(process) for process in reversed(processes)]
    assert stopped == [0, 0], {
        path.name: path.read_text()[-1500:] for path in tmp_path.glob("*.log")
    }


def test_install_key_gives_an_unsigned_autopilot_a_key_and_changes_it_only_signed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SETUP_SIGNING as a user sends it over USB: the simulator without a key takes one, then
    refuses unsigned frames, a new key sent unsigned among them; sent signed with the
    current key, the new one is installed; the all-zero key, signed, turns signing off."""
    settings = SimulatorSettings(
        start_m=(20.0, 20.0), mavlink_url="tcpin:127.0.0.1:0", autopilot=FAST_AUTOPILOT
    )
    running = RunningSimulation(Simulation(settings, FAST_VEHICLE, FLAT))
    autopilot = running.simulation.autopilot
    url = autopilot.connection_url
    first, second = _key_file(tmp_path, "first.key"), _key_file(tmp_path, "second.key")
    try:
        assert autopilot.signing_counters == {}
        assert landair_main(["fcs", "install-key", "--url", url, "--key-file", str(first)]) == 0
        assert autopilot.counters["signing_setups"] == 1
        stranger = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        try:
            _force_disarm(stranger)
            wait_until(
                lambda: autopilot.signing_counters["unsigned_refused"] == 1,
                5.0,
                "the unsigned command refused",
            )
        finally:
            stranger.close()
        unsigned_rekey = ["fcs", "install-key", "--url", url, "--key-file", str(second)]
        assert landair_main([*unsigned_rekey, "--timeout", "3"]) == 1
        assert autopilot.counters["signing_setups"] == 1
        assert autopilot.signing_counters["unsigned_refused"] == 2
        assert landair_main([*unsigned_rekey, "--current-key-file", str(first)]) == 0
        assert autopilot.counters["signing_setups"] == 2
        # The all-zero key, signed with the current one, turns signing off again.
        owner = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        owner.setup_signing(read_key(second), link_id=2)
        try:
            owner.mav.setup_signing_send(1, 1, [0] * 32, 0)
            wait_until(lambda: autopilot.signing_counters == {}, 5.0, "signing off")
        finally:
            owner.close()
        assert autopilot.counters["signing_setups"] == 3
    finally:
        running.close()
    output = capsys.readouterr().out
    print(output)
    assert output.count("fcs install-key: installed") == 2
    assert "FAIL: no heartbeat signed with the new key" in output
