"""A subscription's path from payload bytes to handler, without Zenoh: bound, queue, decode, validate, dispatch.

:class:`SampleDispatcher` is what :class:`~hdt_service.twin.bus.Subscription` runs:
:meth:`~SampleDispatcher.receive` on Zenoh's thread (count, size check, copy, enqueue:
nothing that logs or waits), :meth:`~SampleDispatcher.drain` on the worker thread
(decode, validate - schema, finiteness, joint count, key consistency - and call
the handler). Every received sample is counted exactly once: ``received = valid +
sum(drops)``. Tests feed it ``(key, payload bytes)`` directly.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from hdt_service.twin import schema as s
from hdt_service.twin.keys import KeySpaceError, check_message_key, parse_key
from hdt_service.twin.queues import DropCounters, DropOldestQueue

log = logging.getLogger("hdt.twin.bus")
M = TypeVar("M", bound=s.Message)


@dataclass(frozen=True)
class Delivery(Generic[M]):
    """One validated message: ``key`` it came on, ``t_recv_ns`` (epoch ns, when Zenoh handed it over), size."""

    key: str
    message: M
    t_recv_ns: int
    size: int


Handler = Callable[[Delivery], None]


class Payload(Protocol):
    """Payload bytes as Zenoh hands them over (``zenoh.ZBytes``) or as plain :class:`bytes`."""

    def __len__(self) -> int: ...

    def __bytes__(self) -> bytes: ...


class SampleDispatcher:
    """Counts, bounds, queues, validates and dispatches the samples of one subscription.

    Args:
        handler: called with each valid :class:`Delivery`, in arrival order, by :meth:`drain`; it may
            refuse one by raising :class:`~hdt_service.twin.schema.MessageError` (counted under its reason).
        expected: if given, any other message type is dropped as ``wrong_schema``.
        check_keys: require concrete keys of the hdt key space and messages that match them.
        max_payload_bytes: larger payloads are dropped as ``oversize`` before being copied.
        queue_size, queue_bytes: bounds of the queue between :meth:`receive` and :meth:`drain`, in samples
            and payload bytes (drop-oldest, counted ``queue_full``).
        name, log_interval_s: the counters' name in log lines and their logging interval, seconds.
    """

    def __init__(
        self,
        handler: Handler,
        *,
        expected: type[s.Message] | None = None,
        check_keys: bool = True,
        max_payload_bytes: int = 1 << 20,
        queue_size: int = 4096,
        queue_bytes: int = 64 << 20,
        log_interval_s: float = 5.0,
        name: str = "subscriber",
    ) -> None:
        self.handler = handler
        self.expected = expected
        self.check_keys = check_keys
        self.max_payload_bytes = max_payload_bytes
        self.counters = DropCounters(name, log_interval_s)
        self.queue: DropOldestQueue[tuple[str, bytes, int]] = DropOldestQueue(queue_size, queue_bytes)

    # Runs on a Zenoh thread: count, copy, enqueue; no logging, no I/O, nothing that waits.
    def _admit(self, key: str, payload: Payload) -> bytes | None:
        """Count one arriving sample; its bytes, or None (counted as a drop) when it is oversize."""
        self.counters.count_received()
        size = len(payload)
        if size > self.max_payload_bytes:
            self.counters.count_drop("oversize", f"{size} bytes > {self.max_payload_bytes} on {key}", may_log=False)
            return None
        return bytes(payload)

    def receive(self, key: str, payload: Payload, t_recv_ns: int) -> None:
        """Accept one sample: count it, drop it if oversize, else copy it into the queue."""
        data = self._admit(key, payload)
        if data is None:
            return
        for _ in range(self.queue.put((key, data, t_recv_ns), weight=len(data))):
            self.counters.count_drop("queue_full", f"queue full ({self.queue.maxsize} samples or "
                                     f"{self.queue.max_bytes} bytes)", may_log=False)  # fmt: skip

    def receive_inline(self, key: str, payload: Payload, t_recv_ns: int) -> None:
        """Accept one sample and handle it at once, on the caller's thread (no queue): count, size check, validate,
        dispatch. A bug in validation is counted, as :meth:`drain` counts it; the drops are logged by :meth:`drain`
        (its worker calls it with nothing queued)."""
        data = self._admit(key, payload)
        if data is None:
            return
        try:
            self.handle(key, data, t_recv_ns, may_log=False)
        except Exception as e:
            self.counters.count_drop("internal_error", f"{type(e).__name__}: {e} on {key}", may_log=False)

    def drain(self, timeout: float = 0.0) -> int:
        """Handle everything queued (waiting up to ``timeout`` seconds for a first sample); return how many."""
        batch = self.queue.get_batch(timeout)
        for key, payload, t_recv_ns in batch:
            try:
                self.handle(key, payload, t_recv_ns)
            except Exception as e:  # a bug in validation must not kill the worker
                self.counters.count_drop("internal_error", f"{type(e).__name__}: {e} on {key}")
                log.exception("internal error handling a sample on %s", key)
        self.counters.maybe_log()
        return len(batch)

    def handle(self, key: str, payload: bytes, t_recv_ns: int, *, may_log: bool = True) -> None:
        """Validate one queued sample and call the handler; counts it valid or dropped (with the reason).

        ``may_log=False`` on a Zenoh thread (:meth:`receive_inline`): drops are logged later, by the worker."""
        try:
            stream = parse_key(key) if self.check_keys else None
        except KeySpaceError as e:
            self.counters.count_drop("unknown_key", str(e), may_log=may_log)
            return
        try:
            msg = s.decode(payload, self.expected)
            if stream is not None:
                check_message_key(stream, msg)
        except s.MessageError as e:
            self.counters.count_drop(e.reason, f"{e.detail} on {key}", may_log=may_log)
            return
        try:
            self.handler(Delivery(key, msg, t_recv_ns, len(payload)))
        except s.MessageError as e:  # the handler refused the message (e.g. the twin's stream limit)
            self.counters.count_drop(e.reason, f"{e.detail} on {key}", may_log=may_log)
            return
        except Exception as e:  # a handler bug must not kill the subscription
            self.counters.count_drop("handler_error", f"{type(e).__name__}: {e} on {key}", may_log=may_log)
            if may_log:
                log.debug("handler error on %s", key, exc_info=True)
            return
        self.counters.count_valid()

    def stats(self) -> dict[str, Any]:
        """Counters (see :meth:`DropCounters.stats`) plus ``queued``: samples not yet handled."""
        return {**self.counters.stats(), "queued": len(self.queue)}

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Wait until every sample received so far is handled or dropped (for tests and orderly shutdown)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.counters.all_accounted_for():
                return True
            time.sleep(0.005)
        return self.counters.all_accounted_for()
