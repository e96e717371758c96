"""SBUS frames and their stream (landlib.sbus): exact values, flags, corruption, resync."""

from __future__ import annotations

import random

import pytest

from landlib.sbus import (
    FRAME_LENGTH,
    SbusError,
    SbusFrame,
    SbusStreamDecoder,
    count_to_us,
    decode_frame,
    encode_frame,
    us_to_count,
)

# All 16 channels at 992 (the centre, 1500 µs), no flags: computed by hand from the bit
# layout (992 = bits 5..9 set; 8 channels fill 11 bytes, so the 11 bytes repeat), and the
# frame every SBUS description quotes for "all centred".
CENTRED = bytes.fromhex("0F" + "E0031FF8C0073EF0810F7C" * 2 + "00" + "00")


def test_all_channels_centred_frame_decodes_to_992() -> None:
    frame = decode_frame(CENTRED)
    assert frame == SbusFrame(channels=(992,) * 16)
    assert encode_frame(frame) == CENTRED


def test_frames_from_other_implementations_decode_to_their_expected_values() -> None:
    # Independent vectors: the test data of two other SBUS decoders (the Rust crate
    # zklapow/sbus, tests/parse_tester.rs, with a stray byte before the frame; the C
    # LapochnihIvan/SBUSParser, tests/src/parsing_test.c), with the values they expect.
    decoder = SbusStreamDecoder()
    rust = decoder.feed(
        bytes.fromhex(
            "00 0F E0 03 1F 58 C0 07 16 B0 80 05 2C 60 01 0B F8 C0 07 00 00 00 00 00 03 00"
        )
    )
    assert rust == [
        SbusFrame(
            channels=(992, 992, 352, 992, 352, 352, 352, 352, 352, 352, 992, 992, 0, 0, 0, 0),
            digital_17=True,
            digital_18=True,
        )
    ]
    assert (decoder.skipped_bytes, decoder.bad_frames) == (1, 0)
    c_packet = bytes(
        [15, 41, 107, 214, 235, 44, 169, 3, 33, 187, 239, 95, 95, 76, 252, 16, 236, 190, 212]
        + [237, 81, 6, 69, 77, 0]
    )
    # Its flags byte 0x4D (random test data) sets bit 6, which SBUS does not define: refused
    # here (it also helps resynchronisation); with bits 0..3 alone it is the expected frame.
    with pytest.raises(SbusError, match="flags 0x4D"):
        decode_frame(c_packet)
    frame = decode_frame(c_packet[:23] + bytes([0x4D & 0x0F, 0]))
    assert frame.channels == (
        809,
        717,
        943,
        1174,
        58,
        1602,
        1006,
        767,
        1119,
        1929,
        67,
        1910,
        1355,
        987,
        404,
        552,
    )
    assert (frame.digital_17, frame.digital_18) == (True, False)  # their 2047 and 0


def test_single_channel_bits_land_where_the_format_puts_them() -> None:
    # Channel 1 at 2047: bits 0..10 -> byte 1 = 0xFF, byte 2 low 3 bits = 0x07.
    first = encode_frame(SbusFrame(channels=(2047,) + (0,) * 15))
    assert first[1:3] == b"\xff\x07" and not any(first[3:23])
    # Channel 2 at 1: bit 11 -> byte 2, bit 3.
    second = encode_frame(SbusFrame(channels=(0, 1) + (0,) * 14))
    assert second[2] == 0x08 and not any(second[3:23]) and second[1] == 0
    # Channel 16 at 2047: bits 165..175 of the 176 -> byte 21 bits 5..7 and all of byte 22.
    last = encode_frame(SbusFrame(channels=(0,) * 15 + (2047,)))
    assert last[21] == 0xE0 and last[22] == 0xFF and not any(last[1:21])


def test_flags_byte_carries_digital_channels_frame_lost_and_failsafe() -> None:
    frame = SbusFrame(
        channels=(992,) * 16,
        digital_17=True,
        digital_18=False,
        is_frame_lost=True,
        is_failsafe=True,
    )
    data = encode_frame(frame)
    assert data[23] == 0b1101
    assert decode_frame(data) == frame
    for bit, field in enumerate(("digital_17", "digital_18", "is_frame_lost", "is_failsafe")):
        decoded = decode_frame(CENTRED[:23] + bytes([1 << bit]) + b"\x00")
        assert getattr(decoded, field) is True
        assert (
            sum(
                getattr(decoded, name)
                for name in ("digital_17", "digital_18", "is_frame_lost", "is_failsafe")
            )
            == 1
        )


def test_random_frames_round_trip_exactly() -> None:
    generator = random.Random(12)
    for _ in range(500):
        frame = SbusFrame(
            channels=tuple(generator.randrange(2048) for _ in range(16)),
            digital_17=generator.random() < 0.5,
            digital_18=generator.random() < 0.5,
            is_frame_lost=generator.random() < 0.5,
            is_failsafe=generator.random() < 0.5,
        )
        assert decode_frame(encode_frame(frame)) == frame


@pytest.mark.parametrize("footer", [0x00, 0x04, 0x14, 0x24, 0x34])
def test_every_known_footer_is_accepted(footer: int) -> None:
    assert decode_frame(CENTRED[:24] + bytes([footer])).channels == (992,) * 16


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (CENTRED[:24], "25 bytes, not 24"),
        (b"\x0e" + CENTRED[1:], "header 0x0E"),
        (CENTRED[:24] + b"\x01", "footer 0x01"),
        (CENTRED[:23] + b"\x10\x00", "flags 0x10"),
    ],
)
def test_corrupt_frames_are_refused_naming_the_fault(data: bytes, message: str) -> None:
    with pytest.raises(SbusError, match=message):
        decode_frame(data)


def test_count_to_microseconds_is_the_frsky_map() -> None:
    assert [count_to_us(count) for count in (172, 992, 1811, 0, 2047)] == [
        988,
        1500,
        2012,
        881,
        2159,
    ]
    assert [us_to_count(pulse) for pulse in (988, 1500, 2012, 500, 2500)] == [
        172,
        992,
        1811,
        0,
        2047,
    ]
    assert all(count_to_us(us_to_count(pulse)) == pulse for pulse in range(988, 2013))


def frames_stream(count: int, seed: int) -> tuple[list[SbusFrame], bytes]:
    generator = random.Random(seed)
    frames = [
        SbusFrame(channels=tuple(generator.randrange(172, 1812) for _ in range(16)))
        for _ in range(count)
    ]
    return frames, b"".join(encode_frame(frame) for frame in frames)


def test_byte_by_byte_arrival_yields_each_frame_once_when_complete() -> None:
    frames, data = frames_stream(20, seed=1)
    decoder = SbusStreamDecoder()
    received = []
    for index in range(len(data)):
        out = decoder.feed(data[index : index + 1])
        # A frame comes out exactly with its last byte, never earlier.
        assert len(out) == (1 if (index + 1) % FRAME_LENGTH == 0 else 0)
        received.extend(out)
    assert received == frames
    assert (decoder.frames, decoder.bad_frames, decoder.skipped_bytes) == (20, 0, 0)


def test_any_chunking_gives_the_same_frames() -> None:
    frames, data = frames_stream(30, seed=2)
    generator = random.Random(3)
    decoder = SbusStreamDecoder()
    received: list[SbusFrame] = []
    position = 0
    while position < len(data):
        size = generator.randrange(1, 60)
        received.extend(decoder.feed(data[position : position + size]))
        position += size
    assert received == frames


def test_resynchronises_after_garbage_and_a_partial_frame() -> None:
    frames, data = frames_stream(3, seed=4)
    garbage = bytes([0x0F, 0x00, 0x0F, 0x55]) * 10  # headers without frames behind them
    partial = encode_frame(frames[0])[:13]
    decoder = SbusStreamDecoder()
    received = decoder.feed(garbage + partial + data)
    assert received == frames
    assert decoder.frames == 3
    assert decoder.bad_frames >= 1


def test_a_corrupted_byte_loses_only_its_frame() -> None:
    frames, data = frames_stream(5, seed=5)
    broken = bytearray(data)
    broken[2 * FRAME_LENGTH + 24] = 0x77  # frame 3's footer
    decoder = SbusStreamDecoder()
    assert decoder.feed(bytes(broken)) == frames[:2] + frames[3:]
    assert decoder.bad_frames >= 1
