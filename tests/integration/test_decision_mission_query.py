"""``decision/mission`` with decision as a process on a real router: every refusal has its
code, and a mission runs its legs against a trajectory service played by the test; decision
commits the winner on ``decision/trajectory`` and confirms it (only it) on
``decision/committed``."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import (
    CandidateSummary,
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionReply,
    MotionIndices,
    PlanRequest,
    PlanResult,
    Progress,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from schemas.status import ServiceStatus
from schemas.vehicle import VehicleState
from tests.conftest import start_process, stop_process, wait_until

START = (20.5, 60.5, 0.0)
ACROSS = (150.5, 60.5, 0.0)


@pytest.fixture
def decision(router_endpoint: str, tmp_path: Path) -> Iterator[Bus]:
    """Decision on river.json (1 s for each trajectory verdict) and the test's own session."""
    process = start_process(
        "services.decision",
        "--config",
        "deploy/profiles/sim/decision.toml",
        # No perception here: the built-in map from the world file.
        "--set",
        "map_source='world_file'",
        "--set",
        f"bus.connect=['{router_endpoint}']",
        "--set",
        "generate_timeout_s=1.0",
        log_path=tmp_path / "decision.log",
    )
    try:
        with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test")) as bus:
            statuses: list[ServiceStatus] = []
            bus.subscribe(topics.status_topic("decision"), statuses.append)
            wait_until(lambda: statuses, 60.0, "decision's heartbeat")
            yield bus
    finally:
        assert stop_process(process) == 0, (tmp_path / "decision.log").read_text()[-2000:]


def refusal(bus: Bus, mission: Mission) -> QueryFailed:
    with pytest.raises(QueryFailed) as refused:
        bus.request(topics.DECISION_MISSION, mission, 30.0)
    return refused.value


def publish_state(bus: Bus, position_m: tuple[float, float, float]) -> threading.Event:
    """Publish the vehicle at ``position_m`` at 20 Hz until the returned event is set."""
    publisher = bus.publisher(topics.PERCEPTION_STATE)
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(0.05):
            publisher.put(
                VehicleState(
                    stamp_s=0.0,
                    position_m=position_m,
                    velocity_m_s=(0.0, 0.0, 0.0),
                    yaw_rad=0.0,
                    mode="drive",
                    is_airborne=False,
                )
            )

    threading.Thread(target=loop, daemon=True).start()
    return stop


def test_refusals_name_their_cause(decision: Bus) -> None:
    mission = Mission(mission_id="m1", waypoints_m=[ACROSS])
    assert refusal(decision, mission).code == "no_state"
    stop = publish_state(decision, START)
    try:
        wait_until(lambda: refusal(decision, mission).code != "no_state", 10.0, "the state in")
        outside = refusal(decision, Mission(mission_id="m2", waypoints_m=[(500.0, 1.0, 0.0)]))
        assert outside.code == "outside_map" and "outside the map" in outside.detail
        walled = refusal(decision, Mission(mission_id="m3", waypoints_m=[(67.0, 80.0, 0.0)]))
        assert walled.code == "in_obstacle"
        # nobody serves trajectory/generate: the first round's verdict never comes
        silent = refusal(decision, mission)
        assert silent.code == "trajectory_timeout" and "trajectory/generate" in silent.detail
    finally:
        stop.set()
    key = topics.DECISION_MISSION.key("car1")
    replies = list(decision.session.get(key, payload=b'{"mission_id": "x"}', timeout=10.0))
    assert replies[0].err is not None
    body = msgspec.json.decode(replies[0].err.payload.to_bytes())
    assert body["error"] == "bad_request" and "waypoints_m" in body["detail"]


def test_a_mission_runs_rounds_until_a_verdict_and_ends_on_arrival(decision: Bus) -> None:
    rounds: list[MotionIndices] = []

    def trajectory_service(indices: MotionIndices) -> TrajectoryResult:
        rounds.append(indices)
        feasible = indices.round >= 1  # the first round is refused: decision must re-issue
        end = indices.segments[-1].points_m[-1]
        sample = TrajectorySample(
            t_s=0.0, position_m=end, velocity_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0, mode="drive"
        )
        return TrajectoryResult(
            verdict="ok" if feasible else "none",
            trajectory=Trajectory(plan_id=indices.plan_id, samples=[sample], stamp_s=0.0)
            if feasible
            else None,
            candidates=[
                CandidateSummary(
                    planner="test",
                    verdict="feasible" if feasible else "collision",
                    reason="collision at t=1.0 s",
                )
            ],
            round=indices.round,
            planning_time_s=0.0,
        )

    decision.serve(topics.TRAJECTORY_GENERATE, trajectory_service)
    commits: list[CommittedTrajectory] = []
    decision.subscribe(topics.DECISION_TRAJECTORY, commits.append)
    statuses: list[ServiceStatus] = []
    decision.subscribe(topics.status_topic("decision"), statuses.append)
    stop = publish_state(decision, START)
    try:

        def accepted() -> MissionReply | None:
            try:
                reply: MissionReply = decision.request(
                    topics.DECISION_MISSION, Mission(mission_id="go", waypoints_m=[ACROSS]), 30.0
                )
            except QueryFailed as failure:
                assert failure.code == "no_state", failure
                return None
            return reply

        reply = wait_until(accepted, 10.0, "the mission accepted")
        assert isinstance(reply, MissionReply) and reply.accepted
        assert "2 round(s)" in reply.detail and "1 take-off(s)" in reply.detail
        assert [indices.round for indices in rounds] == [0, 1]
        assert rounds[1].clearance_m > rounds[0].clearance_m
        # Only the accepted round's winner is committed, with the mission and the leg.
        wait_until(lambda: commits, 5.0, "decision's commit")
        assert len(commits) == 1
        commit = commits[0]
        assert (commit.mission_id, commit.leg_index, commit.trajectory.plan_id) == ("go", 0, "go.0")
        assert commit.trajectory.samples[-1].position_m == rounds[1].segments[-1].points_m[-1]
        confirmed = decision.request(
            topics.DECISION_COMMITTED, CommitQuery(mission_id="go", leg_index=0), 5.0
        )
        assert confirmed == commit
        for mission_id, leg_index in (("made_up", 0), ("go", 1)):
            with pytest.raises(QueryFailed) as refused:
                decision.request(
                    topics.DECISION_COMMITTED,
                    CommitQuery(mission_id=mission_id, leg_index=leg_index),
                    5.0,
                )
            assert refused.value.code == "not_committed"
            assert refused.value.detail == (
                f"decision's commit is mission 'go' leg 0, not mission {mission_id!r} leg "
                f"{leg_index}"
            )
        progress = decision.publisher(topics.CONTROL_PROGRESS)
        wait_until(
            lambda: (
                progress.put(
                    Progress(
                        plan_id="go.0",
                        segment_index=2,
                        distance_to_go_m=0.3,
                        eta_s=0.0,
                        stamp_s=1.0,
                    )
                )
                or (statuses and statuses[-1].detail.startswith("mission done"))
            ),
            10.0,
            "the mission done on arrival",
        )
    finally:
        stop.set()


def test_the_mission_command_prints_the_refusal(
    decision: Bus, router_endpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from landair.cli import main as landair_main

    stop = publish_state(decision, START)
    try:
        arguments = ["mission", "--endpoint", router_endpoint, "--goal", "500,1,0"]
        wait_until(
            lambda: landair_main(arguments) == 1 and "outside_map" in capsys.readouterr().out,
            10.0,
            "the command to print decision's refusal",
        )
    finally:
        stop.set()
    assert landair_main(["mission"]) == 1
    assert "give at least one --goal" in capsys.readouterr().out
    assert landair_main(["mission", "--endpoint", "tcp/127.0.0.1:9", "--goal", "1,1,0"]) == 2
    assert "no router at tcp/127.0.0.1:9" in capsys.readouterr().out


HUGE_WORLD = {"name": "huge", "size_m": [2000.0, 2000.0, 150.0], "resolution_m": 1.0}
"""600 M cells: the most the world format takes, 60 times decision's default budget."""


def timed_refusal(bus: Bus, query: topics.Query, message: object) -> tuple[QueryFailed, float]:
    started = time.monotonic()
    with pytest.raises(QueryFailed) as refused:
        bus.request(query, message, 30.0)
    return refused.value, time.monotonic() - started


def test_a_600_million_cell_inline_world_is_refused_at_once(decision: Bus) -> None:
    expected = (
        "world 'huge' has 600000000 cells > budget 10000000 "
        "(size_m [2000.0, 2000.0, 150.0] / resolution_m 1.0 = 2000 x 2000 x 150 cells)"
    )
    request = PlanRequest(start_m=START, goal_m=ACROSS, world=HUGE_WORLD)
    for _ in range(3):
        refused, elapsed_s = timed_refusal(decision, topics.DECISION_PLAN, request)
        assert (refused.code, refused.detail) == ("world_too_large", expected)
        assert elapsed_s < 1.0
    mission = Mission(mission_id="huge", waypoints_m=[ACROSS], world=HUGE_WORLD)
    refused, elapsed_s = timed_refusal(decision, topics.DECISION_MISSION, mission)
    assert (refused.code, refused.detail) == ("world_too_large", expected)
    assert elapsed_s < 1.0
    # Still answering: a plan on the live map.
    result = decision.request(topics.DECISION_PLAN, PlanRequest(start_m=START, goal_m=ACROSS), 30.0)
    assert isinstance(result, PlanResult) and result.status == "ok"


def test_an_inline_world_query_does_not_delay_missions_or_plans_on_the_map(
    decision: Bus,
) -> None:
    # 10 M cells, the budget, and a goal walled in to the top: the search runs until its
    # time budget of 3 s on its own worker.
    sealed = {
        "name": "sealed",
        "size_m": [1000.0, 200.0, 50.0],
        "resolution_m": 1.0,
        "obstacles": [
            {"type": "box", "min_m": [970.0, 0.0, 0.0], "max_m": [972.0, 32.0, 50.0]},
            {"type": "box", "min_m": [970.0, 30.0, 0.0], "max_m": [1000.0, 32.0, 50.0]},
        ],
    }
    inline = PlanRequest(
        start_m=(10.5, 10.5, 0.0),
        goal_m=(990.5, 10.5, 0.0),
        world=sealed,
        parameters={"search.time_budget_s": 3.0},
    )
    answers: list[PlanResult] = []
    thread = threading.Thread(
        target=lambda: answers.append(decision.request(topics.DECISION_PLAN, inline, 60.0))
    )
    stop = publish_state(decision, START)
    try:
        walled = Mission(mission_id="walled", waypoints_m=[(67.0, 80.0, 0.0)])
        wait_until(lambda: refusal(decision, walled).code == "in_obstacle", 10.0, "state in")
        thread.start()
        slowest_s = 0.0
        answered_meanwhile = 0
        while thread.is_alive():
            started = time.monotonic()
            assert refusal(decision, walled).code == "in_obstacle"
            plan = decision.request(
                topics.DECISION_PLAN, PlanRequest(start_m=START, goal_m=ACROSS), 30.0
            )
            assert plan.status == "ok"
            slowest_s = max(slowest_s, time.monotonic() - started)
            answered_meanwhile += thread.is_alive()
        thread.join()
    finally:
        stop.set()
    assert answers and answers[0].status == "budget"
    assert answered_meanwhile >= 4
    assert slowest_s < 0.5
