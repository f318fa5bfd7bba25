"""The three HRC tasks of the co-evolution paper and the episode metrics.

Tasks are kinematic state machines over the gripper's tool centre point (TCP,
world metres) and its open/closed command; they own the task objects (button,
drawer handle, pick object, placing area), all mounted on the moving board
(:class:`Board`) except the placing area. Stages (the paper's staged reward):

* 0 ``approach``: bring the TCP within ``approach_tol_m`` of the target;
* 1 ``manipulate``: press the button past contact / grasp the handle / grasp the object;
* 2 ``execute``: press fully / pull the drawer open / carry the object to the placing area;
* 3 ``done``: success.

Cell layout (metres, robot base at the origin, bench top z = 0): the board runs
along y at x = ``BOARD_X``; the placing area and a static pillar (obstacle)
are on the robot's right; the worker stands at the bench's far edge, pelvis at x = 0.55.

Each task's state is one float64 array (:attr:`Task.state`) that one compiled function updates
(:func:`_task_step`), and so are the episode metrics (:attr:`EpisodeMetrics.values`,
:func:`_metrics_update`): the env's compiled step calls the same functions on the same arrays, so a
step of the env runs no Python per task or metric (``docs/benchmarks/sim.md``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
from numba import njit

BOARD_X = 0.33
"""Track line of the moving board, world x metres."""
BOARD_HALF_TRACK_M = 0.12
"""The board's centre moves within y in [-BOARD_HALF_TRACK_M, +BOARD_HALF_TRACK_M]."""
BOARD_TOP_Z = 0.02
"""Top surface of the board, metres above the bench."""
PLACE_XY = np.array([0.16, -0.30])
"""Centre of the placing area on the bench, world metres."""
PILLAR = (np.array([0.36, -0.27, 0.0]), np.array([0.36, -0.27, 0.20]), 0.03)
"""Static obstacle: a vertical capsule (bottom, top, radius), world metres."""
STAGES = ("approach", "manipulate", "execute", "done")


@dataclass
class Board:
    """The paper's moving target board: a linear track along y, random start, 5-10 cm/s, bouncing at the ends.

    Attributes:
        y: board centre on the track, metres; ``velocity`` m/s (signed).
    """

    speed_range: tuple[float, float] = (0.05, 0.10)
    y: float = 0.0
    velocity: float = 0.0

    def reset(self, rng: np.random.Generator) -> None:
        self.y = float(rng.uniform(-BOARD_HALF_TRACK_M, BOARD_HALF_TRACK_M))
        self.velocity = float(rng.uniform(*self.speed_range)) * (1.0 if rng.random() < 0.5 else -1.0)

    def step(self, dt: float) -> float:
        """Advance ``dt`` seconds; returns the y displacement (metres)."""
        y0 = self.y
        y = y0 + self.velocity * dt
        if abs(y) > BOARD_HALF_TRACK_M:
            y = np.sign(y) * 2 * BOARD_HALF_TRACK_M - y
            self.velocity = -self.velocity
        self.y = float(y)
        return self.y - y0

    @property
    def centre(self) -> np.ndarray:
        return np.array([BOARD_X, self.y, BOARD_TOP_Z])


@dataclass
class TaskStatus:
    """What a task reports after an update.

    Attributes:
        stage: index into :data:`STAGES`.
        target: P_t, the point the TCP must reach now, world metres.
        place: P_p, where the manipulated thing must end up, world metres.
        events: stages completed this step, first time in the episode (for the sparse bonuses):
            ``approach`` (entered stage 1), ``manipulate`` (entered 2), ``execute`` (success).
    """

    stage: int
    target: np.ndarray
    place: np.ndarray
    events: list[str] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.stage == 3


# A task's state, one float64 array (Task.state): the stage, whether each stage was completed before in the
# episode (the bonuses are paid once), then the task's own entries (_T_OWN on); and its kinds in compiled code.
_T_STAGE, _T_DONE, _T_OWN = 0, 1, 4
TASK_STATE_SIZE = 12
_BUTTON, _DRAWER, _PICK = 0, 1, 2
_EVENT_LISTS = tuple(tuple(STAGES[i] for i in range(3) if mask >> i & 1) for mask in range(8))


def _events_of(mask: int) -> list[str]:
    """The event names of a bit mask (bit i: stage i completed this step), in the order they happened."""
    return list(_EVENT_LISTS[mask]) if mask else []


class _Entry:
    """One :class:`EpisodeMetrics` field: an entry of its array (``values``), read as ``kind`` (bool, int or float).
    The task state's entries below read ``state`` instead."""

    __slots__ = ("i", "kind")

    def __init__(self, i: int, kind: type) -> None:
        self.i, self.kind = i, kind

    def __get__(self, obj, owner=None):
        return self if obj is None else self.kind(obj.values[self.i])

    def __set__(self, obj, value) -> None:
        obj.values[self.i] = value


class _Entry3:
    """A (3,) point of a task's :attr:`Task.state`, read as a view, assigned by value."""

    __slots__ = ("i",)

    def __init__(self, i: int) -> None:
        self.i = i

    def __get__(self, obj, owner=None):
        return self if obj is None else obj.state[self.i:self.i + 3]

    def __set__(self, obj, value) -> None:
        obj.state[self.i:self.i + 3] = value


class _StateFlag(_Entry):
    """A boolean entry of a task's :attr:`Task.state`."""

    def __get__(self, obj, owner=None):
        return self if obj is None else bool(obj.state[self.i])

    def __set__(self, obj, value) -> None:
        obj.state[self.i] = 1.0 if value else 0.0


class _StateValue(_Entry):
    """A float entry of a task's :attr:`Task.state`."""

    def __get__(self, obj, owner=None):
        return self if obj is None else float(obj.state[self.i])

    def __set__(self, obj, value) -> None:
        obj.state[self.i] = value


class Task(ABC):
    """Common interface: ``reset(rng, board)`` then ``update(tcp, closed, board_dy)`` per control step.

    The state lives in one array (:attr:`state`: the stage, the stages completed before, then the task's own
    entries). The three tasks here (:class:`_CompiledTask`) update it with compiled code, which the env's
    compiled step runs too (:attr:`kind` says which); a task of Python code subclasses this class, implements
    :meth:`update` and :meth:`_status` (``kind`` -1), and the env updates it before its compiled step.
    """

    name = "task"
    kind = -1
    approach_tol_m = 0.02

    def __init__(self, approach_tol_m: float = 0.02) -> None:
        self.approach_tol_m = approach_tol_m
        self.state = np.zeros(TASK_STATE_SIZE)

    @property
    def stage(self) -> int:
        return int(self.state[_T_STAGE])

    @stage.setter
    def stage(self, value: int) -> None:
        self.state[_T_STAGE] = value

    @property
    def reached(self) -> set[str]:
        """The stages completed so far in the episode (their bonuses paid)."""
        return {STAGES[i] for i in range(3) if self.state[_T_DONE + i]}

    @reached.setter
    def reached(self, names: set[str]) -> None:
        for i in range(3):
            self.state[_T_DONE + i] = STAGES[i] in names

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.stage, self.reached = 0, set()
        return self._status([])

    def _advance(self, stage: int, events: list[str]) -> None:
        """Enter ``stage``; the stage before it is complete (event named after the completed stage)."""
        self.stage = stage
        name = STAGES[stage - 1]
        if name not in self.reached:  # bonuses are paid once per episode
            self.reached |= {name}
            events.append(name)

    @abstractmethod
    def update(self, tcp: np.ndarray, closed: bool, board_dy: float) -> TaskStatus:
        """Advance one control step: TCP position (world metres), gripper closed, board shift (metres)."""

    @abstractmethod
    def _status(self, events: list[str]) -> TaskStatus:
        """The task's status now, with ``events`` completed this step."""


class _CompiledTask(Task):
    """A task whose state machine is a branch of :func:`_task_step` (``kind`` one of its kinds); its constants
    are :meth:`_params`, read at construction and at each reset."""

    kind = _PICK

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if cls.kind not in (_BUTTON, _DRAWER, _PICK) and cls.update is _CompiledTask.update:
            raise TypeError(f"{cls.__name__}: kind {cls.kind} has no compiled state machine; a task of Python "
                            "code implements update and _status")

    def __init__(self, approach_tol_m: float = 0.02) -> None:
        super().__init__(approach_tol_m)
        self.params = self._params()

    def _params(self) -> np.ndarray:
        return np.array([self.approach_tol_m])

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.params = self._params()
        status = super().reset(rng, board)
        if self.kind in (_BUTTON, _DRAWER, _PICK):  # (not a subclass that runs Python code instead)
            # one update of a scratch copy: the state machine compiles (~5 s on an empty numba cache) at
            # reset, before a service declares itself up, not on its loop's first tick
            _task_step(self.kind, self.state.copy(), self.params, status.target, False, 0.0, 0.0, np.empty(3),
                       np.empty(3))
        return status

    def update(self, tcp: np.ndarray, closed: bool, board_dy: float) -> TaskStatus:
        target, place = np.empty(3), np.empty(3)
        mask = _task_step(self.kind, self.state, self.params, np.asarray(tcp, dtype=np.float64), bool(closed),
                          float(board_dy), self._board_y(), target, place)
        return TaskStatus(self.stage, target, place, _events_of(mask))

    def _board_y(self) -> float:
        """The board's position along its track now (metres; where a dropped object lands)."""
        return 0.0

    def _status(self, events: list[str]) -> TaskStatus:
        target, place = np.empty(3), np.empty(3)
        _task_points(self.kind, self.state, self.params, target, place)
        return TaskStatus(self.stage, target, place, events)


class ButtonPress(_CompiledTask):
    """Press the sprung button on the board: approach its cap, push it down ``travel_m``.

    The cap depresses by how far the TCP is below the cap's rest height while the
    TCP is over the cap (within ``cap_radius_m``); it springs back otherwise.
    """

    name = "button_press"
    kind = _BUTTON
    travel_m = 0.012
    cap_radius_m = 0.02
    cap_height_m = 0.03  # rest height of the cap top above the board
    cap = _Entry3(_T_OWN)
    depression = _StateValue(_T_OWN + 3, float)

    def _params(self) -> np.ndarray:
        return np.array([self.approach_tol_m, self.travel_m, self.cap_radius_m])

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.cap = board.centre + [0.0, 0.0, self.cap_height_m]
        self.depression = 0.0
        return super().reset(rng, board)


class DrawerOpen(_CompiledTask):
    """Grasp the drawer handle (close the gripper at it) and pull it ``open_m`` towards the robot (-x).

    The drawer's cabinet rides on the board. A grasp slips if the TCP drifts more
    than ``slip_m`` from the handle (the board keeps moving); then the worker must
    approach again. The drawer keeps whatever opening it had.
    """

    name = "drawer_open"
    kind = _DRAWER
    open_m = 0.10
    slip_m = 0.03
    handle_offset = np.array([-0.09, 0.0, 0.06])  # from the board centre: front face, 6 cm up
    closed_handle = _Entry3(_T_OWN)
    opening = _StateValue(_T_OWN + 3, float)
    grasped = _StateFlag(_T_OWN + 4, bool)

    def _params(self) -> np.ndarray:
        return np.array([self.approach_tol_m, self.open_m, self.slip_m])

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.closed_handle = board.centre + self.handle_offset
        self.opening = 0.0
        self.grasped = False
        return super().reset(rng, board)

    @property
    def handle(self) -> np.ndarray:
        """Where the handle is now: the closed drawer's handle pulled ``opening`` along -x (world metres)."""
        h = self.closed_handle.copy()
        h[0] -= self.opening  # = closed_handle + [-opening, 0, 0]
        return h


class PickPlace(_CompiledTask):
    """Grasp the cube on the board and release it over the placing area.

    Grasp: close the gripper within ``approach_tol_m`` of the cube's centre; the
    cube then follows the TCP. Releasing within ``place_tol_m`` of the placing
    point succeeds; elsewhere the cube drops onto the surface below (board or bench).
    """

    name = "pick_place"
    kind = _PICK
    cube_half_m = 0.02
    place_tol_m = 0.03
    obj = _Entry3(_T_OWN)
    on_board = _StateFlag(_T_OWN + 3, bool)
    held = _StateFlag(_T_OWN + 4, bool)
    place = _Entry3(_T_OWN + 5)

    def _params(self) -> np.ndarray:
        return np.array([self.approach_tol_m, self.place_tol_m, self.cube_half_m])

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.obj = board.centre + [0.0, 0.0, self.cube_half_m]
        self.on_board = True
        self.held = False
        self.place = np.array([PLACE_XY[0], PLACE_XY[1], self.cube_half_m])
        self._board = board
        return super().reset(rng, board)

    def _board_y(self) -> float:
        return self._board.y


@njit(cache=True)
def _complete(s, stage, mask):  # pragma: no cover - compiled
    """:meth:`Task._advance` on a state array: enter ``stage``; the event bit of the stage before it, first
    time in the episode."""
    s[_T_STAGE] = stage
    if s[_T_DONE + stage - 1] == 0.0:
        s[_T_DONE + stage - 1] = 1.0
        mask |= 1 << (stage - 1)
    return mask


@njit(cache=True)
def _task_step(kind, s, p, tcp, closed, board_dy, board_y, target, place):  # pragma: no cover - compiled
    """One control step of a task's state ``s`` (see :class:`Task`) with its constants ``p``: the TCP (world
    metres) and gripper command the task sees, the board's shift and position along y (metres). Writes the
    status' target and place points; returns the bit mask of the stages completed this step (first time).
    The state machines of the class docstrings, in the operations' order of the Python methods they replaced
    (commit abf0ce9): env episodes over 21 task/worker cases agreed with those bit for bit."""
    mask = 0
    tol = p[0]
    o = _T_OWN
    if kind == _BUTTON:
        travel, radius = p[1], p[2]
        s[o + 1] += board_dy
        over = math.hypot(tcp[0] - s[o], tcp[1] - s[o + 1]) < radius
        depression = min(max(s[o + 2] - tcp[2], 0.0), travel) if over else 0.0
        s[o + 3] = depression
        if s[_T_STAGE] == 0 and _dist(tcp, s[o:o + 3]) < tol:
            mask = _complete(s, 1, mask)
        if s[_T_STAGE] == 1 and depression > 0.3 * travel:
            mask = _complete(s, 2, mask)
        if s[_T_STAGE] == 2 and depression >= 0.9 * travel:
            mask = _complete(s, 3, mask)
    elif kind == _DRAWER:
        open_m, slip = p[1], p[2]
        s[o + 1] += board_dy
        grasped = s[o + 4] != 0.0
        if grasped:  # the drawer slides along -x only: follow the TCP's x, clamp to the travel
            s[o + 3] = min(max(s[o] - tcp[0], 0.0), open_m)
        handle = s[o:o + 3].copy()
        handle[0] -= s[o + 3]
        if grasped and (not closed or _dist(tcp, handle) > slip):
            grasped = False
            s[o + 4] = 0.0
            s[_T_STAGE] = 0
        near = _dist(tcp, handle) < tol
        if s[_T_STAGE] == 0 and near:
            mask = _complete(s, 1, mask)
        if s[_T_STAGE] == 1 and near and closed:
            grasped = True
            s[o + 4] = 1.0
            mask = _complete(s, 2, mask)
        if s[_T_STAGE] == 1 and not near:
            s[_T_STAGE] = 0
        if grasped and s[o + 3] >= open_m - 1e-6:
            mask = _complete(s, 3, mask)
    elif kind == _PICK:
        place_tol, half = p[1], p[2]
        held = s[o + 4] != 0.0
        if s[o + 3] != 0.0 and not held:
            s[o + 1] += board_dy
        released = False
        if held:
            s[o:o + 3] = tcp
            if not closed:
                s[o + 4] = 0.0
                if _dist(s[o:o + 3], s[o + 5:o + 8]) < place_tol:
                    s[o:o + 3] = s[o + 5:o + 8]
                    mask = _complete(s, 3, mask)
                    released = True
                else:  # dropped: onto the board if over it, else onto the bench
                    on_board = abs(s[o] - BOARD_X) < 0.08 and abs(s[o + 1] - board_y) < 0.08
                    s[o + 3] = 1.0 if on_board else 0.0
                    s[o + 2] = (BOARD_TOP_Z if on_board else 0.0) + half
                    s[_T_STAGE] = 0
        if not released:
            near = _dist(tcp, s[o:o + 3]) < tol
            if s[_T_STAGE] == 0 and near:
                mask = _complete(s, 1, mask)
            if s[_T_STAGE] == 1 and near and closed:
                s[o + 4] = 1.0
                mask = _complete(s, 2, mask)
            if s[_T_STAGE] == 1 and not near:
                s[_T_STAGE] = 0
    _task_points(kind, s, p, target, place)
    return mask


@njit(cache=True)
def _task_points(kind, s, p, target, place):  # pragma: no cover - compiled
    """The status' target (P_t) and place (P_p) points of a task's state, into ``target`` and ``place``."""
    o = _T_OWN
    for i in range(3):
        target[i] = s[o + i]
    if kind == _BUTTON:  # the cap, and the cap pressed down its travel
        for i in range(3):
            place[i] = s[o + i]
        place[2] -= p[1]
    elif kind == _DRAWER:  # the handle now, and where it is with the drawer open
        target[0] -= s[o + 3]
        for i in range(3):
            place[i] = s[o + i]
        place[0] -= p[1]
    else:  # the cube, and the placing point
        for i in range(3):
            place[i] = s[o + 5 + i]


TASKS: dict[str, type[Task]] = {t.name: t for t in (ButtonPress, DrawerOpen, PickPlace)}


# --------------------------------------------------------------- metrics --

def dist(u: np.ndarray, v: np.ndarray) -> float:
    """Euclidean distance between two (3,) points, metres (math.sqrt: numpy's norm costs 5x on 3-vectors)."""
    if type(u) is np.ndarray and type(v) is np.ndarray and u.dtype == v.dtype == np.float64:
        return _dist(u, v)  # the same operations compiled (a step calls this a few times)
    d = u - v
    return math.sqrt(d @ d)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point ``p`` to segment a-b (metres)."""
    if type(p) is type(a) is type(b) is np.ndarray and p.dtype == a.dtype == b.dtype == np.float64:
        return _point_segment(p, a, b)
    ab = b - a
    t = min(max(float((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0), 1.0)
    return dist(p, a + t * ab)


# Compiled twins of the two functions above. np.dot goes to the same BLAS dot as numpy's ``@`` on
# vectors, so they return numpy's numbers bit for bit (tests/test_sim_tasks.py).
@njit(cache=True)
def _dist(u, v):  # pragma: no cover - compiled
    d = u - v
    return np.sqrt(np.dot(d, d))


@njit(cache=True)
def _point_segment(p, a, b):  # pragma: no cover - compiled
    ab = b - a
    t = min(max(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0), 1.0)
    return _dist(p, a + t * ab)


# Entries of an :class:`EpisodeMetrics` array: the public fields in ``info`` order, then the running sums.
(_M_SUCCESS, _M_COLLISION, _M_COLLISION_HUMAN, _M_COLLISION_OBSTACLE, _M_CONTACT_STOPPED, _M_OVERTIME, _M_STEPS,
 _M_COMPLETION_S, _M_DEVIATION, _M_MIN_SEPARATION, _M_MIN_RH, _M_MIN_RO, _M_DEV_SUM, _M_STAGE, _M_STAGE_START,
 ) = range(15)
METRICS_SIZE = _M_STAGE_START + 3
_METRICS_START = np.array([0, 0, 0, 0, 0, 0, 0, 0.0, 0.0, np.inf, np.inf, np.inf, 0.0, -1, 0.0, 0.0, 0.0])


class EpisodeMetrics:
    """Per-episode metrics (what ``info`` carries and evaluation aggregates).

    Attributes:
        success: the task reached ``done``.
        collision: a robot-human or robot-obstacle contact (true, noise-free gap <= 0) while the robot
            moves. A contact with a robot that stands still (the worker walked into a held robot)
            is counted in ``contact_while_stopped`` instead, as ISO/TS 15066's separation
            monitoring distinguishes them; it does not end the episode.
        collision_human, collision_obstacle: which kind of collision.
        contact_while_stopped: the worker touched the robot while it stood still.
        overtime: the episode hit the step limit without success or collision.
        steps: episode length in control steps.
        completion_time_s: steps x control period, seconds: the time to success once it succeeded,
            the time elapsed so far otherwise (use it where ``success``; no NaN, so infos compare equal).
        trajectory_deviation_m: mean distance of the TCP from the reference path
            (per stage, the straight line from the TCP where the stage began to the stage's target).
        min_separation_m: smallest true gap to the human or any obstacle, metres.
        min_d_rh, min_d_ro: smallest true robot-human / robot-obstacle gaps, metres.

    The fields live in one float64 array, :attr:`values` (the env's compiled step updates it in place with
    :func:`_metrics_update`, the function :meth:`update` calls).
    """

    __slots__ = ("values",)
    success = _Entry(_M_SUCCESS, bool)
    collision = _Entry(_M_COLLISION, bool)
    collision_human = _Entry(_M_COLLISION_HUMAN, bool)
    collision_obstacle = _Entry(_M_COLLISION_OBSTACLE, bool)
    contact_while_stopped = _Entry(_M_CONTACT_STOPPED, bool)
    overtime = _Entry(_M_OVERTIME, bool)
    steps = _Entry(_M_STEPS, int)
    completion_time_s = _Entry(_M_COMPLETION_S, float)
    trajectory_deviation_m = _Entry(_M_DEVIATION, float)
    min_separation_m = _Entry(_M_MIN_SEPARATION, float)
    min_d_rh = _Entry(_M_MIN_RH, float)
    min_d_ro = _Entry(_M_MIN_RO, float)
    _dev_sum = _Entry(_M_DEV_SUM, float)

    def __init__(self) -> None:
        self.values = _METRICS_START.copy()

    def update(self, tcp: np.ndarray, status: TaskStatus, d_rh: float, d_ro: float, dt: float,
               moving: bool = True) -> None:
        """Account for one control step (true distances in metres; ``moving``: the robot moved this step)."""
        _metrics_update(self.values, np.asarray(tcp, dtype=np.float64), np.asarray(status.target, dtype=np.float64),
                        int(status.stage), bool(status.success), float(d_rh), float(d_ro), float(dt), bool(moving))

    def as_info(self) -> dict[str, float | bool | int]:
        """The public fields, for ``info``."""
        return metrics_info(self.values.tolist())

    def __repr__(self) -> str:
        return f"EpisodeMetrics({', '.join(f'{k}={v!r}' for k, v in self.as_info().items())})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, EpisodeMetrics) and self.as_info() == other.as_info()

    __hash__ = None  # mutable, as the dataclass it replaces


def metrics_info(v: list[float]) -> dict[str, float | bool | int]:
    """The public fields of an :class:`EpisodeMetrics` array read out as a list (``values.tolist()``)."""
    return {"success": v[0] != 0.0, "collision": v[1] != 0.0, "collision_human": v[2] != 0.0,
            "collision_obstacle": v[3] != 0.0, "contact_while_stopped": v[4] != 0.0, "overtime": v[5] != 0.0,
            "steps": int(v[6]), "completion_time_s": v[7], "trajectory_deviation_m": v[8],
            "min_separation_m": v[9], "min_d_rh": v[10], "min_d_ro": v[11]}


@njit(cache=True)
def _metrics_update(m, tcp, target, stage, success, d_rh, d_ro, dt, moving):  # pragma: no cover - compiled
    """One control step of the metrics array ``m`` (see :class:`EpisodeMetrics`), in place.

    The operations of the dataclass it replaced, in its order (its numbers bit for bit): the per-stage
    reference path starts at the TCP where the stage began; a gap <= 0 is a collision while the robot
    moves, a contact while it stands still.
    """
    m[_M_STEPS] += 1.0
    start = m[_M_STAGE_START:_M_STAGE_START + 3]
    if stage != m[_M_STAGE]:
        m[_M_STAGE] = stage
        start[:] = tcp
    m[_M_DEV_SUM] += _point_segment(tcp, start, target)
    m[_M_DEVIATION] = m[_M_DEV_SUM] / m[_M_STEPS]
    m[_M_MIN_RH] = min(m[_M_MIN_RH], d_rh)
    m[_M_MIN_RO] = min(m[_M_MIN_RO], d_ro)
    m[_M_MIN_SEPARATION] = min(m[_M_MIN_RH], m[_M_MIN_RO])
    if moving:
        if d_rh <= 0.0:
            m[_M_COLLISION_HUMAN] = 1.0
        if d_ro <= 0.0:
            m[_M_COLLISION_OBSTACLE] = 1.0
    elif d_rh <= 0.0:
        m[_M_CONTACT_STOPPED] = 1.0
    m[_M_COLLISION] = 1.0 if m[_M_COLLISION_HUMAN] != 0.0 or m[_M_COLLISION_OBSTACLE] != 0.0 else 0.0
    if m[_M_SUCCESS] == 0.0:
        m[_M_COMPLETION_S] = m[_M_STEPS] * dt
    if success:
        m[_M_SUCCESS] = 1.0
