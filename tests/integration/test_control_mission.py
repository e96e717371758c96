"""Control as a process on real transports: the simulator (CAN on slcan/vcan, MAVLink on
UDP), both bridges and control, on river.json, on the simulation clock (sped up).

The trajectory is built by this test and published on ``trajectory/chosen``: the trajectory
service that would generate it is not there yet (see docs/control.md, "Status"). The route
drives east along y = 60 to the river's bank, takes off, flies over the river, lands on
the far bank and drives on to the goal.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import Trajectory, TrajectorySample
from schemas.vehicle import (
    FlightState,
    GroundCommand,
    GroundState,
    ModeStatus,
    OperatorModeCommand,
    VehicleState,
)
from tests.conftest import start_process, stop_process, wait_until

SPEED_UP = 3.0
START = (20.0, 60.0, 0.0)
LEGS = [  # (mode, end point, speed m/s): the take-off point is 3 m before the river (x 95)
    ("drive", (88.0, 60.0, 0.0), 5.0),
    ("fly", (88.0, 60.0, 8.0), 1.5),
    ("fly", (122.0, 60.0, 8.0), 4.0),
    ("fly", (122.0, 60.0, 0.0), 1.0),
    ("drive", (150.0, 60.0, 0.0), 5.0),
]
GOAL = np.array(LEGS[-1][1])


def route(stamp_s: float, period_s: float = 0.1) -> Trajectory:
    """LEGS from START, sampled every ``period_s``: drive legs from rest to rest with
    1.5 m/s² ramps, fly legs at constant speed."""
    samples: list[TrajectorySample] = []
    start, t_s = np.array(START), 0.0
    for mode, end_point, cruise in LEGS:
        end = np.array(end_point)
        length = float(np.linalg.norm(end - start))
        direction = (end - start) / length
        distance = 0.0
        while distance < length:
            remaining = length - distance
            speed = cruise
            if mode == "drive":
                speed = min(
                    cruise, math.sqrt(3.0 * max(distance, 0.05)), math.sqrt(3.0 * remaining)
                )
            samples.append(
                TrajectorySample(
                    t_s=t_s,
                    position_m=_point(start + direction * distance),
                    velocity_m_s=_point(direction * speed),
                    yaw_rad=0.0,
                    mode=mode,  # type: ignore[arg-type]
                )
            )
            distance = min(length, distance + max(speed, 0.05) * period_s)
            t_s += period_s
        start = end
    samples.append(
        TrajectorySample(
            t_s=t_s,
            position_m=_point(start),
            velocity_m_s=(0.0, 0.0, 0.0),
            yaw_rad=0.0,
            mode="drive",
        )
    )
    return Trajectory(plan_id="river_test", samples=samples, stamp_s=stamp_s)


def _point(values: np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def phases(statuses: list[ModeStatus]) -> list[str]:
    """The phases in the order they were reported, repeats removed."""
    seen: list[str] = []
    for status in statuses:
        if not seen or seen[-1] != status.phase:
            seen.append(status.phase)
    return seen


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """For each point, its distance to the polyline (same dimensions)."""
    starts, directions = polyline[:-1], np.diff(polyline, axis=0)
    lengths = np.maximum(np.einsum("ij,ij->i", directions, directions), 1e-12)
    result = np.empty(len(points))
    for index, point in enumerate(points):
        fractions = np.clip(np.einsum("ij,ij->i", point - starts, directions) / lengths, 0, 1)
        closest = starts + fractions[:, None] * directions
        result[index] = float(np.min(np.linalg.norm(closest - point, axis=1)))
    return result


def _start(module: str, endpoint: str, tmp_path: Path, *extra: str):  # type: ignore[no-untyped-def]
    return start_process(
        module,
        "--set",
        f"bus.connect=['{endpoint}']",
        "--set",
        "is_simulation=true",
        *extra,
        log_path=tmp_path / f"{module}.log",
    )


def test_control_flies_the_river_route(router_endpoint: str, tmp_path: Path) -> None:
    processes = [
        _start(
            "services.sim",
            router_endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/sim.toml",
            "--set",
            f"simulator.start_m=[{START[0]}, {START[1]}]",
            "--set",
            f"simulator.speed_up={SPEED_UP}",
            "--set",
            "simulator.autopilot.ekf_ready_delay_s=1.0",
        ),
        _start(
            "services.bridges.vcu_service",
            router_endpoint,
            tmp_path,
            "--set",
            "from_simulator=true",
        ),
        _start(
            "services.bridges.fcs_service",
            router_endpoint,
            tmp_path,
            "--set",
            "from_simulator=true",
        ),
        _start(
            "services.control",
            router_endpoint,
            tmp_path,
            "--set",
            "clock='simulation'",
            "--set",
            "state_source='simulation_truth'",
            "--set",
            "gate.is_rc_required=false",
        ),
    ]
    truth: list[VehicleState] = []
    modes: list[ModeStatus] = []
    flight: list[FlightState] = []
    clock: list[float] = []
    ground_states: list[GroundState] = []
    ground_commands: list[GroundCommand] = []
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            bus.subscribe(topics.SIM_TRUTH, truth.append)
            bus.subscribe(topics.CONTROL_MODE, modes.append)
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, flight.append)
            bus.subscribe(topics.SIM_CLOCK, lambda tick: clock.append(tick.stamp_s))
            bus.subscribe(topics.BRIDGE_GROUND_STATE, ground_states.append)
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, ground_commands.append)
            wait_until(lambda: modes and truth, 30.0, "control's mode status and the truth")
            wait_until(
                lambda: flight and flight[-1].is_connected and flight[-1].is_ready_to_arm,
                30.0,
                "the flight controller ready to arm",
            )
            trajectory = route(stamp_s=clock[-1])
            trajectory_publisher = bus.publisher(topics.TRAJECTORY_CHOSEN)
            request_publisher = bus.publisher(topics.CONTROL_MODE_REQUEST)

            def engaged() -> bool:
                trajectory_publisher.put(trajectory)
                request_publisher.put(
                    OperatorModeCommand(
                        stamp_s=clock[-1], requested_mode="autonomous", operator="test"
                    )
                )
                time.sleep(0.2)
                return modes[-1].mode == "autonomous"

            wait_until(engaged, 10.0, f"autonomous mode (last: {modes[-1].reason})")
            started = len(truth)

            def arrived() -> bool:
                assert modes[-1].mode == "autonomous", (
                    f"{modes[-1].reason}; phases {phases(modes)}; truth {truth[-1]}; "
                    f"VCU {ground_states[-1]}; command {ground_commands[-1]}"
                )
                # Execution's "finished" is reported as phase "idle" once it has run.
                return modes[-1].phase == "idle" and "landing" in phases(modes)

            wait_until(arrived, 80.0, "control finished at the goal")
            time.sleep(1.0)
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-3000:] for path in tmp_path.glob("*.log")}
    assert codes == [0, 0, 0, 0], logs
    states = truth[started:]
    positions = np.array([state.position_m for state in states])
    airborne = np.array([state.is_airborne for state in states])
    ground_path = np.array(
        [sample.position_m for sample in trajectory.samples if sample.mode == "drive"]
    )
    # The two drive legs are separate polylines: the gap between them is flown.
    first_drive = ground_path[ground_path[:, 0] <= 88.0 + 1e-6]
    second_drive = ground_path[ground_path[:, 0] >= 122.0 - 1e-6]
    on_ground = positions[~airborne]
    cross_track = np.minimum(
        distance_to_polyline(on_ground[:, :2], first_drive[:, :2]),
        distance_to_polyline(on_ground[:, :2], second_drive[:, :2]),
    )
    air_path = np.array(
        [sample.position_m for sample in trajectory.samples if sample.mode == "fly"]
    )
    air_error = distance_to_polyline(positions[airborne], air_path)
    ground_rms = float(np.sqrt(np.mean(np.square(cross_track))))
    air_rms = float(np.sqrt(np.mean(np.square(air_error))))
    goal_error = float(np.linalg.norm(positions[-1] - GOAL))
    print(
        f"goal error {goal_error:.2f} m, ground cross-track RMS {ground_rms:.3f} m, "
        f"air position error RMS {air_rms:.3f} m, {airborne.sum()} airborne samples"
    )
    assert airborne.any(), "the vehicle never flew"
    engaged_at = next(i for i, status in enumerate(modes) if status.mode == "autonomous")
    assert phases(modes[engaged_at:]) == ["ground", "takeoff", "air", "landing", "ground", "idle"]
    assert goal_error < 1.0
    assert ground_rms <= 0.3
    assert air_rms <= 0.5
