"""Joint layouts and conversions to H36M-17."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.skeleton import BODY25, COCO17, COCO18, H36M17, H36M32, get_layout, h36m17_to_32, h36m32_to_17, to_h36m


@pytest.mark.parametrize("layout", [H36M17, H36M32, COCO17, BODY25, COCO18])
def test_layout_is_a_tree_with_one_root(layout) -> None:
    roots = [i for i, p in enumerate(layout.parents) if p < 0]
    assert len(roots) == 1
    for j in range(layout.num_joints):  # every joint reaches the root without cycles
        seen = set()
        while j >= 0:
            assert j not in seen
            seen.add(j)
            j = layout.parents[j]


@pytest.mark.parametrize("layout", [H36M17, H36M32, COCO17, BODY25, COCO18])
def test_symmetry_pairs_name_left_and_right_joints(layout) -> None:
    for l, r in zip(layout.left, layout.right, strict=True):
        assert layout.joints[l].replace("l_", "r_", 1) == layout.joints[r]


def test_h36m17_order_matches_design() -> None:
    assert H36M17.joints[0] == "pelvis" and H36M17.joints[8] == "thorax" and H36M17.joints[16] == "r_wrist"
    assert H36M17.parents[11] == 8 and H36M17.parents[14] == 8  # shoulders hang off the thorax
    perm = H36M17.flip_permutation()
    assert perm[1] == 4 and perm[4] == 1 and perm[0] == 0
    assert sorted(perm) == list(range(17))


def test_unknown_layout_lists_known_ones() -> None:
    with pytest.raises(KeyError, match="known"):
        get_layout("smpl")


def test_32_to_17_and_back() -> None:
    rng = np.random.default_rng(0)
    x17 = rng.normal(size=(4, 17, 3))
    x32 = h36m17_to_32(x17)
    assert x32.shape == (4, 32, 3)
    np.testing.assert_array_equal(h36m32_to_17(x32), x17)
    np.testing.assert_array_equal(x32[:, 4], x32[:, 3])  # toe copies the ankle
    with pytest.raises(ValueError, match="17 or 32"):
        h36m32_to_17(np.zeros((4, 20, 3)))


def _coco_points() -> np.ndarray:
    pts = np.zeros((17, 2))
    for i in range(COCO17.num_joints):
        pts[i] = [i * 10.0, i * 100.0]
    pts[COCO17.index("l_hip")] = [100, 500]
    pts[COCO17.index("r_hip")] = [140, 500]
    pts[COCO17.index("l_shoulder")] = [90, 300]
    pts[COCO17.index("r_shoulder")] = [150, 300]
    return pts


def test_coco_derived_joints() -> None:
    out = to_h36m(_coco_points(), "coco17")
    np.testing.assert_allclose(out.points[0], [120, 500])  # pelvis = mid hips
    np.testing.assert_allclose(out.points[8], [120, 300])  # thorax = mid shoulders
    np.testing.assert_allclose(out.points[7], [120, 400])  # spine = mid(pelvis, thorax)
    np.testing.assert_allclose(out.points[9], _coco_points()[0])  # neck/nose = nose
    np.testing.assert_allclose(out.points[13], _coco_points()[COCO17.index("l_wrist")])
    assert out.valid.all()


def test_body25_and_coco18_spine_is_midway_between_pelvis_and_neck() -> None:
    b = np.random.default_rng(1).normal(size=(25, 2))
    out = to_h36m(b, "body25")
    np.testing.assert_allclose(out.points[7], (b[8] + b[1]) / 2)
    c = np.random.default_rng(2).normal(size=(18, 2))
    out = to_h36m(c, "coco18")
    pelvis = (c[8] + c[11]) / 2
    np.testing.assert_allclose(out.points[0], pelvis)
    np.testing.assert_allclose(out.points[7], (pelvis + c[1]) / 2)


def test_confidence_channel_is_carried_and_min_of_sources() -> None:
    pts = np.concatenate([_coco_points(), np.full((17, 1), 0.9)], axis=1)
    pts[COCO17.index("l_hip"), 2] = 0.4
    out = to_h36m(pts, "coco17")
    assert out.points.shape == (17, 2)
    assert out.confidence[0] == pytest.approx(0.4)  # pelvis uses l_hip
    assert out.confidence[4] == pytest.approx(0.4)  # l_hip itself
    assert out.confidence[1] == pytest.approx(0.9)


def test_missing_source_marks_derived_joints_invalid() -> None:
    pts = _coco_points()
    pts[COCO17.index("r_shoulder")] = np.nan
    out = to_h36m(pts, "coco17")
    invalid = {H36M17.joints[j] for j in np.flatnonzero(~out.valid)}
    assert invalid == {"thorax", "spine", "r_shoulder"}
    assert np.isfinite(out.points).all()
    assert (out.confidence[~out.valid] == 0).all()


def test_low_confidence_counts_as_missing() -> None:
    conf = np.ones(17)
    conf[COCO17.index("nose")] = 0.05
    out = to_h36m(_coco_points(), "coco17", confidence=conf, min_conf=0.1)
    assert not out.valid[9] and out.valid[0]


def test_batched_conversion_keeps_leading_axes() -> None:
    pts = np.random.default_rng(3).normal(size=(2, 5, 25, 3))
    pts[..., 2] = 1.0
    out = to_h36m(pts, "body25")
    assert out.points.shape == (2, 5, 17, 2) and out.confidence.shape == (2, 5, 17)


def test_wrong_joint_count_is_refused() -> None:
    with pytest.raises(ValueError, match="body25: expected"):
        to_h36m(np.zeros((17, 2)), "body25")
