"""What the API hears on the bus: the cell's latest state, who is alive, safety alerts, task progress.

One subscription to ``hdt/<cell>/**`` feeds a :class:`~hdt_service.twin.state.TwinState` (the same
store and snapshot as ``hdt serve twin``; task assignments and progress go to a second one with its
own bound, so a flood of tasks never crowds a worker's skeleton out of the API's view), counts
messages and their bus latency per stream for ``/metrics``, turns safety states into incidents
(:class:`IncidentTracker`) and alerts, and hands the planner's task progress (``hdt.task_progress/1``
on ``hdt/<cell>/task/<id>/progress``) to the task manager: without a planner, a task stays
``queued``. Handlers run on the subscription's worker thread; alert listeners must only hand the
alert over (the app posts it to the event loop).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import msgspec

from hdt_service.api.prometheus import Registry
from hdt_service.api.store import Store
from hdt_service.api.tasks import TaskManager
from hdt_service.config import Settings
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery
from hdt_service.twin.state import TwinState

log = logging.getLogger("hdt.api")
NS = 1_000_000_000
ALERT_ORDER = {"clear": 0, "warning": 1, "slow": 2, "stop": 3}


class IncidentTracker:
    """Safety states -> incidents in the store, and whether a state is an alert worth pushing.

    An incident opens with the first state above ``clear`` (or with a protective stop), keeps its
    worst level and closest robot-human distance, and closes with the next ``clear`` state without a
    stop. Only changes are written (opening, a worse level, closing), not every 50 Hz state.
    """

    def __init__(self, store: Store) -> None:
        self.store = store
        self.open_id: int | None = None
        self._worst = 0
        self._stop = False
        self._min_d: float | None = None
        self._last: tuple | None = None
        store.close_open_incidents(time.time_ns())

    def observe(self, msg: s.SafetyState) -> bool:
        """Record ``msg``; True when it changes the alert (level, stop and its causes, stale worker, collision):
        push it."""
        signature = (msg.alert, msg.protective_stop, msg.stop_causes, msg.human_stale, msg.collision)
        changed = signature != self._last
        self._last = signature
        active = msg.alert != "clear" or msg.protective_stop
        level = ALERT_ORDER[msg.alert]
        if active and msg.d_rh is not None:
            self._min_d = msg.d_rh if self._min_d is None else min(self._min_d, msg.d_rh)
        if active and self.open_id is None:
            self.open_id = self.store.open_incident(msg.t_ns, msg.alert, msg.protective_stop, msg.d_rh, msg.reason)
            self._worst, self._stop = level, msg.protective_stop
        elif active and self.open_id is not None and (level > self._worst or (msg.protective_stop and not self._stop)):
            self.store.update_incident(self.open_id, alert=msg.alert, protective_stop=msg.protective_stop,
                                       d_rh=self._min_d)  # fmt: skip
            self._worst, self._stop = max(level, self._worst), self._stop or msg.protective_stop
        elif not active and self.open_id is not None:
            self.store.update_incident(self.open_id, alert=msg.alert, protective_stop=False, d_rh=self._min_d,
                                       t_end_ns=msg.t_ns)  # fmt: skip
            self.open_id, self._min_d = None, None
        return changed


class LiveTwin:
    """The API's view of the bus (see the module docstring).

    Args:
        settings: bus settings (cell, staleness limits, history).
        bus: the API's open bus; the subscriptions are declared on it and close with it.
        tasks: applies progress events to tasks.
        registry: where the bus counters go.
    """

    def __init__(self, settings: Settings, bus: Bus, tasks: TaskManager, registry: Registry) -> None:
        self.settings = settings
        self.bus = bus
        self.tasks = tasks
        self.state = TwinState.from_settings(settings)
        self.task_state = TwinState.from_settings(settings)
        self.incidents = IncidentTracker(tasks.store)
        self.alert_listeners: list[Callable[[s.SafetyState, bytes], None]] = []
        self._messages = registry.counter("hdt_api_bus_messages_total", "valid bus messages received, by stream",
                                          ("stream",))  # fmt: skip
        self._latency = registry.histogram("hdt_api_bus_latency_seconds", "receive time minus the message's t_ns, "
                                           "by stream", ("stream",))  # fmt: skip
        registry.gauge("hdt_api_bus_dropped_total", "bus messages dropped by the API's subscription, by reason",
                       self._drops, ("reason",), kind="counter")  # fmt: skip
        self._snap_lock = threading.Lock()
        self._snap_seq = 0
        self.alive = bus.watch_alive()
        self.sub = bus.subscribe(bus.keys.everything, self._on_message, name="api")

    def _drops(self) -> dict[tuple[str, ...], float]:
        return {(k,): float(v) for k, v in self.sub.stats()["drops"].items()}

    def _on_message(self, d: Delivery) -> None:
        msg = d.message
        (self.task_state if isinstance(msg, s.Task | s.TaskProgress) else self.state).record(d.key, msg, d.t_recv_ns)
        stream = type(msg).short
        self._messages.inc(stream=stream)
        self._latency.observe(max(0.0, (d.t_recv_ns - msg.t_ns) / NS), stream=stream)
        if isinstance(msg, s.SafetyState):
            self._on_safety(msg)
        elif isinstance(msg, s.TaskProgress):
            self._on_progress(msg)

    def _on_safety(self, msg: s.SafetyState) -> None:
        if self.incidents.observe(msg):
            payload = s.encode(msg)
            for listener in list(self.alert_listeners):
                listener(msg, payload)

    def _on_progress(self, msg: s.TaskProgress) -> None:
        """One planner progress event: accepted, a stage, succeeded, failed (with its reason)."""
        detail = f"{msg.reason}" + (f" (controller {msg.controller})" if msg.controller else "")
        row = self.tasks.progress(msg.id, msg.event, stage=msg.stage or "", progress=msg.progress, reason=detail,
                                  t_ns=msg.t_ns)  # fmt: skip
        if row is None:
            log.debug("progress for task %s, which this API did not assign", msg.id)

    # reading ----------------------------------------------------------------
    def snapshot(self) -> s.TwinSnapshot:
        """The cell as the API holds it now (the message ``hdt/<cell>/twin`` answers)."""
        with self._snap_lock:
            seq, self._snap_seq = self._snap_seq, self._snap_seq + 1
        now = time.time_ns()
        snap = self.state.snapshot(now, cell=self.settings.cell, counters=self.sub.stats(),
                                   alive=self.alive.services(), seq=seq)  # fmt: skip
        tasks = self.task_state.entries(now)
        if not tasks:
            return snap
        return msgspec.structs.replace(snap, streams=dict(sorted({**snap.streams, **tasks}.items())))

    def latest(self, key: str) -> tuple[s.Message | None, float | None, bool]:
        """The key's latest message, its age (seconds) and whether it is stale (or never came)."""
        now = time.time_ns()
        return self.state.latest(key), self.state.age_s(key, now), self.state.is_stale(key, now)

    def services(self) -> list[str]:
        return self.alive.services()

    def connected(self) -> bool:
        """True while the API's session has a peer or a router."""
        info = self.bus.session.info
        return bool(info.peers_zid() or info.routers_zid())

    def close(self) -> None:
        """Undeclare the API's subscriptions (an injected bus stays open)."""
        self.sub.close()
        self.alive.close()
