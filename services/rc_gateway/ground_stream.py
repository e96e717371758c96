"""The ground station's RC stream over UDP (beyond line of sight, the patent's data link).

One datagram is one ``GroundRcPacket`` (``landlib.ground_rc``, the wire format the ground
station shares; re-exported here for the callers that import it from the gateway).

``PacketGate`` decides which packets are taken, in this order:

1. undecodable bytes -> ``malformed``;
2. a sender other than the current one while the current one is heard (within
   ``sender_timeout_s``) -> ``foreign``; after that silence the next sender takes over (a
   restarted ground station draws a new id);
3. a sequence not above the last one taken from the sender -> ``replayed`` (a replay, a
   duplicate, or a late packet overtaken on the way);
4. ``stale``: arrived more than ``max_age_s`` after its stamp, judged by the sender's clock.
   The two clocks need not agree: the gate keeps the least ``receive - stamp`` seen from the
   sender (the clock offset plus the quickest delivery) and a packet's age is its own
   ``receive - stamp`` minus that; both clocks must run at the same rate.

Pure: the caller passes the receive time (s, the gateway's clock).
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec

from landlib.ground_rc import GroundRcPacket as GroundRcPacket
from landlib.ground_rc import decode_packet as decode_packet
from landlib.ground_rc import encode_packet as encode_packet
from services.rc_gateway.frames import RcFrame

Outcome = Literal["taken", "malformed", "foreign", "replayed", "stale"]
REJECTIONS: tuple[Outcome, ...] = ("malformed", "foreign", "replayed", "stale")


class PacketGate:
    """The current sender, its last sequence and clock offset; counts rejections by kind."""

    def __init__(self, max_age_s: float, sender_timeout_s: float) -> None:
        self._max_age_s = max_age_s
        self._sender_timeout_s = sender_timeout_s
        self.sender: str | None = None
        self._last_sequence = 0
        self._last_taken_s = -math.inf
        self._least_delay_s = math.inf
        self.counters = {f"packets_{outcome}": 0 for outcome in REJECTIONS} | {
            "packets_taken": 0,
            "sender_changes": 0,
        }

    def admit(self, data: bytes, now_s: float) -> tuple[Outcome, RcFrame | None, str]:
        """Judge a datagram received at ``now_s`` (s): the outcome, the frame when taken,
        and the reason when not."""
        try:
            packet = decode_packet(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as error:
            return self._reject("malformed", f"not a ground RC packet: {error}")
        if packet.sender != self.sender:
            if self.sender is not None and now_s - self._last_taken_s <= self._sender_timeout_s:
                return self._reject(
                    "foreign", f"from {packet.sender!r} while {self.sender!r} is heard"
                )
            self.sender = packet.sender
            self._last_sequence = 0
            self._least_delay_s = math.inf
            self.counters["sender_changes"] += 1
        if packet.sequence <= self._last_sequence:
            return self._reject(
                "replayed", f"sequence {packet.sequence} after {self._last_sequence}"
            )
        delay_s = now_s - packet.stamp_s
        age_s = delay_s - self._least_delay_s
        if age_s > self._max_age_s:
            return self._reject("stale", f"sequence {packet.sequence} {age_s:.3f} s late")
        self._least_delay_s = min(self._least_delay_s, delay_s)
        self._last_sequence = packet.sequence
        self._last_taken_s = now_s
        self.counters["packets_taken"] += 1
        frame = RcFrame(
            channels_us=tuple(packet.channels_us),
            source="ground_stream",
            is_failsafe=packet.is_failsafe,
            is_handback=packet.is_handback,
        )
        return "taken", frame, ""

    def _reject(self, outcome: Outcome, reason: str) -> tuple[Outcome, RcFrame | None, str]:
        self.counters[f"packets_{outcome}"] += 1
        return outcome, None, reason
