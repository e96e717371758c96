"""What each service publishes, subscribes to, serves and queries: declared once, here.

The bus enforces it (``runtime.bus.Bus`` refuses a key its service did not declare), each
service reports what it actually declared in its status heartbeat, and the README's diagram
and API table are generated from it (``python -m schemas.export``; a test fails when they
drift). The status heartbeat, the liveliness token and the simulation clock are the service
harness's (``runtime.service``), any service may use them, and they are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import topics
from schemas.topics import Query, Topic


@dataclass(frozen=True)
class ServiceInterface:
    """One service's keys. ``is_built`` is False for a planned service (drawn, not run)."""

    description: str
    publishes: tuple[Topic, ...] = ()
    subscribes: tuple[Topic, ...] = ()
    serves: tuple[Query, ...] = ()
    queries: tuple[Query, ...] = ()
    is_built: bool = True

    @property
    def has_keys(self) -> bool:
        """False for a service that uses no key of its own (the router)."""
        return bool(self.publishes or self.subscribes or self.serves or self.queries)

    def allows(self, role: str, entry: Topic | Query) -> bool:
        """True when ``entry`` is declared under ``role`` ("publishes", "subscribes", ...)."""
        return entry in getattr(self, role)


HARNESS_SUBSCRIBES = (topics.SIM_CLOCK,)
"""What the harness itself subscribes to for any service (``clock = "simulation"``)."""

SIM_SENSORS = (
    topics.SIM_GPS,
    topics.SIM_IMU,
    topics.SIM_MAGNETOMETER,
    topics.SIM_BAROMETER,
    topics.SIM_ULTRASONIC,
    topics.SIM_VISION,
    topics.SIM_AIRSPEED,
)

INTERFACES: dict[str, ServiceInterface] = {
    "router": ServiceInterface("zenoh router"),
    "supervisor": ServiceInterface(
        "restarts crashed and frozen services", publishes=(topics.SUPERVISOR_FAILSAFE,)
    ),
    "sim": ServiceInterface(
        "software-in-the-loop vehicle",
        publishes=(
            topics.SIM_CLOCK,
            topics.SIM_TRUTH,
            *SIM_SENSORS,
            topics.SIM_OBJECTS,
            topics.SIM_CAMERA_IMAGE,
            topics.SIM_REPORT,
        ),
        subscribes=(topics.SIM_TRANSMITTER, topics.SIM_MOTOR_FAULT),
    ),
    "perception": ServiceInterface(
        "state, map and moving objects",
        publishes=(
            topics.PERCEPTION_STATE,
            topics.PERCEPTION_MAP,
            topics.PERCEPTION_GRID_UPDATE,
            topics.PERCEPTION_OBJECTS,
        ),
        # sim/truth only with source = "simulation_truth"; the fused estimator never reads it.
        # The sensors from the simulator (sensors = "simulator") or the flight controller.
        # The live grid takes its pose from perception's own published state.
        subscribes=(
            topics.SIM_TRUTH,
            topics.SIM_IMU,
            topics.SIM_GPS,
            topics.SIM_MAGNETOMETER,
            topics.SIM_BAROMETER,
            topics.BRIDGE_IMU,
            topics.BRIDGE_GPS,
            topics.BRIDGE_MAGNETOMETER,
            topics.BRIDGE_BAROMETER,
            topics.BRIDGE_GROUND_STATE,
            topics.BRIDGE_FLIGHT_STATE,
            topics.BRIDGE_FLIGHT_ESTIMATE,
            topics.SIM_ULTRASONIC,
            topics.SIM_VISION,
            # The object detector's scans; its own state, for the vehicle's heading (intents).
            topics.SIM_OBJECTS,
            topics.PERCEPTION_STATE,
        ),
        serves=(topics.PERCEPTION_GRID,),
    ),
    "decision": ServiceInterface(
        "graph search, behaviour",
        publishes=(
            topics.DECISION_MOTION_INDICES,
            topics.DECISION_TRAJECTORY,
            topics.DECISION_MISSION_STATUS,
            topics.DECISION_FAILSAFE,
        ),
        subscribes=(
            topics.PERCEPTION_STATE,
            topics.PERCEPTION_OBJECTS,
            topics.CONTROL_PROGRESS,
            topics.DECISION_TASK,
            topics.CONTROL_MODE,
            topics.PERCEPTION_GRID_UPDATE,
        ),
        serves=(topics.DECISION_PLAN, topics.DECISION_MISSION, topics.DECISION_COMMITTED),
        queries=(topics.TRAJECTORY_GENERATE, topics.PERCEPTION_GRID),
    ),
    "trajectory": ServiceInterface(
        "OMPL, CasADi, FCL",
        subscribes=(topics.PERCEPTION_GRID_UPDATE,),
        serves=(topics.TRAJECTORY_GENERATE,),
        queries=(topics.PERCEPTION_GRID,),
    ),
    "control": ServiceInterface(
        "MPC, mode gate",
        publishes=(
            topics.CONTROL_GROUND_COMMAND,
            topics.CONTROL_FLIGHT_SETPOINT,
            topics.CONTROL_FLIGHT_COMMAND,
            topics.CONTROL_FLIGHT_STICKS,
            topics.CONTROL_MODE,
            topics.CONTROL_PROGRESS,
            topics.CONTROL_FAILSAFE,
            topics.DECISION_TASK,
        ),
        subscribes=(
            topics.PERCEPTION_STATE,
            topics.SIM_TRUTH,
            topics.BRIDGE_GROUND_STATE,
            topics.BRIDGE_FLIGHT_STATE,
            topics.BRIDGE_ACTUATORS,
            topics.RC_INPUT,
            topics.DECISION_TRAJECTORY,
            topics.DECISION_TASK,
            topics.DECISION_MISSION_STATUS,
            topics.CONTROL_MODE_REQUEST,
            topics.GCS_HEARTBEAT,
        ),
        queries=(topics.DECISION_COMMITTED,),
    ),
    "vcu_bridge": ServiceInterface(
        "VCU over CAN",
        publishes=(topics.BRIDGE_GROUND_STATE,),
        subscribes=(topics.CONTROL_GROUND_COMMAND, topics.CONTROL_MODE, topics.SIM_REPORT),
    ),
    "fcs_bridge": ServiceInterface(
        "FCS over MAVLink",
        # The sensors only with relay_sensors (the vehicle profile); the estimate only when
        # the autopilot streams ODOMETRY (relay_estimate); perception's state for the frame
        # alignment (control's targets in the autopilot's frame).
        publishes=(
            topics.BRIDGE_FLIGHT_STATE,
            topics.BRIDGE_FLIGHT_ESTIMATE,
            topics.BRIDGE_ACTUATORS,
            topics.BRIDGE_IMU,
            topics.BRIDGE_GPS,
            topics.BRIDGE_MAGNETOMETER,
            topics.BRIDGE_BAROMETER,
        ),
        subscribes=(
            topics.CONTROL_FLIGHT_COMMAND,
            topics.CONTROL_FLIGHT_SETPOINT,
            topics.CONTROL_FLIGHT_STICKS,
            topics.CONTROL_MODE,
            topics.PERCEPTION_STATE,
            topics.SIM_REPORT,
        ),
    ),
    "rc_gateway": ServiceInterface(
        "land-air remote: SBUS, MAVLink RC, UDP",
        publishes=(topics.RC_INPUT, topics.RC_GROUND_STREAM),
        subscribes=(topics.SIM_REPORT,),
    ),
    "gcs": ServiceInterface(
        "ground station: web page, missions",
        publishes=(topics.CONTROL_MODE_REQUEST, topics.GCS_HEARTBEAT),
        subscribes=(
            topics.PERCEPTION_STATE,
            topics.PERCEPTION_OBJECTS,
            topics.CONTROL_MODE,
            topics.CONTROL_FAILSAFE,
            topics.SUPERVISOR_FAILSAFE,
            topics.DECISION_TRAJECTORY,
            topics.DECISION_MISSION_STATUS,
            topics.DECISION_FAILSAFE,
            # The page's remote: where the gateway's ground stream listens, and what it made
            # of the sticks.
            topics.RC_GROUND_STREAM,
            topics.RC_INPUT,
            # The simulator's camera picture, with is_simulation = true (the sim profile).
            topics.SIM_CAMERA_IMAGE,
        ),
        serves=(topics.GCS_MISSION,),
        # decision/plan only when the operator clicks a goal; decision/mission per mission.
        queries=(topics.DECISION_PLAN, topics.DECISION_MISSION),
    ),
    "user": ServiceInterface(
        "the landair command line",
        publishes=(
            topics.CONTROL_MODE_REQUEST,
            topics.SIM_TRANSMITTER,
            topics.SIM_MOTOR_FAULT,
        ),
        subscribes=(
            topics.BRIDGE_ACTUATORS,
            topics.CONTROL_MODE,
            topics.CONTROL_PROGRESS,
            topics.CONTROL_FAILSAFE,
            topics.SUPERVISOR_FAILSAFE,
            topics.DECISION_MISSION_STATUS,
            topics.DECISION_FAILSAFE,
        ),
        queries=(topics.DECISION_PLAN, topics.DECISION_MISSION, topics.GCS_MISSION),
        is_built=False,
    ),
}


def _short(entry: Topic | Query) -> str:
    return entry.key_template.removeprefix(topics.KEY_PREFIX + "/")


def diagram() -> str:
    """The README's Mermaid flowchart: an arrow per producer and consumer, keys as labels."""
    lines = ["flowchart LR"]
    for name, interface in INTERFACES.items():
        if not interface.has_keys:
            continue
        shape = ("((", "))") if name == "user" else ("[", "]")
        lines.append(f"  {name}{shape[0]}{name}<br/>{interface.description}{shape[1]}")
    for producer, source in INTERFACES.items():
        for consumer, sink in INTERFACES.items():
            if producer == consumer:
                continue
            carried = [_short(t) for t in source.publishes if t in sink.subscribes]
            if carried:
                lines.append(f'  {producer} -- "{", ".join(carried)}" --> {consumer}')
            asked = [_short(q) + " ?>" for q in source.queries if q in sink.serves]
            if asked:
                lines.append(f'  {producer} -. "{", ".join(asked)}" .-> {consumer}')
    lines.append('  vcu_bridge == "CAN (vcu.dbc)" === sim')
    lines.append('  fcs_bridge == "MAVLink 2" === sim')
    lines.append('  gcs == "UDP ground RC stream (landlib.ground_rc)" === rc_gateway')
    return "\n".join(lines)


def _names(services: list[str]) -> str:
    return ", ".join(services) if services else "—"


def api_table() -> str:
    """The README's API table: every key, its kind, payload, who sends and who receives it."""
    rows = [
        "| key (under `landair/<vehicle_id>/`) | kind | payload | from | to |",
        "|---|---|---|---|---|",
    ]
    for entry in topics.registry().values():
        if isinstance(entry, Query):
            servers = [n for n, i in INTERFACES.items() if entry in i.serves]
            callers = [n for n, i in INTERFACES.items() if entry in i.queries]
            payload = f"`{entry.request_type.__name__}` -> `{entry.reply_type.__name__}`"
            rows.append(
                f"| `{_short(entry)}` | query | {payload} | {_names(callers)} | {_names(servers)} |"
            )
            continue
        producers = [n for n, i in INTERFACES.items() if entry in i.publishes]
        consumers = [n for n, i in INTERFACES.items() if entry in i.subscribes]
        kind = "topic (simulation only)" if entry.is_simulation_only else "topic"
        rows.append(
            f"| `{_short(entry)}` | {kind} | `{entry.message_type.__name__}` | "
            f"{_names(producers)} | {_names(consumers)} |"
        )
    rows.append(
        "| `<service>/status`, `health/<service>` | topic, liveliness | `ServiceStatus` | "
        "every service | — |"
    )
    return "\n".join(rows)


__all__ = ["INTERFACES", "ServiceInterface", "api_table", "diagram"]
