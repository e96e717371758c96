"""Issue 13 item 5: the ``vehicle`` profile, as on the car, against the simulator started
separately (``deploy/up simulator``: its own router, nothing shared but the vehicle's
interfaces: CAN on slcan, MAVLink on UDP, SBUS on a pty). ``landair sil`` writes the overlay
that points the bridges and the RC gateway at them. Perception fuses the flight controller's
own sensors (relayed by the FCS bridge) and the VCU's wheels; the river mission is flown on
that estimate; the simulator's truth (on its own bus) judges."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np

from landair.cli import main as landair_main
from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.vehicle import ModeStatus, VehicleState
from tests.conftest import ROOT, free_tcp_port, wait_until

GOAL = (150.5, 60.5, 0.0)
FUSED_SENSORS = {"imu", "gps", "magnetometer", "barometer", "wheels", "flight_controller"}


def deploy(*arguments: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["deploy/" + arguments[0], *arguments[1:]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120.0,
        check=False,
    )


def test_the_vehicle_profile_flies_the_river_mission_against_a_separate_simulator(
    tmp_path: Path,
) -> None:
    simulator_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    vehicle_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    simulator = ("simulator", "--endpoint", simulator_endpoint, "--run-dir", str(tmp_path / "s"))
    up = deploy("up", *simulator)
    assert up.returncode == 0, up.stdout + up.stderr
    try:
        overlay = tmp_path / "overlay"
        assert landair_main(["sil", "--endpoint", simulator_endpoint, "--out", str(overlay)]) == 0
        assert sorted(path.name for path in overlay.iterdir()) == [
            "fcs_bridge.toml",
            "rc_gateway.toml",
            "vcu_bridge.toml",
        ]
        vehicle_run = tmp_path / "v"
        vehicle = ("vehicle", "--endpoint", vehicle_endpoint, "--run-dir", str(vehicle_run))
        up = deploy("up", *vehicle, "--overlay", str(overlay))
        assert up.returncode == 0, up.stdout + up.stderr
        try:
            fly(simulator_endpoint, vehicle_endpoint, vehicle_run)
        finally:
            deploy("down", *vehicle)
    finally:
        deploy("down", *simulator)


MISSION_WAIT_S = 240.0
MOST_REENGAGES = 2
"""How many failsafe holds the operator re-engages after in one mission. A stall of the
loaded two-core machine can age the state past the vehicle profile's 0.3 s timeout: control
holds (``state_invalid``, latched) and decision re-plans from where the car stopped, and an
operator re-engages once the cause is gone (a fresh-clone CI run: the state 0.36 s old). The
mission must still complete, and more than this many holds fail the test."""


def fly_to_the_end(modes: list[ModeStatus], endpoint: list[str]) -> list[str] | None:
    """Wait for the mission as ``landair mission --wait`` does, re-engaging (``landair mode
    autonomous``) after a hold as an operator would, up to ``MOST_REENGAGES`` times: the
    reasons of the holds re-engaged after, or None when the mission did not complete."""
    holds: list[str] = []
    deadline = time.monotonic() + MISSION_WAIT_S
    while time.monotonic() < deadline:
        if landair_main(["mission", "--wait", "10", *endpoint]) == 0:
            return holds
        mode = modes[-1] if modes else None
        if mode is not None and mode.mode == "hold":
            if len(holds) == MOST_REENGAGES:
                return None
            if landair_main(["mode", "autonomous", *endpoint]) == 0:
                holds.append(mode.reason)
    return None


def fly(simulator_endpoint: str, vehicle_endpoint: str, vehicle_run: Path) -> None:
    estimates: list[VehicleState] = []
    truths: list[VehicleState] = []
    modes: list[ModeStatus] = []
    log = EventLogger("test", "warning")
    with (
        Bus.open(BusConfig(connect=(vehicle_endpoint,)), "car1", log) as vehicle_bus,
        Bus.open(BusConfig(connect=(simulator_endpoint,)), "car1", log, True) as simulator_bus,
    ):
        vehicle_bus.subscribe(topics.PERCEPTION_STATE, estimates.append)
        vehicle_bus.subscribe(topics.CONTROL_MODE, modes.append)
        simulator_bus.subscribe(topics.SIM_TRUTH, truths.append)

        def fused() -> bool:
            latest = estimates[-1] if estimates else None
            return bool(
                latest is not None
                and latest.estimate is not None
                and latest.estimate.health == "ok"
                and FUSED_SENSORS <= set(latest.estimate.sensors_in_use)
            )

        wait_until(fused, 30.0, "perception's estimate ok on the flight controller's sensors")
        endpoint = ["--endpoint", vehicle_endpoint]
        goal = ",".join(str(value) for value in GOAL)
        assert landair_main(["mission", "--goal", goal, "--id", "sil", *endpoint]) == 0
        assert landair_main(["mode", "autonomous", *endpoint]) == 0
        started = len(truths)
        holds = fly_to_the_end(modes, endpoint)
        logs = {path.name: path.read_text()[-2000:] for path in vehicle_run.glob("*.log")}
        assert holds is not None, logs
        print(f"vehicle profile: re-engaged after {holds or 'no holds'}")
    flown = truths[started:]
    assert any(truth.is_airborne for truth in flown), "the river was not flown"
    final = np.array(flown[-1].position_m)
    assert float(np.linalg.norm(final - np.array(GOAL))) < 1.0
    assert {estimate.source for estimate in estimates} == {"fused"}
    # The estimate against the truth at its stamp (both the simulator's clock: the flight
    # controller's boot time is the simulation's).
    stamps = np.array([truth.stamp_s for truth in flown])
    positions = np.array([truth.position_m for truth in flown])
    inside = [e for e in estimates if stamps[0] <= e.stamp_s <= stamps[-1]]
    errors = [
        np.linalg.norm(
            np.subtract(
                e.position_m, [np.interp(e.stamp_s, stamps, positions[:, k]) for k in range(3)]
            )
        )
        for e in inside
    ]
    rms = float(np.sqrt(np.mean(np.square(errors))))
    print(
        f"vehicle profile: goal error {np.linalg.norm(final - np.array(GOAL)):.2f} m, "
        f"estimate error RMS {rms:.2f} m over {len(inside)} states"
    )
    assert rms < 1.0
