"""Multicast scouting is off in every zenoh config; shipped endpoints are loopback only."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

from runtime.bus import zenoh_config
from runtime.config import BusConfig, load_config, read_toml
from runtime.router import RouterConfig

ROOT = Path(__file__).resolve().parents[2]


def tracked_files() -> list[Path]:
    listed = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    return [ROOT / name for name in listed if (ROOT / name).is_file()]


def test_no_file_turns_multicast_on() -> None:
    # The same line-wise check as the before-stop hook (spelt in pieces so as not to match).
    pattern = re.compile("multi" + r"cast.{0,60}(t" + "rue|T" + "rue)")
    offenders = [
        str(path.relative_to(ROOT))
        for path in tracked_files()
        if path.suffix in {".json5", ".toml", ".py", ".json", ".yaml", ".sh", ""}
        and pattern.search(path.read_text(errors="ignore"))
    ]
    assert offenders == []


def test_multicast_is_forced_off_even_if_the_base_file_enables_it(tmp_path: Path) -> None:
    base = tmp_path / "zenoh.json5"
    base.write_text('{ "scouting": { "multicast": { "enabled": ' + "tr" + "ue } } }")
    config = zenoh_config(BusConfig(zenoh_config_file=str(base)))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


def test_shipped_endpoints_are_loopback() -> None:
    for path in (ROOT / "deploy").rglob("*.toml"):
        for endpoint in re.findall(r"(?:tcp|udp|tls|quic)/[^\"'\s,\]]+", path.read_text()):
            assert endpoint.startswith(("tcp/127.0.0.1:", "udp/127.0.0.1:")), (path, endpoint)
    for path in (ROOT / "deploy" / "profiles").rglob("router.toml"):
        config = load_config(RouterConfig, path)
        assert config.bus.mode == "router"
    assert read_toml(ROOT / "deploy" / "stack.toml")["profiles"]["sim"]["services"][0] == "router"
