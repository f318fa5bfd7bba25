"""Capsule distances: exact against coal, conservative and close against brute-force mesh distance."""

from __future__ import annotations

import coal
import numpy as np
import pytest
import trimesh

from hdt_service.sim.distance import (
    add_noise,
    capsule_distance_matrix,
    min_separation,
    min_separations,
    segment_closest_points,
)
from hdt_service.sim.robot import load_ur3

MESH_TOLERANCE_M = 0.05
"""How much farther the UR3's meshes may be than its bounding capsules. Over 200 random probes the
excess was median 1.1 cm, 95th percentile 2.7 cm, max 4.4 cm (bounding capsules are conservative)."""


def _coal_capsule(a: np.ndarray, b: np.ndarray, r: float):
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return coal.Capsule(r, length), coal.Transform3s(R, (a + b) / 2)


def _coal_distance(a1, b1, r1, a2, b2, r2) -> float:
    g1, t1 = _coal_capsule(a1, b1, r1)
    g2, t2 = _coal_capsule(a2, b2, r2)
    res = coal.DistanceResult()
    coal.distance(g1, t1, g2, t2, coal.DistanceRequest(), res)
    return res.min_distance


def test_capsule_gaps_match_coal():
    rng = np.random.default_rng(1)
    seg_a, seg_b = rng.normal(size=(12, 2, 3)) * 0.3, rng.normal(size=(7, 2, 3)) * 0.3
    rad_a, rad_b = rng.uniform(0.01, 0.05, 12), rng.uniform(0.01, 0.05, 7)
    gaps, _, _ = capsule_distance_matrix(seg_a, rad_a, seg_b, rad_b)
    for i in range(12):
        for j in range(7):
            ref = _coal_distance(seg_a[i, 0], seg_a[i, 1], rad_a[i], seg_b[j, 0], seg_b[j, 1], rad_b[j])
            if ref > 0:  # coal reports penetration depth differently; compare separated pairs
                assert gaps[i, j] == pytest.approx(ref, abs=1e-6)


def test_parallel_and_degenerate_segments_are_handled():
    seg_a = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [[0.3, 0.2, 0.0], [0.3, 0.2, 0.0]]])
    seg_b = np.array([[[0.5, 0.1, 0.0], [2.0, 0.1, 0.0]]])
    gaps, _, _ = capsule_distance_matrix(seg_a, np.zeros(2), seg_b, np.zeros(1))
    assert gaps[0, 0] == pytest.approx(0.1)
    assert gaps[1, 0] == pytest.approx(np.hypot(0.2, 0.1))


def test_compiled_matrix_equals_the_numpy_reference():
    rng = np.random.default_rng(2)
    seg_a, seg_b = rng.normal(size=(9, 2, 3)), rng.normal(size=(5, 2, 3))
    gaps, _, _ = capsule_distance_matrix(seg_a, np.zeros(9), seg_b, np.zeros(5))
    ref, _, _ = segment_closest_points(*np.broadcast_arrays(seg_a[:, None, 0], seg_a[:, None, 1],
                                                           seg_b[None, :, 0], seg_b[None, :, 1]))
    assert np.allclose(gaps, ref, atol=1e-12)


def test_closest_points_lie_on_both_surfaces_at_the_gap():
    seg_a = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    seg_b = np.array([[[1.0, -1.0, 0.5], [1.0, 1.0, 0.5]]])
    sep = min_separation(seg_a, np.array([0.1]), seg_b, np.array([0.2]))
    assert sep.distance == pytest.approx(0.7)
    assert np.allclose(sep.point_a, [0.1, 0.0, 0.5])
    assert np.allclose(sep.point_b, [0.8, 0.0, 0.5])
    assert np.linalg.norm(sep.point_b - sep.point_a) == pytest.approx(sep.distance)


def test_grouped_minima_equal_separate_calls():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(6, 2, 3)), rng.normal(size=(8, 2, 3))
    ra, rb = rng.uniform(0, 0.1, 6), rng.uniform(0, 0.1, 8)
    groups = np.array([0, 0, 0, 1, 1, 1, 1, 1])
    g0, g1 = min_separations(a, ra, b, rb, groups, 2)
    assert g0.distance == pytest.approx(min_separation(a, ra, b[:3], rb[:3]).distance)
    assert g1.distance == pytest.approx(min_separation(a, ra, b[3:], rb[3:]).distance)
    assert g1.index_b >= 3


def test_an_empty_group_is_infinitely_far():
    a = np.zeros((2, 2, 3))
    (only,) = min_separations(a, np.ones(2), np.zeros((0, 2, 3)), np.zeros(0), np.zeros(0, dtype=np.int64), 1)
    assert only.distance == float("inf")


def _mesh_gap(ur3, q, probe_a, probe_b, probe_r, samples) -> float:
    """Brute force: dense surface samples of every link mesh against the probe capsule."""
    poses = ur3.link_poses(q)
    best = np.inf
    for link, pts in samples.items():
        p, R = poses[link] if link in poses else (np.zeros(3), np.eye(3))
        world = pts @ R.T + p
        d, _, _ = segment_closest_points(world, world, np.broadcast_to(probe_a, world.shape),
                                         np.broadcast_to(probe_b, world.shape))
        best = min(best, float(d.min()) - probe_r)
    return best


def test_robot_capsules_against_brute_force_mesh_distance():
    ur3 = load_ur3()
    samples = {link: np.vstack([v, trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), 20000,
                                                                 seed=0)[0]])
               for link, (v, f) in ur3.meshes.items()}
    arm = list(range(len(ur3.capsules) - 1))  # the last capsule is the gripper, which has no mesh
    rng = np.random.default_rng(4)
    checked = 0
    while checked < 25:
        q = rng.uniform(-np.pi, np.pi, 6)
        ur3.forward(q)
        seg = ur3.segments[arm]
        centre = seg[rng.integers(len(seg)), 0] + rng.normal(size=3) * 0.15
        a, b, r = centre, centre + rng.normal(size=3) * 0.1, 0.04
        mesh = _mesh_gap(ur3, q, a, b, r, samples)
        if mesh <= 0.005:  # touching/penetrating: sampled surfaces say nothing exact
            continue
        caps = min_separation(seg, ur3.capsule_radii[arm], np.array([[a, b]]), np.array([r])).distance
        assert caps <= mesh + 1e-9  # bounding capsules never report more clearance than the meshes
        assert mesh - caps <= MESH_TOLERANCE_M
        checked += 1


def test_measurement_noise_is_zero_mean_with_the_given_std():
    rng = np.random.default_rng(5)
    d = np.array([add_noise(0.3, 0.01, rng) for _ in range(20000)])
    assert abs(d.mean() - 0.3) < 3e-4
    assert d.std() == pytest.approx(0.01, rel=0.03)
    assert add_noise(0.3, 0.0, rng) == 0.3


def test_the_pruned_group_minima_are_the_full_matrixs() -> None:
    # min_separations skips pairs whose bounding spheres are already too far apart: the minima, the pair
    # indices (the first minimum in row order) and the points must stay those of the whole matrix
    rng = np.random.default_rng(0)
    for trial in range(500):
        k, m = int(rng.integers(1, 14)), int(rng.integers(1, 12))
        a = rng.normal(size=(k, 2, 3)) * rng.choice([0.05, 0.3, 1.0])
        b = rng.normal(size=(m, 2, 3)) * 0.5
        if trial % 5 == 0:
            b[:, 1] = b[:, 0]  # points
        ra, rb = rng.uniform(0, 0.1, k), rng.uniform(0, 0.1, m)
        groups = rng.integers(0, 3, m)
        gaps, s, _ = capsule_distance_matrix(a, ra, b, rb)
        for g, sep in enumerate(min_separations(a, ra, b, rb, groups, 3)):
            inside = np.where(groups[None, :] == g, gaps, np.inf)
            if not (groups == g).any():
                assert sep.distance == np.inf and sep.index_a == -1
                continue
            i, j = divmod(int(np.argmin(inside)), m)
            assert (sep.distance, sep.index_a, sep.index_b) == (inside[i, j], i, j)
            axis_a = a[i, 0] + s[i, j] * (a[i, 1] - a[i, 0])
            assert np.linalg.norm(sep.point_a - axis_a) == pytest.approx(ra[i], abs=1e-9)
