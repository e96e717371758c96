"""The simulated vehicle's physics: one state, two modes (drive on wheels, fly on rotors).

Ground: a kinematic bicycle (rear-axle reference) whose speed follows the commanded speed
through a first-order motor lag, and whose steering angle follows the command through a
first-order servo lag with a rate limit; speed, steering, acceleration and braking are
limited; energy is rolling resistance plus the kinetic energy put in, over the drivetrain
efficiency (no regeneration). Air: a multirotor point mass driven by a commanded
acceleration (the autopilot's controller output), limited by tilt and thrust-to-weight,
with quadratic drag, speed limits, and electric power that scales with thrust as
``hover_power_w * (thrust / weight) ** 1.5`` (momentum theory).

The world grid decides where the vehicle may be: entering an obstacle cell, leaving the
world, driving into ``no_drive`` ground, or touching down outside drivable ground is a
collision event — the vehicle stops at its last good position and the event is kept and
counted, never passed through. Entering ``no_fly`` airspace is a geofence event.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import numpy as np

from landlib.frames import wrap_angle
from landlib.world import Grid
from schemas.base import Positive

GRAVITY_M_S2 = 9.80665


class VehicleParameters(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Model parameters, SI units; defaults describe a two-seat flying car of 800 kg."""

    mass_kg: Positive = 800.0
    wheelbase_m: Positive = 2.6
    wheel_radius_m: Positive = 0.3
    gear_ratio: Positive = 8.0
    max_speed_m_s: Positive = 15.0
    max_reverse_speed_m_s: Positive = 3.0
    max_acceleration_m_s2: float = 3.0
    max_braking_m_s2: float = 6.0
    motor_time_constant_s: Positive = 0.4
    max_steering_rad: Positive = 0.6
    max_steering_rate_rad_s: Positive = 0.8
    steering_time_constant_s: Positive = 0.15
    rolling_resistance: Positive = 0.015
    drivetrain_efficiency: Positive = 0.85
    motor_torque_constant_nm_a: Positive = 0.8
    max_tilt_rad: Positive = 0.45
    thrust_to_weight: Positive = 1.8
    max_horizontal_speed_m_s: Positive = 12.0
    max_climb_rate_m_s: Positive = 3.0
    max_descent_rate_m_s: Positive = 2.0
    drag_coefficient_per_m: Positive = 0.004
    """Quadratic drag as acceleration per (speed²): a = -k·|v|·v (1/m)."""
    hover_power_w: Positive = 45_000.0
    battery_capacity_j: Positive = 1.8e8
    """50 kWh."""
    ground_power_w: Positive = 300.0
    """Electronics and cooling, drawn in both modes (W)."""


@dataclass
class VehicleStateVector:
    """The mutable physics state, world ENU; speeds in m/s, angles in rad."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0
    steering_angle_rad: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    is_airborne: bool = False
    energy_used_j: float = 0.0
    motor_current_a: float = 0.0
    collision_count: int = 0
    geofence_breach_count: int = 0
    events: list[str] = field(default_factory=list)


class Physics:
    """Steps the state; ``step_ground`` while on the wheels, ``step_air`` while flying."""

    def __init__(
        self,
        parameters: VehicleParameters,
        grid: Grid,
        start_m: tuple[float, float],
        yaw_rad: float,
    ) -> None:
        self.parameters = parameters
        self.grid = grid
        cell = grid.cell_of((start_m[0], start_m[1], 0.0))
        if not grid.contains(cell) or not grid.drivable[cell[0], cell[1]]:
            raise ValueError(f"start position {start_m} is not on drivable ground of the world")
        self.state = VehicleStateVector(
            position_m=np.array([start_m[0], start_m[1], 0.0]),
            velocity_m_s=np.zeros(3),
            yaw_rad=yaw_rad,
        )

    @property
    def battery_fraction(self) -> float:
        """Remaining battery energy as a fraction of capacity."""
        used = self.state.energy_used_j / self.parameters.battery_capacity_j
        return min(1.0, max(0.0, 1.0 - used))

    def _report(self, event: str, is_collision: bool = True) -> None:
        state = self.state
        if is_collision:
            state.collision_count += 1
        else:
            state.geofence_breach_count += 1
        state.events.append(event)
        del state.events[:-50]  # keep the latest; counts hold the history

    def _cell(self, position_m: np.ndarray) -> tuple[int, int, int]:
        return self.grid.cell_of((float(position_m[0]), float(position_m[1]), float(position_m[2])))

    def is_drivable_at(self, position_m: np.ndarray) -> bool:
        """True when ``position_m`` lies over drivable ground (a place to drive, take off, land)."""
        i, j, _ = self._cell(position_m)
        return self.grid.contains((i, j, 0)) and bool(self.grid.drivable[i, j])

    def _check_move(self, new_position_m: np.ndarray, on_ground: bool) -> str:
        """The collision event the move into ``new_position_m`` causes, or ""."""
        cell = self._cell(new_position_m)
        if not self.grid.contains((cell[0], cell[1], max(0, cell[2]))) or new_position_m[2] < -0.01:
            return "left_world"
        k = max(0, cell[2])
        if self.grid.occupied[cell[0], cell[1], k]:
            return f"collision_obstacle_at_{cell[0]}_{cell[1]}_{k}"
        if on_ground and not self.grid.drivable[cell[0], cell[1]]:
            return f"collision_no_drive_at_{cell[0]}_{cell[1]}"
        return ""

    def step_ground(
        self,
        dt_s: float,
        target_speed_m_s: float,
        steering_target_rad: float,
        brake_fraction: float,
        is_drive_enabled: bool,
    ) -> None:
        """Advance ``dt_s`` seconds on the wheels under a VCU command."""
        p, s = self.parameters, self.state
        desired = target_speed_m_s if is_drive_enabled else 0.0
        desired = min(p.max_speed_m_s, max(-p.max_reverse_speed_m_s, desired))
        acceleration = (desired - s.speed_m_s) / p.motor_time_constant_s
        acceleration = min(p.max_acceleration_m_s2, max(-p.max_acceleration_m_s2, acceleration))
        if brake_fraction > 0.0 or not is_drive_enabled:
            # Brakes (and a disabled drive, which holds the parking brake) add deceleration.
            braking = p.max_braking_m_s2 * max(brake_fraction, 0.0 if is_drive_enabled else 1.0)
            acceleration -= math.copysign(braking, s.speed_m_s) if s.speed_m_s else 0.0
        new_speed = s.speed_m_s + acceleration * dt_s
        if s.speed_m_s != 0.0 and new_speed * s.speed_m_s < 0.0 and desired * s.speed_m_s <= 0.0:
            new_speed = 0.0  # braking stops the car, it does not reverse it
        target = min(p.max_steering_rad, max(-p.max_steering_rad, steering_target_rad))
        rate = (target - s.steering_angle_rad) / p.steering_time_constant_s
        rate = min(p.max_steering_rate_rad_s, max(-p.max_steering_rate_rad_s, rate))
        s.steering_angle_rad += rate * dt_s
        s.yaw_rate_rad_s = new_speed * math.tan(s.steering_angle_rad) / p.wheelbase_m
        yaw = s.yaw_rad + s.yaw_rate_rad_s * dt_s
        velocity = np.array([new_speed * math.cos(yaw), new_speed * math.sin(yaw), 0.0])
        new_position = s.position_m + velocity * dt_s
        traction_n = p.mass_kg * (max(0.0, acceleration) + GRAVITY_M_S2 * p.rolling_resistance)
        power_w = traction_n * abs(new_speed) / p.drivetrain_efficiency if new_speed else 0.0
        wheel_torque = traction_n * p.wheel_radius_m * (1.0 if new_speed >= 0.0 else -1.0)
        is_moving = abs(new_speed) > 1e-3
        s.motor_current_a = (
            wheel_torque / p.gear_ratio / p.motor_torque_constant_nm_a if is_moving else 0.0
        )
        s.energy_used_j += (power_w + p.ground_power_w) * dt_s
        event = self._check_move(new_position, on_ground=True)
        if event:
            self._report(event)
            s.speed_m_s = 0.0
            s.velocity_m_s = np.zeros(3)
            s.yaw_rate_rad_s = 0.0
            return
        s.speed_m_s = new_speed
        s.yaw_rad = wrap_angle(yaw)
        s.velocity_m_s = velocity
        s.position_m = new_position
        s.roll_rad = s.pitch_rad = 0.0

    def step_air(self, dt_s: float, acceleration_m_s2: np.ndarray, yaw_rate_rad_s: float) -> None:
        """Advance ``dt_s`` seconds flying under a commanded net acceleration (world ENU)."""
        p, s = self.parameters, self.state
        horizontal = np.array(acceleration_m_s2[:2], dtype=float)
        limit = GRAVITY_M_S2 * math.tan(p.max_tilt_rad)
        norm = float(np.linalg.norm(horizontal))
        if norm > limit:
            horizontal *= limit / norm
        vertical = min(
            (p.thrust_to_weight - 1.0) * GRAVITY_M_S2,
            max(-0.8 * GRAVITY_M_S2, float(acceleration_m_s2[2])),
        )
        drag = -p.drag_coefficient_per_m * float(np.linalg.norm(s.velocity_m_s)) * s.velocity_m_s
        commanded = np.array([horizontal[0], horizontal[1], vertical])
        velocity = s.velocity_m_s + (commanded + drag) * dt_s
        speed_h = float(np.linalg.norm(velocity[:2]))
        if speed_h > p.max_horizontal_speed_m_s:
            velocity[:2] *= p.max_horizontal_speed_m_s / speed_h
        velocity[2] = min(p.max_climb_rate_m_s, max(-p.max_descent_rate_m_s, velocity[2]))
        # Thrust balances gravity, drag and the commanded acceleration.
        thrust = p.mass_kg * (commanded - drag + np.array([0.0, 0.0, GRAVITY_M_S2]))
        thrust_ratio = float(np.linalg.norm(thrust)) / (p.mass_kg * GRAVITY_M_S2)
        power_w = p.hover_power_w * thrust_ratio**1.5 + p.ground_power_w
        s.energy_used_j += power_w * dt_s
        s.yaw_rate_rad_s = yaw_rate_rad_s
        s.yaw_rad = wrap_angle(s.yaw_rad + yaw_rate_rad_s * dt_s)
        # Small-angle attitude from the horizontal acceleration in the body frame.
        forward = horizontal[0] * math.cos(s.yaw_rad) + horizontal[1] * math.sin(s.yaw_rad)
        left = -horizontal[0] * math.sin(s.yaw_rad) + horizontal[1] * math.cos(s.yaw_rad)
        s.pitch_rad = -math.atan2(forward, GRAVITY_M_S2)
        s.roll_rad = math.atan2(-left, GRAVITY_M_S2)
        s.speed_m_s = 0.0
        s.motor_current_a = 0.0
        new_position = s.position_m + velocity * dt_s
        if new_position[2] <= 0.0:
            self._touch_down(new_position)
            return
        event = self._check_move(new_position, on_ground=False)
        if event:
            self._report(event)
            s.velocity_m_s = np.zeros(3)
            return
        cell = self._cell(new_position)
        if self.grid.no_fly[cell] and not self.grid.no_fly[self._cell(s.position_m)]:
            self._report(f"geofence_breach_at_{cell[0]}_{cell[1]}_{cell[2]}", is_collision=False)
        s.is_airborne = True
        s.velocity_m_s = velocity
        s.position_m = new_position

    def _touch_down(self, position_m: np.ndarray) -> None:
        s = self.state
        position_m = np.array([position_m[0], position_m[1], 0.0])
        event = self._check_move(position_m, on_ground=True)
        if event:
            self._report(f"touchdown_not_allowed_{event}")
            if event == "left_world":
                position_m = np.array([s.position_m[0], s.position_m[1], 0.0])
        s.position_m = position_m
        s.velocity_m_s = np.zeros(3)
        s.is_airborne = False
        s.roll_rad = s.pitch_rad = 0.0

    def can_take_off(self) -> str:
        """ "" when a take-off from here is allowed, else the reason."""
        s = self.state
        if s.is_airborne:
            return ""
        if not self.is_drivable_at(s.position_m):
            return "not on drivable ground"
        i, j, _ = self._cell(s.position_m)
        above = min(self.grid.shape[2] - 1, 1)
        if self.grid.occupied[i, j, above]:
            return "an obstacle is above the vehicle"
        if abs(s.speed_m_s) > 0.2:
            return "the vehicle is moving"
        return ""
