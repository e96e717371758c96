"""The one vehicle description: the file loads, every field is required, bad values are named;
the energy model's physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from landlib import energy
from runtime.config import DEFAULT_VEHICLE_FILE, ConfigError, load_vehicle, read_toml
from schemas.vehicle_description import GRAVITY_M_S2
from tests.vehicle_support import VEHICLE


def test_the_file_is_the_only_source_every_field_is_required(tmp_path) -> None:
    document = read_toml(DEFAULT_VEHICLE_FILE)
    del document["energy"]["mass_kg"]
    lines = []
    for section, table in document.items():
        if isinstance(table, dict):
            lines.append(f"[{section}]")
            lines.extend(f"{key} = {value!r}" for key, value in table.items())
        else:
            lines.insert(0, f"{section} = {table!r}")
    partial = tmp_path / "vehicle.toml"
    partial.write_text("\n".join(lines).replace("'", '"'))
    with pytest.raises(ConfigError, match="mass_kg"):
        load_vehicle(partial)


def test_unknown_and_out_of_range_values_name_the_key() -> None:
    with pytest.raises(ConfigError, match="wheelbase_metres"):
        load_vehicle(None, ["body.wheelbase_metres=2.0"])
    with pytest.raises(ConfigError, match="max_steering_rad"):
        load_vehicle(None, ["ground.max_steering_rad=-0.1"])


def test_derived_geometry() -> None:
    assert VEHICLE.min_turning_radius_m == pytest.approx(
        VEHICLE.body.wheelbase_m / math.tan(VEHICLE.ground.max_steering_rad)
    )
    assert VEHICLE.inflation_radius_m == pytest.approx(0.5 * VEHICLE.body.width_m)


def test_hover_power_is_momentum_theory() -> None:
    e = VEHICLE.energy
    weight = e.mass_kg * GRAVITY_M_S2
    ideal_w = weight**1.5 / math.sqrt(2.0 * e.air_density_kg_m3 * e.rotor_disc_area_m2)
    expected = ideal_w / e.rotor_figure_of_merit / e.rotor_drive_efficiency
    assert energy.hover_power_w(VEHICLE) == pytest.approx(expected + e.electronics_power_w)


def test_forward_flight_needs_less_induced_power_climb_more() -> None:
    hover = energy.hover_power_w(VEHICLE)
    cruise = energy.air_power_w(VEHICLE, (10.0, 0.0, 0.0), (0.0, 0.0, 0.0))[0]
    climb = energy.air_power_w(VEHICLE, (0.0, 0.0, 2.0), (0.0, 0.0, 0.0))[0]
    assert cruise < hover < climb
    # Momentum theory: a slow climb adds about half the potential-energy rate W·V_c (the
    # rest is induced power the climb saves), never more than all of it.
    potential_w = VEHICLE.weight_n * 2.0 / VEHICLE.energy.rotor_drive_efficiency
    assert 0.25 * potential_w < climb - hover < potential_w


def test_ground_power_is_resistance_drag_and_acceleration() -> None:
    e = VEHICLE.energy
    speed = 10.0
    resistance = e.mass_kg * GRAVITY_M_S2 * e.rolling_resistance
    drag = 0.5 * e.air_density_kg_m3 * e.ground_drag_area_m2 * speed**2
    expected = (resistance + drag) * speed / e.drivetrain_efficiency + e.electronics_power_w
    assert float(energy.ground_power_w(VEHICLE, speed, 0.0)) == pytest.approx(expected)
    braking = float(energy.ground_power_w(VEHICLE, speed, -5.0))
    assert braking == pytest.approx(e.electronics_power_w)  # no regeneration


def test_drive_estimate_matches_the_integrated_profile() -> None:
    """The closed-form estimate equals integrating the power over its own trapezoid."""
    length, cruise = 100.0, 9.0
    ground = VEHICLE.ground
    estimate = energy.drive_estimate(VEHICLE, length, cruise)
    accelerate_s = cruise / ground.max_acceleration_m_s2
    decelerate_s = cruise / ground.max_deceleration_m_s2
    cruise_s = (length - 0.5 * cruise * (accelerate_s + decelerate_s)) / cruise
    assert estimate.duration_s == pytest.approx(accelerate_s + cruise_s + decelerate_s)
    time = np.linspace(0.0, estimate.duration_s, 200_001)
    speed = np.minimum.reduce(
        [
            ground.max_acceleration_m_s2 * time,
            np.full_like(time, cruise),
            ground.max_deceleration_m_s2 * (estimate.duration_s - time),
        ]
    )
    acceleration = np.gradient(speed, time)
    power = energy.ground_power_w(VEHICLE, speed, acceleration)
    integrated = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(time)))
    assert estimate.energy_j == pytest.approx(integrated, rel=0.03)


def test_flying_costs_tens_of_times_driving_per_metre() -> None:
    """The documented ratio (docs/vehicle.md): an 800 kg car hovers at ~175 kW."""
    fly = energy.air_power_w(VEHICLE, (12.0, 0.0, 0.0), (0.0, 0.0, 0.0))[0] / 12.0
    drive = float(energy.ground_power_w(VEHICLE, 9.0, 0.0)) / 9.0
    assert 30.0 < fly / drive < 100.0
