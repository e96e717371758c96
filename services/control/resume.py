"""Back to autonomy after a manual takeover: ask decision for a plan from here, then engage.

A takeover terminates the mission (decision drops it, control drops its trajectory), so the
pilot's switch back to autonomous finds no trajectory and the gate refuses it. That refusal,
after a takeover, is the operator asking to go on: ``Resume`` answers it with one
``TaskCommand`` "resume" (decision plans the terminated task from where the vehicle is now and
commits it) and keeps the operator's request open for ``wait_s``. Once control has taken the
new trajectory, ``Resume`` hands the gate that request again, and the gate grants or refuses it
on its usual preconditions (fresh state, the trajectory starting at the vehicle, RC, no latched
failsafe). A takeover, a hold or a manual request meanwhile cancels it; after ``wait_s`` with no
plan it lapses, and the refusal's reason stands.

Pure: the service calls it from its loop with control's clock.
"""

from __future__ import annotations

from schemas.planning import TaskCommand
from schemas.vehicle import OperatorModeCommand


class Resume:
    """The open request to resume after a takeover (``wait_s``: how long it stays open, s)."""

    def __init__(self, wait_s: float) -> None:
        self.wait_s = wait_s
        self.is_after_takeover = False
        self.open_until_s: float | None = None

    def on_takeover(self) -> None:
        """A takeover ended the mission: the next refused request for autonomy resumes it."""
        self.is_after_takeover = True
        self.open_until_s = None

    def on_other_request(self) -> None:
        """A hold or manual request: the operator changed their mind."""
        self.open_until_s = None

    def on_refused_without_trajectory(self, now_s: float) -> TaskCommand | None:
        """The gate refused autonomy for want of a trajectory at ``now_s`` (s): after a
        takeover, the resume to send decision (once per open request); else None."""
        if not self.is_after_takeover or self.open_until_s is not None:
            return None
        self.open_until_s = now_s + self.wait_s
        return TaskCommand(
            action="resume",
            reason="autonomous requested after a manual takeover: plan from here",
            stamp_s=now_s,
        )

    def step(self, now_s: float, has_trajectory: bool) -> OperatorModeCommand | None:
        """The operator's request to hand the gate again once a trajectory is in, or None;
        an open request lapses at its time."""
        if self.open_until_s is None:
            return None
        if now_s > self.open_until_s:
            self.open_until_s = None
            return None
        if not has_trajectory:
            return None
        self.open_until_s = None
        self.is_after_takeover = False
        return OperatorModeCommand(
            stamp_s=now_s,
            requested_mode="autonomous",
            operator="resume",
            reason="the plan from here after the takeover is in",
        )
