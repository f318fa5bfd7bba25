"""The twin's state store: latest message per key, age and staleness, history ring buffers, the snapshot.

Pure data structure (no Zenoh): the twin service feeds it from its subscription
and serves :meth:`TwinState.snapshot` on the ``hdt/<cell>/twin`` queryable; the
API serves the same snapshot.

Age is measured from the message's own ``t_ns`` (when its content was valid) to
the snapshot time, in seconds, clamped at 0 (a publisher whose clock runs ahead
is "fresh", never negative). A stream is stale when its age exceeds its limit:
``skeleton`` streams use ``Settings.skeleton_stale_s`` (a stale skeleton means
"human unknown and close"), others ``Settings.stale_s``, each overridable per
stream with ``Settings.stale_limits``.

The table is bounded: at most ``Settings.twin_max_streams`` keys. A new key past
the limit first makes room by forgetting the stale stream silent longest; when
every kept stream is fresh, the new key is refused with a ``stream_limit``
:class:`~hdt_service.twin.schema.MessageError` (the subscription counts it as a
drop). A stale stream silent (by receive time) for ``Settings.twin_forget_after_s``
leaves the table and the snapshot on its own.

Usage::

    state = TwinState.from_settings(settings)
    state.record(key, msg, t_recv_ns)
    state.snapshot(time.time_ns(), cell="cell0", counters=sub.stats())
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hdt_service.config import Settings
from hdt_service.twin import schema as s
from hdt_service.twin.keys import STREAM_TYPES, parse_key

NS = 1_000_000_000


@dataclass
class _Stream:
    latest: s.Message
    t_recv_ns: int
    count: int
    history: deque[tuple[int, s.Message]] = field(repr=False)
    stream: str


def stale_limits_from(settings: Settings) -> dict[str, float]:
    """Staleness limit in seconds of every stream name (see the module docstring)."""
    unknown = set(settings.stale_limits) - set(STREAM_TYPES)
    if unknown:
        raise ValueError(f"stale_limits: unknown streams {sorted(unknown)}; known: {sorted(STREAM_TYPES)}")
    limits = {name: settings.stale_s for name in STREAM_TYPES}
    limits["skeleton"] = settings.skeleton_stale_s
    limits.update(settings.stale_limits)
    bad = {k: v for k, v in limits.items() if not v > 0}
    if bad:
        raise ValueError(f"staleness limits must be > 0 seconds, got {bad}")
    return limits


class TwinState:
    """Latest value, receive time, count and history of every stream key (thread-safe).

    Args:
        limits: staleness limit in seconds per stream name (:data:`~hdt_service.twin.keys.STREAM_TYPES`).
        history: messages kept per key (ring buffer, oldest dropped first).
        max_streams: keys kept at most (see the module docstring).
        forget_after_s: a stale stream received nothing for this long (seconds) is forgotten.

    Attributes:
        evicted: stale streams dropped to make room for a new key.
        forgotten: stale streams dropped after ``forget_after_s`` of silence.
    """

    def __init__(self, limits: Mapping[str, float], history: int = 256, max_streams: int = 256,
                 forget_after_s: float = 60.0) -> None:
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        if max_streams < 1:
            raise ValueError(f"max_streams must be >= 1, got {max_streams}")
        if not forget_after_s > 0:
            raise ValueError(f"forget_after_s must be > 0 seconds, got {forget_after_s}")
        self.limits = dict(limits)
        self.history_len = history
        self.max_streams = max_streams
        self.forget_after_ns = int(forget_after_s * NS)
        self.evicted = 0
        self.forgotten = 0
        self._streams: dict[str, _Stream] = {}
        self._lock = threading.Lock()

    @classmethod
    def from_settings(cls, settings: Settings) -> TwinState:
        return cls(stale_limits_from(settings), settings.twin_history, settings.twin_max_streams,
                   settings.twin_forget_after_s)

    def record(self, key: str, msg: s.Message, t_recv_ns: int) -> None:
        """Store ``msg`` received on the stream ``key`` at ``t_recv_ns`` (epoch ns).

        Raises :class:`~hdt_service.twin.schema.MessageError` (``stream_limit``) for a new key
        when ``max_streams`` fresh streams are kept.
        """
        with self._lock:
            st = self._streams.get(key)
            if st is None:
                stream = parse_key(key).stream
                if len(self._streams) >= self.max_streams:
                    self._make_room(key, t_recv_ns)
                st = self._streams[key] = _Stream(msg, t_recv_ns, 0, deque(maxlen=self.history_len), stream)
            st.latest, st.t_recv_ns = msg, t_recv_ns
            st.count += 1
            st.history.append((t_recv_ns, msg))

    def _stale(self, st: _Stream, now_ns: int) -> bool:
        return now_ns - st.latest.t_ns > self.limits[st.stream] * NS

    def _forget(self, now_ns: int) -> None:
        """Drop stale streams that received nothing for ``forget_after_s`` (caller holds the lock)."""
        gone = [k for k, st in self._streams.items()
                if self._stale(st, now_ns) and now_ns - st.t_recv_ns > self.forget_after_ns]
        for k in gone:
            del self._streams[k]
        self.forgotten += len(gone)

    def _make_room(self, key: str, now_ns: int) -> None:
        """Forget, else evict the stale stream silent longest, else refuse ``key`` (caller holds the lock)."""
        self._forget(now_ns)
        if len(self._streams) < self.max_streams:
            return
        stale = [(st.t_recv_ns, k) for k, st in self._streams.items() if self._stale(st, now_ns)]
        if not stale:
            raise s.MessageError("stream_limit", f"{self.max_streams} fresh streams kept (twin_max_streams); "
                                 f"new key {key} refused")  # fmt: skip
        del self._streams[min(stale)[1]]
        self.evicted += 1

    def keys(self) -> list[str]:
        with self._lock:
            return sorted(self._streams)

    def latest(self, key: str) -> s.Message | None:
        with self._lock:
            st = self._streams.get(key)
            return None if st is None else st.latest

    def history(self, key: str, last: int | None = None) -> list[s.Message]:
        """The key's messages, oldest first (the ``last`` most recent if given)."""
        with self._lock:
            st = self._streams.get(key)
            items = [] if st is None else [m for _, m in st.history]
        return items if last is None else items[-last:]

    def age_s(self, key: str, now_ns: int) -> float | None:
        """Seconds from the key's latest ``t_ns`` to ``now_ns`` (>= 0), None if never received."""
        msg = self.latest(key)
        return None if msg is None else max(0.0, (now_ns - msg.t_ns) / NS)

    def is_stale(self, key: str, now_ns: int) -> bool:
        """True if the key's latest message is older than its stream's limit, or never came."""
        age = self.age_s(key, now_ns)
        return age is None or age > self.limits[parse_key(key).stream]

    def fresh_skeletons(self, now_ns: int) -> list[s.Skeleton]:
        """Latest skeleton of every track that is not stale (for planners: empty means "human unknown")."""
        limit = self.limits["skeleton"] * NS
        with self._lock:
            return [
                st.latest
                for st in self._streams.values()
                if st.stream == "skeleton" and now_ns - st.latest.t_ns <= limit
            ]  # type: ignore[misc]

    def entries(self, now_ns: int) -> dict[str, s.StreamEntry]:
        """:class:`~hdt_service.twin.schema.StreamEntry` of every key at ``now_ns`` (long-silent stale ones go)."""
        with self._lock:
            self._forget(now_ns)
            items = [(k, st.latest, st.t_recv_ns, st.count, st.stream) for k, st in self._streams.items()]
        out = {}
        for key, msg, t_recv, count, stream in sorted(items, key=lambda i: i[0]):
            age = max(0.0, (now_ns - msg.t_ns) / NS)
            limit = self.limits[stream]
            out[key] = s.StreamEntry(
                message=msg, t_recv_ns=t_recv, age_s=age, stale=age > limit, stale_limit_s=limit, count=count
            )
        return out

    def snapshot(
        self,
        now_ns: int,
        *,
        cell: str,
        counters: Mapping[str, Any] | None = None,
        alive: list[str] | tuple[str, ...] = (),
        seq: int = 0,
    ) -> s.TwinSnapshot:
        """The full snapshot at ``now_ns``; ``counters`` as :meth:`Subscription.stats` returns them."""
        c = counters or {}
        return s.TwinSnapshot(
            t_ns=now_ns,
            seq=seq,
            cell=cell,
            streams=self.entries(now_ns),
            drops=dict(c.get("drops", {})),
            received=int(c.get("received", 0)),
            valid=int(c.get("valid", 0)),
            alive=tuple(alive),
        )
