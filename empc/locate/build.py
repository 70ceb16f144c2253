"""The build of a :class:`~empc.locate.model.Locator`: the walk tables from the partition, then the k-d
tree of start points, grown best first where walks are long.

A cell's walk starts at its centre, in the region that holds it (found by walking there from the parent's
start); a cell whose centre is outside Theta_f starts from the centre of the region where that walk left
Theta_f. A cell that lies in its start region (every row's maximum over the box, in closed form) is
final: a theta there is in that region. Any other is scored by ``_SAMPLES`` walks from its start to
points drawn in it (one generator seeded once, so the tree is the same on every run): its volume times
the mean regions they visit times its start region's rows (what a theta there costs). The cells of the
highest scores are halved, ``_BATCH`` or more at a time, along the coordinate their sampled crossings are most due to (a
crossing's share of coordinate l: |a_l d_l| / sum |a d|, a the facet's normal, d the walk's direction),
until the tree has ``_LEAVES_PER_REGION`` leaves per region, or as many as keep the tables within
``_TABLE_RATIO`` of the information they hold (:func:`~empc.locate.model.info_bytes`). A walk is exact from any start, so the
samples only shape the tree's speed, never its answers. The walks and cell tests of a round run on
``jobs`` threads (:mod:`empc.locate.parallel`) or as Dask tasks (:mod:`empc.locate.distributed`), each
alone: the same tree for any number of jobs and on any cluster.

Where halving stops, walks can stay long: a stack of thin oblique regions crosses every box. The leaves
whose sampled walks are long are then cut, best first, by a hyperplane those walks cross (one of the
regions' facets, so the tables hold no new reals), the one that splits their samples most evenly; a cut
cell is its box less its cuts, and is cut again while its walks stay long (``_CUT_*`` below). The side
that holds the parent's start keeps it; the other starts at the centre of the region that holds its
samples' mean (one start point a region at most).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from empc import tolerances as tol
from empc.errors import BudgetError
from empc.locate import kernel
from empc.locate.hyperplanes import distinct_hyperplanes
from empc.locate.model import INSIDE, INSIDE_CELL, Locator, MultiNeighbours, info_bytes, table_bytes, walk
from empc.locate.parallel import SERIAL, Chunks

#: Points walked to in each new cell to score it ...
_SAMPLES = 8

#: ... the tree grows while it has fewer leaves than this many per region (and at least _MIN_LEAVES), and
#: while its tables stay within _TABLE_RATIO of the information they hold (the rest kept for start points) ...
_LEAVES_PER_REGION = 4
_MIN_LEAVES = 1
_TABLE_RATIO = 1.8

#: ... splitting the cells of the highest scores, at least _BATCH of them at once, none this deep.
_BATCH = 256
_MAX_DEPTH = 60

#: Then the leaves whose sampled walks visit _CUT_STEPS regions or more on average are cut, best first, by
#: the one of the _CUT_CANDIDATES hyperplanes those walks cross most that splits the samples most
#: evenly (a box's middle does not separate thin oblique regions; their facets do), to _CUT_LEAVES_PER_REGION
#: more leaves a region, at most _MAX_CUTS on a path, while the tables stay within _CUT_RATIO of the
#: information they hold. A cut cell's samples are the first of _OVERSAMPLE times as many in its box that
#: satisfy its cuts; candidates are scored _CUT_PART at a time.
_CUT_STEPS = 2.0
_CUT_CANDIDATES = 20
_CUT_LEAVES_PER_REGION = 4
_MAX_CUTS = 8
_CUT_RATIO = 1.9
_OVERSAMPLE = 8
_CUT_PART = 65536

#: The build's walks search every region past this many (a walk that long goes round in rounding).
_BUILD_CAP = 2000

#: The walk's step cap: this many times the longest sampled walk, plus _CAP_MARGIN (at most the regions).
_CAP_FACTOR = 4
_CAP_MARGIN = 32


def walk_tables(partition):
    """The walk's tables of a partition: hyperplanes, row codes, offsets, neighbours and centres."""
    regions = partition.regions
    problem = partition.problem
    planes = distinct_hyperplanes(regions.E, regions.e, problem.lb, problem.ub)
    nb = regions.neighbours
    count = np.asarray(nb.count, np.int64)
    nbr_first = np.concatenate([[0], np.cumsum(count)]).astype(np.int64)
    take = np.repeat(np.asarray(nb.at, np.int64), count) + np.arange(int(count.sum())) - np.repeat(nbr_first[:-1], count)
    return SimpleNamespace(plane_a=planes.A, plane_b=planes.b, row_code=planes.code,
                           region_first=np.asarray(regions.offsets, np.int64), nbr_first=nbr_first,
                           nbr=np.asarray(nb.values, np.int64)[take], n_regions=len(regions),
                           region_centre=np.ascontiguousarray(regions.centers, float))


def _walk(w, targets, starts, regions, blame=False, chunks=SERIAL, crossed=False):
    """(end region, status, steps) of walks capped at _BUILD_CAP regions (then every region is searched: the
    build's walks are exact); with ``blame`` also the coordinates' shares of each walk's crossings, with
    ``crossed`` the hyperplanes of its first crossings (each None without the kernel)."""
    cap = min(w.n_regions, _BUILD_CAP)
    if kernel.AVAILABLE and chunks.remote:
        return chunks.walk(targets, starts, regions, tol.LOCATE, cap, blame, crossed)
    if kernel.AVAILABLE:
        return kernel.walk(w, targets, starts, regions, tol.LOCATE, cap, blame, chunks, crossed)
    out = np.array([walk(w, x, p, int(r), tol.LOCATE, cap) if np.all(np.isfinite(x)) else (r, 2, 0)
                    for x, p, r in zip(targets, starts, regions)], np.int64).reshape(-1, 3)
    return (out[:, 0], out[:, 1], out[:, 2]) + ((None,) if blame else ()) + ((None,) if crossed else ())


def _axis_weights(w, lb, ub):
    """How densely the regions' facets cross each coordinate, in the scaled box: the mean of the rows'
    scaled normal components."""
    a = np.abs(w.plane_a[w.row_code >> 1]) * (ub - lb)
    a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
    return a.mean(axis=0) if len(a) else np.ones(len(lb))


def _inside_start(w, R0, LO, HI, chunks=SERIAL):
    """Which cells [LO, HI] lie in their start region R0 (every row's maximum over the box, in closed form:
    a'c + sum |a| h <= b), and for the others the coordinates' shares in the rows that the box crosses."""
    if kernel.AVAILABLE and chunks.remote:
        return chunks.inside(R0, LO, HI, tol.LOCATE)
    if kernel.AVAILABLE:
        return kernel.inside(w, R0, LO, HI, tol.LOCATE, chunks)
    first, last = w.region_first[R0], w.region_first[R0 + 1]
    count = last - first
    owner = np.repeat(np.arange(len(R0)), count)
    rows = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count) + np.repeat(first, count)
    code = w.row_code[rows]
    a = w.plane_a[code >> 1] * np.where(code & 1, -1.0, 1.0)[:, None]
    b = w.plane_b[code >> 1] * np.where(code & 1, -1.0, 1.0)
    c, h = 0.5 * (LO + HI)[owner], 0.5 * (HI - LO)[owner]
    spread = np.abs(a) * h
    crossed = np.einsum("ij,ij->i", a, c) + spread.sum(axis=1) - b > tol.LOCATE
    inside = np.ones(len(R0), bool)
    inside[owner[crossed]] = False
    share = np.zeros(LO.shape)
    np.add.at(share, owner[crossed], spread[crossed] / np.maximum(spread[crossed].sum(axis=1, keepdims=True), 1e-300))
    return inside, share


class _Cells:
    """Cells of the k-d tree being grown: bounds, start region and point, start kind (-1 the centre, else
    its own point), depth, the parent's slot (2 node + side, -1 the root), the split priority and
    coordinate, the estimated volume, the cuts on the path (row codes, -1 padded) and the cell's own
    (:class:`Cut`: code, left share, sides' points)."""

    def __init__(self, n):
        self.LO, self.HI, self.P0 = (np.zeros((0, n)) for _ in range(3))
        self.R0, self.OWN, self.DEPTH, self.SLOT = (np.zeros(0, np.int64) for _ in range(4))
        self.KEY, self.VOL, self.DIM = np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
        self.CUTS = np.zeros((0, _MAX_CUTS), np.int64)
        self.CUT, self.SHARE, self.PL, self.PR = np.zeros(0, np.int64), np.zeros(0), np.zeros((0, n)), np.zeros((0, n))

    def add(self, **columns):
        for name, value in columns.items():
            setattr(self, name, np.concatenate([getattr(self, name), value]))

    def take(self, keep):
        for name, value in vars(self).items():
            setattr(self, name, value[keep])


def _sample(w, rng, LO, HI, CUTS, count=_SAMPLES):
    """(X, valid): ``count`` points drawn in each cell (m, count, n), uniform in its box; in a cut cell the
    first of _OVERSAMPLE times as many draws that satisfy its cuts (valid False where too few did)."""
    m, n = LO.shape
    X = LO[:, None, :] + (HI - LO)[:, None, :] * rng.random((m, count, n))
    valid = np.ones((m, count), bool)
    cut = np.flatnonzero(CUTS[:, 0] >= 0)
    if not len(cut):
        return X, valid
    Y = LO[cut, None, :] + (HI - LO)[cut, None, :] * rng.random((len(cut), _OVERSAMPLE * count, n))
    ok = np.ones(Y.shape[:2], bool)
    for k in range(int(np.count_nonzero(CUTS[cut] >= 0, axis=1).max())):
        code = CUTS[cut, k]
        v = np.einsum("ijl,il->ij", Y, w.plane_a[code >> 1]) - w.plane_b[code >> 1][:, None]
        ok &= (code < 0)[:, None] | (np.where((code & 1)[:, None] == 1, -v, v) <= 0.0)
    rank = np.cumsum(ok, axis=1) - 1                  # the first ``count`` accepted draws of each cell
    i, j = np.nonzero(ok & (rank < count))
    X[cut] = Y[:, :count]
    valid[cut] = False
    X[cut[i], rank[i, j]] = Y[i, j]
    valid[cut[i], rank[i, j]] = True
    return X, valid


def _score(w, weight, rng, LO, HI, P0, R0, CUTS, volume, chunks, cuts=True):
    """(priority, split coordinate, mean sampled walk, cut, longest, inside its start region) of new cells: a
    cell inside its start region never needs a split (priority 0); another's priority is the rows a theta
    there costs, its volume times its sampled walks' mean regions times its start region's rows; its
    coordinate the one its crossings are most due to; its :class:`Cut` from the same walks, where they
    visit _CUT_STEPS regions or more on average (with ``cuts``; else none)."""
    m, n = LO.shape
    inside, share = _inside_start(w, R0, LO, HI, chunks)
    X, valid = _sample(w, rng, LO, HI, CUTS)
    _, _, steps, blame, *crossed = _walk(w, X.reshape(-1, n), np.repeat(P0, _SAMPLES, axis=0),
                                         np.repeat(R0, _SAMPLES), blame=True, chunks=chunks, crossed=cuts)
    crossed = crossed[0] if cuts else None
    steps = np.where(valid, np.where(steps < 0, w.n_regions, steps).reshape(m, _SAMPLES), 0)
    # a walk reads about the start region's rows for each region it visits
    mean = steps.sum(axis=1) / np.maximum(valid.sum(axis=1), 1)
    key = np.where(inside, 0.0, volume * mean * np.diff(w.region_first)[R0])
    due = share + 1e-9 * weight[None, :] * (HI - LO)
    if blame is not None:
        due = due + (blame.reshape(m, _SAMPLES, n) * valid[:, :, None]).sum(axis=1)
    cut = Cut.none(m, n)
    want = ~inside & (mean >= _CUT_STEPS) & (np.count_nonzero(CUTS >= 0, axis=1) < _MAX_CUTS)
    if crossed is not None and np.any(want):
        cut.set(want, _best_cut(w, X[want], valid[want], crossed.reshape(m, _SAMPLES, -1)[want], CUTS[want]))
    return key, np.argmax(due, axis=1), mean, cut, int(steps.max(initial=1)), inside


@dataclass
class Cut:
    """Each cell's cut: a row code (-1 none; its left side is the code, the right the code + 1), the share of
    the cell on its left, and its samples' means on its two sides (points of the sides: a cell is convex)."""

    code: np.ndarray
    share: np.ndarray
    left: np.ndarray
    right: np.ndarray

    @classmethod
    def none(cls, m, n) -> Cut:
        return cls(np.full(m, -1, np.int64), np.zeros(m), np.zeros((m, n)), np.zeros((m, n)))

    def set(self, rows, other: Cut):
        for name in ("code", "share", "left", "right"):
            getattr(self, name)[rows] = getattr(other, name)


def _best_cut(w, X, valid, crossed, CUTS) -> Cut:
    """The :class:`Cut` of cells from their samples X (m, S, n; ``valid``) and the hyperplanes their walks
    crossed (m, S, kernel.CROSSED): of the _CUT_CANDIDATES crossed most (ties to the lower), other than the
    cells' own cuts, the one that splits the samples most evenly (ties to the lower; none where none
    leaves a sample on each side)."""
    m, S, n = X.shape
    cut = Cut.none(m, n)
    count = valid.sum(axis=1)
    crossed = np.where(valid[:, :, None], crossed, -1)
    # the (cell, hyperplane) pairs the walks cross, with their counts, less the cells' own cuts
    cell = np.broadcast_to(np.arange(m)[:, None, None], crossed.shape)[crossed >= 0]
    plane = crossed[crossed >= 0]
    fresh = ~np.any((CUTS[cell] >= 0) & ((CUTS[cell] >> 1) == plane[:, None]), axis=1)
    pair, hits = np.unique(cell[fresh] * w.plane_b.size + plane[fresh], return_counts=True)
    cell, plane = pair // w.plane_b.size, pair % w.plane_b.size
    order = np.lexsort((plane, -hits, cell))              # by cell, the most crossed first
    cell, plane = cell[order], plane[order]
    top = np.arange(len(cell)) - np.searchsorted(cell, cell) < _CUT_CANDIDATES
    cell, plane = cell[top], plane[top]
    # each candidate's samples on its left, in parts of bounded memory
    left = np.zeros(len(cell), np.int64)
    for a in range(0, len(cell), _CUT_PART):
        c, j = cell[a:a + _CUT_PART], plane[a:a + _CUT_PART]
        on = np.einsum("psl,pl->ps", X[c], w.plane_a[j]) <= w.plane_b[j][:, None]
        left[a:a + _CUT_PART] = (on & valid[c]).sum(axis=1)
    balance = np.minimum(left, count[cell] - left)
    order = np.lexsort((plane, -balance, cell))           # by cell, the most even first
    cell, plane, balance, left = cell[order], plane[order], balance[order], left[order]
    best = np.flatnonzero((np.searchsorted(cell, cell) == np.arange(len(cell))) & (balance >= 1))
    k, j = cell[best], plane[best]
    cut.code[k], cut.share[k] = 2 * j, left[best] / count[k]
    on = np.einsum("psl,pl->ps", X[k], w.plane_a[j]) <= w.plane_b[j][:, None]
    for side, out in ((on & valid[k], cut.left), (~on & valid[k], cut.right)):
        out[k] = np.einsum("ps,psl->pl", side, X[k]) / side.sum(axis=1)[:, None]
    return cut


def _leaf_cuts(w, rng, cells, chunks, part=32768):
    """Each leaf's :class:`Cut` (cells.CUT ..) where its walks, _SAMPLES new ones from its start, visit
    _CUT_STEPS regions or more on average; ``part`` cells at a time."""
    live = np.flatnonzero(cells.KEY > 0)
    for a in range(0, len(live), part):
        rows = live[a:a + part]
        LO, HI, P0, R0, CUTS = cells.LO[rows], cells.HI[rows], cells.P0[rows], cells.R0[rows], cells.CUTS[rows]
        m, n = LO.shape
        X, valid = _sample(w, rng, LO, HI, CUTS)
        _, _, steps, crossed = _walk(w, X.reshape(-1, n), np.repeat(P0, _SAMPLES, axis=0), np.repeat(R0, _SAMPLES),
                                     chunks=chunks, crossed=True)
        steps = np.where(valid, np.where(steps < 0, w.n_regions, steps).reshape(m, _SAMPLES), 0)
        want = steps.sum(axis=1) >= _CUT_STEPS * np.maximum(valid.sum(axis=1), 1)
        if np.any(want):
            cut = _best_cut(w, X[want], valid[want], crossed.reshape(m, _SAMPLES, -1)[want], CUTS[want])
            at = rows[want]
            cells.CUT[at], cells.SHARE[at], cells.PL[at], cells.PR[at] = cut.code, cut.share, cut.left, cut.right


def _highest(key, ready, count):
    """The ``count`` cells of ``ready`` (ascending) of the highest keys, ties to the lower index, ascending
    (a stable sort's first ``count``, without sorting them all)."""
    if count >= len(ready):
        return ready.copy()
    k = key[ready]
    cut = -np.partition(-k, count - 1)[count - 1]
    above = ready[k > cut]
    return np.sort(np.concatenate([above, ready[k == cut][:count - len(above)]]))


def grow(w, lb, ub, max_leaves, *, max_cut_leaves=0, cut_room=None, tick=None, chunks=SERIAL):
    """The k-d tree over the box [lb, ub] of at most about ``max_leaves`` leaves from halvings and
    ``max_cut_leaves`` more from cuts, while ``cut_room(nodes, leaves, start points)`` allows that many more
    (module docstring): (node_dim, node_left, node_right, leaf_region, leaf_start, start_point, longest
    sampled walk)."""
    n = len(lb)
    rng = np.random.default_rng(0)
    weight = _axis_weights(w, lb, ub) / (ub - lb)
    centre = 0.5 * (lb + ub)
    r, status, _ = _walk(w, centre[None], w.region_centre[:1], np.zeros(1, np.int64), chunks=chunks)
    cells = _Cells(n)
    points, by_region = [], {}    # start points; region -> its centre's number (cells whose start is outside Theta_f)
    dims, children = [], []

    def place(LO, HI, P0, own, recentre, r, status, depth, slot, CUTS, volume, cuts=True):
        own = own.copy()
        for i in np.flatnonzero(recentre | (status != INSIDE)):
            own[i] = by_region.setdefault(int(r[i]), len(points))
            if own[i] == len(points):
                points.append(w.region_centre[r[i]].copy())
            P0[i] = w.region_centre[r[i]]
        key, dim, mean, cut, longest, inside = _score(w, weight, rng, LO, HI, P0, r, CUTS, volume, chunks, cuts)
        key = np.where(depth >= _MAX_DEPTH, 0.0, key)
        own[inside & (own < 0)] = INSIDE_CELL             # a cell in its region: no walk
        cells.add(LO=LO, HI=HI, P0=P0, R0=r, OWN=own, DEPTH=depth, SLOT=slot, KEY=key, DIM=dim, CUTS=CUTS,
                  VOL=volume, CUT=cut.code, SHARE=cut.share, PL=cut.left, PR=cut.right)
        return longest

    def split(pick, d, volume_left, hi_left, lo_right, cuts_left, cuts_right, target, own, recentre, cuts=True):
        """Replace cells ``pick`` by nodes of dims ``d`` and their two children each (left ones first): the
        bounds, cuts and volume shares, the start points (``target``, walked to from the parent's start, of
        start kind ``own``; with ``recentre``, the centre of the region that holds it instead)."""
        k = len(pick)
        nodes = len(dims) + np.arange(k)
        dims.extend(d.tolist())
        for node, slot in zip(nodes, cells.SLOT[pick]):
            children.append([0, 0])
            if slot >= 0:
                children[slot >> 1][slot & 1] = int(node)
        LO, HI, P0, R0 = cells.LO[pick], cells.HI[pick], cells.P0[pick], cells.R0[pick]
        depth, VOL = cells.DEPTH[pick] + 1, cells.VOL[pick]
        keep = np.ones(len(cells.KEY), bool)
        keep[pick] = False
        cells.take(keep)
        r, status, _ = _walk(w, target, np.vstack([P0, P0]), np.concatenate([R0, R0]), chunks=chunks)
        volume = np.concatenate([volume_left, 1.0 - volume_left]) * np.concatenate([VOL, VOL])
        return place(np.vstack([LO, lo_right]), np.vstack([hi_left, HI]), target, own, recentre, r, status,
                     np.concatenate([depth, depth]), np.concatenate([2 * nodes, 2 * nodes + 1]),
                     np.vstack([cuts_left, cuts_right]), volume, cuts)

    longest = place(lb[None].copy(), ub[None].copy(), centre[None].copy(), np.full(1, -1), np.zeros(1, bool), r,
                    status, np.zeros(1, np.int64), np.array([-1]), np.full((1, _MAX_CUTS), -1, np.int64), np.ones(1),
                    cuts=False)
    # halvings, best first, to max_leaves
    while len(cells.KEY) < max_leaves:
        ready = np.flatnonzero(cells.KEY > 0)
        if not len(ready):
            break
        batch = min(len(ready), max(1, (max_leaves - len(cells.KEY))), max(_BATCH, len(cells.KEY) // 8))
        pick = _highest(cells.KEY, ready, batch)
        k, d = len(pick), cells.DIM[pick]
        LO, HI = cells.LO[pick], cells.HI[pick]
        mid = 0.5 * (LO[np.arange(k), d] + HI[np.arange(k), d])
        hi_left, lo_right = HI.copy(), LO.copy()
        hi_left[np.arange(k), d] = mid
        lo_right[np.arange(k), d] = mid
        cuts = cells.CUTS[pick]
        longest = max(longest, split(pick, d, np.full(k, 0.5), hi_left, lo_right, cuts, cuts,
                                     0.5 * (np.vstack([LO, lo_right]) + np.vstack([hi_left, HI])),
                                     np.full(2 * k, -1), np.zeros(2 * k, bool), cuts=False))
        if tick is not None:
            tick(len(dims), len(cells.KEY), max_leaves + max_cut_leaves)
    # then cuts where walks stay long, best first, to max_cut_leaves more: the leaves' cuts from walks of
    # their own, their children's from the walks that score them
    if max_cut_leaves and kernel.AVAILABLE:
        _leaf_cuts(w, rng, cells, chunks)
    most = len(cells.KEY) + max_cut_leaves
    while len(cells.KEY) < most:
        ready = np.flatnonzero((cells.KEY > 0) & (cells.CUT >= 0))
        if not len(ready):
            break
        batch = min(len(ready), most - len(cells.KEY), max(_BATCH, len(cells.KEY) // 8))
        if cut_room is not None:
            batch = min(batch, cut_room(len(dims), len(cells.KEY), len(points)))
        if batch < 1:
            break
        pick = _highest(cells.KEY, ready, batch)
        code, share, PL, PR = cells.CUT[pick], cells.SHARE[pick], cells.PL[pick], cells.PR[pick]
        k = len(pick)
        CUTS = cells.CUTS[pick]
        at = np.count_nonzero(CUTS >= 0, axis=1)
        cuts_left, cuts_right = CUTS.copy(), CUTS.copy()
        cuts_left[np.arange(k), at], cuts_right[np.arange(k), at] = code, code + 1
        # the side of the parent's start keeps it; the other starts at the centre of the region that holds
        # its samples' mean
        P0, OWN = cells.P0[pick], cells.OWN[pick]
        keep_left = (P0 * w.plane_a[code >> 1]).sum(axis=1) <= w.plane_b[code >> 1]
        target = np.vstack([np.where(keep_left[:, None], P0, PL), np.where(keep_left[:, None], PR, P0)])
        own = np.concatenate([np.where(keep_left, OWN, -1), np.where(keep_left, -1, OWN)])
        longest = max(longest, split(pick, n + (code >> 1), share, cells.HI[pick], cells.LO[pick], cuts_left,
                                     cuts_right, target, own, np.concatenate([~keep_left, keep_left])))
        if tick is not None:
            tick(len(dims), len(cells.KEY), most)
    # the leaves, numbered in the order of the cells
    for leaf, slot in enumerate(cells.SLOT):
        if slot >= 0:
            children[slot >> 1][slot & 1] = -(leaf + 1)
    dims = np.array(dims, np.int64)
    left = np.array([c[0] for c in children], np.int64)
    right = np.array([c[1] for c in children], np.int64)
    used = np.unique(cells.OWN[cells.OWN >= 0])                # start points of the leaves, renumbered
    renumber = np.full(len(points), -1, np.int64)
    renumber[used] = np.arange(len(used))
    leaf_start = cells.OWN.copy()
    leaf_start[cells.OWN >= 0] = renumber[cells.OWN[cells.OWN >= 0]]
    start_point = np.array(points, float).reshape(-1, n)[used]
    return dims, left, right, cells.R0.copy(), leaf_start, start_point, longest


def _chunks(jobs, client, w):
    """Where a round's walks and cell tests run: ``jobs`` threads, or the cluster (empc.locate.distributed)
    when there is a client and the compiled kernel (the Python walk stays on the driver)."""
    if client is not None and kernel.AVAILABLE:
        from empc.locate.distributed import DaskChunks

        return DaskChunks(client, w)
    return Chunks(jobs)


def preorder(dims, left, right):
    """Node tables renumbered in pre-order from node 0 (left first); the leaves keep their numbers."""
    if not len(dims):
        return dims, left, right
    order, stack = [], [0]
    while stack:
        c = stack.pop()
        if c >= 0:
            order.append(c)
            stack += [int(right[c]), int(left[c])]
    new = np.empty(len(dims), np.int64)
    new[order] = np.arange(len(order))
    left, right = left[order], right[order]
    left = np.where(left >= 0, new[np.maximum(left, 0)], left)
    right = np.where(right >= 0, new[np.maximum(right, 0)], right)
    return dims[order], left, right


def locator(partition, laws, *, max_table_bytes=None, real_size=8, tick=None, jobs=1, client=None) -> Locator:
    """The :class:`Locator` of a partition's :class:`~empc.tree.laws.FirstInputLaws`, its walks on ``jobs``
    threads, or as tasks on the Dask ``client``'s cluster (the same tree for any number, and on any
    cluster)."""
    problem = partition.problem
    lb, ub = np.asarray(problem.lb, float), np.asarray(problem.ub, float)
    w = walk_tables(partition)

    multi = MultiNeighbours.of(w.nbr_first)

    def size(nodes, leaves, points=0):
        return table_bytes(len(lb), laws.F.shape[1], len(laws.g), w.n_regions, len(w.plane_b), len(w.row_code),
                           multi, nodes, leaves, points, real_size)

    def check(nodes, leaves):
        if max_table_bytes is not None:
            if size(nodes, leaves) > max_table_bytes:
                raise BudgetError(f"point location would need {size(nodes, leaves)} bytes > max_table_bytes = "
                                  f"{max_table_bytes}; "
                                  f"shrink the parameter box or raise codegen.max_table_bytes")

    def on_level(nodes, leaves, most):
        check(nodes, leaves)
        if tick is not None:
            tick(nodes, leaves, most)

    check(0, 1)
    info = info_bytes(len(lb), laws.F.shape[1], len(laws.g), w.n_regions, len(w.plane_b), len(w.row_code), real_size)
    room = (_TABLE_RATIO * info - size(0, 0)) // (size(1, 1) - size(0, 0))
    max_leaves = max(_MIN_LEAVES, min(int(_LEAVES_PER_REGION * w.n_regions), int(room)))
    if tick is not None:
        tick(0, 0, 0)                           # the tables are built (seconds for 10^5 regions)
    limit = min(_CUT_RATIO * info, max_table_bytes if max_table_bytes is not None else np.inf)
    per_cut = size(1, 1, 1) - size(0, 0, 0)          # a node, a leaf and a start point

    def cut_room(nodes, leaves, points):
        return int(max(0.0, limit - size(nodes, leaves, points)) // per_cut)

    with _chunks(jobs, client, w) as chunks:
        dims, left, right, leaf_region, leaf_start, start_point, longest = grow(
            w, lb, ub, max_leaves, max_cut_leaves=int(_CUT_LEAVES_PER_REGION * w.n_regions), cut_room=cut_room,
            tick=on_level, chunks=chunks)
    dims, left, right = preorder(dims, left, right)
    return Locator(box_lo=lb, box_hi=ub, node_dim=dims, node_left=left, node_right=right,
                   root=0 if len(dims) else -1, leaf_region=leaf_region, leaf_start=leaf_start,
                   start_point=start_point, plane_a=w.plane_a, plane_b=w.plane_b, row_code=w.row_code,
                   region_first=w.region_first, nbr_first=w.nbr_first, nbr=w.nbr, region_law=laws.label,
                   law_F=laws.F, law_g=laws.g, u_min=laws.u_min, u_max=laws.u_max,
                   max_steps=min(w.n_regions, _CAP_FACTOR * longest + _CAP_MARGIN))
