"""The bridges' command authority: one owner, in sequence, fresh by its own clock, holds first."""

from __future__ import annotations

import pytest

from runtime.command_authority import AuthoritySettings, CommandAuthority
from runtime.config import ConfigError, load_config
from schemas.vehicle import GroundCommand
from services.bridges.vcu_service import VcuServiceConfig, is_stop

SETTINGS = AuthoritySettings(ownership_timeout_s=1.0, max_age_s=0.2, hold_priority_s=0.02)
CONTROL = "control-0123456789abcdef"
STRANGER = "stranger"


def _owned(offset_s: float = 100.0) -> CommandAuthority:
    """An authority owned by CONTROL after one move (sequence 1, sent at 0 s, received at 0 s
    plus ``offset_s``: the two clocks differ)."""
    authority = CommandAuthority(SETTINGS)
    assert authority.admit(CONTROL, 1, 0.0, False, offset_s).is_new_owner
    return authority


def test_the_first_sender_owns_and_anyone_else_is_foreign() -> None:
    authority = _owned()
    assert authority.owner == CONTROL
    for step in range(1, 50):
        now_s = 100.0 + 0.02 * step
        verdict = authority.admit(STRANGER, step, now_s - 100.0, False, now_s)
        assert verdict.outcome == "foreign"
        assert verdict.is_episode_start == (step == 1)  # one log line for the whole episode
        assert authority.admit(CONTROL, step + 1, now_s - 100.0, True, now_s).is_taken
    assert authority.counters == {
        "commands_foreign": 49,
        "commands_out_of_sequence": 0,
        "commands_stale": 0,
        "commands_overridden": 0,
        "owner_changes": 1,
    }
    assert authority.owner == CONTROL


def test_anonymous_commands_are_never_obeyed() -> None:
    authority = CommandAuthority(SETTINGS)
    assert authority.admit("", 1, 0.0, False, 0.0).outcome == "foreign"
    assert authority.owner is None


def test_a_new_sender_takes_over_only_after_the_ownership_timeout() -> None:
    authority = _owned()
    # A restarted control (new id) while the old one's last command is 1.0 s old: refused.
    assert authority.admit("control-new", 1, 1.0, True, 101.0).outcome == "foreign"
    verdict = authority.admit("control-new", 2, 1.01, True, 101.01)
    assert verdict.is_taken and verdict.is_new_owner
    assert authority.owner == "control-new"
    assert authority.admit(CONTROL, 2, 1.02, False, 101.02).outcome == "foreign"
    assert authority.counters["owner_changes"] == 2


def test_only_the_announced_commander_may_command_even_on_an_idle_topic() -> None:
    # Control sends no flight setpoints on the ground: the topic is idle, but announced.
    authority = CommandAuthority(SETTINGS)
    for step in range(30):
        authority.announce(CONTROL, 0.1 * step)
    verdict = authority.admit(STRANGER, 1, 3.0, False, 3.0)
    assert verdict.outcome == "foreign" and CONTROL in verdict.reason
    assert authority.owner is None
    assert authority.admit(CONTROL, 1, 3.0, False, 3.0).is_taken


def test_a_second_claimant_is_not_announced_while_the_commander_is_alive() -> None:
    authority = CommandAuthority(SETTINGS)
    authority.announce(CONTROL, 0.0)
    authority.announce(STRANGER, 0.5)  # a forged announcement while control speaks
    authority.announce(CONTROL, 0.6)
    assert authority.commander == CONTROL
    # Control restarted: its old id silent for longer than the timeout, the new one is taken.
    authority.announce("control-new", 1.7)
    assert authority.commander == "control-new"
    assert authority.admit(CONTROL, 5, 1.7, True, 1.7).outcome == "foreign"
    authority.announce("", 1.8)  # anonymous announcements are ignored
    assert authority.commander == "control-new"


def test_dropped_commands_do_not_keep_ownership() -> None:
    authority = _owned()
    # Only taken commands keep the owner: a stream of replays does not.
    for step in range(1, 60):
        assert authority.admit(CONTROL, 1, 0.02 * step, False, 100.0 + 0.02 * step).outcome == (
            "out_of_sequence"
        )
    assert authority.admit(STRANGER, 1, 5.0, True, 101.2).is_new_owner


def test_sequence_must_increase_and_gaps_are_fine() -> None:
    authority = _owned()
    assert authority.admit(CONTROL, 1, 0.02, False, 100.02).outcome == "out_of_sequence"
    assert authority.admit(CONTROL, 0, 0.04, False, 100.04).outcome == "out_of_sequence"
    assert authority.admit(CONTROL, 5, 0.06, False, 100.06).is_taken  # 2..4 were lost
    assert authority.admit(CONTROL, 4, 0.03, False, 100.08).outcome == "out_of_sequence"
    assert authority.counters["commands_out_of_sequence"] == 3


def test_staleness_is_judged_by_the_senders_clock() -> None:
    authority = _owned(offset_s=100.0)
    # Delivered 0.15 s after its stamp spacing says: late, but within max_age_s.
    assert authority.admit(CONTROL, 2, 0.02, False, 100.17).is_taken
    # A sender frozen for 3 s: its queued command is stamped at 0.04 s, arrives at 103 s.
    verdict = authority.admit(CONTROL, 3, 0.04, False, 103.0)
    assert verdict.outcome == "stale"
    assert "2.960 s late" in verdict.reason
    # Its next command, stamped now, is fresh again (same sender: still the owner).
    assert authority.admit(CONTROL, 4, 3.0, False, 103.01).is_taken
    assert authority.counters["commands_stale"] == 1


def test_a_quicker_delivery_tightens_the_clock_offset() -> None:
    authority = _owned(offset_s=100.1)  # the first command was 0.1 s slow
    assert authority.admit(CONTROL, 2, 0.02, False, 100.02).is_taken  # the real offset: 100 s
    assert authority.admit(CONTROL, 3, 0.04, False, 100.28).outcome == "stale"  # 0.24 s late


def test_a_hold_wins_over_a_move_right_after_it() -> None:
    authority = _owned()
    assert authority.admit(CONTROL, 2, 0.02, True, 100.02).is_taken
    overridden = authority.admit(CONTROL, 3, 0.03, False, 100.03)
    assert overridden.outcome == "overridden"
    # The overridden move still counts for the sequence and the ownership.
    assert authority.admit(CONTROL, 3, 0.035, False, 100.035).outcome == "out_of_sequence"
    assert authority.admit(STRANGER, 1, 0.9, False, 100.9).outcome == "foreign"
    # A hold is never overridden; a move a hold period after it is taken.
    assert authority.admit(CONTROL, 4, 0.036, True, 100.036).is_taken
    assert authority.admit(CONTROL, 5, 0.06, False, 100.06).is_taken
    assert authority.counters["commands_overridden"] == 1


def test_without_hold_priority_moves_follow_holds_at_once() -> None:
    authority = CommandAuthority(AuthoritySettings(hold_priority_s=0.0))
    assert authority.admit(CONTROL, 1, 0.0, True, 0.0).is_taken
    assert authority.admit(CONTROL, 2, 0.0, False, 0.0).is_taken


def test_stops_are_holds_and_disabled_drive() -> None:
    move = GroundCommand(stamp_s=0.0, target_speed_m_s=5.0, steering_angle_rad=0.0)
    assert not is_stop(move)
    assert is_stop(
        GroundCommand(stamp_s=0.0, target_speed_m_s=0.0, steering_angle_rad=0.0, source="hold")
    )
    assert is_stop(
        GroundCommand(
            stamp_s=0.0, target_speed_m_s=0.0, steering_angle_rad=0.0, is_drive_enabled=False
        )
    )


def test_authority_settings_in_the_config() -> None:
    config = load_config(VcuServiceConfig, None, ("authority.ownership_timeout_s=2.5",))
    assert config.authority.ownership_timeout_s == 2.5
    with pytest.raises(ConfigError, match="owner_timeout_s"):
        load_config(VcuServiceConfig, None, ("authority.owner_timeout_s=2.5",))
