"""Config: TOML file <- --set overrides; unknown keys and bad values are errors naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import BusConfig, ConfigError, ServiceConfig, load_config


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_defaults_file_and_overrides_in_that_order(tmp_path: Path) -> None:
    file = write(tmp_path / "c.toml", 'vehicle_id = "car7"\n[bus]\nconnect = ["tcp/127.0.0.1:9"]\n')
    config = load_config(ServiceConfig, file, ["bus.lease_s=3.5", "vehicle_id=car8"])
    assert config.vehicle_id == "car8"
    assert config.bus == BusConfig(connect=("tcp/127.0.0.1:9",), lease_s=3.5)
    assert load_config(ServiceConfig, None).bus.connect == ("tcp/127.0.0.1:7447",)


def test_a_second_file_is_laid_over_the_first_tables_merged(tmp_path: Path) -> None:
    profile = write(
        tmp_path / "profile.toml",
        'vehicle_id = "car7"\n[bus]\nconnect = ["tcp/127.0.0.1:9"]\nlease_s = 2.0\n',
    )
    overlay = write(tmp_path / "overlay.toml", "[bus]\nlease_s = 4.0\n")
    config = load_config(ServiceConfig, [profile, overlay], ["vehicle_id=car8"])
    assert config.vehicle_id == "car8"
    assert config.bus == BusConfig(connect=("tcp/127.0.0.1:9",), lease_s=4.0)
    with pytest.raises(ConfigError, match="unknown field `leese_s`"):
        load_config(ServiceConfig, [profile, write(tmp_path / "bad.toml", "[bus]\nleese_s = 1\n")])


def test_unknown_key_in_file_is_an_error(tmp_path: Path) -> None:
    file = write(tmp_path / "c.toml", "[bus]\nconect = []\n")
    with pytest.raises(ConfigError, match=r"unknown field `conect` - at `\$.bus`"):
        load_config(ServiceConfig, file)


def test_unknown_override_is_an_error() -> None:
    with pytest.raises(ConfigError, match="unknown field `speed`"):
        load_config(ServiceConfig, None, ["speed=3"])


def test_bad_value_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"\$\.status_rate_hz"):
        load_config(ServiceConfig, None, ["status_rate_hz=0"])
    with pytest.raises(ConfigError, match=r"\$\.bus\.connect\[0\]"):
        load_config(ServiceConfig, None, ["bus.connect=['localhost']"])


def test_malformed_override_and_missing_file() -> None:
    with pytest.raises(ConfigError, match="not of the form key=value"):
        load_config(ServiceConfig, None, ["vehicle_id"])
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(ServiceConfig, "/nonexistent/landair.toml")


def test_override_through_a_scalar_is_an_error() -> None:
    with pytest.raises(ConfigError, match="'vehicle_id' is not a table"):
        load_config(ServiceConfig, None, ["vehicle_id.x=1"])


def test_partial_table_keeps_the_defaults_beside_it() -> None:
    config = load_config(ServiceConfig, None, ["bus.lease_s=3"])
    assert config.bus == BusConfig(lease_s=3.0)
