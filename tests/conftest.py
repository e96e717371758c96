"""Shared test fixtures: ephemeral loopback ports, a real zenoh router process, waiting."""

from __future__ import annotations

import gc
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def pytest_collection_finish(session: pytest.Session) -> None:
    """Freeze what collection made (modules, the suite's items) out of the garbage
    collector: a full collection walked it all, and held every thread of this process for
    up to 0.37 s in the middle of process tests that time their wires (0.05 s frozen)."""
    gc.freeze()


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Hand the frozen objects back to the collector, so they are freed before the
    interpreter exits (nanobind reports OMPL objects still alive then as leaks)."""
    gc.unfreeze()
    gc.collect()


def free_tcp_port() -> int:
    """An ephemeral TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def wait_until(predicate: Callable[[], object], timeout_s: float, what: str) -> object:
    """Poll ``predicate`` until it returns something truthy; fail naming ``what`` on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


def landair(*arguments: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """Run ``landair ARGUMENTS`` (the command line, as a user does) to its end; its output."""
    return subprocess.run(
        [sys.executable, "-m", "landair.cli", *arguments],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def start_process(module: str, *arguments: str, log_path: Path) -> subprocess.Popen[bytes]:
    """Start ``python -m module arguments`` in its own session, output to ``log_path``."""
    with open(log_path, "ab") as log:
        return subprocess.Popen(
            [sys.executable, "-m", module, *arguments],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )


def start_simulated_service(
    module: str, endpoint: str, tmp_path: Path, *extra: str
) -> subprocess.Popen[bytes]:
    """Start service ``module`` as a simulated-profile client of the router at ``endpoint``,
    its log in ``tmp_path``."""
    return start_process(
        module,
        "--set",
        f"bus.connect=['{endpoint}']",
        "--set",
        "is_simulation=true",
        *extra,
        log_path=tmp_path / f"{module}.log",
    )


def start_simulated_bridge(
    module: str, endpoint: str, tmp_path: Path, *extra: str
) -> subprocess.Popen[bytes]:
    """Start bridge ``module`` (``services.bridges.vcu_service`` or ``fcs_service``) like
    ``start_simulated_service``, finding its transport in the simulator's report."""
    return start_simulated_service(
        module, endpoint, tmp_path, "--set", "from_simulator=true", *extra
    )


def stop_process(process: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; return the exit code."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            return process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
    return process.wait(timeout_s)


def start_router(directory: Path) -> tuple[subprocess.Popen[bytes], str]:
    """A real zenoh router process on an ephemeral loopback port, its log in ``directory``,
    once it is reachable; the process and its endpoint."""
    from runtime.bus import open_session
    from runtime.config import BusConfig

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    process = start_process(
        "runtime.router", "--set", f"bus.listen=['{endpoint}']", log_path=directory / "router.log"
    )

    def reachable() -> bool:
        try:
            open_session(BusConfig(connect=(endpoint,), connect_timeout_s=0.5)).close()
        except ConnectionError:
            assert process.poll() is None, (directory / "router.log").read_text()
            return False
        return True

    wait_until(reachable, 20.0, f"the router at {endpoint}")
    return process, endpoint


@pytest.fixture
def router_endpoint(tmp_path: Path) -> Iterator[str]:
    """A real zenoh router process on an ephemeral loopback port; yields its endpoint."""
    process, endpoint = start_router(tmp_path)
    yield endpoint
    stop_process(process)
