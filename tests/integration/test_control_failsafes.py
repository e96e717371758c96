"""Control's failsafes as processes, in real time: the simulator (CAN over slcan), the VCU
bridge and control on a real router; the test plays decision with a straight drive east.

Issue 11's findings 2 and 3, each a test that failed before the failsafes:
(a) the VCU bridge killed while driving: control raises ``vcu_timeout`` and holds, and stays
in hold after the bridge is back until an explicit request; (b) control frozen (SIGSTOP) for
3 s: ``loop_overrun`` latches, the car stays stopped after SIGCONT until an explicit request;
(c) a wall the plan did not know (the simulator's world has it, the trajectory goes through
it): ``no_progress`` aborts, decision is told, and control stops pushing.
Each prints the time from the fault to control's first hold command (docs/failsafes.md).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import TaskCommand, Trajectory, TrajectorySample
from schemas.status import ServiceStatus
from schemas.vehicle import (
    FailsafeEvent,
    GroundCommand,
    GroundState,
    ModeStatus,
    OperatorModeCommand,
    SimulatorReport,
    VehicleState,
)
from tests.conftest import (
    ROOT,
    start_simulated_bridge,
    start_simulated_service,
    stop_process,
    wait_until,
)
from tests.stand_ins import DecisionStandIn

START = (20.0, 60.0)
CRUISE_M_S = 3.0
RAMP_M_S2 = 1.0
WALL_X_M = 34.0
"""The west face of the wall of test (c), across the drive."""


def straight_east(start_x_m: float, end_x_m: float, stamp_s: float) -> Trajectory:
    """A drive along y = 60 m from rest to rest, ``CRUISE_M_S`` with ``RAMP_M_S2`` ramps,
    stamped ``stamp_s`` (control's clock: the test's monotonic clock is the same)."""
    samples = []
    x_m, t_s, length = start_x_m, 0.0, end_x_m - start_x_m
    while x_m < end_x_m:
        done, remaining = x_m - start_x_m, end_x_m - x_m
        speed = min(
            CRUISE_M_S,
            math.sqrt(2.0 * RAMP_M_S2 * max(done, 0.05)),
            math.sqrt(2.0 * RAMP_M_S2 * remaining),
        )
        samples.append(
            TrajectorySample(
                t_s=t_s,
                position_m=(x_m, START[1], 0.0),
                velocity_m_s=(speed, 0.0, 0.0),
                yaw_rad=0.0,
                mode="drive",
            )
        )
        x_m = min(end_x_m, x_m + max(speed, 0.05) * 0.1)
        t_s += 0.1
    samples.append(
        TrajectorySample(
            t_s=t_s,
            position_m=(start_x_m + length, START[1], 0.0),
            velocity_m_s=(0.0, 0.0, 0.0),
            yaw_rad=0.0,
            mode="drive",
        )
    )
    return Trajectory(plan_id="river_test", samples=samples, stamp_s=stamp_s)


@dataclass
class Seen:
    """What the test saw on the bus, with the test's receive times (monotonic s)."""

    truth: list[VehicleState] = field(default_factory=list)
    modes: list[ModeStatus] = field(default_factory=list)
    failsafes: list[FailsafeEvent] = field(default_factory=list)
    tasks: list[TaskCommand] = field(default_factory=list)
    commands: list[GroundCommand] = field(default_factory=list)
    ground: list[tuple[float, GroundState]] = field(default_factory=list)
    reports: list[SimulatorReport] = field(default_factory=list)
    control: list[ServiceStatus] = field(default_factory=list)

    def speed_m_s(self) -> float:
        return math.hypot(*self.truth[-1].velocity_m_s[:2])

    def raised(self, kind: str) -> FailsafeEvent | None:
        return next((e for e in self.failsafes if e.kind == kind and e.state == "raised"), None)

    def first_hold_after(self, moment_s: float) -> GroundCommand:
        """Control's first hold command stamped after ``moment_s`` (control's clock)."""
        return next(
            command
            for command in self.commands
            if command.stamp_s > moment_s and command.source == "hold"
        )


@dataclass
class Stack:
    bus: Bus
    seen: Seen
    processes: dict[str, subprocess.Popen[bytes]]
    decision: DecisionStandIn
    endpoint: str
    tmp_path: Path

    def request_autonomous(self) -> None:
        """Ask for autonomy until control grants it (its first requests may be refused while
        its inputs come in)."""
        publisher = self.bus.publisher(topics.CONTROL_MODE_REQUEST)

        def engaged() -> bool:
            publisher.put(
                OperatorModeCommand(
                    stamp_s=time.monotonic(), requested_mode="autonomous", operator="test"
                )
            )
            return bool(wait_for(lambda: self.seen.modes[-1].mode == "autonomous", 0.5))

        wait_until(engaged, 10.0, f"autonomous (last: {self.seen.modes[-1].reason})")


def wait_for(predicate: Callable[[], bool], timeout_s: float) -> bool:
    """Like ``wait_until``, but False on timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def start_vcu_bridge(endpoint: str, tmp_path: Path) -> subprocess.Popen[bytes]:
    return start_simulated_bridge("services.bridges.vcu_service", endpoint, tmp_path)


@contextmanager
def driving_stack(
    endpoint: str, tmp_path: Path, world_path: str = "worlds/river.json", end_x_m: float = 80.0
) -> Iterator[Stack]:
    """Simulator, VCU bridge and control (real time, monotonic clocks, state from the
    simulator's truth, no RC); the test commits a drive east from START and engages."""
    processes = {
        "sim": start_simulated_service(
            "services.sim",
            endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/sim.toml",
            "--set",
            f"simulator.world_path='{world_path}'",
            "--set",
            f"simulator.start_m=[{START[0]}, {START[1]}]",
        ),
        "vcu": start_vcu_bridge(endpoint, tmp_path),
        "control": start_simulated_service(
            "services.control",
            endpoint,
            tmp_path,
            "--set",
            "state_source='simulation_truth'",
            "--set",
            "gate.is_rc_required=false",
        ),
    }
    seen = Seen()
    try:
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True) as bus:
            bus.subscribe(topics.SIM_TRUTH, seen.truth.append)
            bus.subscribe(topics.CONTROL_MODE, seen.modes.append)
            bus.subscribe(topics.CONTROL_FAILSAFE, seen.failsafes.append)
            bus.subscribe(topics.DECISION_TASK, seen.tasks.append)
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, seen.commands.append)
            bus.subscribe(
                topics.BRIDGE_GROUND_STATE,
                lambda state: seen.ground.append((time.monotonic(), state)),
            )
            bus.subscribe(topics.SIM_REPORT, seen.reports.append)
            bus.subscribe(topics.status_topic("control"), seen.control.append)
            wait_until(
                lambda: seen.modes and seen.truth and seen.ground, 30.0, "control, sim, bridge"
            )
            decision = DecisionStandIn(bus)
            now_s = time.monotonic()
            decision.commit(straight_east(START[0], end_x_m, now_s), now_s)
            stack = Stack(bus, seen, processes, decision, endpoint, tmp_path)
            stack.request_autonomous()
            wait_until(
                lambda: seen.truth[-1].position_m[0] > START[0] + 3.0 and seen.speed_m_s() > 1.5,
                15.0,
                "the car driving east",
            )
            yield stack
    finally:
        for process in reversed(processes.values()):
            if process.poll() is None:
                os.kill(process.pid, signal.SIGCONT)
            stop_process(process)


def assert_held_for(stack: Stack, seconds: float, since_s: float) -> None:
    """For ``seconds`` from now: control holds and the car stands (truth speed < 0.05 m/s),
    no command after ``since_s`` (control's clock) moves; waits on the messages, not a sleep."""
    seen = stack.seen
    first = len(seen.truth)
    until = time.monotonic() + seconds
    wait_until(
        lambda: seen.truth and seen.truth[-1].stamp_s - seen.truth[first - 1].stamp_s >= seconds,
        seconds + 10.0,
        f"{seconds} s of simulator truth",
    )
    assert time.monotonic() >= until - 0.5
    assert max(math.hypot(*s.velocity_m_s[:2]) for s in seen.truth[first:]) < 0.05
    late = [c for c in seen.commands if c.stamp_s > since_s]
    assert late and all(c.source == "hold" and c.target_speed_m_s == 0.0 for c in late)
    assert seen.modes[-1].mode == "hold"


def test_a_killed_vcu_bridge_holds_until_an_explicit_request(
    router_endpoint: str, tmp_path: Path
) -> None:
    with driving_stack(router_endpoint, tmp_path) as stack:
        seen = stack.seen
        killed_s = time.monotonic()
        stack.processes["vcu"].kill()
        wait_until(lambda: seen.raised("vcu_timeout"), 5.0, "vcu_timeout raised")
        event = seen.raised("vcu_timeout")
        assert event is not None and event.action == "stop" and event.is_latched
        wait_until(lambda: seen.modes[-1].mode == "hold", 2.0, "control in hold")
        first_hold = seen.first_hold_after(killed_s)
        print(f"VCU bridge killed: first hold command {first_hold.stamp_s - killed_s:.3f} s later")
        assert first_hold.stamp_s - killed_s < 0.5 + 0.3  # the timeout and a loaded machine
        assert [task.action for task in seen.tasks] == ["abort"]
        assert seen.tasks[0].reason.startswith("vcu_timeout: VCU status")
        # The bridge is back (a restarted one finds the simulator's CAN channel again).
        stack.processes["vcu"] = start_vcu_bridge(stack.endpoint, stack.tmp_path)
        back = len(seen.ground)
        wait_until(lambda: len(seen.ground) > back + 25, 20.0, "the restarted bridge's states")
        assert_held_for(stack, 1.5, since_s=first_hold.stamp_s)
        assert seen.modes[-1].failsafes == ["vcu_timeout"] and seen.modes[-1].is_failsafe_latched
        stack.request_autonomous()
        assert (event.kind, "cleared") in [(e.kind, e.state) for e in seen.failsafes]
        wait_until(lambda: seen.speed_m_s() > 0.5, 10.0, "the car driving again")


def test_a_frozen_control_stays_stopped_until_an_explicit_request(
    router_endpoint: str, tmp_path: Path
) -> None:
    with driving_stack(router_endpoint, tmp_path) as stack:
        seen = stack.seen
        control = stack.processes["control"]
        os.kill(control.pid, signal.SIGSTOP)
        stopped_s = time.monotonic()
        wait_until(
            lambda: time.monotonic() - stopped_s >= 3.0 and seen.speed_m_s() < 0.05,
            10.0,
            "3 s frozen, and the bridge's stop frame halting the car",
        )
        os.kill(control.pid, signal.SIGCONT)
        resumed_s = time.monotonic()
        wait_until(
            lambda: "loop_overrun" in seen.modes[-1].failsafes, 5.0, "loop_overrun in the mode"
        )
        print(f"loop_overrun reported {time.monotonic() - resumed_s:.3f} s after SIGCONT")
        assert seen.modes[-1].mode == "hold" and seen.modes[-1].is_failsafe_latched
        # The event too: published right after the resume, it waits for the re-established link.
        wait_until(lambda: seen.raised("loop_overrun"), 5.0, "the loop_overrun event")
        first_hold = seen.first_hold_after(stopped_s)
        print(f"control resumed: first command a hold {first_hold.stamp_s - resumed_s:.3f} s later")
        # Nothing control sent after the freeze moved: its first command was the hold.
        after = [c for c in seen.commands if c.stamp_s > stopped_s]
        assert after[0].source == "hold"
        assert_held_for(stack, 2.0, since_s=stopped_s)
        assert "loop_overrun" in seen.modes[-1].failsafes
        stack.request_autonomous()
        wait_until(lambda: seen.speed_m_s() > 0.5, 10.0, "the car driving again")


def test_a_wall_the_plan_did_not_know_aborts_and_tells_decision(
    router_endpoint: str, tmp_path: Path
) -> None:
    world = json.loads((ROOT / "worlds" / "river.json").read_text())
    world["obstacles"].append(
        {"type": "box", "min_m": [WALL_X_M, 50.0, 0.0], "max_m": [WALL_X_M + 2.0, 70.0, 5.0]}
    )
    world_path = tmp_path / "river_with_a_wall.json"
    world_path.write_text(json.dumps(world))
    with driving_stack(router_endpoint, tmp_path, str(world_path), end_x_m=60.0) as stack:
        seen = stack.seen
        wait_until(
            lambda: seen.truth[-1].position_m[0] > WALL_X_M - 3.0 and seen.speed_m_s() < 0.05,
            20.0,
            "the car stopped at the wall",
        )
        stuck_s = time.monotonic()
        wait_until(lambda: seen.raised("no_progress"), 10.0, "no_progress raised")
        event = seen.raised("no_progress")
        assert event is not None and event.action == "stop" and event.is_latched
        wait_until(lambda: seen.tasks, 2.0, "decision told")
        (task,) = seen.tasks
        assert task.action == "abort" and task.reason.startswith("no_progress: commanding")
        first_hold = seen.first_hold_after(stuck_s - 1.0)
        print(
            f"stuck at the wall: first hold {first_hold.stamp_s - stuck_s:.3f} s after the car "
            f"stopped (timeout 3 s)"
        )
        assert 2.0 < first_hold.stamp_s - stuck_s < 3.0 + 1.0
        wait_until(lambda: seen.modes[-1].mode == "hold", 2.0, "control in hold")
        # Control stops pushing: the simulator counts no more collisions.
        reports = len(seen.reports)
        wait_until(lambda: len(seen.reports) >= reports + 3, 5.0, "three simulator reports")
        assert seen.reports[-1].collision_count == seen.reports[-2].collision_count
        assert seen.reports[-1].collision_count > 0
