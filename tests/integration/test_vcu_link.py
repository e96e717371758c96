"""VCU bridge <-> simulated VCU over a real CAN transport.

The transport is socketcan ``vcan0`` when this machine has it, else slcan on the simulator's
pseudo-terminal; each test prints which one it used.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from landair.cli import main as landair_main
from landlib.vcu_dbc import VcuDatabase
from schemas.vehicle import GroundCommand
from schemas.world import decode_world
from services.bridges.can_transport import CanTransport, CanTransportConfig, open_bus
from services.bridges.vcu_bridge import VcuBridge, VcuBridgeSettings
from services.sim.can_endpoint import SlcanPtyDevice
from services.sim.simulation import RunningSimulation, Simulation, SimulatorSettings
from services.sim.vcu_device import Damage
from tests.conftest import wait_until
from tests.vehicle_support import VEHICLE

FLAT = decode_world(b'{"name":"flat","size_m":[80,80,20],"resolution_m":1.0}')
COMMAND_TIMEOUT_S = 0.2


@dataclass
class Link:
    simulation: Simulation
    bridge: VcuBridge
    transport: CanTransport
    lock: threading.Lock
    commanding: threading.Event

    def state(self):  # type: ignore[no-untyped-def]
        with self.lock:
            return self.bridge.ground_state(time.monotonic())

    def counters(self) -> dict[str, int]:
        with self.lock:
            return dict(self.bridge.counters)


@pytest.fixture
def link() -> Iterator[Link]:
    running = RunningSimulation(Simulation(SimulatorSettings(start_m=(10.0, 10.0)), VEHICLE, FLAT))
    simulation = running.simulation
    print(f"VCU link over {simulation.can_interface} on {simulation.can_channel}")
    bridge = VcuBridge(VcuDatabase(), VcuBridgeSettings(command_timeout_s=COMMAND_TIMEOUT_S))
    lock = threading.Lock()

    def on_frame(frame_id: int, data: bytes, now_s: float) -> None:
        with lock:
            bridge.on_frame(frame_id, data, now_s)

    config = CanTransportConfig(interface=simulation.can_interface, channel=simulation.can_channel)  # type: ignore[arg-type]
    transport = CanTransport(open_bus(config), on_frame, time.monotonic)
    commanding = threading.Event()
    stop = threading.Event()

    def control_and_bridge_loop() -> None:
        # Control at 50 Hz while ``commanding`` is set; the bridge's own 50 Hz frame always.
        while not stop.is_set():
            now = time.monotonic()
            with lock:
                if commanding.is_set():
                    command = GroundCommand(
                        stamp_s=now, target_speed_m_s=2.0, steering_angle_rad=0.0
                    )
                    bridge.on_command(command, now)
                frame_id, data = bridge.next_command_frame(now)
            transport.send(frame_id, data)
            stop.wait(bridge.command_period_s)

    thread = threading.Thread(target=control_and_bridge_loop, daemon=True)
    thread.start()
    try:
        yield Link(simulation, bridge, transport, lock, commanding)
    finally:
        stop.set()
        thread.join(timeout=2.0)
        transport.close()
        running.close()


def _truth_x(link: Link) -> float:
    return link.simulation.truth().position_m[0]


def test_command_moves_the_vehicle_and_status_comes_back(link: Link) -> None:
    link.commanding.set()
    wait_until(lambda: _truth_x(link) > 12.0, 5.0, "the simulated vehicle to drive 2 m")
    wait_until(lambda: link.state().speed_m_s > 1.5, 3.0, "speed read back over CAN")
    state = link.state()
    assert state.fault_codes == []
    assert state.gear == "drive" and state.is_drive_enabled
    assert state.motor_rpm > 0
    assert not state.is_stop_commanded
    assert link.transport.faults() == []


def test_damaged_and_missing_status_frames_are_detected(link: Link) -> None:
    wait_until(lambda: link.counters()["status_frames"] > 10, 3.0, "status frames")
    link.simulation.vcu.damage(Damage.WRONG_CRC, 5)
    wait_until(lambda: link.counters()["e2e_wrong_crc"] >= 15, 3.0, "wrong-CRC frames counted")
    # The first good frame after the burst re-synchronises (a counter jump); wait for valid ones.
    valid = link.counters()["status_frames"]
    wait_until(lambda: link.counters()["status_frames"] > valid + 6, 3.0, "valid frames again")
    link.simulation.vcu.damage(Damage.REPEATED_COUNTER, 3)
    wait_until(lambda: link.counters()["e2e_repeated"] >= 9, 3.0, "repeated counters counted")
    link.simulation.vcu.damage(Damage.SILENCE, 25)  # 0.5 s: more than 5 missed periods
    wait_until(lambda: "vcu_status_timeout" in link.state().fault_codes, 3.0, "status timeout")
    wait_until(lambda: not link.state().fault_codes, 3.0, "recovery after the silence")


def test_commands_stop_then_the_stop_frame_within_the_timeout(link: Link) -> None:
    link.commanding.set()
    wait_until(lambda: link.simulation.physics.state.speed_m_s > 1.5, 5.0, "driving")
    vcu = link.simulation.vcu
    stop_requests_before = vcu.counters["stop_requests"]
    stopped_at = time.monotonic()
    link.commanding.clear()
    wait_until(
        lambda: vcu.counters["stop_requests"] > stop_requests_before,
        2.0,
        "the stop frame at the VCU",
    )
    latency = time.monotonic() - stopped_at
    print(
        f"stop frame {latency * 1000:.0f} ms after the last command (timeout {COMMAND_TIMEOUT_S} s)"
    )
    # Timeout plus one frame period plus scheduling slack.
    assert latency < COMMAND_TIMEOUT_S + 0.1
    wait_until(lambda: link.state().is_stop_commanded, 1.0, "stop reported in the state")
    wait_until(lambda: abs(link.simulation.physics.state.speed_m_s) < 0.01, 3.0, "standstill")


def test_garbage_on_the_line_is_counted_and_valid_frames_still_parse(link: Link) -> None:
    device = link.simulation.can_endpoint
    if not isinstance(device, SlcanPtyDevice):
        pytest.skip("line noise applies to the slcan transport")
    wait_until(lambda: link.counters()["status_frames"] > 10, 3.0, "status frames")
    random = np.random.default_rng(7)
    for _ in range(30):
        noise = random.integers(0, 256, int(random.integers(1, 40)), dtype=np.uint8).tobytes()
        device.inject_raw(noise)
    device.inject_raw(b"\r")  # end whatever partial line the noise left
    before = link.counters()["status_frames"]
    wait_until(lambda: link.counters()["status_frames"] > before + 30, 3.0, "frames after noise")
    assert link.transport.counters["receive_errors"] > 0
    # Well-formed lines with bad frames: too short, unknown id, wrong length, damaged CRC.
    for bad_line in (
        b"t2008\r",
        b"t7FF80000000000000000\r",
        b"t2003AABBCC\r",
        b"t20080000000000000000\r",
    ):
        device.inject_raw(bad_line)
    wait_until(lambda: link.counters()["unknown_frames"] >= 1, 2.0, "unknown id counted")
    wait_until(lambda: link.counters()["undecodable_frames"] >= 1, 2.0, "wrong length counted")
    wait_until(lambda: link.counters()["e2e_wrong_crc"] >= 1, 2.0, "damaged frame counted")
    before = link.counters()["status_frames"]
    wait_until(
        lambda: link.counters()["status_frames"] > before + 30, 3.0, "frames after bad frames"
    )
    print(f"counted: transport {link.transport.counters}, bridge {link.counters()}")
    wait_until(lambda: not link.state().fault_codes, 2.0, "no stale status after the noise")


def test_vcu_selftest_passes_against_the_simulator(capsys: pytest.CaptureFixture[str]) -> None:
    running = RunningSimulation(Simulation(SimulatorSettings(start_m=(10.0, 10.0)), VEHICLE, FLAT))
    try:
        simulation = running.simulation
        print(f"VCU selftest over {simulation.can_interface} on {simulation.can_channel}")
        code = landair_main(
            [
                "vcu",
                "selftest",
                "--interface",
                simulation.can_interface,
                "--channel",
                simulation.can_channel,
            ]
        )
    finally:
        running.close()
    output = capsys.readouterr().out
    assert code == 0, output
    assert "vcu selftest: PASS" in output
