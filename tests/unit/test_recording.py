"""The MCAP recorder: what it writes reads back with the ``mcap`` library's own reader."""

from __future__ import annotations

import io
import json

import msgspec
import pytest
from mcap.reader import make_reader

from runtime.recording import (
    McapRecorder,
    RecordingError,
    read_recording,
    recorded_topics,
    vehicle_of,
)
from schemas import topics
from schemas.vehicle import VehicleState


def state(stamp_s: float) -> VehicleState:
    return VehicleState(
        stamp_s=stamp_s,
        position_m=(stamp_s, 2.0, 0.0),
        velocity_m_s=(1.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="drive",
        is_airborne=False,
    )


def test_every_declared_topic_and_heartbeat_is_a_channel_with_its_json_schema() -> None:
    channels = {channel.key: channel for channel in recorded_topics("car7")}
    truth = channels[topics.SIM_TRUTH.key("car7")]
    assert truth.schema_name == "VehicleState"
    assert json.loads(truth.schema_text) == msgspec.json.schema(VehicleState)
    assert channels[topics.status_topic("control").key("car7")].schema_name == "ServiceStatus"
    assert all(key.startswith("landair/car7/") for key in channels)
    declared = [entry for entry in topics.registry().values() if isinstance(entry, topics.Topic)]
    assert {topic.key("car7") for topic in declared} <= set(channels)


def test_messages_read_back_with_their_channel_schema_times_and_order() -> None:
    """Three states and a stranger's key (not a channel: refused); after ``close`` nothing
    more is written."""
    channels = recorded_topics("car1")
    output = io.BytesIO()
    recorder = McapRecorder(output, channels)
    truth_key = topics.SIM_TRUTH.key("car1")
    payloads = [msgspec.json.encode(state(float(stamp))) for stamp in range(3)]
    for index, payload in enumerate(payloads):
        assert recorder.record(truth_key, payload, 1_000_000_000 + index)
    assert not recorder.record("landair/car1/stranger/topic", b"{}", 5)
    recorder.close()
    assert not recorder.record(truth_key, payloads[0], 9)
    assert recorder.counts == {truth_key: 3}

    reader = make_reader(io.BytesIO(output.getvalue()))
    header = reader.get_header()
    assert header.profile == "landair"
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 3
    assert len(summary.channels) == len(channels)
    read = list(reader.iter_messages(topics=[truth_key]))
    assert [message.data for _, _, message in read] == payloads
    assert [message.log_time for _, _, message in read] == [
        1_000_000_000,
        1_000_000_001,
        1_000_000_002,
    ]
    assert [message.sequence for _, _, message in read] == [1, 2, 3]
    schema, channel, _ = read[0]
    assert (schema.name, schema.encoding, channel.message_encoding) == (
        "VehicleState",
        "jsonschema",
        "json",
    )
    decoded = [msgspec.json.decode(message.data, type=VehicleState) for _, _, message in read]
    assert [item.stamp_s for item in decoded] == [0.0, 1.0, 2.0]


def test_a_recording_reads_back_in_log_time_order_and_garbage_is_refused() -> None:
    output = io.BytesIO()
    recorder = McapRecorder(output, recorded_topics("car1"))
    truth_key = topics.SIM_TRUTH.key("car1")
    status_key = topics.status_topic("sim").key("car1")
    recorder.record(truth_key, b"2", 2_000)
    recorder.record(status_key, b"1", 1_000)
    recorder.record(truth_key, b"3", 3_000)
    recorder.close()
    read = list(read_recording(io.BytesIO(output.getvalue())))
    assert [(item.key, item.payload, item.log_time_ns) for item in read] == [
        (status_key, b"1", 1_000),
        (truth_key, b"2", 2_000),
        (truth_key, b"3", 3_000),
    ]
    with pytest.raises(RecordingError, match="not a readable MCAP recording"):
        list(read_recording(io.BytesIO(b"this is no recording at all")))
    assert vehicle_of(truth_key) == "car1"
    assert vehicle_of("other/car1/sim/truth") is None
