"""World placement of a lifted skeleton: root-relative camera-frame pose -> world frame.

A lifter returns the pose relative to the pelvis, in the camera frame. Its
absolute position needs more. Two closed-form solutions, per frame:

* :func:`place_by_reprojection` (default): the root translation that makes the
  metric 3D pose reproject onto all its detected 2D joints (confidence-weighted
  linear least squares, the translation-only PnP of VideoPose3D-style
  trajectory recovery). Its depth error is the lifter's scale error times the
  distance, so it suits the near-horizontal views of a cell's cameras.
* :func:`place_on_ground`: the pelvis on the ray through its detected pixel, at
  the depth that puts the lowest ankle on the floor. Cheap and scale-free, but
  ill-conditioned when the camera looks nearly horizontally: at 5 m from a
  camera 0.6 m above the pelvis, 1 cm of ankle-height error moves the person
  8 cm along the ray (and an ankle *joint* sits some 8 cm above the floor).
"""

from __future__ import annotations

import numpy as np

from hdt_service.skeleton.camera import Camera
from hdt_service.skeleton.layouts import H36M17

ANKLES = (H36M17.index("r_ankle"), H36M17.index("l_ankle"))


class PlacementError(ValueError):
    """The ground-plane constraint has no valid solution (e.g. camera ray parallel to the floor)."""


def pixel_ray(camera: Camera, pixels: np.ndarray, iterations: int = 10) -> np.ndarray:
    """Undistorted unit-depth rays ``(..., 3)`` (camera frame, z = 1) through ``pixels (..., 2)``.

    Inverts the Human3.6M distortion by fixed-point iteration (the model has
    no closed-form inverse; a few iterations reach sub-micro-pixel error at
    Human3.6M's distortion levels).
    """
    px = np.asarray(pixels, dtype=np.float64)[..., :2]
    uv_d = (px - camera.center) / camera.focal_length
    k, p = camera.radial, camera.tangential
    uv = uv_d.copy()
    for _ in range(iterations):
        r2 = np.sum(uv**2, axis=-1, keepdims=True)
        radial = 1 + k[0] * r2 + k[1] * r2**2 + k[2] * r2**3
        tan = uv @ p[:, None]
        uv = (uv_d - p * r2) / (radial + tan)
    return np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], axis=-1)


def place_on_ground(
    pose_rel_cam: np.ndarray,
    pelvis_px: np.ndarray,
    camera: Camera,
    floor_z: float = 0.0,
    min_depth: float = 0.3,
    ankle_height_m: float = 0.0,
) -> np.ndarray:
    """World-frame skeletons ``(T, 17, 3)``: pelvis on its pixel's ray, lowest ankle at the floor.

    Args:
        pose_rel_cam: ``(T, 17, 3)`` metres, camera frame, pelvis at the origin.
        pelvis_px: ``(T, 2)`` detected pelvis pixel (distorted image coordinates).
        camera: the camera that saw it.
        floor_z: world height of the floor, metres.
        min_depth: solutions nearer than this (metres along z) are refused.
        ankle_height_m: height of the ankle joint above the floor when standing
            (about 0.07 m for a real person; 0 puts the joint itself on the floor).

    Returns:
        ``(T, 17, 3)`` world metres, z-up.

    Raises:
        PlacementError: naming the first frame without a valid depth.
    """
    rel = np.asarray(pose_rel_cam, dtype=np.float64)
    if rel.ndim != 3 or rel.shape[1:] != (17, 3):
        raise ValueError(f"pose_rel_cam must be (T, 17, 3), got {rel.shape}")
    ray = pixel_ray(camera, pelvis_px)  # (T, 3)
    # world = (lam * ray + rel) @ R + t ; its z-row: column 2 of R (R maps world -> cam)
    rz = camera.R_world_to_cam[:, 2]
    ray_z = ray @ rz  # (T,)
    ankles_z = rel[:, list(ANKLES), :] @ rz  # (T, 2)
    lowest = ankles_z.min(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (floor_z + ankle_height_m - camera.translation[2] - lowest) / ray_z
    bad = ~np.isfinite(lam) | (lam < min_depth)
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise PlacementError(f"frame {f}: no ground-plane depth (pelvis ray does not meet the floor constraint)")
    root_cam = lam[:, None] * ray
    return camera.camera_to_world(root_cam[:, None, :] + rel)


def place_by_reprojection(
    pose_rel_cam: np.ndarray,
    keypoints_px: np.ndarray,
    camera: Camera,
    confidence: np.ndarray | None = None,
    min_depth: float = 0.3,
) -> np.ndarray:
    """World-frame skeletons ``(T, 17, 3)``: root translation by weighted least-squares reprojection.

    For joint i with camera-frame offset (X_i, Y_i, Z_i) from the root and
    undistorted normalised image point (x_i, y_i), the root translation T
    satisfies ``T_x - x_i T_z = x_i Z_i - X_i`` and ``T_y - y_i T_z = y_i Z_i - Y_i``
    (pinhole projection, multiplied out): linear in T, solved per frame.

    Args:
        pose_rel_cam: ``(T, 17, 3)`` metres, camera frame, pelvis at the origin.
        keypoints_px: ``(T, 17, 2)`` detected (distorted) pixels.
        camera: the camera that saw it.
        confidence: ``(T, 17)`` weights in [0, 1]; 0 leaves a joint out. Default 1.
        min_depth: solutions nearer than this (metres along z) are refused.

    Raises:
        PlacementError: naming the first frame with fewer than 2 usable joints or a depth < ``min_depth``.
    """
    rel = np.asarray(pose_rel_cam, dtype=np.float64)
    if rel.ndim != 3 or rel.shape[1:] != (17, 3):
        raise ValueError(f"pose_rel_cam must be (T, 17, 3), got {rel.shape}")
    px = np.asarray(keypoints_px, dtype=np.float64)[..., :2]
    if px.shape != rel.shape[:2] + (2,):
        raise ValueError(f"keypoints_px must be {rel.shape[:2] + (2,)}, got {px.shape}")
    w = np.ones(rel.shape[:2]) if confidence is None else np.asarray(confidence, dtype=np.float64)
    w = np.where(np.isfinite(px).all(-1) & np.isfinite(w), np.clip(w, 0.0, 1.0), 0.0)
    few = (w > 0).sum(axis=1) < 2
    if few.any():
        raise PlacementError(f"frame {int(np.flatnonzero(few)[0])}: fewer than 2 detected joints to place the pose")
    xy = pixel_ray(camera, np.nan_to_num(px))[..., :2]  # (T, 17, 2)
    T_, J = rel.shape[:2]
    # rows: [1, 0, -x] . T = x Z - X  and  [0, 1, -y] . T = y Z - Y
    A = np.zeros((T_, J, 2, 3))
    A[..., 0, 0] = 1.0
    A[..., 1, 1] = 1.0
    A[..., 0, 2] = -xy[..., 0]
    A[..., 1, 2] = -xy[..., 1]
    b = xy * rel[..., 2:3] - rel[..., :2]  # (T, J, 2)
    sw = np.sqrt(w)[..., None, None]
    A = (A * sw).reshape(T_, 2 * J, 3)
    b = (b * sw[..., 0]).reshape(T_, 2 * J)
    AtA = np.einsum("tki,tkj->tij", A, A)
    Atb = np.einsum("tki,tk->ti", A, b)
    root = np.linalg.solve(AtA, Atb[..., None])[..., 0]  # (T, 3) camera frame
    bad = ~np.isfinite(root).all(axis=1) | (root[:, 2] < min_depth)
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise PlacementError(f"frame {f}: reprojection puts the pose {root[f, 2]:.2f} m from the camera")
    return camera.camera_to_world(root[:, None, :] + rel)
