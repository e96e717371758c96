"""The simulated autopilot's behaviour: ArduPilot Copter's modes, arming and failsafes.

Plain values in world ENU, and names where MAVLink has numbers (modes as pymavlink names
them, MAV_RESULT and MAV_LANDED_STATE names); the MAVLink adapter (``mavlink_autopilot``)
converts to and from NED, geodetic and the dialect's numbers. What it copies from ArduPilot
Copter, and where it is simpler:

- modes STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, POSHOLD, BRAKE (any other is
  refused); without a pilot on the sticks the manual modes hold position;
- the pilot's sticks by RC_CHANNELS_OVERRIDE (``on_rc_override``, channels 1..4 by RCMAP's
  defaults) in the pilot modes (``PILOT_MODES``), as LOITER flies them: the roll and pitch
  sticks are a horizontal velocity in the body frame (right and forward of the heading, full
  stick = the vehicle's ``max_horizontal_speed_m_s``, LOIT_SPEED), the throttle stick a climb
  rate around its centre (full = ``max_climb_speed_m_s`` / ``max_descent_speed_m_s``, with
  THR_DZ's dead band; centre holds the altitude), the yaw stick a yaw rate (full =
  ``pilot_yaw_rate_rad_s``, PILOT_Y_RATE; right = clockwise). Centred, LOITER and POSHOLD
  hold where the sticks left the vehicle; ALT_HOLD only stops (no wind here, so it stays
  too); STABILIZE is flown like ALT_HOLD here (ArduPilot's throttle there is thrust, not a
  climb rate: a simplification). An
  override is used for ``rc_override_timeout_s`` (RC_OVERRIDE_TIME) after the last one;
  channels set to 0 are released (centred: this autopilot has no RC receiver of its own).
  Overrides are taken from any system (ArduPilot's default without MAV_OPTIONS bit 0);
- disarmed in the air (a force disarm: the motor emergency stop) it falls, as fast as the
  physics' descent limit lets it (a real one falls faster), and stays disarmed;
- pre-arm: refuses to arm until its simulated EKF has a position (``ekf_ready_delay_s``
  after boot) and where the world does not allow a take-off;
- GUIDED: take-off to an altitude, position targets (held indefinitely) with velocity
  feed-forward, velocity targets that stop after ``guided_timeout_s`` (GUID_TIMEOUT);
- NAV_TAKEOFF spins the rotors up at hover power on the ground for the vehicle's
  ``spin_up_s``, then climbs; after every touch-down they spin down as long (the phases
  ``landlib.energy.takeoff_estimate`` / ``landing_estimate`` count);
- LAND descends at the vehicle's ``max_descent_speed_m_s`` down to
  ``vertical_phase_height_m``, then at ``landing_speed_m_s`` (Copter's LAND_SPEED_HIGH /
  LAND_ALT_LOW / LAND_SPEED), and disarms on touch-down; RTL climbs to ``rtl_altitude_m``,
  returns over home and lands; BRAKE stops and holds;
- failsafes: GCS loss (FS_GCS_ENABLE / FS_GCS_TIMEOUT), RC loss (FS_THR_ENABLE, RTL; here
  also overrides that stopped for ``rc_override_timeout_s`` while in a pilot mode, as an
  autopilot with no receiver of its own sees it: only in the pilot modes, as with
  FS_OPTIONS' "continue in GUIDED") and battery low (RTL) / critical (LAND). As in
  ArduPilot, only HEARTBEAT, RC_CHANNELS_OVERRIDE and MANUAL_CONTROL from system
  ``gcs_system_id`` (SYSID_MYGCS, MAV_GCS_SYSID in newer versions) count as the GCS for
  its failsafe: a companion computer (the vehicle's own system id) never does, and the
  failsafe is not armed until the GCS was heard once.

The position controller is a cascade: velocity = feed-forward + gain x position error,
limited to the waypoint speeds, then acceleration = gain x velocity error, which the physics
limits by tilt and thrust.

The waypoint speeds (Copter's WPNAV_SPEED, WPNAV_SPEED_UP, WPNAV_SPEED_DN, LAND_SPEED) are
not settings here: on this vehicle they are set to what the vehicle description says it can
fly (``max_horizontal_speed_m_s``, ``max_climb_speed_m_s``, ``max_descent_speed_m_s``; the
take-off climb below ``vertical_phase_height_m`` at ``takeoff_speed_m_s``, the landing at
``landing_speed_m_s``), so the autopilot never caps a trajectory planned within those limits
and the flown phases are the ones the energy model counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import numpy as np

from schemas.base import Positive
from schemas.vehicle import LandedStateName
from schemas.vehicle_description import GRAVITY_M_S2
from services.sim.autopilot_estimate import EstimateErrorSettings
from services.sim.physics import Physics

SIMULATED_MODES = frozenset(
    {"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND", "POSHOLD", "BRAKE"}
)
"""The Copter modes simulated, by pymavlink's names (``mavutil.mode_mapping_acm``)."""
ARMABLE_MODES = frozenset({"GUIDED", "LOITER", "STABILIZE", "ALT_HOLD", "POSHOLD"})
PILOT_MODES = frozenset({"STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD"})
"""The simulated modes flown by the pilot's sticks (the RC override)."""
POSITION_HOLDING_MODES = frozenset({"LOITER", "POSHOLD"})
"""Pilot modes that hold the position with the sticks centred (the others only stop)."""
BRAKED_SPEED_M_S = 0.3
"""Sticks centred in LOITER: brake until this slow (m/s), then hold the position."""
STICK_CHANNELS = (1, 2, 3, 4)
"""Roll, pitch, throttle, yaw: ArduPilot's RCMAP defaults."""
OVERRIDE_IGNORE = 65535
"""RC_CHANNELS_OVERRIDE: UINT16_MAX leaves a channel as it is; 0 releases it."""
CommandResult = Literal["ACCEPTED", "TEMPORARILY_REJECTED", "DENIED", "UNSUPPORTED", "FAILED"]
"""The MAV_RESULT (by name) the adapter sends in COMMAND_ACK."""


class AutopilotSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters in ArduPilot's spirit; times in s, heights in m. The speed limits are the
    vehicle description's (see the module docstring).

    ``system_id`` is SYSID_THISMAV (the vehicle's, shared by its companion computer);
    ``gcs_system_id`` is SYSID_MYGCS, the only system whose traffic feeds the GCS failsafe."""

    system_id: Annotated[int, msgspec.Meta(ge=1, le=255)] = 1
    ekf_ready_delay_s: Positive = 5.0
    guided_timeout_s: Positive = 3.0
    gcs_failsafe: Literal["off", "rtl", "land"] = "land"
    gcs_timeout_s: Positive = 5.0
    gcs_system_id: Annotated[int, msgspec.Meta(ge=1, le=255)] = 255
    rc_failsafe: Literal["off", "rtl", "land"] = "rtl"
    battery_low_fraction: Positive = 0.2
    battery_critical_fraction: Positive = 0.1
    rtl_altitude_m: Positive = 15.0
    position_gain_per_s: Positive = 1.0
    velocity_gain_per_s: Positive = 2.5
    rc_override_timeout_s: Positive = 3.0
    pilot_yaw_rate_rad_s: Positive = 3.534
    """PILOT_Y_RATE's default, 202.5 deg/s."""
    throttle_dead_band_us: Annotated[int, msgspec.Meta(ge=0, le=400)] = 100
    """THR_DZ: the throttle stick this close to 1500 µs holds the altitude."""
    stick_dead_band_us: Annotated[int, msgspec.Meta(ge=0, le=400)] = 30
    """RCn_DZ of roll, pitch and yaw."""
    estimate: EstimateErrorSettings = msgspec.field(default_factory=EstimateErrorSettings)
    """The errors of the navigation estimate it reports (``services/sim/autopilot_estimate``);
    it flies on the truth."""


@dataclass
class _Target:
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    is_velocity_only: bool = False
    stamp_s: float = 0.0


class SimulatedCopter:
    """The autopilot state machine around the shared physics."""

    def __init__(self, settings: AutopilotSettings, physics: Physics, boot_s: float) -> None:
        self.settings = settings
        self.physics = physics
        self.boot_s = boot_s
        self.mode = "STABILIZE"
        self.is_armed = False
        self.landed_state: LandedStateName = "on_ground"
        self.home_m = physics.state.position_m.copy()
        self._target: _Target | None = None
        self._last_gcs_heartbeat_s: float | None = None
        self.is_rc_ok = True
        self.messages: list[tuple[int, str]] = []
        """Status texts (MAV_SEVERITY, text) not yet sent; the adapter drains it."""
        self._failsafes: set[str] = set()
        self._rtl_stage = "climb"
        self._spin_up_left_s = 0.0
        self._spin_down_left_s = 0.0
        self._override_us: dict[int, int] = {}
        self._override_s: float | None = None
        self._yaw_rate_rad_s = 0.0
        self.is_killed_in_air = False
        """Force-disarmed while flying: falling, and crashed when it touched down."""

    # --- queries ---------------------------------------------------------------------------
    def is_ekf_ready(self, now_s: float) -> bool:
        """True when the simulated EKF has a position (a fixed delay after boot)."""
        return now_s - self.boot_s >= self.settings.ekf_ready_delay_s

    def prearm_failure(self, now_s: float) -> str:
        """Why arming would be refused now, "" when it would not."""
        if not self.is_ekf_ready(now_s):
            return "PreArm: EKF3 waiting for GPS config data / need position estimate"
        reason = self.physics.can_take_off()
        if reason:
            return f"PreArm: take-off not allowed here: {reason}"
        return ""

    @property
    def wants_air_physics(self) -> bool:
        """True when the rotors carry the vehicle (airborne, or armed and climbing)."""
        return self.physics.state.is_airborne or (self.is_armed and self.landed_state == "takeoff")

    def _say(self, text: str, severity: int = 6) -> None:
        self.messages.append((severity, text))
        del self.messages[:-20]

    # --- inputs ----------------------------------------------------------------------------
    def on_gcs_message(self, system_id: int, now_s: float) -> None:
        """A HEARTBEAT, RC_CHANNELS_OVERRIDE or MANUAL_CONTROL arrived from ``system_id``:
        from the GCS's id it resets the GCS failsafe (ArduPilot's ``sysid_myggcs_seen``)."""
        if system_id == self.settings.gcs_system_id:
            self._last_gcs_heartbeat_s = now_s
            self._failsafes.discard("gcs")

    def on_rc_override(self, channels_us: tuple[int, ...], now_s: float) -> None:
        """An RC_CHANNELS_OVERRIDE (``chan1_raw`` ...): channels 1..4 taken, 0 releases one,
        UINT16_MAX leaves it; refreshes the override's timeout."""
        for channel in STICK_CHANNELS:
            value = int(channels_us[channel - 1])
            if value == 0:
                self._override_us.pop(channel, None)
            elif value != OVERRIDE_IGNORE:
                self._override_us[channel] = value
        self._override_s = now_s
        if self.is_rc_ok:
            self._failsafes.discard("rc")

    def sticks(self, now_s: float) -> tuple[float, float, float, float]:
        """Roll (right +), pitch (forward +), throttle (up +) and yaw (right +) in [-1, 1]
        from the override, after the dead bands; centred when none is in use."""
        s = self.settings
        if self._override_s is None or now_s - self._override_s > s.rc_override_timeout_s:
            return (0.0, 0.0, 0.0, 0.0)

        def stick(channel: int, dead_band_us: int) -> float:
            offset = float(np.clip(self._override_us.get(channel, 1500) - 1500, -500, 500))
            if abs(offset) <= dead_band_us:
                return 0.0
            return float(np.sign(offset)) * (abs(offset) - dead_band_us) / (500 - dead_band_us)

        roll = stick(1, s.stick_dead_band_us)
        # ArduPilot's pitch channel rises when the stick is pulled back.
        pitch = -stick(2, s.stick_dead_band_us)
        throttle = stick(3, s.throttle_dead_band_us)
        yaw = stick(4, s.stick_dead_band_us)
        return (roll, pitch, throttle, yaw)

    def set_mode(self, mode: str, now_s: float) -> CommandResult:
        """Change mode as a GCS or the pilot's switch asks; modes not simulated are refused."""
        if mode not in SIMULATED_MODES:
            return "DENIED"
        if mode == "GUIDED" and not self.is_ekf_ready(now_s):
            self._say("Mode change failed: GUIDED requires position", 3)
            return "DENIED"
        self._enter(mode)
        return "ACCEPTED"

    def _enter(self, mode: str) -> None:
        self.mode = mode
        self._rtl_stage = "climb"
        position = self.physics.state.position_m.copy()
        if self.physics.state.is_airborne:
            self._target = _Target(position, np.zeros(3))
        else:
            self._target = None
        if mode in ("LAND", "RTL") and self.physics.state.is_airborne:
            self.landed_state = "landing" if mode == "LAND" else "in_air"

    def arm(self, is_arming: bool, force: bool, now_s: float) -> CommandResult:
        """MAV_CMD_COMPONENT_ARM_DISARM."""
        if not is_arming:
            if self.physics.state.is_airborne and not force:
                self._say("Disarm: vehicle is flying", 3)
                return "DENIED"
            self.is_armed = False
            return "ACCEPTED"
        if self.is_armed:
            return "ACCEPTED"
        failure = self.prearm_failure(now_s)
        if failure and not force:
            self._say(failure, 3)
            return "FAILED"
        if self.mode not in ARMABLE_MODES:
            self._say(f"Arm: mode {self.mode} not armable", 3)
            return "DENIED"
        self.is_armed = True
        self.home_m = self.physics.state.position_m.copy()
        self._say("Arming motors")
        return "ACCEPTED"

    def takeoff(self, altitude_m: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF: GUIDED, armed and on the ground; climb to ``altitude_m``."""
        if self.mode != "GUIDED" or not self.is_armed:
            return "DENIED"
        if self.physics.state.is_airborne:
            return "FAILED"
        if not 0.5 <= altitude_m <= 500.0:
            return "DENIED"
        reason = self.physics.can_take_off()
        if reason:
            self._say(f"Takeoff refused: {reason}", 3)
            return "DENIED"
        position = self.physics.state.position_m.copy()
        position[2] = altitude_m
        self._target = _Target(position, np.zeros(3))
        self.landed_state = "takeoff"
        self._spin_up_left_s = self.physics.vehicle.air.spin_up_s
        return "ACCEPTED"

    def land(self) -> CommandResult:
        """MAV_CMD_NAV_LAND at the current position."""
        self._enter("LAND")
        return "ACCEPTED"

    def return_to_launch(self) -> CommandResult:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        self._enter("RTL")
        return "ACCEPTED"

    def set_target(
        self,
        position_m: np.ndarray | None,
        velocity_m_s: np.ndarray | None,
        now_s: float,
    ) -> bool:
        """A GUIDED position (with optional feed-forward) or velocity target; False if ignored."""
        if self.mode != "GUIDED" or not self.is_armed:
            return False
        if not self.physics.state.is_airborne and self.landed_state != "takeoff":
            return False  # as Copter: a target does not take off; NAV_TAKEOFF does
        velocity = np.zeros(3) if velocity_m_s is None else np.asarray(velocity_m_s, dtype=float)
        if position_m is None:
            self._target = _Target(self.physics.state.position_m.copy(), velocity, True, now_s)
        else:
            self._target = _Target(np.asarray(position_m, dtype=float), velocity, False, now_s)
        return True

    def set_rc_signal(self, is_ok: bool) -> None:
        """The simulated RC receiver gained or lost the transmitter."""
        self.is_rc_ok = is_ok
        if is_ok:
            self._failsafes.discard("rc")

    # --- the loop --------------------------------------------------------------------------
    def _failsafe(self, name: str, action: str, text: str) -> None:
        if name in self._failsafes or action == "off" or not self.is_armed:
            return
        self._failsafes.add(name)
        self._say(text, 2)
        if not self.physics.state.is_airborne:
            return
        if action == "rtl" and self.mode not in ("RTL", "LAND"):
            self._enter("RTL")
        elif action == "land" and self.mode != "LAND":
            self._enter("LAND")

    def _check_failsafes(self, now_s: float) -> None:
        s = self.settings
        last = self._last_gcs_heartbeat_s
        if last is not None and now_s - last > s.gcs_timeout_s:
            self._failsafe("gcs", s.gcs_failsafe, "Failsafe: GCS heartbeat lost")
        is_override_lost = (
            self._override_s is not None
            and self.mode in PILOT_MODES
            and now_s - self._override_s > s.rc_override_timeout_s
        )
        if not self.is_rc_ok or is_override_lost:
            self._failsafe("rc", s.rc_failsafe, "Failsafe: radio lost")
        battery = self.physics.battery_fraction
        if battery <= s.battery_critical_fraction:
            self._failsafe("battery_critical", "land", "Failsafe: battery critical")
        elif battery <= s.battery_low_fraction:
            self._failsafe("battery_low", "rtl", "Failsafe: battery low")

    def _land_speed_m_s(self) -> float:
        """Descent speed of LAND (m/s): fast down to the vertical phase, then gently."""
        air = self.physics.vehicle.air
        if self.physics.state.position_m[2] > air.vertical_phase_height_m:
            return air.max_descent_speed_m_s
        return air.landing_speed_m_s

    def _desired_velocity(self, now_s: float) -> np.ndarray:
        s, state = self.settings, self.physics.state
        position = state.position_m
        if self.mode == "LAND":
            hold = self._target.position_m if self._target is not None else position
            velocity = s.position_gain_per_s * (hold - position)
            velocity[2] = -self._land_speed_m_s()
            return velocity
        if self.mode == "RTL":
            return self._rtl_velocity()
        target = self._target
        if target is None:
            return np.zeros(3)
        if self.mode in PILOT_MODES:
            return self._pilot_velocity(target, now_s)
        if target.is_velocity_only:
            if now_s - target.stamp_s > s.guided_timeout_s:
                # GUID_TIMEOUT: velocity targets stop; hold where the vehicle is.
                self._target = _Target(position.copy(), np.zeros(3))
                return np.zeros(3)
            return target.velocity_m_s.copy()
        return target.velocity_m_s + s.position_gain_per_s * (target.position_m - position)

    def _pilot_velocity(self, target: _Target, now_s: float) -> np.ndarray:
        """LOITER / ALT_HOLD under the sticks (the module docstring): the velocity to fly, and
        the yaw rate in ``_yaw_rate_rad_s``; the hold point follows the vehicle while a
        stick is deflected."""
        s, state, air = self.settings, self.physics.state, self.physics.vehicle.air
        roll, pitch, throttle, yaw = self.sticks(now_s)
        position = state.position_m
        heading = float(state.yaw_rad)
        forward = np.array([np.cos(heading), np.sin(heading)])
        right = np.array([np.sin(heading), -np.cos(heading)])
        velocity = np.zeros(3)
        is_moving = float(np.hypot(*state.velocity_m_s[:2])) > BRAKED_SPEED_M_S
        if roll or pitch or self.mode not in POSITION_HOLDING_MODES or is_moving:
            # Deflected: fly the sticks; centred: brake first, then hold where it stopped.
            velocity[:2] = air.max_horizontal_speed_m_s * (pitch * forward + roll * right)
            target.position_m[:2] = position[:2]
        else:
            velocity[:2] = s.position_gain_per_s * (target.position_m[:2] - position[:2])
        if throttle:
            climb = air.max_climb_speed_m_s if throttle > 0 else air.max_descent_speed_m_s
            velocity[2] = throttle * climb
            target.position_m[2] = position[2]
        else:
            velocity[2] = s.position_gain_per_s * (target.position_m[2] - position[2])
        # The stick's right is clockwise: a negative yaw rate in ENU.
        self._yaw_rate_rad_s = -yaw * s.pilot_yaw_rate_rad_s
        return velocity

    def _rtl_velocity(self) -> np.ndarray:
        s, position = self.settings, self.physics.state.position_m
        altitude = max(s.rtl_altitude_m, 0.0)
        if self._rtl_stage == "climb":
            if position[2] >= altitude - 0.3:
                self._rtl_stage = "return"
            target = np.array([position[0], position[1], max(altitude, position[2])])
        elif self._rtl_stage == "return":
            target = np.array([self.home_m[0], self.home_m[1], max(altitude, 0.0)])
            if float(np.linalg.norm(target[:2] - position[:2])) < 0.5:
                self._rtl_stage = "land"
        else:
            velocity = s.position_gain_per_s * (self.home_m - position)
            velocity[2] = -self._land_speed_m_s()
            self.landed_state = "landing"
            return velocity
        return s.position_gain_per_s * (target - position)

    def _limit(self, velocity: np.ndarray) -> np.ndarray:
        air = self.physics.vehicle.air
        horizontal = float(np.linalg.norm(velocity[:2]))
        if horizontal > air.max_horizontal_speed_m_s:
            velocity[:2] *= air.max_horizontal_speed_m_s / horizontal
        climb = air.max_climb_speed_m_s
        if (
            self.landed_state == "takeoff"
            and self.physics.state.position_m[2] < air.vertical_phase_height_m
        ):
            climb = air.takeoff_speed_m_s
        velocity[2] = min(climb, max(-air.max_descent_speed_m_s, velocity[2]))
        return velocity

    def step(self, now_s: float, dt_s: float) -> bool:
        """Advance the autopilot ``dt_s`` s; True when it stepped the physics in the air."""
        self._check_failsafes(now_s)
        state = self.physics.state
        was_airborne = state.is_airborne
        if self._spin_down_left_s > 0.0 and not was_airborne:
            self._spin_down_left_s -= dt_s
            self.physics.spin_on_ground(dt_s)
            return True
        if not self.is_armed and was_airborne:
            return self._fall(dt_s)
        if not self.is_armed or not self.wants_air_physics:
            return False
        if self._spin_up_left_s > 0.0 and not was_airborne:
            self._spin_up_left_s -= dt_s
            self.physics.spin_on_ground(dt_s)
            return True
        self._yaw_rate_rad_s = 0.0
        velocity = self._limit(self._desired_velocity(now_s))
        acceleration = self.settings.velocity_gain_per_s * (velocity - state.velocity_m_s)
        self.physics.step_air(dt_s, acceleration, self._yaw_rate_rad_s)
        if self.landed_state == "takeoff" and self._target is not None:
            if state.position_m[2] >= self._target.position_m[2] - 0.3:
                self.landed_state = "in_air"
        if was_airborne and not state.is_airborne:
            self._on_touchdown()
        return True

    def _fall(self, dt_s: float) -> bool:
        """Disarmed in the air (the motor emergency stop): no thrust; the physics limits the
        acceleration and the descent speed."""
        if not self.is_killed_in_air:
            self.is_killed_in_air = True
            self._say("Motors stopped in flight: falling", 0)
        self.physics.step_air(dt_s, np.array([0.0, 0.0, -GRAVITY_M_S2]), 0.0)
        # The physics' descent-speed limit stands in for the air's drag on a falling body:
        # the rotors deliver nothing.
        self.physics.state.rotor_thrust_n = 0.0
        self.physics.state.power_w = self.physics.plant.energy.electronics_power_w
        if not self.physics.state.is_airborne:
            self.landed_state = "on_ground"
            self._target = None
            self._say("Touch-down with the motors stopped", 0)
        return True

    def _on_touchdown(self) -> None:
        self.landed_state = "on_ground"
        self._target = None
        self._spin_up_left_s = 0.0
        self._spin_down_left_s = self.physics.vehicle.air.spin_up_s
        if self.mode in ("LAND", "RTL"):
            # Copter disarms on its own after a LAND or RTL touch-down.
            self.is_armed = False
            self._say("Land complete, disarming")
        else:
            self._say("Touch-down in a flight mode; landed", 4)
