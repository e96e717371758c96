"""Perception's subscriptions: the fused estimator never reads the simulator's truth."""

from __future__ import annotations

from schemas import topics
from services.perception.config import PerceptionConfig
from services.perception.service import subscriptions


def test_fused_mode_never_subscribes_to_the_truth() -> None:
    fused = subscriptions(PerceptionConfig(is_simulation=True, source="fused"))
    assert topics.SIM_TRUTH not in fused
    assert topics.SIM_IMU in fused and topics.SIM_GPS in fused
    assert not any(topic.message_type.__name__ == "VehicleState" for topic in fused)


def test_the_truth_relay_reads_only_the_truth() -> None:
    relay = subscriptions(PerceptionConfig(is_simulation=True, source="simulation_truth"))
    assert relay == (topics.SIM_TRUTH,)


def test_outside_simulation_nothing_simulated_is_read() -> None:
    assert subscriptions(PerceptionConfig(is_simulation=False)) == ()
