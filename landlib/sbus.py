"""SBUS, the serial protocol of Futaba/FrSky RC receivers: frames, their stream, their units.

On the wire SBUS is 100 000 baud, 8 data bits, even parity, 2 stop bits, inverted; a USB
adapter (or a pseudo-terminal in the simulator) delivers the bytes. One frame is 25 bytes:

====== ======================================================================================
byte   meaning
====== ======================================================================================
0      header ``0x0F``
1..22  16 proportional channels of 11 bits each (counts 0..2047), packed least significant
       bit first: channel 1 is bits 0..10 of the 176-bit little-endian number bytes 1..22
       form, channel 2 bits 11..21, and so on
23     flags: bit 0 digital channel 17, bit 1 digital channel 18, bit 2 frame lost (this
       frame repeats old values: the receiver missed one from the transmitter), bit 3
       failsafe (the receiver lost the transmitter and outputs its failsafe values)
24     footer ``0x00``; SBUS2 receivers and some FrSky ones send ``0x04``, ``0x14``, ``0x24``
       or ``0x34`` (the telemetry slot), accepted alike
====== ======================================================================================

Units: the FrSky/OpenTX convention maps counts 172..1811 to 988..2012 µs (992 = 1500 µs,
the centre), linear, 1024/1639 µs per count; ``count_to_us``/``us_to_count`` are that map
and its inverse (rounded to the nearest).

There is no reference library for SBUS on PyPI; the packing is the format itself, written
once here as arithmetic on one integer (no per-channel bit twiddling).
"""

from __future__ import annotations

import os
import tty
from collections.abc import Sequence
from dataclasses import dataclass

FRAME_LENGTH = 25
HEADER = 0x0F
FOOTERS = frozenset({0x00, 0x04, 0x14, 0x24, 0x34})
CHANNEL_COUNT = 16
CHANNEL_BITS = 11
MAX_COUNT = (1 << CHANNEL_BITS) - 1

_DIGITAL_17 = 0x01
_DIGITAL_18 = 0x02
_FRAME_LOST = 0x04
_FAILSAFE = 0x08
_CHANNEL_MASK = MAX_COUNT
_PAYLOAD = slice(1, 23)

COUNT_LOW, COUNT_HIGH = 172, 1811
US_LOW, US_HIGH = 988, 2012


def count_to_us(count: int) -> int:
    """Microseconds of an SBUS channel ``count`` (172 -> 988, 992 -> 1500, 1811 -> 2012)."""
    return _round(US_LOW + (count - COUNT_LOW) * (US_HIGH - US_LOW) / (COUNT_HIGH - COUNT_LOW))


def us_to_count(pulse_us: float) -> int:
    """The SBUS count nearest to ``pulse_us`` (µs), clipped to 0..2047."""
    count = COUNT_LOW + (pulse_us - US_LOW) * (COUNT_HIGH - COUNT_LOW) / (US_HIGH - US_LOW)
    return min(MAX_COUNT, max(0, _round(count)))


def _round(value: float) -> int:
    # Half away from zero (Python's round() goes to even, which makes 991.5 and 992.5 both 992).
    return int(value + 0.5) if value >= 0 else -int(-value + 0.5)


class SbusError(ValueError):
    """Bytes that are not one valid SBUS frame; the message says what is wrong."""


@dataclass(frozen=True)
class SbusFrame:
    """One decoded frame: ``channels`` are the 16 proportional channels in counts (0..2047);
    ``digital_17``/``digital_18`` the two on/off channels; ``is_frame_lost`` and
    ``is_failsafe`` the receiver's flags (see the module docstring)."""

    channels: tuple[int, ...]
    digital_17: bool = False
    digital_18: bool = False
    is_frame_lost: bool = False
    is_failsafe: bool = False

    def __post_init__(self) -> None:
        if len(self.channels) != CHANNEL_COUNT:
            raise SbusError(f"an SBUS frame has {CHANNEL_COUNT} channels, not {len(self.channels)}")
        for number, count in enumerate(self.channels, start=1):
            if not 0 <= count <= MAX_COUNT:
                raise SbusError(f"channel {number} count {count} is outside 0..{MAX_COUNT}")


def encode_frame(frame: SbusFrame, footer: int = 0x00) -> bytes:
    """The 25 bytes of ``frame`` (``footer`` one of ``FOOTERS``)."""
    if footer not in FOOTERS:
        raise SbusError(f"footer 0x{footer:02X} is not an SBUS footer")
    packed = 0
    for index, count in enumerate(frame.channels):
        packed |= count << (index * CHANNEL_BITS)
    flags = (
        (_DIGITAL_17 if frame.digital_17 else 0)
        | (_DIGITAL_18 if frame.digital_18 else 0)
        | (_FRAME_LOST if frame.is_frame_lost else 0)
        | (_FAILSAFE if frame.is_failsafe else 0)
    )
    return bytes([HEADER]) + packed.to_bytes(22, "little") + bytes([flags, footer])


def decode_frame(data: bytes) -> SbusFrame:
    """Decode exactly one 25-byte frame; raise ``SbusError`` naming the bad part."""
    if len(data) != FRAME_LENGTH:
        raise SbusError(f"an SBUS frame is {FRAME_LENGTH} bytes, not {len(data)}")
    if data[0] != HEADER:
        raise SbusError(f"header 0x{data[0]:02X}, expected 0x{HEADER:02X}")
    if data[24] not in FOOTERS:
        raise SbusError(f"footer 0x{data[24]:02X} is not an SBUS footer")
    flags = data[23]
    if flags & 0xF0:
        raise SbusError(f"flags 0x{flags:02X} set bits SBUS does not define")
    packed = int.from_bytes(data[_PAYLOAD], "little")
    channels = tuple(
        (packed >> (index * CHANNEL_BITS)) & _CHANNEL_MASK for index in range(CHANNEL_COUNT)
    )
    return SbusFrame(
        channels=channels,
        digital_17=bool(flags & _DIGITAL_17),
        digital_18=bool(flags & _DIGITAL_18),
        is_frame_lost=bool(flags & _FRAME_LOST),
        is_failsafe=bool(flags & _FAILSAFE),
    )


class SbusStreamDecoder:
    """Cuts a byte stream, arriving in any chunks, into frames; resynchronises on garbage.

    A candidate frame starts at a header byte. When its footer (or flags) is wrong, the
    decoder drops only that header byte and searches again from the next one, so a frame that
    begins inside garbage (or a channel byte that happens to be ``0x0F``) is still found.
    ``bad_frames`` counts candidates rejected; ``skipped_bytes`` the bytes dropped outside
    any frame. Real receivers leave a gap of several ms between frames, which the decoder
    does not rely on: a pty has no gaps.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.frames = 0
        self.bad_frames = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[SbusFrame]:
        """Add ``data``; return every complete valid frame it finished, in order."""
        self._buffer.extend(data)
        frames: list[SbusFrame] = []
        while True:
            start = self._buffer.find(HEADER)
            if start < 0:
                self.skipped_bytes += len(self._buffer)
                self._buffer.clear()
                return frames
            if start:
                self.skipped_bytes += start
                del self._buffer[:start]
            if len(self._buffer) < FRAME_LENGTH:
                return frames
            try:
                frame = decode_frame(bytes(self._buffer[:FRAME_LENGTH]))
            except SbusError:
                self.bad_frames += 1
                self.skipped_bytes += 1
                del self._buffer[:1]
                continue
            del self._buffer[:FRAME_LENGTH]
            self.frames += 1
            frames.append(frame)


DIGITAL_THRESHOLD_US = 1500
"""Channels 17 and 18 are on/off: on above this pulse (µs)."""


def sbus_frame_for(pulses: Sequence[int], is_failsafe: bool) -> bytes:
    """The SBUS bytes of 18 ``pulses`` (µs): 1..16 proportional, 17 and 18 digital (on above
    ``DIGITAL_THRESHOLD_US``); ``is_failsafe`` sets the receiver's failsafe flag."""
    if len(pulses) != CHANNEL_COUNT + 2:
        raise SbusError(f"SBUS carries {CHANNEL_COUNT + 2} channels, not {len(pulses)}")
    frame = SbusFrame(
        channels=tuple(us_to_count(pulse) for pulse in pulses[:CHANNEL_COUNT]),
        digital_17=pulses[16] > DIGITAL_THRESHOLD_US,
        digital_18=pulses[17] > DIGITAL_THRESHOLD_US,
        is_failsafe=is_failsafe,
    )
    return encode_frame(frame)


class SbusPtySender:
    """Writes SBUS frames to a non-blocking descriptor (a pty master, a serial device) and
    drops what does not fit: a receiver sends whether or not anyone reads, and a reader that
    starts late must not get seconds of old frames queued in the pty. ``dropped`` counts
    frames (or their torn tails) not sent; ``path`` is the pty's follower, what a reader
    opens (empty for a device opened by its path)."""

    def __init__(self, descriptor: int, follower: int | None = None) -> None:
        os.set_blocking(descriptor, False)
        self._descriptor = descriptor
        self._follower = follower
        self.path = os.ttyname(follower) if follower is not None else ""
        self.dropped = 0

    @classmethod
    def open_pty(cls) -> SbusPtySender:
        """A new pseudo-terminal; its ``path`` is what the gateway's ``sbus.port`` takes."""
        descriptor, follower = os.openpty()
        tty.setraw(follower)  # SBUS is binary: no line discipline, no echo
        # Keeping the follower open keeps the pty alive while the gateway reopens it.
        return cls(descriptor, follower)

    def send(self, pulses: Sequence[int], is_failsafe: bool) -> None:
        """One SBUS frame of ``pulses`` (µs), now, or as much of it as the pty takes."""
        data = sbus_frame_for(pulses, is_failsafe)
        try:
            written = os.write(self._descriptor, data)
        except BlockingIOError:
            written = 0
        if written < len(data):
            self.dropped += 1

    def close(self) -> None:
        """Close the descriptors."""
        os.close(self._descriptor)
        if self._follower is not None:
            os.close(self._follower)
