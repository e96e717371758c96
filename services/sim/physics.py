"""The simulated vehicle's physics: one state, two modes (drive on wheels, fly on rotors).

The vehicle is the one description (``deploy/vehicle.toml``, design §11) with a configured
deviation on purpose (``PlantDeviation``: mass and drag factors), so that control meets a
plant that is not its model. The motor, brakes and rotors are force-limited: the
description's acceleration limits hold for its mass, a heavier plant gets proportionally
less.

Ground: a kinematic bicycle (rear-axle reference) whose speed follows the commanded speed
through a first-order motor lag, and whose steering angle follows the command through a
first-order servo lag with a rate limit; speed, steering, acceleration, motor deceleration
and braking are limited. Air: a multirotor point mass driven by a commanded acceleration
(the autopilot's controller output), limited by tilt and thrust-to-weight, with the
aerodynamic drag ``½·ρ·C_dA·|v|·v`` and the speed limits.

Electric power in both modes is ``landlib.energy.ground_power_w`` / ``air_power_w`` of the
deviated vehicle at the state's speed and acceleration: the same physics as decision's and
trajectory's estimates, so measured and estimated energy can be compared. The rotors can also
spin at hover power on the ground (``spin_on_ground``: spin-up before lift-off, spin-down
after touch-down).

The world grid decides where the vehicle may be: entering an obstacle cell, leaving the
world, driving into ``no_drive`` ground, or touching down outside drivable ground is a
collision event — the vehicle stops at its last good position and the event is kept and
counted, never passed through. Entering ``no_fly`` airspace is a geofence event. On the
ground the simulator confirms a cell's collision with the world's exact shapes (``keep_outs``):
the vehicle collides where its centre comes nearer a shape than its radius, not wherever the
grid's whole cells, grown square at the corners, say.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import msgspec
import numpy as np

from landlib.energy import air_power_w, ground_power_w, hover_power_w, thrust_vector_n
from landlib.frames import wrap_angle
from landlib.world import Grid, footprint_distance_m
from schemas.vehicle_description import GRAVITY_M_S2, VehicleDescription
from schemas.world import Shape

Factor = Annotated[float, msgspec.Meta(ge=0.5, le=2.0)]


class PlantDeviation(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How the simulated plant differs from the vehicle description on purpose (factors)."""

    mass_factor: Factor = 1.0
    """Plant mass over the description's: energy, and less acceleration from the same force."""
    drag_factor: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 1.0
    """Plant drag areas (driving and flying) over the description's."""


def deviated(vehicle: VehicleDescription, deviation: PlantDeviation) -> VehicleDescription:
    """``vehicle`` with the mass and drag areas of ``deviation`` applied."""
    energy = vehicle.energy
    return msgspec.structs.replace(
        vehicle,
        energy=msgspec.structs.replace(
            energy,
            mass_kg=energy.mass_kg * deviation.mass_factor,
            ground_drag_area_m2=energy.ground_drag_area_m2 * deviation.drag_factor,
            air_drag_area_m2=energy.air_drag_area_m2 * deviation.drag_factor,
        ),
    )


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
    power_w: float = 0.0
    """Electric power drawn from the battery in the latest step (W): wheels or rotors, and
    the electronics."""
    rotor_thrust_n: float = 0.0
    """The rotors' total thrust in the latest step (N): what the ESCs and motors deliver."""
    collision_count: int = 0
    geofence_breach_count: int = 0
    events: list[str] = field(default_factory=list)


class Physics:
    """Steps the state; ``step_ground`` while on the wheels, ``step_air`` while flying."""

    def __init__(
        self,
        vehicle: VehicleDescription,
        deviation: PlantDeviation,
        grid: Grid,
        start_m: tuple[float, float],
        yaw_rad: float,
        keep_outs: list[tuple[Shape, float]] | None = None,
    ) -> None:
        """``keep_outs``: the world's ground keep-outs (``landlib.world.ground_keep_outs`` at
        the radius ``grid`` is grown by). With them a ground cell ``grid`` marks undrivable is
        a collision only where the vehicle's centre is nearer one of them than its distance:
        the grid's growth is whole cells with square corners, up to 1.4 cells beyond the
        radius, and a car may pass a building's corner closer than its cell allows. Without
        them the cells decide."""
        self.vehicle = vehicle
        """The description: what the autopilot and the VCU are configured for."""
        self.plant = deviated(vehicle, deviation)
        """The vehicle the physics moves and the energy model pays for."""
        self._force_share = 1.0 / deviation.mass_factor
        """The description's accelerations scale by this for the plant's mass."""
        self._hover_power_w = hover_power_w(self.plant)
        self.rotor_authority = 1.0
        """The fraction of the rotors' thrust available (a stopped motor takes its share)."""
        self.grid = grid
        self._keep_outs = keep_outs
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
        used = self.state.energy_used_j / self.plant.energy.battery_capacity_j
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
        if on_ground and not self.grid.drivable[cell[0], cell[1]] and self._is_kept_out(
            float(new_position_m[0]), float(new_position_m[1])
        ):
            return f"collision_no_drive_at_{cell[0]}_{cell[1]}"
        return ""

    def _is_kept_out(self, x_m: float, y_m: float) -> bool:
        """True when the ground keep-outs (all ground the grid blocks, without them) keep the
        vehicle's centre off (``x_m``, ``y_m``)."""
        if self._keep_outs is None:
            return True
        return any(footprint_distance_m(shape, x_m, y_m) < distance_m
                   for shape, distance_m in self._keep_outs)

    def step_ground(
        self,
        dt_s: float,
        target_speed_m_s: float,
        steering_target_rad: float,
        brake_fraction: float,
        is_drive_enabled: bool,
    ) -> None:
        """Advance ``dt_s`` seconds on the wheels under a VCU command."""
        p, s, share = self.vehicle.ground, self.state, self._force_share
        desired = target_speed_m_s if is_drive_enabled else 0.0
        desired = min(p.max_speed_m_s, max(-p.max_reverse_speed_m_s, desired))
        acceleration = (desired - s.speed_m_s) / p.motor_time_constant_s
        # Forward: the motor pushes up to max_acceleration and holds back up to
        # max_deceleration (mirrored when reversing); the plant's mass scales both.
        push, hold_back = p.max_acceleration_m_s2 * share, p.max_deceleration_m_s2 * share
        if s.speed_m_s < 0.0 or (s.speed_m_s == 0.0 and desired < 0.0):
            push, hold_back = hold_back, push
        acceleration = min(push, max(-hold_back, acceleration))
        if brake_fraction > 0.0 or not is_drive_enabled:
            # Brakes (and a disabled drive, which holds the parking brake) add deceleration.
            braking = (
                p.max_braking_m_s2 * share * max(brake_fraction, 0.0 if is_drive_enabled else 1.0)
            )
            acceleration -= math.copysign(braking, s.speed_m_s) if s.speed_m_s else 0.0
        new_speed = s.speed_m_s + acceleration * dt_s
        if s.speed_m_s != 0.0 and new_speed * s.speed_m_s < 0.0 and desired * s.speed_m_s <= 0.0:
            new_speed = 0.0  # braking stops the car, it does not reverse it
        target = min(p.max_steering_rad, max(-p.max_steering_rad, steering_target_rad))
        rate = (target - s.steering_angle_rad) / p.steering_time_constant_s
        rate = min(p.max_steering_rate_rad_s, max(-p.max_steering_rate_rad_s, rate))
        s.steering_angle_rad += rate * dt_s
        s.yaw_rate_rad_s = (
            new_speed * math.tan(s.steering_angle_rad) / self.vehicle.body.wheelbase_m
        )
        yaw = s.yaw_rad + s.yaw_rate_rad_s * dt_s
        velocity = np.array([new_speed * math.cos(yaw), new_speed * math.sin(yaw), 0.0])
        new_position = s.position_m + velocity * dt_s
        actual_acceleration = (new_speed - s.speed_m_s) / dt_s
        # Travelling backwards, slowing down is the motor pulling (sign along the motion).
        along = actual_acceleration if new_speed >= 0.0 else -actual_acceleration
        power_w = float(ground_power_w(self.plant, new_speed, along))
        energy = self.plant.energy
        traction_w = (power_w - energy.electronics_power_w) * energy.drivetrain_efficiency
        is_moving = abs(new_speed) > 1e-3
        traction_n = traction_w / abs(new_speed) if is_moving else 0.0
        wheel_torque = traction_n * self.vehicle.body.wheel_radius_m * math.copysign(1.0, new_speed)
        s.motor_current_a = (
            wheel_torque / p.gear_ratio / p.motor_torque_constant_nm_a if is_moving else 0.0
        )
        s.energy_used_j += power_w * dt_s
        s.power_w, s.rotor_thrust_n = power_w, 0.0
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
        p, s = self.vehicle.air, self.state
        horizontal = np.array(acceleration_m_s2[:2], dtype=float)
        limit = GRAVITY_M_S2 * math.tan(p.max_tilt_rad)
        norm = float(np.linalg.norm(horizontal))
        if norm > limit:
            horizontal *= limit / norm
        # The rotors' thrust is sized for the description's weight (thrust_to_weight); a
        # stopped motor takes its share of it.
        thrust_to_weight = p.thrust_to_weight * self.rotor_authority
        vertical = min(
            (thrust_to_weight * self._force_share - 1.0) * GRAVITY_M_S2,
            max(-0.8 * GRAVITY_M_S2, float(acceleration_m_s2[2])),
        )
        energy = self.plant.energy
        drag = (
            -0.5
            * energy.air_density_kg_m3
            * energy.air_drag_area_m2
            / energy.mass_kg
            * float(np.linalg.norm(s.velocity_m_s))
            * s.velocity_m_s
        )
        commanded = np.array([horizontal[0], horizontal[1], vertical])
        velocity = s.velocity_m_s + (commanded + drag) * dt_s
        speed_h = float(np.linalg.norm(velocity[:2]))
        if speed_h > p.max_horizontal_speed_m_s:
            velocity[:2] *= p.max_horizontal_speed_m_s / speed_h
        velocity[2] = min(p.max_climb_speed_m_s, max(-p.max_descent_speed_m_s, velocity[2]))
        # The rotors pay for what the body does: its velocity and net acceleration.
        acceleration = (velocity - s.velocity_m_s) / dt_s
        s.power_w = float(air_power_w(self.plant, velocity, acceleration)[0])
        s.energy_used_j += s.power_w * dt_s
        thrust = thrust_vector_n(self.plant, velocity, acceleration)[0]
        s.rotor_thrust_n = float(np.linalg.norm(thrust)) if thrust[2] > 0.0 else 0.0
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

    def spin_on_ground(self, dt_s: float) -> None:
        """``dt_s`` seconds standing on the ground with the rotors at hover power (spin-up
        before lift-off, spin-down after touch-down): energy only, the vehicle stays put."""
        s = self.state
        s.speed_m_s = 0.0
        s.velocity_m_s = np.zeros(3)
        s.yaw_rate_rad_s = 0.0
        s.motor_current_a = 0.0
        s.energy_used_j += self._hover_power_w * dt_s
        s.power_w, s.rotor_thrust_n = self._hover_power_w, self.plant.weight_n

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
