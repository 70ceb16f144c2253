"""The regions' parts in a node's cell (the box and the half-spaces on its path).

The split search sees a region through the vertex set of its part in the cell: the region's own
vertices at the root, recomputed with Qhull for a part that the path's hyperplanes cut. Should Qhull
fail, the parent's vertices stay: a superset, so the sides stay conservative, and the part is marked
loose (no lattice leaf holds it). A cell keeps the regions whose part in it holds a ball of radius >
``tol.REDUNDANCY``: the parent's ball serves while it lies far enough on the child's side, otherwise an
LP decides and gives a new ball, the interior point Qhull needs. So the side sets over-approximate the
regions that meet a cell only by parts thinner than the tolerance.

The functions taking ``builder`` read the regions' data of :class:`empc.tree.build._Builder`, and take
and return an :class:`empc.tree.build.Cell`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import QhullError

from empc import tolerances as tol
from empc.mpqp.polytope import vertices
from empc.tree.split import spans

#: An LP radius from DAQP (accurate to about 1e-7) this close to 0 is re-decided by HiGHS.
_LP_DOUBT = 1e2 * tol.MIN_RADIUS

#: A half-space is a facet of a region's part in a cell when a vertex is this close to it.
_TIGHT = 1e-7


def root_parts(lp, G, h, Gb, hb, centres):
    """The vertex sets of the regions {G[r] t <= h[r]} in the box {Gb t <= hb}, about their Chebyshev
    centres: their parts in the root's cell."""
    return [vertices(lp, np.vstack([Gr, Gb]), np.concatenate([hr, hb]), centre)
            for Gr, hr, centre in zip(G, h, centres)]


def halfspaces(Gb, hb, path):
    """The half-spaces G t <= h of a cell: the box Gb t <= hb and the sides on its path."""
    return (np.vstack([Gb] + [(1 - 2 * s) * a[None] for a, _, s, _ in path]),
            np.concatenate([hb] + [[(1 - 2 * s) * b] for _, b, s, _ in path]))


def meeting_cell(builder, cell):
    """The cell with the regions whose part in it holds a ball of radius > tol.REDUNDANCY, such balls,
    and their parent's vertex sets. The parent's ball of a region still serves if it reaches far enough
    into the side of the last hyperplane of the path; otherwise an LP decides."""
    S, W, rho, V, loose, path = cell.regions, cell.centres, cell.radii, cell.parts, cell.loose, cell.path
    a, b, side, _ = path[-1]
    sign = 1 - 2 * side                                   # the side is sign * (a't - b) <= 0
    rho = np.minimum(rho, sign * (b - W @ a))
    doubtful = np.flatnonzero(rho <= tol.REDUNDANCY)
    if len(doubtful):
        W = W.copy()
        G, h = halfspaces(builder.Gb, builder.hb, path)
        W[doubtful], rho[doubtful] = balls(builder.lp, builder.rows, builder.bounds, builder.span[S[doubtful]], G, h,
                                           W[doubtful])
    keep = np.flatnonzero(rho > tol.REDUNDANCY)
    return dataclasses.replace(cell, regions=S[keep], centres=W[keep], radii=rho[keep], parts=[V[k] for k in keep],
                               loose=loose[keep])


def clip(builder, cell):
    """The cell with the vertex sets of the regions' parts in it, from those before its last
    ``cell.unclipped`` hyperplanes: a part they cut is recomputed from its facets and the cutting
    hyperplanes, about its Chebyshev centre (which gives a new ball). Should Qhull fail, the old vertices
    stay and the part is loose from there on."""
    S, path, fresh = cell.regions, cell.path, cell.unclipped
    Gc, hc = halfspaces(builder.Gb, builder.hb, path)
    W, rho, V, loose = cell.centres.copy(), cell.radii.copy(), list(cell.parts), cell.loose.copy()
    new = slice(len(hc) - fresh, None)                   # the rows of those hyperplanes
    counts = [len(v) for v in V]                         # each part's vertices beyond each new row
    beyond = np.maximum.reduceat(np.vstack(V) @ Gc[new].T - hc[new], spans(counts)[:, 0], axis=0) > tol.REDUNDANCY
    cut = np.flatnonzero(beyond.any(axis=1))
    if len(cut):
        parts = []                                       # (k, the rows of a cut part's facets)
        for k in cut:
            G, h = np.vstack([builder.G[S[k]], Gc]), np.concatenate([builder.h[S[k]], hc])
            facet = np.min(h[:, None] - G @ V[k].T, axis=1) <= _TIGHT
            facet[len(h) - fresh:] |= beyond[k]
            parts.append((k, G[facet], h[facet]))
        centres, radii = balls(builder.lp, np.vstack([G for _, G, _ in parts]),
                               np.concatenate([h for _, _, h in parts]), spans([len(h) for _, _, h in parts]),
                               builder.Gb[:0], builder.hb[:0], W[cut])
        larger = radii > rho[cut]
        W[cut[larger]], rho[cut[larger]] = centres[larger], radii[larger]
        for k, G, h in parts:
            try:
                V[k] = vertices(builder.lp, G, h, W[k])
            except QhullError:
                loose[k] = True
    return dataclasses.replace(cell, centres=W, radii=rho, parts=V, loose=loose, unclipped=0)


def balls(lp, G, h, span, Gc, hc, T0):
    """The largest ball in each polytope {G[a:b] t <= h[a:b], Gc t <= hc}, (a, b) the rows of ``span``,
    from its row of T0: (centres, radii). The compiled kernel solves them in one call where built (the
    same LP from the same start), and decides without HiGHS the radii near 0 its multipliers prove at
    most tol.REDUNDANCY / 2 (a part too thin to keep); _ball the ones it leaves undecided."""
    centres, radii, decided = lp.balls(G, h, span, Gc, hc, T0, _LP_DOUBT, 0.5 * tol.REDUNDANCY)
    for k in np.flatnonzero(~decided):
        a, b = span[k]
        centres[k], radii[k] = _ball(lp, np.vstack([G[a:b], Gc]), np.concatenate([h[a:b], hc]), T0[k])
    return centres, radii


def _ball(lp, G, h, t0):
    """The largest ball in {G t <= h} (unit-norm rows): centre and radius, capped at 1, negative by
    how much the set is empty. The LP starts from t0 (with the radius its least slack, a feasible
    point): the compiled kernel solves it there when built (an exact vertex), else DAQP; HiGHS
    decides radii within _LP_DOUBT of 0."""
    n = G.shape[1]
    A = np.zeros((len(G) + 1, n + 1))        # rows G t + r <= h, and r <= 1
    A[:-1, :n], A[:-1, n], A[-1, n] = G, 1.0, 1.0
    b = np.append(h, 1.0)
    c = -A[-1]
    x = lp.solve(c, A, b, start=np.append(t0, min(1.0, np.min(h - G @ t0))))
    if x is None or abs(x[n]) < _LP_DOUBT:
        x = lp.solve(c, A, b, exact=True)
    return (np.zeros(n), -np.inf) if x is None else (x[:n], float(x[n]))
