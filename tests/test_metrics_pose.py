"""Pose metrics: hand-computed values, invariances, numpy/torch agreement."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hdt_service.metrics import pose as M  # noqa: N812


def _pose(rng: np.random.Generator, frames: int = 5, joints: int = 17) -> np.ndarray:
    return rng.normal(scale=0.3, size=(frames, joints, 3))


def test_mpjpe_of_identical_poses_is_zero() -> None:
    x = _pose(np.random.default_rng(0))
    np.testing.assert_allclose(M.mpjpe(x, x), 0.0, atol=1e-12)


def test_mpjpe_hand_computed_two_joints() -> None:
    # root at origin in both; second joint off by (3, 4, 0) -> 5 m; mean over 2 joints = 2.5
    target = np.array([[[0.0, 0, 0], [1.0, 0, 0]]])
    pred = np.array([[[0.0, 0, 0], [4.0, 4, 0]]])
    np.testing.assert_allclose(M.mpjpe(pred, target), [2.5])


def test_mpjpe_is_root_relative() -> None:
    x = _pose(np.random.default_rng(1))
    shifted = x + np.array([10.0, -3.0, 2.0])
    np.testing.assert_allclose(M.mpjpe(shifted, x), 0.0, atol=1e-12)
    assert M.mpjpe(shifted, x, root=None).min() > 10


def test_mpjpe_constant_offset_of_non_root_joints() -> None:
    x = _pose(np.random.default_rng(2))
    y = x.copy()
    y[:, 1:, :] += np.array([0.0, 0.03, 0.04])  # 5 cm on 16 of 17 joints
    np.testing.assert_allclose(M.mpjpe(y, x), 0.05 * 16 / 17)


def test_p_mpjpe_invariant_to_similarity_transform() -> None:
    rng = np.random.default_rng(3)
    x = _pose(rng, frames=8)
    R = Rotation.random(8, random_state=4).as_matrix()
    y = 1.7 * np.einsum("fij,fkj->fki", R, x) + rng.normal(size=(8, 1, 3))
    np.testing.assert_allclose(M.p_mpjpe(y, x), 0.0, atol=1e-9)
    assert M.mpjpe(y, x).min() > 0.01


def test_p_mpjpe_does_not_reflect() -> None:
    x = _pose(np.random.default_rng(5))
    mirrored = x * np.array([-1.0, 1.0, 1.0])  # improper: must not be aligned away
    assert M.p_mpjpe(mirrored, x).min() > 1e-3


def test_p_mpjpe_is_optimal_against_random_similarities() -> None:
    rng = np.random.default_rng(6)
    x = _pose(rng, frames=1)
    y = x + rng.normal(scale=0.05, size=x.shape)
    best = M.p_mpjpe(y, x)[0]
    for _ in range(200):
        R = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
        R = Rotation.from_rotvec(Rotation.from_matrix(R).as_rotvec() * 0.05).as_matrix()
        s = np.exp(rng.normal(scale=0.05))
        t = rng.normal(scale=0.01, size=3)
        yy = s * y[0] @ R.T + t
        # sum of squares is what Procrustes minimises; the mean norm tracks it closely
        assert np.mean(np.sum((yy - x[0]) ** 2, -1)) >= np.mean(
            np.sum((M.procrustes_align(y, x)[0] - x[0]) ** 2, -1)
        ) - 1e-12
    assert best > 0


def _videopose3d_style_p_mpjpe(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Independent formulation: normalised Kabsch with R applied on the right (VideoPose3D's form)."""
    muX = target.mean(axis=1, keepdims=True)
    muY = predicted.mean(axis=1, keepdims=True)
    X0, Y0 = target - muX, predicted - muY
    normX = np.sqrt((X0**2).sum(axis=(1, 2), keepdims=True))
    normY = np.sqrt((Y0**2).sum(axis=(1, 2), keepdims=True))
    X0, Y0 = X0 / normX, Y0 / normY
    H = np.matmul(X0.transpose(0, 2, 1), Y0)
    U, s, Vt = np.linalg.svd(H)
    V = Vt.transpose(0, 2, 1)
    R = np.matmul(V, U.transpose(0, 2, 1))
    sign = np.sign(np.expand_dims(np.linalg.det(R), axis=1))
    V[:, :, -1] *= sign
    s[:, -1] *= sign.flatten()
    R = np.matmul(V, U.transpose(0, 2, 1))
    a = np.expand_dims(np.sum(s, axis=1, keepdims=True), axis=2) * normX / normY
    t = muX - a * np.matmul(muY, R)
    aligned = a * np.matmul(predicted, R) + t
    return np.linalg.norm(aligned - target, axis=-1).mean(axis=-1)


def test_p_mpjpe_matches_independent_formulation() -> None:
    rng = np.random.default_rng(7)
    x = _pose(rng, frames=50)
    y = x + rng.normal(scale=0.04, size=x.shape)
    np.testing.assert_allclose(M.p_mpjpe(y, x), _videopose3d_style_p_mpjpe(y, x), atol=1e-10)


def test_n_mpjpe_removes_scale_only() -> None:
    x = _pose(np.random.default_rng(8))
    x = x - x[:, :1]
    np.testing.assert_allclose(M.n_mpjpe(0.5 * x, x), 0.0, atol=1e-12)
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    assert M.n_mpjpe(x @ R.T, x).min() > 1e-3


def test_mpjve_hand_computed() -> None:
    target = np.zeros((3, 2, 3))
    pred = np.zeros((3, 2, 3))
    pred[1, 1] = [0.0, 0.0, 0.2]  # joint 1 jumps out and back
    # velocities of joint 1: +0.2 then -0.2; joint 0 (root) zero -> mean over 2 joints 0.1
    np.testing.assert_allclose(M.mpjve(pred, target), [0.1, 0.1])


def test_mpjve_needs_time_axis() -> None:
    with pytest.raises(ValueError, match="time axis"):
        M.mpjve(np.zeros((17, 3)), np.zeros((17, 3)))


def test_shape_mismatch_is_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        M.mpjpe(np.zeros((2, 17, 3)), np.zeros((2, 16, 3)))
    with pytest.raises(ValueError, match=r"\(\.\.\., J, 3\)"):
        M.mpjpe(np.zeros((2, 17, 2)), np.zeros((2, 17, 2)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), frames=st.integers(1, 6))
def test_numpy_and_torch_agree(seed: int, frames: int) -> None:
    rng = np.random.default_rng(seed)
    x = _pose(rng, frames)
    y = x + rng.normal(scale=0.05, size=x.shape)
    tx, ty = torch.from_numpy(x), torch.from_numpy(y)
    np.testing.assert_allclose(M.mpjpe_torch(ty, tx).numpy(), M.mpjpe(y, x), atol=1e-10)
    np.testing.assert_allclose(M.n_mpjpe_torch(ty, tx).numpy(), M.n_mpjpe(y, x), atol=1e-10)
    np.testing.assert_allclose(M.p_mpjpe_torch(ty, tx).numpy(), M.p_mpjpe(y, x), atol=1e-9)
    if frames > 1:
        np.testing.assert_allclose(M.mpjve_torch(ty, tx).numpy(), M.mpjve(y, x), atol=1e-10)


def test_torch_losses_are_differentiable() -> None:
    x = torch.randn(2, 4, 17, 3, dtype=torch.float64)
    y = (x + 0.1 * torch.randn_like(x)).requires_grad_(True)
    loss = M.mpjpe_torch(y, x).mean() + M.n_mpjpe_torch(y, x).mean() + M.mpjve_torch(y, x).mean()
    loss.backward()
    assert y.grad is not None and torch.isfinite(y.grad).all() and y.grad.abs().sum() > 0


def test_aggregation_groups_by_first_word_and_weights_by_frames() -> None:
    per_frame = [
        ("Walking 1", np.full(10, 1.0)),
        ("Walking", np.full(30, 3.0)),  # same action group as "Walking 1"
        ("Sitting", np.full(5, 2.0)),
    ]
    per_action, mean = M.aggregate_by_action(per_frame)
    assert set(per_action) == {"Walking", "Sitting"}
    assert per_action["Walking"] == (pytest.approx(2.5), 40)
    assert per_action["Sitting"] == (pytest.approx(2.0), 5)
    assert mean == pytest.approx((2.5 + 2.0) / 2)
