"""The simulated flight module's ESCs, motors and battery pack (pure: the autopilot sends them).

One ESC and motor per lifting rotor (``AirLimits.rotor_count``), each carrying an equal share
of the thrust the physics needs (``VehicleStateVector.rotor_thrust_n``) and of the rotors'
electric power (``power_w`` less the electronics):

- **rpm** from momentum theory at a fixed rotor: thrust goes with rpm², so
  ``rpm = hover_rpm · √(T_i / T_hover_i)``, followed through a first-order spin lag;
- **current** ``P_i / V`` at the pack's terminal voltage **V**, which sags with the total
  current over the pack's internal resistance from an open-circuit voltage linear in the
  state of charge;
- **temperature** a first-order thermal model: the motor's and ESC's losses
  (``1 - rotor_drive_efficiency`` of their power) through ``thermal_resistance_k_w`` to the
  ambient air, with ``thermal_time_constant_s``.

Faults (per motor, from config at a time, or ``inject``: the ``sim/motor_fault`` topic):
``overheat`` — a failing ESC's power stage (or its lost cooling) adds ``overheat_loss_w`` of
heat, powered or not, so its temperature climbs toward ``overheat_loss_w ·
thermal_resistance_k_w`` above the rest;
``stuck`` — the motor stops (rpm 0, no current: the ESC's stall protection cut it) and the
physics loses its share of the thrust (``Physics.rotor_authority``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import msgspec

from schemas.vehicle import MotorFaultKind
from schemas.vehicle_description import VehicleDescription

Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]


class MotorFault(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A fault of motor ``motor`` (1-based, ArduPilot's ESC numbering) from ``at_s`` on
    (simulation time, s)."""

    motor: Annotated[int, msgspec.Meta(ge=1, le=12)]
    kind: MotorFaultKind
    at_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0


class EscSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The ESCs', motors' and battery pack's figures (defaults: a 1.5 m rotor of the 800 kg
    two-seat car on a 400 V class pack) and the injected faults."""

    hover_rpm: Positive = 1500.0
    """A rotor's speed carrying its share of the weight (rpm): 118 m/s tip speed at 1.5 m."""
    spin_time_constant_s: Positive = 0.15
    thermal_resistance_k_w: Positive = 0.015
    """Motor and ESC to ambient (K/W): 2.2 kW of losses at hover warm them by 33 K."""
    thermal_time_constant_s: Positive = 60.0
    ambient_c: Annotated[float, msgspec.Meta(ge=-40.0, le=60.0)] = 20.0
    overheat_loss_w: Positive = 6000.0
    """The heat an ``overheat`` fault adds (W): 90 K more at steady state, 1.5 K/s at first."""
    pack_full_v: Positive = 403.2
    """Open-circuit voltage of the full pack (V): 96 cells in series at 4.2 V."""
    pack_empty_v: Positive = 316.8
    """... of the empty pack (96 at 3.3 V)."""
    pack_resistance_ohm: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.03
    faults: Annotated[list[MotorFault], msgspec.Meta(max_length=12)] = []


@dataclass
class EscReading:
    """One ESC's telemetry, in ESC_TELEMETRY's terms (SI here; the autopilot scales)."""

    rpm: float = 0.0
    current_a: float = 0.0
    voltage_v: float = 0.0
    temperature_c: float = 20.0
    consumed_mah: float = 0.0
    count: int = 0
    """Telemetry packets the flight controller received from this ESC (one per step)."""


class EscBank:
    """The ESCs, motors and pack of one vehicle; ``step`` with the physics, read ``escs``."""

    def __init__(self, settings: EscSettings, vehicle: VehicleDescription) -> None:
        count = vehicle.air.rotor_count
        for fault in settings.faults:
            if fault.motor > count:
                raise ValueError(f"motor fault on motor {fault.motor}: the vehicle has {count}")
        if settings.pack_empty_v >= settings.pack_full_v:
            raise ValueError("pack_empty_v must be below pack_full_v")
        self.settings = settings
        self._efficiency = vehicle.energy.rotor_drive_efficiency
        self._electronics_w = vehicle.energy.electronics_power_w
        self.escs = [EscReading(temperature_c=settings.ambient_c) for _ in range(count)]
        self.faults: dict[int, set[MotorFaultKind]] = {}
        """Motor index (0-based) -> its active faults."""
        self.pack_voltage_v = settings.pack_full_v
        self.pack_current_a = 0.0
        self.pack_consumed_mah = 0.0

    @property
    def working_fraction(self) -> float:
        """The fraction of the motors still turning."""
        stuck = sum(1 for kinds in self.faults.values() if "stuck" in kinds)
        return 1.0 - stuck / len(self.escs)

    def inject(self, motor: int, kind: MotorFaultKind) -> None:
        """Fault motor ``motor`` (1-based) from now on."""
        if not 1 <= motor <= len(self.escs):
            raise ValueError(f"no motor {motor}: the vehicle has {len(self.escs)}")
        self.faults.setdefault(motor - 1, set()).add(kind)

    def step(
        self,
        now_s: float,
        dt_s: float,
        thrust_n: float,
        power_w: float,
        weight_n: float,
        battery_fraction: float,
    ) -> None:
        """Advance ``dt_s`` s: the rotors deliver ``thrust_n`` in total, the battery pays
        ``power_w`` (rotors and electronics); ``weight_n`` is what hover carries."""
        settings = self.settings
        for fault in settings.faults:
            if now_s >= fault.at_s and fault.kind not in self.faults.get(fault.motor - 1, ()):
                self.inject(fault.motor, fault.kind)
        count = len(self.escs)
        working = [index for index in range(count) if "stuck" not in self.faults.get(index, ())]
        rotor_power_w = max(0.0, power_w - self._electronics_w) if thrust_n > 0.0 else 0.0
        thrust_each = thrust_n / len(working) if working else 0.0
        power_each = rotor_power_w / len(working) if working else 0.0
        self.pack_current_a = max(0.0, power_w) / max(self.pack_voltage_v, 1.0)
        self.pack_consumed_mah += self.pack_current_a * dt_s / 3.6
        open_circuit = settings.pack_empty_v + (settings.pack_full_v - settings.pack_empty_v) * (
            min(1.0, max(0.0, battery_fraction))
        )
        self.pack_voltage_v = open_circuit - self.pack_current_a * settings.pack_resistance_ohm
        spin = 1.0 - math.exp(-dt_s / settings.spin_time_constant_s)
        heat = 1.0 - math.exp(-dt_s / settings.thermal_time_constant_s)
        hover_each = weight_n / count
        for index, esc in enumerate(self.escs):
            faults = self.faults.get(index, ())
            is_turning = index in working
            if is_turning:
                target_rpm = settings.hover_rpm * math.sqrt(thrust_each / hover_each)
                esc.rpm += (target_rpm - esc.rpm) * spin
            else:
                esc.rpm = 0.0
            esc.current_a = power_each / self.pack_voltage_v if is_turning else 0.0
            esc.voltage_v = self.pack_voltage_v
            esc.consumed_mah += esc.current_a * dt_s / 3.6
            esc.count += 1
            loss_w = (power_each if is_turning else 0.0) * (1.0 - self._efficiency)
            if "overheat" in faults:
                loss_w += settings.overheat_loss_w
            steady_c = settings.ambient_c + loss_w * settings.thermal_resistance_k_w
            esc.temperature_c += (steady_c - esc.temperature_c) * heat
