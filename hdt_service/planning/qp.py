"""A small dense strictly convex QP solver: Goldfarb and Idnani's dual active-set method, compiled (numba).

    minimise  1/2 x^T H x + c^T x   subject to   lo <= A x <= hi

with ``H`` positive definite (n x n), ``A`` (m x n) and bounds that may be infinite. The method
(D. Goldfarb, A. Idnani, "A numerically stable dual method for solving strictly convex quadratic
programs", Math. Programming 27, 1983; the algorithm of quadprog and eiquadprog) starts at the
unconstrained minimum and adds the most violated constraint one at a time, dropping those whose
multiplier would turn negative; every iterate is the exact optimum of the constraints in its active
set, so on return the solution is the QP's optimum to rounding (no tolerance on optimality, only
``tol`` on feasibility). It keeps ``J = L^-T Q`` and the triangular ``R`` of the active normals
up to date with Givens rotations: O(n^2) per change of the active set.

Why not OSQP for the MPC: its QP is dense and tiny (24 joint steps and a few slacks, ~100
constraint rows), where ADMM needed 150-400 iterations to 1e-4 (13 of 300 recorded decisions
stopped at the iteration cap, 34 more "solved inaccurate", first-step errors up to 2e-2 rad
against the exact optimum); the active set changes a few dozen times at most.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

SOLVED, INFEASIBLE, MAX_ITER, NOT_CONVEX = 0, 1, 2, 3
STATUS = {SOLVED: "solved", INFEASIBLE: "primal infeasible", MAX_ITER: "maximum iterations reached",
          NOT_CONVEX: "not strictly convex"}


@dataclass(frozen=True)
class QPResult:
    """The solution ``x`` (n,) (None unless solved), the status text, and the active-set changes used."""

    x: np.ndarray | None
    status: str
    iterations: int

    @property
    def solved(self) -> bool:
        return self.status == STATUS[SOLVED]


def solve_qp(H: np.ndarray, c: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
             tol: float = 1e-9, max_iter: int = 500) -> QPResult:
    """Minimise ``1/2 x^T H x + c^T x`` subject to ``lo <= A x <= hi`` (see the module docstring).

    Args:
        H: (n, n) symmetric positive definite (only its lower triangle is read, by the Cholesky factor).
        c: (n,) linear cost.
        A: (m, n) constraint rows; ``lo``, ``hi`` (m,) bounds, ``-inf`` / ``inf`` where a side is free.
        tol: a constraint side counts as met when violated by at most this (in the row's own units).
        max_iter: the most changes of the active set before giving up (status "maximum iterations reached").
    """
    x = np.empty(len(c))
    status, iterations = _goldfarb_idnani(np.ascontiguousarray(H, dtype=np.float64),
                                          np.ascontiguousarray(c, dtype=np.float64),
                                          np.ascontiguousarray(A, dtype=np.float64),
                                          np.ascontiguousarray(lo, dtype=np.float64),
                                          np.ascontiguousarray(hi, dtype=np.float64), tol, max_iter, x)
    return QPResult(x if status == SOLVED else None, STATUS[status], int(iterations))


@njit(cache=True)
def _goldfarb_idnani(H, c, A, lo, hi, tol, max_iter, x):  # pragma: no cover - compiled
    """The dual active-set iteration; writes the optimum into ``x``, returns ``(status, iterations)``.

    A constraint side ``k`` is row ``k`` of ``A`` from below (``k < m``: ``a_k x - lo_k >= 0``) or
    row ``k - m`` from above (``hi - a x >= 0``, normal ``-a``). ``A`` is read through its nonzeros
    (the MPC's rows are mostly zeros), and ``J`` is kept transposed (``Jt``) so that the rotations
    and products run along rows.
    """
    n, m = H.shape[0], A.shape[0]
    for i in range(n):  # positive pivots, or not strictly convex (the Cholesky would fail)
        if not H[i, i] > 0.0:
            return NOT_CONVEX, 0
    # the rows' nonzeros (CSR), which the violation scan and the products with a normal read
    ptr = np.zeros(m + 1, dtype=np.int64)
    for k in range(m):
        cnt = 0
        for j in range(n):
            if A[k, j] != 0.0:
                cnt += 1
        ptr[k + 1] = ptr[k] + cnt
    col = np.empty(ptr[m], dtype=np.int64)
    val = np.empty(ptr[m])
    for k in range(m):
        e = ptr[k]
        for j in range(n):
            if A[k, j] != 0.0:
                col[e], val[e] = j, A[k, j]
                e += 1
    Jt = np.linalg.inv(np.linalg.cholesky(H))  # J = L^-T (J J^T = H^-1), stored as its transpose L^-1
    w = Jt @ c
    for i in range(n):  # the unconstrained minimum -J J^T c
        s = 0.0
        for j in range(n):
            s += Jt[j, i] * w[j]
        x[i] = -s
    R = np.zeros((n, n))
    u = np.zeros(n)  # multipliers of the active sides
    active = np.full(n, -1)
    is_active = np.zeros(2 * m, dtype=np.bool_)
    d = np.empty(n)
    z = np.empty(n)
    r = np.empty(n)
    q = 0
    it = 0
    while True:
        # the most violated side
        worst, ip = -tol, -1
        for k in range(m):
            s = 0.0
            for e in range(ptr[k], ptr[k + 1]):
                s += val[e] * x[col[e]]
            if not is_active[k] and s - lo[k] < worst:
                worst, ip = s - lo[k], k
            if not is_active[m + k] and hi[k] - s < worst:
                worst, ip = hi[k] - s, m + k
        if ip < 0:
            return SOLVED, it
        row = ip if ip < m else ip - m
        sign = 1.0 if ip < m else -1.0
        viol = worst
        u_new = 0.0
        while True:  # step towards meeting side ip, dropping sides whose multiplier reaches 0
            it += 1
            if it > max_iter:
                return MAX_ITER, it
            for i in range(n):  # d = J^T normal
                s = 0.0
                for e in range(ptr[row], ptr[row + 1]):
                    s += Jt[i, col[e]] * val[e]
                d[i] = sign * s
            z[:] = 0.0  # z = J[:, q:] d[q:], the primal step direction
            zn = 0.0  # z . normal = |d[q:]|^2
            for j in range(q, n):
                dj = d[j]
                zn += dj * dj
                for i in range(n):
                    z[i] += Jt[j, i] * dj
            for i in range(q - 1, -1, -1):  # R[:q, :q] r = d[:q], the dual step direction
                s = d[i]
                for j in range(i + 1, q):
                    s -= R[i, j] * r[j]
                r[i] = s / R[i, i]
            t1, drop = np.inf, -1  # the dual step that zeroes an active multiplier
            for j in range(q):
                if r[j] > 0.0 and u[j] / r[j] < t1:
                    t1, drop = u[j] / r[j], j
            t2 = -viol / zn if zn > 1e-14 else np.inf  # the primal step that meets side ip
            t = min(t1, t2)
            if t == np.inf:
                return INFEASIBLE, it
            if t2 < np.inf:
                for i in range(n):
                    x[i] += t * z[i]
            for j in range(q):
                u[j] -= t * r[j]
            u_new += t
            if t2 <= t1:  # side ip is met: add it (Givens rotations zero d[q+1:])
                for j in range(n - 1, q, -1):
                    h = np.hypot(d[j - 1], d[j])
                    if h == 0.0:
                        continue
                    cc, ss = d[j - 1] / h, d[j] / h
                    d[j - 1], d[j] = h, 0.0
                    for k in range(n):
                        a, b = Jt[j - 1, k], Jt[j, k]
                        Jt[j - 1, k], Jt[j, k] = cc * a + ss * b, ss * a - cc * b
                for i in range(q + 1):
                    R[i, q] = d[i]
                if abs(d[q]) < 1e-12:  # dependent on the active normals: cannot happen with zn > 0
                    return INFEASIBLE, it
                active[q], u[q] = ip, u_new
                is_active[ip] = True
                q += 1
                break
            # drop the side whose multiplier reached 0; R turns Hessenberg, rotated back to triangular
            is_active[active[drop]] = False
            for i in range(drop, q - 1):
                active[i], u[i] = active[i + 1], u[i + 1]
                for k in range(n):
                    R[k, i] = R[k, i + 1]
            active[q - 1], u[q - 1] = -1, 0.0
            for k in range(n):
                R[k, q - 1] = 0.0
            q -= 1
            for j in range(drop, q):
                h = np.hypot(R[j, j], R[j + 1, j])
                if h == 0.0:
                    continue
                cc, ss = R[j, j] / h, R[j + 1, j] / h
                R[j, j], R[j + 1, j] = h, 0.0
                for k in range(j + 1, q):
                    a, b = R[j, k], R[j + 1, k]
                    R[j, k], R[j + 1, k] = cc * a + ss * b, ss * a - cc * b
                for k in range(n):
                    a, b = Jt[j, k], Jt[j + 1, k]
                    Jt[j, k], Jt[j + 1, k] = cc * a + ss * b, ss * a - cc * b
            s = 0.0
            for e in range(ptr[row], ptr[row + 1]):
                s += val[e] * x[col[e]]
            viol = sign * s - (lo[row] if ip < m else -hi[row])
