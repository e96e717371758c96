"""World ENU <-> WGS-84 geodetic (landlib.geodesy) against pymap3d and the ellipsoid itself."""

from __future__ import annotations

import math

import pymap3d
import pymap3d.vincenty
import pytest
from hypothesis import given
from hypothesis import strategies as st

from landlib.geodesy import GeodesyError, enu_to_geodetic, geodetic_to_enu

ORIGIN = (31.30, 120.60, 10.0)
SEMIMAJOR_AXIS_M = 6_378_137.0
FLATTENING = 1.0 / 298.257223563
"""The WGS-84 defining parameters (NIMA TR8350.2)."""


def radii_of_curvature_m(latitude_deg: float) -> tuple[float, float]:
    """WGS-84 meridian (north-south) and prime-vertical (east-west) radii at a latitude."""
    eccentricity_squared = FLATTENING * (2.0 - FLATTENING)
    sine = math.sin(math.radians(latitude_deg))
    denominator = 1.0 - eccentricity_squared * sine**2
    meridian = SEMIMAJOR_AXIS_M * (1.0 - eccentricity_squared) / denominator**1.5
    return meridian, SEMIMAJOR_AXIS_M / math.sqrt(denominator)


def test_one_kilometre_north_is_one_kilometre_on_the_ellipsoid() -> None:
    latitude, longitude, _ = enu_to_geodetic((0.0, 1000.0, 0.0), ORIGIN)
    meridian_m, _ = radii_of_curvature_m(ORIGIN[0] + (latitude - ORIGIN[0]) / 2)
    # The old spherical model (radius 6378137 m) put this point 996.0 m north.
    assert math.radians(latitude - ORIGIN[0]) * meridian_m == pytest.approx(1000.0, abs=0.002)
    assert longitude == pytest.approx(ORIGIN[1], abs=1e-12)
    distance_m, azimuth_deg = pymap3d.vincenty.vdist(ORIGIN[0], ORIGIN[1], latitude, longitude)
    # Along the surface (Vincenty) 1.6 mm shorter than the 1 km on the tangent plane.
    assert float(distance_m) == pytest.approx(1000.0, abs=0.002)
    assert float(azimuth_deg) == pytest.approx(0.0, abs=1e-9)


def test_one_kilometre_east_is_one_kilometre_on_the_ellipsoid() -> None:
    latitude, longitude, _ = enu_to_geodetic((1000.0, 0.0, 0.0), ORIGIN)
    _, prime_vertical_m = radii_of_curvature_m(ORIGIN[0])
    east_m = (
        math.radians(longitude - ORIGIN[1]) * prime_vertical_m * math.cos(math.radians(ORIGIN[0]))
    )
    assert east_m == pytest.approx(1000.0, abs=0.002)
    distance_m, _ = pymap3d.vincenty.vdist(ORIGIN[0], ORIGIN[1], latitude, longitude)
    assert float(distance_m) == pytest.approx(1000.0, abs=0.002)


def test_the_tangent_plane_rises_above_the_ellipsoid_away_from_the_origin() -> None:
    _, _, altitude = enu_to_geodetic((0.0, 1000.0, 0.0), ORIGIN)
    meridian_m, _ = radii_of_curvature_m(ORIGIN[0])
    assert altitude - ORIGIN[2] == pytest.approx(1000.0**2 / (2 * meridian_m), abs=1e-4)
    assert enu_to_geodetic((0.0, 0.0, 25.0), ORIGIN) == pytest.approx((31.30, 120.60, 35.0))


def test_one_kilometre_north_and_back_is_within_a_millimetre() -> None:
    point = enu_to_geodetic((0.0, 1000.0, 0.0), ORIGIN)
    back = geodetic_to_enu(point, ORIGIN)
    assert math.dist(back, (0.0, 1000.0, 0.0)) < 1e-3


def test_is_exactly_pymap3d_on_wgs84() -> None:
    position_m = (123.4, -987.6, 54.3)
    expected = pymap3d.enu2geodetic(*position_m, *ORIGIN)  # pymap3d's default ellipsoid: WGS-84
    assert enu_to_geodetic(position_m, ORIGIN) == tuple(float(value) for value in expected)
    point = (31.31, 120.59, 42.0)
    expected_enu = pymap3d.geodetic2enu(*point, *ORIGIN)
    assert geodetic_to_enu(point, ORIGIN) == tuple(float(value) for value in expected_enu)


@given(
    east_m=st.floats(-5000.0, 5000.0),
    north_m=st.floats(-5000.0, 5000.0),
    up_m=st.floats(-200.0, 500.0),
    latitude_deg=st.floats(-85.0, 85.0),
    longitude_deg=st.floats(-180.0, 180.0),
)
def test_round_trip_anywhere_on_earth_is_within_a_millimetre(
    east_m: float, north_m: float, up_m: float, latitude_deg: float, longitude_deg: float
) -> None:
    origin = (latitude_deg, longitude_deg, 10.0)
    point = enu_to_geodetic((east_m, north_m, up_m), origin)
    assert -90.0 <= point[0] <= 90.0 and -180.0 <= point[1] <= 180.0
    back = geodetic_to_enu(point, origin)
    assert math.dist(back, (east_m, north_m, up_m)) < 1e-3


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: enu_to_geodetic((math.nan, 0.0, 0.0), ORIGIN), "position_m must be finite"),
        (lambda: enu_to_geodetic((0.0, 0.0, 0.0), (90.0, 0.0, 0.0)), "latitude must be in"),
        (lambda: enu_to_geodetic((0.0, 0.0, 0.0), (0.0, math.inf, 0.0)), "must be finite"),
        (lambda: geodetic_to_enu((91.0, 0.0, 0.0), ORIGIN), "latitude in \\[-90, 90\\]"),
    ],
)
def test_bad_input_is_refused_naming_it(call, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GeodesyError, match=message):
        call()
