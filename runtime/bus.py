"""Typed access to zenoh: publish, subscribe, serve and send queries through the registry.

Payloads are JSON from msgspec structs. A payload that fails to decode never reaches the
service: a query gets ``reply_err`` ``{"error": code, "detail": text}``, a subscription counts
it (``counters["decode_errors"]``) and logs it (the first at once, then one line per key and
second with the number left out, so a flood does not flood the log). Callbacks that raise are
caught, counted and logged too: an error in one message never kills the session's threads.

Streams (a fixed rate) are published inline with congestion control DROP; event topics (rate
0) with BLOCK, through the bus's ``EventQueue`` so that a blocked put never stalls the
caller's loop (``runtime.event_queue``).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

import msgspec
import zenoh

from runtime.config import DEFAULT_EVENT_QUEUE_CAPACITY, BusConfig
from runtime.event_queue import EventQueue
from runtime.link_watch import LinkWatch
from runtime.logging import EventLogger
from schemas import topics
from schemas.base import Message
from schemas.interfaces import HARNESS_SUBSCRIBES, ServiceInterface
from schemas.status import DeclaredKeys, ErrorReply
from schemas.topics import Query, Topic

MessageType = TypeVar("MessageType", bound=Message)
ReplyType = TypeVar("ReplyType", bound=Message)

DROP_LOG_PERIOD_S = 1.0
"""At most one log line per key per this period for undecodable messages (s)."""
EVENT_FLUSH_TIMEOUT_S = 2.0
"""How long ``Bus.close`` keeps publishing queued events before it abandons them."""


class RequestError(Exception):
    """Raised by a query handler to refuse a request: becomes ``reply_err`` (code, detail)."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


class QueryFailed(Exception):
    """A query answered with an error, or not answered in time (code "timeout")."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


class SimulationOnlyError(RuntimeError):
    """A simulation-only topic used by a process that is not configured as simulated."""


class UndeclaredKeyError(RuntimeError):
    """A service used a key its interface (``schemas.interfaces``) does not declare."""


def zenoh_config(bus: BusConfig) -> zenoh.Config:
    """The zenoh config for ``bus``: its file (if any), its mode and endpoints, no multicast."""
    if bus.zenoh_config_file is not None:
        config = zenoh.Config.from_file(bus.zenoh_config_file)
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(bus.mode))
    config.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    config.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
    # Multicast scouting is off everywhere (design §3): peers are found by endpoint only.
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false" if bus.mode == "client" else "true")
    config.insert_json5("connect/timeout_ms", json.dumps(int(bus.connect_timeout_s * 1000)))
    config.insert_json5("connect/exit_on_failure", "true")
    config.insert_json5("transport/link/tx/lease", json.dumps(int(bus.lease_s * 1000)))
    return config


def open_session(bus: BusConfig) -> zenoh.Session:
    """Open a zenoh session for ``bus``; raise ``ConnectionError`` if the router is not there."""
    try:
        return zenoh.open(zenoh_config(bus))
    except Exception as error:  # zenoh raises ZError, a plain Exception subclass
        raise ConnectionError(
            f"cannot open zenoh session ({bus.mode}, connect={list(bus.connect)}, "
            f"listen={list(bus.listen)}): {error}"
        ) from None


class Publisher:
    """Publishes one topic's messages, encoded through the registry.

    With an ``event_queue`` (event topics) ``put`` hands the encoded message to it and
    returns at once; without one (streams) it publishes inline.
    """

    def __init__(self, publisher: Any, topic: Topic, event_queue: EventQueue | None) -> None:
        self._publisher = publisher
        self._topic = topic
        self._event_queue = event_queue
        self._key = str(publisher.key_expr)

    def put(self, message: Message) -> None:
        """Publish ``message``; it must be of the topic's message type."""
        if not isinstance(message, self._topic.message_type):
            raise TypeError(
                f"{self._topic.key_template} carries {self._topic.message_type.__name__}, "
                f"not {type(message).__name__}"
            )
        payload = msgspec.json.encode(message)
        if self._event_queue is None:
            self._publisher.put(payload)
        else:
            self._event_queue.submit(self._key, self._publisher.put, payload)


class Bus:
    """One service's typed view of its zenoh session; ``close`` releases everything.

    ``counters`` holds what was dropped (``decode_errors``, ``handler_errors``) and the event
    queue's counts, for the status heartbeat; ``faults()`` the bus's alarms. It owns the
    event queue's thread (``event_queue_capacity`` events) and ends it in ``close``. With the
    session's ``lease_s`` (s; a client's), events wait for the link after a freeze of the
    process or while no router is connected (``runtime.link_watch``).
    """

    def __init__(
        self,
        session: zenoh.Session,
        vehicle_id: str,
        log: EventLogger,
        allow_simulation_topics: bool = False,
        interface: ServiceInterface | None = None,
        event_queue_capacity: int = DEFAULT_EVENT_QUEUE_CAPACITY,
        lease_s: float | None = None,
    ) -> None:
        self.session = session
        self.vehicle_id = vehicle_id
        self.log = log
        self.allow_simulation_topics = allow_simulation_topics
        self.interface = interface
        self._used: dict[str, list[str]] = {
            "publishes": [],
            "subscribes": [],
            "serves": [],
            "queries": [],
        }
        self.counters: dict[str, int] = {"decode_errors": 0, "handler_errors": 0}
        self._counter_lock = threading.Lock()
        self._drop_logs: dict[str, tuple[float, int]] = {}
        """Per key: when the latest drop was logged (monotonic s), and drops not logged since."""
        self._declared: list[Any] = []
        self._closed = False
        # A client's events wait for its link after a freeze or while the router is away.
        self._link_watch = LinkWatch(session, lease_s) if lease_s is not None else None
        self.event_queue = EventQueue(
            event_queue_capacity,
            log,
            self.count,
            self.record_highest,
            self._link_watch.wait_until_usable if self._link_watch is not None else None,
        )

    @classmethod
    def open(
        cls,
        bus: BusConfig,
        vehicle_id: str,
        log: EventLogger,
        allow_simulation_topics: bool = False,
        interface: ServiceInterface | None = None,
    ) -> Bus:
        """Open a session for ``bus`` and wrap it; with an ``interface``, only its keys."""
        return cls(
            open_session(bus),
            vehicle_id,
            log,
            allow_simulation_topics,
            interface,
            bus.event_queue_capacity,
            bus.lease_s if bus.mode == "client" else None,
        )

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def count(self, name: str, amount: int = 1) -> None:
        """Add ``amount`` to counter ``name`` (thread-safe)."""
        with self._counter_lock:
            self.counters[name] = self.counters.get(name, 0) + amount

    def record_highest(self, name: str, value: int) -> None:
        """Raise counter ``name`` to ``value`` if it is lower (thread-safe)."""
        with self._counter_lock:
            self.counters[name] = max(self.counters.get(name, value), value)

    def _log_drop(self, key: str, error: str) -> None:
        """Log an undecodable message on ``key``: the first at once, then at most one line per
        ``DROP_LOG_PERIOD_S`` per key with the number left out (a flood must not flood the
        log; ``decode_errors`` counts every one)."""
        now_s = time.monotonic()
        with self._counter_lock:
            last_s, left_out = self._drop_logs.get(key, (-math.inf, 0))
            if now_s - last_s < DROP_LOG_PERIOD_S:
                self._drop_logs[key] = (last_s, left_out + 1)
                return
            self._drop_logs[key] = (now_s, 0)
        self.log.warning(
            "dropped undecodable message", key=key, error=error[:500], not_logged=left_out
        )

    def faults(self) -> list[str]:
        """The bus's current alarms (an event queue that filled), for the status heartbeat."""
        return self.event_queue.faults()

    def _check_topic(self, topic: Topic) -> None:
        if topic.is_simulation_only and not self.allow_simulation_topics:
            raise SimulationOnlyError(
                f"{topic.key_template} is simulation-only and this process is not configured "
                "as simulated (is_simulation = false)"
            )

    def _declare_use(self, role: str, entry: Topic | Query) -> None:
        """Refuse a key the interface does not declare under ``role``; record the use."""
        if entry.key_template.endswith("/status") or (
            role == "subscribes" and entry in HARNESS_SUBSCRIBES
        ):
            return  # the harness's own keys (heartbeat, simulation clock), in every service
        if self.interface is not None and not self.interface.allows(role, entry):
            raise UndeclaredKeyError(
                f"{entry.key_template} is not declared under '{role}' of this service's "
                "interface (schemas/interfaces.py)"
            )
        if entry.key_template not in self._used[role]:
            self._used[role].append(entry.key_template)

    def declared_keys(self) -> DeclaredKeys:
        """The key templates this bus has published, subscribed, served and queried so far."""
        return DeclaredKeys(**{role: list(keys) for role, keys in self._used.items()})

    def publisher(self, topic: Topic) -> Publisher:
        """A publisher for ``topic``."""
        self._check_topic(topic)
        self._declare_use("publishes", topic)
        # Event topics (rate 0: a trajectory, a task command, a mode request) are never
        # dropped under congestion, and go through the event queue so that their blocking put
        # never stalls the caller; streams at a fixed rate drop a stale sample instead, since
        # the next one supersedes it.
        is_event = topic.rate_hz == 0.0
        congestion = zenoh.CongestionControl.BLOCK if is_event else zenoh.CongestionControl.DROP
        publisher = self.session.declare_publisher(
            topic.key(self.vehicle_id),
            encoding=zenoh.Encoding(topic.encoding),
            congestion_control=congestion,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._declared.append(publisher)
        return Publisher(publisher, topic, self.event_queue if is_event else None)

    def subscribe(
        self, topic: Topic, callback: Callable[[Any], None], key: str | None = None
    ) -> None:
        """Call ``callback(message)`` for each decoded message of ``topic``.

        ``key`` overrides the concrete key (e.g. a wildcard over services for status).
        Callbacks run on zenoh's threads: keep them short and hand work to the main loop.
        """
        self._check_topic(topic)
        if key is None:
            self._declare_use("subscribes", topic)
        message_type = topic.message_type
        key_expression = key if key is not None else topic.key(self.vehicle_id)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = msgspec.json.decode(sample.payload.to_bytes(), type=message_type)
            except (msgspec.ValidationError, msgspec.DecodeError) as error:
                self.count("decode_errors")
                self._log_drop(str(sample.key_expr), str(error))
                return
            try:
                callback(message)
            except Exception:
                self.count("handler_errors")
                self.log.error("subscriber callback failed", key=key_expression, exc_info=True)

        self._declared.append(self.session.declare_subscriber(key_expression, on_sample))

    def serve(self, query: Query, handler: Callable[[Any], Message | Future[Any]]) -> None:
        """Answer ``query`` with ``handler(request)``; errors become ``reply_err`` bodies.

        The handler raises ``RequestError(code, detail)`` to refuse a request. Undecodable
        requests are answered with code "bad_request" without calling it; any other
        exception is answered with "internal" and logged. A handler that returns a ``Future``
        of the reply (work it submitted to a worker of its own) is answered when the future
        is done: zenoh runs one query of a queryable at a time, so a long request answered in
        zenoh's callback would hold up every later request to the same queryable.
        """
        self._declare_use("serves", query)
        request_type = query.request_type
        encoding = zenoh.Encoding(query.encoding)

        def answer(incoming: zenoh.Query, produce: Callable[[], Any]) -> None:
            answered = True
            try:
                reply = produce()
                if isinstance(reply, Future):
                    answered = False
                    reply.add_done_callback(lambda done: answer(incoming, done.result))
                    return
                incoming.reply(incoming.key_expr, msgspec.json.encode(reply), encoding=encoding)
            except RequestError as error:
                body = ErrorReply(error=error.code, detail=error.detail[:4000])
                incoming.reply_err(msgspec.json.encode(body))
            except Exception as error:
                self.count("handler_errors")
                self.log.error("query handler failed", key=str(incoming.key_expr), exc_info=True)
                body = ErrorReply(error="internal", detail=f"{type(error).__name__}: {error}")
                incoming.reply_err(msgspec.json.encode(body))
            finally:
                # Finalise the query now rather than when Python collects it, so the caller
                # gets its answer without waiting for the garbage collector.
                if answered:
                    incoming.drop()

        def on_query(incoming: zenoh.Query) -> None:
            def handle() -> Message | Future[Any]:
                payload = incoming.payload
                if payload is None:
                    raise RequestError("bad_request", "the query has no payload")
                try:
                    request = msgspec.json.decode(payload.to_bytes(), type=request_type)
                except (msgspec.ValidationError, msgspec.DecodeError) as error:
                    self.count("decode_errors")
                    raise RequestError("bad_request", f"{request_type.__name__}: {error}") from None
                return handler(request)

            answer(incoming, handle)

        self._declared.append(
            self.session.declare_queryable(query.key(self.vehicle_id), on_query, complete=True)
        )

    def request(self, query: Query, message: Message, timeout_s: float) -> Any:
        """Send ``message`` to ``query`` and return the decoded reply, or raise ``QueryFailed``."""
        self._declare_use("queries", query)
        return request_on(self.session, query.key(self.vehicle_id), query, message, timeout_s)

    def vehicles_alive(self, timeout_s: float) -> dict[str, set[str]]:
        """Every vehicle id on the bus with the services whose liveliness token is up for it
        (``landair/*/health/*``); waits up to ``timeout_s`` (s) for the replies."""
        vehicles: dict[str, set[str]] = {}
        key = topics.health_key("*", "*")
        for reply in self.session.liveliness().get(key, timeout=timeout_s):
            if reply.ok is None:
                continue
            token = str(reply.ok.key_expr)
            vehicle = topics.vehicle_of_health_key(token)
            if vehicle is not None:
                vehicles.setdefault(vehicle, set()).add(token.rsplit("/", 1)[1])
        return vehicles

    def declare_token(self, key: str) -> Any:
        """Declare a liveliness token at ``key``; it lives until ``close`` (or undeclare)."""
        token = self.session.liveliness().declare_token(key)
        self._declared.append(token)
        return token

    def close(self) -> None:
        """Publish the queued events (for up to ``EVENT_FLUSH_TIMEOUT_S``), undeclare
        everything, close the session and end the event thread (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.event_queue.close(EVENT_FLUSH_TIMEOUT_S)
        if self._link_watch is not None:
            self._link_watch.close()
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # already undeclared, or the session is gone
                pass
        self._declared.clear()
        self.session.close()
        if not self.event_queue.join(EVENT_FLUSH_TIMEOUT_S):
            self.log.error("event thread still in a zenoh put after the session closed")


def request_on(
    session: zenoh.Session, key: str, query: Query, message: Message, timeout_s: float
) -> Any:
    """Query ``key`` on ``session`` with ``message``; decode the reply or raise ``QueryFailed``."""
    replies = session.get(
        key,
        payload=msgspec.json.encode(message),
        encoding=zenoh.Encoding(f"application/json;{query.request_type.__name__}"),
        timeout=timeout_s,
    )
    for reply in replies:
        if reply.ok is not None:
            try:
                return msgspec.json.decode(reply.ok.payload.to_bytes(), type=query.reply_type)
            except (msgspec.ValidationError, msgspec.DecodeError) as error:
                raise QueryFailed(
                    "bad_reply", f"{key} answered an invalid reply: {error}"
                ) from None
        error_payload = reply.err.payload.to_bytes() if reply.err is not None else b""
        try:
            body = msgspec.json.decode(error_payload, type=ErrorReply)
        except (msgspec.ValidationError, msgspec.DecodeError):
            raise QueryFailed("error", error_payload.decode(errors="replace")) from None
        raise QueryFailed(body.error, body.detail)
    raise QueryFailed("timeout", f"no reply from {key} within {timeout_s} s")
