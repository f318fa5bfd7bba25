"""Synthetic Human3.6M-format data: determinism, rigid bodies, realistic motion, files and projections."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.data import synth as sy
from hdt_service.data.actions import ACTIONS, BENCH_ACTIONS
from hdt_service.data.body import ELBOW_MAX_FLEXION, KNEE_MAX_FLEXION, bone_lengths
from hdt_service.data.h36m import load_2d, load_3d
from hdt_service.data.motion import keyframes, min_jerk
from hdt_service.skeleton.camera import load_cameras
from hdt_service.skeleton.layouts import H36M17


def _speeds(clip: np.ndarray, fps: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """Joint speeds (T-1, 17) m/s and accelerations (T-2, 17) m/s^2."""
    x = clip.astype(np.float64)
    return np.linalg.norm(np.diff(x, axis=0), axis=-1) * fps, np.linalg.norm(np.diff(x, 2, axis=0), axis=-1) * fps**2


def _joint_angle(j: np.ndarray, a: int, b: int, c: int) -> np.ndarray:
    """Flexion at joint b (0 = straight) of the chain a-b-c, radians."""
    u, v = j[:, a] - j[:, b], j[:, c] - j[:, b]
    cos = np.sum(u * v, -1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.pi - np.arccos(np.clip(cos, -1, 1))


def test_same_seed_gives_identical_data() -> None:
    kw = {"subjects": ("S1", "S9"), "seconds_per_action": 1.0, "actions": ("Reach", "Walk"), "takes": 1}
    a, b = sy.synthesize(seed=3, **kw), sy.synthesize(seed=3, **kw)
    for s in a.positions_3d:
        for act in a.positions_3d[s]:
            np.testing.assert_array_equal(a.positions_3d[s][act], b.positions_3d[s][act])


def test_different_seeds_give_different_data() -> None:
    kw = {"subjects": ("S1",), "seconds_per_action": 1.0, "actions": ("Reach",), "takes": 1}
    a, b = sy.synthesize(seed=1, **kw), sy.synthesize(seed=2, **kw)
    assert not np.allclose(a.positions_3d["S1"]["Reach"], b.positions_3d["S1"]["Reach"])


def test_a_take_does_not_depend_on_what_else_is_generated() -> None:
    alone = sy.synthesize(subjects=("S9",), seed=0, seconds_per_action=1.0, actions=("Sit",), takes=1)
    many = sy.synthesize(subjects=("S1", "S9"), seed=0, seconds_per_action=1.0, actions=("Reach", "Sit"), takes=1)
    np.testing.assert_array_equal(alone.positions_3d["S9"]["Sit"], many.positions_3d["S9"]["Sit"])


def test_bone_lengths_are_constant_within_a_subject(small_h36m) -> None:
    for s, acts in small_h36m.positions_3d.items():
        lengths = np.concatenate([bone_lengths(clip.astype(np.float64)) for clip in acts.values()])
        assert np.ptp(lengths, axis=0).max() < 1e-4, s  # float32 storage rounding only


def test_bodies_differ_across_subjects(small_h36m) -> None:
    mean = {s: bone_lengths(next(iter(a.values())).astype(np.float64)).mean(0)
            for s, a in small_h36m.positions_3d.items()}
    subjects = sorted(mean)
    for i, a in enumerate(subjects):
        for b in subjects[i + 1 :]:
            assert np.abs(mean[a] - mean[b]).max() > 0.005, (a, b)


def test_heights_are_in_the_human_range() -> None:
    data = sy.synthesize(seed=5, seconds_per_action=0.5, actions=("Idle",), takes=1)
    heights = [b.height for b in data.bodies.values()]
    assert all(1.55 <= h <= 1.95 for h in heights)
    assert np.ptp(heights) > 0.05
    for s, acts in data.positions_3d.items():  # standing height: floor to head top, about the body height
        top = acts["Idle"][:, H36M17.index("head"), 2].max()
        assert abs(top - data.bodies[s].height) < 0.12, s


def test_every_joint_is_inside_all_four_images(small_h36m) -> None:
    for s, acts in small_h36m.dataset_2d.positions.items():
        cams = small_h36m.rig[s]
        for act, views in acts.items():
            assert len(views) == 4
            for cam, px in zip(cams, views, strict=True):
                assert np.isfinite(px).all()
                assert (px[..., 0] >= 0).all() and (px[..., 0] < cam.res_w).all(), (s, act, cam.id)
                assert (px[..., 1] >= 0).all() and (px[..., 1] < cam.res_h).all(), (s, act, cam.id)


def test_feet_stay_on_or_above_the_floor(small_h36m) -> None:
    for acts in small_h36m.positions_3d.values():
        for clip in acts.values():
            assert clip[..., 2].min() > 0.03


def test_bench_work_and_other_non_walking_actions_are_no_faster_than_a_human() -> None:
    actions = (*BENCH_ACTIONS, "Turn", "Sit", "Bend", "Idle")
    data = sy.synthesize(subjects=("S1", "S8"), seed=11, seconds_per_action=8.0, actions=actions, takes=1)
    for s, acts in data.positions_3d.items():
        for act, clip in acts.items():
            v, a = _speeds(clip)
            assert v.max() < 5.0, (s, act, v.max())
            assert a.max() < 80.0, (s, act, a.max())


def test_walking_plants_each_foot_and_moves_at_walking_speed(small_h36m) -> None:
    for s in small_h36m.subjects:
        clip = small_h36m.positions_3d[s]["Walk"].astype(np.float64)
        v, _ = _speeds(clip)
        for ankle in ("l_ankle", "r_ankle"):
            planted = (v[:, H36M17.index(ankle)] < 0.1).mean()
            assert planted > 0.3, (s, ankle, planted)  # stance phase: the foot does not slide
        pelvis_speed = np.linalg.norm(np.diff(clip[:, 0, :2], axis=0), axis=-1).mean() * 50
        assert 0.7 < pelvis_speed < 1.8, (s, pelvis_speed)
        assert v.max() < 9.0


def test_left_joints_are_on_the_bodys_left(small_h36m) -> None:
    for acts in small_h36m.positions_3d.values():
        for act, clip in acts.items():
            j = clip.astype(np.float64)
            fwd = j[:, H36M17.index("neck"), :2] - j[:, H36M17.index("thorax"), :2]  # the nose is in front
            left = np.stack([-fwd[:, 1], fwd[:, 0]], 1)
            for lj, rj in (("l_hip", "r_hip"), ("l_shoulder", "r_shoulder")):
                side = np.sum((j[:, H36M17.index(lj), :2] - j[:, H36M17.index(rj), :2]) * left, axis=1)
                assert (side > 0).all(), (act, lj)


def test_elbows_and_knees_respect_their_limits(small_h36m) -> None:
    i = H36M17.index
    for acts in small_h36m.positions_3d.values():
        for clip in acts.values():
            j = clip.astype(np.float64)
            for a, b, c in (("r_shoulder", "r_elbow", "r_wrist"), ("l_shoulder", "l_elbow", "l_wrist")):
                assert _joint_angle(j, i(a), i(b), i(c)).max() <= ELBOW_MAX_FLEXION + 1e-3
            for a, b, c in (("r_hip", "r_knee", "r_ankle"), ("l_hip", "l_knee", "l_ankle")):
                assert _joint_angle(j, i(a), i(b), i(c)).max() <= KNEE_MAX_FLEXION + 1e-3


def test_elbows_and_wrists_never_pass_through_the_torso() -> None:
    data = sy.synthesize(subjects=("S1", "S8"), seed=2, seconds_per_action=6.0, takes=1)
    i = H36M17.index
    for acts in data.positions_3d.values():
        for act, clip in acts.items():
            j = clip.astype(np.float64)
            a, b = j[:, i("pelvis")], j[:, i("thorax")]
            ab = b - a
            for name in ("l_elbow", "r_elbow", "l_wrist", "r_wrist"):
                p = j[:, i(name)]
                t = np.clip(np.sum((p - a) * ab, -1) / np.sum(ab * ab, -1), 0, 1)
                dist = np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)
                assert dist.min() > 0.07, (act, name, dist.min())  # outside a 7 cm core around the spine


def test_knees_never_bend_backwards(small_h36m) -> None:
    i = H36M17.index
    for acts in small_h36m.positions_3d.values():
        for clip in acts.values():
            j = clip.astype(np.float64)
            fwd = j[:, i("neck"), :2] - j[:, i("thorax"), :2]
            fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
            for hip, knee, ankle in (("r_hip", "r_knee", "r_ankle"), ("l_hip", "l_knee", "l_ankle")):
                mid = 0.5 * (j[:, i(hip), :2] + j[:, i(ankle), :2])
                bent = _joint_angle(j, i(hip), i(knee), i(ankle)) > 0.2
                ahead = np.sum((j[:, i(knee), :2] - mid) * fwd, axis=1)
                assert (ahead[bent] > 0).all()


def test_files_load_back_and_2d_is_the_projection_of_3d(small_h36m) -> None:
    p3 = load_3d(small_h36m.data_3d)
    d2 = load_2d(small_h36m.data_2d)
    rig = load_cameras(small_h36m.cameras)
    with np.load(small_h36m.data_3d, allow_pickle=True) as z:
        assert z["positions_3d"].item()["S1"]["Reach"].shape[1] == 32  # the Human3.6M convention
    assert set(p3) == set(small_h36m.subjects)
    for s, acts in p3.items():
        assert sorted(acts) == sorted(["Reach", "Reach 1", "Walk", "Walk 1", "Sit", "Sit 1"])
        for act, clip in acts.items():
            np.testing.assert_array_equal(clip, small_h36m.positions_3d[s][act])
            for cam, px in zip(rig[s], d2.positions[s][act], strict=True):
                np.testing.assert_allclose(px, cam.project_world(clip.astype(np.float64)), atol=1e-3)


def test_detections_file_has_confidence_dropouts_and_left_right_swaps(small_h36m) -> None:
    det = load_2d(small_h36m.data_2d_det)
    assert det.has_confidence
    err, dropped, swapped, frames = [], 0, 0, 0
    li, ri = list(H36M17.left), list(H36M17.right)
    for s, acts in det.positions.items():
        for act, views in acts.items():
            for k, v in enumerate(views):
                gt = small_h36m.dataset_2d.positions[s][act][k]
                conf = v[..., 2]
                assert ((conf >= 0) & (conf <= 1)).all()
                drop = conf == 0
                assert (v[..., :2][drop] == 0).all()
                dropped += int(drop.sum())
                ok = ~drop
                err.append(np.linalg.norm(v[..., :2] - gt, axis=-1)[ok])
                own = np.linalg.norm(v[:, li, :2] - gt[:, li], axis=-1)
                mirror = np.linalg.norm(v[:, li, :2] - gt[:, ri], axis=-1)
                swapped += int(((mirror < own) & (conf[:, li] > 0)).all(axis=1).sum())
                frames += v.shape[0]
    e = np.concatenate(err)
    assert 1.0 < np.median(e) < 10.0  # pixels on a 1000-pixel image
    assert 0 < dropped < 0.1 * frames * 17
    assert 0 < swapped < 0.1 * frames


def test_min_jerk_has_a_bell_shaped_velocity_profile() -> None:
    tau = np.linspace(0, 1, 1001)
    v = np.gradient(min_jerk(tau), tau)
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3
    assert abs(v.argmax() - 500) <= 1 and v.max() == pytest.approx(1.875, abs=1e-3)
    x = keyframes(np.array([0.0, 0.5, 1.0, 2.0]), np.array([0.0, 1.0]), np.array([[0.0], [2.0]]))[:, 0]
    np.testing.assert_allclose(x, [0.0, 1.0, 2.0, 2.0])


def test_every_action_group_is_generated_with_videopose3d_take_names() -> None:
    data = sy.synthesize(subjects=("S5",), seed=0, seconds_per_action=0.5, takes=3)
    names = sorted(data.positions_3d["S5"])
    assert len(names) == 3 * len(ACTIONS)
    assert {"Walk", "Walk 1", "Walk 2", "Screw", "Handover 1"} <= set(names)


def test_unknown_subject_or_action_is_refused() -> None:
    with pytest.raises(ValueError, match="S2"):
        sy.synthesize(subjects=("S2",), seconds_per_action=0.5)
    with pytest.raises(ValueError, match="Fly"):
        sy.synthesize(subjects=("S1",), actions=("Fly",), seconds_per_action=0.5)


def test_cli_writes_all_files(tmp_path) -> None:
    out = tmp_path / "synth"
    res = CliRunner().invoke(app, ["data", "synth", "--out", str(out), "--subjects", "S1", "--actions", "Idle,Walk",
                                   "--takes", "1", "--seconds-per-action", "1", "--detections"])
    assert res.exit_code == 0, res.output
    for name in (sy.FILE_3D, sy.FILE_2D_GT, sy.FILE_2D_DET, sy.FILE_CAMERAS, sy.FILE_PREVIEW):
        assert (out / name).stat().st_size > 0, name
    assert sorted(load_3d(out / sy.FILE_3D)["S1"]) == ["Idle", "Walk"]


def test_cli_unknown_action_exits_2(tmp_path) -> None:
    res = CliRunner().invoke(app, ["data", "synth", "--out", str(tmp_path), "--actions", "Fly"])
    assert res.exit_code == 2
    assert "Fly" in res.output


def test_bundled_sample_is_what_its_documented_command_generates() -> None:
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "pose_data" / "sample"
    data = sy.synthesize(subjects=("S1", "S9"), seed=0, seconds_per_action=3.0, actions=("Reach", "Walk", "Sit"),
                         takes=1)
    bundled = load_3d(sample / sy.FILE_3D)
    assert sorted(bundled) == ["S1", "S9"]
    for s, acts in data.positions_3d.items():
        assert sorted(bundled[s]) == sorted(acts)
        for act, clip in acts.items():
            np.testing.assert_allclose(bundled[s][act], clip, atol=1e-5)


def test_two_bone_ik_reaches_a_reachable_target_with_rigid_bones() -> None:
    from hdt_service.data.body import two_bone_ik

    rng = np.random.default_rng(0)
    root = np.zeros((200, 3))
    direction = rng.normal(size=(200, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    target = direction * rng.uniform(0.2, 0.5, (200, 1))  # within [d_min, 0.96 (a + b)]
    pole = np.tile([0.0, 0.0, -1.0], (200, 1))
    mid, end = two_bone_ik(root, target, 0.3, 0.25, pole, ELBOW_MAX_FLEXION)
    np.testing.assert_allclose(end, target, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(mid - root, axis=1), 0.3, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(end - mid, axis=1), 0.25, atol=1e-9)


def test_two_bone_ik_stops_at_full_extension_and_bends_toward_the_pole() -> None:
    from hdt_service.data.body import two_bone_ik

    root = np.zeros((1, 3))
    mid, end = two_bone_ik(root, np.array([[2.0, 0.0, 0.0]]), 0.3, 0.25, np.array([[0.0, 0.0, -1.0]]),
                           ELBOW_MAX_FLEXION)
    assert 0.53 < end[0, 0] <= 0.55 and abs(end[0, 1]) < 1e-12  # along the line, no further than a + b
    mid, _ = two_bone_ik(root, np.array([[0.4, 0.0, 0.0]]), 0.3, 0.25, np.array([[0.0, 0.0, -1.0]]),
                         ELBOW_MAX_FLEXION)
    assert mid[0, 2] < -0.1  # the middle joint bends toward the pole (down)


def test_a_rig_that_cannot_see_the_whole_body_is_refused() -> None:
    from dataclasses import replace

    from hdt_service.skeleton.camera import h36m_cameras

    narrow = [replace(c, focal_length=c.focal_length * 8) for c in h36m_cameras()["S1"]]  # a 6 degree view
    with pytest.raises(sy.PlacementError, match="camera views"):
        sy.synthesize(subjects=("S1",), actions=("Idle",), takes=1, seconds_per_action=1.0, rig={"S1": narrow})
