"""``landair sil --out DIR``: wire the ``vehicle`` profile to a separately started simulator.

The simulator (``deploy/up simulator``: the software-in-the-loop vehicle alone, on its own
router) stands in for the car: its VCU on CAN (slcan on a pseudo-terminal, or vcan), its
autopilot on MAVLink (UDP loopback), its RC receiver's SBUS (a pseudo-terminal). This command
reads where they are from the simulator's report and writes an overlay of the ``vehicle``
profile's configs (``DIR/vcu_bridge.toml``, ``fcs_bridge.toml``, ``rc_gateway.toml``) that
points the bridges and the RC gateway at them; everything else stays the vehicle's:
``deploy/up vehicle --overlay DIR``. Exit 0 written, 1 no report, 2 no router or bad folder.
"""

from __future__ import annotations

import argparse
import json
import threading
from pathlib import Path

from landair.arguments import open_command_bus
from schemas import topics
from schemas.vehicle import SimulatorReport


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``sil``."""
    parser = subparsers.add_parser(
        "sil", help="point the vehicle profile at a separately started simulator (an overlay)"
    )
    parser.add_argument("--out", required=True, help="the overlay folder to write")
    parser.add_argument(
        "--endpoint", default="tcp/127.0.0.1:7449", help="the simulator's router endpoint"
    )
    parser.add_argument("--vehicle-id", default="car1")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for it")
    parser.set_defaults(handler=run)


def overlay(report: SimulatorReport) -> dict[str, str]:
    """The overlay files (name -> TOML text) for the interfaces ``report`` names."""
    # json.dumps quotes a string as TOML does (a basic string with the same escapes).
    files = {
        "vcu_bridge.toml": (
            "# The simulated VCU (landair sil).\n[can]\n"
            f"interface = {json.dumps(report.can_interface)}\n"
            f"channel = {json.dumps(report.can_channel)}\n"
        ),
        "fcs_bridge.toml": (
            f"# The simulated autopilot (landair sil).\nurl = {json.dumps(report.mavlink_url)}\n"
        ),
    }
    if report.rc_sbus_port:
        files["rc_gateway.toml"] = (
            "# The simulated RC receiver (landair sil).\n[sbus]\n"
            f"port = {json.dumps(report.rc_sbus_port)}\n"
        )
    return files


def run(arguments: argparse.Namespace) -> int:
    """Wait for the simulator's report; write the overlay; say how to start the vehicle."""
    bus = open_command_bus(arguments, "sil", allow_simulation_topics=True)
    if bus is None:
        return 2
    reports: list[SimulatorReport] = []
    arrived = threading.Event()

    def on_report(report: SimulatorReport) -> None:
        reports.append(report)
        arrived.set()

    with bus:
        bus.subscribe(topics.SIM_REPORT, on_report)
        if not arrived.wait(arguments.timeout):
            print(f"sil: no simulator report on {arguments.endpoint} in {arguments.timeout} s")
            return 1
    folder = Path(arguments.out)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for name, text in overlay(reports[0]).items():
            (folder / name).write_text(text)
    except OSError as error:
        print(f"sil: cannot write {folder}: {error}")
        return 2
    print(f"sil: wrote {folder}; start the vehicle with: deploy/up vehicle --overlay {folder}")
    return 0
