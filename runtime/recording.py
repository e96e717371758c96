"""Recording the bus to MCAP: every declared topic of a vehicle, as it went over the wire.

The bus carries JSON (``schemas.topics.Topic.encoding``), so a recording keeps each payload's
bytes unchanged, as an MCAP message of encoding ``json`` on a channel named by its zenoh key,
whose schema is the message type's JSON Schema (``jsonschema``, the same text as
``schemas/json``). Foxglove and the ``mcap`` CLI read such a file as it is, and
``landair replay`` (or a test) can decode every message with its type again. Log and publish
times are the recorder's wall clock when the message arrived (ns since the Unix epoch); the
messages' own ``stamp_s`` keep the senders' clocks.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import IO, Any

import msgspec
import zenoh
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
        recorded[key] = RecordedTopic(key, message_type.__name__, schemas[message_type])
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
