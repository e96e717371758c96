"""The zenoh router process: a router-mode session that listens and relays, nothing else.

``python -m runtime.router --config deploy/profiles/sim/router.toml`` (or ``--set
bus.listen=['tcp/127.0.0.1:7447']``). It declares its own liveliness token so that
``landair status`` and the deploy script see it like any service.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec

from runtime.config import BusConfig, ServiceConfig
from runtime.service import ServiceContext, run_service


class RouterConfig(ServiceConfig, frozen=True, kw_only=True):
    """The router's config: a router-mode bus that listens on the profile's endpoint."""

    bus: BusConfig = msgspec.field(
        default_factory=lambda: BusConfig(mode="router", connect=(), listen=("tcp/127.0.0.1:7447",))
    )


def main(context: ServiceContext[RouterConfig]) -> None:
    """Relay until stopped (zenoh does the routing on its own threads)."""
    if context.config.bus.mode != "router":
        raise ValueError(f"the router needs bus.mode = 'router', got {context.config.bus.mode!r}")
    context.spin()


def run(argv: Sequence[str] | None = None) -> int:
    """Entry point of the router process."""
    return run_service("router", RouterConfig, main, argv)


if __name__ == "__main__":
    raise SystemExit(run())
