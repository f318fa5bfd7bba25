"""IK to joint angles (damped least squares, cyclic coordinate descent) and cubic joint splines."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.planning.ik import JointSpline, solve_ik
from hdt_service.sim.robot import load_ur3

DOWN = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def ur3():
    return load_ur3()


@pytest.mark.parametrize("method", ["dls", "ccd"])
def test_ik_reaches_a_pose_in_the_workspace_within_the_joint_limits(ur3, method) -> None:
    target = np.array([0.30, -0.12, 0.10])
    res = solve_ik(ur3, ur3.home_q, target, DOWN, method=method)
    assert res.converged, res
    assert np.all(res.q >= ur3.q_lower) and np.all(res.q <= ur3.q_upper)
    p, R = ur3.tcp(res.q)
    assert np.linalg.norm(p - target) < 1e-4 and np.abs(R - DOWN).max() < 1e-3


def test_ccd_alone_reaches_a_position(ur3) -> None:
    target = np.array([0.25, 0.10, 0.20])
    res = solve_ik(ur3, ur3.home_q, target, None, method="ccd")
    assert res.position_error_m < 1e-4


def test_an_unreachable_target_is_reported_not_reached(ur3) -> None:
    res = solve_ik(ur3, ur3.home_q, np.array([2.0, 0.0, 0.3]), None, iterations=60)
    assert not res.converged and res.position_error_m > 1.0


def test_unknown_ik_method_is_refused(ur3) -> None:
    with pytest.raises(ValueError, match="dls"):
        solve_ik(ur3, ur3.home_q, np.zeros(3), method="jacobi")


def test_joint_spline_passes_the_waypoints_with_continuous_velocity() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3])
    q = np.cumsum(np.full((4, 6), 0.05), axis=0)
    sp = JointSpline(t, q)
    np.testing.assert_allclose(sp(t), q, atol=1e-12)
    np.testing.assert_allclose(sp(0.0, 1), 0.0, atol=1e-12)  # starts at rest
    left, right = sp(0.1 - 1e-7, 1), sp(0.1 + 1e-7, 1)
    np.testing.assert_allclose(left, right, atol=1e-4)
    np.testing.assert_allclose(sp(5.0), q[-1])  # held after the last waypoint


def test_joint_spline_refuses_bad_waypoints() -> None:
    with pytest.raises(ValueError, match="increase"):
        JointSpline(np.array([0.0, 0.0]), np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"\(K, 6\)"):
        JointSpline(np.array([0.0, 1.0]), np.zeros((2, 5)))
