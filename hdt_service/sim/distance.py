"""Separation distances between capsules (robot links, human limbs, obstacles).

d_rh (robot-human) and d_ro (robot-obstacle) of the co-evolution paper are the
smallest signed gaps between the robot's link capsules and the human's limb
capsules / the obstacles, metres (negative = penetration), with the closest
points on both sides. Everything here is batched numpy so one env step costs
one call. Why not coal: its per-pair Python call (~2 us each, ~100 pairs) is
slower than one vectorised pass over all pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def capsule_distance_matrix(seg_a: np.ndarray, rad_a: np.ndarray, seg_b: np.ndarray, rad_b: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed gaps between every capsule of a ``(K, 2, 3)`` and of b ``(M, 2, 3)`` (metres).

    Returns ``(gaps (K, M), axis points on a (K, M, 3), axis points on b (K, M, 3))``.
    """
    pa, qa = seg_a[:, None, 0], seg_a[:, None, 1]
    pb, qb = seg_b[None, :, 0], seg_b[None, :, 1]
    dist, c1, c2 = segment_closest_points(*np.broadcast_arrays(pa, qa, pb, qb))
    return dist - rad_a[:, None] - rad_b[None, :], c1, c2


def min_separation(seg_a: np.ndarray, rad_a: np.ndarray, seg_b: np.ndarray, rad_b: np.ndarray) -> Separation:
    """The closest pair of capsules between sets a ``(K, 2, 3)`` and b ``(M, 2, 3)``, with surface points."""
    if len(seg_b) == 0 or len(seg_a) == 0:
        return Separation(float("inf"), np.full(3, np.nan), np.full(3, np.nan), -1, -1)
    gaps, c1, c2 = capsule_distance_matrix(seg_a, rad_a, seg_b, rad_b)
    i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    axis_a, axis_b = c1[i, j], c2[i, j]
    u = axis_b - axis_a
    n = np.linalg.norm(u)
    u = u / n if n > _EPS else np.array([0.0, 0.0, 1.0])
    return Separation(float(gaps[i, j]), axis_a + u * rad_a[i], axis_b - u * rad_b[j], int(i), int(j))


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
