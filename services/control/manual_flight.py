"""Manual in the air: the sticks for the flight controller, and the flight switch's take-off
and landing (issue 12, items 2 and 5).

In manual, the land-air remote flies the vehicle through the flight controller's pilot mode:
control forwards the air sticks (``flight_sticks``) and the FCS bridge flies them as RC
override in LOITER (or ALT_HOLD), never as motor commands. The ground/air switch
(``RcInput.flight_switch``) acts on its edges only (``FlightSwitch``), so a takeover with the
switch already at "ground" in the air does not land the vehicle:

- ground -> air, standing on the ground in manual: take off (``ManualFlight``: stop, park,
  GUIDED, arm, climb ``manual_takeoff_altitude_m`` above where it stands, the take-off
  machine of ``transitions``), then the sticks fly it;
- air -> ground, flying in manual: LAND where it is, then drive on the sticks again once
  the flight controller reports it on the ground and disarmed; during a take-off it lands
  too; flown down to the ground on the sticks, it is disarmed before it drives;
- in autonomous, the service asks decision to land (air -> ground while airborne) and
  ignores ground -> air (decision decides take-offs), saying so in the mode's reason.

Pure: the service hands it the time (s, control's clock) and what it knows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from schemas.vehicle import FlightAction, FlightSticks, RcInput
from services.control.config import TransitionSettings
from services.control.transitions import GroundDemand, Transition, TransitionInputs, takeoff

FlightSwitchEdge = Literal["air", "ground"]
ManualPhase = Literal["ground", "takeoff", "air", "landing"]
PARKED = GroundDemand(gear="park", is_drive_enabled=False)


def flight_sticks(rc: RcInput, now_s: float) -> FlightSticks:
    """The air sticks of ``rc`` as control's command to the FCS bridge, stamped ``now_s``."""
    return FlightSticks(stamp_s=now_s, roll=rc.roll, pitch=rc.pitch, yaw=rc.yaw, climb=rc.climb)


class FlightSwitch:
    """Edges of the ground/air switch: the first position seen is not an edge."""

    def __init__(self) -> None:
        self._previous: str | None = None

    def edge(self, rc: RcInput | None) -> FlightSwitchEdge | None:
        """The switch's edge in this cycle, or None (no RC: none)."""
        if rc is None:
            return None
        previous, self._previous = self._previous, rc.flight_switch
        if previous is None or previous == rc.flight_switch:
            return None
        return rc.flight_switch


@dataclass(frozen=True)
class ManualOutput:
    """One manual cycle: whether the sticks fly the vehicle (``is_flying_sticks``), the flight
    action to send now (with ``altitude_m`` and ``deadline_s``, s on control's clock), what
    the wheels must do (None: the ground sticks drive them), a position to hover at
    (take-off climb), and why a take-off or landing failed (``abort_reason``)."""

    phase: ManualPhase
    is_flying_sticks: bool = False
    flight_action: FlightAction | None = None
    altitude_m: float = 0.0
    deadline_s: float = 0.0
    ground: GroundDemand | None = None
    hover_position_m: tuple[float, float, float] | None = None
    abort_reason: str | None = None
    detail: str = ""


class ManualFlight:
    """The manual phases: ``ground`` (the sticks drive), ``takeoff`` (the switch's take-off),
    ``air`` (the sticks fly), ``landing`` (LAND, or a disarm after a touch-down on the sticks,
    until on the ground and disarmed). Made anew whenever the
    gate enters manual, in ``air`` when airborne then."""

    def __init__(
        self,
        settings: TransitionSettings,
        takeoff_altitude_m: float,
        is_airborne: bool,
    ) -> None:
        self.settings = settings
        self.takeoff_altitude_m = takeoff_altitude_m
        self.phase: ManualPhase = "air" if is_airborne else "ground"
        self._takeoff: Transition | None = None
        self._landing_since_s = 0.0

    def step(
        self,
        now_s: float,
        edge: FlightSwitchEdge | None,
        is_airborne: bool,
        inputs: TransitionInputs,
    ) -> ManualOutput:
        """One cycle at ``now_s`` (s) with the switch's ``edge``."""
        if self.phase == "ground":
            if is_airborne:
                self.phase = "air"
            elif edge == "air":
                altitude = inputs.position_m[2] + self.takeoff_altitude_m
                self._takeoff = takeoff(self.settings, inputs.position_m, altitude, now_s)
                self.phase = "takeoff"
            else:
                return ManualOutput("ground")
        if self.phase == "takeoff":
            assert self._takeoff is not None
            if edge == "ground":
                return self._land(now_s, "take-off cancelled by the flight switch: landing")
            output = self._takeoff.step(now_s, inputs)
            if output.status == "aborted":
                self.phase = "ground" if not is_airborne else "air"
                return ManualOutput(self.phase, ground=PARKED, abort_reason=output.detail)
            if output.status == "running":
                return ManualOutput(
                    "takeoff",
                    flight_action=output.flight_action,
                    altitude_m=output.altitude_m,
                    deadline_s=output.deadline_s,
                    ground=output.ground,
                    hover_position_m=output.hover_position_m,
                    detail=output.detail,
                )
            self.phase = "air"
        if self.phase == "air":
            if edge == "ground":
                return self._land(now_s, "flight switch to ground: landing")
            if not is_airborne:
                # Touched down under the sticks (the pilot flew it down): disarm, then drive.
                return self._land(now_s, "touched down under the sticks: disarming", "disarm")
            return ManualOutput("air", is_flying_sticks=True, ground=PARKED)
        # landing: LAND disarms on touch-down by itself
        if not is_airborne and inputs.landed_state == "on_ground" and inputs.is_armed is False:
            self.phase = "ground"
            return ManualOutput("ground", detail="landed")
        if now_s - self._landing_since_s >= self.settings.land_timeout_s:
            self.phase = "air"
            return ManualOutput(
                "air",
                ground=PARKED,
                abort_reason=(
                    f"manual landing not on the ground after {self.settings.land_timeout_s} s"
                ),
            )
        return ManualOutput("landing", ground=PARKED, detail="landing")

    def _land(self, now_s: float, detail: str, action: FlightAction = "land") -> ManualOutput:
        self.phase = "landing"
        self._takeoff = None
        self._landing_since_s = now_s
        return ManualOutput(
            "landing",
            flight_action=action,
            deadline_s=now_s + self.settings.land_timeout_s,
            ground=PARKED,
            detail=detail,
        )
