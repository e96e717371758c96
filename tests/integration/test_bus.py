"""The typed bus over a real zenoh router: pub/sub, queries, errors, simulation-only topics."""

from __future__ import annotations

import gc
import os
import signal
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path

import msgspec
import pytest
import zenoh

from runtime.bus import (
    Bus,
    QueryFailed,
    RequestError,
    SimulationOnlyError,
    UndeclaredKeyError,
    open_session,
)
from runtime.clock import MonotonicClock
from runtime.config import BusConfig, ServiceConfig
from runtime.logging import EventLogger
from runtime.service import ServiceContext
from schemas import topics
from schemas.interfaces import INTERFACES
from schemas.planning import PathLength, PlanRequest, PlanResult, TaskCommand
from schemas.status import ServiceStatus
from tests.conftest import start_process, stop_process, wait_until
from tests.vehicle_support import VEHICLE


@pytest.fixture
def bus_pair(router_endpoint: str) -> Iterator[tuple[Bus, Bus]]:
    config = BusConfig(connect=(router_endpoint,))
    with Bus.open(config, "car1", EventLogger("test-a")) as first:
        with Bus.open(config, "car1", EventLogger("test-b")) as second:
            yield first, second


def test_typed_publish_and_subscribe(bus_pair: tuple[Bus, Bus]) -> None:
    sender, receiver = bus_pair
    received: list[TaskCommand] = []
    receiver.subscribe(topics.DECISION_TASK, received.append)
    publisher = sender.publisher(topics.DECISION_TASK)
    command = TaskCommand(action="terminate", reason="manual takeover", stamp_s=3.0)
    wait_until(lambda: publisher.put(command) or received, 10.0, "the first message")
    assert received[-1] == command


def test_undecodable_message_is_counted_and_later_ones_still_arrive(
    bus_pair: tuple[Bus, Bus],
) -> None:
    sender, receiver = bus_pair
    received: list[TaskCommand] = []
    receiver.subscribe(topics.DECISION_TASK, received.append)
    key = topics.DECISION_TASK.key("car1")
    wait_until(
        lambda: (
            sender.session.put(key, b'{"action": "explode"}') or receiver.counters["decode_errors"]
        ),
        10.0,
        "a decode error",
    )
    assert received == []
    good = TaskCommand(action="replan", reason="deviation", stamp_s=1.0)
    sender.publisher(topics.DECISION_TASK).put(good)
    wait_until(lambda: received, 10.0, "the good message after the bad one")
    assert received == [good]


def test_publisher_refuses_the_wrong_message_type(bus_pair: tuple[Bus, Bus]) -> None:
    sender, _ = bus_pair
    with pytest.raises(TypeError, match="carries TaskCommand"):
        sender.publisher(topics.DECISION_TASK).put(PathLength(drive_m=1.0, fly_m=0.0))


def plan_result(length_m: float) -> PlanResult:
    return PlanResult(
        status="ok",
        segments=[],
        takeoff_points_m=[],
        landing_points_m=[],
        length_m=PathLength(drive_m=length_m, fly_m=0.0),
        energy_j=0.0,
        duration_s=0.0,
        expanded_nodes=0,
        planning_time_s=0.0,
    )


def test_query_replies_and_errors(bus_pair: tuple[Bus, Bus]) -> None:
    server, client = bus_pair
    calls = threading.Event()

    def handler(request: PlanRequest) -> PlanResult:
        calls.set()
        if request.goal_m[0] < 0.0:
            raise RequestError("goal_outside_map", "goal_m x = -1.0 is outside [0, 10] m")
        if request.goal_m[0] > 100.0:
            raise ZeroDivisionError("boom")
        return plan_result(request.goal_m[0])

    server.serve(topics.DECISION_PLAN, handler)
    request = PlanRequest(start_m=(0.0, 0.0, 0.0), goal_m=(5.0, 0.0, 0.0))
    reply = wait_until(lambda: _try_request(client, request), 10.0, "the queryable to answer")
    assert reply == plan_result(5.0)

    with pytest.raises(QueryFailed) as refused:
        client.request(topics.DECISION_PLAN, PlanRequest(start_m=(0, 0, 0), goal_m=(-1, 0, 0)), 5.0)
    assert (refused.value.code, refused.value.detail) == (
        "goal_outside_map",
        "goal_m x = -1.0 is outside [0, 10] m",
    )

    with pytest.raises(QueryFailed) as crashed:
        client.request(
            topics.DECISION_PLAN, PlanRequest(start_m=(0, 0, 0), goal_m=(200, 0, 0)), 5.0
        )
    assert crashed.value.code == "internal" and "ZeroDivisionError: boom" in crashed.value.detail
    assert server.counters["handler_errors"] == 1


def test_a_handler_answering_later_does_not_hold_up_the_queryable(
    bus_pair: tuple[Bus, Bus],
) -> None:
    """A handler returning a Future is answered when it is done (value or RequestError),
    and later requests to the same queryable are answered meanwhile."""
    server, client = bus_pair
    pending: list[Future[PlanResult]] = []

    def handler(request: PlanRequest) -> PlanResult | Future[PlanResult]:
        if request.goal_m[0] == 0.0:
            return plan_result(0.0)
        answer: Future[PlanResult] = Future()
        pending.append(answer)
        return answer

    server.serve(topics.DECISION_PLAN, handler)
    quick = PlanRequest(start_m=(0.0, 0.0, 0.0), goal_m=(0.0, 0.0, 0.0))
    wait_until(lambda: _try_request(client, quick), 10.0, "the queryable to answer")
    replies: list[object] = []

    def ask_later(goal_x_m: float) -> None:
        request = PlanRequest(start_m=(0.0, 0.0, 0.0), goal_m=(goal_x_m, 0.0, 0.0))
        try:
            replies.append(client.request(topics.DECISION_PLAN, request, 10.0))
        except QueryFailed as failure:
            replies.append((failure.code, failure.detail))

    askers = [threading.Thread(target=ask_later, args=(goal,)) for goal in (7.0, 8.0)]
    for asker in askers:
        asker.start()
    wait_until(lambda: len(pending) == 2, 5.0, "both slow requests pending")
    started = time.monotonic()
    assert client.request(topics.DECISION_PLAN, quick, 5.0) == plan_result(0.0)
    assert time.monotonic() - started < 0.5
    assert replies == []
    pending[0].set_result(plan_result(7.0))
    pending[1].set_exception(RequestError("world_too_large", "later"))
    for asker in askers:
        asker.join(10.0)
    assert sorted(replies, key=str) == sorted(
        [plan_result(7.0), ("world_too_large", "later")], key=str
    )


def _try_request(client: Bus, request: PlanRequest) -> PlanResult | None:
    try:
        return client.request(topics.DECISION_PLAN, request, 2.0)
    except QueryFailed as error:
        assert error.code == "timeout"
        return None


def test_malformed_request_gets_bad_request_naming_the_field(bus_pair: tuple[Bus, Bus]) -> None:
    server, client = bus_pair
    server.serve(topics.DECISION_PLAN, lambda request: plan_result(1.0))
    key = topics.DECISION_PLAN.key("car1")
    bodies: list[dict[str, str]] = []

    def ask() -> bool:
        for reply in client.session.get(key, payload=b'{"start_m": [1, 2]}', timeout=2.0):
            assert reply.err is not None
            bodies.append(msgspec.json.decode(reply.err.payload.to_bytes()))
            return True
        return False

    wait_until(ask, 10.0, "the error reply")
    assert bodies[0]["error"] == "bad_request"
    assert "$.start_m" in bodies[0]["detail"]


def test_query_without_server_times_out(bus_pair: tuple[Bus, Bus]) -> None:
    _, client = bus_pair
    with pytest.raises(QueryFailed) as failed:
        client.request(
            topics.GCS_MISSION,
            msgspec.convert(
                {"mission_id": "m", "waypoints_m": [[1, 1, 0]]},
                type=topics.GCS_MISSION.request_type,
            ),
            0.5,
        )
    assert failed.value.code == "timeout"


def test_simulation_only_topic_needs_a_simulated_process(bus_pair: tuple[Bus, Bus]) -> None:
    vehicle_bus, _ = bus_pair
    with pytest.raises(SimulationOnlyError, match="simulation-only"):
        vehicle_bus.subscribe(topics.SIM_TRUTH, lambda state: None)
    with pytest.raises(SimulationOnlyError):
        vehicle_bus.publisher(topics.SIM_TRUTH)


def test_a_service_bus_refuses_keys_its_interface_does_not_declare(router_endpoint: str) -> None:
    config = BusConfig(connect=(router_endpoint,))
    interface = INTERFACES["trajectory"]
    with Bus.open(config, "car1", EventLogger("trajectory"), False, interface) as bus:
        with pytest.raises(UndeclaredKeyError, match="control/ground_command.*publishes"):
            bus.publisher(topics.CONTROL_GROUND_COMMAND)
        with pytest.raises(UndeclaredKeyError, match="decision/plan.*serves"):
            bus.serve(topics.DECISION_PLAN, lambda request: request)
        bus.serve(topics.TRAJECTORY_GENERATE, lambda request: request)
        bus.publisher(topics.status_topic("trajectory"))  # the heartbeat is always allowed
        assert bus.declared_keys().serves == [topics.TRAJECTORY_GENERATE.key_template]
        assert bus.declared_keys().publishes == []


def test_event_topics_are_never_dropped_and_streams_may_be(bus_pair: tuple[Bus, Bus]) -> None:
    sender, receiver = bus_pair
    seen: dict[str, zenoh.CongestionControl] = {}

    def record(sample: zenoh.Sample) -> None:
        seen[str(sample.key_expr)] = sample.congestion_control

    receiver._declared.append(receiver.session.declare_subscriber("landair/car1/**", record))
    task = sender.publisher(topics.DECISION_TASK)
    status = sender.publisher(topics.status_topic("test"))
    event = TaskCommand(action="replan", reason="deviation", stamp_s=1.0)
    heartbeat = msgspec.convert(
        {"service": "test", "stamp_s": 1.0, "state": "ok"}, type=ServiceStatus
    )
    task_key = topics.DECISION_TASK.key("car1")
    status_key = topics.status_topic("test").key("car1")
    # Wait for these two keys, whatever else the router carries for car1 meanwhile.
    wait_until(
        lambda: task.put(event) or status.put(heartbeat) or {task_key, status_key} <= seen.keys(),
        10.0,
        "both samples",
    )
    assert seen[task_key] == zenoh.CongestionControl.BLOCK
    assert seen[status_key] == zenoh.CongestionControl.DROP


class StalledSubscriber:
    """A subscriber of ``topic`` in ``bus``'s own session whose callback blocks until released.

    Declared with a direct callback, zenoh runs it inside the publishing ``put``: while it
    blocks, so does every put of the topic, as a put with congestion control BLOCK waits on a
    link whose buffers are full.
    """

    def __init__(self, bus: Bus, topic: topics.Topic, stall_s: float = 5.0) -> None:
        self.release = threading.Event()
        self.received: list[TaskCommand] = []
        self.timed_out = False

        def on_sample(sample: zenoh.Sample) -> None:
            # Bounded, so that a put that does wait for it fails the test instead of hanging it.
            if not self.release.wait(stall_s):
                self.timed_out = True
            self.received.append(msgspec.json.decode(sample.payload.to_bytes(), type=TaskCommand))

        self._subscriber = bus.session.declare_subscriber(
            topic.key(bus.vehicle_id), zenoh.handlers.Callback(on_sample, indirect=False)
        )

    def close(self) -> None:
        self.release.set()
        self._subscriber.undeclare()


PROBE = TaskCommand(action="replan", reason="probe", stamp_s=0.0)


def _probe_until_routed(sender: Bus, received: list[TaskCommand]) -> None:
    publisher = sender.publisher(topics.DECISION_TASK)
    wait_until(lambda: publisher.put(PROBE) or received, 10.0, "the route to the receiver")


def _events(received: list[TaskCommand]) -> list[TaskCommand]:
    """What arrived, without the probes (some may still be arriving)."""
    return [message for message in received if message != PROBE]


def test_a_stalled_subscriber_never_stalls_a_50_hz_publishing_loop(
    bus_pair: tuple[Bus, Bus],
) -> None:
    sender, receiver = bus_pair
    received: list[TaskCommand] = []
    receiver.subscribe(topics.DECISION_TASK, received.append)
    _probe_until_routed(sender, received)
    publisher = sender.publisher(topics.DECISION_TASK)
    wait_until(lambda: sender.event_queue.depth == 0, 10.0, "the probes to be sent")
    stalled = StalledSubscriber(sender, topics.DECISION_TASK)
    try:
        period_s, count = 0.02, 50
        events = [
            TaskCommand(action="replan", reason=f"event {number}", stamp_s=float(number))
            for number in range(count)
        ]
        put_s: list[float] = []
        started_s: list[float] = []
        pacing = threading.Event()  # never set: its wait is the loop's sleep to the next period
        next_s = time.perf_counter()
        for event in events:
            started_s.append(time.perf_counter())
            publisher.put(event)
            put_s.append(time.perf_counter() - started_s[-1])
            assert put_s[-1] < 0.005, f"put of {event.reason} took {put_s[-1]:.3f} s"
            next_s += period_s
            pacing.wait(max(0.0, next_s - time.perf_counter()))
        # The first event is still held in the stalled callback, the rest wait behind it.
        assert sender.event_queue.depth == count
        assert len(_events(received)) <= 1
        stalled.release.set()
        wait_until(lambda: len(_events(received)) == count, 20.0, "every event at the receiver")
        wait_until(lambda: len(stalled.received) == count, 20.0, "every event at the stalled one")
    finally:
        stalled.close()
    periods_s = [later - earlier for earlier, later in zip(started_s, started_s[1:], strict=False)]
    mean_period_s = sum(periods_s) / len(periods_s)
    print(
        f"put max {max(put_s) * 1e3:.3f} ms; period mean {mean_period_s * 1e3:.2f} ms, "
        f"min {min(periods_s) * 1e3:.2f} ms, max {max(periods_s) * 1e3:.2f} ms"
    )
    assert not stalled.timed_out
    assert mean_period_s == pytest.approx(period_s, abs=0.002)
    assert max(periods_s) < 2 * period_s
    assert _events(received) == events and stalled.received == events
    assert sender.counters["event_queue_depth_max"] == count
    assert sender.counters["event_queue_full"] == 0 and sender.faults() == []


def test_a_full_event_queue_makes_the_caller_wait_and_is_a_fault_in_the_status(
    router_endpoint: str,
) -> None:
    config = ServiceConfig(bus=BusConfig(connect=(router_endpoint,)), status_rate_hz=50.0)
    log = EventLogger("test-full")
    with (
        Bus(open_session(config.bus), "car1", log, event_queue_capacity=4) as sender,
        Bus.open(config.bus, "car1", EventLogger("test-status")) as watcher,
    ):
        statuses: list[ServiceStatus] = []
        received: list[TaskCommand] = []
        watcher.subscribe(topics.status_topic("full"), statuses.append)
        watcher.subscribe(topics.DECISION_TASK, received.append)
        _probe_until_routed(sender, received)
        context = ServiceContext(
            "full", config, VEHICLE, sender, MonotonicClock(), log, threading.Event()
        )
        publisher = sender.publisher(topics.DECISION_TASK)
        wait_until(lambda: sender.event_queue.depth == 0, 10.0, "the probes to be sent")
        stalled = StalledSubscriber(sender, topics.DECISION_TASK)
        events = [
            TaskCommand(action="terminate", reason=f"event {number}", stamp_s=float(number))
            for number in range(6)
        ]
        try:
            for event in events[:4]:
                publisher.put(event)
            caller = threading.Thread(target=lambda: [publisher.put(e) for e in events[4:]])
            caller.start()
            wait_until(lambda: sender.counters["event_queue_full"] == 1, 10.0, "a full queue")
            assert caller.is_alive()  # the fifth event waits for room: nothing is dropped
            fault = "event queue filled (4): 4 events waiting to be published"
            wait_until(
                lambda: context.heartbeat() or (statuses and fault in statuses[-1].faults),
                10.0,
                "the fault in the status",
            )
            assert statuses[-1].state == "degraded"
            assert statuses[-1].counters["event_queue_full"] == 1
            stalled.release.set()
            caller.join(10.0)
            assert not caller.is_alive() and not stalled.timed_out
            wait_until(lambda: len(_events(received)) == 6, 10.0, "every event at the receiver")
            assert _events(received) == events
            wait_until(
                lambda: context.heartbeat() or (statuses and statuses[-1].state == "ok"),
                10.0,
                "the fault to clear once the queue drained",
            )
            assert statuses[-1].faults == []
        finally:
            stalled.close()


def test_what_a_service_built_to_start_is_out_of_the_collectors_sight(
    router_endpoint: str,
) -> None:
    """A full collection walks every tracked object: in control's process (50 000 after its
    imports) one took 47 ms, more than two of its 20 ms periods. What the service built
    before its loop began is frozen at the first heartbeat, and only what came later is
    walked."""
    config = ServiceConfig(bus=BusConfig(connect=(router_endpoint,)))
    with Bus.open(config.bus, "car1", EventLogger("test-frozen")) as bus:
        context = ServiceContext(
            "frozen",
            config,
            VEHICLE,
            bus,
            MonotonicClock(),
            EventLogger("frozen"),
            threading.Event(),
        )
        gc.unfreeze()
        built = [[number] for number in range(100_000)]  # what a service holds for life
        try:
            context.heartbeat()
            assert gc.get_freeze_count() >= len(built)
            frozen = gc.get_freeze_count()
            context.heartbeat()  # once: later objects are the collector's
            assert gc.get_freeze_count() == frozen
        finally:
            gc.unfreeze()


def test_a_step_waiting_within_its_limit_heartbeats_and_one_past_it_goes_silent(
    router_endpoint: str,
) -> None:
    # Decision's mission start waits on trajectory with a timeout: alive and waiting keeps
    # the heartbeat (at status_rate_hz), up to the limit; past it the heartbeat stops, as a
    # hung step's must, so the supervisor still finds it frozen.
    config = ServiceConfig(bus=BusConfig(connect=(router_endpoint,)), status_rate_hz=20.0)
    with (
        Bus.open(config.bus, "car1", EventLogger("test-busy")) as sender,
        Bus.open(config.bus, "car1", EventLogger("test-status")) as watcher,
    ):
        stamps: list[float] = []
        watcher.subscribe(topics.status_topic("busy"), lambda _: stamps.append(time.monotonic()))
        context = ServiceContext(
            "busy",
            config,
            VEHICLE,
            sender,
            MonotonicClock(),
            EventLogger("busy"),
            threading.Event(),
        )
        try:
            wait_until(lambda: context.heartbeat() or len(stamps) > 0, 10.0, "routed status")
            released = threading.Event()
            begun_s = time.monotonic()
            result = context.beating(lambda: released.wait(1.0) or "waited", limit_s=5.0)
            assert result == "waited" and time.monotonic() - begun_s >= 1.0
            during = [stamp for stamp in stamps if stamp > begun_s + 0.1]
            assert len(during) >= 10, "heartbeats at 20 Hz while the step waited 1 s"
            assert max(b - a for a, b in zip(during, during[1:], strict=False)) < 0.5
            # Past the limit: silent from 0.3 s on until the step ends at 1.5 s.
            begun_s = time.monotonic()
            context.beating(lambda: time.sleep(1.5), limit_s=0.3)
            ended_s = time.monotonic()
            late = [stamp for stamp in stamps if begun_s + 0.6 < stamp < ended_s - 0.05]
            assert late == [], "no heartbeat once the step overran its limit"
            # Its exceptions are the caller's.
            with pytest.raises(ZeroDivisionError):
                context.beating(lambda: 1 / 0, limit_s=1.0)
        finally:
            context.close()


def test_events_after_a_freeze_longer_than_the_lease_are_not_lost(
    router_endpoint: str, tmp_path: Path
) -> None:
    # A publisher frozen for longer than its lease is expired by the router; the first puts
    # after the resume used to go down the dead link (exactly one lost, every time).
    received: list[int] = []
    config = BusConfig(connect=(router_endpoint,))
    with Bus.open(config, "car1", EventLogger("test-receiver")) as receiver:
        receiver.subscribe(
            topics.DECISION_TASK, lambda command: received.append(int(command.reason.split()[1]))
        )
        publisher = start_process(
            "tests.integration.event_publisher",
            router_endpoint,
            "1.0",
            log_path=tmp_path / "publisher.log",
        )
        try:
            wait_until(lambda: len(received) >= 10, 20.0, "the first events")
            os.kill(publisher.pid, signal.SIGSTOP)
            time.sleep(2.5)  # the fault itself: frozen for 2.5 leases
            frozen_at = received[-1]
            os.kill(publisher.pid, signal.SIGCONT)
            wait_until(lambda: received[-1] >= frozen_at + 20, 20.0, "events after the resume")
        finally:
            stop_process(publisher)
    first, last = received[0], received[-1]
    assert sorted(set(range(first, last + 1)) - set(received)) == []
    assert received == sorted(received)
