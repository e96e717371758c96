"""The simulator's remote and receiver: SBUS frames on a pty, paced on simulation time,
sticks set by ``TransmitterControl``, and what the receiver sends with the remote off."""

from __future__ import annotations

import os
import select

import pytest

from landlib.sbus import SbusFrame, SbusStreamDecoder, us_to_count
from schemas.vehicle import TransmitterControl
from services.sim.rc_receiver import RcReceiverSettings, SimulatedRcReceiver


def read_frames(receiver: SimulatedRcReceiver) -> list[SbusFrame]:
    """Every frame waiting in the receiver's pty (what the gateway would read)."""
    descriptor = os.open(receiver.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    decoder = SbusStreamDecoder()
    frames: list[SbusFrame] = []
    try:
        while select.select([descriptor], [], [], 0.05)[0]:
            frames += decoder.feed(os.read(descriptor, 4096))
    finally:
        os.close(descriptor)
    return frames


@pytest.fixture
def receiver() -> SimulatedRcReceiver:
    return SimulatedRcReceiver(RcReceiverSettings())


def test_frames_follow_simulation_time_at_the_sbus_period(receiver: SimulatedRcReceiver) -> None:
    # One simulated second on a 10 ms physics grid: frames stay on the 14 ms lattice.
    for step in range(100):
        receiver.tick(step * 0.01, step * 0.01)
    frames = read_frames(receiver)
    receiver.close()
    assert len(frames) == receiver.frames == 71  # k * 14 ms <= 0.99 s
    # Switched on with the sticks centred and every switch down.
    assert frames[0].channels == (us_to_count(1500),) * 4 + (us_to_count(1000),) * 12
    assert not frames[0].digital_17 and not frames[0].is_failsafe


def test_the_sticks_hold_until_moved_and_power_off_is_the_failsafe_flag(
    receiver: SimulatedRcReceiver,
) -> None:
    channels = [1900, 1500, 1500, 1500, 2000] + [1000] * 13
    receiver.control(TransmitterControl(stamp_s=0.0, channels_us=channels), 0.0)
    receiver.tick(0.0, 0.0)
    receiver.tick(0.02, 0.02)
    receiver.control(TransmitterControl(stamp_s=0.03, channels_us=channels, is_powered=False), 0.03)
    receiver.tick(0.04, 0.04)
    frames = read_frames(receiver)
    receiver.close()
    assert [frame.channels[0] for frame in frames] == [us_to_count(1900)] * 3
    assert [frame.channels[4] for frame in frames] == [us_to_count(2000)] * 3
    assert [frame.is_failsafe for frame in frames] == [False, False, True]


def test_no_pulses_sends_nothing_with_the_remote_off() -> None:
    receiver = SimulatedRcReceiver(RcReceiverSettings(on_link_loss="no_pulses"))
    receiver.control(
        TransmitterControl(stamp_s=0.0, channels_us=[1500] * 18, is_powered=False), 0.0
    )
    for step in range(10):
        receiver.tick(step * 0.01, step * 0.01)
    assert receiver.frames == 0
    receiver.control(TransmitterControl(stamp_s=0.1, channels_us=[1500] * 18), 0.1)
    receiver.tick(0.1, 0.1)
    assert receiver.frames == 1
    receiver.close()


def test_transmitter_control_needs_all_eighteen_channels() -> None:
    import msgspec

    with pytest.raises(msgspec.ValidationError, match="length >= 18"):
        msgspec.convert({"stamp_s": 0.0, "channels_us": [1500] * 16}, TransmitterControl)


def test_a_silent_driver_switches_the_transmitter_off_after_its_timeout() -> None:
    """Once moved, the remote needs its driver: no ``TransmitterControl`` for
    ``transmitter_timeout_s`` (monotonic) switches it off, and the receiver sends the failsafe
    flag; the next message switches it on again. The simulation clock runs 3x here: the
    timeout is the driver's real time."""
    receiver = SimulatedRcReceiver(RcReceiverSettings(transmitter_timeout_s=0.5))
    channels = [1900, 1500, 1500, 1500, 2000] + [1000] * 13
    receiver.control(TransmitterControl(stamp_s=0.0, channels_us=channels), 100.0)
    receiver.tick(0.0, 100.0)
    receiver.tick(1.5, 100.5)  # exactly the timeout: still on
    receiver.tick(1.53, 100.51)  # past it: off
    receiver.tick(1.56, 100.52)
    assert receiver.counters["rc_transmitter_timeouts"] == 1
    receiver.control(TransmitterControl(stamp_s=0.0, channels_us=channels), 100.6)
    receiver.tick(1.59, 100.61)
    frames = read_frames(receiver)
    receiver.close()
    assert [frame.is_failsafe for frame in frames] == [False, False, True, True, False]
    assert {frame.channels[0] for frame in frames} == {us_to_count(1900)}
    assert receiver.counters["rc_transmitter_timeouts"] == 1


def test_a_remote_nobody_moved_holds_its_initial_positions() -> None:
    """The sim profile's remote, which no process drives, stays on for ever: the timeout
    starts with the first ``TransmitterControl``."""
    receiver = SimulatedRcReceiver(RcReceiverSettings(transmitter_timeout_s=0.5))
    for step in range(5):
        receiver.tick(step * 10.0, step * 10.0)
    frames = read_frames(receiver)
    receiver.close()
    assert len(frames) == 5 and not any(frame.is_failsafe for frame in frames)
    assert receiver.counters["rc_transmitter_timeouts"] == 0
