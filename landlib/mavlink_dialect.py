"""The one place pymavlink is loaded: MAVLink 2, ArduPilot's dialect, names for its numbers.

Both ends of the FCS link (the bridge's ``mavlink_link`` and the simulator's
``mavlink_autopilot``) take the dialect from here, so they speak the same protocol version
and give numbers the same names. Every name comes from pymavlink, never a hand table:
Copter modes from ``mavutil.mode_mapping_acm``, command results and landed states from the
dialect's enums.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink loads: speak MAVLink 2

import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from pymavlink import mavutil as _mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as _dialect  # noqa: E402

from schemas.vehicle import LandedStateName  # noqa: E402

mavutil: Any = _mavutil
mavlink: Any = _dialect
"""The ardupilotmega dialect module (MAVLink 2): message classes, enums, MAVLINK_MSG_ID_*."""

COPTER_MODE_NAMES: dict[int, str] = dict(mavutil.mode_mapping_acm)
"""ArduPilot Copter ``custom_mode`` number -> mode name (pymavlink's table)."""
COPTER_MODE_NUMBERS: dict[str, int] = {name: number for number, name in COPTER_MODE_NAMES.items()}
"""Mode name -> Copter ``custom_mode`` number (the inverse)."""

RESULT_NAMES: dict[int, str] = {
    value: entry.name.removeprefix("MAV_RESULT_")
    for value, entry in mavlink.enums["MAV_RESULT"].items()
    if not entry.name.endswith("_ENUM_END")
}
"""MAV_RESULT value -> its name without the prefix (ACCEPTED, DENIED, FAILED, ...)."""
RESULT_NUMBERS: dict[str, int] = {name: value for value, name in RESULT_NAMES.items()}

LANDED_STATE_NAMES: dict[int, LandedStateName] = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "unknown",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on_ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in_air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "takeoff",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}
"""MAV_LANDED_STATE value -> the name ``FlightState.landed_state`` uses."""
LANDED_STATE_NUMBERS: dict[LandedStateName, int] = {
    name: value for value, name in LANDED_STATE_NAMES.items()
}

HIGHRES_IMU_SAMPLE_FIELDS = (
    mavlink.HIGHRES_IMU_UPDATED_XACC
    | mavlink.HIGHRES_IMU_UPDATED_YACC
    | mavlink.HIGHRES_IMU_UPDATED_ZACC
    | mavlink.HIGHRES_IMU_UPDATED_XGYRO
    | mavlink.HIGHRES_IMU_UPDATED_YGYRO
    | mavlink.HIGHRES_IMU_UPDATED_ZGYRO
)
"""HIGHRES_IMU's ``fields_updated`` bits of an IMU sample (specific force and rates)."""
HIGHRES_IMU_MAGNETOMETER_FIELDS = (
    mavlink.HIGHRES_IMU_UPDATED_XMAG
    | mavlink.HIGHRES_IMU_UPDATED_YMAG
    | mavlink.HIGHRES_IMU_UPDATED_ZMAG
)
"""... of a magnetometer reading."""
HIGHRES_IMU_BAROMETER_FIELDS = (
    mavlink.HIGHRES_IMU_UPDATED_ABS_PRESSURE | mavlink.HIGHRES_IMU_UPDATED_PRESSURE_ALT
)
"""... of a barometer reading (absolute pressure and the altitude it implies)."""

FORCE_ARM_MAGIC = 21196
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming or disarming (the command's
documented magic number; ArduPilot skips its checks)."""


def copter_mode_name(number: int) -> str:
    """The Copter mode name of ``custom_mode`` ``number`` ("MODE_<n>" for one pymavlink does
    not know)."""
    return COPTER_MODE_NAMES.get(number, f"MODE_{number}")


def message_name(message_id: int) -> str:
    """The dialect's name of a message id ("MESSAGE_<n>" for one it does not define)."""
    message_class = mavlink.mavlink_map.get(message_id)
    return str(message_class.msgname) if message_class is not None else f"MESSAGE_{message_id}"


def is_corrupt(message: Any) -> bool:
    """True for what pymavlink parsed but nobody can trust: BAD_DATA (a bad prefix, length or
    checksum), and a message id the dialect does not define (``MAVLink_unknown``, whose
    checksum cannot be checked without the message's CRC_EXTRA: garbage, or a foreign
    dialect)."""
    return message.get_type() == "BAD_DATA" or isinstance(message, mavlink.MAVLink_unknown)


_UPPER_ROWS, _UPPER_COLUMNS = np.triu_indices(6)


def upper_triangle(matrix: NDArray[np.float64]) -> list[float]:
    """A symmetric 6 x 6 matrix as ODOMETRY's 21 covariance numbers: the upper right
    triangle, row-major (the first six are the first row)."""
    return [float(value) for value in matrix[_UPPER_ROWS, _UPPER_COLUMNS]]


def from_upper_triangle(values: Sequence[float]) -> NDArray[np.float64]:
    """The symmetric 6 x 6 matrix of ODOMETRY's 21 covariance numbers."""
    matrix = np.zeros((6, 6))
    matrix[_UPPER_ROWS, _UPPER_COLUMNS] = values
    return matrix + np.triu(matrix, 1).T
