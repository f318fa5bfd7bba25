"""World placement of a lifted skeleton: root-relative camera-frame pose -> world frame.

A lifter returns the pose relative to the pelvis, in the camera frame. Its
absolute position needs more:

* :func:`place_by_reprojection`: the root translation that makes the
  metric 3D pose reproject onto all its detected 2D joints (confidence-weighted
  linear least squares, the translation-only PnP of VideoPose3D-style
  trajectory recovery). Its depth error is the lifter's scale error times the
  distance, so it suits the near-horizontal views of a cell's cameras.
* :class:`FloorScale` (per track): reprojection of the pose scaled so that the root stands above
  the foot seen on the floor (the feet's pixel rays meet the floor at metric points), that factor
  mixed with the lifter's own size; the running factor carries a track through frames without a
  foot on the floor or with hidden feet.
* :func:`place_on_ground`: the pelvis on the ray through its detected pixel, at
  the depth that puts the lowest ankle on the floor. Cheap and scale-free, but
  ill-conditioned when the camera looks nearly horizontally: at 5 m from a
  camera 0.6 m above the pelvis, 1 cm of ankle-height error moves the person
  8 cm along the ray (and an ankle *joint* sits some 8 cm above the floor).
"""

from __future__ import annotations

from collections import deque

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
    # Without distortion every round returns uv_d itself: skip them (the same numbers). The service places
    # every frame through here, and the ten rounds of small numpy ops took ~0.3-0.4 ms a call on the 2-core
    # host (36 us without them). (With distortion the rounds end oscillating in the last bit, never at a
    # fixed point, so there is no exact early exit.)
    if not (np.any(k) or np.any(p)):
        iterations = 0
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
    root = _reprojection_root(rel, px, camera, confidence)
    bad = ~np.isfinite(root).all(axis=1) | (root[:, 2] < min_depth)
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise PlacementError(f"frame {f}: reprojection puts the pose {root[f, 2]:.2f} m from the camera")
    return camera.camera_to_world(root[:, None, :] + rel)


def _reprojection_root(rel: np.ndarray, px: np.ndarray, camera: Camera, confidence: np.ndarray | None) -> np.ndarray:
    """``(T, 3)`` camera-frame roots of :func:`place_by_reprojection` (unchecked depth); PlacementError
    naming the first frame with fewer than 2 usable joints."""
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
    return np.linalg.solve(AtA, Atb[..., None])[..., 0]  # (T, 3) camera frame


class FloorScale:
    """Per-track placement without depth: reprojection of the lifted pose scaled to the person's metric size.

    Reprojection (:func:`place_by_reprojection`) is linear in the pose's scale: the pose ``s * rel``
    reprojects with the root ``s * T0``, ``T0`` the root of ``rel`` itself. A lifter's size is off by
    several per cent (it follows the person's size in the image), so the root's distance is off by
    that fraction of the distance. The floor fixes ``s``: a detected ankle's undistorted pixel ray
    meets the plane ``floor_z + ankle_height_m`` at a metric point ``A``. Where the camera looks down
    on the feet (the ray descends ``d`` metres per metre of depth), 1 cm of ankle-height error moves
    ``A`` by ``1 / d`` cm along the ray (2.5 cm at 3 m from a camera 1.3 m high), far less than
    :func:`place_on_ground`'s nearly horizontal pelvis ray. Two ways to turn ``A`` into ``s``
    (``contact``):

    * ``"ankle"``: ``s = A_z / (T0 + rel_ankle)_z`` (camera-frame depths: the lifted ankle's depth
      offset from the pelvis is trusted);
    * ``"over-foot"``: ``s`` puts the root, on its reprojection ray, at the same horizontal distance from the
      camera as ``A`` (the pelvis above the foot on the floor; the lifted pose's depth offsets, which
      a lifter gets wrong under a camera's unknown pitch, are not used).

    A frame gives a factor when one of its ankles is detected with ``min_confidence`` and is the
    pose's lower ankle (within ``foot_tolerance_m``: the foot on the floor; with both ankles
    detected, the one with the smaller factor, as a raised foot's ray meets the floor beyond it).
    The floor's factor is the median of the track's last ``window`` factors (the lifter's size
    drifts with the pose and the distance, so the window is short; it also outvotes a frame or two
    with no foot on the floor). Feet hidden behind a bench (low confidence) give none, and the last
    factors stay; a track with no factor yet is placed by plain reprojection (``s = 1``). The factor
    that places a frame mixes the floor's factor with the lifter's own size (factor 1):
    ``s = (1 - lifter_weight) * floor + lifter_weight``. Both are estimates of the person's size, and
    their errors are only partly shared: the floor's comes mostly from feet that are not flat on it
    (on the toes, hopping, a heel raised in a squat: the ray meets the floor beyond the foot, and the
    person is placed too far), the lifter's from the person's size in the image.

    The defaults were chosen on the validation views of ``bench/placement_validation.py`` (the
    lifter's validation subjects T05, T08 and T03's jumps, through the detector-noise model, 2-4 m
    from cameras 1.3 and 2.2 m high; none of ``bench/perception.py``'s clips). With the lifter shipped
    since 2026-12-23 (9774 frames; mean root error, feet seen / feet hidden 40 % of the time): plain
    reprojection 19.5 / 20.0 cm. The floor's factor alone (``lifter_weight=0``): ``over-foot`` 17.6 /
    18.6, ``ankle`` 15.9 / 17.6 (the default of 2026-12-24's morning); ``over-foot`` with the ankle at
    0.09 m 18.8 / 20.0, with a window of 45 17.7 / 18.4; the mean of both feet's factors when both are
    down, instead of the nearer foot's, 17.8 (tried, not kept). Mixed with the lifter's size
    (``lifter_weight`` 0.15 / 0.25 / 0.35 / 0.5 / 0.65): ``ankle`` 15.4 / 15.4 / 15.5 / 16.0 / - cm
    with the feet seen, 17.1 / 16.9 / 16.8 / 17.0 / - hidden; ``over-foot`` 15.9 / 15.2 / **14.8** /
    15.0 / 15.8 seen, 16.9 / 16.1 / **15.6** / 15.7 / 16.3 hidden. ``over-foot`` with 0.35 is the
    default since 2026-12-24 (2 / 3 / 4 m, feet seen: 14.9 / 15.1 / 14.4 cm; ``ankle`` alone: 16.9 /
    15.0 / 15.7): the pelvis's horizontal offset from the foot, which ``over-foot`` takes as zero, is an
    error the lifter's size does not share (for ``ankle`` and plain reprojection the per-frame depth
    errors along the ray correlate 0.51). A lower quantile of the window instead of its median
    (against raised feet) gained less (``ankle``: the 0.25-quantile 15.6 / 17.4; not kept). The
    benchmark's table reproduces the default and four of these points (``over-foot`` 0 and 0.5,
    ``ankle`` 0 and 0.25); the rest of the grid, the correlation and the quantile were one-off runs of
    this class with those arguments on the benchmark's cached views, not kept in the benchmark.

    Args:
        camera: the camera that sees the track (intrinsics, distortion and extrinsics are used).
        floor_z: world height of the floor, metres (z-up).
        ankle_height_m: height of the ankle *joint* above the floor when the foot is on it, metres.
        contact: ``"over-foot"`` (default) or ``"ankle"`` (above).
        min_confidence: ankles detected with less are not used for the floor contact.
        min_descent: rays that descend less than this many metres per metre of depth are not used
            (the floor's depth along them is ill-conditioned: a camera at foot height).
        foot_tolerance_m: a single detected ankle gives a factor only if it is at most this much
            above the pose's other ankle (in the lifted pose's world vertical).
        window: factors kept per track.
        lifter_weight: weight of the lifter's own size (factor 1) in the factor that places a frame, 0..1
            (0: the floor's factor alone).
        scale_range: factors outside this are refused and the factor used is clipped into it.
        min_depth: reprojection solutions nearer than this are refused (:class:`PlacementError`).
    """

    def __init__(self, camera: Camera, floor_z: float = 0.0, ankle_height_m: float = 0.07,
                 contact: str = "over-foot", min_confidence: float = 0.5, min_descent: float = 0.1,
                 foot_tolerance_m: float = 0.05, window: int = 5, scale_range: tuple[float, float] = (0.6, 1.6),
                 lifter_weight: float = 0.35, min_depth: float = 0.3) -> None:  # fmt: skip
        if contact not in ("ankle", "over-foot"):
            raise ValueError(f"contact must be 'ankle' or 'over-foot', got {contact!r}")
        if not 0.0 <= lifter_weight <= 1.0:
            raise ValueError(f"lifter_weight must be in [0, 1], got {lifter_weight!r}")
        self.lifter_weight = float(lifter_weight)
        self.camera, self.contact = camera, contact
        self.floor_z, self.ankle_height_m = float(floor_z), float(ankle_height_m)
        self.min_confidence, self.min_descent = float(min_confidence), float(min_descent)
        self.foot_tolerance_m = float(foot_tolerance_m)
        self.scale_range, self.min_depth = scale_range, float(min_depth)
        self.factors: deque[float] = deque(maxlen=int(window))
        self._up_cam = camera.R_world_to_cam[:, 2]  # world z axis in camera coordinates

    def scale(self) -> float | None:
        """The floor's factor for the next frame without a floor contact: the window's median; None if empty."""
        return float(np.median(self.factors)) if self.factors else None

    def placing_factor(self) -> float:
        """The factor that places the next frame: the floor's mixed with the lifter's size, clipped (1: no floor)."""
        floor = self.scale()
        s = 1.0 if floor is None else (1.0 - self.lifter_weight) * floor + self.lifter_weight
        return float(np.clip(s, *self.scale_range))

    def frame_factor(self, root_unit: np.ndarray, rel: np.ndarray, px: np.ndarray, conf: np.ndarray) -> float | None:
        """This frame's size factor from its floor contact, or None (no usable ankle on the floor).

        Args:
            root_unit: ``(3,)`` camera-frame root that reprojects ``rel`` unscaled.
            rel: ``(17, 3)`` lifted pose, camera frame, pelvis at the origin.
            px: ``(17, 2)`` detected pixels; conf: ``(17,)`` their confidences.
        """
        heights = rel[list(ANKLES)] @ self._up_cam  # the lifted ankles' world heights (up to the root's)
        found = []
        for k, j in enumerate(ANKLES):
            if not (conf[j] >= self.min_confidence and np.isfinite(px[j]).all()):
                continue
            ray = pixel_ray(self.camera, px[j])
            descent = -float(ray @ self._up_cam)  # metres down per metre of depth
            if descent < self.min_descent:
                continue
            z_floor = (self.camera.translation[2] - self.floor_z - self.ankle_height_m) / descent
            if self.contact == "ankle":
                z_unit = float(root_unit[2] + rel[j, 2])
                s = z_floor / z_unit if z_unit > 0 else np.nan
            else:
                # horizontal (world) distances: the root's along its ray = the floor point's
                R = self.camera.R_world_to_cam
                foot_h = (z_floor * ray) @ R[:, :2]
                root_h = root_unit @ R[:, :2]
                s = float(foot_h @ root_h) / float(root_h @ root_h) if root_h @ root_h > 0 else np.nan
            if z_floor > 0 and np.isfinite(s):
                found.append((s, heights[k] - heights[1 - k]))
        if not found:
            return None
        if len(found) == 1 and found[0][1] > self.foot_tolerance_m:
            return None  # the only ankle seen is the raised one
        s = min(f for f, _ in found)
        lo, hi = self.scale_range
        return s if lo <= s <= hi else None

    def place(self, pose_rel_cam: np.ndarray, keypoints_px: np.ndarray, confidence: np.ndarray) -> np.ndarray:
        """World joints ``(17, 3)`` (metres, z-up) of one frame, the pose scaled; updates the track's factors.

        Args:
            pose_rel_cam: ``(17, 3)`` metres, camera frame, pelvis at the origin.
            keypoints_px: ``(17, 2)`` detected (distorted) pixels.
            confidence: ``(17,)`` in [0, 1]; 0 leaves a joint out.

        Raises:
            PlacementError: as :func:`place_by_reprojection` (fewer than 2 joints, the pose behind the camera).
        """
        rel = np.asarray(pose_rel_cam, dtype=np.float64)
        px = np.asarray(keypoints_px, dtype=np.float64)[:, :2]
        conf = np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=0.0)
        root_unit = _reprojection_root(rel[None], px[None], self.camera, conf[None])[0]
        s = self.frame_factor(root_unit, rel, px, conf)
        if s is not None:
            self.factors.append(s)
        s = self.placing_factor()
        if not (np.isfinite(root_unit).all() and s * root_unit[2] >= self.min_depth):
            raise PlacementError(f"reprojection puts the pose {s * root_unit[2]:.2f} m from the camera")
        return self.camera.camera_to_world(s * (root_unit[None, :] + rel))
