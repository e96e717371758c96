"""The ground station's stream beside the radio: its sticks while heard, the radio's
switches, its silence published as loss for the hand-back time, then the radio again; a
hand-back packet gives the radio back at once."""

from __future__ import annotations

import msgspec

from landlib.ground_rc import GroundRcPacket, decode_packet, encode_packet
from landlib.rc_channels import ChannelMapping, pulses_for
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.override import GroundOverride

TIMEOUT_S = 0.5
HANDBACK_S = 1.0
MAPPING = ChannelMapping()


def radio(**sticks: float) -> RcFrame:
    """The radio with the mode switch at manual and the kill switch off."""
    return RcFrame(channels_us=tuple(pulses_for(sticks, MAPPING, is_manual=True)), source="sbus")


def page(**sticks: float) -> RcFrame:
    """The ground stream with every switch down but the kill switch on: its switches must
    not count."""
    pulses = pulses_for(sticks, MAPPING, is_kill=True)
    return RcFrame(channels_us=tuple(pulses), source="ground_stream")


def test_the_stream_takes_the_sticks_keeps_the_radio_switches_hands_back_after_loss() -> None:
    override = GroundOverride(MAPPING, TIMEOUT_S, HANDBACK_S)
    override.on_frame(radio(steering=-0.5), 0.0)
    before = override.output(0.01)
    assert (before.source, before.steering, before.mode_switch) == ("sbus", -0.5, "manual")

    override.on_frame(radio(steering=-0.5), 0.02)
    override.on_frame(page(steering=1.0, throttle=0.5), 0.03)
    taken = override.output(0.04)
    assert (taken.source, taken.steering, taken.throttle) == ("ground_stream", 1.0, 0.5)
    assert taken.is_signal_ok and (taken.mode_switch, taken.is_kill) == ("manual", False)
    assert override.counters["ground_takeovers"] == 1

    # The page falls silent; the radio goes on. The stream's loss is published from its
    # timeout until the hand-back time has passed, then the radio's frames count again.
    for tick in range(1, 200):
        override.on_frame(radio(steering=-0.5), 0.03 + 0.01 * tick)
    assert override.output(0.03 + TIMEOUT_S - 0.01).is_signal_ok
    lost = override.output(0.03 + TIMEOUT_S)
    assert (lost.is_signal_ok, lost.source, lost.steering) == (False, "ground_stream", 0.0)
    assert lost.loss_reason == f"no valid frame for {TIMEOUT_S} s"
    assert not override.output(0.03 + TIMEOUT_S + HANDBACK_S - 0.01).is_signal_ok
    back = override.output(0.03 + TIMEOUT_S + HANDBACK_S)
    assert (back.is_signal_ok, back.source, back.steering) == (True, "sbus", -0.5)
    assert override.counters["ground_handbacks"] == 1
    assert override.counters["ground_frames_valid"] == 1


def test_the_streams_failsafe_flag_is_loss_at_once_while_it_is_in_charge() -> None:
    override = GroundOverride(MAPPING, TIMEOUT_S, HANDBACK_S)
    override.on_frame(radio(), 0.0)
    override.on_frame(page(steering=1.0), 0.01)
    override.on_frame(RcFrame(channels_us=(), source="ground_stream", is_failsafe=True), 0.02)
    message = override.output(0.03)
    assert (message.is_signal_ok, message.loss_reason) == (False, "receiver failsafe flag")


def test_a_handback_packet_gives_the_radio_back_at_once_without_loss() -> None:
    override = GroundOverride(MAPPING, TIMEOUT_S, HANDBACK_S)
    override.on_frame(radio(steering=-0.5), 0.0)
    override.on_frame(page(steering=1.0), 0.01)
    assert override.output(0.02).source == "ground_stream"
    handback = page()
    override.on_frame(
        RcFrame(channels_us=handback.channels_us, source="ground_stream", is_handback=True), 0.03
    )
    override.on_frame(radio(steering=-0.5), 0.04)
    back = override.output(0.05)
    assert (back.is_signal_ok, back.source, back.steering) == (True, "sbus", -0.5)
    assert override.counters["ground_handbacks"] == 1


def test_the_packet_bytes_leave_out_false_flags() -> None:
    packet = GroundRcPacket(sender="gcs-1", sequence=1, stamp_s=2.0, channels_us=[1500])
    assert b"is_handback" not in encode_packet(packet)
    assert decode_packet(encode_packet(packet)) == packet
    handback = msgspec.structs.replace(packet, is_handback=True)
    assert decode_packet(encode_packet(handback)).is_handback
