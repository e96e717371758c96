"""One shape for what every input delivers: channel pulse widths and the receiver's flags.

Each input (SBUS, MAVLink, the ground-station stream) turns its own wire format into an
``RcFrame``; the channel mapping and the loss rules then treat all of them alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from landlib.sbus import US_HIGH, US_LOW, SbusFrame, count_to_us

Source = Literal["sbus", "mavlink", "ground_stream"]


@dataclass(frozen=True)
class RcFrame:
    """One frame of channels: ``channels_us[0]`` is channel 1 (µs); None: the frame does not
    provide that channel. ``is_failsafe``: the receiver (or ground station) says the link is
    lost and the values are its failsafe values; ``is_frame_lost``: this frame repeats old
    values. ``link_quality`` (0..1) when the receiver reports one (MAVLink RSSI).
    ``is_handback``: the ground station ends its stream on purpose (``override``)."""

    channels_us: tuple[int | None, ...]
    source: Source
    is_failsafe: bool = False
    is_frame_lost: bool = False
    link_quality: float | None = None
    is_handback: bool = False


def frame_from_sbus(frame: SbusFrame) -> RcFrame:
    """An SBUS frame as 18 channels: 1..16 proportional, 17 and 18 the digital channels at
    988 µs (off) or 2012 µs (on), the ends of the proportional range."""
    digital = tuple(US_HIGH if is_on else US_LOW for is_on in (frame.digital_17, frame.digital_18))
    return RcFrame(
        channels_us=tuple(count_to_us(count) for count in frame.channels) + digital,
        source="sbus",
        is_failsafe=frame.is_failsafe,
        is_frame_lost=frame.is_frame_lost,
    )
