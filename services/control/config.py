"""Control's config: the mode gate, the ground MPC, air tracking, transitions, execution.

Only tuning lives here (weights, horizons, timeouts, the gate's ramp): the MPC's model
(wheelbase, actuator lags) and every limit it, pure pursuit and the command shaper respect
(speed, acceleration, deceleration, braking, steering and its rate) come from the vehicle
description (``deploy/vehicle.toml``, design §11), which the service receives as
``context.vehicle``. Every value has its unit in the name.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from runtime.config import ServiceConfig, Settings

PositiveSeconds = Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)]
PositiveMetres = Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)]
Weight = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]


class GroundMpcSettings(Settings, frozen=True, kw_only=True):
    """The linear time-varying MPC: horizon, step and weights of the quadratic cost."""

    horizon_steps: Annotated[int, msgspec.Meta(ge=2, le=100)] = 15
    step_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.1
    lateral_weight: Weight = 40.0
    """Weight on the error across the path (1/m²): the cross-track error."""
    longitudinal_weight: Weight = 4.0
    """Weight on the error along the path (1/m²): being early or late."""
    yaw_weight: Weight = 10.0
    speed_weight: Weight = 1.0
    steering_weight: Weight = 1.0
    speed_command_weight: Weight = 0.5
    steering_command_weight: Weight = 1.0
    steering_change_weight: Weight = 50.0
    """Weight on the step-to-step change of the steering command (1/rad²): smoothness."""
    max_iterations: Annotated[int, msgspec.Meta(ge=10, le=100000)] = 4000
    tolerance: Annotated[float, msgspec.Meta(gt=0.0, le=0.1)] = 1e-3
    """OSQP's absolute and relative tolerance: 1e-3 is centimetres and milliradians here."""
    is_reverse_allowed: bool = False
    """Whether the MPC may command reverse speeds (down to the vehicle's
    ``max_reverse_speed_m_s``). Off: trajectories drive forwards, and a controller that
    reverses to make up a longitudinal error would stop and restart the car."""


class PurePursuitSettings(Settings, frozen=True, kw_only=True):
    """The baseline: lookahead distance = max(minimum, gain × speed)."""

    minimum_lookahead_m: PositiveMetres = 3.0
    lookahead_gain_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.8
    speed_preview_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.5
    """The target speed is the planned speed this far (s) ahead of the projection (the
    motor's lag; and a plan that starts from rest would otherwise never start)."""


class AirSettings(Settings, frozen=True, kw_only=True):
    """Air tracking: the setpoint leads the projection of the vehicle on the path."""

    lead_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.3
    minimum_yaw_speed_m_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.3
    """Below this horizontal speed (m/s) the yaw is held instead of following the path."""
    rate_hz: Annotated[float, msgspec.Meta(ge=10.0, le=100.0)] = 20.0


class GateSettings(Settings, frozen=True, kw_only=True):
    """The mode gate's timeouts (s) and re-engage preconditions and limits (the RC's loss
    is the gate's own rule; every other failsafe is in ``FailsafeSettings``)."""

    rc_timeout_s: PositiveSeconds = 0.5
    """No ``RcInput`` taken for this long (s) is RC loss; also how long the gateway control
    obeys must be silent before another gateway instance (a restarted one) is taken."""
    rc_max_age_s: PositiveSeconds = 0.2
    """An ``RcInput`` arriving this much later (s) than its stamp says, by the gateway's
    clock, is stale and refused: ten of its 50 Hz periods, the same bound as the bridges'
    on control's commands (the pilot's sticks among them)."""
    trajectory_timeout_s: PositiveSeconds = 60.0
    """How long (s) past a trajectory's last sample time it may still be followed: the time
    the vehicle may lag its plan (transitions wait on the flight controller)."""
    is_rc_required: bool = True
    """False where no RC gateway runs (the sim profile): RC is then watched once heard."""
    reengage_max_offset_m: PositiveMetres = 2.0
    """Re-engage only when the vehicle is this close (m) to the trajectory."""
    reengage_ramp_s: PositiveSeconds = 2.0
    reengage_acceleration_m_s2: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 1.0
    reengage_steering_rate_rad_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.2
    reengage_air_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 1.0
    """How fast (m/s) the air setpoint may move from where the vehicle is, while ramping."""
    manual_full_throttle_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=30.0)] = 5.0
    """Full RC throttle as a target speed (m/s) when driving manually (a tuning value, kept
    below the vehicle's ``max_speed_m_s``, which the command is also clipped to)."""
    resume_wait_s: PositiveSeconds = 10.0
    """How long (s) a request for autonomy refused for want of a plan from here (after a
    manual takeover, or away from the trajectory's start) waits for decision's plan from
    where the vehicle is (``services.control.resume``)."""
    stop_deceleration_m_s2: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 5.0
    """The controlled stop's deceleration (m/s²) in hold on the ground (a failsafe, RC loss in
    manual, an operator's hold): the motor's deceleration plus as much brake as that needs;
    once stopped the full brake holds. The anchors' "controlled stop": bounded, about half a g,
    not the 9 m/s² of motor and full brake together."""
    mode_command_deadline_s: PositiveSeconds = 5.0
    """The deadline (s after sending) of the flight command a mode change sends: hold,
    release, or guided when autonomy resumes in the air."""
    manual_takeoff_altitude_m: Annotated[float, msgspec.Meta(ge=1.0, le=100.0)] = 5.0
    """The flight switch's take-off in manual climbs this high (m above where the vehicle
    stands) before the sticks fly it (``services.control.manual_flight``)."""


class TransitionSettings(Settings, frozen=True, kw_only=True):
    """Timeouts (s) of every take-off and landing step, and what counts as done."""

    stop_timeout_s: PositiveSeconds = 10.0
    park_timeout_s: PositiveSeconds = 3.0
    guided_timeout_s: PositiveSeconds = 5.0
    arm_timeout_s: PositiveSeconds = 5.0
    climb_timeout_s: PositiveSeconds = 30.0
    approach_timeout_s: PositiveSeconds = 30.0
    land_timeout_s: PositiveSeconds = 40.0
    disarm_timeout_s: PositiveSeconds = 10.0
    drive_enable_timeout_s: PositiveSeconds = 3.0
    stopped_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.1
    altitude_tolerance_m: PositiveMetres = 0.3
    approach_tolerance_m: PositiveMetres = 0.3
    """Horizontal distance (m) to the landing point at which LAND is commanded."""
    approach_speed_tolerance_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.3


class ExecutionSettings(Settings, frozen=True, kw_only=True):
    """Following the trajectory: arrival, re-plan bounds, projection window."""

    arrival_tolerance_m: PositiveMetres = 0.5
    """A drive segment that ends in a take-off is reached this close (m) to its end."""
    goal_tolerance_m: PositiveMetres = 0.5
    goal_overshoot_m: PositiveMetres = 1.0
    """Standing past the goal by less than this (m) also finishes: without reverse the
    vehicle cannot come back, and the goal is as reached as it will be."""
    ground_replan_error_m: PositiveMetres = 2.0
    air_replan_error_m: PositiveMetres = 3.0
    replan_persistence_s: PositiveSeconds = 1.0
    """The error must stay above its bound this long (s) before a re-plan is asked for."""
    replan_interval_s: PositiveSeconds = 5.0
    projection_window_s: PositiveSeconds = 5.0
    """How far ahead (s of trajectory time) the vehicle's projection may jump per cycle."""
    takeoff_climb_radius_m: PositiveMetres = 1.0
    """Fly samples this close (m, horizontally) to the take-off point are the vertical climb."""


HoldingGround = Literal["stop", "hold"]
HoldingAir = Literal["hold", "land"]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


class FailsafeSettings(Settings, frozen=True, kw_only=True):
    """Every failsafe control raises besides the RC's: its timeout or threshold and its
    action on the ground and in the air (docs/failsafes.md: the anchors of the defaults).

    Actions: ``continue`` (report only), ``return`` / ``land`` as a plan request to decision
    (autonomy goes on), ``stop`` / ``hold`` (the gate's hold: controlled stop on the ground,
    hover in the air; after ``air_hold_land_after_s`` still latched, a landing) and, in
    the air for a holding failsafe, ``land`` (hover, then FlightCommand land: straight
    down). A failsafe whose action holds is latched.
    """

    state_timeout_s: PositiveSeconds = 0.3
    """The vehicle state is invalid when its newest stamp is this old (s, sender's clock)."""
    state_max_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 60.0
    """A state faster than this (m/s), or one that jumped further than this speed allows
    since the previous one (plus ``state_jump_sigmas``), is implausible."""
    state_jump_sigmas: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 4.0
    """A fused state may also jump by this many of its own position standard deviations
    (the root of its position covariance's trace, the larger of the two states'): that is
    the estimator correcting itself within what it said it knew (after a restart from one
    GPS fix, the next fixes move it by about their noise), not a teleport. Ground truth,
    without a covariance, gets no such allowance."""
    state_air: HoldingAir = "hold"
    clock_drift_allowance: Annotated[float, msgspec.Meta(ge=0.0, le=0.1)] = 0.01
    """How much (s per s) a sender's clock may fall behind control's before its messages
    age (``landlib.freshness``): the state's and the VCU bridge's."""
    feed_owner_timeout_s: PositiveSeconds = 2.0
    """A state feed's publisher (perception or the simulator, a bridge) keeps the feed while
    its states are taken at least this often (s): anyone else's are dropped as foreign
    meanwhile, and after it the next sender is taken (a restarted publisher, a new sender).
    Longer than every feed's failsafe timeout, so that a stall which raises the failsafe
    does not hand the feed to whoever sends next (a flood on the loaded machine held
    perception's states back 0.4 s, and a stranger's state took the feed); shorter than a
    restart (the supervisor's back-off and a service's start: 2.8 s and more)."""
    gcs_timeout_s: PositiveSeconds = 5.0
    """Ground-station link loss: no ``gcs/heartbeat`` for this long (s), once heard."""
    gcs_action: Literal["continue", "return"] = "continue"
    flight_controller_timeout_s: PositiveSeconds = 1.5
    """Flight-controller loss: the FCS bridge's state this old (s) or not connected, once
    it has been heard connected."""
    flight_controller_ground: Literal["continue", "stop"] = "continue"
    flight_controller_air: HoldingAir = "hold"
    vcu_timeout_s: PositiveSeconds = 0.5
    """VCU status timeout: the VCU bridge's state this old (s, sender's clock)."""
    vcu_fault_timeout_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.2
    """VCU faults (``fault_codes``, the E2E errors among them) must persist this long (s)."""
    motor_fault_persistence_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.2
    """A motor verdict other than ok (``bridges/actuators``) must persist this long (s)."""
    motor_fault_ground: Literal["continue", "stop"] = "continue"
    """The wheels do not need the rotors: report (latched) and drive on; a take-off is
    refused while it is raised."""
    motor_fault_air: HoldingAir = "hold"
    battery_low_fraction: Fraction = 0.25
    battery_critical_fraction: Fraction = 0.10
    battery_hysteresis_fraction: Fraction = 0.05
    """A battery failsafe clears only this far (fraction) above its threshold."""
    land_plan_timeout_s: PositiveSeconds = 10.0
    """In the air, a land request that brings no new trajectory in this long (s) lands
    straight down."""
    air_hold_land_after_s: Annotated[float, msgspec.Meta(ge=0.0, le=600.0)] = 5.0
    """A failsafe that holds in the air (hover) and is still latched after this long (s)
    asks for a landing: a plan from decision, or straight down (docs/failsafes.md). PX4's
    COM_FAIL_ACT_T (5 s): the delay in Hold between a failsafe and its action, for the
    operator to react."""
    no_progress_timeout_s: PositiveSeconds = 3.0
    """No progress: commanding motion while the progress along the trajectory does not
    advance by ``no_progress_distance_m`` for this long (s)."""
    no_progress_distance_m: PositiveMetres = 0.1
    moving_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.2
    """A commanded speed above this (m/s) is commanding motion."""
    ground_tracking_error_m: PositiveMetres = 3.0
    air_tracking_error_m: PositiveMetres = 8.0
    """Hard bounds (m) of the tracking error (above the re-plan bounds of ``execution``)."""
    tracking_error_persistence_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 1.0
    """How long (s) the error must stay above its bound: a new trajectory taken while the
    vehicle moves (a mission replaced mid-drive) starts a little off it, and the controller
    closes that within a second."""
    rc_loss_air_hover_s: Annotated[float, msgspec.Meta(ge=0.0, le=600.0)] = 2.0
    """RC lost in manual in the air: hover (the flight controller's BRAKE) this long (s),
    then land straight down; the flight controller's own RC failsafe is the second line.
    Shorter than ArduPilot's RC_OVERRIDE_TIME (3 s), after which its FS_THR would act in the
    pilot modes by itself."""
    loop_overrun_periods: Annotated[float, msgspec.Meta(gt=1.0, le=10000.0)] = 15.0
    """A gap in control's own loop longer than this many periods is a loop overrun (15 at
    50 Hz: 0.3 s; a loaded 2-core machine stalls the Python loop for 0.17 s now and then)."""


class ControlConfig(ServiceConfig, frozen=True, kw_only=True):
    """Everything control is configured with.

    ``state_source``: "perception" (``perception/state``, the default; the sim profile's
    perception relays ground truth there) or "simulation_truth" (``sim/truth`` directly,
    simulation only). ``ground_controller``: "mpc", or "pure_pursuit" (the baseline).
    ``commit_check_timeout_s``: how long control waits for decision to confirm a commit
    (``decision/committed``) before it ignores the commit (s).
    """

    state_source: Literal["perception", "simulation_truth"] = "perception"
    ground_controller: Literal["mpc", "pure_pursuit"] = "mpc"
    ground_rate_hz: Annotated[float, msgspec.Meta(ge=20.0, le=200.0)] = 50.0
    commit_check_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 2.0
    mpc: GroundMpcSettings = msgspec.field(default_factory=GroundMpcSettings)
    pure_pursuit: PurePursuitSettings = msgspec.field(default_factory=PurePursuitSettings)
    air_tracking: AirSettings = msgspec.field(default_factory=AirSettings)
    gate: GateSettings = msgspec.field(default_factory=GateSettings)
    transitions: TransitionSettings = msgspec.field(default_factory=TransitionSettings)
    execution: ExecutionSettings = msgspec.field(default_factory=ExecutionSettings)
    failsafes: FailsafeSettings = msgspec.field(default_factory=FailsafeSettings)
