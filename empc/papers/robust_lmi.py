"""Robust LMI MPC for Lipschitz plants (seed 001; derivations in docs/robust.md).

Plant x+ = Ap x + Bp u + f(x), y = Cp x, with ||f(x)|| <= Lp ||x||, input bound ||u|| <= u_max and cost
sum x'Qx + u'Ru. At every sample one SDP (cvxpy, clarabel) gives a controller and gamma, a bound on the
cost to go; the recovered controller is then checked numerically (:class:`Certificate`).

Three controllers, one closed-loop representation: u = Cc xc + Dc w, xc+ = Ac xc + Bc w, with the
measurement w = Cm xp (state feedback: Cm = I, no controller state; MPDC: Cm = -Cp, w = e = r - y, r = 0).

- ``state_feedback``: Kothare, Balakrishnan and Morari (1996) with the Lipschitz term by the S-procedure.
- ``mpdc``: Theorem 2 with LMI 26 corrected, the ellipsoid condition (25) in a sound form.
- ``mpdc_printed``: Theorem 2 read as printed for (25): V a free variable, the controller state carried.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.linalg
import scipy.optimize

from empc.spec import REQUIRED, Reader, Table, plant_matrices, read_toml

CONTROLLERS = ("mpdc", "mpdc_printed", "state_feedback")

#: Strictness of the LMIs written "> 0": Qt >= STRICT I (state feedback).
STRICT = 1e-6

#: (23) made strict in the form X - Y^-1 >= COUPLING I ([[Y, I], [I, X - COUPLING I]] >= 0, scaled problem):
#: at the optimum X - Y^-1 tends to singular, and U, V of eq. 32 with it; this bounds their conditioning.
COUPLING = 1e-3

#: Solver tolerances handed to clarabel (relative gap and feasibility).
SOLVER_TOLERANCE = 1e-8

#: Search interval of log(tau / ||P||), the S-procedure multiplier of the robust certificate.
LOG_TAU_RANGE = (-20.0, 20.0)

#: u_max / ||xi|| is capped at this in the scaled LMI problems (a tighter input bound, still sound), which
#: keeps their data well scaled near the origin, where the input bound is far from active.
INPUT_SCALE_CAP = 1e2

#: Certified lower bounds are reduced by this relative amount, which covers the solver's tolerance.
CERTIFIED_SLACK = 1e-6

#: The enclosures of the reachable states stop growing the lower bound's horizon beyond this width.
ENCLOSURE_CAP = 1e3

#: log10 of the S-procedure multiplier of ``mpdc`` with lipschitz_term = "s-procedure": a grid at k = 0
#: (scaled problem), then a bounded search within one grid step of the best point; held afterwards.
LOG10_TAU_GRID = np.arange(-3.0, 7.0)
TAU_SEARCH_ITERATIONS = 12

#: Grid points per axis for the Lipschitz constant of f on a box.
LIPSCHITZ_GRID = 21


# --------------------------------------------------------------------------------------------------
# Nonlinearities: a small built-in set, each f(0) = 0, scaled by c.

def _paper(x):
    """Seed 001, eq. 71: [0, x1, x2] / (2 + x3^2)."""
    return np.array([0.0, x[0], x[1]]) / (2.0 + x[2] ** 2)


def _paper_jacobian(x):
    d = 2.0 + x[2] ** 2
    return np.array([[0.0, 0.0, 0.0],
                     [1.0 / d, 0.0, -2.0 * x[2] * x[0] / d ** 2],
                     [0.0, 1.0 / d, -2.0 * x[2] * x[1] / d ** 2]])


def _interval_product(lo, hi, g_lo, g_hi):
    products = np.stack([lo * g_lo, lo * g_hi, hi * g_lo, hi * g_hi])
    return products.min(axis=0), products.max(axis=0)


def _paper_interval(lo, hi):
    """An enclosure of _paper over the box [lo, hi]: [x1, x2] times 1 / (2 + x3^2) in [g_lo, g_hi]."""
    square_lo = 0.0 if lo[2] <= 0.0 <= hi[2] else min(lo[2] ** 2, hi[2] ** 2)
    g_lo, g_hi = 1.0 / (2.0 + max(lo[2] ** 2, hi[2] ** 2)), 1.0 / (2.0 + square_lo)
    f_lo, f_hi = _interval_product(lo[:2], hi[:2], g_lo, g_hi)
    return np.concatenate([[0.0], f_lo]), np.concatenate([[0.0], f_hi])


@dataclass(frozen=True)
class _Kind:
    f: object
    jacobian: object
    interval: object            # (lo, hi) -> an enclosure (lo, hi) of f over the box
    states: int | None          # the number of states it needs, None for any


NONLINEARITIES = {
    "none": _Kind(np.zeros_like, lambda x: np.zeros((x.size, x.size)),
                  lambda lo, hi: (np.zeros_like(lo), np.zeros_like(hi)), None),
    "paper": _Kind(_paper, _paper_jacobian, _paper_interval, 3),
    "tanh": _Kind(np.tanh, lambda x: np.diag(1.0 - np.tanh(x) ** 2),
                  lambda lo, hi: (np.tanh(lo), np.tanh(hi)), None),
}


@dataclass(frozen=True)
class Nonlinearity:
    """c * f(x) for one of :data:`NONLINEARITIES`."""

    kind: str
    scale: float

    def __call__(self, x):
        return self.scale * NONLINEARITIES[self.kind].f(np.asarray(x, dtype=float))

    def jacobian(self, x):
        return self.scale * NONLINEARITIES[self.kind].jacobian(np.asarray(x, dtype=float))

    def interval(self, lo, hi):
        f_lo, f_hi = NONLINEARITIES[self.kind].interval(lo, hi)
        return self.scale * f_lo, self.scale * f_hi

    @property
    def is_zero(self) -> bool:
        return self.kind == "none" or self.scale == 0.0


@dataclass(frozen=True)
class Problem:
    """The design data: plant matrices, the Lipschitz constant assumed, weights and input bound."""

    Ap: np.ndarray
    Bp: np.ndarray
    Cp: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    u_max: float
    Lp: float
    lipschitz_term: str = "theorem1"    # mpdc's decrease: "theorem1" (eq. 13, LMI 26) | "s-procedure"

    @property
    def n(self) -> int:
        return self.Ap.shape[0]

    @property
    def m(self) -> int:
        return self.Bp.shape[1]

    @property
    def q(self) -> int:
        return self.Cp.shape[0]


def _sqrt_psd(M):
    """Symmetric square root of a positive semidefinite matrix."""
    w, V = np.linalg.eigh(M)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def _sym(M):
    return 0.5 * (M + M.T)


# --------------------------------------------------------------------------------------------------
# Certificates: what the theorems promise, checked with the recovered controller.

@dataclass(frozen=True)
class Certificate:
    """Relative margins (>= 0 means the promise holds) of one sample's design.

    lyapunov: the decrease inequality the design LMI encodes (MPDC: Theorem 1, eq. 13; state feedback: the
    S-procedure at the LMI's multiplier); robust: the decrease for every f with ||f(x)|| <= Lp ||x||
    (S-procedure, best multiplier); input: ||u|| <= u_max on the ellipsoid; ellipsoid: the current
    closed-loop state lies in {xi : xi' P xi <= gamma}.
    """

    lyapunov: float
    robust: float
    input: float
    ellipsoid: float

    @property
    def promised(self) -> float:
        """The smallest margin of what the design LMI promises (lyapunov, input, ellipsoid)."""
        return min(self.lyapunov, self.input, self.ellipsoid)


def _decrease_matrix(Acl, Pn, Phin, Lp, tau, n):
    """S-procedure matrix of (Acl xi + Ef p)'Pn(.) - xi'Pn xi + xi'Phin xi <= 0 for |p| <= Lp |xp|,
    xp = the first n components of xi, p entering them (Ef = [I; 0]); tau = inf drops p (f = 0)."""
    N = Acl.T @ Pn @ Acl - Pn + Phin
    if math.isinf(tau):
        return N
    nxi = Acl.shape[0]
    E = np.eye(nxi)[:n]
    cross = Acl.T @ Pn @ E.T
    return np.block([[N + tau * Lp ** 2 * E.T @ E, cross], [cross.T, E @ Pn @ E.T - tau * np.eye(n)]])


def _relative_lmax(M, scale):
    return float(np.linalg.eigvalsh(_sym(M))[-1]) / scale


def robust_margin(Acl, Pn, Phin, Lp, n) -> float:
    """-lambda_max of the S-procedure matrix at the best multiplier tau >= 0 (relative), or the nominal
    decrease margin when Lp = 0. Non-negative: V decreases for every f with ||f(xp)|| <= Lp ||xp||."""
    scale = np.linalg.norm(Pn, 2) + np.linalg.norm(Phin, 2)
    if Lp == 0.0:
        return -_relative_lmax(_decrease_matrix(Acl, Pn, Phin, Lp, math.inf, n), scale)
    # lambda_max is convex in tau, hence unimodal in log tau.
    unit = np.linalg.norm(Pn, 2)
    result = scipy.optimize.minimize_scalar(
        lambda t: _relative_lmax(_decrease_matrix(Acl, Pn, Phin, Lp, unit * math.exp(t), n), scale),
        bounds=LOG_TAU_RANGE, method="bounded", options={"xatol": 1e-6})
    return -float(result.fun)


# --------------------------------------------------------------------------------------------------
# One sample's design.

@dataclass
class Design:
    """A controller (Ac, Bc, Cc, Dc) on w = Cm xp, with the Lyapunov matrix of its closed loop.

    Pn is P / gamma (the ellipsoid xi' Pn xi <= 1); Phi the stage cost on xi.
    """

    gamma: float
    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    Cm: np.ndarray
    Pn: np.ndarray

    def closed_loop(self, problem):
        """(A of eq. 4 in the form [[Ap + Bp Dc Cm, Bp Cc], [Bc Cm, Ac]], the input gain on xi)."""
        Ap, Bp = problem.Ap, problem.Bp
        A = np.block([[Ap + Bp @ self.Dc @ self.Cm, Bp @ self.Cc], [self.Bc @ self.Cm, self.Ac]])
        return A, np.hstack([self.Dc @ self.Cm, self.Cc])

    def stage_cost(self, problem, Ku):
        """Phi of eq. 11: diag(Q, 0) + Ku' R Ku."""
        nc = self.Ac.shape[0]
        Qxi = scipy.linalg.block_diag(problem.Q, np.zeros((nc, nc)))
        return Qxi + Ku.T @ problem.R @ Ku

    def input(self, xp, xc):
        return self.Cc @ xc + self.Dc @ (self.Cm @ xp)

    def next_state(self, xp, xc):
        return self.Ac @ xc + self.Bc @ (self.Cm @ xp)

    def certificate(self, problem, xi, tau) -> Certificate:
        """Margins at the closed-loop state xi; tau is the multiplier the design's decrease LMI used
        (None: Theorem 1's inequality (13), i.e. (A + Lp I)' P (A + Lp I) - P + Phi <= 0)."""
        A, Ku = self.closed_loop(problem)
        Phin = self.stage_cost(problem, Ku) / self.gamma
        n, Lp = problem.n, problem.Lp
        scale = np.linalg.norm(self.Pn, 2) + np.linalg.norm(Phin, 2)
        if tau is None:
            Ashift = A + Lp * np.eye(A.shape[0])
            lyapunov = -_relative_lmax(Ashift.T @ self.Pn @ Ashift - self.Pn + Phin, scale)
        else:
            lyapunov = -_relative_lmax(_decrease_matrix(A, self.Pn, Phin, Lp, tau, n), scale)
        umax2 = problem.u_max ** 2
        input_margin = (umax2 - np.linalg.eigvalsh(_sym(Ku @ np.linalg.solve(self.Pn, Ku.T)))[-1]) / umax2
        return Certificate(lyapunov=lyapunov, robust=robust_margin(A, self.Pn, Phin, Lp, n),
                           input=float(input_margin), ellipsoid=float(1.0 - xi @ self.Pn @ xi))


def _state_scale(xi):
    """||xi||, or 1 at the origin. Scaling the state and u_max by 1/s scales gamma by s^-2 and P / gamma by
    s^2 and leaves the controller as it is, so each LMI problem is solved for xi / ||xi|| and
    u_max / ||xi||, which keeps its data well scaled as the state converges."""
    s = float(np.linalg.norm(xi))
    return s if s > 0 else 1.0


def _scaled_input_bound(problem, s):
    """(u_max / s)^2, capped at INPUT_SCALE_CAP^2."""
    return min(problem.u_max / s, INPUT_SCALE_CAP) ** 2


def _ms_since(start):
    return 1000.0 * (time.perf_counter() - start)


class _SDP:
    """A cvxpy problem built once with the state as a Parameter, solved each sample with clarabel."""

    def __init__(self, objective, constraints, variables):
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        self.variables = variables

    def solve(self):
        """(status, message, values or None, wall-clock ms)."""
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():     # "optimal_inaccurate": the certificates judge the answer
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=cp.CLARABEL, tol_gap_rel=SOLVER_TOLERANCE, tol_feas=SOLVER_TOLERANCE,
                                   tol_gap_abs=SOLVER_TOLERANCE)
        except cp.error.SolverError as exc:
            return "infeasible", f"the LMI problem could not be solved: {exc}", None, _ms_since(start)
        status = self.problem.status
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            values = {k: np.atleast_1d(v.value) for k, v in self.variables.items()}
            return "ok", status, values, _ms_since(start)
        message = f"the LMI problem is infeasible at this state (solver status: {status})"
        return "infeasible", message, None, _ms_since(start)


def _psd(M):
    """M >= 0 for a block matrix built symmetric (cvxpy needs the symmetry explicit)."""
    return _sym(M) >> 0


class StateFeedback:
    """KBM 1996 with the Lipschitz term: u = F x, F = Yf Qt^-1, P = gamma Qt^-1.

    Decrease for all ||p|| <= Lp ||x|| (S-procedure, multiplier tau = 1/lambda, derivation in
    docs/robust.md); the ellipsoid [1 x'; x Qt] >= 0; the input [u_max^2 I, Yf; Yf', Qt] >= 0.
    """

    name = "state_feedback"

    def __init__(self, problem: Problem):
        self.problem = p = problem
        n, m = p.n, p.m
        Qt, Yf, gamma = cp.Variable((n, n), symmetric=True), cp.Variable((m, n)), cp.Variable()
        self.x, self.u_max2 = cp.Parameter((n, 1)), cp.Parameter(nonneg=True)
        I, Qh, Rh = np.eye(n), _sqrt_psd(p.Q), _sqrt_psd(p.R)
        Z = np.zeros
        AQ = p.Ap @ Qt + p.Bp @ Yf
        variables = {"Qt": Qt, "Yf": Yf, "gamma": gamma}
        if p.Lp > 0:
            lam = cp.Variable()
            variables["lam"] = lam
            decrease = cp.bmat([
                [Qt - lam * I, AQ, Z((n, n)), Z((n, n)), Z((n, m))],
                [AQ.T, Qt, p.Lp * Qt, Qt @ Qh, Yf.T @ Rh],
                [Z((n, n)), p.Lp * Qt, lam * I, Z((n, n)), Z((n, m))],
                [Z((n, n)), Qh @ Qt, Z((n, n)), gamma * I, Z((n, m))],
                [Z((m, n)), Rh @ Yf, Z((m, n)), Z((m, n)), gamma * np.eye(m)]])
        else:
            decrease = cp.bmat([
                [Qt, AQ, Z((n, n)), Z((n, m))],
                [AQ.T, Qt, Qt @ Qh, Yf.T @ Rh],
                [Z((n, n)), Qh @ Qt, gamma * I, Z((n, m))],
                [Z((m, n)), Rh @ Yf, Z((m, n)), gamma * np.eye(m)]])
        constraints = [
            _psd(cp.bmat([[np.ones((1, 1)), self.x.T], [self.x, Qt]])),
            _psd(decrease),
            _psd(cp.bmat([[self.u_max2 * np.eye(m), Yf], [Yf.T, Qt]])),
            Qt >> STRICT * I,
        ]
        self.sdp = _SDP(gamma, constraints, variables)

    def design(self, xp, xc, first):
        """(status, message, Design or None, multiplier tau of the decrease LMI, ms)."""
        s = _state_scale(xp)
        self.x.value, self.u_max2.value = (xp / s).reshape(-1, 1), _scaled_input_bound(self.problem, s)
        status, message, v, ms = self.sdp.solve()
        if v is None:
            return status, message, None, None, ms
        p = self.problem
        F = np.linalg.solve(v["Qt"], v["Yf"].T).T
        d = Design(gamma=s ** 2 * float(v["gamma"][0]), Ac=np.zeros((0, 0)), Bc=np.zeros((0, p.n)),
                   Cc=np.zeros((p.m, 0)), Dc=F, Cm=np.eye(p.n), Pn=_sym(np.linalg.inv(v["Qt"])) / s ** 2)
        tau = 1.0 / (s ** 2 * float(v["lam"][0])) if p.Lp > 0 else math.inf
        return status, message, d, tau, ms

    def reset(self, design, xp, xc):
        return xc


class MPDC:
    """Theorem 2 of seed 001: the dynamic controller from X, Y, K, L, M, N (LMIs 23, 24, 26, 25).

    LMI 26 as derived in eqs. 42-52 (blocks corrected, docs/robust.md): with
    A_ = [[Ap Y + Bp M, Ap - Bp N Cp], [K, X Ap - L Cp]] (eq. 51) and S = [[Y, I], [I, X]],
    [[(1 - Lp^2) S - Lp (A_ + A_'), A_', Z'], [A_, S, 0], [Z, 0, gamma I]] >= 0,
    Z = [[Q^1/2 Y, Q^1/2], [R^1/2 M, -R^1/2 N Cp]] (eq. 68).

    printed=False (``mpdc``): (25) is the exact condition xi' P xi <= gamma on the true P: at k = 0, with
    xc(0) = 0, it is xp' X xp <= 1; afterwards the controller state is set to the minimiser of xi' P xi
    over xc, for which xi' P xi = gamma xp' Y^-1 xp, i.e. [[1, xp'], [xp, Y]] >= 0.
    printed=True (``mpdc_printed``): (25) with V a free symmetric variable and the carried xc.

    lipschitz_term = "s-procedure" (``mpdc`` only, Lp > 0) replaces LMI 26 by the decrease for every f with
    ||f(xp)|| <= Lp ||xp||, with the S-procedure multiplier tau fixed at k = 0 (docs/robust.md, 2.7):
    [[S, A_, [I; X], 0, 0], [A_', S, 0, Lp W', Z'], [[I, X], 0, tau I, 0, 0], [0, Lp W, 0, I / tau, 0],
    [0, Z, 0, 0, gamma I]] >= 0, W = [Y, I].
    """

    def __init__(self, problem: Problem, printed: bool):
        self.problem = p = problem
        self.printed = printed
        self.name = "mpdc_printed" if printed else "mpdc"
        n, m, q, Lp = p.n, p.m, p.q, p.Lp
        X, Y = cp.Variable((n, n), symmetric=True), cp.Variable((n, n), symmetric=True)
        K, L, M, N = cp.Variable((n, n)), cp.Variable((n, q)), cp.Variable((m, n)), cp.Variable((m, q))
        gamma = cp.Variable()
        self.u_max2 = cp.Parameter(nonneg=True)
        I, Z = np.eye(n), np.zeros
        Qh, Rh = _sqrt_psd(p.Q), _sqrt_psd(p.R)
        Ap, Bp, Cp = p.Ap, p.Bp, p.Cp
        A_ = cp.bmat([[Ap @ Y + Bp @ M, Ap - Bp @ N @ Cp], [K, X @ Ap - L @ Cp]])     # eq. 51
        S = cp.bmat([[Y, I], [I, X]])
        Zc = cp.bmat([[Qh @ Y, Qh], [Rh @ M, -Rh @ N @ Cp]])
        self.robust = p.lipschitz_term == "s-procedure" and Lp > 0 and not printed
        if self.robust:
            self.tau, self.tau_inv, self.tau_scaled = cp.Parameter(pos=True), cp.Parameter(pos=True), None
            W, IX = cp.bmat([[Y, I]]), cp.bmat([[I], [X]])
            decrease = cp.bmat([
                [S, A_, IX, Z((2 * n, n)), Z((2 * n, n + m))],
                [A_.T, S, Z((2 * n, n)), Lp * W.T, Zc.T],
                [IX.T, Z((n, 2 * n)), self.tau * I, Z((n, n)), Z((n, n + m))],
                [Z((n, 2 * n)), Lp * W, Z((n, n)), self.tau_inv * I, Z((n, n + m))],
                [Z((n + m, 2 * n)), Zc, Z((n + m, n)), Z((n + m, n)), gamma * np.eye(n + m)]])
        else:
            decrease = cp.bmat([[(1 - Lp ** 2) * S - Lp * (A_ + A_.T), A_.T, Zc.T],      # LMI 26
                                [A_, S, Z((2 * n, n + m))],
                                [Zc, Z((n + m, 2 * n)), gamma * np.eye(n + m)]])
        lmi24 = cp.bmat([[S, cp.bmat([[M.T], [-(N @ Cp).T]])],
                         [cp.bmat([[M, -N @ Cp]]), self.u_max2 * np.eye(m)]])
        common = [_psd(cp.bmat([[Y, I], [I, X - COUPLING * I]])), _psd(lmi24), _psd(decrease)]  # 23, 24, 26
        variables = {"X": X, "Y": Y, "K": K, "L": L, "M": M, "N": N, "gamma": gamma}
        self.xp = cp.Parameter((n, 1))
        one = np.ones((1, 1))
        if printed:
            V = cp.Variable((n, n), symmetric=True)
            self.xc = cp.Parameter((n, 1))
            lmi25 = cp.bmat([[Y, V, self.xp], [V, Y, self.xc], [self.xp.T, self.xc.T, one]])
            self.sdps = {True: _SDP(gamma, common + [_psd(lmi25)], variables)}
            self.sdps[False] = self.sdps[True]
        else:
            self.xpxp = cp.Parameter((n, n), PSD=True)
            self.sdps = {True: _SDP(gamma, common + [cp.trace(X @ self.xpxp) <= 1], variables),
                         False: _SDP(gamma, common + [_psd(cp.bmat([[one, self.xp.T], [self.xp, Y]]))],
                                     variables)}

    def design(self, xp, xc, first):
        """(status, message, Design or None, tau of the decrease LMI or None (Theorem 1's (13)), ms)."""
        s = _state_scale(np.concatenate([xp, xc]) if self.printed else xp)
        self.xp.value, self.u_max2.value = (xp / s).reshape(-1, 1), _scaled_input_bound(self.problem, s)
        if self.printed:
            self.xc.value = (xc / s).reshape(-1, 1)
        elif first:
            if np.any(xc != 0):
                raise ValueError("mpdc starts from xc(0) = 0")
            self.xpxp.value = np.outer(xp, xp) / s ** 2
        search_ms = 0.0
        if self.robust:
            if first:
                start = time.perf_counter()
                self.tau_scaled = self._choose_tau()
                search_ms = _ms_since(start)
            if self.tau_scaled is None:
                return "infeasible", "the LMI problem is infeasible at this state for every multiplier " \
                       f"tau in 1e{LOG10_TAU_GRID[0]:g}..1e{LOG10_TAU_GRID[-1]:g}", None, None, search_ms
            self._set_tau(self.tau_scaled)
        status, message, v, ms = self.sdps[first].solve()
        if v is None:
            return status, message, None, None, ms + search_ms
        d = self._recover(v)
        d.gamma *= s ** 2
        d.Pn /= s ** 2
        return status, message, d, self.tau_scaled / s ** 2 if self.robust else None, ms + search_ms

    def _set_tau(self, tau):
        self.tau.value, self.tau_inv.value = tau, 1.0 / tau

    def _choose_tau(self):
        """The multiplier of the scaled problem minimising gamma at k = 0 (its data already set); None when
        no tau of the search is feasible."""
        def gamma_at(log10_tau):
            self._set_tau(10.0 ** log10_tau)
            status, _, v, _ = self.sdps[True].solve()
            return float(v["gamma"][0]) if v is not None else math.inf

        gammas = [gamma_at(t) for t in LOG10_TAU_GRID]
        best = int(np.argmin(gammas))
        if math.isinf(gammas[best]):
            return None
        step = LOG10_TAU_GRID[1] - LOG10_TAU_GRID[0]
        t = LOG10_TAU_GRID[best]
        r = scipy.optimize.minimize_scalar(lambda u: min(gamma_at(u), 1e300), bounds=(t - step, t + step),
                                           method="bounded", options={"maxiter": TAU_SEARCH_ITERATIONS})
        return 10.0 ** (float(r.x) if r.fun <= gammas[best] else t)

    def _recover(self, v) -> Design:
        """Controller from eqs. 45 / 28-31 with U, V of eq. 32 (U V = I - X Y); P / gamma = Pi2 Pi1^-1."""
        p = self.problem
        n, m, q = p.n, p.m, p.q
        X, Y, K, L, M, N = (v[k].reshape(s) for k, s in
                            (("X", (n, n)), ("Y", (n, n)), ("K", (n, n)), ("L", (n, q)), ("M", (m, n)),
                             ("N", (m, q))))
        I = np.eye(n)
        # Eq. 32: the eigenvalues of I - X^-1 Y^-1 = I - (Y X)^-1 lie in (0, 1) when X > Y^-1: real root.
        S = np.real(scipy.linalg.sqrtm(I - np.linalg.solve(Y @ X, I)))
        U, V = X @ S, -S @ Y
        left = np.block([[U, X @ p.Bp], [np.zeros((m, n)), np.eye(m)]])
        right = np.block([[V, np.zeros((n, q))], [-p.Cp @ Y, np.eye(q)]])
        middle = np.block([[K - X @ p.Ap @ Y, L], [M, N]])
        Theta = np.linalg.solve(left, np.linalg.solve(right.T, middle.T).T)             # eq. 45
        Ac, Bc, Cc, Dc = Theta[:n, :n], Theta[:n, n:], Theta[n:, :n], Theta[n:, n:]
        Pi1 = np.block([[Y, I], [V, np.zeros((n, n))]])
        Pi2 = np.block([[I, X], [np.zeros((n, n)), U.T]])
        Pn = _sym(np.linalg.solve(Pi1.T, Pi2.T).T)
        # Controller (3) acts on e = r - y = -Cp xp: w = Cm xp with Cm = -Cp, xc+ = Ac xc + Bc e.
        return Design(gamma=float(v["gamma"][0]), Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, Cm=-p.Cp, Pn=Pn)

    def reset(self, design, xp, xc):
        """``mpdc``: the controller state minimising xi' P xi (the realisation is free at each sample)."""
        if self.printed:
            return xc
        n = self.problem.n
        return -np.linalg.solve(design.Pn[n:, n:], design.Pn[n:, :n] @ xp)


def make_controller(name, problem):
    if name == "state_feedback":
        return StateFeedback(problem)
    if name in ("mpdc", "mpdc_printed"):
        return MPDC(problem, printed=name == "mpdc_printed")
    raise ValueError(f"unknown controller '{name}' (one of {', '.join(CONTROLLERS)})")


# --------------------------------------------------------------------------------------------------
# Closed loop.

@dataclass
class Run:
    """A closed-loop run of one controller; per sample k: state, input, gamma, certificate, solve time."""

    controller: str
    status: str                         # "ok" | "infeasible" (at k = 0: no controller at all)
    message: str
    x: np.ndarray                       # (steps + 1, n) plant states
    u: np.ndarray                       # (steps, m)
    gamma: np.ndarray                   # (steps,) gamma(k); nan where the LMI was infeasible
    solve_ms: np.ndarray                # (steps,)
    J0: float | None = None             # eq. 73 over the simulated samples; None without a controller
    certificates: list = field(default_factory=list)     # Certificate or None (previous design held)
    realised: np.ndarray = field(default_factory=lambda: np.zeros(0))    # (steps,) see simulate()
    held: int = 0                       # samples at which the LMI was infeasible and the design was held

    def summary(self) -> dict:
        ok = self.status == "ok"
        return {"status": self.status,
                "gamma0": float(self.gamma[0]) if ok else None,
                "J0": self.J0,
                "max_abs_u": float(np.abs(self.u).max()) if ok and self.u.size else None,
                "median_solve_ms": float(np.median(self.solve_ms)) if self.solve_ms.size else None}


def simulate(name, problem, f: Nonlinearity, x0, steps) -> Run:
    """Receding-horizon closed loop on the plant with c f: one SDP per sample, input not clipped.

    When the LMI problem is infeasible at k >= 1, the previous design is held (counted in ``held``); at
    k = 0 the run ends with status "infeasible". ``realised[k]`` is the decrease the design promises, on
    the actual step: -(V(xi+) - V(xi) + x'Qx + u'Ru) / V(xi), V = xi' P xi, >= 0 when it holds.
    """
    p = problem
    controller = make_controller(name, p)
    xp, xc = np.asarray(x0, dtype=float), np.zeros(0 if name == "state_feedback" else p.n)
    xs, us, gammas, times, certificates, realised = [xp], [], [], [], [], []
    design, tau, held, cost = None, None, 0, 0.0
    for k in range(steps):
        status, message, new, new_tau, ms = controller.design(xp, xc, first=k == 0)
        times.append(ms)
        if new is None:
            if design is None:
                return Run(name, "infeasible", f"sample 0: {message}", np.array(xs), np.zeros((0, p.m)),
                           np.array([math.nan]), np.array(times))
            held += 1
            gammas.append(math.nan)
            certificates.append(None)
        else:
            design, tau = new, new_tau
            xc = controller.reset(design, xp, xc)
            gammas.append(design.gamma)
            certificates.append(design.certificate(p, np.concatenate([xp, xc]), tau))
        u = design.input(xp, xc)
        stage = float(xp @ p.Q @ xp + u @ p.R @ u)
        cost += stage
        xi = np.concatenate([xp, xc])
        xc = design.next_state(xp, xc)
        xp = p.Ap @ xp + p.Bp @ u + f(xp)
        xi_next = np.concatenate([xp, xc])
        V, V_next = design.gamma * (xi @ design.Pn @ xi), design.gamma * (xi_next @ design.Pn @ xi_next)
        realised.append(-(V_next - V + stage) / V if V > 0 else 0.0)
        xs.append(xp)
        us.append(u)
    message = "ok" if not held else f"ok; the LMI was infeasible at {held} samples, the design was held"
    return Run(name, "ok", message, np.array(xs), np.array(us), np.array(gammas), np.array(times), cost,
               certificates, np.array(realised), held)


# --------------------------------------------------------------------------------------------------
# Lower bound on J0 and the Lipschitz constant of f on the visited region.

@dataclass(frozen=True)
class LowerBound:
    """Bounds on J_N = min over u_0..u_{N-1}, ||u_k|| <= u_max, of sum_{k<N} x_k'Q x_k + u_k'R u_k on the
    plant with c f from x(0). Every controller with ||u|| <= u_max has J0 >= J_N (all terms are >= 0).

    ``value`` is a certified lower bound on J_N, from the convex QP of :func:`_relaxed_optimum` over the
    first ``certified_samples`` samples (f = 0: all N, and the value is J_N). ``local`` is the best local
    optimum of the nonlinear problem found by L-BFGS-B (|u_j| <= u_max; None when f = 0): with one input
    an upper estimate of J_N, so J_N lies in [value, local] (with several, the box is larger than the
    ball and ``local`` estimates the box problem's optimum instead).
    """

    value: float
    certified_samples: int
    horizon: int
    local: float | None
    starts: int
    u: np.ndarray               # the optimal (QP) or best local (NLP) input sequence


def trajectory(problem, f, x0, u):
    """x_0..x_K of the plant with c f under the inputs u_0..u_{K-1} (open loop)."""
    p = problem
    xs = [np.asarray(x0, dtype=float)]
    for uk in u:
        xs.append(p.Ap @ xs[-1] + p.Bp @ uk + f(xs[-1]))
    return xs


def _cost_and_gradient(u_flat, problem, f, x0, N):
    """Single shooting: the N-sample cost and its gradient by the adjoint recursion."""
    p = problem
    u = u_flat.reshape(N, p.m)
    xs = trajectory(p, f, x0, u[:-1])
    cost = sum(float(x @ p.Q @ x) for x in xs) + float(np.einsum("ki,ij,kj->", u, p.R, u))
    grad = np.zeros_like(u)
    lam = np.zeros(p.n)                 # d cost / d x_{k+1}
    for k in range(N - 1, -1, -1):
        grad[k] = 2.0 * p.R @ u[k] + p.Bp.T @ lam
        lam = 2.0 * p.Q @ xs[k] + (p.Ap + f.jacobian(xs[k])).T @ lam
    return cost, grad.ravel()


def _enclosures(problem, f, x0, N):
    """Boxes [x_k] holding every state reachable with |u_j| <= u_max, and [f_k] holding f over [x_k],
    k < N, stopped once a box is wider than ENCLOSURE_CAP (a shorter horizon still gives a bound).

    Centre-radius propagation of the linear part plus the enclosure of f, rounded outwards by one ulp."""
    p = problem
    lo = hi = np.asarray(x0, dtype=float)
    boxes = []
    for _ in range(N):
        if np.max(hi - lo) > ENCLOSURE_CAP:
            break
        f_lo, f_hi = f.interval(lo, hi)
        boxes.append((lo, hi, f_lo, f_hi))
        centre, radius = 0.5 * (lo + hi), 0.5 * (hi - lo)
        spread = np.abs(p.Ap) @ radius + np.abs(p.Bp) @ np.full(p.m, p.u_max)
        lo = np.nextafter(p.Ap @ centre - spread + f_lo, -np.inf)
        hi = np.nextafter(p.Ap @ centre + spread + f_hi, np.inf)
    return boxes


def _relaxed_optimum(problem, x0, boxes):
    """(optimum, u) of the cost over len(boxes) samples on x+ = Ap x + Bp u + w, with w_k in [f_k] and x_k
    in [x_k]: a convex QP that every plant trajectory satisfies (w_k = f(x_k)), hence a lower bound on
    J_N; with f = 0 it is J_N itself."""
    p, N = problem, len(boxes)
    u, w = cp.Variable((N, p.m)), cp.Variable((N, p.n))
    x = [x0]
    for k in range(N - 1):
        x.append(p.Ap @ x[k] + p.Bp @ u[k] + w[k])
    constraints = [cp.norm(u[k], 2) <= p.u_max for k in range(N)]
    for k, (lo, hi, f_lo, f_hi) in enumerate(boxes):
        constraints += [w[k] >= f_lo, w[k] <= f_hi]
        if k > 0:
            constraints += [x[k] >= lo, x[k] <= hi]
    cost = float(x0 @ p.Q @ x0) + sum(cp.quad_form(xk, p.Q) for xk in x[1:]) + sum(
        cp.quad_form(u[k], p.R) for k in range(N))
    relaxed = cp.Problem(cp.Minimize(cost), constraints)
    relaxed.solve(solver=cp.CLARABEL)
    # Less the solver's tolerance, so that the value stays below the optimum.
    return float(relaxed.value) * (1.0 - CERTIFIED_SLACK), u.value


def lower_bound(problem, f: Nonlinearity, x0, horizon, warm_starts=()) -> LowerBound:
    """:class:`LowerBound` of the N = ``horizon`` sample cost; warm starts are input sequences (N, m)."""
    p, N = problem, horizon
    x0 = np.asarray(x0, dtype=float)
    boxes = _enclosures(p, f, x0, N)
    value, u_relaxed = _relaxed_optimum(p, x0, boxes)
    if f.is_zero:
        return LowerBound(value, len(boxes), N, None, 0, u_relaxed)
    u_relaxed = np.vstack([u_relaxed, np.zeros((N - len(boxes), p.m))])
    starts = [u_relaxed, np.zeros((N, p.m)), np.full((N, p.m), p.u_max), np.full((N, p.m), -p.u_max)]
    starts += [np.asarray(w, dtype=float)[:N] for w in warm_starts if len(w) >= N]
    best = None
    for start in starts:
        r = scipy.optimize.minimize(_cost_and_gradient, np.clip(start, -p.u_max, p.u_max).ravel(),
                                    args=(p, f, x0, N), jac=True, method="L-BFGS-B",
                                    bounds=[(-p.u_max, p.u_max)] * (N * p.m),
                                    options={"maxiter": 2000, "ftol": 1e-13, "gtol": 1e-9})
        if best is None or r.fun < best.fun:
            best = r
    return LowerBound(value, len(boxes), N, float(best.fun), len(starts), best.x.reshape(N, p.m))


def lipschitz_on_box(f: Nonlinearity, lo, hi) -> float:
    """max ||J_f(x)||_2 over a grid of the box [lo, hi] (convex: a Lipschitz constant of f there, up
    to the grid); LIPSCHITZ_GRID points per axis, fewer in high dimension."""
    n = len(lo)
    points = max(2, min(LIPSCHITZ_GRID, int(round(2e4 ** (1.0 / n)))))
    axes = [np.linspace(a, b, points) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    return max(float(np.linalg.norm(f.jacobian(x), 2)) for x in grid)


# --------------------------------------------------------------------------------------------------
# Spec: a TOML file naming the plant, the nonlinearity, the design and the run (docs/robust.md).

@dataclass(frozen=True)
class RobustSpec:
    name: str
    problem: Problem
    nonlinearity: Nonlinearity
    x0: np.ndarray
    steps: int
    source: str | None


def load_robust_spec(path) -> RobustSpec:
    """Read and validate a robust-MPC spec; every problem is one SpecError naming file and key."""
    source = str(path)
    r = Reader(source)
    top = Table(r, read_toml(path), "", ("name", "plant", "design", "simulation"))
    name = top.read("name", REQUIRED, r.identifier)
    plant = top.table("plant", ("A", "B", "C", "nonlinearity", "scale"), required=True)
    Ap, Bp, Cp = plant_matrices(r, plant)
    n = Ap.shape[0]
    kind = plant.read("nonlinearity", "none", r.string, choices=tuple(NONLINEARITIES))
    if NONLINEARITIES[kind].states not in (None, n):
        r.fail(plant.key("nonlinearity"), f"'{kind}' needs {NONLINEARITIES[kind].states} states, the plant has {n}")
    scale = plant.read("scale", 1.0, r.number, at_least=0.0)
    design = top.table("design", ("lipschitz", "lipschitz_term", "Q", "R", "u_max"), required=True)
    Lp = design.read("lipschitz", REQUIRED, r.number, at_least=0.0)
    if Lp >= 1.0:
        r.fail(design.key("lipschitz"), f"must be < 1 (eq. 26 has 1 - Lp^2 on its diagonal), got {Lp!r}")
    Q = design.read("Q", 1.0, r.covariance, n=n, definite=False, why="nx")
    R = design.read("R", 1.0, r.covariance, n=Bp.shape[1], definite=True, why="nu, from B")
    u_max = design.read("u_max", REQUIRED, r.number, above=0.0)
    term = design.read("lipschitz_term", "theorem1", r.string, choices=("theorem1", "s-procedure"))
    sim = top.table("simulation", ("x0", "steps"), required=True)
    x0 = np.array([r.number(v, sim.key("x0"), where=f"entry {i + 1}: ")
                   for i, v in enumerate(sim.read("x0", REQUIRED, r.array, length=n, why="nx"))])
    steps = sim.read("steps", 60, r.integer, at_least=1)
    return RobustSpec(name=name, problem=Problem(Ap=Ap, Bp=Bp, Cp=Cp, Q=Q, R=R, u_max=u_max, Lp=Lp, lipschitz_term=term),
                      nonlinearity=Nonlinearity(kind, scale), x0=x0, steps=steps, source=source)


@dataclass
class Study:
    """The three controllers' runs, the lower bound and the Lipschitz constant of f on the box visited by
    the runs and by the lower bound's optimal (or best local) input sequence."""

    spec: RobustSpec
    runs: dict
    bound: LowerBound
    lipschitz: float
    box: tuple

    def to_json(self) -> dict:
        return {"lower_bound": self.bound.value,
                "controllers": {name: run.summary() for name, run in self.runs.items()}}


def run_study(spec: RobustSpec, controllers=CONTROLLERS) -> Study:
    """Each controller in closed loop, then the lower bound (warm-started from their inputs)."""
    p = spec.problem
    runs = {name: simulate(name, p, spec.nonlinearity, spec.x0, spec.steps) for name in controllers}
    ok = [run for run in runs.values() if run.status == "ok"]
    bound = lower_bound(p, spec.nonlinearity, spec.x0, spec.steps, [run.u for run in ok])
    best = np.array(trajectory(p, spec.nonlinearity, spec.x0, bound.u[:-1]))
    visited = np.vstack([best] + [run.x for run in ok])
    lo, hi = visited.min(axis=0), visited.max(axis=0)
    return Study(spec, runs, bound, lipschitz_on_box(spec.nonlinearity, lo, hi), (lo, hi))
