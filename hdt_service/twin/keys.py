"""The Zenoh key space of the twin, built in one place (no key literals anywhere else).

::

    hdt/<cell>/human/<track>/skeleton      Skeleton          (3D world skeleton + per-joint confidence)
    hdt/<cell>/human/<track>/keypoints2d   Keypoints2D
    hdt/<cell>/object/<id>/pose            ObjectPose
    hdt/<cell>/robot/state                 RobotState
    hdt/<cell>/robot/command               RobotCommand
    hdt/<cell>/plan                        Plan
    hdt/<cell>/safety                      SafetyState
    hdt/<cell>/task/<id>                   Task
    hdt/<cell>/task/<id>/progress          TaskProgress      (the planner's accepted / stage / succeeded / failed)
    hdt/<cell>/scene                       SceneState        (task targets, stage, obstacles)
    hdt/<cell>/twin                        queryable: TwinSnapshot
    hdt/<cell>/sim/<what>                  queryables of the simulation twin (render, status)
    hdt/<cell>/alive/<service>             liveliness token per running service

One publisher per key (``docs/conventions.md`` has the table): perception owns ``human/*``
(``hdt replay`` stands in for it with recorded motion); the object estimator ``object/*``; the
simulation twin (or a robot driver) ``robot/state`` and ``scene`` (the task's targets, stage and
obstacles, so a planner on the bus builds the env's state); the planner ``robot/command``,
``plan``, ``safety`` and task progress; the API the assignment ``task/<id>``. The twin service
only mirrors and answers snapshots.

Usage::

    from hdt_service.twin.keys import Keys, parse_key

    k = Keys("cell0")
    k.skeleton("0")              # 'hdt/cell0/human/0/skeleton'
    k.everything                 # 'hdt/cell0/**'
    k.for_message(msg)           # the key a message is published on
    parse_key("hdt/cell0/object/cup/pose")  # StreamKey(cell='cell0', stream='object_pose', ident='cup')
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hdt_service.twin import schema as s

ROOT = "hdt"
ALL = f"{ROOT}/**"
"""Every key of every cell (what the recorder client subscribes to)."""

_CHUNK = re.compile(r"[A-Za-z0-9_.-]{1,64}")


class KeySpaceError(ValueError):
    """A key or key chunk outside the hdt key space (the message names it)."""


def check_chunk(value: str, what: str) -> str:
    """Return ``value`` if it is one key chunk (letters, digits, ``_ . -``), else raise :class:`KeySpaceError`."""
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise KeySpaceError(f"{what} must be one key chunk of 1-64 letters, digits, '_', '.', '-'; got {value!r}")
    return value


STREAM_TYPES: dict[str, type[s.Message]] = {
    "skeleton": s.Skeleton,
    "keypoints2d": s.Keypoints2D,
    "object_pose": s.ObjectPose,
    "robot_state": s.RobotState,
    "robot_command": s.RobotCommand,
    "plan": s.Plan,
    "safety": s.SafetyState,
    "task": s.Task,
    "scene": s.SceneState,
    "task_progress": s.TaskProgress,
}
"""Stream name -> the only message type its keys carry."""


@dataclass(frozen=True)
class StreamKey:
    """A parsed stream key: ``stream`` is a key of :data:`STREAM_TYPES`; ``ident`` the track / object / task id."""

    cell: str
    stream: str
    ident: str | None = None

    @property
    def message_type(self) -> type[s.Message]:
        return STREAM_TYPES[self.stream]


@dataclass(frozen=True)
class Keys:
    """Key expressions of one cell."""

    cell: str

    def __post_init__(self) -> None:
        check_chunk(self.cell, "cell")

    @property
    def root(self) -> str:
        return f"{ROOT}/{self.cell}"

    @property
    def everything(self) -> str:
        """``hdt/<cell>/**``: every stream of the cell (what the twin service subscribes to)."""
        return f"{self.root}/**"

    def skeleton(self, track: str) -> str:
        return f"{self.root}/human/{check_chunk(track, 'track')}/skeleton"

    def keypoints2d(self, track: str) -> str:
        return f"{self.root}/human/{check_chunk(track, 'track')}/keypoints2d"

    @property
    def skeletons(self) -> str:
        """Every track's skeleton."""
        return f"{self.root}/human/*/skeleton"

    @property
    def all_keypoints2d(self) -> str:
        """Every track's 2D keypoints (what the perception service lifts)."""
        return f"{self.root}/human/*/keypoints2d"

    @property
    def humans(self) -> str:
        return f"{self.root}/human/**"

    def object_pose(self, ident: str) -> str:
        return f"{self.root}/object/{check_chunk(ident, 'object id')}/pose"

    @property
    def objects(self) -> str:
        return f"{self.root}/object/*/pose"

    @property
    def robot_state(self) -> str:
        return f"{self.root}/robot/state"

    @property
    def robot_command(self) -> str:
        return f"{self.root}/robot/command"

    @property
    def plan(self) -> str:
        return f"{self.root}/plan"

    @property
    def safety(self) -> str:
        return f"{self.root}/safety"

    def task(self, ident: str) -> str:
        return f"{self.root}/task/{check_chunk(ident, 'task id')}"

    @property
    def tasks(self) -> str:
        return f"{self.root}/task/*"

    def task_progress(self, ident: str) -> str:
        """The planner's progress events on task ``ident``."""
        return f"{self.task(ident)}/progress"

    @property
    def task_progresses(self) -> str:
        """Every task's progress."""
        return f"{self.root}/task/*/progress"

    @property
    def scene(self) -> str:
        """The task scene: targets, stage and obstacles (the simulation twin publishes it)."""
        return f"{self.root}/scene"

    @property
    def twin(self) -> str:
        """The snapshot queryable."""
        return f"{self.root}/twin"

    def sim(self, what: str) -> str:
        """A queryable of the simulation twin, e.g. ``sim("render")`` = ``hdt/<cell>/sim/render``."""
        return f"{self.root}/sim/{check_chunk(what, 'sim queryable')}"

    @property
    def sim_render(self) -> str:
        return self.sim("render")

    @property
    def sim_status(self) -> str:
        return self.sim("status")

    def alive(self, service: str) -> str:
        """Liveliness token of one service."""
        return f"{self.root}/alive/{check_chunk(service, 'service')}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/*"

    def for_message(self, msg: s.Message) -> str:
        """The key a message is published on (its type and its track / object / task id)."""
        if isinstance(msg, s.Skeleton):
            return self.skeleton(msg.track)
        if isinstance(msg, s.Keypoints2D):
            return self.keypoints2d(msg.track)
        if isinstance(msg, s.ObjectPose):
            return self.object_pose(msg.id)
        if isinstance(msg, s.Task):
            return self.task(msg.id)
        if isinstance(msg, s.TaskProgress):
            return self.task_progress(msg.id)
        fixed = {
            s.RobotState: self.robot_state,
            s.RobotCommand: self.robot_command,
            s.Plan: self.plan,
            s.SafetyState: self.safety,
            s.SceneState: self.scene,
        }
        if type(msg) not in fixed:
            raise KeySpaceError(f"{type(msg).__name__} is not published on a stream key")
        return fixed[type(msg)]


def parse_key(key: str) -> StreamKey:
    """Parse a concrete stream key; raise :class:`KeySpaceError` for anything outside the key space."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT or not _CHUNK.fullmatch(parts[1]):
        raise KeySpaceError(f"not an hdt stream key: {key!r}")
    cell, rest = parts[1], parts[2:]
    match rest:
        case ["human", track, ("skeleton" | "keypoints2d") as stream] if _CHUNK.fullmatch(track):
            return StreamKey(cell, stream, track)
        case ["object", ident, "pose"] if _CHUNK.fullmatch(ident):
            return StreamKey(cell, "object_pose", ident)
        case ["robot", ("state" | "command") as what]:
            return StreamKey(cell, f"robot_{what}")
        case ["plan"] | ["safety"] | ["scene"]:
            return StreamKey(cell, rest[0])
        case ["task", ident] if _CHUNK.fullmatch(ident):
            return StreamKey(cell, "task", ident)
        case ["task", ident, "progress"] if _CHUNK.fullmatch(ident):
            return StreamKey(cell, "task_progress", ident)
    raise KeySpaceError(f"not an hdt stream key: {key!r}")


def message_ident(msg: s.Message) -> str | None:
    """The id a message carries that must match its key (track, object or task id), if any."""
    if isinstance(msg, s.Skeleton | s.Keypoints2D):
        return msg.track
    if isinstance(msg, s.ObjectPose | s.Task | s.TaskProgress):
        return msg.id
    return None


def check_message_key(key: StreamKey, msg: s.Message) -> None:
    """Raise :class:`~hdt_service.twin.schema.MessageError` if ``msg`` does not belong on ``key``."""
    if type(msg) is not key.message_type:
        raise s.MessageError(
            "wrong_schema",
            f"{s.msg_schema(msg)} on a {key.stream} key (expects {key.message_type.__struct_config__.tag})",
        )
    ident = message_ident(msg)
    if ident != key.ident:
        raise s.MessageError("key_mismatch", f"message id {ident!r} on the key of {key.ident!r}")
