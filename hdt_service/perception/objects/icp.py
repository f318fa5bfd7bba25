"""Point-to-plane ICP of observed depth points onto an object model (numpy + scipy's cKDTree).

Observed points (camera frame, metres) are taken into the model frame with the current pose and
matched to the nearest model surface sample; matches farther than a shrinking threshold, or whose
model normal faces away from the camera (the far side cannot be what the camera sees), are dropped.
Each iteration solves the linearised point-to-plane problem (6x6 normal equations) for a small
rigid motion and applies it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hdt_service.perception.objects.geometry import exp_so3
from hdt_service.perception.objects.model import ObjectModel


@dataclass(frozen=True)
class IcpResult:
    """Refined model-to-camera pose, RMS point-to-plane residual of the kept matches (metres), their count."""

    R: np.ndarray
    t: np.ndarray
    rms: float
    inliers: int
    iterations: int


def icp_point_to_plane(points: np.ndarray, model: ObjectModel, R: np.ndarray, t: np.ndarray, iterations: int = 20,
                       start_dist: float | None = None, end_dist: float | None = None) -> IcpResult:
    """Refine ``(R, t)`` (model to camera) so that ``points`` ``(N, 3)`` (camera, metres) lie on the model surface.

    ``start_dist`` / ``end_dist``: the match distance threshold, shrinking linearly over the iterations
    (defaults 0.2 and 0.04 x the diameter, at least 8 mm at the end).
    """
    D = model.diameter
    start = start_dist if start_dist is not None else 0.2 * D
    end = end_dist if end_dist is not None else max(0.008, 0.04 * D)
    R = np.array(R, dtype=np.float64)
    t = np.array(t, dtype=np.float64)
    x = np.asarray(points, dtype=np.float64)
    rms, n_in, it = float("inf"), 0, 0
    if len(x) < 6:
        return IcpResult(R, t, rms, 0, 0)
    shrink = max(iterations * 2 // 3, 1)  # the threshold shrinks over the first two thirds, then holds
    for it in range(1, iterations + 1):
        thr = start + (end - start) * min((it - 1) / max(shrink - 1, 1), 1.0)
        p = (x - t) @ R  # model frame: R^T (x - t), row-wise
        d, idx = model.tree.query(p, k=1, distance_upper_bound=thr)
        ok = np.isfinite(d)
        if ok.sum() < 6:
            break
        n = model.normals[idx[ok]]
        facing = ((n @ R.T) * x[ok]).sum(1) < 0.0
        pk, qk, nk = p[ok][facing], model.samples[idx[ok]][facing], n[facing]
        if len(pk) < 6:
            break
        r = ((pk - qk) * nk).sum(1)
        A = np.empty((len(pk), 6))
        A[:, 0] = pk[:, 1] * nk[:, 2] - pk[:, 2] * nk[:, 1]
        A[:, 1] = pk[:, 2] * nk[:, 0] - pk[:, 0] * nk[:, 2]
        A[:, 2] = pk[:, 0] * nk[:, 1] - pk[:, 1] * nk[:, 0]
        A[:, 3:] = nk
        # Tukey-free robustness: the threshold above already drops gross outliers; a small damping keeps
        # the step well-posed for flat or rotationally symmetric patches
        H = A.T @ A + 1e-6 * np.eye(6)
        step = -np.linalg.solve(H, A.T @ r)
        Rd = exp_so3(step[:3])
        R, t = R @ Rd.T, t - R @ Rd.T @ step[3:]
        rms, n_in = float(np.sqrt(np.mean(r * r))), len(pk)
        if it > shrink and np.linalg.norm(step[:3]) < 2e-4 and np.linalg.norm(step[3:]) < 2e-5:
            break
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return IcpResult(R, t, rms, n_in, it)


def icp_projective(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, model: ObjectModel,
                   R: np.ndarray, t: np.ndarray, iterations: int = 8, max_dist: float | None = None,
                   u0: int = 0, v0: int = 0, start_dist: float | None = None) -> IcpResult:
    """Point-to-plane ICP with projective data association (as depth trackers do): no search tree.

    Each model sample facing the camera is projected into ``depth`` (a window of the image whose
    top-left pixel is ``(u0, v0)``; intrinsics of the full image) and paired with the observed point
    at that pixel; pairs farther apart than ``max_dist`` (default max(1 cm, 0.1 x diameter)) are
    dropped (occluders, background); with ``start_dist`` the threshold shrinks from it to ``max_dist``
    over the first two thirds of the iterations. Fast and exact near the solution: the tracking update.
    """
    end = max_dist if max_dist is not None else max(0.01, 0.1 * model.diameter)
    start = start_dist if start_dist is not None else end
    shrink = max(iterations * 2 // 3, 1)
    R = np.array(R, dtype=np.float64)
    t = np.array(t, dtype=np.float64)
    _h, _w = depth.shape
    rms, n_in, it = float("inf"), 0, 0
    d = np.ascontiguousarray(depth, dtype=np.float32)
    for it in range(1, iterations + 1):
        thr = start + (end - start) * min((it - 1) / max(shrink - 1, 1), 1.0)
        H, g, n, sse = _projective_normal_equations(model.samples, model.normals, R, t, d, fx, fy, cx - u0,
                                                    cy - v0, thr)
        if n < 6:
            break
        step = np.linalg.solve(H + 1e-6 * np.eye(6), g)
        Rd = exp_so3(step[:3])
        R, t = Rd @ R, Rd @ t + step[3:]
        rms, n_in = float(np.sqrt(sse / n)), int(n)
        if it >= shrink and np.linalg.norm(step[:3]) < 2e-4 and np.linalg.norm(step[3:]) < 2e-5:
            break
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return IcpResult(R, t, rms, n_in, it)


@numba.njit(cache=True, nogil=True)
def _projective_normal_equations(samples, normals, R, t, depth, fx, fy, cx, cy, thr):  # pragma: no cover
    """J^T J, J^T r, pair count and squared residual sum of one projective point-to-plane step (one pass)."""
    H = np.zeros((6, 6))
    g = np.zeros(6)
    J = np.zeros(6)
    h, w = depth.shape
    n = 0
    sse = 0.0
    thr2 = thr * thr
    for i in range(samples.shape[0]):
        mx = R[0, 0] * samples[i, 0] + R[0, 1] * samples[i, 1] + R[0, 2] * samples[i, 2] + t[0]
        my = R[1, 0] * samples[i, 0] + R[1, 1] * samples[i, 1] + R[1, 2] * samples[i, 2] + t[1]
        mz = R[2, 0] * samples[i, 0] + R[2, 1] * samples[i, 1] + R[2, 2] * samples[i, 2] + t[2]
        if mz < 0.01:
            continue
        nx = R[0, 0] * normals[i, 0] + R[0, 1] * normals[i, 1] + R[0, 2] * normals[i, 2]
        ny = R[1, 0] * normals[i, 0] + R[1, 1] * normals[i, 1] + R[1, 2] * normals[i, 2]
        nz = R[2, 0] * normals[i, 0] + R[2, 1] * normals[i, 1] + R[2, 2] * normals[i, 2]
        if nx * mx + ny * my + nz * mz >= 0.0:  # faces away from the camera
            continue
        u = int(np.rint(fx * mx / mz + cx))
        v = int(np.rint(fy * my / mz + cy))
        if u < 0 or u >= w or v < 0 or v >= h:
            continue
        z = depth[v, u]
        if z <= 0.0:
            continue
        ox = (u - cx) / fx * z
        oy = (v - cy) / fy * z
        dx, dy, dz = ox - mx, oy - my, z - mz
        if dx * dx + dy * dy + dz * dz >= thr2:
            continue
        r = dx * nx + dy * ny + dz * nz
        J[0] = my * nz - mz * ny
        J[1] = mz * nx - mx * nz
        J[2] = mx * ny - my * nx
        J[3], J[4], J[5] = nx, ny, nz
        for a in range(6):
            g[a] += J[a] * r
            for b in range(6):
                H[a, b] += J[a] * J[b]
        n += 1
        sse += r * r
    return H, g, n, sse
