"""``landair mode`` against a control process on a real router."""

from __future__ import annotations

import subprocess
from pathlib import Path

from tests.conftest import landair, start_process, stop_process, wait_until


def test_mode_requests_are_granted_or_refused_with_the_reason(
    router_endpoint: str, tmp_path: Path
) -> None:
    control = start_process(
        "services.control",
        "--set",
        f"bus.connect=['{router_endpoint}']",
        log_path=tmp_path / "control.log",
    )
    try:

        def refusal_naming_the_vcu() -> subprocess.CompletedProcess[str] | None:
            refused = landair(
                "mode", "autonomous", "--endpoint", router_endpoint, "--timeout", "20"
            )
            assert refused.returncode == 1, refused.stdout + refused.stderr
            # The VCU counts as lost 0.5 s after control's start: until then it is not named.
            return refused if "vcu_timeout" in refused.stdout else None

        refused = wait_until(refusal_naming_the_vcu, 30.0, "a refusal naming the VCU")
        # No simulator, no bridges: no state, no VCU (and no RC, which the default requires).
        assert isinstance(refused, subprocess.CompletedProcess)
        assert "refused" in refused.stdout and "no trajectory; failsafe rc_loss" in refused.stdout
        granted = landair("mode", "hold", "--endpoint", router_endpoint, "--timeout", "20")
        assert granted.returncode == 0, granted.stdout + granted.stderr
        assert "hold requested by cli" in granted.stdout
    finally:
        assert stop_process(control) == 0, (tmp_path / "control.log").read_text()


def test_mode_without_a_router() -> None:
    result = landair("mode", "hold", "--endpoint", "tcp/127.0.0.1:1")
    assert result.returncode == 2 and "no router" in result.stdout
