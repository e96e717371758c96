"""The channel mapping: which channel is which function, its calibration, and the loss rules.

One remote drives on the ground and flies in the air, so several functions may share a
channel (the default: channel 1 is steering and roll, channel 3 throttle/brake and climb).

Axes (``AxisChannel``), from a pulse width ``u`` (µs) with the calibration ``min_us`` <
``center_us`` < ``max_us``:

1. range check: ``u`` outside ``[min_us - margin_us, max_us + margin_us]`` makes the whole
   frame bad (a broken receiver output or a misdecoded frame, never clipped into a command);
2. normalise: ``(u - center) / (max - center)`` above the centre, ``(u - center) / (center -
   min)`` below, clipped to [-1, 1]; negated when ``is_reversed``;
3. dead band: ``|v| <= dead_band`` -> 0, beyond it rescaled so that the output still reaches
   1 at full stick (no step at the band's edge);
4. expo: ``(1 - expo) v + expo v³`` (finer control near the centre, full travel kept).

Bipolar functions (steering, roll, pitch, yaw, climb) are the value above. Unipolar ones take
one side: ``throttle`` is ``max(v, 0)``, ``brake`` is ``max(-v, 0)``, so one centred stick or
trigger can be throttle above its centre and brake below (set ``center_us = min_us`` for a
throttle stick without a centre spring).

Switches (``SwitchChannel``): on when the pulse is above ``threshold_us`` (below it when
``is_reversed``); their pulse must lie in ``switch_range_us``.

Failsafe values: a receiver set to output failsafe values (instead of holding the last ones)
signals loss through one channel, usually throttle below its normal range (ArduPilot's
``FS_THR_VALUE``, 975 µs by default): ``failsafe_channel`` below ``failsafe_below_us`` is RC
loss, checked before the range check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from landlib.rc_channels import AxisChannel, ChannelMapping, SwitchChannel
from services.rc_gateway.frames import RcFrame


@dataclass(frozen=True)
class Sticks:
    """A frame mapped: sticks in [-1, 1] (``throttle``, ``brake`` in [0, 1]), switches."""

    throttle: float
    brake: float
    steering: float
    roll: float
    pitch: float
    yaw: float
    climb: float
    mode_switch: Literal["auto", "manual"]
    flight_switch: Literal["ground", "air"]
    is_kill: bool


class BadFrame(ValueError):
    """A frame the mapping cannot trust; the message names the function and channel."""


def check_failsafe_values(frame: RcFrame, mapping: ChannelMapping) -> bool:
    """True when the frame carries the receiver's failsafe values (see the module)."""
    if mapping.failsafe_channel is None:
        return False
    pulse = _pulse(frame, mapping.failsafe_channel)
    return pulse is not None and pulse < mapping.failsafe_below_us


def map_frame(frame: RcFrame, mapping: ChannelMapping) -> Sticks:
    """The sticks and switches of ``frame``; raise ``BadFrame`` when a mapped channel is
    missing or outside its range (the caller checks failsafe values first)."""
    throttle = _axis(frame, mapping.throttle, "throttle", mapping.margin_us)
    brake = _optional_axis(frame, mapping.brake, "brake", mapping.margin_us)
    return Sticks(
        throttle=max(throttle, 0.0),
        brake=max(-brake, 0.0),
        steering=_axis(frame, mapping.steering, "steering", mapping.margin_us),
        roll=_optional_axis(frame, mapping.roll, "roll", mapping.margin_us),
        pitch=_optional_axis(frame, mapping.pitch, "pitch", mapping.margin_us),
        yaw=_optional_axis(frame, mapping.yaw, "yaw", mapping.margin_us),
        climb=_optional_axis(frame, mapping.climb, "climb", mapping.margin_us),
        mode_switch="manual" if _switch(frame, mapping.mode, "mode", mapping) else "auto",
        flight_switch="air"
        if _optional_switch(frame, mapping.flight, "flight", mapping)
        else "ground",
        is_kill=_optional_switch(frame, mapping.kill, "kill", mapping),
    )


def normalise(pulse_us: float, axis: AxisChannel) -> float:
    """Steps 2..4 of the module docstring: ``pulse_us`` (µs) -> [-1, 1]."""
    if pulse_us >= axis.center_us:
        value = (pulse_us - axis.center_us) / (axis.max_us - axis.center_us)
    elif axis.center_us > axis.min_us:
        value = (pulse_us - axis.center_us) / (axis.center_us - axis.min_us)
    else:
        value = 0.0
    value = min(1.0, max(-1.0, value))
    if axis.is_reversed:
        value = -value
    magnitude = abs(value)
    if magnitude <= axis.dead_band:
        return 0.0
    magnitude = (magnitude - axis.dead_band) / (1.0 - axis.dead_band)
    magnitude = (1.0 - axis.expo) * magnitude + axis.expo * magnitude**3
    return magnitude if value > 0 else -magnitude


def _pulse(frame: RcFrame, channel: int) -> int | None:
    return frame.channels_us[channel - 1] if channel <= len(frame.channels_us) else None


def _present(frame: RcFrame, channel: int, function: str) -> int:
    pulse = _pulse(frame, channel)
    if pulse is None:
        raise BadFrame(f"{function}: channel {channel} not in the frame")
    return pulse


def _axis(frame: RcFrame, axis: AxisChannel, function: str, margin_us: int) -> float:
    pulse = _present(frame, axis.channel, function)
    if not axis.min_us - margin_us <= pulse <= axis.max_us + margin_us:
        raise BadFrame(
            f"{function}: channel {axis.channel} at {pulse} µs, outside "
            f"{axis.min_us}..{axis.max_us} µs ± {margin_us}"
        )
    return normalise(pulse, axis)


def _optional_axis(
    frame: RcFrame, axis: AxisChannel | None, function: str, margin_us: int
) -> float:
    return 0.0 if axis is None else _axis(frame, axis, function, margin_us)


def _switch(frame: RcFrame, switch: SwitchChannel, function: str, mapping: ChannelMapping) -> bool:
    pulse = _present(frame, switch.channel, function)
    low, high = mapping.switch_range_us
    if not low <= pulse <= high:
        raise BadFrame(
            f"{function} switch: channel {switch.channel} at {pulse} µs, outside {low}..{high} µs"
        )
    return (pulse > switch.threshold_us) != switch.is_reversed


def _optional_switch(
    frame: RcFrame, switch: SwitchChannel | None, function: str, mapping: ChannelMapping
) -> bool:
    return False if switch is None else _switch(frame, switch, function, mapping)
