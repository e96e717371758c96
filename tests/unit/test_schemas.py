"""Every bus message round-trips through JSON and rejects a bad value naming the field."""

from __future__ import annotations

from typing import Any

import msgspec
import pytest

from schemas.export import SCHEMA_DIR, message_types, render_schemas

POINT = [1.0, 2.0, 3.0]
SEGMENT = {
    "mode": "drive",
    "points_m": [POINT, [2.0, 2.0, 0.0]],
    "length_m": 1.0,
    "speed_limit_m_s": 5.0,
}
SAMPLE = {
    "t_s": 0.0,
    "position_m": POINT,
    "velocity_m_s": [0.0, 0.0, 0.0],
    "yaw_rad": 0.1,
    "mode": "fly",
}
TRAJECTORY = {"plan_id": "p1", "samples": [SAMPLE], "stamp_s": 1.0}
STATE = {
    "stamp_s": 1.0,
    "position_m": POINT,
    "velocity_m_s": [1.0, 0.0, 0.0],
    "yaw_rad": 0.0,
    "mode": "drive",
    "is_airborne": False,
}

# One valid document per message type, and one field with a value outside its limits.
GRID_REGION = {"first_cell": [0, 0, 0], "cell_counts": [1, 1, 1], "occupied": "eJxjAAAAAQAB"}
DETECTION = {"kind": "box", "center_m": [5.0, 0.0, 1.0], "yaw_rad": 0.0, "size_m": [2.0, 2.0, 2.0]}

EXAMPLES: dict[str, tuple[dict[str, Any], str, Any]] = {
    "AirspeedReading": ({"stamp_s": 1.0, "airspeed_m_s": 3.0}, "airspeed_m_s", -1.0),
    "BarometerReading": (
        {"stamp_s": 1.0, "pressure_pa": 101325.0, "altitude_m": 3.0},
        "pressure_pa",
        0.0,
    ),
    "FlightControllerEstimate": (
        {
            "stamp_s": 1.0,
            "position_m": [1.0, 2.0, 3.0],
            "velocity_m_s": [0.0, 0.0, 0.0],
            "roll_rad": 0.0,
            "pitch_rad": 0.0,
            "yaw_rad": 0.0,
            "position_covariance_m2": [0.1, 0, 0, 0, 0.1, 0, 0, 0, 0.2],
            "velocity_covariance_m2_s2": [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01],
            "attitude_covariance_rad2": [1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 4e-4],
        },
        "position_covariance_m2",
        [0.1, 0.0],
    ),
    "CameraImage": (
        {
            "stamp_s": 1.0,
            "encoding": "jpeg",
            "width_px": 4,
            "height_px": 3,
            "position_m": [1.0, 2.0, 0.0],
            "yaw_rad": 0.0,
            "field_of_view_rad": 1.5,
            "data": "/9j/",
        },
        "encoding",
        "gif",
    ),
    "ClockTick": ({"stamp_s": 1.0, "speed_factor": 4.0}, "speed_factor", 0.0),
    "ErrorReply": ({"error": "bad_request", "detail": "start_m is outside the map"}, "error", ""),
    "FlightCommand": (
        {
            "stamp_s": 1.0,
            "action": "takeoff",
            "altitude_m": 10.0,
            "command_id": 7,
            "deadline_s": 31.0,
        },
        "action",
        "jump",
    ),
    "FlightSetpoint": (
        {"stamp_s": 1.0, "position_m": POINT, "velocity_m_s": [1.0, 0.0, 0.0], "yaw_rad": 0.5},
        "yaw_rad",
        100.0,
    ),
    "FlightSticks": (
        {"stamp_s": 1.0, "roll": 0.5, "pitch": -0.25, "yaw": 0.0, "climb": 1.0},
        "climb",
        1.5,
    ),
    "ActuatorHealth": (
        {
            "stamp_s": 1.0,
            "is_armed": True,
            "motors": [
                {
                    "motor": 3,
                    "name": "motor_3",
                    "rpm": 1500.0,
                    "current_a": 56.0,
                    "voltage_v": 390.0,
                    "temperature_c": 104.0,
                    "age_s": 0.05,
                    "verdict": "over_temperature",
                    "reason": "ESC at 104 °C (limit 100 °C)",
                }
            ],
            "faulty": ["motor_3"],
        },
        "motors",
        [{"motor": 13, "name": "motor_13"}],
    ),
    "GroundStreamAddress": (
        {"stamp_s": 1.0, "host": "127.0.0.1", "port": 14600},
        "port",
        0,
    ),
    "MotorFaultInjection": (
        {"stamp_s": 1.0, "motor": 3, "kind": "overheat"},
        "kind",
        "melted",
    ),
    "FlightState": (
        {
            "stamp_s": 1.0,
            "is_connected": True,
            "is_armed": False,
            "flight_mode": "GUIDED",
            "landed_state": "on_ground",
            "position_m": POINT,
            "velocity_m_s": [0.0, 0.0, 0.0],
            "roll_rad": 0.0,
            "pitch_rad": 0.0,
            "yaw_rad": 0.0,
            "battery_voltage_v": 24.0,
            "battery_fraction": 0.9,
            "gps_fix_type": 3,
            "satellites_visible": 12,
            "is_ekf_position_ok": True,
            "is_ready_to_arm": True,
        },
        "battery_fraction",
        1.5,
    ),
    "GpsFix": (
        {
            "stamp_s": 1.0,
            "latitude_deg": 31.3,
            "longitude_deg": 120.6,
            "altitude_m": 10.0,
            "velocity_m_s": [0.0, 0.0, 0.0],
            "horizontal_accuracy_m": 0.5,
            "fix_type": 3,
        },
        "latitude_deg",
        91.0,
    ),
    "GroundCommand": (
        {"stamp_s": 1.0, "target_speed_m_s": 2.0, "steering_angle_rad": 0.1},
        "target_speed_m_s",
        99.0,
    ),
    "GroundState": (
        {
            "stamp_s": 1.0,
            "speed_m_s": 2.0,
            "steering_angle_rad": 0.0,
            "gear": "drive",
            "is_drive_enabled": True,
            "motor_rpm": 1000.0,
            "motor_current_a": 10.0,
            "motor_temperature_c": 40.0,
        },
        "gear",
        "turbo",
    ),
    "ImuBatch": (
        {
            "stamp_s": 1.0,
            "sample_period_s": 0.005,
            "samples": [
                {
                    "stamp_s": 1.0,
                    "acceleration_m_s2": [0.0, 0.0, 9.8],
                    "angular_rate_rad_s": [0.0, 0.0, 0.0],
                }
            ],
        },
        "samples",
        [{"stamp_s": 1.0, "acceleration_m_s2": [0.0, 0.0], "angular_rate_rad_s": [0, 0, 0]}],
    ),
    "MagnetometerReading": ({"stamp_s": 1.0, "field_ut": [20.0, 0.0, -40.0]}, "stamp_s", -1.0),
    "MapInfo": (
        {
            "stamp_s": 1.0,
            "world_name": "river",
            "size_m": [200.0, 120.0, 40.0],
            "resolution_m": 1.0,
            "cells": [200, 120, 40],
            "occupied_cells": 5,
            "drivable_cells": 7,
        },
        "resolution_m",
        0.0,
    ),
    "Mission": ({"mission_id": "m1", "waypoints_m": [POINT]}, "waypoints_m", []),
    "MissionReply": ({"mission_id": "m1", "accepted": True}, "mission_id", "has space"),
    "ModeStatus": (
        {"stamp_s": 1.0, "mode": "manual", "phase": "ground", "reason": "rc"},
        "mode",
        "party",
    ),
    "MissionStatus": (
        {"stamp_s": 1.0, "mission_id": "m1", "state": "failed", "detail": "no landing point"},
        "state",
        "lost",
    ),
    "FailsafeEvent": (
        {
            "stamp_s": 1.0,
            "service": "control",
            "kind": "vcu_timeout",
            "state": "raised",
            "action": "stop",
            "detail": "no ground state for 0.5 s",
            "is_latched": True,
        },
        "kind",
        "bad_luck",
    ),
    "GcsHeartbeat": ({"stamp_s": 1.0, "operator": "ops"}, "operator", "has space"),
    "MotionIndices": (
        {
            "plan_id": "p1",
            "round": 0,
            "segments": [SEGMENT],
            "takeoff_points_m": [],
            "landing_points_m": [],
        },
        "segments",
        [],
    ),
    "ObjectDetections": (
        {
            "stamp_s": 1.0,
            "position_sigma_m": 0.15,
            "range_m": 40.0,
            "detections": [
                {"position_m": [1.0, 2.0, 0.0], "kind": "pedestrian", "radius_m": 0.4}
            ],
        },
        "detections",
        [{"position_m": [1.0, 2.0, 0.0], "kind": "tree", "radius_m": 0.4}],
    ),
    "TrackedObjects": (
        {
            "stamp_s": 1.0,
            "confidence": 0.95,
            "tracks": [
                {
                    "track_id": 1,
                    "kind": "pedestrian",
                    "position_m": [1.0, 2.0, 0.0],
                    "velocity_m_s": [0.0, 1.2, 0.0],
                    "position_sigma_m": [0.1, 0.1, 0.05],
                    "velocity_sigma_m_s": [0.1, 0.1, 0.05],
                    "radius_m": 0.4,
                    "intent": "crossing",
                    "hits": 12,
                    "age_s": 1.5,
                    "predictions": [
                        {"stamp_s": 1.0, "position_m": [1.0, 2.0, 0.0], "radius_m": 0.8}
                    ],
                }
            ],
        },
        "confidence",
        1.0,
    ),
    "OperatorModeCommand": (
        {"stamp_s": 1.0, "requested_mode": "manual", "operator": "gcs"},
        "requested_mode",
        "auto",
    ),
    "PlanRequest": ({"start_m": POINT, "goal_m": [9.0, 9.0, 0.0]}, "goal_m", [1.0, 2.0]),
    "PlanResult": (
        {
            "status": "ok",
            "segments": [SEGMENT],
            "takeoff_points_m": [],
            "landing_points_m": [],
            "length_m": {"drive_m": 1.0, "fly_m": 0.0},
            "energy_j": 10.0,
            "duration_s": 1.0,
            "expanded_nodes": 3,
            "planning_time_s": 0.01,
        },
        "energy_j",
        -1.0,
    ),
    "Progress": (
        {
            "plan_id": "p1",
            "segment_index": 0,
            "distance_to_go_m": 3.0,
            "eta_s": 2.0,
            "stamp_s": 1.0,
        },
        "eta_s",
        -2.0,
    ),
    "RcInput": (
        {
            "stamp_s": 1.0,
            "throttle": 0.5,
            "steering": -0.2,
            "mode_switch": "manual",
            "is_signal_ok": True,
        },
        "steering",
        2.0,
    ),
    "ServiceStatus": ({"service": "decision", "stamp_s": 1.0, "state": "ok"}, "state", "sleepy"),
    "TaskCommand": (
        {"action": "terminate", "reason": "manual takeover", "stamp_s": 1.0},
        "action",
        "pause",
    ),
    "CommittedTrajectory": (
        {"mission_id": "river", "leg_index": 0, "trajectory": TRAJECTORY, "stamp_s": 1.0},
        "leg_index",
        -1,
    ),
    "CommitQuery": ({"mission_id": "river", "leg_index": 2}, "leg_index", 100),
    "TrajectoryResult": (
        {
            "verdict": "ok",
            "trajectory": TRAJECTORY,
            "candidates": [],
            "round": 0,
            "planning_time_s": 0.1,
        },
        "verdict",
        "maybe",
    ),
    "UltrasonicRanges": (
        {"stamp_s": 1.0, "bearings_rad": [0.0], "ranges_m": [2.0], "max_range_m": 5.0},
        "ranges_m",
        [-1.0],
    ),
    "TransmitterControl": (
        {"stamp_s": 1.0, "channels_us": [1500] * 4 + [2000] + [1000] * 13, "is_powered": False},
        "channels_us",
        [1500] * 17,
    ),
    "SimulatorReport": (
        {
            "stamp_s": 1.0,
            "can_interface": "slcan",
            "can_channel": "/dev/pts/3",
            "mavlink_url": "udpout:127.0.0.1:14550",
        },
        "can_interface",
        "usb",
    ),
    "VehicleState": (STATE, "mode", "swim"),
    "VisionDetections": (
        {"stamp_s": 1.0, "range_m": 30.0, "field_of_view_rad": 1.57, "detections": [DETECTION]},
        "field_of_view_rad",
        7.0,
    ),
    "GridUpdate": (
        {
            "stamp_s": 1.0,
            "grid_id": "perception-1",
            "world_name": "w",
            "version": 1,
            "region": GRID_REGION,
        },
        "version",
        0,
    ),
    "GridRequest": ({"requester": "decision"}, "requester", ""),
    "OccupancyGrid": (
        {
            "stamp_s": 1.0,
            "grid_id": "perception-1",
            "version": 0,
            "world": {"name": "w", "size_m": [1.0, 1.0, 1.0], "resolution_m": 1.0},
            "sensed": GRID_REGION,
        },
        "version",
        -1,
    ),
    "World": ({"name": "w", "size_m": [10.0, 10.0, 5.0], "resolution_m": 1.0}, "resolution_m", 0.0),
}

TYPES = {message_type.__name__: message_type for message_type in message_types()}


def test_every_message_type_has_an_example() -> None:
    assert sorted(TYPES) == sorted(EXAMPLES)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_round_trip(name: str) -> None:
    document, _, _ = EXAMPLES[name]
    message = msgspec.convert(document, type=TYPES[name])
    encoded = msgspec.json.encode(message)
    assert msgspec.json.decode(encoded, type=TYPES[name]) == message


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_bad_value_is_rejected_naming_the_field(name: str) -> None:
    document, field, bad_value = EXAMPLES[name]
    with pytest.raises(msgspec.ValidationError, match=rf"\$\.{field}"):
        msgspec.json.decode(msgspec.json.encode({**document, field: bad_value}), type=TYPES[name])


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_unknown_field_is_rejected(name: str) -> None:
    document, _, _ = EXAMPLES[name]
    with pytest.raises(msgspec.ValidationError, match="unknown field `colour`"):
        msgspec.json.decode(msgspec.json.encode({**document, "colour": 1}), type=TYPES[name])


def test_a_flight_command_deadline_must_follow_its_stamp() -> None:
    document = {**EXAMPLES["FlightCommand"][0], "deadline_s": 1.0}
    with pytest.raises(msgspec.ValidationError, match=r"deadline_s \(1.0\) must be later"):
        msgspec.json.decode(msgspec.json.encode(document), type=TYPES["FlightCommand"])


def test_messages_are_frozen_and_keyword_only() -> None:
    message = msgspec.convert(EXAMPLES["TaskCommand"][0], type=TYPES["TaskCommand"])
    with pytest.raises(AttributeError):
        message.reason = "changed"  # type: ignore[misc]
    with pytest.raises(TypeError):
        TYPES["TaskCommand"]("terminate", "why", 1.0)


def test_committed_json_schemas_match_the_code() -> None:
    rendered = render_schemas()
    committed = {path.name: path.read_text() for path in SCHEMA_DIR.glob("*.json")}
    assert sorted(committed) == sorted(rendered), "run `python -m schemas.export`"
    for name, text in rendered.items():
        assert committed[name] == text, (
            f"{name} drifted from the code: run python -m schemas.export"
        )
