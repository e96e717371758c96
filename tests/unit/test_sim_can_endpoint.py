"""The simulator's CAN end never waits for its peer: the bounded non-blocking writer, and the
SLCAN pty device with a peer that stops reading and one that reopens."""

from __future__ import annotations

import os
import select
import time
from collections.abc import Iterator

import pytest

from services.sim.can_endpoint import (
    BoundedWriter,
    SlcanPtyDevice,
    format_frame_line,
)
from tests.conftest import wait_until


def _record(index: int) -> bytes:
    return format_frame_line(0x123, index.to_bytes(8, "big"))


def _read_all(descriptor: int) -> bytes:
    received = bytearray()
    while select.select([descriptor], [], [], 0.05)[0]:
        chunk = os.read(descriptor, 65536)
        if not chunk:
            break
        received += chunk
    return bytes(received)


@pytest.fixture
def pipe() -> Iterator[tuple[int, int]]:
    read_end, write_end = os.pipe()
    yield read_end, write_end
    for descriptor in (read_end, write_end):
        try:
            os.close(descriptor)
        except OSError:
            pass  # a test closed it on purpose


def test_records_pass_straight_through_a_reading_peer(pipe: tuple[int, int]) -> None:
    read_end, write_end = pipe
    writer = BoundedWriter(write_end, 64)
    assert writer.write(b"first\r") and writer.write(b"second\r")
    assert writer.pending_bytes == 0
    assert os.read(read_end, 100) == b"first\rsecond\r"
    assert writer.overflow_count == writer.error_count == 0


def test_a_peer_that_does_not_read_costs_dropped_records_never_a_wait(
    pipe: tuple[int, int],
) -> None:
    read_end, write_end = pipe
    writer = BoundedWriter(write_end, 100)
    records = [_record(index) for index in range(10_000)]  # 220 kB, more than a pipe holds
    accepted: list[bytes] = []
    slowest_s = 0.0
    for record in records:
        started = time.perf_counter()
        if writer.write(record):
            accepted.append(record)
        slowest_s = max(slowest_s, time.perf_counter() - started)
        assert writer.pending_bytes <= 100
    assert slowest_s < 0.05
    assert writer.overflow_count == len(records) - len(accepted) > 0
    # Nothing is lost between the kernel and the buffer: the reader gets every accepted record
    # once the pending rest is drained, whole and in order.
    received = _read_all(read_end)
    writer.drain()
    received += _read_all(read_end)
    assert writer.pending_bytes == 0
    assert received == b"".join(accepted)
    assert accepted == records[: len(accepted)]
    # Once read, the peer takes new records again.
    assert writer.write(records[0])
    assert os.read(read_end, 100) == records[0]


def test_discard_forgets_the_pending_bytes(pipe: tuple[int, int]) -> None:
    read_end, write_end = pipe
    writer = BoundedWriter(write_end, 1000)
    while writer.pending_bytes == 0:
        writer.write(_record(1))
    writer.discard()
    assert writer.pending_bytes == 0
    _read_all(read_end)
    writer.drain()
    assert _read_all(read_end) == b""


def test_a_write_error_is_counted_and_drops_the_pending(pipe: tuple[int, int]) -> None:
    read_end, write_end = pipe
    writer = BoundedWriter(write_end, 100)
    os.close(read_end)
    assert not writer.write(b"nobody\r")  # EPIPE: the far end is gone
    assert writer.error_count == 1 and writer.pending_bytes == 0 and writer.overflow_count == 0


def test_capacity_must_be_positive(pipe: tuple[int, int]) -> None:
    with pytest.raises(ValueError, match="capacity_bytes must be positive, got 0"):
        BoundedWriter(pipe[1], 0)


@pytest.fixture
def device() -> Iterator[SlcanPtyDevice]:
    frames: list[tuple[int, bytes]] = []
    device = SlcanPtyDevice(lambda frame_id, data: frames.append((frame_id, data)))
    yield device
    device.close()


def test_pty_device_overflows_while_its_peer_sleeps_and_a_reopen_starts_fresh(
    device: SlcanPtyDevice,
) -> None:
    peer = os.open(device.path, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(peer, b"O\r")
        wait_until(lambda: device.is_open, 2.0, "the adapter opened")
        assert _read_all(peer) == b"\r"
        # The peer stops reading: seconds of status frames, each send returns at once.
        started = time.perf_counter()
        sent = sum(device.send(0x100, bytes(8)) for _ in range(3000))
        elapsed_s = time.perf_counter() - started
        counters = device.counters
        print(f"3000 frames to a peer that does not read: {elapsed_s * 1000:.0f} ms, {counters}")
        assert elapsed_s < 1.0
        assert counters["overflow"] == 3000 - sent > 0
        assert counters["frames_out"] == sent
        os.close(peer)  # the peer dies without closing the adapter
        peer = os.open(device.path, os.O_RDWR | os.O_NOCTTY)  # a new peer, the same path
        os.write(peer, b"C\r")
        wait_until(lambda: not device.is_open, 2.0, "the adapter closed by the new peer")
        # Nothing stale: the first byte the new peer reads is the answer to its own command.
        assert _read_all(peer) == b"\r"
        os.write(peer, b"O\r")
        wait_until(lambda: device.is_open, 2.0, "the adapter reopened")
        assert _read_all(peer) == b"\r"
        assert device.send(0x100, bytes(8))
        assert _read_all(peer) == format_frame_line(0x100, bytes(8))
        assert device.counters["write_errors"] == 0
    finally:
        os.close(peer)
