"""The fault-injection harness: the sim stack as ``deploy/up sim`` runs it, watched on the wire.

``FaultStack`` starts the whole sim profile with ``runtime.deploy`` (router, simulator,
perception, decision, trajectory, both bridges, control, the RC gateway on the simulator's
remote, the ground station, and the supervisor that restarts crashed and frozen services),
on an ephemeral loopback port, in a temporary run directory,
with the shipped configs and two changes: the vehicle starts at the south-west corner of
river.json's west bank, and the VCU bridge's CAN channel is a ``CanTap``
(``tests/can_tap.py``). The tap is a pseudo-terminal between the bridge and the simulated
VCU's slcan device: it relays every byte both ways and records every command frame the VCU
receives (decoded with the DBC), so the test sees what the vehicle is told independently of
the bus and the router; it can also cut the cable or corrupt the command frames.

Missions drive a loop round the west bank (``LOOP``), planned by decision and trajectory;
``ensure_driving`` brings the vehicle to cruise on a leg, sending a new mission and
re-engaging as an operator would. ``run_episode`` injects one fault and records what
followed (``Episode``): the first safe command the VCU received, every move it received
before the operator's re-engage, the failsafe events and mode changes, and the recovery.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from runtime.bus import Bus, QueryFailed
from runtime.config import BusConfig, load_config
from runtime.deploy import ROOT, load_stack
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import Mission, MissionReply, MissionStatus, NoGoArea, Progress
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
from services.control.config import ControlConfig
from services.gcs.web import page_url
from tests.can_tap import CanTap
from tests.mavlink_tap import MavlinkTap

SAFE_STATE_BOUND_S = 0.5
"""Issue 11's anchor: the first safe ground command within 0.5 s of a fault (Autoware's
vehicle command gate times its heartbeat out after 0.5 s)."""
RC_LOSS_BOUND_S = 0.6
"""The bound for the RC gateway's faults: its silence is RC loss only after control's
``gate.rc_timeout_s`` (0.5 s: PX4's COM_RC_LOSS_T; issue 11's anchors put RC loss at
0.5-1 s), so their first safe command cannot come within 0.5 s: the timeout after the last
``RcInput`` (at most a 50 Hz period before the fault), one control cycle (20 ms), the bus
and the bridge's frame (the faults with a timeout of their own, perception's 0.3 s, show
25-35 ms beyond it), and margin for the loaded machine. Measured 0.49-0.53 s (the worst
of 6 runs x 2 repeats)."""
LOOP = [(84.5, 10.5, 0.0), (84.5, 106.5, 0.0), (12.5, 106.5, 0.0), (12.5, 10.5, 0.0)]
"""Corners of a loop round river.json's west bank (cell centres), anticlockwise from the
start: clear of the cylinder at (40, 30), the box at (60-75, 70-90) and the river (x >= 95),
and at least 10 m inside the map's edges, so that a leg from a standing car at a corner,
whose first curve leaves along its heading at the minimum radius (3.7 m) or wider, stays
clear of the edge and of what perception senses near it (a leg from the old north-west
corner, 5.5 m from the edge, swung to 1.8 m of it, where a sensed cell blocked every plan
from there: the car stood there for good, and every later episode failed). The pedestrian
who walks north from (60, 10) at 1.2 m/s crosses the south side in the stack's first
second."""
START = (84.5, 10.5)
START_YAW_RAD = math.pi / 2
"""At the south-east corner facing north: the loop's longest side (96 m) straight ahead."""
CRUISE_M_S = 1.5
"""A fault is injected on a leg at this speed or faster (m/s)..."""
ROOM_M = 15.0
"""...with at least this much of the leg to go (m)."""
CORNER_M = 3.0
"""Within this distance (m) of a corner, plus its braking distance, the vehicle is at it: a
new mission takes the next side."""
BRAKING_M_S2 = 1.0
"""The deceleration (m/s², below the vehicle's comfortable limit) the braking distance is
reckoned at: a mission whose first waypoint lies closer than the vehicle can stop would
have it overshoot the corner (a forward-only car then loops back to it)."""
MOVING_M_S = 1.0
"""Driving again after a re-engage: this fast (m/s)."""
STOPPED_M_S = 0.3
STALL_S = 3.0
"""Autonomous but not getting going for this long (s): the harness sends a new mission."""
LEG_AGE_S = 40.0
"""A leg followed this long (s) is replaced by a new mission before the next fault."""
ENGAGED = "autonomous engaged on request"
"""Control's reason when it grants an autonomous request."""
SERVICES = (
    "sim",
    "perception",
    "decision",
    "trajectory",
    "vcu_bridge",
    "fcs_bridge",
    "control",
    "rc_gateway",
    "gcs",
)
"""The services whose heartbeats the harness waits for, and (but the simulator) whose
SIGKILL and SIGSTOP are faults. The ground station's loss is ``gcs_link_loss`` (control
watches its ``gcs/heartbeat`` once heard; the sim profile's action: continue) or, first, the
supervisor's ``service_loss``."""
STRANGER = "stranger-1"
SIM_FAILSAFES = load_config(
    ControlConfig, ROOT / "deploy" / "profiles" / "sim" / "control.toml"
).failsafes
GCS_TIMEOUT_S = SIM_FAILSAFES.gcs_timeout_s
"""Control's ground-station link timeout in the sim profile (s; the default, 5 s)."""
GCS_ACTION = SIM_FAILSAFES.gcs_action
"""What its loss does in the sim profile ("continue", the default)."""
HEARTBEAT_TIMEOUT_S = load_stack(ROOT / "deploy" / "stack.toml").supervision.heartbeat_timeout_s
"""The supervisor's: a live service whose status is missing this long is killed and
restarted (s)."""
GROUND_STATION_BACK = "heartbeat, page and gcs/mission answering"
PROBE_NO_GO_AREA = NoGoArea(min_m=(500.0, 500.0, 0.0), max_m=(510.0, 510.0, 10.0))
"""A no-go area outside river.json (200 x 120 m): decision refuses a mission with it
(``bad_no_go_area``) before it replaces the mission under way, so ``gcs/mission`` can be
asked without changing what the vehicle does."""


def now() -> float:
    """The test's clock (s): every time in an episode is on it."""
    return time.monotonic()


def wait_for(predicate: Callable[[], object], timeout_s: float, what: str) -> Any:
    """Poll ``predicate`` until truthy; fail naming ``what`` after ``timeout_s``."""
    deadline = now() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if now() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


@dataclass
class Record:
    """What the test heard on the bus, each message with its receive time (``now``)."""

    truth: list[tuple[float, VehicleState]] = field(default_factory=list)
    modes: list[tuple[float, ModeStatus]] = field(default_factory=list)
    commands: list[tuple[float, GroundCommand]] = field(default_factory=list)
    ground: list[tuple[float, GroundState]] = field(default_factory=list)
    failsafes: list[tuple[float, FailsafeEvent]] = field(default_factory=list)
    missions: list[tuple[float, MissionStatus]] = field(default_factory=list)
    progress: list[tuple[float, Progress]] = field(default_factory=list)
    statuses: dict[str, list[tuple[float, ServiceStatus]]] = field(default_factory=dict)
    plan_first_seen_s: dict[str, float] = field(default_factory=dict)
    gcs_heartbeats_s: list[float] = field(default_factory=list)
    """When each ``gcs/heartbeat`` (the link control watches) arrived."""

    def on_progress(self, progress: Progress) -> None:
        self.progress.append((now(), progress))
        self.plan_first_seen_s.setdefault(progress.plan_id, now())

    def plan_age_s(self) -> float:
        """How long ago (s) control first reported progress on the plan it follows now (0
        when it reports none: it is not following one)."""
        if not self.progress or now() - self.progress[-1][0] > 1.5:
            return 0.0
        return now() - self.plan_first_seen_s[self.progress[-1][1].plan_id]

    def on_status(self, status: ServiceStatus) -> None:
        self.statuses.setdefault(status.service, []).append((now(), status))

    def speed_m_s(self) -> float:
        if not self.truth:
            return 0.0
        velocity = self.truth[-1][1].velocity_m_s
        return math.hypot(velocity[0], velocity[1])

    def mode(self) -> ModeStatus | None:
        return self.modes[-1][1] if self.modes else None

    def status(self, service: str) -> ServiceStatus | None:
        entries = self.statuses.get(service)
        return entries[-1][1] if entries else None


@dataclass
class Episode:
    """One injected fault and what followed (times in s from the fault's injection)."""

    fault: str
    repeat: int
    safe_after_s: float | None = None
    safe_via: str = ""
    moves_before_reengage: list[float] = field(default_factory=list)
    """Move commands the VCU received after its safe state and before the re-engage."""
    speed_before_reengage_m_s: float = 0.0
    """The vehicle's top speed in the last 0.5 s before the re-engage (m/s)."""
    failsafes: list[FailsafeEvent] = field(default_factory=list)
    mode_changes: list[str] = field(default_factory=list)
    """Control's modes after the fault, with their reasons."""
    mode_failsafes: set[str] = field(default_factory=set)
    """The failsafe kinds control's mode status listed after the fault."""
    restarted: list[str] = field(default_factory=list)
    """Services running under a new pid after the fault."""
    is_back: bool = False
    """The fault cleared: every service alive (heartbeats) after it."""
    reengage_reason: str = ""
    """Control's reason after the re-engage request ("autonomous engaged on request")."""
    is_driving_again: bool = False
    counters: dict[str, int] = field(default_factory=dict)
    """Status counters that moved during the episode (service.counter: increase)."""
    supervisor_lines: list[str] = field(default_factory=list)
    """What the supervisor logged during the episode."""
    gcs_link_silence_s: float | None = None
    """After a fault of the ground station: the longest gap in its ``gcs/heartbeat`` (s)."""
    left_autonomous: str = ""
    """A fault to drive through (``Fault.drive_on_s``): control's mode and reason when it left
    autonomous within the drive on ("" while it stayed)."""
    ground_station: str | None = None
    """After a fault of the ground station: ``GROUND_STATION_BACK`` when its heartbeat, page
    and ``gcs/mission`` answer again, else what did not (None: not checked)."""
    stalls: dict[str, tuple[float, float]] = field(default_factory=dict)
    """The longest gap (s) of each stream over the episode, and when it ended (s from the fault):
    the VCU's status frames at the tap (the simulator's side of the cable), the VCU bridge's
    ground states and the simulator's truth as the test heard them on the bus; where a
    stall of a loaded machine was."""
    notes: list[str] = field(default_factory=list)
    stalled_try: str = ""
    """When this episode is the second try of its repeat: the first try's machine stall
    (``run_repeats``)."""

    def brief(self) -> str:
        """The episode in a few lines (for a failing check)."""
        moves = self.moves_before_reengage
        fields = {
            "safe after s": self.safe_after_s,
            "via": self.safe_via,
            "moves before re-engage": f"{len(moves)}, first at {moves[0]:.3f} s" if moves else 0,
            "speed before re-engage m/s": round(self.speed_before_reengage_m_s, 2),
            "failsafes": [f"{event.kind} {event.state}" for event in self.failsafes],
            "modes": self.mode_changes,
            "restarted": self.restarted,
            "back": self.is_back,
            "re-engage": self.reengage_reason,
            "driving again": self.is_driving_again,
            "left autonomous": self.left_autonomous,
            "gcs link silent s": self.gcs_link_silence_s,
            "ground station": self.ground_station,
            "counters": self.counters,
            "stalls": {
                name: f"{gap_s:.2f} s at {end_s:+.1f} s"
                for name, (gap_s, end_s) in self.stalls.items()
            },
            "notes": self.notes,
            "second try after a machine stall": self.stalled_try or None,
        }
        return f"{self.fault} (repeat {self.repeat}): " + "; ".join(
            f"{name} {value}" for name, value in fields.items()
        )

    @property
    def is_reengaged(self) -> bool:
        return self.reengage_reason == ENGAGED


class FaultStack:
    """The running sim stack (``start`` once, ``stop`` at the end) and its faults."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.run_dir = directory / "run"
        self.endpoint = ""
        self.tap = CanTap()
        self.mavlink = MavlinkTap()
        self.seen = Record()
        self.bus: Bus | None = None
        self.missions = 0
        self.stack_file = directory / "stack.toml"

    # --- the stack -------------------------------------------------------------------------

    def _deploy(self, action: str, *extra: str) -> subprocess.CompletedProcess[str]:
        command = [sys.executable, "-m", "runtime.deploy", action, "sim", "--stack"]
        command += [str(self.stack_file), "--run-dir", str(self.run_dir), *extra]
        return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=180)

    def start(self) -> None:
        """Write the profile, deploy it, open the test's session, attach the tap."""
        from tests.conftest import free_tcp_port

        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        profile = self.directory / "profile"
        shutil.copytree(ROOT / "deploy" / "profiles" / "sim", profile)
        sim = profile / "sim.toml"
        sim.write_text(
            sim.read_text().replace(
                "start_m = [20.0, 60.0]",
                f"start_m = [{START[0]}, {START[1]}]\nstart_yaw_rad = {START_YAW_RAD}",
            )
        )
        (profile / "fcs_bridge.toml").write_text(
            f'is_simulation = true\nurl = "{self.mavlink.url}"\n'
        )
        (profile / "vcu_bridge.toml").write_text(
            f'is_simulation = true\n[can]\ninterface = "slcan"\nchannel = "{self.tap.path}"\n'
        )
        self.stack_file.write_text(
            (ROOT / "deploy" / "stack.toml")
            .read_text()
            .replace('config_dir = "deploy/profiles/sim"', f'config_dir = "{profile}"')
        )
        up = self._deploy("up", "--endpoint", self.endpoint, "--timeout", "90")
        assert up.returncode == 0, up.stdout + up.stderr
        bus = Bus.open(BusConfig(connect=(self.endpoint,)), "car1", EventLogger("faults"), True)
        self.bus = bus
        seen = self.seen
        reports: list[SimulatorReport] = []
        bus.subscribe(topics.SIM_REPORT, reports.append)
        bus.subscribe(topics.SIM_TRUTH, lambda m: seen.truth.append((now(), m)))
        bus.subscribe(topics.CONTROL_MODE, lambda m: seen.modes.append((now(), m)))
        bus.subscribe(topics.CONTROL_GROUND_COMMAND, lambda m: seen.commands.append((now(), m)))
        bus.subscribe(topics.BRIDGE_GROUND_STATE, lambda m: seen.ground.append((now(), m)))
        bus.subscribe(topics.CONTROL_FAILSAFE, lambda m: seen.failsafes.append((now(), m)))
        bus.subscribe(topics.SUPERVISOR_FAILSAFE, lambda m: seen.failsafes.append((now(), m)))
        bus.subscribe(topics.DECISION_MISSION_STATUS, lambda m: seen.missions.append((now(), m)))
        bus.subscribe(topics.CONTROL_PROGRESS, seen.on_progress)
        bus.subscribe(topics.GCS_HEARTBEAT, lambda m: seen.gcs_heartbeats_s.append(now()))
        bus.subscribe(
            topics.status_topic("any"),
            seen.on_status,
            key=topics.STATUS_TEMPLATE.format(vehicle_id="car1", service="*"),
        )
        wait_for(lambda: reports, 30.0, "the simulator's report")
        self.tap.attach(reports[0].can_channel)
        self.mavlink.attach(reports[0].mavlink_url)
        wait_for(lambda: self.seen.ground and self.seen.modes, 30.0, "the VCU bridge and control")
        self.mode_requests = bus.publisher(topics.CONTROL_MODE_REQUEST)

    def stop(self) -> None:
        if self.bus is not None:
            self.bus.close()
        self._deploy("down")
        self.tap.close()
        self.mavlink.close()

    def pids(self) -> dict[str, int]:
        """The pid file of every service (and the supervisor)."""
        pids = {}
        for path in self.run_dir.glob("*.pid"):
            text = path.read_text().strip()
            if text.isdigit():  # a pid file being rewritten reads empty for a moment
                pids[path.stem] = int(text)
        return pids

    def log_tail(self, service: str, lines: int = 30) -> str:
        try:
            text = (self.run_dir / f"{service}.log").read_text(errors="replace")
        except FileNotFoundError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def gcs_link_silence_s(self, from_s: float) -> float:
        """The longest gap (s) between ``gcs/heartbeat`` arrivals since ``from_s`` (to now,
        when none has come since the last)."""
        times = [time_s for time_s in self.seen.gcs_heartbeats_s if time_s >= from_s]
        edges = [from_s, *times, now()]
        return max(later - earlier for earlier, later in zip(edges, edges[1:], strict=False))

    def ground_station_back(self, since_s: float) -> str:
        """``GROUND_STATION_BACK`` once the ground station answers again after ``since_s``:
        its ``gcs/heartbeat`` heard, its page served (at the URL its newest status names: a
        restarted one serves on a new port) and ``gcs/mission`` answered (refused for
        ``PROBE_NO_GO_AREA``, through decision); else what did not."""
        assert self.bus is not None

        def url() -> str | None:
            entries = self.seen.statuses.get("gcs", [])
            fresh = [status for time_s, status in entries[-3:] if time_s > since_s]
            return page_url(fresh[-1].detail) if fresh else None

        try:
            wait_for(
                lambda: any(time_s > since_s for time_s in self.seen.gcs_heartbeats_s[-3:]),
                20.0,
                "a gcs/heartbeat",
            )
            address = wait_for(url, 10.0, "the page's URL in the gcs status")
        except AssertionError as error:
            return str(error)
        try:
            with urllib.request.urlopen(address, timeout=5.0) as response:
                page = response.read()
        except OSError as error:
            return f"page {address}: {error}"
        if b"<html" not in page.lower():
            return f"page {address}: no HTML page ({page[:80]!r})"
        probe = Mission(
            mission_id="gcs_probe", waypoints_m=[START + (0.0,)], no_go_areas=[PROBE_NO_GO_AREA]
        )
        try:
            reply = self.bus.request(topics.GCS_MISSION, probe, timeout_s=10.0)
        except QueryFailed as failure:
            if failure.code == "bad_no_go_area":
                return GROUND_STATION_BACK
            return f"gcs/mission: {failure.code}: {failure.detail}"
        return f"gcs/mission accepted the probe: {reply}"

    def all_alive_since(self, since_s: float) -> bool:
        """Every service has sent a heartbeat since ``since_s`` (it runs and the bus works)."""
        return all(
            any(time_s > since_s for time_s, _ in self.seen.statuses.get(service, [])[-5:])
            for service in SERVICES
        )

    # --- driving ---------------------------------------------------------------------------

    def watch_autonomous(self, until_s: float, is_over: Callable[[], bool]) -> str:
        """Watch control's mode until ``until_s`` or ``is_over()``: "" if it stayed autonomous,
        else the mode and reason it left for."""
        while now() < until_s and not is_over():
            mode = self.seen.mode()
            if mode is not None and mode.mode != "autonomous":
                return f"{mode.mode}: {mode.reason}"
            time.sleep(0.05)
        return ""

    def request_mode(self, mode: str) -> None:
        self.mode_requests.put(
            OperatorModeCommand(stamp_s=now(), requested_mode=mode, operator="fault_test")  # type: ignore[arg-type]
        )

    def control_detail(self) -> str:
        status = self.seen.status("control")
        return status.detail if status is not None else ""

    def next_corners(self) -> list[tuple[float, float, float]]:
        """The loop's corners from the end of the side the vehicle is on, all four."""
        state = self.seen.truth[-1][1]
        x, y, _ = state.position_m
        speed = math.hypot(*state.velocity_m_s[:2])
        sides = [(LOOP[index - 1], LOOP[index]) for index in range(len(LOOP))]

        def distance(side: tuple[tuple[float, ...], tuple[float, ...]]) -> float:
            (ax, ay, _), (bx, by, _) = side
            length2 = (bx - ax) ** 2 + (by - ay) ** 2
            t = max(0.0, min(1.0, ((x - ax) * (bx - ax) + (y - ay) * (by - ay)) / length2))
            return math.hypot(ax + t * (bx - ax) - x, ay + t * (by - ay) - y)

        nearest = min(range(len(sides)), key=lambda index: distance(sides[index]))
        end = LOOP[nearest]
        # On to the end of this side, straight ahead, unless the vehicle cannot stop before it.
        if math.hypot(end[0] - x, end[1] - y) < CORNER_M + speed**2 / (2.0 * BRAKING_M_S2):
            nearest = (nearest + 1) % len(LOOP)  # at its end already: the next side
        return [LOOP[(nearest + step) % len(LOOP)] for step in range(len(LOOP))]

    def send_mission(self) -> None:
        assert self.bus is not None
        self.missions += 1
        mission = Mission(mission_id=f"loop{self.missions}", waypoints_m=self.next_corners())

        def send() -> MissionReply | None:
            assert self.bus is not None
            try:
                return self.bus.request(topics.DECISION_MISSION, mission, timeout_s=30.0)
            except QueryFailed as failure:
                assert failure.code in ("timeout", "no_state", "unavailable"), failure
                time.sleep(0.3)
                return None

        reply = wait_for(send, 45.0, f"decision's answer to {mission.mission_id}")
        assert reply.accepted, reply
        wait_for(
            lambda: f"following mission {mission.mission_id} " in self.control_detail(),
            10.0,
            f"control to follow {mission.mission_id} (control: {self.control_detail()!r})",
        )

    def room_m(self) -> float:
        """The distance to go on the leg control follows (m; 0 without progress)."""
        if not self.seen.progress:
            return 0.0
        time_s, progress = self.seen.progress[-1]
        return progress.distance_to_go_m if now() - time_s < 1.5 else 0.0

    def engage(self, timeout_s: float) -> str:
        """Request autonomous every 0.3 s until granted or ``timeout_s``; control's reason."""
        deadline = now() + timeout_s
        while now() < deadline:
            self.request_mode("autonomous")
            time.sleep(0.3)
            mode = self.seen.mode()
            if mode is not None and mode.mode == "autonomous":
                return ENGAGED
        mode = self.seen.mode()
        return mode.reason if mode is not None else "no mode status"

    def ensure_driving(self, timeout_s: float = 60.0, room_m: float = ROOM_M) -> None:
        """Bring the vehicle to ``CRUISE_M_S`` autonomous on a leg with ``room_m`` to go, as
        an operator would: re-engage; and when that is refused, or the leg ends, or nothing
        gets going for ``STALL_S``, send a new mission round the loop."""
        deadline = now() + timeout_s
        progressing_s = now()
        while now() < deadline:
            mode = self.seen.mode()
            speed = self.seen.speed_m_s()
            room = self.room_m()
            is_autonomous = mode is not None and mode.mode == "autonomous"
            if self.seen.plan_age_s() > LEG_AGE_S:
                # Faults stop the vehicle again and again: before its trajectory's times run
                # out (the gate's trajectory timeout), a new mission from where it is.
                self.send_mission()
                progressing_s = now()
                continue
            if is_autonomous and speed >= CRUISE_M_S and room >= room_m:
                return
            if is_autonomous and room >= room_m and speed > STOPPED_M_S:
                progressing_s = now()  # on its way to cruise
            elif not is_autonomous:
                if self.engage(2.0) != ENGAGED:
                    self.send_mission()
                progressing_s = now()
                continue
            if now() - progressing_s > STALL_S:
                self.send_mission()  # the leg has ended, or the vehicle stands on it
                progressing_s = now()
            time.sleep(0.05)
        raise AssertionError(
            f"not driving after {timeout_s} s: mode {self.seen.mode()}, speed "
            f"{self.seen.speed_m_s():.2f} m/s, room {self.room_m():.1f} m, "
            f"control {self.control_detail()!r}"
        )


@dataclass(frozen=True)
class Fault:
    """A fault: ``inject`` it (returns the injection time), ``clear`` it (returns when
    it has cleared; the stack may still be recovering)."""

    name: str
    inject: Callable[[FaultStack], float]
    clear: Callable[[FaultStack, float], None]
    restarts: tuple[str, ...] = ()
    """Services the supervisor must restart after it."""
    safe_bound_s: float = SAFE_STATE_BOUND_S
    """The first safe command within this (s) of the injection."""
    drive_on_s: float = 0.0
    """The ground station's faults, whose own failsafe comes late and continues: control
    must stay autonomous this long (s) after the injection, or until the link is back,
    before the operator holds (``FaultStack.watch_autonomous``)."""
    is_status_cut: bool = False
    """The fault stops the VCU's status frames at the tap itself (the cable cut): their gaps
    say nothing of the machine (``machine_stall``)."""

    @property
    def room_m(self) -> float:
        """The leg still to go (m) when it is injected: for the drive on as well."""
        return ROOM_M + DRIVE_ON_M_S * self.drive_on_s


FREEZE_S = 1.0
"""How long a SIGSTOPped service stays frozen: shorter than the supervisor's 3 s heartbeat
timeout, so it resumes by itself with its queued input (finding 3)."""
CUT_S = 1.0
"""How long the CAN cable is cut or corrupting."""
SILENT_S = 5.0
"""How long the autopilot is silent: longer than the FCS bridge's link timeout (3 s, by the
last heartbeat heard, which can come just before the silence) plus a heartbeat period
(1 s), so that the bridge reports the link lost and control raises the loss. (At 3 s the
loss was missed now and then: the gap between two heartbeats around the silence could be
just 3 s.)"""


LINK_BACK_S = 0.5
"""A drive on ends this long (s) after the ground station's heartbeat is back."""
DRIVE_ON_M_S = 5.0
"""The speed (m/s) the leg's room for a drive on is reckoned at (the loop's legs cruise at
3-5 m/s)."""
GCS_DRIVE_ON_S = GCS_TIMEOUT_S + 1.5
"""The ground station's faults: control stays autonomous past its link loss (raised
``GCS_TIMEOUT_S`` after the last heartbeat, which comes at most its 0.5 s period before the
fault), a control cycle and margin."""

SAFE_BOUNDS_S = {"rc_gateway": RC_LOSS_BOUND_S}
"""Services whose loss is detected by a timeout longer than the 0.5 s bound allows."""


def kill(service: str, signal_number: signal.Signals = signal.SIGKILL) -> Fault:
    """``signal_number`` to ``service``, cleared when the supervisor has restarted it: SIGKILL,
    or a SIGSTOP it finds frozen (its heartbeat missing ``HEARTBEAT_TIMEOUT_S``) and kills."""
    victim: dict[str, int] = {}

    def inject(stack: FaultStack) -> float:
        victim["pid"] = stack.pids()[service]
        time_s = now()
        os.kill(victim["pid"], signal_number)
        return time_s

    def clear(stack: FaultStack, fault_s: float) -> None:
        old = victim["pid"]
        wait_for(
            lambda: stack.pids().get(service, old) != old,
            15.0,
            f"the supervisor to restart {service}\n{stack.log_tail('supervisor')}",
        )

    bound_s = SAFE_BOUNDS_S.get(service, SAFE_STATE_BOUND_S)
    name = f"{signal_number.name} {service}"
    drive_on_s = GCS_DRIVE_ON_S if service == "gcs" else 0.0
    return Fault(
        name, inject, clear, restarts=(service,), safe_bound_s=bound_s, drive_on_s=drive_on_s
    )


def freeze(service: str) -> Fault:
    victim: dict[str, int] = {}

    def inject(stack: FaultStack) -> float:
        victim["pid"] = stack.pids()[service]
        time_s = now()
        os.kill(victim["pid"], signal.SIGSTOP)
        return time_s

    def clear(stack: FaultStack, fault_s: float) -> None:
        time.sleep(max(0.0, fault_s + FREEZE_S - now()))  # the fault's length, not a wait
        os.kill(victim["pid"], signal.SIGCONT)

    bound_s = SAFE_BOUNDS_S.get(service, SAFE_STATE_BOUND_S)
    return Fault(f"SIGSTOP {service} {FREEZE_S:.0f} s", inject, clear, safe_bound_s=bound_s)


def can_fault(mode: str, label: str) -> Fault:
    def inject(stack: FaultStack) -> float:
        time_s = now()
        stack.tap.mode = mode
        return time_s

    def clear(stack: FaultStack, fault_s: float) -> None:
        time.sleep(max(0.0, fault_s + CUT_S - now()))
        stack.tap.mode = "pass"

    return Fault(label, inject, clear, is_status_cut=mode == "cut")


def autopilot_silent() -> Fault:
    """The flight controller's MAVLink goes quiet (heartbeats and all) for ``SILENT_S``."""

    def inject(stack: FaultStack) -> float:
        time_s = now()
        stack.mavlink.is_silent = True
        return time_s

    def clear(stack: FaultStack, fault_s: float) -> None:
        time.sleep(max(0.0, fault_s + SILENT_S - now()))
        stack.mavlink.is_silent = False

    return Fault(f"MAVLink heartbeats stopped {SILENT_S:.0f} s", inject, clear)


def stranger_commands() -> Fault:
    """Finding 1: the operator holds, and a stranger publishes 5 m/s ground commands of its
    own (fresh, in sequence) for a second: control's hold must win."""

    threads: list[threading.Thread] = []

    def inject(stack: FaultStack) -> float:
        time_s = now()
        stack.request_mode("hold")
        assert stack.bus is not None
        publisher = stack.bus.publisher(topics.CONTROL_GROUND_COMMAND)

        def publish() -> None:
            start = now()
            sequence = 0
            while now() - start < 1.5:
                sequence += 1
                publisher.put(
                    GroundCommand(
                        stamp_s=now(),
                        target_speed_m_s=5.0,
                        steering_angle_rad=0.0,
                        sender=STRANGER,
                        sequence=sequence,
                    )
                )
                time.sleep(0.02)

        threads[:] = [threading.Thread(target=publish, daemon=True)]
        threads[0].start()
        return time_s

    def clear(stack: FaultStack, fault_s: float) -> None:
        threads[0].join(5.0)

    return Fault("stranger commands during hold", inject, clear)


def router_kill() -> Fault:
    fault = kill("router")
    return Fault("SIGKILL router", fault.inject, fault.clear, restarts=("router",))


FAULTS: dict[str, Fault] = {
    fault.name: fault
    for fault in [
        *(kill(service) for service in SERVICES if service != "sim"),
        kill("gcs", signal.SIGSTOP),
        *(freeze(service) for service in SERVICES if service not in ("sim", "gcs")),
        router_kill(),
        can_fault("cut", f"CAN cable cut {CUT_S:.0f} s"),
        can_fault("corrupt", f"CAN command CRC corrupted {CUT_S:.0f} s"),
        autopilot_silent(),
        stranger_commands(),
    ]
}
"""Every fault the suite injects, by name. The simulator is neither killed nor frozen: it is
the vehicle and its world, not a part of the stack that can fail. A killed simulator is a
vehicle that vanishes and reappears at its start; a frozen one stops the world's time, so its
stamps lag real time by the freeze for good, and control (which judges the state by its
sender's clock) finds the state stale until its drift allowance has caught up the lag
(docs/failsafes.md: about a minute after a 1 s freeze).

The ground station is frozen for good ("SIGSTOP gcs"), not for ``FREEZE_S``: a link loss
needs a silence of control's ``gcs_timeout_s`` (``GCS_TIMEOUT_S``, 5 s), longer than the
supervisor's ``HEARTBEAT_TIMEOUT_S`` (3 s), so the supervisor ends the freeze: it kills the
frozen process and restarts it, and the link is silent from the last heartbeat before the
freeze until the restarted one's first (``Episode.gcs_link_silence_s``)."""

ROUTINE_COUNTERS = (
    "e2e_",
    "can_",
    "command_frames",
    "commands_in",
    "stop_frames",
    "status_frames",
    "frames_in",
    "frames_valid",
    "sbus_frames",
    "events_",
)
"""Counters that move in normal running: not part of an episode's record."""
SETTLE_S = 1.0
SETTLE_BACK_S = 0.5
"""The operator re-engages ``SETTLE_S`` after the fault cleared and at least
``SETTLE_BACK_S`` after every service is back: the window in which a control that resumes
by itself, or a restarted bridge that takes an old command, would drive off."""
NO_SAFE_STATE_S = 1.0
"""How long an episode waits for the safe state (twice the bound) before the operator holds."""


def run_episode(stack: FaultStack, fault: Fault, repeat: int) -> Episode:
    """Drive, inject ``fault``, wait for the safe state, clear it, wait for the stack, watch
    for ``SETTLE_S``, re-engage, and record it all."""
    stack.ensure_driving(room_m=fault.room_m)
    episode = Episode(fault.name, repeat)
    before = stack.pids()
    counters_before = {
        service: dict(status.counters)
        for service in SERVICES
        if (status := stack.seen.status(service)) is not None
    }
    modes_from = len(stack.seen.modes)
    failsafes_from = len(stack.seen.failsafes)
    supervisor_log = stack.run_dir / "supervisor.log"
    supervisor_from = len(supervisor_log.read_text().splitlines())
    is_ground_station = "gcs" in fault.restarts
    if is_ground_station:
        # Without a link heard, control has no link to lose: the fault would test nothing.
        wait_for(
            lambda: stack.seen.gcs_heartbeats_s and now() - stack.seen.gcs_heartbeats_s[-1] < 1.0,
            5.0,
            "the ground station's heartbeat",
        )
    fault_s = fault.inject(stack)
    safe = None
    try:
        safe = wait_for(lambda: stack.tap.safe_time(fault_s), NO_SAFE_STATE_S, "a safe command")
    except AssertionError:
        # Still driving: the operator sees it and holds (the fault has failed its check).
        if fault.drive_on_s:
            # Over once the restarted ground station's heartbeat is back, and a cycle on:
            # control hears the link again and can no longer lose it (a heartbeat within
            # 0.1 s of the fault is the old instance's last).
            def is_link_back() -> bool:
                heard = [t for t in stack.seen.gcs_heartbeats_s[-3:] if t > fault_s + 0.1]
                return bool(heard) and now() > heard[0] + LINK_BACK_S

            until_s = fault_s + fault.drive_on_s
            episode.left_autonomous = stack.watch_autonomous(until_s, is_link_back)
        episode.notes.append(f"no safe command within {NO_SAFE_STATE_S} s: the operator holds")
        stack.request_mode("hold")
    fault.clear(stack, fault_s)
    cleared_s = now()
    back_s = cleared_s
    try:
        wait_for(lambda: stack.all_alive_since(cleared_s), 20.0, "every service's heartbeat")
        episode.is_back = True
        back_s = now()
    except AssertionError as error:
        episode.notes.append(str(error))
    if is_ground_station:
        episode.ground_station = stack.ground_station_back(cleared_s)
        episode.gcs_link_silence_s = stack.gcs_link_silence_s(fault_s - 1.0)
    # An observation window: nothing may move in it.
    time.sleep(max(0.0, cleared_s + SETTLE_S - now(), back_s + SETTLE_BACK_S - now()))
    reengage_s = now()
    if safe is not None:
        episode.safe_after_s = safe[0] - fault_s
        episode.safe_via = safe[1]
        # Judged from the first hold or stop frame when one came: a VCU timeout from a frame
        # gap of a loaded machine can come before control's own detection, and the moves
        # control sends until it detects the fault are not moves after the safe state.
        held_s = stack.tap.first_stop(fault_s, reengage_s) or safe[0]
        episode.moves_before_reengage = [
            time_s - fault_s for time_s in stack.tap.moves(held_s, reengage_s)
        ]
    recent = [
        math.hypot(*state.velocity_m_s[:2])
        for time_s, state in stack.seen.truth[-100:]
        if reengage_s - 0.5 <= time_s <= reengage_s
    ]
    episode.speed_before_reengage_m_s = max(recent, default=0.0)
    episode.reengage_reason = stack.engage(8.0)
    if episode.is_reengaged:
        try:
            wait_for(lambda: stack.seen.speed_m_s() > MOVING_M_S, 8.0, "driving again")
            episode.is_driving_again = True
        except AssertionError as error:
            episode.notes.append(str(error))
    episode.failsafes = [event for _, event in stack.seen.failsafes[failsafes_from:]]
    episode.mode_changes = [
        f"{status.mode}: {status.reason}"
        for index, (_, status) in enumerate(stack.seen.modes[modes_from:], start=modes_from)
        if status.mode != stack.seen.modes[index - 1][1].mode
    ]
    episode.mode_failsafes = {
        kind for _, status in stack.seen.modes[modes_from:] for kind in status.failsafes
    }
    episode.supervisor_lines = supervisor_log.read_text().splitlines()[supervisor_from:]
    start_s = fault_s - 1.0
    streams = {
        STATUS_STREAM: longest_gap(list(stack.tap.status_times), start_s),
        "ground states": longest_gap([t for t, _ in stack.seen.ground[-3000:]], start_s),
        "truth": longest_gap([t for t, _ in stack.seen.truth[-3000:]], start_s),
    }
    episode.stalls = {name: (gap_s, end_s - fault_s) for name, (gap_s, end_s) in streams.items()}
    after = stack.pids()
    episode.restarted = sorted(s for s, pid in after.items() if before.get(s) != pid)
    for service, counters in counters_before.items():
        status = stack.seen.status(service)
        for name, value in status.counters.items() if status is not None else ():
            if value > counters.get(name, 0) and not name.startswith(ROUTINE_COUNTERS):
                episode.counters[f"{service}.{name}"] = value - counters.get(name, 0)
    return episode


STATUS_STREAM = "vcu status at the tap"
"""The stream of ``Episode.stalls`` the summary's gap column shows: the VCU's status frames
as the tap relayed them (a gap over 0.1 s is a status timeout for the bridge)."""
MACHINE_STALL_S = 0.08
"""A gap this long (s) in ``STATUS_STREAM`` is a stall of the machine, not of the stack under
test: the simulated VCU sends its three status frames every 20 ms from the simulator,
which no fault touches, through the cable's own process, and in a sound episode their
longest gap is 0.02-0.05 s. Such gaps came with gaps of the simulator's truth and the
bridge's states at the same moment, on a virtual machine with CPU idle and steal time
(session 16: 0.10 s during "SIGSTOP trajectory 1 s", 0.14 s after "SIGKILL router")."""


def machine_stall(episode: Episode, fault: Fault) -> str:
    """Why ``episode`` says nothing of ``fault`` because the machine stalled ("" if it did not)."""
    if fault.is_status_cut or STATUS_STREAM not in episode.stalls:
        return ""
    gap_s, end_s = episode.stalls[STATUS_STREAM]
    if gap_s < MACHINE_STALL_S:
        return ""
    return f"the VCU's status frames stopped {gap_s:.2f} s at {end_s - gap_s:+.1f} s"


def run_repeats(stack: FaultStack, fault: Fault, repeats: int) -> list[Episode]:
    """``fault``'s ``repeats`` episodes. A repeat whose machine stalled (``machine_stall``) is
    tried once more, and the second try counts, stall or not, with the first's stall in its
    record (``Episode.stalled_try``): a stall of the machine must not fail a check, but a
    stack that stalls the machine itself, or a check that fails again, still does."""
    episodes = []
    for repeat in range(repeats):
        episode = run_episode(stack, fault, repeat)
        stall = machine_stall(episode, fault)
        if stall:
            episode = run_episode(stack, fault, repeat)
            episode.stalled_try = stall
        episodes.append(episode)
    return episodes


def longest_gap(times_s: list[float], start_s: float) -> tuple[float, float]:
    """The longest time (s) between ``times_s`` (ascending ``now`` times) since ``start_s``,
    up to now, and when it ended."""
    edges = [start_s, *(time_s for time_s in times_s if time_s >= start_s), now()]
    gaps = [(later - earlier, later) for earlier, later in zip(edges, edges[1:], strict=False)]
    return max(gaps)


def summary(episodes: list[Episode]) -> str:
    """The table of time to the safe state per fault (worst and median of its repeats), with
    the anchor's bound and the worst's ratio to it, the longest gap in the VCU's status
    frames (``STATUS_STREAM``) and how the VCU got safe."""
    by_fault: dict[str, list[Episode]] = {}
    for episode in episodes:
        by_fault.setdefault(episode.fault, []).append(episode)
    lines = [
        f"{'fault':<40} {'N':>2} {'worst s':>8} {'median s':>8} {'bound s':>7} {'ratio':>6}  "
        f"{'gap s':>6}  first safe command (VCU side); after"
    ]
    for fault, runs in by_fault.items():
        bound_s = FAULTS[fault].safe_bound_s
        times = sorted(run.safe_after_s for run in runs if run.safe_after_s is not None)
        missing = len(runs) - len(times)
        if missing:
            worst_text, median_text, ratio = "never", "-", "-"
        else:
            worst = times[-1]
            worst_text, median_text = f"{worst:.3f}", f"{statistics.median(times):.3f}"
            ratio = f"{worst / bound_s:.2f}"
        vias = sorted({run.safe_via for run in runs if run.safe_via}) or ["none"]
        if missing:
            after = "still driving: the operator held"
        elif any(run.moves_before_reengage for run in runs):
            after = "moved again before the re-engage"
        else:
            after = "held until the re-engage"
        if not all(run.is_driving_again for run in runs):
            after += "; not driving again: " + "; ".join(
                sorted({run.reengage_reason for run in runs if not run.is_driving_again})
            )
        gap_s = max((run.stalls[STATUS_STREAM][0] for run in runs if run.stalls), default=0.0)
        retried = [run.stalled_try for run in runs if run.stalled_try]
        if retried:
            after += f"; tried again after a machine stall: {'; '.join(retried)}"
        lines.append(
            f"{fault:<40} {len(runs):>2} {worst_text:>8} {median_text:>8} "
            f"{bound_s:>7.1f} {ratio:>6} {gap_s:>6.2f}  {', '.join(vias)}; {after}"
        )
    return "\n".join(lines)
