"""Depth and mask images of a triangle mesh at a pose, seen by a pinhole camera; RGB-D sensor noise.

Frames and units: the pose ``(R, t)`` maps model to camera, ``x_cam = R @ x_model + t`` (metres);
camera x right, y down, z forward; a pixel's centre is at integer coordinates (OpenCV's
convention): pixel ``(row v, col u)`` sees the ray through ``((u - cx) / fx, (v - cy) / fy, 1)``.
Depth images hold z (not the ray length) in metres, ``0`` where nothing is seen.

Two renderers give the same image:

* ``backend="raster"`` (default): a z-buffer rasteriser compiled with numba; a 128x128 view
  of a few thousand triangles takes well under a millisecond, which is what building
  codebooks of thousands of views and verifying pose candidates need.
* ``backend="rays"``: trimesh ray casting (``embreex`` when installed, else trimesh's
  rtree-backed ``ray_triangle``): slower, independent of the rasteriser; the tests and the
  benchmark's scenes use it so that estimation is never scored on its own renderer.

:class:`SensorNoise` adds what a RealSense-class stereo camera does to a perfect depth image:
axial Gaussian noise growing with depth squared, missing pixels along depth edges (and a few
at random), 1 mm quantisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

NEAR_M = 0.01
"""Triangles with a vertex closer than this (metres, camera z) are not drawn."""


class RenderError(ValueError):
    """Bad renderer input (intrinsics, pose, mesh arrays); the message names the value."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: focal lengths and principal point in pixels, image size (no distortion).

    The JSON form (``K.json`` of ``hdt objects estimate``) is ``{"fx", "fy", "cx", "cy", "width", "height"}``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
                raise RenderError(f"intrinsics {name} must be a finite number, got {v!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise RenderError(f"intrinsics fx, fy must be > 0, got fx={self.fx}, fy={self.fy}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 16384:
                raise RenderError(f"intrinsics {name} must be an integer in 1..16384, got {v!r}")

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def window(self, u0: int, v0: int, width: int, height: int) -> Intrinsics:
        """The camera of the sub-image whose top-left pixel is ``(u0, v0)`` (render only a crop)."""
        return Intrinsics(self.fx, self.fy, self.cx - u0, self.cy - v0, int(width), int(height))

    def to_json(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height}


@numba.njit(cache=True, nogil=True)
def _rasterise(v_cam, faces, fx, fy, cx, cy, width, height, depth, face_id):  # pragma: no cover - compiled
    """Z-buffer: for each triangle, interpolate 1/z (affine in the image) over the pixels it covers."""
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        z0, z1, z2 = v_cam[a, 2], v_cam[b, 2], v_cam[c, 2]
        if z0 < NEAR_M or z1 < NEAR_M or z2 < NEAR_M:
            continue
        u0 = fx * v_cam[a, 0] / z0 + cx
        w0 = fy * v_cam[a, 1] / z0 + cy
        u1 = fx * v_cam[b, 0] / z1 + cx
        w1 = fy * v_cam[b, 1] / z1 + cy
        u2 = fx * v_cam[c, 0] / z2 + cx
        w2 = fy * v_cam[c, 1] / z2 + cy
        area = (u1 - u0) * (w2 - w0) - (u2 - u0) * (w1 - w0)
        if abs(area) < 1e-12:
            continue
        umin = max(math.ceil(min(u0, u1, u2)), 0)
        umax = min(math.floor(max(u0, u1, u2)), width - 1)
        vmin = max(math.ceil(min(w0, w1, w2)), 0)
        vmax = min(math.floor(max(w0, w1, w2)), height - 1)
        if umin > umax or vmin > vmax:
            continue
        inv = 1.0 / area
        iz0, iz1, iz2 = 1.0 / z0, 1.0 / z1, 1.0 / z2
        eps = -1e-9
        for v in range(vmin, vmax + 1):
            for u in range(umin, umax + 1):
                # barycentric coordinates of the pixel centre (u, v)
                l0 = ((u1 - u) * (w2 - v) - (u2 - u) * (w1 - v)) * inv
                l1 = ((u2 - u) * (w0 - v) - (u0 - u) * (w2 - v)) * inv
                l2 = 1.0 - l0 - l1
                if l0 < eps or l1 < eps or l2 < eps:
                    continue
                z = 1.0 / (l0 * iz0 + l1 * iz1 + l2 * iz2)
                if depth[v, u] == 0.0 or z < depth[v, u]:
                    depth[v, u] = z
                    face_id[v, u] = f


def _check_pose(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise RenderError(f"pose must be a finite 3x3 R and 3-vector t, got shapes {R.shape}, {t.shape}")
    return R, t


def render_depth(vertices: np.ndarray, faces: np.ndarray, R: np.ndarray, t: np.ndarray, K: Intrinsics,
                 *, backend: str = "raster", mesh=None) -> np.ndarray:
    """Render a mesh's depth image: ``(height, width)`` float32 metres (camera z), 0 = background.

    Args:
        vertices: ``(V, 3)`` model-frame metres; faces: ``(F, 3)`` vertex indices.
        R, t: model-to-camera pose (``x_cam = R x + t``).
        K: the camera.
        backend: ``raster`` (numba z-buffer) or ``rays`` (trimesh ray casting, ``mesh`` is reused when given).
    """
    R, t = _check_pose(R, t)
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64))
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise RenderError(f"vertices must be (V, 3) and faces (F, 3), got {v.shape} and {f.shape}")
    if backend == "raster":
        depth = np.zeros((K.height, K.width), dtype=np.float64)
        face_id = np.full((K.height, K.width), -1, dtype=np.int64)
        v_cam = np.ascontiguousarray(v @ R.T + t)
        _rasterise(v_cam, f, float(K.fx), float(K.fy), float(K.cx), float(K.cy), K.width, K.height, depth, face_id)
        return depth.astype(np.float32)
    if backend == "rays":
        return _render_rays(v, f, R, t, K, mesh)
    raise RenderError(f"backend must be 'raster' or 'rays', got {backend!r}")


def _ray_intersector(mesh):
    """trimesh's fastest available intersector: embree (``embreex``) if importable, else ``ray_triangle``."""
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh)
    except Exception:  # embreex not installed (ImportError), or a broken build
        from trimesh.ray.ray_triangle import RayMeshIntersector

        return RayMeshIntersector(mesh)


def _render_rays(v: np.ndarray, f: np.ndarray, R: np.ndarray, t: np.ndarray, K: Intrinsics, mesh) -> np.ndarray:
    import trimesh

    if mesh is None or len(mesh.vertices) != len(v):
        mesh = trimesh.Trimesh(v, f, process=False)
    # cast only through the pixels of the projected bounding box (the rest sees nothing)
    v_cam = v @ R.T + t
    depth = np.zeros((K.height, K.width), dtype=np.float32)
    front = v_cam[:, 2] > NEAR_M
    if not front.any():
        return depth
    uv = v_cam[front, :2] / v_cam[front, 2:3] * [K.fx, K.fy] + [K.cx, K.cy]
    u0, v0 = np.floor(uv.min(0)).astype(int)
    u1, v1 = np.ceil(uv.max(0)).astype(int)
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, K.width - 1), min(v1, K.height - 1)
    if u0 > u1 or v0 > v1:
        return depth
    uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
    d_cam = np.stack([(uu.ravel() - K.cx) / K.fx, (vv.ravel() - K.cy) / K.fy, np.ones(uu.size)], axis=1)
    # rays in the model frame: origin = camera centre, direction R^T d
    origin = -R.T @ t
    dirs = d_cam @ R  # rows: R^T d
    locs, ray_idx, _ = _ray_intersector(mesh).intersects_location(
        np.repeat(origin[None], len(dirs), axis=0), dirs, multiple_hits=False)
    if len(ray_idx):
        z = (locs @ R.T + t)[:, 2]
        flat = np.zeros(uu.size)
        # several hits per ray can come back from ray_triangle: keep the nearest
        order = np.argsort(-z)
        flat[ray_idx[order]] = z[order]
        depth[v0:v1 + 1, u0:u1 + 1] = flat.reshape(uu.shape)
    return depth


def look_at(direction: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Rotation model-to-camera of a camera on the unit vector ``direction`` (from the model origin) looking at it.

    The camera's z axis points from the camera to the origin (``-direction``); its y axis (image down)
    is as close as possible to ``-up`` (``up`` = model z unless ``direction`` is nearly parallel to it, then y).
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    z = -d
    if up is None:
        up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = np.cross(-np.asarray(up, dtype=np.float64), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: camera axes in the model frame -> R maps model to camera


@dataclass(frozen=True)
class SensorNoise:
    """A RealSense-class depth sensor's errors, applied by :meth:`apply` to a perfect depth image.

    Attributes:
        sigma_a_m, sigma_b_per_m, sigma_z0_m: axial noise sigma(z) = a + b (z - z0)^2 metres (the
            Nguyen et al. 2012 structured-light model; 1.2 mm + 1.9 mm/m^2, 0.4 m).
        edge_step_m: a pixel whose 3x3 neighbourhood spans more depth than this is on a depth edge.
        edge_drop: probability that an edge pixel is missing (stereo matching fails there).
        random_drop: probability that any other pixel is missing.
        quantum_m: depth quantisation (1 mm: a 16-bit millimetre image).
    """

    sigma_a_m: float = 0.0012
    sigma_b_per_m: float = 0.0019
    sigma_z0_m: float = 0.4
    edge_step_m: float = 0.02
    edge_drop: float = 0.5
    random_drop: float = 0.01
    quantum_m: float = 0.001

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Axial noise standard deviation (metres) at depth ``z`` (metres)."""
        return self.sigma_a_m + self.sigma_b_per_m * (np.asarray(z) - self.sigma_z0_m) ** 2

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of ``depth`` (float32 metres, 0 = missing): edges dropped, noise added, quantised."""
        import cv2

        d = np.asarray(depth, dtype=np.float32)
        valid = d > 0
        big = np.where(valid, d, 1e3).astype(np.float32)
        lo = cv2.erode(big, np.ones((3, 3), np.uint8))
        hi = cv2.dilate(np.where(valid, d, 0).astype(np.float32), np.ones((3, 3), np.uint8))
        edge = valid & ((hi - lo) > self.edge_step_m)
        drop = (edge & (rng.random(d.shape) < self.edge_drop)) | (rng.random(d.shape) < self.random_drop)
        noisy = d + rng.standard_normal(d.shape).astype(np.float32) * self.sigma(d).astype(np.float32)
        if self.quantum_m > 0:
            noisy = np.round(noisy / self.quantum_m) * self.quantum_m
        out = np.where(valid & ~drop & (noisy > 0), noisy, 0.0)
        return out.astype(np.float32)
