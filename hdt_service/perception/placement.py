"""World placement of a lifted skeleton: root-relative camera-frame pose -> world frame.

A lifter returns the pose relative to the pelvis, in the camera frame. Its
absolute position needs one more constraint. Without depth, hdt uses the
ground plane: the pelvis lies on the camera ray through its detected pixel,
and the depth along that ray is the one that puts the lowest ankle on the floor
(world z = ``floor_z``). Both are linear in the depth, so it is solved in closed
form per frame. With a depth image, pass the measured pelvis depth instead.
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
) -> np.ndarray:
    """World-frame skeletons ``(T, 17, 3)`` from root-relative camera-frame poses.

    Args:
        pose_rel_cam: ``(T, 17, 3)`` metres, camera frame, pelvis at the origin.
        pelvis_px: ``(T, 2)`` detected pelvis pixel (distorted image coordinates).
        camera: the camera that saw it.
        floor_z: world height of the floor, metres.
        min_depth: solutions nearer than this (metres along z) are refused.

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
        lam = (floor_z - camera.translation[2] - lowest) / ray_z
    bad = ~np.isfinite(lam) | (lam < min_depth)
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise PlacementError(f"frame {f}: no ground-plane depth (pelvis ray does not meet the floor constraint)")
    root_cam = lam[:, None] * ray
    return camera.camera_to_world(root_cam[:, None, :] + rel)
