"""Take-off and landing as small state machines: one step at a time, each with a timeout.

Take-off (at the take-off point, design §8, issue 6): ``stop`` (brake until standing),
``park`` (gear to park, drive disabled), ``guided`` (flight controller to GUIDED), ``arm``,
``climb`` (take off to the planned height); then the air trajectory is followed.
Landing: ``approach`` (hover over the landing point until there and slow), ``land`` (LAND,
until the flight controller reports on the ground), ``disarm`` (until disarmed), ``drive``
(gear to drive, drive enabled); then the ground trajectory is followed.

A take-off is refused before its rotors turn: while ``TransitionInputs.takeoff_refusal``
says why (a motor fault raised), the steps up to arming abort at once with that reason
instead of going on.

Each step's flight action is sent once, when the step is entered (the FCS bridge retries a
command against its acknowledgement itself), with the step's timeout as its deadline: the
bridge drops or stops it when this machine stops waiting for it. A step that is not done
``timeout`` seconds after it was entered (age >= timeout) aborts the machine: the caller holds
(stop on the ground, hover in the air) and reports the step that failed. A finished or aborted
machine stays so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from schemas.vehicle import FlightAction, Gear
from services.control.config import TransitionSettings

Status = Literal["running", "done", "aborted"]


@dataclass(frozen=True)
class TransitionInputs:
    """What the machines look at: state (ENU m, m/s) and the bridges' reports (None: none)."""

    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    gear: Gear | None = None
    is_drive_enabled: bool | None = None
    flight_mode: str | None = None
    is_armed: bool | None = None
    landed_state: str | None = None
    takeoff_refusal: str | None = None
    """Why the rotors must not be armed for a take-off now (None: nothing against it)."""


@dataclass(frozen=True)
class GroundDemand:
    """What the wheels must do during a step: stand still with this gear and drive state."""

    gear: Gear
    is_drive_enabled: bool
    brake_fraction: float = 1.0


@dataclass(frozen=True)
class Step:
    """One step: its name, timeout (s), action on entry, and when it is done."""

    name: str
    timeout_s: float
    is_done: Callable[[TransitionInputs], bool]
    action: FlightAction | None = None
    ground: GroundDemand | None = None
    hover_position_m: tuple[float, float, float] | None = None
    is_refusable: bool = False
    """A take-off step before the rotors turn: aborts on ``takeoff_refusal``."""


@dataclass(frozen=True)
class TransitionOutput:
    """One cycle of a machine: status, current (or failed) step, what to command now.

    ``flight_action`` is set only in the cycle a step is entered, with ``deadline_s``, when
    the step times out (s, the machine's clock); ``ground`` and ``hover_position_m`` hold for
    as long as the step runs.
    """

    kind: Literal["takeoff", "landing"]
    status: Status
    step: str
    detail: str
    flight_action: FlightAction | None = None
    altitude_m: float = 0.0
    deadline_s: float = 0.0
    ground: GroundDemand | None = None
    hover_position_m: tuple[float, float, float] | None = None


class Transition:
    """Runs ``steps`` in order from ``start_s`` (s); ``step`` advances it one cycle."""

    def __init__(
        self,
        kind: Literal["takeoff", "landing"],
        steps: list[Step],
        start_s: float,
        altitude_m: float = 0.0,
    ) -> None:
        if not steps:
            raise ValueError("a transition needs at least one step")
        self.kind = kind
        self.steps = steps
        self.altitude_m = altitude_m
        self.index = 0
        self.status: Status = "running"
        self._entered_s = start_s
        self._is_action_pending = True
        self._final: TransitionOutput | None = None

    def step(self, now_s: float, inputs: TransitionInputs) -> TransitionOutput:
        """Advance at most one step at ``now_s`` (s) and say what to command."""
        if self._final is not None:
            return self._final
        step = self.steps[self.index]
        if step.is_done(inputs):
            self.index += 1
            if self.index == len(self.steps):
                self.status = "done"
                self._final = TransitionOutput(self.kind, "done", step.name, f"{self.kind} done")
                return self._final
            step = self.steps[self.index]
            self._entered_s = now_s
            self._is_action_pending = True
        elif now_s - self._entered_s >= step.timeout_s:
            return self._abort(
                step, f"{self.kind} step {step.name} timed out after {step.timeout_s} s"
            )
        if step.is_refusable and inputs.takeoff_refusal is not None:
            return self._abort(
                step, f"{self.kind} refused at step {step.name}: {inputs.takeoff_refusal}"
            )
        action = step.action if self._is_action_pending else None
        self._is_action_pending = False
        return TransitionOutput(
            self.kind,
            "running",
            step.name,
            f"{self.kind}: {step.name}",
            flight_action=action,
            altitude_m=self.altitude_m,
            deadline_s=self._entered_s + step.timeout_s,
            ground=step.ground,
            hover_position_m=step.hover_position_m,
        )

    def _abort(self, step: Step, detail: str) -> TransitionOutput:
        self.status = "aborted"
        self._final = TransitionOutput(self.kind, "aborted", step.name, detail)
        return self._final


def _horizontal_distance(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return float(np.hypot(a[0] - b[0], a[1] - b[1]))


def takeoff(
    settings: TransitionSettings,
    takeoff_point_m: tuple[float, float, float],
    altitude_m: float,
    start_s: float,
) -> Transition:
    """The take-off machine: stop, park, GUIDED, arm, climb to ``altitude_m`` (world z, m)
    over ``takeoff_point_m``; the climb streams that point as the setpoint too, so that the
    flight controller has a target the moment it leaves the ground."""
    climb_target = (takeoff_point_m[0], takeoff_point_m[1], altitude_m)
    standing = GroundDemand(gear="drive", is_drive_enabled=True)
    parked = GroundDemand(gear="park", is_drive_enabled=False)
    steps = [
        Step(
            "stop",
            settings.stop_timeout_s,
            lambda i: float(np.linalg.norm(i.velocity_m_s)) <= settings.stopped_speed_m_s,
            ground=standing,
            is_refusable=True,
        ),
        Step(
            "park",
            settings.park_timeout_s,
            lambda i: i.gear == "park" and i.is_drive_enabled is False,
            ground=parked,
            is_refusable=True,
        ),
        Step(
            "guided",
            settings.guided_timeout_s,
            lambda i: i.flight_mode == "GUIDED",
            action="guided",
            ground=parked,
            is_refusable=True,
        ),
        Step(
            "arm",
            settings.arm_timeout_s,
            lambda i: i.is_armed is True,
            "arm",
            parked,
            is_refusable=True,
        ),
        Step(
            "climb",
            settings.climb_timeout_s,
            lambda i: i.position_m[2] >= altitude_m - settings.altitude_tolerance_m,
            action="takeoff",
            ground=parked,
            hover_position_m=climb_target,
        ),
    ]
    return Transition("takeoff", steps, start_s, altitude_m)


def landing(
    settings: TransitionSettings,
    landing_point_m: tuple[float, float, float],
    hover_altitude_m: float,
    start_s: float,
) -> Transition:
    """The landing machine: approach over ``landing_point_m`` at ``hover_altitude_m`` (m),
    LAND, wait for disarmed, then gear to drive with drive enabled."""
    parked = GroundDemand(gear="park", is_drive_enabled=False)
    driving = GroundDemand(gear="drive", is_drive_enabled=True)
    above = (landing_point_m[0], landing_point_m[1], hover_altitude_m)

    def is_over_landing_point(inputs: TransitionInputs) -> bool:
        horizontal_speed = float(np.hypot(inputs.velocity_m_s[0], inputs.velocity_m_s[1]))
        return (
            _horizontal_distance(inputs.position_m, landing_point_m)
            <= settings.approach_tolerance_m
            and horizontal_speed <= settings.approach_speed_tolerance_m_s
        )

    steps = [
        Step(
            "approach",
            settings.approach_timeout_s,
            is_over_landing_point,
            ground=parked,
            hover_position_m=above,
        ),
        Step(
            "land",
            settings.land_timeout_s,
            lambda i: i.landed_state == "on_ground",
            action="land",
            ground=parked,
        ),
        Step(
            "disarm",
            settings.disarm_timeout_s,
            lambda i: i.is_armed is False,
            action="disarm",
            ground=parked,
        ),
        Step(
            "drive",
            settings.drive_enable_timeout_s,
            lambda i: i.gear == "drive" and i.is_drive_enabled is True,
            ground=driving,
        ),
    ]
    return Transition("landing", steps, start_s)
