"""The LPs that place a region on the sides of a hyperplane: max or min a't over the region's part in a
node's cell (its rows and the path hyperplanes that cut it), all of a node's in one call of the compiled
kernel (``native/locate.c``, the enumerator's ``lp_max`` from a point of the part). An LP the kernel
leaves (a start point off a row, an LP that did not end optimal) goes to HiGHS; one HiGHS cannot solve
either reports an infinite extent, so the region goes to that side (conservative)."""

from __future__ import annotations

import ctypes

import numpy as np
from scipy.optimize import linprog

from empc.native import Function, load, params

_OPTIMAL = 0


_INT, _DOUBLE, _POINTER = ctypes.c_int, ctypes.c_double, ctypes.c_void_p



#: locate.h's functions, as it declares them (tests/test_native.py compares).
_LOCATE_FUNCTIONS = (
    Function("side_lps", _INT, params("count:i, n:i, a:p, sense:p, region:p, offsets:p, G:p, h:p, A:p, b:p, "
                                       "width:i, codes:p, ncut:p, x:p, value:p, status:p")),
    Function("score_splits", _INT, params("count:i, n:i, J:p, A:p, b:p, m:i, S:p, P:p, inball:p, width:i, codes:p, "
                                           "ncut:p, offsets:p, G:p, h:p, plane:p, side:p, centres:p, radii:p, law:p, "
                                           "n_laws:i, lo:p, hi:p, margin:d, keys:p")),
)

#: Every function the Python binds, by header.
FUNCTIONS = {"locate.h": _LOCATE_FUNCTIONS}


class _Kernel:
    """``side_lps`` of ``native/locate.c``, through ctypes."""

    def __init__(self, lib):
        self._side_lps, self._score_splits = lib.side_lps, lib.score_splits

    def score_splits(self, facets, cell, J, law, n_laws, margin):
        """(len(J), 4) int64 keys of ``score_splits`` in locate.c; ``law`` the cell's labels 0 .. n_laws - 1."""
        n = facets.A.shape[1]
        J = np.ascontiguousarray(J, np.int64)
        S = np.ascontiguousarray(cell.S, np.int64)
        P = np.ascontiguousarray(cell.P, float)
        inball = np.ascontiguousarray(cell.inball, np.uint8)
        codes = np.ascontiguousarray(cell.cuts, np.int64)
        ncut = np.ascontiguousarray(cell.ncut, np.intc)
        law = np.ascontiguousarray(law, np.int64)
        keys = np.empty((len(J), 4), np.int64)
        if self._score_splits(len(J), n, J.ctypes.data, facets.A.ctypes.data, facets.b.ctypes.data, len(S),
                              S.ctypes.data, P.ctypes.data, inball.ctypes.data, codes.shape[1], codes.ctypes.data,
                              ncut.ctypes.data, facets.offsets.ctypes.data, facets.G.ctypes.data,
                              facets.h.ctypes.data, facets.plane.ctypes.data, facets.side.ctypes.data,
                              facets.centres.ctypes.data, facets.radii.ctypes.data, law.ctypes.data, n_laws,
                              facets.lo.ctypes.data, facets.hi.ctypes.data, margin, keys.ctypes.data) < 0:
            raise MemoryError("score_splits: out of memory")
        return keys

    def side_lps(self, facets, a, sense, region, codes, ncut, x):
        """(value, x, status) of the LPs (see ``side_lps`` in locate.c); x is overwritten."""
        count, n = x.shape
        a = np.ascontiguousarray(a, float)
        sense = np.ascontiguousarray(sense, np.intc)
        region = np.ascontiguousarray(region, np.int64)
        codes = np.ascontiguousarray(codes, np.int64)
        ncut = np.ascontiguousarray(ncut, np.intc)
        value, status = np.empty(count), np.empty(count, np.intc)
        width = codes.shape[1] if codes.ndim == 2 else 0
        if self._side_lps(count, n, a.ctypes.data, sense.ctypes.data, region.ctypes.data,
                          facets.offsets.ctypes.data, facets.G.ctypes.data, facets.h.ctypes.data,
                          facets.A.ctypes.data, facets.b.ctypes.data, width, codes.ctypes.data,
                          ncut.ctypes.data, x.ctypes.data, value.ctypes.data, status.ctypes.data) < 0:
            raise MemoryError("side_lps: out of memory")
        return value, x, status


#: The compiled kernel, None where empc was installed without a C compiler (then HiGHS solves them all).
_LIB = load("empc.locate._locate", _LOCATE_FUNCTIONS)
KERNEL = None if _LIB is None else _Kernel(_LIB)


def extents(facets, a, sense, region, codes, ncut, x):
    """Per LP k, max over region[k]'s part of sense[k] a't, given as a't (so the min for sense -1), and
    the point where it is reached: (value, points). x (count, n, float, contiguous) holds a point of each
    part and is overwritten. ``codes``, ``ncut``: the cuts of each part (rows of ``codes``, 2 j for
    a_j't <= b_j and 2 j + 1 for a_j't >= b_j, the first ``ncut`` of each)."""
    x = np.ascontiguousarray(x, float)
    if not len(x):
        return np.zeros(0), x
    if KERNEL is not None:
        value, x, status = KERNEL.side_lps(facets, a, sense, region, codes, ncut, x)
        left = np.flatnonzero(status != _OPTIMAL)
    else:
        value, left = np.empty(len(x)), np.arange(len(x))
    for k in left:
        value[k], x[k] = _highs(facets, a, sense[k], region[k], codes[k, :ncut[k]], x[k])
    return value, x


def _highs(facets, a, sense, r, codes, x0):
    """One LP of :func:`extents` by HiGHS: (value, point); (sense inf, x0) where it fails."""
    lo, hi = facets.offsets[r], facets.offsets[r + 1]
    sign = np.where(codes & 1, -1.0, 1.0)
    G = np.vstack([facets.G[lo:hi], sign[:, None] * facets.A[codes >> 1]])
    h = np.concatenate([facets.h[lo:hi], sign * facets.b[codes >> 1]])
    result = linprog(-sense * a, A_ub=G, b_ub=h, bounds=[(None, None)] * len(a), method="highs")
    if result.status != 0:
        return sense * np.inf, x0
    return float(a @ result.x), result.x


def boxes(facets):
    """(lo, hi), each (regions, n): the regions' bounding boxes, 2 n LPs each in the compiled kernel from
    the Chebyshev centres; without it the scaled box [-1, 1]^n (regions lie in it)."""
    k, n = facets.centres.shape
    if KERNEL is None or not k:
        return -np.ones((k, n)), np.ones((k, n))
    bounds = []
    region = np.arange(k, dtype=np.int64)
    codes, ncut = np.zeros((k, 0), np.int64), np.zeros(k, np.intc)
    for sense in (-1, 1):
        columns = []
        for axis in range(n):
            value, _ = extents(facets, np.eye(n)[axis], np.full(k, sense, np.intc), region, codes, ncut,
                               facets.centres.copy())
            columns.append(value)
        bounds.append(np.clip(np.stack(columns, axis=1), -1.0, 1.0))
    return bounds[0], bounds[1]
