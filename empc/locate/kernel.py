"""The compiled walk and descent (``native/locate.c``) through ctypes; None where empc was built without
a C compiler (then :class:`empc.locate.Locator` walks in Python)."""

from __future__ import annotations

import ctypes

import numpy as np

from empc.locate.parallel import SERIAL
from empc.native import Function, load, params

#: locate.h's functions, as it declares them (tests/test_native.py compares).
_LOCATE_FUNCTIONS = (
    Function("walk_batch", ctypes.c_int, params(
        "count:i, n:i, theta:p, start:p, start_region:p, A:p, b:p, code:p, first:p, nbr_first:p, nbr:p, "
        "n_regions:q, margin:d, max_steps:i, region:p, status:p, steps:p, blame:p")),
    Function("locate_batch", ctypes.c_int, params(
        "count:i, n:i, theta:p, box_lo:p, box_hi:p, node_dim:p, node_left:p, node_right:p, root:q, "
        "leaf_region:p, leaf_start:p, start_point:p, A:p, b:p, code:p, first:p, nbr_first:p, nbr:p, "
        "n_regions:q, margin:d, max_steps:i, region:p, status:p, steps:p")),
    Function("inside_batch", ctypes.c_int, params(
        "count:i, n:i, lo:p, hi:p, start_region:p, A:p, b:p, code:p, first:p, margin:d, inside:p, share:p")),
)

#: Every function the Python binds, by header.
FUNCTIONS = {"locate.h": _LOCATE_FUNCTIONS}

_INT = ctypes.sizeof(ctypes.c_int)

_LIB = load("empc.locate._locate", _LOCATE_FUNCTIONS)


def _p(a):
    return a.ctypes.data


def _ints(a):
    return np.ascontiguousarray(a, np.int64)


def _reals(a):
    return np.ascontiguousarray(a, float)


def _walls(w):
    """The walk tables' arguments (A .. n_regions) of a :class:`~empc.locate.model.Locator`."""
    kept = (_reals(w.plane_a), _reals(w.plane_b), _ints(w.row_code), _ints(w.region_first), _ints(w.nbr_first),
            _ints(w.nbr))
    return kept, [*map(_p, kept), int(w.n_regions)]


def walk(w, theta, start, start_region, margin, max_steps, blame=False, chunks=SERIAL):
    """(region, status, steps) of walks from ``start`` (rows) in ``start_region`` to ``theta`` (rows), and
    with ``blame`` each walk's crossings shared out to the coordinates (count, n); on ``chunks``' threads."""
    theta, start, start_region = _reals(theta), _reals(start), _ints(start_region)
    count, n = theta.shape
    region, status, steps = np.empty(count, np.int64), np.empty(count, np.intc), np.empty(count, np.intc)
    shares = np.zeros((count, n)) if blame else None
    _kept, walls = _walls(w)  # _kept holds the contiguous copies alive through the call

    def fill(a, b):
        if _LIB.walk_batch(b - a, n, _p(theta) + 8 * a * n, _p(start) + 8 * a * n, _p(start_region) + 8 * a,
                           *walls[:-1], walls[-1], margin, int(max_steps), _p(region) + 8 * a,
                           _p(status) + _INT * a, _p(steps) + _INT * a,
                           None if shares is None else _p(shares) + 8 * a * n) < 0:
            raise MemoryError("walk_batch: out of memory")

    chunks.run(fill, count)
    return (region, status, steps, shares) if blame else (region, status, steps)


def inside(w, start_region, lo, hi, margin, chunks=SERIAL):
    """(inside, share) of the build's cells [lo, hi] (rows) and their start regions: whether a cell lies in
    its start region, and the coordinates' shares in the start region's rows that the cell crosses."""
    lo, hi, start_region = _reals(lo), _reals(hi), _ints(start_region)
    count, n = lo.shape
    flags, share = np.empty(count, np.uint8), np.empty((count, n))
    A, b, code, first = _reals(w.plane_a), _reals(w.plane_b), _ints(w.row_code), _ints(w.region_first)

    def fill(a, c):
        _LIB.inside_batch(c - a, n, _p(lo) + 8 * a * n, _p(hi) + 8 * a * n, _p(start_region) + 8 * a, _p(A), _p(b),
                          _p(code), _p(first), margin, _p(flags) + a, _p(share) + 8 * a * n)

    chunks.run(fill, count)
    return flags.astype(bool), share


def locate(w, theta, margin):
    """(region, status, steps) of :meth:`Locator.locate` at each row of ``theta``."""
    theta = _reals(theta)
    count, n = theta.shape
    region, status, steps = np.empty(count, np.int64), np.empty(count, np.intc), np.empty(count, np.intc)
    tree = (_reals(w.box_lo), _reals(w.box_hi), _ints(w.node_dim), _ints(w.node_left), _ints(w.node_right))
    leaves = (_ints(w.leaf_region), _ints(w.leaf_start), _reals(w.start_point))
    _kept, walls = _walls(w)  # _kept holds the contiguous copies alive through the call
    if _LIB.locate_batch(count, n, _p(theta), *map(_p, tree), w.root, *map(_p, leaves), *walls[:-1], walls[-1],
                         margin, int(w.max_steps), _p(region), _p(status), _p(steps)) < 0:
        raise MemoryError("locate_batch: out of memory")
    return region, status, steps


AVAILABLE = _LIB is not None
