"""World ENU metres <-> WGS-84 geodetic degrees about the world's ``origin_geodetic``.

The one conversion every service uses (the simulator's GPS and MAVLink positions; perception's
GPS fusion when it is built), through pymap3d on the WGS-84 ellipsoid: exact for the plane
tangent at the origin, so a point far from the origin keeps its true distance and bearing.

World frame: x east, y north, z up, metres, tangent to the ellipsoid at the origin (design
§4). Geodetic: latitude and longitude in degrees, altitude in metres in the datum of the
origin's own altitude. pymap3d treats it as height above the ellipsoid; an origin given above
mean sea level works the same, because the geoid's separation from the ellipsoid changes by
a few centimetres at most over the few kilometres a world spans. Because the plane is
tangent, the ground z = 0 rises above the ellipsoid away from the origin (7.8 cm at 1 km,
31 cm at 2 km).
"""

from __future__ import annotations

import math

import pymap3d

GeodeticPoint = tuple[float, float, float]
"""Latitude (deg), longitude (deg), altitude (m)."""

WGS84 = pymap3d.Ellipsoid.from_name("wgs84")

DEFAULT_ORIGIN_GEODETIC: GeodeticPoint = (31.30, 120.60, 10.0)
"""Where a world without ``origin_geodetic`` is placed (Suzhou, 10 m)."""


class GeodesyError(ValueError):
    """A position or origin that cannot be converted (not finite, latitude beyond a pole)."""


def check_origin(origin: GeodeticPoint) -> None:
    """Raise ``GeodesyError`` unless ``origin`` can anchor a world's ENU frame."""
    latitude, longitude, altitude = origin
    if not all(math.isfinite(value) for value in origin):
        raise GeodesyError(f"origin_geodetic must be finite, got {origin}")
    if not -90.0 < latitude < 90.0 or not -180.0 <= longitude <= 180.0:
        # At a pole east and north are undefined.
        raise GeodesyError(
            f"origin_geodetic latitude must be in (-90, 90) deg and longitude in [-180, 180] "
            f"deg, got {latitude}, {longitude}"
        )


def enu_to_geodetic(position_m: tuple[float, float, float], origin: GeodeticPoint) -> GeodeticPoint:
    """(latitude deg, longitude deg, altitude m) of world ENU ``position_m`` (m)."""
    check_origin(origin)
    if not all(math.isfinite(value) for value in position_m):
        raise GeodesyError(f"position_m must be finite, got {position_m}")
    latitude, longitude, altitude = pymap3d.enu2geodetic(
        position_m[0], position_m[1], position_m[2], *origin, ell=WGS84, deg=True
    )
    return float(latitude), float(longitude), float(altitude)


def geodetic_to_enu(point: GeodeticPoint, origin: GeodeticPoint) -> tuple[float, float, float]:
    """World ENU position (m) of geodetic ``point`` (latitude deg, longitude deg, altitude m)."""
    check_origin(origin)
    latitude, longitude, altitude = point
    if not all(math.isfinite(value) for value in point) or not -90.0 <= latitude <= 90.0:
        raise GeodesyError(f"point must be finite with latitude in [-90, 90] deg, got {point}")
    east, north, up = pymap3d.geodetic2enu(
        latitude, longitude, altitude, *origin, ell=WGS84, deg=True
    )
    return float(east), float(north), float(up)
