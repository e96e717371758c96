"""The event queue in-process: order, the full-queue policy, its alarm, close, errors."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator

import pytest

from runtime.event_queue import EventQueue
from runtime.logging import EventLogger
from tests.conftest import wait_until

_logger_numbers = itertools.count()


class Counters:
    """The bus's counter methods, without a bus."""

    def __init__(self) -> None:
        self.values: dict[str, int] = {}
        self.lock = threading.Lock()

    def count(self, name: str, amount: int) -> None:
        with self.lock:
            self.values[name] = self.values.get(name, 0) + amount

    def record_highest(self, name: str, value: int) -> None:
        with self.lock:
            self.values[name] = max(self.values.get(name, value), value)


class GatedSink:
    """A zenoh put stand-in that records payloads and can be held shut."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.gate = threading.Event()
        self.gate.set()

    def send(self, payload: bytes) -> None:
        assert self.gate.wait(30.0), "the test never opened the gate"
        self.sent.append(payload)


@pytest.fixture
def counters() -> Counters:
    return Counters()


def make_queue(counters: Counters, capacity: int) -> EventQueue:
    # A logger of its own per test, so that its handler writes to this test's captured stderr.
    log = EventLogger(f"test-event-queue-{next(_logger_numbers)}")
    return EventQueue(capacity, log, counters.count, counters.record_highest)


@pytest.fixture
def sink() -> Iterator[GatedSink]:
    sink = GatedSink()
    yield sink
    sink.gate.set()


def test_events_are_published_in_order_while_the_caller_never_waits(
    counters: Counters, sink: GatedSink
) -> None:
    queue = make_queue(counters, capacity=100)
    sink.gate.clear()
    payloads = [f"event {number}".encode() for number in range(20)]
    for payload in payloads:
        queue.submit("a/b", sink.send, payload)
    assert queue.depth == 20 and sink.sent == []
    sink.gate.set()
    wait_until(lambda: len(sink.sent) == 20, 5.0, "every event published")
    assert sink.sent == payloads
    assert counters.values == {
        "events_queued": 20,
        "events_published": 20,
        "event_publish_errors": 0,
        "event_queue_full": 0,
        "events_unpublished": 0,
        "events_sent_unsure": 0,
        "event_queue_depth_max": 20,
    }
    assert queue.close(1.0) == 0 and queue.join(1.0)


def test_a_full_queue_makes_the_caller_wait_raises_the_alarm_and_drops_nothing(
    counters: Counters, sink: GatedSink, capsys: pytest.CaptureFixture[str]
) -> None:
    queue = make_queue(counters, capacity=3)
    sink.gate.clear()
    for number in range(3):
        queue.submit("a/b", sink.send, b"%d" % number)
    assert queue.faults() == []
    returned = threading.Event()

    def submit_fourth() -> None:
        queue.submit("a/b", sink.send, b"3")
        returned.set()

    caller = threading.Thread(target=submit_fourth)
    caller.start()
    wait_until(lambda: counters.values["event_queue_full"] == 1, 5.0, "the caller to wait")
    assert not returned.is_set()
    assert queue.faults() == ["event queue filled (3): 3 events waiting to be published"]
    assert "event queue full: publishing waits for room" in capsys.readouterr().err
    sink.gate.set()
    assert returned.wait(5.0)
    caller.join()
    wait_until(lambda: len(sink.sent) == 4, 5.0, "every event published")
    assert sink.sent == [b"0", b"1", b"2", b"3"]
    wait_until(lambda: queue.faults() == [], 5.0, "the alarm to clear once drained")
    assert queue.close(1.0) == 0


def test_close_flushes_then_abandons_what_cannot_be_sent_and_refuses_more(
    counters: Counters, sink: GatedSink
) -> None:
    queue = make_queue(counters, capacity=10)
    sink.gate.clear()
    for number in range(4):
        queue.submit("a/b", sink.send, b"%d" % number)
    # One event is held in the send, three wait behind it.
    assert queue.close(0.05) == 3
    assert counters.values["events_unpublished"] == 3
    with pytest.raises(RuntimeError, match="a/b: the bus is closed, the event was not published"):
        queue.submit("a/b", sink.send, b"late")
    sink.gate.set()
    assert queue.join(5.0)
    assert sink.sent == [b"0"]


def test_close_publishes_what_is_waiting(counters: Counters, sink: GatedSink) -> None:
    queue = make_queue(counters, capacity=10)
    sink.gate.clear()
    for number in range(4):
        queue.submit("a/b", sink.send, b"%d" % number)
    threading.Timer(0.05, sink.gate.set).start()
    assert queue.close(5.0) == 0
    assert queue.join(5.0) and sink.sent == [b"0", b"1", b"2", b"3"]


def test_a_failing_put_is_counted_and_later_events_still_go(
    counters: Counters, sink: GatedSink, capsys: pytest.CaptureFixture[str]
) -> None:
    queue = make_queue(counters, capacity=10)

    def refuse(payload: bytes) -> None:
        raise ConnectionError("session closed")

    queue.submit("a/b", refuse, b"lost")
    queue.submit("a/b", sink.send, b"next")
    wait_until(lambda: sink.sent == [b"next"], 5.0, "the next event")
    assert counters.values["event_publish_errors"] == 1
    assert counters.values["events_published"] == 1
    assert "event publish failed" in capsys.readouterr().err
    queue.close(1.0)


def test_an_event_published_from_the_publishing_thread_never_deadlocks(
    counters: Counters, sink: GatedSink
) -> None:
    # A subscriber in the bus's own session runs inside the zenoh put, on the queue's thread;
    # if it publishes an event into a full queue, only that thread could make room.
    queue = make_queue(counters, capacity=1)

    def send_and_answer(payload: bytes) -> None:
        sink.send(payload)
        queue.submit("a/b", sink.send, b"answer")

    queue.submit("a/b", send_and_answer, b"question")
    wait_until(lambda: len(sink.sent) == 2, 5.0, "the answer")
    assert sink.sent == [b"question", b"answer"]
    assert queue.close(1.0) == 0


def test_capacity_must_be_positive(counters: Counters) -> None:
    with pytest.raises(ValueError, match="capacity must be at least 1, got 0"):
        make_queue(counters, capacity=0)


def test_events_wait_for_the_link_and_one_sent_on_a_doubtful_link_is_counted(
    counters: Counters, sink: GatedSink
) -> None:
    link_up = threading.Event()
    verdicts = iter(["usable", "no_router"])

    def link_ready() -> str:
        assert link_up.wait(30.0), "the test never brought the link up"
        return next(verdicts)

    log = EventLogger(f"test-event-queue-{next(_logger_numbers)}")
    queue = EventQueue(4, log, counters.count, counters.record_highest, link_ready)
    queue.submit("a/b", sink.send, b"first")
    queue.submit("a/b", sink.send, b"second")
    # Held while the link is down: nothing sent, the caller did not wait.
    assert queue.depth == 2 and sink.sent == []
    link_up.set()
    wait_until(lambda: len(sink.sent) == 2, 5.0, "both events")
    assert sink.sent == [b"first", b"second"]
    assert counters.values["events_sent_unsure"] == 1
    assert queue.close(1.0) == 0 and queue.join(1.0)
