"""``landair record`` and ``landair replay`` on a real router: a recording of the simulator
opens with the ``mcap`` library's reader, names every topic with its schema, and holds the
messages the topics' rates promise over the span recorded; a replay plays one back."""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
from mcap.reader import make_reader

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from runtime.recording import McapRecorder, recorded_topics
from schemas import topics
from schemas.base import Message
from schemas.status import ServiceStatus
from schemas.vehicle import VehicleState
from tests.conftest import landair, start_simulated_service, stop_process, wait_until

TYPES: dict[str, type[Message]] = {
    entry.message_type.__name__: entry.message_type
    for entry in topics.registry().values()
    if isinstance(entry, topics.Topic)
}


def test_a_recording_of_the_simulator_reads_back_with_every_topic_and_rate(
    router_endpoint: str, tmp_path: Path
) -> None:
    simulator = start_simulated_service(
        "services.sim", router_endpoint, tmp_path, "--config", "deploy/profiles/sim/sim.toml"
    )
    out = tmp_path / "run.mcap"
    try:
        log = tmp_path / "services.sim.log"
        wait_until(lambda: "simulator up" in log.read_text(), 30.0, "the simulator")
        done = landair(
            "record", "--out", str(out), "--duration", "4", "--endpoint", router_endpoint
        )
    finally:
        stop_process(simulator)
    assert done.returncode == 0, done.stdout + done.stderr
    truth_key = topics.SIM_TRUTH.key("car1")
    assert truth_key in done.stdout

    with out.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        channels = {channel.topic: channel for channel in summary.channels.values()}
        assert topics.CONTROL_GROUND_COMMAND.key("car1") in channels  # declared, silent here
        assert {summary.schemas[channel.schema_id].name for channel in channels.values()} >= {
            "VehicleState",
            "ClockTick",
            "ServiceStatus",
        }
        counts = summary.statistics.channel_message_counts
        by_key = {channels_key: 0 for channels_key in channels}
        for channel_id, count in counts.items():
            by_key[summary.channels[channel_id].topic] = count
        stamps: dict[str, list[float]] = {}
        for schema, channel, message in reader.iter_messages():
            decoded = msgspec.json.decode(message.data)
            if schema.name in TYPES:
                msgspec.json.decode(message.data, type=TYPES[schema.name])  # valid as recorded
            stamps.setdefault(channel.topic, []).append(decoded["stamp_s"])
    # The simulator's streams at their declared rates over the span of their stamps (sim
    # time: the same as the recorder's at the sim profile's pace or not).
    for topic in (topics.SIM_TRUTH, topics.SIM_CLOCK, topics.SIM_GPS):
        key = topic.key("car1")
        span_s = max(stamps[key]) - min(stamps[key])
        assert span_s > 2.0, (key, span_s)
        expected = topic.rate_hz * span_s
        assert abs(by_key[key] - expected) <= 0.1 * expected + 2, (key, by_key[key], expected)
    assert by_key[topics.status_topic("sim").key("car1")] >= 3


def test_record_says_what_is_wrong_without_a_router_or_a_writable_file(
    router_endpoint: str, tmp_path: Path
) -> None:
    nobody = landair("record", "--out", str(tmp_path / "x.mcap"), "--endpoint", "tcp/127.0.0.1:9")
    assert nobody.returncode == 2 and "no router at tcp/127.0.0.1:9" in nobody.stdout
    assert not (tmp_path / "x.mcap").exists()
    missing = tmp_path / "missing" / "x.mcap"
    unwritable = landair("record", "--out", str(missing), "--endpoint", router_endpoint)
    assert unwritable.returncode == 2 and f"cannot write {missing}" in unwritable.stdout
    # A folder gets a new file named by the vehicle and the time (the router's status in it).
    folder = tmp_path / "recordings"
    folder.mkdir()
    into = landair(
        "record", "--out", str(folder), "--duration", "0.5", "--endpoint", router_endpoint
    )
    (written,) = folder.glob("car1-*.mcap")
    assert into.returncode == 0 and f"to {written}" in into.stdout
    bad = landair("record", "--out", str(tmp_path / "y.mcap"), "--duration", "0")
    assert bad.returncode == 2 and "the duration must be positive" in bad.stderr


def test_a_replay_plays_the_recording_onto_the_bus_at_its_pace_times_the_speed(
    router_endpoint: str, tmp_path: Path
) -> None:
    """20 truth states 0.1 s apart and two heartbeats, replayed at 4x: a subscriber gets the
    states in order over about 0.5 s; ``--topics sim/truth`` plays the states only."""
    path = tmp_path / "made.mcap"
    truth_key = topics.SIM_TRUTH.key("car1")
    states = [
        VehicleState(
            stamp_s=0.1 * index,
            position_m=(0.1 * index, 0.0, 0.0),
            velocity_m_s=(1.0, 0.0, 0.0),
            yaw_rad=0.0,
            mode="drive",
            is_airborne=False,
        )
        for index in range(20)
    ]
    with path.open("wb") as stream:
        recorder = McapRecorder(stream, recorded_topics("car1"))
        for index, state in enumerate(states):
            recorder.record(truth_key, msgspec.json.encode(state), index * 100_000_000)
        status = ServiceStatus(stamp_s=0.0, service="sim", state="ok")
        for stamp_ns in (0, 1_000_000_000):
            recorder.record(
                topics.status_topic("sim").key("car1"), msgspec.json.encode(status), stamp_ns
            )
        recorder.close()
    heard: list[tuple[float, VehicleState]] = []
    heartbeats: list[ServiceStatus] = []
    with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True) as bus:
        bus.subscribe(topics.SIM_TRUTH, lambda state: heard.append((time.monotonic(), state)))
        bus.subscribe(topics.status_topic("sim"), heartbeats.append)
        played = landair("replay", str(path), "--speed", "4", "--endpoint", router_endpoint)
        assert played.returncode == 0, played.stdout + played.stderr
        assert "22 messages on 2 topics replayed (0 skipped" in played.stdout
        wait_until(lambda: len(heard) == 20 and len(heartbeats) == 2, 10.0, "the replay")
        assert [state for _, state in heard] == states
        # From the 6th to the 20th: 1.4 s recorded, 0.35 s at 4x (the first few can wait for
        # the new publisher's route to the subscriber).
        span_s = heard[-1][0] - heard[5][0]
        assert 0.25 < span_s < 1.0, span_s
        heard.clear()
        only = landair(
            "replay",
            str(path),
            "--topics",
            "sim/truth",
            "--speed",
            "10",
            "--endpoint",
            router_endpoint,
        )
        assert only.returncode == 0 and "20 messages on 1 topics" in only.stdout
        wait_until(lambda: len(heard) == 20, 10.0, "the filtered replay")
        assert len(heartbeats) == 2
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"no recording")
    refused = landair("replay", str(garbage), "--endpoint", router_endpoint)
    assert refused.returncode == 2 and "not a readable MCAP recording" in refused.stdout
