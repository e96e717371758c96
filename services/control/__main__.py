"""``python -m services.control``: run the control service."""

from runtime.service import run_service
from services.control.config import ControlConfig
from services.control.service import main

raise SystemExit(run_service("control", ControlConfig, main))
