"""A 2D keypoint-detector noise model: turns exact projections into realistic detections.

Per camera view ``(T, 17, 2)`` pixels -> ``(T, 17, 3)`` pixels + confidence:

* jitter: white Gaussian noise plus a slowly varying bias (AR(1)), both
  growing with the joint's image speed (motion blur) and larger for wrists
  and ankles, scaled with the person's size in the image;
* dropped joints: short bursts per joint with confidence 0 and coordinates
  0 (the OpenPose convention for "not detected");
* left/right swaps: short episodes in which an arm pair, a leg pair or the
  whole body is mirrored, with lowered confidence;
* confidence: high when the error is small, falling with the error.

The parameters are chosen to resemble a CPN/HRNet detector on Human3.6M
(on a 1000-pixel image: median error about 4.5 px, mean about 5 px, more on fast limbs;
measured on `hdt data synth --detections` output).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdt_service.skeleton.layouts import H36M17

_JOINT_SCALE = np.ones(17)
for _name, _k in (("l_wrist", 1.8), ("r_wrist", 1.8), ("l_ankle", 1.4), ("r_ankle", 1.4),
                  ("l_elbow", 1.3), ("r_elbow", 1.3), ("l_knee", 1.2), ("r_knee", 1.2),
                  ("pelvis", 1.3), ("spine", 1.5), ("head", 1.2)):
    _JOINT_SCALE[H36M17.index(_name)] = _k

_SWAP_GROUPS = {
    "arms": ((11, 12, 13), (14, 15, 16)),
    "legs": ((4, 5, 6), (1, 2, 3)),
}


@dataclass(frozen=True)
class DetectorNoise:
    """Knobs of the detector model (fractions of the person's image height unless stated).

    Attributes:
        jitter: white-noise standard deviation.
        bias: standard deviation of the slowly varying bias; ``bias_rho`` its per-frame correlation.
        blur: extra standard deviation per pixel/frame of image speed.
        drop_rate_hz: dropout bursts per joint and second; ``drop_frames`` mean burst length.
        swap_rate_hz: left/right swap episodes per second; ``swap_frames`` mean episode length.
    """

    jitter: float = 0.005
    bias: float = 0.008
    bias_rho: float = 0.95
    blur: float = 0.08
    drop_rate_hz: float = 0.03
    drop_frames: float = 6.0
    swap_rate_hz: float = 0.05
    swap_frames: float = 8.0
    fps: float = 50.0


def _bursts(rng: np.random.Generator, shape: tuple[int, int], rate: float | np.ndarray, mean_len: float) -> np.ndarray:
    """Boolean ``(T, K)`` mask of bursts starting at ``rate`` per frame with geometric lengths."""
    mask = np.zeros(shape, dtype=bool)
    starts = np.argwhere(rng.random(shape) < rate)
    lengths = rng.geometric(1.0 / mean_len, size=len(starts))
    for (f, j), L in zip(starts, lengths, strict=True):
        mask[f : f + L, j] = True
    return mask


def detect(pixels: np.ndarray, rng: np.random.Generator, noise: DetectorNoise | None = None) -> np.ndarray:
    """Simulated detections of one view: ``(T, 17, 2)`` exact pixels -> ``(T, 17, 3)`` pixels + confidence."""
    cfg = noise or DetectorNoise()
    px = np.asarray(pixels, dtype=np.float64)
    n = px.shape[0]
    size = float(np.median(np.ptp(px[..., 1], axis=1)))  # person height in the image, pixels
    speed = np.zeros((n, 17))
    speed[1:] = np.linalg.norm(np.diff(px, axis=0), axis=-1)
    sigma = (cfg.jitter * size * _JOINT_SCALE)[None, :] + cfg.blur * speed  # (T, 17)
    white = rng.normal(size=(n, 17, 2)) * sigma[..., None]
    bias = np.zeros((n, 17, 2))
    eps = rng.normal(size=(n, 17, 2)) * cfg.bias * size * _JOINT_SCALE[None, :, None]
    bias[0] = eps[0]
    a = cfg.bias_rho
    for f in range(1, n):  # AR(1); a loop over frames only
        bias[f] = a * bias[f - 1] + np.sqrt(1 - a * a) * eps[f]
    err = white + bias
    out = px + err

    # Left/right confusions: the detector reports the mirrored joints.
    swap = _bursts(rng, (n, 1), cfg.swap_rate_hz / cfg.fps, cfg.swap_frames)[:, 0]
    swapped = np.zeros((n, 17), dtype=bool)
    if swap.any():
        kinds = rng.choice(["arms", "legs", "all"], size=n, p=[0.4, 0.4, 0.2])
        for f in np.flatnonzero(swap):
            groups = list(_SWAP_GROUPS.values()) if kinds[f] == "all" else [_SWAP_GROUPS[kinds[f]]]
            for left, right in groups:
                out[f, list(left) + list(right)] = out[f, list(right) + list(left)]
                swapped[f, list(left) + list(right)] = True

    rel = np.linalg.norm(err, axis=-1) / (sigma + 1e-9)
    conf = 0.97 - 0.12 * np.clip(rel - 1.0, 0.0, 4.0) - 2.0 * cfg.blur * speed / max(size, 1.0) * 10
    conf = conf + rng.normal(0.0, 0.02, conf.shape)
    conf[swapped] *= rng.uniform(0.4, 0.75, swapped.sum())
    conf = np.clip(conf, 0.05, 1.0)

    drop = _bursts(rng, (n, 17), cfg.drop_rate_hz * _JOINT_SCALE / cfg.fps, cfg.drop_frames)
    out[drop] = 0.0
    conf[drop] = 0.0
    return np.concatenate([out, conf[..., None]], axis=-1).astype(np.float32)


def drop_and_jitter(detections: np.ndarray, rng: np.random.Generator, drop: float = 0.2,
                    jitter_px: float = 3.0) -> np.ndarray:
    """Independent per-joint corruption: ``(..., 17, 3)`` pixels + confidence -> a corrupted copy.

    Each joint is dropped (``(0, 0)``, confidence 0: the OpenPose/COCO convention) with probability
    ``drop`` and otherwise moved by Gaussian noise of ``jitter_px`` pixels per axis. This is the
    stress test of issue 14's target ("20 % of the joints dropped at random and 3 px of jitter"),
    simpler than :func:`detect`: no bursts, no swaps, no correlation.
    """
    out = np.array(detections, dtype=np.float64, copy=True)
    out[..., :2] += rng.normal(0.0, jitter_px, out[..., :2].shape)
    gone = rng.random(out.shape[:-1]) < drop
    out[gone] = 0.0
    return out.astype(np.float32)


@dataclass(frozen=True)
class FalseDetections:
    """Spurious people a detector reports (clutter, reflections, a coat on a hook).

    Attributes:
        rate_hz: new ghosts per second.
        mean_frames: mean lifetime of a ghost in frames (geometric).
        conf_range: its joints' confidence, uniform in this range (ghosts are weak).
        drop: fraction of its joints missing.
        scale_range: its size as a fraction of the image height.
    """

    rate_hz: float = 0.5
    mean_frames: float = 3.0
    conf_range: tuple[float, float] = (0.1, 0.5)
    drop: float = 0.4
    scale_range: tuple[float, float] = (0.15, 0.5)


# A standing H36M-17 figure in a unit box (x right, y down; height 1), the shape of a ghost.
_GHOST = np.array([
    [0.0, 0.5], [-0.07, 0.5], [-0.07, 0.75], [-0.07, 1.0], [0.07, 0.5], [0.07, 0.75], [0.07, 1.0],
    [0.0, 0.37], [0.0, 0.22], [0.0, 0.12], [0.0, 0.03], [0.12, 0.22], [0.16, 0.37], [0.18, 0.5],
    [-0.12, 0.22], [-0.16, 0.37], [-0.18, 0.5],
])


def add_false_detections(frames: list[np.ndarray], rng: np.random.Generator, cfg: FalseDetections,
                         res: tuple[int, int], fps: float = 50.0) -> list[np.ndarray]:
    """Append ghost people to per-frame detections ``[(P, 17, 3), ...]`` (pixels + confidence).

    A ghost is born at a random place in the ``res = (width, height)`` image at ``cfg.rate_hz``,
    lives a geometric number of frames while drifting a little, and has weak, partly missing joints.
    Returns new arrays; the real people keep their rows at the front.
    """
    w, h = res
    out = [np.asarray(f, dtype=np.float64).reshape(-1, 17, 3) for f in frames]
    starts = np.flatnonzero(rng.random(len(out)) < cfg.rate_hz / fps)
    for f0 in starts:
        life = int(rng.geometric(1.0 / max(cfg.mean_frames, 1.0)))
        size = rng.uniform(*cfg.scale_range) * h
        centre = rng.uniform([0.1 * w, 0.1 * h], [0.9 * w, 0.9 * h])
        drift = rng.normal(0.0, 0.01 * size, 2)
        for f in range(f0, min(f0 + life, len(out))):
            g = np.zeros((17, 3))
            g[:, :2] = centre + drift * (f - f0) + (_GHOST - [0.0, 0.5]) * size + rng.normal(0, 0.02 * size, (17, 2))
            g[:, 2] = rng.uniform(*cfg.conf_range, 17)
            g[rng.random(17) < cfg.drop] = 0.0
            out[f] = np.concatenate([out[f], g[None]], axis=0)
    return out
