"""Back to autonomy when no plan starts here: ask decision for one, then engage.

Two refusals of the operator's request for autonomy are answered by a plan from where the
vehicle is:

- After a manual takeover. A takeover terminates the mission (decision drops it, control
  drops its trajectory), so the pilot's switch back to autonomous finds no trajectory. That
  refusal is the operator asking to go on: a ``TaskCommand`` "resume" (decision plans the
  terminated task from where the vehicle is now and commits it).
- After a hold, when the vehicle stopped away from the trajectory's start (a failsafe's
  stop from speed, or an operator's hold, after decision had re-planned from a point ahead
  of the moving vehicle): the gate refuses a trajectory that does not start within its
  re-engage offset. A ``TaskCommand`` "replan" (decision plans the task under way again from
  the vehicle's position and commits it).

Either way ``Resume`` sends one command per open request and keeps the operator's request
open for ``wait_s``. Once control has taken a new trajectory, ``Resume`` hands the gate that
request again, and the gate grants or refuses it on its usual preconditions (fresh state,
the trajectory starting at the vehicle, RC, no latched failsafe). A takeover, a hold or a
manual request meanwhile cancels it; after ``wait_s`` with no plan it lapses, and the
refusal's reason stands.

Pure: the service calls it from its loop with control's clock.
"""

from __future__ import annotations

from schemas.planning import TaskCommand
from schemas.vehicle import OperatorModeCommand
from services.control.mode_gate import Refusal


class Resume:
    """The open request for autonomy that waits for a plan from here (``wait_s``: how long it
    stays open, s)."""

    def __init__(self, wait_s: float) -> None:
        self.wait_s = wait_s
        self.is_after_takeover = False
        self.open_until_s: float | None = None
        self.has_new_trajectory = False

    def on_takeover(self) -> None:
        """A takeover ended the mission: the next refused request for autonomy resumes it."""
        self.is_after_takeover = True
        self.open_until_s = None

    def on_other_request(self) -> None:
        """A hold or manual request: the operator changed their mind."""
        self.open_until_s = None

    def on_new_trajectory(self) -> None:
        """Control took a new trajectory (decision's answer, if a request is open)."""
        self.has_new_trajectory = True

    def on_refused(self, now_s: float, refusal: Refusal) -> TaskCommand | None:
        """The gate refused autonomy at ``now_s`` (s) for ``refusal``: the command to send
        decision (once per open request), or None (no takeover before a refusal for want of a
        trajectory: there is no mission to resume)."""
        if self.open_until_s is not None:
            return None
        if refusal == "no_trajectory":
            if not self.is_after_takeover:
                return None
            command = TaskCommand(
                action="resume",
                reason="autonomous requested after a manual takeover: plan from here",
                stamp_s=now_s,
            )
        else:
            command = TaskCommand(
                action="replan",
                reason="autonomous requested away from the trajectory's start: plan from here",
                stamp_s=now_s,
            )
        self.open_until_s = now_s + self.wait_s
        self.has_new_trajectory = False
        return command

    def step(self, now_s: float) -> OperatorModeCommand | None:
        """The operator's request to hand the gate again once a new trajectory is in, or
        None; an open request lapses at its time."""
        if self.open_until_s is None:
            return None
        if now_s > self.open_until_s:
            self.open_until_s = None
            return None
        if not self.has_new_trajectory:
            return None
        self.open_until_s = None
        self.is_after_takeover = False
        return OperatorModeCommand(
            stamp_s=now_s,
            requested_mode="autonomous",
            operator="resume",
            reason="the plan from here is in",
        )
