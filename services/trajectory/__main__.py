"""``python -m services.trajectory``: run the trajectory service."""

from runtime.service import run_service
from services.trajectory.service import TrajectoryServiceConfig, main

raise SystemExit(run_service("trajectory", TrajectoryServiceConfig, main))
