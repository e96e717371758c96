"""Resume after a manual takeover, on the river mission, over the whole simulated stack.

Router, simulator (VCU on slcan, autopilot on MAVLink/UDP, its remote's receiver writing SBUS
to a pty), both bridges, perception, decision, trajectory, control and the RC gateway as
processes, with the sim profile's configs, as the sim profile runs them: real time, every
service on the monotonic clock. The test sends the river mission to ``decision/mission`` and
moves only the simulated remote (``sim/transmitter``), as a pilot would:

1. autonomous on decision's plan; a few metres into the first drive leg the mode switch goes
   to manual with the sticks deflected: the next ground commands are the sticks' (source
   "manual"), control tells decision "terminate", decision's mission is "terminated";
2. throttle and right stick turn the car clockwise (yaw falls: +steering is the pilot's
   right, a negative ENU yaw rate); the sticks centred, the car stops;
3. the switch back to auto: control's refusal for want of a trajectory sends one "resume"
   ``TaskCommand``; decision plans the leg from where the car stands, at its heading, and
   commits it (its first sample within ``START_TOLERANCE_M`` of the car, its yaw the car's);
   control grants autonomy on that plan (its own re-request: the test sends none), the car
   drives it, and the mission goes on across the river to "done".

The latencies from the switch back (the remote's flip published) to the resume, the commit,
autonomy granted and the car moving are printed (docs/rc_gateway.md has the measured ones).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar, cast

from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import (
    CommittedTrajectory,
    Mission,
    MissionReply,
    MissionStatus,
    TaskCommand,
)
from schemas.vehicle import (
    FlightState,
    GroundCommand,
    ModeStatus,
    OperatorModeCommand,
    RcInput,
    VehicleState,
)
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import StickStep
from tests.conftest import (
    start_simulated_bridge,
    start_simulated_service,
    stop_process,
    wait_until,
)
from tests.stand_ins import Remote

START = (20.5, 60.5)
GOAL = (150.5, 60.5, 0.0)
"""Cell centres of decision's 1 m grid; the goal is across the river (x 95..120)."""
MISSION_ID = "river"
THROTTLE, STEERING = 0.5, 0.8
"""The raw stick positions of the manual drive (the gateway's mapping applies)."""
TURN_RAD = 0.5
"""How far the sticks turn the car (clockwise) before the pilot gives it back."""
START_TOLERANCE_M = 1.0
"""The resumed plan starts this close to where the car stands (m): decision's path starts at
the centre of the car's cell of its 1 m grid, at most 0.71 m away (control re-engages on a
trajectory that starts within 2 m)."""
STOPPED_M_S = 0.05
MOVING_M_S = 0.5
T = TypeVar("T")


@dataclass
class Seen:
    """What the test saw on the bus, each with its arrival time (``time.monotonic``, s)."""

    truth: list[tuple[float, VehicleState]] = field(default_factory=list)
    modes: list[tuple[float, ModeStatus]] = field(default_factory=list)
    flight: list[FlightState] = field(default_factory=list)
    rc: list[tuple[float, RcInput]] = field(default_factory=list)
    commands: list[tuple[float, GroundCommand]] = field(default_factory=list)
    tasks: list[tuple[float, TaskCommand]] = field(default_factory=list)
    commits: list[tuple[float, CommittedTrajectory]] = field(default_factory=list)
    missions: list[tuple[float, MissionStatus]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def keeper(self, into: list[tuple[float, T]]) -> Callable[[T], None]:
        def keep(message: T) -> None:
            with self.lock:
                into.append((time.monotonic(), message))

        return keep

    def since(self, into: list[tuple[float, T]], after_s: float) -> list[T]:
        """The messages of ``into`` that arrived after ``after_s``."""
        with self.lock:
            return [message for arrived_s, message in into if arrived_s > after_s]

    def first_since(
        self, into: list[tuple[float, T]], after_s: float, predicate: Callable[[T], bool]
    ) -> tuple[float, T] | None:
        """The first (arrival, message) of ``into`` after ``after_s`` that ``predicate``
        accepts, or None."""
        with self.lock:
            return next(
                (
                    (arrived_s, message)
                    for arrived_s, message in into
                    if arrived_s > after_s and predicate(message)
                ),
                None,
            )

    def wait_first(
        self,
        into: list[tuple[float, T]],
        after_s: float,
        timeout_s: float,
        what: str,
        predicate: Callable[[T], bool] = lambda _: True,
    ) -> tuple[float, T]:
        """Wait up to ``timeout_s`` for ``first_since``; fail naming ``what``."""
        found = wait_until(lambda: self.first_since(into, after_s, predicate), timeout_s, what)
        return cast(tuple[float, T], found)

    def state(self) -> VehicleState:
        return self.truth[-1][1]

    def speed_m_s(self) -> float:
        return math.hypot(*self.state().velocity_m_s[:2])

    def mode(self) -> ModeStatus:
        return self.modes[-1][1]

    def mission_state(self) -> str:
        return self.missions[-1][1].state if self.missions else ""


def send_mission(bus: Bus) -> MissionReply:
    """The river mission to decision, retried while decision, trajectory or perception's
    first state are not up yet."""
    mission = Mission(mission_id=MISSION_ID, waypoints_m=[GOAL])

    def send() -> MissionReply | None:
        try:
            return bus.request(topics.DECISION_MISSION, mission, timeout_s=30.0)
        except QueryFailed as failure:
            assert failure.code in ("timeout", "no_state", "trajectory_timeout"), failure
            time.sleep(0.5)
            return None

    reply = wait_until(send, 60.0, "decision's answer to the mission")
    assert isinstance(reply, MissionReply) and reply.accepted, reply
    return reply


def engage(bus: Bus, seen: Seen) -> None:
    """Ask for autonomous mode until control grants it (control may have latched "RC never
    heard" before the gateway's first frame: the request clears it)."""
    requests = bus.publisher(topics.CONTROL_MODE_REQUEST)

    def engaged() -> bool:
        requests.put(
            OperatorModeCommand(
                stamp_s=time.monotonic(), requested_mode="autonomous", operator="test"
            )
        )
        time.sleep(0.2)
        return seen.mode().mode == "autonomous"

    wait_until(engaged, 10.0, f"autonomous mode (last: {seen.mode().reason})")


def yaw_change_rad(later: VehicleState, earlier: VehicleState) -> float:
    return math.remainder(later.yaw_rad - earlier.yaw_rad, math.tau)


def test_resume_after_a_takeover_on_the_river_mission(router_endpoint: str, tmp_path: Path) -> None:
    endpoint = router_endpoint
    profile = "deploy/profiles/sim"
    processes = [
        start_simulated_service(
            "services.sim",
            endpoint,
            tmp_path,
            "--config",
            f"{profile}/sim.toml",
            "--set",
            f"simulator.start_m=[{START[0]}, {START[1]}]",
            "--set",
            "simulator.autopilot.ekf_ready_delay_s=1.0",
        ),
        start_simulated_bridge("services.bridges.vcu_service", endpoint, tmp_path),
        start_simulated_bridge("services.bridges.fcs_service", endpoint, tmp_path),
        start_simulated_service(
            "services.perception", endpoint, tmp_path, "--config", f"{profile}/perception.toml"
        ),
        start_simulated_service(
            "services.decision", endpoint, tmp_path, "--config", f"{profile}/decision.toml"
        ),
        start_simulated_service(
            "services.trajectory", endpoint, tmp_path, "--config", f"{profile}/trajectory.toml"
        ),
        start_simulated_service(
            "services.control",
            endpoint,
            tmp_path,
            "--config",
            f"{profile}/control.toml",
            # As in the other stack tests: on two loaded cores a state stream does stall for
            # 0.3 s; this test judges the takeover and the resume, not the staleness failsafe.
            "--set",
            "failsafes.state_timeout_s=0.5",
        ),
        start_simulated_service(
            "services.rc_gateway", endpoint, tmp_path, "--config", f"{profile}/rc_gateway.toml"
        ),
    ]
    seen = Seen()
    try:
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True) as bus:
            bus.subscribe(topics.SIM_TRUTH, seen.keeper(seen.truth))
            bus.subscribe(topics.CONTROL_MODE, seen.keeper(seen.modes))
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, seen.flight.append)
            bus.subscribe(topics.RC_INPUT, seen.keeper(seen.rc))
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, seen.keeper(seen.commands))
            bus.subscribe(topics.DECISION_TASK, seen.keeper(seen.tasks))
            bus.subscribe(topics.DECISION_TRAJECTORY, seen.keeper(seen.commits))
            bus.subscribe(topics.DECISION_MISSION_STATUS, seen.keeper(seen.missions))
            wait_until(lambda: seen.modes and seen.truth, 30.0, "control's status and the truth")
            wait_until(
                lambda: seen.rc and seen.rc[-1][1].is_signal_ok and seen.rc[-1][1].source == "sbus",
                30.0,
                "the simulated remote heard over SBUS",
            )
            wait_until(
                lambda: seen.flight and seen.flight[-1].is_ready_to_arm,
                30.0,
                "the flight controller ready to arm",
            )
            remote = Remote(bus, ChannelMapping())
            try:
                fly(bus, seen, remote)
            finally:
                remote.close()
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    logs = {path.name: path.read_text()[-3000:] for path in tmp_path.glob("*.log")}
    assert all(code == 0 for code in codes), logs


def fly(bus: Bus, seen: Seen, remote: Remote) -> None:
    """The mission, the takeover, the stick drive and the resume (module docstring)."""
    send_mission(bus)
    wait_until(lambda: seen.commits, 10.0, "decision's commit of the mission's first leg")
    engage(bus, seen)
    start = seen.state()
    wait_until(
        lambda: math.dist(seen.state().position_m[:2], start.position_m[:2]) > 4.0,
        20.0,
        "the autonomous drive under way",
    )
    assert seen.mission_state() == "driving"

    # 1. The takeover: the switch to manual with the sticks deflected.
    remote.move(StickStep(at_s=0.0, mode="manual", throttle=THROTTLE, steering=STEERING))
    takeover_s = remote.moved_s
    arrived_s, first_manual = seen.wait_first(
        seen.commands, takeover_s, 5.0, "a manual ground command", lambda c: c.source == "manual"
    )
    wait_until(lambda: seen.mission_state() == "terminated", 5.0, "the mission terminated")
    assert [task.action for task in seen.since(seen.tasks, takeover_s)] == ["terminate"]
    assert first_manual.target_speed_m_s > 1.0 and first_manual.steering_angle_rad < 0.0
    takeover_ms = 1e3 * (arrived_s - takeover_s)
    print(f"takeover: remote flipped -> first manual command {takeover_ms:.1f} ms")

    # 2. The sticks turn the car clockwise, then stop it.
    at_takeover = seen.state()
    wait_until(
        lambda: yaw_change_rad(seen.state(), at_takeover) < -TURN_RAD,
        10.0,
        "the car turning right on the sticks",
    )
    remote.move(StickStep(at_s=0.0, mode="manual"))
    wait_until(lambda: seen.speed_m_s() < STOPPED_M_S, 10.0, "the car stopped on the sticks")
    assert seen.mode().mode == "manual"
    assert all(c.source == "manual" for c in seen.since(seen.commands, arrived_s))
    assert not seen.since(seen.commits, takeover_s), "decision committed after the takeover"
    standing = seen.state()
    assert yaw_change_rad(standing, at_takeover) < -TURN_RAD

    # 3. The switch back to auto: resume, a plan from here, autonomy.
    remote.move(StickStep(at_s=0.0, mode="auto"))
    back_s = remote.moved_s
    resume_s, resume = seen.wait_first(seen.tasks, back_s, 5.0, "control's resume")
    assert resume.action == "resume", resume
    commit_s, commit = seen.wait_first(seen.commits, back_s, 15.0, "decision's commit")
    granted_s, granted = seen.wait_first(
        seen.modes, back_s, 10.0, "autonomy granted", lambda m: m.mode == "autonomous"
    )
    moving_s, _ = seen.wait_first(
        seen.truth,
        granted_s,
        10.0,
        "the car driving the resumed plan",
        lambda state: math.hypot(*state.velocity_m_s[:2]) > MOVING_M_S,
    )
    print(
        f"switch back: resume {1e3 * (resume_s - back_s):.0f} ms, commit "
        f"{1e3 * (commit_s - back_s):.0f} ms, autonomous granted {1e3 * (granted_s - back_s):.0f}"
        f" ms, car above {MOVING_M_S} m/s {1e3 * (moving_s - back_s):.0f} ms"
    )
    assert [task.action for task in seen.since(seen.tasks, back_s)] == ["resume"]
    assert granted.reason == "autonomous engaged on request"
    assert (commit.mission_id, commit.leg_index) == (MISSION_ID, 0)
    first = commit.trajectory.samples[0]
    offset_m = math.dist(first.position_m[:2], standing.position_m[:2])
    print(
        f"resumed plan {commit.trajectory.plan_id}: starts {offset_m:.2f} m from the car, yaw "
        f"{first.yaw_rad:.3f} rad (car {standing.yaw_rad:.3f} rad)"
    )
    assert offset_m < START_TOLERANCE_M
    assert abs(math.remainder(first.yaw_rad - standing.yaw_rad, math.tau)) < 0.1
    # From the takeover to the grant only the sticks' commands.
    during = [c.source for c in seen.since(seen.commands, arrived_s) if c.stamp_s < granted.stamp_s]
    assert during and set(during) == {"manual"}, set(during)
    wait_until(lambda: seen.mission_state() == "driving", 5.0, "decision's mission driving again")

    # The mission goes on from there across the river to its end.
    def finished() -> bool:
        assert seen.mode().mode == "autonomous", seen.mode().reason
        assert seen.mission_state() not in ("failed", "terminated"), seen.missions[-1][1]
        return seen.mission_state() == "done"

    wait_until(finished, 60.0, "the mission done")
    after_grant = [c for c in seen.since(seen.commands, back_s) if c.stamp_s > granted.stamp_s]
    assert after_grant and all(c.source == "autonomous" for c in after_grant)
    phases = [status.phase for status in seen.since(seen.modes, granted_s)]
    assert "takeoff" in phases and "landing" in phases, set(phases)
    end = seen.state()
    assert math.dist(end.position_m[:2], GOAL[:2]) < 1.5, end.position_m
    print(f"mission done {time.monotonic() - back_s:.1f} s after the switch back")
