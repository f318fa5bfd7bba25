"""Several people in one camera: stable track ids, and the joints a detector missed for a moment.

:class:`Tracker` assigns each frame's detections to tracks by 2D distance, with the Hungarian
method (:func:`scipy.optimize.linear_sum_assignment`):

* cost of (track, detection): the mean pixel distance over the joints both have, between the
  detection and the track's constant-velocity prediction (or its last position, whichever is
  nearer), divided by the person's image size (so the gate means the same near and far).
  Pairs costing more than ``gate`` are never made.
* birth: an unmatched detection opens a *tentative* track; it is confirmed, and gets an id, after
  ``birth_frames`` consecutive matched frames (a ghost that flickers for a frame or two never
  becomes a person). A tentative track that misses a frame is dropped.
* death: a confirmed track unmatched for ``lost_after_s`` (source time) ends. A person who comes
  back after that gets a new id; within it they get their old one back.
* detections with fewer than ``min_joints`` detected joints are ignored (and counted).

:class:`JointFiller` fills a track's missing joints (the :mod:`~.lifter.masking` convention
decides what is missing) by holding the joint's last observed position, at lowered confidence,
for up to ``fill_limit_s``; beyond that the joint is reported missing. The service is causal,
so it holds rather than interpolates (interpolation would need the joint's future).

Pure computation, no I/O: the service feeds it frames and timestamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from hdt_service.perception.lifter.masking import CONF_MIN, missing_joints

NS = 1_000_000_000
_NEVER = 1e6  # cost of an impossible pair inside the assignment matrix (gated out afterwards)
PREDICT_MAX_S = 0.2
"""A track's constant-velocity prediction reaches at most this far (a person unseen longer is
looked for where last seen and along 0.2 s of their motion)."""


@dataclass(frozen=True)
class TrackerConfig:
    """Knobs of :class:`Tracker`.

    Attributes:
        gate: largest matching cost: mean joint distance / person image size (0.5 = half a body).
        birth_frames: consecutive matched frames before a new track is confirmed and published.
        lost_after_s: seconds (source time) without a match after which a track ends.
        min_joints: detections with fewer detected joints are ignored.
        min_common: fewest joints a track and a detection must share to be compared.
        conf_min: confidence below which a joint counts as missing (the masking convention).
    """

    gate: float = 0.5
    birth_frames: int = 3
    lost_after_s: float = 1.0
    min_joints: int = 6
    min_common: int = 4
    conf_min: float = CONF_MIN


@dataclass
class Track:
    """One person in one camera.

    Attributes:
        id: the published track id (``""`` while tentative).
        keypoints: ``(17, 3)`` last known pixels + confidence (missing joints keep older positions).
        velocity: ``(17, 2)`` pixels per second (constant-velocity prediction).
        seen: ``(17,)`` bool, which joints have ever been observed.
        last_t_ns: time of the last matched frame.
        hits: matched frames so far.
    """

    id: str
    keypoints: np.ndarray
    velocity: np.ndarray
    seen: np.ndarray
    last_t_ns: int
    hits: int = 1
    confirmed: bool = False

    def predict(self, t_ns: int) -> np.ndarray:
        """``(17, 2)`` predicted pixels at ``t_ns`` (constant velocity, at most ``PREDICT_MAX_S`` ahead)."""
        dt = min((t_ns - self.last_t_ns) / NS, PREDICT_MAX_S)
        return self.keypoints[:, :2] + self.velocity * dt


@dataclass
class TrackUpdate:
    """What one frame did: matched ``(track, detection (17, 3))`` pairs of confirmed tracks (in id order),
    tracks confirmed by it (their ids), and tracks it ended."""

    matched: list[tuple[Track, np.ndarray]] = field(default_factory=list)
    born: list[str] = field(default_factory=list)
    ended: list[Track] = field(default_factory=list)
    ignored: int = 0


def _size(points: np.ndarray, valid: np.ndarray) -> float:
    """Image size of a person, pixels: the larger side of the detected joints' bounding box (>= 1)."""
    p = points[valid, :2]
    return max(float(np.ptp(p, axis=0).max()), 1.0) if len(p) >= 2 else 1.0


class Tracker:
    """Multi-person 2D tracker of one camera (see the module docstring)."""

    def __init__(self, config: TrackerConfig | None = None, first_id: int = 0) -> None:
        self.config = config or TrackerConfig()
        self.tracks: list[Track] = []
        self._next = first_id

    def update(self, t_ns: int, people: np.ndarray) -> TrackUpdate:
        """Assign ``people (P, 17, 3)`` pixels + confidence at ``t_ns`` to tracks; see :class:`TrackUpdate`."""
        cfg = self.config
        out = TrackUpdate()
        dets = np.asarray(people, dtype=np.float64).reshape(-1, 17, 3)
        valid = ~missing_joints(dets, cfg.conf_min)  # (P, 17)
        keep = valid.sum(axis=1) >= cfg.min_joints
        out.ignored = int((~keep).sum())
        dets, valid = dets[keep], valid[keep]

        rows, cols = self._assign(t_ns, dets, valid)
        survivors: list[Track] = []
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            tr = self.tracks[r]
            self._absorb(tr, t_ns, dets[c], valid[c])
            survivors.append(tr)
            if not tr.confirmed and tr.hits >= cfg.birth_frames:
                self._confirm(tr, out)
            if tr.confirmed:
                out.matched.append((tr, dets[c]))
        matched = set(rows.tolist())
        for i, tr in enumerate(self.tracks):
            if i in matched or not tr.confirmed:
                continue  # an unmatched tentative track is dropped: birth needs consecutive frames
            (survivors if (t_ns - tr.last_t_ns) / NS <= cfg.lost_after_s else out.ended).append(tr)
        used = set(cols.tolist())
        for c in range(len(dets)):
            if c not in used:
                tr = Track("", dets[c].copy(), np.zeros((17, 2)), valid[c].copy(), t_ns)
                survivors.append(tr)
                if cfg.birth_frames <= 1:
                    self._confirm(tr, out)
                    out.matched.append((tr, dets[c]))
        self.tracks = survivors
        out.matched.sort(key=lambda m: int(m[0].id))
        return out

    def _confirm(self, tr: Track, out: TrackUpdate) -> None:
        tr.confirmed, tr.id = True, str(self._next)
        self._next += 1
        out.born.append(tr.id)

    def expire(self, t_ns: int) -> list[Track]:
        """End (and return) every track unmatched for more than ``lost_after_s`` at ``t_ns``."""
        lost = [t for t in self.tracks if (t_ns - t.last_t_ns) / NS > self.config.lost_after_s]
        self.tracks = [t for t in self.tracks if t not in lost]
        return [t for t in lost if t.confirmed]

    # -- internals ----------------------------------------------------
    def _assign(self, t_ns: int, dets: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hungarian assignment of tracks (rows) to detections (columns) within the gate."""
        if not self.tracks or not len(dets):
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
        cost = np.full((len(self.tracks), len(dets)), _NEVER)
        for i, tr in enumerate(self.tracks):
            common = tr.seen[None, :] & valid  # (P, 17)
            n = common.sum(axis=1)
            size = max(_size(tr.keypoints, tr.seen), 1.0)
            c = np.full(len(dets), np.inf)
            # the better of "moved on at its velocity" and "stayed": a velocity from jittery
            # detections must not throw a standing person out of their own gate
            for pred in (tr.predict(t_ns), tr.keypoints[:, :2]):
                d = np.linalg.norm(dets[..., :2] - pred[None], axis=-1)  # (P, 17)
                with np.errstate(invalid="ignore", divide="ignore"):
                    c = np.fmin(c, (d * common).sum(axis=1) / n / size)
            ok = (n >= self.config.min_common) & (c <= self.config.gate)
            cost[i, ok] = c[ok]
        rows, cols = linear_sum_assignment(cost)
        good = cost[rows, cols] < _NEVER
        return rows[good], cols[good]

    @staticmethod
    def _absorb(tr: Track, t_ns: int, det: np.ndarray, valid: np.ndarray) -> None:
        """Update a matched track with its detection: positions, velocity (smoothed), last time."""
        dt = (t_ns - tr.last_t_ns) / NS
        both = valid & tr.seen
        if dt > 0 and both.any():
            v = (det[both, :2] - tr.keypoints[both, :2]) / dt
            tr.velocity[both] = 0.5 * tr.velocity[both] + 0.5 * v
        tr.keypoints[valid] = det[valid]
        tr.seen |= valid
        tr.last_t_ns = t_ns
        tr.hits += 1


@dataclass(frozen=True)
class Filled:
    """One frame of a track after :meth:`JointFiller.fill`.

    Attributes:
        keypoints: ``(17, 3)`` pixels + confidence; a joint held from the past has its last
            position and a lowered confidence; a missing joint is ``(0, 0, 0)``.
        held: ``(17,)`` bool, joints filled from the past.
        missing: ``(17,)`` bool, joints neither observed nor fillable (beyond the limit).
    """

    keypoints: np.ndarray
    held: np.ndarray
    missing: np.ndarray


class JointFiller:
    """Hold a track's missing joints for up to ``fill_limit_s``, then report them missing.

    Args:
        fill_limit_s: longest gap (seconds since the joint was last observed) that is filled;
            0 disables filling (every undetected joint is reported missing).
        hold_confidence: a held joint's confidence is its last observed one times this.
        conf_min: confidence below which a joint counts as missing (the masking convention).
    """

    def __init__(self, fill_limit_s: float = 0.1, hold_confidence: float = 0.5, conf_min: float = CONF_MIN) -> None:
        if fill_limit_s < 0:
            raise ValueError(f"fill_limit_s must be >= 0 seconds, got {fill_limit_s}")
        self.fill_limit_s, self.hold_confidence, self.conf_min = fill_limit_s, hold_confidence, conf_min
        self.last = np.zeros((17, 3))
        self.last_t = np.full(17, -1, dtype=np.int64)  # ns of the last observation; -1 = never

    def fill(self, t_ns: int, keypoints: np.ndarray) -> Filled:
        """Fill ``keypoints (17, 3)`` pixels + confidence observed at ``t_ns``; see :class:`Filled`."""
        kp = np.array(keypoints, dtype=np.float64, copy=True)
        gone = missing_joints(kp, self.conf_min)
        seen = ~gone
        self.last[seen] = kp[seen]
        self.last_t[seen] = t_ns
        age = (t_ns - self.last_t) / NS
        held = gone & (self.last_t >= 0) & (age <= self.fill_limit_s) & (self.fill_limit_s > 0)
        kp[held, :2] = self.last[held, :2]
        kp[held, 2] = np.maximum(self.last[held, 2] * self.hold_confidence, self.conf_min)
        missing = gone & ~held
        kp[missing] = 0.0
        return Filled(kp, held, missing)
