"""Point-pair-feature hypotheses and occlusion: the local votes find a part half hidden behind a plate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hdt_service.metrics import objects as mo
from hdt_service.perception.objects.codebook import build_codebook
from hdt_service.perception.objects.encoder import ClassicalEncoder
from hdt_service.perception.objects.estimate import Estimator, EstimatorConfig
from hdt_service.perception.objects.meshes import random_rotation
from hdt_service.perception.objects.model import ObjectModel
from hdt_service.perception.objects.ppf import PpfModel, _align_x, ppf_hypotheses, scene_points, voxel_subsample
from hdt_service.perception.objects.render import Intrinsics, SensorNoise, render_depth
from tests.test_objects import l_part  # the asymmetric part of the estimator's tests

K = Intrinsics(500.0, 500.0, 159.5, 119.5, 320, 240)


@pytest.fixture(autouse=True)
def _cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HDT_OBJECTS_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def part() -> ObjectModel:
    return ObjectModel.from_trimesh(l_part(), "lpart")


def occluded_scene(model: ObjectModel, seed: int, occlusion: float = 0.35):
    """Noisy ray-cast depth of ``model`` with a plate 5 cm in front hiding ``occlusion`` of it; pose, visible mask."""
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    t = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), rng.uniform(0.5, 0.65)]) - R @ model.centre
    obj = render_depth(model.vertices, model.faces, R, t, K, backend="rays", mesh=model.mesh)
    mask = obj > 0
    depth = np.where(mask, obj, t[2] + 0.2)
    vv, uu = np.nonzero(mask)
    a = rng.uniform(0, 2 * np.pi)
    cut = np.quantile(uu * np.cos(a) + vv * np.sin(a), 1.0 - occlusion)
    gv, gu = np.mgrid[0:K.height, 0:K.width]
    plate = (gu * np.cos(a) + gv * np.sin(a)) > cut
    depth = np.where(plate, obj[mask].min() - 0.05, depth)
    mask &= ~plate
    return SensorNoise().apply(depth.astype(np.float32), rng), mask, R, t


def test_align_x_turns_a_normal_onto_x_and_voxels_keep_one_point_each() -> None:
    rng = np.random.default_rng(0)
    for n in [*rng.standard_normal((20, 3)), np.array([1.0, 0, 0]), np.array([-1.0, 0, 0])]:
        n = n / np.linalg.norm(n)
        R = _align_x(np.zeros(3), n)
        assert np.allclose(R @ n, [1.0, 0.0, 0.0], atol=1e-9)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    pts = np.array([[0.0, 0, 0], [0.004, 0, 0], [0.011, 0, 0], [0.0, 0.012, 0]])
    assert list(voxel_subsample(pts, 0.01)) == [0, 2, 3]


def test_scene_normals_of_a_tilted_plane_face_the_camera() -> None:
    H, W = 60, 80
    gv, gu = np.mgrid[0:H, 0:W]
    n = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    # plane n . x = -0.5: z along each pixel's ray
    rays = np.stack([(gu - K.cx) / K.fx, (gv - K.cy) / K.fy, np.ones_like(gu, dtype=float)], -1)
    z = -0.5 / (rays @ n)
    pts, nrm = scene_points(z.astype(np.float32), np.ones((H, W), bool), K.fx, K.fy, K.cx, K.cy, 0.1)
    assert len(pts) > 20
    assert np.all(nrm @ n > np.cos(np.radians(3.0)))


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_ppf_votes_find_a_third_hidden_part(part: ObjectModel, seed: int) -> None:
    depth, mask, R, t = occluded_scene(part, seed)
    ppf = PpfModel.build(part.samples, part.normals, part.diameter, cap=100)
    pts, nrm = scene_points(depth, mask, K.fx, K.fy, K.cx, K.cy, part.diameter)
    hyps = ppf_hypotheses(ppf, pts, nrm)
    assert 1 <= len(hyps) <= 8
    assert all(hyps[i][2] >= hyps[i + 1][2] for i in range(len(hyps) - 1))  # by votes
    errs = [mo.add(Rh, th, R, t, part.samples) for Rh, th, _ in hyps]
    assert min(errs) < 0.1 * part.diameter


def test_estimate_of_an_occluded_part_uses_point_pairs(part: ObjectModel) -> None:
    """Retrieval alone misses most of these views; with the point-pair hypotheses the pose is found."""
    enc = ClassicalEncoder()
    cb = build_codebook(part, enc, 400)
    with_ppf = Estimator(part, cb, enc)
    without = Estimator(part, cb, enc, EstimatorConfig(ppf=False))
    ok_with, ok_without = 0, 0
    for seed in range(20, 26):
        depth, mask, R, t = occluded_scene(part, seed)
        e = with_ppf.estimate(depth, K, mask)
        ok_with += mo.add(e.R, e.t, R, t, part.samples) < 0.1 * part.diameter
        e = without.estimate(depth, K, mask)
        ok_without += mo.add(e.R, e.t, R, t, part.samples) < 0.1 * part.diameter
    assert ok_with >= 5 and ok_with > ok_without
