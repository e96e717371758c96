"""``deploy/up PROFILE --overlay DIR``: a site's SERVICE.toml files laid over the profile's,
for the service and for the supervisor that restarts it."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config
from runtime.deploy import Deployment, load_stack
from services.bridges.fcs_service import FcsServiceConfig
from services.decision.service import DecisionServiceConfig
from services.gcs.config import GcsConfig
from services.perception.config import PerceptionConfig
from services.sim.service import SimServiceConfig
from services.trajectory.service import TrajectoryServiceConfig
from tests.conftest import ROOT

STACK = load_stack(ROOT / "deploy" / "stack.toml")


def test_an_overlay_file_follows_the_profiles_and_the_supervisor_gets_the_folder(
    tmp_path: Path,
) -> None:
    (tmp_path / "fcs_bridge.toml").write_text('url = "udpout:127.0.0.1:14551"\n')
    deployment = Deployment(STACK, "vehicle", tmp_path / "run", None, overlay_dir=tmp_path)
    command = deployment.command("fcs_bridge", "python")
    configs = [command[i + 1] for i, part in enumerate(command) if part == "--config"]
    assert configs == [
        str(ROOT / "deploy" / "profiles" / "vehicle" / "fcs_bridge.toml"),
        str(tmp_path / "fcs_bridge.toml"),
    ]
    # A service without an overlay file keeps the profile's alone.
    decision = deployment.command("decision", "python")
    assert decision.count("--config") == 1
    supervisor = deployment._supervisor_command()  # noqa: SLF001
    assert supervisor[supervisor.index("--overlay") + 1] == str(tmp_path)


def test_an_overlay_that_is_not_a_folder_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is not a folder"):
        Deployment(STACK, "vehicle", tmp_path / "run", None, overlay_dir=tmp_path / "none")


def test_the_signed_overlay_turns_required_signing_on_at_both_ends_of_the_fcs_link() -> None:
    profile, overlay = ROOT / "deploy" / "profiles" / "sim", ROOT / "deploy" / "overlays" / "signed"
    bridge = load_config(
        FcsServiceConfig, [profile / "fcs_bridge.toml", overlay / "fcs_bridge.toml"]
    )
    sim = load_config(SimServiceConfig, [profile / "sim.toml", overlay / "sim.toml"])
    assert bridge.from_simulator and bridge.signing.required
    assert sim.simulator.mavlink_signing.required
    assert bridge.signing.key_file == sim.simulator.mavlink_signing.key_file
    assert bridge.signing.key_file.startswith("run/")  # not committed (.gitignore)


def test_the_city_overlay_loads_over_the_sim_profile_into_each_services_config() -> None:
    # Each file of the site's folder is a valid layer of its service's config (unknown keys
    # would stop the service at start, where make demo would only see it time out).
    profile, overlay = ROOT / "deploy" / "profiles" / "sim", ROOT / "deploy" / "overlays" / "city"
    configs = {
        "decision": DecisionServiceConfig,
        "gcs": GcsConfig,
        "perception": PerceptionConfig,
        "sim": SimServiceConfig,
        "trajectory": TrajectoryServiceConfig,
    }
    assert sorted(path.stem for path in overlay.glob("*.toml")) == sorted(configs)
    loaded = {
        service: load_config(kind, [profile / f"{service}.toml", overlay / f"{service}.toml"])
        for service, kind in configs.items()
    }
    decision = loaded["decision"]
    assert isinstance(decision, DecisionServiceConfig)
    assert decision.generate_timeout_s == 15.0 and decision.busy_step_limit_s == 90.0
    sim = loaded["sim"]
    assert isinstance(sim, SimServiceConfig)
    assert sim.simulator.world_path.endswith("city.json")
