"""The FCS bridge's decoding of the flight controller's estimate (ODOMETRY): a message built by
a plain pymavlink client, sent over UDP loopback to the bridge's link, arrives in the world
frame with its covariances converted exactly; what cannot be relayed is counted."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from landlib.mavlink_dialect import mavlink, mavutil, upper_triangle
from schemas.sensors import FlightControllerEstimate
from services.bridges.fcs_estimate import EstimateRelay
from services.bridges.mavlink_link import MavlinkLink, Odometry
from tests.conftest import wait_until

ROLL, PITCH, YAW = 0.1, -0.2, 0.3
"""The attitude sent (rad, FRD body in NED)."""
POSE = np.array(
    [
        [0.04, 0.01, 0.002, 0.0, 0.0, 0.0],
        [0.01, 0.09, 0.003, 0.0, 0.0, 0.0],
        [0.002, 0.003, 0.16, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1e-4, 2e-5, 3e-5],
        [0.0, 0.0, 0.0, 2e-5, 4e-4, 5e-5],
        [0.0, 0.0, 0.0, 3e-5, 5e-5, 9e-4],
    ]
)
"""x, y, z (north, east, down; m²), roll, pitch, yaw (FRD, NED; rad²)."""
TWIST = np.diag([0.0025, 0.0036, 0.0064, 0.0, 0.0, 0.0])
TWIST[0, 1] = TWIST[1, 0] = 0.001


@pytest.fixture
def link_and_client() -> Iterator[tuple[MavlinkLink, object]]:
    link = MavlinkLink("udpin:127.0.0.1:0")
    client = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{link.bound_port}",
        source_system=1,
        source_component=mavlink.MAV_COMP_ID_AUTOPILOT1,
        dialect="ardupilotmega",
    )
    try:
        yield link, client
    finally:
        client.close()
        link.close()


def _send(client: object, child_frame: int, velocity: tuple[float, float, float]) -> None:
    x, y, z, w = Rotation.from_euler("ZYX", [YAW, PITCH, ROLL]).as_quat()
    client.mav.odometry_send(  # type: ignore[attr-defined]
        12_345_678,
        mavlink.MAV_FRAME_LOCAL_NED,
        child_frame,
        10.0,
        20.0,
        -3.0,
        [w, x, y, z],
        *velocity,
        0.0,
        0.0,
        0.0,
        upper_triangle(POSE),
        upper_triangle(TWIST),
        4,
        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        100,
    )


def _received(link: MavlinkLink) -> Odometry:
    found: list[Odometry] = []

    def arrived() -> bool:
        event = link.receive(0.05)
        if isinstance(event, Odometry):
            found.append(event)
        return bool(found)

    wait_until(arrived, 3.0, "ODOMETRY at the bridge's link")
    return found[0]


def _relay(odometry: Odometry) -> tuple[list[FlightControllerEstimate], EstimateRelay]:
    out: list[FlightControllerEstimate] = []
    relay = EstimateRelay(out.append, origin_m=(1.0, 2.0, 0.5))
    relay.on_odometry(odometry)
    return out, relay


def _float32(value: float) -> float:
    return float(np.float32(value))


def test_an_odometry_from_pymavlink_arrives_in_the_world_frame_with_its_covariances(
    link_and_client,  # type: ignore[no-untyped-def]
) -> None:
    link, client = link_and_client
    _send(client, mavlink.MAV_FRAME_LOCAL_NED, (1.0, 2.0, -0.5))
    (estimate,), relay = _relay(_received(link))
    assert relay.counters == {"estimates": 1}
    assert estimate.stamp_s == 12.345678
    # NED (north 10, east 20, down -3) plus the origin (1, 2, 0.5) as ENU.
    assert estimate.position_m == (21.0, 12.0, 3.5)
    assert estimate.velocity_m_s == (2.0, 1.0, 0.5)
    assert estimate.reset_count == 4
    # FRD/NED attitude to FLU/ENU: roll kept, pitch flipped, yaw from east (float32 on the wire).
    assert estimate.roll_rad == pytest.approx(ROLL, abs=1e-6)
    assert estimate.pitch_rad == pytest.approx(-PITCH, abs=1e-6)
    assert estimate.yaw_rad == pytest.approx(math.pi / 2 - YAW, abs=1e-6)
    # Covariances: x/y swap (east, north), z's sign flips its cross terms; float32 exactly.
    f = _float32
    assert estimate.position_covariance_m2 == [
        *(f(0.09), f(0.01), f(-0.003)),
        *(f(0.01), f(0.04), f(-0.002)),
        *(f(-0.003), f(-0.002), f(0.16)),
    ]
    assert estimate.velocity_covariance_m2_s2 == [
        *(f(0.0036), f(0.001), 0.0),
        *(f(0.001), f(0.0025), 0.0),
        *(0.0, 0.0, f(0.0064)),
    ]
    assert estimate.attitude_covariance_rad2 == [
        *(f(1e-4), -f(2e-5), -f(3e-5)),
        *(-f(2e-5), f(4e-4), f(5e-5)),
        *(-f(3e-5), f(5e-5), f(9e-4)),
    ]


def test_a_body_frame_velocity_is_turned_into_the_world_with_its_covariance(
    link_and_client,  # type: ignore[no-untyped-def]
) -> None:
    link, client = link_and_client
    _send(client, mavlink.MAV_FRAME_BODY_FRD, (1.0, 0.0, 0.0))
    odometry = _received(link)
    (estimate,), _ = _relay(odometry)
    w, x, y, z = odometry.quaternion
    to_ned = Rotation.from_quat([x, y, z, w]).as_matrix()
    north, east, down = to_ned @ np.array([1.0, 0.0, 0.0])
    assert estimate.velocity_m_s == pytest.approx((east, north, -down), abs=1e-12)
    swap = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # NED -> ENU
    expected = swap @ to_ned @ TWIST.astype(np.float32)[0:3, 0:3] @ to_ned.T @ swap.T
    assert np.array(estimate.velocity_covariance_m2_s2).reshape(3, 3) == pytest.approx(
        expected, abs=1e-12
    )


def _odometry(**changes: object) -> Odometry:
    fields: dict[str, object] = {
        "time_usec": 1_000_000,
        "frame_id": mavlink.MAV_FRAME_LOCAL_NED,
        "child_frame_id": mavlink.MAV_FRAME_LOCAL_NED,
        "position_m": (1.0, 2.0, -3.0),
        "quaternion": (1.0, 0.0, 0.0, 0.0),
        "velocity_m_s": (0.0, 0.0, 0.0),
        "pose_covariance": tuple(upper_triangle(POSE)),
        "velocity_covariance": tuple(upper_triangle(TWIST)),
        "reset_counter": 0,
    }
    fields.update(changes)
    return Odometry(**fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"pose_covariance": (math.nan,) + (0.0,) * 20}, "no_covariance"),
        ({"velocity_covariance": (math.nan,) + (0.0,) * 20}, "no_covariance"),
        ({"position_m": (math.nan, 0.0, 0.0)}, "not_finite"),
        ({"quaternion": (0.0, 0.0, 0.0, 0.0)}, "not_finite"),
        ({"time_usec": 1_700_000_000_000_000}, "unix_time"),
        ({"frame_id": mavlink.MAV_FRAME_GLOBAL}, "frame"),
        ({"child_frame_id": mavlink.MAV_FRAME_GLOBAL}, "frame"),
    ],
)
def test_what_cannot_be_relayed_is_dropped_and_counted(
    changes: dict[str, object], reason: str
) -> None:
    out, relay = _relay(_odometry(**changes))
    assert out == []
    assert relay.counters == {"estimates": 0, f"estimates_{reason}": 1}
