"""``landair status``: which services are alive, from their liveliness tokens."""

from __future__ import annotations

import argparse
from pathlib import Path

from runtime.bus import open_session
from runtime.config import BusConfig, ConfigError
from runtime.deploy import ROOT, live_services, load_stack


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``status``."""
    parser = subparsers.add_parser("status", help="list the live services of a profile")
    parser.add_argument("--profile", default="sim", help="profile whose services to list")
    parser.add_argument("--endpoint", help="router endpoint (default: the profile's)")
    parser.add_argument("--stack", default=str(ROOT / "deploy" / "stack.toml"))
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Print one line per service: alive or down; exit 1 when any is down."""
    try:
        stack = load_stack(Path(arguments.stack))
        profile = stack.profiles[arguments.profile]
    except (ConfigError, KeyError) as error:
        print(f"status: {error}")
        return 2
    endpoint = arguments.endpoint or profile.endpoint
    try:
        session = open_session(BusConfig(connect=(endpoint,), connect_timeout_s=2.0))
    except ConnectionError:
        print(f"status: no router at {endpoint}: the stack is down")
        for service in profile.services:
            print(f"  {service:<14} down")
        return 1
    try:
        alive = live_services(session, profile.vehicle_id)
    finally:
        session.close()
    print(f"profile {arguments.profile}, vehicle {profile.vehicle_id}, router {endpoint}")
    for service in profile.services:
        print(f"  {service:<14} {'alive' if service in alive else 'down'}")
    for service in sorted(alive - set(profile.services)):
        print(f"  {service:<14} alive (not in the profile)")
    return 0 if all(service in alive for service in profile.services) else 1
