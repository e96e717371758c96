"""The vehicle's systemd units from deploy/stack.toml: what each says, and systemd accepts them."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from runtime.deploy import Deployment, load_stack, main
from runtime.systemd import start_limit_burst, target_name, unit_name, write_units
from tests.conftest import ROOT

STACK = load_stack(ROOT / "deploy" / "stack.toml")
PROFILE = STACK.profiles["vehicle"]
PYTHON = str(ROOT / ".venv" / "bin" / "python")


def units(tmp_path: Path) -> dict[str, dict[str, list[str]]]:
    """Each written unit's keys (``Section.Key``) with their values, in order."""
    deployment = Deployment(STACK, "vehicle", tmp_path / "run", None)
    parsed: dict[str, dict[str, list[str]]] = {}
    for path in write_units(deployment, tmp_path / "units", PYTHON):
        section, keys = "", parsed.setdefault(path.name, {})
        for line in path.read_text().splitlines():
            if line.startswith("["):
                section = line.strip("[]")
            elif "=" in line and not line.startswith("#"):
                key, value = line.split("=", 1)
                keys.setdefault(f"{section}.{key}", []).append(value)
    return parsed


def test_one_notify_unit_per_service_with_watchdog_restart_and_loopback_only(
    tmp_path: Path,
) -> None:
    written = units(tmp_path)
    assert sorted(written) == sorted(
        [unit_name("vehicle", s) for s in PROFILE.services] + [target_name("vehicle")]
    )
    supervision = STACK.supervision
    router = unit_name("vehicle", "router")
    for service in PROFILE.services:
        unit = written[unit_name("vehicle", service)]
        assert unit["Service.Type"] == ["notify"]
        assert unit["Service.WatchdogSec"] == [f"{supervision.heartbeat_timeout_s:g}s"]
        assert unit["Service.Restart"] == ["on-failure"]
        assert unit["Service.RestartSec"] == [f"{supervision.restart_initial_s:g}s"]
        assert unit["Unit.StartLimitIntervalSec"] == [f"{supervision.stable_s:g}s"]
        assert unit["Service.IPAddressAllow"] == ["localhost"]
        assert unit["Service.IPAddressDeny"] == ["any"]
        assert unit["Service.WorkingDirectory"] == [str(ROOT)]
        assert unit["Service.Nice"] == [str(STACK.services[service].nice)]
        assert unit["Install.WantedBy"] == [target_name("vehicle")]
        config = ROOT / "deploy" / "profiles" / "vehicle" / f"{service}.toml"
        module = STACK.services[service].module
        bus = "listen" if service == "router" else "connect"
        assert unit["Service.ExecStart"] == [
            f"{PYTHON} -m {module} --config {config} --set \"vehicle_id='car1'\" "
            f"--set \"bus.{bus}=['tcp/127.0.0.1:7447']\""
        ]
        if service == "router":
            assert "Unit.Requires" not in unit
        else:
            assert unit["Unit.After"] == [router] and unit["Unit.Requires"] == [router]
        families = unit["Service.RestrictAddressFamilies"][0].split()
        assert ("AF_CAN" in families) == (service == "vcu_bridge")
    target = written[target_name("vehicle")]
    assert target["Unit.Wants"][0].split() == [unit_name("vehicle", s) for s in PROFILE.services]


def test_start_limit_allows_the_supervisors_restarts_within_stable_running() -> None:
    # 0.5 + 1 + 2 + 4 + 8 + 16 = 31.5 s <= 60 s; the next (30 s) does not fit: 6 restarts.
    assert start_limit_burst(STACK.supervision) == 7


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here"
)
def test_systemd_analyze_verify_accepts_the_units(tmp_path: Path) -> None:
    out = tmp_path / "units"
    assert main(["systemd", "vehicle", "--out", str(out), "--python", PYTHON]) == 0
    result = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", *sorted(str(p) for p in out.iterdir())],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0 and result.stderr == "" and result.stdout == "", (
        result.stdout + result.stderr
    )


def test_systemd_without_out_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["systemd", "vehicle"]) == 2
    assert "systemd needs --out DIR" in capsys.readouterr().err


def test_the_units_run_the_projects_venv_python_by_default(tmp_path: Path) -> None:
    assert main(["systemd", "vehicle", "--out", str(tmp_path)]) == 0
    text = (tmp_path / unit_name("vehicle", "control")).read_text()
    assert f"ExecStart={PYTHON} -m services.control " in text


def test_a_recording_profile_gets_a_recorder_unit_writing_to_the_state_folder(
    tmp_path: Path,
) -> None:
    out = tmp_path / "units"
    assert main(["systemd", "vehicle", "--record", "--out", str(out), "--python", PYTHON]) == 0
    recorder = unit_name("vehicle", "recorder")
    text = (out / recorder).read_text()
    assert (
        f"ExecStart={PYTHON} -m landair.cli record --endpoint tcp/127.0.0.1:7447 "
        "--vehicle-id car1 --out %S/landair/recordings\n"
    ) in text
    assert "StateDirectory=landair/recordings\n" in text and "TimeoutStopSec=10s\n" in text
    assert f"Requires={unit_name('vehicle', 'router')}\n" in text
    wants = (out / target_name("vehicle")).read_text().split("Wants=")[1].split("\n")[0]
    assert wants.split()[-1] == recorder
    # Without --record (and record = true) there is none.
    plain = tmp_path / "plain"
    assert main(["systemd", "vehicle", "--out", str(plain), "--python", PYTHON]) == 0
    assert not (plain / recorder).exists()
    if shutil.which("systemd-analyze") is not None:
        result = subprocess.run(
            ["systemd-analyze", "verify", "--man=no", *sorted(str(p) for p in out.iterdir())],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert result.returncode == 0 and result.stderr == "", result.stdout + result.stderr
