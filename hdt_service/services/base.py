"""The one shape of every hdt service, and the one way to run it.

A service is a class whose constructor takes ``(settings, bus)``: its own pydantic settings
object (a :class:`~hdt_service.config.Settings` subclass with one section named after the
service, env prefix ``HDT_``) and an open :class:`~hdt_service.twin.bus.Bus` that it does not
own (injected, so tests and ``hdt demo`` hand it theirs). It declares its subscriptions,
publishers and queryables in the constructor, does its periodic work in ``run(stop)`` until the
event is set, and releases what it declared in ``close()``. :func:`serve` is what ``hdt serve
<service>`` calls: logging, the effective-config banner, stop signals, the bus session, the
liveliness token ``hdt/<cell>/alive/<name>``, then ``run``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import ClassVar, Protocol, TypeVar

from hdt_service.config import Settings
from hdt_service.lifecycle import stop_event
from hdt_service.logs import setup_logging
from hdt_service.twin.bus import Bus


class Service(Protocol):
    """What every service implements (see the module docstring)."""

    name: ClassVar[str]
    """Service name: its logger ``hdt.<name>``, its liveliness token, its settings section."""
    hub: ClassVar[bool]
    """True for the process that listens in the embedded default (the twin)."""

    def run(self, stop: threading.Event) -> None:
        """Do the periodic work until ``stop`` is set."""
        ...

    def close(self) -> None:
        """Undeclare what the constructor declared (the bus itself stays open)."""
        ...


S = TypeVar("S", bound=Settings)
V = TypeVar("V", bound=Service)


def limit_blas_threads(n: int | None) -> None:
    """Limit numpy's BLAS pool (OpenBLAS) in this process to ``n`` threads (None: leave it as it is).

    ``HDT_BLAS_THREADS`` overrides ``n`` for any service (0: leave the pool as it is). Which services
    gain is measured, not assumed: the object estimator works on small arrays (a 6x6 ICP system, a
    2000 x 64 descriptor product), where a second BLAS thread only spins (on 84 occluded scenes its
    wall time stayed at 32 ms per object, its process CPU time went from 63 to 32 ms with one thread:
    the difference between ``bench/objects.py`` before and after 2026-12-24); the perception
    service's depth path got a far worse tail with one thread (its live depth run of
    ``bench/perception.py``, 600 frames, with ``HDT_BLAS_THREADS=1`` and without, two runs each: p99
    96-208 ms against 27-31 ms at the same CPU), so it keeps the default.
    """
    import os

    from threadpoolctl import threadpool_limits

    env = os.environ.get("HDT_BLAS_THREADS")
    if env is not None:
        try:
            n = int(env)
        except ValueError:
            raise ValueError(f"HDT_BLAS_THREADS={env!r}: not a whole number of threads (0: numpy's default)") from None
    if n:
        threadpool_limits(n, user_api="blas")


def serve(service: Callable[[S, Bus], V], settings: S, *, name: str, hub: bool = False,
          stop: threading.Event | None = None, on_ready: Callable[[V], None] | None = None,
          blas_threads: int | None = None) -> None:
    """Run ``service(settings, bus)`` on a bus of its own until ``stop`` is set (SIGINT / SIGTERM when None).

    Prints the effective settings first, declares ``hdt/<cell>/alive/<name>`` once the service is
    built, calls ``on_ready(service)`` (tests, the demo), and closes service then bus on the way out.
    ``blas_threads``: :func:`limit_blas_threads` for this process (None: numpy's default pool).
    """
    log = setup_logging(name)
    limit_blas_threads(blas_threads)
    log.info("effective config:\n%s", settings.describe())
    stop = stop_event(stop)
    with Bus(settings, service=name, hub=hub) as bus:
        svc = service(settings, bus)
        try:
            bus.declare_alive(name)
            log.info("%s up: cell %s", name, settings.cell)
            if on_ready is not None:
                on_ready(svc)
            svc.run(stop)
        finally:
            svc.close()
    logging.getLogger(f"hdt.{name}").info("%s stopped", name)
