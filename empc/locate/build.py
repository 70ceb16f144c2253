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
"""

from __future__ import annotations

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
    return SimpleNamespace(plane_a=planes.A, plane_b=planes.b, row_code=planes.code,
                           region_first=np.asarray(regions.offsets, np.int64), nbr_first=nbr_first,
                           nbr=nb.packed().astype(np.int64), n_regions=len(regions),
                           region_centre=np.ascontiguousarray(regions.centers, float))


def _walk(w, targets, starts, regions, blame=False, chunks=SERIAL):
    """(end region, status, steps) of walks capped at _BUILD_CAP regions (then every region is searched: the
    build's walks are exact); with ``blame`` also the coordinates' shares of each walk's crossings (None
    without the kernel)."""
    cap = min(w.n_regions, _BUILD_CAP)
    if kernel.AVAILABLE and chunks.remote:
        return chunks.walk(targets, starts, regions, tol.LOCATE, cap, blame)
    if kernel.AVAILABLE:
        return kernel.walk(w, targets, starts, regions, tol.LOCATE, cap, blame, chunks)
    out = np.array([walk(w, x, p, int(r), tol.LOCATE, cap) if np.all(np.isfinite(x)) else (r, 2, 0)
                    for x, p, r in zip(targets, starts, regions)], np.int64).reshape(-1, 3)
    return (out[:, 0], out[:, 1], out[:, 2]) + ((None,) if blame else ())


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
    its own point), depth, the parent's slot (2 node + side, -1 the root) and the split priority."""

    def __init__(self, n):
        self.LO, self.HI, self.P0 = (np.zeros((0, n)) for _ in range(3))
        self.R0, self.OWN, self.DEPTH, self.SLOT = (np.zeros(0, np.int64) for _ in range(4))
        self.KEY, self.DIM = np.zeros(0), np.zeros(0, np.int64)

    def add(self, **columns):
        for name, value in columns.items():
            setattr(self, name, np.concatenate([getattr(self, name), value]))

    def take(self, keep):
        for name, value in vars(self).items():
            setattr(self, name, value[keep])


def _score(w, weight, rng, LO, HI, P0, R0, volume, chunks):
    """(priority, split coordinate, longest sampled walk, inside its start region) of new cells: a cell
    inside its start region never needs a split (priority 0); another's priority is the rows a theta there
    costs, its volume times its sampled walks' mean regions times its start region's rows; its
    coordinate the one its crossings are most due to."""
    m, n = LO.shape
    inside, share = _inside_start(w, R0, LO, HI, chunks)
    X = LO[:, None, :] + (HI - LO)[:, None, :] * rng.random((m, _SAMPLES, n))
    _, _, steps, blame = _walk(w, X.reshape(-1, n), np.repeat(P0, _SAMPLES, axis=0), np.repeat(R0, _SAMPLES),
                               blame=True, chunks=chunks)
    steps = np.where(steps < 0, w.n_regions, steps).reshape(m, _SAMPLES)
    # a walk reads about the start region's rows for each region it visits
    key = np.where(inside, 0.0, volume * steps.mean(axis=1) * np.diff(w.region_first)[R0])
    due = share + 1e-9 * weight[None, :] * (HI - LO)
    if blame is not None:
        due = due + blame.reshape(m, _SAMPLES, n).sum(axis=1)
    return key, np.argmax(due, axis=1), int(steps.max(initial=1)), inside


def _highest(key, ready, count):
    """The ``count`` cells of ``ready`` (ascending) of the highest keys, ties to the lower index, ascending
    (a stable sort's first ``count``, without sorting them all)."""
    if count >= len(ready):
        return ready.copy()
    k = key[ready]
    cut = -np.partition(-k, count - 1)[count - 1]
    above = ready[k > cut]
    return np.sort(np.concatenate([above, ready[k == cut][:count - len(above)]]))


def grow(w, lb, ub, max_leaves, *, tick=None, chunks=SERIAL):
    """The k-d tree over the box [lb, ub] of at most about ``max_leaves`` leaves (module docstring):
    (node_dim, node_left, node_right, leaf_region, leaf_start, start_point, longest sampled walk)."""
    n = len(lb)
    rng = np.random.default_rng(0)
    weight = _axis_weights(w, lb, ub) / (ub - lb)
    centre = 0.5 * (lb + ub)
    r, status, _ = _walk(w, centre[None], w.region_centre[:1], np.zeros(1, np.int64), chunks=chunks)
    cells = _Cells(n)
    starts = {}                 # region -> its start point's number (cells whose centre is outside Theta_f)

    def place(LO, HI, r, status, depth, slot):
        own = np.full(len(r), -1, np.int64)
        P0 = 0.5 * (LO + HI)
        for i in np.flatnonzero(status != INSIDE):
            own[i] = starts.setdefault(int(r[i]), len(starts))
            P0[i] = w.region_centre[r[i]]
        key, dim, longest, inside = _score(w, weight, rng, LO, HI, P0, r, 0.5 ** depth, chunks)
        key = np.where(depth >= _MAX_DEPTH, 0.0, key)
        own[inside & (own < 0)] = INSIDE_CELL             # a cell in its region: no walk
        cells.add(LO=LO, HI=HI, P0=P0, R0=r, OWN=own, DEPTH=depth, SLOT=slot, KEY=key, DIM=dim)
        return longest

    longest = place(lb[None].copy(), ub[None].copy(), r, status, np.zeros(1, np.int64), np.array([-1]))
    dims, children = [], []
    while len(cells.KEY) < max_leaves:
        ready = np.flatnonzero(cells.KEY > 0)
        if not len(ready):
            break
        batch = min(len(ready), max(1, (max_leaves - len(cells.KEY))), max(_BATCH, len(cells.KEY) // 8))
        pick = _highest(cells.KEY, ready, batch)
        k = len(pick)
        nodes = len(dims) + np.arange(k)
        d = cells.DIM[pick]
        dims.extend(d.tolist())
        for node, slot in zip(nodes, cells.SLOT[pick]):
            children.append([0, 0])
            if slot >= 0:
                children[slot >> 1][slot & 1] = int(node)
        LO, HI, P0, R0, depth = cells.LO[pick], cells.HI[pick], cells.P0[pick], cells.R0[pick], cells.DEPTH[pick] + 1
        mid = 0.5 * (LO[np.arange(k), d] + HI[np.arange(k), d])
        hi_left, lo_right = HI.copy(), LO.copy()
        hi_left[np.arange(k), d] = mid
        lo_right[np.arange(k), d] = mid
        keep = np.ones(len(cells.KEY), bool)
        keep[pick] = False
        cells.take(keep)
        LO2, HI2 = np.vstack([LO, lo_right]), np.vstack([hi_left, HI])
        r, status, _ = _walk(w, 0.5 * (LO2 + HI2), np.vstack([P0, P0]), np.concatenate([R0, R0]), chunks=chunks)
        longest = max(longest, place(LO2, HI2, r, status, np.concatenate([depth, depth]),
                                     np.concatenate([2 * nodes, 2 * nodes + 1])))
        if tick is not None:
            tick(len(dims), len(cells.KEY), max_leaves)
    # the leaves, numbered in the order of the cells
    for leaf, slot in enumerate(cells.SLOT):
        if slot >= 0:
            children[slot >> 1][slot & 1] = -(leaf + 1)
    dims = np.array(dims, np.int64)
    left = np.array([c[0] for c in children], np.int64)
    right = np.array([c[1] for c in children], np.int64)
    used = np.unique(cells.OWN[cells.OWN >= 0])                # start points of the leaves, renumbered
    renumber = np.full(len(starts), -1, np.int64)
    renumber[used] = np.arange(len(used))
    leaf_start = cells.OWN.copy()
    leaf_start[cells.OWN >= 0] = renumber[cells.OWN[cells.OWN >= 0]]
    by_number = np.array(sorted(starts, key=starts.get), np.int64)
    points = w.region_centre[by_number].reshape(-1, n)[used]
    return dims, left, right, cells.R0.copy(), leaf_start, points, longest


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

    def size(nodes, leaves):
        return table_bytes(len(lb), laws.F.shape[1], len(laws.g), w.n_regions, len(w.plane_b), len(w.row_code),
                           multi, nodes, leaves, 0, real_size)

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
    with _chunks(jobs, client, w) as chunks:
        dims, left, right, leaf_region, leaf_start, start_point, longest = grow(w, lb, ub, max_leaves, tick=on_level,
                                                                                chunks=chunks)
    dims, left, right = preorder(dims, left, right)
    return Locator(box_lo=lb, box_hi=ub, node_dim=dims, node_left=left, node_right=right,
                   root=0 if len(dims) else -1, leaf_region=leaf_region, leaf_start=leaf_start,
                   start_point=start_point, plane_a=w.plane_a, plane_b=w.plane_b, row_code=w.row_code,
                   region_first=w.region_first, nbr_first=w.nbr_first, nbr=w.nbr, region_law=laws.label,
                   law_F=laws.F, law_g=laws.g, u_min=laws.u_min, u_max=laws.u_max,
                   max_steps=min(w.n_regions, _CAP_FACTOR * longest + _CAP_MARGIN))
