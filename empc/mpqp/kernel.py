"""The enumerator's compiled kernel (``native/lp.c``, ``native/explore.c``), called through ctypes: a critical region
in one call (:class:`RegionKernel`), the ratio test's pieces of a facet, the minimal form's LP loop and
single LPs from a feasible point (Chebyshev balls), and the exploration across the regions' facets
(:class:`Explorer`), which calls back into the Python for what it leaves.

``_lp`` is an optional extension module, built by ``pip install`` where a C compiler is available, and
loaded by :mod:`empc.native` from the declarations below (lp.h and explore.h give the same), its structs'
layouts checked; without it :data:`KERNEL` is None and the enumerator computes each region and explores
in Python, its LPs one by one with DAQP (:mod:`empc.mpqp.polytope`): the same regions, facets and laws,
several times slower.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import sys

import numpy as np

from empc import tolerances as tol
from empc.mpqp.partition import Ragged
from empc.native import Function, Mirror, load, params

_INT, _DOUBLE = ctypes.c_int, ctypes.c_double
_POINTER = ctypes.c_void_p



#: lp.h's functions, as it declares them (tests/test_native.py compares).
_LP_FUNCTIONS = (
    Function("minimal_rows", _INT, params("m:i, n:i, G:p, g:p, center:p, rows:p, implied:p, n_rows:i, start:i, "
                                           "bound:p, keep:p, in_box:i, redundancy:d, feasibility:d, lps:p")),
    Function("lp_max", _INT, params("m:i, n:i, A:p, b:p, c:p, x:p, y:p, max_iterations:i, above:d")),
    Function("lp_bounds", _INT, params("m:i, n:i, A:p, b:p, count:i, C:p, x0:p, box:d, x:p, y:p, bound:p")),
    Function("simplex", _INT, params("m:i, n:i, A:p, b:p, c:p, x:p, y:p, max_iterations:i, above:d, W:p, size:p, "
                                      "QR:p")),
    Function("critical_region", _INT, params("pb:p, key:p, k:i, out:p")),
    Function("region_work", _INT, params("m:i, nv:i, n:i")),
    Function("facet_ball", _INT, params("m:i, n:i, G:p, g:p, f:i, m2:i, E:p, e:p, cap:d, zero_row:d, "
                                         "feasibility:d, min_radius:d, radius:p")),
    Function("exchange_pieces", _INT, params("m:i, n:i, G:p, g:p, f:i, center:p, p:i, ratios:p, skip:p, "
                                              "margin:d, zero_row:d, redundancy:d, feasibility:d, min_radius:d, "
                                              "keep:p")),
    Function("balls", _INT, params("count:i, n:i, span:p, G:p, h:p, mc:i, Gc:p, hc:p, x0:p, doubt:d, thin:d, "
                                    "centre:p, radius:p, decided:p")),
)

#: cover.h's functions (the coverage certificate's batch, empc/mpqp/coverage.py).
_COVER_FUNCTIONS = (
    Function("cover_facets", _INT, params("n:i, G:p, g:p, offsets:p, regions:i, row_at:p, row_count:p, values:p, "
                                           "region_centres:p, count:i, facet:p, region:p, slack:d, offset_tol:d, "
                                           "coverage:d, step:d, max_pieces:i, verdict:p, lps:p")),
    Function("regions_holding", _INT, params("n:i, G:p, g:p, offsets:p, count:i, lo:p, hi:p, t:p, margin:d, "
                                              "found:p, value:p")),
    Function("regions_in_tree", _INT, params("n:i, G:p, g:p, offsets:p, count:i, leaves:i, leaf_size:i, "
                                              "node_lo:p, node_hi:p, order:p, lo:p, hi:p, points:i, t:p, margin:d, "
                                              "found:p, value:p")),
)


class Kernel:
    """The C functions, with the calls the minimal form needs."""

    def __init__(self, lib):
        self.lib = lib
        self._minimal_rows, self._lp_max, self._facet_ball = lib.minimal_rows, lib.lp_max, lib.facet_ball
        self._exchange_pieces, self._balls = lib.exchange_pieces, lib.balls
        self.critical_region, self.region_work = lib.critical_region, lib.region_work
        self.max_n = ctypes.c_int.in_dll(lib, "max_n").value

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

    def balls(self, G, h, span, Gc, hc, x0, doubt, thin):
        """The largest balls in the polytopes {G[span[k, 0]:span[k, 1]] t <= h[...], Gc t <= hc}, radii
        capped at 1, from the feasible [t; r] of x0's rows (see ``balls`` in _lp.c): (centres, radii,
        decided), the first two valid where decided. Arrays contiguous, float64 and span intc."""
        count, n = x0.shape[0], x0.shape[1] - 1
        centres, radii = np.zeros((count, n)), np.full(count, np.nan)
        decided = np.zeros(count, dtype=np.uint8)
        if self._balls(count, n, span.ctypes.data, G.ctypes.data, h.ctypes.data, len(hc), Gc.ctypes.data,
                       hc.ctypes.data, x0.ctypes.data, doubt, thin, centres.ctypes.data, radii.ctypes.data,
                       decided.ctypes.data) < 0:
            raise MemoryError("the kernel's balls")
        return centres, radii, decided.astype(bool)

    def lp_bounds(self, A, b, C, x0, box):
        """Proved upper bounds of max C_j'x over {A x <= b} (inside |x|_inf <= box), each LP from the
        feasible x0 (``lp_bounds`` in lp.c); inf where not proved. Arrays contiguous float64."""
        m, n = A.shape
        bound = np.empty(len(C))
        x, y = np.empty(n), np.empty(m)
        self.lib.lp_bounds(m, n, A.ctypes.data, b.ctypes.data, len(C), C.ctypes.data, x0.ctypes.data, box,
                           x.ctypes.data, y.ctypes.data, bound.ctypes.data)
        return bound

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


_FINISH = ctypes.CFUNCTYPE(_INT, ctypes.POINTER(_INT), _INT, _INT)
_COVER = ctypes.CFUNCTYPE(None, _INT, _INT)
_WIDTH = ctypes.CFUNCTYPE(_INT, _INT, _INT, _INT, ctypes.POINTER(_DOUBLE), _INT)
#: explore.h's functions, as it declares them.
_EXPLORER_FUNCTIONS = (
    Function("ex_new", _POINTER, (("pb", _POINTER), ("out", _POINTER), ("max_regions", _INT), ("margin", _DOUBLE),
                                  ("close", _DOUBLE), ("finish", _FINISH), ("cover", _COVER), ("width", _WIDTH),
                                  ("threads", _INT))),
    Function("ex_free", None, params("X:p")),
    Function("ex_facets", None, params("X:p, G:p, g:p, nb_at:p, nb_n:p")),
    Function("ex_release", None, params("X:p")),
    Function("ex_drop", None, params("pool:p")),
    Function("ex_lookup", _INT, params("X:p, key:p, k:i")),
    Function("ex_add", _INT, params("X:p, id:i")),
    Function("ex_push", _INT, params("X:p, r:i")),
    Function("ex_explore", _INT, params("X:p, budget:i")),
    Function("ex_store", _INT, params("X:p, key:p, k:i, nf:i, G:p, g:p, start:p, kind:p, index:p, outside:p, "
                                       "alpha:p, lam:p, center:p, radius:d, Kz:p, kz:p")),
    Function("ex_compute", _INT, params("X:p, count:i, keys:p, sizes:p, status:p, weak:p, lps:p")),
    Function("ex_offer", _INT, params("X:p, count:i, keys:p, sizes:p, status:p, weak:p, lps:p, exact:p, nf:p, G:p, "
                                       "g:p, tag_n:p, kind:p, index:p, outside:p, alpha:p, lam:p, center:p, "
                                       "radius:p, Kz:p, kz:p")),
    Function("ex_ahead", _INT, params("X:p, ids:p, count:i, keys:p, sizes:p, from:p, cap:i")),
)
_OVER_BUDGET = -3              # the C's codes: -2 out of memory, -4 a callback raised (failed)


class _Pool(ctypes.Structure):
    _fields_ = [("data", _POINTER), ("n", _INT), ("cap", _INT)]


_POOLS = {"k": np.intc, "nf": np.intc, "key_at": np.intc, "facet_at": np.intc, "lam_at": np.intc,
          "alpha_at": np.intc, "radius": np.float64, "center": np.float64, "Kz": np.float64, "kz": np.float64,
          "keys": np.intc, "G": np.float64, "g": np.float64, "outside": np.uint8, "tag_n": np.intc,
          "tag_at": np.intc, "nb_n": np.intc, "nb_at": np.intc, "tkind": np.intc, "tindex": np.intc,
          "lam": np.float64, "alpha": np.float64, "nbs": np.intc, "order": np.intc, "boundary": np.intc,
          "list": np.intc}


class _ExplorerState(ctypes.Structure):
    """The head of _explore.c's Explorer: its pools, the next region to cross, its LPs, the active sets
    rejected, the LPs by HiGHS of the results offered, and whether a callback raised."""
    _fields_ = [(name, _Pool) for name in _POOLS] + \
               [(name, _INT) for name in ("head", "lps", "rejected", "exact_lps", "failed")]


#: The pools of the regions :meth:`Explorer.compute` stores, in ex_offer's order.
_OFFERED = ("nf", "G", "g", "tag_n", "tkind", "tindex", "outside", "alpha", "lam", "center", "radius", "Kz", "kz")


@dataclasses.dataclass(frozen=True)
class Computed:
    """Critical regions computed apart from an exploration (:meth:`Explorer.compute`): the sets (flat
    ``keys``, their ``sizes``), critical_region's status of each, its identically zero multiplier's
    constraint (or -1), its LPs and of those the ones HiGHS solved (``exact``, where the Python finished
    the region); the regions of REGION_OK, in order, as the pools hold them (``regions``); and the sets
    one step across their facets (``ahead``)."""

    keys: np.ndarray
    sizes: np.ndarray
    status: np.ndarray
    weak: np.ndarray
    lps: np.ndarray
    exact: np.ndarray
    regions: dict
    ahead: list

    def sets(self) -> list[tuple[int, ...]]:
        """The sets, as sorted tuples."""
        ends = np.cumsum(self.sizes).tolist()
        flat = self.keys.tolist()
        return [tuple(flat[a:b]) for a, b in zip([0] + ends[:-1], ends)]

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.keys, self.sizes, self.status, self.weak, self.lps, self.exact)) + \
            sum(a.nbytes for a in self.regions.values())


def flat_sets(sets):
    """Sorted active sets as one int array and their sizes (the C's keys, sizes)."""
    sizes = np.array([len(key) for key in sets], np.intc)
    keys = np.fromiter((i for key in sets for i in key), np.intc, int(sizes.sum()))
    return np.ascontiguousarray(keys), sizes


class StoredRegion:
    """A region the explorer holds, by id: its active set, facets G t <= g, ball and law."""

    __slots__ = ("id", "active", "G", "g", "center", "radius", "Kz", "kz")

    def __init__(self, id, active, G, g, center, radius, Kz, kz):
        self.id, self.active, self.G, self.g = id, active, G, g
        self.center, self.radius, self.Kz, self.kz = center, radius, Kz, kz


class Explorer:
    """_explore.c's exploration for one :class:`RegionKernel`, with the Python callbacks it hands what it
    does not decide: ``finish(key, status)`` (the id of a region critical_region left, stored with
    :meth:`store`, or -1 for none), ``cover(r, f)`` (the regions found across facet f of found region r,
    pushed with :meth:`push`) and ``width(id, f, ratios, k)`` (whether exchange k's piece holds a ball).
    An exception in a callback stops the C and is raised from the call that started it;
    ``over_budget()`` makes the error for more than ``max_regions`` regions. With ``threads`` > 1 the C
    runs threads - 1 worker threads computing regions ahead of the loop (the same regions)."""

    def __init__(self, kernel: Kernel, region: RegionKernel, max_regions, margin, close, finish, cover, width,
                 over_budget, threads=1):
        self._lib, self._over_budget, self._error = kernel.lib, over_budget, None
        self.n, self.nv = region.n, region.nv
        self._region = region                    # its buffers and problem, which the C reads
        n1 = region.n + 1
        self._guarded = (self._guard(lambda key, k, status: finish(tuple(key[:k]), status)), self._guard(cover),
                         self._guard(lambda id, f, p, ratios, k: int(width(
                             id, f, np.ctypeslib.as_array(ratios, (p * n1,)).reshape(p, n1).copy(), k))))
        self._callbacks = tuple(kind(call) for kind, call in zip((_FINISH, _COVER, _WIDTH), self._guarded))
        self._x = self._lib.ex_new(ctypes.addressof(region.problem), ctypes.addressof(region.out), max_regions,
                                   margin, close, *self._callbacks, threads)
        if not self._x:
            raise MemoryError("the kernel's explorer")
        self.state = ctypes.cast(self._x, ctypes.POINTER(_ExplorerState)).contents
        self._key = np.empty(region.problem.m + 1, np.intc)
        self._released = False                   # by stacked: the C's tables and most pools freed

    def close(self):
        """Free the C's pools (the regions are copied out by :meth:`stacked`)."""
        if getattr(self, "_x", None):
            self._lib.ex_free(self._x)
            self._x = self.state = None

    __del__ = close

    def _guard(self, call):
        """call for the C: an exception it raises is kept, to be raised where the C returns."""
        def guarded(*args):
            try:
                return call(*args)
            except BaseException as error:
                self._failed(error)
                return 0
        return guarded

    def _failed(self, error):
        self._error = self._error or error
        self.state.failed = 1

    def _open(self):
        """RuntimeError once :meth:`stacked` has released the exploration's state (the C would read
        freed pools)."""
        if self._released:
            raise RuntimeError("the explorer's pools were released by stacked(): the exploration is over")

    def _call(self, function, *args, lowest=0):
        """function(explorer, *args) of the C, which may call back: its code, or the error a code below
        ``lowest`` stands for. An exception raised as a callback starts (a signal's handler, as
        KeyboardInterrupt), before its own handler, reaches sys.unraisablehook and leaves the C a void
        value: the hook here keeps it and tells the C."""
        previous = sys.unraisablehook

        def keep(unraisable):
            if any(unraisable.object is call for call in self._guarded):
                self._failed(unraisable.exc_value)
            else:
                previous(unraisable)

        sys.unraisablehook = keep
        try:
            code = function(self._x, *args)
        finally:
            sys.unraisablehook = previous
        if self.state.failed:
            self.state.failed = 0
            error, self._error = self._error, None
            raise error
        return self._check(code, lowest)

    def _check(self, code, lowest=0):
        """code, or the error a code below ``lowest`` stands for"""
        if code >= lowest:
            return code
        if code == _OVER_BUDGET:
            raise self._over_budget()
        raise MemoryError("the kernel's explorer")

    def lookup(self, key) -> int:
        """The id of the region of the sorted active set ``key`` (the one found if found; computed if
        new), or -1 if it has none."""
        self._open()
        self._key[:len(key)] = key
        return self._call(self._lib.ex_lookup, self._key.ctypes.data, len(key), lowest=-1)

    def add(self, id) -> int:
        """The region ``id`` found: its index among the regions found."""
        self._open()
        return self._call(self._lib.ex_add, id)

    def push(self, r):
        """Region r found across the facet being covered."""
        self._open()
        self._check(self._lib.ex_push(self._x, r))

    def explore(self, budget) -> bool:
        """Cross the facets of up to ``budget`` more regions; whether all found are crossed."""
        self._open()
        return bool(self._call(self._lib.ex_explore, budget))

    def store(self, key, G, g, tags, outside, alpha, lam, center, radius, Kz, kz) -> int:
        """Store a region the Python finished (its tags as lists of (kind, index) per facet); its id."""
        self._open()
        start = np.cumsum([0] + [len(t) for t in tags], dtype=np.intc)
        flat = np.array([tag for t in tags for tag in t], dtype=np.intc).reshape(-1, 2)
        kind, index = np.ascontiguousarray(flat[:, 0]), np.ascontiguousarray(flat[:, 1])
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (G, g)] + [start, kind, index] + \
            [np.ascontiguousarray(outside, dtype=np.uint8)] + \
            [np.ascontiguousarray(a, dtype=float) for a in (alpha, lam, center, Kz, kz)]
        pointers = [a.ctypes.data for a in arrays]
        key = np.array(key, dtype=np.intc)
        code = self._lib.ex_store(self._x, key.ctypes.data, len(key), len(g), *pointers[:9], radius, *pointers[9:])
        return self._check(code)

    def compute(self, sets) -> Computed:
        """The regions of ``sets`` (sorted active sets) by critical_region, apart from any exploration
        (ex_compute): their statuses, the regions stored (this explorer's pools from ``first`` on, where
        it held ``first`` regions before) and the sets one step across their facets (ex_ahead)."""
        self._open()
        keys, sizes = flat_sets(sets)
        count, first = len(sizes), self.state.k.n
        status, weak, lps = (np.empty(count, np.intc) for _ in range(3))
        self._check(self._lib.ex_compute(self._x, count, keys.ctypes.data, sizes.ctypes.data, status.ctypes.data,
                                         weak.ctypes.data, lps.ctypes.data))
        ahead = self.ahead(np.arange(first, self.state.k.n, dtype=np.intc))
        return Computed(keys, sizes, status, weak, lps, np.zeros(count, np.intc), self.regions_from(first),
                        [key for _, key in ahead])

    def regions_from(self, first) -> dict:
        """The pools of the regions stored from id ``first`` on, copied: ex_offer's arrays."""
        ids = self.state.k.n - first
        if ids == 0:
            return {name: np.empty(0, np.dtype(_POOLS[name])) for name in _OFFERED}
        at = {name: int(self._pool(f"{name}_at", first, 1)[0]) for name in ("key", "facet", "lam", "alpha")}
        facets = self._pool("nf", first)
        tag_at = int(self._pool("tag_at", at["facet"], 1)[0])
        n, nv = self.n, self.nv
        return {"nf": facets, "G": self._pool("G", at["facet"] * n), "g": self._pool("g", at["facet"]),
                "tag_n": self._pool("tag_n", at["facet"]), "tkind": self._pool("tkind", tag_at),
                "tindex": self._pool("tindex", tag_at), "outside": self._pool("outside", at["facet"]),
                "alpha": self._pool("alpha", at["alpha"]), "lam": self._pool("lam", at["lam"]),
                "center": self._pool("center", first * n), "radius": self._pool("radius", first),
                "Kz": self._pool("Kz", first * nv * n), "kz": self._pool("kz", first * nv)}

    def offer(self, computed: Computed):
        """Results of :meth:`compute` (on any explorer of the same problem), taken by the exploration in
        place of computing those sets (ex_offer); sets offered before are left."""
        self._open()
        arrays = [computed.keys, computed.sizes, computed.status, computed.weak, computed.lps, computed.exact] + \
            [np.ascontiguousarray(computed.regions[name], _POOLS[name]) for name in _OFFERED]
        self._check(self._lib.ex_offer(self._x, len(computed.sizes), *(a.ctypes.data for a in arrays)))

    def ahead(self, ids) -> list[tuple[int, tuple[int, ...]]]:
        """The sets one step across the unresolved facets of stored regions ``ids`` (ex_ahead: a dual
        facet's set less i, a primal facet's exchanges), neither in the table nor offered: (position in
        ids of the region, set) pairs."""
        self._open()
        ids = np.ascontiguousarray(ids, np.intc)
        if not len(ids):
            return []
        steps = int(self._pool("nf", copy=False)[ids].sum()) * (self.nv + 1)     # exchanges per facet: k
        keys, sizes = np.empty(max(1, steps * (self.nv + 1)), np.intc), np.empty(max(1, steps), np.intc)
        origin = np.empty(max(1, steps), np.intc)
        count = self._lib.ex_ahead(self._x, ids.ctypes.data, len(ids), keys.ctypes.data, sizes.ctypes.data,
                                   origin.ctypes.data, len(keys))
        ends = np.cumsum(sizes[:count]).tolist()
        flat = keys[:ends[-1] if ends else 0].tolist()
        return list(zip(origin[:count].tolist(), (tuple(flat[a:b]) for a, b in zip([0] + ends[:-1], ends))))

    def _pool(self, name, start=0, count=None, copy=True):
        """Elements start .. start + count of a pool (to its end by default), copied (or a view of the
        C's memory, for a caller that copies what it keeps)."""
        pool, dtype = getattr(self.state, name), np.dtype(_POOLS[name])
        count = pool.n - start if count is None else count
        if count <= 0:
            return np.empty(0, dtype)
        buffer = (ctypes.c_char * (count * dtype.itemsize)).from_address(pool.data + start * dtype.itemsize)
        array = np.frombuffer(buffer, dtype)
        return array.copy() if copy else array

    def order(self, r) -> int:
        """The id of found region r."""
        self._open()
        return int(self._pool("order", r, 1)[0])

    def region(self, id) -> StoredRegion:
        """Stored region ``id``, copied."""
        self._open()
        (k, nf, key_at, facet_at), n, nv = (int(self._pool(name, id, 1)[0]) for name in
                                            ("k", "nf", "key_at", "facet_at")), self.n, self.nv
        return StoredRegion(id, tuple(self._pool("keys", key_at, k).tolist()),
                            self._pool("G", facet_at * n, nf * n).reshape(nf, n), self._pool("g", facet_at, nf),
                            self._pool("center", id * n, n), float(self._pool("radius", id, 1)[0]),
                            self._pool("Kz", id * nv * n, nv * n).reshape(nv, n), self._pool("kz", id * nv, nv))

    def stacked(self):
        """The regions found, in order, stacked as _Enumerator.stacked gives them: their facets copied in
        that order by the C (ex_facets), the rest indexed from views of the pools; all fresh arrays, the
        caller's to overwrite. Once, at the end: what only the exploration reads is freed first
        (ex_release), and each pool as it is copied out, so that the driver holds the partition and
        the pools not yet copied, not both whole."""
        self._open()
        n, nv = self.n, self.nv
        self._lib.ex_release(self._x)
        self._released = True
        pool = functools.partial(self._pool, copy=False)
        order = self._pool("order")
        bounds = np.concatenate([[0], np.cumsum(pool("nf")[order])])
        G, g = np.empty((bounds[-1], n)), np.empty(bounds[-1])        # their facets, in that order
        nb_at, nb_n = np.empty(bounds[-1], dtype=np.intc), np.empty(bounds[-1], dtype=np.intc)
        self._lib.ex_facets(self._x, G.ctypes.data, g.ctypes.data, nb_at.ctypes.data, nb_n.ctypes.data)
        self._drop("G", "g", "nb_at", "nb_n", "nf", "facet_at")
        actives = Ragged(self._pool("keys"), pool("key_at")[order], pool("k")[order])
        self._drop("keys", "key_at", "k")
        neighbours = Ragged(self._pool("nbs"), nb_at, nb_n)
        self._drop("nbs")
        stacked = []
        for name, shape in (("Kz", (-1, nv, n)), ("kz", (-1, nv)), ("center", (-1, n)), ("radius", (-1,))):
            stacked.append(pool(name).reshape(shape)[order])
            self._drop(name)
        return (G, g, bounds, *stacked, actives, neighbours)

    def _drop(self, *names):
        """Free these pools of the C (:meth:`stacked`, once it has copied them)."""
        for name in names:
            self._lib.ex_drop(ctypes.addressof(getattr(self.state, name)))

    def boundary(self, block=1 << 16):
        """The rows [G_f, g_f] of the facets found to bound Theta_f, in blocks of ``block`` (each
        facet is found from every region beside it: the caller de-duplicates a block at a time)."""
        self._open()
        pool = functools.partial(self._pool, copy=False)
        pairs = pool("boundary").reshape(-1, 2)
        facet_at, G, g = pool("facet_at"), pool("G").reshape(-1, self.n), pool("g")
        for at in range(0, len(pairs), block):
            rows = facet_at[pairs[at:at + block, 0]] + pairs[at:at + block, 1]
            yield np.column_stack([G[rows], g[rows]])


#: The ctypes mirrors of the C's structs, checked against the library's layout tables when it loads.
MIRRORS = (Mirror("Problem", _Problem), Mirror("Region", _Region), Mirror("Pool", _Pool),
           Mirror("Explorer", _ExplorerState, complete=False))

#: Every function the Python binds, by header.
FUNCTIONS = {"lp.h": _LP_FUNCTIONS, "explore.h": _EXPLORER_FUNCTIONS, "cover.h": _COVER_FUNCTIONS}

_LIB = load(f"{__package__}._lp", _LP_FUNCTIONS + _EXPLORER_FUNCTIONS + _COVER_FUNCTIONS, MIRRORS,
            ("lp_layouts", "explore_layouts"))

#: The compiled kernel, None where empc was installed without a C compiler.
KERNEL = None if _LIB is None else Kernel(_LIB)
