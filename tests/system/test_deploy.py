"""deploy/up and deploy/down and landair status, as a user runs them, on an ephemeral port."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from runtime.bus import Bus
from runtime.config import BusConfig, ConfigError
from runtime.deploy import load_stack
from runtime.logging import EventLogger
from schemas import topics
from schemas.interfaces import INTERFACES
from schemas.status import ServiceStatus
from tests.conftest import ROOT, free_tcp_port, wait_until

SIM_SERVICES = load_stack(ROOT / "deploy" / "stack.toml").profiles["sim"].services


def run(*command: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        command, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, check=False
    )


def pids(run_dir: Path) -> dict[str, int]:
    return {path.stem: int(path.read_text()) for path in run_dir.glob("*.pid")}


def is_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.fixture
def sim_stack(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run_dir = tmp_path / "run"
    arguments = ("--endpoint", endpoint, "--run-dir", str(run_dir))
    up = run("deploy/up", "sim", *arguments)
    assert up.returncode == 0, up.stdout + up.stderr
    yield endpoint, run_dir
    run("deploy/down", "sim", "--run-dir", str(run_dir))


def status(endpoint: str) -> subprocess.CompletedProcess[str]:
    return run(str(ROOT / ".venv" / "bin" / "landair"), "status", "--endpoint", endpoint)


def declared_keys(endpoint: str) -> dict[str, ServiceStatus]:
    """Each running service's latest status, once every service of the profile sent one."""
    statuses: dict[str, ServiceStatus] = {}
    with Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test")) as bus:
        bus.subscribe(
            topics.status_topic("any"),
            lambda status: statuses.__setitem__(status.service, status),
            key=topics.STATUS_TEMPLATE.format(vehicle_id="car1", service="*"),
        )
        wanted = set(SIM_SERVICES) - {"router"}
        wait_until(lambda: wanted <= set(statuses), 10.0, "a status from every service")
    return statuses


# Keys used only in some configurations or only when a mission runs (drawn, not yet declared).
CONDITIONAL = {
    ("control", "subscribes"): {topics.SIM_TRUTH.key_template},
    ("decision", "queries"): {topics.TRAJECTORY_GENERATE.key_template},
    ("control", "queries"): {topics.DECISION_COMMITTED.key_template},  # once a commit arrives
}


def test_every_service_uses_exactly_the_keys_it_declares(sim_stack: tuple[str, Path]) -> None:
    endpoint, _ = sim_stack
    for service, status in declared_keys(endpoint).items():
        interface = INTERFACES[service]
        for role in ("publishes", "subscribes", "serves", "queries"):
            declared = {entry.key_template for entry in getattr(interface, role)}
            used = set(getattr(status.declared, role))
            assert used <= declared, f"{service} {role} undeclared keys {used - declared}"
            missing = declared - used - CONDITIONAL.get((service, role), set())
            assert not missing, f"{service} declares {role} {missing} but does not use them"


def test_up_status_second_up_kill_and_down(sim_stack: tuple[str, Path]) -> None:
    endpoint, run_dir = sim_stack
    shown = status(endpoint)
    assert shown.returncode == 0, shown.stdout
    for service in SIM_SERVICES:
        assert f"  {service:<14} alive" in shown.stdout

    first_pids = pids(run_dir)
    assert sorted(first_pids) == sorted(SIM_SERVICES)
    again = run("deploy/up", "sim", "--endpoint", endpoint, "--run-dir", str(run_dir))
    assert again.returncode == 0 and "already running" in again.stdout
    assert pids(run_dir) == first_pids

    victim = next(service for service in SIM_SERVICES if service != "router")
    os.kill(first_pids[victim], signal.SIGKILL)
    killed = time.monotonic()
    wait_until(
        lambda: f"  {victim:<14} down" in status(endpoint).stdout, 5.0, f"{victim} shown down"
    )
    assert time.monotonic() - killed < 2.5  # 2 s, plus one `landair status` start-up

    started = time.monotonic()
    down = run("deploy/down", "sim", "--run-dir", str(run_dir))
    assert down.returncode == 0
    assert time.monotonic() - started < 5.0
    assert not any(is_running(pid) for pid in first_pids.values())
    assert status(endpoint).returncode == 1


def test_up_fails_with_the_failing_services_log(tmp_path: Path) -> None:
    # The sim profile as shipped, but perception's world file is missing: only it fails.
    config_dir = tmp_path / "profile"
    shutil.copytree(ROOT / "deploy" / "profiles" / "sim", config_dir)
    perception = config_dir / "perception.toml"
    perception.write_text(
        perception.read_text().replace("worlds/river.json", "worlds/nowhere.json")
    )
    stack = tmp_path / "stack.toml"
    stack.write_text(
        (ROOT / "deploy" / "stack.toml")
        .read_text()
        .replace('config_dir = "deploy/profiles/sim"', f'config_dir = "{config_dir}"')
    )
    run_dir = tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    up = run(
        "deploy/up",
        "sim",
        "--stack",
        str(stack),
        "--endpoint",
        endpoint,
        "--run-dir",
        str(run_dir),
        "--timeout",
        "20",
    )
    assert up.returncode == 1
    assert "perception: did not come up" in up.stdout
    assert "nowhere.json" in up.stdout, "the failing service's last log lines are shown"
    assert not any(is_running(pid) for pid in pids(run_dir).values())


def test_unknown_profile_and_bad_manifest_are_refused(tmp_path: Path) -> None:
    up = run("deploy/up", "moon")
    assert up.returncode == 2 and "unknown profile 'moon'" in up.stderr
    bad = tmp_path / "stack.toml"
    bad.write_text(
        '[services.router]\nmodule = "runtime.router"\n'
        '[profiles.p]\nmachine = "m"\nservices = ["router", "ghost"]\nconfig_dir = "x"\n'
    )
    with pytest.raises(ConfigError, match=r"unknown services \['ghost'\]"):
        load_stack(bad)
