"""Object 6D pose from depth: metrics by hand, renderers, codebook cache, estimation, tracking, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from hdt_service.metrics import objects as mo
from hdt_service.perception.objects.codebook import codebook_path, fibonacci_sphere, get_codebook
from hdt_service.perception.objects.encoder import ClassicalEncoder
from hdt_service.perception.objects.estimate import Estimator
from hdt_service.perception.objects.geometry import exp_so3
from hdt_service.perception.objects.model import ObjectModel
from hdt_service.perception.objects.render import Intrinsics, SensorNoise, render_depth

K = Intrinsics(500.0, 500.0, 159.5, 119.5, 320, 240)
VIEWS = 400


def l_part() -> trimesh.Trimesh:
    """An asymmetric part: a bar with an upright at one end and a stub on its side (about 10 cm)."""
    a = trimesh.creation.box((0.1, 0.03, 0.02))
    b = trimesh.creation.box((0.02, 0.03, 0.06))
    b.apply_translation((-0.04, 0.0, 0.04))
    c = trimesh.creation.box((0.03, 0.03, 0.02))
    c.apply_translation((0.02, 0.03, 0.0))
    m = trimesh.util.concatenate([a, b, c])
    m.apply_translation(-(m.bounds[0] + m.bounds[1]) / 2)
    return m


@pytest.fixture(autouse=True)
def _cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HDT_OBJECTS_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def part():
    model = ObjectModel.from_trimesh(l_part(), "lpart")
    enc = ClassicalEncoder()
    from hdt_service.perception.objects.codebook import build_codebook

    return model, enc, build_codebook(model, enc, VIEWS)


def pose(seed: int) -> tuple[np.ndarray, np.ndarray]:
    from hdt_service.perception.objects.meshes import random_rotation

    rng = np.random.default_rng(seed)
    return random_rotation(rng), np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.5, 0.7)])


def scene(model: ObjectModel, R, t, seed: int = 0, wall: float | None = None):
    """Noisy depth of ``model`` by trimesh ray casting (not the estimator's rasteriser), its mask."""
    d = render_depth(model.vertices, model.faces, R, t, K, backend="rays", mesh=model.mesh)
    mask = d > 0
    if wall is not None:
        d = np.where(mask, d, wall).astype(np.float32)
    return SensorNoise().apply(d, np.random.default_rng(seed)), mask


# -- metrics by hand ------------------------------------------------------------
def test_add_of_a_pure_translation_is_its_length() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    assert mo.add(np.eye(3), [0.03, 0.04, 0.0], np.eye(3), np.zeros(3), pts) == pytest.approx(0.05)


def test_add_and_add_s_of_a_half_turn_of_a_symmetric_point_set() -> None:
    # two points at x = +-1; a half turn about z swaps them: each moves 2 m (ADD 2), yet the set is the same (ADD-S 0)
    pts = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    Rz = np.diag([-1.0, -1.0, 1.0])
    assert mo.add(Rz, np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(2.0)
    assert mo.add_s(Rz, np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(0.0)
    # ADD-S of a shift by 0.5 along x: distances to the nearest shifted point are 0.5 and 0.5
    assert mo.add_s(np.eye(3), [0.5, 0, 0], np.eye(3), np.zeros(3), pts) == pytest.approx(0.5)
    # shift by 1.5: point +1 -> nearest of {2.5, 0.5} is 0.5 away; point -1 -> 1.5 away; mean 1.0
    assert mo.add_s(np.eye(3), [1.5, 0, 0], np.eye(3), np.zeros(3), pts) == pytest.approx(1.0)
    assert mo.add_or_s(Rz, np.zeros(3), np.eye(3), np.zeros(3), pts, symmetric=False) == pytest.approx(2.0)


def test_rotation_translation_errors_diameter_and_recall_by_hand() -> None:
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert mo.rotation_error(Rz90, np.eye(3)) == pytest.approx(np.pi / 2)
    assert mo.rotation_error(np.eye(3), np.eye(3)) == pytest.approx(0.0, abs=1e-7)
    assert mo.translation_error([1.0, 2.0, 2.0], [0.0, 0.0, 0.0]) == pytest.approx(3.0)
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    assert mo.diameter(cube) == pytest.approx(np.sqrt(3.0))
    # diameters 1 m: errors 0.05 and 0.099 pass 0.1 d, 0.1 and 0.5 do not
    assert mo.recall([0.05, 0.099, 0.1, 0.5], 1.0) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        mo.add(np.eye(3), np.zeros(2), np.eye(3), np.zeros(3), cube)


# -- rendering --------------------------------------------------------------------
def test_a_box_face_is_rendered_at_its_depth_and_both_renderers_agree() -> None:
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    t = np.array([0.0, 0.0, 0.5])
    d = render_depth(box.vertices, box.faces, np.eye(3), t, K)
    assert d[119, 159] == pytest.approx(0.45, abs=1e-6)  # the front face, 5 cm before the centre
    # 0.1 m at 0.45 m, f = 500: 111 pixels across
    assert abs(int((d[119] > 0).sum()) - 111) <= 2
    rays = render_depth(box.vertices, box.faces, np.eye(3), t, K, backend="rays", mesh=box)
    assert ((d > 0) ^ (rays > 0)).sum() <= 4
    assert np.abs(d - rays)[(d > 0) & (rays > 0)].max() < 1e-5


def test_sensor_noise_quantises_drops_edges_and_grows_with_depth() -> None:
    rng = np.random.default_rng(0)
    flat = np.full((100, 100), 0.5, np.float32)
    flat[:, :50] = 1.5  # a depth edge down the middle
    noisy = SensorNoise().apply(flat, rng)
    ok = noisy > 0
    assert np.allclose(noisy[ok] * 1000, np.round(noisy[ok] * 1000), atol=1e-3)  # 1 mm steps
    assert (~ok[:, 49:51]).mean() > 0.3  # edge pixels go missing
    assert (~ok[:, 10:40]).mean() < 0.05
    near, far = noisy[:, 60:][ok[:, 60:]] - 0.5, noisy[:, :40][ok[:, :40]] - 1.5
    assert far.std() > 2 * near.std()


# -- codebook -------------------------------------------------------------------
def test_fibonacci_views_cover_the_sphere_evenly() -> None:
    v = fibonacci_sphere(2000)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    assert np.linalg.norm(v.mean(0)) < 0.01
    # every direction has a view within 5 degrees
    probe = np.random.default_rng(0).standard_normal((500, 3))
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    assert np.degrees(np.arccos((probe @ v.T).max(1))).max() < 5.0


def test_codebook_is_cached_by_mesh_hash(tmp_path: Path) -> None:
    enc = ClassicalEncoder()
    m1 = ObjectModel.from_trimesh(l_part(), "a")
    m2 = ObjectModel.from_trimesh(trimesh.creation.box((0.05, 0.06, 0.07)), "b")
    cb = get_codebook(m1, enc, 60, directory=tmp_path)
    path = codebook_path(m1, enc, 60, tmp_path)
    assert path.is_file() and m1.digest[:24] in path.name
    again = get_codebook(m1, enc, 60, directory=tmp_path)
    assert np.array_equal(again.descriptors, cb.descriptors)
    assert codebook_path(m2, enc, 60, tmp_path) != path
    path.write_bytes(b"garbage")  # a damaged cache file is rebuilt
    assert len(get_codebook(m1, enc, 60, directory=tmp_path)) == len(cb)


# -- estimation --------------------------------------------------------------------
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_estimate_recovers_the_pose_of_an_asymmetric_part(part, seed: int) -> None:
    model, enc, cb = part
    R, t = pose(seed)
    depth, mask = scene(model, R, t, seed)
    est = Estimator(model, cb, enc).estimate(depth, K, mask)
    assert mo.add(est.R, est.t, R, t, model.samples) < 0.1 * model.diameter
    assert np.degrees(mo.rotation_error(est.R, R)) < 10.0
    assert est.score > 0.8 and est.ms > 0


def test_estimate_without_a_mask_finds_the_part_in_front_of_a_wall(part) -> None:
    model, enc, cb = part
    R, t = pose(4)
    depth, _ = scene(model, R, t, 4, wall=float(t[2]) + 0.2)
    est = Estimator(model, cb, enc).estimate(depth, K, None)
    assert mo.add(est.R, est.t, R, t, model.samples) < 0.1 * model.diameter


def test_an_object_face_with_a_far_speck_in_its_plane_is_not_taken_for_a_support_plane() -> None:
    from hdt_service.perception.objects.segment import object_regions

    depth = np.zeros((K.height, K.width), dtype=np.float32)  # a depth image cut to a region: little is left
    depth[100:134, 140:174] = 0.6  # a 4 cm cube's face, 0.6 m in front of the camera
    depth[10:15, 10:15] = 0.6  # a speck of something else in the same plane, 0.3 m away
    regions = object_regions(depth, K.fx, K.fy, K.cx, K.cy, diameter=0.04 * 3**0.5)
    assert len(regions) == 1 and regions[0][100:134, 140:174].all() and regions[0].sum() == 34 * 34
    depth[:, :] = 0.6  # a wall: a support plane, removed, and nothing stands in front of it
    assert object_regions(depth, K.fx, K.fy, K.cx, K.cy, diameter=0.04 * 3**0.5) == []


def test_a_symmetric_cylinder_is_right_by_add_s() -> None:
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=24)
    model = ObjectModel.from_trimesh(cyl, "cyl")
    enc = ClassicalEncoder()
    cb = get_codebook(model, enc, VIEWS)
    errs = []
    for seed in (5, 6):
        R, t = pose(seed)
        depth, mask = scene(model, R, t, seed)
        est = Estimator(model, cb, enc, symmetric=True).estimate(depth, K, mask)
        errs.append(mo.add_s(est.R, est.t, R, t, model.samples))
        # the axis is what a cylinder's pose determines: it must match (up to its sign)
        axis_est, axis_true = est.R[:, 2], R[:, 2]
        assert abs(axis_est @ axis_true) > np.cos(np.radians(10))
    assert max(errs) < 0.1 * model.diameter


def test_candidates_are_deduplicated_by_rotation_or_by_visible_shape(part) -> None:
    model, enc, cb = part
    R, t = pose(3)
    near, far = exp_so3(np.radians([0.0, 0.0, 2.0])) @ R, exp_so3(np.radians([0.0, 0.0, 30.0])) @ R
    est = Estimator(model, cb, enc)
    kept = est._dedupe([(R, t), (near, t), (far, t), (R, t + 0.001)], keep=5)
    assert [k[0] is far for k in kept] == [False, True]  # 2 degrees is the same pose, 30 is not; order kept
    assert len(est._dedupe([(R, t), (far, t), (near, t)], keep=1)) == 1
    cyl = ObjectModel.from_trimesh(trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48), "cyl48")
    cyl_est = Estimator(cyl, get_codebook(cyl, enc, 100), enc, symmetric=True)
    spun = exp_so3(np.radians([0.0, 0.0, 90.0]))  # about the cylinder's axis: the same visible shape
    tipped = exp_so3(np.radians([90.0, 0.0, 0.0]))
    kept = cyl_est._dedupe([(np.eye(3), t), (spun, t), (tipped, t), (np.eye(3), t + [0.02, 0.0, 0.0])], keep=5)
    assert [k[0] is spun for k in kept] == [False, False, False] and len(kept) == 3


def test_tracking_pulls_a_perturbed_pose_back_fast(part) -> None:
    model, enc, cb = part
    R, t = pose(7)
    depth, _ = scene(model, R, t, 7)
    est = Estimator(model, cb, enc)
    R0, t0 = exp_so3(np.radians([3.0, -2.0, 2.0])) @ R, t + [0.004, -0.003, 0.004]
    before = mo.add(R0, t0, R, t, model.samples)
    tr = est.track(depth, K, R0, t0)
    assert mo.add(tr.R, tr.t, R, t, model.samples) < 0.3 * before
    assert tr.score > 0.8
    lost = est.track(np.zeros_like(depth), K, R0, t0)  # nothing there: agreement 0
    assert lost.score == 0.0


def test_a_depth_of_the_wrong_size_is_refused(part) -> None:
    from hdt_service.perception.objects.estimate import EstimationError

    model, enc, cb = part
    with pytest.raises(EstimationError, match="intrinsics"):
        Estimator(model, cb, enc).estimate(np.ones((10, 10), np.float32), K, None)


# -- command line ------------------------------------------------------------------
def _write_inputs(tmp: Path, model: ObjectModel, R, t, depth: np.ndarray, mask: np.ndarray) -> dict[str, Path]:
    mesh = tmp / "part.ply"
    model.mesh.export(mesh)
    kf = tmp / "K.json"
    kf.write_text(json.dumps(K.to_json()))
    dn, dp = tmp / "depth.npy", tmp / "depth.png"
    np.save(dn, depth)
    cv2.imwrite(str(dp), np.round(depth * 1000).astype(np.uint16))
    mp = tmp / "mask.png"
    cv2.imwrite(str(mp), mask.astype(np.uint8) * 255)
    return {"mesh": mesh, "K": kf, "npy": dn, "png": dp, "mask": mp}


def _hdt(*args: str):
    from hdt_service.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("depth_kind", ["npy", "png"])
def test_cli_writes_exactly_r_t_score_ms(part, tmp_path: Path, depth_kind: str) -> None:
    model, _, _ = part
    R, t = pose(8)
    depth, mask = scene(model, R, t, 8)
    f = _write_inputs(tmp_path, model, R, t, depth, mask)
    out = tmp_path / "result.json"
    r = _hdt("objects", "estimate", "--mesh", f["mesh"], "--depth", f[depth_kind], "--intrinsics", f["K"],
             "--mask", f["mask"], "--encoder", "classical", "--views", VIEWS, "--out", out)
    assert r.exit_code == 0, r.output
    res = json.loads(out.read_text())
    assert set(res) == {"R", "t", "score", "ms"}
    Re, te = np.array(res["R"]), np.array(res["t"])
    assert Re.shape == (3, 3) and te.shape == (3,)
    assert np.allclose(Re @ Re.T, np.eye(3), atol=1e-6)
    assert mo.add(Re, te, R, t, model.samples) < 0.1 * model.diameter
    assert 0.0 <= res["score"] <= 1.0 and res["ms"] > 0


def test_cli_bad_inputs_are_one_line_errors(part, tmp_path: Path) -> None:
    model, _, _ = part
    R, t = pose(9)
    depth, mask = scene(model, R, t, 9)
    f = _write_inputs(tmp_path, model, R, t, depth, mask)
    out = tmp_path / "r.json"
    base = ["objects", "estimate", "--encoder", "classical", "--views", "60", "--out", out]
    bad_k = tmp_path / "bad_k.json"
    bad_k.write_text(json.dumps({"fx": 500, "fy": 500, "cx": 10}))
    small_k = tmp_path / "small_k.json"
    small_k.write_text(json.dumps({**K.to_json(), "width": 100}))
    png8 = tmp_path / "d8.png"
    cv2.imwrite(str(png8), np.zeros((240, 320), np.uint8) + 5)
    empty = tmp_path / "empty.png"
    cv2.imwrite(str(empty), np.zeros((240, 320), np.uint8))
    txt = tmp_path / "part.txt"
    txt.write_text("no mesh")
    cases = [
        (["--mesh", tmp_path / "missing.ply", "--depth", f["npy"], "--intrinsics", f["K"]], "no such file"),
        (["--mesh", txt, "--depth", f["npy"], "--intrinsics", f["K"]], ".ply, .obj or .stl"),
        (["--mesh", f["mesh"], "--depth", f["npy"], "--intrinsics", bad_k], "exactly the keys"),
        (["--mesh", f["mesh"], "--depth", f["npy"], "--intrinsics", small_k], "says 100x240"),
        (["--mesh", f["mesh"], "--depth", png8, "--intrinsics", f["K"]], "16-bit"),
        (["--mesh", f["mesh"], "--depth", f["npy"], "--intrinsics", f["K"], "--mask", empty], "empty"),
    ]
    for args, needle in cases:
        r = _hdt(*base, *args)
        assert r.exit_code == 2, (args, r.output)
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], r.output
        assert not out.exists()


def test_the_shipped_viewpoint_encoder_loads_without_pickles_and_gives_unit_vectors() -> None:
    from hdt_service.perception.objects.crops import polar, polar_spectrum
    from hdt_service.perception.objects.encoder import DEFAULT_WEIGHTS, LearnedEncoder, load_encoder

    enc = LearnedEncoder(DEFAULT_WEIGHTS)  # torch.load(weights_only=True)
    assert load_encoder("auto").name in ("learned", "classical")
    img = np.zeros((1, 2, 64, 64), np.float32)
    img[0, 0, 20:44, 16:40] = 1.0
    img[0, 1, 20:44, 16:40] = np.linspace(-0.3, 0.3, 24)[None, :]
    z = enc.encode(img, polar_spectrum(np.stack([polar(x) for x in img])))
    assert z.shape == (1, enc.config["dim"]) and np.allclose(np.linalg.norm(z, axis=1), 1.0, atol=1e-5)
