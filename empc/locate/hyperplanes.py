"""The regions' facets in the scaled space t = (theta - c) / s, as one table of distinct hyperplanes.

Each region row ``G_i t <= h_i`` (unit-norm normal) is the hyperplane ``a_j't = b_j`` of one id j, with the
region on its left (``a_j't <= b_j``, side +1) or its right (side -1). Rows are merged by hashing their
coefficients rounded to a grid of ``_GRID`` after a sign canonicalisation (the first coefficient of
magnitude above ``_LEADING`` made positive), as ParametricDAQP's ``get_halfplanes`` does, so the facet two
neighbours share is one hyperplane seen from both sides. A row merged with a representative it differs
from by more than ``tol.SAME_HYPERPLANE`` (rounding at a grid cell's edge puts two such rows apart,
never together beyond the grid) does not count as that hyperplane's facet: its region is then placed by
an LP like any other.

Candidates for a split are the hyperplanes with a neighbour across (interior facets): a facet of
Theta_f has every region on one side, so it separates nothing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from empc import tolerances as tol
from empc.locate.lp import boxes
from empc.mpqp.polytope import to_scaled

#: Grid of the rounded coefficients that are hashed (unit normals, offsets in the scaled box).
_GRID = 1e-9

#: The sign of a row is that of its first coefficient above this in magnitude.
_LEADING = 1e-6


@dataclass(frozen=True, eq=False)
class Facets:
    """The partition's rows in t and their hyperplanes.

    Attributes
    ----------
    G, h : (rows, n), (rows,) region rows G t <= h, unit-norm, region r's at ``offsets[r]:offsets[r + 1]``
    offsets : (regions + 1,) int64
    A, b : (planes, n), (planes,) the distinct hyperplanes a't = b
    plane : (rows,) int64, each row's hyperplane
    side : (rows,) int8, +1 when the row's region is on the left of its hyperplane, -1 on the right,
        0 when the row only approximates it (no facet knowledge)
    interior : (planes,) bool, the hyperplanes that are a facet with a neighbour across (candidates)
    centres, radii : (regions, n), (regions,) a ball in each region (its Chebyshev centre in t, the
        radius of the largest ball about it the rows allow)
    lo, hi : (regions, n) the regions' bounding boxes (``lp.boxes``), which bound a't over a region
        without an LP
    """

    G: np.ndarray
    h: np.ndarray
    offsets: np.ndarray
    A: np.ndarray
    b: np.ndarray
    plane: np.ndarray
    side: np.ndarray
    interior: np.ndarray
    centres: np.ndarray
    radii: np.ndarray
    lo: np.ndarray = None
    hi: np.ndarray = None

    @property
    def n_planes(self) -> int:
        return len(self.b)


def scaled_facets(regions, c, s) -> Facets:
    """The :class:`Facets` of a partition's regions (``Partition.regions``) in t = (theta - c) / s."""
    G, h = to_scaled(np.asarray(regions.E, float), np.asarray(regions.e, float), c, s)
    G, h = np.ascontiguousarray(G), np.ascontiguousarray(h)
    offsets = np.asarray(regions.offsets, np.int64)
    big = np.abs(G) > _LEADING
    lead = np.argmax(big, axis=1)
    sign = np.where(G[np.arange(len(G)), lead] < 0, -1.0, 1.0)
    sign[~big.any(axis=1)] = 1.0
    P = np.hstack([G, h[:, None]]) * sign[:, None]
    keys = np.round(P / _GRID).astype(np.int64)
    _, first, plane = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    plane = plane.reshape(-1)
    order = np.argsort(first, kind="stable")              # hyperplanes numbered by first row
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    plane, first = rank[plane], first[order]
    A, b = P[first, :-1].copy(), P[first, -1].copy()
    close = np.max(np.abs(P - P[first][plane]), axis=1) <= tol.SAME_HYPERPLANE
    side = np.where(close, sign, 0.0).astype(np.int8)
    has_neighbour = np.asarray(regions.neighbours.count) > 0
    interior = np.zeros(len(b), bool)
    interior[plane[has_neighbour]] = True
    centres = (np.asarray(regions.centers, float) - c) / s
    owner = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    slack = h - np.einsum("ij,ij->i", G, centres[owner])
    radii = np.minimum.reduceat(slack, offsets[:-1]) if len(slack) else np.zeros(0)
    facets = Facets(G=G, h=h, offsets=offsets, A=np.ascontiguousarray(A), b=b, plane=plane.astype(np.int64),
                    side=side, interior=interior, centres=np.ascontiguousarray(centres), radii=radii)
    lo, hi = boxes(facets)
    return dataclasses.replace(facets, lo=np.ascontiguousarray(lo), hi=np.ascontiguousarray(hi))
