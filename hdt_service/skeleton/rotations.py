"""Rotations: unit quaternions, rotation matrices and rotations about one axis, in numpy.

Conventions (DESIGN.md), the same for every function here:

* A quaternion is ``(w, x, y, z)``, scalar first, unit norm; the one a
  function returns has ``w >= 0`` (q and -q are the same rotation; this picks
  one). Rerun and scipy order it ``(x, y, z, w)``: :func:`wxyz_to_xyzw`.
* A rotation matrix ``R (3, 3)`` is active and acts on column vectors:
  ``v' = R @ v``; the quaternion and the matrix of one rotation satisfy
  :func:`quat_to_matrix`'s formula (Hamilton product, right-handed frames).
* Angles are radians, positive counter-clockwise looking down the axis
  (right-hand rule).

Every function takes a batch: leading axes ``...`` are kept.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(q: np.ndarray | tuple[float, float, float, float]) -> np.ndarray:
    """Quaternion(s) ``(..., 4)`` (w, x, y, z), normalised here, -> rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` (w, x, y, z), ``w >= 0``.

    Shepperd's method with MuJoCo's branch rule (``mju_mat2Quat``): the
    quaternion component of largest magnitude is taken from the diagonal, the
    other three from the off-diagonal sums, so no branch divides by a small
    number. The result is normalised, so a slightly non-orthonormal ``R``
    gives the nearest-looking unit quaternion, not an error.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    with np.errstate(invalid="ignore", divide="ignore"):  # the branches not taken may divide by zero
        w = 0.5 * np.sqrt(np.maximum(1 + tr, 0.0))
        from_w = np.stack([w, 0.25 * (m21 - m12) / w, 0.25 * (m02 - m20) / w, 0.25 * (m10 - m01) / w], -1)
        x = 0.5 * np.sqrt(np.maximum(1 + m00 - m11 - m22, 0.0))
        from_x = np.stack([0.25 * (m21 - m12) / x, x, 0.25 * (m01 + m10) / x, 0.25 * (m02 + m20) / x], -1)
        y = 0.5 * np.sqrt(np.maximum(1 - m00 + m11 - m22, 0.0))
        from_y = np.stack([0.25 * (m02 - m20) / y, 0.25 * (m01 + m10) / y, y, 0.25 * (m12 + m21) / y], -1)
        z = 0.5 * np.sqrt(np.maximum(1 - m00 - m11 + m22, 0.0))
        from_z = np.stack([0.25 * (m10 - m01) / z, 0.25 * (m02 + m20) / z, 0.25 * (m12 + m21) / z, z], -1)
    use_w = (tr > 0)[..., None]
    use_x = ((m00 > m11) & (m00 > m22))[..., None]
    use_y = (m11 > m22)[..., None]
    q = np.where(use_w, from_w, np.where(use_x, from_x, np.where(use_y, from_y, from_z)))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def wxyz_to_xyzw(q: np.ndarray | tuple[float, float, float, float]) -> np.ndarray:
    """Quaternion(s) ``(..., 4)`` from (w, x, y, z) to the scalar-last order (x, y, z, w) (Rerun, scipy)."""
    return np.roll(np.asarray(q, dtype=np.float64), -1, axis=-1)


def rot_x(angle: np.ndarray | float) -> np.ndarray:
    """Angles ``(...)`` radians -> rotations about x ``(..., 3, 3)``; + tilts the z axis toward -y."""
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([i, o, o], -1), np.stack([o, c, -s], -1), np.stack([o, s, c], -1)], -2)


def rot_y(angle: np.ndarray | float) -> np.ndarray:
    """Angles ``(...)`` radians -> rotations about y ``(..., 3, 3)``; + tilts the z axis toward +x."""
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, o, s], -1), np.stack([o, i, o], -1), np.stack([-s, o, c], -1)], -2)


def rot_z(angle: np.ndarray | float) -> np.ndarray:
    """Angles ``(...)`` radians -> rotations about z ``(..., 3, 3)``; + turns the x axis toward +y (yaw)."""
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2)
