"""Decision as a process on a real router when things break (issue 11): control's abort, a
restarted control, a takeover and its resume, the return failsafe, the geofence breach, the
abort limit and the land failsafe, as
``decision/mission_status``, ``decision/trajectory``, ``decision/committed`` and
``decision/failsafe`` show them. The test plays perception, control and trajectory."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.base import Message
from schemas.planning import (
    CandidateSummary,
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionReply,
    MissionStatus,
    MotionIndices,
    Progress,
    TaskCommand,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from schemas.status import ServiceStatus
from schemas.vehicle import FailsafeEvent, ModeStatus, VehicleState
from tests.conftest import start_process, stop_process, wait_until

START = (20.5, 60.5, 0.0)
ACROSS = (150.5, 60.5, 0.0)
EAST = (180.5, 60.5, 0.0)
IN_NO_FLY = (161.2, 95.5, 0.0)
"""Inside river.json's no-fly block (x 160..200, y 90..120), 1.7 m from its west edge."""
OVER_RIVER = (105.3, 60.5, 5.0)
"""Airborne over river.json's river (no-drive x 95..115): the east bank is 0.6 m nearer."""


class Repeater:
    """Publishes ``message`` on ``topic`` at 20 Hz until stopped; set ``message`` to change.
    ``sent`` counts the publications."""

    def __init__(self, bus: Bus, topic: topics.Topic, message: Message) -> None:
        self.message = message
        self.sent = 0
        self.stop = threading.Event()
        publisher = bus.publisher(topic)

        def loop() -> None:
            while not self.stop.wait(0.05):
                publisher.put(self.message)
                self.sent += 1

        threading.Thread(target=loop, daemon=True).start()


def state_at(position_m: tuple[float, float, float]) -> VehicleState:
    return VehicleState(stamp_s=0.0, position_m=position_m, velocity_m_s=(0.0, 0.0, 0.0),
                        yaw_rad=0.0, mode="drive", is_airborne=False)


def mode_of(sender: str) -> ModeStatus:
    return ModeStatus(stamp_s=0.0, mode="hold", phase="hold", reason="failsafe", sender=sender)


def accept(indices: MotionIndices) -> TrajectoryResult:
    """Trajectory played by the test: every round feasible, ending at the plan's end."""
    end = indices.segments[-1].points_m[-1]
    sample = TrajectorySample(t_s=0.0, position_m=end, velocity_m_s=(0.0, 0.0, 0.0),
                              yaw_rad=0.0, mode="drive")
    return TrajectoryResult(
        verdict="ok",
        trajectory=Trajectory(plan_id=indices.plan_id, samples=[sample], stamp_s=0.0),
        candidates=[CandidateSummary(planner="test", verdict="feasible")],
        round=indices.round,
        planning_time_s=0.0,
    )


@pytest.fixture
def decision(router_endpoint: str, tmp_path: Path) -> Iterator[Bus]:
    """Decision on river.json and the test's own session, trajectory served by the test."""
    process = start_process(
        "services.decision",
        "--config",
        "deploy/profiles/sim/decision.toml",
        # No perception here: the built-in map from the world file.
        "--set",
        "map_source='world_file'",
        "--set",
        f"bus.connect=['{router_endpoint}']",
        log_path=tmp_path / "decision.log",
    )
    try:
        with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test")) as bus:
            statuses: list[ServiceStatus] = []
            bus.subscribe(topics.status_topic("decision"), statuses.append)
            wait_until(lambda: statuses, 60.0, "decision's heartbeat")
            bus.serve(topics.TRAJECTORY_GENERATE, accept)
            yield bus
    finally:
        log = (tmp_path / "decision.log").read_text()
        assert stop_process(process) == 0, log[-2000:]
        assert "Traceback" not in log, log[-4000:]


def test_decision_recovers_the_mission_through_abort_restart_return_and_geofence(
    decision: Bus, tmp_path: Path
) -> None:
    bus = decision
    commits: list[CommittedTrajectory] = []
    mission_statuses: list[MissionStatus] = []
    failsafes: list[FailsafeEvent] = []
    indices: list[MotionIndices] = []
    bus.subscribe(topics.DECISION_TRAJECTORY, commits.append)
    bus.subscribe(topics.DECISION_MISSION_STATUS, mission_statuses.append)
    bus.subscribe(topics.DECISION_FAILSAFE, failsafes.append)
    bus.subscribe(topics.DECISION_MOTION_INDICES, indices.append)
    state = Repeater(bus, topics.PERCEPTION_STATE, state_at(START))
    mode = Repeater(bus, topics.CONTROL_MODE, mode_of("control-1"))
    task = bus.publisher(topics.DECISION_TASK)
    progress = bus.publisher(topics.CONTROL_PROGRESS)

    def status_is(state_name: str, detail: str, mission_id: str = "go") -> MissionStatus | None:
        for status in reversed(mission_statuses):
            if (status.mission_id, status.state, status.detail) == (
                mission_id, state_name, detail
            ):
                return status
        return None

    def start(mission: Mission) -> MissionReply:
        def accepted() -> MissionReply | None:
            try:
                reply: MissionReply = bus.request(topics.DECISION_MISSION, mission, 30.0)
            except QueryFailed as failure:
                assert failure.code == "no_state", failure
                return None
            return reply

        return wait_until(accepted, 10.0, f"mission {mission.mission_id} accepted")  # type: ignore[return-value]

    try:
        wait_until(lambda: mission_statuses and mission_statuses[-1].state == "idle", 10.0,
                   "the idle mission status")
        reply = start(Mission(mission_id="go", waypoints_m=[ACROSS]))
        assert reply.accepted
        driving = wait_until(lambda: status_is("driving", "leg 1/1 (go.0)"), 5.0, "driving")
        assert isinstance(driving, MissionStatus)
        assert (driving.leg_index, driving.leg_count) == (0, 1)
        # At 1 Hz when nothing changes.
        wait_until(lambda: mission_statuses[-1].stamp_s >= driving.stamp_s + 1.9, 5.0,
                   "two more statuses a second apart")
        repeats = [status.stamp_s for status in mission_statuses
                   if msgspec.structs.replace(status, stamp_s=driving.stamp_s) == driving]
        gaps = [later - earlier for earlier, later in zip(repeats, repeats[1:], strict=False)]
        assert len(gaps) >= 2 and all(0.99 <= gap < 1.5 for gap in gaps), gaps
        assert len(commits) == 1

        # The vehicle moves on; "replan" (unlimited) until decision plans from there, so
        # that the abort below is planned from the new position, not from a stale one.
        moved = (60.5, 50.5, 0.0)
        state.message = state_at(moved)
        replans_sent = [-1]

        def planned_from_there() -> bool:
            if indices[-1].segments[0].points_m[0] == moved:
                return True
            if len(indices) != replans_sent[0]:  # one re-plan at a time
                replans_sent[0] = len(indices)
                task.put(TaskCommand(action="replan", reason="deviation", stamp_s=1.0))
            return False

        wait_until(planned_from_there, 10.0, "a plan from the new position")
        wait_until(lambda: status_is("driving", "leg 1/1 (go.0)") and
                   commits[-1] == bus.request(topics.DECISION_COMMITTED,
                                              CommitQuery(mission_id="go", leg_index=0), 5.0),
                   5.0, "the re-plan committed")

        # Control aborts the leg (stuck): decision re-plans from where the vehicle is.
        committed = len(commits)
        rounds = len(indices)
        task.put(TaskCommand(action="abort", reason="no progress for 3.0 s", stamp_s=1.0))
        wait_until(lambda: status_is("driving", "leg 1/1 (go.0), re-planned after abort 1/2: "
                                     "no progress for 3.0 s"), 10.0, "the re-plan after abort")
        assert len(indices) == rounds + 1 and indices[-1].segments[0].points_m[0] == moved
        wait_until(lambda: len(commits) == committed + 1, 5.0, "the re-planned commit")
        confirmed = bus.request(topics.DECISION_COMMITTED,
                                CommitQuery(mission_id="go", leg_index=0), 5.0)
        assert confirmed == commits[-1]

        # Control restarted: a new sender; decision commits the leg again for it.
        mode.message = mode_of("control-2")
        wait_until(lambda: status_is(
            "driving", "leg 1/1 (go.0), re-sent after control restarted (control-1 -> "
            "control-2)"), 10.0, "the re-send")
        wait_until(lambda: len(commits) == committed + 2, 5.0, "the commit for the new control")
        assert indices[-1].segments[0].points_m[0] == moved
        assert bus.request(topics.DECISION_COMMITTED,
                           CommitQuery(mission_id="go", leg_index=0), 5.0) == commits[-1]

        # A manual takeover ends the mission; the switch back to autonomous asks decision to
        # resume it from where the pilot left the vehicle.
        task.put(TaskCommand(action="terminate", reason="manual takeover", stamp_s=1.5))
        wait_until(lambda: mission_statuses[-1].state == "terminated", 10.0, "terminated")
        piloted = (62.5, 50.5, 0.0)
        state.message = state_at(piloted)
        sent = state.sent
        wait_until(lambda: state.sent >= sent + 5, 5.0, "the piloted position sent a few times")
        task.put(TaskCommand(action="resume", reason="autonomous requested", stamp_s=1.6))
        wait_until(lambda: status_is("driving", "leg 1/1 (go.0)"), 10.0, "the mission resumed")
        wait_until(lambda: len(commits) == committed + 3, 5.0, "the resumed leg's commit")
        assert indices[-1].segments[0].points_m[0] == piloted
        assert bus.request(topics.DECISION_COMMITTED,
                           CommitQuery(mission_id="go", leg_index=0), 5.0) == commits[-1]
        committed += 1

        # Battery low: back to where the mission started.
        task.put(TaskCommand(action="return", reason="battery low: 24 %", stamp_s=2.0))
        wait_until(lambda: status_is(
            "returning", "returning to the start [20.5, 60.5, 0.0] m (go.return): battery low: "
            "24 %"), 10.0, "returning")
        wait_until(lambda: len(commits) == committed + 3, 5.0, "the return's commit")
        assert commits[-1].trajectory.plan_id == "go.return"
        assert commits[-1].trajectory.samples[-1].position_m == START
        arrived = Progress(plan_id="go.return", segment_index=0, distance_to_go_m=0.2,
                           eta_s=0.0, stamp_s=3.0)
        wait_until(lambda: progress.put(arrived) or status_is(
            "done", "mission go returned to start"), 10.0, "returned")

        # A second mission strays into the no-fly block: decision's geofence failsafe.
        start(Mission(mission_id="fence", waypoints_m=[EAST]))
        wait_until(lambda: status_is("driving", "leg 1/1 (fence.0)", "fence"), 10.0,
                   "the second mission driving")
        state.message = state_at(IN_NO_FLY)
        wait_until(lambda: failsafes, 10.0, "the geofence failsafe")
        event = failsafes[0]
        assert (event.service, event.kind, event.state, event.action, event.is_latched) == (
            "decision", "geofence", "raised", "return", False)
        assert event.detail == ("vehicle at [161.2, 95.5, 0.0] m is inside a no-fly volume: "
                                "returning to the mission's start")
        returning = ("returning to the start [62.5, 50.5, 0.0] m (fence.return): geofence "
                     "breached")
        wait_until(lambda: status_is("returning", returning, "fence"), 10.0, "returning")
        assert indices[-1].plan_id == "fence.return"
        assert indices[-1].segments[0].points_m[0] == (159.5, 95.5, 0.0), "out by the nearest"
        assert len(failsafes) == 1, "raised once"

        # Control aborts the return three times: the limit is two re-plans.
        for count in (1, 2):
            task.put(TaskCommand(action="abort", reason="stuck", stamp_s=4.0))
            expected = f"{returning}, re-planned after abort {count}/2: stuck"
            wait_until(lambda expected=expected: status_is("returning", expected, "fence"),
                       10.0, "a re-plan")
        wait_until(lambda: [c.trajectory.plan_id for c in commits].count("fence.return") == 3,
                   5.0, "the return's commit and its two re-plans")
        task.put(TaskCommand(action="abort", reason="stuck", stamp_s=5.0))
        failed = wait_until(lambda: status_is(
            "failed", "abort_limit: return (fence.return): 3 abort(s) by control, 2 "
            "re-plan(s) allowed: stuck", "fence"), 10.0, "the mission failed")
        assert isinstance(failed, MissionStatus) and failed.leg_index == 0
        with pytest.raises(QueryFailed) as withdrawn:
            bus.request(topics.DECISION_COMMITTED, CommitQuery(mission_id="fence", leg_index=0),
                        5.0)
        assert (withdrawn.value.code, withdrawn.value.detail) == (
            "not_committed", "decision has no committed trajectory")

        # A failsafe in the air: land at the nearest landing point, the east bank (the river,
        # x 95..115 m, grown by the vehicle radius: the first drivable node is at 116.5 m).
        # The mission is sent again until decision plans it from the new position.
        state.message = state_at(OVER_RIVER)

        def air_mission_from_over_river() -> bool:
            start(Mission(mission_id="air", waypoints_m=[EAST]))
            return wait_until(lambda: indices[-1].plan_id == "air.0", 5.0, "air.0") and (
                indices[-1].segments[0].points_m[0] == (105.5, 60.5, 5.0))

        wait_until(air_mission_from_over_river, 20.0, "a mission from over the river")
        task.put(TaskCommand(action="land", reason="flight controller lost", stamp_s=6.0))
        landing = "landing at [116.5, 60.5, 0.0] m (air.land): flight controller lost"
        wait_until(lambda: status_is("landing", landing, "air"), 5.0, "landing")
        assert [segment.mode for segment in indices[-1].segments] == ["fly"]
        assert indices[-1].segments[-1].points_m[-1] == (116.5, 60.5, 0.0)
        landed = Progress(plan_id="air.land", segment_index=0, distance_to_go_m=0.0,
                          eta_s=0.0, stamp_s=7.0)
        wait_until(lambda: progress.put(landed) or status_is(
            "done", "mission air landed at [116.5, 60.5, 0.0] m", "air"), 10.0, "landed")
    finally:
        state.stop.set()
        mode.stop.set()
    log = (tmp_path / "decision.log").read_text()
    assert 'control restarted sender="control-2" previous="control-1" is_replanned=true' in log
    assert 'failsafe kind="geofence" state="raised" action="return"' in log
