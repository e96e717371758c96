"""Execution over a drive -> take-off -> fly -> land -> drive trajectory, against a fake
vehicle: a bicycle plant on the ground and a flight controller that obeys the actions."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from landlib.frames import wrap_angle
from schemas.planning import Trajectory, TrajectorySample
from schemas.vehicle import FlightCommand, FlightSetpoint, GroundCommand, VehicleState
from services.control.air_tracking import air_setpoint
from services.control.config import AirSettings, ControlConfig
from services.control.execution import Executor
from services.control.plant import BicyclePlant
from services.control.reference import TrajectoryReference
from services.control.transitions import TransitionInputs
from tests.vehicle_support import VEHICLE

LEGS = [  # (mode, end point, speed m/s)
    ("drive", (20.0, 0.0, 0.0), 3.0),
    ("fly", (20.0, 0.0, 8.0), 1.5),
    ("fly", (50.0, 5.0, 8.0), 4.0),
    ("fly", (50.0, 5.0, 0.0), 1.0),
    ("drive", (65.0, 5.0, 0.0), 3.0),
]


def hybrid_trajectory(period_s: float = 0.1) -> Trajectory:
    """Constant-speed legs from (0, 0, 0), the samples ``period_s`` apart."""
    samples: list[TrajectorySample] = []
    start, t_s = np.zeros(3), 0.0
    for mode, end_point, speed in LEGS:
        end = np.array(end_point)
        length = float(np.linalg.norm(end - start))
        direction = (end - start) / length
        duration = length / speed
        yaw = math.atan2(direction[1], direction[0]) if np.hypot(*direction[:2]) > 0.1 else 0.0
        for moment in np.arange(0.0, duration, period_s):
            position = start + direction * speed * moment
            samples.append(
                TrajectorySample(
                    t_s=t_s + float(moment),
                    position_m=(float(position[0]), float(position[1]), float(position[2])),
                    velocity_m_s=tuple(float(v) for v in direction * speed),  # type: ignore[arg-type]
                    yaw_rad=yaw,
                    mode=mode,  # type: ignore[arg-type]
                )
            )
        start, t_s = end, t_s + duration
    samples.append(
        TrajectorySample(
            t_s=t_s,
            position_m=tuple(start),
            velocity_m_s=(0.0, 0.0, 0.0),  # type: ignore[arg-type]
            yaw_rad=0.0,
            mode="drive",
        )
    )
    return Trajectory(plan_id="hybrid", samples=samples, stamp_s=0.0)


@dataclass
class FakeVehicle:
    """Wheels (bicycle plant), VCU gear/drive, and an obedient flight controller."""

    refuse_arming: bool = False
    plant: BicyclePlant = field(default_factory=lambda: BicyclePlant.of(VEHICLE))
    z_m: float = 0.0
    air_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gear: str = "drive"
    is_drive_enabled: bool = True
    flight_mode: str = "STABILIZE"
    is_armed: bool = False
    landed_state: str = "on_ground"
    climb_to_m: float | None = None
    actions: list[str] = field(default_factory=list)

    @property
    def is_airborne(self) -> bool:
        return self.landed_state == "in_air"

    def state(self, now_s: float) -> VehicleState:
        p = self.plant
        if self.is_airborne:
            velocity = tuple(float(v) for v in self.air_velocity)
        else:
            velocity = (p.speed_m_s * math.cos(p.yaw_rad), p.speed_m_s * math.sin(p.yaw_rad), 0.0)
        return VehicleState(
            stamp_s=now_s,
            position_m=(p.x_m, p.y_m, self.z_m),
            velocity_m_s=velocity,  # type: ignore[arg-type]
            yaw_rad=wrap_angle(p.yaw_rad),
            steering_angle_rad=p.steering_rad,
            mode="fly" if self.is_airborne else "drive",
            is_airborne=self.is_airborne,
        )

    def inputs(self, state: VehicleState) -> TransitionInputs:
        return TransitionInputs(
            state.position_m,
            state.velocity_m_s,
            self.gear,  # type: ignore[arg-type]
            self.is_drive_enabled,
            self.flight_mode,
            self.is_armed,
            self.landed_state,
        )

    def apply(
        self,
        ground: GroundCommand | None,
        setpoint: FlightSetpoint | None,
        command: FlightCommand | None,
        dt_s: float,
    ) -> None:
        if command is not None:
            self.actions.append(command.action)
            if command.action == "guided":
                self.flight_mode = "GUIDED"
            elif command.action == "arm" and not self.refuse_arming:
                self.is_armed = True
            elif command.action == "takeoff":
                self.climb_to_m = command.altitude_m
            elif command.action == "land":
                self.flight_mode, self.climb_to_m = "LAND", None
            elif command.action == "disarm" and self.landed_state == "on_ground":
                self.is_armed = False
        if ground is not None:
            self.gear, self.is_drive_enabled = ground.gear, ground.is_drive_enabled
        p = self.plant
        if self.flight_mode == "LAND" and self.is_airborne:
            self.z_m = max(0.0, self.z_m - 1.0 * dt_s)
            self.air_velocity = np.array([0.0, 0.0, -1.0])
            if self.z_m == 0.0:
                self.landed_state, self.air_velocity = "on_ground", np.zeros(3)
        elif self.is_armed and (self.climb_to_m is not None or self.is_airborne):
            self.landed_state = "in_air"
            position = np.array([p.x_m, p.y_m, self.z_m])
            if setpoint is not None:
                target, feed_forward = (
                    np.array(setpoint.position_m),
                    np.array(setpoint.velocity_m_s),
                )
            else:
                target, feed_forward = position + [0, 0, 1.0], np.zeros(3)
            self.air_velocity = feed_forward + 1.5 * (target - position)
            position = position + self.air_velocity * dt_s
            p.x_m, p.y_m, self.z_m = float(position[0]), float(position[1]), float(position[2])
        elif ground is not None and self.gear == "drive" and self.is_drive_enabled:
            p.step(ground.target_speed_m_s, ground.steering_angle_rad, dt_s)


def fly_mission(vehicle: FakeVehicle, limit_s: float = 150.0) -> tuple[Executor, list[str], dict]:
    executor = Executor(ControlConfig(), VEHICLE)
    executor.set_trajectory(hybrid_trajectory())
    phases: list[str] = []
    errors: dict[str, list[float]] = {"ground": [], "air": []}
    period_s = 0.02
    for cycle in range(int(limit_s / period_s)):
        now_s = cycle * period_s
        state = vehicle.state(now_s)
        output = executor.step(now_s, state, vehicle.inputs(state))
        if not phases or phases[-1] != output.phase:
            phases.append(output.phase)
        if output.tracking_error_m is not None and output.phase in errors:
            errors[output.phase].append(output.tracking_error_m)
        if output.phase in ("finished", "aborted"):
            break
        vehicle.apply(output.ground, output.setpoint, output.flight_command, period_s)
    return executor, phases, {"output": output, **errors}


def test_the_mission_goes_through_every_phase_to_the_goal() -> None:
    vehicle = FakeVehicle()
    _, phases, result = fly_mission(vehicle)
    assert phases == ["ground", "takeoff", "air", "landing", "ground", "finished"]
    assert vehicle.actions == ["guided", "arm", "takeoff", "land", "disarm"]
    assert math.hypot(vehicle.plant.x_m - 65.0, vehicle.plant.y_m - 5.0) < 0.5
    assert np.sqrt(np.mean(np.square(result["ground"]))) < 0.3
    assert np.sqrt(np.mean(np.square(result["air"]))) < 0.5
    progress = result["output"].progress
    assert progress.distance_to_go_m < 0.5 and progress.segment_index == 2


def test_a_transition_timeout_aborts_naming_the_step() -> None:
    _, phases, result = fly_mission(FakeVehicle(refuse_arming=True))
    assert phases[-1] == "aborted"
    assert "arm timed out" in result["output"].abort_reason


def test_a_large_tracking_error_asks_for_one_replan() -> None:
    config = ControlConfig()
    executor = Executor(config, VEHICLE)
    executor.set_trajectory(hybrid_trajectory())
    vehicle = FakeVehicle()
    vehicle.plant.y_m = 0.0
    replans = []
    for cycle in range(200):
        now_s = cycle * 0.02
        vehicle.plant.y_m = 3.0 if cycle > 10 else 0.0  # pushed sideways, stays there
        state = vehicle.state(now_s)
        output = executor.step(now_s, state, vehicle.inputs(state))
        if output.replan is not None:
            replans.append((now_s, output.replan))
    assert len(replans) == 1
    assert replans[0][0] >= 11 * 0.02 + config.execution.replan_persistence_s - 1e-9
    assert replans[0][1].action == "replan"


def test_engage_in_the_air_resumes_the_flight() -> None:
    executor = Executor(ControlConfig(), VEHICLE)
    executor.set_trajectory(hybrid_trajectory())
    vehicle = FakeVehicle(flight_mode="GUIDED", is_armed=True, landed_state="in_air", z_m=8.0)
    vehicle.plant.x_m = 35.0
    vehicle.plant.y_m = 2.5
    state = vehicle.state(0.0)
    executor.engage(state)
    offset = executor.offset_m(state)
    assert executor.phase == "air" and offset is not None and offset < 0.1


def test_air_setpoint_feeds_forward_and_yaws_along_the_path() -> None:
    reference = TrajectoryReference(hybrid_trajectory())
    settings = AirSettings()
    cruise = air_setpoint(reference, 15.0, 30.0, 0.0, settings, stamp_s=1.0)
    assert cruise.velocity_m_s[0] > 3.5
    assert cruise.yaw_rad == pytest.approx(math.atan2(5.0, 30.0))
    climb = air_setpoint(reference, 7.0, 30.0, 0.4, settings, stamp_s=1.0)
    assert climb.yaw_rad == pytest.approx(0.4) and climb.velocity_m_s[2] == 1.5
    end = air_setpoint(reference, 29.9, 30.0, 0.4, settings, stamp_s=1.0)
    assert end.velocity_m_s == (0.0, 0.0, 0.0)


def test_standing_just_past_the_goal_finishes() -> None:
    config = ControlConfig()
    executor = Executor(config, VEHICLE)
    executor.set_trajectory(hybrid_trajectory())
    vehicle = FakeVehicle()
    vehicle.plant.x_m, vehicle.plant.y_m = 65.8, 5.0  # 0.8 m past the goal, standing
    state = vehicle.state(0.0)
    assert executor.step(0.0, state, vehicle.inputs(state)).phase == "finished"
    executor = Executor(config, VEHICLE)
    executor.set_trajectory(hybrid_trajectory())
    vehicle.plant.x_m = 64.2  # 0.8 m short: not there yet, keep driving
    state = vehicle.state(0.0)
    assert executor.step(0.0, state, vehicle.inputs(state)).phase == "ground"


def test_the_stop_supervisor_brakes_when_the_motor_alone_overshoots() -> None:
    executor = Executor(ControlConfig(), VEHICLE)
    executor.set_trajectory(hybrid_trajectory())
    vehicle = FakeVehicle()
    vehicle.plant.x_m, vehicle.plant.y_m, vehicle.plant.speed_m_s = 62.0, 5.0, 3.0
    state = vehicle.state(0.0)
    executor.engage(state)
    executor.progress_t_s = executor.reference.segments[-1].start_t_s  # type: ignore[union-attr]
    near = executor.step(0.0, state, vehicle.inputs(state))
    # 3 m/s with 3 m to go needs 1.5 m/s²: within the motor's share, no brake.
    assert near.ground is not None and near.ground.brake_fraction == 0.0
    vehicle.plant.x_m = 64.5  # 0.5 m to go at 3 m/s needs 9 m/s²: brake
    state = vehicle.state(0.02)
    late = executor.step(0.02, state, vehicle.inputs(state))
    assert late.ground is not None and late.ground.brake_fraction > 0.5


def waiting_trajectory(stamp_s: float = 0.0) -> Trajectory:
    """East along y = 0: 0 -> 10 m in 7 s (1 m/s² up to 2 m/s, cruise, down to rest), a
    planned wait at 10 m until t = 15 s (as trajectory re-times a plan for a walker), then
    10 -> 20 m in 7 s the same way; samples every 0.1 s."""

    def leg(t_s: float) -> tuple[float, float]:
        """Distance (m) and speed (m/s) ``t_s`` into a 10 m leg."""
        if t_s <= 2.0:
            return 0.5 * t_s**2, t_s
        if t_s <= 5.0:
            return 2.0 + 2.0 * (t_s - 2.0), 2.0
        rest_s = min(t_s, 7.0) - 5.0
        return 8.0 + 2.0 * rest_s - 0.5 * rest_s**2, 2.0 - rest_s

    samples = []
    for t_s in np.round(np.arange(0.0, 22.0 + 1e-9, 0.1), 10):
        if t_s <= 7.0:
            x_m, speed = leg(t_s)
        elif t_s < 15.0:
            x_m, speed = 10.0, 0.0
        else:
            distance, speed = leg(t_s - 15.0)
            x_m = 10.0 + distance
        samples.append(
            TrajectorySample(
                t_s=float(t_s),
                position_m=(x_m, 0.0, 0.0),
                velocity_m_s=(speed, 0.0, 0.0),
                yaw_rad=0.0,
                mode="drive",
            )
        )
    return Trajectory(plan_id="wait", samples=samples, stamp_s=stamp_s)


def drive_on_time(
    trajectory: Trajectory, limit_s: float = 40.0, epoch_s: float | None = None
) -> tuple[list, str]:
    """Follow ``trajectory`` (its time 0 at ``epoch_s``, s; None: its stamp) from (0, 0) at
    rest; (time s, x m, speed m/s) every cycle, and the last phase (with the abort reason if
    any)."""
    executor = Executor(ControlConfig(), VEHICLE)
    executor.set_trajectory(trajectory, epoch_s)
    vehicle = FakeVehicle()
    period_s = 0.02
    track = []
    for cycle in range(int(limit_s / period_s)):
        now_s = cycle * period_s
        state = vehicle.state(now_s)
        output = executor.step(now_s, state, vehicle.inputs(state))
        track.append((now_s, vehicle.plant.x_m, vehicle.plant.speed_m_s))
        if output.phase in ("finished", "aborted"):
            return track, f"{output.phase} {output.abort_reason or ''}".strip()
        vehicle.apply(output.ground, output.setpoint, output.flight_command, period_s)
    return track, "running"


def test_a_planned_wait_is_waited_through_to_its_end_then_driven_on() -> None:
    """The vehicle stands at the wait's place until the plan's clock says go (t = 15 s),
    and not much longer; without the schedule it stood there for good (the projection
    stayed at the wait's first sample, where the plan stands)."""
    track, last = drive_on_time(waiting_trajectory())
    assert last == "finished"
    at_wait = [(t, x, v) for t, x, v in track if 8.5 <= t <= 14.9]
    assert all(abs(x - 10.0) < 0.5 and abs(v) < 0.05 for _, x, v in at_wait)
    leaves_s = next(t for t, x, _ in track if x > 10.6)
    assert 15.0 <= leaves_s <= 16.5
    assert track[-1][0] < 26.0  # the second leg at the plan's pace (7 s), from 15 s


def test_a_vehicle_ahead_of_the_schedule_waits_for_it() -> None:
    """A commit stamped 3 s after now (its plan starts then): the vehicle stands until then
    and arrives on the plan's times."""
    track, last = drive_on_time(waiting_trajectory(stamp_s=3.0))
    assert last == "finished"
    assert all(x < 0.05 for t, x, _ in track if t <= 3.0)
    leaves_s = next(t for t, x, _ in track if x > 10.6)
    assert 18.0 <= leaves_s <= 19.5


def test_a_late_vehicle_waits_only_what_is_left_of_the_wait() -> None:
    """Engaged 5 s behind the plan, the vehicle follows at the planned speeds (it does not
    hurry): it arrives at the wait 6 s on, at the plan's 11 s, and leaves at the plan's 15 s
    (10 s on) all the same; 10 s behind, the wait is over when it arrives and it drives
    on."""
    track, last = drive_on_time(waiting_trajectory(stamp_s=-5.0))
    assert last == "finished"
    assert max(v for _, _, v in track) < 2.2  # the planned 2 m/s: no catching up
    arrives_s = next(t for t, x, _ in track if x > 9.5)
    assert 5.5 <= arrives_s <= 7.5
    leaves_s = next(t for t, x, _ in track if x > 10.6)
    assert 10.0 <= leaves_s <= 11.5
    track, last = drive_on_time(waiting_trajectory(stamp_s=-10.0))
    assert last == "finished"
    standing_s = sum(0.02 for _, x, v in track if abs(x - 10.0) < 0.5 and abs(v) < 0.05)
    assert standing_s < 1.5


def test_the_schedule_runs_on_controls_clock_from_the_epoch_it_is_given() -> None:
    """A trajectory stamped on another clock (decision's, 10⁵ s on) is scheduled from the
    epoch control gives it: the same drive as on time."""
    on_time, _ = drive_on_time(waiting_trajectory())
    other_clock, last = drive_on_time(waiting_trajectory(stamp_s=1.0e5), epoch_s=0.0)
    assert last == "finished"
    assert len(other_clock) == len(on_time)
    assert max(abs(a[1] - b[1]) for a, b in zip(on_time, other_clock, strict=True)) < 1e-9
