"""The FCS bridge core over a fake link, and the ENU <-> NED conversion."""

from __future__ import annotations

import math
import threading

import pytest
from hypothesis import given
from hypothesis import strategies as st

from schemas.vehicle import FlightSetpoint
from services.bridges import frames
from services.bridges.fcs_bridge import COPTER_MODES, FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import (
    COMMAND_LAND,
    CommandAck,
    Event,
    Heartbeat,
    LandedState,
    LocalPosition,
)
from tests.conftest import wait_until

finite = st.floats(-1e4, 1e4, allow_nan=False)


@given(st.tuples(finite, finite, finite), st.tuples(finite, finite, finite))
def test_enu_ned_round_trip(
    vector: tuple[float, float, float], origin: tuple[float, float, float]
) -> None:
    back = frames.ned_to_enu(frames.enu_to_ned(vector, origin), origin)
    assert back == pytest.approx(vector, abs=1e-6)


def test_enu_to_ned_axes() -> None:
    # East 1, north 2, up 3 -> north 2, east 1, down -3.
    assert frames.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)  # facing north
    assert frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(0.3)) == pytest.approx(0.3)


class FakeLink:
    """Records what the bridge sends; events are fed with ``bridge.handle``."""

    def __init__(self) -> None:
        self.parse_failures = 0
        self.send_failures = 0
        self.commands: list[tuple[int, tuple[float, ...]]] = []
        self.targets: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = []
        self.heartbeats = 0

    def receive(self, timeout_s: float) -> Event | None:
        return None

    def send_heartbeat(self) -> bool:
        self.heartbeats += 1
        return True

    def send_command(self, command: int, parameters: tuple[float, ...], confirmation: int) -> bool:
        self.commands.append((command, parameters))
        return True

    def send_position_target(self, time_boot_ms, position_ned_m, velocity_ned_m_s, yaw_ned_rad):  # type: ignore[no-untyped-def]
        self.targets.append((position_ned_m, velocity_ned_m_s))
        return True


def _heartbeat(mode: str, is_armed: bool = True) -> Heartbeat:
    return Heartbeat(1, 1, 2, 3, is_armed, COPTER_MODES[mode])


def _commanding_bridge() -> tuple[FcsBridge, FakeLink]:
    """A bridge that has put the autopilot in GUIDED and is airborne (events fed by hand)."""
    link = FakeLink()
    bridge = FcsBridge(link, FcsBridgeSettings(command_timeout_s=0.05, command_attempts=2))
    bridge.handle(_heartbeat("STABILIZE", is_armed=False), 0.0)
    result: list[bool] = []
    worker = threading.Thread(target=lambda: result.append(bridge.set_mode("GUIDED", 2.0)))
    worker.start()
    # The autopilot's side: acknowledge the mode command, then report the mode.
    wait_until(lambda: link.commands, 2.0, "the mode command")
    bridge.handle(CommandAck(link.commands[-1][0], "ACCEPTED"), 0.0)
    bridge.handle(_heartbeat("GUIDED"), 0.0)
    worker.join(timeout=3.0)
    assert result == [True]
    bridge.handle(LandedState("in_air"), 0.0)
    bridge.handle(LocalPosition((20.0, 10.0, -5.0), (0.0, 0.0, 0.0)), 0.0)
    return bridge, link


def test_telemetry_is_converted_to_world_enu() -> None:
    bridge, _ = _commanding_bridge()
    state = bridge.flight_state(0.1)
    assert state.position_m == (10.0, 20.0, 5.0)
    assert state.flight_mode == "GUIDED"
    assert state.landed_state == "in_air"
    assert state.is_connected


def test_setpoints_stream_in_ned_and_stop_being_fresh() -> None:
    bridge, link = _commanding_bridge()
    assert bridge.set_setpoint(
        FlightSetpoint(stamp_s=1.0, position_m=(1.0, 2.0, 3.0), velocity_m_s=(0.5, 0.0, 0.0)), 1.0
    )
    bridge.tick(1.0)
    assert link.targets[-1] == ((2.0, 1.0, -3.0), (0.0, 0.5, -0.0))
    # Stale: hold where the vehicle is (world (10, 20, 5) -> NED (20, 10, -5)), zero velocity.
    bridge.tick(2.0)
    assert link.targets[-1] == ((20.0, 10.0, -5.0), (0.0, 0.0, -0.0))
    assert bridge.counters["hold_setpoints_out"] == 1
    # Still nothing after the hover time: LAND.
    bridge.tick(12.0)
    assert link.commands[-1][0] == COMMAND_LAND
    assert "setpoint timeout" in bridge.last_command_result


def test_pilot_mode_change_is_a_manual_takeover() -> None:
    bridge, link = _commanding_bridge()
    bridge.handle(_heartbeat("LOITER"), 1.0)
    state = bridge.flight_state(1.0)
    assert state.is_manual_takeover
    assert "LOITER" in state.last_command_result
    # No more setpoints are taken or streamed, and commands are refused.
    assert not bridge.set_setpoint(FlightSetpoint(stamp_s=1.1, position_m=(0.0, 0.0, 5.0)), 1.1)
    sent = len(link.targets)
    bridge.tick(1.2)
    assert len(link.targets) == sent
    assert not bridge.takeoff(5.0)
    assert "manual takeover" in bridge.last_command_result


def test_autopilot_failsafe_mode_stops_commanding_without_takeover() -> None:
    bridge, _ = _commanding_bridge()
    bridge.handle(_heartbeat("RTL"), 1.0)
    assert not bridge.is_manual_takeover
    assert "RTL" in bridge.last_command_result
    assert not bridge.set_setpoint(FlightSetpoint(stamp_s=1.1, position_m=(0.0, 0.0, 5.0)), 1.1)


def test_command_without_ack_is_retried_then_times_out() -> None:
    bridge, link = _commanding_bridge()
    sent_before = len(link.commands)
    assert bridge.command(COMMAND_LAND, (), "land") == "TIMEOUT"
    assert len(link.commands) - sent_before == 2
    assert bridge.counters["command_retries"] == 1
    assert "no COMMAND_ACK" in bridge.last_command_result


def test_heartbeat_and_telemetry_request_from_tick() -> None:
    link = FakeLink()
    bridge = FcsBridge(link, FcsBridgeSettings())
    bridge.tick(0.0)
    assert link.heartbeats == 1
    assert not link.commands  # nothing requested before the autopilot is heard
    bridge.handle(_heartbeat("STABILIZE", is_armed=False), 0.1)
    bridge.tick(0.2)
    assert link.heartbeats == 1  # 1 Hz
    assert len(link.commands) == 8  # one SET_MESSAGE_INTERVAL per telemetry message
    bridge.tick(1.1)
    assert link.heartbeats == 2
