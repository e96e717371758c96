"""Bad motion indices and bad limits: clear errors or a "none" verdict, never a hang."""

from __future__ import annotations

import re
import time

import msgspec
import pytest

from runtime.config import ConfigError, load_config, load_vehicle
from services.trajectory.config import TrajectoryServiceConfig, TrajectorySettings
from services.trajectory.generate import InputError, TrajectoryGenerator
from tests.unit.trajectory_support import (
    drive_indices,
    generator,
    hybrid_indices,
    model,
    passage_world,
    river_world,
)
from tests.vehicle_support import VEHICLE


def test_start_in_collision_is_none_with_the_reason():
    world = passage_world()
    outcome = generator().generate(drive_indices((30.0, 5.0, 0.0), (55.0, 5.0, 0.0)), model(world))
    assert outcome.result.verdict == "none"
    assert "start (30.0, 5.0, 0.0) is in collision" in outcome.result.reason
    assert outcome.result.trajectory is None


def test_corridor_without_room_is_none_with_reasons_and_bounded_time():
    # No gap at all: the wall closes the corridor of a straight drive through it.
    world = passage_world(15.0, 15.0)
    started = time.perf_counter()
    outcome = generator().generate(drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0)), model(world))
    elapsed = time.perf_counter() - started
    assert outcome.result.verdict == "none"
    assert outcome.result.failed_segment == 0
    for summary in outcome.result.candidates:
        assert summary.verdict == "timeout", summary
        assert summary.reason.startswith("planner timeout: segment 0 (drive)"), summary
    settings = generator().settings
    # Each candidate's planner call is bounded by its time limit (plus set-up).
    assert elapsed < settings.planner.candidate_count * (
        settings.planner.segment_time_limit_s + 0.05
    )


def test_end_without_room_is_a_collision_reason():
    world = passage_world()
    outcome = generator().generate(drive_indices((5.0, 15.0, 0.0), (27.5, 5.0, 0.0)), model(world))
    assert outcome.result.verdict == "none"
    for summary in outcome.result.candidates:
        assert summary.reason.startswith("collision: segment 0 (drive): end (27.5, 5.0)"), summary


@pytest.mark.parametrize(
    "field, value",
    [
        ("planner.segment_time_limit_s", 0.0),
        ("planner.random_seed", 0),
        ("timing.sample_dt_s", -0.1),
        ("cost.clearance_target_m", -1.0),
    ],
)
def test_zero_or_negative_settings_are_rejected_by_name(field, value):
    group, name = field.split(".")
    with pytest.raises(msgspec.ValidationError, match=rf"\$\.{group}\.{name}"):
        msgspec.convert({group: {name: value}}, type=TrajectorySettings)


@pytest.mark.parametrize(
    "key", ["ground.max_speed_m_s", "air.max_jerk_m_s3", "air.max_horizontal_acceleration_m_s2"]
)
def test_zero_vehicle_limits_are_rejected_by_name(key):
    # Trajectory's limits are the vehicle description's: a zero one never reaches the planner.
    with pytest.raises(ConfigError, match=re.escape(key)):
        load_vehicle(None, [f"{key}=0.0"])


@pytest.mark.parametrize(
    "key", ["trajectory.ground.speed_m_s=8.0", "trajectory.vehicle.wheelbase_m=2.0"]
)
def test_service_config_does_not_repeat_the_vehicle(key):
    with pytest.raises(ConfigError, match="unknown field"):
        load_config(TrajectoryServiceConfig, None, [key])


def test_zero_speed_limit_in_the_indices_is_rejected():
    document = msgspec.to_builtins(drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0)))
    document["segments"][0]["speed_limit_m_s"] = 0.0
    with pytest.raises(msgspec.ValidationError, match="speed_limit_m_s"):
        msgspec.convert(document, type=type(drive_indices((0, 0, 0), (1, 0, 0))))


def test_over_time_budget_reports_timeouts_and_returns_promptly():
    world = river_world()
    started = time.perf_counter()
    outcome = generator().generate(
        hybrid_indices(time_budget_s=0.001), model(world), time_budget_s=0.001
    )
    assert time.perf_counter() - started < 1.0
    skipped = [s for s in outcome.result.candidates if s.verdict == "timeout"]
    assert len(skipped) >= 7
    assert all("time budget of 0.001 s exhausted" in s.reason for s in skipped)


def test_points_outside_the_world_are_an_input_error():
    world = passage_world()
    with pytest.raises(InputError, match="outside the world"):
        generator().generate(drive_indices((5.0, 15.0, 0.0), (75.0, 15.0, 0.0)), model(world))


def test_drive_points_in_the_air_are_an_input_error():
    world = passage_world()
    with pytest.raises(InputError, match="on the ground"):
        generator().generate(drive_indices((5.0, 15.0, 2.0), (20.0, 15.0, 2.0)), model(world))


def test_rounds_are_bounded():
    settings = TrajectorySettings()
    limited = TrajectoryGenerator(settings, VEHICLE)
    world = passage_world()
    outcome = limited.generate(
        drive_indices((5.0, 15.0, 0.0), (55.0, 15.0, 0.0), round_index=settings.planner.max_rounds),
        limited.world_model(world),
    )
    assert outcome.result.verdict == "none"
    assert "limit of 5 rounds" in outcome.result.reason
    assert outcome.result.round == settings.planner.max_rounds
