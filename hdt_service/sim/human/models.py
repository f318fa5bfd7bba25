"""Worker models: the :class:`HumanModel` protocol and its sources of skeletons.

Each gives ``(17, 3)`` world metres, z up, H36M-17 order, advanced in simulation time:

* :class:`StaticHuman` - a worker standing still;
* :class:`LiveHuman` - the latest skeleton from the twin bus (set by the simtwin service);
* :class:`ClipHuman` - a recorded clip in the Human3.6M format, replayed at its frame rate;
* :class:`HMMHuman` - hands visiting the states of a :class:`~hdt_service.sim.human.hmm.WorkerHMM`
  at 10-20 cm/s, with a predictability knob and the paper's stop-and-go worker
  (:class:`HMMHumanConfig`);
* :class:`ErraticHuman` - a worker who walks straight into the robot at 1.0-1.6 m/s
  (:class:`ErraticConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit

from hdt_service.sim.human.body import J, check_skeleton
from hdt_service.sim.human.errors import HumanModelError
from hdt_service.sim.human.hmm import WorkerHMM
from hdt_service.sim.human.placement import FPS_CLIP, heading, standing_skeleton
from hdt_service.sim.human.reach import _two_link, two_link_elbow


class HumanModel(Protocol):
    """A source of worker skeletons, advanced in simulation time."""

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Start an episode; returns the first skeleton ``(17, 3)`` world metres."""
        ...

    def step(self, dt: float) -> np.ndarray:
        """Advance ``dt`` seconds; returns the skeleton ``(17, 3)`` world metres."""
        ...


class StaticHuman:
    """A worker standing still (by default the neutral pose at the bench)."""

    def __init__(self, skeleton: np.ndarray | None = None) -> None:
        self.skeleton = check_skeleton(standing_skeleton() if skeleton is None else skeleton)

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        return self.skeleton

    def step(self, dt: float) -> np.ndarray:
        return self.skeleton


class LiveHuman:
    """The latest skeleton received from the twin (``set``); holds the last one between updates.

    Without any skeleton yet it reports the neutral pose at the bench, flagged by
    :attr:`known` = False so callers can treat the worker as unknown and close.
    """

    def __init__(self) -> None:
        self.skeleton = standing_skeleton()
        self.known = False
        self.t_ns = 0

    def set(self, joints: np.ndarray, t_ns: int) -> None:
        """Accept a new world skeleton ``(17, 3)`` metres stamped ``t_ns``; raises on bad input."""
        self.skeleton = check_skeleton(joints)
        self.known, self.t_ns = True, int(t_ns)

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        return self.skeleton

    def step(self, dt: float) -> np.ndarray:
        return self.skeleton


class ClipHuman:
    """Replays clips ``(T, 17, 3)`` (already placed in the cell, see :func:`place_clip`) at ``fps``.

    Each reset picks a clip and a random start frame; playback loops. Between
    frames positions are interpolated linearly.
    """

    def __init__(self, clips: list[np.ndarray], fps: float = FPS_CLIP, random_start: bool = True) -> None:
        if not clips:
            raise HumanModelError("ClipHuman needs at least one clip")
        self.clips = [np.asarray(c, dtype=np.float64) for c in clips]
        for i, c in enumerate(self.clips):
            if c.ndim != 3 or c.shape[1:] != (17, 3) or len(c) < 2:
                raise HumanModelError(f"clip {i}: expected (T >= 2, 17, 3), got shape {c.shape}")
        self.fps, self.random_start = fps, random_start
        self._clip, self._t = self.clips[0], 0.0

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        self._clip = self.clips[int(rng.integers(len(self.clips)))]
        self._t = float(rng.uniform(0, (len(self._clip) - 1) / self.fps)) if self.random_start else 0.0
        return self._at(self._t)

    def step(self, dt: float) -> np.ndarray:
        self._t = (self._t + dt) % ((len(self._clip) - 1) / self.fps)
        return self._at(self._t)

    def _at(self, t: float) -> np.ndarray:
        f = t * self.fps
        i = min(int(f), len(self._clip) - 2)
        out = np.empty(self._clip.shape[1:])  # filled: a compiled function's returned array costs ~1 us
        _lerp_frames(self._clip, i, f - i, out)
        return out


@dataclass
class HMMHumanConfig:
    """Knobs of :class:`HMMHuman`.

    Attributes:
        predictability: 1 = habitual (the most likely next state, dwell times as
            fitted, targets at the state means), 0 = erratic (uniformly random next
            state, random dwell, targets spread by 2 state std, sudden re-targets).
        stop_and_go: the paper's stop-and-go worker: random pauses mid-motion.
        speed_min, speed_max: hand speed range, m/s (paper: 0.10-0.20).
        pause_rate_hz, pause_s: rate of pauses while moving (1/s) and their duration range (s).
    """

    predictability: float = 0.7
    stop_and_go: bool = False
    speed_min: float = 0.10
    speed_max: float = 0.20
    pause_rate_hz: float = 0.5
    pause_s: tuple[float, float] = (0.5, 2.0)


class HMMHuman:
    """A worker whose hands visit the states of a :class:`WorkerHMM` at 10-20 cm/s.

    The body (torso, head, legs) keeps a standing pose at the bench; each wrist
    moves in a straight line towards the current state's target at a speed drawn
    per segment, elbows follow by two-link IK with the bone lengths of the pose.
    """

    def __init__(self, hmm: WorkerHMM, config: HMMHumanConfig | None = None,
                 base: np.ndarray | None = None) -> None:
        self.hmm, self.cfg = hmm, config or HMMHumanConfig()
        if not 0.0 <= self.cfg.predictability <= 1.0:
            raise HumanModelError(f"predictability must lie in [0, 1], got {self.cfg.predictability}")
        self.base = check_skeleton(standing_skeleton() if base is None else base)
        self.facing = heading(self.base)
        p = self.cfg.predictability
        Jc = hmm.jump_chain()
        sharp = Jc**8
        sharp /= sharp.sum(axis=1, keepdims=True)
        K = hmm.n_states
        uniform = (1 - np.eye(K)) / max(K - 1, 1)
        self.jump = p * sharp + (1 - p) * uniform
        self.dwell = hmm.mean_dwell_s()
        sh, el, wr = (J["l_shoulder"], J["r_shoulder"]), (J["l_elbow"], J["r_elbow"]), (J["l_wrist"], J["r_wrist"])
        self._arm = [(sh[i], el[i], wr[i], float(np.linalg.norm(self.base[el[i]] - self.base[sh[i]])),
                      float(np.linalg.norm(self.base[wr[i]] - self.base[el[i]]))) for i in range(2)]
        front = np.array([self.facing[0], self.facing[1], 0.0])
        # elbows bend outwards, down and a little back, as people reaching over a bench do
        self._poles = [-front * 0.2 + (self.base[s] - self.base[J["thorax"]]) * 2.0 + np.array([0.0, 0.0, -1.0])
                       for s, *_ in self._arm]
        # the same arms as arrays, for the compiled pose (_pose_arms)
        self._arm_joints = np.array([a[:3] for a in self._arm], dtype=np.int64)
        self._arm_lengths = np.array([a[3:] for a in self._arm], dtype=np.float64)
        self._pole_array = np.array(self._poles, dtype=np.float64)
        self._rng = np.random.default_rng(0)
        self.skeleton = self.base.copy()
        self._posed: np.ndarray | None = None
        c, s = self.facing
        self._body_to_world_T = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        self._target_std = np.sqrt(hmm.covars)
        self._jump_cdf_of: np.ndarray | None = None
        self._arrived: tuple[np.ndarray, np.ndarray] | None = None  # the (target, wrists) the wrists reached

    # body frame -> world for wrist targets
    def _to_world(self, feat6: np.ndarray) -> np.ndarray:
        return feat6.reshape(2, 3) @ self._body_to_world_T + self.base[J["pelvis"]]

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        self._rng = rng
        self._posed = self._arrived = None
        self._state = int(rng.choice(self.hmm.n_states, p=self.hmm.startprob / self.hmm.startprob.sum()))
        self._wrists = self._target_for(self._state)
        self._new_segment()
        self._pause = 0.0
        return self._pose()

    def _target_for(self, k: int) -> np.ndarray:
        spread = 2.0 * (1.0 - self.cfg.predictability)
        feat = self.hmm.means[k] + self._rng.normal(size=6) * self._target_std[k] * spread
        return self._to_world(feat)

    def _new_segment(self) -> None:
        self._target = self._target_for(self._state)
        self._speed = float(self._rng.uniform(self.cfg.speed_min, self.cfg.speed_max))
        mean = self.dwell[self._state]
        p = self.cfg.predictability
        self._dwell = mean * (p + (1 - p) * float(self._rng.uniform(0, 2)))

    def step(self, dt: float) -> np.ndarray:
        rng, cfg = self._rng, self.cfg
        if self._pause > 0:
            self._pause -= dt
            return self._pose()
        # the straight-line move towards the target, computed up front in one compiled call (the generator
        # stays out of it: numba's unboxing of a numpy Generator costs ~20 us a call)
        # and the arms posed for the moved wrists in the same call (wasted only when a pause starts);
        # once the wrists have arrived, not again until the target or the wrists change (dwelling)
        target, wrists = self._target, self._wrists
        arrived = self._arrived
        if arrived is not None and arrived[0] is target and arrived[1] is wrists:
            moving = False  # still there: both are replaced, never changed in place (and held here, not reused)
        else:
            moved, sk = np.empty(wrists.shape), np.empty(self.base.shape)  # filled: fresh arrays, kept as the pose
            moving = _wrist_move_pose(target, wrists, self._speed * dt, self.base, self._arm_joints,
                                      self._arm_lengths, self._pole_array, moved, sk)
            if not moving:  # the same target and wrists give the same answer until one of them changes
                self._arrived = (target, wrists)
        if moving:
            if cfg.stop_and_go and rng.random() < cfg.pause_rate_hz * dt:
                self._pause = float(rng.uniform(*cfg.pause_s))
                return self._pose()
            self._wrists = moved
            # erratic workers change their mind mid-motion
            if rng.random() < (1 - cfg.predictability) * 0.5 * dt:
                self._advance()
            self.skeleton, self._posed = sk, moved  # wrists are replaced, never changed in place
            return sk
        self._dwell -= dt
        if self._dwell <= 0:
            self._advance()
        return self._pose()

    def _advance(self) -> None:
        # = rng.choice(n_states, p=self.jump[state]): one uniform against the row's normalised cumulative sum,
        # the draw numpy's choice makes, without its ~80 us of argument checks per call (the sums are kept
        # per jump matrix: assign a new one to change it, as __init__ does)
        if self._jump_cdf_of is not self.jump:
            cdf = np.cumsum(self.jump, axis=1)
            self._jump_cdf, self._jump_cdf_of = cdf / cdf[:, -1:], self.jump
        self._state = int(np.searchsorted(self._jump_cdf[self._state], self._rng.random(), side="right"))
        self._new_segment()

    def _pose(self) -> np.ndarray:
        if self._posed is self._wrists:  # the wrists are replaced when they move, never changed in place
            return self.skeleton
        sk = _pose_arms(self.base, self._wrists, self._arm_joints, self._arm_lengths, self._pole_array)
        self.skeleton, self._posed = sk, self._wrists
        return sk



@njit(cache=True)
def _lerp_frames(clip, i, w, out):  # pragma: no cover - compiled
    """``(1 - w) * clip[i] + w * clip[i + 1]`` element by element into ``out`` (numpy's numbers, one call)."""
    for j in range(clip.shape[1]):
        for k in range(clip.shape[2]):
            out[j, k] = (1 - w) * clip[i, j, k] + w * clip[i + 1, j, k]


@njit(cache=True)
def _wrist_move_pose(target, wrists, max_step, base, joints, lengths, poles, moved_out, pose_out
                     ):  # pragma: no cover - compiled
    """:func:`_wrist_move` into ``moved_out`` and, when the wrists move, :func:`_pose_arms` at the moved wrists
    into ``pose_out`` (left as it is otherwise); returns whether they move. Filled, not returned: a compiled
    function hands back each array for about 1 us, more than this arithmetic."""
    moving, moved = _wrist_move(target, wrists, max_step)
    moved_out[:] = moved
    if moving:
        pose_out[:] = _pose_arms(base, moved, joints, lengths, poles)
    return moving


@njit(cache=True)
def _wrist_move(target, wrists, max_step):  # pragma: no cover - compiled
    """(whether a wrist is over 1 mm from its target, the wrists ``(2, 3)`` moved up to ``max_step`` m towards it).

    numpy's operation order (a row sum adds x, y, z in turn), so the motion is bit-identical to the
    vectorised expressions it replaces.
    """
    n = wrists.shape[0]
    dist = np.empty(n)
    moving = False
    for i in range(n):
        dx, dy, dz = target[i, 0] - wrists[i, 0], target[i, 1] - wrists[i, 1], target[i, 2] - wrists[i, 2]
        dist[i] = np.sqrt((dx * dx + dy * dy) + dz * dz)
        if dist[i] > 1e-3:
            moving = True
    out = np.empty_like(wrists)
    for i in range(n):
        f = min(dist[i], max_step) / max(dist[i], 1e-9)
        for k in range(3):
            out[i, k] = wrists[i, k] + (target[i, k] - wrists[i, k]) * f
    return moving, out


@njit(cache=True)
def _pose_arms(base, wrists, joints, lengths, poles):  # pragma: no cover - compiled
    """``base`` with each arm's elbow and wrist placed by :func:`two_link_elbow` (shoulder, elbow, wrist rows)."""
    sk = base.copy()
    for i in range(joints.shape[0]):
        s, e, w = joints[i, 0], joints[i, 1], joints[i, 2]
        elbow, wrist = _two_link(base[s].copy(), wrists[i].copy(), lengths[i, 0], lengths[i, 1], poles[i].copy())
        sk[e] = elbow
        sk[w] = wrist
    return sk


@dataclass(frozen=True)
class ErraticConfig:
    """The erratic worker who walks straight into the robot.

    Attributes:
        speed_mps: walking (and then reaching) speed range, m/s (1.0-1.6: a brisk walk, ISO 13855's
            1.6 m/s at the top).
        start_x_m: where the pelvis starts along the robot-worker axis, metres from the robot base.
        stop_x_m: the pelvis stops here (the body against the bench's far edge), metres.
        lateral_m: the walk's lateral offset is drawn from [-lateral_m, lateral_m], metres.
        reach_target_m: the hands go for this point (the robot's working area over the board).
        reach_start_m: the arms come up when the pelvis is this far from ``stop_x_m``, metres.
    """

    speed_mps: tuple[float, float] = (1.0, 1.6)
    start_x_m: float = 1.6
    stop_x_m: float = 0.50
    lateral_m: float = 0.15
    reach_target_m: tuple[float, float, float] = (0.20, 0.0, 0.12)
    reach_start_m: float = 0.4


class ErraticHuman:
    """A worker who walks straight at the robot at 1.0-1.6 m/s and reaches into its workspace at that speed.

    Each reset draws a speed and a lateral offset; the worker walks along -x from
    ``start_x_m`` to the bench (``stop_x_m``), raising both hands towards the robot's working
    area from ``reach_start_m`` out, and then keeps pushing the hands in at the same speed until
    the arms are straight. It never waits for the robot: the test of a separation limit.
    """

    def __init__(self, config: ErraticConfig | None = None) -> None:
        self.cfg = config or ErraticConfig()
        self.base = standing_skeleton(stand_xy=np.array([0.0, 0.0]))
        sh, el, wr = (J["l_shoulder"], J["r_shoulder"]), (J["l_elbow"], J["r_elbow"]), (J["l_wrist"], J["r_wrist"])
        self._arm = [(sh[i], el[i], wr[i], float(np.linalg.norm(self.base[el[i]] - self.base[sh[i]])),
                      float(np.linalg.norm(self.base[wr[i]] - self.base[el[i]]))) for i in range(2)]
        self._x, self._y, self._speed = self.cfg.start_x_m, 0.0, self.cfg.speed_mps[0]
        self._wrists = self._body()[[J["l_wrist"], J["r_wrist"]]].copy()

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        cfg = self.cfg
        self._speed = float(rng.uniform(*cfg.speed_mps))
        self._x, self._y = cfg.start_x_m, float(rng.uniform(-cfg.lateral_m, cfg.lateral_m))
        self._wrists = self._body()[[J["l_wrist"], J["r_wrist"]]].copy()
        return self._pose()

    def _body(self) -> np.ndarray:
        return self.base + np.array([self._x, self._y, 0.0])

    def step(self, dt: float) -> np.ndarray:
        cfg = self.cfg
        self._x = max(self._x - self._speed * dt, cfg.stop_x_m)
        if self._x - cfg.stop_x_m <= cfg.reach_start_m:
            target = np.asarray(cfg.reach_target_m) + [0.0, self._y, 0.0]
            # each hand stays on its own side of the target (0.12 m out), as both hands reach in
            sides = np.sign(self.base[[J["l_wrist"], J["r_wrist"]], 1])
            offsets = np.stack([np.zeros(2), 0.12 * sides, np.zeros(2)], axis=1)
            delta = target + offsets - self._wrists
            dist = np.linalg.norm(delta, axis=1)
            step = np.minimum(dist, self._speed * dt)
            self._wrists = self._wrists + delta * (step / np.maximum(dist, 1e-9))[:, None]
        else:  # walking: the hands swing along with the body
            self._wrists = self._body()[[J["l_wrist"], J["r_wrist"]]].copy()
        return self._pose()

    def _pose(self) -> np.ndarray:
        sk = self._body()
        for i, (s, e, w, upper, fore) in enumerate(self._arm):
            sk[e], sk[w] = two_link_elbow(sk[s], self._wrists[i], upper, fore, sk[s] + [0.0, 0.0, -1.0])
            self._wrists[i] = sk[w]  # an out-of-reach target pulls the hand in to a straight arm
        return sk
