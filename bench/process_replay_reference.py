"""Re-record the process replay's reference: a river mission on the live sim stack.

Brings up the sim profile on an ephemeral endpoint with a temporary run folder, recording
(``runtime.deploy up sim --record``), the car placed 25 m before the river (an overlay of the
simulator's start alone), sends decision the plan queries of ``PLANS`` (on perception's
live map, before anything sensed is added to it: version 0) and keeps its answers, sends a
mission across the river to 10 m past its east bank
(``landair mission``: drive, take off, fly, land, drive; shorter than ``make demo``'s, so
that the file stays under 2 MB), engages autonomy (``landair mode autonomous``), waits until
the mission is done (``landair mission --wait``), brings the stack down and writes the part
of the recording the replay reads (control's inputs and outputs,
``landair.process_replay.control_topics``, from a second before the operator's request to a
second after the mission is done), the outputs of control's replay on it now (the reference
the test compares with exactly), the configs control ran with and the commit (a metadata
record), and the plan queries with decision's answers and configs (another) to
``tests/data/process_replay_river.mcap``.
Run it when control's behaviour changes on purpose, and commit the file with the change
(docs/architecture.md, "Process replay"); it prints the file's size and what the replay of it
measures.

    .venv/bin/python bench/process_replay_reference.py     # also: --out FILE
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from landair.cli import main as landair_main  # noqa: E402
from landair.process_replay import (  # noqa: E402
    RecordedPlan,
    format_replay,
    replay_recording,
    write_replay_recording,
)
from runtime.bus import Bus  # noqa: E402
from runtime.config import BusConfig  # noqa: E402
from runtime.logging import EventLogger  # noqa: E402
from runtime.recording import read_recording  # noqa: E402
from schemas import topics  # noqa: E402
from schemas.planning import MissionStatus, NoGoArea, PlanRequest, PlanResult  # noqa: E402
from schemas.status import MapInfo  # noqa: E402

GOAL = "130.5,60.5,0"
"""Across the river, 10 m past its east bank: drive, take off, fly, land, drive."""
START = "[simulator]\nstart_m = [75.0, 60.0]\n"
"""The simulator's start, 25 m before the river (the profile's is 80 m)."""
MISSION_TIMEOUT_S = 180.0
RIVER_START_M = (75.0, 60.0, 0.0)
RIVER_GOAL_M = (130.5, 60.5, 0.0)
PLANS = [
    PlanRequest(start_m=RIVER_START_M, goal_m=RIVER_GOAL_M, request_id="river"),
    PlanRequest(start_m=(20.5, 20.5, 0.0), goal_m=(80.5, 100.5, 0.0), request_id="west_bank"),
    PlanRequest(
        start_m=RIVER_START_M,
        goal_m=RIVER_GOAL_M,
        no_go_areas=[NoGoArea(min_m=(95.0, 50.0, 0.0), max_m=(125.0, 70.0, 40.0))],
        request_id="no_go_area",
    ),
    PlanRequest(
        start_m=(20.5, 60.5, 0.0),
        goal_m=(185.5, 40.5, 0.0),
        parameters={"search.takeoff_threshold": 40},
        request_id="takeoff_threshold",
    ),
]
"""Decision's plan queries: the mission's crossing, a drive on the west bank, the crossing
around a no-go area over the river, and the demo's crossing with another take-off threshold."""
PLAN_TIMEOUT_S = 30.0
DECISION_CONFIG = str(Path("deploy") / "profiles" / "sim" / "decision.toml")
WORLD_FILE = "worlds/river.json"
"""The sim profile's built-in map (perception's ``world_file``)."""
MARGIN_NS = 1_000_000_000
"""What the file keeps before the operator's request (the feeds heard before the loop is
replayed) and after the mission is done (ns)."""
OUT = ROOT / "tests" / "data" / "process_replay_river.mcap"


def free_endpoint() -> str:
    """A loopback TCP endpoint on a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def deploy(action: str, endpoint: str, run_dir: Path, *extra: str) -> int:
    command = [sys.executable, "-m", "runtime.deploy", action, "sim", "--endpoint", endpoint]
    return subprocess.run(
        [*command, "--run-dir", str(run_dir), *extra], cwd=ROOT, check=False
    ).returncode


def ask_plans(endpoint: str) -> list[RecordedPlan]:
    """Decision's answers to ``PLANS`` on the live map (version 0, the built-in world)."""
    maps: list[MapInfo] = []
    config = BusConfig(connect=(endpoint,))
    with Bus.open(config, "car1", EventLogger("process-replay", "warning")) as bus:
        heard = threading.Event()
        bus.subscribe(topics.PERCEPTION_MAP, lambda info: (maps.append(info), heard.set()))
        if not heard.wait(PLAN_TIMEOUT_S):
            raise SystemExit("perception's map info not heard")
        plans = []
        for request in PLANS:
            asked_ns = time.time_ns()
            result: PlanResult = bus.request(topics.DECISION_PLAN, request, PLAN_TIMEOUT_S)
            encoded = msgspec.json.encode(request), msgspec.json.encode(result)
            plans.append(RecordedPlan(asked_ns, *encoded))
    if not maps or any(info.version != 0 or info.world_name != "river" for info in maps):
        raise SystemExit(f"the live map was not the built-in river at version 0: {maps[-1:]}")
    return plans


def record_mission(endpoint: str, run_dir: Path, overlay: Path) -> tuple[Path, list[RecordedPlan]]:
    """Run the plan queries and the mission on a recording sim stack (``overlay``: the
    simulator's start); the recording's path and the plans."""
    overlay.mkdir()
    (overlay / "sim.toml").write_text(START)
    if deploy("up", endpoint, run_dir, "--record", "--overlay", str(overlay)):
        raise SystemExit("deploy up failed")
    try:
        plans = ask_plans(endpoint)
        bus = ["--endpoint", endpoint]
        if landair_main(["mission", "--goal", GOAL, "--id", "replay", *bus]):
            raise SystemExit("the mission was refused")
        if landair_main(["mode", "autonomous", *bus]):
            raise SystemExit("autonomy was refused")
        if landair_main(["mission", "--wait", str(MISSION_TIMEOUT_S), *bus]):
            raise SystemExit("the mission did not complete")
    finally:
        deploy("down", endpoint, run_dir)
    (recording,) = (run_dir / "recordings").glob("*.mcap")
    return recording, plans


def mission_window_ns(recording: Path) -> tuple[int, int]:
    """From a second before the operator's request to a second after decision reports the
    mission done (log times, ns)."""
    request_key = topics.CONTROL_MODE_REQUEST.key("car1")
    status_key = topics.DECISION_MISSION_STATUS.key("car1")
    requested_ns = done_ns = None
    with recording.open("rb") as stream:
        for message in read_recording(stream):
            if message.key == request_key and requested_ns is None:
                requested_ns = message.log_time_ns
            elif message.key == status_key and requested_ns is not None:
                status = msgspec.json.decode(message.payload, type=MissionStatus)
                if status.state == "done":
                    done_ns = message.log_time_ns
                    break
    if requested_ns is None or done_ns is None:
        raise SystemExit("the recording holds no request and no mission done")
    return requested_ns - MARGIN_NS, done_ns + MARGIN_NS


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=OUT, help="the reference file to write")
    arguments = parser.parse_args()
    started_s = time.monotonic()
    with tempfile.TemporaryDirectory() as folder:
        recording, plans = record_mission(
            free_endpoint(), Path(folder) / "run", Path(folder) / "start"
        )
        decision = {"decision_config": json.dumps([DECISION_CONFIG]), "world_file": WORLD_FILE}
        control_configs = [str(Path("deploy") / "profiles" / "sim" / "control.toml")]
        window_ns = mission_window_ns(recording)
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        with recording.open("rb") as source, arguments.out.open("wb") as output:
            counts = write_replay_recording(
                source, output, control_configs, commit, window_ns, decision, plans
            )
    print(f"recorded in {time.monotonic() - started_s:.0f} s")
    for key in sorted(counts):
        print(f"  {key:<48} {counts[key]:>8}")
    print(f"{arguments.out}: {arguments.out.stat().st_size / 1024:.0f} KiB")
    with arguments.out.open("rb") as stream:
        print(format_replay(replay_recording(stream)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
