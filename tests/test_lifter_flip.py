"""Test-time flip augmentation (``flip_averaged``): mirror, predict, mirror back, average."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.perception.lifter.lifter import LifterError, flip_averaged
from hdt_service.skeleton.layouts import H36M17


def keypoints(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    kp = rng.uniform(-0.5, 0.5, (12, 17, 3)).astype(np.float32)
    kp[..., 2] = rng.uniform(0.5, 1.0, (12, 17))
    return kp


def test_a_mirror_equivariant_predictor_is_unchanged() -> None:
    # "Lift" = screen x, y and the confidence as depth: mirroring commutes with it.
    lift = lambda kp: kp.copy()  # noqa: E731
    kp = keypoints()
    np.testing.assert_allclose(flip_averaged(lift)(kp), lift(kp), atol=1e-6)


def test_a_left_right_bias_cancels() -> None:
    # A predictor that puts everything 0.1 too far to the right (camera x) and swaps nothing:
    # mirrored, its bias points left, and the average has none.
    biased = lambda kp: kp + np.array([0.1, 0.0, 0.0], np.float32)  # noqa: E731
    kp = keypoints(1)
    np.testing.assert_allclose(flip_averaged(biased)(kp), kp, atol=1e-6)


def test_the_mirrored_input_swaps_left_and_right_joints() -> None:
    seen = []
    flip_averaged(lambda kp: seen.append(kp.copy()) or kp)(keypoints(2))
    plain, mirrored = seen
    perm = H36M17.flip_permutation()
    np.testing.assert_allclose(mirrored[:, :, 0], -plain[:, perm, 0])
    np.testing.assert_allclose(mirrored[:, :, 1:], plain[:, perm, 1:])


def test_bad_keypoints_are_refused_before_predicting() -> None:
    with pytest.raises(LifterError, match="17"):
        flip_averaged(lambda kp: kp)(np.zeros((5, 16, 3), np.float32))
