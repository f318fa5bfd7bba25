"""Task assignment: the store's rows, their state machine, and the ``hdt/<cell>/task/<id>`` messages.

The API is the one publisher of ``hdt/<cell>/task/<id>`` (``hdt.task/1``). Every change of a task
(assigned, accepted, a stage, succeeded, failed, cancelled) is written to the store first, then
published with the bus status of :data:`~hdt_service.api.models.TO_BUS`; tasks that are not finished
are published again every ``task_republish_s`` seconds (the running ones and the head of the queue), so
a planner that starts later hears them.

Progress comes from the planner on ``hdt/<cell>/task/<id>/progress``. :func:`next_state` is the
state machine: ``accepted`` and ``stage`` move a task to ``running``; ``succeeded``, ``failed`` and
``cancelled`` end it; a finished task stays finished (later events are logged, state unchanged).
Until a planner runs, a task stays ``queued``.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time

from hdt_service.api import models as m
from hdt_service.api.store import Store, TaskRow
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus

log = logging.getLogger("hdt.api")
NS = 1_000_000_000

PROGRESS_STATES: dict[str, str] = {"accepted": "running", "stage": "running", "running": "running",
                                   "succeeded": "succeeded", "failed": "failed", "cancelled": "cancelled"}  # fmt: skip
"""Planner progress event -> the API state it moves a task to."""
REPUBLISH_QUEUED = 32
"""Queued tasks published again each ``task_republish_s``: the next in line (priority, then age)."""


class TaskConflictError(Exception):
    """The task cannot make this change (e.g. cancelling a finished task); the message says why."""


def next_state(current: str, event: str) -> str:
    """The state after a progress ``event``; a finished task keeps its state, an unknown event changes nothing."""
    if current in m.TERMINAL:
        return current
    return PROGRESS_STATES.get(event, current)


def view(row: TaskRow, now_ns: int | None = None) -> m.TaskView:
    """The API's view of a stored task (``duration_s`` from its start to its end, or to now)."""
    end = row.finished_ns if row.finished_ns is not None else (now_ns or time.time_ns())
    duration = None if row.started_ns is None else max(0.0, (end - row.started_ns) / NS)
    return m.TaskView(id=row.id, kind=row.kind, target=row.target, priority=row.priority, assignee=row.assignee,
                      state=row.state, bus_status=m.TO_BUS[row.state], progress=row.progress, stage=row.stage,
                      reason=row.reason, created_ns=row.created_ns, updated_ns=row.updated_ns,
                      started_ns=row.started_ns, finished_ns=row.finished_ns, duration_s=duration)  # fmt: skip


def bus_message(row: TaskRow, seq: int) -> s.Task:
    """The ``hdt.task/1`` message of a task (target: its position; object, place and priority in the description)."""
    t = row.target
    words = [f"priority {row.priority}"]
    if t.get("object"):
        words.append(f"object {t['object']}")
    if t.get("place"):
        words.append("place ({:.3f}, {:.3f}, {:.3f})".format(*t["place"]))
    if row.reason:
        words.append(row.reason)
    position = t.get("position")
    return s.Task(t_ns=time.time_ns(), seq=seq, id=row.id, kind=row.kind, status=m.TO_BUS[row.state],
                  assignee=row.assignee, progress=row.progress, target=None if position is None else tuple(position),
                  description="; ".join(words)[:4096])  # fmt: skip


class TaskManager:
    """Creates, cancels and advances tasks in the store and publishes each change on the bus.

    Args:
        store: the durable store (written before anything is published).
        bus: the API's bus (None: store only, for tests of the store side).
    """

    def __init__(self, store: Store, bus: Bus | None) -> None:
        self.store = store
        self.bus = bus
        self._seq = 0
        self._lock = threading.Lock()
        self.published = 0

    def create(self, req: m.TaskCreate) -> TaskRow:
        now = time.time_ns()
        row = TaskRow(id=f"t{secrets.token_hex(6)}", kind=req.kind, target=req.target.model_dump(exclude_none=True),
                      priority=req.priority, assignee=req.assignee, state="queued", created_ns=now, updated_ns=now,
                      started_ns=None, finished_ns=None, reason="", progress=0.0, stage="")  # fmt: skip
        self.store.create_task(row, detail=req.description)
        self.publish(row)
        return row

    def cancel(self, task_id: str, reason: str = "") -> TaskRow | None:
        """Cancel a task not yet finished; None if there is no such task, :class:`TaskConflictError` if finished."""
        row = self.store.task(task_id)
        if row is None:
            return None
        if row.state in m.TERMINAL:
            raise TaskConflictError(f"task {task_id} is already {row.state}")
        now = time.time_ns()
        out = self.store.update_task(task_id, event="cancelled", detail=reason, t_ns=now, state="cancelled",
                                     finished_ns=now, reason=reason or "cancelled through the API")  # fmt: skip
        if out is not None:
            self.publish(out)
        return out

    def progress(self, task_id: str, event: str, *, stage: str = "", progress: float | None = None,
                 reason: str = "", t_ns: int | None = None) -> TaskRow | None:  # fmt: skip
        """Apply one planner progress event; None for a task this API does not know."""
        row = self.store.task(task_id)
        if row is None:
            return None
        now = time.time_ns() if t_ns is None else t_ns
        state = next_state(row.state, event)
        changes: dict[str, object] = {}
        if state != row.state:
            changes["state"] = state
            if state == "running" and row.started_ns is None:
                changes["started_ns"] = now
            if state in m.TERMINAL:
                changes["finished_ns"] = now
                changes["started_ns"] = row.started_ns if row.started_ns is not None else now
                if state == "succeeded":
                    changes["progress"] = 1.0
        if stage and row.state not in m.TERMINAL:
            changes["stage"] = stage
        if progress is not None and row.state not in m.TERMINAL and "progress" not in changes:
            changes["progress"] = progress
        if reason and state in ("failed", "cancelled") and row.state not in m.TERMINAL:
            changes["reason"] = reason
        detail = "; ".join(x for x in (stage, reason) if x)
        if row.state in m.TERMINAL:
            detail = f"ignored: the task is already {row.state}" + (f" ({detail})" if detail else "")
        out = self.store.update_task(task_id, event=event, detail=detail, t_ns=now, **changes)
        if out is not None and changes:
            self.publish(out)
        return out

    def publish(self, row: TaskRow) -> None:
        """Publish the task's message (a bus failure is logged: the store already holds the change)."""
        if self.bus is None:
            return
        with self._lock:
            seq, self._seq = self._seq, self._seq + 1
        try:
            self.bus.publish(bus_message(row, seq))
            self.published += 1
        except Exception:
            log.exception("publishing task %s failed", row.id)

    def republish_open(self) -> int:
        """Publish the running tasks and the next :data:`REPUBLISH_QUEUED` queued ones again; return how many.

        Only the head of the queue: a planner takes one task at a time, and a long queue must not turn
        every republishing tick into a burst of messages.
        """
        rows = self.store.tasks(states=("running",), limit=REPUBLISH_QUEUED)
        rows += self.store.tasks(states=("queued",), limit=REPUBLISH_QUEUED, order="priority")
        for row in rows:
            self.publish(row)
        return len(rows)

    def current(self) -> TaskRow | None:
        """The running task (the oldest), else the queued task of highest priority (then the oldest)."""
        running = self.store.tasks(states=("running",), limit=1, order="oldest")
        if running:
            return running[0]
        queued = self.store.tasks(states=("queued",), limit=1, order="priority")
        return queued[0] if queued else None
