"""The pilot's sticks as ArduPilot RC channels: the RC_CHANNELS_OVERRIDE the FCS bridge sends.

Channel order is ArduPilot's RCMAP default (RCMAP_ROLL 1, RCMAP_PITCH 2, RCMAP_THROTTLE 3,
RCMAP_YAW 4); pulses are 1000..2000 µs with 1500 at the centre, as ArduPilot's RC
calibration expects of a transmitter:

- roll: right is high (1500 + 500 × roll);
- pitch: forward is *low* (1500 − 500 × pitch): ArduPilot's pitch channel rises when the
  stick is pulled back (its radio calibration: "for pitch, the green bar should move in the
  opposite direction to the transmitter's physical stick");
- throttle: the climb-rate stick around the centre (1500 + 500 × climb): in LOITER and
  ALT_HOLD the centre holds the altitude (ArduPilot's THR_DZ dead band is the autopilot's);
- yaw: right (clockwise) is high (1500 + 500 × yaw).

Pulses are rounded half away from zero. The MAVLink message's "ignore" and "release" values
(common.xml, RC_CHANNELS_OVERRIDE): UINT16_MAX ignores a field on every channel; 0 releases
channels 1..8 back to the RC radio (on channels 9..18, 0 ignores and UINT16_MAX − 1
releases). Only channels 1..4 are overridden, the rest are always ignored, so the mode and
auxiliary switches stay the radio's (or the GCS's).
"""

from __future__ import annotations

import math

CENTER_US = 1500
HALF_RANGE_US = 500
CHANNEL_COUNT = 18
"""RC_CHANNELS_OVERRIDE carries 18 channels (MAVLink 2)."""
IGNORE = 65535
"""UINT16_MAX: leave the channel as it is."""
RELEASE = 0
"""Channels 1..8: hand the channel back to the RC radio."""
ROLL_CHANNEL, PITCH_CHANNEL, THROTTLE_CHANNEL, YAW_CHANNEL = 1, 2, 3, 4


def _pulse_us(value: float) -> int:
    """A stick in [-1, 1] as a pulse around the centre (µs), rounded half away from zero."""
    if not -1.0 <= value <= 1.0 or math.isnan(value):
        raise ValueError(f"a stick must lie in [-1, 1], got {value}")
    offset = HALF_RANGE_US * value
    return CENTER_US + int(math.copysign(math.floor(abs(offset) + 0.5), offset))


def override_channels(roll: float, pitch: float, yaw: float, climb: float) -> tuple[int, ...]:
    """The 18 ``chanN_raw`` values that fly the sticks (each in [-1, 1], see the module):
    channels 1..4 set, the rest ignored."""
    channels = [IGNORE] * CHANNEL_COUNT
    channels[ROLL_CHANNEL - 1] = _pulse_us(roll)
    channels[PITCH_CHANNEL - 1] = _pulse_us(-pitch)
    channels[THROTTLE_CHANNEL - 1] = _pulse_us(climb)
    channels[YAW_CHANNEL - 1] = _pulse_us(yaw)
    return tuple(channels)


def release_channels() -> tuple[int, ...]:
    """The 18 ``chanN_raw`` values that hand channels 1..4 back to the RC radio (the rest
    ignored)."""
    channels = [IGNORE] * CHANNEL_COUNT
    for channel in (ROLL_CHANNEL, PITCH_CHANNEL, THROTTLE_CHANNEL, YAW_CHANNEL):
        channels[channel - 1] = RELEASE
    return tuple(channels)
