"""MAVLink RC input: messages built by pymavlink's encoders, parsed by pymavlink's parser."""

from __future__ import annotations

from typing import Any

import pytest

from landlib.mavlink_dialect import mavlink, mavutil
from services.rc_gateway.mavlink_input import MavlinkRcLink, frame_from_message
from tests.conftest import wait_until

GROUND_SYSTEM = 255


def parse(build: Any) -> Any:
    """Encode with a ground station's pymavlink, parse the bytes with another parser."""
    sender = mavlink.MAVLink(None, srcSystem=GROUND_SYSTEM, srcComponent=190)
    data = build(sender).pack(sender)
    receiver = mavlink.MAVLink(None)
    messages = receiver.parse_buffer(data)
    assert messages is not None and len(messages) == 1
    return messages[0]


def test_rc_channels_gives_chancount_channels_and_rssi() -> None:
    values = [1000 + 50 * index for index in range(18)]
    message = parse(lambda mav: mav.rc_channels_encode(1234, 8, *values, 127))
    frame = frame_from_message(message)
    assert frame is not None and frame.source == "mavlink"
    assert frame.channels_us == tuple(values[:8])
    assert frame.link_quality == pytest.approx(127 / 254)
    unknown = frame_from_message(parse(lambda mav: mav.rc_channels_encode(0, 18, *values, 255)))
    assert unknown is not None and unknown.link_quality is None
    assert len(unknown.channels_us) == 18


def test_rc_channels_override_ignored_fields_are_not_provided() -> None:
    values = [1500, 0, 65535, 65534, 1900] + [0] * 13
    message = parse(lambda mav: mav.rc_channels_override_encode(1, 1, *values))
    frame = frame_from_message(message)
    assert frame is not None
    assert frame.channels_us[:5] == (1500, None, None, None, 1900)
    assert all(value is None for value in frame.channels_us[5:])


def test_manual_control_axes_and_buttons_as_virtual_channels() -> None:
    # x pitch 1000, y roll -500, z thrust 750, r yaw 0; buttons 0 and 2 pressed.
    message = parse(lambda mav: mav.manual_control_encode(1, 1000, -500, 750, 0, 0b101))
    frame = frame_from_message(message)
    assert frame is not None
    assert frame.channels_us[:4] == (1250, 2000, 1750, 1500)
    assert frame.channels_us[4:8] == (2000, 1000, 2000, 1000)
    assert len(frame.channels_us) == 20
    invalid = frame_from_message(
        parse(lambda mav: mav.manual_control_encode(1, 0x7FFF, 0, 500, 0, 0))
    )
    assert invalid is not None and invalid.channels_us[1] is None


def test_other_messages_are_not_rc() -> None:
    heartbeat = parse(lambda mav: mav.heartbeat_encode(6, 8, 0, 0, 4))
    assert frame_from_message(heartbeat) is None


def test_link_over_udp_takes_the_ground_system_and_counts_the_rest() -> None:
    link = MavlinkRcLink("udpin:127.0.0.1:0", ground_system_id=GROUND_SYSTEM, system_id=1)
    port = link.bound_port
    assert port
    ground = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=GROUND_SYSTEM)
    stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=42)
    try:
        frames = []

        def received() -> bool:
            stranger.mav.rc_channels_override_send(1, 1, *([1200] * 18))
            ground.mav.heartbeat_send(6, 8, 0, 0, 4)
            ground.mav.rc_channels_override_send(1, 1, *([1600] * 8 + [0] * 10))
            for _ in range(3):
                frame = link.receive(0.05)
                if frame is not None:
                    frames.append(frame)
            counters = link.counters
            return frames and counters["foreign_messages"] and counters["unused_messages"]

        wait_until(received, 5.0, "RC frames, a foreign and an unused message over UDP")
        assert all(frame.channels_us[:8] == (1600,) * 8 for frame in frames)
    finally:
        ground.close()
        stranger.close()
        link.close()
