"""The page as a stand-in remote: one page's sticks become the gateway's ground-stream
packets on its mapping; one page drives; a closed or silent page stops the stream; leaving
manual hands it back."""

from __future__ import annotations

from landlib.rc_channels import ChannelMapping
from services.gcs.remote import HANDBACK_PACKETS, PageRemote, ground_pulses
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.mapping import map_frame

MAPPING = ChannelMapping()
TIMEOUT_S = 0.3


def remote() -> PageRemote:
    return PageRemote("gcs-test", MAPPING, TIMEOUT_S)


def test_sticks_map_back_to_the_same_values_on_the_gateways_mapping() -> None:
    ground = map_frame(
        RcFrame(
            channels_us=tuple(
                ground_pulses("ground", {"throttle": 0.5, "steering": -1.0}, MAPPING)
            ),
            source="ground_stream",
        ),
        MAPPING,
    )
    assert (ground.throttle, ground.brake, ground.steering) == (0.5, 0.0, -1.0)
    assert (ground.mode_switch, ground.flight_switch, ground.is_kill) == ("auto", "ground", False)
    both = ground_pulses("ground", {"throttle": 1.0, "brake": 0.4}, MAPPING)
    assert both[MAPPING.throttle.channel - 1] == 1300  # the brake wins: 1500 - 0.4 x 500
    air = ground_pulses("air", {"roll": 0.2, "pitch": 1.0, "yaw": -0.5, "climb": 0.25}, MAPPING)
    assert air[:4] == [1600, 2000, 1625, 1250]


def test_one_page_drives_and_the_stream_stops_when_it_goes() -> None:
    page_remote = remote()
    assert page_remote.packet(0.0, 10.0, is_manual=True) is None  # nobody drives
    assert page_remote.take(1, "ground", {"steering": 1.0}, 0.0) == "moved"
    assert page_remote.take(1, "ground", {"steering": 1.0}, 0.01) == "held"
    assert page_remote.take(2, "ground", {"steering": -1.0}, 0.05) == "refused"
    first = page_remote.packet(0.06, 10.06, is_manual=True)
    second = page_remote.packet(0.08, 10.08, is_manual=True)
    assert first is not None and second is not None
    assert (first.sender, first.sequence, second.sequence, second.stamp_s) == (
        "gcs-test",
        1,
        2,
        10.08,
    )
    assert first.channels_us[0] == 2000 and not first.is_handback
    # Silent for longer than the page timeout: no more packets, another page may drive.
    assert page_remote.packet(0.01 + TIMEOUT_S + 0.01, 11.0, is_manual=True) is None
    assert page_remote.take(2, "ground", {"steering": -1.0}, 0.5) == "moved"
    page_remote.close(2)
    assert page_remote.packet(0.51, 11.0, is_manual=True) is None
    assert page_remote.counters["stick_messages_refused"] == 1


def test_leaving_manual_hands_the_stream_back_in_a_few_packets() -> None:
    page_remote = remote()
    page_remote.take(1, "ground", {"throttle": 1.0}, 0.0)
    assert page_remote.packet(0.01, 1.0, is_manual=True) is not None
    handbacks = [page_remote.packet(0.02 + 0.02 * i, 1.0, is_manual=False) for i in range(5)]
    sent = [packet for packet in handbacks if packet is not None]
    assert len(sent) == HANDBACK_PACKETS and all(packet.is_handback for packet in sent)
    assert sent[0].channels_us[MAPPING.throttle.channel - 1] == 1500
    assert page_remote.driver is None and handbacks[HANDBACK_PACKETS:] == [None, None]
