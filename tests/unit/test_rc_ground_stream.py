"""The ground station's UDP stream: packets as data, stale and replayed ones rejected."""

from __future__ import annotations

import msgspec
import pytest

from services.rc_gateway.ground_stream import (
    GroundRcPacket,
    PacketGate,
    decode_packet,
    encode_packet,
)

CHANNELS = [1500] * 8


def packet(sequence: int, stamp_s: float, sender: str = "gcs-a", **fields: object) -> bytes:
    return encode_packet(
        GroundRcPacket(
            sender=sender, sequence=sequence, stamp_s=stamp_s, channels_us=CHANNELS, **fields
        )  # type: ignore[arg-type]
    )


def test_packet_round_trips_as_msgpack() -> None:
    data = packet(7, 12.5, is_failsafe=True)
    assert msgspec.msgpack.decode(data) == {
        "sender": "gcs-a",
        "sequence": 7,
        "stamp_s": 12.5,
        "channels_us": CHANNELS,
        "is_failsafe": True,
    }
    assert decode_packet(data).sequence == 7


def test_fresh_in_order_packets_are_taken_with_a_clock_offset() -> None:
    gate = PacketGate(max_age_s=0.2, sender_timeout_s=1.0)
    # The sender's clock is 1000 s behind ours: only the spread of delays matters.
    for sequence in range(1, 6):
        outcome, frame, _ = gate.admit(
            packet(sequence, 0.02 * sequence), 1000.0 + 0.02 * sequence + 0.01
        )
        assert outcome == "taken" and frame is not None
    assert frame.channels_us == tuple(CHANNELS) and frame.source == "ground_stream"
    assert gate.counters["packets_taken"] == 5


def test_replayed_duplicate_and_out_of_order_packets_are_rejected() -> None:
    gate = PacketGate(max_age_s=0.2, sender_timeout_s=1.0)
    assert gate.admit(packet(5, 1.0), 1.0)[0] == "taken"
    assert gate.admit(packet(5, 1.0), 1.01)[0:3:2] == ("replayed", "sequence 5 after 5")
    assert gate.admit(packet(3, 0.96), 1.02)[0] == "replayed"
    assert gate.admit(packet(6, 1.02), 1.03)[0] == "taken"
    assert gate.counters["packets_replayed"] == 2


def test_stale_packet_is_rejected_by_the_senders_clock() -> None:
    gate = PacketGate(max_age_s=0.2, sender_timeout_s=1.0)
    assert gate.admit(packet(1, 50.0), 10.0)[0] == "taken"  # least delay -40 s
    outcome, frame, reason = gate.admit(packet(2, 50.02), 10.25)
    assert (outcome, frame) == ("stale", None) and reason == "sequence 2 0.230 s late"
    assert gate.admit(packet(3, 50.3), 10.3)[0] == "taken"
    assert gate.counters["packets_stale"] == 1


def test_another_sender_only_after_the_current_one_is_silent() -> None:
    gate = PacketGate(max_age_s=0.2, sender_timeout_s=1.0)
    assert gate.admit(packet(10, 1.0), 1.0)[0] == "taken"
    assert gate.admit(packet(1, 5.0, sender="gcs-b"), 1.5)[0] == "foreign"
    assert gate.admit(packet(1, 5.6, sender="gcs-b"), 2.1)[0] == "taken"
    assert gate.sender == "gcs-b" and gate.counters["sender_changes"] == 2


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\x00\x01garbage",
        msgspec.msgpack.encode({"sender": "x", "sequence": 0, "stamp_s": 1.0, "channels_us": []}),
        msgspec.msgpack.encode(
            {"sender": "x", "sequence": 1, "stamp_s": 1.0, "channels_us": [3000]}
        ),
    ],
)
def test_malformed_datagrams_are_rejected_with_a_reason(data: bytes) -> None:
    gate = PacketGate(max_age_s=0.2, sender_timeout_s=1.0)
    outcome, frame, reason = gate.admit(data, 1.0)
    assert (outcome, frame) == ("malformed", None) and reason.startswith("not a ground RC packet")
