"""Messages about the vehicle: state, commands to the VCU and FCS, their feedback, RC, modes."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from schemas.base import (
    Angle,
    Finite,
    Fraction,
    Message,
    Name,
    NonNegative,
    Stamp,
    Text,
    Vector3,
)

EstimateHealth = Literal["ok", "degraded", "invalid"]
"""``ok``: every sensor the mode needs is fused; ``degraded``: some is missing or rejected
(dead reckoning, for a bounded time); ``invalid``: not to be used (perception withholds such
a state from ``perception/state``, so control sees it stale and holds)."""
EstimatedSensor = Literal[
    "imu",
    "gps",
    "magnetometer",
    "barometer",
    "wheels",
    "flight_controller",
    "flight_controller_estimate",
]


MessageSequence = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
"""A per-sender, per-topic counter of commands and states: 1 for the first message, then
increasing (a gap is a lost message); 0 with an anonymous sender."""
SenderId = Annotated[str, msgspec.Meta(max_length=64, pattern=r"^[A-Za-z0-9_.\-]*$")]
"""Who sent a command or state: one service instance (its name, ``-`` and a random hex id
drawn at start: a restarted service is a new sender); "" is anonymous."""


class StateEstimate(Message, frozen=True, kw_only=True):
    """How good a fused ``VehicleState`` is (perception's estimator, docs/perception.md).

    ``covariance``: the 9 x 9 covariance, row-major, of (position m, velocity m/s, attitude
    error rad about the world's east, north, up axes); ``sensors_in_use``: the sensors fused
    within their timeouts; ``faults``: why a sensor is not in use (lost, frozen, not finite,
    rejected by the innovation gate); ``dead_reckoning_s``: time since the last accepted
    position fix (s).
    """

    health: EstimateHealth
    covariance: Annotated[list[Finite], msgspec.Meta(min_length=81, max_length=81)]
    sensors_in_use: Annotated[list[EstimatedSensor], msgspec.Meta(max_length=7)] = []
    faults: Annotated[list[Text], msgspec.Meta(max_length=16)] = []
    dead_reckoning_s: NonNegative = 0.0


class VehicleState(Message, frozen=True, kw_only=True):
    """The vehicle's state in the world frame (local ENU), fused or simulated ground truth.

    ``estimate``: the fused state's covariance, health and sensors (None for ground truth).
    ``sender`` and ``sequence``: the publishing instance and its count of states on the
    topic, as in ``GroundCommand``: control takes one publisher's states, in sequence
    (``runtime/command_authority``).
    """

    stamp_s: Stamp
    position_m: Vector3
    velocity_m_s: Vector3
    roll_rad: Angle = 0.0
    pitch_rad: Angle = 0.0
    yaw_rad: Angle
    yaw_rate_rad_s: Annotated[float, msgspec.Meta(ge=-50.0, le=50.0)] = 0.0
    steering_angle_rad: Angle = 0.0
    mode: Literal["drive", "fly"]
    is_airborne: bool
    battery_fraction: Fraction = 1.0
    energy_used_j: NonNegative = 0.0
    source: Literal["fused", "simulation_truth"] = "fused"
    estimate: StateEstimate | None = None
    sender: SenderId = ""
    sequence: MessageSequence = 0


Gear = Literal["park", "drive", "reverse", "neutral"]
CommandMode = Literal["autonomous", "manual", "hold"]
"""The mode of control's gate a command was issued in; "hold" commands a standstill."""


class GroundCommand(Message, frozen=True, kw_only=True):
    """Control -> VCU bridge: what the wheels should do. ``stamp_s`` is checked for staleness.

    ``sender`` names the sending instance (control draws a random id at start; "" is
    anonymous and never obeyed) and ``sequence`` counts its commands on this topic: the
    bridges obey only their owner's commands, in sequence, and a ``source`` "hold" command
    wins over moves (``runtime/command_authority``).
    """

    stamp_s: Stamp
    target_speed_m_s: Annotated[float, msgspec.Meta(ge=-5.0, le=30.0)]
    steering_angle_rad: Annotated[float, msgspec.Meta(ge=-0.7, le=0.7)]
    gear: Gear = "drive"
    is_drive_enabled: bool = True
    brake_fraction: Fraction = 0.0
    source: CommandMode = "autonomous"
    sender: SenderId = ""
    sequence: MessageSequence = 0


class GroundState(Message, frozen=True, kw_only=True):
    """VCU bridge -> bus: what the VCU, MCU and steering servo report over CAN.

    ``sender`` and ``sequence``: as in ``VehicleState``."""

    stamp_s: Stamp
    speed_m_s: Annotated[float, msgspec.Meta(ge=-50.0, le=50.0)]
    steering_angle_rad: Angle
    gear: Gear
    is_drive_enabled: bool
    motor_rpm: Annotated[float, msgspec.Meta(ge=-30000.0, le=30000.0)]
    motor_current_a: Annotated[float, msgspec.Meta(ge=-1000.0, le=1000.0)]
    motor_temperature_c: Annotated[float, msgspec.Meta(ge=-60.0, le=250.0)]
    fault_codes: list[Name] = []
    is_stop_commanded: bool = False
    sender: SenderId = ""
    sequence: MessageSequence = 0


class FlightSetpoint(Message, frozen=True, kw_only=True):
    """Control -> FCS bridge: a position target with velocity feed-forward (world ENU).

    ``sender``, ``sequence`` and ``source``: as in ``GroundCommand``.
    """

    stamp_s: Stamp
    position_m: Vector3
    velocity_m_s: Vector3 = (0.0, 0.0, 0.0)
    yaw_rad: Angle = 0.0
    source: CommandMode = "autonomous"
    sender: SenderId = ""
    sequence: MessageSequence = 0


FlightAction = Literal["arm", "disarm", "guided", "takeoff", "land", "hold", "release", "kill"]
"""``kill`` is the motor emergency stop: the flight controller disarms even in flight (the
vehicle falls); only the RC's kill switch sends it (docs/failsafes.md)."""
FlightCommandResult = Literal[
    "none", "queued", "running", "succeeded", "failed", "cancelled", "expired"
]


class FlightCommand(Message, frozen=True, kw_only=True):
    """Control -> FCS bridge: a discrete flight action; ``altitude_m`` for take-off only.

    ``command_id`` names the command in ``FlightState``'s report. ``deadline_s`` (the
    sender's clock, like ``stamp_s``, and later than it) is when the sender stops waiting:
    the bridge gives the command ``deadline_s - stamp_s`` seconds from its arrival (so the
    two clocks need not agree) and drops or stops it after that. ``sender``, ``sequence``
    and ``source`` (the mode it was issued in): as in ``GroundCommand``.
    """

    stamp_s: Stamp
    action: FlightAction
    altitude_m: Annotated[float, msgspec.Meta(ge=0.0, le=500.0)] = 0.0
    command_id: Annotated[int, msgspec.Meta(ge=1)]
    deadline_s: Stamp
    source: CommandMode = "autonomous"
    sender: SenderId = ""
    sequence: MessageSequence = 0

    def __post_init__(self) -> None:
        if not self.deadline_s > self.stamp_s:
            raise ValueError(
                f"deadline_s ({self.deadline_s}) must be later than stamp_s ({self.stamp_s})"
            )


class FlightSticks(Message, frozen=True, kw_only=True):
    """Control -> FCS bridge: the pilot's sticks in the air (manual mode, airborne), which the
    bridge flies in the flight controller's pilot mode (ArduPilot LOITER or ALT_HOLD) by RC
    override: never raw motor commands.

    As the pilot moves them, in [-1, 1]: ``roll`` +1 full right, ``pitch`` +1 full forward
    (body frame: right and forward of the vehicle's heading), ``yaw`` +1 full right
    (clockwise seen from above: a negative ENU yaw rate), ``climb`` +1 full up (0: hold the
    altitude). ``sender``, ``sequence`` and ``source``: as in ``GroundCommand``; the bridge
    releases the override when they stop coming.
    """

    stamp_s: Stamp
    roll: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    pitch: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    yaw: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    climb: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    source: CommandMode = "manual"
    sender: SenderId = ""
    sequence: MessageSequence = 0


LandedStateName = Literal["unknown", "on_ground", "in_air", "takeoff", "landing"]
"""MAV_LANDED_STATE by name (UNDEFINED is "unknown")."""


class FlightState(Message, frozen=True, kw_only=True):
    """FCS bridge -> bus: telemetry of the flight controller, converted to world ENU.

    ``sender`` and ``sequence``: as in ``VehicleState``."""

    stamp_s: Stamp
    is_connected: bool
    is_armed: bool
    flight_mode: Name
    landed_state: LandedStateName
    position_m: Vector3
    velocity_m_s: Vector3
    roll_rad: Angle
    pitch_rad: Angle
    yaw_rad: Angle
    battery_voltage_v: NonNegative
    battery_fraction: Fraction
    gps_fix_type: Annotated[int, msgspec.Meta(ge=0, le=8)]
    satellites_visible: Annotated[int, msgspec.Meta(ge=0, le=255)]
    is_ekf_position_ok: bool
    is_ready_to_arm: bool
    is_manual_takeover: bool = False
    last_event: Text = ""
    """The bridge's latest notable event: a mode change it did not ask for, a manual
    takeover, a setpoint timeout."""
    command_id: Annotated[int, msgspec.Meta(ge=0)] = 0
    """The newest flight command the bridge received (0: none yet)."""
    command_action: FlightAction | None = None
    command_result: FlightCommandResult = "none"
    command_reason: Text = ""
    """Why the command ended as it did (the autopilot's answer, what cancelled it, ...)."""
    sender: SenderId = ""
    sequence: MessageSequence = 0


MotorVerdict = Literal["ok", "over_temperature", "stopped", "stale", "missing"]
"""A motor's health: ``ok``; ``over_temperature`` (its ESC at or above the limit);
``stopped`` (armed and spinning the others, it turns below the minimum: stuck, or its ESC cut
it); ``stale`` (its telemetry stopped while armed); ``missing`` (never heard while armed)."""


class MotorHealth(Message, frozen=True, kw_only=True):
    """One rotor's ESC and motor as its telemetry reports them (the last values heard)."""

    motor: Annotated[int, msgspec.Meta(ge=1, le=12)]
    """ArduPilot's ESC number (1-based), the flight controller's motor output."""
    name: Name
    """``motor_<n>``: how events and the ground station name it."""
    rpm: NonNegative = 0.0
    current_a: NonNegative = 0.0
    voltage_v: NonNegative = 0.0
    temperature_c: Annotated[float, msgspec.Meta(ge=-100.0, le=1000.0)] = 0.0
    age_s: NonNegative | None = None
    """Since its latest telemetry (s, the bridge's clock); None: never heard."""
    verdict: MotorVerdict = "ok"
    reason: Text = ""


class ActuatorHealth(Message, frozen=True, kw_only=True):
    """FCS bridge -> bus: the flight module's actuators (ESCs and motors) and their verdicts.

    ``faulty``: the names of the motors whose verdict is not ``ok``, in motor order;
    ``is_armed``: the flight controller's armed flag (a silent ESC is a fault only then);
    ``sender`` and ``sequence``: as in ``VehicleState``."""

    stamp_s: Stamp
    is_armed: bool
    motors: Annotated[list[MotorHealth], msgspec.Meta(max_length=12)] = []
    faulty: Annotated[list[Name], msgspec.Meta(max_length=12)] = []
    sender: SenderId = ""
    sequence: MessageSequence = 0


class RcInput(Message, frozen=True, kw_only=True):
    """RC gateway -> bus: the land-air remote's sticks and switches, normalised.

    Sticks in [-1, 1] (throttle and brake in [0, 1]), as the pilot moves them: ``steering``
    +1 is full right (control turns it into a negative steering angle: positive angles turn
    left, as the yaw of the ENU frame), ``roll`` +1 right, ``pitch`` +1 forward;
    ``mode_switch`` is the auto/manual switch.
    """

    stamp_s: Stamp
    throttle: Fraction
    steering: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)]
    roll: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    pitch: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    yaw: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    mode_switch: Literal["auto", "manual"]
    is_signal_ok: bool
    channels_us: list[Annotated[int, msgspec.Meta(ge=800, le=2200)]] = []
    brake: Fraction = 0.0
    climb: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0
    """The climb-rate stick in the air (up positive); ``yaw`` is the yaw-rate stick."""
    flight_switch: Literal["ground", "air"] = "ground"
    """The ground/air switch: "air" requests a take-off, "ground" a landing."""
    is_kill: bool = False
    source: Literal["none", "sbus", "mavlink", "ground_stream"] = "none"
    """Which input the frames came from ("none": none yet)."""
    link_quality: Fraction = 0.0
    """The receiver's RSSI when it reports one, else the share of valid recent frames."""
    loss_reason: Text = ""
    """Why ``is_signal_ok`` is False ("" when it is True)."""
    sender: SenderId = ""
    """The gateway instance (a random id drawn at its start; "" anonymous, never obeyed):
    control obeys one gateway, in sequence (``runtime/command_authority``)."""
    sequence: MessageSequence = 0
    """Counts the sender's ``RcInput`` messages, from 1."""


class GroundStreamAddress(Message, frozen=True, kw_only=True):
    """RC gateway -> bus: where its ground-station stream listens (UDP ``host``:``port``),
    so a ground station on the same network finds an ephemeral port (the sim profile's)."""

    stamp_s: Stamp
    host: Name
    port: Annotated[int, msgspec.Meta(ge=1, le=65535)]


MotorFaultKind = Literal["overheat", "stuck"]
"""A simulated motor fault: ``overheat`` (its ESC heats on its own), ``stuck`` (it stops)."""


class MotorFaultInjection(Message, frozen=True, kw_only=True):
    """A test -> simulator: motor ``motor`` (1-based) has ``kind`` from now on (a fault
    stays until the simulator restarts, as a burnt ESC would)."""

    stamp_s: Stamp
    motor: Annotated[int, msgspec.Meta(ge=1, le=12)]
    kind: MotorFaultKind


class TransmitterControl(Message, frozen=True, kw_only=True):
    """A test or ``landair rc --simulator`` -> simulator: where the simulated land-air
    remote's sticks and switches are, as the 18 channel pulses (µs) its radio carries.

    The positions hold until the next message, as a real transmitter's sticks stay where
    they were left. ``is_powered`` False switches the transmitter off: the receiver then
    does what a real one does on a lost link (the simulator's ``rc.on_link_loss``).
    ``is_failsafe`` makes the receiver report its failsafe flag while it still hears them.
    """

    stamp_s: Stamp
    channels_us: Annotated[
        list[Annotated[int, msgspec.Meta(ge=800, le=2200)]],
        msgspec.Meta(min_length=18, max_length=18),
    ]
    is_powered: bool = True
    is_failsafe: bool = False


class OperatorModeCommand(Message, frozen=True, kw_only=True):
    """Operator (GCS or RC) -> control: request a mode; the mode gate decides."""

    stamp_s: Stamp
    requested_mode: Literal["autonomous", "manual", "hold"]
    operator: Name
    reason: Text = ""


FailsafeKind = Literal[
    "rc_loss",
    "gcs_link_loss",
    "flight_controller_loss",
    "vcu_timeout",
    "vcu_fault",
    "service_loss",
    "state_invalid",
    "battery_low",
    "battery_critical",
    "geofence",
    "no_progress",
    "tracking_error",
    "loop_overrun",
    "transition_aborted",
    "internal_error",
    "kill_switch",
    "motor_fault",
]
"""Every failsafe the stack raises (docs/failsafes.md: trigger, timeout, action, clearing)."""
FailsafeAction = Literal["continue", "stop", "hold", "return", "land", "manual", "kill"]
"""What a failsafe does: ``continue`` (report only), ``stop`` (controlled stop on the ground,
hover in the air), ``hold`` (the gate's hold), ``return`` (decision plans back to the
mission's start), ``land`` (the air safe state: hover, then land at the nearest safe landing
point, or straight down), ``manual`` (hand over to the pilot), ``kill`` (the motor emergency
stop: full brake on the ground; in the air the flight controller disarms and the vehicle
falls)."""


class ModeStatus(Message, frozen=True, kw_only=True):
    """Control's mode gate -> bus: who commands the vehicle now, and why.

    ``sender`` is control's instance id (new at every start: decision sees a restart by it);
    ``failsafes`` the failsafe kinds raised and not yet cleared (latched ones stay until an
    operator's explicit action); ``answered_operator`` and ``answered_request_s`` name the
    newest operator request the gate has decided (its ``operator`` and ``stamp_s``, on the
    requester's clock; "" and 0 before any): a requester's answer is the first status naming
    it at or after its own request's stamp, not a status decided before it arrived.
    """

    stamp_s: Stamp
    mode: CommandMode
    phase: Literal["idle", "ground", "takeoff", "air", "landing", "hold"]
    reason: Text
    is_failsafe_latched: bool = False
    sender: SenderId = ""
    failsafes: Annotated[list[FailsafeKind], msgspec.Meta(max_length=32)] = []
    answered_operator: Annotated[str, msgspec.Meta(max_length=64)] = ""
    answered_request_s: Stamp = 0.0


class FailsafeEvent(Message, frozen=True, kw_only=True):
    """A failsafe raised or cleared, by ``service`` (an event: never dropped on the bus).

    ``action`` is what the stack does about it; ``is_latched``: it stays raised until an
    explicit operator action (a manual takeover, or a re-engage request once its cause is
    gone), even when the cause clears by itself.
    """

    stamp_s: Stamp
    service: Name
    kind: FailsafeKind
    state: Literal["raised", "cleared"]
    action: FailsafeAction
    detail: Text
    is_latched: bool


class SimulatorReport(Message, frozen=True, kw_only=True):
    """Simulator -> bus (1 Hz): where its vehicle interfaces are, and what it ran into.

    ``can_channel`` is what a VCU bridge opens with python-can's ``can_interface`` (a pty path
    for slcan, ``vcan0`` for socketcan); ``mavlink_url`` is what an FCS bridge or a ground
    station connects to. Collisions and geofence breaches are counted since start, with the
    latest events (cell indices in the names). ``can_overflow_count``: status frames dropped
    since start because no CAN peer took them (a dead or stalled VCU bridge); the simulator
    never waits for its peer.
    """

    stamp_s: Stamp
    can_interface: Literal["slcan", "socketcan"]
    can_channel: Annotated[str, msgspec.Meta(min_length=1, max_length=256)]
    mavlink_url: Annotated[str, msgspec.Meta(min_length=1, max_length=256)]
    speed_up: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 1.0
    collision_count: Annotated[int, msgspec.Meta(ge=0)] = 0
    geofence_breach_count: Annotated[int, msgspec.Meta(ge=0)] = 0
    recent_events: Annotated[list[Name], msgspec.Meta(max_length=50)] = []
    can_overflow_count: Annotated[int, msgspec.Meta(ge=0)] = 0
    rc_sbus_port: Annotated[str, msgspec.Meta(max_length=256)] = ""
    """The pty the simulated RC receiver writes SBUS to, what an RC gateway's ``sbus.port``
    opens ("" when the simulator plays no remote)."""
