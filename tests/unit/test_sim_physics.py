"""The simulator's physics: bicycle with lags and limits, point-mass flight, energy from the
shared energy model, the plant's deviation from the description, collisions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from landlib.energy import air_power_w, ground_power_w, hover_power_w
from landlib.world import ground_keep_outs, rasterise
from runtime.config import load_vehicle
from schemas.vehicle_description import GRAVITY_M_S2
from schemas.world import Shape, decode_world
from services.sim.physics import Physics, PlantDeviation, deviated
from tests.vehicle_support import VEHICLE

WORLD = decode_world(
    b'{"name":"t","size_m":[100,100,30],"resolution_m":1.0,'
    b'"obstacles":[{"type":"box","min_m":[50,0,0],"max_m":[52,100,10]}],'
    b'"no_drive":[{"type":"box","min_m":[0,60,0],"max_m":[40,80,0]}]}'
)


NOMINAL = PlantDeviation()


def _physics(  # type: ignore[no-untyped-def]
    start=(10.0, 10.0), yaw=0.0, overrides=(), deviation=NOMINAL
) -> Physics:
    """The physics of the project's vehicle, ``overrides`` (``key=value``) applied to it."""
    vehicle = load_vehicle(overrides=overrides) if overrides else VEHICLE
    return Physics(vehicle, deviation, rasterise(WORLD, 0.0), start, yaw)


def _drive(
    physics: Physics, seconds: float, speed: float, steering: float = 0.0, brake: float = 0.0
) -> None:
    for _ in range(int(seconds * 100)):
        physics.step_ground(0.01, speed, steering, brake, True)


def test_speed_follows_the_command_through_the_motor_lag() -> None:
    physics = _physics()
    _drive(physics, 0.4, 5.0)  # one time constant, but acceleration-limited at 2.5 m/s²
    assert 0.5 < physics.state.speed_m_s < 1.25
    _drive(physics, 6.0, 5.0)
    assert physics.state.speed_m_s == pytest.approx(5.0, abs=0.05)


def test_speed_and_steering_limits() -> None:
    physics = _physics(overrides=("ground.max_speed_m_s=4.0", "ground.max_steering_rad=0.3"))
    _drive(physics, 8.0, 25.0, steering=0.7)
    assert physics.state.speed_m_s == pytest.approx(4.0, abs=0.05)
    assert physics.state.steering_angle_rad == pytest.approx(0.3, abs=1e-6)


def test_steering_servo_is_rate_limited() -> None:
    physics = _physics(overrides=("ground.max_steering_rate_rad_s=0.5",))
    _drive(physics, 0.2, 1.0, steering=0.6)
    assert physics.state.steering_angle_rad <= 0.5 * 0.2 + 1e-9


def test_bicycle_turns_with_radius_wheelbase_over_tan_steering() -> None:
    physics = _physics(start=(30.0, 30.0))
    _drive(physics, 3.0, 2.0, steering=0.3)  # settle speed and steering
    yaw_before = physics.state.yaw_rad
    _drive(physics, 1.0, 2.0, steering=0.3)
    yaw_rate = (physics.state.yaw_rad - yaw_before) / 1.0
    assert yaw_rate == pytest.approx(2.0 * math.tan(0.3) / VEHICLE.body.wheelbase_m, rel=0.02)


def test_energy_is_spent_driving_and_brakes_stop_the_car() -> None:
    physics = _physics()
    _drive(physics, 3.0, 3.0)
    used = physics.state.energy_used_j
    assert used > 0.0
    _drive(physics, 2.0, 3.0, brake=1.0)
    assert physics.state.energy_used_j > used
    physics.step_ground(0.01, 0.0, 0.0, 1.0, False)
    _drive(physics, 2.0, 0.0, brake=1.0)
    assert physics.state.speed_m_s == 0.0


def test_driving_energy_is_the_energy_model_of_the_vehicle() -> None:
    physics = _physics(start=(60.0, 5.0), yaw=math.pi / 2)  # 95 m free ahead
    _drive(physics, 8.0, 6.0)  # settled at 6 m/s
    before = physics.state.energy_used_j
    _drive(physics, 2.0, 6.0)
    power_w = (physics.state.energy_used_j - before) / 2.0
    assert power_w == pytest.approx(float(ground_power_w(VEHICLE, 6.0, 0.0)), rel=0.01)


def test_a_heavier_plant_accelerates_less_and_costs_more() -> None:
    nominal, heavy = _physics(), _physics(deviation=PlantDeviation(mass_factor=1.25))
    for physics in (nominal, heavy):
        _drive(physics, 1.0, 10.0)
    # Motor force is sized for the description's mass: 2.5 m/s² for it, 2.0 for 1.25 x.
    assert nominal.state.speed_m_s == pytest.approx(2.5, abs=0.05)
    assert heavy.state.speed_m_s == pytest.approx(2.0, abs=0.05)
    heavier = deviated(VEHICLE, PlantDeviation(mass_factor=1.25))
    assert heavier.energy.mass_kg == pytest.approx(1.25 * VEHICLE.energy.mass_kg)
    assert hover_power_w(heavier) > 1.3 * hover_power_w(VEHICLE)  # m^1.5: 1.40 x induced


def test_braking_adds_to_the_motor_deceleration() -> None:
    physics = _physics(start=(60.0, 5.0), yaw=math.pi / 2)
    _drive(physics, 8.0, 8.0)
    start = physics.state.speed_m_s
    _drive(physics, 0.5, 0.0)  # motor only
    motor = (start - physics.state.speed_m_s) / 0.5
    assert motor == pytest.approx(VEHICLE.ground.max_deceleration_m_s2, rel=0.02)
    start = physics.state.speed_m_s
    _drive(physics, 0.25, 0.0, brake=1.0)
    both = (start - physics.state.speed_m_s) / 0.25
    ground = VEHICLE.ground
    assert both == pytest.approx(ground.max_deceleration_m_s2 + ground.max_braking_m_s2, rel=0.02)


def test_driving_into_an_obstacle_is_a_collision_and_stops() -> None:
    physics = _physics(start=(45.0, 20.0))
    _drive(physics, 6.0, 5.0)
    assert physics.state.collision_count >= 1
    assert physics.state.events[0].startswith("collision_obstacle_at_50_20")
    assert physics.state.position_m[0] < 50.0
    assert physics.state.speed_m_s == 0.0


def test_driving_into_no_drive_ground_is_reported() -> None:
    physics = _physics(start=(10.0, 55.0), yaw=math.pi / 2)
    _drive(physics, 6.0, 3.0)
    assert any(event.startswith("collision_no_drive") for event in physics.state.events)
    assert physics.state.position_m[1] < 60.0


def test_start_must_be_on_drivable_ground() -> None:
    with pytest.raises(ValueError, match="not on drivable ground"):
        _physics(start=(10.0, 70.0))


def test_hover_draws_hover_power_and_climb_more() -> None:
    physics = _physics()
    physics.step_air(0.01, np.array([0.0, 0.0, 2.0]), 0.0)
    assert physics.state.is_airborne
    for _ in range(200):
        physics.step_air(0.01, -physics.state.velocity_m_s * 3.0, 0.0)
    before = physics.state.energy_used_j
    physics.step_air(1.0, np.zeros(3), 0.0)
    hover = physics.state.energy_used_j - before
    assert hover == pytest.approx(hover_power_w(VEHICLE), rel=0.02)
    assert physics.battery_fraction < 1.0
    climbing = _physics()
    climbing.step_air(0.01, np.array([0.0, 0.0, 2.0]), 0.0)
    for _ in range(600):  # settle at a 2 m/s climb
        climbing.step_air(
            0.01, np.array([0.0, 0.0, 5.0 * (2.0 - climbing.state.velocity_m_s[2])]), 0.0
        )
    before = climbing.state.energy_used_j
    climbing.step_air(0.01, np.array([0.0, 0.0, 5.0 * (2.0 - climbing.state.velocity_m_s[2])]), 0.0)
    climb_w = (climbing.state.energy_used_j - before) / 0.01
    expected = air_power_w(VEHICLE, climbing.state.velocity_m_s, (0.0, 0.0, 0.0))[0]
    assert climb_w == pytest.approx(float(expected), rel=0.01)
    assert climb_w > hover_power_w(VEHICLE)


def test_flying_drag_is_the_vehicle_s_and_the_drag_factor_scales_it() -> None:
    speeds = []
    for factor in (1.0, 2.0):
        physics = _physics(deviation=PlantDeviation(drag_factor=factor))
        physics.step_air(0.01, np.array([0.0, 0.0, 1.0]), 0.0)
        physics.state.velocity_m_s = np.array([10.0, 0.0, 0.0])
        physics.step_air(0.1, np.zeros(3), 0.0)
        speeds.append(10.0 - physics.state.velocity_m_s[0])
    energy = VEHICLE.energy
    drag_m_s2 = 0.5 * energy.air_density_kg_m3 * energy.air_drag_area_m2 * 100.0 / energy.mass_kg
    assert speeds[0] == pytest.approx(drag_m_s2 * 0.1, rel=0.01)
    assert speeds[1] == pytest.approx(2.0 * speeds[0], rel=0.01)


def test_spinning_on_the_ground_draws_hover_power_and_stays_put() -> None:
    physics = _physics()
    position = physics.state.position_m.copy()
    physics.spin_on_ground(2.0)
    assert physics.state.energy_used_j == pytest.approx(2.0 * hover_power_w(VEHICLE))
    assert np.array_equal(physics.state.position_m, position)


def test_tilt_limits_horizontal_acceleration() -> None:
    physics = _physics()
    physics.step_air(0.01, np.array([0.0, 0.0, 2.0]), 0.0)
    velocity_before = physics.state.velocity_m_s.copy()
    physics.step_air(0.1, np.array([100.0, 0.0, 0.0]), 0.0)
    gained = physics.state.velocity_m_s[0] - velocity_before[0]
    assert gained == pytest.approx(GRAVITY_M_S2 * math.tan(0.45) * 0.1, rel=0.05)


def test_flying_into_an_obstacle_is_a_collision() -> None:
    physics = _physics(start=(45.0, 20.0))
    physics.step_air(0.01, np.array([0.0, 0.0, 5.0]), 0.0)
    for _ in range(300):
        physics.step_air(0.01, np.array([5.0, 0.0, 0.0]), 0.0)
    assert any(event.startswith("collision_obstacle") for event in physics.state.events)
    assert physics.state.position_m[0] < 50.0


def test_touch_down_outside_drivable_ground_is_reported() -> None:
    physics = _physics(start=(10.0, 55.0))
    physics.state.position_m = np.array([10.0, 70.0, 0.5])
    physics.state.is_airborne = True
    for _ in range(100):
        physics.step_air(0.01, np.array([0.0, 0.0, -3.0]), 0.0)
    assert not physics.state.is_airborne
    assert any(event.startswith("touchdown_not_allowed") for event in physics.state.events)


def test_take_off_only_where_the_world_allows() -> None:
    physics = _physics()
    assert physics.can_take_off() == ""
    physics.state.position_m = np.array([10.0, 70.0, 0.0])
    assert physics.can_take_off() == "not on drivable ground"


def test_on_the_ground_a_wall_is_hit_by_the_body_not_by_the_grids_grown_cells() -> None:
    # A building from x = 50, y = 90 north-east; its grid, grown by the vehicle's radius
    # (0.8 m) in whole cells, blocks the column of cells x = 49 beside its west face from
    # y = 89. A car driving north with its centre 0.9 m west of the face is clear of it.
    building = decode_world(
        b'{"name":"c","size_m":[100,100,30],"resolution_m":1.0,'
        b'"obstacles":[{"type":"box","min_m":[50,90,0],"max_m":[60,100,10]}]}'
    )
    radius_m = VEHICLE.inflation_radius_m
    assert radius_m == 0.8
    grid = rasterise(building, radius_m)
    assert not grid.drivable[49, 89] and grid.drivable[48, 89]
    keep_outs = ground_keep_outs(building, radius_m)

    def drive_north(x_m: float, shapes: list[tuple[Shape, float]] | None) -> Physics:
        physics = Physics(VEHICLE, NOMINAL, grid, (x_m, 80.0), math.pi / 2.0, shapes)
        _drive(physics, 8.0, 2.0)
        return physics

    clear = drive_north(49.1, keep_outs)
    assert clear.state.collision_count == 0 and clear.state.position_m[1] > 95.0
    hit = drive_north(49.5, keep_outs)  # 0.5 m from the face: the body touches it
    assert hit.state.collision_count > 0 and hit.state.events[0] == "collision_no_drive_at_49_89"
    # It stops where its centre comes within the radius: y = 90 - sqrt(0.8² - 0.5²).
    assert 89.3 < hit.state.position_m[1] < 90.0 - math.sqrt(0.8**2 - 0.5**2)
    # Without the shapes the cells decide: the clear pass collides in the first grown cell.
    cells_only = drive_north(49.1, None)
    assert cells_only.state.events[0] == "collision_no_drive_at_49_89"
    assert cells_only.state.position_m[1] < 89.0 + 0.05
