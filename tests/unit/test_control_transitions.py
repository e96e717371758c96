"""Take-off and landing machines, step by step, with each step's timeout and abort."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from services.control.config import TransitionSettings
from services.control.transitions import Transition, TransitionInputs, landing, takeoff

SETTINGS = TransitionSettings()
ON_GROUND = TransitionInputs(
    position_m=(10.0, 5.0, 0.0),
    velocity_m_s=(2.0, 0.0, 0.0),
    gear="drive",
    is_drive_enabled=True,
    flight_mode="STABILIZE",
    is_armed=False,
    landed_state="on_ground",
)
# After each take-off step, what makes it done.
TAKEOFF_PROGRESS: list[tuple[str, dict[str, Any], float, str | None]] = [
    ("stop", {"velocity_m_s": (0.0, 0.0, 0.0)}, SETTINGS.stop_timeout_s, None),
    ("park", {"gear": "park", "is_drive_enabled": False}, SETTINGS.park_timeout_s, None),
    ("guided", {"flight_mode": "GUIDED"}, SETTINGS.guided_timeout_s, "guided"),
    ("arm", {"is_armed": True}, SETTINGS.arm_timeout_s, "arm"),
    (
        "climb",
        {"position_m": (10.0, 5.0, 7.8), "landed_state": "in_air"},
        SETTINGS.climb_timeout_s,
        "takeoff",
    ),
]
IN_AIR = TransitionInputs(
    position_m=(50.0, 5.0, 8.0),
    velocity_m_s=(3.0, 0.0, 0.0),
    gear="park",
    is_drive_enabled=False,
    flight_mode="GUIDED",
    is_armed=True,
    landed_state="in_air",
)
LANDING_POINT = (60.0, 5.0, 0.0)
LANDING_PROGRESS: list[tuple[str, dict[str, Any], float, str | None]] = [
    (
        "approach",
        {"position_m": (60.1, 5.1, 8.0), "velocity_m_s": (0.1, 0.0, 0.0)},
        SETTINGS.approach_timeout_s,
        None,
    ),
    (
        "land",
        {"landed_state": "on_ground", "position_m": (60.1, 5.1, 0.0)},
        SETTINGS.land_timeout_s,
        "land",
    ),
    ("disarm", {"is_armed": False}, SETTINGS.disarm_timeout_s, "disarm"),
    ("drive", {"gear": "drive", "is_drive_enabled": True}, SETTINGS.drive_enable_timeout_s, None),
]


def run_through(
    machine: Transition,
    start: TransitionInputs,
    progress: list[tuple[str, dict[str, Any], float, str | None]],
    stop_before: int | None = None,
) -> tuple[TransitionInputs, float]:
    """Complete the steps before ``stop_before`` one per cycle, checking each on the way."""
    inputs, now_s = start, 0.0
    for index, (name, changes, _timeout, action) in enumerate(progress):
        if index == stop_before:
            break
        output = machine.step(now_s, inputs)
        assert output.status == "running" and output.step == name
        assert output.flight_action == action
        # Its deadline is when the machine stops waiting: the step's timeout from entry.
        assert output.deadline_s == pytest.approx(now_s + _timeout)
        # The action is sent once, on entering the step.
        now_s += 0.1
        repeated = machine.step(now_s, inputs)
        assert repeated.step == name and repeated.flight_action is None
        inputs = replace(inputs, **changes)
    return inputs, now_s


def test_takeoff_step_by_step() -> None:
    machine = takeoff(SETTINGS, (10.0, 5.0, 0.0), altitude_m=8.0, start_s=0.0)
    first = machine.step(0.0, ON_GROUND)
    assert first.ground is not None and first.ground.brake_fraction == 1.0
    machine = takeoff(SETTINGS, (10.0, 5.0, 0.0), altitude_m=8.0, start_s=0.0)
    inputs, now_s = run_through(machine, ON_GROUND, TAKEOFF_PROGRESS)
    final = machine.step(now_s, inputs)
    assert final.status == "done" and machine.status == "done"
    assert machine.step(now_s + 1.0, inputs).status == "done"


def test_takeoff_parks_with_drive_disabled_and_climbs_to_the_planned_height() -> None:
    machine = takeoff(SETTINGS, (10.0, 5.0, 0.0), altitude_m=8.0, start_s=0.0)
    inputs, now_s = run_through(machine, ON_GROUND, TAKEOFF_PROGRESS, stop_before=4)
    output = machine.step(now_s, inputs)
    assert output.step == "climb" and output.flight_action == "takeoff"
    assert output.altitude_m == 8.0
    assert output.hover_position_m == (10.0, 5.0, 8.0)
    assert output.ground is not None
    assert output.ground.gear == "park" and not output.ground.is_drive_enabled


@pytest.mark.parametrize("failing", range(len(TAKEOFF_PROGRESS)))
def test_each_takeoff_step_times_out_to_an_abort_naming_it(failing: int) -> None:
    name, changes, timeout_s, _action = TAKEOFF_PROGRESS[failing]
    machine = takeoff(SETTINGS, (10.0, 5.0, 0.0), altitude_m=8.0, start_s=0.0)
    inputs, now_s = run_through(machine, ON_GROUND, TAKEOFF_PROGRESS, stop_before=failing)
    entered = machine.step(now_s, inputs)
    assert entered.step == name and entered.status == "running"
    assert machine.step(now_s + timeout_s - 1e-6, inputs).status == "running"
    aborted = machine.step(now_s + timeout_s, inputs)
    assert aborted.status == "aborted" and aborted.step == name
    assert name in aborted.detail and "timed out" in aborted.detail
    # Sticky: completing the step later does not revive the machine.
    later = replace(inputs, **changes)
    assert machine.step(now_s + timeout_s + 1.0, later).status == "aborted"


@pytest.mark.parametrize("refused_at", range(len(TAKEOFF_PROGRESS)))
def test_a_takeoff_refusal_aborts_at_once_before_arming_and_never_after(refused_at: int) -> None:
    name = TAKEOFF_PROGRESS[refused_at][0]
    machine = takeoff(SETTINGS, (10.0, 5.0, 0.0), altitude_m=8.0, start_s=0.0)
    inputs, now_s = run_through(machine, ON_GROUND, TAKEOFF_PROGRESS, stop_before=refused_at)
    refused = replace(inputs, takeoff_refusal="motor_fault (motor faults: motor_3 ...)")
    output = machine.step(now_s, refused)
    if name == "climb":  # armed and climbing: a refusal is too late, the air failsafe acts
        assert output.status == "running" and output.step == "climb"
        return
    assert output.status == "aborted" and output.step == name
    assert (
        output.detail == f"takeoff refused at step {name}: motor_fault (motor faults: motor_3 ...)"
    )
    assert output.flight_action is None  # nothing more goes out: no arm, no take-off


def test_landing_step_by_step() -> None:
    machine = landing(SETTINGS, LANDING_POINT, hover_altitude_m=8.0, start_s=0.0)
    first = machine.step(0.0, IN_AIR)
    assert first.hover_position_m == (60.0, 5.0, 8.0)
    machine = landing(SETTINGS, LANDING_POINT, hover_altitude_m=8.0, start_s=0.0)
    inputs, now_s = run_through(machine, IN_AIR, LANDING_PROGRESS)
    assert machine.step(now_s, inputs).status == "done"


def test_landing_waits_until_slow_over_the_point() -> None:
    machine = landing(SETTINGS, LANDING_POINT, hover_altitude_m=8.0, start_s=0.0)
    passing = replace(IN_AIR, position_m=(60.0, 5.0, 8.0), velocity_m_s=(2.0, 0.0, 0.0))
    assert machine.step(0.1, passing).step == "approach"
    assert machine.step(0.2, passing).step == "approach"


@pytest.mark.parametrize("failing", range(len(LANDING_PROGRESS)))
def test_each_landing_step_times_out_to_an_abort_naming_it(failing: int) -> None:
    name, _changes, timeout_s, _action = LANDING_PROGRESS[failing]
    machine = landing(SETTINGS, LANDING_POINT, hover_altitude_m=8.0, start_s=0.0)
    inputs, now_s = run_through(machine, IN_AIR, LANDING_PROGRESS, stop_before=failing)
    machine.step(now_s, inputs)
    assert machine.step(now_s + timeout_s - 1e-6, inputs).status == "running"
    aborted = machine.step(now_s + timeout_s, inputs)
    assert aborted.status == "aborted" and aborted.step == name


def test_a_machine_needs_steps() -> None:
    with pytest.raises(ValueError, match="at least one step"):
        Transition("takeoff", [], 0.0)
