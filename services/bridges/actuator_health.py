"""The flight module's actuators from their ESC telemetry: one verdict per motor (pure).

The FCS bridge feeds every ESC_TELEMETRY group (``on_telemetry``) and asks for the record at
its publishing rate (``health``, with the flight controller's armed flag). Each motor keeps
its last values and when they came (the bridge's clock); its verdict, in this order:

- ``over_temperature``: its ESC reports ``max_temperature_c`` or more (armed or not: an ESC
  that cooks standing is as faulty);
- ``missing`` / ``stale`` (armed only, and only with ``is_required``): never heard since
  ``esc_timeout_s`` after arming, or its latest telemetry ``esc_timeout_s`` old — a silent
  ESC is a fault in itself, since nothing else would tell a stopped motor apart;
- ``stopped`` (armed only): it turns below ``stopped_fraction`` of the median of the other
  motors while they turn at ``running_rpm`` or more (a stuck motor, or its ESC cut it).

The verdicts are raw, sample by sample; whoever acts on them (control's ``motor_fault``)
applies its own persistence.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from typing import Annotated

import msgspec

from schemas.base import Positive
from schemas.vehicle import ActuatorHealth, MotorHealth, MotorVerdict
from services.bridges.mavlink_link import EscTelemetry


class ActuatorHealthSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Limits of the motor verdicts (docs/failsafes.md, ``motor_fault``: their anchors)."""

    esc_timeout_s: Positive = 1.0
    """An ESC silent this long (s) while armed is ``stale``: ArduPilot's
    ESC_RPM_DATA_TIMEOUT_US (1 s), after which its rpm is no longer used."""
    max_temperature_c: Annotated[float, msgspec.Meta(gt=0.0, le=250.0)] = 100.0
    running_rpm: Positive = 300.0
    """The other motors' median rpm at which a motor must turn too (20 % of the hover rpm of
    the 1.5 m rotors)."""
    stopped_fraction: Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)] = 0.3
    is_required: bool = True
    """Every motor must report while armed (PX4's COM_ARM_CHK_ESCS); False: a motor never
    heard is no fault (an autopilot without ESC telemetry), one that fell silent still is."""


@dataclass
class _Motor:
    heard_s: float | None = None
    rpm: float = 0.0
    current_a: float = 0.0
    voltage_v: float = 0.0
    temperature_c: float = 0.0


class ActuatorMonitor:
    """The ``motor_count`` motors of the vehicle (``AirLimits.rotor_count``)."""

    def __init__(self, settings: ActuatorHealthSettings, motor_count: int) -> None:
        if not 1 <= motor_count <= 12:
            raise ValueError(f"motor_count must be 1..12 (ESC telemetry's), got {motor_count}")
        self.settings = settings
        self._motors = [_Motor() for _ in range(motor_count)]
        self._armed_since_s: float | None = None
        self.counters = {"esc_groups_in": 0}

    def on_telemetry(self, event: EscTelemetry, now_s: float) -> None:
        """Take one ESC_TELEMETRY group; slots past the vehicle's motors are padding."""
        self.counters["esc_groups_in"] += 1
        for offset in range(len(event.rpm)):
            index = event.first_motor - 1 + offset
            if index >= len(self._motors):
                break
            motor = self._motors[index]
            motor.heard_s = now_s
            motor.rpm = event.rpm[offset]
            motor.current_a = event.current_a[offset]
            motor.voltage_v = event.voltage_v[offset]
            motor.temperature_c = event.temperature_c[offset]

    def health(self, now_s: float, is_armed: bool) -> ActuatorHealth:
        """Every motor with its verdict at ``now_s``."""
        if not is_armed:
            self._armed_since_s = None
        elif self._armed_since_s is None:
            self._armed_since_s = now_s
        records = [self._record(index, now_s, is_armed) for index in range(len(self._motors))]
        return ActuatorHealth(
            stamp_s=max(0.0, now_s),
            is_armed=is_armed,
            motors=records,
            faulty=[record.name for record in records if record.verdict != "ok"],
        )

    def _record(self, index: int, now_s: float, is_armed: bool) -> MotorHealth:
        motor = self._motors[index]
        age_s = None if motor.heard_s is None else max(0.0, now_s - motor.heard_s)
        verdict, reason = self._verdict(index, age_s, now_s, is_armed)
        return MotorHealth(
            motor=index + 1,
            name=f"motor_{index + 1}",
            rpm=motor.rpm,
            current_a=motor.current_a,
            voltage_v=motor.voltage_v,
            temperature_c=motor.temperature_c,
            age_s=age_s,
            verdict=verdict,
            reason=reason,
        )

    def _verdict(
        self, index: int, age_s: float | None, now_s: float, is_armed: bool
    ) -> tuple[MotorVerdict, str]:
        settings, motor = self.settings, self._motors[index]
        if age_s is not None and motor.temperature_c >= settings.max_temperature_c:
            return "over_temperature", (
                f"ESC at {motor.temperature_c:.0f} °C (limit {settings.max_temperature_c:.0f} °C)"
            )
        if not is_armed or self._armed_since_s is None:
            return "ok", ""
        timeout = settings.esc_timeout_s
        if age_s is None:
            if settings.is_required and now_s - self._armed_since_s >= timeout:
                return "missing", f"no ESC telemetry {timeout} s after arming"
            return "ok", ""
        if age_s >= timeout:
            return "stale", f"ESC telemetry {age_s:.2f} s old (timeout {timeout} s)"
        others = [
            other.rpm
            for number, other in enumerate(self._motors)
            if number != index and other.heard_s is not None and now_s - other.heard_s < timeout
        ]
        if others:
            median = statistics.median(others)
            if median >= settings.running_rpm and motor.rpm < settings.stopped_fraction * median:
                return "stopped", f"{motor.rpm:.0f} rpm while the others turn at {median:.0f}"
        return "ok", ""
