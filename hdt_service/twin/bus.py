"""A thin typed layer on eclipse-zenoh 1.x: sessions from settings, publish/subscribe, queryable, liveliness.

Usage::

    from hdt_service.config import Settings
    from hdt_service.twin import schema as s
    from hdt_service.twin.bus import Bus

    with Bus(Settings(), service="simtwin") as bus:        # peer, connects to tcp/127.0.0.1:7447
        bus.declare_alive()                                 # token hdt/<cell>/alive/simtwin
        pub = bus.publisher(bus.keys.robot_state)           # declared once, reused
        pub.put(s.RobotState(...))
        sub = bus.subscribe(bus.keys.skeletons, on_skeleton, expected=s.Skeleton)
        #   on_skeleton(d: Delivery) runs on the subscription's worker thread:
        #   d.key, d.message (a validated Skeleton), d.t_recv_ns
        sub.stats()                                         # received, valid, per-reason drops
        snap = bus.snapshot()                               # TwinSnapshot from `hdt serve twin`
        state, sub = bus.mirror()                           # or keep a TwinState of the cell in-process
        state.fresh_skeletons(time.time_ns())               # [] means "human unknown": slow to a stop

Sessions: ``hub=True`` (the twin service, ``hdt demo``) listens on
``Settings.zenoh_listen`` or ``tcp/127.0.0.1:7447``; everyone else connects to
``Settings.zenoh_connect`` or ``tcp/127.0.0.1:7447`` (a peer keeps retrying in
the background if nothing listens yet; a client fails at once). Multicast
scouting is off unless ``HDT_ZENOH_MULTICAST_SCOUTING=true``; a peer without an
explicit listen endpoint listens on loopback only (``tcp/127.0.0.1:0``).

Subscribers: the Zenoh callback only copies the payload into a bounded
drop-oldest queue (never blocks Zenoh's threads); a worker thread decodes,
validates (schema, finiteness, joint count, key consistency) and calls the
handler. Every received sample is counted exactly once: ``received = valid +
sum(drops)``; drops are logged once per ``log_interval_s`` with their reasons.
That path is :class:`~hdt_service.twin.dispatch.SampleDispatcher` (no Zenoh), over the queue
and counters of :mod:`hdt_service.twin.queues`; this module adds the sessions and threads.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import zenoh

from hdt_service.config import DEFAULT_ENDPOINT, Settings
from hdt_service.twin import schema as s
from hdt_service.twin.dispatch import Delivery, Handler, SampleDispatcher
from hdt_service.twin.keys import Keys, check_message_key, parse_key
from hdt_service.twin.queues import DropCounters, DropOldestQueue
from hdt_service.twin.state import TwinState

__all__ = ["AliveWatcher", "Bus", "Delivery", "DropCounters", "DropOldestQueue", "Handler", "Publisher",
           "QueryServer", "Subscription", "zenoh_config"]  # fmt: skip

log = logging.getLogger("hdt.twin.bus")
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
RECONNECT = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
"""Zenoh's ``connect/retry``: how fast a session retries a connect endpoint it lost (or never reached)."""


# ---------------------------------------------------------------- sessions --
def zenoh_config(settings: Settings, *, hub: bool = False) -> zenoh.Config:
    """The Zenoh configuration of an hdt process (see the module docstring for the defaults)."""
    listen = list(settings.zenoh_listen)
    connect = list(settings.zenoh_connect)
    if settings.zenoh_mode == "peer":
        if not listen:
            listen = [DEFAULT_ENDPOINT] if hub else [LOOPBACK_ANY_PORT]
        if not connect and not hub:
            connect = [DEFAULT_ENDPOINT]
    elif not connect:
        connect = [DEFAULT_ENDPOINT]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.zenoh_mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(settings.zenoh_multicast_scouting)))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    # A lost router or hub is retried every 0.1 s growing to 0.5 s (Zenoh's default grows from 1 s to 4 s): a
    # restarted router has every service back within 2 s (tests/test_faults.py measures it).
    conf.insert_json5("connect/retry", json.dumps(RECONNECT))
    return conf


# ------------------------------------------------------------- subscribers --
class Subscription:
    """A Zenoh subscriber whose samples are validated and handled on one worker thread.

    Args:
        session: an open Zenoh session.
        key_expr: what to subscribe to (a key expression from :class:`~hdt_service.twin.keys.Keys`).
        handler: called with each valid :class:`Delivery`, in arrival order, on the worker thread.
        name: the subscription's name in log lines (default ``subscriber <key_expr>``).
        inline: validate and handle each sample on Zenoh's own thread, no worker thread and no queue: one
            thread hand-over less on the way to the handler (the live planner's skeletons, whose latency
            is a safety figure). Only for a handler that is short and never blocks for long: while it runs,
            this session's other samples wait.
        options: ``expected``, ``check_keys``, ``max_payload_bytes``, ``queue_size``, ``queue_bytes`` and
            ``log_interval_s``, documented with their defaults in :class:`~hdt_service.twin.dispatch.SampleDispatcher`.
    """

    def __init__(
        self, session: zenoh.Session, key_expr: str, handler: Handler, *, name: str | None = None,
        inline: bool = False, **options: Any
    ) -> None:
        self.key_expr = key_expr
        self.dispatcher = SampleDispatcher(handler, name=name or f"subscriber {key_expr}", **options)
        self.counters = self.dispatcher.counters
        self.inline = inline
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, name=f"hdt-sub {key_expr}", daemon=True)
        # Declared before the worker starts (samples wait in the queue), so a failed declaration leaks no thread.
        self._sub = session.declare_subscriber(key_expr, self._on_inline if inline else self._on_sample)
        self._worker.start()

    # Runs on a Zenoh thread: hand the sample over (count, copy, enqueue), nothing that waits.
    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return  # deletes carry no message; the twin keeps the last value until it goes stale
        self.dispatcher.receive(str(sample.key_expr), sample.payload, time.time_ns())

    # Runs on a Zenoh thread too, and does the worker's part there (``inline``); the worker only logs the counters.
    def _on_inline(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        self.dispatcher.receive_inline(str(sample.key_expr), sample.payload, time.time_ns())

    def _run(self) -> None:
        while not self._stop.is_set() or len(self.dispatcher.queue):
            self.dispatcher.drain(timeout=0.25)
        self.counters.maybe_log(force=True)

    def stats(self) -> dict[str, Any]:
        """Counters (see :meth:`DropCounters.stats`) plus ``queued``: samples not yet handled."""
        return self.dispatcher.stats()

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Wait until every sample received so far is handled or dropped (for tests and orderly shutdown)."""
        return self.dispatcher.wait_idle(timeout)

    def close(self) -> None:
        """Undeclare the subscriber, handle what is queued, stop the worker."""
        if self._stop.is_set():
            return
        with contextlib.suppress(zenoh.ZError):  # the session may already be closed
            self._sub.undeclare()
        self._stop.set()
        self.dispatcher.queue.wake()
        self._worker.join(timeout=5.0)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -------------------------------------------------------------- publishers --
Congestion = Literal["drop", "block"]
_CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}


class Publisher:
    """A Zenoh publisher of one key; :meth:`put` validates the message and its key before sending.

    ``congestion="drop"`` (Zenoh's default) drops samples when the link is
    saturated, right for latest-value streams; ``"block"`` waits instead.
    ``express=True`` sends at once without batching (lower latency, lower throughput).
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        *,
        validate: bool = True,
        congestion: Congestion = "drop",
        express: bool = False,
    ) -> None:
        self.key = key
        self.stream = parse_key(key)
        self.validate = validate
        self.sent = 0
        self._pub = session.declare_publisher(
            key, encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=_CONGESTION[congestion], express=express
        )

    def put(self, msg: s.Message) -> bytes:
        """Publish ``msg``; return the payload. Raises :class:`~hdt_service.twin.schema.MessageError` if invalid."""
        if self.validate:
            check_message_key(self.stream, msg)
            payload = s.encode_checked(msg)
        else:
            payload = s.encode(msg)
        self._pub.put(payload)
        self.sent += 1
        return payload

    def wait_matched(self, timeout: float = 5.0) -> bool:
        """Wait until at least one subscriber matches this key (True) or ``timeout`` seconds pass (False)."""
        deadline = time.monotonic() + timeout
        while not self._pub.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()


# --------------------------------------------------------------- liveliness --
class AliveWatcher:
    """The set of services whose liveliness tokens ``hdt/<cell>/alive/<service>`` are up."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        prefix = keys.alive_all[:-1]

        def on_change(sample: zenoh.Sample) -> None:  # Zenoh thread: a set update only
            name = str(sample.key_expr)[len(prefix) :]
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._alive.add(name)
                else:
                    self._alive.discard(name)

        self._sub = session.liveliness().declare_subscriber(keys.alive_all, on_change, history=True)

    def services(self) -> list[str]:
        with self._lock:
            return sorted(self._alive)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()


# --------------------------------------------------------------------- bus --
class Bus:
    """One Zenoh session of an hdt process, with the cell's keys and every declared entity.

    Args:
        settings: effective settings (cell, Zenoh mode and endpoints, payload limit).
        service: this process's name (its liveliness token and log name).
        hub: listen on the default endpoint instead of connecting to it (the twin service).
    """

    def __init__(self, settings: Settings | None = None, *, service: str = "client", hub: bool = False) -> None:
        self.settings = settings or Settings()
        self.service = service
        self.keys = Keys(self.settings.cell)
        self.session = zenoh.open(zenoh_config(self.settings, hub=hub))
        self._publishers: dict[str, Publisher] = {}
        self._closables: list[Any] = []
        self._lock = threading.Lock()
        self._closed = False

    # publish -------------------------------------------------------------
    def publisher(self, key: str, **kwargs: Any) -> Publisher:
        """The publisher of ``key``, declared on first use and reused (options apply on first use)."""
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = Publisher(self.session, key, **kwargs)
            return pub

    def publish(self, msg: s.Message) -> bytes:
        """Publish ``msg`` on its own key (:meth:`Keys.for_message`); return the payload."""
        return self.publisher(self.keys.for_message(msg)).put(msg)

    # subscribe -----------------------------------------------------------
    def subscribe(self, key_expr: str, handler: Handler, **kwargs: Any) -> Subscription:
        """A :class:`Subscription` on ``key_expr`` (closed with the bus); kwargs as in :class:`Subscription`."""
        kwargs.setdefault("max_payload_bytes", self.settings.max_payload_bytes)
        sub = Subscription(self.session, key_expr, handler, **kwargs)
        self._closables.append(sub)
        return sub

    def mirror(self, key_expr: str | None = None, **kwargs: Any) -> tuple[TwinState, Subscription]:
        """A :class:`~hdt_service.twin.state.TwinState` kept current by a subscription to ``key_expr``.

        Default ``hdt/<cell>/**``, staleness limits and history length from the settings; for a
        planner or simulator that needs the latest skeletons and their staleness in its own process.
        """
        state = TwinState.from_settings(self.settings)
        sub = self.subscribe(key_expr or self.keys.everything, lambda d: state.record(d.key, d.message, d.t_recv_ns),
                             **kwargs)  # fmt: skip
        return state, sub

    # query ---------------------------------------------------------------
    def serve_queryable(self, key: str, answer: Callable[[str], bytes], queue_size: int = 64) -> QueryServer:
        """Answer queries on ``key`` with ``answer(parameters) -> payload`` (see :class:`QueryServer`)."""
        server = QueryServer(self.session, key, answer, queue_size)
        self._closables.append(server)
        return server

    def query(self, key: str, timeout: float = 2.0) -> list[bytes]:
        """Payloads of every reply to a query on ``key`` (errors raise :class:`RuntimeError`)."""
        out = []
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is None:
                raise RuntimeError(f"query {key} failed: {reply.err.payload.to_string()}")
            out.append(reply.ok.payload.to_bytes())
        return out

    def snapshot(self, timeout: float = 2.0) -> s.TwinSnapshot:
        """The twin's snapshot (``hdt/<cell>/twin``); raises :class:`LookupError` if no twin answers."""
        replies = self.query(self.keys.twin, timeout)
        if not replies:
            raise LookupError(f"no reply from {self.keys.twin} within {timeout} s (is `hdt serve twin` running?)")
        return s.decode(replies[0], s.TwinSnapshot)

    # liveliness ----------------------------------------------------------
    def declare_alive(self, service: str | None = None) -> zenoh.LivelinessToken:
        """Declare ``hdt/<cell>/alive/<service>`` for as long as this bus is open."""
        token = self.session.liveliness().declare_token(self.keys.alive(service or self.service))
        self._closables.append(_Closer(token.undeclare))
        return token

    def alive_services(self, timeout: float = 1.0) -> list[str]:
        """Services whose liveliness tokens are up now (a liveliness query)."""
        prefix = self.keys.alive_all[:-1]
        names = {
            str(r.ok.key_expr)[len(prefix) :]
            for r in self.session.liveliness().get(self.keys.alive_all, timeout=timeout)
            if r.ok
        }
        return sorted(names)

    def watch_alive(self) -> AliveWatcher:
        """An :class:`AliveWatcher` kept current by a liveliness subscriber."""
        w = AliveWatcher(self.session, self.keys)
        self._closables.append(w)
        return w

    def wait_connected(self, timeout: float = 5.0) -> bool:
        """Wait until this session has a peer or router (True), or ``timeout`` seconds pass (False)."""
        deadline = time.monotonic() + timeout
        info = self.session.info
        while not (info.peers_zid() or info.routers_zid()):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    # lifetime ------------------------------------------------------------
    def close(self) -> None:
        """Undeclare everything (subscriptions handle what they hold), then close the session."""
        if self._closed:
            return
        self._closed = True
        for c in reversed(self._closables):
            try:
                c.close()
            except Exception:
                log.debug("closing %r failed", c, exc_info=True)
        for p in self._publishers.values():
            p.close()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class BadQueryError(ValueError):
    """Raised by a queryable's ``answer`` for a bad request (a parameter it does not accept); the message says which."""


class QueryServer:
    """A queryable whose Zenoh callback only enqueues; a worker thread answers and finalises each query.

    ``answer(parameters) -> payload`` builds the reply; if it raises, the querier gets an error reply.
    A :class:`BadQueryError` is the querier's mistake: counted in ``refused`` and logged as one warning line
    at most every 5 s, without a traceback; any other exception is a bug, logged with its traceback.
    """

    def __init__(self, session: zenoh.Session, key: str, answer: Callable[[str], bytes], queue_size: int = 64) -> None:
        self.key = key
        self.answer = answer
        self.answered = 0
        self.refused = 0
        self._refused_logged = -float("inf")
        self._queue: DropOldestQueue[zenoh.Query] = DropOldestQueue(queue_size)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"hdt-queryable {key}", daemon=True)
        self._qbl = session.declare_queryable(key, self._queue.put)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            for query in self._queue.get_batch(timeout=0.25):
                try:
                    query.reply(self.key, self.answer(str(query.parameters)), encoding=zenoh.Encoding.APPLICATION_JSON)
                    self.answered += 1
                except BadQueryError as e:  # a bad request: the querier hears why
                    self._refuse(e)
                    query.reply_err(f"refused: {e}".encode())
                except Exception as e:  # report to the querier, keep serving
                    log.exception("query on %s failed", self.key)
                    query.reply_err(f"{type(e).__name__}: {e}".encode())
                finally:
                    query.drop()

    def _refuse(self, e: BadQueryError) -> None:
        self.refused += 1
        if time.monotonic() - self._refused_logged >= 5.0:
            self._refused_logged = time.monotonic()
            log.warning("refused %d queries on %s so far; last: %s", self.refused, self.key, e)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._qbl.undeclare()
        self._stop.set()
        self._queue.wake()
        self._thread.join(timeout=2.0)


class _Closer:
    def __init__(self, fn: Callable[[], object]) -> None:
        self.close = fn
