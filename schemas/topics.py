"""The registry: every topic and query on the bus, declared once (design §3).

Key templates take ``{vehicle_id}``; nothing else in the code base spells a key. Each entry
carries its message type, its nominal rate and a schema version that goes into the payload
encoding (``application/json;<message>/v<version>``), so a reader can tell what it holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from schemas.base import Message
from schemas.objects import ObjectDetections, TrackedObjects
from schemas.occupancy import GridRequest, GridUpdate, OccupancyGrid
from schemas.planning import (
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionReply,
    MissionStatus,
    MotionIndices,
    PlanRequest,
    PlanResult,
    Progress,
    TaskCommand,
    TrajectoryResult,
)
from schemas.sensors import (
    AirspeedReading,
    BarometerReading,
    CameraImage,
    FlightControllerEstimate,
    GpsFix,
    ImuBatch,
    MagnetometerReading,
    UltrasonicRanges,
    VisionDetections,
)
from schemas.status import ClockTick, GcsHeartbeat, MapInfo, ServiceStatus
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
    OperatorModeCommand,
    RcInput,
    SimulatorReport,
    TransmitterControl,
    VehicleState,
)

KEY_PREFIX = "landair/{vehicle_id}"


@dataclass(frozen=True)
class Topic:
    """A published stream: ``message_type`` at about ``rate_hz`` (0 = on change).

    ``is_simulation_only`` marks streams that exist only with the simulator (ground truth):
    services refuse to subscribe to them unless their config says the profile is simulated.
    """

    key_template: str
    message_type: type[Message]
    rate_hz: float
    version: int = 1
    is_simulation_only: bool = False

    def key(self, vehicle_id: str) -> str:
        """The concrete key expression for ``vehicle_id``."""
        return self.key_template.format(vehicle_id=vehicle_id)

    @property
    def encoding(self) -> str:
        """The zenoh encoding of its payloads: JSON with the schema name and version."""
        return f"application/json;{self.message_type.__name__}/v{self.version}"


@dataclass(frozen=True)
class Query:
    """A request/response endpoint (zenoh queryable): ``request_type`` -> ``reply_type``."""

    key_template: str
    request_type: type[Message]
    reply_type: type[Message]
    version: int = 1

    def key(self, vehicle_id: str) -> str:
        """The concrete key expression for ``vehicle_id``."""
        return self.key_template.format(vehicle_id=vehicle_id)

    @property
    def encoding(self) -> str:
        """The zenoh encoding of its replies."""
        return f"application/json;{self.reply_type.__name__}/v{self.version}"


def _key(service: str, name: str) -> str:
    return f"{KEY_PREFIX}/{service}/{name}"


# --- simulator (software in the loop) -----------------------------------------------------
SIM_CLOCK = Topic(_key("sim", "clock"), ClockTick, 100.0)
SIM_REPORT = Topic(_key("sim", "report"), SimulatorReport, 1.0, is_simulation_only=True)
SIM_TRUTH = Topic(_key("sim", "truth"), VehicleState, 50.0, is_simulation_only=True)
SIM_GPS = Topic(_key("sim", "gps"), GpsFix, 10.0, is_simulation_only=True)
# The IMU samples at 200 Hz; its samples travel in batches at 100 Hz (v2: batches).
SIM_IMU = Topic(_key("sim", "imu"), ImuBatch, 100.0, version=2, is_simulation_only=True)
SIM_MAGNETOMETER = Topic(
    _key("sim", "magnetometer"), MagnetometerReading, 50.0, is_simulation_only=True
)
SIM_BAROMETER = Topic(_key("sim", "barometer"), BarometerReading, 20.0, is_simulation_only=True)
SIM_ULTRASONIC = Topic(_key("sim", "ultrasonic"), UltrasonicRanges, 10.0, is_simulation_only=True)
# The camera's static-obstacle detections (the moving objects are item 4's).
SIM_VISION = Topic(_key("sim", "vision"), VisionDetections, 10.0, is_simulation_only=True)
# The forward camera's picture for the operator (the image link; JPEG or PNG, 2-30 Hz).
SIM_CAMERA_IMAGE = Topic(_key("sim", "camera_image"), CameraImage, 4.0, is_simulation_only=True)
SIM_AIRSPEED = Topic(_key("sim", "airspeed"), AirspeedReading, 10.0, is_simulation_only=True)
# The object detector's scans of the world's moving objects (noisy, with misses and false ones).
SIM_OBJECTS = Topic(_key("sim", "objects"), ObjectDetections, 10.0, is_simulation_only=True)
# The simulated remote's sticks (on change): the simulator's receiver sends them as SBUS.
SIM_TRANSMITTER = Topic(
    _key("sim", "transmitter"), TransmitterControl, 0.0, is_simulation_only=True
)
# A motor fault injected into the simulated flight module (on demand: tests, the bench).
SIM_MOTOR_FAULT = Topic(
    _key("sim", "motor_fault"), MotorFaultInjection, 0.0, is_simulation_only=True
)

# --- perception ----------------------------------------------------------------------------
PERCEPTION_STATE = Topic(_key("perception", "state"), VehicleState, 50.0)
PERCEPTION_MAP = Topic(_key("perception", "map"), MapInfo, 1.0)
# The live grid: the sensed layer's changed regions (on change, at most the grid's
# update rate) and the full grid on request (docs/perception.md, "The live grid").
PERCEPTION_GRID_UPDATE = Topic(_key("perception", "grid_update"), GridUpdate, 0.0)
PERCEPTION_GRID = Query(_key("perception", "grid"), GridRequest, OccupancyGrid)
# Tracked moving objects with their intents and predicted positions (claim 1's prediction).
PERCEPTION_OBJECTS = Topic(_key("perception", "objects"), TrackedObjects, 10.0)

# --- decision ------------------------------------------------------------------------------
DECISION_PLAN = Query(_key("decision", "plan"), PlanRequest, PlanResult)
DECISION_MISSION = Query(_key("decision", "mission"), Mission, MissionReply)
DECISION_MOTION_INDICES = Topic(_key("decision", "motion_indices"), MotionIndices, 0.0)
DECISION_TASK = Topic(_key("decision", "task"), TaskCommand, 0.0)
# Decision's authorisation ([0057]): the only trajectory control follows, and its check.
DECISION_TRAJECTORY = Topic(_key("decision", "trajectory"), CommittedTrajectory, 0.0)
DECISION_COMMITTED = Query(_key("decision", "committed"), CommitQuery, CommittedTrajectory)
DECISION_MISSION_STATUS = Topic(_key("decision", "mission_status"), MissionStatus, 1.0)
# Decision's own failsafes (the geofence breach): an event, like control/failsafe.
DECISION_FAILSAFE = Topic(_key("decision", "failsafe"), FailsafeEvent, 0.0)

# --- trajectory ----------------------------------------------------------------------------
TRAJECTORY_GENERATE = Query(_key("trajectory", "generate"), MotionIndices, TrajectoryResult)

# --- control -------------------------------------------------------------------------------
CONTROL_GROUND_COMMAND = Topic(_key("control", "ground_command"), GroundCommand, 50.0)
CONTROL_FLIGHT_SETPOINT = Topic(_key("control", "flight_setpoint"), FlightSetpoint, 20.0)
# The pilot's sticks in the air (manual, airborne): the FCS bridge flies them as RC override.
CONTROL_FLIGHT_STICKS = Topic(_key("control", "flight_sticks"), FlightSticks, 50.0)
CONTROL_FLIGHT_COMMAND = Topic(_key("control", "flight_command"), FlightCommand, 0.0)
CONTROL_MODE = Topic(_key("control", "mode"), ModeStatus, 10.0)
CONTROL_MODE_REQUEST = Topic(_key("control", "mode_request"), OperatorModeCommand, 0.0)
CONTROL_PROGRESS = Topic(_key("control", "progress"), Progress, 2.0)
CONTROL_FAILSAFE = Topic(_key("control", "failsafe"), FailsafeEvent, 0.0)

# --- bridges -------------------------------------------------------------------------------
BRIDGE_GROUND_STATE = Topic(_key("bridges", "ground_state"), GroundState, 50.0)
BRIDGE_FLIGHT_STATE = Topic(_key("bridges", "flight_state"), FlightState, 10.0)
# The flight controller's own sensors (MAVLink HIGHRES_IMU and GPS_RAW_INT), relayed by the FCS
# bridge on the autopilot's clock: perception's inputs on the vehicle.
BRIDGE_IMU = Topic(_key("bridges", "imu"), ImuBatch, 100.0)
BRIDGE_GPS = Topic(_key("bridges", "gps"), GpsFix, 10.0)
BRIDGE_MAGNETOMETER = Topic(_key("bridges", "magnetometer"), MagnetometerReading, 50.0)
BRIDGE_BAROMETER = Topic(_key("bridges", "barometer"), BarometerReading, 20.0)
# The flight controller's own estimate with its covariance (MAVLink ODOMETRY), world ENU: what
# perception fuses in the air.
BRIDGE_FLIGHT_ESTIMATE = Topic(_key("bridges", "flight_estimate"), FlightControllerEstimate, 10.0)
# The flight module's ESCs and motors (ESC_TELEMETRY), each with its verdict.
BRIDGE_ACTUATORS = Topic(_key("bridges", "actuators"), ActuatorHealth, 10.0)

# --- RC gateway and ground station -----------------------------------------------------------
RC_INPUT = Topic(_key("rc_gateway", "input"), RcInput, 50.0)
# Where the gateway's ground-station stream listens, when it has one (a ground station beside
# the vehicle sends the page's sticks there).
RC_GROUND_STREAM = Topic(_key("rc_gateway", "ground_stream"), GroundStreamAddress, 1.0)
GCS_MISSION = Query(_key("gcs", "mission"), Mission, MissionReply)
GCS_HEARTBEAT = Topic(_key("gcs", "heartbeat"), GcsHeartbeat, 1.0)

# --- the supervisor (deploy side) ----------------------------------------------------------
# A service found dead or frozen (kind service_loss), raised when it goes down and cleared
# when its restart sends its first heartbeat.
SUPERVISOR_FAILSAFE = Topic(_key("supervisor", "failsafe"), FailsafeEvent, 0.0)

# --- every service -------------------------------------------------------------------------
STATUS_TEMPLATE = KEY_PREFIX + "/{service}/status"
HEALTH_TEMPLATE = KEY_PREFIX + "/health/{service}"


def status_topic(service: str) -> Topic:
    """The status heartbeat topic of ``service`` (>= 1 Hz)."""
    return Topic(STATUS_TEMPLATE.replace("{service}", service), ServiceStatus, 1.0)


def health_key(vehicle_id: str, service: str) -> str:
    """The liveliness token key of ``service`` (``*`` matches every service)."""
    return HEALTH_TEMPLATE.format(vehicle_id=vehicle_id, service=service)


def vehicle_of_health_key(key: str) -> str | None:
    """The vehicle id of a liveliness token's key (``health_key``), None for another key."""
    parts = key.split("/")
    template = HEALTH_TEMPLATE.split("/")
    if len(parts) != len(template) or parts[0] != template[0] or parts[2] != template[2]:
        return None
    return parts[1]


def registry() -> dict[str, Any]:
    """Every declared topic and query by its name in this module."""
    return {
        name: value
        for name, value in globals().items()
        if isinstance(value, Topic | Query) and name.isupper()
    }
