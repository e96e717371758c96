"""Benchmark of the MCAP recorder against the ``mcap`` library's own writer.

The stack's busiest mix, one second of the sim profile as ``schemas.topics`` declares it
(every topic at its declared rate, each a real message of its type encoded as on the bus),
repeated to ``--seconds`` of traffic, written to memory by ``runtime.recording.McapRecorder``
(channels for every declared topic, a lock and a counter per message) and, as the baseline
measured in the same run, by a bare ``mcap.writer.Writer`` with the same channels and
compression. Prints messages per second for each, the ratio, how many times faster than the
stack produces them the recorder writes, the file size per second of traffic, and the
machine.

    .venv/bin/python bench/record.py     # also: --seconds N (default 60)
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402
from machine import describe_machine  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402

from runtime.recording import McapRecorder, recorded_topics  # noqa: E402
from schemas import topics  # noqa: E402
from schemas.vehicle import VehicleState  # noqa: E402

VEHICLE_ID = "car1"


def one_second_of_traffic() -> list[tuple[str, bytes]]:
    """(key, payload) of every declared stream at its rate for one second; each payload a
    vehicle state's size (the commonest message), at least one message per topic."""
    payload = msgspec.json.encode(
        VehicleState(
            stamp_s=12.34,
            position_m=(101.25, 60.5, 3.2),
            velocity_m_s=(4.1, 0.2, 0.0),
            yaw_rad=0.12,
            mode="drive",
            is_airborne=False,
        )
    )
    traffic = []
    for entry in topics.registry().values():
        if isinstance(entry, topics.Topic):
            count = max(1, round(entry.rate_hz))
            traffic += [(entry.key(VEHICLE_ID), payload)] * count
    return traffic


def time_recorder(traffic: list[tuple[str, bytes]], seconds: int) -> tuple[float, int]:
    """Seconds to record ``seconds`` repetitions of ``traffic``, and the file's size (bytes)."""
    output = io.BytesIO()
    recorder = McapRecorder(output, recorded_topics(VEHICLE_ID))
    started = time.perf_counter()
    time_ns = 0
    for _ in range(seconds):
        for key, payload in traffic:
            time_ns += 1000
            recorder.record(key, payload, time_ns)
    recorder.close()
    return time.perf_counter() - started, len(output.getvalue())


def time_bare_writer(traffic: list[tuple[str, bytes]], seconds: int) -> float:
    """Seconds the ``mcap`` writer alone takes for the same messages and channels."""
    writer = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
    writer.start(profile="bench", library="bench")
    schema_id = writer.register_schema(name="VehicleState", encoding="jsonschema", data=b"{}")
    channel_ids = {
        channel.key: writer.register_channel(
            topic=channel.key, message_encoding="json", schema_id=schema_id
        )
        for channel in recorded_topics(VEHICLE_ID)
    }
    started = time.perf_counter()
    time_ns = 0
    for _ in range(seconds):
        for key, payload in traffic:
            time_ns += 1000
            writer.add_message(
                channel_ids[key], log_time=time_ns, data=payload, publish_time=time_ns
            )
    writer.finish()
    return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=int, default=60, help="seconds of traffic to write")
    arguments = parser.parse_args()
    traffic = one_second_of_traffic()
    messages = len(traffic) * arguments.seconds
    print(describe_machine(["mcap", "msgspec"]))
    print(f"traffic: {len(traffic)} messages per second on {len({k for k, _ in traffic})} topics")
    recorder_s, size = time_recorder(traffic, arguments.seconds)
    bare_s = time_bare_writer(traffic, arguments.seconds)
    print()
    print("| writer | messages/s | time for the run |")
    print("|---|---|---|")
    print(f"| McapRecorder | {messages / recorder_s:,.0f} | {recorder_s:.2f} s |")
    print(f"| bare mcap Writer (baseline) | {messages / bare_s:,.0f} | {bare_s:.2f} s |")
    print()
    print(f"recorder / baseline time: {recorder_s / bare_s:.2f}")
    print(f"recorder speed over the stack's rate: {messages / recorder_s / len(traffic):,.0f}x")
    print(f"file size: {size / arguments.seconds / 1024:.1f} KiB per second of traffic")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
