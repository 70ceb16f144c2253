"""The split search: the hyperplane a node tests.

A node sweeps the offset b along a set of normals a (its regions' facet normals, the axes, the
principal axes of its regions' Chebyshev centres). The sides of a't <= b change only where b passes a
vertex extent of a part, so the candidates are the midpoints between consecutive extents and sample
points (the facet hyperplanes among them), and admissible are those that leave each child fewer regions
than the node. Any hyperplane is a valid test, not only a facet: a region it cuts goes to both children.

Where sample points weigh the volume (``_SAMPLES`` drawn uniformly in the box, each labelled with its
region's law), a split is scored by the sum over the children of N H + ``_LAW_WEIGHT`` L log2 L, N H the
points' law entropy times their number and L the child's number of laws: about the expected depth
below the node for a uniformly drawn theta, counting each law as at least ``_LAW_WEIGHT`` points. With
fewer than ``_MIN_POINTS`` points in the cell, or without points, the worst case decides (Tøndel,
Johansen and Bemporad 2003): the larger number of laws of the two children, then their sum, then the
larger and the summed number of regions.

When no hyperplane is admissible (overlapping regions, which a partition should not have),
:func:`facet_split` cuts along the facets of the smallest region.

The functions taking ``builder`` read the regions' data of :class:`empc.tree.build._Builder`.
"""

from __future__ import annotations

import zlib
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from empc import tolerances as tol
from empc.tree.kernel import KERNEL

#: At most this many facet normals are swept at one node (a deterministic sample beyond).
MAX_DIRECTIONS = 2048

#: Sample points, uniform in the box, that weigh the splits by the volume of each law.
_SAMPLES = 4096

#: Nearest Chebyshev centres searched for the region of a sample point.
_NEAREST = 8

#: Weight, in sample points, of one law in a child in the split cost (laws the points miss).
_LAW_WEIGHT = 16.0

#: Splits weigh laws by their sample points in cells with at least this many points.
_MIN_POINTS = 128

#: Entries of one (direction x vertex) or (direction x threshold) block in the vectorised sweeps, which
#: bounds their memory.
_BLOCK = 1 << 21


class Split(NamedTuple):
    """A node's test a't <= b and the regions of the node on each side of it."""

    normal: np.ndarray      # a, in the scaled space t
    offset: float           # b
    facet: int              # the merged facet hyperplane a't = b is, or -1
    left: np.ndarray        # bool per region of the node: it has a part on the left (a't <= b) ...
    right: np.ndarray       # ... on the right


def sample_points(n, cheb, G, h, labels, weighted):
    """(points, point_law): ``_SAMPLES`` points uniform in the box [-1, 1]^n (none unless ``weighted``),
    and the law at each (:func:`_point_laws`)."""
    rng = np.random.default_rng(0)
    points = rng.uniform(-1.0, 1.0, (_SAMPLES if weighted else 0, n))
    if not len(points):
        return points, np.zeros(0, dtype=np.int64)
    return points, _point_laws(points, cheb, G, h, labels)


def _point_laws(points, cheb, G, h, labels):
    """The law at each point: of the region (rows G[r] t <= h[r], Chebyshev centre cheb[r]) among its
    _NEAREST nearest centres it lies deepest in, -1 outside them all (outside Theta_f, or a rare miss
    near a boundary)."""
    k = min(_NEAREST, len(G))
    near = cKDTree(cheb).query(points, k=k)[1].reshape(len(points), k)
    depth = np.full(near.shape, np.inf)
    for r in np.unique(near):
        at = near == r
        rows = np.flatnonzero(at.any(axis=1))
        depth[at] = np.max(G[r] @ points[rows].T - h[r][:, None], axis=0)
    best = np.argmin(depth, axis=1)
    inside = depth[np.arange(len(near)), best] <= tol.LOCATE
    return np.where(inside, labels[near[np.arange(len(near)), best]], -1)


def best_split(builder, S, V, X, directions=MAX_DIRECTIONS):
    """The admissible hyperplane that best splits the regions S (vertex sets V of their parts), with
    sample points X in the cell, sweeping at most ``directions`` facet normals: a :class:`Split`, or
    None."""
    laws, law = np.unique(builder.labels[S], return_inverse=True)
    n_laws = len(laws)
    X = X[np.isin(builder.point_law[X], laws)]               # points of the cell's laws
    point_law = np.searchsorted(laws, builder.point_law[X])
    D = _directions(builder, S, directions)
    best_key, best = None, None
    step = max(1, _BLOCK // (2 * (len(S) + n_laws) + len(X)))
    for i in range(0, len(D), step):
        lo, hi = extents(D[i:i + step], V)
        found = sweep(lo, hi, law, n_laws, D[i:i + step] @ builder.points[X].T, point_law)
        if found is not None and (best_key is None or found[0] < best_key):
            best_key, best = found[0], (D[i + found[1]], found[2])
    if best is None:
        return None
    a, b = best
    lo, hi = extents(a[None], V)
    inL, inR = sides(lo[0], hi[0], b)
    if inL.all() or inR.all():          # rounding in the sweep
        return None
    return Split(a, b, -1, inL, inR)


def facet_split(builder, S, V, path):
    """When no hyperplane leaves both children fewer regions (regions that overlap, which a partition
    should not have, or that no hyperplane separates): a :class:`Split` along a facet of the smallest
    region r of S with some region beyond it. Each such node adds one of r's facets to the path, so
    after at most all of them the cell lies in r and becomes r's leaf (r wins any overlap): then r's
    leaf code instead."""
    r = S[np.argmin(builder.radius[S])]
    on_path = {j for _, _, _, j in path}
    planes, signs = builder.facets[r]
    for j, sign in zip(planes, signs):
        if j in on_path:
            continue
        lo, hi = extents(builder.A[j][None], V)
        inL, inR = sides(lo[0], hi[0], builder.b[j])
        if np.any(inR if sign > 0 else inL):              # some other region lies beyond
            return Split(builder.A[j], builder.b[j], j, inL, inR)
    return -(int(builder.labels[r]) + 1)


def _directions(builder, S, count=MAX_DIRECTIONS):
    """Normals to sweep at a node of regions S: the facet normals of S (a deterministic sample of
    ``count`` beyond that), the axes and the principal axes of the regions' centres."""
    planes = np.unique(np.concatenate([builder.facets[r][0] for r in S]))
    if len(planes) > count:                # drawn by the cell's regions: the same in any process
        rng = np.random.default_rng(zlib.crc32(S.astype(np.int64).tobytes()))
        planes = np.sort(rng.choice(planes, count, replace=False))
    centres = builder.cheb[S] - builder.cheb[S].mean(axis=0)
    principal = np.linalg.svd(centres, full_matrices=False)[2]
    principal *= np.where(principal[np.arange(len(principal)), np.argmax(np.abs(principal), axis=1)] < 0,
                          -1.0, 1.0)[:, None]
    return np.vstack([builder.A[planes], np.eye(builder.n), principal])


def extents(D, V):
    """(lo, hi), each (len(D), len(V)): the smallest and largest D[i]'v over the vertices v in V[k]."""
    first = np.zeros(len(V) + 1, dtype=np.intc)
    np.cumsum([len(v) for v in V], out=first[1:])
    V = np.vstack(V)
    lo, hi = np.empty((len(D), len(first) - 1)), np.empty((len(D), len(first) - 1))
    step = max(1, _BLOCK // len(V))
    for i in range(0, len(D), step):
        P = V @ D[i:i + step].T
        if KERNEL is not None:
            KERNEL.extents(P, first, lo[i:i + step], hi[i:i + step])
        else:
            lo[i:i + step] = np.minimum.reduceat(P, first[:-1], axis=0).T
            hi[i:i + step] = np.maximum.reduceat(P, first[:-1], axis=0).T
    return lo, hi


def sides(lo, hi, b):
    """(inL, inR): a region with vertex extents [lo, hi] along a hyperplane's normal has a part more
    than tol.REDUNDANCY left / right of a't = b (one thinner than that counts as left)."""
    inR = hi - tol.REDUNDANCY > b
    return (lo + tol.REDUNDANCY < b) | ~inR, inR


def spans(counts):
    """(start, stop) of consecutive blocks of ``counts`` rows, one row each."""
    ends = np.cumsum(counts)
    return np.stack([ends - counts, ends], axis=1)


def sweep(lo, hi, law, n_laws, x, x_law):
    """The best offset along each of m normals for k regions with vertex extents lo, hi (m, k) and
    law labels ``law`` (k,), and sample points with projections x (m, p) and law labels x_law (p,):
    (key, row, b) of the best, or None when no offset is admissible.

    A region is on the left of a't = b for b > lo + tol.REDUNDANCY, on the right for b < hi -
    tol.REDUNDANCY, a law where one of its regions is. Candidates b are the midpoints between
    consecutive thresholds and points; admissible are those with fewer than k regions on each side.
    Key: the cost sum over sides of N H + _LAW_WEIGHT L log2 L, N H the points' law entropy times
    their number and L the side's number of laws (the expected depth of the subtrees, for points
    drawn uniformly and for laws without points); then the larger and the summed number of laws, the
    larger and the summed number of regions and the widest gap. Without points the compiled
    :data:`~empc.tree.kernel.KERNEL` does it where built, with the same result."""
    m, k = lo.shape
    p = x.shape[1]
    if p == 0 and KERNEL is not None:
        return KERNEL.sweep(lo, hi, law, n_laws)
    enter, leave = lo + tol.REDUNDANCY, hi - tol.REDUNDANCY
    by_law = np.argsort(law, kind="stable")
    starts = np.flatnonzero(np.diff(law[by_law], prepend=-1))
    # entropy increments f(c + 1) - f(c), f(c) = c log2 c, of each point's law count on the left
    # (c its rank among its law's points along the normal) and on the right
    order = np.argsort(x, axis=1, kind="stable")
    x_sorted = np.take_along_axis(x, order, axis=1)
    count = np.bincount(x_law, minlength=n_laws)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    grouped = np.argsort(x_law[order] * p + np.arange(p), axis=1)     # by law, then along the normal
    rank = np.empty((m, p), dtype=np.int64)
    np.put_along_axis(rank, grouped, np.arange(p) - np.repeat(first, count), axis=1)
    c_left = count[x_law[order]]
    gain_left = _xlog2x(rank + 1) - _xlog2x(rank)
    gain_right = _xlog2x(c_left - rank) - _xlog2x(c_left - rank - 1)
    points = np.hstack([enter, leave, np.minimum.reduceat(enter[:, by_law], starts, axis=1),
                        np.maximum.reduceat(leave[:, by_law], starts, axis=1), x_sorted])
    kind = np.repeat(np.arange(5), [k, k, n_laws, n_laws, p])
    weight_left = np.hstack([np.zeros((m, 2 * k + 2 * n_laws)), gain_left])
    weight_right = np.hstack([np.zeros((m, 2 * k + 2 * n_laws)), gain_right])
    order = np.argsort(points, axis=1, kind="stable")
    points = np.take_along_axis(points, order, axis=1)
    count = [np.cumsum(kind[order] == t, axis=1)[:, :-1] for t in range(5)]
    nL, nR, lawsL, lawsR, pL = count[0], k - count[1], count[2], n_laws - count[3], count[4]
    fL = np.cumsum(np.take_along_axis(weight_left, order, axis=1), axis=1)[:, :-1]
    fR = weight_right.sum(axis=1, keepdims=True) - np.cumsum(np.take_along_axis(weight_right, order, axis=1),
                                                             axis=1)[:, :-1]
    cost = (_xlog2x(pL) - fL + _xlog2x(p - pL) - fR
            + _LAW_WEIGHT * (_xlog2x(lawsL) + _xlog2x(lawsR)))
    most = np.maximum(lawsL, lawsR)
    gap = np.diff(points, axis=1)
    ok = (gap > 0) & (nL < k) & (nR < k)
    if not np.any(ok):
        return None
    rows, cols = np.nonzero(ok)
    keys = [np.round(cost[ok], 9) if p >= _MIN_POINTS else np.zeros(ok.sum()), most[ok], (lawsL + lawsR)[ok],
            np.maximum(nL, nR)[ok], (nL + nR)[ok], -gap[ok]]
    i = np.lexsort(keys[::-1])[0]
    key = tuple(float(v[i]) for v in keys)
    r, c = rows[i], cols[i]
    return key, r, 0.5 * (points[r, c] + points[r, c + 1])


def _xlog2x(c):
    """c log2 c, 0 at 0."""
    c = np.asarray(c, float)
    return c * np.log2(np.maximum(c, 1.0))
