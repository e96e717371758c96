"""The river mission with walkers crossing its drive (issue 13 item 4's acceptance over the bus):
the simulator's detector, perception's tracker, decision and trajectory on the tracks; the car
never touches a walker and the mission is done.

A re-plan that finds every candidate blocked by a walker's predicted volume brakes the car to a
stop along its commit, waits, and goes on (docs/decision.md); a young track's wide volume at the
start makes the first leg wait. Open until session 17 (then the moving car's failed re-plan
failed the mission); now in the suite, at 2x simulation speed (``WALKERS_SPEED_UP``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from schemas.objects import TrackedObjects
from tests.integration.test_control_mission import PLANNED_START, fly_mission, planned
from tests.unit.test_trajectory_moving_objects import box_to_sphere_m

ROOT = Path(__file__).resolve().parents[2]
CROSSING_X_M = 50.0
WALKER_SPEED_M_S = 0.8
WALKERS = [
    {
        "id": f"walker{number}",
        "kind": "pedestrian",
        "start_m": [CROSSING_X_M, 8.5 + 20.0 * number, 0.0],
        "velocity_m_s": [0.0, WALKER_SPEED_M_S, 0.0],
        "radius_m": 0.4,
    }
    for number in range(3)
]
"""A column of walkers 20 m apart crossing the drive (y = 60.5) at x = 50 m, northwards:
one every 25 s, at 15, 40 and 65 s of simulation time (the car comes by at about 15 s)."""


WALKERS_SPEED_UP = 2.0
"""Three more processes than the other missions (perception tracking, decision, trajectory)
on two cores: at 3x a 35 ms stall of the VCU bridge's frames was a command timeout of the
simulated VCU (its cycle counts simulation time)."""


def test_the_river_mission_keeps_clear_of_walkers_crossing_its_drive(
    router_endpoint: str, tmp_path: Path
) -> None:
    world = json.loads((ROOT / "worlds/river.json").read_text())
    world["moving_objects"] = WALKERS
    world_file = tmp_path / "river-walkers.json"
    world_file.write_text(json.dumps(world))
    tracks: list[TrackedObjects] = []

    def listen(bus, _seen) -> None:  # type: ignore[no-untyped-def]
        from schemas import topics

        bus.subscribe(topics.PERCEPTION_OBJECTS, tracks.append)

    trajectory, seen, started = fly_mission(
        router_endpoint,
        tmp_path,
        PLANNED_START[:2],
        planned,
        extra_processes=(
            (
                "services.perception",
                "--config",
                "deploy/profiles/sim/perception.toml",
                "--set",
                "source='simulation_truth'",
                "--set",
                f"world_file='{world_file}'",
            ),
            (
                "services.decision",
                "--config",
                "deploy/profiles/sim/decision.toml",
                "--set",
                f"world_file='{world_file}'",
            ),
            ("services.trajectory", "--set", f"world_file='{world_file}'"),
        ),
        meanwhile=listen,
        speed_up=WALKERS_SPEED_UP,
        simulator_arguments=("--set", f"simulator.world_path='{world_file}'"),
    )
    truths = seen.truth[started:]
    closest = math.inf
    for truth in truths:
        if truth.is_airborne:
            continue
        for walker in WALKERS:
            centre = np.add(walker["start_m"], np.multiply(walker["velocity_m_s"], truth.stamp_s))
            closest = min(closest, box_to_sphere_m(truth.position_m, truth.yaw_rad, centre) - 0.4)
    crossing = [truth.stamp_s for truth in truths if abs(truth.position_m[0] - CROSSING_X_M) < 1.0]
    before = [truth for truth in truths if crossing and truth.stamp_s < crossing[0]]
    standing_s = sum(
        later.stamp_s - earlier.stamp_s
        for earlier, later in zip(before, before[1:], strict=False)
        if math.hypot(*earlier.velocity_m_s[:2]) < 0.1
    )
    print(
        f"closest to a walker {closest:.2f} m; commits {len(seen.commits)}; stood "
        f"{standing_s:.1f} s before crossing x = {CROSSING_X_M} m at t = "
        f"{crossing[0] if crossing else None} s; "
        f"{len(tracks)} track messages, up to {max(len(m.tracks) for m in tracks)} tracks"
    )
    assert closest > 0.0
    assert seen.modes[-1].phase == "idle"
