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


class Task(ABC):
    """Common interface: ``reset(rng, board)`` then ``update(tcp, closed, board_dy)`` per control step."""

    name = "task"
    approach_tol_m = 0.02

    def __init__(self, approach_tol_m: float = 0.02) -> None:
        self.approach_tol_m = approach_tol_m
        self.stage = 0
        self.reached: set[str] = set()

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.stage, self.reached = 0, set()
        return self._status([])

    def _advance(self, stage: int, events: list[str]) -> None:
        """Enter ``stage``; the stage before it is complete (event named after the completed stage)."""
        self.stage = stage
        name = STAGES[stage - 1]
        if name not in self.reached:  # bonuses are paid once per episode
            self.reached.add(name)
            events.append(name)

    @abstractmethod
    def update(self, tcp: np.ndarray, closed: bool, board_dy: float) -> TaskStatus:
        """Advance one control step: TCP position (world metres), gripper closed, board shift (metres)."""

    @abstractmethod
    def _status(self, events: list[str]) -> TaskStatus:
        """The task's status now, with ``events`` completed this step."""


class ButtonPress(Task):
    """Press the sprung button on the board: approach its cap, push it down ``travel_m``.

    The cap depresses by how far the TCP is below the cap's rest height while the
    TCP is over the cap (within ``cap_radius_m``); it springs back otherwise.
    """

    name = "button_press"
    travel_m = 0.012
    cap_radius_m = 0.02
    cap_height_m = 0.03  # rest height of the cap top above the board

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.cap = board.centre + [0.0, 0.0, self.cap_height_m]
        self.depression = 0.0
        return super().reset(rng, board)

    def update(self, tcp: np.ndarray, closed: bool, board_dy: float) -> TaskStatus:
        events: list[str] = []
        cap = self.cap
        cap[1] += board_dy
        (cx, cy, cz), (tx, ty, tz) = cap.tolist(), tcp.tolist()  # Python floats: numpy scalars cost 10x here
        over = math.hypot(tx - cx, ty - cy) < self.cap_radius_m
        self.depression = min(max(cz - tz, 0.0), self.travel_m) if over else 0.0
        if self.stage == 0 and dist(tcp, cap) < self.approach_tol_m:
            self._advance(1, events)
        if self.stage == 1 and self.depression > 0.3 * self.travel_m:
            self._advance(2, events)
        if self.stage == 2 and self.depression >= 0.9 * self.travel_m:
            self._advance(3, events)
        return self._status(events)

    def _status(self, events: list[str]) -> TaskStatus:
        pressed = self.cap.copy()
        pressed[2] -= self.travel_m  # = cap - [0, 0, travel_m]
        return TaskStatus(self.stage, self.cap.copy(), pressed, events)


class DrawerOpen(Task):
    """Grasp the drawer handle (close the gripper at it) and pull it ``open_m`` towards the robot (-x).

    The drawer's cabinet rides on the board. A grasp slips if the TCP drifts more
    than ``slip_m`` from the handle (the board keeps moving); then the worker must
    approach again. The drawer keeps whatever opening it had.
    """

    name = "drawer_open"
    open_m = 0.10
    slip_m = 0.03
    handle_offset = np.array([-0.09, 0.0, 0.06])  # from the board centre: front face, 6 cm up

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

    def update(self, tcp: np.ndarray, closed: bool, board_dy: float) -> TaskStatus:
        events: list[str] = []
        self.closed_handle[1] += board_dy
        if self.grasped:
            # the drawer slides along -x only: follow the TCP's x, clamp to the travel
            self.opening = min(max(float(self.closed_handle[0] - tcp[0]), 0.0), self.open_m)
        handle = self.handle  # the opening changes no more in this update
        if self.grasped and (not closed or dist(tcp, handle) > self.slip_m):
            self.grasped = False
            self.stage = 0
        near = dist(tcp, handle) < self.approach_tol_m
        if self.stage == 0 and near:
            self._advance(1, events)
        if self.stage == 1 and near and closed:
            self.grasped = True
            self._advance(2, events)
        if self.stage == 1 and not near:
            self.stage = 0
        if self.grasped and self.opening >= self.open_m - 1e-6:
            self._advance(3, events)
        return self._status(events, handle)

    def _status(self, events: list[str], handle: np.ndarray | None = None) -> TaskStatus:
        opened = self.closed_handle.copy()
        opened[0] -= self.open_m  # = closed_handle + [-open_m, 0, 0]
        return TaskStatus(self.stage, self.handle if handle is None else handle, opened, events)


class PickPlace(Task):
    """Grasp the cube on the board and release it over the placing area.

    Grasp: close the gripper within ``approach_tol_m`` of the cube's centre; the
    cube then follows the TCP. Releasing within ``place_tol_m`` of the placing
    point succeeds; elsewhere the cube drops onto the surface below (board or bench).
    """

    name = "pick_place"
    cube_half_m = 0.02
    place_tol_m = 0.03

    def reset(self, rng: np.random.Generator, board: Board) -> TaskStatus:
        self.obj = board.centre + [0.0, 0.0, self.cube_half_m]
        self.on_board = True
        self.held = False
        self.place = np.array([PLACE_XY[0], PLACE_XY[1], self.cube_half_m])
        self._board = board
        return super().reset(rng, board)

    def update(self, tcp: np.ndarray, closed: bool, board_dy: float) -> TaskStatus:
        events: list[str] = []
        if self.on_board and not self.held:
            self.obj[1] += board_dy
        if self.held:
            self.obj = tcp.copy()
            if not closed:
                self.held = False
                if dist(self.obj, self.place) < self.place_tol_m:
                    self.obj = self.place.copy()
                    self._advance(3, events)
                    return self._status(events)
                self._drop()
                self.stage = 0
        near = dist(tcp, self.obj) < self.approach_tol_m
        if self.stage == 0 and near:
            self._advance(1, events)
        if self.stage == 1 and near and closed:
            self.held = True
            self._advance(2, events)
        if self.stage == 1 and not near:
            self.stage = 0
        return self._status(events)

    def _drop(self) -> None:
        b = self._board.centre
        on_board = abs(self.obj[0] - b[0]) < 0.08 and abs(self.obj[1] - b[1]) < 0.08
        self.on_board = bool(on_board)
        self.obj[2] = (BOARD_TOP_Z if on_board else 0.0) + self.cube_half_m

    def _status(self, events: list[str]) -> TaskStatus:
        return TaskStatus(self.stage, self.obj.copy(), self.place.copy(), events)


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


class _Entry:
    """One :class:`EpisodeMetrics` field, an entry of its array read as ``kind`` (bool, int or float)."""

    __slots__ = ("i", "kind")

    def __init__(self, i: int, kind: type) -> None:
        self.i, self.kind = i, kind

    def __get__(self, obj, owner=None):
        return self if obj is None else self.kind(obj.values[self.i])

    def __set__(self, obj, value) -> None:
        obj.values[self.i] = value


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
