"""The FCS bridge core and its command executor over a fake link."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from landlib.mavlink_dialect import COPTER_MODE_NUMBERS
from schemas.vehicle import FlightAction, FlightCommand, FlightSetpoint
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.fcs_commands import CommandReport, FlightCommandExecutor
from services.bridges.frame_alignment import AlignmentSettings, FrameAlignment
from services.bridges.mavlink_link import (
    COMMAND_ARM_DISARM,
    COMMAND_LAND,
    COMMAND_SET_MODE,
    COMMAND_TAKEOFF,
    CommandAck,
    EkfStatus,
    Event,
    GpsStatus,
    Heartbeat,
    LandedState,
    LocalPosition,
    StatusText,
    SystemStatus,
)
from tests.conftest import wait_until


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
    return Heartbeat(1, 1, 2, 3, is_armed, COPTER_MODE_NUMBERS[mode])


def _commanding_bridge(
    alignment: FrameAlignment | None = None,
) -> tuple[FcsBridge, FakeLink]:
    """A bridge that has put the autopilot in GUIDED and is airborne (events fed by hand)."""
    link = FakeLink()
    bridge = FcsBridge(
        link,
        FcsBridgeSettings(command_timeout_s=0.05, command_attempts=2),
        alignment=alignment,
    )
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
    assert bridge.last_event == "setpoint timeout: LAND"


def test_targets_move_into_the_autopilots_frame_and_a_hold_stays_where_it_says() -> None:
    bridge, link = _commanding_bridge(FrameAlignment(AlignmentSettings()))
    # The autopilot puts the vehicle at world (10, 20, 5) (its LOCAL_POSITION_NED), perception
    # at (10.5, 19.5, 5.2): the autopilot's frame is (-0.5, 0.5, -0.2) from perception's.
    bridge.observe_estimate((10.5, 19.5, 5.2), 0.05)
    assert bridge.frame_offset_m == pytest.approx((-0.5, 0.5, -0.2))
    assert bridge.set_setpoint(FlightSetpoint(stamp_s=1.0, position_m=(1.0, 2.0, 3.0)), 1.0)
    bridge.tick(1.0)
    # World (0.5, 2.5, 2.8) in NED about the origin: north 2.5, east 0.5, down -2.8.
    assert link.targets[-1][0] == pytest.approx((2.5, 0.5, -2.8))
    bridge.tick(2.0)
    assert link.targets[-1][0] == (20.0, 10.0, -5.0)


def test_pilot_mode_change_is_a_manual_takeover() -> None:
    bridge, link = _commanding_bridge()
    bridge.handle(_heartbeat("LOITER"), 1.0)
    state = bridge.flight_state(1.0)
    assert state.is_manual_takeover
    assert state.last_event == "manual takeover: pilot selected LOITER"
    # No more setpoints are taken or streamed, and commands are refused.
    assert not bridge.set_setpoint(FlightSetpoint(stamp_s=1.1, position_m=(0.0, 0.0, 5.0)), 1.1)
    sent = len(link.targets)
    bridge.tick(1.2)
    assert len(link.targets) == sent
    assert not bridge.takeoff(5.0)
    assert bridge.last_command_detail == "takeoff: refused, manual takeover (request guided)"


def test_autopilot_failsafe_mode_stops_commanding_without_takeover() -> None:
    bridge, _ = _commanding_bridge()
    bridge.handle(_heartbeat("RTL"), 1.0)
    assert not bridge.is_manual_takeover
    assert bridge.last_event == "autopilot changed mode to RTL on its own"
    assert not bridge.set_setpoint(FlightSetpoint(stamp_s=1.1, position_m=(0.0, 0.0, 5.0)), 1.1)


def test_command_without_ack_is_retried_then_times_out() -> None:
    bridge, link = _commanding_bridge()
    sent_before = len(link.commands)
    assert bridge.command(COMMAND_LAND, (), "land") == "TIMEOUT"
    assert len(link.commands) - sent_before == 2
    assert bridge.counters["command_retries"] == 1
    assert bridge.last_command_detail == "land: no COMMAND_ACK after 2 tries"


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


# --- the command executor ------------------------------------------------------------------


class ScriptedAutopilot:
    """The autopilot's side of the executor tests: answers COMMAND_LONG as ArduPilot does,
    refusing to arm until ``can_arm``; with ``is_arm_answer_held`` an arm waits for
    ``answer_arm``."""

    def __init__(self) -> None:
        self.bridge: FcsBridge | None = None
        self.can_arm = False
        self.is_armed = False
        self.mode = "STABILIZE"
        self.shows_requested_mode = True
        self.answers_disarm = True
        self.is_arm_answer_held = False
        self.arm_waiting = False

    def _tell(self, *events: Event) -> None:
        assert self.bridge is not None
        for event in events:
            self.bridge.handle(event, time.monotonic())

    def heartbeat(self) -> None:
        self._tell(_heartbeat(self.mode, self.is_armed))

    def on_command(self, command: int, parameters: tuple[float, ...]) -> None:
        if command == COMMAND_ARM_DISARM and parameters[0] > 0.5:
            if self.is_arm_answer_held:
                self.arm_waiting = True
            else:
                self.answer_arm()
        elif command == COMMAND_ARM_DISARM:
            if self.answers_disarm:
                self.is_armed = False
                self._tell(CommandAck(command, "ACCEPTED"))
                self.heartbeat()
        elif command == COMMAND_SET_MODE:
            self._tell(CommandAck(command, "ACCEPTED"))
            if self.shows_requested_mode:
                self.mode = next(k for k, v in COPTER_MODE_NUMBERS.items() if v == parameters[1])
            self.heartbeat()
        elif command in (COMMAND_LAND, COMMAND_TAKEOFF):
            self._tell(CommandAck(command, "ACCEPTED"))

    def answer_arm(self) -> None:
        self.arm_waiting = False
        if self.can_arm:
            self.is_armed = True
            self._tell(CommandAck(COMMAND_ARM_DISARM, "ACCEPTED"))
            self.heartbeat()
        else:
            self._tell(
                StatusText(3, "PreArm: EKF3 waiting for GPS config data"),
                CommandAck(COMMAND_ARM_DISARM, "FAILED"),
            )


class AnsweringLink(FakeLink):
    def __init__(self, autopilot: ScriptedAutopilot) -> None:
        super().__init__()
        self.autopilot = autopilot

    def send_command(self, command: int, parameters: tuple[float, ...], confirmation: int) -> bool:
        super().send_command(command, parameters, confirmation)
        self.autopilot.on_command(command, parameters)
        return True

    def count(self, command: int, first_parameter: float | None = None) -> int:
        return sum(
            1
            for sent, parameters in self.commands
            if sent == command and (first_parameter is None or parameters[0] == first_parameter)
        )


@pytest.fixture
def executor_setup() -> Iterator[tuple[FlightCommandExecutor, ScriptedAutopilot, AnsweringLink]]:
    autopilot = ScriptedAutopilot()
    link = AnsweringLink(autopilot)
    bridge = FcsBridge(link, FcsBridgeSettings(command_timeout_s=0.2, command_attempts=2))
    autopilot.bridge = bridge
    now = time.monotonic()
    # Connected, and ready to arm as far as the telemetry says: the arm itself is refused.
    for event in (
        EkfStatus(True),
        GpsStatus(3, 12),
        SystemStatus(24.0, 0.9, True),
        _heartbeat("STABILIZE", is_armed=False),
    ):
        bridge.handle(event, now)
    executor = FlightCommandExecutor(bridge, time.monotonic)
    executor.start()
    try:
        yield executor, autopilot, link
    finally:
        executor.close()
        bridge.close()


def _flight_command(
    action: FlightAction, command_id: int, budget_s: float, altitude_m: float = 0.0
) -> FlightCommand:
    now = time.monotonic()
    return FlightCommand(
        stamp_s=now,
        action=action,
        command_id=command_id,
        deadline_s=now + budget_s,
        altitude_m=altitude_m,
    )


def _ends(executor: FlightCommandExecutor, command_id: int, result: str) -> CommandReport:
    wait_until(
        lambda: executor.report(command_id).result not in ("queued", "running"),
        5.0,
        f"command #{command_id} to end",
    )
    report = executor.report(command_id)
    assert report.result == result, report
    return report


def test_hold_cancels_a_refused_arm_and_a_ready_autopilot_is_never_armed(
    executor_setup: tuple[FlightCommandExecutor, ScriptedAutopilot, AnsweringLink],
) -> None:
    executor, autopilot, link = executor_setup
    executor.submit(_flight_command("arm", 1, 5.0), time.monotonic())
    wait_until(lambda: link.count(COMMAND_ARM_DISARM, 1.0) >= 2, 3.0, "arm retried while refused")
    executor.submit(_flight_command("hold", 2, 5.0), time.monotonic())  # control gave up
    arms_sent = link.count(COMMAND_ARM_DISARM, 1.0)
    report = _ends(executor, 1, "cancelled")
    assert report.reason.startswith("arm #1: cancelled by hold #2")
    assert _ends(executor, 2, "succeeded").reason == "hold: nothing to hold, not commanding"
    autopilot.can_arm = True  # the EKF is ready now: one more arm attempt would arm it
    executor.submit(_flight_command("release", 3, 5.0), time.monotonic())
    _ends(executor, 3, "succeeded")  # the worker is past everything that came before
    assert link.count(COMMAND_ARM_DISARM, 1.0) == arms_sent
    assert not autopilot.is_armed
    assert executor.report() == CommandReport(3, "release", "succeeded", "released")


def test_an_arm_past_its_deadline_stops_and_is_reported_expired(
    executor_setup: tuple[FlightCommandExecutor, ScriptedAutopilot, AnsweringLink],
) -> None:
    executor, autopilot, link = executor_setup
    executor.submit(_flight_command("arm", 1, 0.6), time.monotonic())
    report = _ends(executor, 1, "expired")
    assert report.reason.startswith("arm #1: past its deadline (arm: FAILED: PreArm: EKF3")
    arms_sent = link.count(COMMAND_ARM_DISARM, 1.0)
    autopilot.can_arm = True
    executor.submit(_flight_command("release", 2, 5.0), time.monotonic())
    _ends(executor, 2, "succeeded")
    assert link.count(COMMAND_ARM_DISARM, 1.0) == arms_sent
    assert not autopilot.is_armed


def test_an_arm_accepted_after_it_was_cancelled_is_undone(
    executor_setup: tuple[FlightCommandExecutor, ScriptedAutopilot, AnsweringLink],
) -> None:
    executor, autopilot, link = executor_setup
    autopilot.can_arm = True
    autopilot.is_arm_answer_held = True  # the arm is on its way when control gives up
    executor.submit(_flight_command("arm", 1, 5.0), time.monotonic())
    wait_until(lambda: autopilot.arm_waiting, 2.0, "the arm command")
    executor.submit(_flight_command("land", 2, 5.0), time.monotonic())
    autopilot.answer_arm()  # ... and is accepted after all
    _ends(executor, 1, "cancelled")
    wait_until(lambda: not autopilot.is_armed, 2.0, "the late arm undone")
    assert link.count(COMMAND_ARM_DISARM, 0.0) == 1
    assert "arm: accepted after it was given up; disarm ACCEPTED" in executor.report(1).reason
    _ends(executor, 2, "succeeded")


def test_land_goes_first_and_cancels_what_leads_into_flight(
    executor_setup: tuple[FlightCommandExecutor, ScriptedAutopilot, AnsweringLink],
) -> None:
    executor, autopilot, link = executor_setup
    autopilot.shows_requested_mode = False  # GUIDED accepted but not (yet) in the heartbeat
    executor.submit(_flight_command("guided", 1, 5.0), time.monotonic())
    wait_until(lambda: link.count(COMMAND_SET_MODE) == 1, 2.0, "the mode command")
    executor.submit(_flight_command("arm", 2, 5.0), time.monotonic())
    executor.submit(_flight_command("takeoff", 3, 5.0, altitude_m=5.0), time.monotonic())
    executor.submit(_flight_command("land", 4, 5.0), time.monotonic())
    assert _ends(executor, 2, "cancelled").reason == "arm #2: cancelled by land #4"
    assert _ends(executor, 3, "cancelled").reason == "takeoff #3: cancelled by land #4"
    assert _ends(executor, 1, "cancelled").reason.startswith("guided #1: cancelled by land #4")
    assert _ends(executor, 4, "succeeded").reason == "land: ACCEPTED"
    sent = [command for command, _ in link.commands]
    assert sent == [COMMAND_SET_MODE, COMMAND_LAND]
    assert executor.counters["cancelled"] == 3


def test_a_command_past_its_deadline_in_the_queue_is_dropped_unsent(
    executor_setup: tuple[FlightCommandExecutor, ScriptedAutopilot, AnsweringLink],
) -> None:
    executor, autopilot, link = executor_setup
    autopilot.answers_disarm = False  # the disarm takes its two 0.2 s attempts
    executor.submit(_flight_command("disarm", 1, 5.0), time.monotonic())
    executor.submit(_flight_command("arm", 2, 0.1), time.monotonic())
    _ends(executor, 1, "failed")
    report = _ends(executor, 2, "expired")
    assert report.reason == "arm #2: past its deadline in the queue"
    assert link.count(COMMAND_ARM_DISARM, 1.0) == 0
    assert executor.counters == {
        "submitted": 2,
        "succeeded": 0,
        "failed": 1,
        "cancelled": 0,
        "expired": 1,
    }
