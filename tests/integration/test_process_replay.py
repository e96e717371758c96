"""Process replay (as openpilot's): control's loop, fed the inputs of a recorded river
mission on the live sim stack, reproduces the outputs control published in that run (within
the race's tolerance) and those of the reference replay (exactly); decision, asked the run's
plan queries again on the recorded map, gives the plans it gave in the run; and a change of
either's behaviour is caught.

The reference, ``tests/data/process_replay_river.mcap``, is a real run (the sim profile over
real CAN and MAVLink, every service a process: drive, take off, fly over the river, land,
drive on); ``bench/process_replay_reference.py`` records it again when control's or
decision's behaviour changes on purpose. The tolerances and why: docs/architecture.md,
"Process replay".
"""

from __future__ import annotations

from pathlib import Path

import pytest

from landair.process_replay import (
    TOLERANCES,
    ProcessReplay,
    format_replay,
    replay_recording,
)
from tests.conftest import ROOT

REFERENCE = ROOT / "tests" / "data" / "process_replay_river.mcap"


def replay(
    path: Path, overrides: tuple[str, ...] = (), decision_overrides: tuple[str, ...] = ()
) -> ProcessReplay:
    with path.open("rb") as stream:
        return replay_recording(stream, overrides, decision_overrides)


def test_control_replayed_on_a_recorded_mission_reproduces_its_outputs() -> None:
    replayed = replay(REFERENCE)
    assert replayed.is_match, format_replay(replayed)
    assert replayed.reference is not None and not replayed.reference.mismatches
    # The whole mission was compared: the ground legs, the take-off, flight and landing.
    assert replayed.compared_cycles > 1000
    fields = set(replayed.live.deviations)
    assert {
        "control/ground_command:target_speed_m_s",
        "control/flight_setpoint:position_m",
        "control/flight_command:altitude_m",
        "control/progress:distance_to_go_m",
    } <= fields
    for label, limit in TOLERANCES.items():
        assert replayed.live.deviations.get(label, 0.0) <= limit, label
    assert replayed.reference.deviations == dict.fromkeys(replayed.reference.deviations, 0.0)
    # Decision's four plans (the crossing, a drive, around a no-go area, another take-off
    # threshold), every field as decision answered in the run but its planning time.
    assert replayed.plans is not None
    assert replayed.plans.messages == {"decision/plan_result": 4}
    assert replayed.plans.exact_messages == {"decision/plan_result": 4}


@pytest.mark.parametrize(
    ("override", "why"),
    [
        ("mpc.lateral_weight=40.4", "the ground MPC's lateral weight 1 % up"),
        ("mpc.speed_weight=1.01", "the ground MPC's speed weight 1 % up"),
        ("air_tracking.lead_s=0.303", "the air setpoint's lead 1 % up"),
    ],
)
def test_a_changed_gain_is_caught(override: str, why: str) -> None:
    replayed = replay(REFERENCE, (override,))
    assert not replayed.is_match, f"{why} not caught:\n{format_replay(replayed)}"
    assert replayed.reference is not None and replayed.reference.mismatches


@pytest.mark.parametrize(
    ("override", "why"),
    [
        ("decision.search.takeoff_threshold=300", "the take-off threshold (thre) 25 % down"),
        ("decision.motion.cruise_fraction=0.59", "the cruise speed 1 % down"),
    ],
)
def test_a_changed_planner_is_caught(override: str, why: str) -> None:
    replayed = replay(REFERENCE, decision_overrides=(override,))
    assert not replayed.is_match, f"{why} not caught:\n{format_replay(replayed)}"
    assert replayed.plans is not None and replayed.plans.mismatches
    assert replayed.live.is_match  # control's part is untouched
