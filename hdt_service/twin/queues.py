"""The pure plumbing between Zenoh's threads and a subscription's worker (no Zenoh here).

* :class:`DropOldestQueue` - bounded in items and payload bytes; a full queue drops its *oldest* item.
* :class:`DropCounters` - received / valid / dropped-per-reason counts of one subscription, with
  rate-limited logging of the drops.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from hdt_service.twin import schema as s

log = logging.getLogger("hdt.twin.bus")  # the bus's logger: drop lines read as the bus's, as they always have
T = TypeVar("T")


# ------------------------------------------------------------------ queues --
class DropOldestQueue(Generic[T]):
    """A bounded FIFO whose ``put`` never blocks: when full, the oldest items are dropped and counted.

    Bounded by item count (``maxsize``) and, optionally, by the summed ``weight`` of the
    items (``max_bytes``: payload bytes), so a flood of large payloads cannot exhaust memory.
    Written here because :class:`queue.Queue` can only block or refuse the *newest*
    item; for a live twin the newest sample is the one worth keeping.
    """

    def __init__(self, maxsize: int, max_bytes: int | None = None) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self.max_bytes = max_bytes
        self._items: deque[T] = deque()
        self._weights: deque[int] = deque()
        self._bytes = 0
        self._cv = threading.Condition(threading.Lock())
        self.dropped = 0

    def put(self, item: T, weight: int = 0) -> int:
        """Append ``item``; return how many of the oldest items were dropped to make room (usually 0)."""
        with self._cv:
            dropped = 0
            while self._items and (
                len(self._items) >= self.maxsize
                or (self.max_bytes is not None and self._bytes + weight > self.max_bytes)
            ):
                self._items.popleft()
                self._bytes -= self._weights.popleft()
                dropped += 1
            self._items.append(item)
            self._weights.append(weight)
            self._bytes += weight
            self.dropped += dropped
            self._cv.notify()
        return dropped

    def get_batch(self, timeout: float) -> list[T]:
        """Everything queued (oldest first), waiting up to ``timeout`` seconds for at least one item."""
        with self._cv:
            if not self._items:
                self._cv.wait(timeout)
            items = list(self._items)
            self._items.clear()
            self._weights.clear()
            self._bytes = 0
            return items

    def wake(self) -> None:
        with self._cv:
            self._cv.notify_all()

    def __len__(self) -> int:
        return len(self._items)


# ---------------------------------------------------------------- counters --
class DropCounters:
    """Received / valid / dropped-per-reason counts of one subscription (thread-safe).

    Drops are logged at most once per ``log_interval_s`` seconds (of ``clock``, monotonic
    seconds), as the counts since the last log line plus the latest reason's detail.
    """

    def __init__(self, name: str, log_interval_s: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.name = name
        self.log_interval_s = log_interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self.received = 0
        self.valid = 0
        self.drops: dict[str, int] = dict.fromkeys(s.DROP_REASONS, 0)
        self._pending: dict[str, int] = {}
        self._last_detail = ""
        self._last_log = 0.0

    def count_received(self) -> None:
        with self._lock:
            self.received += 1

    def count_valid(self) -> None:
        with self._lock:
            self.valid += 1

    def count_drop(self, reason: str, detail: str = "", *, may_log: bool = True) -> None:
        """Count one dropped sample; ``may_log=False`` on Zenoh threads (the worker logs it later)."""
        with self._lock:
            self.drops[reason] = self.drops.get(reason, 0) + 1
            self._pending[reason] = self._pending.get(reason, 0) + 1
            self._last_detail = f"{reason}: {detail}"[:300]
        if may_log:
            self.maybe_log()

    def maybe_log(self, force: bool = False) -> None:
        now = self._clock()
        with self._lock:
            if not self._pending or (not force and now - self._last_log < self.log_interval_s):
                return
            pending, detail = self._pending, self._last_detail
            self._pending, self._last_log = {}, now
        summary = ", ".join(f"{k}={v}" for k, v in sorted(pending.items()))
        log.warning("%s: dropped %d messages (%s); last %s", self.name, sum(pending.values()), summary, detail)

    def all_accounted_for(self) -> bool:
        """True when every received sample has been counted as valid or dropped."""
        with self._lock:
            return self.received == self.valid + sum(self.drops.values())

    def stats(self) -> dict[str, Any]:
        """``{"received", "valid", "dropped", "drops": {reason: n}}`` (only reasons seen are listed)."""
        with self._lock:
            drops = {k: v for k, v in self.drops.items() if v}
            return {"received": self.received, "valid": self.valid, "dropped": sum(drops.values()), "drops": drops}
