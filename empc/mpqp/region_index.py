"""Point location over a stacked partition in scaled parameters t: which regions hold t, to
``tol.LOCATE``.

Used where a point of a facet piece is located among all regions: the coverage certificate's thorough
path (empc/mpqp/coverage.py) and the enumerator's last check of the pieces it left
(empc/mpqp/solver.py). Below ``boxes_from`` regions (``INDEX_MIN``), or without the compiled kernel,
every region is tested (in C: a region is left at its first row violated). From there on only those
whose bounding boxes may hold t are: each box proved once by LPs (``lp_bounds`` in native/lp.c), and
listed in the cells of a grid over the 3 axes where the boxes are narrowest (cells about as wide as
the median box) that it meets; a point's candidates are its cell's list, plus the few regions whose
boxes span too many cells to be listed. Both give the same regions, in the same order (by value, then
index).

A sort along one axis, the index before, left 79 % of pop_mpqp1_051's 972,115 regions as candidates at
the points the enumerator's last check locates, where 0.3 % of the boxes hold them."""
from __future__ import annotations

import dataclasses
import threading

import numpy as np

from empc import tolerances as tol
from empc.mpqp.kernel import KERNEL

INDEX_MIN = 10000     # regions from which the boxes are used (a test of every region: ~0.1 ms a point)
EDGE = 1.0 + tol.LOCATE   # no point beyond |t| <= EDGE is located
_AXES = 3             # the grids' axes
_MAX_CELLS = 64       # cells along an axis, at most
_WIDE_CELLS = 64      # a region whose box meets more cells is tested at every point


@dataclasses.dataclass(frozen=True)
class _Level:
    """Cells over the grid's axes (``cells`` along each, of ``width``, from -EDGE), numbered row-major;
    cell c lists the regions ``members[start[c]:start[c + 1]]`` (ascending) whose boxes meet it."""

    cells: np.ndarray
    width: np.ndarray
    start: np.ndarray
    members: np.ndarray

    def listed(self, t):
        """The regions listed in t's cell (a box holding t meets it: the cell is monotone in t)."""
        k = np.clip(np.floor((t + EDGE) / self.width).astype(np.int64), 0, self.cells - 1)
        c = int(np.ravel_multi_index(tuple(k), tuple(self.cells)))
        return self.members[self.start[c]:self.start[c + 1]]


@dataclasses.dataclass(frozen=True)
class _Grid:
    """Grids over ``axes``, the finest first, each twice as coarse as the one before; a region is listed in
    the finest whose cells its box meets at most ``_WIDE_CELLS`` of. Each region's box ``lo``, ``hi``."""

    axes: np.ndarray
    levels: tuple
    lo: np.ndarray
    hi: np.ndarray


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
        self._grid, self._lock = None, threading.Lock()

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("_local", "_grid", "_lock")}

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
        """The grid (None below ``boxes_from`` regions or without the kernel), built at the first call."""
        with self._lock:
            if self._grid is None:
                self._grid = False
                if KERNEL is not None and len(self) >= self.boxes_from:
                    self._grid = _grid(*self.boxes())
            return self._grid

    def containing(self, t) -> list[int]:
        """Indices of the regions that contain t (to ``tol.LOCATE``), deepest first (by value, then
        index); with the kernel by the C (regions_holding in native/cover.c)."""
        if np.any(np.abs(t) > EDGE) or not len(self):
            return []
        if KERNEL is None:
            v = np.maximum.reduceat(self.E @ t - self.e, self.offsets[:-1])
            inside = np.flatnonzero(v <= tol.LOCATE)
            return inside[np.argsort(v[inside], kind="stable")].tolist()
        local = self._local
        if not hasattr(local, "found"):
            local.found, local.value = np.empty(len(self), dtype=np.intc), np.empty(len(self))
            local.contiguous = (np.ascontiguousarray(self.E), np.ascontiguousarray(self.e),
                                np.ascontiguousarray(self.offsets, dtype=np.intc))
        E, e, offsets = local.contiguous
        grid = self._index()
        t = np.ascontiguousarray(t, dtype=float)
        n = E.shape[1]
        if not grid:
            count = KERNEL.lib.regions_holding(n, E.ctypes.data, e.ctypes.data, offsets.ctypes.data,  # cover.h
                                               len(self), None, None, None, t.ctypes.data, tol.LOCATE,
                                               local.found.ctypes.data, local.value.ctypes.data)
            found, v = local.found[:count], local.value[:count]
            return found[np.argsort(v, kind="stable")].tolist()
        found, values = [], []
        for level in grid.levels:
            listed = level.listed(t[grid.axes])
            if len(listed):
                count = KERNEL.lib.regions_holding(n, E.ctypes.data, e.ctypes.data, offsets.ctypes.data, len(listed),
                                                   listed.ctypes.data, grid.lo.ctypes.data, grid.hi.ctypes.data,
                                                   t.ctypes.data, tol.LOCATE, local.found.ctypes.data,
                                                   local.value.ctypes.data)
                found.append(local.found[:count].copy())
                values.append(local.value[:count].copy())
        if not found:
            return []
        found, values = np.concatenate(found), np.concatenate(values)
        return found[np.lexsort((found, values))].tolist()     # by value, then index: as the scan of all


def _grid(lo, hi) -> _Grid:
    """The grids of boxes lo, hi (count x n) over the _AXES axes where their median width is least, the
    finest with cells about that wide (at most _MAX_CELLS along an axis)."""
    low, high = np.clip(lo, -EDGE, EDGE), np.clip(hi, -EDGE, EDGE)
    median = np.median(high - low, axis=0)
    axes = np.sort(np.argsort(median, kind="stable")[:_AXES])
    cells = np.clip((2 * EDGE / np.maximum(median[axes], 1e-12)).astype(np.int64), 1, _MAX_CELLS)
    left, levels = np.arange(len(lo)), []
    while len(left):
        width = 2 * EDGE / cells
        a = np.clip(np.floor((low[left][:, axes] + EDGE) / width).astype(np.int64), 0, cells - 1)
        b = np.clip(np.floor((high[left][:, axes] + EDGE) / width).astype(np.int64), 0, cells - 1)
        span = b - a + 1
        here = (np.prod(span, axis=1) <= _WIDE_CELLS) | np.all(cells == 1)
        ids, a, span = left[here], a[here], span[here]
        cell = np.zeros(len(ids), dtype=np.int64)
        for l in range(len(axes)):            # each region repeated over its cells, axis by axis
            count = span[:, l]
            step = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
            cell = np.repeat(cell, count) * cells[l] + np.repeat(a[:, l], count) + step
            ids, a, span = np.repeat(ids, count), np.repeat(a, count, axis=0), np.repeat(span, count, axis=0)
        order = np.argsort(cell, kind="stable")     # ids ascending within a cell
        levels.append(_Level(cells, width, np.searchsorted(cell[order], np.arange(int(np.prod(cells)) + 1)),
                             np.ascontiguousarray(ids[order], dtype=np.intc)))
        left, cells = left[~here], np.maximum(cells // 2, 1)
    return _Grid(axes, tuple(levels), np.ascontiguousarray(lo), np.ascontiguousarray(hi))
