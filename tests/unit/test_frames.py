"""landlib.frames: world ENU <-> MAVLink NED, FLU <-> FRD, and the one angle-wrapping rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from landlib import frames

finite = st.floats(-1e4, 1e4, allow_nan=False)


@given(st.tuples(finite, finite, finite), st.tuples(finite, finite, finite))
def test_enu_ned_round_trip(
    vector: tuple[float, float, float], origin: tuple[float, float, float]
) -> None:
    back = frames.ned_to_enu(frames.enu_to_ned(vector, origin), origin)
    assert back == pytest.approx(vector, abs=1e-6)


def test_enu_to_ned_axes() -> None:
    # East 1, north 2, up 3 -> north 2, east 1, down -3.
    assert frames.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert frames.enu_to_ned((11.0, 22.0, 3.0), origin_m=(10.0, 20.0, 0.0)) == (2.0, 1.0, -3.0)
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)  # facing north
    assert frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(0.3)) == pytest.approx(0.3)


def test_body_conversions_flip_what_points_the_other_way() -> None:
    assert frames.attitude_flu_to_frd(0.1, 0.2) == (0.1, -0.2)
    assert frames.attitude_frd_to_flu(*frames.attitude_flu_to_frd(0.1, 0.2)) == (0.1, 0.2)
    assert frames.body_flu_frd((0.1, 0.2, 0.3)) == (0.1, -0.2, -0.3)


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_angle_lands_in_minus_pi_to_pi_and_keeps_the_direction(angle: float) -> None:
    wrapped = frames.wrap_angle(angle)
    assert -math.pi <= wrapped < math.pi
    assert math.cos(wrapped) == pytest.approx(math.cos(angle), abs=1e-6)
    assert math.sin(wrapped) == pytest.approx(math.sin(angle), abs=1e-6)


def test_wrap_angle_convention_at_the_seam_and_on_arrays() -> None:
    assert frames.wrap_angle(math.pi) == -math.pi  # [-π, π): π itself is -π
    assert frames.wrap_angle(-math.pi) == -math.pi
    assert frames.wrap_angle(3 * math.pi) == -math.pi
    # Just below -π: float rounding would give +π without the fold.
    assert frames.wrap_angle(-math.pi - 4.4e-16) == -math.pi
    angles = np.array([math.pi, -math.pi - 4.4e-16, 0.5, 7.0, -7.0])
    wrapped = frames.wrap_angle(angles)
    assert isinstance(wrapped, np.ndarray)
    assert wrapped.tolist() == [frames.wrap_angle(float(a)) for a in angles]
