"""FCS bridge <-> simulated ArduPilot-Copter autopilot over MAVLink 2 on UDP loopback."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import msgspec
import numpy as np
import pytest

from landair.cli import main as landair_main
from runtime.config import load_vehicle
from schemas.vehicle import FlightSetpoint
from schemas.world import decode_world
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import COMMAND_ARM_DISARM, MavlinkLink
from services.sim.copter import AutopilotSettings, CopterMode
from services.sim.simulation import RunningSimulation, Simulation, SimulatorSettings
from tests.conftest import wait_until

FLAT = decode_world(b'{"name":"flat","size_m":[80,80,30],"resolution_m":1.0}')
FAST_AUTOPILOT = AutopilotSettings(
    ekf_ready_delay_s=1.5,
    gcs_failsafe="land",
    gcs_timeout_s=2.5,
    position_gain_per_s=1.5,
)
FAST_VEHICLE = load_vehicle(overrides=["air.landing_speed_m_s=2.0", "air.spin_up_s=0.5"])
"""The vehicle landing at its descent speed and spinning up briefly: the link is under test."""


@dataclass
class Flight:
    simulation: Simulation
    bridge: FcsBridge
    link: MavlinkLink
    stop_ticking: threading.Event

    def state(self):  # type: ignore[no-untyped-def]
        return self.bridge.flight_state(time.monotonic())


def _start_simulator() -> RunningSimulation:
    return RunningSimulation(
        Simulation(
            SimulatorSettings(start_m=(20.0, 20.0), autopilot=FAST_AUTOPILOT), FAST_VEHICLE, FLAT
        )
    )


@pytest.fixture
def flight() -> Iterator[Flight]:
    running = _start_simulator()
    link = MavlinkLink(running.simulation.autopilot.connection_url)
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.start()
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            bridge.tick(time.monotonic())
            stop.wait(0.05)

    thread = threading.Thread(target=tick, daemon=True)
    thread.start()
    try:
        yield Flight(running.simulation, bridge, link, stop)
    finally:
        stop.set()
        thread.join(timeout=2.0)
        bridge.close()
        link.close()
        running.close()


def _take_off(flight: Flight, altitude_m: float) -> None:
    bridge = flight.bridge
    assert bridge.wait_until_ready(10.0)
    assert bridge.set_mode("GUIDED")
    assert bridge.arm(timeout_s=10.0)
    assert bridge.takeoff(altitude_m)
    wait_until(lambda: flight.state().position_m[2] > altitude_m - 0.3, 10.0, "take-off height")


def test_arm_refused_until_ready_then_take_off_fly_land_disarm(flight: Flight) -> None:
    bridge = flight.bridge
    wait_until(lambda: bridge.is_connected(time.monotonic()), 3.0, "heartbeat")
    assert not flight.state().is_ready_to_arm
    assert bridge.command(COMMAND_ARM_DISARM, (1.0,), "arm") in ("FAILED", "DENIED")
    wait_until(lambda: any("PreArm" in text for text in bridge.status_texts), 3.0, "pre-arm text")
    _take_off(flight, 5.0)
    # The landed state is its own telemetry message, at its own interval: it may trail the
    # position by one period.
    wait_until(lambda: flight.state().landed_state == "in_air", 3.0, "landed state in the air")
    target = (30.0, 26.0, 6.0)

    def arrived() -> bool:
        now = time.monotonic()
        bridge.set_setpoint(FlightSetpoint(stamp_s=now, position_m=target), now)
        return math.dist(flight.state().position_m, target) < 0.5

    wait_until(arrived, 10.0, "the setpoint within 0.5 m")
    truth = flight.simulation.truth().position_m
    assert math.dist(truth, target) < 0.6  # telemetry tells the truth
    assert bridge.land()
    wait_until(lambda: flight.state().landed_state == "on_ground", 10.0, "touch-down")
    wait_until(lambda: not flight.state().is_armed or bridge.disarm(), 5.0, "disarmed")
    wait_until(lambda: not flight.state().is_armed, 3.0, "disarm in the heartbeat")
    assert flight.link.parse_failures == 0


def test_pilot_mode_change_is_reported_as_manual_takeover_within_one_heartbeat(
    flight: Flight,
) -> None:
    _take_off(flight, 3.0)
    bridge = flight.bridge
    now = time.monotonic()
    assert bridge.set_setpoint(FlightSetpoint(stamp_s=now, position_m=(20.0, 20.0, 3.0)), now)
    with flight.simulation.lock:  # the pilot flips the RC mode switch to LOITER
        assert flight.simulation.copter.set_mode(CopterMode.LOITER, 0.0).name == "ACCEPTED"
    switched_at = time.monotonic()
    wait_until(lambda: flight.state().is_manual_takeover, 2.0, "manual takeover")
    latency = time.monotonic() - switched_at
    print(f"manual takeover seen {latency * 1000:.0f} ms after the switch (heartbeat 1 Hz)")
    assert latency <= 1.1
    sent = bridge.counters["setpoints_out"]
    later = time.monotonic()
    assert not bridge.set_setpoint(FlightSetpoint(stamp_s=later, position_m=(0.0, 0.0, 3.0)), later)
    wait_until(lambda: bridge.counters["heartbeats_in"] >= 2, 2.0, "time passing")
    assert bridge.counters["setpoints_out"] == sent
    assert flight.simulation.copter.mode is CopterMode.LOITER


def test_bridge_killed_mid_flight_autopilot_holds_then_lands(flight: Flight) -> None:
    _take_off(flight, 5.0)
    bridge = flight.bridge
    hold_at = (24.0, 22.0, 5.0)

    def arrived() -> bool:
        now = time.monotonic()
        bridge.set_setpoint(FlightSetpoint(stamp_s=now, position_m=hold_at), now)
        return math.dist(flight.state().position_m, hold_at) < 0.3

    wait_until(arrived, 10.0, "the hold point")
    # Kill the bridge: no heartbeats, no setpoints.
    flight.stop_ticking.set()
    bridge.close()
    killed_at = time.monotonic()
    copter, physics = flight.simulation.copter, flight.simulation.physics
    worst = 0.0
    while copter.mode is CopterMode.GUIDED and time.monotonic() - killed_at < 5.0:
        worst = max(worst, float(np.linalg.norm(physics.state.position_m - np.array(hold_at))))
        time.sleep(0.02)  # sampling the drift while waiting for the failsafe
    failsafe_after = time.monotonic() - killed_at
    print(f"held within {worst:.2f} m for {failsafe_after:.2f} s, then {copter.mode.name}")
    assert copter.mode is CopterMode.LAND
    assert worst < 0.3
    assert failsafe_after >= FAST_AUTOPILOT.gcs_timeout_s - 1.0
    wait_until(lambda: not physics.state.is_airborne and not copter.is_armed, 8.0, "landed")


def test_fcs_selftest_passes_against_the_simulator(capsys: pytest.CaptureFixture[str]) -> None:
    running = _start_simulator()
    try:
        code = landair_main(
            ["fcs", "selftest", "--url", running.simulation.autopilot.connection_url]
        )
    finally:
        running.close()
    output = capsys.readouterr().out
    assert code == 0, output
    assert "fcs selftest: PASS" in output


def test_random_and_damaged_mavlink_is_counted_and_valid_packets_still_parse() -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    link = MavlinkLink("udpin:127.0.0.1:0")
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.start()
    port = link.bound_port
    assert port is not None
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    encoder.robust_parsing = True
    heartbeat = encoder.heartbeat_encode(2, 3, 0, 4, 3).pack(encoder)
    position = encoder.local_position_ned_encode(0, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0).pack(encoder)
    random = np.random.default_rng(11)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        try:
            for _ in range(200):
                sender.sendto(
                    random.integers(0, 256, int(random.integers(1, 300)), dtype=np.uint8).tobytes(),
                    ("127.0.0.1", port),
                )
            for _ in range(50):
                damaged = bytearray(heartbeat)
                damaged[int(random.integers(1, len(damaged)))] ^= int(random.integers(1, 256))
                sender.sendto(bytes(damaged), ("127.0.0.1", port))
                sender.sendto(
                    heartbeat[: int(random.integers(1, len(heartbeat)))], ("127.0.0.1", port)
                )

            def valid_parsed() -> bool:
                sender.sendto(heartbeat + position, ("127.0.0.1", port))
                return bridge.mode == "GUIDED" and bridge.flight_state(
                    time.monotonic()
                ).position_m == (2.0, 1.0, 3.0)

            wait_until(valid_parsed, 15.0, "valid packets after the garbage")
            assert bridge.is_receiving
            print(f"parse failures counted: {link.parse_failures}")
            assert link.parse_failures > 50
        finally:
            bridge.close()
            link.close()


def test_speed_up_drives_the_simulation_clock_and_the_autopilot_timers() -> None:
    autopilot = msgspec.structs.replace(FAST_AUTOPILOT, ekf_ready_delay_s=4.0)
    settings = SimulatorSettings(start_m=(20.0, 20.0), speed_up=4.0, autopilot=autopilot)
    running = RunningSimulation(Simulation(settings, FAST_VEHICLE, FLAT))
    link = MavlinkLink(running.simulation.autopilot.connection_url)
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.start()
    started = time.monotonic()
    try:
        # The bridge only needs heartbeats out for the autopilot to answer it.
        wait_until(lambda: bridge.tick(time.monotonic()) or bridge.is_ready_to_arm(), 5.0, "ready")
        elapsed = time.monotonic() - started
        simulated = running.simulation.clock.now_s()
    finally:
        bridge.close()
        link.close()
        running.close()
    print(f"EKF ready after {elapsed:.2f} s real, {simulated:.2f} s simulated (speed-up 4)")
    assert simulated >= 4.0
    assert elapsed < 2.5


def test_autopilot_on_tcp_like_ardupilot_sitl() -> None:
    settings = SimulatorSettings(
        start_m=(20.0, 20.0), mavlink_url="tcpin:127.0.0.1:0", autopilot=FAST_AUTOPILOT
    )
    running = RunningSimulation(Simulation(settings, FAST_VEHICLE, FLAT))
    url = running.simulation.autopilot.connection_url
    assert url.startswith("tcp:127.0.0.1:")
    link = MavlinkLink(url)
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.start()
    try:
        wait_until(lambda: bridge.tick(time.monotonic()) or bridge.is_ready_to_arm(), 5.0, "ready")
        assert bridge.mode == "STABILIZE"
    finally:
        bridge.close()
        link.close()
        running.close()
