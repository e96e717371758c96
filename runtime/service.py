"""The harness every service runs in: config, bus, signals, liveliness, heartbeat, shutdown.

A service's ``__main__`` is one line::

    raise SystemExit(run_service("decision", DecisionConfig, main))

and ``main(context)`` builds its logic from ``context.config`` and ``context.vehicle`` (the one
vehicle description: ``deploy/vehicle.toml`` unless ``vehicle_file`` names another), wires it
to ``context.bus`` and then runs its loop with ``context.rate_loop(hz, step)`` (or
``context.spin()`` when it only serves queries). Both loops heartbeat the status and return
when SIGINT/SIGTERM arrives; the harness then undeclares everything and closes the session, so
the process really exits.
The liveliness token is declared from the loop, so a service whose loop never starts (or
died) is not reported alive. Under systemd (``NOTIFY_SOCKET`` set, ``runtime.systemd``) the
harness also sends READY=1 when the token is declared, WATCHDOG=1 with each status heartbeat
(a frozen loop sends none, and systemd restarts the service) and STOPPING=1 on a stop.
"""

from __future__ import annotations

import argparse
import faulthandler
import gc
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Generic, Literal, TypeVar

from runtime.bus import Bus
from runtime.clock import Clock, MonotonicClock, SimulationClock
from runtime.config import ConfigError, ServiceConfig, load_config, load_vehicle
from runtime.logging import EventLogger
from runtime.notify import Notifier
from runtime.signals import SignalStop
from schemas import topics
from schemas.interfaces import INTERFACES
from schemas.status import ServiceStatus
from schemas.vehicle_description import VehicleDescription

STOP_STACKS_AFTER_S = 3.0
"""A service still stopping this long (s) after SIGTERM or SIGINT writes every thread's stack
to stderr (its log); the tests' and the supervisor's kill comes later (5 s)."""


class CollectorWatch:
    """Times the garbage collector's pauses in this process (``gc.callbacks``): the longest
    (ms) and how many full collections, for the status heartbeat (``collector_*`` counters).
    A pause stops every thread of a Python process: a loop's missed deadline may be one."""

    def __init__(self) -> None:
        self.longest_ms = 0
        self.full_collections = 0
        self._started_s = 0.0
        gc.callbacks.append(self._on_collection)

    def _on_collection(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._started_s = time.perf_counter()
            return
        pause_ms = round(1000.0 * (time.perf_counter() - self._started_s))
        self.longest_ms = max(self.longest_ms, pause_ms)
        if info.get("generation") == 2:
            self.full_collections += 1

    def counters(self) -> dict[str, int]:
        """``collector_longest_pause_ms`` and ``collector_full_collections`` so far."""
        return {
            "collector_longest_pause_ms": self.longest_ms,
            "collector_full_collections": self.full_collections,
        }

    def close(self) -> None:
        """Stop timing."""
        if self._on_collection in gc.callbacks:
            gc.callbacks.remove(self._on_collection)


ConfigType = TypeVar("ConfigType", bound=ServiceConfig)
Result = TypeVar("Result")
State = Literal["starting", "ok", "degraded", "fault", "stopping"]


class ServiceContext(Generic[ConfigType]):
    """What a service's ``main`` receives: its config, the vehicle description, bus, clock,
    logger and stop request."""

    def __init__(
        self,
        name: str,
        config: ConfigType,
        vehicle: VehicleDescription,
        bus: Bus,
        clock: Clock,
        log: EventLogger,
        stop_event: threading.Event,
        notifier: Notifier | None = None,
        collector: CollectorWatch | None = None,
    ) -> None:
        self.name = name
        self.config = config
        self.vehicle = vehicle
        self.bus = bus
        self.clock = clock
        self.log = log
        self.stop_event = stop_event
        self.notifier = notifier if notifier is not None else Notifier({})
        """The service manager's socket (systemd), a no-op when not started by one."""
        self.collector = collector
        """The process's collector pauses, reported with the status (the entry point's)."""
        self._state: State = "starting"
        self._detail = ""
        self._faults: list[str] = []
        self._counters: dict[str, int] = {}
        self._status_lock = threading.Lock()
        self._worker: ThreadPoolExecutor | None = None
        self._status_publisher = bus.publisher(topics.status_topic(name))
        self._token_declared = False
        self._next_heartbeat_s = 0.0
        self._started_s = time.monotonic()

    def set_status(
        self,
        state: State,
        detail: str = "",
        faults: Sequence[str] = (),
        counters: Mapping[str, int] | None = None,
    ) -> None:
        """Set what the next heartbeats report (thread-safe); ``counters``, when given, are
        the service's own counts, reported beside the bus counters."""
        with self._status_lock:
            self._state = state
            self._detail = detail
            self._faults = list(faults)
            if counters is not None:
                self._counters = dict(counters)

    def heartbeat(self) -> None:
        """Declare the liveliness token (first call) and publish the status when it is due."""
        if not self._token_declared:
            # What the service built to start (its imports, models, maps) lives as long as
            # it does: out of the collector's sight, a full collection no longer walks it
            # (47 ms in control's process, more than two of its 20 ms periods).
            gc.freeze()
            self.bus.declare_token(topics.health_key(self.config.vehicle_id, self.name))
            self._token_declared = True
            with self._status_lock:
                if self._state == "starting":
                    self._state = "ok"
            self.notifier.notify("READY=1")
        now = time.monotonic()
        if now < self._next_heartbeat_s:
            return
        self._next_heartbeat_s = now + 1.0 / self.config.status_rate_hz
        bus_faults = self.bus.faults()
        with self._status_lock:
            # A bus alarm (an event queue that filled) degrades a service that is otherwise ok.
            state: State = "degraded" if bus_faults and self._state == "ok" else self._state
            status = ServiceStatus(
                service=self.name,
                stamp_s=self.clock.now_s(),
                state=state,
                detail=self._detail,
                faults=self._faults + bus_faults,
                counters=dict(self.bus.counters)
                | self._counters
                | (self.collector.counters() if self.collector is not None else {}),
                uptime_s=now - self._started_s,
                declared=self.bus.declared_keys(),
            )
        self._status_publisher.put(status)
        # The watchdog follows the heartbeat the supervisor watches: both stop together.
        self.notifier.notify("WATCHDOG=1")

    def rate_loop(self, rate_hz: float, step: Callable[[], None]) -> None:
        """Call ``step()`` at ``rate_hz`` (on the service's clock) until a stop is requested.

        A step that overruns is not made up: the next one starts one period after it was due
        or now, whichever is later, so a slow step never causes a burst. A loop slower than
        ``status_rate_hz`` still heartbeats at that rate while it waits (the supervisor's and
        systemd's watchdog timeouts are shorter than a slow loop's period could be); a step
        that hangs stops the heartbeat.
        """
        period_s = 1.0 / rate_hz
        heartbeat_period_s = 1.0 / self.config.status_rate_hz
        next_s = self.clock.now_s()
        while not self.stop_event.is_set():
            self.heartbeat()
            step()
            next_s = max(next_s + period_s, self.clock.now_s())
            while (now_s := self.clock.now_s()) < next_s:
                wake_s = min(next_s, now_s + heartbeat_period_s)
                if not self.clock.wait_until(wake_s, self.stop_event):
                    return
                self.heartbeat()

    def beating(self, work: Callable[[], Result], limit_s: float) -> Result:
        """``work()``'s result (or its exception), run on the context's worker thread while
        the calling loop keeps the heartbeat for at most ``limit_s`` (s).

        For a step that waits on another service with a timeout of its own (decision's
        mission start waits for trajectory's candidates): alive and waiting is not frozen.
        Past ``limit_s`` the heartbeat stops while the wait goes on, so a step that hangs
        is still found frozen, later. A stop request does not cut ``work`` short.
        """
        if self._worker is None:
            self._worker = ThreadPoolExecutor(1, thread_name_prefix=f"{self.name}-step")
        future = self._worker.submit(work)
        give_up_s = time.monotonic() + limit_s
        period_s = 1.0 / self.config.status_rate_hz
        while True:
            try:
                return future.result(timeout=period_s)
            except FutureTimeout:
                if time.monotonic() < give_up_s:
                    self.heartbeat()

    def close(self) -> None:
        """Let the worker of ``beating`` go (after its work, if any, ends)."""
        if self._worker is not None:
            self._worker.shutdown(wait=False)

    def spin(self) -> None:
        """Heartbeat until a stop is requested (for services driven by callbacks only)."""
        while not self.stop_event.is_set():
            self.heartbeat()
            self.stop_event.wait(1.0 / self.config.status_rate_hz)


def parse_arguments(name: str, argv: Sequence[str] | None) -> argparse.Namespace:
    """The arguments every service takes: ``--config FILE`` (repeated: laid over each other,
    the later winning) and repeated ``--set key=value``."""
    parser = argparse.ArgumentParser(prog=f"landair-{name}", description=f"the {name} service")
    parser.add_argument(
        "--config",
        action="append",
        default=[],
        help="TOML config file; a second one overrides the first's values",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config value, e.g. --set bus.connect=['tcp/127.0.0.1:7447']",
    )
    return parser.parse_args(argv)


def run_service(
    name: str,
    config_type: type[ConfigType],
    main: Callable[[ServiceContext[ConfigType]], None],
    argv: Sequence[str] | None = None,
) -> int:
    """Run service ``name``; return the process exit code (0 clean, 1 failed, 2 bad config)."""
    arguments = parse_arguments(name, argv)
    try:
        config = load_config(config_type, arguments.config, arguments.overrides)
        vehicle = load_vehicle(config.vehicle_file)
    except ConfigError as error:
        EventLogger(name).error("bad config", detail=str(error))
        return 2
    log = EventLogger(name, config.log_level)
    stop_event = threading.Event()

    def on_stop_signal(number: signal.Signals) -> None:
        log.info("stop requested", signal=number.name)
        # A stop that hangs (a supervisor then kills the process) leaves every thread's
        # stack in the log (stderr), so the blocking call can be found.
        faulthandler.dump_traceback_later(STOP_STACKS_AFTER_S)

    signal_stop = SignalStop(stop_event, on_stop_signal)
    try:
        return _serve(name, config, vehicle, main, log, stop_event)
    finally:
        signal_stop.close()


def _serve(
    name: str,
    config: ConfigType,
    vehicle: VehicleDescription,
    main: Callable[[ServiceContext[ConfigType]], None],
    log: EventLogger,
    stop_event: threading.Event,
) -> int:
    """Open the bus, run ``main`` until it returns, close; the exit code."""
    try:
        bus = Bus.open(config.bus, config.vehicle_id, log, config.is_simulation, INTERFACES[name])
    except ConnectionError as error:
        log.error("bus unavailable", detail=str(error))
        return 1
    notifier = Notifier()
    with bus:
        clock: Clock
        if config.clock == "simulation":
            simulation_clock = SimulationClock()
            bus.subscribe(
                topics.SIM_CLOCK,
                lambda tick: simulation_clock.advance_to(tick.stamp_s),
            )
            clock = simulation_clock
        else:
            clock = MonotonicClock()
        collector = CollectorWatch()
        context = ServiceContext(
            name, config, vehicle, bus, clock, log, stop_event, notifier, collector
        )
        log.info("started", vehicle_id=config.vehicle_id, clock=config.clock)
        try:
            main(context)
        except Exception:
            log.error("service failed", exc_info=True)
            return 1
        finally:
            context.close()
            collector.close()
            log.info("stopping")
            notifier.notify("STOPPING=1")
            notifier.close()
    faulthandler.cancel_dump_traceback_later()
    log.info("stopped")
    return 0


__all__ = ["ServiceContext", "run_service"]
