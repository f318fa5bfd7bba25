"""The MPC's dense QP (planning.qp, DAQP) and the MPC's compiled separation rows."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
from scipy import sparse

from hdt_service.planning.mpc import MPCController
from hdt_service.planning.qp import solve_qp
from hdt_service.sim.env import HRCEnv
from hdt_service.sim.state import measure_separations


def _random_qp(rng: np.random.Generator, n: int, m: int):
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    c = rng.normal(size=n)
    A = rng.normal(size=(m, n))
    x0 = rng.normal(size=n) * 0.1  # a feasible point, so the bounds below are consistent
    lo = A @ x0 - rng.uniform(0.0, 0.5, m)
    hi = A @ x0 + rng.uniform(0.0, 0.5, m)
    lo[rng.random(m) < 0.3] = -np.inf
    hi[rng.random(m) < 0.3] = np.inf
    return H, c, A, lo, hi


@pytest.mark.parametrize("seed", range(5))
def test_active_set_solution_matches_a_tightly_converged_osqp(seed) -> None:
    H, c, A, lo, hi = _random_qp(np.random.default_rng(seed), 20, 60)
    res = solve_qp(H, c, A, lo, hi)
    assert res.solved
    ref = osqp.OSQP()
    ref.setup(P=sparse.csc_matrix(np.triu(H)), q=c, A=sparse.csc_matrix(A), l=lo, u=hi, verbose=False,
              eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
    x_ref = ref.solve(raise_error=True).x  # a reference that did not converge fails the test, not the solver
    np.testing.assert_allclose(res.x, x_ref, atol=1e-6)
    Ax = A @ res.x
    assert np.all(Ax >= lo - 1e-9) and np.all(Ax <= hi + 1e-9)


def test_no_constraint_active_gives_the_unconstrained_minimum() -> None:
    H, c = np.diag([2.0, 4.0]), np.array([-2.0, 4.0])
    res = solve_qp(H, c, np.eye(2), np.full(2, -10.0), np.full(2, 10.0))
    np.testing.assert_allclose(res.x, [1.0, -1.0])
    assert res.iterations <= 1  # the unconstrained minimum is feasible: no constraint ever enters


def test_box_bounds_clip_a_separable_problem() -> None:
    res = solve_qp(np.eye(3), np.array([-5.0, 0.2, 5.0]), np.eye(3), np.full(3, -1.0), np.full(3, 1.0))
    np.testing.assert_allclose(res.x, [1.0, -0.2, -1.0])


def test_contradicting_bounds_are_reported_infeasible() -> None:
    A = np.array([[1.0, 0.0], [1.0, 0.0]])
    res = solve_qp(np.eye(2), np.zeros(2), A, np.array([1.0, -np.inf]), np.array([np.inf, 0.0]))
    assert not res.solved and res.x is None
    assert res.status == "primal infeasible"


def test_mpc_separation_rows_are_the_point_jacobians_along_the_normals() -> None:
    env = HRCEnv("pick_place")
    env.reset(seed=3)
    mpc = MPCController(env.cfg)
    state = env.state
    robot = mpc.robot
    robot.forward(state.q)
    segs = robot.segments.copy()
    a, _, _, d_ro = mpc._separation_rows(state, segs)
    assert len(a) > 0
    # rebuild the bench rows (normal +z) from UR3.point_jacobian: the compiled rows must be the same numbers
    low = robot.plane_capsules
    zs = segs[low, :, 2] - robot.capsule_radii[low, None] - mpc.obstacles.plane_z
    expected = [robot.point_jacobian(int(low[k]), segs[low[k], e])[2]
                for k in np.argsort(zs.min(axis=1))[: mpc.cfg.max_pairs] for e in range(2)
                if zs[k, e] <= mpc.cfg.influence_m]
    assert expected
    np.testing.assert_allclose(a[len(a) - len(expected):], np.array(expected), atol=1e-12)
    assert d_ro == pytest.approx(measure_separations(robot, state.q, (), mpc.obstacles).d_ro, abs=1e-12)
