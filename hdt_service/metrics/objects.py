"""Object 6D pose metrics (numpy, pure): ADD, ADD-S, the 0.1 diameter recall, rotation and translation errors.

Poses map model to a common frame: ``x = R @ x_model + t`` (metres). ``points``: ``(N, 3)`` model points
in metres (the mesh's vertices or surface samples).

* ADD (Hinterstoisser et al. 2012): mean distance between each model point under the estimated pose
  and the same point under the true pose.
* ADD-S: mean distance from each point under the true pose to the *closest* point under the
  estimated pose (for objects with symmetries, where several poses look the same).
* A pose is correct when its ADD(-S) is below ``0.1 * diameter`` (the object's largest point
  distance); the recall is the fraction of correct poses.
* Rotation error: the angle of ``R_est^T R_true`` (radians, in [0, pi]); translation error: ``|t_est - t_true|``.
"""

from __future__ import annotations

import numpy as np


def _pose(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"a pose is a 3x3 R and a 3-vector t, got {R.shape} and {t.shape}")
    return R, t


def _points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"points must be a non-empty (N, 3) array, got {p.shape}")
    return p


def add(R_est: np.ndarray, t_est: np.ndarray, R_true: np.ndarray, t_true: np.ndarray, points: np.ndarray) -> float:
    """ADD: mean ``|(R_est p + t_est) - (R_true p + t_true)|`` over the model points (metres)."""
    (Re, te), (Rt, tt), p = _pose(R_est, t_est), _pose(R_true, t_true), _points(points)
    return float(np.linalg.norm(p @ (Re - Rt).T + (te - tt), axis=1).mean())


def add_s(R_est: np.ndarray, t_est: np.ndarray, R_true: np.ndarray, t_true: np.ndarray,
          points: np.ndarray) -> float:
    """ADD-S: mean over true-pose points of the distance to the nearest estimated-pose point (metres)."""
    (Re, te), (Rt, tt), p = _pose(R_est, t_est), _pose(R_true, t_true), _points(points)
    return float(np.mean(_nearest(p @ Rt.T + tt, p @ Re.T + te)))


def _nearest(queries: np.ndarray, points: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Distance from each query to its nearest point: exact brute force in chunks (numpy only)."""
    out = np.empty(len(queries))
    pp = (points**2).sum(1)
    for i in range(0, len(queries), chunk):
        q = queries[i:i + chunk]
        d2 = (q**2).sum(1)[:, None] - 2.0 * q @ points.T + pp[None, :]
        out[i:i + chunk] = np.sqrt(np.maximum(d2.min(1), 0.0))
    return out


def add_or_s(R_est: np.ndarray, t_est: np.ndarray, R_true: np.ndarray, t_true: np.ndarray, points: np.ndarray,
             symmetric: bool) -> float:
    """ADD-S for a symmetric object, ADD otherwise (metres): the ADD(-S) of the BOP / LineMOD protocol."""
    return (add_s if symmetric else add)(R_est, t_est, R_true, t_true, points)


def diameter(points: np.ndarray) -> float:
    """The largest distance between two model points (metres); exact brute force in chunks, O(N^2)."""
    p = _points(points)
    pp = (p**2).sum(1)
    best = 0.0
    for i in range(0, len(p), 1024):
        q = p[i:i + 1024]
        d2 = pp[i:i + 1024, None] - 2.0 * q @ p.T + pp[None, :]
        best = max(best, float(d2.max()))
    return float(np.sqrt(max(best, 0.0)))


def recall(errors: np.ndarray, diameters: np.ndarray | float, fraction: float = 0.1) -> float:
    """Fraction of poses whose ADD(-S) error is below ``fraction * diameter`` (errors and diameters in metres)."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise ValueError("recall of no poses")
    d = np.broadcast_to(np.asarray(diameters, dtype=np.float64), e.shape)
    return float(np.mean(e < fraction * d))


def rotation_error(R_est: np.ndarray, R_true: np.ndarray) -> float:
    """Angle of the rotation between the two (radians, [0, pi])."""
    Re, _ = _pose(R_est, np.zeros(3))
    Rt, _ = _pose(R_true, np.zeros(3))
    c = (np.trace(Re.T @ Rt) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def translation_error(t_est: np.ndarray, t_true: np.ndarray) -> float:
    """``|t_est - t_true|`` (metres)."""
    _, te = _pose(np.eye(3), t_est)
    _, tt = _pose(np.eye(3), t_true)
    return float(np.linalg.norm(te - tt))
