"""``python -m services.rc_gateway``: run the RC gateway service."""

from runtime.service import run_service
from services.rc_gateway.config import RcGatewayConfig
from services.rc_gateway.service import main

raise SystemExit(run_service("rc_gateway", RcGatewayConfig, main))
