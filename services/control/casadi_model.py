"""The ground MPC's prediction model in CasADi (the one file with CasADi symbols).

Kinematic bicycle with first-order actuator lags, state ``[x_m, y_m, yaw_rad, speed_m_s,
steering_rad]``, input ``[target_speed_m_s, steering_command_rad]``:

    ẋ = v cos ψ,  ẏ = v sin ψ,  ψ̇ = v tan δ / L,
    v̇ = (v_cmd − v) / τ_v,  δ̇ = (δ_cmd − δ) / τ_δ

discretised with one RK4 step of ``step_s``. ``linearise`` returns, for every point of a
horizon at once, the affine model ``x⁺ ≈ A x + B u + c`` about that point.
"""

from __future__ import annotations

import casadi
import numpy as np

STATE_SIZE = 5
INPUT_SIZE = 2


class BicycleModel:
    """Discrete bicycle model and its Jacobians, compiled once for ``horizon_steps`` points."""

    def __init__(
        self,
        wheelbase_m: float,
        speed_time_constant_s: float,
        steering_time_constant_s: float,
        step_s: float,
        horizon_steps: int,
    ) -> None:
        state = casadi.SX.sym("state", STATE_SIZE)
        control = casadi.SX.sym("input", INPUT_SIZE)

        def derivative(x: casadi.SX) -> casadi.SX:
            return casadi.vertcat(
                x[3] * casadi.cos(x[2]),
                x[3] * casadi.sin(x[2]),
                x[3] * casadi.tan(x[4]) / wheelbase_m,
                (control[0] - x[3]) / speed_time_constant_s,
                (control[1] - x[4]) / steering_time_constant_s,
            )

        k1 = derivative(state)
        k2 = derivative(state + step_s / 2 * k1)
        k3 = derivative(state + step_s / 2 * k2)
        k4 = derivative(state + step_s * k3)
        following = state + step_s / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._step = casadi.Function("step", [state, control], [following])
        a = casadi.jacobian(following, state)
        b = casadi.jacobian(following, control)
        offset = following - casadi.mtimes(a, state) - casadi.mtimes(b, control)
        # One column per point, [vec(A); vec(B); c]: a single conversion to numpy per solve.
        affine = casadi.vertcat(casadi.vec(a), casadi.vec(b), offset)
        self._linearise = casadi.Function("affine", [state, control], [affine]).map(horizon_steps)
        self.horizon_steps = horizon_steps

    def step(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        """The state one step after ``state`` under ``control``."""
        return np.asarray(self._step(state, control)).ravel()

    def linearise(
        self, states: np.ndarray, controls: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Affine models about ``states`` (N×5) and ``controls`` (N×2): A (N×5×5), B (N×5×2),
        c (N×5), such that the next state ≈ A x + B u + c near each point."""
        columns = np.asarray(self._linearise(states.T, controls.T)).T
        n = self.horizon_steps
        a_size, b_size = STATE_SIZE * STATE_SIZE, STATE_SIZE * INPUT_SIZE
        # casadi.vec stacks columns: reshape in Fortran order to get the matrices back.
        a = columns[:, :a_size].reshape(n, STATE_SIZE, STATE_SIZE, order="F")
        b = columns[:, a_size : a_size + b_size].reshape(n, STATE_SIZE, INPUT_SIZE, order="F")
        return a, b, columns[:, a_size + b_size :]
