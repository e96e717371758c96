"""``python -m services.gcs``: run the ground-station service."""

from runtime.service import run_service
from services.gcs.config import GcsConfig
from services.gcs.service import main

raise SystemExit(run_service("gcs", GcsConfig, main))
