"""Control's targets in the autopilot's frame: the offset between its estimate and perception's."""

from __future__ import annotations

import math

import pytest

from services.bridges.frame_alignment import AlignmentSettings, FrameAlignment


def test_the_first_pair_sets_the_offset_with_the_autopilot_carried_to_its_arrival() -> None:
    alignment = FrameAlignment(AlignmentSettings())
    # The autopilot said (10, 20, 5) moving east at 2 m/s 0.1 s before perception's state
    # arrived: it was at (10.2, 20, 5) then, where perception put the vehicle at (10, 19.5, 5.3).
    alignment.observe((10.0, 19.5, 5.3), (10.0, 20.0, 5.0), (2.0, 0.0, 0.0), 0.1, 7.0)
    assert alignment.offset_m == pytest.approx((0.2, 0.5, -0.3))
    assert alignment.to_autopilot((1.0, 2.0, 3.0)) == pytest.approx((1.2, 2.5, 2.7))
    assert alignment.counters["alignment_pairs"] == 1


def test_a_step_in_the_offset_is_followed_over_the_time_constant() -> None:
    alignment = FrameAlignment(AlignmentSettings(time_constant_s=2.0))
    alignment.observe((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    # The autopilot's estimate jumps 1 m north: one pair a time constant later moves the
    # offset 1 - 1/e of the way, the next one (another time constant) 1 - 1/e^2.
    alignment.observe((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0), 0.0, 2.0)
    assert alignment.offset_m == pytest.approx((0.0, 1.0 - math.exp(-1.0), 0.0))
    alignment.observe((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0), 0.0, 4.0)
    assert alignment.offset_m == pytest.approx((0.0, 1.0 - math.exp(-2.0), 0.0))


def test_stale_telemetry_a_far_offset_and_nan_leave_the_last_good_offset() -> None:
    alignment = FrameAlignment(AlignmentSettings(telemetry_age_limit_s=0.3, offset_limit_m=5.0))
    alignment.observe((0.0, 0.0, 0.0), (0.3, 0.4, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    alignment.observe((0.0, 0.0, 0.0), (3.0, 4.0, 0.0), (0.0, 0.0, 0.0), 0.31, 1.0)
    alignment.observe((0.0, 0.0, 0.0), (3.0, 4.0, 0.1), (0.0, 0.0, 0.0), 0.0, 2.0)
    alignment.observe((0.0, math.nan, 0.0), (0.3, 0.4, 0.0), (0.0, 0.0, 0.0), 0.0, 3.0)
    assert alignment.offset_m == (0.3, 0.4, 0.0)
    assert alignment.counters == {
        "alignment_pairs": 1,
        "alignment_stale_telemetry": 1,
        "alignment_offset_too_far": 2,
    }
