"""The land-air remote's channel layout: which channel carries which function, its
calibration, and the pulse a transmitter sends for a stick position.

Shared by the RC gateway (which maps received pulses back to sticks, ``services/rc_gateway/
mapping.py`` has the arithmetic and the loss rules) and whoever plays the transmitter: the
virtual transmitter and ``landair rc``, and the ground station's page, whose sticks go to
the gateway's ground-station stream as pulses. Both ends read one ``ChannelMapping``, so a
stick means the same on any layout. Config structs (unknown keys rejected) and pure
arithmetic; nothing here reads files.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated

import msgspec

CHANNELS = 18
"""Channels a transmitter frame carries (SBUS: 16 proportional + 2 digital)."""
NEUTRAL_US = 1500
SWITCH_OFF_US, SWITCH_ON_US = 1000, 2000
AXIS_FUNCTIONS = ("throttle", "brake", "steering", "roll", "pitch", "yaw", "climb")

ChannelNumber = Annotated[int, msgspec.Meta(ge=1, le=20)]
PulseUs = Annotated[int, msgspec.Meta(ge=800, le=2200)]


class AxisChannel(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One proportional function: its ``channel`` (1-based) and calibration (µs), as
    ``services/rc_gateway/mapping.py`` applies them; ``dead_band`` as a fraction of full
    stick, ``expo`` 0 (linear)..1."""

    channel: ChannelNumber
    min_us: PulseUs = 1000
    center_us: PulseUs = 1500
    max_us: PulseUs = 2000
    is_reversed: bool = False
    dead_band: Annotated[float, msgspec.Meta(ge=0.0, le=0.5)] = 0.0
    expo: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0

    def __post_init__(self) -> None:
        if not self.min_us <= self.center_us < self.max_us or self.min_us == self.max_us:
            raise ValueError(
                f"channel {self.channel}: need min_us <= center_us < max_us, got "
                f"{self.min_us}, {self.center_us}, {self.max_us}"
            )


class SwitchChannel(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One two-position switch: on above ``threshold_us`` (below, when ``is_reversed``)."""

    channel: ChannelNumber
    threshold_us: PulseUs = 1500
    is_reversed: bool = False


class ChannelMapping(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Every function of the land-air remote. Ground: ``throttle``, ``brake``, ``steering``;
    air: ``roll``, ``pitch``, ``yaw`` (rate), ``climb`` (rate); switches: ``mode`` (on =
    manual), ``flight`` (on = air: a take-off request; off = ground: a landing request),
    ``kill``. Optional functions (None) read as neutral; the default is Mode 2 sticks with
    ArduPilot's channel order (1 roll, 2 pitch, 3 throttle, 4 yaw) and switches on 5, 6, 7."""

    throttle: AxisChannel = AxisChannel(channel=3)
    brake: AxisChannel | None = AxisChannel(channel=3)
    steering: AxisChannel = AxisChannel(channel=1)
    roll: AxisChannel | None = AxisChannel(channel=1)
    pitch: AxisChannel | None = AxisChannel(channel=2)
    yaw: AxisChannel | None = AxisChannel(channel=4)
    climb: AxisChannel | None = AxisChannel(channel=3)
    mode: SwitchChannel = SwitchChannel(channel=5)
    flight: SwitchChannel | None = SwitchChannel(channel=6)
    kill: SwitchChannel | None = SwitchChannel(channel=7)
    margin_us: Annotated[int, msgspec.Meta(ge=0, le=400)] = 50
    switch_range_us: tuple[PulseUs, PulseUs] = (900, 2100)
    failsafe_channel: ChannelNumber | None = 3
    failsafe_below_us: PulseUs = 975


def pulse_of(value: float, axis: AxisChannel) -> int:
    """The pulse (µs) a transmitter sends for a raw stick position ``value`` in [-1, 1] on
    ``axis`` (the inverse of step 2 only: dead band and expo are the gateway's)."""
    value = min(1.0, max(-1.0, -value if axis.is_reversed else value))
    span = axis.max_us - axis.center_us if value >= 0 else axis.center_us - axis.min_us
    return round(axis.center_us + value * span)


def pulses_for(
    sticks: Mapping[str, float | None],
    mapping: ChannelMapping,
    is_manual: bool = False,
    is_air: bool = False,
    is_kill: bool = False,
) -> list[int]:
    """The 18 channel pulses (µs) of raw stick positions per function (``AXIS_FUNCTIONS``;
    absent or None: centred, throttle and brake released; ``brake`` in [0, 1] pushes its
    stick below the centre) and the three switches on ``mapping``; unmapped channels
    centred. Raise ``ValueError`` when two given functions share a channel."""
    unknown = set(sticks) - set(AXIS_FUNCTIONS)
    if unknown:
        raise ValueError(f"no such stick function: {sorted(unknown)}")
    pulses = [NEUTRAL_US] * CHANNELS
    given: dict[int, str] = {}
    for name in AXIS_FUNCTIONS:
        axis: AxisChannel | None = getattr(mapping, name)
        if axis is not None:
            pulses[axis.channel - 1] = axis.center_us
    for name in AXIS_FUNCTIONS:
        axis = getattr(mapping, name)
        value = sticks.get(name)
        if axis is None or value is None:
            continue
        if axis.channel in given:
            raise ValueError(f"{name} and {given[axis.channel]} share channel {axis.channel}")
        given[axis.channel] = name
        pulses[axis.channel - 1] = pulse_of(-value if name == "brake" else value, axis)
    switches: list[tuple[SwitchChannel | None, bool]] = [
        (mapping.mode, is_manual),
        (mapping.flight, is_air),
        (mapping.kill, is_kill),
    ]
    for switch, is_on in switches:
        if switch is not None:
            pulses[switch.channel - 1] = (
                SWITCH_ON_US if is_on != switch.is_reversed else SWITCH_OFF_US
            )
    return pulses
