"""The live planner's task bookkeeping: assignments from ``hdt/<cell>/task/<id>`` -> progress events.

Pure (no Zenoh): :class:`TaskTracker` takes the API's :class:`~hdt_service.twin.schema.Task`
messages and the simulation twin's scenes and answers the
:class:`~hdt_service.twin.schema.TaskProgress` events the planner publishes on
``hdt/<cell>/task/<id>/progress``:

* ``accepted``: a task for the robot (assignee ``robot`` or ``shared``, status ``pending`` or
  ``active``) of the kind this planner runs, while it has no other;
* ``stage``: the scene's stage of the task changed;
* ``succeeded``: the scene reports the task ``done``;
* ``failed`` with a reason: another kind than the planner's task, busy with another task, the cell
  runs another task or has it done already, a collision with the worker, cancelled by the
  assigner, or not done within the time limit.

``paused`` holds the robot until the task is ``active`` (or ``pending``) again. One task at a time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hdt_service.sim.tasks import STAGES
from hdt_service.twin import schema as s

NS = 1_000_000_000
FOR_ROBOT = ("robot", "shared")


def task_kind(kind: str) -> str:
    """A task kind as the sim names it: ``pick-place`` and ``pick_place`` are one kind."""
    return kind.strip().lower().replace("-", "_")


@dataclass
class Event:
    """One progress event to publish (the service stamps ``t_ns`` and ``seq``)."""

    id: str
    kind: str
    event: str
    stage: str | None = None
    reason: str = ""

    def message(self, t_ns: int, seq: int, controller: str = "") -> s.TaskProgress:
        progress = 0.0 if self.stage is None else STAGES.index(self.stage) / (len(STAGES) - 1)
        return s.TaskProgress(t_ns=t_ns, seq=seq, id=self.id, kind=self.kind, event=self.event, stage=self.stage,
                              progress=progress, reason=self.reason[:256], controller=controller[:64])


@dataclass
class TaskTracker:
    """The task the planner works on and its progress (see the module docstring).

    Args:
        kind: the task this planner runs (``pick_place``, ``button_press``, ``drawer_open``).
        timeout_s: an accepted task not done within this many seconds fails.
    """

    kind: str
    timeout_s: float = 300.0
    active: s.Task | None = None
    paused: bool = False
    stage: str | None = None
    accepted_ns: int = 0
    finished: set[str] = field(default_factory=set)
    outcomes: dict[str, Event] = field(default_factory=dict)
    """The last event of each task this planner ended (succeeded / failed), told again when the assigner
    still offers the task as open: an API that restarted while the task ended missed it."""

    @property
    def working(self) -> bool:
        """A task is accepted and not paused: the controller drives the robot."""
        return self.active is not None and not self.paused

    def offer(self, task: s.Task, scene: s.SceneState | None, now_ns: int) -> list[Event]:
        """Take an assignment (or a status change of the active task); the events it causes."""
        cur = self.active
        if cur is not None and task.id == cur.id:
            return self._change(task)
        if task.assignee not in FOR_ROBOT or task.status not in ("pending", "active"):
            return []
        if task.id in self.finished:
            told = self.outcomes.get(task.id)
            return [told] if told is not None else []
        kind = task_kind(task.kind)
        if kind != self.kind:
            return [self._refuse(task, f"this planner runs {self.kind} (hdt serve planner --task), not {task.kind}")]
        if cur is not None:
            return [self._refuse(task, f"busy with task {cur.id}")]
        self.active, self.paused, self.accepted_ns, self.stage = task, False, now_ns, None
        return [Event(task.id, task.kind, "accepted", scene.stage if scene is not None else None),
                *self.update(scene, now_ns)]

    def _change(self, task: s.Task) -> list[Event]:
        if task.status == "cancelled":
            return [self._end("failed", "cancelled by the assigner")]
        if task.status in ("done", "failed") or task.assignee not in FOR_ROBOT:
            self.finished.add(task.id)
            self.active = None  # the assigner ended it: nothing to report
            return []
        self.paused = task.status == "paused"
        self.active = task
        return []

    def _refuse(self, task: s.Task, reason: str) -> Event:
        self.finished.add(task.id)
        ev = self.outcomes[task.id] = Event(task.id, task.kind, "failed", reason=reason)
        return ev

    def _end(self, event: str, reason: str = "") -> Event:
        task = self.active
        assert task is not None
        self.finished.add(task.id)
        self.active, self.paused = None, False
        ev = self.outcomes[task.id] = Event(task.id, task.kind, event, self.stage, reason)
        return ev

    def update(self, scene: s.SceneState | None, now_ns: int, collision: str = "") -> list[Event]:
        """Follow the scene's task: stage changes, done, collisions, the time limit."""
        task = self.active
        if task is None:
            return []
        if scene is not None and scene.task is not None and task_kind(scene.task) != self.kind:
            return [self._end("failed", f"the cell runs {scene.task}, not {self.kind}")]
        if scene is not None and scene.task is None:
            return [self._end("failed", "the cell has no task fixture (hdt serve simtwin --task)")]
        events: list[Event] = []
        if scene is not None and scene.stage != self.stage:
            first = self.stage is None
            self.stage = scene.stage
            if scene.stage == "done":
                return [self._end("failed", f"{self.kind} is already done in the cell (restart the simulation "
                                  "twin for another)") if first else self._end("succeeded")]
            if not first:
                events.append(Event(task.id, task.kind, "stage", self.stage))
        if collision:
            events.append(self._end("failed", f"collision with the worker ({collision})"))
        elif now_ns - self.accepted_ns > self.timeout_s * NS:
            events.append(self._end("failed", f"not done within {self.timeout_s:g} s"))
        return events
