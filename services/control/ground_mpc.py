"""Ground tracking: a linear time-varying MPC on the kinematic bicycle, solved by OSQP.

Each solve linearises the CasADi model (``casadi_model``) along the reference preview (the
first point at the measured state), builds one sparse QP over the horizon and solves it
warm-started from the previous solution shifted by one step. Decision variables are the
states x_0..x_N and the inputs u_0..u_{N-1} (target speed, steering command); the sparsity
is fixed at construction, so a solve only updates numbers.

Cost: the position error split into along and across the path (weights
``longitudinal_weight``, ``lateral_weight``), yaw, speed and steering errors, input errors
against the reference inputs, and the change of the steering command between steps
(``steering_change_weight``, also against the command applied last).
Constraints: the dynamics; target speed in [-max_reverse (0 unless ``is_reverse_allowed``),
max_speed]; steering command within ±max_steering; acceleration (v_cmd - v)/τ_v within
[-max_deceleration, max_acceleration] (the motor's; the friction brake is the stop
supervisor's reserve); steering rate (δ_cmd - δ)/τ_δ within ±max_steering_rate (the lags make
these linear in the QP). Model and limits are the vehicle description's ``body`` and
``ground`` (design §11).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
from scipy import sparse

from schemas.vehicle_description import VehicleDescription
from services.control.casadi_model import INPUT_SIZE, STATE_SIZE, BicycleModel
from services.control.config import GroundMpcSettings
from services.control.reference import GroundPreview

SOLVED_STATUSES = frozenset({"solved", "solved inaccurate"})


@dataclass(frozen=True)
class MpcResult:
    """One solve: the command to apply now, whether the QP was solved, and its wall time.

    ``solve_time_s`` is wall time, ``solve_cpu_time_s`` this thread's CPU time (they differ
    when the process is preempted). ``predicted_states`` ((N+1)×5) is the plan the command
    belongs to, for logs and tests.
    When the QP fails the command brakes as hard as allowed and keeps the steering.
    """

    target_speed_m_s: float
    steering_rad: float
    is_solved: bool
    status: str
    solve_time_s: float
    solve_cpu_time_s: float
    predicted_states: np.ndarray


class _Pattern:
    """Entries of a sparse matrix in the order the code fills them, and the permutation
    from that order to the CSC order OSQP stores (so values can be updated in place)."""

    def __init__(self) -> None:
        self.rows: list[int] = []
        self.columns: list[int] = []

    def add(self, row: int, column: int) -> int:
        self.rows.append(row)
        self.columns.append(column)
        return len(self.rows) - 1

    def matrix(self, shape: tuple[int, int]) -> tuple[sparse.csc_matrix, np.ndarray]:
        slots = np.arange(1, len(self.rows) + 1, dtype=float)
        matrix = sparse.csc_matrix((slots, (self.rows, self.columns)), shape=shape)
        if matrix.nnz != len(self.rows):
            raise AssertionError("duplicate entries in a QP pattern")
        order = matrix.data.astype(int) - 1
        return matrix, order


class GroundMpc:
    """The LTV-MPC for ``vehicle`` with the horizon and weights of ``settings``."""

    def __init__(self, vehicle: VehicleDescription, settings: GroundMpcSettings) -> None:
        self.limits = vehicle.ground
        self.settings = settings
        n = settings.horizon_steps
        self.steps = n
        self.model = BicycleModel(
            vehicle.body.wheelbase_m,
            vehicle.ground.motor_time_constant_s,
            vehicle.ground.steering_time_constant_s,
            settings.step_s,
            n,
        )
        self._variable_count = (n + 1) * STATE_SIZE + n * INPUT_SIZE
        self._build_cost_pattern()
        self._build_constraint_pattern()
        self._previous_solution: np.ndarray | None = None
        self._last_steering_command = 0.0
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=self._cost_matrix,
            q=np.zeros(self._variable_count),
            A=self._constraint_matrix,
            l=np.zeros(self._row_count),
            u=np.zeros(self._row_count),
            verbose=False,
            warm_starting=True,
            polishing=False,
            max_iter=settings.max_iterations,
            eps_abs=settings.tolerance,
            eps_rel=settings.tolerance,
        )

    def _state(self, k: int) -> int:
        return k * STATE_SIZE

    def _input(self, k: int) -> int:
        return (self.steps + 1) * STATE_SIZE + k * INPUT_SIZE

    # --- the cost: ½ zᵀPz + qᵀz (P upper triangular) -------------------------------------------

    def _build_cost_pattern(self) -> None:
        pattern = _Pattern()
        for k in range(1, self.steps + 1):
            base = self._state(k)
            for row, column in [(0, 0), (0, 1), (1, 1), (2, 2), (3, 3), (4, 4)]:
                pattern.add(base + row, base + column)
        for k in range(self.steps):
            base = self._input(k)
            pattern.add(base, base)
            pattern.add(base + 1, base + 1)
            if k < self.steps - 1:
                pattern.add(base + 1, self._input(k + 1) + 1)
        size = self._variable_count
        self._input_cost_values = self._input_cost_entries()
        self._cost_matrix, self._cost_order = pattern.matrix((size, size))
        self._cost_matrix.data[:] = self._cost_values(np.zeros(self.steps + 1))

    def _position_weights(self, yaws: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The position-error weight ``[[xx, xy], [xy, yy]]`` for each reference yaw: the
        along- and across-path weights turned into the world frame."""
        s = self.settings
        cosine, sine = np.cos(yaws), np.sin(yaws)
        lon, lat = s.longitudinal_weight, s.lateral_weight
        return (
            lon * cosine**2 + lat * sine**2,
            (lon - lat) * cosine * sine,
            lon * sine**2 + lat * cosine**2,
        )

    def _cost_values(self, yaws: np.ndarray) -> np.ndarray:
        """P's values in CSC order for reference yaws (N+1) (they orient the position error)."""
        s = self.settings
        xx, xy, yy = self._position_weights(yaws[1:])
        constant = np.ones_like(xx)
        states = 2 * np.column_stack(
            [
                xx,
                xy,
                yy,
                s.yaw_weight * constant,
                s.speed_weight * constant,
                s.steering_weight * constant,
            ]
        )
        return np.concatenate([states.ravel(), self._input_cost_values])[self._cost_order]

    def _input_cost_entries(self) -> np.ndarray:
        """P's input entries in pattern order: they do not change between solves."""
        s = self.settings
        change = s.steering_change_weight
        values: list[float] = []
        for k in range(self.steps):
            terms = 2 if k < self.steps - 1 else 1  # δ_k is in the changes k and k + 1
            values.append(2 * s.speed_command_weight)
            values.append(2 * s.steering_command_weight + 2 * change * terms)
            if k < self.steps - 1:
                values.append(-2 * change)
        return np.asarray(values)

    def _linear_cost(self, preview: GroundPreview) -> np.ndarray:
        s = self.settings
        reference = preview.states[1:]
        xx, xy, yy = self._position_weights(reference[:, 2])
        states = -2 * np.column_stack(
            [
                xx * reference[:, 0] + xy * reference[:, 1],
                xy * reference[:, 0] + yy * reference[:, 1],
                s.yaw_weight * reference[:, 2],
                s.speed_weight * reference[:, 3],
                s.steering_weight * reference[:, 4],
            ]
        )
        inputs = -2 * preview.inputs * np.array([s.speed_command_weight, s.steering_command_weight])
        q = np.concatenate([np.zeros(STATE_SIZE), states.ravel(), inputs.ravel()])
        q[self._input(0) + 1] -= 2 * s.steering_change_weight * self._last_steering_command
        return q

    # --- the constraints: l <= A z <= u --------------------------------------------------------

    def _build_constraint_pattern(self) -> None:
        n = self.steps
        pattern = _Pattern()
        row = 0
        for i in range(STATE_SIZE):  # x_0 = measured state
            pattern.add(row + i, self._state(0) + i)
        row += STATE_SIZE
        self._dynamics_slots = np.empty((n, STATE_SIZE, STATE_SIZE + INPUT_SIZE), dtype=int)
        for k in range(n):  # x_{k+1} - A_k x_k - B_k u_k = c_k
            for i in range(STATE_SIZE):
                pattern.add(row + i, self._state(k + 1) + i)
                for j in range(STATE_SIZE):
                    self._dynamics_slots[k, i, j] = pattern.add(row + i, self._state(k) + j)
                for j in range(INPUT_SIZE):
                    slot = pattern.add(row + i, self._input(k) + j)
                    self._dynamics_slots[k, i, STATE_SIZE + j] = slot
            row += STATE_SIZE
        for k in range(n):  # input bounds
            for j in range(INPUT_SIZE):
                pattern.add(row + j, self._input(k) + j)
            row += INPUT_SIZE
        self._rate_slots: list[int] = []
        for k in range(n):  # acceleration: v_cmd - v
            pattern.add(row, self._input(k))
            self._rate_slots.append(pattern.add(row, self._state(k) + 3))
            row += 1
        for k in range(n):  # steering rate: δ_cmd - δ
            pattern.add(row, self._input(k) + 1)
            self._rate_slots.append(pattern.add(row, self._state(k) + 4))
            row += 1
        self._row_count = row
        self._constraint_matrix, self._constraint_order = pattern.matrix(
            (row, self._variable_count)
        )
        self._constraint_base = np.ones(len(pattern.rows))
        self._constraint_base[self._rate_slots] = -1.0
        self._constraint_matrix.data[:] = self._constraint_base[self._constraint_order]

    def _constraint_values(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        values = self._constraint_base.copy()
        values[self._dynamics_slots[:, :, :STATE_SIZE].ravel()] = -a.ravel()
        values[self._dynamics_slots[:, :, STATE_SIZE:].ravel()] = -b.ravel()
        return values[self._constraint_order]

    def _bounds(self, measured: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        limits, n = self.limits, self.steps
        lower, upper = np.empty(self._row_count), np.empty(self._row_count)
        lower[:STATE_SIZE] = upper[:STATE_SIZE] = measured
        row = STATE_SIZE
        lower[row : row + n * STATE_SIZE] = upper[row : row + n * STATE_SIZE] = offsets.ravel()
        row += n * STATE_SIZE
        reverse = limits.max_reverse_speed_m_s if self.settings.is_reverse_allowed else 0.0
        input_low = np.array([-reverse, -limits.max_steering_rad])
        input_high = np.array([limits.max_speed_m_s, limits.max_steering_rad])
        lower[row : row + n * INPUT_SIZE] = np.tile(input_low, n)
        upper[row : row + n * INPUT_SIZE] = np.tile(input_high, n)
        row += n * INPUT_SIZE
        lag_s = limits.motor_time_constant_s
        lower[row : row + n] = -limits.max_deceleration_m_s2 * lag_s
        upper[row : row + n] = limits.max_acceleration_m_s2 * lag_s
        row += n
        steering_step = limits.max_steering_rate_rad_s * limits.steering_time_constant_s
        lower[row : row + n], upper[row : row + n] = -steering_step, steering_step
        return lower, upper

    # --- solving -------------------------------------------------------------------------------

    def solve(self, measured: np.ndarray, preview: GroundPreview) -> MpcResult:
        """The command for the measured state ``[x, y, yaw, speed, steering]`` tracking
        ``preview`` (whose yaws must be unwrapped near the measured yaw)."""
        started = time.perf_counter()
        started_cpu = time.thread_time()
        measured = np.asarray(measured, dtype=float)
        if measured.shape != (STATE_SIZE,) or not np.all(np.isfinite(measured)):
            raise ValueError(f"measured state must be 5 finite numbers, got {measured}")
        if preview.states.shape != (self.steps + 1, STATE_SIZE):
            raise ValueError(f"preview has {preview.states.shape} states, needs {self.steps + 1}")
        points = preview.states[:-1].copy()
        points[0] = measured
        a, b, offsets = self.model.linearise(points, preview.inputs)
        lower, upper = self._bounds(measured, offsets)
        self._solver.update(
            q=self._linear_cost(preview),
            l=lower,
            u=upper,
            Px=self._cost_values(preview.states[:, 2]),
            Ax=self._constraint_values(a, b),
        )
        if self._previous_solution is not None:
            self._solver.warm_start(x=self._shifted(self._previous_solution, measured))
        result = self._solver.solve(raise_error=False)
        status = str(result.info.status)
        solution = result.x
        is_solved = (
            status in SOLVED_STATUSES and solution is not None and np.all(np.isfinite(solution))
        )
        if is_solved:
            self._previous_solution = solution
            u0 = solution[self._input(0) : self._input(0) + INPUT_SIZE]
            speed = float(u0[0])
            steering = float(u0[1])
            predicted = solution[: self._input(0)].reshape(self.steps + 1, STATE_SIZE)
        else:
            # No plan: brake as hard as the motor allows, keep the wheels where they point.
            self._previous_solution = None
            speed = max(
                0.0,
                measured[3] - self.limits.max_deceleration_m_s2 * self.limits.motor_time_constant_s,
            )
            steering = float(measured[4])
            predicted = np.tile(measured, (self.steps + 1, 1))
        self._last_steering_command = steering
        return MpcResult(
            target_speed_m_s=speed,
            steering_rad=steering,
            is_solved=bool(is_solved),
            status=status,
            solve_time_s=time.perf_counter() - started,
            solve_cpu_time_s=time.thread_time() - started_cpu,
            predicted_states=predicted,
        )

    def _shifted(self, solution: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """The previous solution one step later, its first state replaced by the measurement."""
        n = self.steps
        states = solution[: self._input(0)].reshape(n + 1, STATE_SIZE)
        inputs = solution[self._input(0) :].reshape(n, INPUT_SIZE)
        states = np.vstack([measured, states[2:], states[-1:]])
        inputs = np.vstack([inputs[1:], inputs[-1:]])
        return np.concatenate([states.ravel(), inputs.ravel()])

    def reset(self) -> None:
        """Forget the warm start and the last command (after a hold or a new trajectory)."""
        self._previous_solution = None
        self._last_steering_command = 0.0
