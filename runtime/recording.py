"""Recording the bus to MCAP: every declared topic of a vehicle, as it went over the wire.

The bus carries JSON (``schemas.topics.Topic.encoding``), so a recording keeps each payload's
bytes unchanged, as an MCAP message of encoding ``json`` on a channel named by its zenoh key,
whose schema is the message type's JSON Schema (``jsonschema``, the same text as
``schemas/json``). Foxglove and the ``mcap`` CLI read such a file as it is, and
``landair replay`` (or a test) can decode every message with its type again. Log and publish
times are the recorder's wall clock when the message arrived (ns since the Unix epoch); the
messages' own ``stamp_s`` keep the senders' clocks.

A replay (``replay``) publishes a recording's messages onto the bus again, with their
topics' encodings, at the recorded pace (or ``speed`` times it) by their log times. With the
simulator's ``sim/clock`` among them, services on the simulation clock run on the
recording's time.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import IO, Any

import msgspec
import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from schemas import topics
from schemas.interfaces import INTERFACES
from schemas.topics import Topic

PROFILE = "landair"
"""The MCAP header's profile: the messages are landair's JSON messages."""


@dataclass(frozen=True)
class RecordedTopic:
    """One channel of a recording: the zenoh key, its message type and that type's schema."""

    key: str
    schema_name: str
    schema_text: str
    encoding: str
    """The topic's zenoh encoding (``Topic.encoding``), which a replay publishes with."""
    is_event: bool
    """An event topic (rate 0): never dropped under congestion, as the bus publishes it."""


def recorded_topics(vehicle_id: str) -> list[RecordedTopic]:
    """Every topic of ``topics.registry`` and every service's status heartbeat, for
    ``vehicle_id``, sorted by key (queries are not streams: they are not recorded)."""
    streams = [entry for entry in topics.registry().values() if isinstance(entry, Topic)]
    streams += [topics.status_topic(service) for service in INTERFACES]
    schemas: dict[type, str] = {}
    recorded = {}
    for topic in streams:
        message_type = topic.message_type
        if message_type not in schemas:
            schema = msgspec.json.schema(message_type)
            schemas[message_type] = json.dumps(schema, indent=2, sort_keys=True)
        key = topic.key(vehicle_id)
        recorded[key] = RecordedTopic(
            key,
            message_type.__name__,
            schemas[message_type],
            topic.encoding,
            topic.rate_hz == 0.0,
        )
    return [recorded[key] for key in sorted(recorded)]


class McapRecorder:
    """Writes messages of ``channels`` to ``output`` (a binary stream it does not own) as
    MCAP; ``record`` is safe from any thread; ``close`` writes the summary (once)."""

    def __init__(self, output: IO[Any], channels: list[RecordedTopic]) -> None:
        self._writer = Writer(output, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="landair")
        self._lock = threading.Lock()
        self._channel_ids: dict[str, int] = {}
        self._sequences: Counter[str] = Counter()
        self._is_closed = False
        schema_ids: dict[str, int] = {}
        for channel in channels:
            if channel.schema_name not in schema_ids:
                schema_ids[channel.schema_name] = self._writer.register_schema(
                    name=channel.schema_name,
                    encoding="jsonschema",
                    data=channel.schema_text.encode(),
                )
            self._channel_ids[channel.key] = self._writer.register_channel(
                topic=channel.key,
                message_encoding="json",
                schema_id=schema_ids[channel.schema_name],
            )

    @property
    def counts(self) -> dict[str, int]:
        """Messages recorded so far, by key."""
        with self._lock:
            return dict(self._sequences)

    def record(self, key: str, payload: bytes, log_time_ns: int) -> bool:
        """Add one message of channel ``key`` arrived at ``log_time_ns``; False (nothing
        written) for a key that is not a channel of the recording or after ``close``."""
        channel_id = self._channel_ids.get(key)
        if channel_id is None:
            return False
        with self._lock:
            if self._is_closed:
                return False
            self._sequences[key] += 1
            self._writer.add_message(
                channel_id,
                log_time=log_time_ns,
                data=payload,
                publish_time=log_time_ns,
                sequence=self._sequences[key],
            )
        return True

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add an MCAP metadata record ``name`` (what a tool needs to know about the run
        beside its messages, e.g. the configs a process replay loads)."""
        with self._lock:
            if not self._is_closed:
                self._writer.add_metadata(name, data)

    def close(self) -> None:
        """Finish the file: the summary, its statistics and index (the stream stays open)."""
        with self._lock:
            if self._is_closed:
                return
            self._is_closed = True
            self._writer.finish()


def record_bus(
    session: zenoh.Session,
    recorder: McapRecorder,
    channels: list[RecordedTopic],
    stop: threading.Event,
    duration_s: float | None = None,
) -> None:
    """Record every channel's messages from ``session`` into ``recorder`` until ``stop`` is
    set or ``duration_s`` (s) has passed; the subscribers are undeclared before it returns
    (the caller closes the recorder)."""

    def keeper(key: str) -> Any:
        def keep(sample: zenoh.Sample) -> None:
            recorder.record(key, sample.payload.to_bytes(), time.time_ns())

        return keep

    subscribers = [
        session.declare_subscriber(channel.key, keeper(channel.key)) for channel in channels
    ]
    try:
        stop.wait(duration_s)
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()


class RecordingError(Exception):
    """A file that is not a readable MCAP recording of the bus (the reason says why)."""


@dataclass(frozen=True)
class RecordedMessage:
    """One message of a recording: its key, payload and log time (ns)."""

    key: str
    payload: bytes
    log_time_ns: int


def read_recording(stream: IO[bytes]) -> Iterator[RecordedMessage]:
    """The messages of an MCAP recording in log-time order; ``RecordingError`` for a stream
    that is not one."""
    try:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=True):
            yield RecordedMessage(channel.topic, message.data, message.log_time)
    except (McapError, ValueError, EOFError) as error:
        raise RecordingError(f"not a readable MCAP recording: {error}") from None


def read_metadata(stream: IO[bytes], name: str) -> dict[str, str] | None:
    """The metadata record ``name`` of an MCAP recording (None: it has none);
    ``RecordingError`` for a stream that is not one."""
    try:
        for record in make_reader(stream).iter_metadata():
            if record.name == name:
                return dict(record.metadata)
    except (McapError, ValueError, EOFError) as error:
        raise RecordingError(f"not a readable MCAP recording: {error}") from None
    return None


def vehicle_of(key: str) -> str | None:
    """The vehicle id in a bus key (``landair/<vehicle>/...``), None for another key."""
    parts = key.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == topics.KEY_PREFIX.split("/")[0] else None


def replay(
    session: zenoh.Session,
    messages: Iterator[RecordedMessage],
    stop: threading.Event,
    speed: float = 1.0,
    selects: Callable[[str], bool] = lambda key: True,
) -> Counter[str]:
    """Publish ``messages`` that ``selects`` keeps onto ``session`` at their recorded pace
    times ``speed`` (the first at once), each with its topic's encoding; a key that is no
    declared topic of its vehicle is skipped (counted as ``skipped``). Stops early when
    ``stop`` is set; returns the messages published per key."""
    published: Counter[str] = Counter()
    publishers: dict[str, Any] = {}
    known: dict[str, RecordedTopic] = {}
    first_ns: int | None = None
    started_s = time.monotonic()
    try:
        for message in messages:
            if not selects(message.key):
                continue
            vehicle_id = vehicle_of(message.key)
            if vehicle_id is not None and message.key not in known:
                known.update({item.key: item for item in recorded_topics(vehicle_id)})
            topic = known.get(message.key)
            if topic is None:
                published["skipped"] += 1
                continue
            if first_ns is None:
                first_ns = message.log_time_ns
            due_s = started_s + (message.log_time_ns - first_ns) / 1e9 / speed
            if stop.wait(max(0.0, due_s - time.monotonic())):
                break
            publisher = publishers.get(message.key)
            if publisher is None:
                congestion = (
                    zenoh.CongestionControl.BLOCK
                    if topic.is_event
                    else zenoh.CongestionControl.DROP
                )
                publisher = publishers[message.key] = session.declare_publisher(
                    message.key,
                    encoding=zenoh.Encoding(topic.encoding),
                    congestion_control=congestion,
                    reliability=zenoh.Reliability.RELIABLE,
                )
            publisher.put(message.payload)
            published[message.key] += 1
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
    return published
