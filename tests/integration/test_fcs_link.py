"""FCS bridge <-> simulated ArduPilot-Copter autopilot over MAVLink 2 on UDP and TCP loopback.

The bridge speaks as the vehicle's companion computer (system 1, component 191); a ground
station, where a test needs one, is a plain pymavlink connection as system 255.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import msgspec
import numpy as np
import pytest

from landlib.mavlink_dialect import mavlink, mavutil
from runtime.config import load_vehicle
from schemas.vehicle import FlightCommand, FlightSetpoint
from schemas.world import decode_world
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.fcs_commands import FlightCommandExecutor
from services.bridges.mavlink_link import COMMAND_ARM_DISARM, MavlinkLink
from services.sim.copter import AutopilotSettings
from services.sim.simulation import RunningSimulation, Simulation, SimulatorSettings
from tests.conftest import wait_until
from tests.fcs_support import ticking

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


def _start_simulator(
    url: str = "udpin:127.0.0.1:0", autopilot: AutopilotSettings = FAST_AUTOPILOT
) -> RunningSimulation:
    settings = SimulatorSettings(start_m=(20.0, 20.0), mavlink_url=url, autopilot=autopilot)
    return RunningSimulation(Simulation(settings, FAST_VEHICLE, FLAT))


@pytest.fixture
def flight(request: pytest.FixtureRequest) -> Iterator[Flight]:
    running = _start_simulator(getattr(request, "param", "udpin:127.0.0.1:0"))
    link = MavlinkLink(running.simulation.autopilot.connection_url)
    bridge = FcsBridge(link, FcsBridgeSettings(hover_then_land_s=2.0))
    try:
        with ticking(bridge) as stop:
            yield Flight(running.simulation, bridge, link, stop)
    finally:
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
        assert flight.simulation.copter.set_mode("LOITER", 0.0) == "ACCEPTED"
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
    assert flight.simulation.copter.mode == "LOITER"


def _fly_to(flight: Flight, target: tuple[float, float, float], tolerance_m: float) -> None:
    bridge = flight.bridge

    def arrived() -> bool:
        now = time.monotonic()
        bridge.set_setpoint(FlightSetpoint(stamp_s=now, position_m=target), now)
        return math.dist(flight.state().position_m, target) < tolerance_m

    wait_until(arrived, 10.0, f"the setpoint {target} within {tolerance_m} m")


def _worst_drift_while(
    flight: Flight,
    point: tuple[float, float, float],
    is_waiting: Callable[[], bool],
    is_setpoint_kept: bool = False,
) -> float:
    """The largest distance (m) of the simulated vehicle from ``point`` while ``is_waiting``;
    ``is_setpoint_kept``: control keeps sending ``point`` meanwhile."""
    physics, worst = flight.simulation.physics, 0.0
    while is_waiting():
        if is_setpoint_kept:
            now = time.monotonic()
            flight.bridge.set_setpoint(FlightSetpoint(stamp_s=now, position_m=point), now)
        worst = max(worst, float(np.linalg.norm(physics.state.position_m - np.array(point))))
        time.sleep(0.02)  # sampling the drift while waiting for the failsafe
    return worst


def test_bridge_killed_mid_flight_the_autopilot_holds_its_position_target(
    flight: Flight,
) -> None:
    # The companion computer is not the GCS: its heartbeats stopping does not trip the GCS
    # failsafe, and GUIDED holds its last position target indefinitely, as ArduPilot does.
    _take_off(flight, 5.0)
    hold_at = (24.0, 22.0, 5.0)
    _fly_to(flight, hold_at, 0.3)
    flight.stop_ticking.set()  # kill the bridge: no heartbeats, no setpoints
    flight.bridge.close()
    killed_at = time.monotonic()
    copter = flight.simulation.copter
    horizon_s = FAST_AUTOPILOT.gcs_timeout_s + 1.5
    worst = _worst_drift_while(
        flight,
        hold_at,
        lambda: copter.mode == "GUIDED" and time.monotonic() - killed_at < horizon_s,
    )
    print(f"held within {worst:.2f} m for {time.monotonic() - killed_at:.2f} s in {copter.mode}")
    assert copter.mode == "GUIDED" and copter.is_armed
    assert worst < 0.3


class GroundStation:
    """A ground station (system 255, as SYSID_MYGCS expects) heartbeating at 1 Hz on its own
    pymavlink connection until ``go_quiet``."""

    def __init__(self, url: str) -> None:
        self.connection = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.last_heartbeat_s = 0.0
        self._quiet = threading.Event()
        self._thread = threading.Thread(target=self._heartbeat, daemon=True)
        self._thread.start()

    def _heartbeat(self) -> None:
        while not self._quiet.is_set():
            self.connection.mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            )
            self.last_heartbeat_s = time.monotonic()
            self._quiet.wait(1.0)

    def go_quiet(self) -> float:
        """Stop heartbeating; the time (monotonic s) of the last heartbeat."""
        self._quiet.set()
        self._thread.join(timeout=2.0)
        return self.last_heartbeat_s

    def close(self) -> None:
        self.go_quiet()
        self.connection.close()


@pytest.mark.parametrize("flight", ["tcpin:127.0.0.1:0"], indirect=True)
def test_gcs_heartbeat_loss_lands_while_the_companion_keeps_talking(flight: Flight) -> None:
    gcs = GroundStation(flight.simulation.autopilot.connection_url)
    try:
        wait_until(
            lambda: flight.simulation.autopilot.client_count == 2,
            5.0,
            "the ground station and the companion both connected",
        )
        _take_off(flight, 4.0)
        hold_at = (22.0, 20.0, 4.0)
        _fly_to(flight, hold_at, 0.3)
        copter = flight.simulation.copter
        assert copter.mode == "GUIDED"
        silent_from = gcs.go_quiet()  # the bridge keeps heartbeating and streaming setpoints
        worst = _worst_drift_while(
            flight,
            hold_at,
            lambda: copter.mode == "GUIDED" and time.monotonic() - silent_from < 8.0,
            is_setpoint_kept=True,
        )
        failsafe_after = time.monotonic() - silent_from
        print(f"GCS silent: held within {worst:.2f} m, {copter.mode} after {failsafe_after:.2f} s")
        assert copter.mode == "LAND"
        # On the simulation clock, which may lag real time a little when the machine is busy.
        timeout = FAST_AUTOPILOT.gcs_timeout_s
        assert timeout - 0.2 <= failsafe_after <= timeout + 1.0
        assert flight.bridge.is_connected(time.monotonic())
        wait_until(
            lambda: flight.bridge.last_event == "autopilot changed mode to LAND on its own",
            2.0,
            "the bridge seeing the failsafe's LAND in the next heartbeat",
        )
        wait_until(lambda: flight.state().landed_state == "on_ground", 8.0, "touch-down")
    finally:
        gcs.close()


def test_no_setpoints_hold_then_land(flight: Flight) -> None:
    # The bridge's own link-loss handling (control went quiet): hold at once, LAND after
    # hover_then_land_s (2 s here), the vehicle lands and disarms.
    _take_off(flight, 5.0)
    wait_until(lambda: flight.state().landed_state == "in_air", 3.0, "landed state in the air")
    hold_at = (23.0, 21.0, 5.0)
    _fly_to(flight, hold_at, 0.3)
    quiet_at = time.monotonic()
    copter, bridge = flight.simulation.copter, flight.bridge
    worst = _worst_drift_while(
        flight, hold_at, lambda: copter.mode == "GUIDED" and time.monotonic() - quiet_at < 6.0
    )
    land_after = time.monotonic() - quiet_at
    print(f"no setpoints: held within {worst:.2f} m, LAND after {land_after:.2f} s")
    assert copter.mode == "LAND"
    assert worst < 0.3
    assert 2.0 <= land_after <= 3.0
    assert bridge.counters["hold_setpoints_out"] > 0
    assert bridge.last_event == "setpoint timeout: LAND"
    wait_until(lambda: not copter.is_armed, 8.0, "landed and disarmed")


@pytest.mark.parametrize("url", ["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0"])
def test_take_off_given_up_by_control_never_arms_once_the_autopilot_is_ready(url: str) -> None:
    # Control's take-off asks to arm while the autopilot refuses (its EKF has no position),
    # then gives up (its arm step timed out: hold). The EKF gets its position later: the
    # bridge must not arm then.
    autopilot = msgspec.structs.replace(FAST_AUTOPILOT, ekf_ready_delay_s=4.0)
    running = _start_simulator(url, autopilot)
    link = MavlinkLink(running.simulation.autopilot.connection_url)
    bridge = FcsBridge(link, FcsBridgeSettings())
    executor = FlightCommandExecutor(bridge, time.monotonic)
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            bridge.tick(time.monotonic())
            stop.wait(0.05)

    ticker = threading.Thread(target=tick, daemon=True)
    bridge.start()
    executor.start()
    ticker.start()
    copter = running.simulation.copter
    try:
        wait_until(lambda: bridge.is_connected(time.monotonic()), 3.0, "heartbeat")
        assert bridge.command(COMMAND_ARM_DISARM, (1.0,), "arm") == "FAILED"  # refused
        now = time.monotonic()
        arm = FlightCommand(stamp_s=now, action="arm", command_id=1, deadline_s=now + 5.0)
        executor.submit(arm, now)
        wait_until(lambda: executor.report(1).result == "running", 2.0, "the arm running")
        now = time.monotonic()
        hold = FlightCommand(stamp_s=now, action="hold", command_id=2, deadline_s=now + 5.0)
        executor.submit(hold, now)
        wait_until(lambda: executor.report(1).result == "cancelled", 2.0, "the arm cancelled")
        print(f"arm: {executor.report(1).reason}")
        wait_until(bridge.is_ready_to_arm, 8.0, "the autopilot ready to arm")
        heartbeats = bridge.counters["heartbeats_in"]
        # Longer than the bridge's arm back-off (4 s at most): it would have retried by now.
        wait_until(lambda: bridge.counters["heartbeats_in"] >= heartbeats + 5, 8.0, "5 s ready")
        assert not copter.is_armed
        assert not bridge.flight_state(time.monotonic()).is_armed
        assert not any("Arming motors" in text for text in bridge.status_texts)
        assert executor.report(2).result == "succeeded"
    finally:
        stop.set()
        ticker.join(timeout=2.0)
        executor.close()
        bridge.close()
        link.close()
        running.close()


def test_random_damaged_unused_and_foreign_mavlink_are_counted_apart() -> None:
    link = MavlinkLink("udpin:127.0.0.1:0")
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.start()
    port = link.bound_port
    assert port is not None
    autopilot = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    heartbeat = autopilot.heartbeat_encode(2, 3, 0, 4, 3).pack(autopilot)
    # Valid messages of the dialect the bridge has no use for, from its autopilot ...
    unused = [
        autopilot.vfr_hud_encode(0.0, 0.0, 90, 0, 0.0, 0.0).pack(autopilot),
        autopilot.system_time_encode(0, 0).pack(autopilot),
    ]
    # ... and from another system (a second vehicle on the same radio).
    other = mavlink.MAVLink(None, srcSystem=2, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    foreign = other.heartbeat_encode(2, 3, 0, 4, 3).pack(other)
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
                # Fresh packets, as an autopilot sends (its sequence number and boot time
                # move on): the very same bytes over and over can hold pymavlink's resync
                # after the garbage in a cycle that never lands on a packet start (seen
                # once in a few runs, when the kernel dropped some of the garbage).
                boot_ms = int(time.monotonic() * 1000) % 2**32
                fresh = autopilot.heartbeat_encode(2, 3, 0, 4, 3).pack(
                    autopilot
                ) + autopilot.local_position_ned_encode(
                    boot_ms, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0
                ).pack(autopilot)
                sender.sendto(fresh, ("127.0.0.1", port))
                return bridge.mode == "GUIDED" and bridge.flight_state(
                    time.monotonic()
                ).position_m == (2.0, 1.0, 3.0)

            try:
                wait_until(valid_parsed, 15.0, "valid packets after the garbage")
            except AssertionError as error:
                state = bridge.flight_state(time.monotonic())
                raise AssertionError(
                    f"{error}: mode {bridge.mode!r}, position {state.position_m}, receiving "
                    f"{bridge.is_receiving}, parse failures {link.parse_failures}, unused "
                    f"{link.unused_messages}, foreign {link.foreign_messages}"
                ) from None
            failures = link.parse_failures
            unused_before, foreign_before = link.unused_messages, link.foreign_messages
            for _ in range(10):
                for packet in (*unused, foreign):
                    sender.sendto(packet, ("127.0.0.1", port))
            wait_until(
                lambda: (
                    link.unused_messages - unused_before == 20
                    and link.foreign_messages - foreign_before == 10
                ),
                5.0,
                "20 unused and 10 foreign messages counted",
            )
            assert bridge.is_receiving
            print(
                f"parse failures {failures}, unused {link.unused_messages},"
                f" foreign {link.foreign_messages}"
            )
            assert failures > 50
            assert link.parse_failures == failures  # valid messages are never parse failures
            assert foreign_before == 0  # garbage is never taken for another system's message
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


def test_autopilot_serves_tcp_like_ardupilot_sitl_to_every_client() -> None:
    # Like SITL's tcp:5760: a bridge, a ground station and a plain pymavlink script connect
    # the usual way, each gets the heartbeats, and a client may leave and come back.
    running = _start_simulator("tcpin:127.0.0.1:0")
    url = running.simulation.autopilot.connection_url
    link = MavlinkLink(url)
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.start()
    try:
        wait_until(lambda: bridge.tick(time.monotonic()) or bridge.is_ready_to_arm(), 5.0, "ready")
        assert bridge.mode == "STABILIZE"
        for _ in range(2):  # connect, leave, connect again
            script = mavutil.mavlink_connection(url, source_system=255, source_component=190)
            try:
                heartbeat = script.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
                assert heartbeat is not None
                assert heartbeat.get_srcSystem() == 1
                assert heartbeat.type == mavlink.MAV_TYPE_QUADROTOR
                assert mavutil.mode_mapping_acm[heartbeat.custom_mode] == "STABILIZE"
                wait_until(
                    lambda: running.simulation.autopilot.client_count == 2, 3.0, "two clients"
                )
            finally:
                script.close()
            wait_until(lambda: running.simulation.autopilot.client_count == 1, 3.0, "one left")
        heartbeats = bridge.counters["heartbeats_in"]
        wait_until(
            lambda: bridge.counters["heartbeats_in"] > heartbeats, 3.0, "bridge still served"
        )
        assert running.simulation.autopilot.dropped_packets == 0
    finally:
        bridge.close()
        link.close()
        running.close()
