"""The gateway's core: frames in, ``RcInput`` out, and the RC-loss rules. Pure.

Loss rules (any one makes ``is_signal_ok`` False, and then the sticks read neutral, never the
last ones):

- no valid frame for ``timeout_s`` or longer (``timeout_s`` 0.5 s by default: at least 25
  frames of a 50 Hz link in a row);
- the receiver's failsafe flag (SBUS bit 3, the stream's ``is_failsafe``): at once;
- failsafe channel values (``mapping.check_failsafe_values``): at once.

A frame with the frame-lost flag (SBUS bit 2) repeats old values: it is not a valid frame
(it does not refresh the timeout) but not loss either, since receivers set it on single
missed frames at the edge of range; a run of them is loss through the timeout. A bad frame
(a channel missing or outside its range) is dropped and counted, likewise. The next valid
frame ends a loss.

Switches keep their last valid position through a loss, so that a loss and its end never
look like a flip of the mode or flight switch (the mode gate acts on switch edges).
``link_quality`` is the receiver's own (MAVLink RSSI) when it reports one, else the share of
valid frames among the last ``QUALITY_WINDOW`` frames received; 0 while the signal is lost.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal, get_args

from schemas.vehicle import RcInput
from services.rc_gateway.frames import RcFrame, Source
from services.rc_gateway.mapping import (
    BadFrame,
    ChannelMapping,
    Sticks,
    check_failsafe_values,
    map_frame,
)

QUALITY_WINDOW = 50
CHANNEL_LOW_US, CHANNEL_HIGH_US = 800, 2200
"""The range ``RcInput.channels_us`` admits."""
FrameOutcome = Literal["valid", "bad", "frame_lost", "failsafe_flag", "failsafe_values"]


class RcGateway:
    """Turns ``RcFrame``s into ``RcInput``s; ``counters`` counts frames by outcome and loss
    episodes. The caller serialises ``on_frame`` and ``output`` (one lock)."""

    def __init__(self, mapping: ChannelMapping, timeout_s: float) -> None:
        self._mapping = mapping
        self._timeout_s = timeout_s
        self._sticks: Sticks | None = None
        self._frame: RcFrame | None = None
        self._valid_s = -math.inf
        self._loss: str | None = None
        self._mode_switch: Literal["auto", "manual"] = "auto"
        self._flight_switch: Literal["ground", "air"] = "ground"
        self._is_kill = False
        self._source: Source | None = None
        self._recent: deque[bool] = deque(maxlen=QUALITY_WINDOW)
        self._was_ok = False
        self.last_rejection = ""
        self.counters = {f"frames_{outcome}": 0 for outcome in get_args(FrameOutcome)} | {
            "loss_episodes": 0
        }

    def on_frame(self, frame: RcFrame, now_s: float) -> FrameOutcome:
        """Take one frame received at ``now_s`` (s); return what it was."""
        outcome = self._classify(frame)
        self.counters[f"frames_{outcome}"] += 1
        self._recent.append(outcome == "valid")
        if outcome == "valid":
            self._valid_s = now_s
        self._source = frame.source
        return outcome

    def _classify(self, frame: RcFrame) -> FrameOutcome:
        if frame.is_failsafe:
            self._lose("receiver failsafe flag")
            return "failsafe_flag"
        if check_failsafe_values(frame, self._mapping):
            self._lose(
                f"failsafe value on channel {self._mapping.failsafe_channel} "
                f"(below {self._mapping.failsafe_below_us} µs)"
            )
            return "failsafe_values"
        if frame.is_frame_lost:
            return "frame_lost"
        try:
            sticks = map_frame(frame, self._mapping)
        except BadFrame as error:
            self.last_rejection = str(error)
            return "bad"
        self._sticks = sticks
        self._frame = frame
        self._loss = None
        self._mode_switch = sticks.mode_switch
        self._flight_switch = sticks.flight_switch
        self._is_kill = sticks.is_kill
        return "valid"

    def _lose(self, reason: str) -> None:
        self._loss = reason
        self._sticks = None

    def loss_reason(self, now_s: float) -> str:
        """Why the signal counts as lost at ``now_s`` (s), "" when it is live."""
        if self._loss is not None:
            return self._loss
        if self._sticks is None:
            return "no valid frame yet"
        if now_s - self._valid_s >= self._timeout_s:
            return f"no valid frame for {self._timeout_s} s"
        return ""

    def output(self, now_s: float) -> RcInput:
        """The ``RcInput`` to publish at ``now_s`` (s)."""
        reason = self.loss_reason(now_s)
        is_ok = not reason
        if self._was_ok and not is_ok:
            self.counters["loss_episodes"] += 1
        self._was_ok = is_ok
        sticks = self._sticks if is_ok else None
        frame = self._frame if is_ok else None
        return RcInput(
            stamp_s=now_s,
            throttle=sticks.throttle if sticks else 0.0,
            steering=sticks.steering if sticks else 0.0,
            roll=sticks.roll if sticks else 0.0,
            pitch=sticks.pitch if sticks else 0.0,
            yaw=sticks.yaw if sticks else 0.0,
            mode_switch=self._mode_switch,
            is_signal_ok=is_ok,
            channels_us=_provided(frame) if frame else [],
            brake=sticks.brake if sticks else 0.0,
            climb=sticks.climb if sticks else 0.0,
            flight_switch=self._flight_switch,
            is_kill=self._is_kill,
            source=self._source or "none",
            link_quality=self._link_quality() if is_ok else 0.0,
            loss_reason=reason,
        )

    def _link_quality(self) -> float:
        if self._frame is not None and self._frame.link_quality is not None:
            return self._frame.link_quality
        return sum(self._recent) / len(self._recent) if self._recent else 0.0


def _provided(frame: RcFrame) -> list[int]:
    """The channels up to the first one the frame does not provide or that lies outside
    ``RcInput``'s 800..2200 µs (an unmapped channel of a MAVLink frame may)."""
    provided: list[int] = []
    for pulse in frame.channels_us:
        if pulse is None or not CHANNEL_LOW_US <= pulse <= CHANNEL_HIGH_US:
            break
        provided.append(pulse)
    return provided
