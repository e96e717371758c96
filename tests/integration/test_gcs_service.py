"""The ground-station service on a real router: its page, its WebSocket, gcs/mission and
mode requests, with the test in the other services' roles."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from runtime.bus import Bus, QueryFailed, RequestError
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import (
    Mission,
    MissionReply,
    MissionStatus,
    NoGoArea,
    PathLength,
    PlanRequest,
    PlanResult,
    Segment,
)
from schemas.status import GcsHeartbeat, ServiceStatus
from schemas.vehicle import ModeStatus, OperatorModeCommand, VehicleState
from tests.conftest import start_process, stop_process, wait_until

TIMEOUT_S = 15.0


def gcs_url(bus: Bus) -> str:
    """The page's URL, from the gcs service's status detail."""
    statuses: list[ServiceStatus] = []
    bus.subscribe(topics.status_topic("gcs"), statuses.append)
    wait_until(lambda: statuses and "http://" in statuses[-1].detail, TIMEOUT_S, "gcs status")
    match = re.search(r"http://\S+/", statuses[-1].detail)
    assert match is not None
    return match.group(0)


@pytest.fixture
def gcs(router_endpoint: str, tmp_path: Path) -> Iterator[tuple[Bus, str, subprocess.Popen[bytes]]]:
    process = start_process(
        "services.gcs",
        "--set",
        f"bus.connect=['{router_endpoint}']",
        "--set",
        "http_port=0",
        "--set",
        "mode_answer_timeout_s=1.0",
        log_path=tmp_path / "gcs.log",
    )
    with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test")) as bus:
        try:
            yield bus, gcs_url(bus), process
        finally:
            assert stop_process(process) == 0, (tmp_path / "gcs.log").read_text()


class Page:
    """A WebSocket client in a browser's role, on a thread of its own."""

    def __init__(self, url: str, origin: str | None = None) -> None:
        self.url = url.replace("http://", "ws://") + "live"
        self.origin = origin
        self.messages: list[dict[str, Any]] = []
        self.loop = asyncio.new_event_loop()
        self.socket: aiohttp.ClientWebSocketResponse | None = None
        self.failure: BaseException | None = None
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self.loop.run_until_complete, args=(self.run(),))
        self.thread.start()
        assert self.ready.wait(TIMEOUT_S), "the page did not connect"

    async def run(self) -> None:
        headers = {"Origin": self.origin} if self.origin else {}
        async with aiohttp.ClientSession() as session:
            try:
                self.socket = await session.ws_connect(self.url, headers=headers)
            except aiohttp.WSServerHandshakeError as error:
                self.failure = error
                self.ready.set()
                return
            self.ready.set()
            async for message in self.socket:
                self.messages.append(json.loads(message.data))

    def send(self, request: dict[str, Any]) -> None:
        assert self.socket is not None
        asyncio.run_coroutine_threadsafe(self.socket.send_str(json.dumps(request)), self.loop)

    def wait_for(self, kind: str, what: str, predicate: Any = lambda data: True) -> Any:
        def found() -> Any:
            for message in list(self.messages):
                if message["kind"] == kind and predicate(message["data"]):
                    return message["data"]
            return None

        return wait_until(found, TIMEOUT_S, what)

    def close(self) -> None:
        if self.socket is not None:
            asyncio.run_coroutine_threadsafe(self.socket.close(), self.loop).result(TIMEOUT_S)
        self.thread.join(TIMEOUT_S)


def vehicle_state(x_m: float) -> VehicleState:
    return VehicleState(
        stamp_s=time.time(),
        position_m=(x_m, 20.0, 0.0),
        velocity_m_s=(2.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="drive",
        is_airborne=False,
    )


def test_the_page_and_its_script_are_served_on_loopback(gcs: tuple[Bus, str, Any]) -> None:
    _, url, _ = gcs
    assert url.startswith("http://127.0.0.1:")

    # A plain HTTP client: this thread may hold another library's event loop (Playwright's).
    with urllib.request.urlopen(url, timeout=TIMEOUT_S) as page:
        status, html = page.status, page.read().decode()
    with urllib.request.urlopen(url + "static/gcs.js", timeout=TIMEOUT_S) as script:
        script_status = script.status
    assert status == 200 and "landair ground station" in html and script_status == 200


def test_a_page_gets_the_world_then_live_state_and_liveness(gcs: tuple[Bus, str, Any]) -> None:
    bus, url, _ = gcs
    page = Page(url)
    try:
        snapshot = page.wait_for("snapshot", "the snapshot")
        assert snapshot["world"]["name"] == "river"
        assert len(snapshot["world"]["obstacles"]) == 3
        publisher = bus.publisher(topics.PERCEPTION_STATE)
        publisher.put(vehicle_state(12.5))
        state = page.wait_for("state", "the vehicle state", lambda d: d["position_m"][0] == 12.5)
        assert state["mode"] == "drive"
        page.wait_for("service", "the gcs's own heartbeat", lambda d: d["service"] == "gcs")
    finally:
        page.close()


def test_a_mode_button_sends_the_request_and_shows_the_gates_answer(
    gcs: tuple[Bus, str, Any],
) -> None:
    bus, url, _ = gcs
    requests: list[OperatorModeCommand] = []
    bus.subscribe(topics.CONTROL_MODE_REQUEST, requests.append)
    heartbeats: list[GcsHeartbeat] = []
    bus.subscribe(topics.GCS_HEARTBEAT, heartbeats.append)
    mode_publisher = bus.publisher(topics.CONTROL_MODE)
    page = Page(url)
    try:
        page.wait_for("snapshot", "the snapshot")
        page.send({"request": "mode", "mode": "autonomous"})
        wait_until(lambda: requests, TIMEOUT_S, "the mode request on the bus")
        assert requests[0].requested_mode == "autonomous" and requests[0].operator == "gcs"
        refusal = "autonomous refused: no trajectory"
        mode_publisher.put(ModeStatus(stamp_s=1.0, mode="manual", phase="idle", reason=refusal))
        answer = page.wait_for("mode_answer", "the gate's answer")
        assert answer == {"requested": "autonomous", "granted": False, "reason": refusal}
        page.send({"request": "mode", "mode": "hold"})
        expired = page.wait_for("mode_answer", "no answer", lambda d: d["requested"] == "hold")
        assert "no answer from control" in expired["reason"]
        page.send({"request": "mode", "mode": "warp"})
        error = page.wait_for("error", "the bad request's error")
        assert "warp" in error["detail"] or "mode" in error["detail"]
        wait_until(lambda: heartbeats, TIMEOUT_S, "the ground station's link heartbeat")
    finally:
        page.close()


def plan_to(request: PlanRequest) -> PlanResult:
    return PlanResult(
        status="ok",
        segments=[
            Segment(
                mode="drive",
                points_m=[request.start_m, request.goal_m],
                length_m=10.0,
                speed_limit_m_s=5.0,
            )
        ],
        takeoff_points_m=[],
        landing_points_m=[],
        length_m=PathLength(drive_m=10.0, fly_m=0.0),
        energy_j=100.0,
        duration_s=5.0,
        expanded_nodes=3,
        planning_time_s=0.01,
    )


def test_a_goal_is_planned_then_sent_as_a_mission_and_gcs_mission_forwards(
    gcs: tuple[Bus, str, Any],
) -> None:
    bus, url, _ = gcs
    missions: list[Mission] = []

    def decide(mission: Mission) -> MissionReply:
        missions.append(mission)
        if mission.waypoints_m[0][0] > 190.0:
            raise RequestError("unreachable", "the goal is in the no-fly area")
        return MissionReply(mission_id=mission.mission_id, accepted=True, detail="leg 0 committed")

    bus.serve(topics.DECISION_PLAN, plan_to)
    bus.serve(topics.DECISION_MISSION, decide)
    page = Page(url)
    try:
        page.wait_for("snapshot", "the snapshot")
        page.send({"request": "plan", "goal_m": [150.0, 60.0, 0.0]})
        assert "no vehicle state" in page.wait_for("error", "no state yet")["detail"]
        bus.publisher(topics.PERCEPTION_STATE).put(vehicle_state(10.0))
        page.wait_for("state", "the state")
        page.send({"request": "plan", "goal_m": [150.0, 60.0, 0.0]})
        plan = page.wait_for("plan", "the plan")
        assert plan["segments"][0]["points_m"] == [[10.0, 20.0, 0.0], [150.0, 60.0, 0.0]]
        page.send({"request": "mission", "waypoints_m": [[150.0, 60.0, 0.0]]})
        reply = page.wait_for("mission_reply", "the mission's reply")
        assert reply["accepted"] is True and reply["mission_id"].startswith("gcs-")
        assert missions[-1].waypoints_m == [(150.0, 60.0, 0.0)]
        # From a terminal (landair mission), through gcs/mission: decision's answer as is.
        forwarded = bus.request(
            topics.GCS_MISSION, Mission(mission_id="cli", waypoints_m=[(5.0, 5.0, 0.0)]), 10.0
        )
        assert forwarded == MissionReply(mission_id="cli", accepted=True, detail="leg 0 committed")
        with pytest.raises(QueryFailed) as refused:
            bus.request(
                topics.GCS_MISSION, Mission(mission_id="far", waypoints_m=[(195.0, 5.0, 0.0)]), 10.0
            )
        assert (refused.value.code, refused.value.detail) == (
            "unreachable",
            "the goal is in the no-fly area",
        )
        page.wait_for("event", "the refusal logged", lambda d: "far refused" in d["detail"])
    finally:
        page.close()


def test_a_no_go_area_drawn_during_a_mission_sends_it_again_around_the_area(
    gcs: tuple[Bus, str, Any],
) -> None:
    bus, url, _ = gcs
    missions: list[Mission] = []
    plans: list[PlanRequest] = []

    def decide(mission: Mission) -> MissionReply:
        missions.append(mission)
        return MissionReply(mission_id=mission.mission_id, accepted=True, detail="committed")

    def plan(request: PlanRequest) -> PlanResult:
        plans.append(request)
        return plan_to(request)

    bus.serve(topics.DECISION_PLAN, plan)
    bus.serve(topics.DECISION_MISSION, decide)
    statuses = bus.publisher(topics.DECISION_MISSION_STATUS)
    page = Page(url)
    try:
        page.wait_for("snapshot", "the snapshot")
        bus.publisher(topics.PERCEPTION_STATE).put(vehicle_state(10.0))
        page.wait_for("state", "the state")
        # Before a mission: the area is kept and the goal's plan asked again around it.
        page.send({"request": "plan", "goal_m": [150.0, 60.0, 0.0]})
        page.wait_for("plan", "the plan")
        page.send({"request": "no_go", "corner_m": [60.0, 70.0], "opposite_m": [50.0, 50.0]})
        area = NoGoArea(min_m=(50.0, 50.0, 0.0), max_m=(60.0, 70.0, 40.0))
        wait_until(lambda: plans and plans[-1].no_go_areas == [area], TIMEOUT_S, "re-planned")
        page.send({"request": "mission", "waypoints_m": [[150.0, 60.0, 0.0], [190.0, 5.0, 0.0]]})
        first = page.wait_for("mission_reply", "the mission's reply")["mission_id"]
        assert missions[-1].no_go_areas == [area]
        # Under way on its second leg: a new area sends the rest of it again, with both.
        statuses.put(
            MissionStatus(stamp_s=1.0, mission_id=first, state="driving", leg_index=1, leg_count=2)
        )
        page.wait_for("mission_status", "the mission under way")
        page.send({"request": "no_go", "corner_m": [120.0, 0.0], "opposite_m": [130.0, 30.0]})
        drawn = page.wait_for("no_go_areas", "both areas", lambda data: len(data) == 2)
        assert drawn[1] == {"min_m": [120.0, 0.0, 0.0], "max_m": [130.0, 30.0, 40.0]}
        second = page.wait_for(
            "mission_reply", "the mission sent again", lambda data: data["mission_id"] != first
        )
        assert second["accepted"] is True
        assert missions[-1].waypoints_m == [(190.0, 5.0, 0.0)]
        assert missions[-1].no_go_areas[1] == NoGoArea(
            min_m=(120.0, 0.0, 0.0), max_m=(130.0, 30.0, 40.0)
        )
        page.wait_for("event", "the re-plan logged", lambda d: "re-planning" in d["detail"])
        # Bad areas: refused, naming the problem; nothing is sent.
        count = len(missions)
        for corner, opposite, problem in (
            ([10.0, 10.0], [10.0, 30.0], r"max_m\[0\] = 10.0 must exceed min_m\[0\]"),
            ([300.0, 10.0], [310.0, 30.0], "outside the world"),
        ):
            page.send({"request": "no_go", "corner_m": corner, "opposite_m": opposite})
            page.wait_for(
                "error", problem, lambda d, p=problem: re.search(p, d["detail"]) is not None
            )
        page.send({"request": "no_go", "corner_m": [1.0], "opposite_m": [2.0, 3.0]})
        page.wait_for("error", "a malformed request", lambda d: "corner_m" in d["detail"])
        assert len(missions) == count
        statuses.put(
            MissionStatus(
                stamp_s=2.0,
                mission_id=second["mission_id"],
                state="driving",
                leg_index=0,
                leg_count=1,
            )
        )
        page.wait_for(
            "mission_status", "the new mission", lambda d: d["mission_id"] == second["mission_id"]
        )
        page.send({"request": "clear_no_go"})
        wait_until(
            lambda: {"kind": "no_go_areas", "data": []} in page.messages, TIMEOUT_S, "none left"
        )
        wait_until(lambda: missions[-1].no_go_areas == [], TIMEOUT_S, "sent again without")
    finally:
        page.close()


def test_a_websocket_from_another_origin_is_refused(gcs: tuple[Bus, str, Any]) -> None:
    _, url, _ = gcs
    page = Page(url, origin="http://evil.example")
    assert isinstance(page.failure, aiohttp.WSServerHandshakeError)
    assert page.failure.status == 403
    page.close()


def test_landair_mission_send_via_gcs_status_and_abort(
    gcs: tuple[Bus, str, Any], router_endpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from landair.cli import main as landair_main

    bus, _, _ = gcs
    endpoint = ["--endpoint", router_endpoint]
    bus.serve(
        topics.DECISION_MISSION,
        lambda m: MissionReply(mission_id=m.mission_id, accepted=True, detail="leg 0 committed"),
    )
    # Control's status says it follows the commit; control's gate grants hold.
    statuses = bus.publisher(topics.status_topic("control"))
    modes = bus.publisher(topics.CONTROL_MODE)
    missions = bus.publisher(topics.DECISION_MISSION_STATUS)
    bus.subscribe(
        topics.CONTROL_MODE_REQUEST,
        lambda r: modes.put(
            ModeStatus(
                stamp_s=2.0,
                mode=r.requested_mode,
                phase="hold",
                reason="hold requested",
                answered_operator=r.operator,
                answered_request_s=r.stamp_s,
            )
        ),
    )
    stop = threading.Event()

    def publish() -> None:
        while not stop.wait(0.1):
            statuses.put(
                ServiceStatus(
                    service="control",
                    stamp_s=1.0,
                    state="ok",
                    detail="following mission cli leg 0",
                    faults=[],
                    counters={},
                    uptime_s=1.0,
                )
            )
            missions.put(
                MissionStatus(
                    stamp_s=1.0, mission_id="cli", state="driving", leg_index=0, leg_count=1
                )
            )
            modes.put(ModeStatus(stamp_s=1.0, mode="autonomous", phase="ground", reason="engaged"))

    publisher = threading.Thread(target=publish)
    publisher.start()
    try:
        send = ["mission", "send", "--via", "gcs", "--goal", "5,5,0", "--id", "cli", *endpoint]
        assert landair_main(send) == 0
        assert "mission cli: accepted; leg 0 committed" in capsys.readouterr().out
        assert landair_main(["mission", "status", *endpoint]) == 0
        shown = capsys.readouterr().out
        assert "mission cli: driving leg 1/1" in shown
        assert "mode: autonomous (ground): engaged" in shown
        assert landair_main(["mission", "abort", *endpoint]) == 0
        assert "mode: hold (hold requested)" in capsys.readouterr().out
    finally:
        stop.set()
        publisher.join()
