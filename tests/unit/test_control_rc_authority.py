"""Control obeys one RC gateway instance (``Inputs.take_rc``, the bridges' command authority
with the RC's timeouts): the first taken, in sequence, fresh by the gateway's clock; another
gateway only after the owner has been silent for the RC timeout (a restarted gateway)."""

from __future__ import annotations

from typing import Literal

from schemas.vehicle import RcInput
from services.control.config import ControlConfig, GateSettings
from services.control.mode_gate import GateInputs, ModeGate
from services.control.service import Inputs

GATE = ControlConfig().gate
GATEWAY = "rc_gateway-0123456789abcdef"
RESTARTED = "rc_gateway-fedcba9876543210"
STRANGER = "stranger-1"
OFFSET_S = 50.0
"""Control's clock minus the gateway's: the two need not agree."""


def rc(
    sender: str, sequence: int, stamp_s: float, switch: Literal["auto", "manual"] = "auto"
) -> RcInput:
    return RcInput(
        stamp_s=stamp_s,
        throttle=1.0 if switch == "manual" else 0.0,
        steering=0.0,
        mode_switch=switch,
        is_signal_ok=True,
        sender=sender,
        sequence=sequence,
    )


def owned() -> Inputs:
    """Inputs whose RC is GATEWAY's after one message (sequence 1, stamped 0 s)."""
    inputs = Inputs(GATE)
    verdict = inputs.take_rc(rc(GATEWAY, 1, 0.0), OFFSET_S)
    assert verdict.is_taken and verdict.is_new_owner
    return inputs


def test_the_defaults_are_the_rc_timeout_and_ten_publishing_periods() -> None:
    assert (GATE.rc_timeout_s, GATE.rc_max_age_s) == (0.5, 0.2)


def test_a_strangers_fresh_manual_input_is_refused_while_the_gateway_is_heard() -> None:
    inputs = owned()
    for step in range(1, 30):
        now_s = OFFSET_S + 0.02 * step
        verdict = inputs.take_rc(rc(STRANGER, step, now_s - OFFSET_S, "manual"), now_s)
        assert verdict.outcome == "foreign"
        assert verdict.is_episode_start == (step == 1)  # one log line for the episode
        assert inputs.take_rc(rc(GATEWAY, step + 1, now_s - OFFSET_S), now_s).is_taken
    assert inputs.rc.message.sender == GATEWAY and inputs.rc.message.mode_switch == "auto"
    assert inputs.rc_authority.counters["commands_foreign"] == 29
    # The gate never saw the stranger's switch: no takeover.
    received_s = inputs.rc.received_s
    decision = ModeGate(GATE).step(
        received_s + 0.01, GateInputs(rc=inputs.rc.message, rc_received_s=received_s)
    )
    assert decision.mode == "hold" and not decision.is_takeover


def test_anonymous_input_is_never_obeyed() -> None:
    inputs = Inputs(GATE)
    assert inputs.take_rc(rc("", 1, 0.0, "manual"), OFFSET_S).outcome == "foreign"
    assert inputs.rc.message is None


def test_replayed_and_reordered_input_is_refused() -> None:
    inputs = owned()
    assert inputs.take_rc(rc(GATEWAY, 2, 0.02), OFFSET_S + 0.02).is_taken
    for sequence in (2, 1, 0):  # a duplicate, a replay, a copy overtaken on the way
        verdict = inputs.take_rc(rc(GATEWAY, sequence, 0.03, "manual"), OFFSET_S + 0.03)
        assert verdict.outcome == "out_of_sequence", sequence
    assert inputs.rc.message.sequence == 2 and inputs.rc.received_s == OFFSET_S + 0.02
    assert inputs.take_rc(rc(GATEWAY, 5, 0.04), OFFSET_S + 0.04).is_taken  # gaps are lost ones


def test_input_later_than_its_max_age_by_the_gateways_clock_is_stale() -> None:
    inputs = owned()
    late = inputs.take_rc(rc(GATEWAY, 2, 0.1), OFFSET_S + 0.1 + GATE.rc_max_age_s + 0.01)
    assert late.outcome == "stale"
    assert inputs.take_rc(rc(GATEWAY, 3, 0.5), OFFSET_S + 0.5 + GATE.rc_max_age_s - 0.01).is_taken


def test_a_restarted_gateway_is_taken_only_after_the_owner_was_silent_for_the_rc_timeout() -> None:
    inputs = owned()
    # Heard exactly the timeout ago: still the owner.
    at_timeout = OFFSET_S + GATE.rc_timeout_s
    assert inputs.take_rc(rc(RESTARTED, 1, 10.0), at_timeout).outcome == "foreign"
    # Silent longer: the new instance owns the RC, from its own sequence 1 and its own clock.
    later = at_timeout + 0.01
    verdict = inputs.take_rc(rc(RESTARTED, 1, 10.0, "manual"), later)
    assert verdict.is_taken and verdict.is_new_owner
    assert inputs.rc.message.sender == RESTARTED
    # The old one, back, is now the stranger.
    assert inputs.take_rc(rc(GATEWAY, 2, 0.6), later + 0.01).outcome == "foreign"
    assert inputs.rc_authority.counters["owner_changes"] == 2


def test_the_ownership_timeout_follows_the_rc_timeout() -> None:
    inputs = Inputs(GateSettings(rc_timeout_s=2.0))
    assert inputs.take_rc(rc(GATEWAY, 1, 0.0), 0.0).is_taken
    assert inputs.take_rc(rc(RESTARTED, 1, 0.0), 1.5).outcome == "foreign"
    assert inputs.take_rc(rc(RESTARTED, 2, 0.6), 2.1).is_new_owner


def test_a_restarted_gateways_initial_auto_is_no_flip_of_the_switch() -> None:
    """The pilot in manual, the gateway killed (RC loss in manual: hold, latched); the new
    gateway reports loss at its initial "auto" until its first frame, then the switch still
    at manual: no re-engage request and no takeover. The pilot's own flip takes the car."""
    gate = ModeGate(GATE)
    manual = rc(GATEWAY, 1, 0.0, "manual")
    assert gate.step(0.0, GateInputs(rc=manual, rc_received_s=0.0)).mode == "manual"
    lost = gate.step(0.6, GateInputs(rc=manual, rc_received_s=0.0))
    assert (lost.mode, lost.is_failsafe_latched) == ("hold", True)
    before_frame = RcInput(
        stamp_s=1.0,
        throttle=0.0,
        steering=0.0,
        mode_switch="auto",
        is_signal_ok=False,
        loss_reason="no valid frame yet",
        sender=RESTARTED,
        sequence=1,
    )
    for now_s, message in ((1.0, before_frame), (1.02, rc(RESTARTED, 2, 1.02, "manual"))):
        decision = gate.step(now_s, GateInputs(rc=message, rc_received_s=now_s))
        assert decision.mode == "hold" and not decision.is_takeover, decision
        assert decision.is_failsafe_latched and "refused" not in decision.reason
    gate.step(1.04, GateInputs(rc=rc(RESTARTED, 3, 1.04, "auto"), rc_received_s=1.04))
    flip = gate.step(1.06, GateInputs(rc=rc(RESTARTED, 4, 1.06, "manual"), rc_received_s=1.06))
    assert flip.mode == "manual" and flip.is_takeover and "RC switch to manual" in flip.reason
