"""The one HRC state and the one separation measurement, shared by the env, the simulation twin and the planner.

* :func:`measure_separations` - robot at joints ``q`` against any number of workers and the
  cell's obstacles: the true (noise-free, signed) d_rh and d_ro of the co-evolution paper and
  the closest points. The gymnasium env, ``hdt serve simtwin`` and the planner call this one
  function, so a policy trained in the env sees on the bus exactly what it saw in training.
* :class:`HRCState` - the paper's state s_t (eq 14) with named fields, plus the task stage, the
  gripper and the worker's freshness; :meth:`HRCState.to_vector` is the policy observation and
  :meth:`HRCState.from_vector` reads one back. Context that is not part of the observation
  (joint angles, the worker's capsules) rides along for model-based controllers (MPC, the
  separation limit).
* :func:`observe` - separations + task status + measurement model (noise, cap) -> HRCState.

Frames and units: world frame (robot base at the origin, z up, bench top z = 0), metres, radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hdt_service.sim.distance import _group_minima, _plane_gap, min_separations
from hdt_service.sim.human import HAND_LENGTH_M, HUMAN_RADII, skeleton_capsules
from hdt_service.sim.human.body import _A as _BODY_A
from hdt_service.sim.human.body import _B as _BODY_B
from hdt_service.sim.human.body import _ELBOW_OF_HAND as _BODY_ELBOWS
from hdt_service.sim.human.body import _HANDS as _BODY_HANDS
from hdt_service.sim.human.body import _skeleton_capsules
from hdt_service.sim.robot import UR3
from hdt_service.sim.tasks import PILLAR, STAGES, _dist

BENCH_TOP_Z = 0.0
"""Height of the bench top, the plane every robot capsule that can reach down must stay above, metres."""
HUMAN_CAPSULES = len(HUMAN_RADII)
"""Capsules per worker (torso, head, upper arms, forearms, hands)."""
_HUMAN_RADII = np.ascontiguousarray(HUMAN_RADII, dtype=np.float64)  # a compile-time constant of the kernel


class StateError(ValueError):
    """A state vector or separation input of the wrong shape or with non-finite values (the message says which)."""


@dataclass(frozen=True)
class Obstacles:
    """The static hazards of a cell other than the workers.

    Attributes:
        segments: ``(M, 2, 3)`` capsule axes, world metres (the pillar of the default cell).
        radii: ``(M,)`` capsule radii, metres.
        plane_z: height of the bench top the arm must stay above, metres (``None``: no plane).
    """

    segments: np.ndarray
    radii: np.ndarray
    plane_z: float | None = BENCH_TOP_Z

    def __post_init__(self) -> None:
        seg = np.ascontiguousarray(self.segments, dtype=np.float64).reshape(-1, 2, 3)
        rad = np.ascontiguousarray(self.radii, dtype=np.float64).reshape(-1)
        if len(seg) != len(rad):
            raise StateError(f"obstacles: {len(seg)} segments but {len(rad)} radii")
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "radii", rad)


def cell_obstacles() -> Obstacles:
    """The default cell's obstacles: the pillar next to the placing area and the bench top."""
    return Obstacles(np.array([[PILLAR[0], PILLAR[1]]]), np.array([PILLAR[2]]))


@dataclass(frozen=True)
class Separations:
    """True (noise-free) separations of the robot at one configuration, world metres, signed (< 0 = overlap).

    Attributes:
        tcp: TCP position ``(3,)`` at the measured configuration.
        d_rh: smallest gap between the robot's capsules and any worker's capsules (inf: no worker).
        d_ro: smallest gap to the obstacle capsules or the bench plane.
        d_obstacle: the gap to the obstacle capsules alone (the bench lies under everything, so it is
            no hazard *point*).
        p_human: closest surface point on the nearest worker ``(3,)``, or None without workers.
        p_robot_human: the robot's surface point closest to the worker ``(3,)``, or None.
        p_obstacle: closest surface point on the obstacle capsules ``(3,)`` (NaN without obstacles).
        human_index: which worker of the input is nearest (-1: none).
        human_segments: every worker's capsule axes ``(8 n, 2, 3)`` (radii
            :data:`~hdt_service.sim.human.HUMAN_RADII` repeated), or None without workers.
        robot_capsule_human: the robot capsule nearest the worker (index into the robot's capsules; -1: none).
    """

    tcp: np.ndarray
    d_rh: float
    d_ro: float
    d_obstacle: float
    p_human: np.ndarray | None
    p_robot_human: np.ndarray | None
    p_obstacle: np.ndarray
    human_index: int = -1
    human_segments: np.ndarray | None = None
    robot_capsule_human: int = -1

    @property
    def hazard_point(self) -> np.ndarray:
        """P_o of eq 14: the closest hazard point, on the worker when it is nearer than any obstacle."""
        if self.p_human is not None and self.d_rh <= self.d_obstacle:
            return self.p_human
        return self.p_obstacle


def measure_separations(robot: UR3, q: np.ndarray, humans: Sequence[np.ndarray], obstacles: Obstacles
                        ) -> Separations:
    """Separations of the robot at joints ``q`` (6,) radians from ``humans`` (each ``(17, 3)`` world metres).

    Runs the robot's forward kinematics at ``q`` (afterwards ``robot.tcp_pos`` / ``segments`` are
    those of ``q``). All capsule pairs of all workers and obstacles are one compiled call.
    """
    robot.forward(q)
    return separations_at(robot.segments, robot.capsule_radii, robot.tcp_pos, robot.plane_capsules, humans,
                          obstacles)


def separations_at(seg: np.ndarray, rad: np.ndarray, tcp: np.ndarray, plane_capsules: np.ndarray,
                   humans: Sequence[np.ndarray], obstacles: Obstacles) -> Separations:
    """:func:`measure_separations` from the robot's placed capsules: axes ``seg`` (K, 2, 3) world metres, radii
    ``rad`` (K,), the TCP ``(3,)`` and the indices of the capsules that can reach the bench
    (:attr:`~hdt_service.sim.robot.UR3.plane_capsules`), for a caller that ran the kinematics already."""
    n_obs, n_h = len(obstacles.radii), len(humans)
    plane = obstacles.plane_z is not None and len(plane_capsules) > 0
    if n_h == 1 and len(seg):  # the env's case: one compiled call for the worker's capsules and every gap
        gaps = _robot_gaps(seg, rad, obstacles.segments, obstacles.radii,
                           np.ascontiguousarray(humans[0], dtype=np.float64), True, plane_capsules,
                           0.0 if obstacles.plane_z is None else float(obstacles.plane_z))
        return separations_from(tcp, n_obs, plane, True, *gaps)
    if n_h:
        others = np.concatenate([obstacles.segments, *(skeleton_capsules(h) for h in humans)])
        radii, groups = _radii_and_groups(obstacles.radii, n_h)
        obst, hum = min_separations(seg, rad, others, radii, groups, 2)
        d_rh, p_human, p_robot = hum.distance, hum.point_b, hum.point_a
        index = (hum.index_b - n_obs) // HUMAN_CAPSULES
        human_segments = others[n_obs:]
        robot_capsule = hum.index_a
    else:
        (obst,) = min_separations(seg, rad, obstacles.segments, obstacles.radii, _zeros_int(n_obs), 1)
        d_rh, p_human, p_robot, index, human_segments, robot_capsule = math.inf, None, None, -1, None, -1
    d_ro = obst.distance
    if plane:  # the capsules that can reach the bench top at all
        d_ro = min(d_ro, _plane_gap(seg, rad, plane_capsules, obstacles.plane_z))
    return Separations(tcp, float(d_rh), float(d_ro), float(obst.distance), p_human, p_robot,
                       obst.point_b, int(index), human_segments, int(robot_capsule))


def separations_from(tcp: np.ndarray, n_obs: int, plane: bool, has_human: bool, others: np.ndarray,
                     gap: np.ndarray, pa: np.ndarray, pb: np.ndarray, ia: np.ndarray, ib: np.ndarray,
                     d_plane: float) -> Separations:
    """The :class:`Separations` of one :func:`_robot_gaps` result (``n_obs`` obstacle capsules first in
    ``others``; ``plane``: the bench counts; ``has_human``: one worker's capsules follow)."""
    d_obst = float(gap[0])
    d_ro = min(d_obst, d_plane) if plane else d_obst
    if not has_human:
        return Separations(tcp, math.inf, float(d_ro), d_obst, None, None, pb[0])
    return Separations(tcp, float(gap[1]), float(d_ro), d_obst, pb[1], pa[1], pb[0],
                       int((ib[1] - n_obs) // HUMAN_CAPSULES), others[n_obs:], int(ia[1]))


@njit(cache=True)
def _robot_gaps(seg, rad, obs_seg, obs_rad, skeleton, has_human, plane_idx, plane_z):  # pragma: no cover - compiled
    """:func:`_one_worker_gaps` with the body's constants, or the obstacles alone (``has_human`` False: the
    worker's group stays empty, gap inf), as :func:`min_separations` gives them."""
    if has_human:
        return _one_worker_gaps(seg, rad, obs_seg, obs_rad, skeleton, _BODY_A, _BODY_B, _BODY_HANDS, _BODY_ELBOWS,
                                HAND_LENGTH_M, plane_idx, plane_z)
    gap, pa, pb = np.empty(2), np.empty((2, 3)), np.empty((2, 3))
    ia, ib = np.empty(2, dtype=np.int64), np.empty(2, dtype=np.int64)
    groups = np.zeros(obs_seg.shape[0], dtype=np.int64)
    _group_minima(seg, rad, obs_seg, obs_rad, groups, gap, pa, pb, ia, ib)
    d_plane = _plane_gap(seg, rad, plane_idx, plane_z) if plane_idx.shape[0] else np.inf
    return obs_seg, gap, pa, pb, ia, ib, d_plane


@njit(cache=True)
def _one_worker_gaps(seg, rad, obs_seg, obs_rad, skeleton, body_a, body_b, hands, elbows, hand_length, plane_idx,
                     plane_z):  # pragma: no cover - compiled
    """The obstacles' and one worker's capsules, the closest pair per group (0 obstacles, 1 worker) and the
    bench gap: what :func:`min_separations` and :func:`_plane_gap` give, by the same compiled kernels."""
    n_obs = obs_seg.shape[0]
    human = _skeleton_capsules(skeleton, body_a, body_b, hands, elbows, hand_length)
    m = n_obs + human.shape[0]
    others = np.empty((m, 2, 3))
    others[:n_obs] = obs_seg
    others[n_obs:] = human
    radii = np.empty(m)
    radii[:n_obs] = obs_rad
    radii[n_obs:] = _HUMAN_RADII
    groups = np.zeros(m, dtype=np.int64)
    groups[n_obs:] = 1
    gap, pa, pb = np.empty(2), np.empty((2, 3)), np.empty((2, 3))
    ia, ib = np.empty(2, dtype=np.int64), np.empty(2, dtype=np.int64)
    _group_minima(seg, rad, others, radii, groups, gap, pa, pb, ia, ib)
    d_plane = _plane_gap(seg, rad, plane_idx, plane_z) if plane_idx.shape[0] else np.inf
    return others, gap, pa, pb, ia, ib, d_plane


_GROUPS: dict[tuple[bytes, int], tuple[np.ndarray, np.ndarray]] = {}


def _radii_and_groups(obstacle_radii: np.ndarray, n_humans: int) -> tuple[np.ndarray, np.ndarray]:
    """Radii and group (0 obstacle, 1 worker) of the obstacle capsules followed by ``n_humans`` workers' (cached)."""
    key = (obstacle_radii.tobytes(), n_humans)
    hit = _GROUPS.get(key)
    if hit is None:
        radii = np.concatenate([obstacle_radii, np.tile(HUMAN_RADII, n_humans)])
        groups = np.zeros(len(radii), dtype=np.int64)
        groups[len(obstacle_radii):] = 1
        radii.flags.writeable = groups.flags.writeable = False  # shared between calls
        if len(_GROUPS) > 64:
            _GROUPS.clear()
        hit = _GROUPS[key] = (radii, groups)
    return hit


def _zeros_int(n: int) -> np.ndarray:
    return np.zeros(n, dtype=np.int64)


# --------------------------------------------------------------- state --
VECTOR_SIZE = 19
"""Length of :meth:`HRCState.to_vector`: eq 14's 16 numbers, then stage, gripper closed, worker fresh."""
_SLICES = {"p_gripper": slice(0, 3), "p_target": slice(3, 6), "p_hazard": slice(6, 9), "p_place": slice(9, 12)}
_SCALARS = ("d_ro", "d_rh", "d_gt", "d_gp")  # indices 12..15


@dataclass(frozen=True)
class HRCState:
    """The HRC state s_t of the co-evolution paper (eq 14) and what a controller needs besides it.

    Observation fields (in :meth:`to_vector` order), world metres:
        p_gripper: P_g, the TCP ``(3,)``.
        p_target: P_t, the point the TCP must reach in this stage ``(3,)``.
        p_hazard: P_o, the closest hazard point (worker or obstacle) ``(3,)``.
        p_place: P_p, where the manipulated thing must end up ``(3,)``.
        d_ro, d_rh: measured robot-obstacle / robot-worker gaps (noise included, capped).
        d_gt, d_gp: |P_g - P_t|, |P_g - P_p|.
        stage: index into :data:`~hdt_service.sim.tasks.STAGES` (0 approach ... 3 done).
        gripper_closed: the gripper is commanded closed.
        human_fresh: a worker skeleton newer than the staleness limit exists; False means
            "worker unknown and close" (the separation limit slows to a protective stop).

    Context (not in the vector; None where unknown):
        q: joint angles ``(6,)`` radians.
        human_capsules: every worker's capsules ``(8 n, 2, 3)`` world metres, for separation constraints.
        human_capsule_radii: their radii ``(8 n,)`` metres; None: :data:`~hdt_service.sim.human.HUMAN_RADII`
            repeated. The live planner widens the capsules of joints nobody saw into spheres around a seen joint
            (:func:`~hdt_service.sim.human.body.unseen_capsules`); every user of the capsules takes these radii.
        d_rh_true, d_ro_true: the noise-free gaps (the env's metrics; the planner's own estimate).
        human_speed_mps: the tracked worker's fastest joint speed, m/s (None: not tracked), for the
            separation limit's v_h.
        human_capsule_speeds: a bound on the speed of each worker capsule ``(8 n,)`` m/s, aligned with
            ``human_capsules`` (None: not tracked), so the separation limit can weigh a resting torso
            near the arm apart from a hand moving farther away.
        human_tracked_s: how long the speeds above rest on tracking, seconds: the time between the first
            and the newest skeleton of the youngest worker track (None: not known, the speeds are taken as
            they are). The separation limit trusts a tracked speed only once it has
            :attr:`~hdt_service.planning.ssm.SSMConfig.speed_hold_s` of history.
        human_age_s: how old the worker's skeleton is (its capture time to the state's), seconds; with
            several workers the oldest. None: not measured (the env's worker is seen at once); the
            separation limit's reaction time budgets :attr:`~hdt_service.planning.ssm.SSMConfig.sensing_latency_s`
            of it, and weighs the rest as the distance the worker may have come since.
        p_human, p_robot_human: the closest points on the worker and on the robot ``(3,)``, and
            robot_capsule_human the robot capsule carrying the latter (-1: no worker).
        t_s: time of the state, seconds (episode time in the env, bus time on the twin).
    """

    p_gripper: np.ndarray
    p_target: np.ndarray
    p_hazard: np.ndarray
    p_place: np.ndarray
    d_ro: float
    d_rh: float
    d_gt: float
    d_gp: float
    stage: int = 0
    gripper_closed: bool = False
    human_fresh: bool = True
    q: np.ndarray | None = field(default=None, compare=False)
    human_capsules: np.ndarray | None = field(default=None, compare=False)
    human_capsule_radii: np.ndarray | None = field(default=None, compare=False)
    d_rh_true: float | None = field(default=None, compare=False)
    d_ro_true: float | None = field(default=None, compare=False)
    human_speed_mps: float | None = field(default=None, compare=False)
    human_capsule_speeds: np.ndarray | None = field(default=None, compare=False)
    human_tracked_s: float | None = field(default=None, compare=False)
    human_age_s: float | None = field(default=None, compare=False)
    p_human: np.ndarray | None = field(default=None, compare=False)
    p_robot_human: np.ndarray | None = field(default=None, compare=False)
    robot_capsule_human: int = field(default=-1, compare=False)
    t_s: float = field(default=0.0, compare=False)

    @property
    def stage_name(self) -> str:
        return STAGES[self.stage]

    def human_radii(self) -> np.ndarray:
        """The radius of every capsule of :attr:`human_capsules` ``(8 n,)`` metres (see :attr:`human_capsule_radii`)."""
        if self.human_capsule_radii is not None:
            return self.human_capsule_radii
        return self._body_radii()

    def unseen_capsule_count(self) -> int:
        """How many worker capsules are wider than the body's: the live planner's spheres of unseen limbs."""
        if self.human_capsule_radii is None:
            return 0
        return int(np.count_nonzero(self.human_capsule_radii > self._body_radii() + 1e-9))

    def _body_radii(self) -> np.ndarray:
        n = 0 if self.human_capsules is None else len(self.human_capsules)
        return np.tile(_HUMAN_RADII, n // HUMAN_CAPSULES)

    def to_vector(self, out: np.ndarray | None = None) -> np.ndarray:
        """The observation ``(19,)`` float32: P_g, P_t, P_o, P_p, d_ro, d_rh, d_gt, d_gp, stage, closed, fresh."""
        v = np.empty(VECTOR_SIZE, dtype=np.float32) if out is None else out
        v[0:3], v[3:6], v[6:9], v[9:12] = self.p_gripper, self.p_target, self.p_hazard, self.p_place
        v[12], v[13], v[14], v[15] = self.d_ro, self.d_rh, self.d_gt, self.d_gp
        v[16], v[17], v[18] = self.stage, float(self.gripper_closed), float(self.human_fresh)
        return v

    @classmethod
    def from_vector(cls, v: np.ndarray) -> HRCState:
        """Read a :meth:`to_vector` observation back (context fields are None); raises :class:`StateError`."""
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (VECTOR_SIZE,):
            raise StateError(f"an HRC state vector has shape ({VECTOR_SIZE},), got {a.shape}")
        if not np.isfinite(a).all():
            raise StateError(f"HRC state vector has non-finite entries at {np.flatnonzero(~np.isfinite(a)).tolist()}")
        stage = round(float(a[16]))
        if not 0 <= stage < len(STAGES):
            raise StateError(f"stage must be 0..{len(STAGES) - 1}, got {a[16]}")
        return cls(**{k: a[s].copy() for k, s in _SLICES.items()},
                   **{k: float(a[12 + i]) for i, k in enumerate(_SCALARS)},
                   stage=stage, gripper_closed=bool(a[17] > 0.5), human_fresh=bool(a[18] > 0.5))


def observe(sep: Separations, target: np.ndarray, place: np.ndarray, stage: int, gripper_closed: bool, *,
            human_fresh: bool = True, measured: tuple[float, float] | None = None, cap_m: float = math.inf,
            q: np.ndarray | None = None, human_capsules: np.ndarray | None = None,
            human_speed_mps: float | None = None, human_capsule_speeds: np.ndarray | None = None,
            human_tracked_s: float | None = None, t_s: float = 0.0, human_age_s: float | None = None,
            human_capsule_radii: np.ndarray | None = None) -> HRCState:
    """The :class:`HRCState` of one measurement.

    Args:
        sep: :func:`measure_separations` of this step.
        target, place: the task's P_t and P_p ``(3,)`` world metres.
        stage, gripper_closed: the task stage and the gripper command.
        human_fresh: False when the worker's skeleton is stale or missing.
        measured: (d_ro, d_rh) as measured (e.g. with the paper's Gaussian noise); default the true gaps.
        cap_m: measured gaps above this are reported as this (no worker: the cap), metres.
        q, human_capsules, human_speed_mps, human_capsule_speeds, human_tracked_s, t_s, human_age_s,
            human_capsule_radii: context for model-based controllers and the separation limit (see
            :class:`HRCState`).
    """
    d_ro, d_rh = (sep.d_ro, sep.d_rh) if measured is None else measured
    tcp = sep.tcp
    target, place = np.array(target, dtype=np.float64), np.array(place, dtype=np.float64)  # copies
    if tcp.dtype == np.float64:
        d_gt, d_gp = _dist(tcp, target), _dist(tcp, place)  # compiled math.sqrt(d @ d), the same numbers
    else:
        dt, dp = tcp - target, tcp - place
        d_gt, d_gp = math.sqrt(dt @ dt), math.sqrt(dp @ dp)
    return HRCState(tcp.copy(), target, sep.hazard_point.copy(),
                    place, min(d_ro, cap_m), min(d_rh, cap_m),
                    float(d_gt), float(d_gp), int(stage), bool(gripper_closed), bool(human_fresh),
                    q=None if q is None else np.asarray(q, dtype=np.float64).copy(),
                    human_capsules=sep.human_segments if human_capsules is None else human_capsules,
                    human_capsule_radii=None if human_capsule_radii is None
                    else np.asarray(human_capsule_radii, dtype=np.float64),
                    d_rh_true=sep.d_rh, d_ro_true=sep.d_ro, human_speed_mps=human_speed_mps,
                    human_capsule_speeds=None if human_capsule_speeds is None
                    else np.asarray(human_capsule_speeds, dtype=np.float64),
                    human_tracked_s=human_tracked_s, human_age_s=human_age_s,
                    p_human=None if sep.p_human is None else sep.p_human.copy(),
                    p_robot_human=None if sep.p_robot_human is None else sep.p_robot_human.copy(),
                    robot_capsule_human=sep.robot_capsule_human, t_s=t_s)


def joint_speeds(previous: np.ndarray | None, current: np.ndarray | None, dt: float) -> np.ndarray | None:
    """Each joint's speed ``(17,)`` m/s between skeletons ``(17, 3)`` metres ``dt`` seconds apart (None: unknown)."""
    if previous is None or current is None or dt <= 0:
        return None
    d = current - previous
    return np.sqrt(np.einsum("ij,ij->i", d, d)) / dt


def fastest_joint_speed(previous: np.ndarray, current: np.ndarray, dt: float) -> float:
    """``float(joint_speeds(previous, current, dt).max())`` in one compiled call (both skeletons known, dt > 0)."""
    return _fastest_joint(np.ascontiguousarray(previous, dtype=np.float64),
                          np.ascontiguousarray(current, dtype=np.float64), float(dt))


@njit(cache=True)
def _fastest_joint(previous, current, dt):  # pragma: no cover - compiled
    # (x^2 + z^2) + y^2: numpy's einsum order for three squares, so this equals joint_speeds bit for bit
    best = -np.inf
    for i in range(current.shape[0]):
        dx, dy, dz = current[i, 0] - previous[i, 0], current[i, 1] - previous[i, 1], current[i, 2] - previous[i, 2]
        v = np.sqrt((dx * dx + dz * dz) + dy * dy) / dt
        if v > best:
            best = v
    return best


def joint_speed(previous: np.ndarray | None, current: np.ndarray | None, dt: float) -> float | None:
    """The fastest joint's speed between two skeletons ``(17, 3)`` metres ``dt`` seconds apart, m/s (None: unknown)."""
    v = joint_speeds(previous, current, dt)
    return None if v is None else float(v.max())
