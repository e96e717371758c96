"""Manual in the air end to end over real transports: the router, the simulator (its VCU on
slcan, its autopilot on MAVLink/UDP, its land-air remote's receiver writing SBUS to a pty),
both bridges, control and the RC gateway as processes, real time, every service on the
monotonic clock (so the gateway's ``RcInput`` stamps and the test's clock are one).

The FCS bridge talks to the autopilot through a UDP relay in the test, which parses what the
bridge sends (pymavlink): so the test sees each RC_CHANNELS_OVERRIDE and COMMAND_LONG as it
reaches the autopilot. The test only moves the simulator's remote (``sim/transmitter``) and,
once, asks control for hold as an operator would.

One stack, in order: manual on the ground; the flight switch to air takes off (GUIDED, arm,
climb 5 m) and the sticks then fly it in LOITER; a right roll stick moves the copter to the
right of its heading (ENU, heading 1 rad: the right is (sin 1, −cos 1)), the climb stick
climbs, the yaw stick's right turns it clockwise; ``AIR_MANUAL_RUNS``
(default 1) times: an operator's hold (BRAKE), the mode switch auto -> manual, and the first
RC override at the autopilot within one control cycle of the ``RcInput`` carrying the switch
(latency measured); once more from autonomous flight; landing by the flight switch; the kill
switch on the ground (full brake, drive off, latched) and in the air (force disarm, it falls,
latched); RC loss in manual in the air is the river mission's (test_rc_river_mission.py);
control SIGKILLed in manual in the air: the bridge releases the override (its sticks
timeout) and the autopilot's own radio failsafe flies RTL.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from landlib.mavlink_dialect import FORCE_ARM_MAGIC, mavlink
from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import Trajectory, TrajectorySample
from schemas.vehicle import (
    FailsafeEvent,
    FlightCommand,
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
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until
from tests.mavlink_tap import MavlinkRelay
from tests.stand_ins import DecisionStandIn, Remote

START = (25.0, 60.0)
START_YAW_RAD = 1.0
RUNS = int(os.environ.get("AIR_MANUAL_RUNS", "1"))


@dataclass
class Seen:
    """What the test saw on the bus, each with its arrival time (monotonic s)."""

    truth: list[tuple[float, VehicleState]] = field(default_factory=list)
    modes: list[ModeStatus] = field(default_factory=list)
    flight: list[FlightState] = field(default_factory=list)
    rc: list[tuple[float, RcInput]] = field(default_factory=list)
    ground: list[tuple[float, GroundCommand]] = field(default_factory=list)
    sticks: list[tuple[float, FlightSticks]] = field(default_factory=list)
    commands: list[FlightCommand] = field(default_factory=list)
    failsafes: list[FailsafeEvent] = field(default_factory=list)
    reports: list[SimulatorReport] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def keeper(self, into: list) -> object:  # type: ignore[type-arg]
        def keep(message: object) -> None:
            with self.lock:
                into.append((time.monotonic(), message))

        return keep

    @property
    def state(self) -> VehicleState:
        return self.truth[-1][1]

    @property
    def mode(self) -> ModeStatus:
        return self.modes[-1]

    @property
    def flight_mode(self) -> str:
        return self.flight[-1].flight_mode if self.flight else ""


@dataclass
class SwitchNumbers:
    """One hold -> manual switch in the air (s)."""

    cycles_late: int
    """Control's ground commands stamped after the carrier ``RcInput`` before the first
    sticks: 0, or 1 when a cycle was under way as the carrier arrived."""
    rc_to_sticks_s: float
    """The carrier's stamp -> control's first ``FlightSticks`` stamp (one clock)."""
    rc_to_override_s: float
    """The carrier's stamp -> the first RC_CHANNELS_OVERRIDE arriving at the autopilot's
    side of the relay."""
    rc_to_loiter_s: float
    """The carrier's stamp -> the bridge's FlightState showing LOITER (the autopilot's 1 Hz
    heartbeat dominates)."""


def _takeoff(seen: Seen, remote: Remote, relay: MavlinkRelay, what: str) -> None:
    """Manual on the ground: the flight switch to air climbs 5 m, then LOITER on the sticks."""
    ground_z = seen.state.position_m[2]
    overrides_before = len(relay.overrides)
    remote.move(StickStep(at_s=0.0, mode="manual", flight="air"))
    wait_until(lambda: seen.mode.phase == "takeoff", 5.0, f"{what}: take-off phase")
    wait_until(lambda: seen.state.position_m[2] > ground_z + 4.6, 30.0, f"{what}: climbed")
    wait_until(lambda: seen.flight_mode == "LOITER", 10.0, f"{what}: LOITER on the sticks")
    assert seen.mode.mode == "manual" and seen.mode.phase == "air"
    assert len(relay.overrides) > overrides_before
    assert abs(seen.state.position_m[2] - (ground_z + 5.0)) < 0.5


def _request(bus: Bus, mode: str) -> None:
    bus.publisher(topics.CONTROL_MODE_REQUEST).put(
        OperatorModeCommand(stamp_s=time.monotonic(), requested_mode=mode, operator="test")  # type: ignore[arg-type]
    )


def straight_flight(state: VehicleState, stamp_s: float, length_m: float = 20.0) -> Trajectory:
    """A flight from ``state``'s position along its heading at its altitude, 1 m/s."""
    x, y, z = state.position_m
    heading = state.yaw_rad
    samples = []
    for step in range(int(length_m / 0.5) + 1):
        distance = 0.5 * step
        speed = 0.0 if step == int(length_m / 0.5) else 1.0
        samples.append(
            TrajectorySample(
                t_s=distance,
                position_m=(x + distance * math.cos(heading), y + distance * math.sin(heading), z),
                velocity_m_s=(speed * math.cos(heading), speed * math.sin(heading), 0.0),
                yaw_rad=heading,
                mode="fly",
            )
        )
    return Trajectory(plan_id="air_manual.0", samples=samples, stamp_s=stamp_s)


def _switch_in_the_air(
    bus: Bus,
    seen: Seen,
    remote: Remote,
    relay: MavlinkRelay,
    index: int,
    decision: DecisionStandIn | None = None,
) -> SwitchNumbers:
    """From manual in the air: an operator's hold (BRAKE) and the mode switch to auto, or,
    with ``decision``, autonomy (a committed flight from where the copter is, GUIDED); then
    the mode switch to manual, measured from the ``RcInput`` carrying it."""
    if decision is None:
        _request(bus, "hold")
        wait_until(lambda: seen.mode.mode == "hold", 5.0, f"switch {index}: hold")
        wait_until(lambda: seen.flight_mode == "BRAKE", 5.0, f"switch {index}: BRAKE")
        remote.move(StickStep(at_s=0.0, mode="auto", flight="air"))
        _refused(seen, f"switch {index}")
    else:
        # Whether or not control has checked the commit by the flip, it engages: a refusal
        # for want of a trajectory waits for it (``resume``).
        decision.commit(straight_flight(seen.state, time.monotonic()), time.monotonic())
        remote.move(StickStep(at_s=0.0, mode="auto", flight="air"))
        try:
            wait_until(lambda: seen.mode.mode == "autonomous", 5.0, f"switch {index}: autonomous")
        except AssertionError as failure:
            raise AssertionError(f"{failure} (last: {seen.mode.reason})") from None
        wait_until(lambda: seen.flight_mode == "GUIDED", 5.0, f"switch {index}: GUIDED")
        wait_until(
            lambda: math.hypot(*seen.state.velocity_m_s[:2]) > 0.5,
            10.0,
            f"switch {index}: flying the trajectory",
        )
    with seen.lock:
        rc_before, ground_before, sticks_before = len(seen.rc), len(seen.ground), len(seen.sticks)
    with relay.lock:
        overrides_before = len(relay.overrides)
    remote.move(StickStep(at_s=0.0, mode="manual", flight="air"))
    wait_until(lambda: seen.mode.mode == "manual", 5.0, f"switch {index}: manual")
    wait_until(lambda: len(relay.overrides) > overrides_before, 5.0, f"switch {index}: override")
    wait_until(lambda: seen.flight_mode == "LOITER", 5.0, f"switch {index}: LOITER")
    loiter_s = time.monotonic()
    with seen.lock:
        carrier = next(r for _, r in seen.rc[rc_before:] if r.mode_switch == "manual")
        sticks = next(s for _, s in seen.sticks[sticks_before:] if s.stamp_s >= carrier.stamp_s)
        commands = [c for _, c in seen.ground[ground_before:] if c.stamp_s > carrier.stamp_s]
    with relay.lock:
        override_s = next(t for t, _ in relay.overrides[overrides_before:] if t > carrier.stamp_s)
    cycles_late = sum(1 for c in commands if c.stamp_s < sticks.stamp_s)
    assert cycles_late <= 1, [c.source for c in commands[:3]]
    flight_at_loiter = next(f for f in reversed(seen.flight) if f.flight_mode == "LOITER")
    assert not flight_at_loiter.is_manual_takeover  # its own request is not a takeover
    return SwitchNumbers(
        cycles_late=cycles_late,
        rc_to_sticks_s=sticks.stamp_s - carrier.stamp_s,
        rc_to_override_s=override_s - carrier.stamp_s,
        rc_to_loiter_s=loiter_s - carrier.stamp_s,
    )


def _landed(seen: Seen) -> bool:
    return not seen.state.is_airborne and bool(seen.flight) and not seen.flight[-1].is_armed


def _refused(seen: Seen, what: str) -> None:
    """Wait until control has seen the switch at auto (the gate refuses autonomy without a
    trajectory): a flip back to manual is an edge only once control has seen this one, as a
    pilot's switch stays put far longer than a control cycle."""
    wait_until(lambda: seen.mode.reason.startswith("autonomous refused"), 5.0, f"{what}: auto seen")


def _stays(seen: Seen, predicate: Any, what: str, count: int = 5) -> None:
    """The next ``count`` ModeStatus (10 Hz: half a second) all satisfy ``predicate``."""
    before = len(seen.modes)
    wait_until(lambda: len(seen.modes) >= before + count, 5.0, f"{count} mode statuses")
    assert all(predicate(mode) for mode in seen.modes[before:]), what


def _recover(seen: Seen, remote: Remote, flight: str = "ground") -> None:
    """After a latched hold: the remote on with the switch at auto, then a takeover."""
    remote.move(StickStep(at_s=0.0, mode="auto", flight=flight))  # type: ignore[arg-type]
    wait_until(
        lambda: seen.rc[-1][1].is_signal_ok and seen.rc[-1][1].mode_switch == "auto",
        5.0,
        "the RC back, switch at auto",
    )
    _refused(seen, "recovery")
    remote.move(StickStep(at_s=0.0, mode="manual", flight=flight))  # type: ignore[arg-type]
    wait_until(lambda: seen.mode.mode == "manual", 5.0, "manual again (the latch cleared)")
    assert not seen.mode.is_failsafe_latched


def test_manual_in_the_air_from_the_simulated_remote(router_endpoint: str, tmp_path: Path) -> None:
    endpoint = router_endpoint
    relay = MavlinkRelay()
    seen = Seen()
    processes = [
        start_simulated_service(
            "services.sim",
            endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/sim.toml",
            "--set",
            f"simulator.start_m=[{START[0]}, {START[1]}]",
            "--set",
            f"simulator.start_yaw_rad={START_YAW_RAD}",
            "--set",
            "simulator.autopilot.ekf_ready_delay_s=1.0",
        ),
    ]
    numbers: list[SwitchNumbers] = []
    try:
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True) as bus:
            bus.subscribe(topics.SIM_REPORT, seen.reports.append)
            wait_until(lambda: seen.reports, 30.0, "the simulator's report")
            relay.attach(seen.reports[-1].mavlink_url)
            processes += [
                start_simulated_bridge("services.bridges.vcu_service", endpoint, tmp_path),
                start_simulated_service(
                    "services.bridges.fcs_service",
                    endpoint,
                    tmp_path,
                    "--set",
                    f"url='{relay.url}'",
                ),
                start_simulated_service(
                    "services.control",
                    endpoint,
                    tmp_path,
                    "--set",
                    "state_source='simulation_truth'",
                    "--set",
                    "gate.is_rc_required=true",
                    "--set",
                    "failsafes.state_timeout_s=0.5",
                ),
                start_simulated_service(
                    "services.rc_gateway",
                    endpoint,
                    tmp_path,
                    "--config",
                    "deploy/profiles/sim/rc_gateway.toml",
                ),
            ]
            bus.subscribe(topics.SIM_TRUTH, seen.keeper(seen.truth))
            bus.subscribe(topics.CONTROL_MODE, seen.modes.append)
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, seen.flight.append)
            bus.subscribe(topics.RC_INPUT, seen.keeper(seen.rc))
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, seen.keeper(seen.ground))
            bus.subscribe(topics.CONTROL_FLIGHT_STICKS, seen.keeper(seen.sticks))
            bus.subscribe(topics.CONTROL_FLIGHT_COMMAND, seen.commands.append)
            bus.subscribe(topics.CONTROL_FAILSAFE, seen.failsafes.append)
            wait_until(lambda: seen.modes and seen.truth and seen.flight, 30.0, "the stack up")
            wait_until(
                lambda: seen.rc and seen.rc[-1][1].is_signal_ok and seen.rc[-1][1].source == "sbus",
                30.0,
                "the simulated remote heard over SBUS",
            )
            wait_until(lambda: seen.flight[-1].is_ready_to_arm, 30.0, "the autopilot ready")
            remote = Remote(bus, ChannelMapping())
            try:
                # Manual on the ground (a takeover clears control's "RC never heard" latch).
                # The remote starts with the switch at auto: one flip is the takeover.
                remote.move(StickStep(at_s=0.0, mode="manual"))
                wait_until(lambda: seen.mode.mode == "manual", 10.0, "manual on the ground")
                _takeoff(seen, remote, relay, "take-off 1")

                # The roll stick: right of the heading, in ENU.
                heading = seen.state.yaw_rad
                assert heading == pytest.approx(START_YAW_RAD, abs=0.05)
                right = (math.sin(heading), -math.cos(heading))
                forward = (math.cos(heading), math.sin(heading))
                start = seen.state.position_m
                remote.move(StickStep(at_s=0.0, mode="manual", flight="air", roll=0.4))
                wait_until(
                    lambda: (
                        (seen.state.position_m[0] - start[0]) * right[0]
                        + (seen.state.position_m[1] - start[1]) * right[1]
                        > 4.0
                    ),
                    10.0,
                    "moved right on the roll stick",
                )
                moved = [seen.state.position_m[i] - start[i] for i in range(3)]
                assert abs(moved[0] * forward[0] + moved[1] * forward[1]) < 1.0
                assert abs(moved[2]) < 0.5
                remote.move(StickStep(at_s=0.0, mode="manual", flight="air"))
                wait_until(lambda: math.hypot(*seen.state.velocity_m_s[:2]) < 0.2, 10.0, "braked")

                # The climb stick climbs (centre holds the height); the yaw stick's right
                # turns clockwise: the ENU yaw falls.
                before = seen.state.position_m
                remote.move(StickStep(at_s=0.0, mode="manual", flight="air", climb=0.5))
                wait_until(
                    lambda: seen.state.position_m[2] > before[2] + 1.0, 10.0, "the climb stick"
                )
                remote.move(StickStep(at_s=0.0, mode="manual", flight="air"))
                wait_until(lambda: abs(seen.state.velocity_m_s[2]) < 0.1, 10.0, "height held")
                assert math.dist(seen.state.position_m[:2], before[:2]) < 0.5
                yaw_before = seen.state.yaw_rad
                remote.move(StickStep(at_s=0.0, mode="manual", flight="air", yaw=0.3))
                wait_until(
                    lambda: math.remainder(seen.state.yaw_rad - yaw_before, math.tau) < -0.5,
                    10.0,
                    "clockwise on the yaw stick",
                )
                remote.move(StickStep(at_s=0.0, mode="manual", flight="air"))

                for index in range(RUNS):
                    numbers.append(_switch_in_the_air(bus, seen, remote, relay, index))
                # From autonomous flight (GUIDED, setpoints streaming) to the sticks.
                decision = DecisionStandIn(bus, "air_manual")
                from_autonomous = _switch_in_the_air(bus, seen, remote, relay, RUNS, decision)
                assert from_autonomous.cycles_late <= 1
                wait_until(
                    lambda: math.hypot(*seen.state.velocity_m_s[:2]) < 0.2,
                    10.0,
                    "the sticks centred: LOITER brakes",
                )

                # Landing by the flight switch (the take-offs are by it too).
                remote.move(StickStep(at_s=0.0, mode="manual", flight="ground"))
                wait_until(lambda: seen.flight_mode == "LAND", 5.0, "flight switch: LAND")
                assert seen.commands[-1].action == "land" and seen.commands[-1].source == "manual"
                wait_until(lambda: _landed(seen), 20.0, "flight switch: landed")
                wait_until(lambda: seen.mode.phase == "ground", 5.0, "driving again")

                # The kill switch on the ground while driving.
                remote.move(StickStep(at_s=0.0, mode="manual", throttle=0.6))
                wait_until(lambda: math.hypot(*seen.state.velocity_m_s[:2]) > 1.0, 10.0, "driving")
                with seen.lock:
                    ground_before = len(seen.ground)
                remote.move(StickStep(at_s=0.0, mode="manual", throttle=0.6, is_kill=True))
                wait_until(lambda: seen.mode.mode == "hold", 5.0, "ground kill: hold")
                with seen.lock:
                    held = [c for _, c in seen.ground[ground_before:] if c.source == "hold"]
                assert held and held[0].brake_fraction == 1.0 and not held[0].is_drive_enabled
                wait_until(
                    lambda: math.hypot(*seen.state.velocity_m_s[:2]) < 0.05,
                    10.0,
                    "ground kill: stopped",
                )
                kill = next(e for e in seen.failsafes if e.kind == "kill_switch")
                assert (kill.action, kill.is_latched) == ("kill", True)
                assert seen.mode.is_failsafe_latched and "kill switch" in seen.mode.reason
                remote.move(StickStep(at_s=0.0, mode="manual"))
                wait_until(lambda: not seen.rc[-1][1].is_kill, 5.0, "the kill switch off")
                _stays(seen, lambda m: m.mode == "hold" and m.is_failsafe_latched, "latched")

                # The kill switch in the air: force disarm, it falls, latched.
                _recover(seen, remote)
                _takeoff(seen, remote, relay, "take-off 2")
                with relay.lock:
                    commands_before = len(relay.commands)
                remote.move(StickStep(at_s=0.0, mode="manual", flight="air", is_kill=True))
                wait_until(
                    lambda: any(
                        m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
                        and m.param1 == 0.0
                        and m.param2 == FORCE_ARM_MAGIC
                        for _, m in relay.commands[commands_before:]
                    ),
                    5.0,
                    "air kill: the force disarm at the autopilot",
                )
                wait_until(lambda: seen.state.velocity_m_s[2] < -1.0, 5.0, "air kill: falling")
                wait_until(lambda: _landed(seen), 20.0, "air kill: on the ground, disarmed")
                assert seen.mode.mode == "hold" and seen.mode.is_failsafe_latched
                kills = [
                    e for e in seen.failsafes if e.kind == "kill_switch" and e.state == "raised"
                ]
                assert len(kills) == 2

                # Control gone in manual in the air: the bridge's sticks timeout releases the
                # override, and the autopilot's own radio failsafe (RTL here) takes over.
                _recover(seen, remote)
                _takeoff(seen, remote, relay, "take-off 3")
                control = processes[3]
                control.kill()
                control.wait(5.0)
                processes.remove(control)
                killed_s = time.monotonic()
                with relay.lock:
                    overrides_before = len(relay.overrides)

                def released() -> float | None:
                    with relay.lock:
                        return next(
                            (t for t, c in relay.overrides[overrides_before:] if c[:4] == (0,) * 4),
                            None,
                        )

                released_s = wait_until(released, 5.0, "the override released")
                wait_until(lambda: seen.flight_mode == "RTL", 10.0, "the autopilot's RTL")
                rtl_s = time.monotonic() - killed_s
            finally:
                remote.close()
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
        relay.close()
    logs = {path.name: path.read_text()[-3000:] for path in tmp_path.glob("*.log")}
    assert all(code == 0 for code in codes), logs
    for name in SwitchNumbers.__dataclass_fields__:
        values = [getattr(run, name) for run in numbers]
        scale, unit = (1e3, "ms") if name.endswith("_s") else (1.0, "")
        print(f"{name}: worst {max(values) * scale:.1f} {unit}, best {min(values) * scale:.1f}")
    print(f"from autonomous: {from_autonomous}")
    print(
        f"control killed -> override released {(released_s - killed_s) * 1e3:.0f} ms, "  # type: ignore[operator]
        f"RTL seen {rtl_s * 1e3:.0f} ms"
    )
    assert len(numbers) == RUNS
