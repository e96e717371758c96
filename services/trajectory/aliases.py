"""Type aliases of the trajectory service's signatures: numpy arrays and state checks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
"""Samples, points and poses in SI units (m, s, rad, m/s)."""
BoolArray = npt.NDArray[np.bool_]
"""Per-sample or per-cell flags (in the air, allowed, occupied)."""
IndexArray = npt.NDArray[np.int_]
"""Per-sample indices (segment numbers)."""
StateCheck = Callable[[float, float, float], bool]
"""A planner's state check, a plain-float callback: ``is_valid(x m, y m, yaw rad)`` on the
ground, ``is_free(x m, y m, z m)`` in the air."""
