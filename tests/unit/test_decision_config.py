"""Decision config: every setting has a default, a unit and a description; overrides validate."""

from __future__ import annotations

import msgspec
import pytest

from services.decision.config import ConfigError, DecisionConfig, with_overrides


def test_every_setting_is_documented_with_a_unit() -> None:
    schema = msgspec.json.schema(DecisionConfig)
    for name, definition in schema["$defs"].items():
        for field_name, field in definition["properties"].items():
            if "$ref" in field:
                continue
            assert "default" in field, (name, field_name)
            text = field.get("description", "")
            assert text and "(" in text, (name, field_name, "needs a description with a unit")


def test_overrides_apply_and_validate() -> None:
    config = with_overrides(
        DecisionConfig(), {"search.escape_progress_m": 4, "motion.cruise_fraction": 0.5}
    )
    assert config.search.escape_progress_m == 4.0
    assert config.motion.cruise_fraction == 0.5
    with pytest.raises(ConfigError):
        with_overrides(config, {"search.time_budget_s": 0.0})
    with pytest.raises(ConfigError):
        with_overrides(config, {"vehicle": 1})


@pytest.mark.parametrize(
    "name", ["vehicle.radius_m", "energy.fly_power_w", "search.max_mode_switches"]
)
def test_the_vehicle_is_not_configured_here(name: str) -> None:
    """Size and energy come from the vehicle description (design §11), not decision's config."""
    with pytest.raises(ConfigError, match="unknown parameter"):
        with_overrides(DecisionConfig(), {name: 1.0})
