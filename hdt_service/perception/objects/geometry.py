"""Small geometry helpers of object estimation: rotations about an axis, back-projection, point diameter.

Camera frame: x right, y down, z forward, metres; pixel centres at integer coordinates.
"""

from __future__ import annotations

import numpy as np


def rot_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` radians about the camera's z axis (in the image: from +u towards +v)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-9:  # opposite: half a turn about any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (radians)."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(th) * kx + (1.0 - np.cos(th)) * kx @ kx


def backproject(depth: np.ndarray, mask: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                u0: int = 0, v0: int = 0) -> np.ndarray:
    """``(N, 3)`` camera-frame points (metres) of the pixels where ``mask`` and ``depth > 0`` (window offset u0, v0)."""
    vv, uu = np.nonzero(mask & (depth > 0))
    z = depth[vv, uu].astype(np.float64)
    return np.stack([(uu + u0 - cx) / fx * z, (vv + v0 - cy) / fy * z, z], axis=1)


def point_diameter(points: np.ndarray) -> float:
    """Largest distance between two points (metres), over the convex hull's vertices when there is one."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) > 8:
        try:
            from scipy.spatial import ConvexHull

            p = p[ConvexHull(p).vertices]
        except Exception:  # flat or degenerate point sets: every point
            pass
    best = 0.0
    for i in range(0, len(p), 1024):
        q = p[i:i + 1024]
        best = max(best, float(((q[:, None, :] - p[None, :, :]) ** 2).sum(-1).max()))
    return float(np.sqrt(best))


def orthonormalise(R: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``R`` (SVD), det +1."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
