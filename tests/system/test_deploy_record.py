"""A profile with ``record = true``: ``up`` starts the recorder after the supervisor, a second
``up`` leaves it alone, ``down`` stops it first, and its MCAP file then holds the run."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.vehicle import VehicleState
from tests.conftest import ROOT, free_tcp_port, wait_until


def deploy(*arguments: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "runtime.deploy", *arguments],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_a_recording_profile_records_from_up_to_down(tmp_path: Path) -> None:
    stack = tmp_path / "stack.toml"
    stack.write_text(
        (ROOT / "deploy" / "stack.toml").read_text().split("[profiles.sim]")[0]
        + '[profiles.recorded]\nmachine = "m"\nservices = ["router", "sim"]\n'
        'config_dir = "deploy/profiles/sim"\nrecord = true\n'
    )
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run_dir = tmp_path / "run"
    arguments = (
        "recorded",
        "--stack",
        str(stack),
        "--endpoint",
        endpoint,
        "--run-dir",
        str(run_dir),
    )
    up = deploy("up", *arguments)
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        written = re.search(r"recorder: pid \d+, writing (\S+\.mcap)", up.stdout)
        assert written is not None, up.stdout
        path = Path(written.group(1))
        assert path.parent == run_dir / "recordings"
        again = deploy("up", *arguments)
        assert again.returncode == 0 and "recorder: already running" in again.stdout
        truths: list[VehicleState] = []
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True) as bus:
            bus.subscribe(topics.SIM_TRUTH, truths.append)
            wait_until(lambda: len(truths) > 100, 30.0, "two seconds of the simulator's truth")
    finally:
        down = deploy("down", *arguments)
    assert down.returncode == 0, down.stdout + down.stderr
    assert not (run_dir / "recorder.pid").exists()
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {
        summary.channels[channel_id].topic: count
        for channel_id, count in summary.statistics.channel_message_counts.items()
    }
    assert counts[topics.SIM_TRUTH.key("car1")] >= 100
    assert counts[topics.status_topic("sim").key("car1")] >= 1
