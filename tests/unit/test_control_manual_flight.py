"""Manual in the air through control's cycle (fake bus): the sticks to the FCS bridge, the
flight switch's take-off and landing as edges, RC loss in the air (hover, then land), the
kill switch; and the pure edge detector and manual phases."""

from __future__ import annotations

import msgspec

from schemas import topics
from schemas.vehicle import RcInput
from services.control.config import TransitionSettings
from services.control.manual_flight import FlightSwitch, ManualFlight, flight_sticks
from services.control.transitions import TransitionInputs
from tests.unit.test_control_failsafes import flight
from tests.unit.test_control_loop import cycle, published, setup


def remote(
    switch: str = "manual",
    flight_switch: str = "ground",
    is_kill: bool = False,
    is_signal_ok: bool = True,
    **sticks: float,
) -> RcInput:
    return RcInput(
        stamp_s=0.0,
        throttle=0.0,
        steering=0.0,
        mode_switch=switch,  # type: ignore[arg-type]
        flight_switch=flight_switch,  # type: ignore[arg-type]
        is_kill=is_kill,
        is_signal_ok=is_signal_ok,
        **sticks,
    )


def test_the_flight_switch_acts_on_edges_only() -> None:
    switch = FlightSwitch()
    assert switch.edge(remote(flight_switch="air")) is None  # the first position seen
    assert switch.edge(remote(flight_switch="air")) is None
    assert switch.edge(remote(flight_switch="ground")) == "ground"
    assert switch.edge(None) is None
    assert switch.edge(remote(flight_switch="ground")) is None
    assert switch.edge(remote(flight_switch="air")) == "air"


def test_flight_sticks_carry_the_air_sticks_exactly() -> None:
    sticks = flight_sticks(remote(roll=0.25, pitch=-0.5, yaw=1.0, climb=-1.0), 3.0)
    assert (sticks.stamp_s, sticks.roll, sticks.pitch, sticks.yaw, sticks.climb) == (
        3.0,
        0.25,
        -0.5,
        1.0,
        -1.0,
    )


def _inputs(z_m: float = 0.0, **reports: object) -> TransitionInputs:
    return TransitionInputs((1.0, 2.0, z_m), (0.0, 0.0, 0.0), **reports)  # type: ignore[arg-type]


def test_manual_take_off_climbs_the_configured_height_then_the_sticks_fly() -> None:
    manual = ManualFlight(TransitionSettings(), 5.0, is_airborne=False)
    assert manual.step(0.0, None, False, _inputs()).phase == "ground"
    output = manual.step(0.1, "air", False, _inputs(gear="drive", is_drive_enabled=True))
    assert output.phase == "takeoff" and output.ground is not None
    parked = _inputs(gear="park", is_drive_enabled=False)
    actions = [manual.step(0.2, None, False, parked).flight_action]
    actions.append(
        manual.step(
            0.3, None, False, _inputs(gear="park", is_drive_enabled=False, flight_mode="GUIDED")
        ).flight_action
    )
    climbing = manual.step(
        0.4,
        None,
        False,
        _inputs(gear="park", is_drive_enabled=False, flight_mode="GUIDED", is_armed=True),
    )
    assert actions == ["guided", "arm"] and climbing.flight_action == "takeoff"
    assert climbing.altitude_m == 5.0 and climbing.hover_position_m == (1.0, 2.0, 5.0)
    up = manual.step(5.0, None, True, _inputs(4.8, flight_mode="GUIDED", is_armed=True))
    assert up.phase == "air" and up.is_flying_sticks
    landing = manual.step(6.0, "ground", True, _inputs(4.8))
    assert landing.flight_action == "land" and not landing.is_flying_sticks
    assert manual.step(7.0, None, True, _inputs(2.0)).phase == "landing"
    down = _inputs(0.0, landed_state="on_ground", is_armed=True)
    assert manual.step(9.0, None, False, down).phase == "landing"  # LAND disarms by itself
    disarmed = _inputs(0.0, landed_state="on_ground", is_armed=False)
    assert manual.step(9.5, None, False, disarmed).phase == "ground"


def test_a_touch_down_on_the_sticks_disarms_before_the_sticks_drive() -> None:
    manual = ManualFlight(TransitionSettings(), 5.0, is_airborne=True)
    assert manual.step(0.0, None, True, _inputs(0.5)).is_flying_sticks
    down = manual.step(1.0, None, False, _inputs(0.0, landed_state="on_ground", is_armed=True))
    assert down.phase == "landing" and down.flight_action == "disarm"
    assert not down.is_flying_sticks and down.ground is not None
    disarmed = _inputs(0.0, landed_state="on_ground", is_armed=False)
    assert manual.step(2.0, None, False, disarmed).phase == "ground"


def test_a_takeover_in_the_air_with_the_switch_at_ground_does_not_land() -> None:
    manual = ManualFlight(TransitionSettings(), 5.0, is_airborne=True)
    output = manual.step(0.0, None, True, _inputs(6.0))
    assert output.phase == "air" and output.is_flying_sticks and output.flight_action is None


def _airborne_manual() -> tuple:  # type: ignore[type-arg]
    context, loop, inputs = setup(z_m=8.0, x_m=35.0, y_m=2.5)
    inputs.keep(inputs.flight, flight(0.0), 0.0)
    cycle(context, loop, inputs, 0.02)
    inputs.keep(inputs.rc, remote(roll=0.5, climb=0.2), 0.04)
    cycle(context, loop, inputs, 0.04)
    return context, loop, inputs


def test_manual_in_the_air_sends_the_sticks_every_cycle_from_the_takeover() -> None:
    context, loop, inputs = _airborne_manual()
    sticks = published(context, topics.CONTROL_FLIGHT_STICKS)
    assert len(sticks) == 1 and sticks[0].roll == 0.5 and sticks[0].climb == 0.2
    assert sticks[0].stamp_s == 0.04 and sticks[0].source == "manual"
    assert sticks[0].sender == loop.sender and sticks[0].sequence == 1
    cycle(context, loop, inputs, 0.06)
    assert [s.sequence for s in sticks] == [1, 2]
    # The wheels stay parked in the air.
    ground = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    assert ground.gear == "park" and not ground.is_drive_enabled


def test_rc_loss_in_manual_in_the_air_hovers_then_lands_latched() -> None:
    context, loop, inputs = _airborne_manual()
    hover_s = loop.config.failsafes.rc_loss_air_hover_s
    inputs.keep(inputs.rc, remote(is_signal_ok=False), 0.06)
    cycle(context, loop, inputs, 0.06)
    commands = published(context, topics.CONTROL_FLIGHT_COMMAND)
    assert commands[-1].action == "hold"
    events = published(context, topics.CONTROL_FAILSAFE)
    assert [(e.kind, e.action, e.is_latched) for e in events] == [("rc_loss", "land", True)]
    stick_count = len(published(context, topics.CONTROL_FLIGHT_STICKS))
    cycle(context, loop, inputs, 0.06 + hover_s - 0.02)
    assert commands[-1].action == "hold"
    cycle(context, loop, inputs, 0.06 + hover_s)
    assert commands[-1].action == "land" and commands[-1].source == "hold"
    assert len(published(context, topics.CONTROL_FLIGHT_STICKS)) == stick_count
    mode = published(context, topics.CONTROL_MODE)[-1]
    assert mode.mode == "hold" and mode.is_failsafe_latched
    # Landed, the RC back: still latched until the operator acts.
    inputs.keep(
        inputs.state,
        msgspec.structs.replace(
            inputs.state.message, position_m=(0.0, 0.0, 0.0), is_airborne=False, mode="drive"
        ),
        5.0,
    )
    inputs.keep(inputs.rc, remote(), 5.0)
    cycle(context, loop, inputs, 5.0)
    assert published(context, topics.CONTROL_MODE)[-1].is_failsafe_latched


def test_the_flight_switch_to_ground_in_the_air_lands_in_manual() -> None:
    context, loop, inputs = _airborne_manual()
    inputs.keep(inputs.rc, remote(flight_switch="air"), 0.06)
    cycle(context, loop, inputs, 0.06)
    inputs.keep(inputs.rc, remote(flight_switch="ground"), 0.08)
    cycle(context, loop, inputs, 0.08)
    commands = published(context, topics.CONTROL_FLIGHT_COMMAND)
    assert commands[-1].action == "land" and commands[-1].source == "manual"
    count = len(published(context, topics.CONTROL_FLIGHT_STICKS))
    cycle(context, loop, inputs, 0.20)
    assert len(published(context, topics.CONTROL_FLIGHT_STICKS)) == count
    assert published(context, topics.CONTROL_MODE)[-1].phase == "landing"


def test_in_autonomous_the_switch_to_ground_asks_decision_to_land_and_to_air_is_ignored() -> None:
    context, loop, inputs = setup(z_m=8.0, x_m=35.0, y_m=2.5)
    inputs.keep(inputs.rc, remote("auto", "air"), 0.0)
    cycle(context, loop, inputs, 0.02)
    assert published(context, topics.CONTROL_MODE)[-1].mode == "autonomous"
    inputs.keep(inputs.rc, remote("auto", "ground"), 0.04)
    cycle(context, loop, inputs, 0.04)
    tasks = published(context, topics.DECISION_TASK)
    assert [t.action for t in tasks] == ["land"] and "flight switch" in tasks[0].reason
    inputs.keep(inputs.rc, remote("auto", "air"), 0.06)
    cycle(context, loop, inputs, 0.06)
    cycle(context, loop, inputs, 0.20)
    assert len(published(context, topics.DECISION_TASK)) == 1
    # Only engaging's GUIDED: no take-off.
    assert [c.action for c in published(context, topics.CONTROL_FLIGHT_COMMAND)] == ["guided"]
    reason = published(context, topics.CONTROL_MODE)[-1].reason
    assert "flight switch to air ignored in autonomous: decision decides take-offs" in reason


def test_the_kill_switch_in_the_air_force_disarms_first_and_latches() -> None:
    context, loop, inputs = _airborne_manual()
    inputs.keep(inputs.rc, remote(is_kill=True), 0.06)
    cycle(context, loop, inputs, 0.06)
    commands = published(context, topics.CONTROL_FLIGHT_COMMAND)
    assert [c.action for c in commands][-2:] == ["kill", "hold"]
    events = published(context, topics.CONTROL_FAILSAFE)
    assert [(e.kind, e.action, e.is_latched) for e in events] == [("kill_switch", "kill", True)]
    mode = published(context, topics.CONTROL_MODE)[-1]
    assert mode.mode == "hold" and mode.is_failsafe_latched and "kill switch" in mode.reason
    # A takeover while the kill switch is on is ignored; off, the latch waits for an action.
    inputs.keep(inputs.rc, remote("auto", is_kill=True), 0.08)
    cycle(context, loop, inputs, 0.08)
    inputs.keep(inputs.rc, remote("manual", is_kill=True), 0.10)
    cycle(context, loop, inputs, 0.10)
    assert published(context, topics.CONTROL_MODE)[-1].mode == "hold"
    inputs.keep(inputs.rc, remote("manual"), 0.12)
    cycle(context, loop, inputs, 0.12)
    assert published(context, topics.CONTROL_MODE)[-1].mode == "hold"
    assert len([c for c in commands if c.action == "kill"]) == 1


def test_the_kill_switch_on_the_ground_brakes_fully_and_parks_once_standing() -> None:
    context, loop, inputs = setup()
    cycle(context, loop, inputs, 0.02)
    inputs.keep(inputs.rc, remote("auto", is_kill=True), 0.04)
    cycle(context, loop, inputs, 0.04)
    ground = published(context, topics.CONTROL_GROUND_COMMAND)[-1]
    assert ground.source == "hold" and ground.brake_fraction == 1.0
    assert not ground.is_drive_enabled and ground.gear == "park"
    assert published(context, topics.CONTROL_FLIGHT_COMMAND)[0].action == "kill"
    assert published(context, topics.DECISION_TASK)[-1].action == "abort"


def test_a_takeover_during_the_rc_loss_hover_cancels_the_landing() -> None:
    context, loop, inputs = _airborne_manual()
    hover_s = loop.config.failsafes.rc_loss_air_hover_s
    inputs.keep(inputs.rc, remote(is_signal_ok=False), 0.06)
    cycle(context, loop, inputs, 0.06)
    inputs.keep(inputs.rc, remote("auto"), 0.5)
    cycle(context, loop, inputs, 0.5)
    inputs.keep(inputs.rc, remote("manual", roll=0.3), 0.6)
    cycle(context, loop, inputs, 0.6)
    assert published(context, topics.CONTROL_MODE)[-1].mode == "manual"
    cycle(context, loop, inputs, 0.06 + hover_s + 0.1)
    commands = published(context, topics.CONTROL_FLIGHT_COMMAND)
    assert "land" not in [c.action for c in commands]
    assert published(context, topics.CONTROL_FLIGHT_STICKS)[-1].roll == 0.3
