"""Headless Chromium for the ground station's page (Playwright), or a loud skip without one.

Playwright's own browser when it is installed (``playwright install chromium``), else
Debian's ``chromium`` (``.ci/run`` installs it). Without either, every browser test is
skipped with the reason, and a warning says so in the summary, so a run without a browser
never passes for one that tested the page.
"""

from __future__ import annotations

import os
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ROOT

OUT = ROOT / "out"
"""Screenshots of each state go here (gitignored)."""


class BrowserTestsSkipped(UserWarning):
    """The ground station's browser tests did not run."""


def skip_loudly(reason: str) -> None:
    warnings.warn(f"BROWSER TESTS SKIPPED: {reason}", BrowserTestsSkipped, stacklevel=2)
    pytest.skip(f"BROWSER TESTS SKIPPED: {reason}")


@pytest.fixture(scope="package")
def browser() -> Iterator[Any]:
    """One headless Chromium for the browser tests: closed, with Playwright's event loop,
    when the package's last test is done (a session-wide one left its loop running in the
    main thread, and later tests' ``asyncio.run`` refused to start)."""
    try:
        from playwright.sync_api import Error, sync_playwright
    except ImportError:
        skip_loudly("playwright is not installed (pip install -e '.[dev]')")
    with sync_playwright() as playwright:
        arguments: dict[str, Any] = {"headless": True}
        if not os.path.exists(playwright.chromium.executable_path):
            system = shutil.which("chromium") or shutil.which("chromium-browser")
            if system is None:
                skip_loudly(
                    "no Chromium: `apt-get install -y chromium` or `playwright install chromium`"
                )
            # As root in a container Chromium's sandbox cannot start.
            arguments |= {"executable_path": system, "args": ["--no-sandbox"]}
        try:
            launched = playwright.chromium.launch(**arguments)
        except Error as error:
            skip_loudly(f"Chromium does not start: {str(error).splitlines()[0]}")
        yield launched
        launched.close()


@pytest.fixture
def screenshots() -> Path:
    OUT.mkdir(exist_ok=True)
    return OUT
