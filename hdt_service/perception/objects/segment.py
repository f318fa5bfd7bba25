"""Object regions in a depth image without a mask: remove the support planes, cluster the rest.

Planes are fitted by RANSAC to a subsample of the back-projected pixels, one after the other (the
bench, then the floor or a wall seen beside it; up to ``MAX_PLANES``, while a plane spans more than
twice the object's diameter); pixels more than ``PLANE_CLEARANCE_M`` in front of every plane (towards
the camera) are candidates. 8-connected components of them, with enough pixels and a 3D extent that
an object of the given diameter could have, are the regions, largest first; when none fits, depth
edges split the candidates (touching objects) and the components are taken again.
"""

from __future__ import annotations

import numpy as np

from hdt_service.perception.objects.geometry import backproject

PLANE_TOL_M = 0.006
PLANE_CLEARANCE_M = 0.008
EDGE_STEP_M = 0.02
MAX_PLANES = 3


def fit_plane(points: np.ndarray, rng: np.random.Generator, iterations: int = 150,
              tol: float = PLANE_TOL_M) -> tuple[np.ndarray, float, float] | None:
    """RANSAC plane ``n . x + d = 0`` (unit ``n`` towards the camera) with its inlier fraction; None if degenerate."""
    if len(points) < 50:
        return None
    best = (0, None, None)
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        d = -n @ a
        count = int((np.abs(points @ n + d) < tol).sum())
        if count > best[0]:
            best = (count, n, d)
    count, n, d = best
    if n is None:
        return None
    inl = np.abs(points @ n + d) < tol
    # least-squares refit on the inliers
    q = points[inl]
    centroid = q.mean(0)
    n = np.linalg.eigh(np.cov((q - centroid).T))[1][:, 0]  # the smallest-variance direction
    d = -n @ centroid
    if d < 0:  # orient towards the camera (the origin is on the positive side)
        n, d = -n, -d
    return n, float(d), count / len(points)


def object_regions(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, diameter: float,
                   rng: np.random.Generator | None = None, min_pixels: int = 30,
                   max_regions: int = 3) -> list[np.ndarray]:
    """Boolean masks of regions that could be an object of ``diameter`` (metres), largest first (maybe none)."""
    import cv2

    rng = rng or np.random.default_rng(0)
    valid = depth > 0
    if valid.sum() < min_pixels:
        return []
    H, W = depth.shape
    ray_u = ((np.arange(W) - cx) / fx)[None, :]
    ray_v = ((np.arange(H) - cy) / fy)[:, None]
    keep = valid.copy()
    step = max(1, int(np.sqrt(valid.sum() / 4000)))
    for _ in range(MAX_PLANES):  # the bench, then e.g. the floor or a wall beyond it
        sub = keep[::step, ::step]
        zs = depth[::step, ::step][sub].astype(np.float64)
        if len(zs) < 50:
            break
        vs, us = np.nonzero(sub)
        pts = np.stack([(us * step - cx) / fx * zs, (vs * step - cy) / fy * zs, zs], axis=1)
        plane = fit_plane(pts, rng)
        if plane is None or plane[2] < 0.2:
            break
        n, d, _ = plane
        on = pts[np.abs(pts @ n + d) < PLANE_TOL_M]
        # the inliers' 5-95 % spread, not min to max: a plane through one object's face also passes a few
        # points of another one far away (in a depth image cut to a region, little else is left), and
        # those alone would make a face look as wide as a support surface
        if len(on) == 0 or np.linalg.norm(np.subtract(*np.percentile(on, [95, 5], axis=0))) < 2.0 * diameter:
            break  # a face of an object, not a support surface
        # signed distance of every pixel's point from the plane: z (n . ray) + d, the ray's z being 1
        dist = depth * (n[0] * ray_u + n[1] * ray_v + n[2]) + d
        # a plane's own pixels and what lies behind it go; what stands in front of it stays
        keep &= dist > PLANE_CLEARANCE_M
    cand = keep
    regions = _components(depth, cand, fx, fy, cx, cy, diameter, rng, min_pixels, max_regions)
    if not regions:  # touching objects: split at depth edges (which also cut an object's own steps)
        big = np.where(valid, depth, 1e3).astype(np.float32)
        lo = cv2.erode(big, np.ones((3, 3), np.uint8))
        hi = cv2.dilate(np.where(valid, depth, 0).astype(np.float32), np.ones((3, 3), np.uint8))
        regions = _components(depth, cand & ~(valid & ((hi - lo) > EDGE_STEP_M)), fx, fy, cx, cy, diameter, rng,
                              min_pixels, max_regions)
    return regions


def _components(depth, cand, fx, fy, cx, cy, diameter, rng, min_pixels, max_regions) -> list[np.ndarray]:
    """8-connected components of ``cand`` whose 3D extent fits ``diameter``, largest first."""
    import cv2

    _n, labels, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=8)
    regions = []
    for lab in np.argsort(-stats[:, cv2.CC_STAT_AREA]):
        if lab == 0 or stats[lab, cv2.CC_STAT_AREA] < min_pixels:
            continue
        x, y, w, h = (int(v) for v in stats[lab, :4])
        m = np.zeros(cand.shape, dtype=bool)
        m[y:y + h, x:x + w] = labels[y:y + h, x:x + w] == lab
        pts = backproject(depth[y:y + h, x:x + w], m[y:y + h, x:x + w], fx, fy, cx, cy, x, y)
        if len(pts) > 400:
            pts = pts[rng.choice(len(pts), 400, replace=False)]
        extent = float(np.linalg.norm(pts.max(0) - pts.min(0)))
        if 0.2 * diameter <= extent <= 1.5 * diameter:
            regions.append(m)
        if len(regions) >= max_regions:
            break
    return regions
