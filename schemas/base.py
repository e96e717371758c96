"""The base of every bus message and the shared value types (units in the names)."""

from __future__ import annotations

from typing import Annotated

import msgspec


class Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A frozen, keyword-only struct that rejects unknown fields: every payload is one.

    msgspec inherits ``frozen`` and ``forbid_unknown_fields`` but not ``kw_only``, and mypy's
    dataclass_transform inherits neither, so every subclass repeats ``frozen=True,
    kw_only=True`` in its class statement (a test checks that all of them do).
    """


Finite = Annotated[float, msgspec.Meta(ge=-1e9, le=1e9)]
"""A float that is finite and inside a sane range (JSON has no NaN; this bounds the rest)."""
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=1e12)]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e12)]
PositiveInteger = Annotated[int, msgspec.Meta(ge=1, le=2**53)]
Stamp = Annotated[float, msgspec.Meta(ge=0.0)]
"""Seconds on the sender's clock (monotonic or simulation clock), never wall time."""
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Vector3 = tuple[Finite, Finite, Finite]
"""[x, y, z] in the world frame (local ENU, metres, z up) unless the field says otherwise."""
Vector2 = tuple[Finite, Finite]
Angle = Annotated[float, msgspec.Meta(ge=-7.0, le=7.0)]
"""Radians; a little wider than [-2π, 2π] so that unwrapped values still pass."""
Name = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]
Text = Annotated[str, msgspec.Meta(max_length=4000)]
