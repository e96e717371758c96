"""The ground station's stream beside the radio (``ground_stream_overrides``). Pure.

On a vehicle with a receiver and the ground station's data link both, the gateway keeps a
``RcGateway`` (the loss rules) for each and publishes one ``RcInput``:

- the ground stream is the RC from its first valid frame until ``rc_timeout_s +
  handback_s`` after its last valid one, or until a packet says ``is_handback`` (the
  ground station's operator left manual: the radio takes over at once, no loss); before and
  after that, the radio (the primary input) is;
- its silence is RC loss as for any input: after ``rc_timeout_s`` the published ``RcInput``
  is the stream's loss ("no valid frame for 0.5 s", source ``ground_stream``) for
  ``handback_s``, so control sees the loss (manual -> hold, latched) before the radio's
  frames count again. A radio that comes back never ends a loss the operator did not see;
- while the stream is the RC, only its sticks are taken: the mode, flight and kill switches
  stay the radio's (their last valid positions through a radio loss). The ground station's
  operator chooses the mode with its buttons (``control/mode_request``), so a hand-over in
  either direction is never a flip of a switch (control acts on the switches' edges), and a
  pilot at the radio keeps the kill switch.
"""

from __future__ import annotations

import math

import msgspec

from schemas.vehicle import RcInput
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.gateway import FrameOutcome, RcGateway
from services.rc_gateway.mapping import ChannelMapping


class GroundOverride:
    """The radio's gateway and the ground stream's, and which one's ``RcInput`` counts;
    ``counters`` adds the stream's frame counts (``ground_`` + name) and the hand-overs."""

    def __init__(self, mapping: ChannelMapping, timeout_s: float, handback_s: float) -> None:
        self.primary = RcGateway(mapping, timeout_s)
        self.ground = RcGateway(mapping, timeout_s)
        self._in_charge_s = timeout_s + handback_s
        self._ground_valid_s = -math.inf
        self._is_ground = False
        self.takeovers = 0
        self.handbacks = 0

    def on_frame(self, frame: RcFrame, now_s: float) -> FrameOutcome:
        """Take one frame of either input received at ``now_s`` (s)."""
        if frame.source != "ground_stream":
            return self.primary.on_frame(frame, now_s)
        outcome = self.ground.on_frame(frame, now_s)
        if frame.is_handback:
            self._ground_valid_s = -math.inf
        elif outcome == "valid":
            self._ground_valid_s = now_s
        return outcome

    def output(self, now_s: float) -> RcInput:
        """The ``RcInput`` to publish at ``now_s`` (s)."""
        primary = self.primary.output(now_s)
        is_ground = now_s - self._ground_valid_s < self._in_charge_s
        if is_ground != self._is_ground:
            self.takeovers += is_ground
            self.handbacks += not is_ground
            self._is_ground = is_ground
        if not is_ground:
            return primary
        return msgspec.structs.replace(
            self.ground.output(now_s),
            mode_switch=primary.mode_switch,
            flight_switch=primary.flight_switch,
            is_kill=primary.is_kill,
        )

    @property
    def last_rejection(self) -> str:
        """The last bad frame's reason, of the input in charge."""
        return (self.ground if self._is_ground else self.primary).last_rejection

    @property
    def counters(self) -> dict[str, int]:
        """The radio's counts as ``RcGateway`` names them, the stream's prefixed ``ground_``,
        and ``ground_takeovers`` / ``ground_handbacks``."""
        return (
            self.primary.counters
            | {f"ground_{name}": count for name, count in self.ground.counters.items()}
            | {"ground_takeovers": self.takeovers, "ground_handbacks": self.handbacks}
        )
