"""Which trajectory control may follow: the one decision committed for the active mission.

Decision authorises trajectories ([0057]) by publishing a ``CommittedTrajectory`` on
``decision/trajectory``. Any process can publish on a key, so control checks each commit it
receives with decision (``decision/committed``) before following it. Rules:

- A commit is followed only when decision answers the check with the very same commit
  (mission id, leg, trajectory, stamp). Anything else is a stranger's trajectory: a made-up
  mission id, a leg decision has moved past, another trajectory under decision's ids, or no
  answer at all. It is ignored (the service counts and logs it); what control follows and the
  mode stay as they were.
- The active mission is the mission id of the latest commit control accepted. A commit for
  another mission, once decision confirms it, replaces it.
- A terminate ``TaskCommand`` (the manual takeover, on ``decision/task``) ends the active
  mission: its trajectory is dropped, so autonomy cannot resume on it; decision must commit
  again. A commit whose check was under way when the mission ended is ignored too.

Pure: the check's answer is passed in; the service serialises every call.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas.planning import CommittedTrajectory


@dataclass(frozen=True)
class Verdict:
    """What control does with one commit: follow it or not, and why (for the log)."""

    is_accepted: bool
    reason: str


class MissionAuthority:
    """The active mission and its commit; ``generation`` counts the missions ended."""

    def __init__(self) -> None:
        self.active: CommittedTrajectory | None = None
        self.generation = 0

    @property
    def active_mission_id(self) -> str | None:
        """The mission control follows, or None (none committed yet, or it ended)."""
        return self.active.mission_id if self.active is not None else None

    def consider(
        self,
        commit: CommittedTrajectory,
        confirmed: CommittedTrajectory | None,
        refusal: str,
        generation: int,
    ) -> Verdict:
        """Decide on ``commit`` given decision's answer to its check.

        ``confirmed``: the commit decision stands behind for that mission and leg (None:
        decision refused, saying ``refusal``); ``generation``: ``self.generation`` when
        ``commit`` arrived.
        """
        if generation != self.generation:
            return Verdict(False, "the mission ended while decision was asked")
        if confirmed is None:
            return Verdict(False, f"decision does not stand behind it: {refusal}")
        if confirmed != commit:
            return Verdict(
                False,
                f"decision committed another trajectory for mission {commit.mission_id!r} leg "
                f"{commit.leg_index} (plan {confirmed.trajectory.plan_id!r}, committed at "
                f"{confirmed.stamp_s:.3f} s)",
            )
        previous = self.active_mission_id
        self.active = commit
        if previous is not None and previous != commit.mission_id:
            return Verdict(True, f"committed by decision; replaces mission {previous!r}")
        return Verdict(True, "committed by decision")

    def end(self) -> None:
        """The active mission ended (terminate): nothing is followed until the next commit."""
        self.active = None
        self.generation += 1
