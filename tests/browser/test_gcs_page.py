"""The ground station's page in headless Chromium: it loads clean, draws the live vehicle, a
click plans a goal, the mode buttons show the gate's answer, and a simulated mission moves
the vehicle on the map, with the camera picture refreshing, a no-go area drawn re-planning
the route and the plots growing. Screenshots of each state go to out/gcs-*.png.

The first test has the test in the other services' roles (fast, exact answers, and the
page's message rate and bus-to-page latency measured at the mission's full state rate); the
second runs the whole sim profile (deploy/up sim) and flies the mission from the page.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.objects import PredictedPosition, TrackedObject, TrackedObjects
from schemas.planning import PathLength, PlanRequest, PlanResult, Segment
from schemas.status import ServiceStatus
from schemas.vehicle import GroundCommand, ModeStatus, OperatorModeCommand, RcInput, VehicleState
from services.gcs.web import page_url
from tests.conftest import ROOT, free_tcp_port, start_process, stop_process, wait_until

TIMEOUT_S = 20.0
GOAL_M = (150.5, 60.5)
"""The demo's goal across the river of worlds/river.json."""
STATE_RATE_HZ = topics.PERCEPTION_STATE.rate_hz


def url_of_gcs(bus: Bus) -> str:
    urls: list[str] = []

    def on_status(status: ServiceStatus) -> None:
        url = page_url(status.detail)
        if url is not None:
            urls.append(url)

    bus.subscribe(topics.status_topic("gcs"), on_status)
    wait_until(lambda: urls, TIMEOUT_S, "the ground station's URL in its status")
    return urls[-1]


class PageWatch:
    """A page and what went wrong on it (console errors, uncaught exceptions)."""

    def __init__(self, browser: Any, url: str) -> None:
        self.page = browser.new_page(viewport={"width": 1300, "height": 1000})
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda error: self.errors.append(str(error)))
        self.page.goto(url)
        self.page.wait_for_function("window.gcs && window.gcs.world !== null", timeout=10_000)

    def value(self, expression: str) -> Any:
        return self.page.evaluate(expression)

    def click_world(self, x_m: float, y_m: float) -> None:
        px, py = self.value(f"gcs.toCanvas({x_m}, {y_m})")
        self.page.locator("#map").click(position={"x": px, "y": py})

    def text(self, selector: str) -> str:
        return str(self.page.locator(selector).inner_text())

    def wait_text(self, selector: str, pattern: str, timeout_s: float = TIMEOUT_S) -> str:
        wait_until(
            lambda: re.search(pattern, self.text(selector)),
            timeout_s,
            f"{selector} to match {pattern!r} (it says {self.text(selector)!r})",
        )
        return self.text(selector)

    def vehicle_px(self) -> tuple[float, float]:
        px, py = self.value("gcs.toCanvas(gcs.state.position_m[0], gcs.state.position_m[1])")
        return float(px), float(py)


def straight_plan(request: PlanRequest) -> PlanResult:
    length_m = math.dist(request.start_m, request.goal_m)
    return PlanResult(
        status="ok",
        segments=[
            Segment(
                mode="drive",
                points_m=[request.start_m, request.goal_m],
                length_m=length_m,
                speed_limit_m_s=5.0,
            )
        ],
        takeoff_points_m=[],
        landing_points_m=[],
        length_m=PathLength(drive_m=length_m, fly_m=0.0),
        energy_j=1000.0,
        duration_s=length_m / 5.0,
        expanded_nodes=2,
        planning_time_s=0.01,
    )


def walker(elapsed_s: float) -> TrackedObjects:
    """Perception's track of a pedestrian walking north at 1.2 m/s from (60, 10), with its
    predictions 1, 2 and 3 s ahead."""
    y_m = 10.0 + 1.2 * elapsed_s
    return TrackedObjects(
        stamp_s=elapsed_s,
        confidence=0.95,
        tracks=[
            TrackedObject(
                track_id=1,
                kind="pedestrian",
                position_m=(60.0, y_m, 0.0),
                velocity_m_s=(0.0, 1.2, 0.0),
                position_sigma_m=(0.1, 0.1, 0.1),
                velocity_sigma_m_s=(0.1, 0.1, 0.1),
                radius_m=0.4,
                intent="crossing",
                hits=10,
                age_s=elapsed_s,
                predictions=[
                    PredictedPosition(
                        stamp_s=elapsed_s + ahead_s,
                        position_m=(60.0, y_m + 1.2 * ahead_s, 0.0),
                        radius_m=0.4 + 0.3 * ahead_s,
                    )
                    for ahead_s in (0.0, 1.0, 2.0, 3.0)
                ],
            )
        ],
    )


class StandIns:
    """The test as perception (states at the full rate, stamped with wall time so the page
    can tell their age), decision's plan query and control's mode gate."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.stop = threading.Event()
        self.sent = 0
        self.mode_requests: list[OperatorModeCommand] = []
        self.states = bus.publisher(topics.PERCEPTION_STATE)
        self.objects = bus.publisher(topics.PERCEPTION_OBJECTS)
        self.modes = bus.publisher(topics.CONTROL_MODE)
        bus.serve(topics.DECISION_PLAN, straight_plan)
        bus.subscribe(topics.CONTROL_MODE_REQUEST, self.decide)
        self.thread = threading.Thread(target=self.publish_states)
        self.thread.start()

    def decide(self, request: OperatorModeCommand) -> None:
        self.mode_requests.append(request)
        if request.requested_mode == "autonomous":
            status = ModeStatus(
                stamp_s=1.0, mode="hold", phase="hold", reason="autonomous refused: no trajectory"
            )
        else:
            status = ModeStatus(
                stamp_s=1.0,
                mode=request.requested_mode,
                phase="idle",
                reason=f"{request.requested_mode} requested by {request.operator}",
            )
        self.modes.put(status)

    def publish_states(self) -> None:
        started = time.monotonic()
        while not self.stop.wait(1.0 / STATE_RATE_HZ):
            elapsed_s = time.monotonic() - started
            self.states.put(
                VehicleState(
                    stamp_s=time.time(),
                    position_m=(20.0 + 2.0 * elapsed_s, 60.0 + 10.0 * math.sin(elapsed_s / 3), 0.0),
                    velocity_m_s=(2.0, 0.0, 0.0),
                    yaw_rad=0.0,
                    mode="drive",
                    is_airborne=False,
                    battery_fraction=0.9,
                )
            )
            self.sent += 1
            if self.sent % 5 == 0:
                self.objects.put(walker(elapsed_s))

    def close(self) -> None:
        self.stop.set()
        self.thread.join()


@pytest.fixture
def gcs_with_stand_ins(router_endpoint: str, tmp_path: Path) -> Iterator[tuple[str, StandIns]]:
    process = start_process(
        "services.gcs",
        "--set",
        f"bus.connect=['{router_endpoint}']",
        "--set",
        "http_port=0",
        log_path=tmp_path / "gcs.log",
    )
    with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test")) as bus:
        stand_ins = StandIns(bus)
        try:
            yield url_of_gcs(bus), stand_ins
        finally:
            stand_ins.close()
            assert stop_process(process) == 0, (tmp_path / "gcs.log").read_text()


def test_the_page_shows_the_live_vehicle_plans_a_click_and_shows_the_gates_answers(
    browser: Any, gcs_with_stand_ins: tuple[str, StandIns], screenshots: Path
) -> None:
    url, stand_ins = gcs_with_stand_ins
    watch = PageWatch(browser, url)
    # Live: the state at 50 Hz, measured over a few seconds once the page has it.
    wait_until(lambda: watch.value("gcs.received.state || 0") > 10, TIMEOUT_S, "states")
    start_px = watch.vehicle_px()
    watch.value("gcs.latencies_s = []")
    received_before, sent_before = watch.value("gcs.received.state"), stand_ins.sent
    started = time.monotonic()
    time.sleep(5.0)  # a measurement window, not a wait for a condition
    elapsed_s = time.monotonic() - started
    received = watch.value("gcs.received.state") - received_before
    sent = stand_ins.sent - sent_before
    latencies_s = np.array(watch.value("gcs.latencies_s"))
    p95_ms = 1000.0 * float(np.percentile(latencies_s, 95))
    print(
        f"page: {received / elapsed_s:.1f} states/s delivered of {sent / elapsed_s:.1f} sent, "
        f"bus-to-page latency p50 {1000 * float(np.median(latencies_s)):.1f} ms, "
        f"p95 {p95_ms:.1f} ms, max {1000 * float(latencies_s.max()):.1f} ms"
    )
    assert received >= 0.9 * sent
    assert p95_ms < 250.0  # loose: the test machine is shared; the print has the measure
    assert math.dist(start_px, watch.vehicle_px()) > 10.0, "the vehicle moved on the map"
    watch.wait_text("#services", "gcs")
    assert "ok" in watch.text("#services")
    # The walker's track and its predictions, drawn on the map.
    wait_until(lambda: watch.value("gcs.objects !== null"), TIMEOUT_S, "the tracked objects")
    track = watch.value("gcs.objects.tracks[0]")
    assert track["kind"] == "pedestrian" and len(track["predictions"]) == 4
    assert track["predictions"][-1]["position_m"][1] == pytest.approx(
        track["position_m"][1] + 3.6
    )
    watch.page.screenshot(path=str(screenshots / "gcs-live.png"))

    # A click sets the goal; decision's plan (the stand-in's straight line) is drawn.
    watch.click_world(*GOAL_M)
    watch.wait_text("#plan-summary", r"plan: \d+ m")
    goal = watch.value("gcs.goal")
    assert math.dist(goal[:2], GOAL_M) < 0.5 and goal[2] == 0.0
    last_point = watch.value("gcs.plan.segments[0].points_m.slice(-1)[0]")
    assert math.dist(last_point[:2], GOAL_M) < 0.5
    assert watch.page.locator("#send-mission").is_enabled()
    watch.page.screenshot(path=str(screenshots / "gcs-plan.png"))

    # One click per mode: the gate's refusal and its grant, as the gate worded them.
    watch.page.locator("button[data-mode=autonomous]").click()
    watch.wait_text("#gate-answer", r"autonomous: refused \(autonomous refused: no trajectory\)")
    watch.page.screenshot(path=str(screenshots / "gcs-autonomous-refused.png"))
    watch.page.locator("button[data-mode=manual]").click()
    watch.wait_text("#gate-answer", r"manual: granted \(manual requested by gcs\)")
    watch.wait_text("#mode", "manual")
    watch.page.screenshot(path=str(screenshots / "gcs-manual.png"))

    # The vehicle picker: the vehicles whose services hold liveliness tokens on the bus, the
    # served one (car1: the ground station's own token) picked; a second vehicle's token
    # (the test's) is listed too, and a request for it is refused, not sent to car1.
    stand_ins.bus.declare_token(topics.health_key("car2", "sim"))
    wait_until(
        lambda: watch.value("gcs.vehicles.map((v) => v.vehicle_id).join()") == "car1,car2",
        TIMEOUT_S,
        f"car1 and car2 in the picker (it has {watch.value('gcs.vehicles')})",
    )
    car1 = watch.value("gcs.vehicles[0]")
    assert car1["is_served"] and "gcs" in car1["services"]
    assert watch.page.locator("#vehicle-picker").input_value() == "car1"
    assert watch.text("#vehicle-note") == "view, mission and mode act on car1"
    watch.page.locator("#vehicle-picker").select_option("car2")
    requests_before = len(stand_ins.mode_requests)
    watch.page.locator("button[data-mode=hold]").click()
    watch.wait_text("#gate-answer", "car2: this ground station serves car1 only")
    assert len(stand_ins.mode_requests) == requests_before, "a request for car2 reached car1"
    watch.page.screenshot(path=str(screenshots / "gcs-vehicle-picker.png"))
    watch.page.locator("#vehicle-picker").select_option("car1")
    assert watch.errors == [], watch.errors
    watch.page.close()


def run(*command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        command, cwd=ROOT, capture_output=True, text=True, timeout=180, check=False
    )


@pytest.fixture
def sim_stack(tmp_path: Path) -> Iterator[tuple[Bus, str]]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run_dir = tmp_path / "run"
    up = run("deploy/up", "sim", "--endpoint", endpoint, "--run-dir", str(run_dir))
    assert up.returncode == 0, up.stdout + up.stderr
    try:
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test")) as bus:
            yield bus, url_of_gcs(bus)
    finally:
        run("deploy/down", "sim", "--run-dir", str(run_dir))


def watch_camera_refresh(watch: PageWatch, after_stamp_s: float | None) -> float:
    """Wait for two new camera pictures on the page (stamped after ``after_stamp_s``),
    shown in its image; the newest stamp."""
    count = watch.value("gcs.camera.count")
    wait_until(
        lambda: watch.value("gcs.camera.count") >= count + 2
        and (after_stamp_s is None or watch.value("gcs.camera.stamp_s") > after_stamp_s),
        TIMEOUT_S,
        "the camera picture refreshed",
    )
    assert watch.value("document.getElementById('camera').naturalWidth") == 320
    assert watch.value("document.getElementById('camera').src").startswith("data:image/jpeg")
    return float(watch.value("gcs.camera.stamp_s"))


def no_go_area_ahead(watch: PageWatch) -> tuple[float, float, float, float]:
    """Two opposite corners (x, y; m) of a 6 x 8 m box on the committed route's ground part
    50-65 m ahead of the vehicle: beyond where a re-plan starts (decision plans from where
    the vehicle will be when the plan is done, up to 5 s ahead at up to 9 m/s: a start
    inside the area fails), short of the river."""
    position = watch.value("gcs.state.position_m")
    route = watch.value("gcs.trajectory.trajectory.samples.map((s) => s.position_m)")
    ahead = [
        point
        for point in route
        if point[2] == 0.0 and 50.0 <= math.dist(point[:2], position[:2]) <= 65.0
    ]
    assert ahead, f"no ground route 50-65 m ahead of {position}"
    x_m, y_m = ahead[0][0], ahead[0][1]
    return x_m - 3.0, y_m - 4.0, x_m + 3.0, y_m + 4.0


def test_a_mission_planned_sent_and_engaged_from_the_page_moves_the_vehicle_on_the_map(
    browser: Any, sim_stack: tuple[Bus, str], screenshots: Path
) -> None:
    bus, url = sim_stack
    record = BusRecord(bus)
    watch = PageWatch(browser, url)
    wait_until(lambda: watch.value("gcs.state !== null"), TIMEOUT_S, "the vehicle on the page")
    watch.wait_text("#mode", "hold")
    services = {"sim", "perception", "decision", "trajectory", "control", "gcs"}
    wait_until(
        lambda: services <= set(watch.value("Object.keys(gcs.services)")),
        TIMEOUT_S,
        f"the liveness of {sorted(services)}",
    )
    watch.page.screenshot(path=str(screenshots / "gcs-sim-loaded.png"))
    first_stamp_s = watch_camera_refresh(watch, after_stamp_s=None)

    # Decision's real plan across the river: drive, take off, fly, land, drive.
    watch.click_world(*GOAL_M)
    watch.wait_text("#plan-summary", r"plan: \d+ m", timeout_s=60.0)
    assert watch.value("gcs.plan.takeoff_points_m.length") >= 1
    watch.page.screenshot(path=str(screenshots / "gcs-sim-plan.png"))
    watch.page.locator("#send-mission").click()
    watch.wait_text("#mission-reply", "accepted", timeout_s=120.0)
    wait_until(lambda: watch.value("gcs.trajectory !== null"), TIMEOUT_S, "the trajectory drawn")

    # Autonomous: control confirms the commit with decision first, so an early click may be
    # refused ("no trajectory"); the operator clicks again, as the page lets them.
    def engaged() -> bool:
        watch.page.locator("button[data-mode=autonomous]").click()
        try:
            watch.wait_text("#gate-answer", "autonomous: (granted|refused)", timeout_s=5.0)
        except AssertionError:
            return False
        return "granted" in watch.text("#gate-answer")

    try:
        wait_until(engaged, 30.0, "autonomous granted")
    except AssertionError as error:
        answer = watch.text("#gate-answer")
        raise AssertionError(f"{error}; the gate's last answer: {answer!r}") from None
    start_px = watch.vehicle_px()

    # Re-plan at once (the vehicle still near its start): a no-go area drawn across the
    # route ahead; decision re-plans the running mission around it, and the page draws the
    # area and the new route.
    area = no_go_area_ahead(watch)
    before = watch.value("gcs.trajectory.mission_id")
    watch.page.locator("#draw-no-go").click()
    watch.click_world(area[0], area[1])
    watch.click_world(area[2], area[3])
    try:
        wait_until(lambda: watch.value("gcs.noGoAreas.length") == 1, TIMEOUT_S, "the area drawn")
    except AssertionError as error:
        raise AssertionError(f"{error}; the page's events: {watch.text('#events')}") from None
    try:
        wait_until(
            lambda: watch.value("gcs.trajectory.mission_id") != before,
            90.0,
            "the mission re-planned around the no-go area",
        )
    except AssertionError as error:
        raise AssertionError(f"{error}; the page's events: {watch.text('#events')}") from None
    drawn = watch.value("gcs.noGoAreas[0]")
    route = watch.value("gcs.trajectory.trajectory.samples.map((s) => s.position_m)")
    crossing = [
        point
        for point in route
        if drawn["min_m"][0] < point[0] < drawn["max_m"][0]
        and drawn["min_m"][1] < point[1] < drawn["max_m"][1]
    ]
    assert crossing == [], f"the new route crosses the no-go area {drawn}: {crossing[:3]}"
    assert "re-planning" in watch.text("#events")
    watch.page.screenshot(path=str(screenshots / "gcs-sim-no-go.png"))

    wait_until(
        lambda: math.dist(start_px, watch.vehicle_px()) > 40.0,
        60.0,
        "the vehicle moving 40 px on the map",
    )
    assert watch.value("gcs.trail.length") > 10
    watch_camera_refresh(watch, after_stamp_s=first_stamp_s)
    watch.page.screenshot(path=str(screenshots / "gcs-sim-moving.png"))

    # The plots of the running mission grow with the live states (2 points per second).
    plotted = watch.value("gcs.plots.t_s.length")
    wait_until(
        lambda: watch.value("gcs.plots.t_s.length") >= plotted + 4, TIMEOUT_S, "the plots growing"
    )
    plots = watch.value("gcs.plots")
    assert {len(series) for series in plots.values()} == {len(plots["t_s"])}
    assert max(plots["speed_m_s"]) > 0.5 and min(plots["battery_percent"]) > 0.0
    assert all(error is not None and error < 10.0 for error in plots["tracking_error_m"][-4:])
    assert plots["t_s"] == sorted(plots["t_s"])
    watch.page.screenshot(path=str(screenshots / "gcs-sim-plots.png"))

    # Hold: one click, granted, and the vehicle stops.
    watch.page.locator("button[data-mode=hold]").click()
    watch.wait_text("#gate-answer", r"hold: granted \(hold requested by gcs\)")
    wait_until(
        lambda: math.hypot(*watch.value("gcs.state.velocity_m_s")) < 0.3,
        30.0,
        "the vehicle stopped",
    )
    watch.page.screenshot(path=str(screenshots / "gcs-sim-hold.png"))
    events = watch.text("#events")
    assert "accepted" in events and "asked for hold" in events
    drive_from_the_page(watch, record, screenshots)


REMOTE_SAMPLES = int(os.environ.get("GCS_REMOTE_SAMPLES", "20"))
"""Key presses timed from the page to the bus (docs/gcs.md has a run of 60)."""


class BusRecord:
    """What the test hears of the remote's path: the gateway's ``RcInput``, control's
    ground commands and modes, each with its arrival (wall clock s, as the page's key
    stamps)."""

    def __init__(self, bus: Bus) -> None:
        self.rc: list[tuple[float, RcInput]] = []
        self.commands: list[GroundCommand] = []
        self.modes: list[ModeStatus] = []
        self.gateway_status: list[ServiceStatus] = []
        bus.subscribe(topics.RC_INPUT, lambda m: self.rc.append((time.time(), m)))
        bus.subscribe(topics.status_topic("rc_gateway"), self.gateway_status.append)
        bus.subscribe(topics.CONTROL_GROUND_COMMAND, self.commands.append)
        bus.subscribe(topics.CONTROL_MODE, self.modes.append)

    def rc_after(self, index: int, predicate: Any, what: str) -> tuple[int, float, RcInput]:
        """The first ``RcInput`` from ``index`` on that ``predicate`` accepts: its index,
        arrival and the message."""
        found: list[tuple[int, float, RcInput]] = []

        def look() -> bool:
            for position in range(index, len(self.rc)):
                arrived_s, message = self.rc[position]
                if predicate(message):
                    found.append((position, arrived_s, message))
                    return True
            return False

        wait_until(look, TIMEOUT_S, what)
        return found[0]


def is_page(throttle: float, steering: float) -> Any:
    """Accepts a live ``RcInput`` from the ground stream with these sticks."""

    def accepts(message: RcInput) -> bool:
        sticks = (message.throttle, message.steering)
        return message.is_signal_ok and message.source == "ground_stream" and sticks == (
            throttle,
            steering,
        )

    return accepts


def drive_from_the_page(watch: PageWatch, record: BusRecord, screenshots: Path) -> None:
    """Manual from the page on the whole sim profile: keys held drive the car through the
    gateway's ground stream (beside the simulated radio), released they centre; hold hands
    the stream back to the radio without a loss; the page closed in manual is RC loss."""
    watch.page.locator("button[data-mode=manual]").click()
    watch.wait_text("#gate-answer", r"manual: granted")
    index = len(record.rc)
    watch.page.keyboard.down("w")
    watch.page.keyboard.down("d")
    index, _, _ = record.rc_after(index, is_page(1.0, 1.0), "the page's sticks in RcInput")
    wait_until(
        lambda: any(
            c.source == "manual"
            and c.target_speed_m_s == pytest.approx(5.0)
            and c.steering_angle_rad < -0.3
            for c in record.commands[-20:]
        ),
        TIMEOUT_S,
        "a manual ground command of full throttle, steering right",
    )
    wait_until(
        lambda: math.hypot(*watch.value("gcs.state.velocity_m_s")) > 0.5,
        TIMEOUT_S,
        "the car moving on the page's keys",
    )
    watch.wait_text("#rc-input", "RC ok, from ground_stream: throttle 1.00")
    watch.page.screenshot(path=str(screenshots / "gcs-sim-manual-keys.png"), full_page=True)
    watch.page.keyboard.up("w")
    watch.page.keyboard.up("d")
    index, _, _ = record.rc_after(index, is_page(0.0, 0.0), "the sticks centred on release")
    wait_until(
        lambda: math.hypot(*watch.value("gcs.state.velocity_m_s")) < 0.3,
        TIMEOUT_S,
        "the car stopped",
    )

    # Key press on the page (its wall-clock stamp) -> the RcInput that carries it at the
    # test's subscriber.
    latencies_s = []
    for _ in range(REMOTE_SAMPLES):
        watch.page.keyboard.down("d")
        index, arrived_s, _ = record.rc_after(index, is_page(0.0, 1.0), "the key's steering")
        latencies_s.append(arrived_s - watch.value("gcs.remote.keyDownWall_ms") / 1000.0)
        watch.page.keyboard.up("d")
        index, _, _ = record.rc_after(index, is_page(0.0, 0.0), "the key released")
    latencies_ms = 1000.0 * np.array(latencies_s)
    print(
        f"key press on the page -> RcInput on the bus, {len(latencies_ms)} presses: "
        f"p50 {np.median(latencies_ms):.1f} ms, p95 {np.percentile(latencies_ms, 95):.1f} ms, "
        f"max {latencies_ms.max():.1f} ms"
    )
    assert np.percentile(latencies_ms, 95) < 250.0  # loose: a shared machine

    # Hold: the stream is handed back, the radio is the RC again, never a loss between.
    watch.page.locator("button[data-mode=hold]").click()
    watch.wait_text("#gate-answer", r"hold: granted")
    position, _, _ = record.rc_after(
        index, lambda m: m.source == "sbus" and m.is_signal_ok, "the radio's RcInput again"
    )
    losses = [(m.source, m.loss_reason) for _, m in record.rc[index:position] if not m.is_signal_ok]
    counters = record.gateway_status[-1].counters if record.gateway_status else {}
    assert losses == [], f"losses on the hand-back: {losses[:3]}; the gateway's {counters}"
    assert watch.errors == [], watch.errors

    # Manual again, a key held, and the page closed: the stream stops, RC loss, hold latched.
    watch.page.locator("button[data-mode=manual]").click()
    watch.wait_text("#gate-answer", r"manual: granted")
    watch.page.keyboard.down("d")
    index, closed_s, _ = record.rc_after(position, is_page(0.0, 1.0), "the page driving again")
    watch.page.close()
    index, lost_s, lost = record.rc_after(
        index, lambda m: not m.is_signal_ok, "RC loss after the page closed"
    )
    assert (lost.source, lost.loss_reason) == ("ground_stream", "no valid frame for 0.5 s")
    modes = len(record.modes)
    wait_until(
        lambda: any(m.mode == "hold" and m.is_failsafe_latched for m in record.modes[modes:]),
        TIMEOUT_S,
        "control's hold, latched, on the loss",
    )
    record.rc_after(index, lambda m: m.source == "sbus" and m.is_signal_ok, "the radio back")
    print(f"page closed -> RC loss published {lost_s - closed_s:.2f} s after its last sticks")
