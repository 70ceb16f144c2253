"""The point location of a large partition: a k-d tree of start points and a walk across the regions'
facets (``native/locate.c`` explains both; the generated C and Python do the same). Its arrays, their
checks, its evaluation, and the sizes of the C tables it becomes.

A walk inside a convex cell visits only the regions that meet the cell (each once), and ends in a
region that holds theta (every row to ``tol.LOCATE``) or leaves Theta_f through one of its facets: the
location is exact, and the status needs no Theta_f test (whose rows number thousands on POP problems).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from empc import tolerances as tol
from empc.locate import kernel
from empc.tree.model import LawSizes, freeze_arrays

#: Bytes of one index in the C tables (int32, or int_least32_t in large tables).
_INDEX_BYTES = 4

_FLOAT_FIELDS = ("box_lo", "box_hi", "start_point", "plane_a", "plane_b", "law_F", "law_g", "u_min", "u_max")

#: Walk status codes (locate.h): theta in the end region, outside Theta_f, not finite.
INSIDE, OUTSIDE, INVALID = 0, 1, 2

#: leaf_start of a leaf whose cell lies in its region (to tol.LOCATE): theta in the box there needs no walk.
#: (-1: the walk starts at the cell's centre; k >= 0: at start_point[k].)
INSIDE_CELL = -2


@dataclass(frozen=True, eq=False)
class Locator(LawSizes):
    """A k-d tree of start points and the walk tables of a partition's first-input law.

    The k-d tree: node c halves its cell (the root's is [box_lo, box_hi]) at the middle of coordinate
    ``node_dim[c]``; theta goes to ``node_left[c]`` when ``theta[d] <= (lo[d] + hi[d]) / 2``. A child (and
    ``root``) c >= 0 is a node (nodes in pre-order, root 0), c < 0 the leaf -(c + 1). Leaf l's walk starts
    in region ``leaf_region[l]``, from the centre of the leaf's cell if ``leaf_start[l] < 0``, else from
    ``start_point[leaf_start[l]]`` (a point of the region, for a cell whose centre is outside Theta_f);
    ``leaf_start[l] == -2``: the cell lies in the region, so a theta in the box needs no walk.

    The walk tables: hyperplanes ``plane_a[j] @ theta <= plane_b[j]`` (unit normals); region r's rows
    ``row_code[region_first[r]:region_first[r + 1]]``, code 2 j (left of j) or 2 j + 1 (right); row i's
    neighbours ``nbr[nbr_first[i]:nbr_first[i + 1]]`` (none on Theta_f's boundary). Region r has law
    ``region_law[r]``: ``u0 = law_F[l] @ theta + law_g[l]``, clipped to [u_min, u_max]. A walk of more than
    ``max_steps`` regions (only rounding makes one) ends with a search of every region.
    """

    box_lo: np.ndarray
    box_hi: np.ndarray
    node_dim: np.ndarray
    node_left: np.ndarray
    node_right: np.ndarray
    root: int
    leaf_region: np.ndarray
    leaf_start: np.ndarray
    start_point: np.ndarray
    plane_a: np.ndarray
    plane_b: np.ndarray
    row_code: np.ndarray
    region_first: np.ndarray
    nbr_first: np.ndarray
    nbr: np.ndarray
    region_law: np.ndarray
    law_F: np.ndarray
    law_g: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    max_steps: int

    def __post_init__(self):
        freeze_arrays(self, _FLOAT_FIELDS, ("root", "max_steps"))
        n_laws, nu, n = self.law_F.shape
        R, m, L = len(self.region_law), self.n_nodes, len(self.leaf_region)
        expected = {"box_lo": (n,), "box_hi": (n,), "node_left": (m,), "node_right": (m,), "leaf_start": (L,),
                    "start_point": (len(self.start_point), n), "plane_a": (len(self.plane_b), n), "region_first": (R + 1,),
                    "nbr_first": (len(self.row_code) + 1,), "law_g": (n_laws, nu), "u_min": (nu,), "u_max": (nu,)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"Locator: {name} must have shape {shape}, got {getattr(self, name).shape}")
        children = np.concatenate([self.node_left, self.node_right])
        parents = np.tile(np.arange(m), 2)
        node = children >= 0
        if (np.any(children[node] <= parents[node]) or np.any(children[node] >= m) or np.any(children < -L)
                or not (self.root == 0 if m else self.root == -1) or np.any(self.node_dim < 0)
                or np.any(self.node_dim >= n)):
            raise ValueError("Locator: a child must be a later node or a leaf -(l + 1), l < n_leaves; root node 0 "
                             "(leaf 0 without nodes); node_dim a coordinate")
        for name, first, count in (("region_first", self.region_first, len(self.row_code)),
                                   ("nbr_first", self.nbr_first, len(self.nbr))):
            if first[0] != 0 or first[-1] != count or np.any(np.diff(first) < 0):
                raise ValueError(f"Locator: {name} must rise from 0 to {count}")
        if (np.any(self.row_code < 0) or np.any(self.row_code >= 2 * len(self.plane_b))
                or np.any(self.nbr < 0) or np.any(self.nbr >= R) or np.any(self.leaf_region < 0)
                or np.any(self.leaf_region >= R) or np.any(self.leaf_start >= len(self.start_point)) or np.any(self.leaf_start < INSIDE_CELL)
                or np.any(self.region_law < 0) or np.any(self.region_law >= n_laws)):
            raise ValueError("Locator: row codes, neighbours, leaf regions and laws must index their tables")
        if not np.all(self.u_min <= self.u_max) or self.max_steps < 1:
            raise ValueError("Locator: need u_min <= u_max and max_steps >= 1")

    #: What the code generator emits for it (empc.tree.Tree's is "tree").
    kind = "walk"

    #: Lattice leaves (none: the walk finds a region, whose law is affine).
    n_lattices = 0

    # -- sizes -------------------------------------------------------------------------------------

    @property
    def n_nodes(self) -> int:
        return len(self.node_dim)

    @property
    def n_leaves(self) -> int:
        return len(self.leaf_region)

    @property
    def n_regions(self) -> int:
        return len(self.region_law)

    @property
    def n_planes(self) -> int:
        return len(self.plane_b)

    @property
    def n_rows(self) -> int:
        return len(self.row_code)

    @cached_property
    def depth(self) -> int:
        """The most halvings on a root-to-leaf path of the k-d tree (0 without nodes)."""
        if not self.n_nodes:
            return 0
        level = np.ones(self.n_nodes, np.int64)
        for i in range(self.n_nodes):             # pre-order: parents before children
            for child in (self.node_left[i], self.node_right[i]):
                if child >= 0:
                    level[child] = level[i] + 1
        return int(level.max())

    @property
    def most_rows(self) -> int:
        """The most rows of one region."""
        return int(np.diff(self.region_first).max(initial=0))

    def table_bytes(self, real_size: int = 8) -> int:
        """Bytes of the C tables (:func:`table_bytes`)."""
        return table_bytes(self.n_theta, self.nu, self.n_laws, self.n_regions, self.n_planes, self.n_rows,
                           MultiNeighbours.of(self.nbr_first), self.n_nodes, self.n_leaves, len(self.start_point),
                           real_size)

    def info_bytes(self, real_size: int = 8, indices: bool = True) -> int:
        """What the tables must hold (:func:`info_bytes`); without ``indices`` only its reals."""
        return info_bytes(self.n_theta, self.nu, self.n_laws, self.n_regions, self.n_planes,
                          self.n_rows if indices else None, real_size)

    def worst_case_multiply_adds(self) -> int:
        """Multiply-adds of a walk at its step cap: two rows per region row on each of ``max_steps``
        regions of the most rows, and the law (the search past the cap is not counted)."""
        return 2 * self.max_steps * self.most_rows * self.n_theta + self.nu * self.n_theta

    # -- evaluation --------------------------------------------------------------------------------

    def start(self, theta) -> tuple[np.ndarray, int, bool]:
        """(p0, region, done) of the leaf theta reaches: the walk's start point and region, and whether
        theta is in that region already (its cell lies in the region and theta in the box)."""
        lo, hi = self.box_lo.copy(), self.box_hi.copy()
        c = self.root
        while c >= 0:
            d = self.node_dim[c]
            mid = 0.5 * (lo[d] + hi[d])
            if theta[d] <= mid:
                hi[d], c = mid, self.node_left[c]
            else:
                lo[d], c = mid, self.node_right[c]
        leaf = -(c + 1)
        r = int(self.leaf_region[leaf])
        k = self.leaf_start[leaf]
        done = k == INSIDE_CELL and bool(np.all(theta >= self.box_lo) and np.all(theta <= self.box_hi))
        return (0.5 * (lo + hi) if k < 0 else self.start_point[k].copy()), r, done

    def walk(self, theta, p0, r, margin=tol.LOCATE) -> tuple[int, int, int]:
        """(region, status, steps) of the walk from p0 in region r to theta (:func:`walk`)."""
        return walk(self, theta, p0, r, margin, self.max_steps)

    def locate(self, theta) -> tuple[int, int]:
        """(region, status): a region theta is in (status 0), the region where its walk left Theta_f
        (status 1), or (0, 2) for a non-finite theta."""
        return self._located(np.asarray(theta, float).reshape(-1))[:2]

    def _located(self, theta) -> tuple[int, int, int]:
        """(region, status, steps) at theta, in Python (:meth:`locate_many`'s steps)."""
        if not np.all(np.isfinite(theta)):
            return 0, INVALID, 0
        p0, r, done = self.start(theta)
        return (r, INSIDE, 0) if done else self.walk(theta, p0, r)

    def locate_many(self, thetas) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(regions, statuses, steps) at each row of ``thetas``, in the compiled kernel where there is one
        (steps 0: no walk, the leaf's cell lies in the region; -1: the walk hit its cap and every region
        was searched)."""
        thetas = np.atleast_2d(np.asarray(thetas, float))
        if kernel.AVAILABLE:
            return kernel.locate(self, thetas, tol.LOCATE)
        out = np.array([self._located(theta) for theta in thetas], np.int64).reshape(-1, 3)
        return out[:, 0], out[:, 1].astype(np.intc), out[:, 2].astype(np.intc)

    def u0(self, theta) -> np.ndarray:
        """The first input of the region theta is located in, before clipping to the input bounds."""
        theta = np.asarray(theta, float).reshape(-1)
        law = self.region_law[self.locate(theta)[0]]
        return self.law_F[law] @ theta + self.law_g[law]

    def evaluate(self, theta) -> tuple[np.ndarray, int]:
        """(u, status) as in docs/design.md: status 2 with u = clip(0, u_min, u_max) for a non-finite
        theta; otherwise the located region's law clipped to the input bounds, status 1 when the walk left
        Theta_f (theta violates one of its facets by more than ``tol.LOCATE``), 0 inside."""
        theta = np.asarray(theta, float).reshape(-1)
        if theta.shape != (self.n_theta,):
            raise ValueError(f"theta must have {self.n_theta} entries, got {theta.size}")
        r, status = self.locate(theta)
        if status == INVALID:
            return np.clip(np.zeros(self.nu), self.u_min, self.u_max), INVALID
        law = self.region_law[r]
        return np.clip(self.law_F[law] @ theta + self.law_g[law], self.u_min, self.u_max), int(status)

    def evaluate_many(self, thetas) -> tuple[np.ndarray, np.ndarray]:
        """(u rows, statuses) of :meth:`evaluate` at each row of ``thetas``."""
        thetas = np.atleast_2d(np.asarray(thetas, float))
        region, status, _ = self.locate_many(thetas)
        law = self.region_law[region]
        with np.errstate(invalid="ignore"):
            u = np.einsum("kij,kj->ki", self.law_F[law], thetas) + self.law_g[law]
        u = np.where((status == INVALID)[:, None], 0.0, u)
        return np.clip(u, self.u_min, self.u_max), status.astype(int)

    def __repr__(self) -> str:
        return (f"Locator({self.n_nodes} nodes, depth {self.depth}, {self.n_leaves} leaves, {self.n_laws} laws, "
                f"{self.n_regions} regions, {self.n_planes} hyperplanes, {self.table_bytes()} bytes)")


@dataclass(frozen=True)
class MultiNeighbours:
    """The rows with more than one neighbour across them, and their neighbours: the C tables give every
    other row its one neighbour (or none) in place, and these a list of their own."""

    rows: int
    neighbours: int

    @classmethod
    def of(cls, nbr_first) -> MultiNeighbours:
        count = np.diff(np.asarray(nbr_first, np.int64))
        return cls(rows=int(np.count_nonzero(count > 1)), neighbours=int(count[count > 1].sum()))


def table_bytes(n_theta, nu, n_laws, n_regions, n_planes, n_rows, multi: MultiNeighbours, n_nodes, n_leaves,
                n_starts, real_size=8) -> int:
    """Bytes of a Locator's C tables: reals box, start points, hyperplanes, laws and input bounds
    (``real_size`` each), 4-byte indices (the k-d entries, two a node or leaf, row codes, region offsets,
    each row's neighbour, the lists of the rows with several and their offsets, region laws)."""
    n = n_theta
    reals = 2 * n + n_starts * n + n_planes * (n + 1) + n_laws * nu * (n + 1) + 2 * nu
    indices = (2 * (n_nodes + n_leaves) + n_rows + (n_regions + 1) + n_rows + (multi.rows + 1) + multi.neighbours
               + n_regions)
    return real_size * reals + _INDEX_BYTES * indices


def info_bytes(n_theta, nu, n_laws, n_regions, n_planes, n_rows=None, real_size=8) -> int:
    """What the tables must hold (the issue's measure): the distinct laws x nu x (n_theta + 1) and
    hyperplanes x (n_theta + 1) reals, plus the indices that say which region is which: each region's rows
    (a signed hyperplane index each) and its law (``n_rows`` None: the reals alone)."""
    reals = real_size * (n_laws * nu + n_planes) * (n_theta + 1)
    return reals if n_rows is None else reals + _INDEX_BYTES * (n_rows + n_regions)


def _rows(w, r, x):
    """Region r's rows at x (<= 0 inside): s (a_j'x - b_j), s = -1 for a code 2 j + 1."""
    codes = w.row_code[w.region_first[r]:w.region_first[r + 1]]
    v = w.plane_a[codes >> 1] @ x - w.plane_b[codes >> 1]
    return np.where(codes & 1, -v, v)


def walk(w, theta, p0, r, margin, max_steps) -> tuple[int, int, int]:
    """(region, status, steps) of the walk from p0 in region r to theta over the walk tables ``w``
    (locate.c's ``walk``; steps -1 when past ``max_steps`` every region was searched)."""
    for step in range(1, max_steps + 1):
        v1 = _rows(w, r, theta)
        out = np.flatnonzero(v1 > margin)
        if not len(out):
            return r, INSIDE, step
        v0 = _rows(w, r, p0)[out]
        t = np.where(v0 < 0.0, -v0 / (v1[out] - v0), 0.0)
        row = int(w.region_first[r] + out[int(np.argmin(t))])
        across = w.nbr[w.nbr_first[row]:w.nbr_first[row + 1]]
        if not len(across):
            return r, OUTSIDE, step
        if len(across) == 1:
            r = int(across[0])
            continue
        x = p0 + float(t.min()) * (theta - p0)
        r = int(across[int(np.argmin([_rows(w, q, x).max() for q in across]))])
    worst = np.array([_rows(w, q, theta).max() for q in range(w.n_regions)])
    r = int(np.argmin(worst))
    return r, (INSIDE if worst[r] <= margin else OUTSIDE), -1
