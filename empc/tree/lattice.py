"""Lattice leaves: a cell where the law takes a few affine pieces is a leaf that evaluates the lattice
(max-min) form of those pieces instead of a subtree below it (Tarela and Martinez 1999, under a
truncated tree as in Bayat, Johansen and Jalali 2012). A leaf costs its laws' rows instead of a
subtree's nodes, so large partitions get much smaller tables.

The form is checked to be the law on every part of the cell, inside the parts and not only at their
vertices; where it is not (a part Qhull could not clip, a discontinuous law), the cell is split as any
other.
"""

from __future__ import annotations

import numpy as np

from empc.tree.split import spans

#: Law j is at least law i on region i's part (a lattice term's law) when it is at every vertex to
#: this times the leaf's largest law coefficient on t.
_LATTICE_SLACK = 1e-9


def lattice_terms(lp, laws_t, laws, region_law, V):
    """Per input, the terms (bit masks over ``laws``) of the lattice form of the law on a cell where
    regions of laws ``region_law`` have the exact vertex sets V of their parts, or None where that form
    is not the law on every part (a discontinuous law, or regions too coarse). ``laws_t``: every law's
    coefficients on [t, 1], (n_laws, nu, n + 1); ``lp``: the :class:`~empc.mpqp.polytope.LPCounter`.

    The form is max over regions i of min over S_i, the laws j >= law i on part i (Tarela and
    Martinez 1999, "Region configurations for realizability of lattice piecewise-linear models",
    Math. Comput. Modelling 30). On part k it is at least law k (the term of k), and at most law k
    where every term i has a law below law k at each point of the part: the value of the matrix
    game max over x in part k of min over j in S_i of (l_j - l_k)(x), x a convex combination of
    the part's vertices, is at most 0. That holds for a continuous law on regions where the laws'
    order is fixed (Xu, van den Boom, De Schutter and Wang 2016, "Irredundant lattice
    representations of continuous piecewise affine functions", Automatica 70), not on every
    partition's regions, nor does it follow from the form at the vertices (a min of affine laws is
    concave): one law of S_i below law k at all of part k's vertices decides it, an LP the rest.
    A term whose set holds another's is never the larger one and is dropped."""
    coeffs = laws_t[laws]                                        # (pieces, nu, n + 1)
    slack = _LATTICE_SLACK * max(1.0, float(np.max(np.abs(coeffs))))
    bits = 1 << np.arange(len(laws))
    counts = [len(v) for v in V]                                 # all parts' vertices at once
    first = spans(counts)[:, 0]
    points = np.vstack(V)
    values = np.einsum("vi,jki->vkj", np.hstack([points, np.ones((len(points), 1))]), coeffs)
    own = np.repeat(np.searchsorted(laws, region_law), counts)   # each vertex's region's law
    terms = []
    for k in range(coeffs.shape[1]):
        y = values[:, k]                                         # (vertices, pieces)
        d = y - y[np.arange(len(y)), own][:, None]               # l_j - l_k at part k's vertices
        above = np.minimum.reduceat(d, first, axis=0) >= -slack  # (parts, pieces)
        below = np.maximum.reduceat(d, first, axis=0) <= slack
        masks = {int(m) for m in above @ bits}
        masks = sorted(m for m in masks if not any(o != m and o & m == o for o in masks))
        member = (np.array(masks)[:, None] & bits) != 0          # (terms, pieces)
        for i, q in np.argwhere(member.astype(int) @ below.T == 0):
            if _game_value(lp, d[first[q]:first[q] + counts[q], member[i]]) > 2 * slack:
                return None
        terms.append(masks)
    return terms


def _game_value(lp, d):
    """max over lambda in the simplex of min_j (lambda' d)_j (the largest of min_j l_j - l_k over a
    part, d their values at its vertices), by HiGHS: minimise -s, s <= lambda' d_j, lambda >= 0."""
    v, m = d.shape
    c = np.zeros(v + 1)
    c[-1] = -1.0
    A = np.block([[-d.T, np.ones((m, 1))], [-np.eye(v), np.zeros((v, 1))]])
    x = lp.solve(c, A, np.zeros(m + v), np.append(np.ones(v), 0.0)[None], [1.0], exact=True)
    return np.inf if x is None else x[-1]
