"""The enumerator's compiled kernel (``_lp.c``), called through ctypes: a critical region in one call
(:class:`RegionKernel`), the ratio test's pieces of a facet, the minimal form's LP loop and single LPs
from a feasible point (Chebyshev balls).

``_lp`` is an optional extension module, built by ``pip install`` where a C compiler is available;
without it :data:`KERNEL` is None and the enumerator computes each region in Python, its LPs one by one
with DAQP (:mod:`empc.mpqp.polytope`): the same regions, facets and laws, at 2-5x the time on POP mpQP1
problems of 60-1,047 regions.
"""

from __future__ import annotations

import ctypes
import importlib.util

import numpy as np

from .. import tolerances as tol

_INT, _DOUBLE = ctypes.c_int, ctypes.c_double
_POINTER = ctypes.c_void_p


class Kernel:
    """The C functions, with the calls the minimal form needs."""

    def __init__(self, path):
        lib = ctypes.CDLL(path)
        self._minimal_rows = lib.minimal_rows
        self._minimal_rows.restype = _INT
        self._minimal_rows.argtypes = [_INT, _INT] + [_POINTER] * 5 + [_INT, _INT] + [_POINTER] * 2 + \
            [_INT, _DOUBLE, _DOUBLE, _POINTER]
        self._lp_max = lib.lp_max
        self._lp_max.restype = _INT
        self._lp_max.argtypes = [_INT, _INT] + [_POINTER] * 5 + [_INT, _DOUBLE]
        self.critical_region = lib.critical_region
        self.critical_region.restype = _INT
        self.critical_region.argtypes = [_POINTER, _POINTER, _INT, _POINTER]
        self.region_work = lib.region_work
        self.region_work.restype = _INT
        self.region_work.argtypes = [_INT, _INT, _INT]
        self.max_n = ctypes.c_int.in_dll(lib, "max_n").value
        self._facet_ball = lib.facet_ball
        self._facet_ball.restype = _INT
        self._facet_ball.argtypes = [_INT, _INT, _POINTER, _POINTER, _INT, _INT, _POINTER, _POINTER] + \
            [_DOUBLE] * 4 + [_POINTER]
        self._exchange_pieces = lib.exchange_pieces
        self._exchange_pieces.restype = _INT
        self._exchange_pieces.argtypes = [_INT, _INT, _POINTER, _POINTER, _INT, _POINTER, _INT, _POINTER,
                                          _POINTER] + [_DOUBLE] * 5 + [_POINTER]

    def minimal_rows(self, G, g, center, rows, implied, start, bound, keep, in_box):
        """Decide rows[start:] of the minimal form in turn (see ``minimal_rows`` in _lp.c; ``in_box``:
        the set lies in [-1, 1]^n): updates ``bound`` (float64) and ``keep`` (uint8) in place; returns
        (position of the first row left undecided or len(rows), LPs solved). G, g, center, rows
        (intc), implied (uint8) contiguous."""
        m, n = G.shape
        lps = ctypes.c_int(0)
        stop = self._minimal_rows(m, n, G.ctypes.data, g.ctypes.data, center.ctypes.data, rows.ctypes.data,
                                  implied.ctypes.data, len(rows), start, bound.ctypes.data, keep.ctypes.data,
                                  int(in_box), tol.REDUNDANCY, tol.LP, ctypes.addressof(lps))
        return stop, lps.value

    def facet_ball(self, G, g, f, E, e):
        """The radius of the largest ball in {G_i x <= g_i, i != f; E x <= e} within G_f x = g_f, capped at
        1 (unit-norm rows, contiguous float64): (status, radius), status 0 decided, 1 empty, 2 not
        decided here (the caller solves the LP). The C calls it from exchange_pieces; this is its
        handle for tests."""
        m, n = G.shape
        radius = ctypes.c_double(np.nan)
        status = self._facet_ball(m, n, G.ctypes.data, g.ctypes.data, f, len(e), E.ctypes.data, e.ctypes.data,
                                  1.0, tol.ZERO_ROW, tol.LP, tol.MIN_RADIUS, ctypes.addressof(radius))
        return status, radius.value

    def exchange_pieces(self, G, g, f, center, ratios, skip, margin):
        """Which exchanges of the dual ratio test across facet f of {G t <= g} cover a piece of it (see
        exchange_pieces in _lp.c): (keep, LPs solved), keep[k] 0 or 1, or 2 if the caller decides.
        G, g, center, ratios contiguous float64; skip a list of bools."""
        m, n = G.shape
        skip = np.array(skip, dtype=np.uint8)
        keep = np.empty(len(ratios), dtype=np.uint8)
        lps = self._exchange_pieces(m, n, G.ctypes.data, g.ctypes.data, f, center.ctypes.data, len(ratios),
                                    ratios.ctypes.data, skip.ctypes.data, margin, tol.ZERO_ROW, tol.REDUNDANCY,
                                    tol.LP, tol.MIN_RADIUS, keep.ctypes.data)
        if lps < 0:
            raise MemoryError("the kernel's exchange_pieces")
        return keep.tolist(), lps

    def lp_max(self, A, b, c, x):
        """max c'x s.t. A x <= b from the feasible x (updated in place): (status, multipliers); status 0
        is optimal, 1 unbounded, 2 out of iterations, 3 a (numerically) dependent working set."""
        m, n = A.shape
        y = np.zeros(m)
        status = self._lp_max(m, n, A.ctypes.data, b.ctypes.data, c.ctypes.data, x.ctypes.data, y.ctypes.data,
                              50 * (m + n), np.inf)
        return status, y


#: critical_region's statuses: the region (its facets compact, with their steps), none (dependent,
#: empty or lower-dimensional), an identically zero multiplier to drop, and two the caller finishes in
#: Python: the Chebyshev ball (from the reps) or a row of the minimal form (from the ball).
REGION_OK, REGION_REJECTED, REGION_WEAK, REGION_BALL, REGION_ROW = range(5)


class _Problem(ctypes.Structure):
    _fields_ = [("m", _INT), ("nv", _INT), ("n", _INT)] + [(name, _POINTER) for name in
                                                          ("M", "dD", "L", "HinvF", "Hinvf", "usable")] + \
               [(name, _DOUBLE) for name in ("zero_row", "rank", "redundancy", "same_hyperplane", "min_radius",
                                             "feasibility")]


class _Region(ctypes.Structure):
    _fields_ = [(name, _INT) for name in ("reps", "weak", "lps", "facets")] + [("radius", _DOUBLE)] + \
               [(name, _POINTER) for name in ("Qt", "W", "lam", "Kz", "kz", "G", "g", "center", "bound", "start",
                                              "kind", "index", "keep", "Gf", "gf", "alpha", "fstart", "fkind",
                                              "findex", "outside", "work", "iwork")]


class RegionKernel:
    """critical_region of _lp.c for one least-distance mpQP (min 1/2 |v|^2 s.t. M v <= d + D t,
    z = L^{-T} v - H^{-1}(f + F t)): the arrays it reads, and the buffers it writes, made once."""

    def __init__(self, kernel, M, dD, usable, L, Hinv_F, Hinv_f):
        """Needs nv and n + 1 at most ``kernel.max_n``."""
        m, nv = M.shape
        n = dD.shape[1] - 1
        P = m + 2 * n
        self._call = kernel.critical_region
        self._data = [np.ascontiguousarray(a, dtype=float) for a in (M, dD, L, Hinv_F, Hinv_f)]
        self._data.append(np.ascontiguousarray(usable, dtype=np.uint8))
        self.problem = _Problem(m, nv, n, *(a.ctypes.data for a in self._data), tol.ZERO_ROW, tol.RANK,
                                tol.REDUNDANCY, tol.SAME_HYPERPLANE, tol.MIN_RADIUS, tol.LP)
        self.Qt, self.W, self.lam = np.empty(nv * nv), np.empty(nv * nv), np.empty(nv * (n + 1))
        self.Kz, self.kz, self.G, self.g = np.empty((nv, n)), np.empty(nv), np.empty((P, n)), np.empty(P)
        self.center, self.bound = np.empty(n), np.empty(P)
        self.start, self.kind, self.index = np.empty(P + 1, np.intc), np.empty(P, np.intc), np.empty(P, np.intc)
        self.keep = np.empty(P, np.uint8)
        self.Gf, self.gf, self.alpha = np.empty((P, n)), np.empty(P), np.empty(P * nv)
        self.fstart, self.fkind, self.findex = np.empty(P + 1, np.intc), np.empty(P, np.intc), np.empty(P, np.intc)
        self.outside = np.empty(P, np.uint8)
        self._work, self._iwork = np.empty(kernel.region_work(m, nv, n)), np.empty(4 * P, np.intc)
        self.out = _Region(0, 0, 0, 0, 0.0, *(a.ctypes.data for a in (
            self.Qt, self.W, self.lam, self.Kz, self.kz, self.G, self.g, self.center, self.bound, self.start,
            self.kind, self.index, self.keep, self.Gf, self.gf, self.alpha, self.fstart, self.fkind, self.findex,
            self.outside, self._work, self._iwork)))
        self._key = np.empty(m, np.intc)
        self._pointers = ctypes.addressof(self.problem), self._key.ctypes.data, ctypes.addressof(self.out)
        self.nv, self.n = nv, n

    def __call__(self, key):
        """critical_region for the sorted active set ``key``: its status; the results are in this
        object's arrays (valid until the next call) and ``out``."""
        self._key[:len(key)] = key
        problem, key_pointer, out = self._pointers
        return self._call(problem, key_pointer, len(key), out)


def _load():
    spec = importlib.util.find_spec(f"{__package__}._lp")
    return None if spec is None or spec.origin is None else Kernel(spec.origin)


KERNEL = _load()
