"""How old a message is by its sender's clock, when the two clocks need not agree.

A receiver that judges freshness by its own receive times is fooled by a backlog: messages
queued while it (or the network) was frozen arrive together and all look new. The sender's
stamp says when each was made. The two clocks may have any offset, so ``StampAge`` keeps the
least ``receive - stamp`` seen from one sender (the clock offset plus the quickest delivery);
a message's age at ``now`` is then ``now - stamp`` minus that least offset. It grows with
silence (no new message) and with a backlog (old stamps delivered late) alike.

Assumption: both clocks run at the same rate (both monotonic, or both the simulation clock).
A sender whose clock runs slower than the receiver's ages steadily and ends up stale, which
fails safe; one that runs faster looks fresher than it is by the drift accumulated since the
least offset was seen. The command authority of the bridges judges control's commands by
the same rule.
"""

from __future__ import annotations

import math


class StampAge:
    """The age of one sender's messages by its own clock (s)."""

    def __init__(self) -> None:
        self._least_offset_s = math.inf

    def observe(self, stamp_s: float, received_s: float) -> None:
        """Take a message stamped ``stamp_s`` (sender's clock, s) received at ``received_s``
        (the receiver's clock, s)."""
        self._least_offset_s = min(self._least_offset_s, received_s - stamp_s)

    def age_s(self, stamp_s: float, now_s: float) -> float:
        """How old (s) the message stamped ``stamp_s`` is at ``now_s`` (receiver's clock);
        infinite before any message was observed."""
        return now_s - stamp_s - self._least_offset_s
