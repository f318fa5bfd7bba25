"""Quaternions (w, x, y, z) and rotation matrices: one convention, round trips, known rotations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hdt_service.skeleton.rotations import matrix_to_quat, quat_to_matrix, rot_x, rot_y, rot_z, wxyz_to_xyzw

H = np.sqrt(0.5)
# Quaternions with |q| away from 0, any sign of w, including half turns (w = 0).
quats = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(lambda q: np.linalg.norm(q) > 0.1)


def _unit_w_positive(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def test_the_identity_is_w_one() -> None:
    assert np.array_equal(quat_to_matrix((1.0, 0.0, 0.0, 0.0)), np.eye(3))
    assert np.allclose(matrix_to_quat(np.eye(3)), [1, 0, 0, 0])


@pytest.mark.parametrize(("q", "rot"), [((H, H, 0, 0), rot_x), ((H, 0, H, 0), rot_y), ((H, 0, 0, H), rot_z)])
def test_a_quarter_turn_about_an_axis_is_the_axis_rotation(q: tuple[float, ...], rot) -> None:
    assert np.allclose(quat_to_matrix(q), rot(np.pi / 2), atol=1e-15)
    assert np.allclose(matrix_to_quat(rot(np.pi / 2)), q, atol=1e-15)


def test_rotations_are_active_and_right_handed() -> None:
    assert np.allclose(rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0])  # yaw turns x toward +y
    assert np.allclose(rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0])  # z toward +x
    assert np.allclose(rot_x(np.pi / 2) @ [0, 0, 1], [0, -1, 0])  # z toward -y


def test_a_half_turn_comes_back_with_w_zero_and_the_right_axis() -> None:
    q = matrix_to_quat(np.diag([1.0, -1.0, -1.0]))  # the TCP pointing down: pi about x
    assert np.allclose(q, [0, 1, 0, 0])


def test_the_returned_quaternion_has_w_at_least_zero() -> None:
    assert matrix_to_quat(quat_to_matrix((-0.7, 0.1, -0.5, 0.3)))[0] > 0


def test_batches_keep_their_leading_axes() -> None:
    a = np.linspace(-3, 3, 12).reshape(3, 4)
    R = rot_z(a) @ rot_x(a / 2)
    assert R.shape == (3, 4, 3, 3)
    q = matrix_to_quat(R)
    assert q.shape == (3, 4, 4)
    assert np.allclose(quat_to_matrix(q), R, atol=1e-12)
    assert np.allclose(matrix_to_quat(R[1, 2]), q[1, 2])


def test_the_scalar_last_order_moves_w_to_the_end() -> None:
    assert np.array_equal(wxyz_to_xyzw((0.5, 0.1, 0.2, 0.3)), [0.1, 0.2, 0.3, 0.5])


def test_it_agrees_with_mujoco_up_to_the_sign() -> None:
    mujoco = pytest.importorskip("mujoco")
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = quat_to_matrix(rng.normal(size=4))
        ref = np.zeros(4)
        mujoco.mju_mat2Quat(ref, R.ravel())
        assert np.allclose(matrix_to_quat(R), _unit_w_positive(ref), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_quat_to_matrix_is_a_proper_rotation(q: np.ndarray) -> None:
    R = quat_to_matrix(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_quaternion_matrix_quaternion_round_trip(q: np.ndarray) -> None:
    back = matrix_to_quat(quat_to_matrix(q))
    assert back[0] >= 0 and np.isclose(np.linalg.norm(back), 1.0, atol=1e-12)
    # The same quaternion up to the sign (w >= 0 leaves the sign of a half turn, w = 0, open).
    assert np.isclose(abs(back @ q) / np.linalg.norm(q), 1.0, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_q_and_minus_q_are_the_same_rotation(q: np.ndarray) -> None:
    assert np.allclose(quat_to_matrix(q), quat_to_matrix(-q), atol=1e-15)


@settings(max_examples=100, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10))
def test_axis_rotations_compose_by_adding_angles(a: float, b: float) -> None:
    for rot in (rot_x, rot_y, rot_z):
        assert np.allclose(rot(a) @ rot(b), rot(a + b), atol=1e-12)
