"""The MPC's dense strictly convex QP, solved exactly by DAQP (a dual active-set solver):

    minimise  1/2 x^T H x + c^T x   subject to   lo <= A x <= hi

with ``H`` positive definite (n x n), ``A`` (m x n) and bounds that may be infinite.

Why an active-set solver and why DAQP (D. Arnström, A. Bemporad, D. Axehill, "A dual active-set solver
for embedded quadratic programming using recursive LDL^T updates", IEEE TAC 2022; MIT licence, on PyPI):
the MPC's QP is dense and tiny (24 joint steps and a few slacks, ~130 constraint rows), where OSQP's ADMM
needed 150-400 iterations to 1e-4 (13 of 300 recorded decisions stopped at the iteration cap, 34 more
"solved inaccurate", first-step errors up to 2e-2 rad against the exact optimum), while the active set
changes a few dozen times at most and each iterate is an exact optimum of its working set. On 563 QPs
recorded from MPC episodes (pick-and-place, seeds 1000-1002) DAQP took 149 us per QP against 288 us for a
Goldfarb-Idnani solver compiled with numba and 2.1 ms for ProxSuite's dense solver (eps 1e-9), all on one
core of this machine, the solutions within 2e-11 of each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np

_INF = 1e30  # DAQP's infinity: bounds at or beyond it are absent
_STATUS = {1: "solved", 2: "solved", -1: "primal infeasible", -2: "cycling", -3: "unbounded",
           -4: "maximum iterations reached", -5: "not strictly convex", -6: "overdetermined working set"}


@dataclass(frozen=True)
class QPResult:
    """The solution ``x`` (n,) (None unless solved), the status text, and the solver's iterations."""

    x: np.ndarray | None
    status: str
    iterations: int

    @property
    def solved(self) -> bool:
        return self.status == "solved"


def solve_qp(H: np.ndarray, c: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
             tol: float = 1e-9, max_iter: int = 500) -> QPResult:
    """Minimise ``1/2 x^T H x + c^T x`` subject to ``lo <= A x <= hi`` (see the module docstring).

    Args:
        H: (n, n) symmetric positive definite.
        c: (n,). A: (m, n). lo, hi: (m,), ``-inf`` / ``inf`` where a side is absent.
        tol: feasibility tolerance on ``A x`` (DAQP's primal tolerance).
        max_iter: active-set changes before giving up (status "maximum iterations reached").

    Returns:
        :class:`QPResult`; ``x`` is None when the QP is infeasible or the solver stopped.
    """
    sense = np.zeros(A.shape[0], dtype=np.int32)  # every row a plain two-sided inequality (DAQP writes into it)
    hi = np.where(np.isfinite(hi), hi, _INF)
    lo = np.where(np.isfinite(lo), lo, -_INF)
    x, _, flag, info = daqp.solve(np.ascontiguousarray(H, dtype=np.float64), np.ascontiguousarray(c, dtype=np.float64),
                                  np.ascontiguousarray(A, dtype=np.float64), hi, lo, sense, primal_tol=tol,
                                  iter_limit=max_iter)
    status = _STATUS.get(int(flag), f"daqp exit flag {int(flag)}")
    iterations = int(info.get("iterations", 0))
    if status != "solved":
        return QPResult(None, status, iterations)
    if x is None or not np.all(np.isfinite(x)):
        return QPResult(None, "not finite", iterations)
    return QPResult(np.array(x, dtype=np.float64), status, iterations)
