"""The stop along a committed ground trajectory (``services/decision/stopping.py``): on the
path, braking at the planned stop's deceleration, on the trajectory's time base."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from schemas.planning import Trajectory, TrajectorySample
from services.decision.stopping import stop_along


def ground(points: list[tuple[float, float]], modes: list[str] | None = None) -> Trajectory:
    """A trajectory through ``points`` (m, on the ground), a second apart, heading along."""
    samples = []
    for index, (x, y) in enumerate(points):
        following = points[min(index + 1, len(points) - 1)]
        previous = points[max(index - 1, 0)]
        yaw = math.atan2(following[1] - previous[1], following[0] - previous[0])
        samples.append(
            TrajectorySample(
                t_s=float(index),
                position_m=(x, y, 0.0),
                velocity_m_s=(0.0, 0.0, 0.0),
                yaw_rad=yaw,
                mode=(modes[index] if modes else "drive"),  # type: ignore[arg-type]
            )
        )
    return Trajectory(plan_id="m.0", samples=samples, stamp_s=100.0)


def test_a_car_at_4_m_s_stops_in_its_lane_round_the_corner() -> None:
    """A car 1 m short of a right-angle corner at 4 m/s, braking at 2 m/s²: 4 m and 2 s, 1 m
    to the corner and 3 m beyond it, on the path."""
    trajectory = ground([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])
    stop = stop_along(trajectory, 3.0, (9.0, 0.2, 0.0), 4.0, 2.0, "m.0.stop")
    assert stop is not None and stop.plan_id == "m.0.stop" and stop.stamp_s == 100.0
    first, last = stop.samples[0], stop.samples[-1]
    assert first.t_s == 3.0 and first.position_m == (9.0, 0.0, 0.0)
    assert first.velocity_m_s[0] == 4.0
    assert last.t_s == 5.0 and last.velocity_m_s == (0.0, 0.0, 0.0)
    assert np.allclose(last.position_m, (10.0, 3.0, 0.0))
    after_a_second = stop.samples[10]  # 3 m on: 2 m past the corner, at 2 m/s northwards
    assert np.allclose(after_a_second.position_m, (10.0, 2.0, 0.0))
    assert np.allclose(after_a_second.velocity_m_s, (0.0, 2.0, 0.0))
    assert math.pi / 4.0 < last.yaw_rad < math.pi / 2.0  # turning to the path's heading
    assert len(stop.samples) == 21  # every 0.1 s


def test_a_stop_longer_than_the_path_brakes_harder_to_stop_at_its_end() -> None:
    trajectory = ground([(0.0, 0.0), (2.0, 0.0)])
    stop = stop_along(trajectory, 0.0, (0.0, 0.0, 0.0), 4.0, 2.0, "m.0.stop")
    assert stop is not None
    assert np.allclose(stop.samples[-1].position_m, (2.0, 0.0, 0.0))
    assert math.isclose(stop.samples[-1].t_s, 1.0)  # 8 m/s² instead of 2


def test_nothing_to_brake_for_a_standing_car_or_off_the_ground() -> None:
    trajectory = ground([(0.0, 0.0), (10.0, 0.0)])
    assert stop_along(trajectory, 0.0, (1.0, 0.0, 0.0), 0.0, 2.0, "s") is None
    flying = ground([(0.0, 0.0), (10.0, 0.0)], modes=["fly", "fly"])
    assert stop_along(flying, 0.0, (1.0, 0.0, 0.0), 3.0, 2.0, "s") is None


def test_the_ground_part_ends_at_the_take_off() -> None:
    trajectory = ground([(0.0, 0.0), (3.0, 0.0), (6.0, 0.0)], modes=["drive", "drive", "fly"])
    stop = stop_along(trajectory, 0.0, (0.0, 0.0, 0.0), 5.0, 2.0, "s")
    assert stop is not None
    assert np.allclose(stop.samples[-1].position_m, (3.0, 0.0, 0.0))


points = st.lists(st.tuples(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0)), min_size=2, max_size=8)


@settings(max_examples=200, deadline=None)
@example(  # a path 60 nm long: the stop takes 0.1 µs, and still starts now
    path=[(0.0, 0.0), (0.0, 5.960464477539063e-08)],
    position=(0.0, 0.0),
    speed=1.0,
    deceleration=1.0,
    now_t=0.0,
)
@given(
    path=points,
    position=st.tuples(st.floats(-60.0, 60.0), st.floats(-60.0, 60.0)),
    speed=st.floats(0.1, 15.0),
    deceleration=st.floats(0.5, 8.0),
    now_t=st.floats(0.0, 100.0),
)
def test_any_stop_brakes_monotonically_along_the_path_to_a_standstill(
    path: list[tuple[float, float]],
    position: tuple[float, float],
    speed: float,
    deceleration: float,
    now_t: float,
) -> None:
    trajectory = ground(path)
    stop = stop_along(trajectory, now_t, (*position, 0.0), speed, deceleration, "s")
    length = sum(math.dist(a, b) for a, b in zip(path, path[1:], strict=False))
    if stop is None:
        return
    assert length > 0.0
    samples = stop.samples
    times = [sample.t_s for sample in samples]
    assert all(later > earlier for earlier, later in zip(times, times[1:], strict=False))
    assert times[0] == now_t
    speeds = [math.hypot(*sample.velocity_m_s[:2]) for sample in samples]
    assert speeds[0] <= speed + 1e-9 and speeds[-1] == 0.0
    assert all(later <= earlier + 1e-9 for earlier, later in zip(speeds, speeds[1:], strict=False))
    travelled = sum(
        math.dist(a.position_m, b.position_m) for a, b in zip(samples, samples[1:], strict=False)
    )
    assert travelled <= speed * speed / (2.0 * deceleration) + 1e-6
    assert travelled <= length + 1e-6
    assert all(math.isfinite(value) for sample in samples for value in sample.position_m)


def test_a_position_heard_a_while_ago_is_carried_on_along_the_path() -> None:
    """Decision heard the car at (2, 0) 1.5 s ago at 4 m/s (it was planning): the car is 6 m
    further on by now, round the corner, and the stop starts there."""
    trajectory = ground([(0.0, 0.0), (5.0, 0.0), (5.0, 20.0)])
    stop = stop_along(trajectory, 1.5, (2.0, 0.0, 0.0), 4.0, 2.0, "s", ahead_m=6.0)
    assert stop is not None
    assert np.allclose(stop.samples[0].position_m, (5.0, 3.0, 0.0))
    assert np.allclose(stop.samples[-1].position_m, (5.0, 7.0, 0.0))
    assert stop_along(trajectory, 1.5, (2.0, 0.0, 0.0), 4.0, 2.0, "s", ahead_m=30.0) is None
