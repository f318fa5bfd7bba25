"""The simulated worker: a capsule body driven by an H36M-17 skeleton.

Skeleton sources (all give ``(17, 3)`` world metres, z up, H36M-17 order):

* :class:`LiveHuman` - the latest skeleton from the twin bus (set by the simtwin service);
* :class:`ClipHuman` - a recorded clip in the Human3.6M format, replayed at its frame rate;
* :class:`HMMHuman` - a hidden Markov model of worker arm motion (:class:`WorkerHMM`, hmmlearn)
  fitted on such clips, with a predictability knob from habitual to erratic and the paper's
  stop-and-go worker, moving the hands at 10-20 cm/s;
* :class:`StaticHuman` - a worker standing still.

Cell layout: the worker stands across the bench from the robot, at
``HUMAN_STAND_XY`` facing -x (towards the robot at the origin); the floor is
``FLOOR_Z`` (the bench top is z = 0).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numba import njit

from hdt_service.skeleton.layouts import H36M17

FLOOR_Z = -0.80
"""Floor height in the cell (bench top at z = 0), metres."""
HUMAN_STAND_XY = np.array([0.55, 0.0])
"""Where the worker's pelvis stands, world metres."""
HUMAN_FACING = np.array([-1.0, 0.0])
"""Unit horizontal direction the worker faces (towards the robot)."""
FPS_CLIP = 50.0
"""Frame rate of Human3.6M-format clips, Hz."""

J = {name: i for i, name in enumerate(H36M17.joints)}

# (name, from joint, to joint, radius m); a hand capsule extends its forearm by HAND_LENGTH_M
CAPSULE_SPECS: tuple[tuple[str, int, int, float], ...] = (
    ("torso", J["pelvis"], J["thorax"], 0.13),
    ("head", J["neck"], J["head"], 0.10),
    ("l_upper_arm", J["l_shoulder"], J["l_elbow"], 0.05),
    ("l_forearm", J["l_elbow"], J["l_wrist"], 0.04),
    ("l_hand", J["l_wrist"], J["l_wrist"], 0.045),
    ("r_upper_arm", J["r_shoulder"], J["r_elbow"], 0.05),
    ("r_forearm", J["r_elbow"], J["r_wrist"], 0.04),
    ("r_hand", J["r_wrist"], J["r_wrist"], 0.045),
)
HAND_LENGTH_M = 0.08
HUMAN_CAPSULE_NAMES = tuple(c[0] for c in CAPSULE_SPECS)
HUMAN_RADII = np.array([c[3] for c in CAPSULE_SPECS])
"""Radius of every human capsule, metres, in :data:`HUMAN_CAPSULE_NAMES` order."""
_A = np.array([c[1] for c in CAPSULE_SPECS])
_B = np.array([c[2] for c in CAPSULE_SPECS])
_HANDS = np.array([4, 7])
_ELBOW_OF_HAND = np.array([J["l_elbow"], J["r_elbow"]])


class HumanModelError(ValueError):
    """Bad skeleton or clip input; the message names the shape or value."""


def check_skeleton(joints: np.ndarray, where: str = "skeleton") -> np.ndarray:
    """Validate a ``(17, 3)`` finite skeleton (metres) and return it as float64."""
    a = np.asarray(joints, dtype=np.float64)
    if a.shape != (17, 3):
        raise HumanModelError(f"{where}: expected (17, 3) H36M-17 joints, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise HumanModelError(f"{where}: contains NaN or infinity")
    return a


@njit(cache=True)
def _skeleton_capsules(joints, idx_a, idx_b, hands, elbows, hand_length):  # pragma: no cover - compiled
    n = idx_a.shape[0]
    seg = np.empty((n, 2, 3))
    for k in range(n):
        seg[k, 0] = joints[idx_a[k]]
        seg[k, 1] = joints[idx_b[k]]
    for h in range(hands.shape[0]):
        k = hands[h]
        fore = joints[idx_a[k]] - joints[elbows[h]]
        nrm = max(np.sqrt(np.sum(fore * fore)), 1e-9)
        seg[k, 1] = seg[k, 1] + fore / nrm * hand_length
    return seg


def skeleton_capsules(joints: np.ndarray) -> np.ndarray:
    """Capsule segments ``(8, 2, 3)`` world metres for an H36M-17 skeleton ``(17, 3)`` (radii: HUMAN_RADII).

    Hand capsules extend the forearm direction by ``HAND_LENGTH_M`` past the wrist.
    """
    return _skeleton_capsules(np.ascontiguousarray(joints, dtype=np.float64), _A, _B, _HANDS, _ELBOW_OF_HAND,
                              HAND_LENGTH_M)


def heading(joints: np.ndarray) -> np.ndarray:
    """Unit horizontal front direction ``(2,)`` of a skeleton (up x (r_shoulder - l_shoulder))."""
    side = joints[..., J["r_shoulder"], :2] - joints[..., J["l_shoulder"], :2]
    front = np.stack([-side[..., 1], side[..., 0]], axis=-1)
    return front / np.maximum(np.linalg.norm(front, axis=-1, keepdims=True), 1e-9)


def _yaw_matrix(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def place_clip(clip: np.ndarray, stand_xy: np.ndarray = HUMAN_STAND_XY, facing: np.ndarray = HUMAN_FACING,
               floor_z: float = FLOOR_Z) -> np.ndarray:
    """Move a clip ``(T, 17, 3)`` (floor at z = 0) rigidly into the cell.

    Yaw turns the clip's median heading onto ``facing``; the working position -
    the median pelvis over the 20 % of frames where the worker is furthest
    forward (recorded clips walk up to the table and away again) - goes to
    ``stand_xy``; the floor goes to ``floor_z``. Relative motion is kept.
    """
    clip = np.asarray(clip, dtype=np.float64)
    if clip.ndim != 3 or clip.shape[1:] != (17, 3):
        raise HumanModelError(f"clip: expected (T, 17, 3), got shape {clip.shape}")
    h = np.median(heading(clip), axis=0)
    yaw = np.arctan2(facing[1], facing[0]) - np.arctan2(h[1], h[0])
    R = _yaw_matrix(yaw)
    pelvis = clip[:, J["pelvis"], :2]
    forward = pelvis @ h
    near = forward >= np.quantile(forward, 0.8)
    centre = np.median(pelvis[near], axis=0)
    out = (clip - [centre[0], centre[1], 0.0]) @ R.T
    return out + [stand_xy[0], stand_xy[1], floor_z]


def standing_skeleton(stature: float = 1.70, stand_xy: np.ndarray = HUMAN_STAND_XY,
                      facing: np.ndarray = HUMAN_FACING, floor_z: float = FLOOR_Z) -> np.ndarray:
    """A neutral standing pose ``(17, 3)``, arms hanging, from Winter's segment ratios of ``stature`` metres."""
    s = stature
    # body frame: x front, y left, z up; floor at 0
    pelvis_z = 0.53 * s
    body = np.zeros((17, 3))
    body[J["pelvis"]] = [0, 0, pelvis_z]
    for name, side in (("r", -1.0), ("l", 1.0)):
        body[J[f"{name}_hip"]] = [0, side * 0.055 * s, pelvis_z]
        body[J[f"{name}_knee"]] = [0, side * 0.055 * s, pelvis_z - 0.245 * s]
        body[J[f"{name}_ankle"]] = [0, side * 0.055 * s, 0.039 * s]
        body[J[f"{name}_shoulder"]] = [0, side * 0.13 * s, 0.818 * s]
        body[J[f"{name}_elbow"]] = [0.02, side * 0.135 * s, 0.818 * s - 0.186 * s]
        body[J[f"{name}_wrist"]] = [0.05, side * 0.135 * s, 0.818 * s - 0.332 * s]
    body[J["thorax"]] = [0, 0, 0.818 * s]
    body[J["spine"]] = (body[J["pelvis"]] + body[J["thorax"]]) / 2
    body[J["neck"]] = [0.02, 0, 0.87 * s]
    body[J["head"]] = [0.0, 0, 0.96 * s]
    return body_to_world(body, stand_xy, facing, floor_z)


def body_to_world(body: np.ndarray, stand_xy: np.ndarray, facing: np.ndarray, floor_z: float) -> np.ndarray:
    """Body-frame points (x front, y left, z up, origin on the floor under the pelvis) -> world."""
    R = _yaw_matrix(np.arctan2(facing[1], facing[0]))
    return body @ R.T + [stand_xy[0], stand_xy[1], floor_z]


@njit(cache=True)
def _two_link(shoulder, wrist, upper, fore, pole):  # pragma: no cover - compiled
    d = wrist - shoulder
    n = np.sqrt(np.sum(d * d))
    reach = upper + fore - 1e-6
    if n > reach:
        d = d * (reach / n)
        n = reach
        wrist = shoulder + d
    n = max(n, 1e-9)
    u = d / n
    a = (upper * upper - fore * fore + n * n) / (2.0 * n)
    h = np.sqrt(max(upper * upper - a * a, 0.0))
    perp = pole - np.sum(pole * u) * u
    pn = np.sqrt(np.sum(perp * perp))
    perp = perp / pn if pn > 1e-9 else np.array([0.0, 0.0, -1.0])
    return shoulder + a * u + h * perp, wrist


def two_link_elbow(shoulder: np.ndarray, wrist: np.ndarray, upper: float, fore: float,
                   pole: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow for a shoulder-wrist pair with bone lengths (metres); the elbow bends towards ``pole``.

    Returns ``(elbow (3,), wrist (3,))``; a wrist out of reach is pulled in to full extension.
    Compiled (numba): the HMM worker calls it twice per env step.
    """
    return _two_link(np.asarray(shoulder, dtype=np.float64), np.asarray(wrist, dtype=np.float64), float(upper),
                     float(fore), np.asarray(pole, dtype=np.float64))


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
        w = f - i
        return (1 - w) * self._clip[i] + w * self._clip[i + 1]


# ------------------------------------------------------------------- HMM --

def body_frame_wrists(clip: np.ndarray) -> np.ndarray:
    """Wrist positions relative to the pelvis in each frame's body frame (x front, y left, z up).

    ``clip (T, 17, 3)`` world metres -> ``(T, 6)``: left wrist xyz, right wrist xyz.
    """
    h = heading(clip)
    c, s = h[:, 0], h[:, 1]
    out = []
    for w in (J["l_wrist"], J["r_wrist"]):
        d = clip[:, w] - clip[:, J["pelvis"]]
        out.append(np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1))
    return np.concatenate(out, axis=1)


@dataclass
class WorkerHMM:
    """A Gaussian HMM of worker hand positions (body frame, see :func:`body_frame_wrists`).

    Attributes:
        means: ``(K, 6)`` metres, mean wrist positions of each hidden state.
        covars: ``(K, 6)`` diagonal variances, m^2.
        transmat: ``(K, K)`` per-frame transition probabilities at ``fps``.
        startprob: ``(K,)``.
        fps: frame rate of the training clips, Hz.
    """

    means: np.ndarray
    covars: np.ndarray
    transmat: np.ndarray
    startprob: np.ndarray
    fps: float = FPS_CLIP
    meta: dict = field(default_factory=dict)

    @classmethod
    def fit(cls, clips: list[np.ndarray], n_states: int = 8, fps: float = FPS_CLIP, n_iter: int = 50,
            seed: int = 0) -> WorkerHMM:
        """Fit on world clips ``(T, 17, 3)`` (any placement: features are body-relative)."""
        from hmmlearn.hmm import GaussianHMM

        rng = np.random.default_rng(seed)
        # 1 mm jitter: held poses repeat exactly, and exact repeats collapse HMM states to zero variance
        feats = [body_frame_wrists(np.asarray(c, dtype=np.float64)) for c in clips]
        feats = [f + rng.normal(0, 1e-3, f.shape) for f in feats]
        X = np.concatenate(feats)
        if len(X) < n_states * 5:
            raise HumanModelError(f"{len(X)} frames are too few to fit {n_states} HMM states")
        # Dirichlet priors > 1 keep every transition row and the start distribution non-degenerate
        hmm = GaussianHMM(n_components=n_states, covariance_type="diag", n_iter=n_iter, random_state=seed,
                          min_covar=1e-4, transmat_prior=2.0, startprob_prior=2.0)
        lengths = [len(f) for f in feats]
        hmm.fit(X, lengths=lengths)
        # states EM left (nearly) empty keep their initial, meaningless parameters: drop them
        occupancy = hmm.predict_proba(X, lengths=lengths).sum(axis=0)
        keep = occupancy > max(0.01 * len(X), 2.0)
        if keep.sum() < 2:
            raise HumanModelError(f"HMM fit left {int(keep.sum())} populated state(s); give more varied clips")
        cov = np.asarray(hmm.covars_)  # hmmlearn expands "diag" to full (K, 6, 6) matrices
        cov = np.array([np.diag(c) for c in cov]) if cov.ndim == 3 else cov
        A = np.asarray(hmm.transmat_)[np.ix_(keep, keep)]
        start = np.asarray(hmm.startprob_)[keep] + 1e-6
        return cls(np.asarray(hmm.means_)[keep], cov[keep], A / A.sum(axis=1, keepdims=True), start / start.sum(),
                   fps, {"frames": len(X), "clips": len(clips), "states_fitted": n_states,
                         "states_kept": int(keep.sum()), "log_likelihood": float(hmm.score(X, lengths=lengths))})

    @property
    def n_states(self) -> int:
        return len(self.means)

    def log_likelihood_per_frame(self, clips: list[np.ndarray]) -> float:
        """Mean log-likelihood per frame of world clips ``(T, 17, 3)`` under this model (higher = better fit)."""
        from hmmlearn.hmm import GaussianHMM

        hmm = GaussianHMM(n_components=self.n_states, covariance_type="diag")
        hmm.n_features = self.means.shape[1]
        hmm.startprob_, hmm.transmat_ = self.startprob, self.transmat
        hmm.means_, hmm.covars_ = self.means, self.covars
        feats = [body_frame_wrists(np.asarray(c, dtype=np.float64)) for c in clips]
        X = np.concatenate(feats)
        return float(hmm.score(X, lengths=[len(f) for f in feats])) / len(X)

    def save(self, path: str | Path) -> None:
        """Write an npz with the model's arrays."""
        np.savez(path, means=self.means, covars=self.covars, transmat=self.transmat, startprob=self.startprob,
                 fps=self.fps)

    @classmethod
    def load(cls, path: str | Path) -> WorkerHMM:
        """Read a model written by :meth:`save`; errors name the file and the missing key."""
        try:
            with np.load(path) as z:
                return cls(z["means"], z["covars"], z["transmat"], z["startprob"], float(z["fps"]))
        except (OSError, KeyError, ValueError) as e:
            raise HumanModelError(f"{path}: not a worker HMM file ({e})") from None

    def jump_chain(self) -> np.ndarray:
        """Transitions between *different* states (self-loops removed, rows normalised), ``(K, K)``."""
        A = self.transmat.copy()
        np.fill_diagonal(A, 0.0)
        rows = A.sum(axis=1, keepdims=True)
        K = self.n_states
        return np.where(rows > 1e-12, A / np.maximum(rows, 1e-12), (1 - np.eye(K)) / max(K - 1, 1))

    def mean_dwell_s(self) -> np.ndarray:
        """Expected time spent in each state per visit, seconds (geometric, 1 / (1 - a_ii) frames)."""
        return 1.0 / np.maximum(1.0 - np.diag(self.transmat), 1e-3) / self.fps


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
        self._rng = np.random.default_rng(0)
        self.skeleton = self.base.copy()
        self._posed: np.ndarray | None = None

    # body frame -> world for wrist targets
    def _to_world(self, feat6: np.ndarray) -> np.ndarray:
        c, s = self.facing
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return feat6.reshape(2, 3) @ R.T + self.base[J["pelvis"]]

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        self._rng = rng
        self._posed = None
        self._state = int(rng.choice(self.hmm.n_states, p=self.hmm.startprob / self.hmm.startprob.sum()))
        self._wrists = self._target_for(self._state)
        self._new_segment()
        self._pause = 0.0
        return self._pose()

    def _target_for(self, k: int) -> np.ndarray:
        spread = 2.0 * (1.0 - self.cfg.predictability)
        feat = self.hmm.means[k] + self._rng.normal(size=6) * np.sqrt(self.hmm.covars[k]) * spread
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
        delta = self._target - self._wrists
        dist = np.sqrt((delta * delta).sum(axis=1))
        moving = dist.max() > 1e-3
        if moving:
            if cfg.stop_and_go and rng.random() < cfg.pause_rate_hz * dt:
                self._pause = float(rng.uniform(*cfg.pause_s))
                return self._pose()
            step = np.minimum(dist, self._speed * dt)
            self._wrists = self._wrists + delta * (step / np.maximum(dist, 1e-9))[:, None]
            # erratic workers change their mind mid-motion
            if rng.random() < (1 - cfg.predictability) * 0.5 * dt:
                self._advance()
        else:
            self._dwell -= dt
            if self._dwell <= 0:
                self._advance()
        return self._pose()

    def _advance(self) -> None:
        self._state = int(self._rng.choice(self.hmm.n_states, p=self.jump[self._state]))
        self._new_segment()

    def _pose(self) -> np.ndarray:
        if self._posed is not None and np.array_equal(self._posed, self._wrists):
            return self.skeleton  # standing still: same pose as last step
        sk = self.base.copy()
        for i, (s, e, w, upper, fore) in enumerate(self._arm):
            sk[e], sk[w] = _two_link(self.base[s], self._wrists[i], upper, fore, self._poles[i])
        self.skeleton, self._posed = sk, self._wrists.copy()
        return sk


# ------------------------------------------------- procedural reach clips --

def reach_clip(targets_body: np.ndarray, hand: str = "r", seconds_per_move: float = 2.5, hold_s: float = 1.0,
               fps: float = FPS_CLIP, stature: float = 1.70) -> np.ndarray:
    """A standing worker reaching one hand through ``targets_body (N, 3)`` and back to rest.

    Targets are wrist positions in the body frame (x front, y left, z up, metres
    from the floor under the pelvis). Minimum-jerk moves, then a hold; the other
    arm hangs. Returns ``(T, 17, 3)`` with the floor at z = 0, facing +x, at the origin
    (:func:`place_clip` puts it in the cell). Used for tests and as the default
    worker when no recorded motion is given.
    """
    base = standing_skeleton(stature, np.zeros(2), np.array([1.0, 0.0]), 0.0)
    s, e, w = (J[f"{hand}_shoulder"], J[f"{hand}_elbow"], J[f"{hand}_wrist"])
    upper = float(np.linalg.norm(base[e] - base[s]))
    fore = float(np.linalg.norm(base[w] - base[e]))
    rest = base[w].copy()
    waypoints = [rest, *np.asarray(targets_body, dtype=np.float64), rest]
    frames = []
    n_move, n_hold = max(int(seconds_per_move * fps), 2), int(hold_s * fps)
    side = base[s] - base[J["thorax"]]
    for p0, p1 in itertools.pairwise(waypoints):
        tau = np.linspace(0, 1, n_move, endpoint=False)
        blend = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        for b in np.concatenate([blend, np.ones(n_hold)]):
            sk = base.copy()
            sk[e], sk[w] = two_link_elbow(base[s], p0 + (p1 - p0) * b, upper, fore,
                                          side * 2.0 + np.array([-0.2, 0.0, -1.0]))
            frames.append(sk)
    return np.asarray(frames, dtype=np.float32)


def default_reach_clips(rng: np.random.Generator | None = None, n: int = 4) -> list[np.ndarray]:
    """Procedural reaching clips into the shared workspace (both hands), placed in the cell.

    Reach targets are 0.15-0.35 m in front of the pelvis at bench height, so the
    hands enter the robot's workspace; the worker stands at :data:`HUMAN_STAND_XY`.
    """
    rng = rng or np.random.default_rng(0)
    pelvis_h = 0.53 * 1.70
    clips = []
    for i in range(n):
        hand = "r" if i % 2 == 0 else "l"
        side = -1.0 if hand == "r" else 1.0
        t = np.stack([rng.uniform(0.15, 0.35, 3), side * rng.uniform(0.0, 0.25, 3),
                      -FLOOR_Z + rng.uniform(0.03, 0.15, 3)], axis=1)
        t[:, 2] = np.minimum(t[:, 2], pelvis_h + 0.35)
        clips.append(place_clip(reach_clip(t, hand=hand)))
    return clips
