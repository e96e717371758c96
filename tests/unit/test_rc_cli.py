"""``landair rc``'s errors for the live inputs: each a one-line message and exit code 2, the
command as a process (its stdin not a terminal)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import ROOT


def rc(*arguments: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "landair.cli", "rc", *arguments, "--udp", "127.0.0.1:9"],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=30.0,
    )


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (("--keyboard",), "rc: --keyboard needs a terminal on stdin"),
        (("--keyboard", "--set", "keyboard.ground.w='pitch+'"), "'pitch+' is not a ground stick"),
        (("--gamepad", "/nonexistent/js0"), "cannot open the gamepad /nonexistent/js0"),
    ],
)
def test_live_input_errors(arguments: tuple[str, ...], message: str) -> None:
    result = rc(*arguments)
    assert result.returncode == 2, result
    assert message in result.stdout, result.stdout
    assert "Traceback" not in result.stdout + result.stderr
