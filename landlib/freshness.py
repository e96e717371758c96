"""How old a message is by its sender's clock, when the two clocks need not agree.

A receiver that judges freshness by its own receive times is fooled by a backlog: messages
queued while it (or the network) was frozen arrive together and all look new. The sender's
stamp says when each was made. The two clocks may have any offset, so ``StampAge`` keeps the
least ``receive - stamp`` seen from one sender (the clock offset plus the quickest delivery);
a message's age at ``now`` is then ``now - stamp`` minus that least offset. It grows with
silence (no new message) and with a backlog (old stamps delivered late) alike.

Assumption: both clocks run at the same rate (both monotonic, or both the simulation clock)
within ``drift_allowance`` (s per s): the least offset creeps up by that much, so that a
sender whose clock falls behind for good (a simulator that lost time on a slow machine, a
clock step) is judged fresh again after a while instead of stale for ever, while a backlog
of a few seconds still shows its full age (a 3 s freeze: 3 s less 0.03 s at 1 %). A sender
whose clock runs slower than that ages steadily and ends up stale, which fails safe. The
bridges' command authority judges control's commands with it too (without the allowance, and
observing only the commands it takes).
"""

from __future__ import annotations

import math


class StampAge:
    """The age of one sender's messages by its own clock (s)."""

    def __init__(self, drift_allowance: float = 0.01) -> None:
        self._drift_allowance = drift_allowance
        self._least_offset_s = math.inf
        self._observed_s: float | None = None

    def observe(self, stamp_s: float, received_s: float) -> None:
        """Take a message stamped ``stamp_s`` (sender's clock, s) received at ``received_s``
        (the receiver's clock, s; observations in the order received)."""
        if self._observed_s is not None:
            creep = self._drift_allowance * max(0.0, received_s - self._observed_s)
            self._least_offset_s += creep
        self._observed_s = received_s
        self._least_offset_s = min(self._least_offset_s, received_s - stamp_s)

    def reset(self) -> None:
        """Forget the offset: the sender's clock was reset (a new timeline)."""
        self._least_offset_s = math.inf
        self._observed_s = None

    def age_s(self, stamp_s: float, now_s: float) -> float:
        """How old (s) the message stamped ``stamp_s`` is at ``now_s`` (receiver's clock);
        infinite before any message was observed."""
        return now_s - stamp_s - self._least_offset_s
