"""``python -m services.perception``: run the perception service."""

from runtime.service import run_service
from services.perception.config import PerceptionConfig
from services.perception.service import main

raise SystemExit(run_service("perception", PerceptionConfig, main))
