"""The simulated autopilot's ESC telemetry, read by a plain pymavlink ground station as
ArduPilot's is: ESC_TELEMETRY_1_TO_4 and _5_TO_8 of the ardupilotmega dialect, asked for with
MAV_CMD_SET_MESSAGE_INTERVAL, with BATTERY_STATUS beside them (TCP loopback, as SITL)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import pytest

from landlib.mavlink_dialect import COPTER_MODE_NUMBERS, mavlink, mavutil
from runtime.config import load_vehicle
from schemas.world import decode_world
from services.sim.copter import AutopilotSettings
from services.sim.escs import EscSettings, MotorFault
from services.sim.simulation import RunningSimulation, Simulation, SimulatorSettings
from tests.conftest import wait_until

FLAT = decode_world(b'{"name":"flat","size_m":[80,80,30],"resolution_m":1.0}')
VEHICLE = load_vehicle(overrides=["air.spin_up_s=0.5"])
ESC_GROUPS = ("ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8")


def _simulation(escs: EscSettings) -> RunningSimulation:
    settings = SimulatorSettings(
        start_m=(20.0, 20.0),
        mavlink_url="tcpin:127.0.0.1:0",
        autopilot=AutopilotSettings(ekf_ready_delay_s=1.0),
        escs=escs,
    )
    return RunningSimulation(Simulation(settings, VEHICLE, FLAT))


@pytest.fixture
def station(request: pytest.FixtureRequest) -> Iterator[tuple[Simulation, Any]]:
    """A running simulation with ``request.param`` ESC settings and a ground station (system
    255) connected to it that asked for ESC telemetry every 0.1 s and BATTERY_STATUS every
    0.5 s."""
    running = _simulation(getattr(request, "param", EscSettings()))
    url = running.simulation.autopilot.connection_url
    connection = mavutil.mavlink_connection(url, source_system=255, dialect="ardupilotmega")
    try:
        assert connection.wait_heartbeat(timeout=5.0) is not None
        for message_id, interval_us in (
            (mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, 100_000),
            (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 500_000),
        ):
            connection.mav.command_long_send(
                1,
                1,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                message_id,
                interval_us,
                0,
                0,
                0,
                0,
                0,
            )
            ack = connection.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        yield running.simulation, connection
    finally:
        connection.close()
        running.close()


def _latest(connection: Any, kinds: tuple[str, ...], timeout_s: float = 3.0) -> dict[str, Any]:
    """The next message of every kind in ``kinds`` after what is waiting unread."""
    while connection.recv_match(blocking=False) is not None:
        pass
    found: dict[str, Any] = {}
    deadline = time.monotonic() + timeout_s
    while set(found) != set(kinds) and time.monotonic() < deadline:
        message = connection.recv_match(type=list(kinds), blocking=True, timeout=0.5)
        if message is not None:
            found[message.get_type()] = message
    assert set(found) == set(kinds), f"only {sorted(found)} of {kinds}"
    return found


def _motors(messages: dict[str, Any], field: str) -> list[int]:
    """Field ``field`` of the eight ESCs, in motor order."""
    return [value for kind in ESC_GROUPS for value in getattr(messages[kind], field)]


def test_eight_escs_at_the_requested_interval_standing_disarmed(
    station: tuple[Simulation, Any],
) -> None:
    simulation, connection = station
    messages = _latest(connection, (*ESC_GROUPS, "BATTERY_STATUS"))
    # Eight rotors: two groups of four; standing disarmed, nothing turns or draws.
    assert _motors(messages, "rpm") == [0] * 8
    assert _motors(messages, "current") == [0] * 8
    assert _motors(messages, "temperature") == [20] * 8
    voltages = _motors(messages, "voltage")  # cV: the full pack's 403.2 V, less a little sag
    assert all(40250 <= value <= 40320 for value in voltages), voltages
    battery = messages["BATTERY_STATUS"]
    # Above 65.535 V the pack's voltage is split over the cells in 65.534 V pieces.
    assert battery.voltages[:6] == [65534] * 6
    pack_mv = sum(value for value in battery.voltages if value != 65535)
    assert abs(pack_mv - voltages[0] * 10) <= 20
    assert battery.voltages[7:] == [65535] * 3  # no such cell
    assert battery.battery_remaining == 100
    # At the requested 0.1 s: about ten of each group a second of simulation time.
    start_s = simulation.clock.now_s()
    counted = 0
    while simulation.clock.now_s() - start_s < 2.0:
        message = connection.recv_match(type="ESC_TELEMETRY_1_TO_4", blocking=True, timeout=1.0)
        counted += message is not None
    assert 18 <= counted <= 22
    # The ESC's packet count advances with every report.
    before, after = _motors(messages, "count"), _motors(_latest(connection, ESC_GROUPS), "count")
    assert all(b > a for a, b in zip(before, after, strict=True)), (before, after)


@pytest.mark.parametrize(
    "station",
    [
        EscSettings(
            thermal_time_constant_s=2.0, faults=[MotorFault(motor=3, kind="overheat", at_s=1.0)]
        )
    ],
    indirect=True,
)
def test_an_overheating_esc_rises_toward_its_steady_temperature(
    station: tuple[Simulation, Any],
) -> None:
    simulation, connection = station
    wait_until(lambda: simulation.clock.now_s() > 1.5, 5.0, "the fault on")
    first = _motors(_latest(connection, ESC_GROUPS), "temperature")
    one_second_later = simulation.clock.now_s() + 1.0
    wait_until(lambda: simulation.clock.now_s() > one_second_later, 5.0, "a second")
    last = _motors(_latest(connection, ESC_GROUPS), "temperature")
    others = [value for index, value in enumerate(last) if index != 2]
    assert others == [20] * 7
    assert last[2] > first[2] > 20
    # 6 kW through 0.015 K/W: 110 °C at steady state (rounded to the degree after 5.2 time
    # constants of 2 s), and never above.
    wait_until(
        lambda: _motors(_latest(connection, ESC_GROUPS), "temperature")[2] == 110, 20.0, "110 °C"
    )
    assert _motors(_latest(connection, ESC_GROUPS), "temperature")[2] == 110


def _fly(connection: Any, altitude_m: float) -> None:
    """GUIDED, arm, take off to ``altitude_m`` (retrying the arm while the EKF settles)."""
    mode = COPTER_MODE_NUMBERS["GUIDED"]
    connection.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
        0, 0, 0, 0, 0,
    )  # fmt: skip
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        connection.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = connection.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        if ack is not None and ack.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                break
            time.sleep(0.5)  # the EKF not ready yet: ArduPilot's pre-arm refusal
    else:
        pytest.fail("the autopilot never armed")
    connection.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, altitude_m
    )


@pytest.mark.parametrize(
    "station", [EscSettings(faults=[MotorFault(motor=8, kind="stuck", at_s=0.0)])], indirect=True
)
def test_hovering_on_seven_rotors_with_motor_8_stuck(station: tuple[Simulation, Any]) -> None:
    simulation, connection = station
    _fly(connection, 5.0)
    wait_until(
        lambda: (
            simulation.truth().position_m[2] > 4.7
            and abs(simulation.truth().velocity_m_s[2]) < 0.02
        ),
        20.0,
        "hovering at 5 m",
    )
    rpm = _motors(_latest(connection, ESC_GROUPS), "rpm")
    current = _motors(_latest(connection, ESC_GROUPS), "current")
    assert rpm[7] == 0 and current[7] == 0
    # Seven rotors carry the weight: each at 1500 · √(8/7) rpm (thrust goes with rpm²).
    hover_rpm = 1500.0 * math.sqrt(8.0 / 7.0)
    assert all(abs(value - hover_rpm) < 0.01 * hover_rpm for value in rpm[:7]), rpm
    # 175 kW of hover less 300 W of electronics over seven ESCs at about 390 V: 64 A each.
    assert all(6000 <= value <= 6800 for value in current[:7]), current
