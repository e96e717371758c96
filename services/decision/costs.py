"""What a planned path costs the vehicle: speeds, energy and time from ``landlib.energy``.

Decision has no energy model of its own (design §11): a segment's energy and duration are the
shared model's ``drive_estimate`` / ``flight_estimate`` at the cruise speeds, a flight that
starts on the ground includes the take-off phase and one that ends on it the landing phase.
The energy-optimal baseline's edge costs are the same model's steady-state rates at the same
cruise speeds, so its optimum is comparable with every planner's path.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from landlib import energy
from schemas.vehicle_description import VehicleDescription
from services.decision.config import DecisionConfig


class Speeds(NamedTuple):
    """Cruise speeds (m/s): on the ground, and horizontally in the air."""

    drive_m_s: float
    fly_m_s: float


class SegmentCost(NamedTuple):
    """Length (m, 3D for a flight), energy (J) and duration (s) of one segment."""

    length_m: float
    energy_j: float
    duration_s: float


class CellCosts(NamedTuple):
    """Edge costs of the joint search (J): per cell step driving, flying, and per cell of
    ascent; per take-off and per landing."""

    drive_j: float
    fly_j: float
    climb_j: float
    takeoff_j: float
    landing_j: float


def cruise_speeds(vehicle: VehicleDescription, config: DecisionConfig) -> Speeds:
    """The configured fraction of the vehicle's ground and horizontal air speed limits."""
    fraction = config.motion.cruise_fraction
    return Speeds(
        fraction * vehicle.ground.max_speed_m_s, fraction * vehicle.air.max_horizontal_speed_m_s
    )


def segment_cost(
    mode: str,
    cells: np.ndarray,
    resolution_m: float,
    vehicle: VehicleDescription,
    speeds: Speeds,
) -> SegmentCost:
    """Cost of one segment of grid cells (``N x 3`` ints) in ``mode`` ("drive" or "fly").

    A flight's first and last ``vertical_phase_height_m`` at a take-off or landing are the
    phases ``flight_estimate`` adds itself, so they are taken off its ascent and descent.
    """
    steps = np.diff(cells.astype(np.float64), axis=0) * resolution_m
    horizontal_m = float(np.sqrt((steps[:, :2] ** 2).sum(axis=1)).sum())
    if mode == "drive":
        estimate = energy.drive_estimate(vehicle, horizontal_m, speeds.drive_m_s)
        return SegmentCost(horizontal_m, estimate.energy_j, estimate.duration_s)
    length_m = float(np.sqrt((steps**2).sum(axis=1)).sum())
    ascent_m = float(np.clip(steps[:, 2], 0.0, None).sum())
    descent_m = float(np.clip(-steps[:, 2], 0.0, None).sum())
    takes_off = bool(cells[0, 2] == 0)
    lands = bool(cells[-1, 2] == 0 and len(cells) > 1)
    phase_m = vehicle.air.vertical_phase_height_m
    if takes_off:
        ascent_m = max(0.0, ascent_m - phase_m)
    if lands:
        descent_m = max(0.0, descent_m - phase_m)
    estimate = energy.flight_estimate(
        vehicle, horizontal_m, ascent_m, descent_m, speeds.fly_m_s,
        takes_off=takes_off, lands=lands,
    )
    return SegmentCost(length_m, estimate.energy_j, estimate.duration_s)


def cell_costs(
    vehicle: VehicleDescription, speeds: Speeds, resolution_m: float
) -> CellCosts:
    """The joint search's edge costs: steady-state energy per metre at the cruise speeds
    (``ground_power_w`` / ``air_power_w`` over the speed), the climb's potential energy
    through the rotor drive, and the take-off and landing phases of the model."""
    drive_j_per_m = float(energy.ground_power_w(vehicle, speeds.drive_m_s, 0.0)) / speeds.drive_m_s
    level_w = float(energy.air_power_w(vehicle, (speeds.fly_m_s, 0.0, 0.0), (0.0, 0.0, 0.0))[0])
    climb_j_per_m = vehicle.weight_n / vehicle.energy.rotor_drive_efficiency
    return CellCosts(
        drive_j_per_m * resolution_m,
        level_w / speeds.fly_m_s * resolution_m,
        climb_j_per_m * resolution_m,
        energy.takeoff_estimate(vehicle).energy_j,
        energy.landing_estimate(vehicle).energy_j,
    )


def drive_length_bound_m(vehicle: VehicleDescription, speeds: Speeds, energy_j: float) -> float:
    """The longest drive (m) that can cost less than ``energy_j``.

    Per metre a drive pays at least the rolling resistance through the drivetrain and the
    electronics over the cruise speed (no run is faster than its cruise speed), so
    ``drive_estimate`` of a longer drive is dearer.
    """
    description = vehicle.energy
    rolling_j_per_m = (
        description.rolling_resistance * vehicle.weight_n / description.drivetrain_efficiency
    )
    return energy_j / (rolling_j_per_m + description.electronics_power_w / speeds.drive_m_s)
