"""The supervisor ``deploy/up`` starts beside the stack: it restarts crashed and frozen services.

``python -m runtime.supervisor PROFILE --stack S --run-dir D --endpoint E`` watches every
service of the stack that has a pid file in the run directory (whichever ``deploy/up`` started
it): those running when it starts (``deploy/up`` starts it once all are alive), and later ones
once they have sent their first status heartbeat (until then a service is ``deploy/up``'s).
A service whose process is gone is restarted; one whose process lives but whose heartbeat
has been missing for ``heartbeat_timeout_s`` (frozen: SIGSTOP, a hung loop) is killed with
SIGKILL and restarted. Restarts back off exponentially (``restart_initial_s``
doubling up to ``restart_max_s``, back to the start after ``stable_s`` of good running). A
restart runs the very command line the process had, read from ``/proc``. Each exit, freeze
and restart is one log line (``run/PROFILE/supervisor.log``) and, on the bus, a
``FailsafeEvent`` of kind ``service_loss`` on ``supervisor/failsafe``: raised when the
service goes down, cleared when its restart sends its first heartbeat. Events wait while the
router is away (it is the one that went down) until its first heartbeat after the restart,
and then until every supervised service has been heard through it again (at most
``heartbeat_timeout_s`` more): zenoh clients reconnect with a back-off, each on its own
schedule, and an event sent before a subscriber is back never reaches it.

It never stops a process it does not supervise, and a service whose pid file disappears
(``deploy/down``, a failed ``deploy/up`` cleaning up after itself) is dropped, not restarted.
While the router's own heartbeat is missing no other service is judged frozen (their
heartbeats travel through it); after the router is back each gets a fresh timeout.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import msgspec
import zenoh

from runtime.bus import open_session
from runtime.config import ConfigError
from runtime.deploy import (
    SUPERVISOR,
    Deployment,
    Supervision,
    add_deployment_arguments,
    deployment_from,
)
from runtime.logging import EventLogger
from runtime.signals import SignalStop
from schemas import topics
from schemas.vehicle import FailsafeEvent


class Backoff:
    """The delay (s) before a service's next restart: doubles per restart up to a maximum,
    and starts again from the initial delay once the service has run ``stable_s``."""

    def __init__(self, supervision: Supervision) -> None:
        self._supervision = supervision
        self._next_delay_s = supervision.restart_initial_s

    def next_delay_s(self, ran_s: float) -> float:
        """The delay before restarting a service that ran ``ran_s`` since its last start."""
        if ran_s >= self._supervision.stable_s:
            self._next_delay_s = self._supervision.restart_initial_s
        delay_s = self._next_delay_s
        self._next_delay_s = min(2.0 * delay_s, self._supervision.restart_max_s)
        return delay_s


class Supervised:
    """What the supervisor knows of one service it supervises."""

    def __init__(self, pid: int, command: list[str], started_s: float, supervision: Supervision):
        self.pid = pid
        self.command = command
        self.process: subprocess.Popen[bytes] | None = None
        """Set when the supervisor started the process itself (its child, to reap)."""
        self.started_s = started_s
        self.heartbeat_s: float | None = None
        """When its latest heartbeat since ``started_s`` arrived (monotonic s); None: none yet."""
        self.restart_at_s: float | None = None
        """When the next restart is due; None while the process runs."""
        self.restarts = 0
        self.backoff = Backoff(supervision)


class Supervisor:
    """Watches the run directory's services and restarts them; ``run`` until SIGTERM."""

    def __init__(self, deployment: Deployment, supervision: Supervision, log: EventLogger):
        self.deployment = deployment
        self.supervision = supervision
        self.log = log
        self.services: dict[str, Supervised] = {}
        self._heartbeats: dict[str, float] = {}
        self._heartbeat_lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._subscriber: object | None = None
        self._token: object | None = None
        self._pending_events: list[FailsafeEvent] = []
        self._router_back_s: float | None = None
        """When the router's heartbeat came back after its loss (s, monotonic), until every
        service has been heard since (None: no reconnection under way)."""
        self._lost: set[str] = set()
        self._failsafe_key = topics.SUPERVISOR_FAILSAFE.key(deployment.profile.vehicle_id)
        self._status_prefix = topics.STATUS_TEMPLATE.format(
            vehicle_id=deployment.profile.vehicle_id, service=""
        ).removesuffix("/status")

    def _on_status(self, sample: zenoh.Sample) -> None:
        service = str(sample.key_expr).removeprefix(self._status_prefix).removesuffix("/status")
        with self._heartbeat_lock:
            self._heartbeats[service] = time.monotonic()

    def _connect(self) -> None:
        """Open the session that hears the status heartbeats, if it is not open."""
        if self._session is not None:
            return
        try:
            self._session = open_session(self.deployment.client_bus(connect_timeout_s=1.0))
        except ConnectionError:
            return
        key = topics.STATUS_TEMPLATE.format(
            vehicle_id=self.deployment.profile.vehicle_id, service="*"
        )
        self._subscriber = self._session.declare_subscriber(key, self._on_status)
        # Its own token: deploy/up waits for it, and `landair status` shows the supervisor.
        self._token = self._session.liveliness().declare_token(
            topics.health_key(self.deployment.profile.vehicle_id, SUPERVISOR)
        )

    def _report(self, service: str, state: str, detail: str) -> None:
        """Queue a ``service_loss`` event about ``service`` and publish what is queued."""
        self._pending_events.append(
            FailsafeEvent(
                stamp_s=time.monotonic(),
                service=SUPERVISOR,
                kind="service_loss",
                state=state,  # type: ignore[arg-type]
                # The supervisor restarts it; what the vehicle does meanwhile is the failsafes
                # of the services that lose its messages (control's vcu_timeout, ...).
                action="continue",
                detail=f"{service}: {detail}"[:4000],
                is_latched=False,
            )
        )
        self._publish_pending()

    def _publish_pending(self) -> None:
        # After the router's loss, not before its first heartbeat: the subscribers reconnect
        # meanwhile, so the "raised" reaches them (with the "cleared" of the same round).
        if self._session is None or not self._pending_events:
            return
        now_s = time.monotonic()
        if "router" in self.services and not self._router_is_fresh(now_s):
            return
        if self._router_back_s is not None:
            with self._heartbeat_lock:
                heard = dict(self._heartbeats)
            waiting = [
                name
                for name in self.services
                if name != "router" and heard.get(name, 0.0) <= self._router_back_s
            ]
            if waiting and now_s - self._router_back_s < self.supervision.heartbeat_timeout_s:
                return
            self._router_back_s = None
        encoding = zenoh.Encoding(topics.SUPERVISOR_FAILSAFE.encoding)
        while self._pending_events:
            event = self._pending_events[0]
            try:
                self._session.put(
                    self._failsafe_key,
                    msgspec.json.encode(event),
                    encoding=encoding,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
            except Exception as error:  # zenoh refused: keep it for the next round
                self.log.warning("failsafe event not published", detail=str(error))
                return
            self._pending_events.pop(0)

    def _disconnect(self) -> None:
        if self._session is not None:
            self._session.close()
        self._session = None
        self._subscriber = None
        self._token = None

    def _is_alive(self, service: Supervised, name: str) -> bool:
        if service.process is not None:
            # Its own child: poll it (and reap it), since a just-forked child shows the
            # supervisor's command line for a moment.
            return service.process.poll() is None
        return self.deployment.running_pid(name) == service.pid

    def _adopt(self, now_s: float, is_first: bool = False) -> None:
        """Take on every service with a pid file whose process has sent a heartbeat; on the
        first round every running one (``deploy/up`` has just seen them all alive)."""
        with self._heartbeat_lock:
            heard = dict(self._heartbeats)
        for name in self.deployment.stack.services:
            if name in self.services or not (is_first or name in heard):
                continue
            pid = self.deployment.running_pid(name)
            if pid is None:
                continue
            try:
                command_line = Path(f"/proc/{pid}/cmdline").read_bytes()
            except FileNotFoundError:
                continue
            command = [part.decode() for part in command_line.split(b"\0") if part]
            service = Supervised(pid, command, now_s, self.supervision)
            service.heartbeat_s = heard.get(name, now_s)
            self.services[name] = service
            self.log.info("supervising", service=name, pid=pid)

    def _router_is_fresh(self, now_s: float) -> bool:
        router = self.services.get("router")
        if router is None or router.restart_at_s is not None:
            return False
        return (
            router.heartbeat_s is not None
            and now_s - router.heartbeat_s <= self.supervision.heartbeat_timeout_s
        )

    def check(self) -> None:
        """One round: note heartbeats, detect exits and freezes, start restarts that are due."""
        router = self.services.get("router")
        if router is None or router.restart_at_s is None:
            self._connect()  # not while the router is known to be away: it would only wait
        now_s = time.monotonic()
        self._adopt(now_s)
        with self._heartbeat_lock:
            heard = dict(self._heartbeats)
        was_router_fresh = self._router_is_fresh(now_s)
        for name, service in self.services.items():
            latest_s = max(service.heartbeat_s or service.started_s, service.started_s)
            if heard.get(name, 0.0) > latest_s:
                service.heartbeat_s = heard[name]
        router_fresh = self._router_is_fresh(now_s)
        if router_fresh and not was_router_fresh and len(self.services) > 1:
            # Heartbeats could not arrive while the router was away: a fresh timeout for all.
            self.log.info("router back: heartbeat timeouts restart", services=len(self.services))
            self._router_back_s = now_s
            for name, service in self.services.items():
                if name != "router" and service.heartbeat_s is not None:
                    service.heartbeat_s = now_s
        for name in list(self.services):
            self._check_service(name, self.services[name], now_s, router_fresh)
        for name in sorted(self._lost):
            lost = self.services.get(name)
            if lost is None:
                self._lost.discard(name)  # no longer supervised (deploy/down)
            elif lost.restart_at_s is None and lost.heartbeat_s is not None:
                self._lost.discard(name)
                self._report(name, "cleared", f"restarted (pid {lost.pid}), heard again")
        self._publish_pending()

    def _check_service(self, name: str, service: Supervised, now_s: float, bus_ok: bool) -> None:
        pid_file_pid = self.deployment.pid_file_pid(name)
        if pid_file_pid != service.pid:
            # deploy/down or a deploy/up took this service back: not the supervisor's any more.
            self.log.info("not supervising", service=name, pid=service.pid, pid_file=pid_file_pid)
            del self.services[name]
            return
        if service.restart_at_s is not None:
            if now_s >= service.restart_at_s:
                self._restart(name, service, now_s)
            return
        if not self._is_alive(service, name):
            self._schedule_restart(name, service, now_s, "exited")
            return
        if name != "router" and not bus_ok:
            return
        timeout_s = self.supervision.heartbeat_timeout_s
        if service.heartbeat_s is None:
            silent_s = now_s - service.started_s
            timeout_s = self.supervision.startup_timeout_s
        else:
            silent_s = now_s - service.heartbeat_s
        if silent_s > timeout_s:
            self.log.warning(
                "service frozen",
                service=name,
                pid=service.pid,
                silent_s=round(silent_s, 2),
                timeout_s=timeout_s,
            )
            try:
                os.kill(service.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass  # it went by itself meanwhile: restarted all the same
            if service.process is not None:
                service.process.wait()
            self._schedule_restart(name, service, now_s, "frozen")

    def _schedule_restart(self, name: str, service: Supervised, now_s: float, reason: str) -> None:
        delay_s = service.backoff.next_delay_s(now_s - service.started_s)
        service.restart_at_s = now_s + delay_s
        if name == "router":
            self._disconnect()
        self.log.warning(
            "service down", service=name, pid=service.pid, reason=reason, restart_in_s=delay_s
        )
        self._lost.add(name)
        self._report(name, "raised", f"{reason} (pid {service.pid}), restart in {delay_s:.1f} s")

    def _restart(self, name: str, service: Supervised, now_s: float) -> None:
        process = self.deployment.spawn(name, service.command)
        service.pid = process.pid
        service.process = process
        service.started_s = now_s
        service.heartbeat_s = None
        service.restart_at_s = None
        service.restarts += 1
        self.log.warning(
            "service restarted", service=name, pid=process.pid, restarts=service.restarts
        )

    def run(self, stop: threading.Event) -> None:
        """Check every ``check_period_s`` until ``stop`` is set."""
        self.log.info("started", run_dir=str(self.deployment.run_dir))
        self._adopt(time.monotonic(), is_first=True)
        try:
            while not stop.is_set():
                self.check()
                stop.wait(self.supervision.check_period_s)
        finally:
            self._disconnect()
            self.log.info("stopped")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m runtime.supervisor PROFILE [--stack S] [--run-dir D] [--endpoint E]``."""
    parser = argparse.ArgumentParser(prog="supervisor", description=__doc__)
    add_deployment_arguments(parser)
    arguments = parser.parse_args(argv)
    log = EventLogger("supervisor")
    try:
        stack, deployment = deployment_from(arguments)
    except ConfigError as error:
        log.error("bad config", detail=str(error))
        return 2
    stop = threading.Event()

    signal_stop = SignalStop(stop, lambda number: log.info("stop requested", signal=number.name))
    try:
        Supervisor(deployment, stack.supervision, log).run(stop)
    finally:
        signal_stop.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
