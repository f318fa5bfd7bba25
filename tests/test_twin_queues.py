"""The subscription's queue and counters, without Zenoh: drop-oldest, bounded, every sample counted once."""

from __future__ import annotations

import logging
import threading
import time

from hypothesis import given
from hypothesis import strategies as st

from hdt_service.twin.queues import DropCounters, DropOldestQueue


class FakeClock:
    """Monotonic seconds that only move when a test says so."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


# ------------------------------------------------------------------ queue --
def test_a_full_queue_drops_its_oldest_items_first() -> None:
    q: DropOldestQueue[int] = DropOldestQueue(3)
    assert [q.put(i) for i in range(5)] == [0, 0, 0, 1, 1]
    assert q.get_batch(timeout=0) == [2, 3, 4]
    assert q.dropped == 2


def test_the_queue_is_bounded_in_payload_bytes_too() -> None:
    q: DropOldestQueue[str] = DropOldestQueue(100, max_bytes=10)
    assert [q.put(x, weight=4) for x in "abc"] == [0, 0, 1]
    assert q.put("d", weight=10) == 2  # makes room for itself
    assert q.get_batch(timeout=0) == ["d"]


def test_a_single_item_over_the_byte_budget_still_goes_into_an_empty_queue() -> None:
    q: DropOldestQueue[str] = DropOldestQueue(100, max_bytes=10)
    assert q.put("e", weight=50) == 0
    assert q.get_batch(timeout=0) == ["e"]


@given(maxsize=st.integers(1, 6), max_bytes=st.none() | st.integers(0, 40),
       weights=st.lists(st.integers(0, 15), max_size=30))  # fmt: skip
def test_the_queue_holds_the_longest_suffix_of_puts_that_fits_its_bounds(maxsize, max_bytes, weights) -> None:
    q: DropOldestQueue[int] = DropOldestQueue(maxsize, max_bytes)
    dropped = sum(q.put(i, weight=w) for i, w in enumerate(weights))

    def fits(suffix: list[int]) -> bool:
        total = sum(weights[i] for i in suffix)
        return len(suffix) <= maxsize and (len(suffix) == 1 or max_bytes is None or total <= max_bytes)

    n = len(weights)
    longest = max((list(range(k, n)) for k in range(n + 1) if fits(list(range(k, n)))), key=len)
    assert q.get_batch(timeout=0) == longest
    assert dropped == q.dropped == n - len(longest)


def test_get_batch_waits_up_to_its_timeout_when_empty() -> None:
    q: DropOldestQueue[int] = DropOldestQueue(3)
    t = time.monotonic()
    assert q.get_batch(timeout=0.05) == []
    assert time.monotonic() - t >= 0.04


def test_get_batch_wakes_as_soon_as_an_item_arrives() -> None:
    q: DropOldestQueue[int] = DropOldestQueue(3)
    threading.Timer(0.01, q.put, args=(7,)).start()
    t = time.monotonic()
    assert q.get_batch(timeout=10.0) == [7]
    assert time.monotonic() - t < 5.0


def test_concurrent_puts_lose_nothing_uncounted_and_keep_each_producers_order() -> None:
    q: DropOldestQueue[tuple[int, int]] = DropOldestQueue(500, max_bytes=4000)
    producers, per_producer = 8, 2000
    reported = [0] * producers
    taken: list[tuple[int, int]] = []
    done = threading.Event()

    def produce(p: int) -> None:
        for i in range(per_producer):
            reported[p] += q.put((p, i), weight=3)

    def consume() -> None:
        while not done.is_set() or len(q):
            taken.extend(q.get_batch(timeout=0.01))

    consumer = threading.Thread(target=consume)
    consumer.start()
    threads = [threading.Thread(target=produce, args=(p,)) for p in range(producers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    done.set()
    consumer.join()
    assert len(taken) + q.dropped == producers * per_producer
    assert sum(reported) == q.dropped
    for p in range(producers):
        seq = [i for pp, i in taken if pp == p]
        assert seq == sorted(seq)


# --------------------------------------------------------------- counters --
def three_received_one_valid_one_invalid() -> DropCounters:
    c = DropCounters("sub")
    for _ in range(3):
        c.count_received()
    c.count_valid()
    c.count_drop("invalid", may_log=False)
    return c


def test_received_equals_valid_plus_the_drops_of_every_reason() -> None:
    c = three_received_one_valid_one_invalid()
    assert not c.all_accounted_for()
    c.count_drop("queue_full", may_log=False)
    assert c.all_accounted_for()


def test_stats_list_only_the_reasons_seen() -> None:
    c = three_received_one_valid_one_invalid()
    c.count_drop("queue_full", may_log=False)
    assert c.stats() == {"received": 3, "valid": 1, "dropped": 2, "drops": {"invalid": 1, "queue_full": 1}}


def test_a_burst_of_drops_logs_one_line_with_the_counts(caplog) -> None:
    c = DropCounters("sub", log_interval_s=60.0, clock=FakeClock())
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


def test_drops_are_logged_again_once_the_interval_has_passed(caplog) -> None:
    clock = FakeClock()
    c = DropCounters("sub", log_interval_s=5.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="hdt.twin.bus"):
        c.count_drop("bad_json")
        c.count_drop("bad_json")
        clock.t += 4.9
        c.count_drop("bad_json")
        assert len(caplog.records) == 1
        clock.t += 0.2
        c.count_drop("oversize")
    assert len(caplog.records) == 2
    assert "bad_json=2, oversize=1" in caplog.records[1].getMessage()


def test_drops_counted_on_zenoh_threads_wait_for_the_worker_to_log_them(caplog) -> None:
    c = DropCounters("sub", clock=FakeClock())
    with caplog.at_level(logging.WARNING, logger="hdt.twin.bus"):
        c.count_drop("oversize", "5000 bytes", may_log=False)
        assert caplog.records == []
        c.maybe_log()
    assert "oversize=1" in caplog.records[0].getMessage()


def test_counting_from_many_threads_at_once_loses_no_count() -> None:
    c = DropCounters("sub", clock=FakeClock())
    threads_n, per_thread = 8, 2000

    def work(k: int) -> None:
        for i in range(per_thread):
            c.count_received()
            if (i + k) % 3:
                c.count_valid()
            else:
                c.count_drop("invalid", may_log=False)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(threads_n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stats = c.stats()
    assert stats["received"] == threads_n * per_thread
    assert c.all_accounted_for()
    invalid = sum(1 for k in range(threads_n) for i in range(per_thread) if (i + k) % 3 == 0)
    assert stats["drops"] == {"invalid": invalid}
