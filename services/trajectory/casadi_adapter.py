"""CasADi adapter: the optimisation problems of time parametrisation (CasADi idioms live here).

Two problems, each built once per size and reused (building a solver costs milliseconds,
solving one costs about a millisecond):

- ``SpeedProfileSolver``: the minimum-time speed profile along a fixed path. With
  ``b_i = v_i²`` at equally spaced arc lengths, speed, lateral-acceleration and steering-rate
  limits are upper bounds on ``b_i`` and the longitudinal acceleration limits are linear in
  ``b`` (``b_{i+1} - b_i = 2·a·Δs``), so the problem is a linear programme (HiGHS). Maximising
  ``Σ b_i`` gives the pointwise largest feasible profile, which is also the fastest one.
- ``JerkSmoother``: a one-axis triple integrator (piecewise-constant jerk) over ``N`` knots
  with fixed step, condensed onto the jerks: minimum squared jerk plus tracking of a
  reference, with per-knot bounds on position, velocity and acceleration and a jerk bound.
  A dense convex QP (DAQP, HiGHS as the fallback); positions are exact polynomials of the
  jerks, so sampling the result between knots is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi
import numpy as np

from services.trajectory.aliases import FloatArray

HIGHS_TIME_LIMIT_S = 0.02
"""Wall-clock limit of the fallback QP solve (s); a normal solve takes about 12 ms."""


class SolverFailure(Exception):
    """The optimisation problem is infeasible or the solver did not converge."""


class SpeedProfileSolver:
    """Minimum-time speed profile over ``point_count`` equally spaced path points."""

    def __init__(self, point_count: int) -> None:
        self.point_count = point_count
        difference = np.zeros((point_count - 1, point_count))
        rows = np.arange(point_count - 1)
        difference[rows, rows] = -1.0
        difference[rows, rows + 1] = 1.0
        self._difference = casadi.DM(difference)
        self._solver = casadi.conic(
            "speed_profile",
            "highs",
            {"h": casadi.Sparsity(point_count, point_count), "a": self._difference.sparsity()},
            # Presolve costs more than it saves on a problem this small (1.7 ms instead of 4).
            {"error_on_fail": False, "highs": {"output_flag": False, "presolve": "off"}},
        )

    def solve(
        self,
        step_m: float,
        speed_cap_m_s: FloatArray,
        acceleration_m_s2: float | FloatArray,
        deceleration_m_s2: float | FloatArray,
        start_speed_m_s: float,
        end_speed_m_s: float,
    ) -> FloatArray:
        """Speeds (m/s) at the points, under the caps and acceleration limits (one for the
        whole path, or one per interval between points)."""
        intervals = (self.point_count - 1,)
        squared_cap = np.square(np.asarray(speed_cap_m_s, dtype=float))
        lower = np.zeros(self.point_count)
        upper = squared_cap.copy()
        for index, speed in ((0, start_speed_m_s), (-1, end_speed_m_s)):
            if speed**2 > upper[index] + 1e-9:
                raise SolverFailure(f"boundary speed {speed:.2f} m/s exceeds the cap there")
            lower[index] = upper[index] = speed**2
        result = self._solver(
            g=-np.ones(self.point_count),
            a=self._difference,
            lba=np.broadcast_to(-2.0 * np.asarray(deceleration_m_s2) * step_m, intervals),
            uba=np.broadcast_to(2.0 * np.asarray(acceleration_m_s2) * step_m, intervals),
            lbx=lower,
            ubx=upper,
        )
        if not self._solver.stats()["success"]:
            raise SolverFailure("speed profile LP is infeasible")
        squared = np.clip(np.asarray(result["x"]).ravel(), 0.0, upper)
        return np.sqrt(squared)


@dataclass(frozen=True)
class AxisBounds:
    """Bounds of one axis: per knot (``knot_count + 1`` values) on position, velocity and
    acceleration, per interval (``knot_count`` values) on jerk; SI units, ±inf where free.

    Hold an axis still by zero jerk bounds rather than by equal position bounds at successive
    knots: the latter are linearly dependent equalities that make the active-set solvers cycle.
    """

    position_low: FloatArray
    position_high: FloatArray
    velocity_low: FloatArray
    velocity_high: FloatArray
    acceleration_low: FloatArray
    acceleration_high: FloatArray
    jerk_low: FloatArray
    jerk_high: FloatArray


class JerkSmoother:
    """Minimum-jerk tracking of a reference on one axis, ``knot_count`` jerk intervals.

    DAQP solves it in about 2 ms for 50 knots; on the rare degenerate problem it gives up
    (pinned vertical phases make many equalities dependent) and HiGHS (about 12 ms) answers
    instead. qpOASES was tried and dropped: CasADi hot-starts it from the previous call, which
    fails across axes.
    """

    def __init__(self, knot_count: int) -> None:
        self.knot_count = knot_count
        rows = 3 * (knot_count + 1)
        sparsity = {
            "h": casadi.Sparsity.dense(knot_count, knot_count),
            "a": casadi.Sparsity.dense(rows, knot_count),
        }
        # Both get limits: DAQP cycles forever on some infeasible problems, and a flight
        # that needs more time than the reference gives is infeasible (the caller stretches).
        self._solvers = [
            casadi.conic(
                "jerk_smoother_daqp",
                "daqp",
                sparsity,
                {"error_on_fail": False, "daqp": {"iter_limit": 2000}},
            ),
            casadi.conic(
                "jerk_smoother_highs",
                "highs",
                sparsity,
                {
                    "error_on_fail": False,
                    "highs": {"output_flag": False, "time_limit": HIGHS_TIME_LIMIT_S},
                },
            ),
        ]

    def condensed(self, step_s: float, initial_state: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Matrices with ``states = offset + matrix @ jerks``, states stacked [p; v; a]."""
        count = self.knot_count
        h = step_s
        transition = np.array([[1.0, h, h * h / 2.0], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
        input_vector = np.array([h**3 / 6.0, h * h / 2.0, h])
        matrix = np.zeros((3, count + 1, count))
        offset = np.zeros((3, count + 1))
        state = np.asarray(initial_state, dtype=float)
        offset[:, 0] = state
        response = np.zeros((3, count))
        for knot in range(1, count + 1):
            state = transition @ state
            offset[:, knot] = state
            # Every earlier jerk's influence propagates one more step; the newest enters.
            response = transition @ response
            response[:, knot - 1] = input_vector
            matrix[:, knot, :] = response
        return offset.reshape(-1), matrix.reshape(3 * (count + 1), count)

    def solve(
        self,
        step_s: float,
        initial_state: FloatArray,
        reference_m: FloatArray,
        bounds: AxisBounds,
        tracking_weight: float,
        jerk_weight: float,
    ) -> FloatArray:
        """The jerks (m/s³) of each interval; raise ``SolverFailure`` when infeasible."""
        count = self.knot_count
        offset, matrix = self.condensed(step_s, initial_state)
        position_rows = matrix[: count + 1]
        tracking_error = offset[: count + 1] - reference_m
        hessian = 2.0 * (
            tracking_weight * position_rows.T @ position_rows + jerk_weight * step_s * np.eye(count)
        )
        gradient = 2.0 * tracking_weight * position_rows.T @ tracking_error
        lower = (
            np.concatenate([bounds.position_low, bounds.velocity_low, bounds.acceleration_low])
            - offset
        )
        upper = (
            np.concatenate([bounds.position_high, bounds.velocity_high, bounds.acceleration_high])
            - offset
        )
        for solver in self._solvers:
            result = solver(
                h=hessian,
                g=gradient,
                a=matrix,
                lba=lower,
                uba=upper,
                lbx=bounds.jerk_low,
                ubx=bounds.jerk_high,
            )
            if solver.stats()["success"]:
                return np.asarray(result["x"]).ravel()
        raise SolverFailure("jerk-limited air trajectory QP is infeasible")


class SolverCache:
    """One solver per size, built on first use (sizes come from the config, so few)."""

    def __init__(self) -> None:
        self._profiles: dict[int, SpeedProfileSolver] = {}
        self._smoothers: dict[int, JerkSmoother] = {}

    def speed_profile(self, point_count: int) -> SpeedProfileSolver:
        """The speed-profile LP for ``point_count`` points."""
        if point_count not in self._profiles:
            self._profiles[point_count] = SpeedProfileSolver(point_count)
        return self._profiles[point_count]

    def jerk_smoother(self, knot_count: int) -> JerkSmoother:
        """The jerk QP for ``knot_count`` intervals."""
        if knot_count not in self._smoothers:
            self._smoothers[knot_count] = JerkSmoother(knot_count)
        return self._smoothers[knot_count]
