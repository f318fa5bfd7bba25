"""``hdt serve twin``: the live twin service.

Subscribes to ``hdt/<cell>/**``, keeps the latest value, age, staleness and
history of every stream (:class:`~hdt_service.twin.state.TwinState`), answers
the ``hdt/<cell>/twin`` snapshot query with a ``hdt.twin_snapshot/1`` message,
declares the liveliness token ``hdt/<cell>/alive/twin`` and logs a one-line
status every ``status_interval_s``. It is the hub of the embedded default: it
listens on ``Settings.zenoh_listen`` or ``tcp/127.0.0.1:7447``. SIGINT and
SIGTERM stop it cleanly (token withdrawn, subscriptions drained, session closed).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import ClassVar

from pydantic import BaseModel, Field

from hdt_service.config import Settings
from hdt_service.services.base import serve
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus

SERVICE = "twin"
log = logging.getLogger(f"hdt.{SERVICE}")


class TwinConfig(BaseModel):
    """The twin service's section (``HDT_TWIN__*``, TOML ``[twin]``).

    Attributes:
        status_interval_s: seconds between status log lines.
    """

    status_interval_s: float = Field(10.0, gt=0.0)


class TwinSettings(Settings):
    """Bus settings plus the twin service's section."""

    twin: TwinConfig = Field(default_factory=TwinConfig)


class TwinService:
    """The twin's bus entities around one :class:`TwinState` on an injected bus (the hub's).

    Args:
        settings: bus settings and the ``twin`` section.
        bus: an open bus; the service declares its mirror subscription, liveliness watcher and
            snapshot queryable on it.
    """

    name: ClassVar[str] = SERVICE
    hub: ClassVar[bool] = True

    def __init__(self, settings: Settings, bus: Bus) -> None:
        self.settings = settings
        self.config = settings.twin if isinstance(settings, TwinSettings) else TwinConfig()
        self.bus = bus
        self._snap_seq = 0
        self._snap_lock = threading.Lock()
        self.state, self.sub = self.bus.mirror(name=SERVICE)
        self.alive = self.bus.watch_alive()
        self.bus.serve_queryable(self.bus.keys.twin, self._answer)

    def snapshot(self) -> s.TwinSnapshot:
        """The snapshot now (what the queryable answers)."""
        with self._snap_lock:
            seq, self._snap_seq = self._snap_seq, self._snap_seq + 1
        return self.state.snapshot(
            time.time_ns(), cell=self.settings.cell, counters=self.sub.stats(), alive=self.alive.services(), seq=seq
        )

    def _answer(self, _parameters: str) -> bytes:
        return s.encode(self.snapshot())

    def status_line(self) -> str:
        st = self.sub.stats()
        now = time.time_ns()
        entries = self.state.entries(now)
        stale = sum(e.stale for e in entries.values())
        drops = ", ".join(f"{k}={v}" for k, v in st["drops"].items()) or "none"
        return (
            f"{len(entries)} streams ({stale} stale; {self.state.evicted} evicted, {self.state.forgotten} "
            f"forgotten), received {st['received']}, valid {st['valid']}, "
            f"drops: {drops}, alive: {', '.join(self.alive.services()) or '-'}"
        )

    def run(self, stop: threading.Event) -> None:
        """Log a status line every ``status_interval_s`` until ``stop`` is set."""
        log.info("twin: subscribed to %s, snapshot on %s", self.bus.keys.everything, self.bus.keys.twin)
        while not stop.wait(self.config.status_interval_s):
            log.info(self.status_line())
        log.info("stopping: %s", self.status_line())

    def close(self) -> None:
        """Nothing of its own to release: the subscription and queryable close with the bus."""


def run(settings: Settings, stop: threading.Event | None = None,
        on_ready: Callable[[TwinService], None] | None = None) -> None:
    """Run the twin service until ``stop`` is set (SIGINT / SIGTERM set it when ``stop`` is None)."""
    serve(TwinService, settings, name=SERVICE, hub=True, stop=stop, on_ready=on_ready)
