"""The machine line every benchmark prints: CPU, cores, OS, versions, load at the start."""

from __future__ import annotations

import os
import platform
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path


def describe_machine(packages: Sequence[str]) -> str:
    """CPU model, logical CPUs, OS, Python and ``packages``' versions, and the load average
    (1, 5, 15 min) when the run starts, since other work on a 2-core machine skews timings."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = ", ".join(f"{name} {metadata.version(name)}" for name in packages)
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg())
    return (
        f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, {versions}; load average {load} at start"
    )
