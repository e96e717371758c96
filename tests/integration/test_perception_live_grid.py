"""Issue 13 item 3's acceptance: a box in the simulator's world that the built-in map does not
have is in perception's published grid within 2 s of coming into sensor range, the next plan
goes around it, and a box that blocks the committed path of a mission under way makes
decision re-plan it (simulator, perception, decision, trajectory, control and the bridges as
processes on a real zenoh router)."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from landlib.live_map import LiveMap, with_sensed
from landlib.world import rasterise
from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.occupancy import GridRequest, GridUpdate, OccupancyGrid
from schemas.planning import Mission, MissionReply, PlanRequest, PlanResult, Trajectory
from schemas.sensors import VisionDetections
from schemas.world import Box, decode_world
from services.decision.config import DecisionConfig
from services.decision.planner import plan
from tests.conftest import start_simulated_service, stop_process, wait_until
from tests.integration.test_control_mission import (
    PLANNED_START,
    Record,
    control_detail,
    fly_mission,
)
from tests.vehicle_support import VEHICLE

RIVER = decode_world(Path("worlds/river.json").read_bytes())
LATENCY_LIMIT_S = 2.0


def with_box(box: Box, tmp_path: Path) -> Path:
    """The river world plus ``box``, as the simulator's world file."""
    path = tmp_path / "river_with_box.json"
    world = msgspec.structs.replace(RIVER, obstacles=[*RIVER.obstacles, box])
    path.write_bytes(msgspec.json.encode(world))
    return path


def cells_of(box: Box) -> set[tuple[int, int, int]]:
    """The cells ``box`` occupies in the river world's grid."""
    occupied = rasterise(msgspec.structs.replace(RIVER, obstacles=[box]), 0.0).occupied
    return {(int(i), int(j), int(k)) for i, j, k in np.argwhere(occupied)}


@dataclass
class GridWatch:
    """The test's own reader of the live grid, and when the camera first saw the box."""

    live: LiveMap | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    updates: list[tuple[float, GridUpdate, int]] = field(default_factory=list)
    """(arrival, monotonic s; the update; its payload size in bytes)."""
    first_seen_s: float | None = None
    box_in_grid_s: float | None = None
    cells: set[tuple[int, int, int]] = field(default_factory=set)

    def listen(self, bus: Bus) -> None:
        """Subscribe to the updates and the camera, then take the full grid."""
        bus.subscribe(topics.PERCEPTION_GRID_UPDATE, self.on_update)
        bus.subscribe(topics.SIM_VISION, self.on_vision)
        grid = wait_until(lambda: full_grid(bus), 30.0, "perception's full grid")
        assert isinstance(grid, OccupancyGrid) and grid.world.name == "river"
        with self.lock:
            self.live = LiveMap.from_message(grid)

    def on_update(self, update: GridUpdate) -> None:
        arrived = time.monotonic()
        with self.lock:
            self.updates.append((arrived, update, len(msgspec.json.encode(update))))
            if self.live is None:
                return
            self.live.apply(update)
            if self.box_in_grid_s is None and all(self.live.sensed[cell] for cell in self.cells):
                self.box_in_grid_s = arrived

    def on_vision(self, vision: VisionDetections) -> None:
        if self.first_seen_s is not None or self.live is None:
            return
        for detection in vision.detections:
            # In the heading frame: the box is the detection whose size is the box's.
            if detection.size_m[2] < 3.0 and detection.kind == "box":
                self.first_seen_s = time.monotonic()


def full_grid(bus: Bus) -> OccupancyGrid | None:
    try:
        grid: OccupancyGrid = bus.request(
            topics.PERCEPTION_GRID, GridRequest(requester="test"), 2.0
        )
    except QueryFailed:
        time.sleep(0.2)
        return None
    return grid


def passes_through(result: PlanResult, cells: set[tuple[int, int, int]]) -> bool:
    """True when a point of the plan lies in one of ``cells`` (the river grid's)."""
    grid = rasterise(RIVER, 0.0)
    return any(
        grid.cell_of(point) in cells for segment in result.segments for point in segment.points_m
    )


def test_a_box_in_view_is_in_the_grid_within_2_s_and_the_next_plan_goes_around_it(
    router_endpoint: str, tmp_path: Path
) -> None:
    # 13 m ahead of the vehicle, across its way east; not on the built-in map.
    box = Box(min_m=(33.0, 59.0, 0.0), max_m=(35.0, 62.0, 2.0))
    watch = GridWatch()
    watch.cells = cells_of(box)
    assert len(watch.cells) == 12
    start, goal = (20.5, 60.5, 0.0), (45.5, 60.5, 0.0)
    request = PlanRequest(start_m=start, goal_m=goal)
    assert passes_through(plan(RIVER, request, DecisionConfig(), VEHICLE), watch.cells), (
        "on the built-in map alone the plan runs through the box"
    )
    processes = [
        start_simulated_service(
            "services.perception", router_endpoint, tmp_path,
            "--config", "deploy/profiles/sim/perception.toml",
        ),
        start_simulated_service(
            "services.decision", router_endpoint, tmp_path,
            "--config", "deploy/profiles/sim/decision.toml",
        ),
    ]
    try:
        with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"),
                      True) as bus:
            watch.listen(bus)
            # The simulator (the vehicle and the box in its camera's view) starts now.
            processes.append(start_simulated_service(
                "services.sim", router_endpoint, tmp_path,
                "--config", "deploy/profiles/sim/sim.toml",
                "--set", f"simulator.world_path='{with_box(box, tmp_path)}'",
                "--set", f"simulator.start_m=[{start[0]}, {start[1]}]",
            ))
            wait_until(lambda: watch.box_in_grid_s is not None, 60.0, "the box in the grid")
            assert watch.first_seen_s is not None
            latency_s = watch.box_in_grid_s - watch.first_seen_s  # type: ignore[operator]
            sizes = [size for _, _, size in watch.updates]
            print(f"seen -> in the grid: {latency_s:.3f} s; {len(sizes)} updates of "
                  f"{min(sizes)}-{max(sizes)} bytes")
            assert latency_s <= LATENCY_LIMIT_S
            assert watch.live is not None
            sensed = {tuple(int(v) for v in cell) for cell in np.argwhere(watch.live.sensed)}
            near = {(i + di, j + dj, k + dk) for i, j, k in watch.cells
                    for di in (-1, 0, 1) for dj in (-1, 0, 1) for dk in (-1, 0, 1)}
            assert watch.cells <= sensed <= near, sensed - watch.cells
            # The full grid says the same, and is small: the built-in map plus packed cells.
            grid = full_grid(bus)
            assert grid is not None
            print(f"full grid: {len(msgspec.json.encode(grid))} bytes, version {grid.version}")
            assert watch.cells <= {
                tuple(int(v) for v in cell)
                for cell in np.argwhere(LiveMap.from_message(grid).sensed)
            }
            # The next plan (decision on perception's grid) goes around the box's inflation.
            blocked = with_sensed(rasterise(RIVER, VEHICLE.inflation_radius_m),
                                  watch.live.sensed, VEHICLE.inflation_radius_m).blocked
            inflated = {tuple(int(v) for v in cell) for cell in np.argwhere(
                blocked & ~rasterise(RIVER, VEHICLE.inflation_radius_m).blocked)}

            def plan_around() -> PlanResult | None:
                try:
                    result: PlanResult = bus.request(topics.DECISION_PLAN, request, 30.0)
                except QueryFailed as failure:
                    assert failure.code in ("timeout", "no_map"), failure
                    return None
                return None if passes_through(result, inflated) else result

            around = wait_until(plan_around, 30.0, "a plan around the box")
            assert isinstance(around, PlanResult) and around.status == "ok"
            assert around.segments[-1].points_m[-1] == goal
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-3000:] for path in tmp_path.glob("*.log")}
    assert all(code == 0 for code in codes), logs


GOAL = (85.5, 60.5, 0.0)
"""The end of the river mission's drive, before the river: a mission on the ground."""


def drive_mission(bus: Bus, seen: Record) -> Trajectory:
    """A mission to ``GOAL`` planned by decision; the trajectory of its first commit, once
    control follows it."""
    mission = Mission(mission_id="box", waypoints_m=[GOAL])

    def send() -> MissionReply | None:
        try:
            return bus.request(topics.DECISION_MISSION, mission, timeout_s=60.0)  # type: ignore[no-any-return]
        except QueryFailed as failure:
            assert failure.code in ("timeout", "no_state", "trajectory_timeout"), failure
            time.sleep(0.5)
            return None

    reply = wait_until(send, 60.0, "decision's answer to the mission")
    assert isinstance(reply, MissionReply) and reply.accepted, reply
    assert "0 take-off(s)" in reply.detail, reply.detail
    wait_until(lambda: seen.commits, 10.0, "decision's commit of the mission")
    wait_until(lambda: control_detail(seen).endswith("; following mission box leg 0"), 10.0,
               "control to follow decision's commit")
    return seen.commits[0].trajectory


def test_a_box_that_blocks_the_mission_under_way_is_driven_around(
    router_endpoint: str, tmp_path: Path
) -> None:
    """A mission on the ground (planned by decision on perception's grid, followed by
    control): a box on its way, 42 m ahead at the start, comes into the camera's range on
    the way; decision re-plans the leg around it, and the vehicle drives around it to the
    goal. In real time (the mission tests run at 3x): the re-plan's latency is judged as a
    car would meet it, and the 2-core machine, shared with other stacks under test, carries
    a third of the simulator's load (at 3x two of five runs ended in a stale VCU or state
    stream, the mission's failsafes, far from the box)."""
    box = Box(min_m=(62.0, 58.0, 0.0), max_m=(64.0, 63.0, 2.5))
    watch = GridWatch()
    watch.cells = cells_of(box)
    truth_when_seen: list[float] = []
    replanned_s: list[float] = []

    def meanwhile(bus: Bus, seen: Record) -> None:
        watch.listen(bus)
        wait_until(lambda: watch.box_in_grid_s is not None, 40.0, "the box in the grid")
        truth_when_seen.append(seen.truth[-1].position_m[0])
        wait_until(lambda: len(seen.commits) >= 2, 20.0, "decision's re-plan of the leg")
        replanned_s.append(time.monotonic())

    trajectory, seen, started = fly_mission(
        router_endpoint,
        tmp_path,
        PLANNED_START[:2],
        drive_mission,
        extra_processes=(
            ("services.perception", "--config", "deploy/profiles/sim/perception.toml"),
            # At 4.5 m/s (0.3 of the top speed): the box, seen 30 m ahead, is 6.7 s away; at
            # 9 m/s and 3x a re-plan on this loaded machine (0.5-1.5 s of real time, 1.5-4.5 s
            # simulated) came when the car was at the box.
            ("services.decision", "--config", "deploy/profiles/sim/decision.toml",
             "--set", "decision.motion.cruise_fraction=0.3"),
            ("services.trajectory", "--config", "deploy/profiles/sim/trajectory.toml"),
        ),
        meanwhile=meanwhile,
        speed_up=1.0,
        simulator_arguments=("--set", f"simulator.world_path='{with_box(box, tmp_path)}'"),
        is_flown=False,
    )
    assert watch.first_seen_s is not None and watch.box_in_grid_s is not None
    latency_s = watch.box_in_grid_s - watch.first_seen_s
    print(f"box seen -> in the grid: {latency_s:.3f} s (vehicle at x = {truth_when_seen[0]:.1f} m)"
          f"; in the grid -> re-planned commit: {replanned_s[0] - watch.box_in_grid_s:.3f} s")
    assert latency_s <= LATENCY_LIMIT_S
    # The first commit ran through the box; the re-plan (same leg) does not.
    first, replanned = seen.commits[0], seen.commits[-1]
    assert (replanned.mission_id, replanned.leg_index) == (first.mission_id, first.leg_index)
    grid = rasterise(RIVER, 0.0)
    assert any(grid.cell_of(s.position_m) in watch.cells for s in trajectory.samples)
    assert not any(grid.cell_of(s.position_m) in watch.cells for s in replanned.trajectory.samples)
    # Driven around: the truth never came within the vehicle's half width of the box.
    positions = np.array([state.position_m for state in seen.truth[started:]])
    low, high = np.array(box.min_m[:2]), np.array(box.max_m[:2])
    gaps = np.linalg.norm(np.maximum(np.maximum(low - positions[:, :2],
                                                positions[:, :2] - high), 0.0), axis=1)
    print(f"closest to the box: {gaps.min():.2f} m")
    assert gaps.min() >= VEHICLE.inflation_radius_m - 0.3
    final = seen.truth[-1].position_m
    assert math.dist(final[:2], GOAL[:2]) < 1.0, final
