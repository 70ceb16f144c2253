"""Equal laws and equal hyperplanes, merged.

The regions that share a first-input law share a leaf, so the tree's leaves are the distinct laws; the
regions' facets, merged into distinct hyperplanes, are the normals the split search sweeps. Both compare
coefficients in the scaled parameter space t = (theta - c) / s in [-1, 1]^n, where the absolute
tolerances of :mod:`empc.tolerances` apply, and pair the close ones with a k-d tree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from empc import tolerances as tol


@dataclass(frozen=True, eq=False)
class FirstInputLaws:
    """A partition's distinct first-input laws ``u0 = F[l] @ theta + g[l]``, each region's ``label`` l, and
    the input bounds the evaluation clips to."""

    F: np.ndarray           # (n_laws, nu, n_theta)
    g: np.ndarray           # (n_laws, nu)
    label: np.ndarray       # (n_regions,)
    u_min: np.ndarray       # (nu,)
    u_max: np.ndarray       # (nu,)


def first_input_laws(partition, u0_from_z, u0_from_theta, u_min, u_max, who) -> FirstInputLaws:
    """The :class:`FirstInputLaws` of a partition, u0 = U_z z + U_theta theta; ValueError (its message
    starting with ``who``) for an empty partition or maps and bounds of the wrong shape."""
    regions = partition.regions
    if not len(regions):
        raise ValueError(f"{who}: the partition has no regions")
    lb, ub = np.asarray(partition.problem.lb, float), np.asarray(partition.problem.ub, float)
    n = lb.size
    Uz = np.atleast_2d(np.asarray(u0_from_z, float))
    Ut = np.atleast_2d(np.asarray(u0_from_theta, float))
    K = np.asarray(regions.K, float)
    nu, n_z = Uz.shape
    if Ut.shape != (nu, n) or K.shape[1:] != (n_z, n):
        raise ValueError(f"{who}: u0_from_z must be (nu, n_z = {K.shape[1]}) and u0_from_theta "
                         f"(nu, n_theta = {n}); got {Uz.shape} and {Ut.shape}")
    u_min = np.broadcast_to(np.asarray(u_min, float).reshape(-1), (nu,)).copy()
    u_max = np.broadcast_to(np.asarray(u_max, float).reshape(-1), (nu,)).copy()
    if np.any(np.isnan(u_min)) or np.any(np.isnan(u_max)) or np.any(u_min > u_max):
        raise ValueError(f"{who}: need u_min <= u_max, got {u_min} and {u_max}")
    F = np.einsum("ij,rjk->rik", Uz, K) + Ut
    g = np.asarray(regions.k, float) @ Uz.T
    label, first = merge_laws(F, g, 0.5 * (ub + lb), 0.5 * (ub - lb))
    return FirstInputLaws(F=F[first], g=g[first], label=label, u_min=u_min, u_max=u_max)


def merge_laws(F, g, c, s):
    """Law labels of the regions (numbered by first occurrence) and each label's first region.

    Laws i, j are the same when their coefficients on t, [F s, F c + g], agree to tol.SAME_LAW times
    the larger max-abs coefficient of the two. Copies of one law (the saturated law of thousands of
    regions) are merged first by hashing the coefficients on a grid of _COPY_GRID of that tolerance, so
    the pairs compared are among distinct laws only (the k-d tree's pairs grow with the square of the
    copies)."""
    coeffs = np.concatenate([(F * s).reshape(len(F), -1), F @ c + g], axis=1)
    size = np.max(np.abs(coeffs), axis=1)
    if not len(F):
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    grid = _COPY_GRID * tol.SAME_LAW * max(float(size.max()), np.finfo(float).tiny)
    _, copy_of, inverse = np.unique(np.round(coeffs / grid).astype(np.int64), axis=0, return_index=True,
                                    return_inverse=True)
    copy_of = copy_of[inverse.reshape(-1)]
    # a copy farther from its first than the tolerance (a law much smaller than the largest) stays apart
    apart = np.max(np.abs(coeffs - coeffs[copy_of]), axis=1) > tol.SAME_LAW * np.maximum(size, size[copy_of])
    copy_of[apart] = np.flatnonzero(apart)
    reps = np.unique(copy_of)
    pairs = cKDTree(coeffs[reps]).query_pairs(tol.SAME_LAW * float(size.max()), p=np.inf, output_type="ndarray")
    if len(pairs):
        a, b = reps[pairs[:, 0]], reps[pairs[:, 1]]
        gap = np.max(np.abs(coeffs[a] - coeffs[b]), axis=1)
        keep = gap <= tol.SAME_LAW * np.maximum(size[a], size[b])
        pairs = np.stack([a[keep], b[keep]], axis=1)
    else:
        pairs = np.zeros((0, 2), np.intp)
    copies = np.flatnonzero(copy_of != np.arange(len(F)))
    pairs = np.vstack([pairs, np.stack([copies, copy_of[copies]], axis=1)])
    return _components(len(F), pairs)


#: The grid of the copies' hash, as a fraction of tol.SAME_LAW times the largest coefficient.
_COPY_GRID = 0.01


def _components(m, pairs):
    """(label of each item, first item of each label) of the graph with edges ``pairs``, labels in
    order of first occurrence."""
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m)) if len(pairs) \
        else coo_matrix((m, m))
    _, comp = connected_components(graph, directed=False)
    _, first, inverse = np.unique(comp, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inverse], first[order]


def merge_hyperplanes(G, h):
    """Distinct hyperplanes among the rows G t = h (unit normals), either orientation: (A, b, the
    hyperplane of each row)."""
    points = np.hstack([G, h[:, None]])
    m = len(points)
    pairs = cKDTree(np.vstack([points, -points])).query_pairs(tol.SAME_HYPERPLANE, p=np.inf,
                                                              output_type="ndarray") % m
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    label, first = _components(m, pairs)
    return G[first], h[first], label
