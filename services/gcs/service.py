"""The ground station's bus shell: feed the live view, serve the page, forward its requests.

``gcs/mission`` (from ``landair mission`` or any client) and the page's "send" both forward
the mission to ``decision/mission``: the ground station is the one place missions come from
(design §3), and decision stays the one that plans, commits and refuses them.
"""

from __future__ import annotations

import itertools
import secrets
import socket
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from landlib.ground_rc import encode_packet
from landlib.rc_channels import AXIS_FUNCTIONS
from runtime.bus import QueryFailed, RequestError
from runtime.service import ServiceContext
from schemas import topics
from schemas.base import Vector3
from schemas.planning import Mission, MissionReply, PlanRequest, PlanResult
from schemas.status import GcsHeartbeat
from schemas.vehicle import GroundStreamAddress, OperatorModeCommand
from schemas.world import World, WorldError, decode_world
from services.gcs.config import GcsConfig
from services.gcs.live import LiveView, PageMessage, page_message
from services.gcs.remote import PageRemote
from services.gcs.web import (
    PAGE_AT,
    AddNoGoArea,
    ChooseMode,
    ClearNoGoAreas,
    PageRequest,
    PageServer,
    PlanGoal,
    SendMission,
    SendSticks,
)

ROOT = Path(__file__).resolve().parents[2]
IDLE_WAIT_S = 0.5
"""With no page driving, the RC stream's thread wakes this often (s) to see whether it
should stop; a page's first sticks wake it at once."""


def load_world_file(path: str) -> World:
    """The world at ``path`` (relative to the project's root unless absolute)."""
    file = Path(path) if Path(path).is_absolute() else ROOT / path
    try:
        return decode_world(file.read_bytes())
    except OSError as error:
        raise WorldError(f"cannot read world file {file}: {error}") from None


def main(context: ServiceContext[GcsConfig]) -> None:
    """Serve the page and ``gcs/mission``; heartbeat the link; answer mode requests."""
    config = context.config
    bus = context.bus
    try:
        world = load_world_file(config.world_file)
    except WorldError as error:
        context.log.error("bad world file", detail=str(error))
        raise SystemExit(2) from None
    view = LiveView(world, config.trail_length, config.event_log_length)
    mode_publisher = bus.publisher(topics.CONTROL_MODE_REQUEST)
    heartbeat_publisher = bus.publisher(topics.GCS_HEARTBEAT)
    missions = ThreadPoolExecutor(max_workers=2, thread_name_prefix="gcs-mission")
    mission_numbers = itertools.count(1)

    def now_s() -> float:
        return time.monotonic()

    def forward_mission(mission: Mission) -> MissionReply:
        """Decision's answer to ``mission``; its refusal raises ``RequestError`` as is."""
        try:
            reply: MissionReply = bus.request(
                topics.DECISION_MISSION, mission, config.mission_timeout_s
            )
        except QueryFailed as failure:
            server.broadcast(
                view.note(now_s(), "mission", f"{mission.mission_id} refused: {failure.detail}")
            )
            raise RequestError(failure.code, failure.detail) from None
        server.broadcast(
            view.note(now_s(), "mission", f"{reply.mission_id} accepted: {reply.detail}")
        )
        return reply

    def serve_mission(mission: Mission) -> Future[MissionReply]:
        # Planning takes seconds: answered from a worker, not zenoh's callback thread.
        return missions.submit(forward_mission, mission)

    page_mission: list[Mission] = []
    """The latest mission the page sent (re-sent with the no-go areas when they change)."""
    page_goal: list[Vector3] = []
    """The latest goal the page asked a plan for."""

    def plan_goal(goal_m: Vector3) -> list[PageMessage]:
        """Decision's plan from the vehicle to ``goal_m`` around the no-go areas."""
        page_goal[:] = [goal_m]
        state = view.state
        if state is None:
            return [page_message("error", {"detail": "no vehicle state yet: no plan"})]
        try:
            plan: PlanResult = bus.request(
                topics.DECISION_PLAN,
                PlanRequest(
                    start_m=state.position_m, goal_m=goal_m, no_go_areas=view.no_go_areas
                ),
                config.plan_timeout_s,
            )
        except QueryFailed as failure:
            return [
                page_message(
                    "error", {"detail": f"plan refused ({failure.code}): {failure.detail}"}
                )
            ]
        return view.on_plan(plan)

    def send_mission(waypoints_m: list[Vector3]) -> list[PageMessage]:
        """Send the page's mission (with the no-go areas) through decision."""
        # Unique across restarts of the ground station too (the wall-clock second).
        mission_id = f"gcs-{int(time.time())}-{next(mission_numbers)}"
        mission = Mission(
            mission_id=mission_id, waypoints_m=waypoints_m, no_go_areas=view.no_go_areas
        )
        try:
            reply = forward_mission(mission)
        except RequestError as error:
            return [page_message("mission_reply", _refusal(mission_id, error))]
        page_mission[:] = [mission]
        return [page_message("mission_reply", reply)]

    def replan() -> list[PageMessage]:
        """The no-go areas changed: the page's mission under way is sent again with them
        (decision replaces it, planned from where the vehicle will be), else the goal's
        plan is asked again."""
        status = view.mission_status
        if page_mission and status is not None and status.state == "driving" and (
            status.mission_id == page_mission[0].mission_id
        ):
            remaining = page_mission[0].waypoints_m[status.leg_index:]
            detail = f"re-planning {status.mission_id} around {len(view.no_go_areas)} no-go area(s)"
            return view.note(now_s(), "operator", detail) + send_mission(remaining)
        return plan_goal(page_goal[0]) if page_goal else []

    remote = PageRemote(
        f"gcs-{secrets.token_hex(4)}", config.remote.mapping, config.remote.page_timeout_s
    )
    remote_lock = threading.Lock()
    sticks_moved = threading.Event()
    """Set when a page's sticks changed: the stream sends them at once, not a period later."""
    refused_pages: set[int] = set()
    """Pages told that another page drives (told once, not at every stick message)."""
    gateway_address: list[tuple[str, int]] = []
    if config.remote.rc_gateway:
        gateway_host, _, gateway_port = config.remote.rc_gateway.rpartition(":")
        gateway_address.append((gateway_host, int(gateway_port)))

    def on_ground_stream(address: GroundStreamAddress) -> None:
        if not config.remote.rc_gateway:
            gateway_address[:] = [(address.host, address.port)]

    def other_vehicle(vehicle: str) -> list[PageMessage]:
        """The refusal of a request for a vehicle this ground station does not serve."""
        if vehicle in ("", config.vehicle_id):
            return []
        detail = f"{vehicle}: this ground station serves {config.vehicle_id} only"
        return [page_message("error", {"detail": detail})]

    def take_sticks(page: int, request: SendSticks) -> list[PageMessage]:
        refusal = other_vehicle(request.vehicle)
        if refusal:
            return refusal
        sticks = {name: getattr(request, name) for name in AXIS_FUNCTIONS}
        mode = view.mode
        if mode is None or mode.mode != "manual":
            return []  # a page's last sticks as it leaves manual: the stream is handed back
        with remote_lock:
            taken = remote.take(page, request.flight, sticks, now_s())
        if taken == "moved":
            sticks_moved.set()
        if taken != "refused":
            refused_pages.discard(page)
            return []
        if page in refused_pages:
            return []
        refused_pages.add(page)
        return [page_message("error", {"detail": "another page drives the remote"})]

    def page_closed(page: int) -> None:
        refused_pages.discard(page)
        with remote_lock:
            was_driving = remote.driver == page
            remote.close(page)
        if was_driving:
            server.broadcast(
                view.note(now_s(), "remote", "the driving page closed: the RC stream stops")
            )

    def stream_sticks(stop: threading.Event) -> None:
        """One packet per period while a page drives (and at once when its sticks move), to
        the gateway's ground stream."""
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        next_s = time.monotonic()
        try:
            while not stop.is_set():
                mode = view.mode
                is_manual = mode is not None and mode.mode == "manual"
                with remote_lock:
                    packet = remote.packet(now_s(), time.monotonic(), is_manual)
                if packet is not None and gateway_address:
                    try:
                        udp.sendto(encode_packet(packet), gateway_address[0])
                    except OSError as error:
                        context.log.warning("cannot send the RC stream", detail=str(error))
                if packet is None:  # nobody drives: idle until a page's sticks come
                    sticks_moved.wait(IDLE_WAIT_S)
                    next_s = time.monotonic()
                else:
                    # A late packet is not made up: no burst after a stall.
                    next_s = max(next_s + config.remote.period_s, time.monotonic())
                    sticks_moved.wait(max(0.0, next_s - time.monotonic()))
                sticks_moved.clear()
        finally:
            udp.close()

    def list_vehicles(stop: threading.Event) -> None:
        """The vehicles on the bus, for the page's picker."""
        while not stop.wait(config.vehicles_period_s):
            alive = bus.vehicles_alive(timeout_s=1.0)
            server.broadcast(view.on_vehicles(config.vehicle_id, alive))

    def handle(request: PageRequest) -> list[PageMessage]:
        refusal = other_vehicle(request.vehicle)
        if refusal:
            return refusal
        match request:
            case PlanGoal(goal_m=goal_m):
                return plan_goal(goal_m)
            case SendMission(waypoints_m=waypoints_m):
                return send_mission(waypoints_m)
            case AddNoGoArea(corner_m=corner_m, opposite_m=opposite_m):
                try:
                    area = view.add_no_go_area(corner_m, opposite_m)
                except ValueError as error:
                    return [page_message("error", {"detail": f"no-go area refused: {error}"})]
                detail = f"no-go area {list(area.min_m[:2])}..{list(area.max_m[:2])} m added"
                server.broadcast([view.no_go_message(), *view.note(now_s(), "operator", detail)])
                return replan()
            case ClearNoGoAreas():
                view.clear_no_go_areas()
                server.broadcast(
                    [view.no_go_message(), *view.note(now_s(), "operator", "no-go areas cleared")]
                )
                return replan()
            case ChooseMode(mode=mode):
                view.request_mode(mode, now_s(), config.mode_answer_timeout_s)
                mode_publisher.put(
                    OperatorModeCommand(
                        stamp_s=context.clock.now_s(),
                        requested_mode=mode,
                        operator=config.operator,
                        reason="ground station button",
                    )
                )
                return view.note(now_s(), "operator", f"asked for {mode}")
        return []

    server = PageServer(
        view.snapshot, handle, take_sticks, page_closed, config.client_queue_length, context.log
    )
    server.broadcast(view.on_vehicles(config.vehicle_id, {}))
    bus.subscribe(topics.RC_GROUND_STREAM, on_ground_stream)
    bus.subscribe(topics.RC_INPUT, lambda m: server.broadcast(view.on_rc(m, now_s())))
    bus.subscribe(topics.PERCEPTION_STATE, lambda m: server.broadcast(view.on_state(m)))
    bus.subscribe(topics.CONTROL_MODE, lambda m: server.broadcast(view.on_mode(m, now_s())))
    bus.subscribe(topics.PERCEPTION_OBJECTS, lambda m: server.broadcast(view.on_objects(m)))
    bus.subscribe(
        topics.DECISION_TRAJECTORY, lambda m: server.broadcast(view.on_trajectory(m, now_s()))
    )
    bus.subscribe(
        topics.DECISION_MISSION_STATUS,
        lambda m: server.broadcast(view.on_mission_status(m, now_s())),
    )
    for failsafe_topic in (
        topics.CONTROL_FAILSAFE,
        topics.DECISION_FAILSAFE,
        topics.SUPERVISOR_FAILSAFE,
    ):
        bus.subscribe(failsafe_topic, lambda m: server.broadcast(view.on_failsafe(m, now_s())))
    bus.subscribe(
        topics.status_topic("any"),
        lambda m: server.broadcast(view.on_service_status(m)),
        key=topics.STATUS_TEMPLATE.format(vehicle_id=config.vehicle_id, service="*"),
    )
    if context.config.is_simulation:
        bus.subscribe(
            topics.SIM_CAMERA_IMAGE, lambda m: server.broadcast(view.on_camera_image(m))
        )
    bus.serve(topics.GCS_MISSION, serve_mission)
    try:
        port = server.start(config.http_host, config.http_port)
    except OSError as error:
        context.log.error("cannot serve the page", detail=str(error))
        missions.shutdown(wait=False)
        raise SystemExit(1) from None
    host = f"[{config.http_host}]" if ":" in config.http_host else config.http_host
    url = f"http://{host}:{port}/"
    context.log.info("serving the ground station page", url=url)

    def step() -> None:
        heartbeat_publisher.put(
            GcsHeartbeat(stamp_s=context.clock.now_s(), operator=config.operator)
        )
        server.broadcast(view.expire_mode_request(now_s()))
        with remote_lock:
            counters = server.counters() | remote.counters
        context.set_status("ok", PAGE_AT + url, counters=counters)

    stop = threading.Event()
    workers = [
        threading.Thread(target=work, args=(stop,), name=name, daemon=True)
        for work, name in ((stream_sticks, "gcs-remote"), (list_vehicles, "gcs-vehicles"))
    ]
    for worker in workers:
        worker.start()
    try:
        context.rate_loop(config.heartbeat_rate_hz, step)
    finally:
        stop.set()
        for worker in workers:
            worker.join(timeout=2.0)
        server.close()
        missions.shutdown(wait=False, cancel_futures=True)


def _refusal(mission_id: str, error: RequestError) -> dict[str, Any]:
    return {"mission_id": mission_id, "accepted": False, "detail": f"{error.code}: {error.detail}"}
