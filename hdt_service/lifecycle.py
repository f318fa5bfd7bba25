"""Process lifecycle shared by every runnable part of hdt: stop signals and the stop contract.

Every service runs until a :class:`threading.Event` is set. When the process
itself owns the service (``hdt serve ...``), SIGINT and SIGTERM set that event;
when a test or ``hdt demo`` runs services in threads, it passes its own event
and no signal handler is touched. Nothing here runs on import.
"""

from __future__ import annotations

import signal
import threading


def install_stop_signals(stop: threading.Event) -> None:
    """Set ``stop`` on SIGINT / SIGTERM (call from the main thread only, as :mod:`signal` requires)."""

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def stop_event(stop: threading.Event | None) -> threading.Event:
    """``stop`` itself, or (when None) a new event that SIGINT / SIGTERM set: the process owns the service."""
    if stop is not None:
        return stop
    stop = threading.Event()
    install_stop_signals(stop)
    return stop
