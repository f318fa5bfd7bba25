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

import signal
import threading
import time
from collections.abc import Callable

from hdt_service.config import Settings
from hdt_service.logs import setup_logging
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus

SERVICE = "twin"


class TwinService:
    """The twin's bus entities around one :class:`TwinState` (open with ``with``)."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.bus = Bus(settings, service=SERVICE, hub=True)
        self._snap_seq = 0
        self._snap_lock = threading.Lock()
        try:
            self.state, self.sub = self.bus.mirror(name=SERVICE)
            self.alive = self.bus.watch_alive()
            self.bus.serve_queryable(self.bus.keys.twin, self._answer)
            self.bus.declare_alive(SERVICE)
        except Exception:
            self.bus.close()
            raise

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
            f"{len(entries)} streams ({stale} stale), received {st['received']}, valid {st['valid']}, "
            f"drops: {drops}, alive: {', '.join(self.alive.services()) or '-'}"
        )

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> TwinService:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def install_stop_signals(stop: threading.Event) -> None:
    """Set ``stop`` on SIGINT / SIGTERM (main thread only)."""

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run(
    settings: Settings,
    stop: threading.Event | None = None,
    status_interval_s: float = 10.0,
    on_ready: Callable[[TwinService], None] | None = None,
) -> None:
    """Run the twin service until ``stop`` is set (SIGINT / SIGTERM set it when ``stop`` is None)."""
    log = setup_logging(SERVICE)
    log.info("effective config:\n%s", settings.describe())
    if stop is None:
        stop = threading.Event()
        install_stop_signals(stop)
    with TwinService(settings) as svc:
        log.info("twin up: cell %s, subscribed to %s, snapshot on %s", settings.cell, svc.bus.keys.everything,
                 svc.bus.keys.twin)  # fmt: skip
        if on_ready:
            on_ready(svc)
        while not stop.wait(status_interval_s):
            log.info(svc.status_line())
        log.info("stopping: %s", svc.status_line())
    log.info("twin stopped")
