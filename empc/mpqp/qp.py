"""The mpQP's QP at one parameter value, solved online with clarabel (the independent reference)."""

from __future__ import annotations

import clarabel
import daqp
import numpy as np
from scipy import sparse

from empc import tolerances as tol
from empc.mpqp.polytope import nonnegative_least_squares

_SOLVED = {"Solved"}
_INFEASIBLE = {"PrimalInfeasible", "AlmostPrimalInfeasible"}


def _settings(tight):
    s = clarabel.DefaultSettings()
    s.verbose = False
    if tight:
        s.tol_gap_abs = s.tol_gap_rel = 1e-10
        s.tol_feas = 1e-10
    s.max_iter = 500
    return s


def solve_qp_dense(H, q, A, b):
    """min 1/2 z'Hz + q'z  s.t.  A z <= b, with clarabel (DAQP where clarabel stalls).

    Returns (z, status): status "optimal" or "infeasible" (z None), or the solver's status string if
    it stopped otherwise. An interior-point solution of an ill-conditioned MPC QP is accurate in the
    cost, not always in z (an error ~ sqrt(gap / lambda_min(H))), so it is polished on the active set
    the solver reports (slack below dual, as in OSQP's polishing): the equality-constrained KKT system
    is solved directly and kept when it is primal and dual feasible.
    """
    n = H.shape[0]
    if A.shape[0] == 0:
        return np.linalg.solve(H, -q), "optimal"
    P = sparse.triu(sparse.csc_matrix(H), format="csc")
    for tight in (True, False):     # tight tolerances first; clarabel's defaults if it stalls there
        solver = clarabel.DefaultSolver(P, np.asarray(q, float), sparse.csc_matrix(A), np.asarray(b, float),
                                        [clarabel.NonnegativeConeT(A.shape[0])], _settings(tight))
        sol = solver.solve()
        status = str(sol.status)
        if status in _SOLVED or status in _INFEASIBLE or status.startswith("Almost"):
            break
    if status in _INFEASIBLE:
        return None, "infeasible"
    if status in _SOLVED or status.startswith("Almost"):
        z, certified = _polish(H, q, A, b, np.asarray(sol.x, float).reshape(n), np.asarray(sol.z, float))
        if certified:
            return z, "optimal"
    # Clarabel stalls on some problems with huge offsets (e.g. bounds of 1e7 standing for none), and on
    # very ill-conditioned ones (cond(H) ~1e8) stops within its gap tolerance but far from the optimum
    # in z; DAQP, a dual active-set method, then gives the solution, certified the same way.
    zd, _, flag, info = daqp.solve(np.array(H, float), np.array(q, float), np.array(A, float),
                                   np.array(b, float), np.full(len(b), -1e30), np.zeros(len(b), np.int32))
    if flag >= 1:
        zd, certified = _polish(H, q, A, b, np.asarray(zd, float), np.asarray(info["lam"], float))
        if certified:
            return zd, "optimal"
    if status in _SOLVED or status.startswith("Almost"):
        # Uncertified (badly scaled data, costs ~1e7): the better of the two answers there are.
        feasible = np.max(A @ zd - b) <= 1e-10 * (1.0 + np.abs(b).max()) if flag >= 1 else False
        if feasible and _cost(H, q, zd) < _cost(H, q, z):
            return zd, "optimal"
        return z, "optimal"
    if flag == -1:
        return None, "infeasible"
    return None, status


def _cost(H, q, z):
    return 0.5 * z @ H @ z + q @ z


def _polish(H, q, A, b, z, y):
    """(the KKT solution on a guessed active set, True) if it certifies optimality, else (z, False).

    Guesses: slack below multiplier, then the k smallest slacks for k = 0..n_z (an interior-point
    solution of an ill-conditioned QP may leave active rows with slacks ~1e-3). On a guess the equality-
    constrained minimiser is unique (H > 0) even when the rows are dependent; its multipliers come from
    an NNLS (so LICQ failure does not matter), and it is kept when it is stationary with them and
    primal feasible.
    """
    slack = b - A @ z
    scale = 1.0 + np.abs(b).max()
    n = H.shape[0]
    order = np.argsort(slack)
    guesses = [np.flatnonzero(y > slack)] + [order[:k] for k in range(min(n, len(b)) + 1)]
    for guess in guesses:
        Aa = A[guess]
        k = len(Aa)
        kkt = np.block([[H, Aa.T], [Aa, np.zeros((k, k))]])
        zp = np.linalg.lstsq(kkt, np.concatenate([-q, b[guess]]), rcond=None)[0][:n]
        gradient = H @ zp + q
        lam = nonnegative_least_squares(Aa.T, -gradient) if k else np.zeros(0)
        if lam is None:
            continue
        residual = np.linalg.norm(Aa.T @ lam + gradient)
        # stationarity to rounding level: with cond(H) ~1e8 a wrong active set can leave a residual of
        # only ~1e-9 relative, so the test is tight
        if (residual <= 1e-12 * (1.0 + np.linalg.norm(q) + np.linalg.norm(H @ zp))
                and np.all(A @ zp - b <= 1e-10 * (scale + np.abs(A).max() * np.abs(zp).max()))):
            return zp, True
    return z, False


def least_distance_active_set(M, rhs):
    """Optimal active set of min 1/2 ||v||^2 s.t. M v <= rhs (the enumerator's scaled form).

    Solved with DAQP, a dual active-set method whose working set stays linearly independent, so the
    rows with a nonzero multiplier are an independent optimal active set. Returns (v, active) or None
    when infeasible; if DAQP stops otherwise, clarabel's solution and an NNLS for the multipliers
    (whose support is independent, Lawson and Hanson) take its place.
    """
    n = M.shape[1]
    m = len(rhs)
    v, _, flag, info = daqp.solve(np.eye(n), np.zeros(n), np.ascontiguousarray(M, float),
                                  np.asarray(rhs, float), np.full(m, -1e30), np.zeros(m, np.int32),
                                  primal_tol=tol.LP)
    if flag == -1:
        return None
    if flag >= 1:
        lam = np.asarray(info["lam"])
        return np.asarray(v), tuple(np.flatnonzero(lam > tol.MULTIPLIER).tolist())
    v, status = solve_qp_dense(np.eye(n), np.zeros(n), M, rhs)
    if status != "optimal":
        return None
    close = np.flatnonzero(rhs - M @ v <= tol.ACTIVE)
    if not len(close):
        return v, ()
    lam = nonnegative_least_squares(M[close].T, -v)
    return None if lam is None else (v, tuple(close[lam > tol.MULTIPLIER].tolist()))


def solve_qp(problem, theta):
    """The QP of ``problem`` at ``theta``: (z, status) as :func:`solve_qp_dense`."""
    theta = np.asarray(theta, float).reshape(-1)
    return solve_qp_dense(problem.H, problem.f + problem.F @ theta, problem.A, problem.b + problem.B @ theta)
