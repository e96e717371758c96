"""Manual override end to end over real transports: the router, the simulator (its VCU on
slcan, its autopilot on MAVLink/UDP, its land-air remote's receiver writing SBUS to a pty),
both bridges, control and the RC gateway as processes, as the sim profile runs them: real
time (speed-up 1), every service on the monotonic clock, so the stamps of the gateway's
``RcInput`` and of control's commands are on one clock (CLOCK_MONOTONIC, system-wide). The
VCU bridge's slcan port is a ``CanTap`` (tests/can_tap.py) wired to the simulated VCU's, so
the test also sees every command frame the VCU receives on its wire, on the same clock.

The test moves the simulator's remote (``sim/transmitter``), never ``RcInput`` itself: the
sticks travel as SBUS frames on the pty, the gateway decodes them, control's mode gate acts.
Each run: an autonomous drive on a straight trajectory from where the car is; the mode switch
to manual with the sticks deflected makes control's next ground command come from the sticks
(source "manual") within one control cycle of the ``RcInput`` that carries the switch, the
first command frame on the CAN wire with the sticks' values follows within ``WIRE_BOUND_S``
of it and every frame after it carries the sticks, and control terminates the task; the
sticks turn and drive the simulated car; the transmitter switched off (RC loss in manual)
stops the car on the ground: hold, failsafe latched. Then the operator recovers (switch to
auto and back to manual clears the latch) for the next run.

``RC_OVERRIDE_RUNS`` (default 1) sets how many runs; the worst latencies are printed (the
numbers in docs/rc_gateway.md are from ``RC_OVERRIDE_RUNS=10``).
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import (
    TaskCommand,
    Trajectory,
    TrajectorySample,
)
from schemas.vehicle import (
    FlightState,
    GroundCommand,
    ModeStatus,
    OperatorModeCommand,
    RcInput,
    SimulatorReport,
    TransmitterControl,
    VehicleState,
)
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import StickStep, channels_for
from tests.can_tap import CanTap, CommandFrame
from tests.conftest import (
    start_process,
    start_simulated_bridge,
    start_simulated_service,
    stop_process,
    wait_until,
)
from tests.rc_wire import MOST_FRAMES_LATE, WIRE_BOUND_S, is_stick_frame, stick_command
from tests.stand_ins import DecisionStandIn, Remote

START = (25.0, 60.0)
RUNS = int(os.environ.get("RC_OVERRIDE_RUNS", "1"))
THROTTLE, STEERING = 0.6, 0.8
"""The raw stick positions of the manual drive (the gateway's dead band and expo apply)."""
MAPPING = ChannelMapping()
MISSION_ID = "rc_test"


def straight_drive(state: VehicleState, stamp_s: float, length_m: float = 14.0) -> Trajectory:
    """A drive from ``state``'s position along its heading: 1.5 m/s² ramps, 4 m/s cruise."""
    x, y, _ = state.position_m
    direction = np.array([math.cos(state.yaw_rad), math.sin(state.yaw_rad)])
    samples, t_s, distance = [], 0.0, 0.0
    while distance < length_m:
        speed = min(
            4.0, math.sqrt(3.0 * max(distance, 0.05)), math.sqrt(3.0 * (length_m - distance))
        )
        point = np.array([x, y]) + direction * distance
        samples.append(
            TrajectorySample(
                t_s=t_s,
                position_m=(float(point[0]), float(point[1]), 0.0),
                velocity_m_s=(float(direction[0] * speed), float(direction[1] * speed), 0.0),
                yaw_rad=state.yaw_rad,
                mode="drive",
            )
        )
        distance = min(length_m, distance + max(speed, 0.05) * 0.1)
        t_s += 0.1
    end = np.array([x, y]) + direction * length_m
    samples.append(
        TrajectorySample(
            t_s=t_s,
            position_m=(float(end[0]), float(end[1]), 0.0),
            velocity_m_s=(0.0, 0.0, 0.0),
            yaw_rad=state.yaw_rad,
            mode="drive",
        )
    )
    return Trajectory(plan_id=f"{MISSION_ID}.0", samples=samples, stamp_s=stamp_s)


@dataclass
class Seen:
    """What the test saw on the bus, each with its arrival time (monotonic s)."""

    truth: list[tuple[float, VehicleState]] = field(default_factory=list)
    modes: list[ModeStatus] = field(default_factory=list)
    flight: list[FlightState] = field(default_factory=list)
    rc: list[tuple[float, RcInput]] = field(default_factory=list)
    commands: list[tuple[float, GroundCommand]] = field(default_factory=list)
    tasks: list[TaskCommand] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def keeper(self, into: list) -> object:  # type: ignore[type-arg]
        def keep(message: object) -> None:
            with self.lock:
                into.append((time.monotonic(), message))

        return keep


@dataclass
class RunNumbers:
    """One run's measurements (s; frame and command counts)."""

    cycles_late: int
    """Control's commands after the ``RcInput`` carrying the switch (by stamp) before the
    first manual one: 0, or 1 when a cycle was under way as it arrived."""
    switch_s: float
    """``RcInput`` carrying the switch (its stamp) -> the first manual ground command (its
    stamp), both on the monotonic clock."""
    switch_real_s: float
    """The same at the test's subscriber, in real time."""
    remote_to_command_real_s: float
    """The remote's switch flip published -> the first manual ground command arrives."""
    wire_frames_late: int
    """Command frames the VCU received after the carrier's stamp before the first one with
    the sticks' values: at most ``MOST_FRAMES_LATE`` (2)."""
    wire_switch_s: float
    """CAN wire: the carrier's stamp -> the first command frame with the sticks' values as
    the tap relays it to the VCU (one clock)."""
    wire_command_to_frame_s: float
    """The first manual ground command's stamp -> that frame at the VCU: the bridge's share
    (its frame period and the bus)."""
    loss_s: float
    """``RcInput`` with the loss -> the first hold ground command (their stamps)."""
    stop_real_s: float
    """The loss's ``RcInput`` -> the first standstill truth, as they arrive at the test."""
    deceleration_m_s2: float
    """The mean deceleration of that stop (m/s²)."""
    yaw_change_rad: float
    distance_m: float


def mode_is(seen: Seen, mode: str) -> bool:
    return bool(seen.modes) and seen.modes[-1].mode == mode


def one_run(
    bus: Bus, seen: Seen, remote: Remote, decision: DecisionStandIn, tap: CanTap, index: int
) -> RunNumbers:
    """From autonomous driving (engaged by the caller) through takeover, stick driving and RC
    loss, to the latched hold."""
    start = seen.truth[-1][1]
    wait_until(
        lambda: math.dist(seen.truth[-1][1].position_m[:2], start.position_m[:2]) > 3.0,
        20.0,
        f"run {index}: the autonomous drive under way",
    )
    with seen.lock:
        commands_before = len(seen.commands)
        rc_before = len(seen.rc)
        tasks_before = len(seen.tasks)
    assert all(command.source == "autonomous" for _, command in seen.commands[-10:])
    remote.move(StickStep(at_s=0.0, mode="manual", throttle=THROTTLE, steering=STEERING))
    flipped_s = remote.moved_s

    def first_manual() -> tuple[float, GroundCommand] | None:
        with seen.lock:
            return next(
                (c for c in seen.commands[commands_before:] if c[1].source == "manual"), None
            )

    arrived_s, command = wait_until(first_manual, 5.0, f"run {index}: a manual ground command")  # type: ignore[misc]
    with seen.lock:
        carrier_arrived_s, carrier = next(
            r for r in seen.rc[rc_before:] if r[1].mode_switch == "manual"
        )
        between = [c for _, c in seen.commands[commands_before:] if c.stamp_s > carrier.stamp_s]
    # Control's commands stamped after the carrier (one clock): a cycle that started while
    # the carrier was on its way to control may still be autonomous, the next is the sticks'.
    sources = [c.source for c in between]
    cycles_late = sources.index("manual")
    assert cycles_late <= 1, sources[:3]
    switch_s = command.stamp_s - carrier.stamp_s
    assert switch_s >= 0.0
    # The sticks, as control maps them (full throttle 5 m/s, full stick full lock).
    speed_m_s, steering_rad = stick_command(carrier)
    assert command.target_speed_m_s == pytest.approx(speed_m_s)
    assert command.steering_angle_rad == pytest.approx(steering_rad)
    assert carrier.throttle > 0.3 and carrier.steering > 0.5

    # On the CAN wire: the first frame with the sticks' values after the carrier's stamp.
    def first_stick_frame() -> tuple[int, CommandFrame] | None:
        after = [frame for frame in list(tap.frames) if frame.time_s > carrier.stamp_s]
        return next(
            ((late, frame) for late, frame in enumerate(after) if is_stick_frame(frame, carrier)),
            None,
        )

    frames_late, stick_frame = wait_until(first_stick_frame, 5.0, f"run {index}: a stick frame")  # type: ignore[misc]
    frames = list(tap.frames)
    before = [frame for frame in frames if frame.time_s <= carrier.stamp_s][-10:]
    late = [frame for frame in frames if carrier.stamp_s < frame.time_s < stick_frame.time_s]
    # Before the switch, and until the sticks' frame, the VCU was told the autonomous drive
    # (moves not of the sticks): the tap is on the wire and the frames differ.
    assert len(before) == 10 and not any(is_stick_frame(f, carrier) for f in before), before
    assert all(frame.kind == "move" for frame in before + late), before + late
    wire_switch_s = stick_frame.time_s - carrier.stamp_s  # judged with the others' numbers
    wait_until(lambda: mode_is(seen, "manual"), 5.0, f"run {index}: manual mode")
    wait_until(lambda: len(seen.tasks) > tasks_before, 5.0, f"run {index}: decision told")
    assert [task.action for task in seen.tasks[tasks_before:]] == ["terminate"]
    assert "RC switch to manual" in next(m.reason for m in seen.modes if m.mode == "manual")

    # The sticks drive the car: full-ish throttle and right steering turn it clockwise (yaw
    # falls).
    at_takeover = seen.truth[-1][1]

    def turned_by() -> float:
        return math.remainder(seen.truth[-1][1].yaw_rad - at_takeover.yaw_rad, math.tau)

    wait_until(lambda: turned_by() < -0.6, 10.0, f"run {index}: the car turning on the sticks")
    turned = seen.truth[-1][1]
    yaw_change = math.remainder(turned.yaw_rad - at_takeover.yaw_rad, math.tau)
    distance = math.dist(turned.position_m[:2], at_takeover.position_m[:2])
    assert yaw_change < -0.6 and distance > 1.0
    with seen.lock:
        manual = [c for _, c in seen.commands[commands_before:] if c.source == "manual"]
    assert manual[-1].steering_angle_rad < 0.0 and manual[-1].target_speed_m_s > 1.0
    # From the first stick frame on, no frame the VCU got moves it otherwise than the
    # sticks: none from the autonomous drive (a late cycle, an old command resent). A stop
    # frame (the bridge's, after a stall of control on a loaded machine) is safe, not one.
    on_sticks = [frame for frame in list(tap.frames) if frame.time_s >= stick_frame.time_s]
    strays = [f for f in on_sticks if f.kind == "move" and not is_stick_frame(f, carrier)]
    assert len(on_sticks) > 20 and not strays, (len(on_sticks), strays[:3])

    # RC loss in manual: the transmitter switched off.
    with seen.lock:
        commands_before = len(seen.commands)
        rc_before = len(seen.rc)
    remote.move(remote.step, is_powered=False)

    def first_hold() -> tuple[float, GroundCommand] | None:
        with seen.lock:
            return next((c for c in seen.commands[commands_before:] if c[1].source == "hold"), None)

    _, hold = wait_until(first_hold, 5.0, f"run {index}: a hold ground command")  # type: ignore[misc]
    with seen.lock:
        lost_arrived_s, lost = next(r for r in seen.rc[rc_before:] if not r[1].is_signal_ok)
    assert lost.loss_reason == "receiver failsafe flag"
    # A controlled stop: the motor's 3 m/s² and a third of the brake, 5 m/s² in all.
    assert hold.target_speed_m_s == 0.0 and hold.brake_fraction == pytest.approx(1.0 / 3.0)
    wait_until(
        lambda: mode_is(seen, "hold") and seen.modes[-1].is_failsafe_latched,
        5.0,
        f"run {index}: hold with the failsafe latched",
    )
    wait_until(
        lambda: math.hypot(*seen.truth[-1][1].velocity_m_s[:2]) < 0.05,
        10.0,
        f"run {index}: the car stopped",
    )
    with seen.lock:
        truth = [(arrived, state) for arrived, state in seen.truth if arrived >= lost_arrived_s]
    at_loss = truth[0][1]
    stopped_arrived_s, stopped = next(
        (arrived, state) for arrived, state in truth if math.hypot(*state.velocity_m_s[:2]) < 0.05
    )
    with seen.lock:
        after = [c for _, c in seen.commands[commands_before:] if c.stamp_s > hold.stamp_s]
    assert after and all(c.source == "hold" for c in after)
    return RunNumbers(
        cycles_late=cycles_late,
        switch_s=switch_s,
        switch_real_s=arrived_s - carrier_arrived_s,
        remote_to_command_real_s=arrived_s - flipped_s,
        wire_frames_late=frames_late,
        wire_switch_s=wire_switch_s,
        wire_command_to_frame_s=stick_frame.time_s - command.stamp_s,
        loss_s=hold.stamp_s - lost.stamp_s,
        stop_real_s=stopped_arrived_s - lost_arrived_s,
        deceleration_m_s2=math.hypot(*at_loss.velocity_m_s[:2])
        / max(stopped.stamp_s - at_loss.stamp_s, 1e-3),
        yaw_change_rad=yaw_change,
        distance_m=distance,
    )


def engage(bus: Bus, seen: Seen, decision: DecisionStandIn) -> None:
    """Commit a straight drive from where the car is and ask for autonomous mode."""
    now_s = time.monotonic()
    decision.commit(straight_drive(seen.truth[-1][1], now_s), now_s)
    requests = bus.publisher(topics.CONTROL_MODE_REQUEST)

    def engaged() -> bool:
        requests.put(
            OperatorModeCommand(
                stamp_s=time.monotonic(), requested_mode="autonomous", operator="test"
            )
        )
        time.sleep(0.2)
        return mode_is(seen, "autonomous")

    wait_until(engaged, 10.0, f"autonomous mode (last: {seen.modes[-1].reason})")


def recover(seen: Seen, remote: Remote) -> None:
    """After the latched hold: the remote on again with the switch at auto, then a takeover
    (switch to manual, sticks centred) clears the latch."""
    remote.move(StickStep(at_s=0.0, mode="auto"))
    wait_until(
        lambda: seen.rc[-1][1].is_signal_ok and seen.rc[-1][1].mode_switch == "auto",
        5.0,
        "the RC back, switch at auto",
    )
    # Flip back only once control has seen the switch at auto (its refusal: no trajectory),
    # or the flip can fall between two of its cycles and be no edge at all.
    wait_until(lambda: seen.modes[-1].reason.startswith("autonomous refused"), 5.0, "auto seen")
    remote.move(StickStep(at_s=0.0, mode="manual"))
    wait_until(lambda: mode_is(seen, "manual"), 5.0, "manual again (the latch cleared)")
    remote.move(StickStep(at_s=0.0, mode="auto"))
    wait_until(lambda: seen.rc[-1][1].mode_switch == "auto", 5.0, "the switch back at auto")


def test_manual_override_from_the_simulated_remote(router_endpoint: str, tmp_path: Path) -> None:
    endpoint = router_endpoint
    tap = CanTap()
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
            "simulator.autopilot.ekf_ready_delay_s=1.0",
        ),
        # The VCU bridge on the tap's pty; the tap joins the simulator's once it reports.
        start_simulated_service(
            "services.bridges.vcu_service",
            endpoint,
            tmp_path,
            "--set",
            "can.interface='slcan'",
            "--set",
            f"can.channel='{tap.path}'",
        ),
        start_simulated_bridge("services.bridges.fcs_service", endpoint, tmp_path),
        start_simulated_service(
            "services.control",
            endpoint,
            tmp_path,
            "--set",
            "state_source='simulation_truth'",
            "--set",
            "gate.is_rc_required=true",
            # As in test_control_mission: on two loaded cores a truth stream does stall for
            # 0.3 s; this test judges the override, not the staleness failsafe.
            "--set",
            "failsafes.state_timeout_s=0.5",
        ),
        # The gateway as the sim profile runs it: the pty from the simulator's report.
        start_simulated_service(
            "services.rc_gateway",
            endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/rc_gateway.toml",
        ),
    ]
    seen = Seen()
    numbers: list[RunNumbers] = []
    try:
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True) as bus:
            bus.subscribe(topics.SIM_TRUTH, seen.keeper(seen.truth))
            bus.subscribe(topics.CONTROL_MODE, seen.modes.append)
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, seen.flight.append)
            bus.subscribe(topics.RC_INPUT, seen.keeper(seen.rc))
            bus.subscribe(topics.CONTROL_GROUND_COMMAND, seen.keeper(seen.commands))
            bus.subscribe(topics.DECISION_TASK, seen.tasks.append)
            reports: list[SimulatorReport] = []
            bus.subscribe(topics.SIM_REPORT, reports.append)
            wait_until(lambda: reports, 30.0, "the simulator's report")
            tap.attach(reports[0].can_channel)
            decision = DecisionStandIn(bus, MISSION_ID)
            wait_until(lambda: seen.modes and seen.truth, 30.0, "control's status and the truth")
            wait_until(
                lambda: seen.rc and seen.rc[-1][1].is_signal_ok and seen.rc[-1][1].source == "sbus",
                30.0,
                "the simulated remote heard over SBUS",
            )
            remote = Remote(bus, MAPPING)
            try:
                for index in range(RUNS):
                    if index:
                        recover(seen, remote)
                    engage(bus, seen, decision)
                    numbers.append(one_run(bus, seen, remote, decision, tap, index))
            finally:
                remote.close()
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
        tap.close()
    logs = {path.name: path.read_text()[-3000:] for path in tmp_path.glob("*.log")}
    assert all(code == 0 for code in codes), logs
    for name in RunNumbers.__dataclass_fields__:
        values = [getattr(run, name) for run in numbers]
        scale, unit = (1e3, "ms") if name.endswith("_s") else (1.0, "")
        print(f"{name}: worst {max(values) * scale:.1f} {unit}, best {min(values) * scale:.1f}")
    assert len(numbers) == RUNS
    # On the wire: the sticks' first frame within the control cycle, the bridge's frame
    # period and the transport of the switch's RcInput, at most 2 frames late.
    assert all(run.wire_switch_s <= WIRE_BOUND_S for run in numbers), numbers
    # Periodic frames of the old mode can cross the switch on their way out.
    assert all(run.wire_frames_late <= MOST_FRAMES_LATE for run in numbers), numbers
    # RC loss in manual stops the car under control: bounded, not the 9 m/s² of full braking.
    assert all(run.deceleration_m_s2 < 6.0 for run in numbers), numbers


def test_landair_rc_moves_the_simulated_remote(router_endpoint: str, tmp_path: Path) -> None:
    """``landair rc --simulator`` publishes a script's steps on ``sim/transmitter`` as the
    pulses of the gateway's mapping; a silent step switches the remote off."""
    script = tmp_path / "script.toml"
    script.write_text(
        "[[steps]]\nat_s = 0.0\nsteering = 0.5\nmode = 'manual'\n"
        "[[steps]]\nat_s = 0.3\nis_silent = true\n"
    )
    received: list[TransmitterControl] = []
    with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True) as bus:
        bus.subscribe(topics.SIM_TRANSMITTER, received.append)
        command = start_process(
            "landair.cli",
            "rc",
            "--script",
            str(script),
            "--simulator",
            "--endpoint",
            router_endpoint,
            log_path=tmp_path / "rc.log",
        )
        assert command.wait(30.0) == 0, (tmp_path / "rc.log").read_text()
        wait_until(lambda: received and not received[-1].is_powered, 5.0, "the remote off")
    on = [message for message in received if message.is_powered]
    expected = channels_for(StickStep(at_s=0.0, steering=0.5, mode="manual"), MAPPING)
    assert on and all(message.channels_us == expected for message in on)
    assert expected[0] == 1750 and expected[4] == 2000
    assert all(not message.is_powered for message in received[len(on) :])
