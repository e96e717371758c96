"""The page as a stand-in remote: one page's sticks -> the RC gateway's ground stream. Pure.

A page in manual sends its sticks (keys, a gamepad) over its WebSocket several times a
second, also while nothing moves; ``PageRemote`` turns the latest into a ``GroundRcPacket``
(``landlib.ground_rc``) per period of the sender. One page drives at a time: the first to
send is the driver until it closes or is silent for ``page_timeout_s``; another page's
sticks meanwhile are refused. When the driver goes (its WebSocket closed, or silent: a tab
closed, hidden or frozen), no packet is made any more: the stream stops, and the gateway
reports RC loss after its timeout as for any silent remote. Nothing stands in for a page
that went.

The stream runs in manual only. When the vehicle's mode is no longer manual (control
granted autonomous or hold, or a failsafe held it), the stream ends on purpose: the
driver is let go and ``HANDBACK_PACKETS`` packets with ``is_handback`` (centred sticks) go
out, one per period (more than one: UDP may lose one; losing all of them is the loss path,
the safe side), so a gateway whose stream overrides the radio gives the radio back at once
instead of reporting a loss that would hold the autonomy just granted.

The sticks become pulses on the gateway's channel mapping (``landlib.rc_channels``), the
functions of the flight position the page names (they share channels: on the ground
throttle, brake and steering, the brake winning over the throttle; in the air roll, pitch,
yaw and climb). The switches are sent down (auto, ground, kill off): the page chooses the
mode with its buttons, and a gateway whose stream overrides the radio keeps the radio's
switches anyway.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from landlib.ground_rc import GroundRcPacket
from landlib.rc_channels import ChannelMapping, pulses_for

HANDBACK_PACKETS = 3
GROUND_FUNCTIONS = ("throttle", "brake", "steering")
AIR_FUNCTIONS = ("roll", "pitch", "yaw", "climb")


def ground_pulses(
    flight: Literal["ground", "air"], sticks: Mapping[str, float], mapping: ChannelMapping
) -> list[int]:
    """The channel pulses (µs) of the page's ``sticks`` in the ``flight`` position."""
    if flight == "air":
        return pulses_for({name: sticks.get(name, 0.0) for name in AIR_FUNCTIONS}, mapping)
    brake = sticks.get("brake", 0.0)
    return pulses_for(
        {
            "throttle": None if brake > 0.0 else sticks.get("throttle", 0.0),
            "brake": brake if brake > 0.0 else None,
            "steering": sticks.get("steering", 0.0),
        },
        mapping,
    )


class PageRemote:
    """The driving page, its latest pulses and when they came; the stream's sequence."""

    def __init__(self, sender: str, mapping: ChannelMapping, page_timeout_s: float) -> None:
        self.sender = sender
        self._mapping = mapping
        self._page_timeout_s = page_timeout_s
        self.driver: int | None = None
        self._pulses: list[int] = []
        self._received_s = float("-inf")
        self._sequence = 0
        self._handbacks_left = 0
        self.counters = {
            "stick_messages": 0,
            "stick_messages_refused": 0,
            "rc_packets": 0,
            "rc_handbacks": 0,
        }

    def take(
        self,
        page: int,
        flight: Literal["ground", "air"],
        sticks: Mapping[str, float],
        now_s: float,
    ) -> Literal["refused", "held", "moved"]:
        """Take ``page``'s sticks received at ``now_s`` (s): "refused" when another page
        drives, "moved" when the pulses changed (or the page starts driving: the caller
        sends a packet at once rather than at the next period), else "held". The caller
        takes sticks in manual only (``packet`` hands the stream back outside)."""
        self._release_if_silent(now_s)
        if self.driver not in (None, page):
            self.counters["stick_messages_refused"] += 1
            return "refused"
        pulses = ground_pulses(flight, sticks, self._mapping)
        is_moved = self.driver is None or pulses != self._pulses
        self.driver = page
        self._pulses = pulses
        self._received_s = now_s
        self.counters["stick_messages"] += 1
        return "moved" if is_moved else "held"

    def close(self, page: int) -> None:
        """``page`` has gone (its WebSocket closed): when it drove, the stream stops now."""
        if self.driver == page:
            self.driver = None

    def packet(self, now_s: float, stamp_s: float, is_manual: bool) -> GroundRcPacket | None:
        """The packet to send at ``now_s`` (s), stamped ``stamp_s`` (the sender's monotonic
        clock), with the vehicle in manual or not; None: no page drives, nor is the stream
        being handed back."""
        self._release_if_silent(now_s)
        if self.driver is not None and not is_manual:
            self.driver = None
            self._handbacks_left = HANDBACK_PACKETS
            self.counters["rc_handbacks"] += 1
        if self.driver is not None:
            return self._next(stamp_s, self._pulses, is_handback=False)
        if self._handbacks_left > 0:
            self._handbacks_left -= 1
            return self._next(stamp_s, ground_pulses("ground", {}, self._mapping), True)
        return None

    def _next(self, stamp_s: float, pulses: list[int], is_handback: bool) -> GroundRcPacket:
        self._sequence += 1
        self.counters["rc_packets"] += 1
        return GroundRcPacket(
            sender=self.sender,
            sequence=self._sequence,
            stamp_s=stamp_s,
            channels_us=pulses,
            is_handback=is_handback,
        )

    def _release_if_silent(self, now_s: float) -> None:
        if self.driver is not None and now_s - self._received_s > self._page_timeout_s:
            self.driver = None
