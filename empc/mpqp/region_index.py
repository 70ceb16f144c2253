"""Point location over a stacked partition in scaled parameters t: which regions hold t, to
``tol.LOCATE``.

Used where a point of a facet piece is located among all regions: the coverage certificate's thorough
path (empc/mpqp/coverage.py) and the enumerator's last check of the pieces it left
(empc/mpqp/solver.py). Below ``boxes_from`` regions (``INDEX_MIN``), or without the compiled kernel,
every region is tested (in C: a region is left at its first row violated). From there on only those
whose bounding boxes may hold t are: each box proved once by LPs (``lp_bounds`` in native/lp.c), the
boxes ordered along a Morton curve of their centres, 16 a leaf, under a complete binary tree of the
boxes that hold its leaves' (a linear bounding volume hierarchy, as in ray tracing: Lauterbach et al.
2009), walked in C. Both give the same regions, in the same order (by value, then index).

On pop_mpqp1_051 (972,115 regions, 7 parameters), at the points the enumerator's last check locates,
600-3,900 boxes hold a point (thin oblique regions have wide boxes) and 1-2 regions; a sort of the
boxes along one axis (the index before) left 79 % of the regions as candidates, grids of cells over
three axes 10,000-100,000 (about 11 ms a point, read at random)."""
from __future__ import annotations

import dataclasses
import threading

import numpy as np

from empc import tolerances as tol
from empc.mpqp.kernel import KERNEL

INDEX_MIN = 10000     # regions from which the boxes are used (a test of every region: ~0.1 ms a point)
EDGE = 1.0 + tol.LOCATE   # no point beyond |t| <= EDGE is located
_LEAF = 16            # boxes a leaf of the tree


@dataclasses.dataclass(frozen=True)
class _Tree:
    """The boxes (``lo``, ``hi``) of the regions ``order``, in that order, ``_LEAF`` a leaf; ``leaves`` (a
    power of two) leaves under a complete binary tree, node i's box ``node_lo[i]``, ``node_hi[i]``
    (children 2 i + 1, 2 i + 2; the leaves are the last ``leaves`` nodes)."""

    order: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    leaves: int
    node_lo: np.ndarray
    node_hi: np.ndarray


class RegionIndex:
    """Regions E t <= e (unit-norm rows, region i's ``offsets[i]:offsets[i + 1]``) with points inside
    them (``centres``, t). The boxes are built at the first location that needs them, once, under a
    lock (threads share an index), when there are ``boxes_from`` regions or more (they cost about 30 us
    a region, the time of some thousands of rows scanned); pickled without them (scattered to Dask
    workers)."""

    def __init__(self, E, e, offsets, centres, boxes_from=INDEX_MIN):
        self.E, self.e = E, e
        self.offsets = np.asarray(offsets)
        self.centres = centres
        self.boxes_from = boxes_from
        self._caches()

    def _caches(self):
        self._local = threading.local()      # containing's buffers, one set a thread
        self._tree, self._lock = None, threading.Lock()

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("_local", "_tree", "_lock")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._caches()

    def __len__(self):
        return len(self.offsets) - 1

    def boxes(self):
        """Each region's bounding box (lo, hi: count x n), of the region relaxed by ``tol.LOCATE`` within
        |t| <= 1 + LOCATE, from bounds the LPs' multipliers prove (padded by 1e-9 for rounding; +-inf
        where none is proved): a point outside it is in no region's relaxation."""
        n = self.E.shape[1]
        C = np.ascontiguousarray(np.vstack([np.eye(n), -np.eye(n)]))
        E, e = np.ascontiguousarray(self.E), np.ascontiguousarray(self.e + tol.LOCATE)
        centres = np.ascontiguousarray(self.centres)
        starts, ends = self.offsets[:-1].tolist(), self.offsets[1:].tolist()
        bound = np.array([KERNEL.lp_bounds(E[a:b], e[a:b], C, centres[r], 1.0 + tol.LOCATE)
                          for r, (a, b) in enumerate(zip(starts, ends))]).reshape(-1, 2 * n)
        return -bound[:, n:] - 1e-9, bound[:, :n] + 1e-9

    def _index(self):
        """The tree of boxes (None below ``boxes_from`` regions or without the kernel), built at the first
        call."""
        with self._lock:
            if self._tree is None:
                self._tree = False
                if KERNEL is not None and len(self) >= self.boxes_from and self.E.shape[1] <= 64:
                    self._tree = _box_tree(*self.boxes())
            return self._tree

    def containing(self, t) -> list[int]:
        """Indices of the regions that contain t (to ``tol.LOCATE``), deepest first (by value, then
        index); with the kernel by the C (regions_holding, regions_in_tree in native/cover.c)."""
        if np.any(np.abs(t) > EDGE) or not len(self):
            return []
        if KERNEL is None:
            v = np.maximum.reduceat(self.E @ t - self.e, self.offsets[:-1])
            inside = np.flatnonzero(v <= tol.LOCATE)
            return inside[np.argsort(v[inside], kind="stable")].tolist()
        found, values = self._located(np.ascontiguousarray(t, dtype=float)[None])
        return found[np.lexsort((found, values))].tolist()     # by value, then index: as the scan of all

    def holding_any(self, points) -> list[int]:
        """Indices (ascending) of the regions that contain one of the points (rows; to ``tol.LOCATE``)
        within |t| <= EDGE: one walk of the tree for points close together."""
        points = np.array([p for p in np.asarray(points, dtype=float) if np.all(np.abs(p) <= EDGE)])
        if not len(points) or not len(self):
            return []
        if KERNEL is None:
            return sorted({r for p in points for r in self.containing(p)})
        return np.unique(self._located(np.ascontiguousarray(points))[0]).tolist()

    def _located(self, points):
        """(regions, their least largest violation) for the regions that hold one of points, by the C."""
        local = self._local
        if not hasattr(local, "found"):
            local.found, local.value = np.empty(len(self), dtype=np.intc), np.empty(len(self))
            local.contiguous = (np.ascontiguousarray(self.E), np.ascontiguousarray(self.e),
                                np.ascontiguousarray(self.offsets, dtype=np.intc))
        E, e, offsets = local.contiguous
        tree = self._index()
        if not tree:
            found, values = [], []
            for t in points:
                count = KERNEL.lib.regions_holding(E.shape[1], E.ctypes.data, e.ctypes.data, offsets.ctypes.data,  # cover.h
                                                   len(self), None, None, t.ctypes.data, tol.LOCATE,
                                                   local.found.ctypes.data, local.value.ctypes.data)
                found.append(local.found[:count].copy())
                values.append(local.value[:count].copy())
            return np.concatenate(found), np.concatenate(values)
        count = KERNEL.lib.regions_in_tree(E.shape[1], E.ctypes.data, e.ctypes.data, offsets.ctypes.data, len(self),
                                           tree.leaves, _LEAF, tree.node_lo.ctypes.data, tree.node_hi.ctypes.data,
                                           tree.order.ctypes.data, tree.lo.ctypes.data, tree.hi.ctypes.data,
                                           len(points), points.ctypes.data, tol.LOCATE, local.found.ctypes.data,
                                           local.value.ctypes.data)
        return local.found[:count].copy(), local.value[:count].copy()


def _box_tree(lo, hi) -> _Tree:
    """The tree of boxes lo, hi (count x n): the boxes sorted by the Morton code of their centres (clipped
    to |t| <= EDGE, min(63 // n, 20) bits an axis), cut into leaves of _LEAF, the leaves padded with empty boxes
    to a power of two, each node's box the hull of its children's."""
    count, n = lo.shape
    centre = (np.clip(lo, -EDGE, EDGE) + np.clip(hi, -EDGE, EDGE)) / 2
    bits = min(max(63 // n, 1), 20)
    cell = np.clip(((centre + EDGE) / (2 * EDGE) * (1 << bits)).astype(np.int64), 0, (1 << bits) - 1)
    code = np.zeros(count, dtype=np.int64)
    for b in range(bits - 1, -1, -1):               # interleaved, the highest bits first
        for l in range(n):
            code = (code << 1) | ((cell[:, l] >> b) & 1)
    order = np.argsort(code, kind="stable")
    lo, hi = np.ascontiguousarray(lo[order]), np.ascontiguousarray(hi[order])
    leaves = 1 << max(int(np.ceil(np.log2(max(-(-count // _LEAF), 1)))), 0)
    starts = np.arange(0, count, _LEAF)
    node_lo, node_hi = np.full((2 * leaves - 1, n), np.inf), np.full((2 * leaves - 1, n), -np.inf)
    node_lo[leaves - 1:leaves - 1 + len(starts)] = np.minimum.reduceat(lo, starts, axis=0)
    node_hi[leaves - 1:leaves - 1 + len(starts)] = np.maximum.reduceat(hi, starts, axis=0)
    first = leaves - 1
    while first > 0:                                 # each level from its children's
        parent = (first - 1) // 2
        node_lo[parent:first] = np.minimum(node_lo[first:2 * first + 1:2], node_lo[first + 1:2 * first + 2:2])
        node_hi[parent:first] = np.maximum(node_hi[first:2 * first + 1:2], node_hi[first + 1:2 * first + 2:2])
        first = parent
    return _Tree(np.ascontiguousarray(order, dtype=np.intc), lo, hi, leaves, node_lo, node_hi)
