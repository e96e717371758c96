"""Control's failsafes: what control knows each cycle in, the failsafes raised and cleared out.

Every kind (``schemas.vehicle.FailsafeKind``) has a cause that is present or not at each
cycle, a threshold or timeout (``FailsafeSettings``, the gate's for the RC) and an action,
picked when it is raised from where the vehicle is (ground or air). Rules:

- A cause that appears raises its kind once (a ``FailsafeEvent`` "raised").
- A kind whose action holds the vehicle (``stop``, ``hold``, ``land`` now) is latched: it
  stays raised after its cause is gone, until ``acknowledge``: an operator's autonomous
  request once every cause is gone, or a manual takeover (the pilot takes responsibility;
  kinds whose cause persists then stay raised, unlatched, until it goes). The others
  (``continue``, ``return``, battery low's ``land`` plan request) clear with their cause,
  except ``motor_fault`` (``ALWAYS_LATCHED``): a motor that faulted stays suspect after its
  ESC cooled or it turned again, so it stays raised until acknowledged even where it only
  reports (on the ground).
- The feeds that move the vehicle are judged by their sender's clock (``landlib.freshness``):
  the vehicle state and the VCU bridge's state are stale when their newest stamp is as old
  as the timeout (age >= timeout), so a backlog delivered after a freeze does not count as
  fresh; their absence since control's start counts as stale too. The flight controller
  (the FCS bridge's state, once heard connected) and the ground station's heartbeat (once
  heard) are links: judged by their silence (receive time) and, for the flight controller,
  the bridge's own ``is_connected``.
- ``loop_overrun``, ``transition_aborted`` and ``internal_error`` are momentary causes:
  raised and latched at once, their cause gone by the next cycle.

Pure: the service passes every input and the time (s, control's clock) and acts on the
events and on ``causes`` (the gate's reasons to refuse or leave autonomy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from landlib.freshness import StampAge
from schemas.vehicle import (
    ActuatorHealth,
    FailsafeAction,
    FailsafeEvent,
    FailsafeKind,
    FlightState,
    GroundState,
    VehicleState,
)
from services.control.config import FailsafeSettings

SERVICE = "control"
NOT_LATCHED: frozenset[FailsafeAction] = frozenset({"continue", "return"})
"""Actions that let autonomy go on: their failsafes clear with their cause."""
ALWAYS_LATCHED: frozenset[FailsafeKind] = frozenset({"motor_fault"})
"""Kinds latched whatever their action: they clear only by an operator's acknowledgement."""
LANDING_KINDS: frozenset[FailsafeKind] = frozenset({"motor_fault"})
"""Kinds whose cause, persisting, does not stop the failsafe landing: the landing is their
remedy (a motor fault: the vehicle still flies, and decision's landing at a safe point beats
straight down, which may be over the river)."""


@dataclass(frozen=True)
class FailsafeInputs:
    """What control knows at one cycle (times in s on control's clock).

    ``*_received_s``: when the latest message arrived (None: never); ``loop_gap_s``: the time
    since the previous cycle; ``rc_problem``: the gate's verdict on the RC (None: live or not
    watched); ``is_manual``: the gate is in manual; ``is_kill``: the RC's kill switch is on;
    ``is_executing``: following a trajectory in the ground or air phase;
    ``remaining_m``: execution's distance to go; ``tracking_error_m``: its error (None: not
    tracking); ``commanded_speed_m_s``: the speed control commands; ``actuators``: the FCS
    bridge's latest ESC and motor verdicts (None: none heard).
    """

    now_s: float
    is_airborne: bool = False
    loop_gap_s: float | None = None
    state: VehicleState | None = None
    state_received_s: float | None = None
    ground: GroundState | None = None
    ground_received_s: float | None = None
    flight: FlightState | None = None
    flight_received_s: float | None = None
    gcs_received_s: float | None = None
    rc_problem: str | None = None
    is_manual: bool = False
    is_kill: bool = False
    is_executing: bool = False
    remaining_m: float | None = None
    tracking_error_m: float | None = None
    commanded_speed_m_s: float = 0.0
    actuators: ActuatorHealth | None = None


@dataclass
class Raised:
    """One raised failsafe: its action, whether latched, why, and whether its cause is still
    present."""

    action: FailsafeAction
    is_holding: bool
    is_latched: bool
    detail: str
    is_cause_present: bool = True


@dataclass
class _Progress:
    reference_m: float | None = None
    since_s: float = 0.0


@dataclass
class _Battery:
    is_low: bool = False
    is_critical: bool = False


@dataclass
class _Feeds:
    state: StampAge
    ground: StampAge


class FailsafeMonitor:
    """Raises and clears control's failsafes from each cycle's ``FailsafeInputs``."""

    def __init__(self, settings: FailsafeSettings, period_s: float) -> None:
        """``period_s``: control's loop period (s)."""
        self.settings = settings
        self.period_s = period_s
        self.raised: dict[FailsafeKind, Raised] = {}
        self._started_s: float | None = None
        self._feeds = _Feeds(
            StampAge(settings.clock_drift_allowance), StampAge(settings.clock_drift_allowance)
        )
        self._is_flight_controller_heard = False
        self._is_gcs_heard = False
        self._previous_state: VehicleState | None = None
        self._faults_since_s: float | None = None
        self._motor_faults_since_s: float | None = None
        self._progress = _Progress()
        self._tracking_above_since_s: float | None = None
        self._battery = _Battery()
        self._is_manual = False

    # --- what the gate and the service ask ---------------------------------------------------

    @property
    def kinds(self) -> list[FailsafeKind]:
        """The raised kinds, in ``FailsafeKind``'s order of raising."""
        return list(self.raised)

    @property
    def is_latched(self) -> bool:
        """Whether any raised failsafe is latched."""
        return any(raised.is_latched for raised in self.raised.values())

    def causes(self, is_landing: bool = False) -> tuple[str, ...]:
        """Why autonomy cannot run now: the holding failsafes whose cause is present (while
        the failsafe landing is to be flown or flying, ``is_landing``: not ``LANDING_KINDS``)."""
        return tuple(
            f"{kind} ({raised.detail})"
            for kind, raised in self.raised.items()
            if raised.is_cause_present
            and raised.is_holding
            and not (is_landing and kind in LANDING_KINDS)
        )

    def acknowledge(self, now_s: float, is_takeover: bool) -> list[FailsafeEvent]:
        """The operator's explicit action: clear every latched failsafe whose cause is gone;
        a takeover (``is_takeover``) also unlatches those whose cause persists."""
        events = []
        for kind, raised in list(self.raised.items()):
            if not raised.is_latched:
                continue
            if not raised.is_cause_present:
                events.append(self._clear(kind, now_s, "cleared by the operator"))
            elif is_takeover:
                raised.is_latched = False
        return events

    def report(
        self, kind: FailsafeKind, detail: str, now_s: float, is_airborne: bool
    ) -> list[FailsafeEvent]:
        """A momentary failsafe found outside the monitor (a transition aborted, an internal
        error): raised and latched; its cause is gone by the next ``update``."""
        return self._apply({kind: detail}, (kind,), now_s, is_airborne)

    # --- one cycle ---------------------------------------------------------------------------

    def update(self, inputs: FailsafeInputs) -> list[FailsafeEvent]:
        """Judge every kind at ``inputs.now_s``; the events of the kinds raised or cleared."""
        now_s = inputs.now_s
        if self._started_s is None:
            self._started_s = now_s
        self._is_manual = inputs.is_manual
        causes: dict[FailsafeKind, str | None] = {
            "rc_loss": inputs.rc_problem,
            "kill_switch": "kill switch on" if inputs.is_kill else None,
            "gcs_link_loss": self._gcs(inputs),
            "flight_controller_loss": self._flight_controller(inputs),
            "vcu_timeout": self._vcu_timeout(inputs),
            "vcu_fault": self._vcu_fault(inputs),
            "motor_fault": self._motor_fault(inputs),
            "state_invalid": self._state(inputs),
            "no_progress": self._no_progress(inputs),
            "tracking_error": self._tracking_error(inputs),
            "loop_overrun": self._loop_overrun(inputs),
        }
        causes.update(self._batteries(inputs))
        watched = tuple(causes) + ("transition_aborted", "internal_error")
        present = {kind: detail for kind, detail in causes.items() if detail is not None}
        return self._apply(present, watched, now_s, inputs.is_airborne)

    def _apply(
        self,
        present: dict[FailsafeKind, str],
        watched: tuple[FailsafeKind, ...],
        now_s: float,
        is_airborne: bool,
    ) -> list[FailsafeEvent]:
        events = []
        for kind in watched:
            detail = present.get(kind)
            raised = self.raised.get(kind)
            if detail is not None and raised is None:
                action = self.action(kind, is_airborne)
                # Battery low's "land" asks decision for a landing plan: autonomy goes on.
                is_holding = action not in NOT_LATCHED and kind != "battery_low"
                is_latched = is_holding or kind in ALWAYS_LATCHED
                self.raised[kind] = Raised(action, is_holding, is_latched, detail)
                events.append(self._event(kind, "raised", now_s))
            elif detail is not None and raised is not None:
                raised.is_cause_present = True
                raised.detail = detail
            elif raised is not None:
                raised.is_cause_present = False
                if not raised.is_latched:
                    events.append(self._clear(kind, now_s, "cause gone"))
        return events

    def action(self, kind: FailsafeKind, is_airborne: bool) -> FailsafeAction:
        """What ``kind`` does, on the ground or in the air."""
        settings = self.settings
        ground: FailsafeAction
        air: FailsafeAction
        match kind:
            case "gcs_link_loss":
                ground = air = settings.gcs_action
            case "flight_controller_loss":
                ground, air = settings.flight_controller_ground, settings.flight_controller_air
            case "vcu_timeout" | "vcu_fault":
                ground, air = "stop", "continue"
            case "motor_fault":
                ground, air = settings.motor_fault_ground, settings.motor_fault_air
            case "state_invalid":
                ground, air = "stop", settings.state_air
            case "battery_low":
                ground, air = "return", "land"
            case "battery_critical":
                ground, air = "stop", "land"
            case "no_progress" | "tracking_error":
                ground, air = "stop", "hold"
            case "kill_switch":
                ground = air = "kill"
            case "rc_loss":
                # In manual in the air the pilot is gone: hover, then land (the service
                # waits ``rc_loss_air_hover_s``); in autonomy the RC is only watched.
                ground, air = "hold", "land" if self._is_manual else "hold"
            case _:
                ground = air = "hold"
        return air if is_airborne else ground

    def _event(self, kind: FailsafeKind, state: str, now_s: float) -> FailsafeEvent:
        raised = self.raised[kind]
        return FailsafeEvent(
            stamp_s=max(0.0, now_s),
            service=SERVICE,
            kind=kind,
            state=state,  # type: ignore[arg-type]
            action=raised.action,
            detail=raised.detail[:4000],
            is_latched=raised.is_latched,
        )

    def _clear(self, kind: FailsafeKind, now_s: float, why: str) -> FailsafeEvent:
        raised = self.raised[kind]
        raised.detail = f"{why} (was: {raised.detail})"[:4000]
        event = self._event(kind, "cleared", now_s)
        del self.raised[kind]
        return event

    # --- the kinds ---------------------------------------------------------------------------

    def _since_start_s(self, now_s: float) -> float:
        assert self._started_s is not None
        return now_s - self._started_s

    def _feed_age_s(
        self, age: StampAge, stamp_s: float | None, received_s: float | None, now_s: float
    ) -> float:
        """The age (s) of a feed's newest message by its sender's clock; time since start
        when it was never heard."""
        if stamp_s is None or received_s is None:
            return self._since_start_s(now_s)
        age.observe(stamp_s, received_s)
        return age.age_s(stamp_s, now_s)

    def _gcs(self, inputs: FailsafeInputs) -> str | None:
        if inputs.gcs_received_s is None:
            return None
        timeout = self.settings.gcs_timeout_s
        if inputs.now_s - inputs.gcs_received_s >= timeout:
            return f"no ground-station heartbeat for {timeout} s"
        return None

    def _flight_controller(self, inputs: FailsafeInputs) -> str | None:
        flight = inputs.flight
        if flight is not None and flight.is_connected:
            self._is_flight_controller_heard = True
        if not self._is_flight_controller_heard or flight is None:
            return None
        timeout = self.settings.flight_controller_timeout_s
        # By receive time: the bridge judges the autopilot's heartbeat by its own clock
        # (is_connected), and it may run on another clock than control (real time beside a
        # sped-up simulation); a backlog after a freeze of control is a loop overrun anyway.
        received_s = inputs.flight_received_s
        age = 0.0 if received_s is None else inputs.now_s - received_s
        if age >= timeout:
            return f"flight controller state {age:.2f} s old (timeout {timeout} s)"
        if not flight.is_connected:
            return "the FCS bridge lost the flight controller"
        return None

    def _vcu_timeout(self, inputs: FailsafeInputs) -> str | None:
        ground = inputs.ground
        timeout = self.settings.vcu_timeout_s
        age = self._feed_age_s(
            self._feeds.ground,
            ground.stamp_s if ground is not None else None,
            inputs.ground_received_s,
            inputs.now_s,
        )
        if age < timeout:
            return None
        if ground is None:
            return f"VCU status never heard (timeout {timeout} s)"
        return f"VCU status {age:.2f} s old (timeout {timeout} s)"

    def _vcu_fault(self, inputs: FailsafeInputs) -> str | None:
        ground = inputs.ground
        if ground is None or not ground.fault_codes:
            self._faults_since_s = None
            return None
        if self._faults_since_s is None:
            self._faults_since_s = inputs.now_s
        if inputs.now_s - self._faults_since_s >= self.settings.vcu_fault_timeout_s:
            return "VCU faults: " + ", ".join(ground.fault_codes)
        return None

    def _motor_fault(self, inputs: FailsafeInputs) -> str | None:
        """Motors the FCS bridge finds faulty (``bridges/actuators``), for the persistence
        time. The record's own silence is not judged here: the same bridge publishes the
        flight state beside it, whose silence is ``flight_controller_loss``."""
        actuators = inputs.actuators
        if actuators is None or not actuators.faulty:
            self._motor_faults_since_s = None
            return None
        if self._motor_faults_since_s is None:
            self._motor_faults_since_s = inputs.now_s
        if inputs.now_s - self._motor_faults_since_s < self.settings.motor_fault_persistence_s:
            return None
        reasons = [
            f"{motor.name} {motor.verdict} ({motor.reason})"
            for motor in actuators.motors
            if motor.verdict != "ok"
        ]
        return "motor faults: " + ", ".join(reasons)

    def _state(self, inputs: FailsafeInputs) -> str | None:
        state = inputs.state
        timeout = self.settings.state_timeout_s
        age = self._feed_age_s(
            self._feeds.state,
            state.stamp_s if state is not None else None,
            inputs.state_received_s,
            inputs.now_s,
        )
        if state is None:
            return f"vehicle state never heard (timeout {timeout} s)" if age >= timeout else None
        if age >= timeout:
            return f"vehicle state {age:.2f} s old (timeout {timeout} s)"
        return self._implausible(state)

    def _implausible(self, state: VehicleState) -> str | None:
        limit = self.settings.state_max_speed_m_s
        speed = math.sqrt(sum(value * value for value in state.velocity_m_s))
        previous, self._previous_state = self._previous_state, state
        if speed > limit:
            return f"vehicle state implausible: speed {speed:.1f} m/s above {limit} m/s"
        if previous is not None and state.stamp_s > previous.stamp_s:
            jump = math.dist(state.position_m, previous.position_m)
            allowed = limit * (state.stamp_s - previous.stamp_s) + (
                self.settings.state_jump_sigmas
                * max(_position_sigma_m(state), _position_sigma_m(previous))
            )
            if jump > allowed:
                return f"vehicle state implausible: jumped {jump:.1f} m (at most {allowed:.2f} m)"
        elif previous is not None and state.stamp_s == previous.stamp_s:
            self._previous_state = previous  # the same state again: judge the next against it
        return None

    def _batteries(self, inputs: FailsafeInputs) -> dict[FailsafeKind, str | None]:
        settings = self.settings
        battery = self._battery
        state = inputs.state
        if state is not None:
            fraction = state.battery_fraction
            margin = settings.battery_hysteresis_fraction
            battery.is_low = _hysteresis(
                battery.is_low, fraction, settings.battery_low_fraction, margin
            )
            battery.is_critical = _hysteresis(
                battery.is_critical, fraction, settings.battery_critical_fraction, margin
            )
        fraction_text = f"{state.battery_fraction:.2f}" if state is not None else "unknown"
        return {
            "battery_low": (
                f"battery at {fraction_text} (low: {settings.battery_low_fraction})"
                if battery.is_low
                else None
            ),
            "battery_critical": (
                f"battery at {fraction_text} (critical: {settings.battery_critical_fraction})"
                if battery.is_critical
                else None
            ),
        }

    def _no_progress(self, inputs: FailsafeInputs) -> str | None:
        settings = self.settings
        progress = self._progress
        remaining = inputs.remaining_m
        if (
            self._loop_overrun(inputs) is not None  # no time to progress in: control stalled
            or not inputs.is_executing
            or remaining is None
            or inputs.commanded_speed_m_s <= settings.moving_speed_m_s
        ):
            progress.reference_m = None
            return None
        if (
            progress.reference_m is None
            or abs(remaining - progress.reference_m) >= settings.no_progress_distance_m
        ):
            progress.reference_m, progress.since_s = remaining, inputs.now_s
            return None
        stuck_s = inputs.now_s - progress.since_s
        if stuck_s >= settings.no_progress_timeout_s:
            return (
                f"commanding {inputs.commanded_speed_m_s:.2f} m/s without progress for "
                f"{stuck_s:.1f} s (timeout {settings.no_progress_timeout_s} s)"
            )
        return None

    def _tracking_error(self, inputs: FailsafeInputs) -> str | None:
        error = inputs.tracking_error_m
        bound = (
            self.settings.air_tracking_error_m
            if inputs.is_airborne
            else self.settings.ground_tracking_error_m
        )
        if error is None or not inputs.is_executing or error <= bound:
            self._tracking_above_since_s = None
            return None
        if self._tracking_above_since_s is None:
            self._tracking_above_since_s = inputs.now_s
        above_s = inputs.now_s - self._tracking_above_since_s
        if above_s >= self.settings.tracking_error_persistence_s:
            return f"tracking error {error:.2f} m above {bound} m for {above_s:.1f} s"
        return None

    def _loop_overrun(self, inputs: FailsafeInputs) -> str | None:
        limit = self.settings.loop_overrun_periods * self.period_s
        gap = inputs.loop_gap_s
        if gap is not None and gap > limit:
            return f"control's loop stalled for {gap:.3f} s (limit {limit:.3f} s)"
        return None


def _hysteresis(is_on: bool, fraction: float, threshold: float, margin: float) -> bool:
    """On at or below ``threshold``; off again only above ``threshold + margin``."""
    if fraction <= threshold:
        return True
    return is_on and fraction <= threshold + margin


def _position_sigma_m(state: VehicleState) -> float:
    """The root of the trace of a fused state's position covariance (m); 0 without one."""
    if state.estimate is None:
        return 0.0
    covariance = state.estimate.covariance
    return math.sqrt(max(0.0, covariance[0] + covariance[10] + covariance[20]))
