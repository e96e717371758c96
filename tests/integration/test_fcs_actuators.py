"""The FCS bridge's motor verdicts from the simulated autopilot's ESC telemetry over MAVLink 2
on UDP loopback: an overheating ESC standing, a motor that stops in flight."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from landlib.mavlink_dialect import mavlink, mavutil
from runtime.config import load_vehicle
from schemas.vehicle import ActuatorHealth
from schemas.world import decode_world
from services.bridges.actuator_health import ActuatorHealthSettings, ActuatorMonitor
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import MavlinkLink
from services.sim.copter import AutopilotSettings
from services.sim.escs import EscSettings, MotorFault
from services.sim.simulation import RunningSimulation, Simulation, SimulatorSettings
from tests.conftest import wait_until
from tests.fcs_support import ticking

FLAT = decode_world(b'{"name":"flat","size_m":[80,80,30],"resolution_m":1.0}')
VEHICLE = load_vehicle(overrides=["air.spin_up_s=0.5"])


@dataclass
class Link:
    simulation: Simulation
    bridge: FcsBridge

    def health(self) -> ActuatorHealth:
        health = self.bridge.actuator_health(time.monotonic())
        assert health is not None
        return health


@pytest.fixture
def link(request: pytest.FixtureRequest) -> Iterator[Link]:
    settings = SimulatorSettings(
        start_m=(20.0, 20.0),
        autopilot=AutopilotSettings(ekf_ready_delay_s=1.0),
        escs=request.param,
    )
    running = RunningSimulation(Simulation(settings, VEHICLE, FLAT))
    mavlink_link = MavlinkLink(running.simulation.autopilot.connection_url)
    monitor = ActuatorMonitor(ActuatorHealthSettings(), VEHICLE.air.rotor_count)
    bridge = FcsBridge(mavlink_link, FcsBridgeSettings(), actuators=monitor)
    try:
        with ticking(bridge):
            yield Link(running.simulation, bridge)
    finally:
        mavlink_link.close()
        running.close()


@pytest.mark.parametrize(
    "link",
    [EscSettings(thermal_time_constant_s=1.0, faults=[MotorFault(motor=3, kind="overheat")])],
    indirect=True,
)
def test_an_overheating_esc_standing_is_named_over_temperature(link: Link) -> None:
    wait_until(lambda: link.health().motors[0].age_s is not None, 5.0, "ESC telemetry")
    # 110 °C at steady state, 100 °C after 2.2 time constants of 1 s.
    wait_until(lambda: link.health().faulty == ["motor_3"], 10.0, "motor 3 over temperature")
    health = link.health()
    assert not health.is_armed
    assert health.motors[2].verdict == "over_temperature"
    assert health.motors[2].temperature_c >= 100.0
    assert [motor.temperature_c for motor in health.motors if motor.motor != 3] == [20.0] * 7
    assert [motor.voltage_v for motor in health.motors] == [health.motors[0].voltage_v] * 8
    assert 400.0 < health.motors[0].voltage_v <= 403.2


@pytest.mark.parametrize(
    "link", [EscSettings(faults=[MotorFault(motor=6, kind="stuck", at_s=12.0)])], indirect=True
)
def test_a_motor_stopping_in_flight_is_named_stopped_and_the_others_carry_it(link: Link) -> None:
    bridge = link.bridge
    assert bridge.wait_until_ready(10.0)
    assert bridge.set_mode("GUIDED")
    assert bridge.arm(timeout_s=10.0)
    assert bridge.takeoff(5.0)
    wait_until(lambda: link.simulation.truth().position_m[2] > 4.0, 15.0, "airborne")
    assert link.simulation.clock.now_s() < 12.0, "the fault came before the hover"
    assert link.health().faulty == []
    turning = link.health().motors[0].rpm
    assert turning > 1000.0
    wait_until(lambda: link.health().faulty == ["motor_6"], 15.0, "motor 6 stopped")
    health = link.health()
    assert health.is_armed and health.motors[5].verdict == "stopped"
    assert health.motors[5].rpm == 0.0 and health.motors[5].current_a == 0.0
    # Seven rotors still hold the vehicle up (the bridge holds its position target).
    later_s = link.simulation.clock.now_s() + 3.0
    wait_until(lambda: link.simulation.clock.now_s() > later_s, 10.0, "3 s on seven rotors")
    assert link.simulation.truth().position_m[2] > 4.5


@pytest.mark.parametrize("link", [EscSettings()], indirect=True)
def test_esc_telemetry_that_stops_while_armed_is_stale_after_one_second(link: Link) -> None:
    bridge = link.bridge
    assert bridge.wait_until_ready(10.0)
    assert bridge.set_mode("GUIDED")
    assert bridge.arm(timeout_s=10.0)
    wait_until(lambda: link.health().motors[0].age_s is not None, 5.0, "ESC telemetry")
    assert link.health().faulty == []
    # Another client turns the ESC stream off (the autopilot's streams are shared, as on a
    # SITL port): the bridge's other telemetry goes on, so it does not ask again.
    station = mavutil.mavlink_connection(
        link.simulation.autopilot.connection_url, source_system=255, dialect="ardupilotmega"
    )
    try:
        station.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        station.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, -1, 0, 0, 0, 0, 0,
        )  # fmt: skip
        off_s = time.monotonic()
        wait_until(lambda: len(link.health().faulty) == 8, 5.0, "every motor stale")
        took_s = time.monotonic() - off_s
    finally:
        station.close()
    health = link.health()
    assert {motor.verdict for motor in health.motors} == {"stale"}
    assert health.is_armed
    # 1 s after the last report, which came up to one 0.1 s interval before the request.
    assert 0.85 <= took_s < 1.5
