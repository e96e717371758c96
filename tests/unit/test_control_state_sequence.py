"""Control takes each state feed from one publisher, in sequence (``Inputs.take_state``, the
bridges' command authority without its freshness rule): a stranger's states and replays of
the publisher's own are dropped and counted, one log line per burst; a restarted publisher
(a new sender) is taken once the old one has been silent for ``feed_owner_timeout_s``.
The publishers' side: ``SequencedPublisher``."""

from __future__ import annotations

import re
from typing import Any

import pytest

from runtime.command_authority import SequencedPublisher, new_sender_id
from schemas.vehicle import ActuatorHealth, FlightState, GroundState, VehicleState
from services.control.config import ControlConfig
from services.control.service import Inputs, StateFeedName

CONFIG = ControlConfig()
PERCEPTION = "perception-0123456789abcdef"
RESTARTED = "perception-fedcba9876543210"
STRANGER = "stranger-1"
OFFSET_S = 50.0
"""Control's clock minus the publisher's: the two need not agree."""


def vehicle_state(sender: str, sequence: int, stamp_s: float, x_m: float = 0.0) -> VehicleState:
    return VehicleState(
        stamp_s=stamp_s,
        position_m=(x_m, 0.0, 0.0),
        velocity_m_s=(0.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="drive",
        is_airborne=False,
        sender=sender,
        sequence=sequence,
    )


def owned() -> Inputs:
    """Inputs whose vehicle state is PERCEPTION's after its states 1 and 2 (0.02 s apart)."""
    inputs = Inputs(CONFIG.gate, CONFIG.failsafes)
    first = inputs.take_state("vehicle_state", vehicle_state(PERCEPTION, 1, 0.0), OFFSET_S)
    assert first.is_taken and first.is_new_owner
    second = inputs.take_state(
        "vehicle_state", vehicle_state(PERCEPTION, 2, 0.02, x_m=1.0), OFFSET_S + 0.02
    )
    assert second.is_taken and not second.is_new_owner
    return inputs


def test_a_replay_of_the_publishers_own_states_is_dropped_once_logged() -> None:
    inputs = owned()
    newest = inputs.state.message
    for step in range(10):  # a burst of replays at 50 Hz: one log line
        now_s = OFFSET_S + 0.04 + 0.02 * step
        verdict = inputs.take_state("vehicle_state", vehicle_state(PERCEPTION, 1, 0.0), now_s)
        assert verdict.outcome == "out_of_sequence"
        assert verdict.reason == f"sequence 1 from {PERCEPTION!r} after 2"
        assert verdict.is_episode_start == (step == 0)
    # The same sequence again is a replay too (a copy delivered twice).
    again = inputs.take_state("vehicle_state", vehicle_state(PERCEPTION, 2, 0.02), OFFSET_S + 0.3)
    assert again.outcome == "out_of_sequence" and not again.is_episode_start
    assert inputs.state.message is newest and inputs.state.received_s == OFFSET_S + 0.02
    counters = inputs.state_authorities["vehicle_state"].counters
    assert counters["commands_out_of_sequence"] == 11 and counters["owner_changes"] == 1
    # A burst after a quiet owner timeout (2 s) is a new episode: one more log line.
    later = inputs.take_state("vehicle_state", vehicle_state(PERCEPTION, 1, 0.0), OFFSET_S + 2.31)
    assert later.outcome == "out_of_sequence" and later.is_episode_start
    # The publisher's next state, after a gap in its sequence (lost states), is taken.
    assert inputs.take_state(
        "vehicle_state", vehicle_state(PERCEPTION, 7, 2.4), OFFSET_S + 2.4
    ).is_taken
    assert inputs.state.message.sequence == 7


def test_a_strangers_states_are_dropped_while_the_publisher_is_heard() -> None:
    inputs = owned()
    for step in range(1, 20):
        now_s = OFFSET_S + 0.02 + 0.02 * step
        stranger = vehicle_state(STRANGER, step, now_s - OFFSET_S, x_m=99.0)
        verdict = inputs.take_state("vehicle_state", stranger, now_s)
        assert verdict.outcome == "foreign"
        assert verdict.reason == f"from {STRANGER!r}, but {PERCEPTION!r} owns the states"
        assert verdict.is_episode_start == (step == 1)
        own = vehicle_state(PERCEPTION, step + 2, now_s - OFFSET_S, x_m=1.0)
        assert inputs.take_state("vehicle_state", own, now_s).is_taken
    assert inputs.state.message.sender == PERCEPTION
    assert inputs.state.message.position_m == (1.0, 0.0, 0.0)
    assert inputs.state_authorities["vehicle_state"].counters["commands_foreign"] == 19


def test_an_anonymous_state_is_dropped() -> None:
    inputs = Inputs(CONFIG.gate, CONFIG.failsafes)
    verdict = inputs.take_state("vehicle_state", vehicle_state("", 0, 0.0), OFFSET_S)
    assert verdict.outcome == "foreign" and verdict.reason == "anonymous state (no sender)"
    assert inputs.state.message is None and inputs.state.received_s is None


def test_a_restarted_publisher_is_taken_after_the_owner_timeout() -> None:
    """Not after the state timeout (0.3 s): a stall that raises ``state_invalid`` does not
    hand the feed to whoever sends next."""
    inputs = owned()  # PERCEPTION's last state taken at OFFSET_S + 0.02
    timeout_s = CONFIG.failsafes.feed_owner_timeout_s
    assert timeout_s == 2.0 and CONFIG.failsafes.state_timeout_s == 0.3
    early = inputs.take_state(
        "vehicle_state", vehicle_state(RESTARTED, 1, 0.0), OFFSET_S + 0.02 + timeout_s - 0.01
    )
    assert early.outcome == "foreign"
    # Its clock restarted too: its stamps start again (the failsafes judge their age).
    taken = inputs.take_state(
        "vehicle_state",
        vehicle_state(RESTARTED, 2, 0.01, x_m=3.0),
        OFFSET_S + 0.02 + timeout_s + 0.01,
    )
    assert taken.is_taken and taken.is_new_owner
    assert inputs.state.message.sender == RESTARTED
    # The old instance's states, should one still arrive, are foreign now.
    late = inputs.take_state("vehicle_state", vehicle_state(PERCEPTION, 3, 0.04), OFFSET_S + 2.4)
    assert late.outcome == "foreign"


def test_the_age_of_a_state_is_the_failsafes_not_the_authoritys() -> None:
    """A state stamped long ago but in sequence is taken: ``state_invalid`` judges its age
    by the sender's clock with its drift allowance (docs/failsafes.md)."""
    inputs = owned()
    old = vehicle_state(PERCEPTION, 3, -100.0)
    assert inputs.take_state("vehicle_state", old, OFFSET_S + 0.04).is_taken
    assert inputs.state.message is old


def ground(sender: str, sequence: int) -> GroundState:
    return GroundState(
        stamp_s=0.0,
        speed_m_s=0.0,
        steering_angle_rad=0.0,
        gear="drive",
        is_drive_enabled=True,
        motor_rpm=0.0,
        motor_current_a=0.0,
        motor_temperature_c=20.0,
        sender=sender,
        sequence=sequence,
    )


def flight(sender: str, sequence: int) -> FlightState:
    return FlightState(
        stamp_s=0.0,
        is_connected=True,
        is_armed=False,
        flight_mode="GUIDED",
        landed_state="on_ground",
        position_m=(0.0, 0.0, 0.0),
        velocity_m_s=(0.0, 0.0, 0.0),
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=0.0,
        battery_voltage_v=50.0,
        battery_fraction=1.0,
        gps_fix_type=3,
        satellites_visible=10,
        is_ekf_position_ok=True,
        is_ready_to_arm=True,
        sender=sender,
        sequence=sequence,
    )


def actuators(sender: str, sequence: int) -> ActuatorHealth:
    return ActuatorHealth(stamp_s=0.0, is_armed=False, sender=sender, sequence=sequence)


@pytest.mark.parametrize(
    ("feed", "make"),
    [("ground_state", ground), ("flight_state", flight), ("actuator_health", actuators)],
)
def test_each_bridge_feed_has_one_publisher_until_the_owner_timeout(
    feed: StateFeedName, make: Any
) -> None:
    timeout_s = CONFIG.failsafes.feed_owner_timeout_s
    inputs = Inputs(CONFIG.gate, CONFIG.failsafes)
    slot = inputs.state_slots[feed]
    bridge, restarted = "bridge-0000000000000001", "bridge-0000000000000002"
    assert inputs.take_state(feed, make(bridge, 1), 10.0).is_taken
    assert inputs.take_state(feed, make(bridge, 1), 10.01).outcome == "out_of_sequence"
    assert inputs.take_state(feed, make(STRANGER, 5), 10.02).outcome == "foreign"
    assert slot.message.sender == bridge and slot.received_s == 10.0
    assert inputs.take_state(feed, make(restarted, 1), 10.0 + timeout_s - 0.01).outcome == (
        "foreign"
    )
    assert inputs.take_state(feed, make(restarted, 1), 10.0 + timeout_s + 0.01).is_new_owner
    assert slot.message.sender == restarted


class Recorder:
    """A stand-in for a bus publisher: what was put."""

    def __init__(self) -> None:
        self.messages: list[Any] = []

    def put(self, message: Any) -> None:
        self.messages.append(message)


def test_a_sequenced_publisher_numbers_its_senders_messages_from_one() -> None:
    recorder = Recorder()
    publisher = SequencedPublisher(recorder, "vcu_bridge-00000000000000aa")  # type: ignore[arg-type]
    sent = [publisher.put(ground("", 0)) for _ in range(3)]
    assert [(m.sender, m.sequence) for m in recorder.messages] == [
        ("vcu_bridge-00000000000000aa", 1),
        ("vcu_bridge-00000000000000aa", 2),
        ("vcu_bridge-00000000000000aa", 3),
    ]
    assert sent == recorder.messages
    # What it publishes, control takes in order.
    inputs = Inputs(CONFIG.gate, CONFIG.failsafes)
    verdicts = [inputs.take_state("ground_state", m, 1.0 + 0.02 * i) for i, m in enumerate(sent)]
    assert [verdict.outcome for verdict in verdicts] == ["taken"] * 3


def test_a_sender_id_is_the_service_and_a_new_random_id_at_each_start() -> None:
    first, second = new_sender_id("perception"), new_sender_id("perception")
    assert re.fullmatch(r"perception-[0-9a-f]{16}", first) and first != second
