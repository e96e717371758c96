"""Execution: follow the latest trajectory through its drive and fly segments.

Phases: ``ground`` (the ground controller tracks the current drive segment up to its end),
``takeoff`` (the take-off machine at the end of a drive segment followed by a fly segment),
``air`` (setpoints along the fly segment up to the top of its final descent), ``landing``
(the landing machine over the fly segment's last point), back to ``ground`` on the next
drive segment, ``finished`` at the goal, ``aborted`` when a transition step timed out (the
caller latches the failsafe and the gate holds).

Every cycle it reports progress (segment, distance to go, ETA), its tracking error (across
the path on the ground, 3D distance to the path in the air) and, when that error stays above
its bound for ``replan_persistence_s``, one re-plan ``TaskCommand`` per ``replan_interval_s``.
``engage`` picks the phase from where the vehicle is (on the ground or in the air, which
segment it is nearest); a trajectory that arrives during a transition waits until it ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from schemas.planning import Progress, TaskCommand, Trajectory
from schemas.vehicle import (
    CommandMode,
    FlightCommand,
    FlightSetpoint,
    GroundCommand,
    VehicleState,
)
from schemas.vehicle_description import VehicleDescription
from services.control.air_tracking import air_setpoint
from services.control.config import ControlConfig
from services.control.ground_mpc import GroundMpc, MpcResult
from services.control.pure_pursuit import pure_pursuit
from services.control.reference import (
    Segment,
    TrajectoryReference,
    ground_preview,
    scheduled_times,
)
from services.control.transitions import (
    GroundDemand,
    Transition,
    TransitionInputs,
    TransitionOutput,
    landing,
    takeoff,
)

Phase = Literal["idle", "ground", "takeoff", "air", "landing", "finished", "aborted"]
STEERING_COMMAND_LIMIT_RAD = 0.7
"""GroundCommand's own range (schemas.vehicle)."""
PLANNED_SPEED_LOOKAHEAD_S = 2.0
"""How far ahead of the progress (s of trajectory time) the planned speed is read: a leg
starts at rest, so the speed at the progress itself is 0 while the vehicle has not moved."""
STOP_MOTOR_SHARE = 0.8
"""Share of the motor's deceleration the stop supervisor counts on before it brakes."""


@dataclass(frozen=True)
class ExecutionOutput:
    """One cycle of execution: what to command (None: nothing of that kind) and how it goes.

    ``tracking_error_m`` is set in the ground and air phases only; ``solve_time_s`` and
    ``solve_cpu_time_s`` are the ground MPC's wall and CPU time in this cycle;
    ``planned_speed_ahead_m_s`` the plan's speed ``PLANNED_SPEED_LOOKAHEAD_S`` ahead of the
    vehicle's progress (m/s; ground and air phases): the plan expects motion there, whatever
    the controller commands.
    """

    phase: Phase
    ground: GroundCommand | None = None
    setpoint: FlightSetpoint | None = None
    flight_command: FlightCommand | None = None
    progress: Progress | None = None
    replan: TaskCommand | None = None
    tracking_error_m: float | None = None
    abort_reason: str | None = None
    solve_time_s: float | None = None
    solve_cpu_time_s: float | None = None
    planned_speed_ahead_m_s: float = 0.0
    detail: str = ""


def signed_speed(state: VehicleState) -> float:
    """Speed along the heading (m/s): negative when reversing."""
    return float(
        state.velocity_m_s[0] * math.cos(state.yaw_rad)
        + state.velocity_m_s[1] * math.sin(state.yaw_rad)
    )


def _horizontal_distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.hypot(a[0] - b[0], a[1] - b[1]))


def _point(values: np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def standstill(
    now_s: float, demand: GroundDemand, source: CommandMode = "autonomous"
) -> GroundCommand:
    """The ground command that keeps the wheels standing as ``demand`` asks (gear, drive
    enabled, brake), issued at ``now_s`` (s) in mode ``source``."""
    return GroundCommand(
        stamp_s=now_s,
        target_speed_m_s=0.0,
        steering_angle_rad=0.0,
        gear=demand.gear,
        is_drive_enabled=demand.is_drive_enabled,
        brake_fraction=demand.brake_fraction,
        source=source,
    )


class Executor:
    """Follows trajectories with the ground controller of ``config`` and air setpoints, for
    ``vehicle`` (the MPC's model, the controllers' and the stop supervisor's limits)."""

    def __init__(self, config: ControlConfig, vehicle: VehicleDescription) -> None:
        self.config = config
        self.vehicle = vehicle
        self.mpc = GroundMpc(vehicle, config.mpc) if config.ground_controller == "mpc" else None
        self.reference: TrajectoryReference | None = None
        self._pending: TrajectoryReference | None = None
        self.phase: Phase = "idle"
        self.segment_index = 0
        self.progress_t_s = 0.0
        self.transition: Transition | None = None
        self._error_above_since_s: float | None = None
        self._last_replan_s = -math.inf
        self._command_id = 0
        self._yaw_rad = 0.0
        self._abort_detail = ""

    # --- trajectories --------------------------------------------------------------------------

    def set_trajectory(self, trajectory: Trajectory, epoch_s: float | None = None) -> None:
        """Take the latest trajectory, whose time 0 is ``epoch_s`` on control's clock (s;
        None: its stamp); raises ``ValueError`` for one that cannot be followed."""
        reference = TrajectoryReference(trajectory, epoch_s)
        if self.transition is not None and self.transition.status == "running":
            self._pending = reference
            return
        self.reference = reference
        if self.phase not in ("idle", "aborted"):
            self.phase = "idle"  # re-derived from the vehicle's situation at the next step

    def clear_trajectory(self) -> None:
        """Drop the trajectory (its mission ended): nothing to follow until the next one."""
        self.reference = None
        self._pending = None
        self.transition = None
        self.phase = "idle"

    @property
    def trajectory_end_s(self) -> float | None:
        """The current trajectory's last sample time on control's clock (s), or None."""
        if self.reference is None:
            return None
        return self.reference.epoch_s + self.reference.end_t_s

    def offset_m(self, state: VehicleState) -> float | None:
        """How far (m) the vehicle is from the trajectory (None: no trajectory)."""
        if self.reference is None:
            return None
        position = np.asarray(state.position_m)
        return self.reference.project(position, 0.0, self.reference.end_t_s).distance_m

    # --- engaging -----------------------------------------------------------------------------

    def engage(self, state: VehicleState) -> None:
        """Start (or resume) following: the phase from where the vehicle is."""
        self.transition = None
        self._error_above_since_s = None
        self._yaw_rad = state.yaw_rad
        if self.mpc is not None:
            self.mpc.reset()
        reference = self.reference
        if reference is None:
            self.phase = "idle"
            return
        position = np.asarray(state.position_m)
        projection = reference.project(position, 0.0, reference.end_t_s)
        segment = reference.segment_at(projection.t_s)
        self.progress_t_s = projection.t_s
        segments = reference.segments
        if state.is_airborne:
            if segment.mode == "drive":
                if segment.index == 0:
                    self.phase = "aborted"
                    self._abort_detail = "airborne, but the trajectory has no flight before"
                    return
                segment = segments[segment.index - 1]
            self.segment_index = segment.index
            self.phase = "air"
            return
        if segment.mode == "fly":
            start = reference.position_m[segment.first]
            end = reference.position_m[segment.last]
            has_next = segment.index + 1 < len(segments)
            if has_next and _horizontal_distance(position, end) < _horizontal_distance(
                position, start
            ):
                segment = segments[segment.index + 1]
            elif segment.index > 0 and _horizontal_distance(position, start) > (
                self.config.execution.arrival_tolerance_m
            ):
                segment = segments[segment.index - 1]
            else:
                self.segment_index = segment.index
                self.progress_t_s = segment.start_t_s
                self._start_takeoff(segment, 0.0)
                return
        self.segment_index = segment.index
        self.progress_t_s = max(self.progress_t_s, segment.start_t_s)
        self.phase = "ground"

    def disengage(self) -> None:
        """Stop following (another source commands): a running transition is dropped."""
        self.transition = None
        if self.phase not in ("finished", "aborted"):
            self.phase = "idle"

    # --- one cycle ----------------------------------------------------------------------------

    def step(self, now_s: float, state: VehicleState, inputs: TransitionInputs) -> ExecutionOutput:
        """Advance following by one cycle at ``now_s`` (s) and say what to command."""
        if self.reference is None:
            return ExecutionOutput("idle", detail="no trajectory")
        if self.phase == "idle":
            self.engage(state)
        if self.phase == "aborted":
            return ExecutionOutput("aborted", abort_reason=self._abort_detail)
        if self.phase == "takeoff" or self.phase == "landing":
            return self._step_transition(now_s, state, inputs)
        if self.phase == "ground":
            return self._step_ground(now_s, state)
        if self.phase == "air":
            return self._step_air(now_s, state)
        return ExecutionOutput(
            "finished",
            ground=standstill(now_s, GroundDemand("drive", True)),
            progress=self._progress(now_s),
            detail="at the goal",
        )

    def _segment(self) -> Segment:
        assert self.reference is not None
        return self.reference.segments[self.segment_index]

    def _next_segment(self) -> Segment | None:
        assert self.reference is not None
        following = self.segment_index + 1
        return (
            self.reference.segments[following] if following < len(self.reference.segments) else None
        )

    def _project(
        self,
        position: np.ndarray,
        segment: Segment,
        is_horizontal: bool,
        schedule_t_s: float | None = None,
    ) -> float:
        """Advance the progress to the vehicle's projection (within a wait: to the schedule's
        time ``schedule_t_s``, s); return the distance to the path."""
        assert self.reference is not None
        window = self.config.execution.projection_window_s
        to_t = min(self.progress_t_s + window, segment.end_t_s)
        projection = self.reference.project(
            position, self.progress_t_s, to_t, is_horizontal, prefer_t_s=schedule_t_s
        )
        self.progress_t_s = max(self.progress_t_s, min(projection.t_s, segment.end_t_s))
        return projection.distance_m

    def _schedule_t_s(self, now_s: float) -> float:
        """The trajectory time the plan's schedule is at (s) at ``now_s`` (control's clock)."""
        assert self.reference is not None
        return now_s - self.reference.epoch_s

    def _step_ground(self, now_s: float, state: VehicleState) -> ExecutionOutput:
        assert self.reference is not None
        execution = self.config.execution
        segment = self._segment()
        position = np.asarray(state.position_m)
        schedule_t = self._schedule_t_s(now_s)
        error = self._project(position, segment, is_horizontal=True, schedule_t_s=schedule_t)
        end = self.reference.position_m[segment.last]
        following = self._next_segment()
        distance_to_end = _horizontal_distance(position, end)
        speed = signed_speed(state)
        is_stopped = abs(speed) <= self.config.transitions.stopped_speed_m_s
        is_past_end = self.progress_t_s >= segment.end_t_s
        if (
            following is None
            and is_stopped
            and (
                distance_to_end <= execution.goal_tolerance_m
                or (is_past_end and distance_to_end <= execution.goal_overshoot_m)
            )
        ):
            self.phase = "finished"
            return ExecutionOutput(
                "finished",
                ground=standstill(now_s, GroundDemand("drive", True)),
                progress=self._progress(now_s),
                tracking_error_m=error,
                detail="at the goal",
            )
        if following is not None and distance_to_end <= execution.arrival_tolerance_m:
            self.segment_index = following.index
            self._start_takeoff(following, now_s)
            return self._step_transition(now_s, state, self._inputs_from(state))
        measured = np.array(
            [position[0], position[1], state.yaw_rad, speed, state.steering_angle_rad]
        )
        target_speed, steering, result = self._ground_control(measured, segment, schedule_t)
        brake = self._stop_brake(speed, distance_to_end, is_past_end)
        command = GroundCommand(
            stamp_s=now_s,
            target_speed_m_s=0.0 if is_past_end else float(np.clip(target_speed, -5.0, 30.0)),
            steering_angle_rad=float(
                np.clip(steering, -STEERING_COMMAND_LIMIT_RAD, STEERING_COMMAND_LIMIT_RAD)
            ),
            gear="drive",
            is_drive_enabled=True,
            brake_fraction=brake,
            source="autonomous",
        )
        return ExecutionOutput(
            "ground",
            ground=command,
            progress=self._progress(now_s),
            replan=self._replan_check(now_s, error, execution.ground_replan_error_m),
            tracking_error_m=error,
            solve_time_s=result.solve_time_s if result else None,
            solve_cpu_time_s=result.solve_cpu_time_s if result else None,
            planned_speed_ahead_m_s=self._planned_speed_ahead(segment, True, schedule_t),
        )

    def _stop_brake(self, speed_m_s: float, distance_m: float, is_past_end: bool) -> float:
        """Brake (fraction) so the vehicle stops at the end of the drive segment (every drive
        segment ends standing: at a take-off point or the goal). The controllers plan with
        the motor's deceleration only; when stopping in the distance left needs more than
        ``STOP_MOTOR_SHARE`` of it (lags and latency eat the rest), the brake adds the
        difference; past the end it brakes fully."""
        if speed_m_s <= 0.0:
            return 0.0
        if is_past_end:
            return 1.0
        limits = self.vehicle.ground
        needed = speed_m_s**2 / (2.0 * max(distance_m, 0.05))
        extra = needed - STOP_MOTOR_SHARE * limits.max_deceleration_m_s2
        return float(np.clip(extra / limits.max_braking_m_s2, 0.0, 1.0))

    def _ground_control(
        self, measured: np.ndarray, segment: Segment, schedule_t_s: float
    ) -> tuple[float, float, MpcResult | None]:
        """Target speed (m/s), steering (rad) and the MPC's result if it ran, held to the
        schedule at trajectory time ``schedule_t_s`` (s)."""
        assert self.reference is not None
        if self.mpc is not None:
            preview = ground_preview(
                self.reference,
                self.progress_t_s,
                segment.end_t_s,
                self.mpc.steps,
                self.config.mpc.step_s,
                self.vehicle.body.wheelbase_m,
                float(measured[2]),
                schedule_t_s,
            )
            result = self.mpc.solve(measured, preview)
            return result.target_speed_m_s, result.steering_rad, result
        first = int(np.searchsorted(self.reference.t_s, self.progress_t_s))
        path = np.vstack(
            [
                self.reference.position_at(self.progress_t_s),
                self.reference.position_m[first : segment.last + 1],
            ]
        )
        (preview_t,), (pace,) = scheduled_times(
            self.progress_t_s,
            schedule_t_s,
            np.array([self.config.pure_pursuit.speed_preview_s]),
            segment.end_t_s,
        )
        planned = float(pace) * float(np.linalg.norm(self.reference.velocity_at(preview_t)[0, :2]))
        # Pure pursuit has no preview: cap the speed so it can still stop at the segment end.
        remaining = _horizontal_distance(measured, self.reference.position_m[segment.last])
        deceleration = self.vehicle.ground.max_deceleration_m_s2
        planned = min(planned, math.sqrt(2.0 * 0.5 * deceleration * remaining))
        command = pure_pursuit(measured, path, planned, self.vehicle, self.config.pure_pursuit)
        return command.target_speed_m_s, command.steering_rad, None

    def _step_air(self, now_s: float, state: VehicleState) -> ExecutionOutput:
        assert self.reference is not None
        segment = self._segment()
        position = np.asarray(state.position_m)
        descent_t = self._descent_top_t(segment)
        error = self._project(position, segment, is_horizontal=False)
        landing_point = self.reference.position_m[segment.last]
        near = _horizontal_distance(position, landing_point) <= (
            self.config.execution.takeoff_climb_radius_m
        )
        if self.progress_t_s >= descent_t or near:
            hover_altitude = float(self.reference.position_at(descent_t)[0, 2])
            self.transition = landing(
                self.config.transitions, _point(landing_point), hover_altitude, now_s
            )
            self.phase = "landing"
            return self._step_transition(now_s, state, self._inputs_from(state))
        setpoint = air_setpoint(
            self.reference,
            self.progress_t_s,
            descent_t,
            self._yaw_rad,
            self.config.air_tracking,
            now_s,
        )
        self._yaw_rad = setpoint.yaw_rad
        return ExecutionOutput(
            "air",
            setpoint=setpoint,
            progress=self._progress(now_s),
            replan=self._replan_check(now_s, error, self.config.execution.air_replan_error_m),
            tracking_error_m=error,
            planned_speed_ahead_m_s=self._planned_speed_ahead(segment, horizontal=False),
        )

    def _planned_speed_ahead(
        self, segment: Segment, horizontal: bool, schedule_t_s: float | None = None
    ) -> float:
        """The plan's speed (m/s) ``PLANNED_SPEED_LOOKAHEAD_S`` ahead of the progress, within
        ``segment``; held to the schedule at ``schedule_t_s`` (s) if given (ahead of it,
        the plan expects the vehicle to stand)."""
        assert self.reference is not None
        lookahead = np.array([PLANNED_SPEED_LOOKAHEAD_S])
        schedule = self.progress_t_s if schedule_t_s is None else schedule_t_s
        (ahead_t,), (pace,) = scheduled_times(
            self.progress_t_s, schedule, lookahead, segment.end_t_s
        )
        velocity = self.reference.velocity_at(ahead_t)[0]
        return float(pace) * float(np.linalg.norm(velocity[:2] if horizontal else velocity))

    def _descent_top_t(self, segment: Segment) -> float:
        """Trajectory time where the final vertical descent of fly ``segment`` starts."""
        assert self.reference is not None
        positions = self.reference.position_m[segment.first : segment.last + 1]
        end = positions[-1]
        radius = self.config.execution.takeoff_climb_radius_m
        away = np.hypot(positions[:, 0] - end[0], positions[:, 1] - end[1]) > radius
        if not np.any(away):
            return segment.start_t_s
        last_away = segment.first + int(np.flatnonzero(away)[-1])
        return float(self.reference.t_s[min(last_away + 1, segment.last)])

    def _climb_top(self, segment: Segment) -> tuple[float, float]:
        """Height (m) and trajectory time (s) of the top of fly ``segment``'s first climb."""
        assert self.reference is not None
        positions = self.reference.position_m[segment.first : segment.last + 1]
        start = positions[0]
        radius = self.config.execution.takeoff_climb_radius_m
        near = np.hypot(positions[:, 0] - start[0], positions[:, 1] - start[1]) <= radius
        count = int(np.argmin(near)) if not np.all(near) else len(near)
        top = int(np.argmax(positions[:count, 2]))
        return float(positions[top, 2]), float(self.reference.t_s[segment.first + top])

    def _start_takeoff(self, segment: Segment, now_s: float) -> None:
        assert self.reference is not None
        altitude, _ = self._climb_top(segment)
        point = _point(self.reference.position_m[segment.first])
        self.transition = takeoff(self.config.transitions, point, altitude, now_s)
        self.phase = "takeoff"

    def _step_transition(
        self, now_s: float, state: VehicleState, inputs: TransitionInputs
    ) -> ExecutionOutput:
        assert self.transition is not None and self.reference is not None
        output = self.transition.step(now_s, inputs)
        if output.status == "aborted":
            self.phase = "aborted"
            self._abort_detail = output.detail
            self.transition = None
            return ExecutionOutput("aborted", abort_reason=output.detail, detail=output.detail)
        if output.status == "done":
            return self._finish_transition(now_s, state, output)
        return ExecutionOutput(
            self.phase,
            ground=standstill(now_s, output.ground) if output.ground else None,
            setpoint=self._hover(now_s, output.hover_position_m),
            flight_command=self._flight_command(now_s, output),
            progress=self._progress(now_s),
            detail=output.detail,
        )

    def _finish_transition(
        self, now_s: float, state: VehicleState, output: TransitionOutput
    ) -> ExecutionOutput:
        assert self.reference is not None
        kind = output.kind
        self.transition = None
        if self._pending is not None:
            self.reference, self._pending = self._pending, None
            self.engage(state)
            return ExecutionOutput(
                self.phase, progress=self._progress(now_s), detail=f"{kind} done"
            )
        if kind == "takeoff":
            _, top_t = self._climb_top(self._segment())
            self.progress_t_s = top_t
            self.phase = "air"
        else:
            following = self._next_segment()
            if following is None:
                self.phase = "finished"
            else:
                self.segment_index = following.index
                self.progress_t_s = following.start_t_s
                self.phase = "ground"
                if self.mpc is not None:
                    self.mpc.reset()
        return ExecutionOutput(self.phase, progress=self._progress(now_s), detail=f"{kind} done")

    # --- building blocks ----------------------------------------------------------------------

    def _inputs_from(self, state: VehicleState) -> TransitionInputs:
        """Inputs for a transition started inside a cycle: the bridges' part comes next cycle."""
        return TransitionInputs(position_m=state.position_m, velocity_m_s=state.velocity_m_s)

    def _hover(
        self, now_s: float, position: tuple[float, float, float] | None
    ) -> FlightSetpoint | None:
        if position is None:
            return None
        return FlightSetpoint(
            stamp_s=now_s, position_m=position, yaw_rad=self._yaw_rad, source="autonomous"
        )

    def _flight_command(self, now_s: float, output: TransitionOutput) -> FlightCommand | None:
        if output.flight_action is None:
            return None
        self._command_id += 1
        return FlightCommand(
            stamp_s=now_s,
            action=output.flight_action,
            altitude_m=output.altitude_m if output.flight_action == "takeoff" else 0.0,
            command_id=self._command_id,
            deadline_s=output.deadline_s,
        )

    def _progress(self, now_s: float) -> Progress:
        assert self.reference is not None
        reference = self.reference
        remaining = reference.arc_length_m[-1] - reference.arc_length_at(self.progress_t_s)
        return Progress(
            plan_id=reference.plan_id,
            segment_index=self.segment_index,
            distance_to_go_m=max(0.0, float(remaining)),
            eta_s=max(0.0, reference.end_t_s - self.progress_t_s),
            stamp_s=now_s,
        )

    def _replan_check(self, now_s: float, error_m: float, bound_m: float) -> TaskCommand | None:
        """One re-plan request when the error stays above ``bound_m`` long enough."""
        execution = self.config.execution
        if error_m <= bound_m:
            self._error_above_since_s = None
            return None
        if self._error_above_since_s is None:
            self._error_above_since_s = now_s
        if (
            now_s - self._error_above_since_s >= execution.replan_persistence_s
            and now_s - self._last_replan_s >= execution.replan_interval_s
        ):
            self._last_replan_s = now_s
            return TaskCommand(
                action="replan",
                reason=f"tracking error {error_m:.2f} m above {bound_m} m in the {self.phase}",
                stamp_s=now_s,
            )
        return None
