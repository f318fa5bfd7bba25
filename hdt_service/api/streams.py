"""The live websocket streams: the twin at each client's rate, and the safety alerts.

``/ws/twin?rate=HZ``: one ticker task per distinct rate builds the snapshot once per tick, encodes
it once and queues the same text frame for every client at that rate (:class:`~hdt_service.api.fanout.Channel`);
a rate nobody listens to has no ticker. ``/ws/alerts``: a safety alert (a change of alert level,
protective stop, stale worker or collision) is queued for every alert client the moment the bus
hands it over. Frames are the twin's own messages (``hdt.twin_snapshot/1``, ``hdt.safety/1``) as JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable

from hdt_service.api.fanout import Channel, ClientQueue
from hdt_service.twin import schema as s

MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 60.0


class RateError(ValueError):
    """A ``rate`` the twin stream does not offer; the message says the range."""


def parse_rate(text: str | None, default: float = 10.0) -> float:
    """The stream rate of ``?rate=HZ`` (1-60 Hz, rounded to 0.1 Hz so near rates share a ticker)."""
    if text is None or text == "":
        return default
    try:
        rate = float(text)
    except ValueError:
        raise RateError(f"rate must be a number of Hz from {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g}, got {text[:24]!a}"
                        ) from None  # fmt: skip
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:  # NaN fails this too
        raise RateError(f"rate must be from {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz, got {text[:24]!a}")
    return round(rate, 1)


class LiveStreams:
    """The clients of both streams, their tickers and counters (event-loop thread only).

    Args:
        snapshot: builds the twin snapshot now.
        twin_queue, alert_queue: frames a client may have waiting (drop-oldest beyond that).
        max_clients: both streams together.
        on_drop: ``on_drop(stream, n)`` for every ``n`` frames dropped (the ``/metrics`` counter).
    """

    def __init__(self, snapshot: Callable[[], s.TwinSnapshot], *, twin_queue: int, alert_queue: int,
                 max_clients: int, on_drop: Callable[[str, int], None]) -> None:  # fmt: skip
        self.snapshot = snapshot
        self.twin_queue = twin_queue
        self.max_clients = max_clients
        self.on_drop = on_drop
        self.twin: dict[float, Channel] = {}
        self._tickers: dict[float, asyncio.Task] = {}
        self.alerts = Channel("alerts", alert_queue, on_drop)

    def clients(self) -> int:
        return len(self.alerts.clients) + sum(len(c.clients) for c in self.twin.values())

    def full(self) -> bool:
        return self.clients() >= self.max_clients

    def frame(self) -> str:
        return s.encode(self.snapshot()).decode()

    def join_twin(self, rate: float) -> ClientQueue:
        channel = self.twin.get(rate)
        if channel is None:
            channel = self.twin[rate] = Channel("twin", self.twin_queue, self.on_drop)
            self._tickers[rate] = asyncio.get_running_loop().create_task(self._tick(rate, channel))
        q = channel.join()
        q.put(self.frame())  # the current state at once, not a tick later
        return q

    def leave_twin(self, rate: float, q: ClientQueue) -> None:
        channel = self.twin.get(rate)
        if channel is None:
            return
        channel.leave(q)
        if not channel.clients:
            del self.twin[rate]
            self._tickers.pop(rate).cancel()

    async def _tick(self, rate: float, channel: Channel) -> None:
        period = 1.0 / rate
        due = time.monotonic()
        while True:
            due += period
            delay = due - time.monotonic()
            if delay < -period:  # fell behind (a busy machine): skip ahead, never burst
                due = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))
            if channel.clients:
                channel.publish(self.frame())

    def publish_alert(self, frame: str) -> None:
        self.alerts.publish(frame)

    async def close(self) -> None:
        for task in self._tickers.values():
            task.cancel()
        for task in self._tickers.values():
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tickers.clear()
        self.twin.clear()
