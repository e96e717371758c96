"""What decision does when things break (issue 11): control's aborts, return and land
failsafes, a restarted control, the geofence; each with its exact state, detail and commits.

The planner is the real one on small drawn grids; trajectory is played by a fake that
accepts (or refuses) every round, and control's side by its real ``MissionAuthority``.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec
import pytest

from landlib.world import Grid
from runtime.config import ConfigError, load_config
from schemas.base import Vector3
from schemas.planning import (
    CommitQuery,
    CommittedTrajectory,
    Mission,
    MissionStatus,
    MotionIndices,
    PlanRequest,
    Progress,
    TaskCommand,
    TrajectoryResult,
)
from schemas.vehicle import FailsafeEvent, ModeStatus
from schemas.world import Box, World
from services.control.authority import MissionAuthority
from services.decision.config import DecisionConfig
from services.decision.mission import MissionRunner
from services.decision.planner import Airspace, HybridPlanner, PlanError, grid_for, plan
from services.decision.service import DecisionServiceConfig, PlanHandler
from tests.unit.decision_worlds import grid_from_ascii
from tests.unit.test_decision_mission import RIVER, verdict
from tests.vehicle_support import VEHICLE

# The road along y = 0..2 is open; a no-fly block (N) closes the top two rows at x = 26..28.
FENCED = """
..........................NNN.....................
..........................NNN.....................
..................................................
..................................................
..................................................
"""


class Bench:
    """A runner with every collaborator recorded: rounds, commits and failsafe events."""

    def __init__(
        self, grid: Grid, airspace: Airspace | None = None, replan_lead_s: float = 0.0
    ) -> None:
        self.planner = HybridPlanner(grid, DecisionConfig(), VEHICLE)
        self.rounds: list[MotionIndices] = []
        self.commits: list[CommittedTrajectory] = []
        self.events: list[FailsafeEvent] = []
        self.refuse = False
        self.requests: list[PlanRequest] = []
        self.clock_s = 42.0
        self.generate_s = 0.0
        """How long (s of the runner's clock) each round of trajectory generation takes."""
        self.runner = MissionRunner(
            self.plan,
            DecisionConfig(),
            self.generate,
            self.rounds.append,
            1.0,
            lambda: self.clock_s,
            publish_commit=self.commits.append,
            airspace=airspace or Airspace(lambda world: grid, VEHICLE),
            publish_failsafe=self.events.append,
            max_abort_replans=2,
            replan_lead_s=replan_lead_s,
        )

    def plan(self, request: PlanRequest, config: DecisionConfig, forbidden: Any) -> Any:
        self.requests.append(request)
        return self.planner.plan(request, config)

    def generate(self, indices: MotionIndices) -> TrajectoryResult:
        self.clock_s += self.generate_s
        return verdict(indices, feasible=not self.refuse)

    def start(self, at_m: Vector3, *waypoints_m: Vector3) -> None:
        self.runner.on_position(at_m)
        self.runner.start(Mission(mission_id="m", waypoints_m=list(waypoints_m)))

    def task(self, action: str, reason: str) -> None:
        self.runner.on_task(TaskCommand(action=action, reason=reason, stamp_s=1.0))  # type: ignore[arg-type]

    def first_point(self) -> Vector3:
        """Where the latest round's plan starts (m)."""
        return self.rounds[-1].segments[0].points_m[0]

    def status(self) -> tuple[str, str, int, int, str]:
        status: MissionStatus = self.runner.status()
        return (status.mission_id, status.state, status.leg_index, status.leg_count,
                status.detail)


def accepted_by_control(runner: MissionRunner, commit: CommittedTrajectory) -> bool:
    """Whether a control (a fresh one: restarted) accepts ``commit`` after checking it."""
    confirmed = runner.commit_for(CommitQuery(mission_id=commit.mission_id,
                                              leg_index=commit.leg_index))
    authority = MissionAuthority()
    return authority.consider(commit, confirmed, "", authority.generation).is_accepted


def progress(plan_id: str, to_go_m: float) -> Progress:
    return Progress(plan_id=plan_id, segment_index=0, distance_to_go_m=to_go_m, eta_s=1.0,
                    stamp_s=0.0)


def test_an_abort_is_re_planned_from_where_the_vehicle_is_twice_then_the_mission_fails() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    assert bench.status() == ("m", "driving", 0, 1, "leg 1/1 (m.0)")
    bench.runner.on_position((5.5, 4.5, 0.0))
    bench.task("abort", "no progress for 3.0 s")
    assert bench.first_point() == (5.5, 4.5, 0.0)
    assert bench.status() == (
        "m", "driving", 0, 1, "leg 1/1 (m.0), re-planned after abort 1/2: no progress for 3.0 s"
    )
    assert len(bench.commits) == 2 and bench.runner.committed == bench.commits[-1]
    assert bench.commits[-1].trajectory.plan_id == "m.0"
    assert accepted_by_control(bench.runner, bench.commits[-1])
    bench.runner.on_position((6.5, 4.5, 0.0))
    bench.task("abort", "collision reported")
    assert bench.first_point() == (6.5, 4.5, 0.0) and len(bench.commits) == 3
    assert bench.status()[4] == "leg 1/1 (m.0), re-planned after abort 2/2: collision reported"
    bench.task("abort", "collision reported")
    assert bench.status() == (
        "m", "failed", 0, 1, "abort_limit: leg 1 (m.0): 3 abort(s) by control, 2 re-plan(s) "
        "allowed: collision reported",
    )
    assert bench.runner.committed is None and len(bench.commits) == 3
    bench.task("abort", "again")
    assert len(bench.rounds) == 3, "a failed mission takes no more task commands"


def test_the_abort_count_is_per_leg() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0), (45.5, 0.5, 0.0))
    bench.task("abort", "stuck")
    bench.task("abort", "stuck")
    bench.runner.on_position((45.5, 2.5, 0.0))
    bench.runner.on_progress(progress("m.0", 0.2))
    bench.task("abort", "stuck")
    assert bench.status() == (
        "m", "driving", 1, 2, "leg 2/2 (m.1), re-planned after abort 1/2: stuck"
    )


def test_an_abort_whose_re_plan_fails_fails_the_mission_and_withdraws_the_commit() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.refuse = True
    bench.task("abort", "tracking error 4.2 m > 3.0 m")
    mission_id, state, _, _, detail = bench.status()
    assert (mission_id, state) == ("m", "failed")
    assert detail.startswith(
        "no_trajectory: leg 1 (m.0): re-plan after control's abort (tracking error 4.2 m > "
        "3.0 m): no feasible trajectory after 5 rounds of motion indices (dubins: collision "
        "collision at t=3"
    )
    assert bench.runner.committed is None and len(bench.commits) == 1


def test_replan_keeps_its_meaning_no_count_and_the_commit_stays_on_failure() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    for _ in range(4):
        bench.task("replan", "deviation")
    assert bench.status() == ("m", "driving", 0, 1, "leg 1/1 (m.0)")
    assert len(bench.commits) == 5
    bench.refuse = True
    bench.task("replan", "deviation")
    assert bench.status()[1] == "failed" and bench.runner.committed == bench.commits[-1]


def test_return_plans_to_the_mission_start_and_ends_done_returned_to_start() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.runner.on_position((30.5, 2.5, 0.0))
    bench.task("return", "battery low: 24 % < 25 %")
    assert bench.status() == (
        "m", "returning", 0, 1,
        "returning to the start [1.5, 2.5, 0.0] m (m.return): battery low: 24 % < 25 %",
    )
    assert bench.first_point() == (30.5, 2.5, 0.0)
    assert bench.rounds[-1].segments[-1].points_m[-1] == (1.5, 2.5, 0.0)
    assert [segment.mode for segment in bench.rounds[-1].segments] == ["drive", "fly", "drive"]
    commit = bench.commits[-1]
    assert (commit.mission_id, commit.leg_index, commit.trajectory.plan_id) == ("m", 0, "m.return")
    assert accepted_by_control(bench.runner, commit)
    bench.runner.on_progress(progress("m.0", 0.0))
    assert bench.status()[1] == "returning", "the leg's progress is not the return's"
    bench.task("abort", "stuck")
    assert bench.status()[4] == (
        "returning to the start [1.5, 2.5, 0.0] m (m.return): battery low: 24 % < 25 %, "
        "re-planned after abort 1/2: stuck"
    )
    bench.runner.on_progress(progress("m.return", 0.3))
    assert bench.status() == ("m", "done", 0, 1, "mission m returned to start")


def test_land_plans_to_the_nearest_landing_point_and_return_does_not_override_it() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.runner.on_position((11.2, 2.5, 4.0))  # over the river: the nearest bank is west
    bench.task("land", "flight controller heartbeat lost")
    assert bench.status() == (
        "m", "landing", 0, 1,
        "landing at [9.5, 2.5, 0.0] m (m.land): flight controller heartbeat lost",
    )
    assert bench.first_point() == (11.5, 2.5, 4.0)  # the node of the vehicle's cell
    assert bench.rounds[-1].segments[-1].points_m[-1] == (9.5, 2.5, 0.0)
    assert [segment.mode for segment in bench.rounds[-1].segments] == ["fly"]
    assert bench.commits[-1].trajectory.plan_id == "m.land"
    commits = len(bench.commits)
    bench.task("return", "battery low")
    assert bench.status()[1] == "landing" and len(bench.commits) == commits
    bench.runner.on_progress(progress("m.land", 0.1))
    assert bench.status() == ("m", "done", 0, 1, "mission m landed at [9.5, 2.5, 0.0] m")


def test_the_landing_point_has_a_free_column_up_to_the_vehicle() -> None:
    river = grid_from_ascii(RIVER, layers=6, wall_layers=3)
    blocked = river.blocked.copy()
    blocked[9, :, 4] = True  # an overhang above the west bank, below the vehicle
    overhung = Grid(river.resolution_m, river.shape, blocked.copy(), river.no_fly, blocked,
                    river.drivable)
    assert Airspace(lambda world: river, VEHICLE).landing_point_m((11.2, 2.5, 5.0), None) == (
        9.5, 2.5, 0.0)
    assert Airspace(lambda world: overhung, VEHICLE).landing_point_m(
        (11.2, 2.5, 5.0), None) == (13.5, 2.5, 0.0), "the east bank, not under the overhang"
    assert Airspace(lambda world: overhung, VEHICLE).landing_point_m(
        (11.2, 2.5, 3.0), None) == (9.5, 2.5, 0.0), "below the overhang the west bank is free"


class NoGround(Airspace):
    """An airspace without a landing point."""

    def landing_point_m(self, position_m: Vector3, world: dict[str, Any] | None) -> Vector3 | None:
        return None


def test_no_landing_point_fails_the_mission_and_withdraws_the_commit() -> None:
    grid = grid_from_ascii(RIVER, layers=6, wall_layers=3)
    bench = Bench(grid, NoGround(lambda world: grid, VEHICLE))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.runner.on_position((11.2, 2.5, 4.0))
    bench.task("land", "battery critical")
    assert bench.status() == (
        "m", "failed", 0, 1,
        "no_landing_point: landing (m.land): the map has no ground to land on (battery critical)",
    )
    assert bench.runner.committed is None


def test_land_on_the_ground_is_done_at_once() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.runner.on_position((5.5, 2.5, 0.0))
    bench.task("land", "battery critical")
    assert bench.status() == (
        "m", "done", 0, 1,
        "mission m landed at [5.5, 2.5, 0.0] m: already on the ground (battery critical)",
    )
    assert bench.runner.committed is None and len(bench.commits) == 1


def mode(sender: str) -> ModeStatus:
    return ModeStatus(stamp_s=0.0, mode="hold", phase="ground", reason="", sender=sender)


def test_a_restarted_control_gets_the_leg_re_planned_and_committed_again() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    assert bench.runner.on_mode(mode("control-a")) is None, "the first sender is no restart"
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    assert bench.runner.on_mode(mode("control-a")) is None and len(bench.commits) == 1
    assert bench.runner.on_mode(mode("")) is None, "no identity: no restart"
    bench.runner.on_position((7.5, 1.5, 0.0))
    report = bench.runner.on_mode(mode("control-b"))
    assert report is not None and report.leg_id == "m.0"
    assert bench.first_point() == (7.5, 1.5, 0.0) and len(bench.commits) == 2
    assert bench.status() == (
        "m", "driving", 0, 1, "leg 1/1 (m.0), re-sent after control restarted "
        "(control-a -> control-b)",
    )
    assert accepted_by_control(bench.runner, bench.commits[-1])
    assert bench.runner.on_mode(mode("control-a")) is None, "a late message of the dead one"
    assert bench.runner.on_mode(mode("control-b")) is None and len(bench.commits) == 2
    bench.runner.on_progress(progress("m.0", 0.0))
    assert bench.status()[1] == "done"
    assert bench.runner.on_mode(mode("control-c")) is None and len(bench.commits) == 2


def test_resume_after_a_takeover_plans_the_leg_from_where_the_vehicle_is_now() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.task("resume", "nothing to resume")
    assert bench.commits == [], "no mission: nothing resumed"
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.task("terminate", "manual takeover: RC switch to manual")
    assert bench.status()[1] == "terminated" and bench.runner.committed is None
    bench.runner.on_position((5.5, 1.5, 0.0))  # where the pilot drove it
    bench.task("resume", "autonomous requested by rc")
    assert len(bench.commits) == 2 and bench.first_point() == (5.5, 1.5, 0.0)
    assert bench.status()[:4] == ("m", "driving", 0, 1)
    assert accepted_by_control(bench.runner, bench.commits[-1])
    bench.task("resume", "again")
    assert len(bench.commits) == 2, "a driving mission is not resumed twice"


def test_a_failed_re_plan_for_a_restarted_control_fails_the_mission_and_withdraws() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.runner.on_mode(mode("control-a"))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.refuse = True
    assert bench.runner.on_mode(mode("control-b")) is None
    mission_id, state, _, _, detail = bench.status()
    assert (mission_id, state) == ("m", "failed")
    assert detail.startswith(
        "no_trajectory: leg 1 (m.0): re-plan: control restarted (control-a -> control-b): no "
        "feasible trajectory after 5 rounds"
    )
    assert bench.runner.committed is None


def test_inside_no_fly_during_a_mission_raises_the_geofence_failsafe_and_returns() -> None:
    bench = Bench(grid_from_ascii(FENCED, layers=6, wall_layers=3))
    bench.start((1.5, 0.5, 0.0), (45.5, 0.5, 0.0))
    bench.runner.on_position((20.5, 0.5, 0.0))
    assert bench.events == []
    bench.runner.on_position((26.2, 4.5, 0.0))  # strayed into the fenced block
    assert [(e.service, e.kind, e.state, e.action, e.is_latched) for e in bench.events] == [
        ("decision", "geofence", "raised", "return", False)
    ]
    assert bench.events[0].detail == (
        "vehicle at [26.2, 4.5, 0.0] m is inside a no-fly volume: returning to the mission's "
        "start"
    )
    assert bench.status() == (
        "m", "returning", 0, 1, "returning to the start [1.5, 0.5, 0.0] m (m.return): "
        "geofence breached",
    )
    # No plan starts inside the fence: the return leaves it by the nearest drivable cell.
    assert bench.first_point() == (25.5, 4.5, 0.0)
    assert bench.rounds[-1].segments[-1].points_m[-1] == (1.5, 0.5, 0.0)
    bench.runner.on_position((26.4, 4.5, 0.0))
    assert len(bench.events) == 1, "raised once per breach"
    bench.runner.on_position((24.5, 4.5, 0.0))
    assert [(e.state, e.detail) for e in bench.events[1:]] == [
        ("cleared", "vehicle at [24.5, 4.5, 0.0] m left the no-fly volume")
    ]
    assert bench.status()[1] == "returning" and len(bench.commits) == 2


def test_no_fly_is_not_checked_without_a_mission() -> None:
    bench = Bench(grid_from_ascii(FENCED, layers=6, wall_layers=3))
    bench.runner.on_position((26.2, 4.5, 0.0))
    assert bench.events == [] and bench.status() == ("", "idle", 0, 0, "")


FENCE = World(
    name="fence",
    size_m=(40.0, 20.0, 10.0),
    resolution_m=1.0,
    no_fly=[Box(min_m=(18.0, 0.0, 0.0), max_m=(20.0, 20.0, 10.0))],
)
"""A no-fly wall across the whole map, ground to top."""


@pytest.mark.parametrize(("start", "goal", "code", "detail"), [
    ((19.0, 5.0, 0.0), (30.0, 5.0, 0.0), "in_no_fly",
     "start [19.0, 5.0, 0.0] m is in no-fly airspace"),
    ((5.0, 5.0, 0.0), (19.0, 5.0, 4.0), "in_no_fly",
     "goal [19.0, 5.0, 4.0] m is in no-fly airspace"),
    ((5.0, 5.0, 0.0), (30.0, 5.0, 0.0), "unreachable",
     "no hybrid path reaches the goal [30.5, 5.5, 0.0] m: no flight from the take-off points "
     "tried reaches it"),
])
def test_plans_into_or_through_no_fly_are_refused(
    start: Vector3, goal: Vector3, code: str, detail: str
) -> None:
    with pytest.raises(PlanError) as refused:
        plan(FENCE, PlanRequest(start_m=start, goal_m=goal), DecisionConfig(), VEHICLE)
    assert (refused.value.code, refused.value.detail) == (code, detail)


def test_a_plan_goes_round_a_no_fly_block_never_through_it() -> None:
    world = World(name="block", size_m=(40.0, 20.0, 10.0), resolution_m=1.0,
                  no_fly=[Box(min_m=(18.0, 0.0, 0.0), max_m=(20.0, 12.0, 10.0))])
    result = plan(world, PlanRequest(start_m=(5.0, 5.0, 0.0), goal_m=(30.0, 5.0, 0.0)),
                  DecisionConfig(), VEHICLE)
    grid = grid_for(world, DecisionConfig(), VEHICLE)
    cells = [grid.cell_of(point) for segment in result.segments for point in segment.points_m]
    assert result.status == "ok" and [s.mode for s in result.segments] == ["drive"]
    assert not any(grid.no_fly[cell] for cell in cells)
    assert max(point[1] for segment in result.segments for point in segment.points_m) >= 12.0


def test_max_abort_replans_is_a_typed_setting_of_the_service() -> None:
    assert load_config(DecisionServiceConfig, None).max_abort_replans == 2
    assert load_config(DecisionServiceConfig, None, ["max_abort_replans=0"]).max_abort_replans == 0
    with pytest.raises(ConfigError, match=r"\$\.max_abort_replans"):
        load_config(DecisionServiceConfig, None, ["max_abort_replans=-1"])
    with pytest.raises(ConfigError, match="unknown field `max_abort_replan`"):
        load_config(DecisionServiceConfig, None, ["max_abort_replan=3"])


def test_with_no_abort_re_plans_allowed_the_first_abort_fails_the_mission() -> None:
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.runner.max_abort_replans = 0
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    bench.task("abort", "stale ground state")
    assert bench.status()[1:] == (
        "failed", 0, 1, "abort_limit: leg 1 (m.0): 1 abort(s) by control, 0 re-plan(s) "
        "allowed: stale ground state",
    )


def test_the_airspace_of_an_inline_world_mission_is_rasterised_once() -> None:
    handler = PlanHandler(FENCE, DecisionConfig(), VEHICLE, 1_000_000)
    assert handler.mission_grid(None) is handler.planner.grid
    document = msgspec.to_builtins(FENCE)
    first = handler.mission_grid(document)
    assert handler.mission_grid(document) is first, "kept for the mission's loop steps"
    other = dict(document, name="other")
    assert handler.mission_grid(other) is not first
    airspace = Airspace(handler.mission_grid, VEHICLE)
    assert airspace.in_no_fly((19.0, 5.0, 3.0), other)
    assert not airspace.in_no_fly((5.0, 5.0, 3.0), other)
    assert airspace.exit_point_m((18.3, 5.2, 3.0), other) == (17.5, 5.5, 3.0)
    handler.inline_worker.shutdown()


def test_every_round_starts_at_the_vehicles_heading_and_speed() -> None:
    """A re-plan from where the vehicle is (here after a deviation, rolling north at
    1.2 m/s) tells trajectory the vehicle's heading and velocity; before the state gives a
    heading, none is claimed."""
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    assert bench.rounds[-1].start_yaw_rad is None
    bench.runner.on_position((5.5, 4.5, 0.0), 1.5708, (0.0, 1.2, 0.0))
    bench.task("replan", "deviated")
    assert bench.first_point() == (5.5, 4.5, 0.0)
    assert bench.rounds[-1].start_yaw_rad == 1.5708
    assert bench.rounds[-1].start_velocity_m_s == (0.0, 1.2, 0.0)


def test_aborts_for_faults_of_the_stack_do_not_count_against_the_plan() -> None:
    """Five stale-state aborts on one leg re-plan it five times and the mission drives on;
    the plan's own failures still count, and the third fails the mission."""
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    for number in range(5):
        bench.runner.on_position((2.5 + number, 2.5, 0.0))
        bench.runner.on_task(TaskCommand(action="abort", reason="state_invalid: 0.31 s old",
                                         stamp_s=1.0, failsafe="state_invalid"))
        assert bench.first_point() == (2.5 + number, 2.5, 0.0)
    assert bench.status() == (
        "m", "driving", 0, 1, "leg 1/1 (m.0), re-planned after abort: state_invalid: 0.31 s old"
    )
    assert len(bench.commits) == 6
    for _ in range(2):
        bench.runner.on_task(TaskCommand(action="abort", reason="no_progress: 3 s",
                                         stamp_s=1.0, failsafe="no_progress"))
    assert bench.status()[1:4] == ("driving", 0, 1)
    bench.runner.on_task(TaskCommand(action="abort", reason="tracking_error: 8.1 m",
                                     stamp_s=1.0, failsafe="tracking_error"))
    assert bench.status() == (
        "m", "failed", 0, 1, "abort_limit: leg 1 (m.0): 3 abort(s) by control, 2 re-plan(s) "
        "allowed: tracking_error: 8.1 m",
    )


def test_the_next_leg_starts_where_the_last_trajectory_ends_at_its_heading() -> None:
    """Arrived within the tolerance (0.6 m short, heading a little off), the vehicle still
    stops at the trajectory's end: the next leg is planned from there, at its final heading
    (the fake trajectory ends heading east, yaw 0), at rest."""
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3))
    bench.start((1.5, 2.5, 0.0), (20.5, 2.5, 0.0), (30.5, 2.5, 0.0))
    bench.runner.on_position((19.9, 2.5, 0.0), 0.2, (0.5, 0.1, 0.0))
    bench.runner.on_progress(progress("m.0", 0.6))
    assert bench.status()[1:4] == ("driving", 1, 2)
    assert bench.first_point() == (20.5, 2.5, 0.0)
    assert bench.rounds[-1].start_yaw_rad == 0.0
    assert bench.rounds[-1].start_velocity_m_s == (0.0, 0.0, 0.0), "it stops there"


def test_a_plan_from_a_moving_vehicle_starts_where_it_will_be_when_the_plan_arrives() -> None:
    """Replaced at 2 m/s east while turning left at 0.5 rad/s: the plan starts 0.5 s ahead,
    on the chord of that turn (1 m along the heading turned by 0.125 rad), at the heading and
    velocity turned by 0.25 rad; a standing vehicle's plan starts where it stands."""
    bench = Bench(grid_from_ascii(RIVER, layers=6, wall_layers=3), replan_lead_s=0.5)
    bench.start((1.5, 2.5, 0.0), (45.5, 2.5, 0.0))
    assert bench.first_point() == (1.5, 2.5, 0.0)
    bench.runner.on_position((4.5, 2.5, 0.0), 0.0, (2.0, 0.0, 0.0), 0.5)
    bench.task("replan", "a new mission")
    start_x, start_y, start_z = bench.requests[-1].start_m
    assert bench.first_point() == (5.5, 2.5, 0.0), "the centre of the cell it is in"
    assert start_x == pytest.approx(4.5 + math.cos(0.125))
    assert start_y == pytest.approx(2.5 + math.sin(0.125))
    assert start_z == 0.0
    indices = bench.rounds[-1]
    assert indices.start_yaw_rad == pytest.approx(0.25)
    assert indices.start_velocity_m_s == pytest.approx((2 * math.cos(0.25), 2 * math.sin(0.25), 0))
