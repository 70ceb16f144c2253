"""The split search of a node: which hyperplanes are tried, and in which order.

Candidates are the hyperplanes of the node's regions' interior facets not yet on the node's path; of
more than ``_CANDIDATES``, a sample fixed by the ids (a hash order, the same in any process) and up to
``_PIVOT_PLANES`` facets of the ``_PIVOTS`` regions whose points lie nearest the median of the node's
points (facets through the middle of the cell).

They are ranked without an LP (:func:`ranked`, ParametricDAQP's criteria on estimated sides): a region
with the hyperplane as a facet is on its own side only; one whose Chebyshev ball lies in the cell and
crosses the hyperplane by more than ``tol.REDUNDANCY`` is on both; any other is put on the side of its
point in the cell, an optimistic guess. The build (:func:`.build.decide`) then scores the best of them
exactly with the compiled kernel (``score_splits``: the sides of :func:`.build.place`, with LPs) and
places them in that order. The key, smallest first: the larger number of laws of the two sides (the
depth below the node), the regions on both sides (the duplication), the larger number of regions, the
summed number of laws, the hyperplane id (determinism). On cart-pole Nu = 6 exact scores of 32
candidates give 1,540 nodes, the estimate's best 4 placed 3,784, its best one 7,667.
"""

from __future__ import annotations

import numpy as np

from empc import tolerances as tol

#: Hyperplanes ranked at one node at most (by the estimate; the best few are then placed exactly) ...
_CANDIDATES = 256

#: ... of which up to this many are facets of the _PIVOTS regions nearest the median of the node's
#: points, the others a sample of its facets.
_PIVOT_PLANES = 32
_PIVOTS = 2


def rows_of(facets, S):
    """The rows of the regions S, concatenated, and the position in S of each row's region."""
    first, last = facets.offsets[S], facets.offsets[S + 1]
    counts = last - first
    owner = np.repeat(np.arange(len(S)), counts)
    rows = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts) + np.repeat(first, counts)
    return rows, owner


def candidates(facets, S, P, path, rows):
    """The hyperplane ids to score at a node of regions S with points P (sorted by id): path, the ids on
    its path; rows, the regions' rows (:func:`rows_of`)."""
    ids = np.unique(facets.plane[rows])
    ids = ids[facets.interior[ids]]
    if path:
        ids = np.setdiff1d(ids, np.fromiter(path, np.int64, len(path)), assume_unique=True)
    if len(ids) <= _CANDIDATES:
        return ids
    # a sample that depends on the ids only (the same in any process): the smallest hashes
    sample = ids[np.argsort(_hash(ids), kind="stable")[:_CANDIDATES - _PIVOT_PLANES]]
    median = np.median(P, axis=0)
    pivots = S[np.lexsort((S, np.sum((P - median) ** 2, axis=1)))[:_PIVOTS]]
    near = np.unique(np.concatenate([facets.plane[facets.offsets[r]:facets.offsets[r + 1]] for r in pivots]))
    near = np.intersect1d(near, ids, assume_unique=True)[:_PIVOT_PLANES]
    return np.union1d(sample, near)


def _hash(ids):
    """A fixed pseudo-random order of hyperplane ids (Knuth's multiplicative hash)."""
    return (ids.astype(np.uint64) * np.uint64(2654435761)) % np.uint64(1 << 32)


def estimated_sides(facets, S, P, inball, J, rows, owner):
    """(left, right), each (len(S), len(J)) bool: the sides of the regions S (points P, balls in the cell
    where ``inball``; rows and owner of :func:`rows_of`) for each hyperplane of J, as the module docstring
    estimates them."""
    planes = facets.plane[rows]
    at = np.minimum(np.searchsorted(J, planes), len(J) - 1)
    facet = (J[at] == planes) & (facets.side[rows] != 0)
    known_left = np.zeros((len(S), len(J)), bool)
    known_right = np.zeros((len(S), len(J)), bool)
    known_left[owner[facet], at[facet]] = facets.side[rows[facet]] > 0
    known_right[owner[facet], at[facet]] = facets.side[rows[facet]] < 0
    A, b = facets.A[J], facets.b[J]
    d = P @ A.T - b
    dc = facets.centres[S] @ A.T - b
    cross = inball[:, None] & (np.abs(dc) < facets.radii[S][:, None] - tol.REDUNDANCY)
    known = known_left | known_right
    left = known_left | (~known & (cross | (d <= 0)))
    right = known_right | (~known & (cross | (d > 0)))
    return left, right


def law_counts(law, n_laws, sides):
    """The number of distinct laws among the regions of each column of ``sides`` ((regions, k) bool),
    ``law`` the regions' labels 0 .. n_laws - 1."""
    k = sides.shape[1]
    rows, cols = np.nonzero(sides)
    seen = np.zeros(k * n_laws, bool)
    seen[cols * n_laws + law[rows]] = True
    return seen.reshape(k, n_laws).sum(axis=1)


def ranked(facets, S, P, inball, law, n_laws, J, rows, owner):
    """The hyperplanes J in the order of their keys (module docstring), best first."""
    left, right = estimated_sides(facets, S, P, inball, J, rows, owner)
    laws_left, laws_right = law_counts(law, n_laws, left), law_counts(law, n_laws, right)
    n_left, n_right = left.sum(axis=0), right.sum(axis=0)
    both = (left & right).sum(axis=0)
    order = np.lexsort((J, laws_left + laws_right, np.maximum(n_left, n_right), both,
                        np.maximum(laws_left, laws_right)))
    return J[order]
