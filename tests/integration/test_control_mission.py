"""Control as a process on real transports, on river.json: the simulator (CAN on
slcan/vcan, MAVLink on UDP), both bridges and control as processes, on the simulation clock
(sped up). The vehicle drives to the take-off point before the river, takes off, flies over
it, lands on the far bank and drives to the goal.

Two sources of the trajectory: ``test_control_follows_the_planned_river_mission`` runs
perception, decision and trajectory as processes too: the test sends a mission to
``decision/mission``; decision plans it, has trajectory generate it round by round, and
commits the winner on ``decision/trajectory``. On the first drive leg a stranger publishes
trajectories of its own and asks ``trajectory/generate`` a what-if: control ignores all of
it and the course stays the committed one. ``test_control_flies_the_river_route`` plays
decision with a hand-built trajectory (8 m flight level), independent of the planners, and
on the first drive leg takes over with the RC switch for a second: the takeover ends the
mission, the test commits the route again and gives control back.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
import pytest
from scipy.stats import chi2

from landlib.geodesy import geodetic_to_enu
from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import (
    CommittedTrajectory,
    Mission,
    MissionReply,
    MotionIndices,
    PlanRequest,
    PlanResult,
    Progress,
    TaskCommand,
    Trajectory,
    TrajectoryResult,
    TrajectorySample,
)
from schemas.sensors import GpsFix
from schemas.status import ServiceStatus
from schemas.vehicle import (
    FlightState,
    GroundCommand,
    GroundState,
    ModeStatus,
    OperatorModeCommand,
    RcInput,
    VehicleState,
)
from schemas.world import decode_world
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until
from tests.integration.test_control_authority import OLD_TRAJECTORY_KEY
from tests.stand_ins import DecisionStandIn

SPEED_UP = 3.0
FUSED_SPEED_UP = 2.0
"""The fused mission runs slower: perception's filter (200 Hz IMU) joins a stack that already
takes most of two cores at 3x, and an overloaded stack trips the bridges' timeouts."""
START = (20.0, 60.0, 0.0)
LEGS = [  # (mode, end point, speed m/s): the take-off point is 3 m before the river (x 95)
    ("drive", (88.0, 60.0, 0.0), 9.0),
    ("fly", (88.0, 60.0, 8.0), 1.5),
    ("fly", (122.0, 60.0, 8.0), 7.2),
    ("fly", (122.0, 60.0, 0.0), 1.0),
    ("drive", (185.0, 60.0, 0.0), 9.0),
]
"""Cruise speeds as fast as trajectory plans them for this vehicle (issue 9): 9 m/s on the
ground, 7.2 m/s in the air."""
RAMP_M_S2 = 1.5
"""Acceleration of the ramps (m/s²) of the drive and the horizontal flight legs."""


def route(stamp_s: float, period_s: float = 0.1) -> Trajectory:
    """LEGS from START, sampled every ``period_s``: drive and horizontal fly legs from rest
    to rest with ``RAMP_M_S2`` ramps, vertical fly legs at constant speed."""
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
            if mode == "drive" or abs(direction[2]) < 0.5:
                speed = min(
                    cruise,
                    math.sqrt(2.0 * RAMP_M_S2 * max(distance, 0.05)),
                    math.sqrt(2.0 * RAMP_M_S2 * remaining),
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


@dataclass
class Record:
    """What the test saw on the bus."""

    truth: list[VehicleState] = field(default_factory=list)
    modes: list[ModeStatus] = field(default_factory=list)
    flight: list[FlightState] = field(default_factory=list)
    clock: list[float] = field(default_factory=list)
    ground_states: list[GroundState] = field(default_factory=list)
    ground_commands: list[GroundCommand] = field(default_factory=list)
    tasks: list[TaskCommand] = field(default_factory=list)
    commits: list[CommittedTrajectory] = field(default_factory=list)
    indices: list[MotionIndices] = field(default_factory=list)
    progress: list[Progress] = field(default_factory=list)
    control: list[ServiceStatus] = field(default_factory=list)
    plans: list[PlanResult] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    """Set before the test's session closes: helper threads stop publishing."""


def fly_mission(
    endpoint: str,
    tmp_path: Path,
    start: tuple[float, float],
    get_trajectory: Callable[[Bus, Record], Trajectory],
    extra_processes: tuple[tuple[str, ...], ...] = (),
    meanwhile: Callable[[Bus, Record], None] | None = None,
    state_source: str = "simulation_truth",
    speed_up: float = SPEED_UP,
    simulator_arguments: tuple[str, ...] = (),
    is_flown: bool = True,
) -> tuple[Trajectory, Record, int]:
    """Start the processes (the simulator at ``speed_up`` times real time, with
    ``simulator_arguments`` as well), have ``get_trajectory`` commit a trajectory, engage
    control on it (control's state from ``state_source``), run ``meanwhile`` (if any), wait
    until control has finished (after a landing if ``is_flown``); the trajectory, what was
    seen, and the index of the first truth after engaging."""
    processes = [
        start_simulated_service(
            "services.sim",
            endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/sim.toml",
            "--set",
            f"simulator.start_m=[{start[0]}, {start[1]}]",
            "--set",
            f"simulator.speed_up={speed_up}",
            "--set",
            "simulator.autopilot.ekf_ready_delay_s=1.0",
            *simulator_arguments,
        ),
        # The simulated VCU checks its E2E receive cycle in simulation time: a bridge sending
        # every 20 ms of real time would miss two of its cycles per frame at speed_up x and
        # keep its check in SYNC. On the simulation clock the bridge keeps the DBC's cycle.
        start_simulated_bridge(
            "services.bridges.vcu_service",
            endpoint,
            tmp_path,
            "--set",
            "clock='simulation'",
            # Staleness by control's clock, in simulation time: 0.5 s of real time, as the
            # gate's below (the processes' simulation clocks lag the ticks by different
            # amounts on a loaded machine, and at speed_up x that spread triples).
            "--set",
            f"authority.max_age_s={0.5 * speed_up}",
        ),
        start_simulated_bridge("services.bridges.fcs_service", endpoint, tmp_path),
        start_simulated_service(
            "services.control",
            endpoint,
            tmp_path,
            "--set",
            "clock='simulation'",
            "--set",
            f"state_source='{state_source}'",
            "--set",
            "gate.is_rc_required=false",
            # Timeouts count simulation time, scheduling hiccups real time: at speed_up x a
            # 0.1 s stall of a loaded machine would look like 0.3 s. Scale the short
            # staleness timeouts so that they mean real time; the state's gets 0.5 s (the
            # vehicle's 0.3 s): on two loaded cores the simulator, both bridges, control,
            # decision, trajectory and the router do stall a truth stream for 0.3 s, and
            # this test judges tracking and the mission, not the failsafes
            # (tests/integration/test_control_failsafes.py does, in real time).
            "--set",
            f"failsafes.state_timeout_s={0.5 * speed_up}",
            "--set",
            f"gate.rc_timeout_s={0.5 * speed_up}",
            "--set",
            f"gate.rc_max_age_s={0.2 * speed_up}",
            "--set",
            f"failsafes.vcu_timeout_s={0.5 * speed_up}",
            "--set",
            f"failsafes.vcu_fault_timeout_s={0.5 * speed_up}",
            "--set",
            f"failsafes.flight_controller_timeout_s={1.5 * speed_up}",
            "--set",
            f"failsafes.no_progress_timeout_s={3.0 * speed_up}",
            # A loop stall of 0.5 s of real time (the 50 Hz loop's period is 1/150 s).
            "--set",
            f"failsafes.loop_overrun_periods={25 * speed_up}",
        ),
        *(
            start_simulated_service(module, endpoint, tmp_path, *arguments)
            for module, *arguments in extra_processes
        ),
    ]
    seen = Record()
    try:
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True) as bus:
            bus.subscribe(topics.SIM_TRUTH, seen.truth.append)
            bus.subscribe(topics.CONTROL_MODE, seen.modes.append)
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, seen.flight.append)
            bus.subscribe(topics.SIM_CLOCK, lambda tick: seen.clock.append(tick.stamp_s))
            bus.subscribe(topics.BRIDGE_GROUND_STATE, seen.ground_states.append)
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, seen.ground_commands.append)
            bus.subscribe(topics.DECISION_TASK, seen.tasks.append)
            bus.subscribe(topics.DECISION_TRAJECTORY, seen.commits.append)
            bus.subscribe(topics.DECISION_MOTION_INDICES, seen.indices.append)
            bus.subscribe(topics.CONTROL_PROGRESS, seen.progress.append)
            bus.subscribe(topics.status_topic("control"), seen.control.append)
            wait_until(lambda: seen.modes and seen.truth, 30.0, "control's status and the truth")
            wait_until(
                lambda: (
                    seen.flight and seen.flight[-1].is_connected and seen.flight[-1].is_ready_to_arm
                ),
                30.0,
                "the flight controller ready to arm",
            )
            trajectory = get_trajectory(bus, seen)
            request_publisher = bus.publisher(topics.CONTROL_MODE_REQUEST)

            def engaged() -> bool:
                request_publisher.put(
                    OperatorModeCommand(
                        stamp_s=seen.clock[-1], requested_mode="autonomous", operator="test"
                    )
                )
                time.sleep(0.2)
                return seen.modes[-1].mode == "autonomous"

            wait_until(engaged, 10.0, f"autonomous mode (last: {seen.modes[-1].reason})")
            started = len(seen.truth)
            try:
                run_until_finished(bus, seen, meanwhile, is_flown)
            finally:
                seen.done.set()
                time.sleep(0.1)
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
        logs = {path.name: path.read_text()[-3000:] for path in tmp_path.glob("*.log")}
        # Shown by pytest when the test fails: what each service said last.
        for name, tail in logs.items():
            print(f"--- {name}\n{tail}")
    assert all(code == 0 for code in codes), logs
    return trajectory, seen, started


def run_until_finished(
    bus: Bus, seen: Record, meanwhile: Callable[[Bus, Record], None] | None,
    is_flown: bool = True,
) -> None:
    """Run ``meanwhile``, then wait until control reports it has finished the mission (after
    a landing if ``is_flown``)."""
    if meanwhile is not None:
        meanwhile(bus, seen)

    def arrived() -> bool:
        assert seen.modes[-1].mode == "autonomous", (
            f"{seen.modes[-1].reason}; phases {phases(seen.modes)}; "
            f"truth {seen.truth[-1]}; VCU {seen.ground_states[-1]}; "
            f"command {seen.ground_commands[-1]}"
        )
        # Execution's "finished" is reported as phase "idle" once it has run.
        return seen.modes[-1].phase == "idle" and (
            "landing" in phases(seen.modes) or not is_flown
        )

    try:
        wait_until(arrived, 80.0, "control finished at the goal")
    except AssertionError as error:
        last = seen.progress[-1] if seen.progress else None
        raise AssertionError(
            f"{error}: phases {phases(seen.modes)}, last mode {seen.modes[-1]}, "
            f"truth {seen.truth[-1].position_m}, progress {last}, "
            f"tasks {[(task.action, task.reason) for task in seen.tasks][-5:]}"
        ) from None
    time.sleep(1.0)


def check_mission(trajectory: Trajectory, seen: Record, started: int) -> dict[str, float]:
    """The acceptance numbers: phases in order, goal within 1 m, ground cross-track RMS
    <= 0.3 m, air position error RMS <= 0.5 m (from the truth against the trajectory).
    Returns the top ground speed and horizontal air speed flown (m/s)."""
    states = seen.truth[started:]
    positions = np.array([state.position_m for state in states])
    airborne = np.array([state.is_airborne for state in states])
    samples = trajectory.samples
    is_fly = np.array([sample.mode == "fly" for sample in samples])
    points = np.array([sample.position_m for sample in samples])
    # Each drive segment is its own polyline: the gap between them is flown.
    changes = np.flatnonzero(is_fly[1:] != is_fly[:-1]) + 1
    pieces = np.split(np.arange(len(samples)), changes)
    drive_pieces = [points[piece] for piece in pieces if not is_fly[piece[0]] and len(piece) > 1]
    on_ground = positions[~airborne]
    cross_track = np.min(
        [distance_to_polyline(on_ground[:, :2], piece[:, :2]) for piece in drive_pieces], axis=0
    )
    air_error = distance_to_polyline(positions[airborne], points[is_fly])
    goal = points[-1]
    ground_rms = float(np.sqrt(np.mean(np.square(cross_track))))
    air_rms = float(np.sqrt(np.mean(np.square(air_error))))
    goal_error = float(np.linalg.norm(positions[-1] - goal))
    horizontal_speeds = np.hypot(*np.array([state.velocity_m_s[:2] for state in states]).T)
    speeds = {
        "ground_m_s": float(np.max(horizontal_speeds[~airborne])),
        "air_m_s": float(np.max(horizontal_speeds[airborne], initial=0.0)),
    }
    print(
        f"goal error {goal_error:.2f} m, ground cross-track RMS {ground_rms:.3f} m, "
        f"air position error RMS {air_rms:.3f} m, {airborne.sum()} airborne samples, "
        f"top speeds {speeds['ground_m_s']:.1f} m/s driving, {speeds['air_m_s']:.1f} m/s flying"
    )
    assert airborne.any(), "the vehicle never flew"
    autonomous = [status for status in seen.modes if status.mode == "autonomous"]
    assert phases(autonomous) == [
        "ground",
        "takeoff",
        "air",
        "landing",
        "ground",
        "idle",
    ]
    assert goal_error < 1.0
    assert ground_rms <= 0.3
    assert air_rms <= 0.5
    return speeds


def control_detail(seen: Record) -> str:
    """The detail of control's latest heartbeat (its gate's reason and what it follows)."""
    return seen.control[-1].detail if seen.control else ""


def take_over_and_give_back(bus: Bus, seen: Record, decision: DecisionStandIn) -> None:
    """On the first drive leg: the RC switch to manual (sticks centred, throttle 0) for 1 s,
    then back to auto. The takeover ends the mission: control drops its trajectory, and the
    test (as decision) commits the route again before the switch goes back. The RC keeps
    sending until the process ends: once heard, it is watched."""
    rc_publisher = bus.publisher(topics.RC_INPUT)
    switch = ["auto"]

    def send() -> None:
        sequence = 0
        while not seen.done.is_set():
            sequence += 1  # one gateway instance, in sequence: control obeys no other
            rc_publisher.put(
                RcInput(
                    stamp_s=seen.clock[-1],
                    throttle=0.0,
                    steering=0.0,
                    mode_switch=switch[0],
                    is_signal_ok=True,  # type: ignore[arg-type]
                    sender="rc_gateway-test",
                    sequence=sequence,
                )
            )
            time.sleep(0.02)

    threading.Thread(target=send, daemon=True).start()
    wait_until(lambda: seen.truth[-1].position_m[0] > 40.0, 30.0, "the vehicle past x = 40 m")
    switch[0] = "manual"
    wait_until(lambda: seen.modes[-1].mode == "manual", 5.0, "manual mode after the switch")
    wait_until(
        lambda: control_detail(seen).endswith("; no committed trajectory"),
        5.0,
        "control to drop the terminated mission's trajectory",
    )
    assert decision.committed is not None
    decision.commit(decision.committed.trajectory, seen.clock[-1])
    wait_until(
        lambda: control_detail(seen).endswith("; following mission river_test leg 0"),
        5.0,
        "control to follow the new commit",
    )
    time.sleep(1.0)
    switch[0] = "auto"
    wait_until(lambda: seen.modes[-1].mode == "autonomous", 5.0, "autonomous again")


def test_control_flies_the_river_route(router_endpoint: str, tmp_path: Path) -> None:
    decision: list[DecisionStandIn] = []

    def commit_route(bus: Bus, seen: Record) -> Trajectory:
        decision.append(DecisionStandIn(bus))
        return decision[0].commit(route(stamp_s=seen.clock[-1]), seen.clock[-1])

    trajectory, seen, started = fly_mission(
        router_endpoint,
        tmp_path,
        START[:2],
        commit_route,
        meanwhile=lambda bus, seen: take_over_and_give_back(bus, seen, decision[0]),
    )
    speeds = check_mission(trajectory, seen, started)
    # At the speeds trajectory plans for this vehicle (LEGS): 9 m/s driving, 7.2 flying
    # (tracked to 9.0 and 7.1-7.5 m/s on an idle machine; a loaded one loses a little).
    assert speeds["ground_m_s"] > 8.0 and speeds["air_m_s"] > 6.5
    assert seen.control[-1].counters["trajectories_ignored"] == 0
    # The takeover: decision told to terminate, and from the first manual command until
    # the re-engage no autonomous command; then autonomous again, ramped from the manual one.
    assert [task.action for task in seen.tasks] == ["terminate"]
    sources = [command.source for command in seen.ground_commands]
    first_manual = sources.index("manual")
    last_manual = len(sources) - 1 - sources[::-1].index("manual")
    assert "autonomous" not in sources[first_manual:last_manual]
    assert sources[-1] == "autonomous"
    reasons = [status.reason for status in seen.modes if status.mode == "manual"]
    assert reasons and "RC switch to manual" in reasons[0]


PLANNED_START = (20.5, 60.5, 0.0)
PLANNED_GOAL = (150.5, 60.5, 0.0)
"""Cell centres of the 1 m grid, so that decision's path starts and ends exactly there."""


def planned(bus: Bus, seen: Record) -> Trajectory:
    """A mission to decision (``decision/mission``): decision plans from where perception
    says the vehicle is, issues motion indices to trajectory round by round, and commits the
    winner on ``decision/trajectory``; the trajectory of that commit."""
    mission = Mission(mission_id="river", waypoints_m=[PLANNED_GOAL])

    def send() -> MissionReply | None:
        try:
            return bus.request(topics.DECISION_MISSION, mission, timeout_s=60.0)  # type: ignore[no-any-return]
        except QueryFailed as failure:
            # decision or trajectory not up (or still warming up on a loaded machine) yet, or
            # perception's first state not in yet; anything else is a refusal
            assert failure.code in ("timeout", "no_state", "trajectory_timeout"), failure
            time.sleep(0.5)
            return None

    reply = wait_until(send, 60.0, "decision's answer to the mission")
    assert isinstance(reply, MissionReply) and reply.accepted, reply
    # The same route as a plan query: decision's own estimate of its energy.
    request = PlanRequest(start_m=PLANNED_START, goal_m=PLANNED_GOAL)
    seen.plans.append(bus.request(topics.DECISION_PLAN, request, timeout_s=30.0))
    # With walkers about, a young track predicts wide: the first leg may wait for it to clear
    # (docs/decision.md), and is committed once it has.
    waits = "waiting for moving objects to clear" in reply.detail
    assert waits or "1 take-off(s)" in reply.detail, reply.detail
    wait_until(lambda: seen.commits, 60.0 if waits else 10.0, "decision's first commit")
    assert [(commit.mission_id, commit.leg_index) for commit in seen.commits] == [("river", 0)]
    committed = seen.commits[0].trajectory
    assert committed.plan_id == "river.0"
    wait_until(
        lambda: control_detail(seen).endswith("; following mission river leg 0"),
        10.0,
        "control to follow decision's commit",
    )
    return committed


def strangers_and_a_what_if(bus: Bus, seen: Record) -> None:
    """On the first drive leg, while mission ``river`` is active: a stranger commits a
    made-up mission, forges decision's mission and leg on a trajectory of its own, publishes
    on the old ``trajectory/chosen`` key, and asks trajectory a what-if (decision's own motion
    indices under another plan id). Control counts the two commits it ignores; the mode and
    the trajectory control follows stay as they were."""
    wait_until(lambda: seen.truth[-1].position_m[0] > 40.0, 30.0, "the vehicle past x = 40 m")
    assert seen.control[-1].counters["trajectories_ignored"] == 0
    real = seen.commits[-1]
    # Heading back west from where the vehicle is: followed, it would turn the car round.
    position = seen.truth[-1].position_m
    samples = [
        TrajectorySample(
            t_s=float(step),
            position_m=(position[0] - 2.0 * step, position[1], 0.0),
            velocity_m_s=(-2.0, 0.0, 0.0),
            yaw_rad=math.pi,
            mode="drive",
        )
        for step in range(10)
    ]
    elsewhere = Trajectory(plan_id="made_up.0", samples=samples, stamp_s=seen.clock[-1])
    commits = bus.publisher(topics.DECISION_TRAJECTORY)
    commits.put(
        CommittedTrajectory(
            mission_id="made_up", leg_index=0, trajectory=elsewhere, stamp_s=seen.clock[-1]
        )
    )
    commits.put(
        msgspec.structs.replace(
            real,
            trajectory=msgspec.structs.replace(elsewhere, plan_id=real.trajectory.plan_id),
        )
    )
    bus.session.put(OLD_TRAJECTORY_KEY, msgspec.json.encode(elsewhere))
    what_if = msgspec.structs.replace(seen.indices[-1], plan_id="what_if")
    answer: TrajectoryResult = bus.request(topics.TRAJECTORY_GENERATE, what_if, 30.0)
    assert answer.verdict == "ok" and answer.trajectory is not None
    assert answer.trajectory.plan_id == "what_if"
    wait_until(
        lambda: seen.control[-1].counters["trajectories_ignored"] == 2,
        10.0,
        "control to count both strangers' commits",
    )
    assert seen.modes[-1].mode == "autonomous"
    assert control_detail(seen).endswith("; following mission river leg 0")
    assert [(commit.mission_id, commit.leg_index) for commit in seen.commits[-3:]] == [
        ("river", 0),
        ("made_up", 0),
        ("river", 0),
    ]


def check_energy(trajectory: Trajectory, seen: Record, started: int) -> None:
    """One energy model (design §11): for the same route decision's estimate and
    trajectory's agree within 10 %, and the simulator's measured energy for the flown
    mission is within 20 % of both."""
    (plan,) = seen.plans
    assert plan.takeoff_points_m and trajectory.energy_j is not None
    measured_j = seen.truth[-1].energy_used_j - seen.truth[started].energy_used_j
    print(
        f"energy: decision {plan.energy_j / 1e6:.2f} MJ, trajectory "
        f"{trajectory.energy_j / 1e6:.2f} MJ, simulator {measured_j / 1e6:.2f} MJ"
    )
    assert trajectory.energy_j == pytest.approx(plan.energy_j, rel=0.10)
    assert measured_j == pytest.approx(plan.energy_j, rel=0.20)
    assert measured_j == pytest.approx(trajectory.energy_j, rel=0.20)


def test_control_follows_the_planned_river_mission(router_endpoint: str, tmp_path: Path) -> None:
    trajectory, seen, started = fly_mission(
        router_endpoint,
        tmp_path,
        PLANNED_START[:2],
        planned,
        extra_processes=(
            # The planned mission on the truth, at 3x: the fused estimate in the loop is the
            # next test's (at 2x, its filter's load).
            (
                "services.perception",
                "--config",
                "deploy/profiles/sim/perception.toml",
                "--set",
                "source='simulation_truth'",
            ),
            ("services.decision", "--config", "deploy/profiles/sim/decision.toml"),
            ("services.trajectory",),
        ),
        meanwhile=strangers_and_a_what_if,
    )
    check_mission(trajectory, seen, started)
    check_energy(trajectory, seen, started)
    # The course stayed the committed one: every progress report is on decision's trajectory.
    assert {progress.plan_id for progress in seen.progress} == {"river.0"}
    assert seen.control[-1].counters["trajectories_ignored"] == 2


def test_control_follows_the_river_mission_on_the_fused_state(
    router_endpoint: str, tmp_path: Path
) -> None:
    """Issue 13's acceptance: the river mission with perception's fused estimate in the loop
    (control and decision on it, never on the truth), the accuracy judged on the truth, and
    the estimate itself against the truth and the raw GPS."""
    estimates: list[VehicleState] = []
    fixes: list[GpsFix] = []

    def listen(bus: Bus, _seen: Record) -> None:
        bus.subscribe(topics.PERCEPTION_STATE, estimates.append)
        bus.subscribe(topics.SIM_GPS, fixes.append)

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
                "source='fused'",
                # On its own clock (monotonic): the estimator judges time on the sensors'
                # stamps (simulation time); its IMU timeouts are scaled so that they mean
                # real time on a loaded machine, as control's above.
                "--set",
                f"estimator.imu_timeout_s={0.1 * FUSED_SPEED_UP}",
                "--set",
                f"estimator.imu_gap_limit_s={0.5 * FUSED_SPEED_UP}",
            ),
            ("services.decision", "--config", "deploy/profiles/sim/decision.toml"),
            ("services.trajectory",),
        ),
        meanwhile=listen,
        state_source="perception",
        speed_up=FUSED_SPEED_UP,
    )
    check_mission(trajectory, seen, started)
    check_estimate(estimates, fixes, seen.truth[started:])


def check_estimate(
    estimates: list[VehicleState], fixes: list[GpsFix], truths: list[VehicleState]
) -> None:
    """The fused position's RMS error at least 2x below the raw GPS's, both against the truth
    (interpolated to their stamps); prints the share of position NEES inside its two-sided
    95 % chi-square bounds."""
    world = decode_world(Path("worlds/river.json").read_bytes())
    assert world.origin_geodetic is not None
    stamps = np.array([truth.stamp_s for truth in truths])
    positions = np.array([truth.position_m for truth in truths])

    def truth_at(stamp_s: float) -> np.ndarray:
        return np.array([np.interp(stamp_s, stamps, positions[:, axis]) for axis in range(3)])

    inside_span = [e for e in estimates if stamps[0] <= e.stamp_s <= stamps[-1]]
    assert all(estimate.source == "fused" for estimate in inside_span)
    errors = np.array([np.subtract(e.position_m, truth_at(e.stamp_s)) for e in inside_span])
    fix_errors = np.array(
        [
            np.subtract(
                geodetic_to_enu(
                    (fix.latitude_deg, fix.longitude_deg, fix.altitude_m), world.origin_geodetic
                ),
                truth_at(fix.stamp_s),
            )
            for fix in fixes
            if stamps[0] <= fix.stamp_s <= stamps[-1]
        ]
    )
    fused_rms = float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))
    gps_rms = float(np.sqrt(np.mean(np.sum(fix_errors**2, axis=1))))
    low, high = chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)
    nees = [
        float(error @ np.linalg.solve(np.array(e.estimate.covariance).reshape(9, 9)[:3, :3], error))
        for error, e in zip(errors, inside_span, strict=True)
        if e.estimate is not None
    ]
    inside = float(np.mean([low <= value <= high for value in nees]))
    print(
        f"estimate: position RMS {fused_rms:.3f} m against raw GPS {gps_rms:.3f} m "
        f"({gps_rms / fused_rms:.1f}x) over {len(errors)} states and {len(fix_errors)} fixes; "
        f"position NEES inside its 95 % bounds for {100 * inside:.1f} % of the states"
    )
    assert len(errors) > 100 and len(fix_errors) > 50
    assert 2.0 * fused_rms <= gps_rms
