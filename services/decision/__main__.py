"""``python -m services.decision``: run the decision service."""

from runtime.service import run_service
from services.decision.service import DecisionServiceConfig, main

raise SystemExit(run_service("decision", DecisionServiceConfig, main))
