"""An exact coverage check of a partition over Theta_f (docs/design.md: the regions cover Theta_f, no hole).

Since the regions are closed and Theta_f is convex, a hole (an open set of Theta_f that no region
covers) is bordered by facets of regions. So it suffices that every facet F of every region R, on the
hyperplane n't = g (scaled parameters t in [-1, 1]^n), is covered from the far side: each point of F
lies in a region R' != R, or no feasible parameter lies beyond it.

For one facet, the uncovered pieces of F start as F itself (polytopes inside the hyperplane). Each
region R' found beyond a piece is removed from it: the piece minus R' is one piece per facet of R'
(Chebyshev LPs inside the hyperplane drop the empty ones). R' is taken relaxed by ``tol.COVER_SLACK``,
and a facet of R' that is F's hyperplane to within ``tol.COVER_OFFSET`` is not used to cut: facets
computed from different active sets agree only to rounding. Regions are tried in this order: the
enumerator's neighbours across F, then any region containing a point just beyond a piece's Chebyshev
centre (point location, independent of the enumerator). A piece that none covers is decided by an LP:
how far beyond the piece the QP stays feasible. Not at all: the piece bounds Theta_f. Otherwise the
point found there is located: a new region covers it, or it is a hole (confirmed by the online QP).

What is certified: every facet piece with an inscribed ball of radius > ``tol.COVERAGE`` is covered.
So no hole of Theta_f is wider than about ``tol.COVER_OFFSET`` (scaled units).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import QhullError

from empc import tolerances as tol
from empc.blas import one_blas_thread
from empc.mpqp.polytope import LPCounter, chebyshev, same_hyperplane, to_scaled, vertices
from empc.mpqp.qp import solve_qp

_MAX_PIECES = 5000     # pieces of one facet examined before the facet is reported as undecided


class _Scaled:
    """The partition in t = (theta - c) / s: unit-norm region rows and the mpQP constraints."""

    def __init__(self, partition, lp):
        p = partition.problem
        self.partition = partition
        self.c, self.s = 0.5 * (p.ub + p.lb), 0.5 * (p.ub - p.lb)
        self.regions = [to_scaled(r.E, r.e, self.c, self.s) for r in partition.regions]
        self.boundary = to_scaled(*partition.feasible_set, self.c, self.s)
        self.A, self.b, self.B = p.A, p.b + p.B @ self.c, p.B * self.s      # A z <= b + B t
        self.E = np.vstack([G for G, _ in self.regions])
        self.e = np.concatenate([g for _, g in self.regions])
        self.starts = np.cumsum([0] + [len(g) for _, g in self.regions[:-1]])
        self.vertices = [_checked_vertices(lp, G, g, (r.center - self.c) / self.s)
                         for (G, g), r in zip(self.regions, partition.regions)]

    def theta(self, t):
        return self.c + self.s * t

    def containing(self, t):
        """Indices of the regions that contain t (to ``tol.LOCATE``), deepest first."""
        if np.any(np.abs(t) > 1 + tol.LOCATE):
            return []
        v = np.maximum.reduceat(self.E @ t - self.e, self.starts)
        inside = np.flatnonzero(v <= tol.LOCATE)
        return inside[np.argsort(v[inside], kind="stable")].tolist()


def certify_coverage(partition, progress=None) -> dict:
    """Check every facet of every region. Returns ``{"coverage": "certified", "facets": ..., "lps": ...}``
    or, at the first failure, ``{"coverage": "hole" | "undecided", "region": i, "facet": f,
    "point": theta, ...}`` (a hole: the QP is feasible at ``point`` and no region contains it)."""
    lp = LPCounter()
    facets = 0
    with one_blas_thread():
        scaled = _Scaled(partition, lp)
        for i, (G, g) in enumerate(scaled.regions):
            for f in range(len(g)):
                facets += 1
                verdict = _facet(scaled, lp, i, f)
                if verdict is not None:
                    kind, t = verdict
                    return {"coverage": kind, "region": i, "facet": f, "point": scaled.theta(t).tolist(),
                            "facets": facets, "lps": lp.count}
            if progress is not None:
                progress(i + 1, len(scaled.regions))
    return {"coverage": "certified", "facets": facets, "lps": lp.count}


def _facet(scaled: _Scaled, lp: LPCounter, i, f):
    """None if facet f of region i is covered from beyond or bounds Theta_f, else (kind, point t)."""
    G, g = scaled.regions[i]
    normal, offset = G[f], g[f]
    if np.any(same_hyperplane(*scaled.boundary, normal, offset)):
        return None
    others = np.arange(len(g)) != f
    center, radius = chebyshev(lp, G[others], g[others], normal[None], np.array([offset]))
    if center is None or radius <= tol.COVERAGE:
        return None
    pieces = [(G[others], g[others], frozenset([i]), center, radius)]     # rows, offsets, removed, ball
    V = scaled.vertices[i]
    corners = None if V is None else V[np.abs(V @ normal - offset) <= tol.VERTEX]
    if corners is not None and len(corners) < len(normal):
        corners = None
    for j in scaled.partition.regions[i].neighbours[f]:
        pieces = [part for piece in pieces for part in _minus(scaled, lp, j, piece, normal, offset, corners)]
    for _ in range(_MAX_PIECES):
        if not pieces:
            return None
        piece = pieces.pop()
        center = piece[3]
        j = _region_beyond(scaled, piece[2], center, normal, min(tol.STEP, 0.25 * piece[4]))
        if j is None:
            depth, p = _feasible_beyond(scaled, lp, piece[0], piece[1], normal, offset)
            if depth <= tol.DEPTH:
                continue                                   # the piece lies on the boundary of Theta_f
            # Depth beyond the piece is concave along it: half of it at least midway to the centre,
            # a point at distance radius / 2 inside the piece.
            p, step = 0.5 * (p + center), min(tol.STEP, 0.25 * depth, 0.25 * piece[4])
            j = _region_beyond(scaled, piece[2], p, normal, step)
            if j is None:
                t = p + step * normal
                if scaled.containing(t):
                    return "undecided", t       # only regions already removed from the piece hold it
                feasible = solve_qp(scaled.partition.problem, scaled.theta(t))[1] == "optimal"
                return ("hole" if feasible else "undecided"), t
        pieces.extend(_minus(scaled, lp, j, piece, normal, offset, corners))
    return "undecided", center


def _region_beyond(scaled: _Scaled, removed, point, normal, step):
    """A region not in ``removed`` that holds a point beyond ``point`` (steps ``step`` down to 1e-4 of
    it, then the point itself), or None."""
    for h in np.append(step * 10.0 ** -np.arange(5), 0.0):
        found = [k for k in scaled.containing(point + h * normal) if k not in removed]
        if found:
            return found[0]
    return None


def _feasible_beyond(scaled: _Scaled, lp: LPCounter, Gp, gp, normal, offset, cap=1e-3):
    """max s over points p of the piece with p + s normal feasible (A z <= b + B (p + s n), in the box),
    and that point p."""
    n, nz = len(normal), scaled.A.shape[1]
    # variables (p, z, s)
    Bn = scaled.B @ normal
    A_ub = np.vstack([np.hstack([Gp, np.zeros((len(gp), nz + 1))]),
                      np.hstack([-scaled.B, scaled.A, -Bn[:, None]]),
                      np.hstack([np.eye(n), np.zeros((n, nz)), normal[:, None]]),
                      np.hstack([-np.eye(n), np.zeros((n, nz)), -normal[:, None]]),
                      -np.eye(1, n + nz + 1, n + nz)])
    b_ub = np.concatenate([gp, scaled.b, np.ones(2 * n), [0.0]])
    A_eq = np.hstack([normal, np.zeros(nz + 1)])[None]
    c = np.zeros(n + nz + 1)
    c[-1] = -1.0
    x = lp.solve(c, A_ub, b_ub, A_eq, np.array([offset]), upper=cap, exact=True)
    if x is None:
        return 0.0, None
    return float(x[-1]), x[:n]


def _minus(scaled: _Scaled, lp: LPCounter, j, piece, normal, offset, corners):
    """The nonempty parts of piece minus (region j relaxed by ``tol.COVER_SLACK``) inside the hyperplane
    normal't = offset, one per cutting facet of region j, each as (rows, offsets, removed, centre,
    radius). Region j's facets on the hyperplane (facing the piece) do not cut, nor do those that all
    ``corners`` (the vertices of the whole facet, if known) satisfy."""
    Gn, gn = scaled.regions[j]
    keep = ~same_hyperplane(Gn, gn, -normal, -offset, tol.COVER_OFFSET)
    if corners is not None:
        keep &= np.max(corners @ Gn.T - gn, axis=0) > tol.COVER_SLACK
    Gn, gn = Gn[keep], gn[keep] + tol.COVER_SLACK
    Gp, gp, removed = piece[:3]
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
