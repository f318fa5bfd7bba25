"""Separation distances between capsules (robot links, human limbs, obstacles).

d_rh (robot-human) and d_ro (robot-obstacle) of the co-evolution paper are the
smallest signed gaps between the robot's link capsules and the human's limb
capsules / the obstacles, metres (negative = penetration), with the closest
points on both sides. All pairs of two capsule sets come from one compiled
call, so one env step costs one call. Why not coal: its per-pair Python call
(~2 us each, ~100 pairs per step) costs more than the whole step budget.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

_EPS = 1e-12


@dataclass(frozen=True)
class Separation:
    """The closest pair between two capsule sets.

    Attributes:
        distance: signed gap, metres (surface to surface; < 0 = overlap).
        point_a, point_b: closest surface points on set a / set b, world metres.
        index_a, index_b: which capsule of each set.
    """

    distance: float
    point_a: np.ndarray
    point_b: np.ndarray
    index_a: int
    index_b: int


def segment_closest_points(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points between segments p1-q1 and p2-q2, batched over leading axes.

    Inputs ``(..., 3)`` metres. Returns ``(distance (...), c1 (..., 3), c2 (..., 3))``
    (Ericson, Real-Time Collision Detection, 5.1.9; degenerate segments are points).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.maximum(np.einsum("...i,...i->...", d1, d1), _EPS)
    e = np.maximum(np.einsum("...i,...i->...", d2, d2), _EPS)
    b = np.einsum("...i,...i->...", d1, d2)
    c = np.einsum("...i,...i->...", d1, r)
    f = np.einsum("...i,...i->...", d2, r)
    denom = a * e - b * b
    s = np.where(denom > _EPS * a * e, np.clip((b * f - c * e) / np.maximum(denom, _EPS), 0.0, 1.0), 0.0)
    t = (b * s + f) / e
    s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    c1 = p1 + d1 * s[..., None]
    c2 = p2 + d2 * t[..., None]
    return np.linalg.norm(c1 - c2, axis=-1), c1, c2


@njit(cache=True)
def _axis_distance(px, py, pz, ux, uy, uz, a, qx, qy, qz, vx, vy, vz):  # pragma: no cover - compiled
    """(distance, s, t) between segment axes p + s u and q + t v (``a`` = max(|u|^2, 1e-12))."""
    rx, ry, rz = px - qx, py - qy, pz - qz
    e = max(vx * vx + vy * vy + vz * vz, 1e-12)
    b = ux * vx + uy * vy + uz * vz
    c = ux * rx + uy * ry + uz * rz
    f = vx * rx + vy * ry + vz * rz
    denom = a * e - b * b
    # Ericson 5.1.9 as alternating clamped minimisation: any s works for parallel segments
    sv = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-12 * a * e else 0.0
    tv = min(max((b * sv + f) / e, 0.0), 1.0)
    sv = min(max((b * tv - c) / a, 0.0), 1.0)
    dx = rx + sv * ux - tv * vx
    dy = ry + sv * uy - tv * vy
    dz = rz + sv * uz - tv * vz
    return np.sqrt(dx * dx + dy * dy + dz * dz), sv, tv


@njit(cache=True, fastmath=False)
def _capsule_gaps(seg_a, rad_a, seg_b, rad_b, gaps, s_out, t_out):  # pragma: no cover - compiled
    K, M = seg_a.shape[0], seg_b.shape[0]
    for i in range(K):
        px, py, pz = seg_a[i, 0, 0], seg_a[i, 0, 1], seg_a[i, 0, 2]
        ux, uy, uz = seg_a[i, 1, 0] - px, seg_a[i, 1, 1] - py, seg_a[i, 1, 2] - pz
        a = max(ux * ux + uy * uy + uz * uz, 1e-12)
        for j in range(M):
            qx, qy, qz = seg_b[j, 0, 0], seg_b[j, 0, 1], seg_b[j, 0, 2]
            d, sv, tv = _axis_distance(px, py, pz, ux, uy, uz, a, qx, qy, qz, seg_b[j, 1, 0] - qx,
                                       seg_b[j, 1, 1] - qy, seg_b[j, 1, 2] - qz)
            gaps[i, j] = d - rad_a[i] - rad_b[j]
            s_out[i, j] = sv
            t_out[i, j] = tv


def capsule_distance_matrix(seg_a: np.ndarray, rad_a: np.ndarray, seg_b: np.ndarray, rad_b: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed gaps between every capsule of a ``(K, 2, 3)`` and of b ``(M, 2, 3)`` (metres).

    Returns ``(gaps (K, M), s (K, M), t (K, M))`` where ``s``/``t`` locate the closest
    axis points as fractions along each segment. A compiled loop (numba): this runs
    once per env step, and ~40 tiny numpy calls would cost ten times as much.
    """
    K, M = len(seg_a), len(seg_b)
    gaps, s, t = np.empty((K, M)), np.empty((K, M)), np.empty((K, M))
    _capsule_gaps(np.ascontiguousarray(seg_a, dtype=np.float64), np.ascontiguousarray(rad_a, dtype=np.float64),
                  np.ascontiguousarray(seg_b, dtype=np.float64), np.ascontiguousarray(rad_b, dtype=np.float64),
                  gaps, s, t)
    return gaps, s, t


@njit(cache=True)
def _group_minima(seg_a, rad_a, seg_b, rad_b, group, gap, pa, pb, ia, ib):  # pragma: no cover - compiled
    """Per group g of b's capsules: the smallest gap to a and the surface points realising it.

    The pairs run in :func:`_capsule_gaps`' order with the same arithmetic, so the minima (ties included)
    are the full matrix's; a pair whose bounding spheres already lie farther apart than its group's best
    gap so far (with 1 nm to spare for rounding) cannot beat it and is skipped.
    """
    K, M = seg_a.shape[0], seg_b.shape[0]
    gap[:] = np.inf
    pa[:] = np.nan
    pb[:] = np.nan
    ia[:] = -1
    ib[:] = -1
    G = gap.shape[0]
    s_best, t_best = np.zeros(G), np.zeros(G)
    mid_b, reach_b = np.empty((M, 3)), np.empty(M)  # centre; half length + radius
    for j in range(M):
        hx, hy, hz = 0.5 * (seg_b[j, 1, 0] - seg_b[j, 0, 0]), 0.5 * (seg_b[j, 1, 1] - seg_b[j, 0, 1]), \
            0.5 * (seg_b[j, 1, 2] - seg_b[j, 0, 2])
        mid_b[j, 0], mid_b[j, 1], mid_b[j, 2] = seg_b[j, 0, 0] + hx, seg_b[j, 0, 1] + hy, seg_b[j, 0, 2] + hz
        reach_b[j] = np.sqrt(hx * hx + hy * hy + hz * hz) + rad_b[j]
    for i in range(K):
        px, py, pz = seg_a[i, 0, 0], seg_a[i, 0, 1], seg_a[i, 0, 2]
        ux, uy, uz = seg_a[i, 1, 0] - px, seg_a[i, 1, 1] - py, seg_a[i, 1, 2] - pz
        a = max(ux * ux + uy * uy + uz * uz, 1e-12)
        mx, my, mz = px + 0.5 * ux, py + 0.5 * uy, pz + 0.5 * uz
        reach_a = 0.5 * np.sqrt(ux * ux + uy * uy + uz * uz) + rad_a[i]
        for j in range(M):
            g = group[j]
            cx, cy, cz = mx - mid_b[j, 0], my - mid_b[j, 1], mz - mid_b[j, 2]
            if np.sqrt(cx * cx + cy * cy + cz * cz) - reach_a - reach_b[j] >= gap[g] + 1e-9:
                continue
            qx, qy, qz = seg_b[j, 0, 0], seg_b[j, 0, 1], seg_b[j, 0, 2]
            d, sv, tv = _axis_distance(px, py, pz, ux, uy, uz, a, qx, qy, qz, seg_b[j, 1, 0] - qx,
                                       seg_b[j, 1, 1] - qy, seg_b[j, 1, 2] - qz)
            v = d - rad_a[i] - rad_b[j]
            if v < gap[g]:
                gap[g], ia[g], ib[g], s_best[g], t_best[g] = v, i, j, sv, tv
    for g in range(G):
        if ia[g] < 0:
            continue
        i, j = ia[g], ib[g]
        ca = seg_a[i, 0] + s_best[g] * (seg_a[i, 1] - seg_a[i, 0])
        cb = seg_b[j, 0] + t_best[g] * (seg_b[j, 1] - seg_b[j, 0])
        u = cb - ca
        n = np.sqrt(np.sum(u * u))
        u = u / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
        pa[g] = ca + u * rad_a[i]
        pb[g] = cb - u * rad_b[j]


def min_separations(seg_a: np.ndarray, rad_a: np.ndarray, seg_b: np.ndarray, rad_b: np.ndarray,
                    groups: np.ndarray, n_groups: int) -> list[Separation]:
    """The closest pair between capsule set a ``(K, 2, 3)`` and each group of set b ``(M, 2, 3)``.

    ``groups (M,)`` int gives each of b's capsules its group (e.g. 0 = obstacles, 1 = human);
    an empty group gives an infinite gap. ``index_b`` is the row in ``seg_b``.
    """
    gap, pa, pb = np.empty(n_groups), np.empty((n_groups, 3)), np.empty((n_groups, 3))
    ia, ib = np.empty(n_groups, dtype=np.int64), np.empty(n_groups, dtype=np.int64)
    if len(seg_a) and len(seg_b):
        _group_minima(np.ascontiguousarray(seg_a, dtype=np.float64), np.ascontiguousarray(rad_a, dtype=np.float64),
                      np.ascontiguousarray(seg_b, dtype=np.float64), np.ascontiguousarray(rad_b, dtype=np.float64),
                      np.ascontiguousarray(groups, dtype=np.int64), gap, pa, pb, ia, ib)
    else:
        gap[:], pa[:], pb[:], ia[:], ib[:] = np.inf, np.nan, np.nan, -1, -1
    return [Separation(float(gap[g]), pa[g], pb[g], int(ia[g]), int(ib[g])) for g in range(n_groups)]


def min_separation(seg_a: np.ndarray, rad_a: np.ndarray, seg_b: np.ndarray, rad_b: np.ndarray) -> Separation:
    """The closest pair of capsules between sets a ``(K, 2, 3)`` and b ``(M, 2, 3)``, with surface points."""
    return min_separations(seg_a, rad_a, seg_b, rad_b, np.zeros(len(seg_b), dtype=np.int64), 1)[0]


@njit(cache=True)
def _plane_gap(seg, rad, index, height):  # pragma: no cover - compiled
    """min over capsules ``index`` of (lower end z - radius) - height, as numpy's min/subtract give it."""
    m = np.inf
    for k in index:
        v = min(seg[k, 0, 2], seg[k, 1, 2]) - rad[k]
        if v < m:
            m = v
    return m - height


def capsule_plane_gap(seg: np.ndarray, rad: np.ndarray, height: float) -> tuple[float, int]:
    """Smallest gap between capsules ``(K, 2, 3)`` and the horizontal plane z = ``height`` (from above).

    Returns ``(gap metres, capsule index)``.
    """
    gaps = seg[:, :, 2].min(axis=1) - rad - height
    k = int(np.argmin(gaps))
    return float(gaps[k]), k


def add_noise(distance: float, sigma_m: float, rng: np.random.Generator) -> float:
    """The paper's measurement model: ``distance + N(0, sigma_m^2)`` (metres); sigma 0 returns it unchanged."""
    return distance + float(rng.normal(0.0, sigma_m)) if sigma_m > 0 else distance
