"""The ground station's live view and page requests (pure: no sockets, no threads)."""

from __future__ import annotations

import pytest

from schemas.objects import PredictedPosition, TrackedObject, TrackedObjects
from schemas.planning import (
    MAX_NO_GO_AREAS,
    CommittedTrajectory,
    MissionStatus,
    PathLength,
    PlanResult,
    Segment,
    Trajectory,
    TrajectorySample,
)
from schemas.sensors import CameraImage
from schemas.status import DeclaredKeys, ServiceStatus
from schemas.vehicle import FailsafeEvent, ModeStatus, RcInput, VehicleState
from schemas.world import Box, World
from services.gcs.live import LiveView, gate_answer
from services.gcs.web import (
    AddNoGoArea,
    ChooseMode,
    ClearNoGoAreas,
    PlanGoal,
    SendMission,
    SendSticks,
    decode_request,
    is_same_origin,
)

WORLD = World(
    name="tiny",
    size_m=(10.0, 8.0, 5.0),
    resolution_m=1.0,
    obstacles=[Box(min_m=(2.0, 2.0, 0.0), max_m=(3.0, 3.0, 4.0))],
)


def state(x_m: float) -> VehicleState:
    return VehicleState(
        stamp_s=1.0,
        position_m=(x_m, 1.0, 0.0),
        velocity_m_s=(1.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="drive",
        is_airborne=False,
    )


def mode(name: str, reason: str, phase: str = "idle") -> ModeStatus:
    return ModeStatus(stamp_s=1.0, mode=name, phase=phase, reason=reason)  # type: ignore[arg-type]


def kinds(messages: list[dict[str, object]]) -> list[object]:
    return [message["kind"] for message in messages]


def test_the_trail_keeps_a_point_per_half_metre_and_its_length() -> None:
    view = LiveView(WORLD, trail_length=3, event_log_length=10)
    for x_m in (0.0, 0.1, 0.4, 0.5, 1.0, 1.2, 1.5, 2.0):
        assert kinds(view.on_state(state(x_m))) == ["state"]
    trail = view.snapshot()["data"]["trail_m"]
    assert [point[0] for point in trail] == [1.0, 1.5, 2.0]  # 0.0 and 0.5 fell off the end


def test_the_gate_answer_is_the_requested_mode_or_a_refusal() -> None:
    assert gate_answer("autonomous", mode("autonomous", "granted")) == (True, "granted")
    refused = mode("manual", "autonomous refused: no trajectory")
    assert gate_answer("autonomous", refused) == (False, "autonomous refused: no trajectory")
    assert gate_answer("autonomous", mode("manual", "rc switch")) is None
    # The same refusal as before the request: the answer to an earlier one, repeated.
    assert gate_answer("autonomous", refused, refused.reason) is None


def test_a_repeated_refusal_is_the_answer_when_nothing_new_comes() -> None:
    view = LiveView(WORLD, 10, 10)
    refusal = "autonomous refused: no trajectory"
    view.on_mode(mode("hold", refusal), now_s=0.0)
    view.request_mode("autonomous", now_s=1.0, timeout_s=3.0)
    assert "mode_answer" not in kinds(view.on_mode(mode("hold", refusal), now_s=1.1))
    (expired,) = view.expire_mode_request(now_s=4.0)
    assert expired["data"] == {"requested": "autonomous", "granted": False, "reason": refusal}


def test_a_mode_request_is_answered_once_by_the_gate_or_by_its_timeout() -> None:
    view = LiveView(WORLD, 10, 10)
    view.on_mode(mode("manual", "start"), now_s=0.0)
    view.request_mode("autonomous", now_s=1.0, timeout_s=3.0)
    assert "mode_answer" not in kinds(view.on_mode(mode("manual", "start"), now_s=1.5))
    answered = view.on_mode(mode("manual", "autonomous refused: no trajectory"), now_s=2.0)
    answer = [m for m in answered if m["kind"] == "mode_answer"]
    assert answer[0]["data"] == {
        "requested": "autonomous",
        "granted": False,
        "reason": "autonomous refused: no trajectory",
    }
    assert view.expire_mode_request(now_s=10.0) == []  # answered: nothing left to expire
    view.request_mode("hold", now_s=20.0, timeout_s=3.0)
    assert view.expire_mode_request(now_s=22.9) == []
    expired = view.expire_mode_request(now_s=23.0)
    assert expired[0]["data"]["granted"] is False
    assert "no answer" in expired[0]["data"]["reason"]


def test_changes_are_logged_and_a_late_page_gets_them_in_the_snapshot() -> None:
    view = LiveView(WORLD, 10, event_log_length=4)
    view.on_mode(mode("manual", "start"), 0.0)
    assert kinds(view.on_mode(mode("manual", "start"), 0.5)) == ["mode"]  # no change, no log
    view.on_mode(mode("autonomous", "granted", "ground"), 1.0)
    view.on_mission_status(MissionStatus(stamp_s=1.0, mission_id="m", state="driving"), 1.0)
    view.on_mission_status(MissionStatus(stamp_s=2.0, mission_id="m", state="driving"), 2.0)
    raised = FailsafeEvent(
        stamp_s=3.0,
        service="control",
        kind="battery_low",
        state="raised",
        action="return",
        detail="20 %",
        is_latched=False,
    )
    (event,) = view.on_failsafe(raised, 3.0)
    assert event["data"]["is_alarm"] is True
    assert "battery_low raised by control -> return" in event["data"]["detail"]
    sample = TrajectorySample(
        t_s=4.0, position_m=(1.0, 1.0, 0.0), velocity_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0, mode="drive"
    )
    commit = CommittedTrajectory(
        mission_id="m",
        leg_index=0,
        trajectory=Trajectory(plan_id="m.0", samples=[sample], stamp_s=4.0),
        stamp_s=4.0,
    )
    assert kinds(view.on_trajectory(commit, 4.0)) == ["trajectory", "event"]
    view.on_service_status(
        ServiceStatus(
            service="decision",
            stamp_s=1.0,
            state="ok",
            detail="idle",
            faults=[],
            counters={},
            uptime_s=3.0,
            declared=DeclaredKeys(),
        )
    )
    snapshot = view.snapshot()["data"]
    assert snapshot["world"]["name"] == "tiny"
    assert snapshot["world"]["obstacles"][0]["type"] == "box"
    assert snapshot["trajectory"]["mission_id"] == "m"
    assert snapshot["mode"]["mode"] == "autonomous"
    assert [e["source"] for e in snapshot["events"]] == ["mode", "mission", "failsafe", "decision"]
    assert snapshot["services"][0]["service"] == "decision"


def test_a_plan_is_kept_for_the_pages() -> None:
    view = LiveView(WORLD, 10, 10)
    plan = PlanResult(
        status="ok",
        segments=[
            Segment(mode="drive", points_m=[(0.0, 0.0, 0.0)], length_m=0.0, speed_limit_m_s=1.0)
        ],
        takeoff_points_m=[],
        landing_points_m=[],
        length_m=PathLength(drive_m=0.0, fly_m=0.0),
        energy_j=0.0,
        duration_s=0.0,
        expanded_nodes=1,
        planning_time_s=0.1,
    )
    assert kinds(view.on_plan(plan)) == ["plan"]
    assert view.snapshot()["data"]["plan"]["status"] == "ok"


def test_the_latest_camera_picture_goes_to_the_pages_as_base64_and_into_the_snapshot() -> None:
    view = LiveView(WORLD, 10, 10)
    assert view.snapshot()["data"]["camera_image"] is None
    for stamp_s, data in ((1.0, b"\xff\xd8old"), (1.5, b"\xff\xd8new")):
        image = CameraImage(
            stamp_s=stamp_s,
            encoding="jpeg",
            width_px=4,
            height_px=3,
            position_m=(1.0, 2.0, 0.0),
            yaw_rad=0.5,
            field_of_view_rad=1.5,
            data=data,
        )
        (message,) = view.on_camera_image(image)
    assert message["kind"] == "camera_image" and message["data"]["data"] == "/9huZXc="
    assert view.snapshot()["data"]["camera_image"]["stamp_s"] == 1.5


def test_no_go_areas_span_the_worlds_height_between_two_corners_or_are_refused() -> None:
    view = LiveView(WORLD, 10, 10)
    area = view.add_no_go_area((5.0, 1.0), (2.0, 4.0))
    assert (area.min_m, area.max_m) == ((2.0, 1.0, 0.0), (5.0, 4.0, 5.0))
    assert view.snapshot()["data"]["no_go_areas"] == [
        {"min_m": (2.0, 1.0, 0.0), "max_m": (5.0, 4.0, 5.0)}
    ]
    with pytest.raises(ValueError, match=r"max_m\[1\] = 1.0 must exceed min_m\[1\] = 1.0"):
        view.add_no_go_area((5.0, 1.0), (2.0, 1.0))
    with pytest.raises(ValueError, match="outside the world"):
        view.add_no_go_area((11.0, 1.0), (12.0, 4.0))
    for _ in range(MAX_NO_GO_AREAS - 1):
        view.add_no_go_area((1.0, 1.0), (2.0, 2.0))
    with pytest.raises(ValueError, match=f"at most {MAX_NO_GO_AREAS}"):
        view.add_no_go_area((1.0, 1.0), (2.0, 2.0))
    view.clear_no_go_areas()
    assert view.no_go_message() == {"kind": "no_go_areas", "data": []}


def test_the_latest_tracks_go_to_the_pages_and_into_the_snapshot() -> None:
    view = LiveView(WORLD, 10, 10)
    assert view.snapshot()["data"]["objects"] is None
    prediction = PredictedPosition(stamp_s=2.0, position_m=(3.0, 4.0, 0.0), radius_m=0.6)
    track = TrackedObject(
        track_id=7,
        kind="cyclist",
        position_m=(3.0, 3.0, 0.0),
        velocity_m_s=(0.0, 1.0, 0.0),
        position_sigma_m=(0.1, 0.1, 0.1),
        velocity_sigma_m_s=(0.1, 0.1, 0.1),
        radius_m=0.5,
        intent="moving_along",
        hits=3,
        age_s=1.0,
        predictions=[prediction],
    )
    (message,) = view.on_objects(TrackedObjects(stamp_s=1.0, confidence=0.9, tracks=[track]))
    assert message["kind"] == "objects" and message["data"]["tracks"][0]["track_id"] == 7
    snapshot = view.snapshot()["data"]["objects"]
    assert snapshot["tracks"][0]["predictions"][0]["position_m"] == (3.0, 4.0, 0.0)


def rc(steering: float, stamp_s: float, is_signal_ok: bool = True) -> RcInput:
    return RcInput(
        stamp_s=stamp_s,
        throttle=0.0,
        steering=steering,
        mode_switch="auto",
        is_signal_ok=is_signal_ok,
        source="ground_stream",
        sequence=int(stamp_s * 50),
    )


def test_the_gateways_rc_reaches_the_page_on_a_change_or_once_a_second() -> None:
    view = LiveView(WORLD, 10, 10)
    assert kinds(view.on_rc(rc(0.0, 1.0), now_s=1.0)) == ["rc"]
    assert view.on_rc(rc(0.0, 1.02), now_s=1.02) == []  # only its stamp and sequence moved
    assert kinds(view.on_rc(rc(1.0, 1.04), now_s=1.04)) == ["rc"]
    assert kinds(view.on_rc(rc(1.0, 1.06, is_signal_ok=False), now_s=1.06)) == ["rc"]
    assert view.on_rc(rc(1.0, 1.5, is_signal_ok=False), now_s=1.5) == []
    assert kinds(view.on_rc(rc(1.0, 2.07, is_signal_ok=False), now_s=2.07)) == ["rc"]
    assert view.snapshot()["data"]["rc"]["steering"] == 1.0


def test_the_picker_lists_the_vehicles_on_the_bus_and_the_served_one_first_of_all() -> None:
    view = LiveView(WORLD, 10, 10)
    [message] = view.on_vehicles("car1", {})
    assert message["data"] == {
        "served": "car1",
        "vehicles": [{"vehicle_id": "car1", "services": [], "is_served": True}],
    }
    alive = {"car2": {"sim"}, "car1": {"gcs", "control"}}
    [message] = view.on_vehicles("car1", alive)
    listed = [(v["vehicle_id"], v["services"], v["is_served"]) for v in message["data"]["vehicles"]]
    assert listed == [("car1", ["control", "gcs"], True), ("car2", ["sim"], False)]
    assert view.on_vehicles("car1", alive) == []  # unchanged: nothing sent
    assert view.snapshot()["data"]["vehicles"]["served"] == "car1"


def test_page_requests_decode_or_name_their_problem() -> None:
    assert decode_request('{"request": "plan", "goal_m": [1, 2, 0]}') == PlanGoal(
        goal_m=(1.0, 2.0, 0.0)
    )
    assert decode_request('{"request": "mode", "mode": "hold"}') == ChooseMode(mode="hold")
    mission = decode_request('{"request": "mission", "waypoints_m": [[1, 2, 0]]}')
    assert mission == SendMission(waypoints_m=[(1.0, 2.0, 0.0)])
    no_go = decode_request('{"request": "no_go", "corner_m": [5, 1], "opposite_m": [2, 4]}')
    assert no_go == AddNoGoArea(corner_m=(5.0, 1.0), opposite_m=(2.0, 4.0))
    assert decode_request('{"request": "clear_no_go"}') == ClearNoGoAreas()
    sticks = decode_request('{"request": "sticks", "steering": 1, "brake": 0.5, "vehicle": "car1"}')
    assert sticks == SendSticks(steering=1.0, brake=0.5, vehicle="car1")
    for bad, problem in (
        ('{"request": "sticks", "steering": 1.5}', "steering"),
        ('{"request": "sticks", "brake": -0.1}', "brake"),
        ('{"request": "sticks", "flight": "space"}', "flight"),
        ('{"request": "mode", "mode": "hold", "vehicle": "car 2"}', "vehicle"),
        ('{"request": "mode", "mode": "hold", "speed": 3}', "speed"),
        ('{"request": "no_go", "corner_m": [5, 1]}', "opposite_m"),
        ('{"request": "mode", "mode": "warp"}', "mode"),
        ('{"request": "mission", "waypoints_m": []}', "waypoints_m"),
        ('{"request": "launch"}', "launch"),
        ("not json", "JSON"),
    ):
        with pytest.raises(ValueError, match=problem):
            decode_request(bad)


def test_only_the_pages_own_origin_may_open_the_websocket() -> None:
    assert is_same_origin("http://127.0.0.1:8470", "127.0.0.1:8470")
    assert is_same_origin(None, "127.0.0.1:8470")  # not a browser (a script, a test)
    assert not is_same_origin("http://evil.example", "127.0.0.1:8470")
    assert not is_same_origin("http://127.0.0.1:9999", "127.0.0.1:8470")
