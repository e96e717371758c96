"""The collector's pauses in a service's status (``runtime.service.CollectorWatch``): a pause
stops every thread of the process, so a loop's missed deadline can be told from one."""

from __future__ import annotations

import gc

from runtime.service import CollectorWatch


def test_a_full_collection_is_counted_with_its_pause() -> None:
    watch = CollectorWatch()
    try:
        held = [[number] for number in range(300_000)]  # tracked: a full collection walks them
        gc.collect()
        counters = watch.counters()
        assert counters["collector_full_collections"] >= 1
        assert counters["collector_longest_pause_ms"] >= 1, (counters, len(held))
    finally:
        watch.close()
    before = watch.counters()
    gc.collect()
    assert watch.counters() == before  # closed: no longer timing
