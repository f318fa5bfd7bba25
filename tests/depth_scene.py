"""Synthetic depth images of a known body, for the depth-placement tests.

The body is rendered with *ellipsoids* (a two-part trunk wider than deep, limbs,
head) over a floor and a back wall: a different shape from the capsule model that
:mod:`hdt_service.perception.depth` dresses the lifted pose in, so the tests see
the model error a real person would cause, not the model's own geometry.
"""

from __future__ import annotations

import numpy as np

from hdt_service.perception.placement import pixel_ray
from hdt_service.skeleton.camera import Camera

# H36M-17 standing pose in a body frame: x = the person's left, y = forward, z = up (metres)
STANDING = np.array([
    [0.0, 0.0, 0.95],      # pelvis
    [-0.13, 0.0, 0.93],    # r_hip
    [-0.13, 0.03, 0.50],   # r_knee
    [-0.13, -0.02, 0.08],  # r_ankle
    [0.13, 0.0, 0.93],     # l_hip
    [0.13, 0.03, 0.50],    # l_knee
    [0.13, -0.02, 0.08],   # l_ankle
    [0.0, 0.0, 1.19],      # spine
    [0.0, 0.0, 1.45],      # thorax
    [0.0, 0.07, 1.58],     # neck/nose
    [0.0, 0.02, 1.70],     # head
    [0.18, 0.0, 1.42],     # l_shoulder
    [0.20, 0.0, 1.14],     # l_elbow
    [0.21, 0.04, 0.88],    # l_wrist
    [-0.18, 0.0, 1.42],    # r_shoulder
    [-0.20, 0.0, 1.14],    # r_elbow
    [-0.21, 0.04, 0.88],   # r_wrist
])  # fmt: skip


def working_pose() -> np.ndarray:
    """Forearms across the belly (a worker at a bench): they cover the pelvis and spine from the front."""
    p = STANDING.copy()
    p[12] = [0.21, 0.08, 1.16]
    p[13] = [-0.02, 0.24, 1.02]
    p[15] = [-0.21, 0.08, 1.16]
    p[16] = [0.02, 0.26, 1.05]
    return p


def body_to_world(pose_body: np.ndarray, yaw: float, xy: tuple[float, float]) -> np.ndarray:
    """Turn the body frame by ``yaw`` (rad, about z) and move it to ``xy`` on the floor."""
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return pose_body @ Rz.T + np.array([xy[0], xy[1], 0.0])


def looking_camera(position: np.ndarray, target: np.ndarray, res: tuple[int, int] = (480, 360),
                   f: float = 430.0, distortion: bool = True, ident: str = "depth") -> Camera:
    """A camera at ``position`` (world) looking at ``target``; x right, y down, z forward."""
    fwd = target - position
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    w, h = res
    return Camera(
        id=ident, res_w=w, res_h=h, focal_length=np.array([f, f * 1.002]), center=np.array([w / 2 + 3.0, h / 2 - 2.0]),
        radial=np.array([-0.06, 0.02, 0.0]) if distortion else np.zeros(3),
        tangential=np.array([4e-4, -3e-4]) if distortion else np.zeros(2),
        R_world_to_cam=np.stack([right, down, fwd]), translation=np.asarray(position, dtype=np.float64),
    )


def _ellipsoids(world: np.ndarray, yaw: float, girth: float = 1.0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(centre, rotation body->world (columns = axes), semi-axes) of the body's parts, world frame; ``girth``
    scales the trunk's width and depth."""
    c, s = np.cos(yaw), np.sin(yaw)
    R_body = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    parts = []
    pelvis, spine, thorax = world[0], world[7], world[8]
    # trunk: pelvis (0.34 m wide, 0.22 m deep) and chest (0.32 x 0.22 m), deltoids over the shoulder joints
    parts.append((pelvis + [0, 0, 0.03], R_body, np.array([0.17 * girth, 0.11 * girth, 0.15])))
    parts.append((0.5 * (spine + thorax), R_body, np.array([0.16 * girth, 0.11 * girth, 0.22])))
    parts.extend((world[j], R_body, np.array([0.055, 0.055, 0.055])) for j in (11, 14))
    parts.append((world[10] - [0, 0, 0.03], R_body, np.array([0.085, 0.1, 0.115])))
    for a, b, r in ((1, 2, 0.075), (2, 3, 0.05), (4, 5, 0.075), (5, 6, 0.05), (11, 12, 0.045), (12, 13, 0.038),
                    (14, 15, 0.045), (15, 16, 0.038), (8, 9, 0.055)):  # fmt: skip
        axis = world[b] - world[a]
        L = np.linalg.norm(axis)
        u = axis / L
        v = np.cross(u, [0.3, 0.5, 0.8])
        v /= np.linalg.norm(v)
        parts.append((0.5 * (world[a] + world[b]), np.stack([u, v, np.cross(u, v)], axis=1),
                      np.array([0.5 * L + 0.6 * r, r, r])))  # fmt: skip
    return parts


def render_depth(camera: Camera, world: np.ndarray, yaw: float, wall_m: float = 7.0, girth: float = 1.0) -> np.ndarray:
    """Exact ``(H, W)`` camera-frame z of the first surface per pixel: body, floor (z = 0), back wall."""
    H, W = camera.res_h, camera.res_w
    uu, vv = np.meshgrid(np.arange(W) + 0.0, np.arange(H) + 0.0)
    rays = pixel_ray(camera, np.stack([uu, vv], -1).reshape(-1, 2))
    d_cam = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    d_world = d_cam @ camera.R_world_to_cam  # directions, world frame
    o = camera.translation
    best = np.full(len(d_cam), np.inf)
    # the body only within its image box (0.35 m around the joints): rendering stays fast
    box = camera.project(camera.world_to_camera(world))
    pad = 0.35 * camera.focal_length[0] / camera.world_to_camera(world)[:, 2].min()
    (u0, v0), (u1, v1) = box.min(0) - pad, box.max(0) + pad
    near = ((uu >= u0) & (uu <= u1) & (vv >= v0) & (vv <= v1)).reshape(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = -o[2] / d_world[:, 2]
        best = np.where(t_floor > 0, t_floor, best)
        t_wall = wall_m / d_cam[:, 2]  # a wall facing the camera at z = wall_m
        best = np.minimum(best, np.where(t_wall > 0, t_wall, np.inf))
        sub = best[near]
        for centre, R, semi in _ellipsoids(world, yaw, girth):
            p = ((o - centre) @ R) / semi
            q = (d_world[near] @ R) / semi
            a = np.sum(q * q, 1)
            b = np.sum(p * q, 1)
            c = p @ p - 1.0
            h = b * b - a * c
            t = (-b - np.sqrt(h)) / a
            sub = np.where((h >= 0) & (t > 0) & (t < sub), t, sub)
        best[near] = sub
    z = best * d_cam[:, 2]
    return np.where(np.isfinite(z), z, 0.0).reshape(H, W)


def sensor(depth: np.ndarray, rng: np.random.Generator, rel_noise: float = 0.01, holes: float = 0.2) -> np.ndarray:
    """A stereo depth sensor's faults on an exact image: noise growing with depth (``rel_noise`` x z per pixel,
    plus a smooth 1 cm ripple), ``holes`` of the pixels lost at random, half of the pixels at depth edges lost,
    and the rest of the edge pixels "flying" (between foreground and background)."""
    import cv2

    z = depth.astype(np.float64)
    ripple = cv2.GaussianBlur(rng.normal(size=z.shape), (0, 0), 6)
    ripple *= 0.01 / max(ripple.std(), 1e-9)
    out = z + rng.normal(size=z.shape) * rel_noise * z + ripple
    gy, gx = np.gradient(z)
    edge = np.hypot(gx, gy) > 0.15
    flying = edge & (rng.random(z.shape) < 0.5)
    out[flying] = z[flying] + rng.random(int(flying.sum())) * 1.0
    out[edge & ~flying] = 0.0
    out[rng.random(z.shape) < holes] = 0.0
    out[z <= 0] = 0.0
    return out.astype(np.float32)
