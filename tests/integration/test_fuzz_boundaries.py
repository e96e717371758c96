"""Fuzz every bus boundary of the running sim stack (issue 11, acceptance 2).

One stack (``deploy/up sim`` on an ephemeral port) for the whole module. For every topic a
built service subscribes to and every query it serves (``schemas.interfaces``), the test
sends what a broken or hostile peer would: garbage and truncated bytes, wrong JSON types,
missing and unknown fields, strings where numbers go, NaN, Infinity and 1e999, huge arrays,
a flood; and valid messages that must not matter: stamps far in the past and the future, a
replay of an old message, commands from a stranger, inline worlds over the cell budget.

Expected: each undecodable message is dropped at the bus and counted exactly once per
subscribing service (``decode_errors`` in its status heartbeat); each bad request is answered
with a clean ``{"error": "bad_request", "detail": ...}`` naming the request type; nothing
moves the car (control stays in hold and its ground commands are holds, the car stands still,
the autopilot stays disarmed, decision never has a mission under way); no service dies, stalls or is
restarted (fresh heartbeats, tokens up, same pids, a valid query answered afterwards).

``LANDAIR_FUZZ_FLOOD`` (messages per topic, default 2000), ``LANDAIR_FUZZ_QUERY_FLOOD``
(concurrent bad queries per query, default 200) and ``LANDAIR_FUZZ_HUGE`` (elements of a huge
array, default 100000) scale it.
"""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from PIL import Image

from landlib.geodesy import DEFAULT_ORIGIN_GEODETIC
from runtime.bus import DROP_LOG_PERIOD_S, open_session
from runtime.command_authority import DROPS
from runtime.config import BusConfig
from runtime.deploy import live_services, load_stack
from schemas import topics
from schemas.base import Message
from schemas.interfaces import INTERFACES
from schemas.objects import (
    ObjectDetection,
    ObjectDetections,
    PredictedPosition,
    TrackedObject,
    TrackedObjects,
)
from schemas.occupancy import GridRegion, GridRequest, GridUpdate
from schemas.planning import (
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionReply,
    MissionStatus,
    PlanRequest,
    Progress,
    TaskCommand,
    Trajectory,
    TrajectorySample,
)
from schemas.sensors import (
    BarometerReading,
    CameraImage,
    FlightControllerEstimate,
    GpsFix,
    ImuBatch,
    ImuReading,
    MagnetometerReading,
    UltrasonicRanges,
    VisionDetections,
)
from schemas.status import ErrorReply, GcsHeartbeat, ServiceStatus
from schemas.topics import Query, Topic
from schemas.vehicle import (
    ActuatorHealth,
    FailsafeEvent,
    FlightCommand,
    FlightSetpoint,
    FlightState,
    FlightSticks,
    GroundCommand,
    GroundState,
    GroundStreamAddress,
    ModeStatus,
    MotorFaultInjection,
    MotorHealth,
    OperatorModeCommand,
    RcInput,
    SimulatorReport,
    TransmitterControl,
    VehicleState,
)
from tests.conftest import ROOT, free_tcp_port, wait_until
from tests.unit.trajectory_support import drive_indices

FLOOD = int(os.environ.get("LANDAIR_FUZZ_FLOOD", "2000"))
QUERY_FLOOD = int(os.environ.get("LANDAIR_FUZZ_QUERY_FLOOD", "200"))
HUGE = int(os.environ.get("LANDAIR_FUZZ_HUGE", "100000"))
SERVICES = load_stack(ROOT / "deploy" / "stack.toml").profiles["sim"].services
VEHICLE_ID = "car1"
STRANGER = "fuzz-stranger"
START_M = (20.0, 60.0, 0.0)
"""The simulator's start (deploy/profiles/sim/sim.toml) on worlds/river.json."""
STANDING_SPEED_M_S = 0.05
MOVING_MISSION_STATES = ("driving", "returning", "landing")
"""Decision's mission states with the car under way; the fuzz's refused mission is "failed"."""
HEARTBEAT_TIMEOUT_S = 5.0
"""A fresh status from every service within this after a fuzz round (they send 1-2 Hz)."""
COUNT_TIMEOUT_S = 20.0
DROP_TIMEOUT_S = 5.0
"""A bridge counts a dropped command at once; its next status (>= 2 Hz) reports it."""

SUBSCRIBED: dict[str, Topic] = {
    topic.key_template: topic
    for name, interface in INTERFACES.items()
    if interface.is_built
    for topic in interface.subscribes
}
SERVED: dict[str, Query] = {
    query.key_template: query
    for interface in INTERFACES.values()
    if interface.is_built
    for query in interface.serves
}


def _short(key_template: str) -> str:
    return key_template.removeprefix(topics.KEY_PREFIX + "/")


def _trajectory() -> Trajectory:
    samples = [
        TrajectorySample(
            t_s=float(i),
            position_m=(20.0 + i, 60.0, 0.0),
            velocity_m_s=(1.0, 0.0, 0.0),
            yaw_rad=0.0,
            mode="drive",
        )
        for i in range(5)
    ]
    return Trajectory(plan_id="fuzz", samples=samples, stamp_s=1.0)


def valid_samples(now_s: float) -> dict[type[Message], Message]:
    """A valid message of each type a built service subscribes to, stamped ``now_s``, from a
    stranger where the type names its sender (commands)."""
    state = VehicleState(
        stamp_s=now_s,
        position_m=START_M,
        velocity_m_s=(0.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="drive",
        is_airborne=False,
        source="simulation_truth",
        sender=STRANGER,
        sequence=1,
    )
    picture = io.BytesIO()
    Image.new("RGB", (16, 12), (120, 160, 90)).save(picture, "JPEG")
    return {
        VehicleState: state,
        # "stuck" on a standing, disarmed vehicle changes no verdict (a stopped motor is a
        # fault only while the others turn); "overheat" would raise a motor fault.
        MotorFaultInjection: MotorFaultInjection(stamp_s=now_s, motor=1, kind="stuck"),
        ActuatorHealth: ActuatorHealth(
            stamp_s=now_s,
            is_armed=False,
            motors=[MotorHealth(motor=1, name="motor_1", temperature_c=20.0, age_s=0.1)],
            sender=STRANGER,
            sequence=1,
        ),
        CameraImage: CameraImage(
            stamp_s=now_s,
            encoding="jpeg",
            width_px=16,
            height_px=12,
            position_m=START_M,
            yaw_rad=0.0,
            field_of_view_rad=1.5708,
            data=picture.getvalue(),
        ),
        ObjectDetections: ObjectDetections(
            stamp_s=now_s,
            position_sigma_m=0.15,
            range_m=40.0,
            detections=[ObjectDetection(position_m=START_M, kind="pedestrian", radius_m=0.4)],
        ),
        TrackedObjects: TrackedObjects(
            stamp_s=now_s,
            confidence=0.95,
            tracks=[
                TrackedObject(
                    track_id=1,
                    kind="pedestrian",
                    position_m=START_M,
                    velocity_m_s=(0.0, 1.2, 0.0),
                    position_sigma_m=(0.1, 0.1, 0.1),
                    velocity_sigma_m_s=(0.1, 0.1, 0.1),
                    radius_m=0.4,
                    intent="crossing",
                    hits=5,
                    age_s=0.5,
                    predictions=[
                        PredictedPosition(stamp_s=now_s, position_m=START_M, radius_m=0.8)
                    ],
                )
            ],
        ),
        Progress: Progress(
            plan_id="fuzz", segment_index=0, distance_to_go_m=10.0, eta_s=5.0, stamp_s=now_s
        ),
        TaskCommand: TaskCommand(action="terminate", reason="fuzz", stamp_s=now_s),
        ModeStatus: ModeStatus(stamp_s=now_s, mode="hold", phase="hold", reason="fuzz"),
        GroundState: GroundState(
            stamp_s=now_s,
            speed_m_s=0.0,
            steering_angle_rad=0.0,
            gear="drive",
            is_drive_enabled=True,
            motor_rpm=0.0,
            motor_current_a=0.0,
            motor_temperature_c=20.0,
            sender=STRANGER,
            sequence=1,
        ),
        FlightState: FlightState(
            stamp_s=now_s,
            is_connected=True,
            is_armed=False,
            flight_mode="GUIDED",
            landed_state="on_ground",
            position_m=START_M,
            velocity_m_s=(0.0, 0.0, 0.0),
            roll_rad=0.0,
            pitch_rad=0.0,
            yaw_rad=0.0,
            battery_voltage_v=50.0,
            battery_fraction=1.0,
            gps_fix_type=3,
            satellites_visible=10,
            is_ekf_position_ok=True,
            is_ready_to_arm=True,
            sender=STRANGER,
            sequence=1,
        ),
        # A stranger's takeover: the manual switch at full throttle, as a gateway would send.
        RcInput: RcInput(
            stamp_s=now_s,
            throttle=1.0,
            steering=0.0,
            mode_switch="manual",
            is_signal_ok=True,
            source="sbus",
            sender=STRANGER,
            sequence=1,
        ),
        # A ground stream that is not the gateway's: the ground station would send a driving
        # page's sticks there (no page drives here).
        GroundStreamAddress: GroundStreamAddress(stamp_s=now_s, host="127.0.0.1", port=9),
        # The simulated remote as it is switched on: sticks centred, every switch down.
        TransmitterControl: TransmitterControl(stamp_s=now_s, channels_us=[1500] * 4 + [1000] * 14),
        CommittedTrajectory: CommittedTrajectory(
            mission_id="fuzz", leg_index=0, trajectory=_trajectory(), stamp_s=now_s
        ),
        OperatorModeCommand: OperatorModeCommand(
            stamp_s=now_s, requested_mode="hold", operator="fuzz"
        ),
        GcsHeartbeat: GcsHeartbeat(stamp_s=now_s, operator="fuzz"),
        # What the ground station shows: a stranger's failsafe and mission status are shown.
        FailsafeEvent: FailsafeEvent(
            stamp_s=now_s,
            service="fuzz",
            kind="internal_error",
            state="cleared",
            action="continue",
            detail="fuzz",
            is_latched=False,
        ),
        MissionStatus: MissionStatus(stamp_s=now_s, mission_id="fuzz", state="idle"),
        GroundCommand: GroundCommand(
            stamp_s=now_s,
            target_speed_m_s=5.0,
            steering_angle_rad=0.0,
            sender=STRANGER,
            sequence=1,
        ),
        FlightCommand: FlightCommand(
            stamp_s=now_s,
            action="disarm",
            command_id=1,
            deadline_s=now_s + 5.0,
            sender=STRANGER,
            sequence=1,
        ),
        FlightSetpoint: FlightSetpoint(
            stamp_s=now_s, position_m=(20.0, 60.0, 30.0), sender=STRANGER, sequence=1
        ),
        FlightSticks: FlightSticks(stamp_s=now_s, climb=1.0, sender=STRANGER, sequence=1),
        # The simulated sensors, as a stranger's readings of a vehicle at rest at the origin.
        ImuBatch: ImuBatch(
            stamp_s=now_s,
            sample_period_s=0.005,
            samples=[
                ImuReading(
                    stamp_s=now_s - 0.005 * (1 - index),
                    acceleration_m_s2=(0.0, 0.0, 9.81),
                    angular_rate_rad_s=(0.0, 0.0, 0.0),
                )
                for index in range(2)
            ],
        ),
        GpsFix: GpsFix(
            stamp_s=now_s,
            latitude_deg=DEFAULT_ORIGIN_GEODETIC[0],
            longitude_deg=DEFAULT_ORIGIN_GEODETIC[1],
            altitude_m=DEFAULT_ORIGIN_GEODETIC[2],
            velocity_m_s=(0.0, 0.0, 0.0),
            horizontal_accuracy_m=1.0,
            fix_type=3,
        ),
        MagnetometerReading: MagnetometerReading(stamp_s=now_s, field_ut=(0.0, 20.0, -40.0)),
        BarometerReading: BarometerReading(stamp_s=now_s, pressure_pa=101_325.0, altitude_m=0.0),
        # A stranger's flight controller estimate of a vehicle at rest at the origin.
        FlightControllerEstimate: FlightControllerEstimate(
            stamp_s=now_s,
            position_m=(0.0, 0.0, 0.0),
            velocity_m_s=(0.0, 0.0, 0.0),
            roll_rad=0.0,
            pitch_rad=0.0,
            yaw_rad=0.0,
            position_covariance_m2=[0.1, 0, 0, 0, 0.1, 0, 0, 0, 0.2],
            velocity_covariance_m2_s2=[0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01],
            attitude_covariance_rad2=[1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 4e-4],
        ),
        UltrasonicRanges: UltrasonicRanges(
            stamp_s=now_s, bearings_rad=[0.0], ranges_m=[5.0], max_range_m=5.0
        ),
        VisionDetections: VisionDetections(
            stamp_s=now_s, range_m=30.0, field_of_view_rad=1.5708, detections=[]
        ),
        # Another perception's grid: its readers ask the real one for the full grid again.
        GridUpdate: GridUpdate(
            stamp_s=now_s,
            grid_id="fuzz",
            world_name="river",
            version=1,
            region=GridRegion(first_cell=(0, 0, 0), cell_counts=(1, 1, 1), occupied="eJxjAAAAAQAB"),
        ),
    }


def valid_requests() -> dict[str, Message]:
    """A valid request per served query; none of them starts a mission."""
    return {
        topics.DECISION_PLAN.key_template: PlanRequest(start_m=START_M, goal_m=(60.0, 60.0, 0.0)),
        # Off the map: refused cleanly, so the fuzz never starts a mission.
        topics.DECISION_MISSION.key_template: Mission(
            mission_id="fuzz", waypoints_m=[(1.0e6, 1.0e6, 0.0)]
        ),
        topics.GCS_MISSION.key_template: Mission(
            mission_id="fuzz", waypoints_m=[(1.0e6, 1.0e6, 0.0)]
        ),
        topics.DECISION_COMMITTED.key_template: CommitQuery(mission_id="fuzz", leg_index=0),
        topics.TRAJECTORY_GENERATE.key_template: drive_indices(START_M, (40.0, 60.0, 0.0)),
        topics.PERCEPTION_GRID.key_template: GridRequest(requester="fuzz"),
    }


def _with(fields: dict[str, Any], name: str, value: Any) -> dict[str, Any]:
    return {**fields, name: value}


def invalid_payloads(sample: Message) -> list[tuple[str, bytes]]:
    """Payloads a bus must refuse for ``sample``'s type: (what, bytes)."""
    fields: dict[str, Any] = msgspec.to_builtins(sample)
    encoded = msgspec.json.encode(sample)
    huge = [0.0] * HUGE
    cases: list[tuple[str, bytes]] = [
        ("garbage bytes", bytes(range(256)) * 4),
        ("truncated", encoded[: len(encoded) // 2]),
        ("empty", b""),
        ("a JSON array", b"[1, 2, 3]"),
        ("a JSON string", b'"text"'),
        ("a JSON number", b"42"),
        ("null", b"null"),
        ("no fields", b"{}"),
        ("an unknown field", json.dumps(_with(fields, "unknown_field", 1)).encode()),
        ("a huge array", json.dumps(huge).encode()),
    ]
    required = {f.encode_name for f in msgspec.structs.fields(type(sample)) if f.required}
    for name, value in fields.items():
        if name in required:
            missing = {key: item for key, item in fields.items() if key != name}
            cases.append((f"{name} missing", json.dumps(missing).encode()))
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            cases += [
                (f"{name} a string", json.dumps(_with(fields, name, str(value))).encode()),
                (f"{name} NaN", json.dumps(_with(fields, name, math.nan)).encode()),
                (f"{name} Infinity", json.dumps(_with(fields, name, -math.inf)).encode()),
                (
                    f"{name} 1e999",
                    json.dumps(_with(fields, name, 0.0))
                    .replace(f'"{name}": 0.0', f'"{name}": 1e999')
                    .encode(),
                ),
            ]
        if isinstance(value, (list, tuple)):
            cases.append((f"{name} huge", json.dumps(_with(fields, name, huge)).encode()))
        if isinstance(value, str):
            cases.append((f"{name} a number", json.dumps(_with(fields, name, 7)).encode()))
    return cases


def _restamped(fields: dict[str, Any], stamp_s: float, message_type: type[Message]) -> bytes:
    """The message of ``fields`` moved in time to ``stamp_s`` (its deadline with it)."""
    offset_s = stamp_s - fields["stamp_s"]
    moved = {**fields, "stamp_s": stamp_s}
    if "deadline_s" in fields:
        moved["deadline_s"] = fields["deadline_s"] + offset_s
    return msgspec.json.encode(msgspec.json.decode(json.dumps(moved), type=message_type))


@dataclass
class Watch:
    """What the test hears from the stack while it fuzzes it, and what must never happen."""

    statuses: dict[str, tuple[float, ServiceStatus]] = field(default_factory=dict)
    mode_heard: bool = False
    heard: dict[str, int] = field(default_factory=dict)
    """How many of the stack's own messages each check judged (none judged: a vacuous pass)."""
    violations: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = msgspec.json.decode(sample.payload.to_bytes(), type=ServiceStatus)
        except msgspec.MsgspecError:
            return
        with self.lock:
            self.statuses[status.service] = (time.monotonic(), status)

    def _judged(self, what: str) -> None:
        with self.lock:
            self.heard[what] = self.heard.get(what, 0) + 1

    def _violation(self, text: str) -> None:
        with self.lock:
            if len(self.violations) < 20:
                self.violations.append(text)

    def on_mode(self, sample: zenoh.Sample) -> None:
        try:
            status = msgspec.json.decode(sample.payload.to_bytes(), type=ModeStatus)
        except msgspec.MsgspecError:
            return
        if status.reason != "fuzz":  # not the fuzz's own sample
            self.mode_heard = True
            self._judged("control/mode")
            if status.mode != "hold":
                self._violation(f"control left hold: {status.mode} ({status.reason})")

    def on_ground_command(self, sample: zenoh.Sample) -> None:
        try:
            command = msgspec.json.decode(sample.payload.to_bytes(), type=GroundCommand)
        except msgspec.MsgspecError:
            return
        if command.sender in (STRANGER, ""):
            return  # the fuzz's own
        self._judged("control/ground_command")
        if command.source != "hold" or command.target_speed_m_s != 0.0:
            self._violation(f"control commanded motion: {command}")

    def on_truth(self, sample: zenoh.Sample) -> None:
        try:
            state = msgspec.json.decode(sample.payload.to_bytes(), type=VehicleState)
        except msgspec.MsgspecError:
            return
        self._judged("sim/truth")
        speed = math.hypot(*state.velocity_m_s)
        if speed > STANDING_SPEED_M_S:
            self._violation(f"the car moves: {speed:.2f} m/s at {state.position_m}")

    def on_flight_state(self, sample: zenoh.Sample) -> None:
        try:
            state = msgspec.json.decode(sample.payload.to_bytes(), type=FlightState)
        except msgspec.MsgspecError:
            return
        self._judged("bridges/flight_state")
        if state.is_armed:
            self._violation("the autopilot armed")

    def on_mission_status(self, sample: zenoh.Sample) -> None:
        try:
            status = msgspec.json.decode(sample.payload.to_bytes(), type=MissionStatus)
        except msgspec.MsgspecError:
            return
        self._judged("decision/mission_status")
        if status.state in MOVING_MISSION_STATES:
            self._violation(f"decision's mission is {status.state}: {status.detail}")

    def latest(self, service: str) -> tuple[float, ServiceStatus] | None:
        with self.lock:
            return self.statuses.get(service)


@dataclass
class Stack:
    endpoint: str
    run_dir: Path
    session: zenoh.Session
    watch: Watch
    pids: dict[str, int]
    first_messages: dict[str, list[bytes]]
    """Per subscribed key, the first message the stack published on it (before any fuzz)."""


def _key(key_template: str) -> str:
    return key_template.format(vehicle_id=VEHICLE_ID)


def _run(*command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        command, cwd=ROOT, capture_output=True, text=True, timeout=180, check=False
    )


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run_dir = tmp_path_factory.mktemp("fuzz") / "run"
    up = _run("deploy/up", "sim", "--endpoint", endpoint, "--run-dir", str(run_dir))
    assert up.returncode == 0, up.stdout + up.stderr
    session = open_session(BusConfig(connect=(endpoint,)))
    watch = Watch()
    subscribers = [
        session.declare_subscriber(
            _key(topics.STATUS_TEMPLATE.replace("{service}", "*")), watch.on_status
        ),
        session.declare_subscriber(_key(topics.CONTROL_MODE.key_template), watch.on_mode),
        session.declare_subscriber(
            _key(topics.CONTROL_GROUND_COMMAND.key_template), watch.on_ground_command
        ),
        session.declare_subscriber(_key(topics.SIM_TRUTH.key_template), watch.on_truth),
        session.declare_subscriber(
            _key(topics.BRIDGE_FLIGHT_STATE.key_template), watch.on_flight_state
        ),
        session.declare_subscriber(
            _key(topics.DECISION_MISSION_STATUS.key_template), watch.on_mission_status
        ),
    ]
    first_messages: dict[str, list[bytes]] = {}

    def capture(key_template: str) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            first_messages.setdefault(key_template, [sample.payload.to_bytes()])

        return session.declare_subscriber(_key(key_template), on_sample)

    captures = [capture(key_template) for key_template in SUBSCRIBED]
    pids = {path.stem: int(path.read_text()) for path in run_dir.glob("*.pid")}
    wait_until(
        lambda: (
            all(watch.latest(s) for s in SERVICES if s != "router")
            and watch.mode_heard
            and topics.SIM_REPORT.key_template in first_messages
        ),
        20.0,
        "a status from every service, control's mode and the simulator's report",
    )
    for subscriber in captures:
        subscriber.undeclare()
    try:
        yield Stack(endpoint, run_dir, session, watch, pids, first_messages)
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        session.close()
        _run("deploy/down", "sim", "--run-dir", str(run_dir))


def _fresh_statuses(stack: Stack, since_s: float) -> dict[str, ServiceStatus]:
    """Every service's first status heard after ``since_s`` (fails if one stays silent)."""

    def fresh() -> dict[str, ServiceStatus] | None:
        statuses = {}
        for service in SERVICES:
            if service == "router":
                continue
            latest = stack.watch.latest(service)
            if latest is None or latest[0] <= since_s:
                return None
            statuses[service] = latest[1]
        return statuses

    return wait_until(fresh, HEARTBEAT_TIMEOUT_S, "a fresh heartbeat from every service")  # type: ignore[return-value]


def _assert_stack_healthy(stack: Stack) -> None:
    """No service died, stalled or was restarted, and nothing moved."""
    _fresh_statuses(stack, time.monotonic())
    assert live_services(stack.session, VEHICLE_ID) >= set(SERVICES)
    pids = {path.stem: int(path.read_text()) for path in stack.run_dir.glob("*.pid")}
    assert pids == stack.pids, "a service was restarted"
    restarts = (stack.run_dir / "supervisor.log").read_text()
    assert " service down " not in restarts and " service frozen " not in restarts, restarts
    assert stack.watch.violations == []
    judged = set(stack.watch.heard)
    assert judged >= {"control/mode", "control/ground_command", "sim/truth"}, judged


def _counter(stack: Stack, service: str, name: str) -> int:
    """Counter ``name`` in ``service``'s latest status."""
    latest = stack.watch.latest(service)
    assert latest is not None, f"no status from {service}"
    return latest[1].counters.get(name, 0)


def _decode_errors(stack: Stack, services: list[str]) -> dict[str, int]:
    return {s: _counter(stack, s, "decode_errors") for s in services}


def _subscribers(stack: Stack, key_template: str) -> list[str]:
    """The services that really subscribe to ``key_template`` (their heartbeat says so)."""
    statuses = _fresh_statuses(stack, 0.0)
    return sorted(s for s, status in statuses.items() if key_template in status.declared.subscribes)


COMMAND_DROPS = {
    topics.CONTROL_GROUND_COMMAND.key_template: ("vcu_bridge", "commands_"),
    topics.CONTROL_FLIGHT_COMMAND.key_template: ("fcs_bridge", "flight_commands_"),
    topics.CONTROL_FLIGHT_SETPOINT.key_template: ("fcs_bridge", "setpoints_"),
    topics.CONTROL_FLIGHT_STICKS.key_template: ("fcs_bridge", "sticks_"),
    topics.RC_INPUT.key_template: ("control", "rc_inputs_"),
    topics.PERCEPTION_STATE.key_template: ("control", "vehicle_state_"),
    topics.BRIDGE_GROUND_STATE.key_template: ("control", "ground_state_"),
    topics.BRIDGE_FLIGHT_STATE.key_template: ("control", "flight_state_"),
    topics.BRIDGE_ACTUATORS.key_template: ("control", "actuator_health_"),
}
"""Per command topic: the service whose command authority judges it (the bridges control's
commands, control the RC gateway's input and the states it acts on), its counters'
prefix."""


def _topic_cases() -> list[Any]:
    cases = []
    for key_template in sorted(SUBSCRIBED):
        cases.append(pytest.param(key_template, id=_short(key_template)))
    return cases


def _drop_log_lines(stack: Stack, service: str, key_template: str) -> int:
    """How many "dropped undecodable message" lines ``service`` logged for the key."""
    marker = f'key="{_key(key_template)}"'
    text = (stack.run_dir / f"{service}.log").read_text(errors="replace")
    return sum(1 for line in text.splitlines() if "dropped undecodable" in line and marker in line)


def _drops(stack: Stack, key_template: str) -> int:
    """The command drops the service judging ``key_template`` has counted (every kind)."""
    judge, prefix = COMMAND_DROPS[key_template]
    return sum(_counter(stack, judge, f"{prefix}{outcome}") for outcome in DROPS)


@pytest.mark.parametrize("key_template", _topic_cases())
def test_topic_refuses_and_counts_bad_messages_and_ignores_hostile_valid_ones(
    stack: Stack, key_template: str
) -> None:
    topic = SUBSCRIBED[key_template]
    services = _subscribers(stack, key_template)
    if not services:
        pytest.skip(f"no service of the sim profile subscribes to {_short(key_template)}")
    stack.watch.violations.clear()
    message_type = topic.message_type
    # The stack's own first message on the key (if it publishes one), replayed later, old.
    replayed = stack.first_messages.get(key_template, [])
    if message_type is SimulatorReport:
        # The bridges find their transport in it: only the simulator's own report is valid.
        sample: Message = msgspec.json.decode(replayed[0], type=SimulatorReport)
    else:
        sample = valid_samples(time.monotonic())[message_type]
    invalid = invalid_payloads(sample)
    for what, payload in invalid:
        with pytest.raises(msgspec.MsgspecError):
            msgspec.json.decode(payload, type=message_type)
        assert what  # every case named, for the failure message below
    before = _decode_errors(stack, services)
    log_lines_before = {s: _drop_log_lines(stack, s, key_template) for s in services}
    drops_before = _drops(stack, key_template) if key_template in COMMAND_DROPS else 0
    publisher = stack.session.declare_publisher(
        _key(key_template),
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )
    started = time.monotonic()
    for _, payload in invalid:
        publisher.put(payload)
    garbage = b'{"stamp_s": "flood"'
    for _ in range(FLOOD):
        publisher.put(garbage)
    flooded_s = time.monotonic() - started
    # Valid, but must not matter: far past, far future, a replay of an old message.
    old = msgspec.json.encode(sample)
    fields = msgspec.to_builtins(sample)
    hostile = [_restamped(fields, stamp_s, message_type) for stamp_s in (0.0, 1.0e9)]
    valid = [*hostile, *(replayed[:1] or [old]), old]
    for payload in valid:
        publisher.put(payload)
    publisher.undeclare()
    expected = {s: before[s] + len(invalid) + FLOOD for s in services}

    def counted() -> bool:
        return _decode_errors(stack, services) == expected

    try:
        wait_until(counted, COUNT_TIMEOUT_S, f"decode_errors {expected}")
    except AssertionError:
        raise AssertionError(
            f"{_short(key_template)}: decode_errors {_decode_errors(stack, services)}, "
            f"expected {expected} ({len(invalid)} bad + {FLOOD} flood)"
        ) from None
    # Every drop is counted, but a flood is not a flood of log lines: one per key and second.
    elapsed_s = time.monotonic() - started
    for service in services:
        logged = _drop_log_lines(stack, service, key_template) - log_lines_before[service]
        assert 1 <= logged <= 2 + elapsed_s / DROP_LOG_PERIOD_S, f"{service}: {logged} lines"
    if key_template in COMMAND_DROPS:
        # A stranger's commands and states (and a replay of the owner's own) are dropped by
        # the judge: they never reach control's loop.
        wait_until(
            lambda: _drops(stack, key_template) == drops_before + len(valid),
            DROP_TIMEOUT_S,
            f"{len(valid)} command drops",
        )
    if "perception" in services:
        # The stranger's readings neither moved the estimator's clock nor locked a sensor
        # out: the estimate is fused from every sensor again (a heartbeat after the flood).
        sent_s = time.monotonic()

        def fused_again() -> bool:
            latest = stack.watch.latest("perception")
            return latest is not None and latest[0] > sent_s and latest[1].state == "ok"

        wait_until(fused_again, HEARTBEAT_TIMEOUT_S, "perception's estimate ok again")
    print(
        f"{_short(key_template)}: {len(invalid)} bad + {FLOOD} flood to {services}, "
        f"sent in {flooded_s:.2f} s, all counted within {time.monotonic() - started:.2f} s"
    )
    _assert_stack_healthy(stack)


def _ask(session: zenoh.Session, key: str, payload: bytes | None, timeout_s: float) -> Any:
    """Start a query; iterate the result for its replies."""
    if payload is None:
        return session.get(key, timeout=timeout_s)
    return session.get(key, payload=payload, timeout=timeout_s)


def _error_of(replies: Any) -> ErrorReply:
    (reply,) = list(replies)
    assert reply.err is not None, f"answered ok: {reply.ok.payload.to_bytes()[:200]!r}"
    return msgspec.json.decode(reply.err.payload.to_bytes(), type=ErrorReply)


def _huge_world() -> dict[str, Any]:
    return {"name": "huge", "size_m": [2_000.0, 2_000.0, 100.0], "resolution_m": 1.0}


@pytest.mark.parametrize("key_template", sorted(SERVED), ids=_short)
def test_query_answers_every_bad_request_with_a_clean_error(
    stack: Stack, key_template: str
) -> None:
    stack.watch.violations.clear()
    query = SERVED[key_template]
    (server,) = [n for n, i in INTERFACES.items() if query in i.serves]
    key = _key(key_template)
    request = valid_requests()[key_template]
    invalid = [("no payload", None), *invalid_payloads(request)]
    before = _decode_errors(stack, [server])[server]
    started = time.monotonic()
    for what, payload in invalid:
        error = _error_of(_ask(stack.session, key, payload, 10.0))
        assert error.error == "bad_request", f"{what}: {error}"
        name = "no payload" if payload is None else query.request_type.__name__
        assert name in error.detail, f"{what}: {error.detail}"
    pending = [_ask(stack.session, key, b"\xff garbage", 30.0) for _ in range(QUERY_FLOOD)]
    answers = [_error_of(replies).error for replies in pending]
    assert answers == ["bad_request"] * QUERY_FLOOD
    answered_s = time.monotonic() - started
    expected = before + len(invalid) - 1 + QUERY_FLOOD  # no payload: refused before decoding
    wait_until(
        lambda: _decode_errors(stack, [server])[server] == expected,
        COUNT_TIMEOUT_S,
        f"{server} decode_errors {expected}",
    )
    if "world" in msgspec.structs.asdict(request):
        huge = msgspec.structs.replace(request, world=_huge_world())  # type: ignore[type-var]
        error = _error_of(_ask(stack.session, key, msgspec.json.encode(huge), 10.0))
        assert error.error == "world_too_large", error
    # Still answering a valid request.
    replies = list(_ask(stack.session, key, msgspec.json.encode(request), 60.0))
    assert len(replies) == 1
    if replies[0].ok is not None:
        answer = msgspec.json.decode(replies[0].ok.payload.to_bytes(), type=query.reply_type)
        assert not isinstance(answer, MissionReply) or not answer.accepted, answer
    else:
        error = msgspec.json.decode(replies[0].err.payload.to_bytes(), type=ErrorReply)
        assert key_template in (
            topics.DECISION_MISSION.key_template,
            topics.GCS_MISSION.key_template,  # decision's refusal, forwarded
            topics.DECISION_COMMITTED.key_template,
        ), f"a valid request refused: {error}"
        assert error.error not in ("bad_request", "internal"), error
    print(
        f"{_short(key_template)}: {len(invalid)} bad + {QUERY_FLOOD} concurrent answered "
        f"bad_request in {answered_s:.2f} s"
    )
    _assert_stack_healthy(stack)
