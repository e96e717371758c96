"""``landair sil``'s overlay: laid over the vehicle profile, the bridges and the RC gateway
open the simulator's interfaces, and every other value stays the vehicle's."""

from __future__ import annotations

from pathlib import Path

from landair.commands.sil import overlay
from runtime.config import load_config
from schemas.vehicle import SimulatorReport
from services.bridges.fcs_service import FcsServiceConfig
from services.bridges.vcu_service import VcuServiceConfig
from services.rc_gateway.config import RcGatewayConfig
from tests.conftest import ROOT

VEHICLE = ROOT / "deploy" / "profiles" / "vehicle"


def test_the_overlay_points_the_vehicle_at_the_simulators_interfaces(tmp_path: Path) -> None:
    report = SimulatorReport(
        stamp_s=1.0,
        can_interface="slcan",
        can_channel='/dev/pts/7 "odd"',
        mavlink_url="udpout:127.0.0.1:40123",
        rc_sbus_port="/dev/pts/8",
    )
    for name, text in overlay(report).items():
        (tmp_path / name).write_text(text)

    def layered(config_type, service: str):  # type: ignore[no-untyped-def]
        return load_config(config_type, [VEHICLE / f"{service}.toml", tmp_path / f"{service}.toml"])

    vcu = layered(VcuServiceConfig, "vcu_bridge")
    assert (vcu.can.interface, vcu.can.channel) == ("slcan", '/dev/pts/7 "odd"')
    fcs = layered(FcsServiceConfig, "fcs_bridge")
    assert fcs.url == "udpout:127.0.0.1:40123" and fcs.relay_sensors and fcs.system_id == 1
    rc = layered(RcGatewayConfig, "rc_gateway")
    assert rc.input == "sbus" and rc.sbus.port == "/dev/pts/8"
    assert not (vcu.is_simulation or fcs.is_simulation or rc.is_simulation)
