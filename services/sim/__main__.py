"""``python -m services.sim``: run the simulator."""

from runtime.service import run_service
from services.sim.service import SimServiceConfig, main

raise SystemExit(run_service("sim", SimServiceConfig, main))
