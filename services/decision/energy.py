"""Energy and time model of the vehicle, and the cost of a path under it.

Sources for the defaults:

- Skywalker (RA-L 2023), a small air-ground vehicle, measured about 257 W flying against
  75 W driving, a power ratio of 3.4.
- TABV (RA-L 2022) reports about 7x less energy per distance on the ground than in the air.

*Reading:* energy per metre is power divided by speed. With 75 W at 1.5 m/s driving (50 J/m)
and 257 W at 1.0 m/s flying in a cluttered space (257 J/m) the per-metre ratio is 5.1,
between the two published anchors. Climbing costs extra ``m·g/η`` per metre of ascent
(3 kg, rotor efficiency 0.5: about 60 J/m); descending costs the level-flight rate (no
recovery). Take-off and landing each add a spin-up / hover phase of 4 s at flying power.
"""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

_Power = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
_Speed = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
_Energy = Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
_Duration = Annotated[float, msgspec.Meta(ge=0.0, le=3600.0)]


class EnergyModel(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Power and speed per mode; energies follow (J/m = W / (m/s))."""

    drive_power_w: Annotated[_Power, msgspec.Meta(description="Electric power driving (W).")] = 75.0
    drive_speed_m_s: Annotated[_Speed, msgspec.Meta(description="Speed driving (m/s).")] = 1.5
    fly_power_w: Annotated[_Power, msgspec.Meta(description="Electric power flying (W).")] = 257.0
    fly_speed_m_s: Annotated[_Speed, msgspec.Meta(description="Cruise speed flying (m/s).")] = 1.0
    climb_energy_j_per_m: Annotated[
        _Energy, msgspec.Meta(description="Extra energy per metre of ascent, m·g/η (J/m).")
    ] = 60.0
    takeoff_energy_j: Annotated[
        _Energy, msgspec.Meta(description="Spin-up and vertical take-off phase (J).")
    ] = 4.0 * 257.0
    takeoff_duration_s: Annotated[
        _Duration, msgspec.Meta(description="Duration of the take-off phase (s).")
    ] = 4.0
    landing_energy_j: Annotated[
        _Energy, msgspec.Meta(description="Hover and touch-down phase (J).")
    ] = 4.0 * 257.0
    landing_duration_s: Annotated[
        _Duration, msgspec.Meta(description="Duration of the landing phase (s).")
    ] = 4.0

    @property
    def drive_energy_j_per_m(self) -> float:
        """Energy per metre driven (J/m)."""
        return self.drive_power_w / self.drive_speed_m_s

    @property
    def fly_energy_j_per_m(self) -> float:
        """Energy per metre flown (J/m)."""
        return self.fly_power_w / self.fly_speed_m_s

    def cell_costs(self, resolution_m: float) -> tuple[float, float, float, float, float]:
        """Joint-search costs: drive, fly, climb per cell step (J); take-off, landing (J)."""
        return (
            self.drive_energy_j_per_m * resolution_m,
            self.fly_energy_j_per_m * resolution_m,
            self.climb_energy_j_per_m * resolution_m,
            self.takeoff_energy_j,
            self.landing_energy_j,
        )


def segment_cost(
    mode: str, cells: np.ndarray, resolution_m: float, model: EnergyModel
) -> tuple[float, float, float]:
    """Length (m), energy (J) and duration (s) of one segment of grid cells (``N x 3`` ints).

    A flying segment that starts on the ground layer pays the take-off, one that ends on it
    pays the landing; the joint search's edge costs are the same, so its optimum is
    comparable with every planner's path.
    """
    steps = np.diff(cells.astype(np.float64), axis=0) * resolution_m
    if mode == "drive":
        length = float(np.sqrt((steps[:, :2] ** 2).sum(axis=1)).sum())
        return length, model.drive_energy_j_per_m * length, length / model.drive_speed_m_s
    length = float(np.sqrt((steps**2).sum(axis=1)).sum())
    ascent = float(np.clip(steps[:, 2], 0.0, None).sum())
    energy = model.fly_energy_j_per_m * length + model.climb_energy_j_per_m * ascent
    duration = length / model.fly_speed_m_s
    if cells[0, 2] == 0:
        energy += model.takeoff_energy_j
        duration += model.takeoff_duration_s
    if cells[-1, 2] == 0 and len(cells) > 1:
        energy += model.landing_energy_j
        duration += model.landing_duration_s
    return length, energy, duration
