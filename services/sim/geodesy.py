"""World ENU metres <-> geodetic degrees around the world's origin (flat-Earth, small areas).

Good to millimetres over a few kilometres, which is all a world spans.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_378_137.0
DEFAULT_ORIGIN = (31.30, 120.60, 10.0)
"""Latitude (deg), longitude (deg), altitude (m) when the world gives no origin."""


def enu_to_geodetic(
    position_m: tuple[float, float, float], origin: tuple[float, float, float]
) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m) of world ENU ``position_m``."""
    latitude0, longitude0, altitude0 = origin
    latitude = latitude0 + math.degrees(position_m[1] / EARTH_RADIUS_M)
    longitude = longitude0 + math.degrees(
        position_m[0] / (EARTH_RADIUS_M * math.cos(math.radians(latitude0)))
    )
    return latitude, longitude, altitude0 + position_m[2]
