"""An exact coverage check of a partition over Theta_f (docs/design.md: the regions cover Theta_f, no hole).

Since the regions are closed and Theta_f is convex, a hole (an open set of Theta_f that no region
covers) is bordered by facets of regions. So it suffices that every facet F of every region R, on the
hyperplane n't = g (scaled parameters t in [-1, 1]^n), is covered from the far side: each point of F
lies in a region R' != R, or no feasible parameter lies beyond it.

For one facet, the uncovered pieces of F start as F itself (polytopes inside the hyperplane). Each
region R' found beyond a piece is removed from it: the piece minus R' is one piece per facet of R'
(Chebyshev LPs inside the hyperplane drop the empty ones). R' is taken relaxed by ``tol.COVER_SLACK``,
and along F's normal n by ``tol.COVER_OFFSET`` (each row by COVER_OFFSET times its component against n:
a point y counts as in R' when each row of R' holds somewhere on the segment from y to
y + COVER_OFFSET n), and a facet of R' that is F's hyperplane to within ``tol.COVER_OFFSET`` is not used
to cut: facets computed from different active sets agree only to rounding, so a gap thinner than
COVER_OFFSET along the normal is not a hole. Regions are tried in this order: the
enumerator's neighbours across F, then any region containing a point just beyond a piece's Chebyshev
centre (point location, independent of the enumerator), which is then removed at once from every
pending piece whose ball it may meet (else it is found again beyond each of them, and they are cut
further meanwhile: on pop_mpqp1_007 one region was found 14,131 times); a listed neighbour that meets a piece in no
ball wider than ``tol.COVERAGE`` leaves it whole (cut by its rows, the piece would only be sliced, and
slices multiply over the thin regions that touch a facet along its ridges). A piece that none covers is
decided by an LP: the largest ball of its points beyond which the QP stays feasible (to ``tol.DEPTH``).
None wider than ``tol.COVERAGE``: the piece bounds Theta_f (or Theta_f's boundary crosses it). Otherwise
a point beyond that ball's centre (at least ``tol.DEPTH`` beyond, where the LP proved the QP feasible) is
located: a new region covers it, or it is a hole (confirmed by the online QP).

Two paths decide a facet, by this rule:

- the fast one, in C and in batch (``cover_facets`` in native/cover.c), on F within the box [-1, 1]^n: the
  enumerator's neighbours in their order, then regions located beyond a piece's centre (first among
  the neighbours of the regions already removed, then all), only regions whose Chebyshev centre lies
  beyond F (so that one holding a piece covers the side beyond it, not just the piece). Each step that drops something is proved,
  not taken from an LP's answer: a row of R' is passed over (it does not cut the piece) only on a bound
  from one row of the piece or of the box (the common facet, whose one neighbour continues R's rows
  across it, needs no LP but the ball of F) or from the Farkas multipliers of an LP over the piece, and
  a part is dropped only when the multipliers of its ball LP prove its inscribed ball at most
  ``tol.COVERAGE`` (bounds computed in floating point in the hyperplane's orthonormal coordinates,
  rounding ~1e-15 against ``tol.COVER_SLACK`` = 1e-8). A facet it empties is covered in the sense
  above. What it does not settle goes to the thorough path: a piece beyond which no region is found
  (on Theta_f's boundary, or a hole: only the QP tells), an LP that stops or whose multipliers prove
  nothing, more than ``_C_MAX_PIECES`` pieces, a 1-parameter problem, no compiled kernel;
- the thorough one, in Python: the loop above from the start (the certificate of before, LPs by
  DAQP or HiGHS taken as they answer, Qhull vertices of R dropping the rows of R' that all of F's
  vertices satisfy), which alone reports holes and 'undecided'. Its point location, a test of every
  region in C, is most of its time on a large partition (88 % on the cart-pole at Nu = 30); from
  ``INDEX_MIN`` regions it tests only the regions whose bounding boxes (proved by LPs, once) may hold
  the point, which gives the same regions in the same order (empc/mpqp/region_index.py).

Facets on a hyperplane of Theta_f's H-representation (to ``SAME_CLOSE``) bound Theta_f and are not
examined. ``thorough=True`` sends every other facet to the thorough path (for comparison). A failure
is reported by the thorough path, at the first failing facet in (region, row) order, so the report does
not depend on ``jobs``, nor on a Dask cluster's workers: with ``client`` both paths' facets are tasks
(empc.mpqp.distributed), and each facet's work and LP count are its own (its LPs cold, its region's
vertices, cached for its region's other facets, charged to every facet that uses them). The fast path
settles a facet only on proofs: never one a hole (wider than the tolerances below) borders, but possibly
one the thorough path reports 'undecided' (past its pieces, or misled by an LP answer). On the
partitions of tests/test_coverage.py (and their holed copies) the two give the same reports; on
benchmarks/coverage.py's the same verdicts.

What is certified: every facet piece with an inscribed ball of radius > ``tol.COVERAGE`` (of points
beyond which Theta_f reaches ``tol.DEPTH``) is covered, in the relaxed sense above.
So no hole of Theta_f is wider than about ``tol.COVER_OFFSET`` (scaled units).
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import QhullError

from empc import tolerances as tol
from empc.blas import one_blas_thread
from empc.mpqp.kernel import KERNEL
from empc.mpqp.polytope import SAME_CLOSE, LPCounter, chebyshev, hyperplane_basis, row_norms, same_hyperplane, vertices
from empc.mpqp.qp import solve_qp
from empc.mpqp.region_index import RegionIndex

_MAX_PIECES = 5000     # pieces of one facet examined before the facet is reported as undecided
_C_MAX_PIECES = 20000  # pieces of one facet the C examines before it leaves the facet to the Python
_CHUNK = 16384         # facets per batch of the fast path (between progress reports)


class _Scaled:
    """The partition in t = (theta - c) / s: unit-norm region rows (stacked, region i rows
    ``starts[i]:ends[i]``), their centres and facets' neighbours, and the mpQP constraints; regions'
    vertices computed when first asked for. Pickled without its caches (scattered to Dask workers) and
    without the laws, which the certificate does not read."""

    def __init__(self, partition):
        p = partition.problem
        self.problem = p
        self.c, self.s = 0.5 * (p.ub + p.lb), 0.5 * (p.ub - p.lb)
        regions = partition.regions
        self.E, self.e = _scaled_rows(regions.E, regions.e, self.c, self.s)
        self.offsets = np.asarray(regions.offsets)
        self.starts, self.ends = self.offsets[:-1], self.offsets[1:]
        self.centers, self.neighbours = regions.centers, regions.neighbours
        self.boundary = _scaled_rows(*partition.feasible_set, self.c, self.s)
        self.A, self.b, self.B = p.A, p.b + p.B @ self.c, p.B * self.s      # A z <= b + B t
        # the point location (its boxes built at their first use; pickled without them)
        self.index = RegionIndex(self.E, self.e, self.offsets, (self.centers - self.c) / self.s)
        self._caches()

    def _caches(self):
        self._vertices = {}                  # region: (its vertices or None, the LPs they cost)

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_vertices"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._caches()

    def boxes(self):
        return self.index.boxes()

    def rows(self, i):
        a, b = self.starts[i], self.ends[i]
        return self.E[a:b], self.e[a:b]

    def vertices(self, lp, i):
        """Region i's vertices (None when Qhull cannot compute them), their LPs counted on ``lp`` at
        every call as if computed then: so a facet's count does not depend on the facets before it."""
        if i not in self._vertices:
            G, g = self.rows(i)
            center = (self.centers[i] - self.c) / self.s
            counter = LPCounter(warm=False)
            self._vertices[i] = _checked_vertices(counter, G, g, center), counter.count
        V, cost = self._vertices[i]
        lp.count += cost
        return V

    def theta(self, t):
        return self.c + self.s * t

    def containing(self, t):
        """Indices of the regions that contain t (to ``tol.LOCATE``), deepest first
        (:class:`~empc.mpqp.region_index.RegionIndex`)."""
        return self.index.containing(t)


def _scaled_rows(E, e, c, s):
    """Half-spaces E theta <= e as unit-norm rows G t <= h with theta = c + s t (polytope.to_scaled, all
    rows at once)."""
    G = E * s
    h = e - E @ c
    norms = np.sqrt(np.einsum("ij,ij->i", G, G))
    return G / norms[:, None], h / norms


def _on_boundary(scaled: _Scaled):
    """Which rows lie on a hyperplane of Theta_f's H-representation (same_hyperplane, same orientation)."""
    E, e = scaled.E, scaled.e
    on = np.zeros(len(e), dtype=bool)
    order = np.argsort(e, kind="stable")
    sorted_e = e[order]
    for normal, offset in zip(*scaled.boundary):
        lo = np.searchsorted(sorted_e, offset - SAME_CLOSE, side="left")
        hi = np.searchsorted(sorted_e, offset + SAME_CLOSE, side="right")
        if hi > lo:
            rows = order[lo:hi]
            rows = rows[np.abs(e[rows] - offset) <= SAME_CLOSE]
            on[rows[np.max(np.abs(E[rows] - normal), axis=1) <= SAME_CLOSE]] = True
    return on


def certify_coverage(partition, progress=None, jobs=1, thorough=False, client=None) -> dict:
    """Check every facet of every region. Returns ``{"coverage": "certified", "facets": ..., "lps": ...}``
    or, at the first failure, ``{"coverage": "hole" | "undecided", "region": i, "facet": f,
    "point": theta, ...}`` (a hole: the QP is feasible at ``point`` and no region contains it).
    ``jobs`` threads share the fast path (the same result for any number); with ``client`` (a
    dask.distributed Client) both paths' facets are decided on the cluster instead, in tasks of
    independent facets (the same result). ``thorough`` sends every facet to the thorough path.
    ``progress(done, total)`` is called with regions done."""
    lp = LPCounter(warm=False)     # each LP alone: the thorough path's answers do not depend on the path
    with one_blas_thread():
        scaled = _Scaled(partition)
        regions = partition.regions
        total = len(regions)
        owner = np.repeat(np.arange(total), np.diff(regions.offsets))
        settled = _on_boundary(scaled)
        fast_lps = np.zeros(len(settled), dtype=np.int64)
        fast = KERNEL is not None and not thorough and partition.problem.lb.size >= 2
        if client is not None:
            return _certify_on_dask(client, scaled, owner, settled, fast_lps, fast, progress)
        arrays = _fast_arrays(scaled) if fast else None
        pool = ThreadPoolExecutor(jobs) if fast and jobs > 1 else None
        try:
            a = 0
            while a < len(settled):
                b = min(a + _CHUNK, len(settled))
                if b < len(settled):             # whole regions only
                    b = int(regions.offsets[owner[b]])
                    if b <= a:
                        b = int(regions.offsets[owner[a] + 1])
                if fast:
                    rows = a + np.flatnonzero(~settled[a:b])
                    verdict, lps = _fast(arrays, rows, owner, pool, jobs)
                    settled[rows[verdict == 0]] = True
                    fast_lps[rows] = lps
                for f in (a + np.flatnonzero(~settled[a:b])).tolist():
                    verdict, _ = thorough_verdict(scaled, lp, int(owner[f]), f)
                    if verdict is not None:
                        return _failure(scaled, owner, f, verdict, int(fast_lps[:f + 1].sum()) + lp.count)
                if progress is not None and b > a:
                    progress(int(owner[b - 1]) + 1, total)
                a = b
        finally:
            if pool is not None:
                pool.shutdown()
    return {"coverage": "certified", "facets": len(settled), "lps": int(fast_lps.sum()) + lp.count}


def thorough_verdict(scaled: _Scaled, lp: LPCounter, i, f):
    """The thorough path on facet row f (of region i): (None or (kind, point t), the LPs it took). The
    facet's work depends on no other facet's (its LPs cold, its region's vertices charged to it even
    when cached), so its count is the same wherever it runs."""
    count = lp.count
    verdict = _facet(scaled, lp, i, f - int(scaled.starts[i]))
    return verdict, lp.count - count


def thorough_verdicts(scaled: _Scaled, rows, region):
    """:func:`thorough_verdict` of facet rows ``rows`` of regions ``region`` (a Dask task: the facets'
    verdicts, as lists, and their LP counts)."""
    lp = LPCounter(warm=False)
    with one_blas_thread():
        out = [thorough_verdict(scaled, lp, int(i), int(f)) for f, i in zip(np.asarray(rows).tolist(),
                                                                          np.asarray(region).tolist())]
    return [None if v is None else (v[0], np.asarray(v[1]).tolist()) for v, _ in out], [n for _, n in out]


def _failure(scaled, owner, f, verdict, lps):
    i = int(owner[f])
    kind, t = verdict
    return {"coverage": kind, "region": i, "facet": f - int(scaled.starts[i]),
            "point": scaled.theta(np.asarray(t)).tolist(), "facets": f + 1, "lps": lps}


def _certify_on_dask(client, scaled, owner, settled, fast_lps, fast, progress):
    """certify_coverage on the cluster: the fast path's facets, then the thorough path's (each path's
    data scattered once, the facets in tasks), the report that of the first failing facet in row order
    as on one thread."""
    from empc.mpqp.distributed import fast_cover_on_dask, thorough_on_dask

    if fast:
        rows = np.flatnonzero(~settled)
        verdict, lps = fast_cover_on_dask(client, _fast_arrays(scaled), rows, owner)
        settled[rows[verdict[rows] == 0]] = True
        fast_lps[rows] = lps[rows]
    rows = np.flatnonzero(~settled)
    thorough_lps = np.zeros(len(settled), dtype=np.int64)
    report = None if progress is None else (lambda f: progress(int(owner[f]), len(scaled.starts)))
    for f, verdict, lps in thorough_on_dask(client, scaled, rows, owner, report):
        thorough_lps[f] = lps
        if verdict is not None:
            return _failure(scaled, owner, f, verdict, int(fast_lps[:f + 1].sum() + thorough_lps[:f + 1].sum()))
    if progress is not None:
        progress(len(scaled.starts), len(scaled.starts))
    return {"coverage": "certified", "facets": len(settled), "lps": int(fast_lps.sum() + thorough_lps.sum())}


@dataclasses.dataclass(frozen=True)
class FastArrays:
    """What the fast path's cover_facets reads of a partition (scaled): all regions' rows, their
    offsets, each facet's neighbours and the regions' centres."""

    E: np.ndarray
    e: np.ndarray
    offsets: np.ndarray
    row_at: np.ndarray
    row_count: np.ndarray
    values: np.ndarray
    centres: np.ndarray


def _fast_arrays(scaled: _Scaled) -> FastArrays:
    nb = scaled.neighbours
    return FastArrays(np.ascontiguousarray(scaled.E), np.ascontiguousarray(scaled.e),
                      np.ascontiguousarray(scaled.offsets, dtype=np.intc),
                      np.ascontiguousarray(nb.at, dtype=np.intc), np.ascontiguousarray(nb.count, dtype=np.intc),
                      np.ascontiguousarray(nb.values, dtype=np.intc),
                      np.ascontiguousarray((scaled.centers - scaled.c) / scaled.s))


def fast_verdicts(arrays: FastArrays, rows, region):
    """The C's verdicts (0 covered, 1 for the thorough path) and LP counts of facet rows ``rows`` of
    regions ``region``: each facet decided alone, so any split of the rows gives the same."""
    verdict, lps = np.ones(len(rows), dtype=np.uint8), np.zeros(len(rows), dtype=np.intc)
    if not len(rows):
        return verdict, lps
    a = arrays
    facet, region = np.ascontiguousarray(rows, dtype=np.intc), np.ascontiguousarray(region, dtype=np.intc)
    code = KERNEL.lib.cover_facets(a.E.shape[1], a.E.ctypes.data, a.e.ctypes.data, a.offsets.ctypes.data,
                                   len(a.offsets) - 1, a.row_at.ctypes.data, a.row_count.ctypes.data,
                                   a.values.ctypes.data, a.centres.ctypes.data, len(facet), facet.ctypes.data,
                                   region.ctypes.data, tol.COVER_SLACK, tol.COVER_OFFSET, tol.COVERAGE, tol.STEP,
                                   _C_MAX_PIECES, verdict.ctypes.data, lps.ctypes.data)
    if code < 0:
        raise MemoryError("the kernel's cover_facets")
    return verdict, lps


def _fast(arrays: FastArrays, rows, owner, pool, jobs):
    """:func:`fast_verdicts` for facet rows ``rows``, split over ``jobs`` threads."""
    if pool is None or len(rows) < 2 * jobs:
        return fast_verdicts(arrays, rows, owner[rows])
    bounds = np.linspace(0, len(rows), jobs + 1).astype(int)
    parts = [pool.submit(fast_verdicts, arrays, rows[a:b], owner[rows[a:b]]) for a, b in zip(bounds[:-1], bounds[1:])]
    parts = [future.result() for future in parts]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _facet(scaled: _Scaled, lp: LPCounter, i, f):
    """None if facet f of region i is covered from beyond or bounds Theta_f, else (kind, point t)."""
    G, g = scaled.rows(i)
    normal, offset = G[f], g[f]
    others = np.arange(len(g)) != f
    center, radius = chebyshev(lp, G[others], g[others], normal[None], np.array([offset]))
    if center is None or radius <= tol.COVERAGE:
        return None
    pieces = [(G[others], g[others], frozenset([i]), center, radius)]     # rows, offsets, removed, ball
    V = scaled.vertices(lp, i)
    corners = None if V is None else V[np.abs(V @ normal - offset) <= tol.VERTEX]
    if corners is not None and len(corners) < len(normal):
        corners = None
    for j in scaled.neighbours[int(scaled.starts[i]) + f]:
        pieces = [part for piece in pieces for part in _minus(scaled, lp, j, piece, normal, offset, corners, True)]
    located = set()
    for _ in range(_MAX_PIECES):
        if not pieces:
            return None
        piece = pieces.pop()
        center = piece[3]
        j = _region_beyond(scaled, piece[2], center, normal, min(tol.STEP, 0.25 * piece[4]))
        if j is None:
            p, radius = _feasible_ball(scaled, lp, piece[0], piece[1], normal, offset, tol.DEPTH)
            if p is None or radius <= tol.COVERAGE:
                continue               # beyond the piece, Theta_f to depth DEPTH holds no wider ball
            step = min(tol.STEP, 0.25 * radius)
            if step > tol.DEPTH:       # a point feasible further beyond, clear of the regions' tolerances
                q, r = _feasible_ball(scaled, lp, piece[0], piece[1], normal, offset, step)
                p, step = (q, step) if q is not None and r > tol.COVERAGE else (p, tol.DEPTH)
            else:
                step = tol.DEPTH       # where the LP proved the QP feasible (nearer, it may not be)
            j = _region_beyond(scaled, piece[2], p, normal, step)
            if j is None:
                t = p + step * normal                      # feasible, by the LP
                if scaled.containing(t):
                    return "undecided", t       # only regions already removed from the piece hold it
                feasible = solve_qp(scaled.problem, scaled.theta(t))[1] == "optimal"
                return ("hole" if feasible else "undecided"), t
        parts = _minus(scaled, lp, j, piece, normal, offset, corners)
        if j not in located and pieces:    # first found: taken at once from the pending pieces it meets
            located.add(j)
            near = _near(scaled, j, pieces, normal)
            pieces = [part for other, close in zip(pieces, near)
                      for part in (_minus(scaled, lp, j, other, normal, offset, corners, True)
                                   if close and j not in other[2] else [other])]
        pieces.extend(parts)
    return "undecided", center


def _relaxation(G, normal):
    """How far each row of a region (G t <= g, unit norm) is relaxed when it is removed from a facet piece
    on the hyperplane normal't = offset: ``tol.COVER_SLACK``, plus ``tol.COVER_OFFSET`` times the row's
    component against the normal. So a point y of the piece is taken as covered when each row holds at
    some point of the segment from y to y + COVER_OFFSET normal (a gap thinner than COVER_OFFSET along the
    normal, as between F and a facet within COVER_OFFSET of its hyperplane, is not a hole; docs/design.md)."""
    return tol.COVER_SLACK + tol.COVER_OFFSET * np.maximum(0.0, -(G @ normal))


def _near(scaled: _Scaled, j, pieces, normal):
    """Which pieces' inscribed balls region j (relaxed as in :func:`_minus`) may meet: no row of j exceeds
    the ball's radius at its centre. Only an index: a piece left out locates j itself when it comes."""
    G, g = scaled.rows(j)
    g = g + _relaxation(G, normal)
    centres = np.array([piece[3] for piece in pieces])
    radii = np.array([piece[4] for piece in pieces])
    return np.max(centres @ G.T - g, axis=1) <= radii


def _region_beyond(scaled: _Scaled, removed, point, normal, step):
    """A region not in ``removed`` that holds a point beyond ``point`` (steps ``step`` down to 1e-4 of
    it, then the point itself), or None."""
    for h in np.append(step * 10.0 ** -np.arange(5), 0.0):
        found = [k for k in scaled.containing(point + h * normal) if k not in removed]
        if found:
            return found[0]
    return None


def _feasible_ball(scaled: _Scaled, lp: LPCounter, Gp, gp, normal, offset, depth, cap=1.0):
    """The largest ball (in the hyperplane normal't = offset) of the piece's points p with p + depth
    normal feasible (A z <= b + B t, t in the box): its centre and radius, or (None, -inf) when there is
    none. Theta_f's boundary may cross a piece (regions reach past it by rounding): only this part of it
    needs a region beyond, and its centre is a feasible point to look beyond."""
    x0, N = hyperplane_basis(normal, offset)
    G, g = Gp @ N, gp - Gp @ x0
    weights = row_norms(G)
    flat = weights <= tol.ZERO_ROW
    if np.any(g[flat] < -tol.LP):
        return None, -np.inf
    G, g, weights = G[~flat], g[~flat], weights[~flat]
    k, nz = N.shape[1], scaled.A.shape[1]
    t0 = x0 + depth * normal                          # variables (w, z, r): p = x0 + N w
    A_ub = np.vstack([np.hstack([G, np.zeros((len(g), nz)), weights[:, None]]),
                      np.hstack([-scaled.B @ N, scaled.A, np.zeros((len(scaled.b), 1))]),
                      np.hstack([N, np.zeros((len(normal), nz + 1))]),
                      np.hstack([-N, np.zeros((len(normal), nz + 1))])])
    b_ub = np.concatenate([g, scaled.b + scaled.B @ t0, 1.0 - t0, 1.0 + t0])
    c = np.zeros(k + nz + 1)
    c[-1] = -1.0
    x = lp.solve(c, A_ub, b_ub, upper=cap, exact=True)
    if x is None:
        return None, -np.inf
    return x0 + N @ x[:k], float(x[-1])


def _minus(scaled: _Scaled, lp: LPCounter, j, piece, normal, offset, corners, listed=False):
    """The nonempty parts of piece minus (region j relaxed by :func:`_relaxation`) inside the hyperplane
    normal't = offset, one per cutting facet of region j, each as (rows, offsets, removed, centre,
    radius). Region j's facets on the hyperplane (facing the piece) do not cut, nor do those that all
    ``corners`` (the vertices of the whole facet, if known) satisfy. A ``listed`` neighbour (of the
    enumerator's list) that meets the piece in no ball wider than ``tol.COVERAGE`` leaves it whole, not
    marked removed (it may still be located beyond it): cut by j's rows, a piece that j only touches
    would fall into one part per row, and such slices multiply over the many regions that touch a facet
    along its ridges. A located region holds a point beyond the piece's centre and always cuts."""
    Gn, gn = scaled.rows(j)
    keep = ~same_hyperplane(Gn, gn, -normal, -offset, tol.COVER_OFFSET)
    if corners is not None:
        keep &= np.max(corners @ Gn.T - gn, axis=0) > tol.COVER_SLACK
    Gn, gn = Gn[keep], gn[keep] + _relaxation(Gn[keep], normal)
    Gp, gp, removed = piece[:3]
    if listed:
        center, radius = chebyshev(lp, np.vstack([Gp, Gn]), np.concatenate([gp, gn]), normal[None], np.array([offset]))
        if center is None or radius <= tol.COVERAGE:
            return [piece]      # j misses the piece: cutting would only split it (j may be located later)
    parts = []
    for k in range(len(gn)):
        Gk, gk = np.vstack([Gp, Gn[:k], -Gn[k:k + 1]]), np.concatenate([gp, gn[:k], -gn[k:k + 1]])
        center, radius = chebyshev(lp, Gk, gk, normal[None], np.array([offset]))
        if center is not None and radius > tol.COVERAGE:
            parts.append((Gk, gk, removed | {j}, center, radius))
    return parts


def _checked_vertices(lp, G, g, center):
    """The region's vertices, or None when Qhull cannot compute them unperturbed or they are not all
    inside it to ``tol.VERTEX``."""
    try:
        V = vertices(lp, G, g, center, joggle=False)
    except QhullError:
        return None
    return V if np.all(V @ G.T - g <= tol.VERTEX) else None
