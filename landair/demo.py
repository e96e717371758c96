"""``make demo``: the main job, end to end, as a user would run it.

Brings up the sim profile recording every topic (``deploy/up sim --record``: router,
simulator behind real CAN and MAVLink transports, every service, the ground station), shows
``landair status``, prints the ground station's URL (open it to watch), sends a mission
through the city of ``worlds/city.json`` (``deploy/up sim --overlay deploy/overlays/city``;
``landair mission``), engages autonomous mode (``landair mode autonomous``), follows it to the
end with a progress line (``landair mission --wait``), brings the stack down, checks that no
process is left behind and writes the mission report of the recording (``landair report``:
planned and driven paths, plots, a JSON summary) to ``out/report``. ``python -m landair.demo
--site river`` runs the shorter mission across the river of ``worlds/river.json`` instead
(the sim profile as it is).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landair.cli import main as landair_main
from landair.report import MissionRecord, summarise
from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.deploy import Deployment, load_stack
from runtime.logging import EventLogger
from runtime.recording import read_recording
from schemas import topics
from schemas.status import ServiceStatus
from schemas.vehicle import VehicleState
from services.gcs.web import page_url

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out"
MISSION_TIMEOUT_S = 300.0
STATE_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class Site:
    """Where the demo runs: the world, the overlay of the sim profile that puts the vehicle
    there (None: the profile's own, the river), and the mission's goal (m)."""

    world: Path
    overlay: Path | None
    goal: str


SITES = {
    # From a crossing in the south-west, 3 turns through the streets to the river's west bank,
    # over it, and 200 m east along a street (drive 363 m, fly 39 m; docs/architecture.md).
    "city": Site(
        ROOT / "worlds" / "city.json", ROOT / "deploy" / "overlays" / "city", "455.5,105.5,0"
    ),
    "river": Site(ROOT / "worlds" / "river.json", None, "150.5,60.5,0"),
}


def step(title: str) -> None:
    """Print a step heading."""
    print(f"\n== {title}", flush=True)


class Watcher:
    """What the demo waits for on the bus: the first state, the ground station's page."""

    def __init__(self) -> None:
        self.first_state = threading.Event()
        self.ground_station_url: str | None = None
        self.ground_station_heard = threading.Event()

    def on_state(self, _state: VehicleState) -> None:
        self.first_state.set()

    def on_ground_station(self, status: ServiceStatus) -> None:
        url = page_url(status.detail)
        if url is not None:
            self.ground_station_url = url
            self.ground_station_heard.set()


def run_mission(deployment: Deployment, watcher: Watcher, site: Site) -> int:
    """Send the mission, engage, wait for the end; the exit code of the mission command."""
    with Bus.open(
        BusConfig(connect=(deployment.endpoint,)),
        deployment.profile.vehicle_id,
        EventLogger("demo", "warning"),
    ) as bus:
        bus.subscribe(topics.PERCEPTION_STATE, watcher.on_state)
        bus.subscribe(topics.status_topic("gcs"), watcher.on_ground_station)
        if not watcher.first_state.wait(STATE_TIMEOUT_S):
            print(f"demo: no vehicle state on the bus within {STATE_TIMEOUT_S:.0f} s")
            return 1
        if watcher.ground_station_heard.wait(STATE_TIMEOUT_S):
            print(f"\nground station: open {watcher.ground_station_url} to watch the mission")
        else:
            print("demo: the ground station did not say where its page is (run/sim/gcs.log)")
        step(f"landair mission --goal {site.goal}")
        if landair_main(["mission", "--goal", site.goal, "--id", "demo"]):
            return 1
        step("landair mode autonomous")
        if landair_main(["mode", "autonomous"]):
            return 1
        step(f"landair mission --wait {MISSION_TIMEOUT_S:.0f} (decision's status until the end)")
        return landair_main(["mission", "--wait", str(MISSION_TIMEOUT_S)])


def main(argv: list[str] | None = None) -> int:
    """Run the demo; exit non-zero if any step fails."""
    parser = argparse.ArgumentParser(prog="python -m landair.demo", description=__doc__)
    parser.add_argument("--site", choices=sorted(SITES), default="city", help="where to run")
    site = SITES[parser.parse_args(argv).site]
    OUT.mkdir(exist_ok=True)
    deployment = Deployment(
        load_stack(ROOT / "deploy" / "stack.toml"), "sim", ROOT / "run" / "sim", None
    )
    if any(deployment.running_pid(service) for service in deployment.profile.services):
        step("deploy/down sim (a sim profile is running: the demo starts from a fresh vehicle)")
        subprocess.run([str(ROOT / "deploy" / "down"), "sim"], cwd=ROOT, check=False)
    recordings = deployment.run_dir / "recordings"
    before = set(recordings.glob("*.mcap"))
    overlay = [] if site.overlay is None else ["--overlay", str(site.overlay.relative_to(ROOT))]
    step(" ".join(["deploy/up sim --record", *overlay]))
    up = subprocess.run(
        [str(ROOT / "deploy" / "up"), "sim", "--record", *overlay], cwd=ROOT, check=False
    )
    if up.returncode:
        return 1
    watcher = Watcher()
    try:
        step("landair status")
        status_code = landair_main(["status", "--profile", "sim"])
        mission_code = run_mission(deployment, watcher, site)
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
    (recording,) = set(recordings.glob("*.mcap")) - before
    world = site.world
    step(f"landair report {recording.relative_to(ROOT)} --world {world.relative_to(ROOT)}")
    report = OUT / "report"
    if landair_main(["report", str(recording), "--world", str(world), "--out", str(report)]):
        return 1
    with recording.open("rb") as stream:
        summary = summarise(MissionRecord.of(read_recording(stream), "car1"))
    if not summary.commits:
        print("demo: the mission's trajectory was not seen on decision/trajectory")
        return 1
    goal = np.array([float(value) for value in site.goal.split(",")])
    distance = float(np.linalg.norm(np.array(summary.final_position_m) - goal))
    print(f"\nthe vehicle stopped {distance:.2f} m from the goal; the report is in {report}")
    print("demo: done, no process left behind")
    return status_code


if __name__ == "__main__":
    sys.exit(main())
