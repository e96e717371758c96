"""The registry declares every key once, under the design's key layout."""

from __future__ import annotations

import re
from pathlib import Path

from schemas import topics

ROOT = Path(__file__).resolve().parents[2]


def test_keys_follow_the_layout_and_are_unique() -> None:
    keys = [entry.key("car1") for entry in topics.registry().values()]
    assert len(keys) == len(set(keys))
    for key in keys:
        assert re.fullmatch(r"landair/car1/[a-z_]+/[a-z_]+", key), key


def test_simulation_truth_is_marked_simulation_only() -> None:
    assert topics.SIM_TRUTH.is_simulation_only
    assert not topics.PERCEPTION_STATE.is_simulation_only


def test_no_key_literal_outside_the_registry() -> None:
    offenders = []
    for path in list((ROOT / "services").rglob("*.py")) + list((ROOT / "runtime").rglob("*.py")):
        if re.search(r"[\"']landair/", path.read_text()):
            offenders.append(str(path.relative_to(ROOT)))
    assert offenders == []
