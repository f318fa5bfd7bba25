"""Human3.6M-format evaluation of 3D poses (``hdt eval h36m``): pure computation.

Semantics follow VideoPose3D's ``evaluate``:

* every error is root-relative (pelvis = joint 0 of H36M-17), computed in float64;
* P1 = MPJPE, P2 = P-MPJPE (per-frame similarity Procrustes, reflections
  excluded), N-MPJPE (per-frame optimal scale), MPJVE (error of the
  first time-difference, metres per frame at the file's rate);
* actions are grouped by the name before the first space; an action's value
  is the mean over all its frames across subjects (and cameras); MPJVE of a
  clip is its mean velocity error weighted by the clip's frame count, as
  VideoPose3D weights it;
* ``mean`` is the unweighted mean over action groups.

Two sources of predictions: a predictions file in the world frame of the 3D
file (:func:`score_predictions`), or a lifter run on each camera's 2D and
scored in that camera's frame (:func:`score_lifter`). File reading and
report writing live in :mod:`hdt_service.eval.report` and the CLI.
"""

from __future__ import annotations

import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from hdt_service.data.h36m import Dataset2D, Positions3D, check_pairing
from hdt_service.metrics.pose import action_group, aggregate_by_action, mpjpe, mpjve, n_mpjpe, p_mpjpe
from hdt_service.perception.lifter.masking import missing_joints
from hdt_service.perception.lifter.pose_prior import PosePrior
from hdt_service.perception.lifter.pose_prior import lifter_input as prior_input
from hdt_service.skeleton.camera import CameraRig, cameras_for, normalize_screen

METRICS = ("p1_mm", "p2_mm", "n_mpjpe_mm", "mpjve_mm")


class EvalError(ValueError):
    """Inputs that cannot be scored together; the message names file, subject, action and what."""


class SequenceLifter(Protocol):
    """What :func:`score_lifter` needs of a lifter."""

    def predict_sequence(self, keypoints: np.ndarray) -> np.ndarray:
        """``(T, 17, 3)`` normalised screen x, y + confidence -> ``(T, 17, 3)`` root-relative camera metres."""
        ...


@dataclass(frozen=True)
class ClipErrors:
    """Per-frame errors of one clip (one subject, action and camera), metres.

    Attributes:
        p1, p2, n_mpjpe: ``(T,)`` MPJPE, P-MPJPE, N-MPJPE per frame.
        mpjve: mean velocity error of the clip (metres per frame), NaN for a 1-frame clip.
    """

    subject: str
    action: str
    camera: int | None
    p1: np.ndarray
    p2: np.ndarray
    n_mpjpe: np.ndarray
    mpjve: float

    @property
    def frames(self) -> int:
        return int(self.p1.shape[0])


@dataclass(frozen=True)
class ActionScore:
    """Errors of one action group, millimetres; ``frames`` counts frames over subjects (and cameras)."""

    p1_mm: float
    p2_mm: float
    n_mpjpe_mm: float
    mpjve_mm: float
    frames: int


@dataclass
class EvalResult:
    """Per-action scores, their mean over actions (mm) and a description of the inputs."""

    per_action: dict[str, ActionScore]
    mean: dict[str, float]
    inputs: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The ``results.json`` layout."""
        return {
            "per_action": {a: vars(s).copy() for a, s in self.per_action.items()},
            "mean": dict(self.mean),
            "inputs": dict(self.inputs),
        }


# ------------------------------------------------------------- metrics --


def clip_errors(pred: np.ndarray, target: np.ndarray, subject: str, action: str, camera: int | None = None
                ) -> ClipErrors:
    """Errors of ``pred`` vs ``target``, both ``(T, 17, 3)`` metres in one frame (root-relative inside)."""
    p = np.asarray(pred, dtype=np.float64)
    t = np.asarray(target, dtype=np.float64)
    p = p - p[:, :1]
    t = t - t[:, :1]
    vel = float(mpjve(p, t).mean()) if p.shape[0] > 1 else float("nan")
    return ClipErrors(subject, action, camera, mpjpe(p, t), p_mpjpe(p, t), n_mpjpe(p, t), vel)


def aggregate(clips: Iterable[ClipErrors]) -> tuple[dict[str, ActionScore], dict[str, float]]:
    """Per action group (mean over frames) and the mean over groups, in millimetres."""
    clips = list(clips)
    if not clips:
        raise EvalError("nothing to evaluate: no clips")
    per: dict[str, dict[str, tuple[float, int]]] = {}
    for key, attr in (("p1_mm", "p1"), ("p2_mm", "p2"), ("n_mpjpe_mm", "n_mpjpe")):
        per[key], _ = aggregate_by_action((c.action, getattr(c, attr)) for c in clips)
    # MPJVE: clip means weighted by frame count (VideoPose3D), clips of one frame excluded.
    vel_sum: dict[str, float] = defaultdict(float)
    vel_n: dict[str, int] = defaultdict(int)
    for c in clips:
        if np.isfinite(c.mpjve):
            vel_sum[action_group(c.action)] += c.mpjve * c.frames
            vel_n[action_group(c.action)] += c.frames
    per_action = {}
    for a, (p1, frames) in per["p1_mm"].items():
        vel = vel_sum[a] / vel_n[a] if vel_n[a] else float("nan")
        per_action[a] = ActionScore(
            p1_mm=1000 * p1, p2_mm=1000 * per["p2_mm"][a][0], n_mpjpe_mm=1000 * per["n_mpjpe_mm"][a][0],
            mpjve_mm=1000 * vel, frames=frames,
        )
    mean = {m: float(np.mean([getattr(s, m) for s in per_action.values()])) for m in METRICS}
    return per_action, mean


# ----------------------------------------------------------- validation --


def check_subjects(gt: Positions3D, subjects: Sequence[str], path_3d: str) -> None:
    """Every selected subject is in the ground truth."""
    for s in subjects:
        if s not in gt:
            raise EvalError(f"{path_3d}: subject {s} not found (has {sorted(gt)})")


def _check_pred(pred: np.ndarray, target: np.ndarray, where: str) -> None:
    if pred.ndim != 3 or pred.shape[1:] != (17, 3):
        raise EvalError(f"{where}: expected shape (T, 17, 3), got {pred.shape}")
    if pred.shape[0] != target.shape[0]:
        raise EvalError(f"{where}: {pred.shape[0]} frames but the ground truth has {target.shape[0]}")
    if not np.isfinite(pred).all():
        f, j = np.argwhere(~np.isfinite(pred))[0][:2]
        raise EvalError(f"{where}: NaN or infinity at frame {f}, joint {j}")


SCALE_RATIO_LIMIT = 100.0
"""Predictions whose size differs from the ground truth's by more than this factor are refused (units)."""


def _spread_m(poses: np.ndarray) -> float:
    """Median distance of the joints from the pelvis, ``poses (T, 17, 3)`` (metres if the file is in metres)."""
    p = np.asarray(poses, dtype=np.float64)
    return float(np.median(np.linalg.norm(p - p[:, :1], axis=-1)[:, 1:]))


def check_units(pred: np.ndarray, target: np.ndarray, where: str) -> None:
    """Refuse predictions ~1000x (or 1/1000x) the ground truth's size: millimetres scored against metres."""
    ps, ts = _spread_m(pred), _spread_m(target)
    if ps == 0 or ts == 0:
        return  # a degenerate (all-root) pose has no size to compare
    ratio = ps / ts
    if ratio > SCALE_RATIO_LIMIT or ratio < 1 / SCALE_RATIO_LIMIT:
        unit = "millimetres" if ratio > 1 else "kilometres (or the ground truth in millimetres)"
        factor = f"{ratio:,.0f} times" if ratio > 1 else f"1/{1 / ratio:,.0f} of"
        raise EvalError(f"{where}: predictions are {factor} the ground truth's size (median joint distance "
                        f"from the pelvis {ps:.3g} vs {ts:.3g}): in {unit}? Both files must be in metres")


# -------------------------------------------------------------- scoring --


def score_predictions(
    gt: Positions3D, pred: Positions3D, subjects: Sequence[str], path_3d: str = "data-3d",
    path_pred: str = "predictions", progress: bool = False,
) -> list[ClipErrors]:
    """Score world-frame predictions against the 3D ground truth, every action of every selected subject.

    Predictions of subjects or actions that are not selected are ignored.
    """
    check_subjects(gt, subjects, path_3d)
    jobs = []
    for s in subjects:
        if s not in pred:
            raise EvalError(f"{path_pred}: subject {s} missing (has {sorted(pred)})")
        for a in sorted(gt[s]):
            if a not in pred[s]:
                raise EvalError(f"{path_pred}: subject {s}: action {a!r} missing (in {path_3d})")
            where = f"{path_pred}: subject {s}, action {a!r}"
            _check_pred(pred[s][a], gt[s][a], where)
            check_units(pred[s][a], gt[s][a], where)
            jobs.append((s, a))
    return [clip_errors(pred[s][a], gt[s][a], s, a)
            for s, a in tqdm(jobs, desc="eval", unit="clip", disable=not progress)]


@dataclass(frozen=True)
class Noise2D:
    """Detector-style noise on the 2D before lifting (``hdt eval h36m --noise``), seeded per clip.

    Attributes:
        drop: fraction of joints (per joint and frame) missed, written the OpenPose / COCO way
            (x = y = 0, confidence 0) and then masked as every lifter input is (``mask_missing``).
        jitter: std of Gaussian pixel noise on x and y.
        swap: probability per frame and limb (arm, leg) of a left/right swap.
        seed: with the subject, action and camera, seeds each clip's noise (so a clip's noise does not
            depend on which other clips are scored).
    """

    drop: float = 0.0
    jitter: float = 0.0
    swap: float = 0.0
    seed: int = 0

    def describe(self) -> str:
        return (f"detector noise: {self.drop:.0%} of joints dropped (x = y = 0, confidence 0, then masked), "
                f"{self.jitter:g} px Gaussian jitter, left/right swap probability {self.swap:g} per limb and frame, "
                f"seed {self.seed}")

    def apply(self, pixels: np.ndarray, subject: str, action: str, camera: int) -> np.ndarray:
        """``(T, 17, 3)`` pixels + confidence with this noise (the clip's own seeded draw)."""
        from hdt_service.perception.lifter.data import detector_noise  # torch: only when noise is asked for

        key = [self.seed, zlib.crc32(subject.encode()), zlib.crc32(action.encode()), camera]
        return detector_noise(pixels, np.random.default_rng(key), self.jitter, self.drop, self.swap)


def parse_noise(text: str) -> Noise2D:
    """``"drop=0.2,jitter=3[,swap=0.01][,seed=0]"`` -> :class:`Noise2D`; :class:`EvalError` on a bad field."""
    fields: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        key, eq, val = part.partition("=")
        key = key.strip()
        if not eq or key not in ("drop", "jitter", "swap", "seed"):
            raise EvalError(f"--noise: expected comma-separated drop=F, jitter=PX, swap=P, seed=N; got {part!r}")
        try:
            fields[key] = float(val)
        except ValueError:
            raise EvalError(f"--noise: {key} must be a number, got {val!r}") from None
    for key in ("drop", "swap"):
        if not 0 <= fields.get(key, 0) <= 1:
            raise EvalError(f"--noise: {key} must be in [0, 1], got {fields[key]:g}")
    if fields.get("jitter", 0) < 0:
        raise EvalError(f"--noise: jitter must be >= 0 pixels, got {fields['jitter']:g}")
    seed = fields.get("seed", 0)
    if seed < 0 or seed != int(seed):
        raise EvalError(f"--noise: seed must be a non-negative integer, got {seed:g}")
    return Noise2D(fields.get("drop", 0.0), fields.get("jitter", 0.0), fields.get("swap", 0.0), int(seed))


def with_confidence(keypoints: np.ndarray) -> np.ndarray:
    """``(T, 17, 2|3)`` -> float64 ``(T, 17, 3)``, confidence 1 where the file has none."""
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape[-1] == 2:
        kp = np.concatenate([kp, np.ones(kp.shape[:-1] + (1,))], axis=-1)
    return kp


def lifter_input(keypoints: np.ndarray, res_w: int, res_h: int, pose_prior: PosePrior | None = None) -> np.ndarray:
    """``(T, 17, 2|3)`` pixels -> ``(T, 17, 3)`` normalised screen x, y + confidence (1 where absent).

    Missing joints (confidence below ``masking.CONF_MIN``, the OpenPose / COCO ``0, 0, 0``, NaN) are
    masked with ``mask_missing``, as in training; with ``pose_prior``, then shown where that 2D pose prior
    puts them, as the perception service shows a joint missing for longer than its hold.
    """
    kp = normalize_screen(with_confidence(keypoints), res_w, res_h).astype(np.float32)
    return prior_input(kp, missing_joints(kp), pose_prior)


def score_lifter(
    gt: Positions3D, data_2d: Dataset2D, rig: CameraRig, subjects: Sequence[str], cameras: Sequence[int],
    lifter: SequenceLifter | Callable[[np.ndarray], np.ndarray], path_3d: str = "data-3d",
    path_2d: str = "data-2d", progress: bool = False, noise: Noise2D | None = None,
    pose_prior: PosePrior | None = None,
) -> list[ClipErrors]:
    """Run a lifter on each selected camera's 2D and score it in that camera's frame.

    The target is ``camera.world_to_camera(ground truth)``, root-relative. 2D
    longer than the 3D (VideoPose3D's video vs mocap) is cut to the 3D length.
    ``noise``: detector-style noise on the pixels first (:class:`Noise2D`). ``pose_prior``: missing joints
    shown at that 2D pose prior's estimate instead of masked (:func:`lifter_input`).
    """
    check_subjects(gt, subjects, path_3d)
    check_pairing(gt, data_2d, list(subjects), path_3d, path_2d)
    check_unique_cameras(cameras)
    predict = lifter.predict_sequence if hasattr(lifter, "predict_sequence") else lifter
    jobs = []
    for s in subjects:
        cams = cameras_for(s, rig)
        for a in sorted(gt[s]):
            views = data_2d.positions[s][a]
            for k in cameras:
                if k >= len(cams) or k >= len(views):
                    raise EvalError(f"camera index {k} out of range for subject {s}: "
                                    f"{len(cams)} calibrated cameras, {len(views)} views in {path_2d}")
                jobs.append((s, a, k, cams[k]))
    out = []
    for s, a, k, cam in tqdm(jobs, desc="eval", unit="clip", disable=not progress):
        T = gt[s][a].shape[0]
        px = with_confidence(data_2d.positions[s][a][k][:T])
        if noise is not None:
            px = noise.apply(px, s, a, k)
        kp = lifter_input(px, cam.res_w, cam.res_h, pose_prior)
        pred = np.asarray(predict(kp))
        where = f"lifter output for subject {s}, action {a!r}, camera {k}"
        _check_pred(pred, gt[s][a], where)
        out.append(clip_errors(pred, cam.world_to_camera(gt[s][a].astype(np.float64)), s, a, k))
    return out


def check_unique_cameras(cameras: Sequence[int]) -> None:
    """No camera index is given twice (its frames would be counted twice)."""
    twice = sorted({k for k in cameras if list(cameras).count(k) > 1})
    if twice:
        raise EvalError(f"camera index {twice[0]} given twice in {list(cameras)} (its frames would count twice)")


def check_camera_indices(cameras: Sequence[int], available: int, source: str) -> None:
    """Every index in ``cameras`` is in ``[0, available)``, and none is given twice."""
    check_unique_cameras(cameras)
    for k in cameras:
        if k < 0 or k >= available:
            raise EvalError(f"camera index {k} out of range: {source} has {available} cameras (0..{available - 1})")
