"""The ground station's RC stream over UDP: the wire format both ends share.

One datagram is one ``GroundRcPacket`` encoded with msgpack (msgspec): the sender's id, a
sequence number that increases by at least one per packet, the sender's stamp (s, its own
monotonic clock) and the channels (µs, channel 1 first). ``is_failsafe`` lets the ground
station say its own input is gone (a joystick unplugged): that is RC loss, not a command.
``is_handback``: the ground station ends its stream on purpose (its operator left manual):
a gateway whose stream overrides a radio hands the sticks back to the radio at once instead
of reporting the stream's silence as loss. Both flags are left out of the bytes when false
(``omit_defaults``) and read as false when absent, so a sender or a receiver that predates
``is_handback`` still understands the other.

The ground station (``services/gcs``, ``landair rc --udp``) encodes; the RC gateway's
``ground_stream`` decodes and judges (stale, replayed, foreign packets). Services do not
import each other, so the contract lives here.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from schemas.base import Name, Stamp


class GroundRcPacket(
    msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, omit_defaults=True
):
    """One UDP datagram of the ground station's RC stream (see the module docstring)."""

    sender: Name
    sequence: Annotated[int, msgspec.Meta(ge=1, le=2**63 - 1)]
    stamp_s: Stamp
    channels_us: list[Annotated[int, msgspec.Meta(ge=800, le=2200)]]
    is_failsafe: bool = False
    is_handback: bool = False


_ENCODER = msgspec.msgpack.Encoder()
_DECODER = msgspec.msgpack.Decoder(GroundRcPacket)


def encode_packet(packet: GroundRcPacket) -> bytes:
    """The datagram of ``packet``."""
    return _ENCODER.encode(packet)


def decode_packet(data: bytes) -> GroundRcPacket:
    """The packet of a datagram; raise ``msgspec.DecodeError`` (or ``ValidationError``)
    naming what is wrong."""
    return _DECODER.decode(data)
