"""The mpQP enumerator: critical regions explored across facets, one active set at a time.

Method. The problem is put in least-distance form (as in ParametricDAQP, Arnström and Axehill 2024):
with H = L L', v = L'z + L^{-1}(f + F theta) and theta scaled to t in [-1, 1]^n,

    min 1/2 ||v||^2   s.t.   M v <= d + D t,        M = A L^{-T}, d, D affine-shifted b, B.

For a linearly independent active set 𝒜 (QR of M_𝒜' = Q R) the KKT system gives
lambda(t) = -R^{-1} R^{-T} (d_𝒜 + D_𝒜 t) and v(t) = Q R^{-T} (d_𝒜 + D_𝒜 t); its critical region is
{lambda >= 0, M_𝒩 v <= d_𝒩 + D_𝒩 t, |t| <= 1} (Bemporad et al. 2002, Thm. 2), kept if it is
full-dimensional, in minimal form.

Exploration (Bemporad et al. 2002; Ahmadi-Moshkenani, Olaru and Johansen 2018). Across a facet
defined by a single row, the neighbour is 𝒜 minus i (the facet lambda_i = 0) or 𝒜 plus j (the facet
where constraint j becomes active). When that set is linearly independent and its region is
full-dimensional, the whole facet lies in the neighbour's closure (on the facet both laws coincide), so
the facet is covered. Otherwise the step is ambiguous (LICQ fails, several rows share the facet, the
neighbour is lower-dimensional, or the facet bounds Theta_f) and the facet is covered point by point:
from the Chebyshev centre of an uncovered piece, an LP says whether the QP stays feasible beyond it
(if not, the whole facet lies on the boundary of the convex Theta_f); otherwise the QP is solved just
beyond, its optimal active set is read off (NNLS on the active rows gives a linearly independent
support with nonnegative multipliers), and the piece minus the region found is covered next.

Where rows outside an active set are active on all of its region (primal degeneracy), several sets
give one law on overlapping regions; only the set a lexicographic perturbation of the offsets picks is
admitted (empc/mpqp/lexicographic.py), so the regions' interiors do not overlap.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import itertools
import sys
import time
from bisect import bisect_left, bisect_right
from collections import deque

import numpy as np
from scipy.linalg import cho_factor, cho_solve, lapack, solve_triangular

from empc import tolerances as tol
from empc.blas import one_blas_thread
from empc.errors import BudgetError, InfeasibleError
from empc.mpqp import lexicographic, polytope
from empc.mpqp.kernel import REGION_BALL, REGION_OK, REGION_REJECTED, REGION_WEAK, Explorer, RegionKernel, StoredRegion
from empc.mpqp.partition import Partition, Ragged, Regions
from empc.mpqp.polytope import (
    SAME_CLOSE,
    LPCounter,
    chebyshev,
    group_parallel,
    minimal_form,
    normalise,
    same_hyperplane,
)
from empc.mpqp.problem import MPQP
from empc.mpqp.qp import least_distance_active_set
from empc.mpqp.region_index import INDEX_MIN, RegionIndex

_min, _max, _sum = np.minimum.reduce, np.maximum.reduce, np.add.reduce

DUAL, PRIMAL, BOX = 0, 1, 2
WINNER_MARGIN = 1e-6    # the ratio test's winner at a point: by this, with the other facets this far
_MAX_PIECES = 1000      # pieces of one facet covered point-wise before the rest is reported unresolved
_INDEXED_PIECES = 1000  # _settle_deferred: pieces from which the regions' boxes locate their points
COMPILED_EXPLORATION = True     # the exploration in C where the kernel is built (False: the Python loop)


class _Candidate:
    """A region in the scaled space t: facets G t <= g with their row tags, and the law of z."""

    __slots__ = ("active", "G", "g", "tags", "lam", "basis", "Kz", "kz", "center", "radius", "offsets",
                 "_order", "_sorted", "outside", "alpha")

    def __init__(self, active, G, g, tags, lam, basis, Kz, kz, center, radius):
        self.active, self.G, self.g, self.tags = active, G, g, tags
        self.lam, self.basis, self.Kz, self.kz, self.center, self.radius = lam, basis, Kz, kz, center, radius
        self.offsets = g.tolist()
        self._order = sorted(range(len(self.offsets)), key=self.offsets.__getitem__)
        self._sorted = [self.offsets[k] for k in self._order]
        self.outside = self.alpha = None         # set by the enumerator: see _Enumerator._steps

    def span(self, M):
        """For each facet with one tag, a constraint j becoming active there: whether M_j lies outside
        the span of M_𝒜' (then 𝒜 + j is independent), and its coordinates alpha in it (M_j = M_𝒜' alpha
        inside), for all facets at once (the other facets' rows are meaningless)."""
        if not len(M):                           # no constraints: no such facets
            return
        Mj = M[[tags[0][1] if len(tags) == 1 and tags[0][0] == PRIMAL else 0 for tags in self.tags]]
        Qt, W = self.basis
        residual = Mj - (Mj @ Qt.T) @ Qt
        self.outside = (np.sqrt(_sum(residual * residual, axis=1)) > tol.RANK).tolist()
        self.alpha = Mj @ W.T

    def facing(self, other: _Candidate, f) -> list[int]:
        """This region's facets on the hyperplane of facet f of ``other``, reversed: the test of
        :func:`~empc.mpqp.polytope.same_hyperplane`, offsets first (bisected in their sorted list, they
        rule out all but a few), on Python floats (numpy's overhead per call was most of it). Symmetric:
        a.facing(b, f) holds k when b.facing(a, k) holds f (but for rounding at the tolerance's edge)."""
        offset, close, normal = -other.offsets[f], SAME_CLOSE, other.G[f]
        rows = self._order[bisect_left(self._sorted, offset - close):bisect_right(self._sorted, offset + close)]
        return sorted(k for k in rows if _max(np.abs(self.G[k] + normal)) <= close)


class _Enumerator:
    def __init__(self, problem: MPQP, max_regions, progress):
        self.problem = problem
        self.max_regions = max_regions
        self.progress = progress
        self.lp = LPCounter()
        self.qp_count = 0
        self.fallbacks = 0
        self.unresolved = 0
        self.deferred = []          # facet pieces cover_facet left: (piece, normal, offset, x0, N)
        self._least_distance_form(problem)
        self.kernel = RegionKernel(polytope.KERNEL, self.M, self.dD, self.usable, self.L, self.Hinv_F,
                                   self.Hinv_f) if _kernel_fits(problem) else None
        self.found: dict[tuple, int] = {}
        self.rejected: set[tuple] = set()
        self.candidates: dict[tuple, _Candidate] = {}   # regions computed, not yet found
        self.regions: list[_Candidate] = []
        self.neighbours: list[list[tuple[int, ...]]] = []
        # rows [G | g] in t of Theta_f's facets: a box facet, or one where a Farkas certificate (_steps)
        # bounds Theta_f (a support hyperplane along a whole facet of a region: a facet of Theta_f);
        # and the facets where a point-wise cover met the boundary at a piece, candidates only (a
        # piece near a corner of Theta_f, where such rows could cut off regions' centres)
        self.boundary: list[np.ndarray] = []          # rows, or blocks of rows from the kernel
        self.boundary_at_points: list[np.ndarray] = []
        self.rng = np.random.default_rng(0)

    # -- the scaled least-distance problem -----------------------------------------------------------

    def _least_distance_form(self, p: MPQP):
        n = p.n_theta
        self.c = 0.5 * (p.ub + p.lb)
        self.s = 0.5 * (p.ub - p.lb)
        alpha = 1.0 / np.max(np.diag(p.H))
        H = alpha * p.H
        f = alpha * (p.f + p.F @ self.c)
        F = alpha * p.F * self.s
        b = p.b + p.B @ self.c
        B = p.B * self.s
        chol = cho_factor(H, lower=True)
        self.L = np.tril(chol[0])
        self.Hinv_f = cho_solve(chol, f)
        self.Hinv_F = cho_solve(chol, F).reshape(p.n_z, n)
        M = solve_triangular(self.L, p.A.T, lower=True).T          # A L^{-T}
        d = b + p.A @ self.Hinv_f
        D = B + p.A @ self.Hinv_F
        norms = np.linalg.norm(M, axis=1)
        theta_only = norms <= tol.ZERO_ROW * max(1.0, norms.max(initial=0.0))
        norms = np.where(theta_only, np.linalg.norm(D, axis=1), norms)
        vacuous = norms <= tol.ZERO_ROW
        if np.any(vacuous & (d < -tol.REDUNDANCY)):
            raise InfeasibleError("a constraint 0 <= b_i < 0 makes the QP infeasible for every theta")
        norms = np.where(vacuous, 1.0, norms)
        self.M, self.d, self.D = M / norms[:, None], d / norms, D / norms[:, None]
        self.M[theta_only] = 0.0
        self.m, self.n = len(d), n
        self.usable = ~vacuous
        self.dD = np.column_stack([self.d, self.D])                 # [d_i, D_i] by constraint
        self.box = np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([np.arange(n), -1 - np.arange(n)])

    # -- one active set -------------------------------------------------------------------------------

    def region(self, active) -> _Candidate | None:
        """The critical region of a (sorted tuple) active set, or None if dependent or not
        full-dimensional. Active rows whose multiplier is identically 0 are dropped first (the law and
        the region are the same without them), so each region has one canonical active set; of the sets
        with one law on overlapping regions (rows active on all of them), only the one the lexicographic
        rule admits is kept (:mod:`empc.mpqp.lexicographic`)."""
        compute = self._region if self.kernel is None else self._compiled_region
        while True:
            key = tuple(active)
            if key in self.rejected:
                return None
            result = compute(key)
            if result is None:
                self.rejected.add(key)
                return None
            if isinstance(result, _Candidate):
                if result.outside is None:
                    result.span(self.M)
                return result
            active = [i for i in key if i != result]      # weakly active everywhere: dropped

    def _region(self, key):
        """The region of ``key`` (a _Candidate), None, or the constraint of an identically zero
        multiplier."""
        rows = self._rows(key)
        if rows is None:
            return None
        G, g, kinds, index, lam, basis, Kz, kz, weak = rows
        if weak is not None:
            return weak
        normal = normalise(G, g)
        if normal is None:
            return None
        G, g, kept = normal
        kinds, index = kinds[kept], index[kept]
        # Rows the box [-1, 1]^n implies are dropped without an LP.
        needed = (kinds == BOX) | (np.abs(G).sum(axis=1) > g - tol.REDUNDANCY)
        G, g, kinds, index = G[needed], g[needed], kinds[needed], index[needed]
        groups = group_parallel(G, g)
        reps = np.array([grp[0] for grp in groups], dtype=int)
        G, g = G[reps], g[reps]
        center, radius = chebyshev(self.lp, G, g)
        if center is None or radius < tol.MIN_RADIUS:
            return None
        facets = minimal_form(self.lp, G, g, center, in_box=True)
        kinds, index = kinds.tolist(), index.tolist()
        tags = [tuple((kinds[r], index[r]) for r in groups[f][1]) for f in facets]
        return _Candidate(key, G[facets], g[facets], tags, lam, basis, Kz, kz, center, radius)

    def _compiled_region(self, key):
        """:meth:`_region` by the compiled kernel (critical_region in _lp.c), which leaves a Chebyshev
        ball or a minimal-form row it does not decide to the Python here."""
        status = self.kernel(key)
        self.lp.count += self.kernel.out.lps
        if status == REGION_REJECTED:
            return None
        if status == REGION_WEAK:
            return self.kernel.out.weak
        return self._kernel_result(key, status)

    def _kernel_result(self, key, status):
        """The _Candidate (or None) of ``key`` from critical_region's buffers after a call of that
        status (REGION_OK, or one the Python finishes: REGION_BALL, REGION_ROW)."""
        return finish_region(self.kernel, self.lp, key, status)

    def _rows(self, key):
        """Half-spaces of the region of ``key`` (unnormalised), its multipliers, (Q', R^{-1} Q') of
        M_key' = Q R, the law, and an identically-zero multiplier's constraint index (weakly active
        everywhere) if there is one; None if dependent or not admitted by the lexicographic rule."""
        M, d, D, n = self.M, self.d, self.D, self.n
        usable = self.usable.copy()
        usable[list(key)] = False
        inactive = usable.nonzero()[0]
        if len(key) > M.shape[1]:
            return None
        if key:
            Q, R = _qr(M[list(key)].T)
            diag = np.abs(np.diag(R))
            if diag.min() <= tol.RANK * max(1.0, diag.max()):
                return None
            Y = lapack.dtrtrs(R, self.dD[list(key)], trans=1)[0]
            lam = -lapack.dtrtrs(R, Y)[0]                       # lambda = lam[:, 0] + lam[:, 1:] t
            V = Q @ Y                                           # v = V[:, 0] + V[:, 1:] t
            lam_norm = np.abs(lam).max(axis=1)
            weak = (lam_norm <= tol.ZERO_ROW).nonzero()[0]
            if len(weak):
                return (None,) * 8 + (key[weak[0]],)
            basis = np.ascontiguousarray(Q.T), lapack.dtrtrs(R, Q.T)[0]
        else:
            Q, basis = np.zeros((M.shape[1], 0)), (np.zeros((0, M.shape[1])), np.zeros((0, M.shape[1])))
            lam = np.zeros((0, n + 1))
            V = np.zeros((M.shape[1], n + 1))
        MV = M[inactive] @ V
        k, p = len(key), len(key) + len(inactive)        # rows: k dual, then primal up to p, then box
        G, g = np.empty((p + 2 * n, n)), np.ones(p + 2 * n)
        np.negative(lam[:, 1:], out=G[:k])
        np.subtract(MV[:, 1:], D[inactive], out=G[k:p])
        G[p:] = self.box[0]
        g[:k] = lam[:, 0]
        np.subtract(d[inactive], MV[:, 0], out=g[k:p])
        # rows active on all of the region: admitted only as the lexicographic perturbation has it
        everywhere = inactive[(polytope.row_norms(G[k:p]) <= tol.ZERO_ROW) & (np.abs(g[k:p]) <= tol.REDUNDANCY)]
        if key and len(everywhere) and lexicographic.violated(M, key, *basis, everywhere) is not None:
            return None
        kinds = np.repeat([DUAL, PRIMAL, BOX], [k, p - k, 2 * n])
        index = np.concatenate([np.array(key, dtype=int), inactive, self.box[1]])
        # z = L^{-T} v - H^{-1}(f + F t)
        LinvT_V = lapack.dtrtrs(self.L, V, lower=1, trans=1)[0]
        Kz = LinvT_V[:, 1:] - self.Hinv_F
        kz = LinvT_V[:, 0] - self.Hinv_f
        return G, g, kinds, index, lam, basis, Kz, kz, None

    def region_at(self, t0):
        """The region whose law is optimal at t0, from the QP's active set there (stepped to the one the
        lexicographic rule admits); None if infeasible or if no full-dimensional region containing t0
        is found."""
        self.qp_count += 1
        solution = least_distance_active_set(self.M, self.d + self.D @ t0)
        if solution is None:
            return None
        key = tuple(sorted(solution[1]))
        cand = self._known_or_new(key)
        if cand is None:            # perhaps not admitted: the set the lexicographic rule admits at t0
            admitted = lexicographic.admitted(self.M, self.dD, self.usable, key, t0)
            cand = None if admitted == key else self._known_or_new(admitted)
        if cand is not None and np.max(cand.G @ t0 - cand.g) <= tol.ACTIVE:
            return cand
        return None

    def _known_or_new(self, key):
        """The region of an active set: the one found already, or a candidate (None if none), kept
        until it is found."""
        if key in self.found:
            return self.regions[self.found[key]]
        cand = self.candidates.pop(key) if key in self.candidates else self.region(key)
        if cand is not None and cand.active in self.found:
            self.found[key] = self.found[cand.active]     # a non-canonical name of a known region
            return self.regions[self.found[key]]
        if cand is not None:
            self.candidates[key] = cand                   # computed once, looked up until found
        return cand

    # -- exploration ----------------------------------------------------------------------------------

    def add(self, cand: _Candidate) -> int:
        if cand.active in self.found:
            return self.found[cand.active]
        if len(self.regions) >= self.max_regions:
            raise self._over_budget()
        self.found[cand.active] = len(self.regions)
        self.regions.append(cand)
        self.neighbours.append([() for _ in cand.tags])
        self.queue.append(len(self.regions) - 1)
        return len(self.regions) - 1

    def _over_budget(self):
        return BudgetError(f"more than max_regions = {self.max_regions} critical regions; raise the limit or "
                           "shrink the parameter box")

    def first_region(self):
        """A region around a point deep inside Theta_f (LP on the lifted feasible set)."""
        n, nz = self.n, self.M.shape[1]
        # max s  s.t.  M v - D t + s <= d,  t + s <= 1,  -t + s <= 1,  s <= 1
        lifted, offsets = self._lifted
        A_ub = np.vstack([np.hstack([lifted, np.ones((len(offsets), 1))]), np.eye(1, nz + n + 1, nz + n)])
        b_ub = np.concatenate([offsets, [1.0]])
        c = np.zeros(nz + n + 1)
        c[-1] = -1.0
        start = np.zeros(nz + n + 1)        # feasible: v = 0, t = 0 and s the least of d and 1
        start[-1] = _min(self.d, initial=1.0)
        x = self.lp.solve(c, A_ub, b_ub, start=start)
        if x is None or x[-1] < -tol.REDUNDANCY:
            raise InfeasibleError("the QP is infeasible everywhere in the parameter box")
        t_star, margin = x[nz:nz + n], max(x[-1], 0.0)
        near = (np.clip(t_star + 0.5 * margin * self.rng.uniform(-1, 1, n), -1, 1) for _ in range(20))
        points = itertools.chain([t_star], near, (self.rng.uniform(-1, 1, n) for _ in range(200)))
        for t0 in points:
            cand = self.region_at(t0)
            if cand is not None:
                return cand
        raise InfeasibleError("the feasible parameter set has no interior in the box "
                              "(the QP is feasible only on a lower-dimensional set)")

    def run(self):
        started = last_report = time.perf_counter()
        self.queue = deque()
        self.add(self.first_region())
        while self.queue:
            r = self.queue.popleft()
            cand = self.regions[r]
            for f, tags in enumerate(cand.tags):
                if self.neighbours[r][f]:
                    continue
                self.neighbours[r][f] = self.cross(cand, f, tags)
            last_report = self._report(started, last_report, len(self.regions), len(self.queue), self.lp.count)
        return time.perf_counter() - started

    def _report(self, started, last_report, regions, frontier, lps):
        """Progress, about once a second: the time of the last report."""
        if self.progress is None or time.perf_counter() - last_report <= 1.0:
            return last_report
        now = time.perf_counter()
        self.progress({"regions": regions, "frontier": frontier, "lps": lps, "elapsed": now - started})
        return now

    def cross(self, cand: _Candidate, f, tags):
        """Neighbours across facet f of a region (empty: boundary of Theta_f)."""
        if any(kind == BOX for kind, _ in tags):
            return self._bounds(cand, f)
        if len(tags) == 1:
            kind, i = tags[0]
            if kind == DUAL:
                keys = [tuple(sorted(set(cand.active) - {i}))]
            else:
                keys = self._entering(cand, f)
                if keys == "boundary":
                    return self._bounds(cand, f)
            neighbours = [self._known_or_new(key) for key in keys or ()]
            facing = [[] if nb is None else nb.facing(cand, f) for nb in neighbours]
            if neighbours and all(facing):
                found = tuple(dict.fromkeys(self.add(nb) for nb in neighbours))
                if len(found) == 1:
                    self._reverse(found[0], cand, f, facing[0])
                return found
        return self.cover_facet(cand, f)

    def _reverse(self, r, cand: _Candidate, f, rows):
        """Resolve the facet of region r that faces facet f of cand (``rows``: r's facets there), when
        crossing it from r would give cand alone: r's facet has a single tag whose step (i leaving, or
        j entering with one row to leave) leads to cand's active set (cand has r's facet reversed: the
        test of :meth:`_Candidate.facing` is symmetric). :meth:`cross` from r would return (cand,), so
        r's side is written now and never crossed."""
        nb = self.regions[r]
        if len(rows) != 1 or self.neighbours[r][rows[0]] or len(nb.tags[rows[0]]) != 1:
            return
        back = rows[0]
        kind, i = nb.tags[back][0]
        if kind == DUAL:
            keys = [tuple(sorted(set(nb.active) - {i}))]
        elif kind == PRIMAL:
            steps = self._steps(nb, back)
            keys = None if steps == "boundary" else steps[0]   # more than one: the ratio test decides
        else:
            return
        if keys == [cand.active]:
            self.neighbours[r][back] = (self.found[cand.active],)

    def _bounds(self, cand: _Candidate, f):
        self.boundary.append(np.concatenate([cand.G[f], cand.g[f:f + 1]]))
        return ()

    def _entering(self, cand: _Candidate, f):
        """Active sets across the facet F where its constraint j becomes active, which together cover F
        (None when the ratio test leaves no piece of positive width: F is covered point-wise).

        𝒜 + j if independent: on F its law equals 𝒜's, so it covers all of F. Otherwise
        M_j = alpha' M_𝒜 and the multipliers across are lambda - mu alpha with mu >= 0: the row k
        leaving is the argmin of lambda_k / alpha_k over alpha_k > 0 (dual ratio test), which varies
        over F, so F splits into the pieces where each k wins, and 𝒜 + j - k covers its piece. The k
        that wins clearly at a point well inside F is kept, and so is a k whose region, computed
        already, has F's hyperplane as a facet; any other k only if an LP finds its piece of positive
        width, before its region is computed (most such exchanges are lower-dimensional, and computing
        their regions would cost more than the partition's own). If alpha <= 0 the QP is infeasible beyond F
        (Farkas): "boundary".
        """
        steps = self._steps(cand, f)
        if steps == "boundary" or len(steps[0]) == 1:
            return steps if steps == "boundary" else steps[0]
        exchange, positive, alpha = steps
        ratios = cand.lam[positive] / alpha[positive, None]            # affine in t, one row per k

        def adjacent(key):          # computed already, with F's hyperplane as a facet
            known = key in self.found or key in self.candidates
            return known and len(self._known_or_new(key).facing(cand, f)) > 0

        if self.kernel is not None:
            keep, lps = polytope.KERNEL.exchange_pieces(cand.G, cand.g, f, cand.center, ratios,
                                                        [adjacent(key) for key in exchange], WINNER_MARGIN)
            self.lp.count += lps
        else:
            winner = self._clear_winner(cand, f, ratios)
            keep = [1 if n == winner or adjacent(key) else 2 for n, key in enumerate(exchange)]
        keys = [key for n, key in enumerate(exchange)
                if keep[n] == 1 or (keep[n] == 2 and self._piece_has_width(cand, f, ratios, n))]
        return keys or None

    def _piece_has_width(self, cand: _Candidate, f, ratios, k):
        """Whether exchange k's piece of facet f (where its ratio is the smallest) has a Chebyshev
        ball of radius MIN_RADIUS within the facet."""
        wins = ratios[np.arange(len(ratios)) != k]
        wins_k = normalise(ratios[k, 1:] - wins[:, 1:], wins[:, 0] - ratios[k, 0])
        if wins_k is None:
            return False
        others = np.arange(len(cand.g)) != f
        G, g = np.vstack([cand.G[others], wins_k[0]]), np.concatenate([cand.g[others], wins_k[1]])
        return chebyshev(self.lp, G, g, cand.G[f][None], cand.g[f:f + 1])[1] >= tol.MIN_RADIUS

    @staticmethod
    def _steps(cand: _Candidate, f):
        """The active sets across facet f where its constraint j becomes active, before any ratio
        test: "boundary" (the QP is infeasible beyond: M_j = M_𝒜' alpha with alpha <= 0, Farkas), or
        ([𝒜 + j],) when M_j is outside the span of M_𝒜', or (exchanges 𝒜 + j - k for alpha_k > 0,
        those k, alpha)."""
        j, act = cand.tags[f][0][1], cand.active
        if cand.outside[f]:
            return ([tuple(sorted(act + (j,)))],)
        alpha = cand.alpha[f]
        positive = (alpha > tol.RANK).nonzero()[0]
        if not len(positive):
            return "boundary"
        return [tuple(sorted([a for a in act if a != act[k]] + [j])) for k in positive.tolist()], positive, alpha

    @staticmethod
    def _clear_winner(cand: _Candidate, f, ratios, margin=WINNER_MARGIN):
        """The row of ``ratios`` smallest by ``margin`` at the point p where the ray from the region's
        centre along facet f's normal meets it, if the other facets are ``margin`` away from p there
        (then its piece of F holds a ball around p); else -1."""
        p = cand.center + (cand.g[f] - cand.G[f] @ cand.center) * cand.G[f]
        slack = cand.g - cand.G @ p
        slack[f] = np.inf
        if slack.min() < margin:
            return -1
        at_p = ratios[:, 0] + ratios[:, 1:] @ p
        first, second = np.partition(at_p, 1)[:2]
        return int(np.argmin(at_p)) if second - first > margin else -1

    def cover_facet(self, cand: _Candidate, f):
        """Cover facet f piece by piece: for each uncovered piece, the region just beyond its
        Chebyshev centre, then the piece minus that region. Returns the neighbours found. A piece
        without a ball of radius tol.COVERAGE is left, as the coverage certificate leaves it (such
        slivers are costly and mostly end unresolved).

        The pieces live in the facet's hyperplane, on its coordinates w (x = x0 + N w), and a piece
        minus a region is split only along the region's facets within it (:func:`piece_minus`):
        splitting along all its rows made mostly empty parts, each an LP, where a facet has tens of
        neighbours.

        A piece that comes back whole (its Chebyshev centre seen before on this facet) lies in front of
        a gap thinner than the tolerances: a region beyond it thinner than tol.MIN_RADIUS, rejected as
        lower-dimensional, or a thin one that the QP just beyond does not name (its active set is
        decided to tolerances coarser than the gap), so that the region found beyond touches the piece
        only along a lower-dimensional set. Such a piece is covered as the coverage certificate covers
        one (:meth:`_cover_remainder`); what even that leaves, and a piece given up (no region found
        beyond, or too many pieces), is checked once more against the finished partition
        (:meth:`_settle_deferred`), and only what fails there is unresolved."""
        normal, offset = cand.G[f], cand.g[f]
        x0, N = polytope.hyperplane_basis(normal, offset)
        others = np.arange(len(cand.g)) != f
        facet = _on_plane(cand.G[others], cand.g[others], x0, N)
        pieces = [] if facet is None else [facet]
        found, seen, beyond = [], set(), []
        self.fallbacks += 1
        while pieces:
            A, b = piece = pieces.pop()
            w, radius = chebyshev(self.lp, A, b, threshold=tol.COVERAGE)
            if w is None or radius < tol.COVERAGE:
                continue
            center = x0 + N @ w
            spot = tuple(np.round(center / tol.MIN_RADIUS).astype(np.int64))
            if len(seen) > _MAX_PIECES:                     # too many pieces: the rest for later
                self.deferred.append((piece, normal, offset, x0, N))
                continue
            if spot in seen:                                # no progress on this piece
                left = self._cover_remainder(self.lp, piece, beyond, normal, offset, x0, N)
                self.deferred.extend((part, normal, offset, x0, N) for part in left)
                continue
            seen.add(spot)
            depth = self._feasible_depth(center, normal)
            if depth <= tol.DEPTH:
                # infeasible just beyond: the facet is taken to bound Theta_f, a candidate row (partition)
                self.boundary_at_points.append(np.append(normal, offset))
                return tuple(found)
            nb = self._step_across(center, normal, offset, depth, radius)
            if nb is None:
                self.deferred.append((piece, normal, offset, x0, N))
                continue
            idx = self.add(nb)
            if idx not in found:
                found.append(idx)
                beyond.append(nb)
            away = ~same_hyperplane(nb.G, nb.g, -normal, -offset)    # nb's facet on the plane is not one
            on = _on_plane(nb.G[away], nb.g[away], x0, N)
            pieces.extend([piece] if on is None else piece_minus(self.lp, A, b, *on))
        return tuple(found)

    @staticmethod
    def _cover_remainder(lp, piece, beyond, normal, offset, x0, N):
        """The parts of a facet piece that the exact cover left whole outside the regions found beyond
        the facet, removed as the coverage certificate removes them (coverage._minus): relaxed by
        tol.COVER_SLACK, their facets within tol.COVER_OFFSET of the facet's hyperplane not cutting
        (:func:`_relaxed_minus`)."""
        return _minus_relaxed(lp, [piece], [(nb.G, nb.g) for nb in beyond], normal, offset, x0, N)

    def _settle_deferred(self, G, g, bounds, centers):
        """The facet pieces that :meth:`cover_facet` left (``self.deferred``), checked against the
        finished partition (all regions' rows G t <= g, region r's bounds[r]:bounds[r + 1], a point
        inside each at ``centers``) as the coverage certificate checks a piece: from its Chebyshev
        centre p, every region that holds a point p + h normal (h = 1e-9, 1e-8, 1e-7) to
        tol.COVER_SLACK, and is not on the facet's side (no facet on its hyperplane with its
        orientation), is removed relaxed (:func:`_relaxed_minus`); where none removes anything, an LP
        says whether the QP is infeasible beyond (the piece bounds Theta_f). Counts in
        ``self.unresolved`` the pieces that none covers and whose centre comes back (no progress). The
        points are located as the certificate locates them (:class:`RegionIndex`); from
        _INDEXED_PIECES pieces by a tree of the regions' proved boxes (a product of every row with the
        points took about 4 h for the 89,767 pieces left on pop_mpqp1_051's 972,115 regions)."""
        if not self.deferred:
            return
        assert tol.COVER_SLACK == tol.LOCATE            # the index locates to LOCATE
        index = RegionIndex(G, g, bounds, centers,
                            boxes_from=INDEX_MIN if len(self.deferred) >= _INDEXED_PIECES else np.inf)
        nonempty = bounds[1:] > bounds[:-1]
        steps = np.array([1e-9, 1e-8, 1e-7])
        started = last_report = time.perf_counter()
        for done, (piece, normal, offset, x0, N) in enumerate(self.deferred):
            now = time.perf_counter()
            if self.progress is not None and now - last_report > 1.0:      # minutes on 10^6 regions
                last_report = now
                self.progress({"regions": len(bounds) - 1, "frontier": 0, "lps": self.lp.count,
                               "checking": "the facet pieces left", "done": done, "total": len(self.deferred),
                               "elapsed": now - started})
            pieces, seen = [piece], set()
            while pieces:
                A, b = pieces.pop()
                w, radius = chebyshev(self.lp, A, b, threshold=tol.COVERAGE)
                if w is None or radius < tol.COVERAGE:
                    continue
                center = x0 + N @ w
                spot = tuple(np.round(center / tol.MIN_RADIUS).astype(np.int64))
                if spot in seen or len(seen) > _MAX_PIECES:
                    self.unresolved += 1
                    continue
                seen.add(spot)
                holding = [r for r in index.holding_any(center + steps[:, None] * normal) if nonempty[r]]
                beyond = [(G[bounds[r]:bounds[r + 1]], g[bounds[r]:bounds[r + 1]]) for r in holding]
                beyond = [(Gr, gr) for Gr, gr in beyond         # not those on the facet's side
                          if not np.any(same_hyperplane(Gr, gr, normal, offset, tol.COVER_OFFSET))]
                parts = _minus_relaxed(self.lp, [(A, b)], beyond, normal, offset, x0, N)
                if len(parts) == 1 and parts[0][0] is A:    # nothing removed: bounds Theta_f, or not covered
                    if self._feasible_depth(center, normal) <= tol.DEPTH:
                        self.boundary_at_points.append(np.append(normal, offset))
                    else:
                        self.unresolved += 1
                    continue
                pieces.extend(parts)

    def _feasible_depth(self, center, normal, cap=1e-3):
        """How far beyond ``center`` along ``normal`` (up to cap) the QP stays feasible (LP), or a lower
        bound of at least 2 STEP: the caller steps min(STEP, depth / 2) and tests depth <= DEPTH, so
        beyond 2 STEP a feasible point of DAQP's decides as HiGHS's exact optimum would."""
        nz = self.M.shape[1]
        Dn = self.D @ normal
        inside = np.abs(normal) > 0
        A_ub = np.vstack([np.hstack([self.M, -Dn[:, None]]),
                          np.hstack([np.zeros((inside.sum(), nz)), normal[inside, None]]),
                          np.hstack([np.zeros((inside.sum(), nz)), -normal[inside, None]]),
                          -np.eye(1, nz + 1, nz)])
        b_ub = np.concatenate([self.d + self.D @ center, 1 - center[inside], 1 + center[inside], [0.0]])
        c = np.zeros(nz + 1)
        c[-1] = -1.0
        x = self.lp.solve(c, A_ub, b_ub, upper=cap)
        if x is None or x[-1] < 2 * tol.STEP:
            x = self.lp.solve(c, A_ub, b_ub, upper=cap, exact=True)
        return 0.0 if x is None else float(x[-1])

    def _step_across(self, center, normal, offset, depth, radius, touch=tol.ACTIVE):
        """A region just beyond the piece (Chebyshev ball center, radius, in the facet hyperplane)
        that contains a point p of it: the QP's active set at p + step * normal, for p the centre or,
        if a ridge of the neighbours passes close to it, random points of the ball; the step shrinks
        until the region found touches p (to ``touch``)."""
        bases = [center] + [center + 0.5 * radius * self._tangent(normal) for _ in range(4)]
        for p in bases:
            step = min(tol.STEP, 0.5 * depth)
            while step >= tol.MIN_STEP:
                nb = self.region_at(p + step * normal)
                if nb is not None and np.max(nb.G @ p - nb.g) <= touch:
                    return nb
                step *= 0.1
        return None

    def _tangent(self, normal):
        """A random unit vector orthogonal to normal (seeded: the enumeration is deterministic)."""
        w = self.rng.standard_normal(self.n)
        w -= (w @ normal) * normal
        return w / max(np.linalg.norm(w), 1e-300)

    # -- the result, back in theta ----------------------------------------------------------------------

    def rejected_count(self):
        return len(self.rejected)

    def close(self):
        """Release what the enumeration holds outside Python (nothing here)."""

    def stacked(self):
        """The regions found, stacked: their facets G t <= g (region r's rows bounds[r]:bounds[r + 1]),
        laws z = Kz t + kz, Chebyshev centres and radii, active sets and each facet's neighbours (Ragged)."""
        regions = self.regions
        bounds = np.cumsum([0] + [len(cand.g) for cand in regions])
        return (np.vstack([cand.G for cand in regions]), np.concatenate([cand.g for cand in regions]), bounds,
                np.array([cand.Kz for cand in regions]), np.array([cand.kz for cand in regions]),
                np.array([cand.center for cand in regions]), np.array([cand.radius for cand in regions]),
                Ragged.of([cand.active for cand in regions]), Ragged.of([nb for nbs in self.neighbours for nb in nbs]))

    def partition(self, elapsed) -> Partition:
        p, c, s = self.problem, self.c, self.s
        G, g, bounds, Kz, kz, centers, radii, actives, neighbours = self.stacked()
        self._settle_deferred(G, g, bounds, centers)
        E, e = _to_theta(G, g, c, s, overwrite=True)          # all regions' rows at once
        K = np.divide(Kz, s, out=Kz)                          # z = Kz t + kz,  t = (theta - c) / s
        regions = Regions(E, e, bounds, K, kz - np.einsum("rij,j->ri", K, c), c + s * centers, radii, actives,
                          neighbours)
        box = np.hstack([self.box[0], np.ones((2 * self.n, 1))])
        at_points = np.unique(np.reshape(self.boundary_at_points, (-1, self.n + 1)), axis=0)
        at_points = at_points[[self._bounds_theta_f(row) for row in at_points]]
        # [G | g | 0] for the certified facets, [G | g | 1] for the rest; unique (facets are found once
        # from each region beside them) sorts a certified row before its copy
        certified = np.vstack(self.boundary + [np.empty((0, self.n + 1))])
        rows = _unique_rows(np.block([[certified, np.zeros((len(certified), 1))],
                                      [np.vstack([at_points, box]), np.ones((len(at_points) + 2 * self.n, 1))]]))
        if len(rows) > 256:
            # Per normal (to SAME_HYPERPLANE) only the tightest row, the representative group_parallel
            # takes, before it groups what is left (there may be tens of thousands of rows).
            order = np.argsort(rows[:, -2], kind="stable")
            rows = rows[np.sort(order[np.unique(np.round(rows[order, :-2] / tol.SAME_HYPERPLANE), axis=0,
                                                return_index=True)[1]])]
        groups = group_parallel(rows[:, :-2], rows[:, -2])
        reps = np.array([grp[0] for grp in groups], dtype=int)
        Gf, gf = rows[reps, :-2], rows[reps, -2]
        center, _ = chebyshev(self.lp, Gf, gf)
        keep = minimal_form(self.lp, Gf, gf, center, in_box=True, facets=rows[reps, -1] == 0.0)
        feasible = _to_theta(Gf[keep], gf[keep], c, s)
        stats = {"regions": len(regions), "lps": self.lp.count, "exact_lps": self.lp.exact,
                 "qps": self.qp_count, "fallback_facets": self.fallbacks, "unresolved_pieces": self.unresolved,
                 "rejected_active_sets": self.rejected_count(), "time": elapsed}
        return Partition(problem=p, regions=regions, feasible_set=feasible, stats=stats)

    @functools.cached_property
    def _lifted(self):
        """The QP's feasible (v, t) in the box, M v - D t <= d and |t| <= 1: (rows, offsets); Theta_f
        is its projection on t."""
        n, nz = self.n, self.M.shape[1]
        return (np.vstack([np.hstack([self.M, -self.D]), np.hstack([np.zeros((2 * n, nz)), self.box[0]])]),
                np.concatenate([self.d, np.ones(2 * n)]))

    def _bounds_theta_f(self, row):
        """Whether G t <= g (row [G, g]) holds on all of Theta_f, to DEPTH: max G t over the QP's
        feasible (v, t) in the box, one exact LP."""
        n, nz = self.n, self.M.shape[1]
        x = self.lp.solve(np.concatenate([np.zeros(nz), -row[:n]]), *self._lifted, exact=True)
        return x is not None and row[:n] @ x[nz:] <= row[n] + tol.DEPTH


class _CompiledEnumerator(_Enumerator):
    """The enumerator with its exploration in C (_explore.c: run, cross, _entering, _steps, _reverse,
    _known_or_new and add, one for one; the same regions in the same order), where the kernel is built.
    Per region the Python loop cost several times the kernel's region itself. The C calls back here for
    a region whose ball or minimal form the kernel leaves, a facet covered point-wise and an exchange's
    piece it leaves: a few in 10^3."""

    def __init__(self, problem: MPQP, max_regions, progress, jobs=1):
        super().__init__(problem, max_regions, progress)
        self.explorer = Explorer(polytope.KERNEL, self.kernel, max_regions, WINNER_MARGIN, SAME_CLOSE,
                                 self._finish, self._cover, self._width, self._over_budget, threads=jobs)
        self._stored: dict[int, StoredRegion] = {}

    def _known_or_new(self, key):
        return self._region_by_id(self.explorer.lookup(key))

    def _region_by_id(self, id):
        if id < 0:
            return None
        if id not in self._stored:
            self._stored[id] = self.explorer.region(id)
        return self._stored[id]

    def add(self, cand) -> int:
        return self.explorer.add(cand.id)

    def run(self):
        started = last_report = time.perf_counter()
        self.add(self.first_region())
        state = self.explorer.state
        while not self.explorer.explore(64):             # regions crossed between progress reports
            last_report = self._report(started, last_report, state.order.n, state.order.n - state.head,
                                       self.lp.count + state.lps)
        self.lp.count += state.lps
        self.boundary.extend(_unique_rows(rows) for rows in self.explorer.boundary())
        return time.perf_counter() - started

    def stacked(self):
        return self.explorer.stacked()

    def rejected_count(self):
        return self.explorer.state.rejected

    def close(self):
        self.explorer.close()

    def _finish(self, key, status):
        """A region critical_region left to the Python, stored: its id, or -1 if it has none."""
        cand = self._kernel_result(key, status)
        if cand is None:
            return -1
        if cand.outside is None:
            cand.span(self.M)
        return self.explorer.store(key, cand.G, cand.g, cand.tags, cand.outside, cand.alpha, cand.lam,
                                   cand.center, cand.radius, cand.Kz, cand.kz)

    def _cover(self, r, f):
        for found in self.cover_facet(self._region_by_id(self.explorer.order(r)), f):
            self.explorer.push(found)

    def _width(self, id, f, ratios, k):
        return self._piece_has_width(self._region_by_id(id), f, ratios, k)


def _kernel_fits(problem: MPQP):
    """Whether the compiled kernel is built and takes the problem's sizes (n_z and n_theta + 1)."""
    kernel = polytope.KERNEL
    return kernel is not None and max(problem.n_z, problem.n_theta + 1) <= kernel.max_n


def finish_region(kernel: RegionKernel, lp: LPCounter, key, status) -> _Candidate | None:
    """The _Candidate (or None) of ``key`` from ``kernel``'s buffers after its critical_region call of
    that status (REGION_OK, or one the Python finishes: REGION_BALL, REGION_ROW: the Chebyshev ball or the
    minimal form by ``lp``). A function of the set and the problem (empc.mpqp.distributed runs it on
    the workers)."""
    out = kernel.out
    k, nv, n1 = len(key), kernel.nv, kernel.n + 1
    basis = kernel.Qt[:k * nv].reshape(k, nv).copy(), kernel.W[:k * nv].reshape(k, nv).copy()
    lam = kernel.lam[:k * n1].reshape(k, n1).copy()
    if status == REGION_OK:                         # the facets, compact, with their steps
        nf = out.facets
        G, g, center, radius = kernel.Gf[:nf].copy(), kernel.gf[:nf].copy(), kernel.center.copy(), out.radius
        tags = _tags(kernel.fstart[:nf + 1], kernel.fkind, kernel.findex, range(nf))
    else:                                           # the ball or a row by the Python, from the reps
        G, g = kernel.G[:out.reps], kernel.g[:out.reps]
        if status == REGION_BALL:
            center, radius = chebyshev(lp, G, g)
            if center is None or radius < tol.MIN_RADIUS:
                return None
        else:
            center, radius = kernel.center.copy(), out.radius
        facets = minimal_form(lp, G, g, center, in_box=True)
        tags = _tags(kernel.start[:out.reps + 1], kernel.kind, kernel.index, facets.tolist())
        G, g = G[facets], g[facets]
    cand = _Candidate(key, G, g, tags, lam, basis, kernel.Kz.copy(), kernel.kz.copy(), center, radius)
    if status == REGION_OK:
        cand.outside = kernel.outside[:len(g)].tolist()
        cand.alpha = kernel.alpha[:len(g) * k].reshape(len(g), k).copy()
    return cand


def _on_plane(G, g, x0, N):
    """{G x <= g} on the hyperplane x = x0 + N w: unit-norm rows in w (rows parallel to the plane are
    constant there and dropped), or None when one of those is violated (no point on the plane)."""
    A, b = G @ N, g - G @ x0
    normal = normalise(A, b)
    return None if normal is None else normal[:2]


def piece_minus(lp: LPCounter, A, b, C, c):
    """The parts of the bounded {A w <= b} outside {C w <= c} (unit-norm rows), cut only along the
    facets of the intersection that are C's (its minimal form): part k is {A w <= b, C_j w <= c_j for
    the cuts j before k, C_k w >= c_k}, which holds a ball unless a row of A shares C_k's hyperplane
    (then it is not made). C's other rows would give empty parts, most of them at facets with tens of
    neighbours. If the two meet in no ball, the set is returned whole."""
    if not len(c):                          # C is everything (on a 0-dimensional plane, always)
        return []
    rows, offsets = np.vstack([A, C]), np.concatenate([b, c])
    groups = group_parallel(rows, offsets)
    reps = np.array([grp[0] for grp in groups], dtype=int)
    w, radius = chebyshev(lp, rows[reps], offsets[reps])
    if w is None or radius < tol.MIN_RADIUS:
        return [(A, b)]
    # only C's rows (alone on their hyperplane) are decided: A's, facets or not, bound the set as they are
    ours = [all(r >= len(b) for r in grp[1]) for grp in groups]
    facets = minimal_form(lp, rows[reps], offsets[reps], w, facets=np.logical_not(ours))
    cuts = [reps[k] - len(b) for k in facets.tolist() if ours[k]]
    return [(np.vstack([A, C[cuts[:i]], -C[q:q + 1]]), np.concatenate([b, c[cuts[:i]], -c[q:q + 1]]))
            for i, q in enumerate(cuts)]


def _minus_relaxed(lp: LPCounter, pieces, regions, normal, offset, x0, N):
    """The parts of facet pieces (on the hyperplane normal't = offset, x = x0 + N w) outside regions
    (G, g), each removed relaxed (:func:`_relaxed_minus`) from the parts the ones before left; parts
    without a ball of radius tol.COVERAGE are dropped after each (they are not examined, as by the
    coverage certificate), or the parts multiply (by tens of times on facets cut by many regions)."""
    for G, g in regions:
        cut = []
        for piece in pieces:
            parts = _relaxed_minus(lp, *piece, G, g, normal, offset, x0, N)
            if len(parts) == 1 and parts[0][0] is piece[0]:
                cut.append(piece)                   # untouched: its ball was checked before
                continue
            cut.extend(part for part in parts if chebyshev(lp, *part, threshold=tol.COVERAGE)[1] >= tol.COVERAGE)
        pieces = cut
    return pieces


def _relaxed_minus(lp: LPCounter, A, b, G, g, normal, offset, x0, N):
    """The parts of the piece {A w <= b} (on the hyperplane normal't = offset, x = x0 + N w) outside
    the region {G t <= g} relaxed by tol.COVER_SLACK, as the coverage certificate removes a region from
    a piece (coverage._minus): the region's facets within tol.COVER_OFFSET of the hyperplane (facing the
    piece) do not cut. :func:`piece_minus` makes the parts."""
    away = ~same_hyperplane(G, g, -normal, -offset, tol.COVER_OFFSET)
    on = _on_plane(G[away], g[away] + tol.COVER_SLACK, x0, N)
    return [(A, b)] if on is None else piece_minus(lp, A, b, *on)


def _tags(start, kind, index, rows):
    """The tags (kind, index) of ``rows`` from the kernel's compressed lists (row r's at
    start[r]:start[r + 1])."""
    start = start.tolist()
    tagged = list(zip(kind[:start[-1]].tolist(), index[:start[-1]].tolist()))
    return [tuple(tagged[start[r]:start[r + 1]]) for r in rows]


def _qr(A):
    """Economic QR of a tall (m, k) matrix by LAPACK directly (scipy.linalg.qr costs ~10x more on
    these sizes)."""
    factors, tau = lapack.dgeqrf(A)[:2]
    k = A.shape[1]
    return lapack.dorgqr(factors, tau)[0][:, :k], np.where(_below_diagonal(k), 0.0, factors[:k])


@functools.cache
def _below_diagonal(k):
    return np.tri(k, k, -1, dtype=bool)


def _unique_rows(X):
    """np.unique(X, axis=0) (-0.0 taken as 0.0): the rows sorted, after a first pass that keeps one row of
    each equal hash of its bits, once checked equal to the rest. The rows bounding Theta_f repeat from
    each region beside them (millions of rows, thousands distinct, where np.unique alone is slow)."""
    X = X + 0.0
    h = np.zeros(len(X), dtype=np.uint64)
    for column in X.T:                  # a word at a time: multiply by the golden ratio's bits, fold down
        h = (h ^ np.ascontiguousarray(column).view(np.uint64)) * np.uint64(0x9E3779B97F4A7C15)
        h ^= h >> np.uint64(31)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    if np.array_equal(X[first][inverse], X):
        X = X[first]
    return np.unique(X, axis=0)


def _to_theta(G, g, c, s, overwrite=False, block=1 << 16):
    """Half-spaces G t <= g with t = (theta - c) / s, as unit-norm rows E theta <= e; with overwrite, in
    G and g. The norms by blocks of rows and the divisions in place (tens of millions of rows fit in
    memory), the same values."""
    E = np.divide(G, s, out=G if overwrite else None)
    e = np.add(g, E @ c, out=g if overwrite else None)
    norms = np.empty(len(E))
    for i in range(0, len(E), block):
        norms[i:i + block] = np.linalg.norm(E[i:i + block], axis=1)
    E /= norms[:, None]
    e /= norms
    return E, e


def solve_mpqp(problem: MPQP, *, max_regions: int = 100_000, progress=None, jobs: int = 1,
               client=None) -> Partition:
    """Explicit solution of an mpQP: its critical regions over the feasible part of the box.

    Parameters
    ----------
    problem : MPQP
    max_regions : int
        Stop with :class:`~empc.errors.BudgetError` beyond this many regions.
    progress : callable or True, optional
        Called about once a second with a dict (regions, frontier, lps, elapsed); True prints a line
        to stderr.
    jobs : int
        Threads computing critical regions (the compiled exploration's worker threads, ahead of its
        loop; the Python exploration uses one). The partition is the same for any number.
    client : dask.distributed.Client, optional
        Compute the critical regions ahead of the exploration on this Dask cluster, in batches of
        active sets (:mod:`empc.mpqp.distributed`; ``jobs`` is then unused): the same partition, and
        ``stats["cluster"]`` says what the cluster did. Needs the ``dask`` extra.

    Returns
    -------
    Partition
        Regions in minimal form with laws, active sets and neighbours; ``stats`` holds regions, LPs,
        QPs, LPs decided by HiGHS (exact_lps), facets resolved point-wise, and the time in seconds.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    if progress is True:
        progress = _print_progress
    with one_blas_thread(), _without_cyclic_gc():
        compiled = COMPILED_EXPLORATION and _kernel_fits(problem)
        if client is not None:
            from empc.mpqp.distributed import dask_enumerator
            enumerator = dask_enumerator(problem, max_regions, progress, client)
        else:
            enumerator = (_CompiledEnumerator(problem, max_regions, progress, jobs) if compiled else
                          _Enumerator(problem, max_regions, progress))
        try:
            return enumerator.partition(enumerator.run())
        finally:
            enumerator.close()


@contextlib.contextmanager
def _without_cyclic_gc():
    """Python's cyclic garbage collector paused: the enumeration's few reference cycles (the enumerator
    and its explorer's callbacks) wait until after, and its millions of tuples and arrays (the regions'
    neighbours, the callbacks' candidates) no longer make each full collection walk them all.
    Process-wide, as the collector
    is: other threads' cycles wait too, until the enumeration returns."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _print_progress(info):
    if "checking" in info:          # the last check of the facet pieces left (_settle_deferred)
        done, total, elapsed = info["done"], info["total"], info["elapsed"]
        left = f", about {elapsed * (total - done) / done:.0f} s left" if done else ""
        print(f"  {info['regions']} regions, checking {info['checking']}: {done} of {total}{left}, {elapsed:.1f} s",
              file=sys.stderr, flush=True)
        return
    print(f"  {info['regions']} regions, frontier {info['frontier']}, {info['lps']} LPs, "
          f"{info['elapsed']:.1f} s", file=sys.stderr, flush=True)
