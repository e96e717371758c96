"""A real service under a service manager's socket: READY=1, WATCHDOG=1 while it runs, none
while it is frozen (SIGSTOP: systemd would kill and restart it), STOPPING=1 on SIGTERM."""

from __future__ import annotations

import os
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from runtime.deploy import load_stack
from runtime.notify import Notifier
from tests.conftest import ROOT, start_simulated_service, stop_process

WATCHDOG_S = load_stack(ROOT / "deploy" / "stack.toml").supervision.heartbeat_timeout_s
"""The units' ``WatchdogSec``; systemd asks for a WATCHDOG=1 at least every half of it."""


@pytest.fixture(params=["path", "abstract"])
def manager_socket(
    request: pytest.FixtureRequest, tmp_path: Path
) -> Iterator[tuple[str, socket.socket]]:
    """A datagram socket bound like systemd's: (the NOTIFY_SOCKET value, the socket)."""
    receiver = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if request.param == "path":
        path = tmp_path / "notify.sock"
        receiver.bind(str(path))
        address = str(path)
    else:
        name = f"landair-test-{os.getpid()}-{time.monotonic_ns()}"
        receiver.bind("\0" + name)
        address = "@" + name
    yield address, receiver
    receiver.close()


def receive(receiver: socket.socket, timeout_s: float) -> str | None:
    """The next message, or None if none arrives within ``timeout_s``."""
    receiver.settimeout(timeout_s)
    try:
        return receiver.recv(4096).decode()
    except (TimeoutError, BlockingIOError):
        return None


def test_notifier_sends_nothing_without_a_socket() -> None:
    notifier = Notifier({})
    assert not notifier.is_enabled and not notifier.notify("READY=1")


def test_notifier_reaches_the_socket(manager_socket: tuple[str, socket.socket]) -> None:
    address, receiver = manager_socket
    notifier = Notifier({"NOTIFY_SOCKET": address})
    assert notifier.notify("READY=1")
    assert receive(receiver, 2.0) == "READY=1"
    notifier.close()


def test_service_is_ready_then_watchdogs_and_stops_when_frozen(
    router_endpoint: str,
    tmp_path: Path,
    manager_socket: tuple[str, socket.socket],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    address, receiver = manager_socket
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    process = start_simulated_service("services.perception", router_endpoint, tmp_path)
    try:
        assert receive(receiver, 30.0) == "READY=1"
        times = []
        for _ in range(4):
            assert receive(receiver, WATCHDOG_S / 2.0) == "WATCHDOG=1"
            times.append(time.monotonic())
        gaps = [later - earlier for earlier, later in zip(times, times[1:], strict=False)]
        assert max(gaps) < WATCHDOG_S / 2.0, gaps

        process.send_signal(signal.SIGSTOP)
        receive(receiver, 0.0)  # one datagram may have been sent just before the stop
        assert receive(receiver, WATCHDOG_S) is None, "a frozen service sent WATCHDOG=1"
        process.send_signal(signal.SIGCONT)
        assert receive(receiver, WATCHDOG_S / 2.0) == "WATCHDOG=1"

        process.send_signal(signal.SIGTERM)
        messages = []
        while (message := receive(receiver, 5.0)) is not None and message != "STOPPING=1":
            messages.append(message)
        assert message == "STOPPING=1" and set(messages) <= {"WATCHDOG=1"}
        assert process.wait(5.0) == 0
    finally:
        process.send_signal(signal.SIGCONT)
        stop_process(process)
