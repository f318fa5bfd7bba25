"""2D sources read the files real detectors write (OpenPose, COCO results, Human3.6M npz) and a simulated camera."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from hdt_service.data.detections import DetectorNoise, FalseDetections, add_false_detections, drop_and_jitter
from hdt_service.data.h36m import Dataset2D, save_2d
from hdt_service.perception import sources as S  # noqa: N812 - short, read like the docs
from hdt_service.skeleton import h36m_cameras
from hdt_service.skeleton.layouts import BODY25, COCO17, H36M17

PELVIS, SPINE, THORAX = H36M17.index("pelvis"), H36M17.index("spine"), H36M17.index("thorax")


def _person(rng: np.random.Generator, x0: float = 300.0) -> np.ndarray:
    """``(17, 3)`` plausible-sized pixels + confidence 1."""
    p = np.zeros((17, 3))
    p[:, 0] = x0 + rng.uniform(-40, 40, 17)
    p[:, 1] = rng.uniform(200, 600, 17)
    p[:, 2] = 1.0
    return p


def _body25_flat(points: np.ndarray) -> list[float]:
    return [float(v) for v in points.reshape(-1)]


# ------------------------------------------------------------------ OpenPose --
def test_openpose_body25_folder_gives_h36m_people_in_natural_file_order(tmp_path) -> None:
    rng = np.random.default_rng(0)
    names = ["cam_2_keypoints.json", "cam_10_keypoints.json", "cam_1_keypoints.json"]
    frames = {}
    for n in names:
        pts = rng.uniform(0, 900, (2, 25, 3))
        pts[..., 2] = 0.9
        frames[n] = pts
        doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": _body25_flat(p)} for p in pts]}
        (tmp_path / n).write_text(json.dumps(doc))
    (tmp_path / "notes.txt").write_text("not a frame")
    src = S.OpenPoseFolder(tmp_path, "c0")
    out = list(src)
    assert [f.name for f in out] == ["cam_1_keypoints.json", "cam_2_keypoints.json", "cam_10_keypoints.json"]
    assert [f.index for f in out] == [0, 1, 2] and src.layout == "body25"
    first = frames["cam_1_keypoints.json"]
    assert out[0].people.shape == (2, 17, 3)
    np.testing.assert_allclose(out[0].people[:, PELVIS, :2], first[:, BODY25.index("mid_hip"), :2])
    np.testing.assert_allclose(out[0].people[:, THORAX, :2], first[:, BODY25.index("neck"), :2])
    np.testing.assert_allclose(out[0].people[:, H36M17.index("l_wrist"), 2], 0.9)


def test_openpose_coco18_is_told_apart_by_its_keypoint_count(tmp_path) -> None:
    rng = np.random.default_rng(1)
    people = np.stack([_person(rng), _person(rng, 700)])
    S.write_openpose_folder(tmp_path, [people, people], layout="coco18")
    assert len(json.loads((tmp_path / "000000000000_keypoints.json").read_text())["people"][0]
               ["pose_keypoints_2d"]) == 54  # fmt: skip
    src = S.OpenPoseFolder(tmp_path, "c0")
    out = list(src)
    assert src.layout == "coco18" and len(out) == 2
    limbs = [i for i in range(17) if i not in (PELVIS, SPINE)]  # COCO-18 has no mid-hip: pelvis is mid(hips)
    np.testing.assert_allclose(out[1].people[:, limbs], people[:, limbs], atol=1e-2)
    np.testing.assert_allclose(out[1].people[:, PELVIS, :2], people[:, [1, 4], :2].mean(1), atol=1e-2)


def test_an_undetected_openpose_joint_is_missing_not_a_corner_point(tmp_path) -> None:
    pts = np.full((25, 3), 500.0)
    pts[:, 2] = 0.8
    pts[BODY25.index("l_wrist")] = 0.0  # OpenPose: x = y = 0, c = 0
    pts[BODY25.index("l_eye")] = 0.0  # the H36M head is mid(eyes): missing with it
    (tmp_path / "a_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": _body25_flat(pts)}]}))
    (f,) = list(S.OpenPoseFolder(tmp_path, "c0"))
    for j in ("l_wrist", "head"):
        assert f.people[0, H36M17.index(j)].tolist() == [0.0, 0.0, 0.0]
    assert f.people[0, H36M17.index("r_wrist"), 2] == pytest.approx(0.8)


def test_a_bad_openpose_file_is_skipped_and_counted_and_keeps_its_slot(tmp_path) -> None:
    rng = np.random.default_rng(2)
    S.write_openpose_folder(tmp_path, [_person(rng)[None] for _ in range(5)])
    (tmp_path / "000000000001_keypoints.json").write_text('{"people": [ {"pose_keypoints_2d": [1, 2,')  # truncated
    (tmp_path / "000000000002_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 50}]}))
    (tmp_path / "000000000003_keypoints.json").write_text(json.dumps({"persons": []}))
    src = S.OpenPoseFolder(tmp_path, "c0")
    out = list(src)
    assert [f.index for f in out] == [0, 4]
    assert src.skipped == {"bad_json": 1, "bad_keypoints": 1, "no_people_list": 1}


def test_an_openpose_frame_with_nobody_is_a_frame_with_no_people(tmp_path) -> None:
    (tmp_path / "x_keypoints.json").write_text(json.dumps({"version": 1.3, "people": []}))
    (f,) = list(S.OpenPoseFolder(tmp_path, "c0"))
    assert f.people.shape == (0, 17, 3)


def test_a_folder_without_keypoint_files_is_a_clear_error(tmp_path) -> None:
    (tmp_path / "image.png").write_bytes(b"\x89PNG")
    with pytest.raises(S.SourceError, match=rf"{tmp_path}.*no \*_keypoints.json"):
        S.OpenPoseFolder(tmp_path, "c0")
    with pytest.raises(S.SourceError, match="no such folder"):
        S.OpenPoseFolder(tmp_path / "nope", "c0")


# ---------------------------------------------------------------------- COCO --
def _coco_entry(image_id, kp: np.ndarray, score: float = 0.9) -> dict:
    return {"image_id": image_id, "category_id": 1, "keypoints": [float(v) for v in kp.reshape(-1)], "score": score}


def test_coco_results_map_sorted_image_ids_to_frames_with_several_people(tmp_path) -> None:
    rng = np.random.default_rng(3)
    kp = {i: rng.uniform(100, 800, (17, 3)) for i in range(4)}
    for k in kp.values():
        k[:, 2] = 0.7
    entries = [_coco_entry(10, kp[0]), _coco_entry(2, kp[1]), _coco_entry(10, kp[2]), _coco_entry(1, kp[3])]
    path = tmp_path / "results.json"
    path.write_text(json.dumps(entries))
    out = list(S.CocoResults(path, "c0"))
    assert [f.name for f in out] == ["1", "2", "10"] and [f.index for f in out] == [0, 1, 2]
    assert [len(f.people) for f in out] == [1, 1, 2]
    np.testing.assert_allclose(out[2].people[1, H36M17.index("l_wrist"), :2], kp[2][COCO17.index("l_wrist"), :2])
    np.testing.assert_allclose(out[0].people[0, PELVIS, :2], kp[3][[11, 12], :2].mean(0))


def test_coco_visibility_flags_read_as_confidence(tmp_path) -> None:
    kp = np.full((17, 3), 400.0)
    kp[:, 2] = 2.0
    kp[COCO17.index("r_wrist")] = [0.0, 0.0, 0.0]
    path = tmp_path / "gt.json"
    path.write_text(json.dumps([_coco_entry(5, kp)]))
    (f,) = list(S.CocoResults(path, "c0"))
    assert f.people[0, H36M17.index("l_wrist"), 2] == 1.0
    assert f.people[0, H36M17.index("r_wrist")].tolist() == [0.0, 0.0, 0.0]


def test_a_bad_coco_entry_is_skipped_and_counted_and_the_image_stays_a_frame(tmp_path) -> None:
    good = np.full((17, 3), 300.0)
    good[:, 2] = 0.5
    entries = [_coco_entry(1, good), {"image_id": 2, "category_id": 1, "keypoints": [1.0] * 50, "score": 0.9},
               _coco_entry(3, good), "junk", _coco_entry(4, good, score=0.05)]  # fmt: skip
    path = tmp_path / "r.json"
    path.write_text(json.dumps(entries))
    src = S.CocoResults(path, "c0", min_score=0.1)
    out = list(src)
    assert [f.name for f in out] == ["1", "2", "3", "4"]
    assert [len(f.people) for f in out] == [1, 0, 1, 0]
    assert src.skipped == {"bad_keypoints": 1, "bad_entry": 1, "low_score": 1}


@pytest.mark.parametrize(("text", "what"), [
    ('[{"image_id": 1, "keypoints": [', "not JSON"),
    ('{"image_id": 1}', "expected a list"),
    ("[]", "no usable keypoint result"),
])  # fmt: skip
def test_a_corrupted_coco_file_is_a_clear_error_naming_it(tmp_path, text, what) -> None:
    path = tmp_path / "broken.json"
    path.write_text(text)
    with pytest.raises(S.SourceError, match=rf"broken.json.*{what}"):
        S.CocoResults(path, "c0")


# ------------------------------------------------------------ Human3.6M npz --
def _npz(tmp_path, frames: int = 6) -> tuple:
    rng = np.random.default_rng(4)
    views = [rng.uniform(0, 1000, (frames, 17, 3)).astype(np.float32) for _ in range(2)]
    for v in views:
        v[..., 2] = 0.95
    views[1][2, 5] = [np.nan, np.nan, 0.0]
    path = tmp_path / "data_2d_h36m_det.npz"
    save_2d(path, Dataset2D({"S9": {"Walking 1": views}}))
    return path, views


def test_h36m2d_clip_yields_one_person_per_frame_and_nan_is_missing(tmp_path) -> None:
    path, views = _npz(tmp_path)
    spec = S.H36M2DSpec.parse(f"{path}:S9:Walking 1:1")
    assert spec.action == "Walking 1" and spec.camera == 1
    out = list(S.H36M2DClip(spec, "cam1"))
    assert len(out) == 6 and all(f.people.shape == (1, 17, 3) for f in out)
    np.testing.assert_allclose(out[3].people[0], views[1][3], rtol=1e-6)
    assert out[2].people[0, 5].tolist() == [0.0, 0.0, 0.0]


def test_h36m2d_spec_keeps_colons_in_the_path_and_names_what_is_missing(tmp_path) -> None:
    assert S.H36M2DSpec.parse("C:/data/x.npz:S1:Eating:0").path.as_posix() == "C:/data/x.npz"
    with pytest.raises(S.SourceError, match="FILE:SUBJECT:ACTION:CAMERA"):
        S.H36M2DSpec.parse("x.npz:S1:0")
    with pytest.raises(S.SourceError, match="camera index"):
        S.H36M2DSpec.parse("x.npz:S1:Eating:left")
    path, _ = _npz(tmp_path)
    with pytest.raises(S.SourceError, match=r"no subject 'S1' \(has \['S9'\]\)"):
        S.H36M2DClip(S.H36M2DSpec.parse(f"{path}:S1:Walking 1:0"), "c")
    with pytest.raises(S.SourceError, match="no action 'Eating'"):
        S.H36M2DClip(S.H36M2DSpec.parse(f"{path}:S9:Eating:0"), "c")
    with pytest.raises(S.SourceError, match=r"camera must be 0\.\.1"):
        S.H36M2DClip(S.H36M2DSpec.parse(f"{path}:S9:Walking 1:2"), "c")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(S.SourceError, match=r"bad\.npz"):
        S.H36M2DClip(S.H36M2DSpec.parse(f"{bad}:S9:Walking 1:0"), "c")


# ----------------------------------------------------------- projected (sim) --
def _walker(n: int):
    base = np.zeros((17, 3))
    base[:, 2] = np.linspace(0.1, 1.7, 17)
    base[:, 0] = np.linspace(-0.2, 0.2, 17)
    frames = iter([base + [0.001 * k, 0.0, 0.0] for k in range(n)])
    return lambda: next(frames, None), base


def test_projected_source_without_noise_is_the_camera_projection() -> None:
    cam = h36m_cameras()["S9"][0]
    step, base = _walker(7)
    out = list(S.ProjectedSource(step, cam, fps=50, noise=None, chunk=3, finite=True))
    assert [f.index for f in out] == list(range(7))
    np.testing.assert_allclose(out[4].people[0, :, :2], cam.project_world(base + [0.004, 0, 0]), atol=1e-9)
    assert (out[4].people[0, :, 2] == 1.0).all()


def test_projected_source_with_noise_drops_jitters_and_adds_ghosts() -> None:
    cam = h36m_cameras()["S9"][0]
    step, base = _walker(400)
    noise = DetectorNoise(drop_rate_hz=2.0)
    src = S.ProjectedSource(step, cam, fps=50, noise=noise, false=FalseDetections(rate_hz=5.0), seed=1,
                            finite=True)  # fmt: skip
    out = list(src)
    assert len(out) == 400
    real = np.stack([f.people[0] for f in out])
    exact = cam.project_world(np.stack([base + [0.001 * k, 0, 0] for k in range(400)]))
    seen = real[..., 2] > 0
    assert 0.005 < 1 - seen.mean() < 0.5  # some joints dropped, most seen
    err = np.linalg.norm(real[..., :2] - exact, axis=-1)[seen]
    assert 0.5 < np.median(err) < 20  # jittered, not garbage
    assert sum(len(f.people) > 1 for f in out) > 10  # ghosts


def test_drop_and_jitter_drops_about_that_fraction_and_jitters_by_that_much() -> None:
    rng = np.random.default_rng(5)
    clean = np.concatenate([rng.uniform(0, 1000, (2000, 17, 2)), np.ones((2000, 17, 1))], -1)
    noisy = drop_and_jitter(clean, rng, drop=0.2, jitter_px=3.0)
    gone = noisy[..., 2] == 0
    assert gone.mean() == pytest.approx(0.2, abs=0.01)
    assert (noisy[gone] == 0).all()
    assert np.std(noisy[~gone][:, 0] - clean[~gone][:, 0]) == pytest.approx(3.0, rel=0.05)


def test_false_detections_keep_the_real_people_first() -> None:
    rng = np.random.default_rng(6)
    frames = [np.ones((1, 17, 3)) * k for k in range(100)]
    out = add_false_detections(frames, rng, FalseDetections(rate_hz=25.0), res=(640, 480), fps=50)
    assert all((o[0] == f[0]).all() for o, f in zip(out, frames, strict=True))
    ghosts = np.concatenate([o[1:] for o in out if len(o) > 1])
    assert len(ghosts) > 20 and ghosts[..., 2].max() <= 0.5


# -------------------------------------------------------------------- pacing --
def test_paced_frames_are_stamped_by_index_at_the_rate_even_across_a_skipped_file(tmp_path) -> None:
    rng = np.random.default_rng(7)
    S.write_openpose_folder(tmp_path, [_person(rng)[None] for _ in range(6)])
    (tmp_path / "000000000002_keypoints.json").write_text("garbage")
    t0 = time.perf_counter()
    got = list(S.paced(S.OpenPoseFolder(tmp_path, "c0"), fps=100.0, stop=threading.Event()))
    elapsed = time.perf_counter() - t0
    assert [f.index for _, f in got] == [0, 1, 3, 4, 5]
    stamps = np.array([t for t, _ in got])
    np.testing.assert_array_equal(np.diff(stamps), [10_000_000, 20_000_000, 10_000_000, 10_000_000])
    assert 0.045 <= elapsed < 1.0


def test_paced_stops_when_told() -> None:
    cam = h36m_cameras()["S9"][0]
    step, _ = _walker(10_000)
    stop = threading.Event()
    n = 0
    for _ in S.paced(S.ProjectedSource(step, cam, finite=True), fps=1000.0, stop=stop):
        n += 1
        if n == 5:
            stop.set()
    assert n == 5
