"""The mode gate: the one place that decides who commands the vehicle (design §8).

Modes: ``autonomous`` (control's own tracking), ``manual`` (the RC, through the gate: on the
ground the sticks as ground commands, in the air as the flight controller's pilot-mode sticks,
``manual_flight``), ``hold`` (stop on the
ground, hold position in the air). The gate is pure: the service hands it a snapshot of its
inputs (``GateInputs``) and the operator's requests each cycle, on control's clock, and it
returns a ``GateDecision``. Rules:

- Start in hold: nothing moves before an explicit autonomous request.
- Manual takeover (RC switch auto -> manual, a manual request, or the flight controller
  reporting a pilot mode) switches to manual in the cycle that sees it and emits one
  terminate ``TaskCommand`` for decision.
- Manual needs a live RC: RC lost while manual -> hold, and the failsafe latches.
- Autonomous needs no holding failsafe with its cause present (``failsafe_causes``, from
  ``failsafes.FailsafeMonitor``: stale or implausible state, stale VCU, ...), a trajectory
  that has not expired and, when the RC is watched, a live RC: an input that is stale for its
  timeout or longer -> hold, exactly at the timeout (age >= timeout is stale).
- Re-engaging autonomous needs an explicit request (a ``requested_mode = "autonomous"``
  command, or the RC switch going manual -> auto) while the preconditions hold: no failsafe
  cause present, a trajectory that has not expired and starts near the vehicle, RC not lost,
  the RC switch not at manual. Refused requests keep the mode and say why; a refusal that a
  plan from where the vehicle is would answer (no trajectory, or one that does not start at
  the vehicle) says so too (``GateDecision.refusal``: the service asks decision). For
  ``reengage_ramp_s`` after it, ``is_ramping`` asks for the tighter rate limits of
  ``GroundCommandShaper`` / ``AirSetpointShaper`` so that commands do not step.
- A latched failsafe (``latch_failsafe``: the service latches every holding failsafe; the
  gate latches RC lost in manual itself) holds until an explicit operator action: a manual
  takeover with a live RC, or an autonomous request granted once every cause is gone. Either
  sets ``is_failsafe_acknowledged``, and the service clears the monitor's latched kinds.
- The RC is watched when ``is_rc_required``, or once it has been heard at all; "lost" means
  never heard (when required), stale, or the receiver reports no signal. The mode switch's
  edges are judged between live RC inputs only (a restarted gateway's initial position
  before its first frame is no flip).
- A failsafe landing (``engage_failsafe_landing``: a holding failsafe in the air still
  latched after its hover, and decision's landing plan has come) engages autonomous on
  that plan from hold when every re-engage precondition holds, else it is refused and says
  why (``landing_refused``: the service lands straight down). It is the failsafe's own
  action, not the operator's: the failsafe stays latched (``is_failsafe_landing``), and a
  takeover or a request in the cycle that sees both wins over it.
- The kill switch (``RcInput.is_kill``) on: hold, latched, in any mode; no takeover and no
  re-engage while it is on (a flip of the mode switch meanwhile is not remembered: the
  operator flips it again once the kill switch is off).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal, TypeVar

import numpy as np

from schemas.planning import TaskCommand
from schemas.vehicle import FlightSetpoint, GroundCommand, OperatorModeCommand, RcInput
from schemas.vehicle_description import VehicleDescription
from services.control.config import GateSettings

Mode = Literal["autonomous", "manual", "hold"]
Refusal = Literal["no_trajectory", "off_trajectory"]
"""Why a request for autonomy was refused, where a plan from decision would answer it: there
is no trajectory, or the only problem is that it does not start at the vehicle."""
CommandType = TypeVar("CommandType")


@dataclass(frozen=True)
class GateInputs:
    """What the gate knows at one cycle; times are receive times on control's clock (s).

    ``failsafe_causes``: the holding failsafes whose cause is present (each "kind (why)").

    ``trajectory_end_s``: the last sample's time of the current trajectory on control's clock
    (None: no trajectory); ``trajectory_offset_m``: the vehicle's distance to it (m).
    ``is_flight_controller_manual``: the FCS bridge reports a pilot-selected mode.
    """

    failsafe_causes: tuple[str, ...] = ()
    rc: RcInput | None = None
    rc_received_s: float | None = None
    trajectory_end_s: float | None = None
    trajectory_offset_m: float | None = None
    is_flight_controller_manual: bool = False


@dataclass(frozen=True)
class GateDecision:
    """The gate's verdict for one cycle: who commands, why, and what to tell decision."""

    mode: Mode
    reason: str
    is_failsafe_latched: bool
    is_ramping: bool
    is_changed: bool
    terminate_task: TaskCommand | None = None
    is_failsafe_acknowledged: bool = False
    is_takeover: bool = False
    refusal: Refusal | None = None
    """A request for autonomy was refused in this cycle for want of a plan from here (None:
    granted, not asked for, or refused for another reason)."""
    is_failsafe_landing: bool = False
    """Autonomous on a failsafe's landing plan (``engage_failsafe_landing``), still latched."""
    landing_refused: str | None = None
    """Why a failsafe landing could not be engaged in this cycle (None: it was not asked for,
    or it was engaged)."""
    answered: OperatorModeCommand | None = None
    """The newest operator request decided so far (in this cycle or before)."""


class ModeGate:
    """Decides the commanding source each cycle from its inputs and the operator's requests."""

    def __init__(self, settings: GateSettings) -> None:
        self.settings = settings
        self.mode: Mode = "hold"
        self.reason = "waiting for an autonomous request"
        self.is_failsafe_latched = False
        self._ramp_until_s = -np.inf
        self._previous_switch: str | None = None
        self._previous_flight_controller_manual = False
        self._requests: list[OperatorModeCommand] = []
        self._answered: OperatorModeCommand | None = None
        self._pending_latch: str | None = None
        self._pending_landing: str | None = None
        self.is_failsafe_landing = False

    def request(self, command: OperatorModeCommand) -> None:
        """Queue an operator's mode request; the next ``step`` decides on it."""
        self._requests.append(command)

    def note(self, text: str) -> None:
        """Add ``text`` to the current reason (what the operator sees), e.g. an ignored switch;
        once (a switch flipped to and fro many times does not grow the reason)."""
        if text not in self.reason:
            self.reason = f"{self.reason}; {text}"

    def latch_failsafe(self, reason: str) -> None:
        """Latch the failsafe (e.g. an aborted transition): hold until an operator's action."""
        self._pending_latch = reason

    def engage_failsafe_landing(self, reason: str) -> None:
        """Fly the current trajectory (decision's landing plan) for a latched failsafe in the
        air: the next ``step`` engages it from hold, or says why not (module docstring)."""
        self._pending_landing = reason

    @property
    def is_landing_pending(self) -> bool:
        """A failsafe landing the next ``step`` is to engage."""
        return self._pending_landing is not None

    # --- freshness ---------------------------------------------------------------------------

    def _is_stale(self, received_s: float | None, timeout_s: float, now_s: float) -> bool:
        return received_s is None or now_s - received_s >= timeout_s

    def rc_loss(self, inputs: GateInputs, now_s: float) -> str | None:
        """Why the RC counts as lost in the current mode (manual needs it even when it is not
        required), or None: the ``rc_loss`` failsafe's cause."""
        if self.mode == "manual":
            return self._manual_rc_problem(inputs, now_s)
        return self._rc_problem(inputs, now_s)

    def _rc_problem(self, inputs: GateInputs, now_s: float) -> str | None:
        """Why the RC counts as lost, or None when it is live or not watched."""
        if inputs.rc is None:
            return "RC never heard" if self.settings.is_rc_required else None
        if self._is_stale(inputs.rc_received_s, self.settings.rc_timeout_s, now_s):
            return f"RC stale (timeout {self.settings.rc_timeout_s} s)"
        if not inputs.rc.is_signal_ok:
            return "RC receiver reports signal lost"
        return None

    def _manual_rc_problem(self, inputs: GateInputs, now_s: float) -> str | None:
        """Manual needs a live RC whether or not it is required for autonomy."""
        if inputs.rc is None:
            return "RC never heard"
        return self._rc_problem(inputs, now_s)

    def _autonomy_problem(self, inputs: GateInputs, now_s: float) -> str | None:
        """Why autonomy cannot continue now (the trajectory, failsafes, the RC: every problem
        there is), or None."""
        problems = []
        if inputs.trajectory_end_s is None:
            problems.append("no trajectory")
        elif now_s - inputs.trajectory_end_s >= self.settings.trajectory_timeout_s:
            problems.append(f"trajectory expired (timeout {self.settings.trajectory_timeout_s} s)")
        problems.extend(f"failsafe {cause}" for cause in inputs.failsafe_causes)
        rc_problem = self._rc_problem(inputs, now_s)
        if rc_problem is not None and not any(
            c.startswith("rc_loss") for c in inputs.failsafe_causes
        ):
            problems.append(rc_problem)
        return "; ".join(problems) if problems else None

    def _reengage_problem(self, inputs: GateInputs, now_s: float) -> str | None:
        """Why an autonomous request must be refused now, or None."""
        if inputs.rc is not None and inputs.rc.mode_switch == "manual":
            return "RC switch at manual"
        problem = self._autonomy_problem(inputs, now_s)
        if problem is not None:
            return problem
        return self._offset_problem(inputs)

    def _offset_problem(self, inputs: GateInputs) -> str | None:
        """Why the trajectory does not start at the vehicle, or None."""
        offset = inputs.trajectory_offset_m
        if offset is None or offset > self.settings.reengage_max_offset_m:
            return (
                f"trajectory does not start at the vehicle (offset {offset} m > "
                f"{self.settings.reengage_max_offset_m} m)"
            )
        return None

    def _refusal(self, inputs: GateInputs, problem: str) -> Refusal | None:
        """What a plan from here would answer of the refusal for ``problem``, if anything."""
        if inputs.trajectory_end_s is None:
            return "no_trajectory"
        if problem == self._offset_problem(inputs):
            return "off_trajectory"
        return None

    # --- the decision ------------------------------------------------------------------------

    def step(self, now_s: float, inputs: GateInputs) -> GateDecision:
        """Decide the mode for the cycle at ``now_s`` (s) from ``inputs`` and queued requests."""
        previous_mode = self.mode
        terminate: TaskCommand | None = None
        is_acknowledged = False
        refusal: Refusal | None = None
        landing_refused: str | None = None
        landing, self._pending_landing = self._pending_landing, None
        takeover_reason = self._takeover_reason(inputs)
        reengage_requested = self._switch_went_auto(inputs)
        for command in self._requests:
            if command.requested_mode == "manual":
                takeover_reason = takeover_reason or f"manual requested by {command.operator}"
            elif command.requested_mode == "autonomous":
                reengage_requested = True
            else:
                takeover_reason = None
                reengage_requested = False
                self._set("hold", f"hold requested by {command.operator}")
        if self._requests:
            self._answered = self._requests[-1]
        self._requests.clear()
        self._remember_edges(inputs)

        if self._pending_latch is not None:
            self.is_failsafe_latched = True
            self._set("hold", f"failsafe: {self._pending_latch}")
            self._pending_latch = None

        if inputs.rc is not None and inputs.rc.is_kill:
            takeover_reason = None
            reengage_requested = False
            landing = None
            reason = "failsafe: kill_switch: kill switch on (motors stopped)"
            if self.mode != "hold" or not self.is_failsafe_latched or self.reason != reason:
                self.is_failsafe_latched = True
                self._set("hold", reason)

        if takeover_reason is not None and self.mode != "manual":
            rc_problem = self._manual_rc_problem(inputs, now_s)
            if rc_problem is None:
                self.is_failsafe_latched = False
                is_acknowledged = True
                self._set("manual", f"manual takeover: {takeover_reason}")
            else:
                self._set("hold", f"manual takeover without RC: {rc_problem}")
            # Decision is told on every takeover: a task held by a stale input is still alive.
            terminate = TaskCommand(
                action="terminate", reason=f"manual takeover: {takeover_reason}", stamp_s=now_s
            )
        elif reengage_requested and (self.mode != "autonomous" or self.is_failsafe_landing):
            # During a failsafe landing the request acknowledges the failsafe: the landing
            # goes on as the operator's autonomy, and no latched hold follows on the ground.
            problem = self._reengage_problem(inputs, now_s)
            if problem is None:
                # The request is the explicit re-engage: it clears the latched failsafes.
                is_acknowledged = True
                self.is_failsafe_latched = False
                self._set("autonomous", "autonomous engaged on request")
                self._ramp_until_s = now_s + self.settings.reengage_ramp_s
            else:
                self.reason = f"autonomous refused: {problem}"
                refusal = self._refusal(inputs, problem)
        elif landing is not None and self.mode == "hold":
            problem = self._reengage_problem(inputs, now_s)
            if problem is None:
                # The failsafe's own action: it stays latched, nothing is acknowledged.
                self._set("autonomous", f"failsafe landing: {landing}", is_failsafe_landing=True)
                self._ramp_until_s = now_s + self.settings.reengage_ramp_s
            else:
                landing_refused = problem
                self.reason = f"failsafe landing refused: {problem}"

        if self.mode == "autonomous":
            problem = self._autonomy_problem(inputs, now_s)
            if problem is not None:
                self._set("hold", problem)
        elif self.mode == "manual":
            rc_problem = self._manual_rc_problem(inputs, now_s)
            if rc_problem is not None:
                self.is_failsafe_latched = True
                self._set("hold", f"failsafe: {rc_problem} in manual")

        return GateDecision(
            mode=self.mode,
            reason=self.reason,
            is_failsafe_latched=self.is_failsafe_latched,
            is_ramping=self.mode == "autonomous" and now_s < self._ramp_until_s,
            is_changed=self.mode != previous_mode,
            terminate_task=terminate,
            is_failsafe_acknowledged=is_acknowledged,
            is_takeover=terminate is not None,
            refusal=refusal,
            is_failsafe_landing=self.is_failsafe_landing,
            landing_refused=landing_refused,
            answered=self._answered,
        )

    def _set(self, mode: Mode, reason: str, is_failsafe_landing: bool = False) -> None:
        self.mode = mode
        self.reason = reason
        self.is_failsafe_landing = is_failsafe_landing

    def _takeover_reason(self, inputs: GateInputs) -> str | None:
        """A takeover is an edge: the RC switch or the flight controller going to manual."""
        switch = _live_switch(inputs)
        if switch == "manual" and self._previous_switch != "manual":
            return "RC switch to manual"
        if inputs.is_flight_controller_manual and not self._previous_flight_controller_manual:
            return "pilot mode selected on the flight controller"
        return None

    def _switch_went_auto(self, inputs: GateInputs) -> bool:
        return _live_switch(inputs) == "auto" and self._previous_switch == "manual"

    def _remember_edges(self, inputs: GateInputs) -> None:
        switch = _live_switch(inputs)
        if switch is not None:
            self._previous_switch = switch
        self._previous_flight_controller_manual = inputs.is_flight_controller_manual


def _live_switch(inputs: GateInputs) -> str | None:
    """The mode switch's position when the RC is live (None otherwise). Edges are judged
    between live positions only: a gateway keeps the last live position through a loss, but
    a restarted one reports its initial "auto" until its first frame, which would otherwise
    be a manual -> auto -> manual flip of a switch nobody touched (docs/rc_gateway.md)."""
    if inputs.rc is None or not inputs.rc.is_signal_ok:
        return None
    return inputs.rc.mode_switch


def route(
    decision: GateDecision, producers: Mapping[Mode, Callable[[], CommandType]]
) -> CommandType:
    """Build the command of the deciding source only: the others are never even computed."""
    return producers[decision.mode]()


def _limit(target: float, previous: float, max_step: float) -> float:
    return previous + float(np.clip(target - previous, -max_step, max_step))


class GroundCommandShaper:
    """Rate-limits successive ground commands: the vehicle's limits, tighter while ramping.

    The target speed may rise at ``max_acceleration_m_s2`` and fall at
    ``max_deceleration_m_s2`` (the motor's; hard stops are the brake's job), the steering
    change at ``max_steering_rate_rad_s``, all from the vehicle's ``ground`` limits.
    Hold commands pass unchanged (braking at once is the safe thing) but are remembered, so
    that a later autonomous command starts from them. ``steering_angle_rad`` is the last
    command's steering (rad; 0 before any): a hold keeps it, so a stop in a curve stays on
    its line instead of straightening the wheels and running wide.
    """

    def __init__(self, vehicle: VehicleDescription, gate: GateSettings) -> None:
        self.limits = vehicle.ground
        self.gate = gate
        self._previous: GroundCommand | None = None

    def shape(self, command: GroundCommand, dt_s: float, is_ramping: bool) -> GroundCommand:
        """``command`` limited in speed and steering change over ``dt_s`` (s) since the last."""
        previous = self._previous
        if previous is not None and command.source != "hold" and dt_s > 0.0:
            rising = command.target_speed_m_s >= previous.target_speed_m_s
            acceleration = (
                self.gate.reengage_acceleration_m_s2
                if is_ramping
                else self.limits.max_acceleration_m_s2
                if rising
                else self.limits.max_deceleration_m_s2
            )
            steering_rate = (
                self.gate.reengage_steering_rate_rad_s
                if is_ramping
                else self.limits.max_steering_rate_rad_s
            )
            command = GroundCommand(
                stamp_s=command.stamp_s,
                target_speed_m_s=_limit(
                    command.target_speed_m_s, previous.target_speed_m_s, acceleration * dt_s
                ),
                steering_angle_rad=_limit(
                    command.steering_angle_rad, previous.steering_angle_rad, steering_rate * dt_s
                ),
                gear=command.gear,
                is_drive_enabled=command.is_drive_enabled,
                brake_fraction=command.brake_fraction,
                source=command.source,
            )
        self._previous = command
        return command

    @property
    def steering_angle_rad(self) -> float:
        return self._previous.steering_angle_rad if self._previous is not None else 0.0


class AirSetpointShaper:
    """While ramping, moves the setpoint from the last one at most ``reengage_air_speed_m_s``."""

    def __init__(self, gate: GateSettings) -> None:
        self.gate = gate
        self._previous: FlightSetpoint | None = None

    def reset(self, position_m: tuple[float, float, float]) -> None:
        """Start the next ramp where the vehicle is (m): called when autonomy (re-)engages."""
        self._previous = FlightSetpoint(stamp_s=0.0, position_m=position_m)

    def shape(self, setpoint: FlightSetpoint, dt_s: float, is_ramping: bool) -> FlightSetpoint:
        """``setpoint`` with its position step over ``dt_s`` (s) limited while ramping."""
        previous = self._previous
        if is_ramping and previous is not None and dt_s > 0.0:
            start = np.asarray(previous.position_m)
            step = np.asarray(setpoint.position_m) - start
            max_step = self.gate.reengage_air_speed_m_s * dt_s
            length = float(np.linalg.norm(step))
            if length > max_step:
                step *= max_step / length
                setpoint = FlightSetpoint(
                    stamp_s=setpoint.stamp_s,
                    position_m=tuple(float(value) for value in start + step),  # type: ignore[arg-type]
                    velocity_m_s=tuple(float(value) for value in step / dt_s),  # type: ignore[arg-type]
                    yaw_rad=setpoint.yaw_rad,
                    source=setpoint.source,
                )
        self._previous = setpoint
        return setpoint
