"""3D pose error metrics, in numpy and torch, batched.

Pure functions: this module imports nothing else of hdt, so training,
evaluation and benchmarks all use the same definitions.

Shapes: ``pred`` and ``target`` are ``(..., J, 3)`` in metres; every metric
returns the per-frame error ``(...)`` in metres (average it yourself, or use
:func:`aggregate_by_action`). Root-relative metrics subtract joint ``root``
(the pelvis, 0 in H36M-17) first.

* MPJPE (protocol 1): mean Euclidean joint error after root alignment.
* P-MPJPE (protocol 2): after the similarity (rotation, uniform scale,
  translation) Procrustes alignment that minimises the squared error, per frame.
* N-MPJPE: after the optimal uniform scale of the root-relative prediction.
* MPJVE: mean error of the first time-difference (per frame, along axis -3);
  output has one frame fewer, in metres per frame.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable

import numpy as np
import torch

# ----------------------------------------------------------------- numpy --


def _check(pred: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64)
    t = np.asarray(target, dtype=np.float64)
    if p.shape != t.shape:
        raise ValueError(f"prediction shape {p.shape} != target shape {t.shape}")
    if p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"expected (..., J, 3) arrays, got {p.shape}")
    return p, t


def root_relative(x: np.ndarray, root: int = 0) -> np.ndarray:
    """Subtract joint ``root`` from every joint: ``(..., J, 3)``."""
    x = np.asarray(x)
    return x - x[..., root : root + 1, :]


def mpjpe(pred: np.ndarray, target: np.ndarray, root: int | None = 0) -> np.ndarray:
    """Per-frame MPJPE (protocol 1), metres. ``root=None`` skips root alignment."""
    p, t = _check(pred, target)
    if root is not None:
        p, t = root_relative(p, root), root_relative(t, root)
    return np.linalg.norm(p - t, axis=-1).mean(axis=-1)


def procrustes_align(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Similarity-align ``pred`` to ``target`` per frame (Umeyama): ``(..., J, 3)``.

    Finds s, R (proper rotation), t minimising ``||s R p + t - x||^2`` over joints.
    """
    p, t = _check(pred, target)
    mu_p = p.mean(axis=-2, keepdims=True)
    mu_t = t.mean(axis=-2, keepdims=True)
    p0, t0 = p - mu_p, t - mu_t
    # H = p0^T t0 ; R = V diag(1, 1, d) U^T with d fixing reflections.
    H = np.swapaxes(p0, -1, -2) @ t0
    U, S, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(S.shape)
    D[..., 0] = 1.0
    D[..., 1] = 1.0
    D[..., 2] = d
    R = V @ (D[..., :, None] * np.swapaxes(U, -1, -2))
    var_p = np.sum(p0**2, axis=(-1, -2))
    trace = np.sum(S * D, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(var_p > 0, trace / var_p, 1.0)
    aligned = s[..., None, None] * (p0 @ np.swapaxes(R, -1, -2)) + mu_t
    return aligned


def p_mpjpe(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame P-MPJPE (protocol 2), metres."""
    p, t = _check(pred, target)
    return np.linalg.norm(procrustes_align(p, t) - t, axis=-1).mean(axis=-1)


def n_mpjpe(pred: np.ndarray, target: np.ndarray, root: int = 0) -> np.ndarray:
    """Per-frame N-MPJPE: root-relative, prediction scaled by the optimal factor, metres."""
    p, t = _check(pred, target)
    p, t = root_relative(p, root), root_relative(t, root)
    num = np.sum(p * t, axis=(-1, -2), keepdims=True)
    den = np.sum(p * p, axis=(-1, -2), keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 0, num / den, 1.0)
    return np.linalg.norm(s * p - t, axis=-1).mean(axis=-1)


def mpjve(pred: np.ndarray, target: np.ndarray, root: int | None = 0) -> np.ndarray:
    """Per-frame MPJVE on root-relative poses: ``(..., T-1)`` metres per frame.

    Time is axis -3 (``(..., T, J, 3)``).
    """
    p, t = _check(pred, target)
    if p.ndim < 3:
        raise ValueError(f"MPJVE needs a time axis: expected (..., T, J, 3), got {p.shape}")
    if root is not None:
        p, t = root_relative(p, root), root_relative(t, root)
    vp = np.diff(p, axis=-3)
    vt = np.diff(t, axis=-3)
    return np.linalg.norm(vp - vt, axis=-1).mean(axis=-1)


# ----------------------------------------------------------------- torch --


def _check_t(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.shape != target.shape:
        raise ValueError(f"prediction shape {tuple(pred.shape)} != target shape {tuple(target.shape)}")
    if pred.ndim < 2 or pred.shape[-1] != 3:
        raise ValueError(f"expected (..., J, 3) tensors, got {tuple(pred.shape)}")


def mpjpe_torch(pred: torch.Tensor, target: torch.Tensor, root: int | None = 0) -> torch.Tensor:
    """Per-frame MPJPE (protocol 1), differentiable; metres."""
    _check_t(pred, target)
    if root is not None:
        pred = pred - pred[..., root : root + 1, :]
        target = target - target[..., root : root + 1, :]
    return torch.linalg.vector_norm(pred - target, dim=-1).mean(dim=-1)


def n_mpjpe_torch(pred: torch.Tensor, target: torch.Tensor, root: int = 0) -> torch.Tensor:
    """Per-frame N-MPJPE, differentiable; metres."""
    _check_t(pred, target)
    p = pred - pred[..., root : root + 1, :]
    t = target - target[..., root : root + 1, :]
    num = (p * t).sum(dim=(-1, -2), keepdim=True)
    den = (p * p).sum(dim=(-1, -2), keepdim=True).clamp_min(1e-12)
    return torch.linalg.vector_norm(num / den * p - t, dim=-1).mean(dim=-1)


def mpjve_torch(pred: torch.Tensor, target: torch.Tensor, root: int | None = 0) -> torch.Tensor:
    """Per-frame MPJVE on root-relative poses, ``(..., T-1)``; metres per frame."""
    _check_t(pred, target)
    if pred.ndim < 3:
        raise ValueError(f"MPJVE needs a time axis: expected (..., T, J, 3), got {tuple(pred.shape)}")
    if root is not None:
        pred = pred - pred[..., root : root + 1, :]
        target = target - target[..., root : root + 1, :]
    vp = pred[..., 1:, :, :] - pred[..., :-1, :, :]
    vt = target[..., 1:, :, :] - target[..., :-1, :, :]
    return torch.linalg.vector_norm(vp - vt, dim=-1).mean(dim=-1)


def p_mpjpe_torch(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-frame P-MPJPE (protocol 2); metres. Differentiable almost everywhere."""
    _check_t(pred, target)
    p = pred.double()
    t = target.double()
    mu_p = p.mean(dim=-2, keepdim=True)
    mu_t = t.mean(dim=-2, keepdim=True)
    p0, t0 = p - mu_p, t - mu_t
    H = p0.transpose(-1, -2) @ t0
    U, S, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.ones_like(S)
    D[..., 2] = d
    R = V @ (D[..., :, None] * U.transpose(-1, -2))
    var_p = (p0**2).sum(dim=(-1, -2))
    s = torch.where(var_p > 0, (S * D).sum(dim=-1) / var_p.clamp_min(1e-24), torch.ones_like(var_p))
    aligned = s[..., None, None] * (p0 @ R.transpose(-1, -2)) + mu_t
    return torch.linalg.vector_norm(aligned - t, dim=-1).mean(dim=-1).to(pred.dtype)


# ------------------------------------------------------------ aggregation --


def action_group(action: str) -> str:
    """VideoPose3D's grouping: the action name before the first space."""
    return action.split(" ")[0]


def aggregate_by_action(
    per_frame: Iterable[tuple[str, np.ndarray]],
) -> tuple[dict[str, tuple[float, int]], float]:
    """Standard aggregation: per action, the mean over all its frames; then the mean over actions.

    Args:
        per_frame: ``(action_name, errors (N,))`` pairs, e.g. one per
            subject x action x camera. Action names are grouped with
            :func:`action_group`.

    Returns:
        ``({action: (mean, frame_count)}, mean over actions)``; values in the
        units of the input.
    """
    sums: dict[str, float] = defaultdict(float)
    counts: dict[str, int] = defaultdict(int)
    for action, errs in per_frame:
        e = np.asarray(errs, dtype=np.float64).ravel()
        g = action_group(action)
        sums[g] += float(e.sum())
        counts[g] += int(e.size)
    per_action = {a: (sums[a] / counts[a], counts[a]) for a in sorted(sums) if counts[a] > 0}
    mean = float(np.mean([v for v, _ in per_action.values()])) if per_action else float("nan")
    return per_action, mean

