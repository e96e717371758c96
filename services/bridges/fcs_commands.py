"""The FCS bridge's flight-command executor: ids, deadlines, and safety commands first.

Flight commands block on the autopilot (an acknowledgement, the mode in the next heartbeat,
readiness to arm), so one worker thread runs them one at a time. The rules:

- Deadline: ``FlightCommand.deadline_s`` is on the sender's clock; the command gets
  ``deadline_s - stamp_s`` seconds from the moment it is submitted, on the bridge's clock (the
  two clocks need not agree). A command still queued at its deadline is dropped, one running
  at its deadline stops retrying and waiting; both end ``expired``.
- Safety first: ``kill``, ``hold``, ``land`` and ``release`` go ahead of every queued command, and
  cancel the queued and the running commands that lead into flight (``guided``, ``arm``,
  ``takeoff``): a take-off that control gave up on can never arm the vehicle later. An arm
  the autopilot accepts once it was cancelled or past its deadline, before its result is
  recorded, is undone with a disarm (``FcsBridge.arm``, ``FcsBridge.undo_arm``).
  ``disarm`` is never cancelled; it runs in its turn.
- Every command ends ``succeeded``, ``failed``, ``cancelled`` or ``expired`` with a reason;
  ``report`` gives the newest command's id, action, state and reason for ``FlightState``.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from schemas.vehicle import FlightAction, FlightCommand, FlightCommandResult
from services.bridges.fcs_bridge import FcsBridge

SAFETY_ACTIONS: frozenset[FlightAction] = frozenset({"kill", "hold", "land", "release"})
"""Commands that go first and cancel the ones that lead into flight."""
CANCELLED_BY_SAFETY: frozenset[FlightAction] = frozenset({"guided", "arm", "takeoff"})
"""Commands that lead into flight: a safety command cancels them, queued or running."""


@dataclass
class _Job:
    command: FlightCommand
    deadline_s: float
    """On the bridge's clock (s)."""
    result: FlightCommandResult = "queued"
    reason: str = ""
    cancelled_by: str = ""


@dataclass(frozen=True)
class CommandReport:
    """The newest command's id (0: none yet), action, state and why it ended so."""

    command_id: int = 0
    action: FlightAction | None = None
    result: FlightCommandResult = "none"
    reason: str = ""


def _name(command: FlightCommand) -> str:
    return f"{command.action} #{command.command_id}"


class FlightCommandExecutor:
    """Runs ``FlightCommand``s against ``bridge`` on one worker thread (``start``/``close``);
    ``submit`` is for any thread. ``now_s`` is the bridge's clock (s)."""

    def __init__(
        self,
        bridge: FcsBridge,
        now_s: Callable[[], float],
        log: Callable[[str], None] = lambda text: None,
        queue_limit: int = 16,
    ) -> None:
        self._bridge = bridge
        self._now_s = now_s
        self._log = log
        self._queue_limit = queue_limit
        self._changed = threading.Condition()
        self._queue: deque[_Job] = deque()
        self._running: _Job | None = None
        self._recent: deque[_Job] = deque(maxlen=32)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="fcs-commands", daemon=True)
        self.counters = {
            "submitted": 0,
            "succeeded": 0,
            "failed": 0,
            "cancelled": 0,
            "expired": 0,
        }

    # --- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Start the worker thread."""
        self._thread.start()

    def close(self) -> None:
        """Stop the worker: the running command stops waiting; queued ones are not run."""
        self._stop.set()
        with self._changed:
            self._changed.notify_all()
        self._bridge.wake()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    @property
    def is_working(self) -> bool:
        """False when the worker thread has died (a fault)."""
        return self._thread.is_alive()

    # --- input -----------------------------------------------------------------------------
    def submit(self, command: FlightCommand, now_s: float) -> None:
        """Queue ``command`` received at ``now_s`` (the bridge's clock, s); a safety command
        goes first and cancels the queued and running commands that lead into flight."""
        job = _Job(command, now_s + (command.deadline_s - command.stamp_s))
        with self._changed:
            self.counters["submitted"] += 1
            self._recent.append(job)
            if command.action in SAFETY_ACTIONS:
                self._cancel_for(job)
                # After the safety commands already waiting, before everything else; a kill
                # before everything (the motors stop first).
                position = (
                    0
                    if command.action == "kill"
                    else sum(1 for queued in self._queue if queued.command.action in SAFETY_ACTIONS)
                )
                self._queue.insert(position, job)
            elif len(self._queue) >= self._queue_limit:
                self._finish(job, "failed", f"{_name(command)}: queue full ({self._queue_limit})")
            else:
                self._queue.append(job)
            self._changed.notify_all()
        self._bridge.wake()

    def _cancel_for(self, safety: _Job) -> None:
        """Cancel what leads into flight (the lock is held)."""
        reason = f"cancelled by {_name(safety.command)}"
        for queued in [job for job in self._queue if job.command.action in CANCELLED_BY_SAFETY]:
            self._queue.remove(queued)
            self._finish(queued, "cancelled", f"{_name(queued.command)}: {reason}")
        running = self._running
        if running is not None and running.command.action in CANCELLED_BY_SAFETY:
            running.cancelled_by = _name(safety.command)

    # --- output ----------------------------------------------------------------------------
    def report(self, command_id: int | None = None) -> CommandReport:
        """Where the newest submitted command is, or the one with ``command_id`` among the
        last 32 (an empty report when there is none)."""
        with self._changed:
            jobs = [j for j in self._recent if command_id in (None, j.command.command_id)]
            if not jobs:
                return CommandReport()
            job = jobs[-1]
            return CommandReport(
                job.command.command_id, job.command.action, job.result, job.reason[:4000]
            )

    # --- the worker ------------------------------------------------------------------------
    def _work(self) -> None:
        while not self._stop.is_set():
            job = self._take()
            if job is not None:
                self._run(job)

    def _take(self) -> _Job | None:
        """The next command that is still within its deadline (expired ones are dropped)."""
        with self._changed:
            while not self._queue:
                if self._stop.is_set():
                    return None
                self._changed.wait(0.1)
            job = self._queue.popleft()
            if self._now_s() >= job.deadline_s:
                self._finish(
                    job, "expired", f"{_name(job.command)}: past its deadline in the queue"
                )
                return None
            job.result = "running"
            self._running = job
            return job

    def _run(self, job: _Job) -> None:
        command, bridge = job.command, self._bridge
        self._log(f"flight command {_name(command)}")

        def should_stop() -> bool:
            return bool(job.cancelled_by) or self._now_s() >= job.deadline_s

        budget_s = max(0.0, job.deadline_s - self._now_s())
        action = command.action
        if action == "arm":
            is_done = bridge.wait_until_ready(budget_s, should_stop) and bridge.arm(
                budget_s, should_stop
            )
        elif action == "disarm":
            is_done = bridge.disarm(should_stop)
        elif action == "guided":
            is_done = bridge.set_mode("GUIDED", budget_s, should_stop)
        elif action == "takeoff":
            is_done = bridge.takeoff(command.altitude_m, should_stop)
        elif action == "land":
            is_done = bridge.land(should_stop)
        elif action == "hold":
            # Not commanding (not GUIDED, a takeover) leaves nothing to hold: the cancelling
            # of what led into flight was the point, and that is done.
            is_done = bridge.hold(self._now_s(), should_stop)
        elif action == "kill":
            is_done = bridge.kill(should_stop)
        else:
            bridge.release()
            is_done = True
        with self._changed:
            self._running = None  # from here on a safety command no longer cancels it
            is_given_up = should_stop()
        if is_done and is_given_up and action == "arm":
            # Armed in the moment it was cancelled or expired: it must not stay armed.
            bridge.undo_arm()
            is_done = False
        detail = bridge.last_command_detail
        with self._changed:
            if is_done:
                self._finish(job, "succeeded", detail)
            elif job.cancelled_by:
                self._finish(
                    job,
                    "cancelled",
                    f"{_name(command)}: cancelled by {job.cancelled_by} ({detail})",
                )
            elif self._now_s() >= job.deadline_s:
                self._finish(job, "expired", f"{_name(command)}: past its deadline ({detail})")
            else:
                self._finish(job, "failed", detail)

    def _finish(self, job: _Job, result: FlightCommandResult, reason: str) -> None:
        """Record how ``job`` ended (the lock is held)."""
        job.result, job.reason = result, reason
        self.counters[result] += 1
        self._log(f"flight command {_name(job.command)} {result}: {reason}")
