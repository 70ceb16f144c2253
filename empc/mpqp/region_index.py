"""Point location over a stacked partition in scaled parameters t: which regions hold t, to
``tol.LOCATE``.

Used where a point of a facet piece is located among all regions: the coverage certificate's thorough
path (empc/mpqp/coverage.py) and the enumerator's last check of the pieces it left
(empc/mpqp/solver.py). Below ``INDEX_MIN`` regions, or without the compiled kernel, every region is
tested (in C: a region is left at its first row violated). From ``INDEX_MIN`` regions only those whose
bounding boxes may hold t are: each box proved once by LPs (``lp_bounds`` in native/lp.c), the
regions sorted along the axis where the boxes are narrowest, so that a point's candidates are one
contiguous run. Both give the same regions, in the same order (by value, then index)."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from empc import tolerances as tol
from empc.mpqp.kernel import KERNEL

INDEX_MIN = 10000     # regions from which the boxes are used (a test of every region: ~0.1 ms a point)


@dataclasses.dataclass(frozen=True)
class _Index:
    """The regions in scan order (``order``), the axis, the narrow regions' width bound and count and
    their boxes' low ends (sorted), their rows, offsets and boxes copied in that order."""

    order: np.ndarray
    axis: int
    reach: float
    narrow: int
    low: np.ndarray
    E: np.ndarray
    e: np.ndarray
    offsets: np.ndarray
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
        """The index (None below ``boxes_from`` regions or without the kernel): the regions reordered
        along the axis where the boxes are narrowest, in two runs: those of width at most ``reach`` (4
        times the median) sorted by their box's low end (clipped at |t| <= 1 + LOCATE), then the wider
        ones."""
        with self._lock:
            if self._grid is None:
                self._grid = False
                if KERNEL is not None and len(self) >= self.boxes_from:
                    lo, hi = self.boxes()
                    edge = 1.0 + tol.LOCATE         # no point beyond it is located
                    low = np.maximum(lo, -edge)
                    widths = np.minimum(hi, edge) - low
                    axis = int(np.argmin(np.median(widths, axis=0)))
                    reach = 4.0 * float(np.median(widths[:, axis]))
                    narrow = widths[:, axis] <= reach
                    order = np.concatenate([np.flatnonzero(narrow)[np.argsort(lo[narrow, axis], kind="stable")],
                                            np.flatnonzero(~narrow)])
                    starts, ends = self.offsets[:-1], self.offsets[1:]
                    sizes = (ends - starts)[order]
                    rows = np.repeat(starts[order] - np.cumsum(sizes) + sizes, sizes) + np.arange(int(sizes.sum()))
                    self._grid = _Index(order, axis, reach, int(narrow.sum()),
                                        np.ascontiguousarray(low[order[:narrow.sum()], axis]),
                                        np.ascontiguousarray(self.E[rows]), np.ascontiguousarray(self.e[rows]),
                                        np.concatenate([[0], np.cumsum(sizes)]).astype(np.intc),
                                        np.ascontiguousarray(lo[order]), np.ascontiguousarray(hi[order]))
            return self._grid

    def containing(self, t) -> list[int]:
        """Indices of the regions that contain t (to ``tol.LOCATE``), deepest first (by value, then
        index); with the kernel by the C (regions_holding in native/cover.c)."""
        if np.any(np.abs(t) > 1 + tol.LOCATE) or not len(self):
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
        if not grid:
            count = KERNEL.lib.regions_holding(E.shape[1], E.ctypes.data, e.ctypes.data, offsets.ctypes.data,  # cover.h
                                               len(self), None, None, t.ctypes.data, tol.LOCATE,
                                               local.found.ctypes.data, local.value.ctypes.data)
            found, v = local.found[:count], local.value[:count]
            return found[np.argsort(v, kind="stable")].tolist()
        n, x = E.shape[1], float(t[grid.axis])
        a = int(np.searchsorted(grid.low, x - grid.reach - 1e-12, side="left"))
        b = int(np.searchsorted(grid.low, x, side="right"))
        found, values = [], []
        for first, last in ((a, b), (grid.narrow, len(grid.order))):       # the candidates, then the wide
            if last > first:
                count = KERNEL.lib.regions_holding(n, grid.E.ctypes.data, grid.e.ctypes.data,
                                                   grid.offsets.ctypes.data + 4 * first, last - first,
                                                   grid.lo.ctypes.data + 8 * n * first,
                                                   grid.hi.ctypes.data + 8 * n * first, t.ctypes.data, tol.LOCATE,
                                                   local.found.ctypes.data, local.value.ctypes.data)
                found.append(grid.order[first + local.found[:count]])
                values.append(local.value[:count].copy())
        found, values = np.concatenate(found), np.concatenate(values)
        return found[np.lexsort((found, values))].tolist()     # by value, then index: as the scan of all
