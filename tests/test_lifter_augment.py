"""Viewpoint, body and detector augmentation of the lifter training (perception.lifter.data): no shared data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hdt_service.eval.h36m import EvalError, Noise2D, lifter_input, parse_noise
from hdt_service.perception.lifter.data import (
    Augment,
    Clip,
    ClipWindows,
    Sequence,
    VirtualCameras,
    augment,
    detector_noise,
    look_at,
    random_bone_scales,
    random_camera,
    scale_bones,
    view_through,
)
from hdt_service.perception.lifter.masking import mask_missing, missing_joints
from hdt_service.skeleton.layouts import H36M17

PARENTS = H36M17.parents


def standing(T: int = 30, seed: int = 0) -> np.ndarray:
    """A moving, roughly human ``(T, 17, 3)`` world skeleton (z up, pelvis ~0.9 m above the floor)."""
    rng = np.random.default_rng(seed)
    rest = np.array([[0, 0, 0.9], [-0.12, 0, 0.9], [-0.12, 0, 0.5], [-0.12, 0, 0.1], [0.12, 0, 0.9], [0.12, 0, 0.5],
                     [0.12, 0, 0.1], [0, 0, 1.15], [0, 0, 1.4], [0, 0, 1.5], [0, 0, 1.65], [0.18, 0, 1.4],
                     [0.45, 0, 1.4], [0.7, 0, 1.4], [-0.18, 0, 1.4], [-0.45, 0, 1.4], [-0.7, 0, 1.4]])
    walk = np.linspace(0, 1, T)[:, None, None] * np.array([0.8, 0.3, 0])
    return (rest[None] + walk + 0.02 * rng.standard_normal((T, 17, 3))).astype(np.float32)


def bone_lengths(p: np.ndarray) -> np.ndarray:
    return np.stack([np.linalg.norm(p[..., j, :] - p[..., PARENTS[j], :], axis=-1) for j in range(1, 17)], -1)


def test_look_at_puts_the_target_on_the_optical_axis_with_world_up_pointing_up_the_image() -> None:
    centre, target = np.array([3.0, -2.0, 2.5]), np.array([0.0, 0.5, 1.0])
    R = look_at(centre, target)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    cam = R @ (target - centre)
    np.testing.assert_allclose(cam[:2], 0, atol=1e-12)
    assert cam[2] == pytest.approx(np.linalg.norm(target - centre))
    above = R @ (target + [0, 0, 0.5] - centre)
    assert above[1] < 0  # camera y points down: a point above the target is higher in the image
    right = R @ (target + np.cross(target - centre, [0, 0, 1]) - centre)
    assert right[0] > 0


def test_roll_turns_the_image_about_the_optical_axis() -> None:
    centre, target = np.array([4.0, 0, 1.0]), np.zeros(3) + [0, 0, 1.0]
    R0, R1 = look_at(centre, target), look_at(centre, target, np.deg2rad(30))
    np.testing.assert_allclose(R0[2], R1[2])
    up0 = R0 @ np.array([0, 0, 1.0])
    up1 = R1 @ np.array([0, 0, 1.0])
    angle = np.degrees(np.arctan2(up1[0], -up1[1]) - np.arctan2(up0[0], -up0[1]))
    assert abs(angle) == pytest.approx(30, abs=1e-6)


def test_virtual_views_keep_the_skeleton_rigid_and_in_front_of_the_camera() -> None:
    world = standing()
    vc = VirtualCameras()
    rng = np.random.default_rng(1)
    elevations = []
    for _ in range(50):
        cam = random_camera(world, vc, rng)
        x, y = view_through(cam, world)
        cam_xyz = cam.world_to_camera(world)
        assert cam_xyz[..., 2].min() >= 1.0 - 1e-6
        # The target is the camera-frame pose, pelvis-relative: a rotation keeps every bone length.
        np.testing.assert_allclose(bone_lengths(y), bone_lengths(world), atol=1e-5)
        np.testing.assert_allclose(y[:, 0], 0, atol=1e-7)
        # The input is the distorted projection, normalised like every other lifter input.
        px = cam.project(cam_xyz)
        np.testing.assert_allclose(x[..., :2], px / cam.res_w * 2 - [1, cam.res_h / cam.res_w], atol=1e-5)
        np.testing.assert_array_equal(x[..., 2], 1)
        root = world[:, 0].mean(0)
        d = np.linalg.norm(cam.translation - root)
        assert vc.distance_m[0] - 1e-6 <= d
        elevations.append(np.degrees(np.arcsin((cam.translation[2] - root[2]) / d)))
        assert cam.res_w in {w for w, _ in vc.resolutions}
        assert 0 < cam.focal_length[0] <= cam.res_w / 2 / np.tan(np.deg2rad(vc.fov_deg[0]) / 2) + 1e-6
    assert min(elevations) < 10 and max(elevations) > 30  # high and low cameras both occur


def test_azimuth_goes_all_round() -> None:
    world = standing()
    rng = np.random.default_rng(2)
    root = world[:, 0].mean(0)
    az = [np.arctan2(*(random_camera(world, VirtualCameras(), rng).translation - root)[[1, 0]]) for _ in range(200)]
    hist, _ = np.histogram(az, bins=4, range=(-np.pi, np.pi))
    assert hist.min() > 25


def test_bone_scaling_keeps_the_skeleton_connected_and_scales_each_bone() -> None:
    world = standing()
    scales = random_bone_scales(np.random.default_rng(3), 0.1, (0.8, 1.2))
    out = scale_bones(world, scales)
    np.testing.assert_allclose(out[:, 0], world[:, 0])
    np.testing.assert_allclose(bone_lengths(out), bone_lengths(world) * scales[1:], rtol=1e-5)
    for j in range(1, 17):  # each bone keeps its direction: joint angles unchanged
        a = world[:, j] - world[:, PARENTS[j]]
        b = out[:, j] - out[:, PARENTS[j]]
        cos = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        np.testing.assert_allclose(cos, 1, atol=1e-5)
    flip = H36M17.flip_permutation()
    np.testing.assert_allclose(scales, scales[flip])  # left and right bones alike


def test_detector_noise_drops_the_openpose_way_and_swaps_whole_limbs() -> None:
    kp = np.random.default_rng(4).uniform(100, 900, (200, 17, 3)).astype(np.float32)
    kp[..., 2] = 1
    out = detector_noise(kp, np.random.default_rng(5), drop=0.2)
    dropped = (out == 0).all(-1)
    assert 0.17 < dropped.mean() < 0.23
    np.testing.assert_array_equal(out[~dropped], kp[~dropped])
    sw = detector_noise(kp, np.random.default_rng(6), swap=1.0)
    flip = H36M17.flip_permutation()
    limbs = [1, 2, 3, 4, 5, 6, 11, 12, 13, 14, 15, 16]
    np.testing.assert_array_equal(sw[:, limbs], kp[:, flip[limbs]])
    np.testing.assert_array_equal(sw[:, [0, 7, 8, 9, 10]], kp[:, [0, 7, 8, 9, 10]])
    a = detector_noise(kp, np.random.default_rng(7), jitter=3, drop=0.1, swap=0.05)
    b = detector_noise(kp, np.random.default_rng(7), jitter=3, drop=0.1, swap=0.05)
    np.testing.assert_array_equal(a, b)


def test_augment_masks_dropped_joints_with_the_inference_convention() -> None:
    x = torch.rand(8, 27, 17, 3) * 0.5
    x[..., 2] = 1
    y = torch.rand(8, 27, 17, 3)
    cfg = Augment(flip_prob=0, noise_prob=0, drop_prob=0.0, drop_clip_prob=1.0, drop_max=0.6, swap_prob=0.0)
    xa, ya = augment(x, y, cfg, torch.Generator().manual_seed(0))
    m = missing_joints(xa.numpy())
    assert 0.1 < m.mean() < 0.5
    np.testing.assert_array_equal(xa.numpy(), mask_missing(xa.numpy()))  # nothing left to mask
    np.testing.assert_array_equal(xa[torch.from_numpy(m)].numpy(), 0)
    np.testing.assert_array_equal(xa[torch.from_numpy(~m)].numpy(), x[torch.from_numpy(~m)].numpy())
    torch.testing.assert_close(ya, y)


def test_eval_input_masks_a_missed_joint_the_same_way_as_training() -> None:
    px = np.full((5, 17, 3), 500.0)
    px[..., 2] = 1
    px[2, 4] = 0  # OpenPose / COCO: x = y = 0, confidence 0
    kp = lifter_input(px, 1000, 1000)
    np.testing.assert_array_equal(kp[2, 4], 0)  # not the image corner (-1, -1)
    np.testing.assert_allclose(kp[0, 0], [0, 0, 1])


def test_eval_input_with_the_pose_prior_fills_a_missed_joint_as_the_service_does() -> None:
    from hdt_service.perception.lifter.pose_prior import load_pose_prior
    from hdt_service.sim.human.placement import standing_skeleton
    from hdt_service.skeleton import h36m_cameras

    cam = h36m_cameras()["S9"][0]
    px = np.concatenate([cam.project_world(standing_skeleton()), np.ones((17, 1))], -1)[None].repeat(3, 0)
    px[1, 10] = 0  # the head missed in frame 1
    prior = load_pose_prior("pose_prior")
    kp = lifter_input(px, cam.res_w, cam.res_h, prior)
    masked = lifter_input(px, cam.res_w, cam.res_h)
    missing = np.zeros((3, 17), dtype=bool)
    missing[1, 10] = True
    np.testing.assert_array_equal(kp, prior.impute(masked, missing))
    np.testing.assert_array_equal(kp[~missing], masked[~missing])
    assert np.linalg.norm(kp[1, 10, :2] - kp[0, 10, :2]) < 0.05  # near where frame 0 saw it (normalised units)


def test_eval_noise_option_parses_and_is_seeded_per_clip() -> None:
    n = parse_noise("drop=0.2,jitter=3")
    assert n == Noise2D(drop=0.2, jitter=3.0, swap=0.0, seed=0)
    px = np.random.default_rng(0).uniform(0, 1000, (50, 17, 3))
    px[..., 2] = 1
    np.testing.assert_array_equal(n.apply(px, "T01", "Walk 1", 0), n.apply(px, "T01", "Walk 1", 0))
    assert not np.array_equal(n.apply(px, "T01", "Walk 1", 0), n.apply(px, "T01", "Walk 1", 1))
    for bad in ("drop=2", "jitter=-1", "blur=3", "drop", "seed=1.5", "drop=x"):
        with pytest.raises(EvalError, match="--noise"):
            parse_noise(bad)


def _clip(world: np.ndarray, with_view: bool) -> Clip:
    views = ()
    if with_view:
        inp = np.full(world.shape, 0.25, dtype=np.float32)
        views = (Sequence("A", "a", 0, inp, (world - world[:, :1]).astype(np.float32)),)
    return Clip("A", "a", world, views, 0)


def test_clip_windows_use_the_rig_view_or_a_virtual_camera() -> None:
    world = standing(40)
    wins = ClipWindows.build([_clip(world, True)], length=27, stride=5)
    rng = np.random.default_rng(0)
    rows = wins.sample_rows(4, rng)
    x, _ = wins.batch(rows, Augment(p_virtual=0.0), rng)
    np.testing.assert_array_equal(x.numpy(), 0.25)
    x, y = wins.batch(rows, Augment(p_virtual=1.0, bone_std=0.05, body_scale=(0.9, 1.1)), rng)
    assert not np.allclose(x.numpy(), 0.25)
    # Each virtual window is one (scaled, then rotated) skeleton: bone-length ratios are constant in time.
    ref = np.stack([world[st : st + 27] for st in wins.index[rows, 1]])
    ratio = bone_lengths(y.numpy()) / bone_lengths(ref)
    np.testing.assert_allclose(ratio / ratio[:, :1], 1, rtol=1e-4)
    assert not np.allclose(ratio, 1, atol=1e-3)


def test_sources_are_drawn_by_weight() -> None:
    a, b = _clip(standing(100, 1), True), Clip("B", "b", standing(100, 2), (), 1)
    wins = ClipWindows.build([a, b], length=10, stride=1, weights=(3.0, 1.0))
    rows = wins.sample_rows(4000, np.random.default_rng(0))
    share_a = (wins.index[rows, 0] == 0).mean()
    assert 0.72 < share_a < 0.78
