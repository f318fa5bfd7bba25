"""World placement from a depth image: the root (pelvis) from the measured depth at the torso.

A depth camera aligned with the colour camera (a RealSense's ``align_to=color``
stream) gives, per colour pixel, the z coordinate in the camera frame of the
surface it sees. That fixes the absolute distance of a lifted pose which
2D-only placement (:mod:`hdt_service.perception.placement`) can only infer from
the lifter's metric scale.

Depth images (:func:`load_depth`): a 16-bit PNG of millimetres (RealSense /
Kinect convention, 0 = no measurement) or a float ``.npy`` of metres (0 or NaN =
no measurement). The value is the camera-frame **z** of the surface (not the
range along the ray), in the colour camera's pixel grid; the image must have the
camera's resolution.

How the root is found (:func:`root_from_depth`):

1. **Samples.** At each sampled joint (by default the pelvis and hips, :data:`HIPS`)
   detected with enough confidence, the median of the valid depths in a small
   window around its pixel (``window_px``): holes are skipped, and the median
   keeps an edge pixel's background out while less than half the window sees it.
2. **Surface, not joint.** The camera sees the skin and clothes, some 5-15 cm in
   front of the skeleton's joints, and what lies in front of a joint depends on
   the view (the far hip seen from the side sits behind the near one; a forearm
   may cover the belly). So the lifted pose is dressed in a body of capsules
   (:data:`BODY_CAPSULES`, radii of an average adult) placed at the current
   root estimate, and each joint's pixel ray is cast into it: the first hit is
   where the camera should see a surface. Each sample then votes for a root
   depth ``z_measured - (z_model_hit - z_root)``.
3. **Outliers.** The votes' median and MAD reject samples that saw the
   background, another person, or a depth edge (``outlier_m`` at least); the
   inliers' median is the root depth. The root's x, y follow from the torso
   joints' pixels at that depth (undistorted rays, the camera's distortion
   included). Two or three rounds settle it (the model's hits move with the root).

It returns None where the torso has no usable depth (no valid pixels, fewer
than ``min_joints`` agreeing samples), and the caller falls back to
reprojection. Body sizes differ from the model by a few centimetres, which is
the floor of this method's error.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hdt_service.perception.placement import pixel_ray
from hdt_service.skeleton.camera import Camera
from hdt_service.skeleton.layouts import H36M17

MAX_DEPTH_M = 100.0
"""Depths above this (metres) are refused: a float file in millimetres, not a scene a camera measures."""

TORSO = tuple(H36M17.index(n) for n in ("pelvis", "r_hip", "l_hip", "spine", "thorax", "l_shoulder", "r_shoulder"))
"""H36M-17 joints on the rigid trunk, close to the pelvis: the most that :func:`root_from_depth` samples."""

HIPS = tuple(H36M17.index(n) for n in ("pelvis", "r_hip", "l_hip"))
"""The joints sampled by default: the lower trunk. A lifted pose's depth offsets of the spine, thorax and
shoulders from the pelvis carry its lean and size errors (several cm at 0.3-0.5 m from the pelvis);
the hips' (0.1 m) hardly do. On the validation views of ``bench/placement_validation.py`` (other clips,
detector noise, 2-4 m, cameras 1.3 and 2.2 m high) the root error fell from a mean of 8.3 cm with all of
:data:`TORSO` to 5.7 cm with these three."""

_J = H36M17.index
# (from, to, radius m). A point is a blend ((joint, weight), ...) of H36M-17 joints. Sizes are an
# average adult's: the trunk is three parallel capsules (a centre one, and one each side halfway to
# the hips and shoulders), so that it is wider (~0.31 m at the hips) than deep (~0.21 m), like a
# person's; the thighs start a quarter of the way down, as the hip joints sit inside the pelvis.
_Point = tuple[tuple[int, float], ...]
BODY_CAPSULES: tuple[tuple[_Point, _Point, float], ...] = (
    (((_J("pelvis"), 1.0),), ((_J("thorax"), 1.0),), 0.105),
    (((_J("pelvis"), 0.5), (_J("l_hip"), 0.5)), ((_J("thorax"), 0.5), (_J("l_shoulder"), 0.5)), 0.09),
    (((_J("pelvis"), 0.5), (_J("r_hip"), 0.5)), ((_J("thorax"), 0.5), (_J("r_shoulder"), 0.5)), 0.09),
    (((_J("thorax"), 1.0),), ((_J("neck"), 1.0),), 0.06),
    (((_J("neck"), 1.0),), ((_J("head"), 1.0),), 0.10),
    (((_J("l_shoulder"), 1.0),), ((_J("l_elbow"), 1.0),), 0.05),
    (((_J("l_elbow"), 1.0),), ((_J("l_wrist"), 1.0),), 0.04),
    (((_J("r_shoulder"), 1.0),), ((_J("r_elbow"), 1.0),), 0.05),
    (((_J("r_elbow"), 1.0),), ((_J("r_wrist"), 1.0),), 0.04),
    (((_J("l_hip"), 0.75), (_J("l_knee"), 0.25)), ((_J("l_knee"), 1.0),), 0.075),
    (((_J("l_knee"), 1.0),), ((_J("l_ankle"), 1.0),), 0.055),
    (((_J("r_hip"), 0.75), (_J("r_knee"), 0.25)), ((_J("r_knee"), 1.0),), 0.075),
    (((_J("r_knee"), 1.0),), ((_J("r_ankle"), 1.0),), 0.055),
)
"""The body model of step 2: capsules between (blends of) H36M-17 joints, radius in metres."""

DEFAULT_SURFACE_OFFSET_M = 0.08
"""Joint depth behind the surface when a joint's ray misses the body model (first round only)."""


class DepthError(ValueError):
    """A depth image is unreadable or not a depth image; the message names the file and the problem."""


# ------------------------------------------------------------------ files --
def load_depth(path: str | Path, rows: tuple[int, int] | None = None) -> np.ndarray:
    """Read one depth image as ``(H, W)`` float32 camera-frame z in metres, 0 where missing.

    ``rows = (first, last)`` (inclusive, clipped to the image) reads only those rows; the others
    are 0 (missing). Placement needs the rows around the torso joints, and a PNG's cost is its
    decompression, which can stop after the last row needed: see :func:`_png_rows` (a 16-bit
    greyscale PNG whose rows use the None, Sub or Up filters, as OpenCV writes them; any other PNG
    is decoded whole). A ``.npy`` is memory-mapped and only the rows are read and checked.

    * ``.png``: 16-bit single-channel, millimetres (0 = missing). An 8-bit or
      colour PNG is refused (it is not a depth image).
    * ``.npy``: a 2D floating-point array of metres; NaN, infinity and 0 mean
      missing. Integer ``.npy`` files are refused (unit unknown: write millimetres
      as a 16-bit PNG), and so are negative depths and depths above
      :data:`MAX_DEPTH_M` (wrong sign or unit: the whole file is suspect, so it is
      refused rather than partly used).

    ``(H, W, 1)`` arrays are accepted as ``(H, W)``.

    Raises:
        DepthError: naming the file and what is wrong.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise DepthError(f"{path}: no such depth file")
    if suffix == ".png":
        if rows is not None:
            part = _png_rows(path, *rows)
            if part is not None:
                return part
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DepthError(f"{path}: not a readable PNG image")
        img = _one_channel(img, path)
        if img.dtype != np.uint16:
            raise DepthError(f"{path}: a depth PNG must be 16-bit millimetres, got {img.dtype} pixels")
        return _keep_rows(img.astype(np.float32) / 1000.0, rows)
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False, mmap_mode="r")
        except (ValueError, OSError, EOFError) as e:
            raise DepthError(f"{path}: not a readable .npy array ({e})") from None
        arr = _one_channel(arr, path)
        if not np.issubdtype(arr.dtype, np.floating):
            raise DepthError(
                f"{path}: a depth .npy must hold float metres, got {arr.dtype} (write millimetres as a 16-bit PNG)"
            )
        if rows is not None:
            r0, r1 = max(int(rows[0]), 0), min(int(rows[1]), arr.shape[0] - 1)
            depth = np.zeros(arr.shape, dtype=np.float32)
            if r0 <= r1:
                part = np.asarray(arr[r0 : r1 + 1])
                depth[r0 : r1 + 1] = np.where(np.isfinite(part), part, 0.0)
        else:
            arr = np.asarray(arr)
            depth = np.where(np.isfinite(arr), arr, 0.0).astype(np.float32)
        if (depth < 0).any():
            raise DepthError(f"{path}: negative depth ({float(depth.min()):.3f} m); depth is camera-frame z >= 0")
        if (depth > MAX_DEPTH_M).any():
            raise DepthError(
                f"{path}: depth up to {float(depth.max()):.1f} m (> {MAX_DEPTH_M:g} m): millimetres saved as metres?"
            )
        return depth
    raise DepthError(f"{path}: a depth image is a 16-bit .png (millimetres) or a float .npy (metres), not {suffix!r}")


def _keep_rows(depth: np.ndarray, rows: tuple[int, int] | None) -> np.ndarray:
    """``depth`` with every row outside ``rows`` (inclusive) set to 0, as a partial read returns it."""
    if rows is not None:
        depth[: max(int(rows[0]), 0)] = 0.0
        depth[max(int(rows[1]) + 1, 0) :] = 0.0
    return depth


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_rows(path: Path, first: int, last: int) -> np.ndarray | None:
    """Rows ``first..last`` of a 16-bit greyscale, non-interlaced PNG as :func:`load_depth` returns them
    (``(H, W)`` float32 metres, other rows 0), inflating the image data only up to row ``last``; None
    for any PNG this does not handle (another format, the Average or Paeth filter in the rows needed,
    a damaged stream), which the caller then decodes whole with OpenCV (and its errors).

    PNG rows are filtered one by one (the first byte of each names its filter). None and Sub
    depend only on the row itself (Sub: each byte plus the one two bytes left of it, for 2-byte
    pixels), so a block of such rows is reconstructed at once by a cumulative sum modulo 256;
    Up adds the row above, so the rows are rebuilt from the last preceding None/Sub row on.
    """
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if data[:8] != _PNG_SIGNATURE:
        return None
    pos, ihdr, idat = 8, None, []
    while pos + 8 <= len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if kind == b"IHDR" and n == 13:
            ihdr = struct.unpack(">IIBBBBB", data[pos + 8 : pos + 21])
        elif kind == b"IDAT":
            idat.append(data[pos + 8 : pos + 8 + n])
        elif kind == b"IEND":
            break
        pos += 12 + n
    if ihdr is None or not idat:
        return None
    W, H, bits, colour, compression, filtering, interlace = ihdr
    if (bits, colour, compression, filtering, interlace) != (16, 0, 0, 0, 0) or W == 0 or H == 0:
        return None
    first, last = max(int(first), 0), min(int(last), H - 1)
    out = np.zeros((H, W), dtype=np.float32)
    if first > last:
        return out
    stride = 1 + 2 * W
    need = (last + 1) * stride
    try:
        raw = zlib.decompressobj().decompress(b"".join(idat), need)
    except zlib.error:
        return None
    if len(raw) < need:
        return None
    lines = np.frombuffer(raw, dtype=np.uint8).reshape(last + 1, stride)
    kinds = lines[:, 0]
    start = first
    while start > 0 and kinds[start] == 2:  # Up: needs the row above, back to a self-contained row
        start -= 1
    if kinds[start] == 2 or (kinds[start:] > 2).any():
        return None
    body = lines[start:, 1:].reshape(-1, W, 2)
    rec = np.empty_like(body)
    sub = kinds[start:] == 1
    rec[sub] = np.cumsum(body[sub], axis=1, dtype=np.uint8)
    rec[~sub] = body[~sub]
    for i in np.flatnonzero(kinds[start:] == 2):  # Up rows, in order (the row above is rebuilt first)
        rec[i] = body[i] + rec[i - 1]
    depth_mm = rec.reshape(-1, 2 * W).view(">u2")[first - start :]
    out[first : last + 1] = depth_mm.astype(np.float32) / 1000.0
    return out


def _one_channel(img: np.ndarray, path: Path) -> np.ndarray:
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim != 2:
        raise DepthError(f"{path}: a depth image has one channel, got shape {img.shape}")
    if img.size == 0:
        raise DepthError(f"{path}: empty depth image")
    return img


def _natural_key(path: Path) -> list[object]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def depth_files(directory: str | Path) -> list[Path]:
    """The depth images (``*.png``, ``*.npy``) of a ``--depth DIR`` in frame order (natural file-name order:
    ``frame_2`` before ``frame_10``), frame ``i`` of the colour source going with entry ``i``.

    Raises:
        DepthError: if the folder does not exist or holds no depth image.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DepthError(f"{directory}: no such depth folder")
    files = sorted((p for p in directory.iterdir() if p.is_file() and p.suffix.lower() in (".png", ".npy")),
                   key=_natural_key)  # fmt: skip
    if not files:
        raise DepthError(f"{directory}: no depth images (*.png millimetres or *.npy metres)")
    return files


# ------------------------------------------------------------ ray casting --
def _capsule_points(pose_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Endpoints ``(M, 3)``, ``(M, 3)`` and radii ``(M,)`` of :data:`BODY_CAPSULES` for a ``(17, 3)`` pose."""

    def point(spec: tuple[tuple[int, float], ...]) -> np.ndarray:
        return sum(w * pose_cam[j] for j, w in spec)

    a = np.array([point(c[0]) for c in BODY_CAPSULES])
    b = np.array([point(c[1]) for c in BODY_CAPSULES])
    r = np.array([c[2] for c in BODY_CAPSULES])
    return a, b, r


def ray_capsules(rays: np.ndarray, a: np.ndarray, b: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Distance along unit rays from the camera origin to the first capsule hit.

    Args:
        rays: ``(N, 3)`` unit directions, camera frame.
        a, b: ``(M, 3)`` capsule segment ends, camera-frame metres.
        radius: ``(M,)`` metres.

    Returns:
        ``(N,)`` metres along each ray, ``inf`` where it hits nothing in front of the camera.
    """
    d = rays[:, None, :]  # (N, 1, 3)
    ba = (b - a)[None]  # (1, M, 3)
    oa = -a[None]  # ray origin 0 minus a
    baba = np.sum(ba * ba, -1)
    bard = np.sum(ba * d, -1)
    baoa = np.sum(ba * oa, -1)
    rdoa = np.sum(d * oa, -1)
    oaoa = np.sum(oa * oa, -1)
    r2 = radius[None] ** 2
    # the infinite cylinder around the segment: A t^2 + 2 B t + C = 0 (scaled by |ba|^2)
    A = baba - bard**2
    B = baba * rdoa - baoa * bard
    C = baba * oaoa - baoa**2 - r2 * baba
    h = B**2 - A * C
    with np.errstate(divide="ignore", invalid="ignore"):
        t_body = (-B - np.sqrt(h)) / A
        y = baoa + t_body * bard
        body = (h >= 0) & (A > 1e-12) & (y > 0) & (y < baba) & (t_body > 0)
        # otherwise the nearer end cap (a sphere): t^2 + 2 b' t + c' = 0
        ends = [oa, (-b)[None]]
        best = np.full(A.shape, np.inf)
        for oc in ends:
            oc = np.broadcast_to(oc, d.shape[:1] + oc.shape[1:])
            bb = np.sum(d * oc, -1)
            cc = np.sum(oc * oc, -1) - r2
            hh = bb**2 - cc
            t = -bb - np.sqrt(hh)
            best = np.where((hh >= 0) & (t > 0) & (t < best), t, best)
        hit = np.where(body, t_body, best)
    return hit.min(axis=1)


# -------------------------------------------------------------- placement --
def sample_depth(depth: np.ndarray, pixels: np.ndarray, window_px: int = 7, min_valid: float = 0.25) -> np.ndarray:
    """Median valid depth ``(N,)`` metres in a ``window_px`` square around each pixel ``(N, 2)``; NaN where
    fewer than ``min_valid`` of the window's pixels have depth or the pixel is outside the image."""
    H, W = depth.shape
    half = max(int(window_px) // 2, 0)
    out = np.full(len(pixels), np.nan)
    for k, (u, v) in enumerate(np.asarray(pixels, dtype=np.float64)[:, :2]):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        c, r = round(u), round(v)
        if not (0 <= c < W and 0 <= r < H):
            continue
        win = depth[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1]
        vals = win[win > 0]
        if vals.size >= max(1, min_valid * (2 * half + 1) ** 2):
            out[k] = float(np.median(vals))
    return out


def root_from_depth(
    pixels: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    pose_cam: np.ndarray,
    *,
    min_confidence: float = 0.3,
    window_px: int = 7,
    min_joints: int = 2,
    outlier_m: float = 0.08,
    iterations: int = 3,
    body_model: bool = True,
    joints: tuple[int, ...] = HIPS,
    xy_from_pelvis: bool = False,
) -> np.ndarray | None:
    """The root (pelvis) position ``(3,)`` in the camera frame, metres, from a depth image; None without one.

    Args:
        pixels: ``(17, 3)`` detected (distorted) pixels and confidence, H36M-17 order.
        depth: ``(H, W)`` camera-frame z in metres, 0 = missing (:func:`load_depth`), aligned with
            ``camera`` and of its resolution.
        camera: the colour camera (intrinsics and distortion are used; extrinsics are not).
        pose_cam: ``(17, 3)`` lifted pose, camera frame, metres, relative to the pelvis.
        min_confidence: torso joints below this confidence are not sampled.
        window_px: side of the square window sampled around each joint's pixel.
        min_joints: fewest agreeing torso samples that place the root; fewer gives None.
        outlier_m: a sample whose root vote is farther than this (or 3 robust sigmas, if larger) from
            the median vote is rejected.
        iterations: rounds of (ray cast, vote, re-place).
        body_model: False puts every joint a fixed :data:`DEFAULT_SURFACE_OFFSET_M` behind the surface
            its pixel sees, without the body model's ray casting (the ablation of ``bench/depth_placement.py``).
        joints: the H36M-17 joints sampled (default :data:`HIPS`; :data:`TORSO` was the default before).
        xy_from_pelvis: True: with the pelvis detected, the root's x, y come from its own pixel ray at
            the found depth (no lifted offsets); False (default): from the confidence-weighted mean over
            the sampled joints' rays and lifted offsets (with the hips' small offsets, this averages the
            detection noise of three pixels: 5.7 vs 6.0 cm on the validation views).

    Returns:
        ``(3,)`` camera-frame metres, or None when the torso has no usable depth.

    Raises:
        ValueError: on shapes that do not match (the depth image vs the camera's resolution included).
    """
    px = np.asarray(pixels, dtype=np.float64)
    rel = np.asarray(pose_cam, dtype=np.float64)
    if px.shape != (17, 3):
        raise ValueError(f"pixels must be (17, 3) pixels + confidence, got {px.shape}")
    if rel.shape != (17, 3):
        raise ValueError(f"pose_cam must be (17, 3) metres, got {rel.shape}")
    depth = np.asarray(depth)
    if depth.shape != (camera.res_h, camera.res_w):
        raise ValueError(
            f"depth image is {depth.shape[1] if depth.ndim == 2 else '?'}x{depth.shape[0]} "
            f"(shape {depth.shape}), camera {camera.id} is {camera.res_w}x{camera.res_h}: not aligned"
        )
    torso = np.array(joints)
    conf = np.nan_to_num(px[torso, 2], nan=0.0)
    ok = (conf >= min_confidence) & np.isfinite(px[torso, :2]).all(1)
    if not np.isfinite(rel[torso]).all():
        return None
    joints, conf = torso[ok], conf[ok]
    if joints.size < min_joints:
        return None
    z_meas = sample_depth(depth, px[joints, :2], window_px)
    has = np.isfinite(z_meas)
    joints, conf, z_meas = joints[has], conf[has], z_meas[has]
    if joints.size < min_joints:
        return None
    rays = pixel_ray(camera, px[joints, :2])  # (n, 3), z = 1
    units = rays / np.linalg.norm(rays, axis=1, keepdims=True)

    pelvis = _J("pelvis")
    pelvis_ray = None
    if xy_from_pelvis and np.nan_to_num(px[pelvis, 2]) >= min_confidence and np.isfinite(px[pelvis, :2]).all():
        pelvis_ray = pixel_ray(camera, px[pelvis, :2])

    def root_xy(z: float) -> np.ndarray:
        if pelvis_ray is not None:
            return pelvis_ray * z
        # pinhole: x_i (T_z + Z_i) = T_x + X_i for each sampled joint; confidence-weighted mean
        xy = rays[:, :2] * (z + rel[joints, 2:3]) - rel[joints, :2]
        return np.array([*np.average(xy, axis=0, weights=conf), z])

    votes = z_meas + DEFAULT_SURFACE_OFFSET_M - rel[joints, 2]
    for _ in range(max(int(iterations), 1) if body_model else 0):
        root = _vote(votes, outlier_m, min_joints, root_xy)
        if root is None:
            return None
        a, b, r = _capsule_points(root + rel)
        z_hit = ray_capsules(units, a, b, r) * units[:, 2]
        # a ray that misses the model (a pixel just off the body) keeps the fixed offset
        offset = np.where(np.isfinite(z_hit), z_hit - root[2], rel[joints, 2] - DEFAULT_SURFACE_OFFSET_M)
        votes = z_meas - offset
    return _vote(votes, outlier_m, min_joints, root_xy)


def _vote(
    votes: np.ndarray, outlier_m: float, min_joints: int, root_xy: Callable[[float], np.ndarray]
) -> np.ndarray | None:
    """The root from the root-depth votes ``(n,)``: the median of the inliers (median +- max(outlier_m, 3 MAD))."""
    v = votes
    med = np.median(v)
    mad = 1.4826 * np.median(np.abs(v - med))
    keep = np.abs(v - med) <= max(outlier_m, 3.0 * mad)
    if keep.sum() < min_joints:
        return None
    return root_xy(float(np.mean(v[keep])))


def place_by_depth(
    pose_rel_cam: np.ndarray,
    pixels: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    **kwargs: Any,
) -> np.ndarray | None:
    """World-frame skeleton ``(17, 3)`` metres (z-up) placed by :func:`root_from_depth`; None without depth.

    ``world = camera_to_world(root_cam + pose_rel_cam)`` with the camera's extrinsics
    (``X_cam = R_world_to_cam (X_world - t)``). ``kwargs`` go to :func:`root_from_depth`.
    """
    rel = np.asarray(pose_rel_cam, dtype=np.float64)
    root = root_from_depth(pixels, depth, camera, rel, **kwargs)
    if root is None:
        return None
    return camera.camera_to_world(root[None, :] + rel)
