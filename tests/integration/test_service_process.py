"""A service process: token up from its loop, exits within 2 s of a stop signal, down if killed."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from runtime.bus import open_session
from runtime.config import BusConfig
from runtime.deploy import live_services
from tests.conftest import start_process, stop_process, wait_until


@pytest.fixture
def session(router_endpoint: str) -> Iterator[object]:
    opened = open_session(BusConfig(connect=(router_endpoint,)))
    yield opened
    opened.close()


def start_perception(endpoint: str, tmp_path: Path, *extra: str):  # type: ignore[no-untyped-def]
    return start_process(
        "services.perception",
        "--set",
        f"bus.connect=['{endpoint}']",
        *extra,
        log_path=tmp_path / "perception.log",
    )


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_service_exits_within_two_seconds_with_its_session_closed(
    router_endpoint: str,
    session,
    tmp_path: Path,
    stop_signal: signal.Signals,  # type: ignore[no-untyped-def]
) -> None:
    process = start_perception(router_endpoint, tmp_path)
    try:
        wait_until(lambda: "perception" in live_services(session, "car1"), 20.0, "the token")
        started = time.monotonic()
        process.send_signal(stop_signal)
        assert process.wait(2.0) == 0
        assert time.monotonic() - started < 2.0
        wait_until(lambda: "perception" not in live_services(session, "car1"), 2.0, "token gone")
    finally:
        stop_process(process)
    log = (tmp_path / "perception.log").read_text()
    assert f'stop requested signal="{stop_signal.name}"' in log and "info perception stopped" in log


def test_killed_service_is_down_within_two_seconds(
    router_endpoint: str,
    session,
    tmp_path: Path,  # type: ignore[no-untyped-def]
) -> None:
    process = start_perception(router_endpoint, tmp_path)
    try:
        wait_until(lambda: "perception" in live_services(session, "car1"), 20.0, "the token")
        process.kill()
        killed = time.monotonic()
        wait_until(lambda: "perception" not in live_services(session, "car1"), 2.0, "token gone")
        assert time.monotonic() - killed < 2.0
    finally:
        stop_process(process)


def test_bad_config_exits_with_code_two_naming_the_key(
    router_endpoint: str, tmp_path: Path
) -> None:
    process = start_perception(router_endpoint, tmp_path, "--set", "map_rate_hz=-1")
    assert process.wait(20.0) == 2
    assert "$.map_rate_hz" in (tmp_path / "perception.log").read_text()


def test_missing_router_fails_clearly(tmp_path: Path) -> None:
    process = start_perception("tcp/127.0.0.1:9", tmp_path, "--set", "bus.connect_timeout_s=0.5")
    assert process.wait(20.0) == 1
    assert "bus unavailable" in (tmp_path / "perception.log").read_text()
