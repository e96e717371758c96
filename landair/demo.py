"""``make demo``: the main job, end to end, as a user would run it.

Brings up the sim profile, shows ``landair status``, renders the shipped river world to
``out/river.png``, then brings the stack down and checks that no process is left behind.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from landair.cli import main as landair_main
from runtime.deploy import Deployment, load_stack

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out"


def step(title: str) -> None:
    """Print a step heading."""
    print(f"\n== {title}", flush=True)


def main() -> int:
    """Run the demo; exit non-zero if any step fails."""
    OUT.mkdir(exist_ok=True)
    step("deploy/up sim")
    if subprocess.run([str(ROOT / "deploy" / "up"), "sim"], cwd=ROOT, check=False).returncode:
        return 1
    try:
        step("landair status")
        status_code = landair_main(["status", "--profile", "sim"])
        step("landair world show worlds/river.json --png out/river.png")
        world_code = landair_main(
            ["world", "show", str(ROOT / "worlds" / "river.json"), "--png", str(OUT / "river.png")]
        )
    finally:
        step("deploy/down sim")
        subprocess.run([str(ROOT / "deploy" / "down"), "sim"], cwd=ROOT, check=False)
    deployment = Deployment(
        load_stack(ROOT / "deploy" / "stack.toml"), "sim", ROOT / "run" / "sim", None
    )
    left = [s for s in deployment.profile.services if deployment.running_pid(s) is not None]
    if left:
        print(f"demo: processes left behind: {left}")
        return 1
    print("\ndemo: done, no process left behind")
    return status_code or world_code


if __name__ == "__main__":
    sys.exit(main())
