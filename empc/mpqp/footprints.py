"""The coverage certificate's theorem one dimension down, for a facet that subtraction fragments.

The certificate (empc/mpqp/coverage.py) covers a facet F of region R, on the hyperplane H: n't = g, by
subtracting the regions beyond from it. Where the regions beyond are thin and meet F along its edges
(pop_mpqp1_061), each subtraction splits pieces into one part per row and the parts multiply past any
budget. Here the connectedness argument that reduces Theta_f's cover to its regions' facets reduces the
facet's cover to its footprints' facets, in H (coordinates w, t = x0 + N w):

- the footprints P_j = R_j ∩ H of the regions R_j != R, relaxed as the subtraction takes them
  (``coverage._relaxation``, a row of R_j on H's hyperplane dropped), and the domain D: F and the box at
  depth ``tol.DEPTH`` (t + DEPTH n in [-1, 1]^n), each row pulled in by ``tol.COVERAGE``;
- D ⊆ ∪ P_j if a point of D lies in a footprint and every facet of every footprint, within D, lies in
  the others' interiors: on a segment from a covered point of D (convex) to an uncovered one, the last
  covered point lies on a footprint's facet and in no footprint's interior. A facet part T (a polytope in
  the facet's hyperplane, in its own coordinates) is checked by subtracting the other footprints, pulled
  in by ``COVER_SLACK`` / 2 before they are taken into T's hyperplane (so they lie in the interiors),
  located by the pieces' centres; past ``_PIECES`` pieces by the same theorem in T's hyperplane, the
  pull-in halved at each level (in one dimension the subtraction cannot fragment);
- the QP is feasible ``tol.DEPTH`` beyond every vertex of F, hence beyond all of F (its feasible set is
  convex), so no part of D is exempt as bounding Theta_f; otherwise the theorem is not applied.

Certified: every point of F farther than COVERAGE from F's relative boundary and from the box (at depth
DEPTH) is covered in the subtraction's relaxed sense, so the uncovered part of F holds no ball wider than
COVERAGE. LPs are taken as they answer (as the thorough path's; a sliver's centre outside its rows is
recomputed by HiGHS), and a piece whose ball is below ``_THIN`` (``tol.MIN_RADIUS``, their resolution) is
taken as empty. A point that the check leaves uncovered is looked at in a window of ``tol.STEP`` around
it: a part wider than COVERAGE that no footprint holds, where no region holds the point DEPTH beyond and
the online QP is feasible, is a hole; else, and past ``_MAX_LPS`` LPs, 'undecided'.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import QhullError

from empc import tolerances as tol
from empc.mpqp.kernel import KERNEL
from empc.mpqp.polytope import chebyshev, hyperplane_basis, row_norms, same_hyperplane, vertices
from empc.mpqp.qp import solve_qp

_THIN = tol.MIN_RADIUS  # a piece with no wider ball is taken as empty (the LPs' resolution)
_PIECES = 100           # pieces a subtraction examines before the theorem is applied one dimension further down
_MAX_LPS = 20_000       # LPs of one facet's footprint check before it is left 'undecided'
INAPPLICABLE = "inapplicable"


@dataclasses.dataclass(frozen=True)
class Sets:
    """Polytopes in one level's coordinates: set k is ``A[at[k]:at[k+1]] u <= b[...]`` (unit rows), a part
    of footprint ``ids[k]`` (its index among the facet's footprints)."""

    ids: np.ndarray
    A: np.ndarray
    b: np.ndarray
    at: np.ndarray

    @staticmethod
    def of(ids, rows):
        k = rows[0][0].shape[1] if rows else 0
        return Sets(np.array(ids, dtype=int), np.vstack([A for A, _ in rows]) if rows else np.zeros((0, k)),
                    np.concatenate([b for _, b in rows]) if rows else np.zeros(0),
                    np.concatenate([[0], np.cumsum([len(b) for _, b in rows])]).astype(int))

    def __len__(self):
        return len(self.ids)

    def rows(self, k):
        return self.A[self.at[k]:self.at[k + 1]], self.b[self.at[k]:self.at[k + 1]]

    def holding(self, u):
        """The sets whose rows hold at u (a set of no rows holds everywhere)."""
        v = np.zeros(len(self.ids))
        rows = self.at[1:] > self.at[:-1]
        if np.any(rows):
            v[rows] = np.maximum.reduceat(self.A @ u - self.b, self.at[:-1][rows])
        return np.flatnonzero(v <= 0.0)


@dataclasses.dataclass(frozen=True)
class Failure:
    """A point of the domain (in the level's coordinates) that no set holds (``uncovered``), or where the
    pieces or the LPs (``_MAX_LPS``) ran out (``exhausted``)."""

    kind: str
    point: np.ndarray


def _ball(lp, G, g):
    """chebyshev(lp, G, g), its centre checked against the rows: one outside them by more than
    ``tol.LP`` (a sliver's, from an LP stopped early) is recomputed by HiGHS."""
    centre, radius = chebyshev(lp, G, g)
    if centre is not None and radius < 1e3 * tol.MIN_RADIUS and np.max(G @ centre - g) > tol.LP:
        weights = row_norms(G)
        x = lp.solve(np.eye(1, G.shape[1] + 1, G.shape[1]).ravel() * -1.0, np.hstack([G, weights[:, None]]), g,
                     upper=1.0, exact=True)
        return (None, -np.inf) if x is None else (x[:-1], float(x[-1]))
    return centre, radius


def _unit(A, b):
    """Rows A u <= b as unit rows; None when a constant row (norm below ZERO_ROW) fails, those dropped."""
    norms = row_norms(A)
    flat = norms <= tol.ZERO_ROW
    if np.any(b[flat] < -tol.LP):
        return None
    return A[~flat] / norms[~flat, None], b[~flat] / norms[~flat]


def cover_facet(scaled, lp, i, f, relaxation):
    """The footprint verdict on facet f of region i: None (covered), ("hole" | "undecided", point t), or
    :data:`INAPPLICABLE` (Theta_f's boundary crosses F, or F's vertices are not computed)."""
    G, g = scaled.rows(i)
    normal, offset = G[f], g[f]
    others = np.arange(len(g)) != f
    x0, N = hyperplane_basis(normal, offset)
    face = _unit(G[others] @ N, g[others] - G[others] @ x0)
    if face is None:
        return None
    AF, bF = face
    deep = x0 + tol.DEPTH * normal                      # the box at depth DEPTH: |deep + N w| <= 1
    box = _unit(np.vstack([N, -N]), np.concatenate([1.0 - deep, 1.0 + deep]))
    if box is None:
        return None
    D = np.vstack([AF, box[0]]), np.concatenate([bF, box[1]]) - tol.COVERAGE
    c0, r0 = _ball(lp, *D)
    if c0 is None or r0 <= _THIN:
        return None
    cF, _ = chebyshev(lp, AF, bF)
    try:
        V = vertices(lp, AF, bF, cF, joggle=False)
    except QhullError:
        return INAPPLICABLE
    for v in V:                                         # the QP feasible DEPTH beyond F's vertices
        t = deep + N @ v
        if lp.solve(np.zeros(scaled.A.shape[1]), scaled.A, scaled.b + scaled.B @ t, exact=True) is None:
            return INAPPLICABLE
    feet, boxes = _footprints(scaled, lp, i, normal, offset, x0, N, D, c0, V, relaxation)
    failure = _theorem(lp, D, feet, boxes, 0, lp.count + _MAX_LPS)
    if failure is None:
        return None
    if failure.kind == "exhausted":
        return "undecided", x0 + N @ (c0 if failure.point is None else failure.point)
    return _beyond(scaled, lp, i, feet, D, normal, x0, N, failure.point)


def _footprints(scaled, lp, i, normal, offset, x0, N, D, c0, V, relaxation):
    """The footprints (:class:`Sets` in H's coordinates) of the regions but i that meet D in a ball wider
    than ``_THIN``, and their boxes there (lo, hi: upper bounds proved by the kernel's LPs, else
    infinite). Candidates: no row violated at D's centre by more than the distance to F's farthest
    vertex, nor at all of F's vertices, and (in a large partition) a box (``_Scaled._index``) that meets
    F's. Leaving a region out cannot make a wrong certificate: any set of footprints makes the theorem."""
    t0 = x0 + N @ c0
    reach = float(np.max(np.linalg.norm(V - c0, axis=1))) + 2 * tol.COVER_OFFSET + 2 * tol.COVER_SLACK
    worst = np.maximum.reduceat(scaled.E @ t0 - scaled.e, scaled.starts)
    candidates = np.flatnonzero(worst <= reach)
    corners = (x0[:, None] + N @ V.T)                   # F's vertices in t; a row above all of them misses F
    index = scaled._index()
    if index:                                           # and the regions' boxes (relaxed by LOCATE) meet F's
        lo, hi = np.empty_like(index.lo), np.empty_like(index.hi)
        lo[index.order], hi[index.order] = index.lo, index.hi
        pad = tol.COVER_OFFSET + tol.COVER_SLACK
        candidates = candidates[np.all(lo[candidates] <= corners.max(axis=1) + pad, axis=1)
                                & np.all(hi[candidates] >= corners.min(axis=1) - pad, axis=1)]
    ids, rows, centres = [], [], []
    for j in candidates[_meets_hull(scaled, candidates, corners, normal, relaxation)].tolist():
        if j == i:
            continue
        Gj, gj = scaled.rows(j)
        keep = ~same_hyperplane(Gj, gj, -normal, -offset, tol.COVER_OFFSET)
        Gj, gj = Gj[keep], gj[keep] + relaxation(Gj[keep], normal)
        foot = _unit(Gj @ N, gj - Gj @ x0)
        if foot is None:
            continue
        centre, radius = _ball(lp, np.vstack([D[0], foot[0]]), np.concatenate([D[1], foot[1]]))
        if centre is not None and radius > _THIN:
            ids.append(j), rows.append(foot), centres.append(centre)
    k = N.shape[1]
    lo, hi = np.full((len(ids), k), -np.inf), np.full((len(ids), k), np.inf)
    if KERNEL is not None:
        C = np.ascontiguousarray(np.vstack([np.eye(k), -np.eye(k)]))
        for m, ((A, b), centre) in enumerate(zip(rows, centres)):
            bound = KERNEL.lp_bounds(np.ascontiguousarray(np.vstack([D[0], A])),
                                     np.ascontiguousarray(np.concatenate([D[1], b])), C,
                                     np.ascontiguousarray(centre), 1.0 + 2.0 * np.sqrt(k + 1))   # |w| <= |t - x0|
            lo[m], hi[m] = -bound[k:] - 1e-9, bound[:k] + 1e-9
    return Sets.of(range(len(ids)), rows), (lo, hi)      # each footprint its own id: its box's row


def _meets_hull(scaled, regions, corners, normal, relaxation, chunk=256):
    """Which of ``regions`` have no relaxed row violated at every one of ``corners`` (n x k): the others
    miss their convex hull (F)."""
    keep = np.ones(len(regions), dtype=bool)
    for a in range(0, len(regions), chunk):
        part = regions[a:a + chunk]
        sizes = scaled.ends[part] - scaled.starts[part]
        rows = np.repeat(scaled.starts[part] - np.cumsum(sizes) + sizes, sizes) + np.arange(int(sizes.sum()))
        G = scaled.E[rows]
        low = np.min(G @ corners, axis=1) - scaled.e[rows] - relaxation(G, normal)
        keep[a:a + chunk] = np.maximum.reduceat(low, np.concatenate([[0], np.cumsum(sizes)[:-1]])) <= 0.0
    return keep


def _cover(lp, D, sets, boxes, level, last):
    """Whether D (rows, offsets in this level's coordinates) lies in the union of ``sets``: None, or a
    :class:`Failure`. First by subtraction; past ``_PIECES`` pieces by :func:`_theorem`."""
    centre, radius = _ball(lp, *D)
    if centre is None or radius <= _THIN or np.any(sets.at[1:] == sets.at[:-1]):
        return None                            # empty, or a set of no rows: the whole hyperplane
    pieces = [(D[0], D[1], centre, radius, frozenset())]      # rows, offsets, ball, sets removed
    located = set()
    for _ in range(_PIECES):
        if not pieces:
            return None
        if lp.count > last:
            return Failure("exhausted", None)
        piece = pieces.pop()
        found = [m for m in sets.holding(piece[2]).tolist() if m not in piece[4]]
        if not found:
            return Failure("uncovered", piece[2])
        m = found[0]
        parts = _minus(lp, sets, m, piece)
        if m not in located and pieces:        # taken at once from the pending pieces whose balls it may meet
            located.add(m)
            A, b = sets.rows(m)
            pieces = [part for other in pieces
                      for part in (_minus(lp, sets, m, other)
                                   if m not in other[4] and np.max(A @ other[2] - b) <= other[3] else [other])]
        pieces.extend(parts)
    if not pieces:
        return None
    if D[0].shape[1] < 2:
        return Failure("exhausted", pieces[-1][2])
    return _theorem(lp, D, sets, boxes, level, last)


def _minus(lp, sets, m, piece):
    """The parts wider than ``_THIN`` of the piece minus set m: one per row of m."""
    A, b = sets.rows(m)
    Gp, gp, removed = piece[0], piece[1], piece[4] | {m}
    parts = []
    for r in range(len(b)):
        Gk, gk = np.vstack([Gp, A[:r], -A[r:r + 1]]), np.concatenate([gp, b[:r], -b[r:r + 1]])
        centre, radius = _ball(lp, Gk, gk)
        if centre is not None and radius > _THIN:
            parts.append((Gk, gk, centre, radius, removed))
    return parts


def _theorem(lp, D, sets, boxes, level, last):
    """D ⊆ ∪ sets, by the theorem one dimension down: a point of D in a set, and each set's facets within
    D in the interiors of the others (pulled in by ``COVER_SLACK`` / 2^(level + 1) before they are taken
    into the facet's hyperplane), each by :func:`_cover` there. Only sets whose footprints' boxes meet
    are compared. None, or a :class:`Failure` (its point in this level's coordinates); 'exhausted' once
    the LP count passes ``last``."""
    meeting = []
    for m in range(len(sets)):
        A, b = sets.rows(m)
        centre, radius = _ball(lp, np.vstack([D[0], A]), np.concatenate([D[1], b]))
        if centre is not None and radius > 0.0:       # any sets make the theorem; these only for speed
            meeting.append(m)
    if not meeting:
        return Failure("uncovered", _ball(lp, *D)[0])
    lo, hi = boxes
    margin = 0.5 * tol.COVER_SLACK * 0.5 ** level
    for m in meeting:
        A, b = sets.rows(m)
        j = sets.ids[m]
        near = [l for l in meeting if l != m and np.all(lo[sets.ids[l]] <= hi[j]) and np.all(lo[j] <= hi[sets.ids[l]])]
        for r in range(len(b)):
            if lp.count > last:
                return Failure("exhausted", None)
            rest = np.arange(len(b)) != r
            rows, offsets = np.vstack([D[0], A[rest]]), np.concatenate([D[1], b[rest]])
            y0, M = hyperplane_basis(A[r], b[r])
            T = _unit(rows @ M, offsets - rows @ y0)
            if T is None:
                continue
            ids, parts = [], []
            for l in near:
                Al, bl = sets.rows(l)
                part = _unit(Al @ M, bl - margin - Al @ y0)
                if part is not None:
                    ids.append(sets.ids[l]), parts.append(part)
            failure = _cover(lp, T, Sets.of(ids, parts), boxes, level + 1, last)
            if failure is not None:
                return Failure(failure.kind, None if failure.point is None else y0 + M @ failure.point)
    return None


def _beyond(scaled, lp, i, feet, D, normal, x0, N, w):
    """The verdict at a point w of D that no footprint holds (or a point of a footprint's facet that the
    others do not): the subtraction, from D in the window of half-width ``tol.STEP`` around w, of the
    footprints holding its pieces' centres. A piece wider than ``tol.COVERAGE`` that none holds is looked
    beyond along n at ``tol.DEPTH``: a hole when no region holds that point and the online QP is feasible
    there; else (or no such piece) 'undecided'."""
    k = len(w)
    rows = np.vstack([D[0], np.eye(k), -np.eye(k)])
    offsets = np.concatenate([D[1], w + tol.STEP, tol.STEP - w])
    centre, radius = _ball(lp, rows, offsets)
    pieces = [] if centre is None else [(rows, offsets, centre, radius, frozenset())]
    for _ in range(10 * _PIECES):
        if not pieces:
            break
        piece = pieces.pop()
        found = [m for m in feet.holding(piece[2]).tolist() if m not in piece[4]]
        if found:
            pieces.extend(p for p in _minus(lp, feet, found[0], piece) if p[3] > tol.COVERAGE)
            continue
        t = x0 + N @ piece[2] + tol.DEPTH * normal
        if np.any(np.abs(t) > 1.0) or [j for j in scaled.containing(t) if j != i]:
            return "undecided", t
        feasible = solve_qp(scaled.problem, scaled.theta(t))[1] == "optimal"
        return ("hole" if feasible else "undecided"), t
    return "undecided", x0 + N @ w + tol.DEPTH * normal
