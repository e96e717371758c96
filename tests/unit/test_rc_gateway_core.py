"""The RC gateway's loss rules: timeout, receiver flags, failsafe values, bad frames."""

from __future__ import annotations

import msgspec

from schemas.vehicle import RcInput
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.gateway import RcGateway
from services.rc_gateway.mapping import ChannelMapping

TIMEOUT_S = 0.5


def pulses(steering: int = 1500, throttle: int = 1500, mode: int = 1000) -> tuple[int, ...]:
    values = [1500] * 18
    values[0], values[2], values[4], values[5], values[6] = steering, throttle, mode, 1000, 1000
    return tuple(values)


def sbus(values: tuple[int | None, ...], **flags: bool) -> RcFrame:
    return RcFrame(channels_us=values, source="sbus", **flags)


def gateway() -> RcGateway:
    return RcGateway(ChannelMapping(), TIMEOUT_S)


def test_nothing_heard_is_loss_with_neutral_sticks() -> None:
    message = gateway().output(1.0)
    assert not message.is_signal_ok and message.loss_reason == "no valid frame yet"
    assert (message.throttle, message.steering, message.mode_switch, message.source) == (
        0.0,
        0.0,
        "auto",
        "none",
    )


def test_valid_frame_is_published_with_sticks_switches_and_channels() -> None:
    core = gateway()
    assert core.on_frame(sbus(pulses(steering=1750, throttle=2000, mode=2000)), 1.0) == "valid"
    message = core.output(1.01)
    assert message.is_signal_ok and message.loss_reason == ""
    assert (message.steering, message.roll, message.throttle, message.climb) == (0.5, 0.5, 1.0, 1.0)
    assert message.mode_switch == "manual" and message.source == "sbus"
    assert message.channels_us == list(pulses(steering=1750, throttle=2000, mode=2000))
    assert message.link_quality == 1.0


def test_timeout_is_loss_exactly_at_the_timeout() -> None:
    core = gateway()
    core.on_frame(sbus(pulses(throttle=2000)), 1.0)
    assert core.output(1.0 + TIMEOUT_S - 0.001).is_signal_ok
    lost = core.output(1.0 + TIMEOUT_S)
    assert not lost.is_signal_ok and lost.throttle == 0.0 and lost.channels_us == []
    assert lost.loss_reason == "no valid frame for 0.5 s"
    assert core.counters["loss_episodes"] == 1


def test_failsafe_flag_is_loss_at_once_and_the_next_valid_frame_ends_it() -> None:
    core = gateway()
    core.on_frame(sbus(pulses(throttle=2000, mode=2000)), 1.0)
    assert core.on_frame(sbus(pulses(throttle=2000), is_failsafe=True), 1.01) == "failsafe_flag"
    lost = core.output(1.02)
    assert not lost.is_signal_ok and lost.loss_reason == "receiver failsafe flag"
    assert lost.throttle == 0.0
    # The switch keeps its last valid position: a loss is no flip to auto.
    assert lost.mode_switch == "manual"
    core.on_frame(sbus(pulses(throttle=1750, mode=2000)), 1.03)
    back = core.output(1.04)
    assert back.is_signal_ok and back.throttle == 0.5


def test_failsafe_values_are_loss() -> None:
    core = gateway()
    core.on_frame(sbus(pulses(throttle=2000)), 1.0)
    assert core.on_frame(sbus(pulses(throttle=900)), 1.01) == "failsafe_values"
    message = core.output(1.02)
    assert not message.is_signal_ok
    assert message.loss_reason == "failsafe value on channel 3 (below 975 µs)"


def test_frame_lost_and_bad_frames_do_not_refresh_and_end_in_loss() -> None:
    core = gateway()
    core.on_frame(sbus(pulses(steering=2000)), 1.0)
    for index in range(30):
        now_s = 1.0 + 0.02 * (index + 1)
        kind = core.on_frame(sbus(pulses(steering=2000), is_frame_lost=True), now_s)
        assert kind == "frame_lost"
        assert core.on_frame(sbus(pulses(steering=2100)), now_s) == "bad"
        message = core.output(now_s)
        assert message.is_signal_ok == (now_s - 1.0 < TIMEOUT_S)
        if index == 0:
            assert message.link_quality == 1 / 3
    assert core.counters["frames_frame_lost"] == 30 and core.counters["frames_bad"] == 30
    assert core.last_rejection.startswith("steering: channel 1 at 2100 µs")
    # 1 valid frame of the last 50 received while the signal was still up; 0 once lost.
    assert core.output(1.7).link_quality == 0.0


def test_receiver_rssi_is_the_link_quality() -> None:
    core = gateway()
    core.on_frame(RcFrame(channels_us=pulses(), source="mavlink", link_quality=0.25), 1.0)
    assert core.output(1.0).link_quality == 0.25


def test_published_channels_stop_at_the_first_missing_or_out_of_range_one() -> None:
    core = gateway()
    values = pulses()[:8] + (3000,) + pulses()[9:]
    core.on_frame(RcFrame(channels_us=values, source="mavlink"), 1.0)
    message = core.output(1.0)
    assert message.is_signal_ok and message.channels_us == list(pulses()[:8])
    # What is published decodes under the schema's bounds.
    assert msgspec.json.decode(msgspec.json.encode(message), type=RcInput) == message
