"""What the page is told: the latest of each stream, the trail, the event log, liveness.

Pure: messages go in with the time they arrived (monotonic s), page messages come out as
``{"kind": ..., "data": ...}`` dicts of plain values (the service encodes them as JSON). A
browser that connects late gets ``snapshot()`` first, then the stream, so every page shows the
same picture.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from typing import Any

import msgspec

from schemas.objects import TrackedObjects
from schemas.planning import (
    MAX_NO_GO_AREAS,
    CommittedTrajectory,
    MissionStatus,
    NoGoArea,
    PlanResult,
)
from schemas.sensors import CameraImage
from schemas.status import ServiceStatus
from schemas.vehicle import FailsafeEvent, ModeStatus, RcInput, VehicleState
from schemas.world import World

TRAIL_SPACING_M = 0.5
"""The trail keeps a point when the vehicle has moved this far from the last one (m)."""
RC_REPEAT_S = 1.0
"""The gateway's ``RcInput`` (50 Hz) reaches the page when it changes, else once per this
many seconds (s)."""

PageMessage = dict[str, Any]


def page_message(kind: str, data: Any) -> PageMessage:
    """A message to the page: ``kind`` names it, ``data`` is plain values or a struct."""
    return {"kind": kind, "data": msgspec.to_builtins(data)}


def gate_answer(
    requested: str, status: ModeStatus, reason_before: str | None = None
) -> tuple[bool, str] | None:
    """The mode gate's answer to a request for ``requested`` in ``status``: (granted, why),
    or None while ``status`` does not decide it. A refusal names the request in the reason
    ("autonomous refused: no trajectory"); one that is still ``reason_before``, the reason when
    the request was sent, is the gate's answer to an earlier request, which control repeats
    in every status until something changes."""
    if status.mode == requested:
        return True, status.reason
    if is_refusal(requested, status.reason) and status.reason != reason_before:
        return False, status.reason
    return None


def is_refusal(requested: str, reason: str) -> bool:
    """True when the gate's ``reason`` refuses a request for ``requested``."""
    return f"{requested} refused" in reason


class PendingModeRequest(msgspec.Struct, frozen=True, kw_only=True):
    """A mode request waiting for the gate's answer until ``deadline_s`` (monotonic s);
    ``reason_before``: the gate's reason when it was sent."""

    requested_mode: str
    deadline_s: float
    reason_before: str | None


class LiveView:
    """The ground station's picture of the vehicle (thread-safe: zenoh's callbacks feed it
    while the web server reads it)."""

    def __init__(self, world: World, trail_length: int, event_log_length: int) -> None:
        self.world = world
        self._lock = threading.Lock()
        self._state: VehicleState | None = None
        self._mode: ModeStatus | None = None
        self._trajectory: CommittedTrajectory | None = None
        self._mission: MissionStatus | None = None
        self._plan: PlanResult | None = None
        self._trail: deque[tuple[float, float, float]] = deque(maxlen=trail_length)
        self._events: deque[dict[str, Any]] = deque(maxlen=event_log_length)
        self._statuses: dict[str, ServiceStatus] = {}
        self._pending: PendingModeRequest | None = None
        self._camera_image: CameraImage | None = None
        self._no_go_areas: list[NoGoArea] = []
        self._objects: TrackedObjects | None = None
        self._rc: RcInput | None = None
        self._rc_sent_s = -math.inf
        self._vehicles: dict[str, Any] = {"served": "", "vehicles": []}

    @property
    def state(self) -> VehicleState | None:
        """The latest vehicle state, None before the first."""
        with self._lock:
            return self._state

    @property
    def mode(self) -> ModeStatus | None:
        """Control's latest mode status, None before the first."""
        with self._lock:
            return self._mode

    def on_state(self, state: VehicleState) -> list[PageMessage]:
        """Keep the state and extend the trail."""
        with self._lock:
            self._state = state
            if not self._trail or math.dist(self._trail[-1], state.position_m) >= TRAIL_SPACING_M:
                self._trail.append(state.position_m)
        return [page_message("state", state)]

    @property
    def mission_status(self) -> MissionStatus | None:
        """Decision's latest mission status, None before the first."""
        with self._lock:
            return self._mission

    @property
    def no_go_areas(self) -> list[NoGoArea]:
        """The no-go areas the operator drew, oldest first."""
        with self._lock:
            return list(self._no_go_areas)

    def add_no_go_area(
        self, corner_m: tuple[float, float], opposite_m: tuple[float, float]
    ) -> NoGoArea:
        """Keep the rectangle between two opposite corners (m) as a no-go area over the
        world's whole height; ``ValueError`` naming the problem for one of no area, outside
        the world, or one too many."""
        width_m, depth_m, height_m = self.world.size_m
        low = (min(corner_m[0], opposite_m[0]), min(corner_m[1], opposite_m[1]))
        high = (max(corner_m[0], opposite_m[0]), max(corner_m[1], opposite_m[1]))
        if high[0] <= 0.0 or high[1] <= 0.0 or low[0] >= width_m or low[1] >= depth_m:
            raise ValueError(
                f"no-go area {list(low)}..{list(high)} m lies outside the world "
                f"[0, {width_m}] x [0, {depth_m}] m"
            )
        area = NoGoArea(min_m=(*low, 0.0), max_m=(*high, height_m))  # ValueError: no area
        with self._lock:
            if len(self._no_go_areas) >= MAX_NO_GO_AREAS:
                raise ValueError(f"at most {MAX_NO_GO_AREAS} no-go areas: clear some first")
            self._no_go_areas.append(area)
        return area

    def clear_no_go_areas(self) -> None:
        """Forget every no-go area."""
        with self._lock:
            self._no_go_areas.clear()

    def no_go_message(self) -> PageMessage:
        """The no-go areas, for the pages to draw."""
        return page_message("no_go_areas", self.no_go_areas)

    def on_objects(self, objects: TrackedObjects) -> list[PageMessage]:
        """Keep perception's latest tracks of moving objects, with their predictions."""
        with self._lock:
            self._objects = objects
        return [page_message("objects", objects)]

    def on_camera_image(self, image: CameraImage) -> list[PageMessage]:
        """Keep the camera's latest picture (its bytes go to the page as base64)."""
        with self._lock:
            self._camera_image = image
        return [page_message("camera_image", image)]

    def on_mode(self, status: ModeStatus, now_s: float) -> list[PageMessage]:
        """Keep the mode; log a change; answer a pending request once the gate decides it."""
        messages = [page_message("mode", status)]
        with self._lock:
            previous = self._mode
            self._mode = status
            pending = self._pending
            answer = (
                gate_answer(pending.requested_mode, status, pending.reason_before)
                if pending
                else None
            )
            if pending is not None and answer is not None:
                self._pending = None
        if previous is None or (previous.mode, previous.phase) != (status.mode, status.phase):
            messages += self._log(now_s, "mode", f"{status.mode} ({status.phase}): {status.reason}")
        if pending is not None and answer is not None:
            granted, reason = answer
            messages.append(
                page_message(
                    "mode_answer",
                    {"requested": pending.requested_mode, "granted": granted, "reason": reason},
                )
            )
        return messages

    def request_mode(self, requested_mode: str, now_s: float, timeout_s: float) -> None:
        """Wait for the gate's answer to a request for ``requested_mode`` (a newer request
        replaces an older one)."""
        with self._lock:
            self._pending = PendingModeRequest(
                requested_mode=requested_mode,
                deadline_s=now_s + timeout_s,
                reason_before=self._mode.reason if self._mode else None,
            )

    def expire_mode_request(self, now_s: float) -> list[PageMessage]:
        """Tell the page that a request got no new answer in time: refused again for the
        same reason as before (the gate repeats it), or not answered at all."""
        with self._lock:
            pending = self._pending
            if pending is None or now_s < pending.deadline_s:
                return []
            self._pending = None
            latest = self._mode
        if latest is not None and is_refusal(pending.requested_mode, latest.reason):
            reason = latest.reason
        else:
            mode = latest.mode if latest else "unknown"
            reason = f"no answer from control's mode gate; still {mode}"
        return [
            page_message(
                "mode_answer",
                {"requested": pending.requested_mode, "granted": False, "reason": reason},
            )
        ]

    def on_trajectory(self, commit: CommittedTrajectory, now_s: float) -> list[PageMessage]:
        """Keep the committed trajectory and log it."""
        with self._lock:
            self._trajectory = commit
        detail = (
            f"trajectory committed: mission {commit.mission_id} leg {commit.leg_index}, "
            f"{len(commit.trajectory.samples)} samples, "
            f"{commit.trajectory.samples[-1].t_s:.1f} s"
        )
        return [page_message("trajectory", commit), *self._log(now_s, "decision", detail)]

    def on_mission_status(self, status: MissionStatus, now_s: float) -> list[PageMessage]:
        """Keep the mission's status; log a change of state or leg."""
        with self._lock:
            previous = self._mission
            self._mission = status
        messages = [page_message("mission_status", status)]
        if previous is None or (previous.mission_id, previous.state, previous.leg_index) != (
            status.mission_id,
            status.state,
            status.leg_index,
        ):
            detail = f"mission {status.mission_id or '-'}: {status.state}"
            if status.detail:
                detail += f": {status.detail}"
            messages += self._log(now_s, "mission", detail)
        return messages

    def on_failsafe(self, event: FailsafeEvent, now_s: float) -> list[PageMessage]:
        """Log a failsafe raised or cleared."""
        detail = f"{event.kind} {event.state} by {event.service} -> {event.action}: {event.detail}"
        return self._log(now_s, "failsafe", detail, is_alarm=event.state == "raised")

    def on_plan(self, plan: PlanResult) -> list[PageMessage]:
        """Keep the plan the operator asked for (drawn until a trajectory replaces it)."""
        with self._lock:
            self._plan = plan
        return [page_message("plan", plan)]

    def on_service_status(self, status: ServiceStatus) -> list[PageMessage]:
        """Keep a service's status heartbeat (the page judges liveness by its age)."""
        with self._lock:
            self._statuses[status.service] = status
        return [page_message("service", _service_summary(status))]

    def on_rc(self, rc: RcInput, now_s: float) -> list[PageMessage]:
        """Keep the gateway's ``RcInput``: the page's remote as the vehicle receives it; to the
        page when it changed (not its stamp), or ``RC_REPEAT_S`` after the last one sent."""
        with self._lock:
            previous, self._rc = self._rc, rc
            unchanged = previous is not None and msgspec.structs.replace(
                previous, stamp_s=rc.stamp_s, sequence=rc.sequence
            ) == rc
            if unchanged and now_s - self._rc_sent_s < RC_REPEAT_S:
                return []
            self._rc_sent_s = now_s
        return [page_message("rc", rc)]

    def on_vehicles(self, served: str, alive: dict[str, set[str]]) -> list[PageMessage]:
        """The vehicles on the bus with their live services, for the page's picker, when
        they changed; ``served`` (this ground station's) is listed even before its tokens."""
        listed: dict[str, set[str]] = {served: set()} | alive
        vehicles = {
            "served": served,
            "vehicles": [
                {
                    "vehicle_id": vehicle,
                    "services": sorted(services),
                    "is_served": vehicle == served,
                }
                for vehicle, services in sorted(listed.items())
            ],
        }
        with self._lock:
            if vehicles == self._vehicles:
                return []
            self._vehicles = vehicles
        return [page_message("vehicles", vehicles)]

    def note(self, now_s: float, source: str, detail: str) -> list[PageMessage]:
        """Log what the operator did (a request sent, its answer)."""
        return self._log(now_s, source, detail)

    def _log(
        self, now_s: float, source: str, detail: str, is_alarm: bool = False
    ) -> list[PageMessage]:
        entry = {"time_s": now_s, "source": source, "detail": detail, "is_alarm": is_alarm}
        with self._lock:
            self._events.append(entry)
        return [page_message("event", entry)]

    def snapshot(self) -> PageMessage:
        """Everything a page that just connected needs to draw the current picture."""
        with self._lock:
            return page_message(
                "snapshot",
                {
                    "world": self.world,
                    "state": self._state,
                    "mode": self._mode,
                    "trajectory": self._trajectory,
                    "mission_status": self._mission,
                    "plan": self._plan,
                    "camera_image": self._camera_image,
                    "no_go_areas": list(self._no_go_areas),
                    "objects": self._objects,
                    "trail_m": list(self._trail),
                    "events": list(self._events),
                    "services": [_service_summary(s) for s in self._statuses.values()],
                    "rc": self._rc,
                    "vehicles": self._vehicles,
                },
            )


def _service_summary(status: ServiceStatus) -> dict[str, Any]:
    return {
        "service": status.service,
        "state": status.state,
        "detail": status.detail,
        "faults": status.faults,
        "uptime_s": status.uptime_s,
    }
