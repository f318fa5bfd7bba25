import numpy as np
import pytest

from hdt_service.perception.lifter.masking import mask_missing, missing_joints
from hdt_service.skeleton.camera import normalize_screen


def test_a_joint_openpose_missed_is_masked_to_the_training_convention_not_the_image_corner() -> None:
    px = np.full((2, 17, 3), 500.0)
    px[..., 2] = 0.9
    px[1, 5] = (0.0, 0.0, 0.0)  # OpenPose / COCO: not detected
    norm = normalize_screen(px, 1000, 1000)
    assert norm[1, 5, 0] == pytest.approx(-1.0)  # the corner, before masking
    out = mask_missing(norm)
    assert np.all(out[1, 5] == 0.0)
    np.testing.assert_array_equal(out[0], norm[0].astype(np.float32))


def test_non_finite_and_low_confidence_joints_count_as_missing() -> None:
    f = np.ones((3, 17, 3))
    f[0, 1, 0] = np.nan
    f[1, 2, 2] = 0.01
    f[2, 3, 2] = np.inf
    m = missing_joints(f)
    assert m.sum() == 3 and m[0, 1] and m[1, 2] and m[2, 3]
    assert np.isfinite(mask_missing(f)).all()


def test_a_mask_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="does not match"):
        mask_missing(np.zeros((4, 17, 3)), np.zeros((4, 16), bool))
