"""A holding failsafe in the air, end to end over real transports: the router, the simulator
(its VCU on slcan, its autopilot on MAVLink/UDP), both bridges and control as processes,
real time, every service on the monotonic clock; the test plays decision.

The test commits a take-off from the simulator's start and a flight east. Once flying:

- control frozen (SIGSTOP) for 1 s: ``loop_overrun`` (and ``state_invalid``: the backlog is
  stale) latch a hover (the FCS bridge holds position), and after exactly
  ``air_hold_land_after_s`` (5 s) of it control asks decision for a landing (``TaskCommand``
  land). The test answers as decision would, with a plan down onto the ground below;
  control flies it from hold, still latched (GUIDED, LAND), and once down holds latched
  until an operator acts;
- perception frozen (control on ``perception/state``, which the test relays from the
  simulator's truth and then stops): ``state_invalid`` latches a hover, and still invalid
  after 5 s control sends FlightCommand land (straight down on the flight controller's own
  estimate) and asks decision for no plan;
- an ESC overheating (injected on ``sim/motor_fault``): the FCS bridge names the motor on
  ``bridges/actuators``, ``motor_fault`` latches a hover, and the landing follows as for the
  loop overrun.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import TaskCommand, Trajectory, TrajectorySample
from schemas.vehicle import (
    ActuatorHealth,
    FailsafeEvent,
    FlightCommand,
    FlightState,
    ModeStatus,
    MotorFaultInjection,
    OperatorModeCommand,
    VehicleState,
)
from tests.conftest import start_simulated_bridge, start_simulated_service, stop_process, wait_until
from tests.integration.test_control_failsafes import wait_for
from tests.stand_ins import DecisionStandIn

START = (20.0, 60.0)
FLIGHT_LEVEL_M = 8.0
HOVER_S = 5.0
"""Control's ``failsafes.air_hold_land_after_s`` (its default)."""


def takeoff_and_east(stamp_s: float) -> Trajectory:
    """Straight up from START to ``FLIGHT_LEVEL_M`` at 1.5 m/s, then 30 m east at 2 m/s."""
    samples = []
    t_s = 0.0
    for step in range(17):
        z_m = min(FLIGHT_LEVEL_M, 0.5 * step)
        samples.append(_sample(t_s, (START[0], START[1], z_m), (0.0, 0.0, 1.5)))
        t_s += 0.5 / 1.5
    for step in range(1, 61):
        speed = 0.0 if step == 60 else 2.0
        samples.append(
            _sample(t_s, (START[0] + 0.5 * step, START[1], FLIGHT_LEVEL_M), (speed, 0, 0))
        )
        t_s += 0.25
    return Trajectory(plan_id="air_failsafe.0", samples=samples, stamp_s=stamp_s)


def straight_down(position_m: tuple[float, float, float], stamp_s: float) -> Trajectory:
    """Decision's landing plan from a hover at ``position_m``: down at 1 m/s onto the ground
    below (open ground on river.json's west bank)."""
    x_m, y_m, z_m = position_m
    count = int(z_m / 0.5) + 1
    samples = [
        _sample(
            0.5 * step,
            (x_m, y_m, max(0.0, z_m - 0.5 * step)),
            (0.0, 0.0, -1.0 if step < count else 0.0),
        )
        for step in range(count + 1)
    ]
    return Trajectory(plan_id="air_failsafe.landing", samples=samples, stamp_s=stamp_s)


def _sample(
    t_s: float, position_m: tuple[float, float, float], velocity_m_s: tuple[float, float, float]
) -> TrajectorySample:
    return TrajectorySample(
        t_s=t_s, position_m=position_m, velocity_m_s=velocity_m_s, yaw_rad=0.0, mode="fly"
    )


@dataclass
class Seen:
    """What the test saw on the bus."""

    truth: list[VehicleState] = field(default_factory=list)
    modes: list[ModeStatus] = field(default_factory=list)
    flight: list[FlightState] = field(default_factory=list)
    commands: list[FlightCommand] = field(default_factory=list)
    failsafes: list[FailsafeEvent] = field(default_factory=list)
    tasks: list[TaskCommand] = field(default_factory=list)
    actuators: list[ActuatorHealth] = field(default_factory=list)

    @property
    def flight_mode(self) -> str:
        return self.flight[-1].flight_mode if self.flight else ""

    def landed(self) -> bool:
        return bool(self.flight) and not self.truth[-1].is_airborne and not self.flight[-1].is_armed


@dataclass
class Stack:
    bus: Bus
    seen: Seen
    processes: dict[str, subprocess.Popen[bytes]]
    decision: DecisionStandIn
    perception: threading.Event
    """Set while the test relays the simulator's truth as perception's state."""


@contextmanager
def flying_stack(
    endpoint: str, tmp_path: Path, state_source: str, *simulator: str
) -> Iterator[Stack]:
    """Simulator (with the ``--set`` arguments ``simulator``), both bridges and control (real
    time, monotonic clocks, no RC); control's state the simulator's truth, or
    (``state_source`` "perception") the test's relay of it as ``perception/state``. The test
    commits ``takeoff_and_east``, engages, and yields once the vehicle flies east at the
    flight level."""
    processes: dict[str, subprocess.Popen[bytes]] = {
        "sim": start_simulated_service(
            "services.sim",
            endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/sim.toml",
            "--set",
            f"simulator.start_m=[{START[0]}, {START[1]}]",
            "--set",
            "simulator.autopilot.ekf_ready_delay_s=1.0",
            *simulator,
        ),
        "vcu": start_simulated_bridge("services.bridges.vcu_service", endpoint, tmp_path),
        "fcs": start_simulated_bridge("services.bridges.fcs_service", endpoint, tmp_path),
        "control": start_simulated_service(
            "services.control",
            endpoint,
            tmp_path,
            "--set",
            f"state_source='{state_source}'",
            "--set",
            "gate.is_rc_required=false",
            "--set",
            "failsafes.state_timeout_s=0.5",  # a loaded machine's simulator lags 0.3 s at times
        ),
    }
    seen = Seen()
    relaying = threading.Event()
    relaying.set()
    try:
        with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test"), True) as bus:
            perception = bus.publisher(topics.PERCEPTION_STATE)

            def on_truth(state: VehicleState) -> None:
                seen.truth.append(state)
                if relaying.is_set():
                    perception.put(state)

            bus.subscribe(topics.SIM_TRUTH, on_truth)
            bus.subscribe(topics.CONTROL_MODE, seen.modes.append)
            bus.subscribe(topics.BRIDGE_FLIGHT_STATE, seen.flight.append)
            bus.subscribe(topics.CONTROL_FLIGHT_COMMAND, seen.commands.append)
            bus.subscribe(topics.CONTROL_FAILSAFE, seen.failsafes.append)
            bus.subscribe(topics.DECISION_TASK, seen.tasks.append)
            bus.subscribe(topics.BRIDGE_ACTUATORS, seen.actuators.append)
            wait_until(lambda: seen.modes and seen.truth and seen.flight, 30.0, "the stack up")
            wait_until(lambda: seen.flight[-1].is_ready_to_arm, 30.0, "the autopilot ready")
            decision = DecisionStandIn(bus, "air_failsafe")
            now_s = time.monotonic()
            decision.commit(takeoff_and_east(now_s), now_s)
            requests = bus.publisher(topics.CONTROL_MODE_REQUEST)

            def engaged() -> bool:
                """Asked again until granted: the first requests may come before control has
                checked the commit with decision."""
                requests.put(
                    OperatorModeCommand(
                        stamp_s=time.monotonic(), requested_mode="autonomous", operator="test"
                    )
                )
                return wait_for(lambda: seen.modes[-1].mode == "autonomous", 0.5)

            wait_until(engaged, 10.0, "autonomous")
            wait_until(
                lambda: (
                    seen.modes[-1].phase == "air"
                    and seen.truth[-1].position_m[2] > FLIGHT_LEVEL_M - 1.0
                ),
                40.0,
                "flying east at the flight level",
            )
            yield Stack(bus, seen, processes, decision, relaying)
    finally:
        for process in reversed(processes.values()):
            if process.poll() is None:
                os.kill(process.pid, signal.SIGCONT)
            stop_process(process)


def land_task(seen: Seen) -> TaskCommand | None:
    return next((task for task in seen.tasks if task.action == "land"), None)


def test_a_loop_overrun_in_the_air_hovers_then_lands_on_decisions_plan(
    router_endpoint: str, tmp_path: Path
) -> None:
    with flying_stack(router_endpoint, tmp_path, "simulation_truth") as stack:
        seen, processes, decision = stack.seen, stack.processes, stack.decision
        control = processes["control"]
        os.kill(control.pid, signal.SIGSTOP)
        stopped_s = time.monotonic()
        wait_until(lambda: time.monotonic() - stopped_s >= 1.0, 2.0, "1 s frozen")
        os.kill(control.pid, signal.SIGCONT)
        wait_until(
            lambda: next((e for e in seen.failsafes if e.kind == "loop_overrun"), None),
            5.0,
            "loop_overrun raised",
        )
        # The backlog after the freeze is stale too: state_invalid in the same cycle (and
        # vcu_timeout, which only reports in the air).
        raised_events = [e for e in seen.failsafes if e.state == "raised"]
        frozen = [e for e in raised_events if e.is_latched]
        assert {e.kind for e in frozen} <= {"loop_overrun", "state_invalid"}
        assert all(e.action == "hold" for e in frozen)
        assert all(e.action == "continue" for e in raised_events if not e.is_latched)
        raised = frozen[0]
        wait_until(lambda: seen.modes[-1].mode == "hold", 2.0, "hover (hold)")

        wait_until(lambda: land_task(seen), HOVER_S + 5.0, "a land request to decision")
        task = land_task(seen)
        # Planned: the state is valid again by then.
        assert task is not None and task.failsafe == raised.kind
        assert "loop_overrun" in task.reason and task.reason.endswith("of hover: landing")
        hovered_s = task.stamp_s - raised.stamp_s
        assert HOVER_S <= hovered_s < HOVER_S + 0.2, hovered_s
        assert seen.modes[-1].mode == "hold" and seen.modes[-1].is_failsafe_latched
        assert "land" not in [command.action for command in seen.commands]
        hover_position = seen.truth[-1].position_m
        assert hover_position[2] > FLIGHT_LEVEL_M - 1.5

        # Decision's answer: the plan down onto the ground below.
        now_s = time.monotonic()
        decision.commit(straight_down(hover_position, now_s), now_s)
        wait_until(
            lambda: seen.modes[-1].reason.startswith("failsafe landing: "),
            5.0,
            "the failsafe landing engaged",
        )
        assert seen.modes[-1].mode == "autonomous" and seen.modes[-1].is_failsafe_latched
        engaged_s = time.monotonic() - now_s
        wait_until(lambda: seen.flight_mode == "LAND", 10.0, "LAND")
        wait_until(seen.landed, 30.0, "landed and disarmed")
        landed_s = time.monotonic() - now_s
        wait_until(
            lambda: (
                seen.modes[-1].mode == "hold"
                and seen.modes[-1].reason.endswith("landed by the failsafe landing")
            ),
            15.0,
            "a latched hold on the ground",
        )
        assert seen.modes[-1].is_failsafe_latched
        assert "loop_overrun" in seen.modes[-1].failsafes
        landed = seen.truth[-1].position_m
        assert abs(landed[0] - hover_position[0]) < 1.5
        assert abs(landed[1] - hover_position[1]) < 1.5
        print(
            f"{raised.kind} in the air: land request {hovered_s:.3f} s after the raise "
            f"(hover {HOVER_S} s); landed {abs(landed[0] - hover_position[0]):.2f} m, "
            f"{abs(landed[1] - hover_position[1]):.2f} m from the hover; the plan engaged "
            f"{engaged_s:.2f} s after its commit, landed and disarmed {landed_s:.1f} s after"
        )


def test_a_frozen_perception_in_the_air_hovers_then_lands_straight_down(
    router_endpoint: str, tmp_path: Path
) -> None:
    """Perception's state stops in the air (the test stops relaying it): ``state_invalid``
    latches a hover, and with the state still invalid after ``air_hold_land_after_s`` control
    sends FlightCommand land at once (the flight controller's LAND on its own estimate), and
    asks decision for no plan."""
    with flying_stack(router_endpoint, tmp_path, "perception") as stack:
        seen = stack.seen
        before = len(seen.failsafes)  # control's start saw no state until the relay began
        stack.perception.clear()

        def state_invalid() -> FailsafeEvent | None:
            return next((e for e in seen.failsafes[before:] if e.kind == "state_invalid"), None)

        wait_until(state_invalid, 5.0, "state_invalid raised")
        raised = state_invalid()
        assert raised is not None
        assert (raised.action, raised.is_latched) == ("hold", True)
        wait_until(lambda: seen.modes[-1].mode == "hold", 2.0, "hover (hold)")
        hover_position = seen.truth[-1].position_m

        def land_command() -> FlightCommand | None:
            return next((command for command in seen.commands if command.action == "land"), None)

        wait_until(land_command, HOVER_S + 5.0, "FlightCommand land")
        command = land_command()
        assert command is not None and command.source == "hold"
        hovered_s = command.stamp_s - raised.stamp_s
        assert HOVER_S <= hovered_s < HOVER_S + 0.2, hovered_s
        wait_until(lambda: seen.flight_mode == "LAND", 5.0, "LAND")
        wait_until(seen.landed, 30.0, "landed and disarmed")
        landed_s = time.monotonic() - command.stamp_s
        assert land_task(seen) is None  # nobody knew where the vehicle was: no plan
        assert seen.modes[-1].mode == "hold" and seen.modes[-1].is_failsafe_latched
        landed = seen.truth[-1].position_m
        drift_m = math.dist(landed[:2], hover_position[:2])
        assert drift_m < 1.5
        print(
            f"state_invalid (perception frozen) in the air: FlightCommand land {hovered_s:.3f} s "
            f"after the raise (hover {HOVER_S} s); landed and disarmed {landed_s:.1f} s after, "
            f"{drift_m:.2f} m from the hover"
        )


def test_an_esc_overheating_in_flight_hovers_then_lands_on_decisions_plan(
    router_endpoint: str, tmp_path: Path
) -> None:
    """Motor 3's ESC overheats mid-flight (its thermal time constant 5 s for the test: from
    the hover's 53 °C toward 143 °C, past the 100 °C limit after 3.7 s); the FCS bridge
    names it, control hovers latched, asks for a landing after the hover, flies decision's
    plan down and holds latched on the ground, ``motor_fault`` still raised."""
    with flying_stack(
        router_endpoint, tmp_path, "simulation_truth", "--set",
        "simulator.escs.thermal_time_constant_s=5.0",
    ) as stack:  # fmt: skip
        seen, decision = stack.seen, stack.decision
        assert seen.actuators[-1].faulty == [] and seen.actuators[-1].is_armed
        hover_c = seen.actuators[-1].motors[2].temperature_c
        assert 45.0 <= hover_c <= 60.0, hover_c  # 20 °C + 33 K of hover losses, nearly
        injector = stack.bus.publisher(topics.SIM_MOTOR_FAULT)
        injector.put(MotorFaultInjection(stamp_s=time.monotonic(), motor=3, kind="overheat"))
        injected_s = time.monotonic()

        def named() -> ActuatorHealth | None:
            return next((health for health in seen.actuators if health.faulty), None)

        wait_until(named, 15.0, "the bridge names the hot motor")
        health = named()
        assert health is not None and health.faulty == ["motor_3"]
        assert health.motors[2].verdict == "over_temperature"
        named_s = health.stamp_s - injected_s

        def motor_fault() -> FailsafeEvent | None:
            return next((e for e in seen.failsafes if e.kind == "motor_fault"), None)

        wait_until(motor_fault, 5.0, "motor_fault raised")
        raised = motor_fault()
        assert raised is not None
        assert (raised.state, raised.action, raised.is_latched) == ("raised", "hold", True)
        assert raised.detail.startswith("motor faults: motor_3 over_temperature (ESC at ")
        raised_after_named_s = raised.stamp_s - health.stamp_s
        wait_until(lambda: seen.modes[-1].mode == "hold", 2.0, "hover (hold)")
        wait_until(lambda: land_task(seen), HOVER_S + 5.0, "a land request to decision")
        task = land_task(seen)
        assert task is not None and task.failsafe == "motor_fault"
        hovered_s = task.stamp_s - raised.stamp_s
        assert HOVER_S <= hovered_s < HOVER_S + 0.2, hovered_s
        hover_position = seen.truth[-1].position_m
        now_s = time.monotonic()
        decision.commit(straight_down(hover_position, now_s), now_s)
        # Planned, though the ESC stays hot: the landing is the motor fault's remedy.
        wait_until(
            lambda: seen.modes[-1].reason.startswith("failsafe landing: "),
            5.0,
            "the failsafe landing engaged",
        )
        wait_until(lambda: seen.flight_mode == "LAND", 10.0, "LAND")
        wait_until(seen.landed, 30.0, "landed and disarmed")
        landed_s = time.monotonic() - injected_s
        wait_until(
            lambda: (
                seen.modes[-1].mode == "hold"
                and seen.modes[-1].reason.endswith("landed by the failsafe landing")
            ),
            15.0,
            "a latched hold on the ground",
        )
        assert "motor_fault" in seen.modes[-1].failsafes and seen.modes[-1].is_failsafe_latched
        assert math.dist(seen.truth[-1].position_m[:2], hover_position[:2]) < 1.5
        print(
            f"motor_3 overheating in the air: named on bridges/actuators {named_s:.2f} s after "
            f"the injection, motor_fault raised {raised_after_named_s:.2f} s after that, land "
            f"request {hovered_s:.3f} s after the raise; landed and disarmed {landed_s:.1f} s "
            "after the injection"
        )
