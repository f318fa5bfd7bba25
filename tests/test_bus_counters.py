"""Drop counters: every sample counted once, drops logged at most once per interval."""

from __future__ import annotations

import logging
import time

from hdt_service.twin.bus import DropCounters


def test_a_burst_of_drops_logs_one_line_with_the_counts(caplog) -> None:
    c = DropCounters("sub", log_interval_s=60.0)
    with caplog.at_level(logging.WARNING, logger="hdt.twin.bus"):
        c.count_drop("bad_json", "first")  # the first drop is logged at once
        for _ in range(99):
            c.count_received()
            c.count_drop("non_finite", "NaN at $.joints[0][0]")
        c.maybe_log(force=True)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2
    assert "bad_json=1" in lines[0]
    assert "dropped 99 messages (non_finite=99)" in lines[1] and "NaN at" in lines[1]


def test_drops_are_logged_again_after_the_interval(caplog) -> None:
    c = DropCounters("sub", log_interval_s=0.05)
    with caplog.at_level(logging.WARNING, logger="hdt.twin.bus"):
        c.count_drop("bad_json")
        c.count_drop("bad_json")
        time.sleep(0.06)
        c.count_drop("oversize")
    assert len(caplog.records) == 2
    assert "bad_json=1, oversize=1" in caplog.records[1].getMessage()


def test_stats_list_only_reasons_seen_and_balance() -> None:
    c = DropCounters("sub")
    for _ in range(3):
        c.count_received()
    c.count_valid()
    c.count_drop("invalid", may_log=False)
    c.count_drop("queue_full", may_log=False)
    assert c.stats() == {"received": 3, "valid": 1, "dropped": 2, "drops": {"invalid": 1, "queue_full": 1}}
    assert c.all_accounted_for()
