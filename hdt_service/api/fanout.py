"""Fan-out of websocket frames: one bounded drop-oldest queue per client, so a slow client never slows the others.

Everything here runs on the event loop's thread (producers on other threads hand frames over with
``loop.call_soon_threadsafe``). :meth:`Channel.publish` never waits: it appends the frame to every
client's queue, and a full queue drops its oldest frame (counted per client and per channel).
Each client's own task awaits :meth:`ClientQueue.get` and sends; a stalled socket stalls only it.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable


class ClientQueue:
    """A bounded FIFO of frames for one client; a full queue drops the oldest frame."""

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._items: deque[str] = deque()
        self._ready = asyncio.Event()
        self.dropped = 0
        self.sent = 0

    def put(self, frame: str) -> int:
        """Append ``frame``; return how many old frames were dropped for it (0 or 1)."""
        dropped = 0
        while len(self._items) >= self.maxsize:
            self._items.popleft()
            dropped += 1
        self._items.append(frame)
        self.dropped += dropped
        self._ready.set()
        return dropped

    async def get(self) -> str:
        while not self._items:
            self._ready.clear()
            await self._ready.wait()
        self.sent += 1
        return self._items.popleft()

    def __len__(self) -> int:
        return len(self._items)


class Channel:
    """The clients of one stream (``twin`` at one rate, ``alerts``) and its counters."""

    def __init__(self, name: str, maxsize: int, on_drop: Callable[[str, int], None] | None = None) -> None:
        self.name = name
        self.maxsize = maxsize
        self.clients: set[ClientQueue] = set()
        self.published = 0
        self.dropped = 0
        self._on_drop = on_drop

    def join(self) -> ClientQueue:
        q = ClientQueue(self.maxsize)
        self.clients.add(q)
        return q

    def leave(self, q: ClientQueue) -> None:
        self.clients.discard(q)

    def publish(self, frame: str) -> None:
        """Queue ``frame`` for every client, now (never waits)."""
        self.published += 1
        for q in self.clients:
            n = q.put(frame)
            if n:
                self.dropped += n
                if self._on_drop is not None:
                    self._on_drop(self.name, n)
