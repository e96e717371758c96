"""``make demo``: the main job, end to end, as a user would run it.

Brings up the sim profile (router, simulator behind real CAN and MAVLink transports, every
service, the ground station), shows ``landair status``, prints the ground station's URL (open
it to watch), sends a mission across the river of ``worlds/river.json`` (``landair
mission``), engages autonomous mode (``landair mode autonomous``), records the planned
trajectory and the driven path from the bus until the mission is done, draws both to
``out/mission.png``, brings the stack down and checks that no process is left behind.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from landair.cli import main as landair_main
from landair.plotting import draw_top_view, plt
from landlib.world import rasterise
from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.deploy import Deployment, load_stack
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import CommittedTrajectory, Trajectory
from schemas.status import ServiceStatus
from schemas.vehicle import VehicleState
from schemas.world import World, decode_world
from services.gcs.web import page_url

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out"
WORLD = ROOT / "worlds" / "river.json"
GOAL = "150.5,60.5,0"
MISSION_TIMEOUT_S = 240.0
STATE_TIMEOUT_S = 20.0


def step(title: str) -> None:
    """Print a step heading."""
    print(f"\n== {title}", flush=True)


class Recorder:
    """What the demo sees on the bus: decision's committed trajectories and the states."""

    def __init__(self) -> None:
        self.trajectories: list[Trajectory] = []
        self.states: list[VehicleState] = []
        self.lock = threading.Lock()
        self.first_state = threading.Event()
        self.ground_station_url: str | None = None
        self.ground_station_heard = threading.Event()

    def on_commit(self, commit: CommittedTrajectory) -> None:
        with self.lock:
            self.trajectories.append(commit.trajectory)

    def on_state(self, state: VehicleState) -> None:
        with self.lock:
            self.states.append(state)
        self.first_state.set()

    def on_ground_station(self, status: ServiceStatus) -> None:
        url = page_url(status.detail)
        if url is not None:
            self.ground_station_url = url
            self.ground_station_heard.set()


def draw_mission(world: World, recorder: Recorder, path: Path) -> None:
    """Planned (the last chosen trajectory) and driven paths: top view and altitude over time."""
    grid = rasterise(world, 1.0)
    figure, (top, side) = plt.subplots(
        2, 1, figsize=(9, 9), gridspec_kw={"height_ratios": [3, 1]}, constrained_layout=True
    )
    draw_top_view(top, world, grid)
    with recorder.lock:
        planned = recorder.trajectories[-1]
        states = list(recorder.states)
    points = np.array([sample.position_m for sample in planned.samples])
    times = np.array([sample.t_s for sample in planned.samples])
    flying = np.array([sample.mode == "fly" for sample in planned.samples])
    driven = np.array([state.position_m for state in states])
    top.plot(
        points[:, 0],
        points[:, 1],
        color="tab:blue",
        linewidth=3,
        alpha=0.5,
        label="planned trajectory",
    )
    top.plot(
        points[flying, 0],
        points[flying, 1],
        ".",
        color="tab:orange",
        markersize=3,
        label="planned flight",
    )
    top.plot(driven[:, 0], driven[:, 1], color="black", linewidth=1, label="driven / flown")
    top.legend(loc="upper left")
    top.set_title(f"mission on {world.name}: planned and driven paths")
    side.plot(times, points[:, 2], color="tab:blue", linewidth=3, alpha=0.5, label="planned")
    stamps = np.array([state.stamp_s for state in states])
    side.plot(stamps - stamps[0], driven[:, 2], color="black", linewidth=1, label="driven / flown")
    side.set_xlabel("time (s)")
    side.set_ylabel("altitude (m)")
    side.legend(loc="upper right")
    figure.savefig(path, dpi=90)


def run_mission(deployment: Deployment, recorder: Recorder) -> int:
    """Send the mission, engage, wait for the end; the exit code of the mission command."""
    with Bus.open(
        BusConfig(connect=(deployment.endpoint,)),
        deployment.profile.vehicle_id,
        EventLogger("demo", "warning"),
    ) as bus:
        bus.subscribe(topics.DECISION_TRAJECTORY, recorder.on_commit)
        bus.subscribe(topics.PERCEPTION_STATE, recorder.on_state)
        bus.subscribe(topics.status_topic("gcs"), recorder.on_ground_station)
        # Declarations reach the router in order: once a state has arrived, the trajectory
        # subscription is in place too, and the mission's trajectory cannot be missed.
        if not recorder.first_state.wait(STATE_TIMEOUT_S):
            print(f"demo: no vehicle state on the bus within {STATE_TIMEOUT_S:.0f} s")
            return 1
        if recorder.ground_station_heard.wait(STATE_TIMEOUT_S):
            print(f"\nground station: open {recorder.ground_station_url} to watch the mission")
        else:
            print("demo: the ground station did not say where its page is (run/sim/gcs.log)")
        step(f"landair mission --goal {GOAL}")
        if landair_main(["mission", "--goal", GOAL, "--id", "demo"]):
            return 1
        step("landair mode autonomous")
        if landair_main(["mode", "autonomous"]):
            return 1
        step(f"landair mission --wait {MISSION_TIMEOUT_S:.0f} (decision's status until the end)")
        return landair_main(["mission", "--wait", str(MISSION_TIMEOUT_S)])


def main() -> int:
    """Run the demo; exit non-zero if any step fails."""
    OUT.mkdir(exist_ok=True)
    deployment = Deployment(
        load_stack(ROOT / "deploy" / "stack.toml"), "sim", ROOT / "run" / "sim", None
    )
    if any(deployment.running_pid(service) for service in deployment.profile.services):
        step("deploy/down sim (a sim profile is running: the demo starts from a fresh vehicle)")
        subprocess.run([str(ROOT / "deploy" / "down"), "sim"], cwd=ROOT, check=False)
    step("deploy/up sim")
    if subprocess.run([str(ROOT / "deploy" / "up"), "sim"], cwd=ROOT, check=False).returncode:
        return 1
    recorder = Recorder()
    try:
        step("landair status")
        status_code = landair_main(["status", "--profile", "sim"])
        mission_code = run_mission(deployment, recorder)
    finally:
        step("deploy/down sim")
        subprocess.run([str(ROOT / "deploy" / "down"), "sim"], cwd=ROOT, check=False)
    left = [s for s in deployment.profile.services if deployment.running_pid(s) is not None]
    if left:
        print(f"demo: processes left behind: {left}")
        return 1
    if mission_code:
        print("demo: mission failed")
        return mission_code
    if not recorder.trajectories:
        print("demo: the mission's trajectory was not seen on decision/trajectory")
        return 1
    draw_mission(decode_world(WORLD.read_bytes()), recorder, OUT / "mission.png")
    final = recorder.states[-1].position_m
    goal = np.array([float(value) for value in GOAL.split(",")])
    print(
        f"\nwrote {OUT / 'mission.png'}; the vehicle stopped "
        f"{float(np.linalg.norm(np.array(final) - goal)):.2f} m from the goal"
    )
    print("demo: done, no process left behind")
    return status_code


if __name__ == "__main__":
    sys.exit(main())
