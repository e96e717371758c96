"""Perception's subscriptions: the fused estimator never reads the simulator's truth, and
outside simulation nothing simulation-only."""

from __future__ import annotations

import pytest

from schemas import topics
from services.perception.config import PerceptionConfig
from services.perception.service import grid_subscriptions, subscriptions, tracking_subscriptions


@pytest.mark.parametrize("sensors", ["simulator", "flight_controller"])
def test_fused_mode_never_subscribes_to_the_truth(sensors: str) -> None:
    fused = subscriptions(PerceptionConfig(is_simulation=True, source="fused", sensors=sensors))  # type: ignore[arg-type]
    assert topics.SIM_TRUTH not in fused
    assert not any(topic.message_type.__name__ == "VehicleState" for topic in fused)


def test_the_simulators_sensors_or_the_flight_controllers() -> None:
    simulated = subscriptions(PerceptionConfig(is_simulation=True, sensors="simulator"))
    assert topics.SIM_IMU in simulated and topics.SIM_GPS in simulated
    assert topics.BRIDGE_IMU not in simulated
    vehicle = subscriptions(PerceptionConfig(is_simulation=False))
    assert vehicle == (
        topics.BRIDGE_IMU,
        topics.BRIDGE_GPS,
        topics.BRIDGE_MAGNETOMETER,
        topics.BRIDGE_BAROMETER,
        topics.BRIDGE_GROUND_STATE,
        topics.BRIDGE_FLIGHT_STATE,
        topics.BRIDGE_FLIGHT_ESTIMATE,
    )


def test_the_truth_relay_reads_only_the_truth() -> None:
    relay = subscriptions(PerceptionConfig(is_simulation=True, source="simulation_truth"))
    assert relay == (topics.SIM_TRUTH,)


@pytest.mark.parametrize(
    "setting", [{"source": "simulation_truth"}, {"sensors": "simulator"}], ids=str
)
def test_outside_simulation_nothing_simulated_is_configurable(setting: dict[str, str]) -> None:
    with pytest.raises(ValueError, match="need is_simulation = true"):
        PerceptionConfig(is_simulation=False, **setting)  # type: ignore[arg-type]


def test_the_live_grid_never_reads_the_truth() -> None:
    for source in ("fused", "simulation_truth"):
        grid = grid_subscriptions(PerceptionConfig(is_simulation=True, source=source))
        assert topics.SIM_TRUTH not in grid
        assert grid == (topics.SIM_ULTRASONIC, topics.SIM_VISION, topics.PERCEPTION_STATE)
    assert grid_subscriptions(PerceptionConfig(is_simulation=False)) == ()


def test_the_tracker_reads_the_detector_and_perceptions_own_state_never_the_truth() -> None:
    for source in ("fused", "simulation_truth"):
        tracking = tracking_subscriptions(PerceptionConfig(is_simulation=True, source=source))
        assert tracking == (topics.SIM_OBJECTS, topics.PERCEPTION_STATE)
    assert tracking_subscriptions(PerceptionConfig(is_simulation=False)) == ()
