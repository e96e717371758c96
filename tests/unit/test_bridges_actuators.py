"""The FCS bridge's motor verdicts from ESC telemetry (``services/bridges/actuator_health.py``)
and the bridge asking for that telemetry: exact verdicts at exact times."""

from __future__ import annotations

import pytest

from landlib.mavlink_dialect import COPTER_MODE_NUMBERS, mavlink
from services.bridges.actuator_health import ActuatorHealthSettings, ActuatorMonitor
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import EscTelemetry, Heartbeat
from tests.unit.test_bridges_fcs import FakeLink

SETTINGS = ActuatorHealthSettings()


def _group(
    first_motor: int, rpm: tuple[float, ...], temperature_c: tuple[float, ...] = (40.0,) * 4
) -> EscTelemetry:
    return EscTelemetry(
        first_motor=first_motor,
        temperature_c=temperature_c,
        voltage_v=(390.0,) * 4,
        current_a=tuple(0.04 * value for value in rpm),
        consumed_mah=(0.0,) * 4,
        rpm=rpm,
        count=(1,) * 4,
    )


def _hover(monitor: ActuatorMonitor, now_s: float, rpm_8: float = 1500.0, hot_3: float = 40.0):
    monitor.on_telemetry(_group(1, (1500.0,) * 4, (40.0, 40.0, hot_3, 40.0)), now_s)
    monitor.on_telemetry(_group(5, (1500.0, 1500.0, 1500.0, rpm_8)), now_s)


def _verdicts(monitor: ActuatorMonitor, now_s: float, is_armed: bool = True) -> list[str]:
    return [motor.verdict for motor in monitor.health(now_s, is_armed).motors]


def test_eight_healthy_motors_by_name_with_their_values() -> None:
    monitor = ActuatorMonitor(SETTINGS, 8)
    _hover(monitor, 10.0)
    health = monitor.health(10.25, is_armed=True)
    assert [motor.name for motor in health.motors] == [f"motor_{n}" for n in range(1, 9)]
    assert health.faulty == []
    third = health.motors[2]
    assert (third.rpm, third.current_a, third.voltage_v, third.temperature_c) == (
        1500.0,
        60.0,
        390.0,
        40.0,
    )
    assert third.age_s == pytest.approx(0.25)


def test_padding_past_the_vehicles_motors_is_ignored() -> None:
    monitor = ActuatorMonitor(SETTINGS, 6)
    _hover(monitor, 1.0, rpm_8=0.0)  # motors 7 and 8 do not exist: ArduPilot pads with zeros
    assert _verdicts(monitor, 1.0) == ["ok"] * 6


def test_over_temperature_armed_or_not_at_the_limit() -> None:
    monitor = ActuatorMonitor(SETTINGS, 8)
    _hover(monitor, 1.0, hot_3=99.0)
    assert monitor.health(1.0, is_armed=False).faulty == []
    _hover(monitor, 1.1, hot_3=100.0)
    health = monitor.health(1.1, is_armed=False)
    assert health.faulty == ["motor_3"]
    assert health.motors[2].verdict == "over_temperature"
    assert health.motors[2].reason == "ESC at 100 °C (limit 100 °C)"


def test_a_motor_below_its_share_of_the_others_is_stopped() -> None:
    monitor = ActuatorMonitor(SETTINGS, 8)
    _hover(monitor, 1.0, rpm_8=451.0)  # 0.3 of 1500 = 450
    assert _verdicts(monitor, 1.0) == ["ok"] * 8
    _hover(monitor, 1.1, rpm_8=449.0)
    health = monitor.health(1.1, is_armed=True)
    assert health.faulty == ["motor_8"]
    assert health.motors[7].reason == "449 rpm while the others turn at 1500"
    # Disarmed, or the others below running_rpm (spinning up), nothing is stopped.
    assert _verdicts(monitor, 1.1, is_armed=False) == ["ok"] * 8
    monitor.on_telemetry(_group(1, (299.0,) * 4), 1.2)
    monitor.on_telemetry(_group(5, (299.0, 299.0, 299.0, 0.0)), 1.2)
    assert _verdicts(monitor, 1.2) == ["ok"] * 8


def test_silent_escs_while_armed_are_stale_or_missing_after_the_timeout() -> None:
    monitor = ActuatorMonitor(SETTINGS, 8)
    # Never heard: a fault only once armed for esc_timeout_s (1 s).
    assert _verdicts(monitor, 0.0, is_armed=False) == ["ok"] * 8
    assert _verdicts(monitor, 5.0) == ["ok"] * 8  # armed at 5.0
    assert _verdicts(monitor, 5.99) == ["ok"] * 8
    health = monitor.health(6.0, is_armed=True)
    assert health.faulty == [f"motor_{n}" for n in range(1, 9)]
    assert health.motors[0].verdict == "missing"
    assert health.motors[0].reason == "no ESC telemetry 1.0 s after arming"
    # Heard, then motors 5..8 fall silent: stale at exactly 1 s.
    _hover(monitor, 6.0)
    monitor.on_telemetry(_group(1, (1500.0,) * 4), 6.5)
    assert _verdicts(monitor, 6.99) == ["ok"] * 8
    assert _verdicts(monitor, 7.0) == ["ok"] * 4 + ["stale"] * 4
    assert monitor.health(7.0, True).motors[4].reason == "ESC telemetry 1.00 s old (timeout 1.0 s)"
    # Disarmed, silence is no fault.
    assert _verdicts(monitor, 9.0, is_armed=False) == ["ok"] * 8


def test_not_required_a_motor_never_heard_is_no_fault() -> None:
    monitor = ActuatorMonitor(ActuatorHealthSettings(is_required=False), 8)
    monitor.health(0.0, is_armed=True)
    assert _verdicts(monitor, 10.0) == ["ok"] * 8


def test_bad_motor_count_is_refused() -> None:
    with pytest.raises(ValueError, match="motor_count must be 1..12"):
        ActuatorMonitor(SETTINGS, 13)


def test_the_bridge_asks_for_esc_telemetry_and_reports_by_the_armed_flag() -> None:
    link = FakeLink()
    monitor = ActuatorMonitor(SETTINGS, 8)
    bridge = FcsBridge(link, FcsBridgeSettings(), actuators=monitor)
    bridge.handle(Heartbeat(1, 1, 2, 3, True, COPTER_MODE_NUMBERS["GUIDED"]), 0.0)
    bridge.tick(0.1)
    requested = [int(parameters[0]) for _, parameters in link.commands]
    assert mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4 in requested
    assert len(requested) == 9  # the eight telemetry messages and ESC telemetry
    bridge.handle(_group(1, (1500.0,) * 4), 0.2)
    bridge.handle(_group(5, (1500.0, 1500.0, 1500.0, 0.0)), 0.2)
    health = bridge.actuator_health(0.3)
    assert health is not None and health.is_armed and health.faulty == ["motor_8"]
    assert FcsBridge(FakeLink(), FcsBridgeSettings()).actuator_health(0.0) is None
