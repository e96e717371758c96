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
from schemas.vehicle import FailsafeEvent
from services.perception.service import SENSOR_TOPICS
from tests.conftest import ROOT, free_tcp_port, wait_until

STACK = load_stack(ROOT / "deploy" / "stack.toml")
SIM_SERVICES = STACK.profiles["sim"].services
SUPERVISION = STACK.supervision
RESTART_BOUND_S = 10.0
"""From a crash (or a freeze's kill) to ``landair status`` showing the service alive again:
detection (0.2 s), the first back-off (0.5 s), a Python service's start-up, one status call."""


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
    # The operator's: a goal clicked, a mission sent.
    ("gcs", "queries"): {topics.DECISION_PLAN.key_template, topics.DECISION_MISSION.key_template},
    # The truth relay's input (source = "simulation_truth"), and the flight controller's
    # sensors (the vehicle profile's): the sim profile fuses the simulator's.
    ("perception", "subscribes"): {
        topic.key_template for topic in (topics.SIM_TRUTH, *SENSOR_TOPICS["flight_controller"])
    },
    # relay_sensors: the vehicle profile's (tests/system/test_vehicle_profile.py).
    ("fcs_bridge", "publishes"): {
        topic.key_template for topic in SENSOR_TOPICS["flight_controller"]
    },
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


def supervisor_events(run_dir: Path, event: str) -> list[str]:
    """The supervisor's log lines of ``event`` (e.g. "service restarted")."""
    return [
        line
        for line in (run_dir / "supervisor.log").read_text().splitlines()
        if f" supervisor {event} " in line
    ]


def restarted_alive(endpoint: str, run_dir: Path, service: str, old_pid: int) -> bool:
    """True once ``service`` runs under a new pid and ``landair status`` shows it alive."""
    new_pid = pids(run_dir).get(service)
    if new_pid in (None, old_pid) or not is_running(new_pid):
        return False
    return f"  {service:<14} alive" in status(endpoint).stdout


def test_up_status_second_up_restarts_and_down(
    sim_stack: tuple[str, Path], request: pytest.FixtureRequest
) -> None:
    endpoint, run_dir = sim_stack
    shown = status(endpoint)
    assert shown.returncode == 0, shown.stdout
    for service in SIM_SERVICES:
        assert f"  {service:<14} alive" in shown.stdout

    failsafes: list[FailsafeEvent] = []
    watcher = Bus.open(BusConfig(connect=(endpoint,)), "car1", EventLogger("test-watcher"))
    request.addfinalizer(watcher.close)
    watcher.subscribe(topics.SUPERVISOR_FAILSAFE, failsafes.append)

    def reported(service: str, state: str) -> bool:
        return any(
            e.detail.startswith(f"{service}: ") and e.state == state and e.kind == "service_loss"
            for e in failsafes
        )

    first_pids = pids(run_dir)
    assert sorted(first_pids) == sorted([*SIM_SERVICES, "supervisor"])
    # The planners and the ground station yield the processor to the loops with deadlines
    # (niceness 10 above the one deploy/up was started at, which the others keep).
    own = os.getpriority(os.PRIO_PROCESS, 0)
    niceness = {s: os.getpriority(os.PRIO_PROCESS, first_pids[s]) for s in SIM_SERVICES}
    assert niceness == {
        s: min(19, own + 10) if s in ("decision", "trajectory", "gcs") else own
        for s in SIM_SERVICES
    }
    again = run("deploy/up", "sim", "--endpoint", endpoint, "--run-dir", str(run_dir))
    assert again.returncode == 0 and "already running" in again.stdout
    assert pids(run_dir) == first_pids, "a second up starts no second supervisor"

    # A crash: control SIGKILLed is restarted and shown alive again.
    os.kill(first_pids["control"], signal.SIGKILL)
    killed = time.monotonic()
    wait_until(
        lambda: restarted_alive(endpoint, run_dir, "control", first_pids["control"]),
        RESTART_BOUND_S,
        "control restarted and alive",
    )
    print(f"control: SIGKILL -> alive again in {time.monotonic() - killed:.2f} s")
    (exited,) = supervisor_events(run_dir, "service down")
    assert 'service="control"' in exited and 'reason="exited"' in exited
    # On the bus too: a service_loss raised, then cleared once the restart is heard.
    wait_until(lambda: reported("control", "cleared"), 10.0, "control's service_loss cleared")
    assert reported("control", "raised")

    # A freeze: perception SIGSTOPped is judged frozen after the heartbeat timeout, killed
    # with SIGKILL and restarted.
    frozen_pid = first_pids["perception"]
    os.kill(frozen_pid, signal.SIGSTOP)
    stopped = time.monotonic()
    wait_until(
        lambda: not is_running(frozen_pid),
        SUPERVISION.heartbeat_timeout_s + 2.0,
        "frozen perception killed",
    )
    detected_s = time.monotonic() - stopped
    wait_until(
        lambda: restarted_alive(endpoint, run_dir, "perception", frozen_pid),
        RESTART_BOUND_S,
        "perception restarted and alive",
    )
    print(
        f"perception: SIGSTOP -> killed in {detected_s:.2f} s, "
        f"alive again in {time.monotonic() - stopped:.2f} s"
    )
    (frozen,) = supervisor_events(run_dir, "service frozen")
    assert 'service="perception"' in frozen
    # Judged on the silence since its last heartbeat (which left before the SIGSTOP), not before.
    silent_s = float(frozen.split("silent_s=")[1].split()[0])
    assert SUPERVISION.heartbeat_timeout_s <= silent_s < SUPERVISION.heartbeat_timeout_s + 1.0
    assert len(supervisor_events(run_dir, "service restarted")) == 2
    wait_until(lambda: reported("perception", "cleared"), 10.0, "perception's loss cleared")
    assert "frozen" in next(e.detail for e in failsafes if e.detail.startswith("perception: "))

    # The router: restarted, and every service reconnects by itself (zenoh clients retry),
    # so none is restarted for it.
    before = pids(run_dir)
    os.kill(before["router"], signal.SIGKILL)
    killed = time.monotonic()
    wait_until(
        lambda: (
            restarted_alive(endpoint, run_dir, "router", before["router"])
            and status(endpoint).returncode == 0
        ),
        RESTART_BOUND_S,
        "router restarted and every service alive",
    )
    print(f"router: SIGKILL -> all alive again in {time.monotonic() - killed:.2f} s")
    after = pids(run_dir)
    assert {s: pid for s, pid in after.items() if before[s] != pid} == {"router": after["router"]}
    assert len(supervisor_events(run_dir, "service restarted")) == 3
    # The router's loss could only be published once it was back: held, then both sent.
    wait_until(lambda: reported("router", "cleared"), 10.0, "the router's loss cleared")
    assert reported("router", "raised")

    every_pid = [*first_pids.values(), *pids(run_dir).values()]
    started = time.monotonic()
    down = run("deploy/down", "sim", "--run-dir", str(run_dir))
    assert down.returncode == 0
    assert time.monotonic() - started < 6.0
    assert not any(is_running(pid) for pid in every_pid), "no process left, supervisor included"
    assert pids(run_dir) == {}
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
    assert "supervisor" not in pids(run_dir), "a failed up starts no supervisor"


def test_a_failing_up_leaves_what_runs_alone(tmp_path: Path) -> None:
    # A small stack: `base` is up; `more` adds decision with a bad config key and fails.
    config_dir = tmp_path / "profile"
    shutil.copytree(ROOT / "deploy" / "profiles" / "sim", config_dir)
    (config_dir / "decision.toml").write_text("no_such_key = 1\n")
    stack = tmp_path / "stack.toml"
    stack.write_text(
        (ROOT / "deploy" / "stack.toml").read_text().split("[profiles.sim]")[0]
        + f'[profiles.base]\nmachine = "m"\nservices = ["router", "perception"]\n'
        f'config_dir = "{config_dir}"\n'
        f'[profiles.more]\nmachine = "m"\nservices = ["router", "perception", "decision"]\n'
        f'config_dir = "{config_dir}"\n'
    )
    run_dir = tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    arguments = ("--stack", str(stack), "--endpoint", endpoint, "--run-dir", str(run_dir))
    try:
        base = run("deploy/up", "base", *arguments)
        assert base.returncode == 0, base.stdout + base.stderr
        running = pids(run_dir)
        assert sorted(running) == ["perception", "router", "supervisor"]

        more = run("deploy/up", "more", *arguments, "--timeout", "20")
        assert more.returncode == 1
        assert "decision: did not come up" in more.stdout and "no_such_key" in more.stdout
        assert pids(run_dir) == running, "only what the failed up started is gone"
        assert all(is_running(pid) for pid in running.values())
        shown = status(endpoint).stdout
        assert all(f"  {service:<14} alive" in shown for service in ("router", "perception"))
    finally:
        run("deploy/down", "more", *arguments)
    assert not any(is_running(pid) for pid in running.values())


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
