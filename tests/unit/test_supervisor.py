"""The supervisor's restart back-off (runtime.supervisor.Backoff)."""

from __future__ import annotations

import pytest

from runtime.config import ConfigError, build_config
from runtime.deploy import Supervision
from runtime.supervisor import Backoff

SUPERVISION = Supervision(restart_initial_s=0.5, restart_max_s=3.0, stable_s=10.0)


def test_the_delay_doubles_up_to_the_maximum_while_the_service_keeps_failing() -> None:
    backoff = Backoff(SUPERVISION)
    assert [backoff.next_delay_s(ran_s=1.0) for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_a_service_that_ran_stable_starts_again_from_the_initial_delay() -> None:
    backoff = Backoff(SUPERVISION)
    assert [backoff.next_delay_s(ran_s=1.0) for _ in range(3)] == [0.5, 1.0, 2.0]
    assert backoff.next_delay_s(ran_s=9.9) == 3.0
    assert backoff.next_delay_s(ran_s=10.0) == 0.5
    assert backoff.next_delay_s(ran_s=0.1) == 1.0


def test_supervision_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="heartbeat_timout_s"):
        build_config(Supervision, {"heartbeat_timout_s": 3.0})
    with pytest.raises(ConfigError, match="restart_initial_s"):
        build_config(Supervision, {"restart_initial_s": 0.0})
