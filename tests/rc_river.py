"""The pilot on the river mission, over the whole simulated stack: the scenario of
``tests/integration/test_rc_river_mission.py`` (one run) and ``bench/rc_latency.py`` (worst of
10, one stack).

Router, simulator (VCU on slcan, autopilot on MAVLink/UDP, its remote's receiver writing SBUS
to a pty), both bridges, perception, decision, trajectory, control and the RC gateway as
processes, with the sim profile's configs, as the sim profile runs them: real time, every
service on the monotonic clock, so the gateway's ``RcInput`` stamps, the services' and the
taps' times are one clock. The VCU bridge's slcan port is a ``CanTap`` on the simulated VCU's
and the FCS bridge's MAVLink goes through a ``MavlinkRelay``: the run sees every command the
vehicle receives on its wires. It moves only the simulated remote (``sim/transmitter``), as a
pilot would, after sending the mission to ``decision/mission`` and engaging autonomy once.

One run (``river_run``), from one bank across the river (x 95..115 of ``worlds/river.json``)
to a goal on the other, the next run back:

1. a few metres into the first drive leg the mode switch goes to manual with the sticks
   deflected: the first command frame the VCU receives with the sticks' values comes within
   one control cycle of the ``RcInput`` carrying the switch (plus the transport), at most one
   frame of the old drive crosses it, every frame after it is the sticks'; control tells
   decision "terminate", the mission is "terminated";
2. the sticks turn the car clockwise (yaw falls), then, centred, stop it;
3. the switch back to auto: one "resume", decision plans from where the car stands (its first
   sample within ``START_TOLERANCE_M``, at the car's heading), control grants autonomy;
4. over the river, in the mission's flight: the switch to manual with the pitch stick forward:
   the first RC_CHANNELS_OVERRIDE reaching the autopilot carries the sticks exactly, within
   one control cycle of the carrier; at most one setpoint of the autonomous flight crosses it,
   none follows; "terminate", the mission "terminated"; the sticks fly it across;
5. past the river, the remote switched off (RC loss in manual in the air): hold (BRAKE), after
   ``rc_loss_air_hover_s`` LAND straight down, landed and disarmed on drivable ground (no
   collision), the failsafe latched (rc_loss, action land) and still latched after landing;
6. recovery as a pilot does it (the remote on at auto, manual: the takeover clears the latch),
   then auto: "resume", decision plans the rest from the landing place, autonomy, "done"
   within ``GOAL_TOLERANCE_M`` of the goal.
"""

from __future__ import annotations

import math
import statistics
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TypeVar, cast

from landlib.mavlink_dialect import mavlink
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
    FailsafeEvent,
    FlightSetpoint,
    FlightState,
    FlightSticks,
    GroundCommand,
    ModeStatus,
    OperatorModeCommand,
    RcInput,
    SimulatorReport,
    VehicleState,
)
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import StickStep
from tests.can_tap import CanTap
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until
from tests.mavlink_tap import MavlinkRelay
from tests.rc_wire import CONTROL_CYCLE_S, WIRE_BOUND_S, is_stick_frame, stick_override
from tests.stand_ins import Remote

PROFILE = "deploy/profiles/sim"
WEST = (20.5, 60.5, 0.0)
EAST = (150.5, 60.5, 0.0)
"""Cell centres of decision's 1 m grid on either bank; the first run starts at ``WEST``."""
RIVER_X_M = (95.0, 115.0)
"""The river's banks (x, m): ``worlds/river.json``'s no-drive box across the world."""
LANDING_CLEARANCE_M = 5.0
"""The sticks fly the copter this far past the far bank before the remote goes off: BRAKE
then stops it further on, so it lands on drivable ground."""
THROTTLE, STEERING = 0.5, 0.8
"""The raw stick positions of the manual drive (the gateway's mapping applies)."""
PITCH = 0.6
"""The raw pitch stick (forward) that flies the copter across the rest of the river."""
TURN_RAD = 0.5
"""How far the sticks turn the car (clockwise) before the pilot gives it back."""
START_TOLERANCE_M = 1.0
"""The resumed plan starts this close to where the car stands (m): decision's path starts at
the centre of the car's cell of its 1 m grid, at most 0.71 m away (control re-engages on a
trajectory that starts within 2 m)."""
GOAL_TOLERANCE_M = 1.5
HOVER_S = 2.0
"""Control's ``failsafes.rc_loss_air_hover_s`` (its default)."""
STOPPED_M_S = 0.05
MOVING_M_S = 0.5
T = TypeVar("T")


@dataclass
class Seen:
    """What the run saw on the bus, each with its arrival time (``time.monotonic``, s)."""

    truth: list[tuple[float, VehicleState]] = field(default_factory=list)
    modes: list[tuple[float, ModeStatus]] = field(default_factory=list)
    flight: list[FlightState] = field(default_factory=list)
    rc: list[tuple[float, RcInput]] = field(default_factory=list)
    commands: list[tuple[float, GroundCommand]] = field(default_factory=list)
    setpoints: list[tuple[float, FlightSetpoint]] = field(default_factory=list)
    sticks: list[tuple[float, FlightSticks]] = field(default_factory=list)
    tasks: list[tuple[float, TaskCommand]] = field(default_factory=list)
    commits: list[tuple[float, CommittedTrajectory]] = field(default_factory=list)
    missions: list[tuple[float, MissionStatus]] = field(default_factory=list)
    failsafes: list[tuple[float, FailsafeEvent]] = field(default_factory=list)
    reports: list[SimulatorReport] = field(default_factory=list)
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

    def flight_mode(self) -> str:
        return self.flight[-1].flight_mode if self.flight else ""

    def mission_state(self, mission_id: str) -> str:
        """The newest state decision reported for ``mission_id`` ("" before any)."""
        with self.lock:
            return next(
                (m.state for _, m in reversed(self.missions) if m.mission_id == mission_id), ""
            )


@dataclass
class RunNumbers:
    """One run's measurements (s, on the one monotonic clock; counts)."""

    ground_cycles_late: int
    """Control's ground commands stamped after the carrier of the switch to manual before
    the first manual one: 0, or 1 when a cycle was under way as the carrier arrived."""
    ground_rc_to_command_s: float
    """The carrier's stamp -> control's first manual ground command's stamp."""
    ground_rc_to_frame_s: float
    """The carrier's stamp -> the first command frame with the sticks' values at the VCU."""
    ground_frames_late: int
    """Command frames the VCU received after the carrier's stamp before the sticks' first."""
    ground_flip_to_frame_s: float
    """The remote's flip published -> that frame at the VCU (the simulated receiver's SBUS
    frame, the gateway's 50 Hz publishing, control's cycle, the VCU bridge)."""
    resume_commit_s: float
    """The switch back's flip -> decision's new commit (a plan from where the car stands)."""
    resume_granted_s: float
    """The switch back's flip -> autonomy granted (``ModeStatus``)."""
    air_cycles_late: int
    """Control's flight setpoints stamped after the carrier of the switch to manual in the
    air before its first ``FlightSticks``."""
    air_rc_to_sticks_s: float
    """The carrier's stamp -> control's first ``FlightSticks``' stamp."""
    air_rc_to_override_s: float
    """The carrier's stamp -> the first RC_CHANNELS_OVERRIDE at the autopilot's side."""
    air_setpoints_late: int
    """SET_POSITION_TARGET_LOCAL_NED the autopilot received after the carrier's stamp before
    that override (the bridge streams them at 20 Hz on its own clock)."""
    air_flip_to_override_s: float
    """The remote's flip published -> that override at the autopilot."""
    loss_to_hold_s: float
    """The loss's ``RcInput`` stamp -> control's first ``ModeStatus`` in hold (its stamp)."""
    loss_to_land_s: float
    """The loss's ``RcInput`` stamp -> FlightCommand land reaching the autopilot (hover
    ``HOVER_S``, then straight down)."""
    loss_to_landed_s: float
    """The loss's ``RcInput`` stamp -> the autopilot reports it landed and disarmed."""
    mission_s: float
    """The mission sent -> "done"."""


class RiverStack:
    """The whole sim stack as processes (module docstring), the test's bus session, the taps
    and the simulated remote; ``start`` and ``stop`` (kills every process it started)."""

    def __init__(self, endpoint: str, directory: Path) -> None:
        self.endpoint = endpoint
        self.directory = directory
        self.seen = Seen()
        self.tap = CanTap()
        self.relay = MavlinkRelay()
        self.processes: list[subprocess.Popen[bytes]] = []
        self.bus: Bus | None = None
        self.remote: Remote | None = None
        self.runs = 0
        """Runs done (each goes to the other bank)."""

    def start(self) -> None:
        endpoint, directory, seen = self.endpoint, self.directory, self.seen
        self.processes.append(
            start_simulated_service(
                "services.sim",
                endpoint,
                directory,
                "--config",
                f"{PROFILE}/sim.toml",
                "--set",
                f"simulator.start_m=[{WEST[0]}, {WEST[1]}]",
                "--set",
                "simulator.autopilot.ekf_ready_delay_s=1.0",
            )
        )
        self.bus = bus = Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True)
        bus.subscribe(topics.SIM_REPORT, seen.reports.append)
        wait_until(lambda: seen.reports, 30.0, "the simulator's report")
        self.tap.attach(seen.reports[-1].can_channel)
        self.relay.attach(seen.reports[-1].mavlink_url)
        self.processes += [
            # The VCU bridge on the tap's pty, the FCS bridge on the relay's UDP port.
            start_simulated_service(
                "services.bridges.vcu_service",
                endpoint,
                directory,
                "--set",
                "can.interface='slcan'",
                "--set",
                f"can.channel='{self.tap.path}'",
            ),
            start_simulated_bridge(
                "services.bridges.fcs_service",
                endpoint,
                directory,
                "--set",
                "from_simulator=false",
                "--set",
                f"url='{self.relay.url}'",
            ),
            *(
                start_simulated_service(
                    f"services.{name}", endpoint, directory, "--config", f"{PROFILE}/{name}.toml"
                )
                for name in ("perception", "decision", "trajectory", "rc_gateway")
            ),
            start_simulated_service(
                "services.control",
                endpoint,
                directory,
                "--config",
                f"{PROFILE}/control.toml",
                # The runs judge the pilot, not the staleness failsafes: on two cores loaded
                # by other work (load average 10-17) perception's state stalled for 0.51-0.52
                # s, past the 0.5 s the other stack tests allow, and once the VCU's three
                # status streams (through the test's tap) for over 0.3 s: each a latched hold
                # mid-mission.
                "--set",
                "failsafes.state_timeout_s=1.0",
                "--set",
                "failsafes.vcu_fault_timeout_s=0.5",
            ),
        ]
        bus.subscribe(topics.SIM_TRUTH, seen.keeper(seen.truth))
        bus.subscribe(topics.CONTROL_MODE, seen.keeper(seen.modes))
        bus.subscribe(topics.BRIDGE_FLIGHT_STATE, seen.flight.append)
        bus.subscribe(topics.RC_INPUT, seen.keeper(seen.rc))
        bus.subscribe(topics.CONTROL_GROUND_COMMAND, seen.keeper(seen.commands))
        bus.subscribe(topics.CONTROL_FLIGHT_SETPOINT, seen.keeper(seen.setpoints))
        bus.subscribe(topics.CONTROL_FLIGHT_STICKS, seen.keeper(seen.sticks))
        bus.subscribe(topics.CONTROL_FAILSAFE, seen.keeper(seen.failsafes))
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
        self.remote = Remote(bus, ChannelMapping())

    def stop(self) -> list[int]:
        """Stop everything started; the processes' exit codes (0: a clean SIGTERM exit)."""
        if self.remote is not None:
            self.remote.close()
        if self.bus is not None:
            self.bus.close()
        codes = [stop_process(process) for process in reversed(self.processes)]
        self.tap.close()
        self.relay.close()
        return codes

    def logs(self) -> dict[str, str]:
        return {path.name: path.read_text()[-3000:] for path in self.directory.glob("*.log")}


def send_mission(bus: Bus, mission_id: str, goal: tuple[float, float, float]) -> MissionReply:
    """The mission to decision, retried while decision, trajectory or perception's first
    state are not up yet."""
    mission = Mission(mission_id=mission_id, waypoints_m=[goal])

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


def _carrier(seen: Seen, after_s: float) -> RcInput:
    """The first ``RcInput`` after ``after_s`` with the mode switch at manual."""
    found = seen.first_since(seen.rc, after_s, lambda r: r.mode_switch == "manual")
    assert found is not None
    return found[1]


def _resume(seen: Seen, remote: Remote, what: str) -> tuple[float, float]:
    """The switch back to auto (sticks centred, the car standing): one "resume", decision's
    plan from where the car stands, autonomy granted; the flip -> commit and -> grant (s)."""
    standing = seen.state()
    remote.move(StickStep(at_s=0.0, mode="auto"))
    back_s = remote.moved_s
    _, resume = seen.wait_first(seen.tasks, back_s, 5.0, f"{what}: control's resume")
    assert resume.action == "resume", resume
    commit_s, commit = seen.wait_first(seen.commits, back_s, 15.0, f"{what}: decision's commit")
    granted_s, granted = seen.wait_first(
        seen.modes, back_s, 10.0, f"{what}: autonomy granted", lambda m: m.mode == "autonomous"
    )
    assert granted.reason == "autonomous engaged on request", granted.reason
    assert [task.action for task in seen.since(seen.tasks, back_s)] == ["resume"]
    first = commit.trajectory.samples[0]
    offset_m = math.dist(first.position_m[:2], standing.position_m[:2])
    assert offset_m < START_TOLERANCE_M, (what, offset_m)
    assert abs(math.remainder(first.yaw_rad - standing.yaw_rad, math.tau)) < 0.1, what
    return commit_s - back_s, granted_s - back_s


def _stays_latched(seen: Seen, count: int = 5) -> None:
    """The next ``count`` ModeStatus (10 Hz: half a second) are all hold, latched."""
    before = len(seen.modes)
    wait_until(lambda: len(seen.modes) >= before + count, 5.0, f"{count} mode statuses")
    held = [m for _, m in seen.modes[before:]]
    assert all(m.mode == "hold" and m.is_failsafe_latched for m in held), held[-1]


def river_run(stack: RiverStack) -> RunNumbers:
    """One run across the river (module docstring); the next goes back."""
    assert stack.bus is not None and stack.remote is not None
    bus, seen, remote, tap, relay = stack.bus, stack.seen, stack.remote, stack.tap, stack.relay
    index = stack.runs
    stack.runs += 1
    goal = EAST if index % 2 == 0 else WEST
    way = 1.0 if goal[0] > seen.state().position_m[0] else -1.0  # +1 eastward, -1 westward
    mission_id = f"river{index}"
    what = f"run {index}"

    def across_m() -> float:
        """How far the vehicle is past the river's middle, the mission's way (m)."""
        return way * (seen.state().position_m[0] - sum(RIVER_X_M) / 2.0)

    sent_s = time.monotonic()
    send_mission(bus, mission_id, goal)
    seen.wait_first(
        seen.commits,
        sent_s,
        10.0,
        f"{what}: the first commit",
        lambda c: c.mission_id == mission_id,
    )
    engage(bus, seen)
    start = seen.state()
    wait_until(
        lambda: math.dist(seen.state().position_m[:2], start.position_m[:2]) > 4.0,
        20.0,
        f"{what}: the autonomous drive under way",
    )
    assert seen.mission_state(mission_id) == "driving"
    assert not seen.state().is_airborne

    # 1. The takeover on the ground, on the CAN wire.
    with seen.lock:
        commands_before = len(seen.commands)
    frames_before = len(tap.frames)
    remote.move(StickStep(at_s=0.0, mode="manual", throttle=THROTTLE, steering=STEERING))
    flipped_s = remote.moved_s
    arrived_s, first_manual = seen.wait_first(
        seen.commands,
        flipped_s,
        5.0,
        f"{what}: a manual ground command",
        lambda c: c.source == "manual",
    )
    carrier = _carrier(seen, flipped_s)
    with seen.lock:
        after = [c for _, c in seen.commands[commands_before:] if c.stamp_s > carrier.stamp_s]
    ground_cycles_late = [c.source for c in after].index("manual")
    assert ground_cycles_late <= 1, [c.source for c in after[:3]]
    assert first_manual.stamp_s >= carrier.stamp_s
    assert carrier.throttle > 0.3 and carrier.steering > 0.5
    ground_rc_to_command_s = first_manual.stamp_s - carrier.stamp_s

    def first_stick_frame() -> tuple[int, float] | None:
        frames = [f for f in tap.frames[frames_before:] if f.time_s > carrier.stamp_s]
        return next(
            ((late, f.time_s) for late, f in enumerate(frames) if is_stick_frame(f, carrier)), None
        )

    frames_late, stick_frame_s = cast(
        tuple[int, float], wait_until(first_stick_frame, 5.0, f"{what}: a stick frame on CAN")
    )
    frames = list(tap.frames[frames_before:])
    crossing = [f for f in frames if carrier.stamp_s < f.time_s < stick_frame_s]
    assert all(f.kind == "move" and not is_stick_frame(f, carrier) for f in crossing), crossing
    ground_rc_to_frame_s = stick_frame_s - carrier.stamp_s
    ground_flip_to_frame_s = stick_frame_s - flipped_s
    wait_until(lambda: seen.mission_state(mission_id) == "terminated", 5.0, f"{what}: terminated")
    assert [t.action for t in seen.since(seen.tasks, flipped_s)] == ["terminate"]

    # 2. The sticks turn the car clockwise, then stop it; every frame since is the sticks'.
    at_takeover = seen.state()
    wait_until(
        lambda: yaw_change_rad(seen.state(), at_takeover) < -TURN_RAD,
        10.0,
        f"{what}: the car turning right on the sticks",
    )
    turning_end_s = time.monotonic()
    on_sticks = [f for f in tap.frames[frames_before:] if stick_frame_s <= f.time_s < turning_end_s]
    strays = [f for f in on_sticks if f.kind == "move" and not is_stick_frame(f, carrier)]
    assert len(on_sticks) > 20 and not strays, (len(on_sticks), strays[:3])
    remote.move(StickStep(at_s=0.0, mode="manual"))
    wait_until(lambda: seen.speed_m_s() < STOPPED_M_S, 10.0, f"{what}: stopped on the sticks")
    assert seen.mode().mode == "manual"
    assert all(c.source == "manual" for c in seen.since(seen.commands, arrived_s))
    assert not seen.since(seen.commits, flipped_s), "decision committed after the takeover"

    # 3. The switch back: resume from here.
    resume_commit_s, resume_granted_s = _resume(seen, remote, f"{what} resume")
    wait_until(lambda: seen.mission_state(mission_id) == "driving", 5.0, f"{what}: driving again")

    # 4. The takeover over the river, on the MAVLink wire.
    def over_the_river() -> bool:
        assert seen.mode().mode == "autonomous", seen.mode().reason
        state = seen.state()
        return state.is_airborne and RIVER_X_M[0] + 2.0 < state.position_m[0] < RIVER_X_M[1] - 2.0

    wait_until(over_the_river, 60.0, f"{what}: the autonomous flight over the river")
    heading = seen.state().yaw_rad
    # Across, not along, the river: the pitch stick (forward) then flies it to the far bank.
    # The plan from the turned pose may cross at a slant (0.8 rad seen).
    assert way * math.cos(heading) > 0.5, f"{what}: heading {heading:.2f} rad across the river"
    with seen.lock:
        setpoints_before = len(seen.setpoints)
    with relay.lock:
        overrides_before, autopilot_setpoints_before = len(relay.overrides), len(relay.setpoints)
    remote.move(StickStep(at_s=0.0, mode="manual", pitch=PITCH))
    flipped_s = remote.moved_s
    sticks_s, sticks = seen.wait_first(seen.sticks, flipped_s, 5.0, f"{what}: control's sticks")
    carrier = _carrier(seen, flipped_s)
    assert carrier.pitch > 0.3 and sticks.stamp_s >= carrier.stamp_s
    with seen.lock:
        autonomous = [
            s for _, s in seen.setpoints[setpoints_before:] if carrier.stamp_s < s.stamp_s
        ]
    air_cycles_late = sum(1 for s in autonomous if s.stamp_s < sticks.stamp_s)
    assert air_cycles_late <= 1, air_cycles_late

    def first_override() -> tuple[float, tuple[int, ...]] | None:
        with relay.lock:
            return next(
                (o for o in relay.overrides[overrides_before:] if o[0] > carrier.stamp_s), None
            )

    override_s, channels = cast(
        tuple[float, tuple[int, ...]],
        wait_until(first_override, 5.0, f"{what}: an RC override at the autopilot"),
    )
    assert channels == stick_override(carrier), (channels, carrier)
    wait_until(lambda: seen.mission_state(mission_id) == "terminated", 5.0, f"{what}: terminated")
    assert [t.action for t in seen.since(seen.tasks, flipped_s)] == ["terminate"]
    wait_until(lambda: seen.flight_mode() == "LOITER", 5.0, f"{what}: LOITER on the sticks")
    wait_until(
        lambda: across_m() > (RIVER_X_M[1] - RIVER_X_M[0]) / 2.0 + LANDING_CLEARANCE_M,
        20.0,
        f"{what}: across the river on the pitch stick",
    )
    assert seen.state().is_airborne

    # 5. RC loss in manual in the air: hover, land, latched.
    with relay.lock:
        setpoints = relay.setpoints[autopilot_setpoints_before:]
        commands_before = len(relay.commands)
    air_setpoints_late = sum(1 for t in setpoints if carrier.stamp_s < t < override_s)
    assert air_setpoints_late <= 1, air_setpoints_late
    assert not [t for t in setpoints if t > override_s], "a setpoint after the sticks"
    collisions = seen.reports[-1].collision_count
    cut_s = time.monotonic()
    remote.move(remote.step, is_powered=False)
    lost = seen.wait_first(seen.rc, cut_s, 5.0, f"{what}: the loss", lambda r: not r.is_signal_ok)[
        1
    ]
    assert lost.loss_reason == "receiver failsafe flag"
    hold = seen.wait_first(seen.modes, cut_s, 5.0, f"{what}: hold", lambda m: m.mode == "hold")[1]
    assert hold.is_failsafe_latched
    wait_until(lambda: seen.flight_mode() == "BRAKE", 5.0, f"{what}: BRAKE")

    def land_sent() -> float | None:
        with relay.lock:
            return next(
                (
                    t
                    for t, command in relay.commands[commands_before:]
                    if command.command == mavlink.MAV_CMD_NAV_LAND
                ),
                None,
            )

    land_s = cast(float, wait_until(land_sent, HOVER_S + 5.0, f"{what}: LAND at the autopilot"))
    assert land_s - lost.stamp_s >= HOVER_S
    event = next(
        e for e in seen.since(seen.failsafes, cut_s) if e.kind == "rc_loss" and e.state == "raised"
    )
    assert (event.action, event.is_latched) == ("land", True)
    wait_until(
        lambda: not seen.state().is_airborne and not seen.flight[-1].is_armed,
        30.0,
        f"{what}: landed and disarmed",
    )
    landed_s = time.monotonic()
    _stays_latched(seen)
    assert seen.reports[-1].collision_count == collisions, seen.reports[-1].recent_events
    assert across_m() > (RIVER_X_M[1] - RIVER_X_M[0]) / 2.0, "landed in the river"

    # 6. Recovery, resume from the landing place, the mission done.
    remote.move(StickStep(at_s=0.0, mode="auto"))
    wait_until(
        lambda: seen.rc[-1][1].is_signal_ok and seen.rc[-1][1].mode_switch == "auto",
        5.0,
        f"{what}: the RC back, switch at auto",
    )
    # Flip to manual only once control has seen the switch at auto, or the flip can fall
    # between two of its cycles and be no edge at all: a mode status stamped more than two
    # cycles after the input was on the bus (one monotonic clock). Its reason is no sign: with
    # the latch held it did not always say "autonomous refused" (2 of 12 bench runs).
    auto_on_bus_s = time.monotonic()
    wait_until(
        lambda: seen.mode().stamp_s > auto_on_bus_s + 0.05,
        5.0,
        f"{what}: a control cycle after the switch at auto",
    )
    remote.move(StickStep(at_s=0.0, mode="manual"))
    takeover_s = remote.moved_s
    wait_until(lambda: seen.mode().mode == "manual", 5.0, f"{what}: manual (the latch cleared)")
    # The takeover tells decision "terminate" too (its mission is terminated already); that
    # may arrive after the ModeStatus, and must not be taken for the answer to the switch back.
    seen.wait_first(
        seen.tasks,
        takeover_s,
        5.0,
        f"{what}: the recovery's terminate",
        lambda t: t.action == "terminate",
    )
    _resume(seen, remote, f"{what} second resume")

    def finished() -> bool:
        assert seen.mode().mode == "autonomous", seen.mode().reason
        assert seen.mission_state(mission_id) not in ("failed", "terminated")
        return seen.mission_state(mission_id) == "done"

    wait_until(finished, 60.0, f"{what}: the mission done")
    end = seen.state()
    assert math.dist(end.position_m[:2], goal[:2]) < GOAL_TOLERANCE_M, end.position_m
    return RunNumbers(
        ground_cycles_late=ground_cycles_late,
        ground_rc_to_command_s=ground_rc_to_command_s,
        ground_rc_to_frame_s=ground_rc_to_frame_s,
        ground_frames_late=frames_late,
        ground_flip_to_frame_s=ground_flip_to_frame_s,
        resume_commit_s=resume_commit_s,
        resume_granted_s=resume_granted_s,
        air_cycles_late=air_cycles_late,
        air_rc_to_sticks_s=sticks.stamp_s - carrier.stamp_s,
        air_rc_to_override_s=override_s - carrier.stamp_s,
        air_setpoints_late=air_setpoints_late,
        air_flip_to_override_s=override_s - flipped_s,
        loss_to_hold_s=hold.stamp_s - lost.stamp_s,
        loss_to_land_s=land_s - lost.stamp_s,
        loss_to_landed_s=landed_s - lost.stamp_s,
        mission_s=time.monotonic() - sent_s,
    )


BASELINES_S = {
    "ground_rc_to_command_s": (CONTROL_CYCLE_S, "control cycle"),
    "ground_rc_to_frame_s": (WIRE_BOUND_S, "cycle + transport"),
    "air_rc_to_sticks_s": (CONTROL_CYCLE_S, "control cycle"),
    "air_rc_to_override_s": (WIRE_BOUND_S, "cycle + transport"),
    "loss_to_land_s": (HOVER_S, "hover"),
}
"""What a latency is judged against (s), where a bound makes sense: the switch to manual must
reach control's commands within one cycle and the wire within ``WIRE_BOUND_S``; the landing
after an RC loss comes after the hover."""


def _shown(name: str, value: float) -> str:
    """A measurement as the table shows it: times (names ending in ``_s``) in ms."""
    return f"{value * 1e3:.1f} ms" if name.endswith("_s") else f"{value:g}"


def summary(runs: list[RunNumbers]) -> str:
    """A table of every measurement over ``runs``: worst, median, best, and the baseline."""
    lines = [f"{'what':<26} {'worst':>10} {'median':>10} {'best':>10}  baseline (of {len(runs)})"]
    for column in fields(RunNumbers):
        values = [getattr(run, column.name) for run in runs]
        baseline = BASELINES_S.get(column.name)
        against = f"{_shown(column.name, baseline[0])} {baseline[1]}" if baseline else ""
        worst, median, best = (
            _shown(column.name, value)
            for value in (max(values), statistics.median(values), min(values))
        )
        lines.append(f"{column.name:<26} {worst:>10} {median:>10} {best:>10}  {against}")
    return "\n".join(lines)
