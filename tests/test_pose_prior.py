"""The 2D pose prior: its fit, its conditional fill of missing joints, its files, and the shipped one."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.perception.lifter.masking import mask_missing
from hdt_service.perception.lifter.pose_prior import (
    FILL_CONFIDENCE,
    MIN_OBSERVED,
    PosePrior,
    PosePriorError,
    fit_pose_prior,
    lifter_input,
    load_pose_prior,
)
from hdt_service.sim.human.placement import standing_skeleton
from hdt_service.skeleton import h36m_cameras
from hdt_service.skeleton.camera import normalize_screen

CAM = h36m_cameras()["S9"][0]
HEAD, L_WRIST, R_ANKLE, L_ELBOW = 10, 13, 3, 12


def _arm_family(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 17, 3)`` 2D poses of one body whose left arm swings (elbow and wrist on one angle), at random
    image sizes and places, confidence 1: a shape family a Gaussian over normalised poses captures."""
    base = rng.uniform(-1, 1, (17, 2))
    theta = rng.uniform(-1.2, 1.2, n)
    shapes = np.repeat(base[None], n, axis=0)
    shoulder = base[11]
    shapes[:, L_ELBOW] = shoulder + 0.6 * np.stack([np.sin(theta), -np.cos(theta)], -1)
    shapes[:, L_WRIST] = shoulder + 1.2 * np.stack([np.sin(theta), -np.cos(theta)], -1)
    shapes += rng.normal(scale=0.01, size=shapes.shape)
    scale = rng.uniform(0.1, 0.4, n)[:, None, None]
    shift = rng.uniform(-0.5, 0.5, (n, 1, 2))
    return np.concatenate([scale * shapes + shift, np.ones((n, 17, 1))], axis=-1)


def test_a_missing_wrist_is_filled_from_its_elbow_at_any_size_and_place() -> None:
    rng = np.random.default_rng(0)
    prior = fit_pose_prior(_arm_family(rng, 2000))
    test = _arm_family(np.random.default_rng(0), 2200)[2000:]  # the same body (seed 0), swings not fitted on
    missing = np.zeros(test.shape[:2], dtype=bool)
    missing[:, L_WRIST] = True
    filled = prior.impute(mask_missing(test, missing), missing)
    size = np.ptp(test[..., 1], axis=1)
    err = np.linalg.norm(filled[:, L_WRIST, :2] - test[:, L_WRIST, :2], axis=-1) / size
    centroid = np.linalg.norm(test[:, ~missing[0], :2].mean(1) - test[:, L_WRIST, :2], axis=-1) / size
    assert np.median(err) < 0.05 and np.median(err) < 0.2 * np.median(centroid)
    # observed joints come back unchanged, the filled one at the fill confidence
    np.testing.assert_array_equal(filled[:, ~missing[0]], test[:, ~missing[0]].astype(np.float32))
    assert np.all(filled[:, L_WRIST, 2] == np.float32(FILL_CONFIDENCE))


def test_the_fill_moves_and_scales_with_the_pose() -> None:
    rng = np.random.default_rng(1)
    prior = fit_pose_prior(_arm_family(rng, 1000))
    pose = _arm_family(rng, 1)
    missing = np.zeros((1, 17), dtype=bool)
    missing[0, [L_WRIST, HEAD]] = True
    moved = pose.copy()
    moved[..., :2] = 1.7 * pose[..., :2] + np.array([0.2, -0.3])
    a = prior.impute(pose, missing)[0, missing[0], :2]
    b = prior.impute(moved, missing)[0, missing[0], :2]
    np.testing.assert_allclose(b, 1.7 * a + np.array([0.2, -0.3]), atol=1e-5)


def test_too_few_observed_joints_leave_the_missing_ones_masked() -> None:
    prior = fit_pose_prior(_arm_family(np.random.default_rng(2), 500))
    pose = _arm_family(np.random.default_rng(3), 2)
    missing = np.zeros((2, 17), dtype=bool)
    missing[0, MIN_OBSERVED - 1 :] = True  # frame 0: MIN_OBSERVED - 1 joints seen
    missing[1, MIN_OBSERVED:] = True  # frame 1: MIN_OBSERVED seen
    out = prior.impute(pose, missing)
    assert np.all(out[0, missing[0]] == 0.0)
    assert np.all(out[1, missing[1], 2] == np.float32(FILL_CONFIDENCE)) and np.all(out[1, missing[1], :2] != 0.0)


def test_lifter_input_without_a_prior_is_the_mask_and_with_one_fills_only_the_missing() -> None:
    prior = fit_pose_prior(_arm_family(np.random.default_rng(4), 500))
    pose = _arm_family(np.random.default_rng(5), 3)
    missing = np.zeros((3, 17), dtype=bool)
    missing[:, HEAD] = True
    np.testing.assert_array_equal(lifter_input(pose, missing, None), mask_missing(pose, missing))
    filled = lifter_input(pose, missing, prior)
    assert np.all(filled[:, HEAD, 2] == np.float32(FILL_CONFIDENCE))
    np.testing.assert_array_equal(filled[:, ~missing[0]], pose[:, ~missing[0]].astype(np.float32))


def test_a_joint_that_is_not_finite_is_filled_like_a_missing_one() -> None:
    prior = fit_pose_prior(_arm_family(np.random.default_rng(12), 500))
    pose = _arm_family(np.random.default_rng(13), 1)
    missing = np.zeros((1, 17), dtype=bool)
    missing[0, HEAD] = True
    nan = pose.copy()
    nan[0, L_WRIST, 0] = np.nan  # not flagged by the caller
    both = missing.copy()
    both[0, L_WRIST] = True
    out = prior.impute(nan, missing)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out, prior.impute(pose, both))


def test_bad_shapes_and_too_little_data_are_clear_errors() -> None:
    prior = fit_pose_prior(_arm_family(np.random.default_rng(6), 200))
    with pytest.raises(ValueError, match=r"\(\.\.\., 17, 3\)"):
        prior.impute(np.zeros((4, 16, 3)), np.zeros((4, 16), dtype=bool))
    with pytest.raises(ValueError, match="missing"):
        prior.impute(np.zeros((4, 17, 3)), np.zeros((4, 17, 2), dtype=bool))
    with pytest.raises(ValueError, match="at least 35 complete poses"):
        fit_pose_prior(_arm_family(np.random.default_rng(7), 30))
    frames = _arm_family(np.random.default_rng(8), 100)
    frames[:80, 3, 2] = 0.0  # 80 poses with a missing joint do not count
    with pytest.raises(ValueError, match="got 20"):
        fit_pose_prior(frames)


def test_prior_files_round_trip_and_bad_ones_name_the_file(tmp_path) -> None:
    prior = fit_pose_prior(_arm_family(np.random.default_rng(9), 300))
    path = tmp_path / "p.npz"
    prior.save(path)
    back = PosePrior.load(path)
    np.testing.assert_array_equal(back.mean, prior.mean)
    np.testing.assert_array_equal(back.cov, prior.cov)
    assert back.frames == 300
    assert load_pose_prior(path) is not None and load_pose_prior("none") is None
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(PosePriorError, match=r"junk\.npz"):
        PosePrior.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "wrong.npz", mean=np.zeros(34), cov=-np.eye(34), frames=1)
    with pytest.raises(PosePriorError, match=r"wrong\.npz.*positive definite"):
        PosePrior.load(tmp_path / "wrong.npz")
    np.savez(tmp_path / "short.npz", mean=np.zeros(30), cov=np.eye(34), frames=1)
    with pytest.raises(PosePriorError, match=r"mean \(34,\)"):
        PosePrior.load(tmp_path / "short.npz")
    with pytest.raises(PosePriorError, match="hdt train pose-prior"):
        load_pose_prior("no_such_prior")


def test_the_shipped_prior_fills_a_standing_workers_missing_joints_near_where_they_are() -> None:
    prior = load_pose_prior("pose_prior")
    assert prior is not None and prior.frames > 10_000
    px = CAM.project_world(standing_skeleton(stand_xy=np.array([0.5, -0.3])))
    pose = np.concatenate([normalize_screen(px, CAM.res_w, CAM.res_h), np.ones((17, 1))], -1)[None]
    size = np.ptp(pose[0, :, 1])
    for j in (HEAD, L_WRIST, R_ANKLE, 0):
        missing = np.zeros((1, 17), dtype=bool)
        missing[0, j] = True
        filled = prior.impute(pose, missing)
        err = np.linalg.norm(filled[0, j, :2] - pose[0, j, :2]) / size
        assert err < 0.1, (j, err)  # a tenth of the body's height in the image


def test_the_closed_form_is_the_map_of_size_place_and_shape_jointly() -> None:
    # Reference: minimise ||x_o - a mean_o - t - d_o||^2 + NOISE_VAR d^T C^-1 d over (a, t, d) directly
    # (the normal equations of all 37 unknowns), then x_m = a mean_m + t + d_m.
    from hdt_service.perception.lifter.pose_prior import NOISE_VAR

    prior = load_pose_prior("pose_prior")
    rng = np.random.default_rng(11)
    for missing_joints in ([HEAD], [0], [2, 3, 5, 6], list(range(11))):
        xy = 0.25 * prior.mean.reshape(17, 2) + rng.normal(scale=0.02, size=(17, 2)) + rng.uniform(-0.4, 0.4, 2)
        m = np.zeros(17, dtype=bool)
        m[missing_joints] = True
        oi, mi = np.flatnonzero(np.repeat(~m, 2)), np.flatnonzero(np.repeat(m, 2))
        D = np.zeros((len(oi), 37))
        D[:, 0] = prior.mean[oi]
        D[:, 1], D[:, 2] = oi % 2 == 0, oi % 2 == 1
        D[np.arange(len(oi)), 3 + oi] = 1.0
        A = D.T @ D
        A[3:, 3:] += NOISE_VAR * np.linalg.inv(prior.cov)
        th = np.linalg.solve(A, D.T @ xy.reshape(-1)[oi])
        want = th[0] * prior.mean[mi] + np.tile(th[1:3], len(mi) // 2) + th[3:][mi]
        frame = np.concatenate([xy, np.ones((17, 1))], -1)
        got = prior.impute(frame, m)[m, :2].reshape(-1)
        np.testing.assert_allclose(got, want, atol=2e-6)


def test_the_shipped_prior_is_the_file_its_card_describes_and_a_pickle_inside_is_refused(tmp_path) -> None:
    import hashlib

    from hdt_service.perception.lifter.registry import models_dir

    path = models_dir() / "pose_prior.npz"
    card = (models_dir() / "pose_prior.md").read_text()
    assert hashlib.sha256(path.read_bytes()).hexdigest() in card
    assert f"{load_pose_prior('pose_prior').frames:,} complete frames" in card
    np.savez(tmp_path / "obj.npz", mean=np.array([object()], dtype=object), cov=np.eye(34), frames=1)
    with pytest.raises(PosePriorError, match=r"obj\.npz"):
        PosePrior.load(tmp_path / "obj.npz")  # allow_pickle=False: no code runs from a prior file


def test_a_joint_the_source_only_derives_is_shown_at_the_priors_estimate() -> None:
    # OpenPose and COCO have no spine: the conversion builds it as a midpoint; the lifter is shown the prior's.
    from hdt_service.perception.sources import CocoResults, FrameSource, H36M2DClip, OpenPoseFolder

    SPINE = 7
    assert OpenPoseFolder.derived_joints == CocoResults.derived_joints == (SPINE,)
    assert H36M2DClip.derived_joints == FrameSource.derived_joints == ()
    prior = load_pose_prior("pose_prior")
    px = CAM.project_world(standing_skeleton(stand_xy=np.array([0.2, 0.1])))
    pose = np.concatenate([normalize_screen(px, CAM.res_w, CAM.res_h), np.ones((17, 1))], -1)[None]
    midpoint = pose.copy()
    midpoint[0, SPINE, :2] = 0.5 * (pose[0, 0, :2] + pose[0, 8, :2])
    none = np.zeros((1, 17), dtype=bool)
    shown = lifter_input(midpoint, none, prior, derived=(SPINE,))
    spine_only = none.copy()
    spine_only[0, SPINE] = True
    np.testing.assert_array_equal(shown, prior.impute(midpoint, spine_only))
    np.testing.assert_array_equal(shown[0, :SPINE], midpoint[0, :SPINE].astype(np.float32))
    np.testing.assert_array_equal(lifter_input(midpoint, none, None, derived=(SPINE,)), mask_missing(midpoint, none))


def test_hdt_train_pose_prior_fits_a_folder_and_writes_the_prior_and_its_card(small_h36m, tmp_path) -> None:
    import hashlib

    from typer.testing import CliRunner

    from hdt_service.cli import app

    out = tmp_path / "m" / "prior.npz"
    res = CliRunner().invoke(app, ["train", "pose-prior", "--data", f"{small_h36m.root}:S1,S9", "--every", "2",
                                   "--out", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    prior = PosePrior.load(out)
    card = out.with_suffix(".md").read_text()
    assert f"{prior.frames:,} complete frames (one in 2" in card and "subjects S1,S9" in card
    assert hashlib.sha256(out.read_bytes()).hexdigest() in card
    assert "in it: none" in card and "HDM05" not in card  # synthetic data: no HDM05 licence owed
    bad = CliRunner().invoke(app, ["train", "pose-prior", "--data", str(small_h36m.root), "--out", str(out)])
    assert bad.exit_code == 2 and "expected FOLDER:SUBJECT" in bad.output
    missing = CliRunner().invoke(app, ["train", "pose-prior", "--data", f"{tmp_path / 'nowhere'}:S1",
                                       "--out", str(out)])  # fmt: skip
    assert missing.exit_code == 2 and "missing" in missing.output
