"""Control's authority rules: only the commit decision confirms is followed; a confirmed
commit for another mission replaces the active one; a terminate ends it."""

from __future__ import annotations

import msgspec

from schemas.planning import CommittedTrajectory, Trajectory, TrajectorySample
from services.control.authority import MissionAuthority


def commit(mission_id: str, leg_index: int, stamp_s: float = 1.0) -> CommittedTrajectory:
    sample = TrajectorySample(
        t_s=0.0,
        position_m=(1.0, 2.0, 0.0),
        velocity_m_s=(0.0, 0.0, 0.0),
        yaw_rad=0.0,
        mode="drive",
    )
    trajectory = Trajectory(plan_id=f"{mission_id}.{leg_index}", samples=[sample], stamp_s=0.0)
    return CommittedTrajectory(
        mission_id=mission_id, leg_index=leg_index, trajectory=trajectory, stamp_s=stamp_s
    )


def test_a_confirmed_commit_becomes_the_active_mission() -> None:
    authority = MissionAuthority()
    first = commit("river", 0)
    verdict = authority.consider(first, first, "", authority.generation)
    assert verdict.is_accepted and verdict.reason == "committed by decision"
    assert authority.active == first and authority.active_mission_id == "river"
    second = commit("river", 1)
    assert authority.consider(second, second, "", authority.generation).is_accepted
    assert authority.active == second
    other = commit("harbour", 0)
    verdict = authority.consider(other, other, "", authority.generation)
    assert (
        verdict.is_accepted and verdict.reason == "committed by decision; replaces mission 'river'"
    )
    assert authority.active_mission_id == "harbour"


def test_what_decision_does_not_confirm_is_ignored_and_changes_nothing() -> None:
    authority = MissionAuthority()
    real = commit("river", 0)
    authority.consider(real, real, "", authority.generation)
    stranger = commit("made_up", 0)
    refusal = (
        "not_committed: decision's commit is mission 'river' leg 0, not mission 'made_up' leg 0"
    )
    verdict = authority.consider(stranger, None, refusal, authority.generation)
    assert not verdict.is_accepted
    assert verdict.reason == f"decision does not stand behind it: {refusal}"
    # decision's ids on another trajectory (another stamp): not decision's commit either
    forged = msgspec.structs.replace(real, stamp_s=7.0)
    verdict = authority.consider(forged, real, "", authority.generation)
    assert not verdict.is_accepted
    assert verdict.reason == (
        "decision committed another trajectory for mission 'river' leg 0 (plan 'river.0', "
        "committed at 1.000 s)"
    )
    assert authority.active == real


def test_a_terminate_ends_the_mission_and_a_check_under_way_with_it() -> None:
    authority = MissionAuthority()
    real = commit("river", 0)
    authority.consider(real, real, "", authority.generation)
    arrived_at = authority.generation
    authority.end()
    assert authority.active is None and authority.active_mission_id is None
    late = commit("river", 1)
    verdict = authority.consider(late, late, "", arrived_at)
    assert not verdict.is_accepted
    assert verdict.reason == "the mission ended while decision was asked"
    assert authority.consider(late, late, "", authority.generation).is_accepted
