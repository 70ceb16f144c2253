"""The point-location binary search tree of an explicit law (Tøndel, Johansen and Bemporad 2003,
"Evaluation of piecewise affine control via binary search tree", Automatica 39).

Internal nodes test a hyperplane ``a'theta <= b`` (go left if true, right otherwise); leaves are the
distinct first-input laws ``u0 = F theta + g``, so the regions that share a law share a leaf. Any
hyperplane is a valid test, not only a region facet: a region it cuts goes to both children, and the
tree is exact as long as every leaf's cell meets the regions of one law only.

Construction. Everything is decided in the parameter space scaled to the box, t = (theta - c) / s in
[-1, 1]^n, where the absolute tolerances of :mod:`empc.tolerances` apply.

1. Laws. Each region's first-input law is F = U_z K + U_theta, g = U_z k. Two laws are the same when
   their coefficients on t, [F s, F c + g], agree to ``tol.SAME_LAW`` times the larger max-abs
   coefficient of the two; equal laws are merged (connected components of the pairs a k-d tree finds),
   labels are numbered by first region and keep that region's law.
2. Parts. A node holds the regions that meet its cell (box and path half-spaces) and, for each, the
   vertices of its part in the cell (``HalfspaceIntersection``): the regions' own vertices at the
   root, recomputed for a part the node's hyperplane cuts. A part lies left of a hyperplane when no
   vertex is more than ``tol.REDUNDANCY`` to its right, right when none is more than that to the
   left, on both sides otherwise.
3. Splitting. A node sweeps the offset b along a set of normals a (the facet normals of its regions,
   the axes, the principal axes of the regions' Chebyshev centres): the sides change only where b
   passes a vertex extent of a part, so the candidates are the midpoints between consecutive extents
   and sample points (the facet hyperplanes are among them). Admissible are the hyperplanes that
   leave each child fewer regions than the node. The cost weighs volume: with ``_SAMPLES`` points
   drawn uniformly in the box (each labelled with its region's law), a split is scored by the sum
   over the children of N H + ``_LAW_WEIGHT`` L log2 L, N H the points' law entropy times their number
   and L the child's number of laws; that is about the expected depth below the node for a uniformly
   drawn theta, counting each law as at least ``_LAW_WEIGHT`` points. In cells with fewer than
   ``_MIN_POINTS`` points, where volume no longer tells the splits apart, the depth decides (Tøndel's
   criteria): the larger number of laws of the two children, then their sum, then the larger and the
   summed number of regions. On the cart-pole laws (against facet hyperplanes scored on whole
   regions) the clipped parts take the worst depth from 33 to 17 and the volume weights the expected
   one from 7.6 to 2.0 tests; the best offset mostly lands on a facet (all but a few nodes). A node
   whose regions share one law is a leaf.
4. Exact cells. The side sets over-approximate the regions that meet a child's cell only by parts
   thinner than the tolerance; each child keeps the regions whose part in its cell holds a ball of
   radius > ``tol.REDUNDANCY``: the parent's ball of a region is kept while it lies far enough on the
   child's side, otherwise an LP (DAQP, or HiGHS near 0) decides and gives a new ball. A part that is
   cut gets its Chebyshev ball, the interior point for its vertices; should Qhull fail, the parent's
   vertices stay (a superset: the sides stay conservative).
5. Fallback. When no hyperplane is admissible (overlapping regions, which a partition should not have),
   the cell is cut along the facets of its smallest region r; once all of them are on the path, the
   cell lies in r and is r's leaf (r wins overlaps).
6. Lattice leaves (partitions of more than ``_EXACT_PARTITION`` regions). A cell whose regions carry at
   most ``_LATTICE_LAWS`` laws is not split further: its parts are clipped to the cell, and each input is
   written in lattice form over those laws, u0_k = max_i min_{j in S_i} l_j,k with S_i the laws at least
   region i's on its part (checked at the part's vertices; Tarela and Martinez 1999, used under a
   truncated tree by Bayat, Johansen and Jalali 2012). The form is the law wherever no term exceeds the
   law on any part, which ``_lattice`` checks (an LP over the part's vertices where no single law of
   the term decides it). For a continuous law (a strictly convex mpQP's optimiser is) that holds on
   regions where the laws' order is fixed, and on critical regions mostly; the cell is split as before
   where it fails (a part Qhull could not clip; a discontinuous law; 4 of 1,785 leaves of
   pop_mpqp1_012, whose form was off by up to 6e-3 inside a part and exact at its vertices, before the
   check looked inside the parts). A leaf costs its laws' rows instead of a subtree: on POP mpQP1 and
   cart-pole partitions of 331-1047 regions, 9-15x fewer nodes, 4-10x fewer table bytes and 2-2.6x less
   build time for 8 laws per leaf, at about the same worst-case multiply-adds and the same inputs.

Scale. The exact parts cost a Qhull call for every part a node's hyperplane cuts, and on large
partitions most nodes cut many (cart-pole: 3 nodes per region at 99 regions, 18 at 331, 43 at 579; the
exact build took 59 s of CPU at 331 regions). So in a partition of more than ``_EXACT_PARTITION``
regions, a node of more than ``_EXACT_REGIONS`` regions is split coarsely: the sweep of step 3 over a
deterministic sample of ``_COARSE_DIRECTIONS`` facet normals (plus the axes and principal axes), on the
vertex sets the regions had when an ancestor last clipped them (a superset of each part, so the sides
stay conservative and each child still gets fewer regions than the node), without recomputing
vertices. Step 4's balls and LPs still drop the regions that miss the cell. The first node at or below
``_EXACT_REGIONS`` regions clips its parts by all the hyperplanes since (step 2) and the construction
goes on exactly below it; so does a node whose best coarse split leaves a child more than
``_COARSE_PROGRESS`` of its regions (many cart-pole regions meet along one face, and on their unclipped
sets each coarse split peeled off one region). A larger partition draws no sample points either: its
splits follow Tøndel's criteria throughout, since the volume weights buy a smaller expected depth with
a larger worst case, which on large partitions grew without bound, and the worst case bounds a
controller's time. Both rules together, against the weighted hybrid: POP mpQP1 at 391 / 523 / 1047
regions, depth 62 / 100 / 401 -> 14 / 17 / 22, built in about half the time, the mean path 36 -> 12.6
tests at 523 regions; cart-pole Nu = 7, depth 68 -> 41, but the mean C evaluation 44 -> 91 ns.
Smaller partitions (the shipped controllers) are built exactly throughout, with the weights, where that
gives the smallest depth in seconds. A node sweeps at most ``_MAX_DIRECTIONS`` facet normals (a
deterministic sample beyond); sweeps are vectorised over blocks of at most ``_BLOCK`` entries, and those
without sample points (all of a large partition's) run in C where built (``_tree.c``: the same splits
bitwise, 1.1-2x faster builds on partitions of 331-1047 regions), as does gathering the vertex extents
they sweep. LPs are solved only for regions whose ball fails, all of a node's in one call of the
enumerator kernel's LP where built (``balls`` in ``_lp.c``: the same LP from the same start as one by
one), vertices only for the parts a hyperplane cuts. The table-size
budget is checked before building (against the smallest tree possible: n_laws - 1 nodes, or
n_laws / lattice_laws - 1 with lattice leaves) and at every node.

Processes. The subtrees of a large partition's cells are independent, so ``jobs`` worker processes can
grow them (``_Builder.build``): each takes a cell, builds its subtree but for the child cells of more
than a share of the regions, which it hands back for the next free worker, and this process grafts the
subtrees and numbers the nodes in pre-order. Nothing a node does depends on the order the cells are
built in (its sample of normals is drawn from its regions, the LPs start cold, a part Qhull failed to
clip is marked on the part), so the tree is the same bitwise for any number of processes. Each worker
holds a copy of the regions' rows and vertex sets. Cart-pole Nu = 8 (579 regions): 49.2 s of CPU in one
process, 29.8 s wall in two on this 2-core machine.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import multiprocessing
import signal
import sys
import threading
import time
import zlib
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import QhullError, cKDTree

from . import tolerances as tol
from .blas import one_blas_thread
from .errors import BudgetError
from .mpqp.kernel import load_compiled
from .mpqp.polytope import LPCounter, to_scaled, vertices

#: At most this many facet normals are swept at one node (a deterministic sample beyond).
_MAX_DIRECTIONS = 2048

#: Partitions of at most this many regions are built exactly throughout (the construction's steps 2-4).
_EXACT_PARTITION = 256

#: In a larger partition, a cell where the law takes at most this many pieces is a lattice leaf.
_LATTICE_LAWS = 8

#: Pieces of a lattice leaf at most (the bits of a term's mask; the spec's codegen.lattice_laws).
LATTICE_BITS = 32

#: Law j is at least law i on region i's part (a lattice term's law) when it is at every vertex to
#: this times the leaf's largest law coefficient on t.
_LATTICE_SLACK = 1e-9

#: In a larger partition, nodes of more regions than this are split coarsely (module docstring, Scale).
_EXACT_REGIONS = 16

#: A coarse split that leaves a child more than this fraction of the node's regions is dropped for
#: an exact one (module docstring, Scale).
_COARSE_PROGRESS = 0.9

#: Normals sampled among the facets of a coarsely split node (besides the axes and principal axes).
_COARSE_DIRECTIONS = 64

#: With jobs > 1, subtrees below cells of at most 1 / (this x jobs) of the regions go to the workers.
_TASKS_PER_JOB = 8

#: Sample points, uniform in the box, that weigh the splits by the volume of each law.
_SAMPLES = 4096

#: Nearest Chebyshev centres searched for the region of a sample point.
_NEAREST = 8

#: Weight, in sample points, of one law in a child in the split cost (laws the points miss).
_LAW_WEIGHT = 16.0

#: Splits weigh laws by their sample points in cells with at least this many points.
_MIN_POINTS = 128

#: Entries of one (direction x vertex) or (direction x threshold) block in the vectorised sweeps.
_BLOCK = 1 << 21

#: An LP radius from DAQP (accurate to about 1e-7) this close to 0 is re-decided by HiGHS.
_LP_DOUBT = 1e2 * tol.MIN_RADIUS

#: A half-space is a facet of a region's part in a cell when a vertex is this close to it.
_TIGHT = 1e-7

#: Bytes of one child index in the C tables (int32).
_INDEX_BYTES = 4


class _Kernel:
    """The compiled split sweep (``_tree.c``, loaded with ctypes)."""

    def __init__(self, path):
        lib = ctypes.CDLL(path)
        pointer, integer, real = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        self._sweep = lib.sweep
        self._sweep.restype = integer
        self._sweep.argtypes = [integer] * 3 + [pointer] * 3 + [real] + [pointer] * 3
        self._extents = lib.extents
        self._extents.restype = None
        self._extents.argtypes = [integer] * 2 + [pointer] * 5

    def sweep(self, lo, hi, law, n_laws):
        """_sweep without sample points: the same (key, row, b), or None."""
        m, k = lo.shape
        lo, hi = np.ascontiguousarray(lo, float), np.ascontiguousarray(hi, float)
        law = np.ascontiguousarray(law, np.intc)
        work, key, b = np.empty(2 * (k + n_laws)), np.empty(5), ctypes.c_double()
        row = self._sweep(m, k, n_laws, lo.ctypes.data, hi.ctypes.data, law.ctypes.data, tol.REDUNDANCY,
                          work.ctypes.data, key.ctypes.data, ctypes.addressof(b))
        return None if row < 0 else ((0.0, *key.tolist()), row, b.value)

    def extents(self, P, first, lo, hi):
        """lo, hi (m, k; contiguous, written) the min and max of the columns of P (points x m) over the
        rows first[r] .. first[r + 1] - 1 (first: k + 1 intc)."""
        P = np.ascontiguousarray(P, float)
        work = np.empty(2 * P.shape[1])
        self._extents(P.shape[1], len(first) - 1, first.ctypes.data, P.ctypes.data, lo.ctypes.data, hi.ctypes.data,
                      work.ctypes.data)


#: The compiled split sweep, None where empc was installed without a C compiler.
KERNEL = load_compiled(f"{__package__}._tree", _Kernel)

_FLOAT_FIELDS = ("node_a", "node_b", "law_F", "law_g", "feasible_E", "feasible_e", "u_min", "u_max")


@dataclass(frozen=True, eq=False)
class Tree:
    """A binary search tree locating the first-input law of an explicit MPC law.

    Node i tests ``node_a[i] @ theta <= node_b[i]`` and continues at ``node_left[i]`` if true,
    ``node_right[i]`` otherwise. A child (and ``root``) ``c >= 0`` is a node index, ``c < 0`` is leaf
    ``l = -(c + 1)``: for ``l < n_laws`` the leaf of law l, ``u0 = law_F[l] @ theta + law_g[l]``; beyond,
    lattice leaf ``b = l - n_laws``. Child node indices are larger than their parent's (nodes are
    numbered in pre-order, root 0), so every walk ends. A partition with one law has no nodes and
    ``root == -1`` (leaf 0): the walk tests nothing.

    A lattice leaf (Bayat, Johansen and Jalali 2012, "Flexible piecewise function evaluation methods
    based on truncated binary search trees and lattice representation in explicit MPC", IEEE TCST
    20(3)) is a cell where the continuous law takes a few affine pieces, the laws ``lattice_law[j]``,
    ``j = lattice_first[b] .. lattice_first[b + 1] - 1``. There input k is the lattice (max-min) form of
    its pieces: ``u0[k] = max over terms t of min over the laws i in t of law i's u0[k]``, the terms of
    (b, k) being the bit masks ``term_mask[term_first[b nu + k] .. term_first[b nu + k + 1] - 1]`` over
    the leaf's laws (bit i: its i-th law). By default trees of at most ``_EXACT_PARTITION`` regions
    have none.

    Attributes
    ----------
    node_a : (n_nodes, n_theta) unit-norm hyperplane normals
    node_b : (n_nodes,) offsets
    node_left, node_right : (n_nodes,) int children, encoded as above
    law_F : (n_laws, nu, n_theta)
    law_g : (n_laws, nu)
    feasible_E, feasible_e : (n_f, n_theta), (n_f,) H-representation of Theta_f
    u_min, u_max : (nu,) input bounds, -inf / inf allowed
    region_law : (n_regions,) law label of each partition region
    root : int, the first node (0) or, without nodes, a leaf
    lattice_first, lattice_law : (n_lattices + 1,), (n_pieces,) each lattice leaf's first piece; its laws
    term_first, term_mask : (n_lattices nu + 1,), (n_terms,) each (leaf, input)'s first term; the terms
    """

    node_a: np.ndarray
    node_b: np.ndarray
    node_left: np.ndarray
    node_right: np.ndarray
    law_F: np.ndarray
    law_g: np.ndarray
    feasible_E: np.ndarray
    feasible_e: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    region_law: np.ndarray
    root: int
    lattice_first: np.ndarray = (0,)
    lattice_law: np.ndarray = ()
    term_first: np.ndarray = (0,)
    term_mask: np.ndarray = ()

    def __post_init__(self):
        for f in fields(self):
            if f.name == "root":
                continue
            dtype = float if f.name in _FLOAT_FIELDS else np.int64
            value = np.array(getattr(self, f.name), dtype=dtype)
            value.setflags(write=False)
            object.__setattr__(self, f.name, value)
        object.__setattr__(self, "root", int(self.root))
        if self.law_F.ndim != 3 or len(self.law_F) < 1:
            raise ValueError(f"Tree: law_F must be (n_laws >= 1, nu, n_theta), got shape {self.law_F.shape}")
        n_laws, nu, n_theta = self.law_F.shape
        n = len(self.node_b)
        expected = {"node_a": (n, n_theta), "node_b": (n,), "node_left": (n,), "node_right": (n,),
                    "law_g": (n_laws, nu), "feasible_E": (len(self.feasible_e), n_theta),
                    "feasible_e": (len(self.feasible_e),), "u_min": (nu,), "u_max": (nu,),
                    "region_law": (len(self.region_law),)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"Tree: {name} must have shape {shape}, got {getattr(self, name).shape}")
        if not np.all(self.u_min <= self.u_max):
            raise ValueError(f"Tree: need u_min <= u_max, got {self.u_min} and {self.u_max}")
        children = np.concatenate([self.node_left, self.node_right])
        parents = np.concatenate([np.arange(n), np.arange(n)])
        node = children >= 0
        lowest = -(n_laws + self.n_lattices)
        if (np.any(children[node] <= parents[node]) or np.any(children[node] >= n)
                or np.any(children < lowest)):
            raise ValueError("Tree: a child must be a later node (parent < child < n_nodes) or a leaf "
                             "-(l + 1) with l < n_laws + n_lattices")
        if not (self.root == 0 if n else lowest <= self.root < 0):
            raise ValueError(f"Tree: root must be node 0, or a leaf when there are no nodes; got {self.root} "
                             f"with {n} nodes")
        laws = np.concatenate([self.region_law, self.lattice_law])
        if np.any(laws < 0) or np.any(laws >= n_laws):
            raise ValueError("Tree: region_law and lattice_law must hold law labels 0 .. n_laws - 1")
        for name, first, count in (("lattice_first", self.lattice_first, len(self.lattice_law)),
                                   ("term_first", self.term_first, len(self.term_mask))):
            if first[0] != 0 or first[-1] != count or np.any(np.diff(first) < 0):
                raise ValueError(f"Tree: {name} must rise from 0 to {count}")
        pieces = np.diff(self.lattice_first)
        if (len(self.term_first) != self.n_lattices * nu + 1 or np.any(pieces > LATTICE_BITS)
                or np.any(self.term_mask < 1)
                or np.any(self.term_mask >> np.repeat(np.repeat(pieces, nu), np.diff(self.term_first)))):
            raise ValueError(f"Tree: a lattice leaf has at most {LATTICE_BITS} laws and nu term lists of "
                             "nonzero masks over them")

    # -- sizes -------------------------------------------------------------------------------------

    @property
    def n_nodes(self) -> int:
        return len(self.node_b)

    @property
    def n_laws(self) -> int:
        return len(self.law_g)

    @property
    def n_theta(self) -> int:
        return self.law_F.shape[2]

    @property
    def nu(self) -> int:
        return self.law_F.shape[1]

    @property
    def n_lattices(self) -> int:
        return len(self.lattice_first) - 1

    @property
    def most_pieces(self) -> int:
        """The most laws of one lattice leaf (0 without lattice leaves)."""
        return int(np.diff(self.lattice_first).max(initial=0))

    @cached_property
    def _levels(self) -> tuple[int, int]:
        """(depth, rows): the largest number of hyperplane tests on a root-to-leaf path, and of node tests
        plus law rows (nu at a law's leaf, nu per piece at a lattice leaf) on one."""
        pieces = np.concatenate([np.ones(self.n_laws, np.int64), np.diff(self.lattice_first)])
        if not self.n_nodes:
            return 0, self.nu * int(pieces[-(self.root + 1)])
        level = np.ones(self.n_nodes, dtype=np.int64)
        rows = 0
        for i in range(self.n_nodes):          # pre-order: parents come before their children
            for child in (self.node_left[i], self.node_right[i]):
                if child >= 0:
                    level[child] = level[i] + 1
                else:
                    rows = max(rows, level[i] + self.nu * int(pieces[-(child + 1)]))
        return int(level.max()), rows

    @property
    def depth(self) -> int:
        """Largest number of hyperplane tests on a root-to-leaf path (0 without nodes)."""
        return self._levels[0]

    @property
    def worst_rows(self) -> int:
        """Largest number of rows of n_theta multiply-adds in one walk and law: depth + nu without
        lattice leaves."""
        return self._levels[1]

    @cached_property
    def feasible_bounds(self) -> np.ndarray:
        """Which rows of Theta_f's H-representation have one nonzero coefficient (bounds on one
        entry of theta; the evaluators test them as c theta_j <= e, the others as rows)."""
        return np.count_nonzero(self.feasible_E, axis=1) == 1

    def table_bytes(self, real_size: int = 8) -> int:
        """Bytes of the tables the C code stores: reals node_a, node_b, law_F, law_g, u_min, u_max, the
        Theta_f rows (a coefficient and an offset per bound, n_theta + 1 per other row; ``real_size``
        bytes each) and int32 node_left, node_right and bound indices. ``root`` is a single constant,
        not a table."""
        bounds = int(self.feasible_bounds.sum())
        return _table_bytes(self.n_nodes, self.n_laws, self.nu, self.n_theta, bounds,
                            len(self.feasible_e) - bounds, real_size,
                            (self.n_lattices, len(self.lattice_law), len(self.term_mask), self.most_pieces))

    def worst_case_multiply_adds(self) -> int:
        """Multiply-adds of one evaluation at worst: the tree walk and the law (every piece of a lattice
        leaf), the Theta_f test."""
        bounds = int(self.feasible_bounds.sum())
        return (self.worst_rows + len(self.feasible_e) - bounds) * self.n_theta + bounds

    def stats(self) -> dict:
        return {"depth": self.depth, "nodes": self.n_nodes, "laws": self.n_laws,
                "regions": len(self.region_law), "lattice_leaves": self.n_lattices,
                "table_bytes": self.table_bytes(), "multiply_adds": self.worst_case_multiply_adds()}

    # -- evaluation --------------------------------------------------------------------------------

    def leaf(self, theta) -> int:
        """The leaf reached by walking the tree from ``root`` (NaN entries go right): a law label, or
        n_laws + b for lattice leaf b."""
        theta = np.asarray(theta, float).reshape(-1)
        node = self.root
        while node >= 0:
            left = self.node_a[node] @ theta <= self.node_b[node]
            node = self.node_left[node] if left else self.node_right[node]
        return int(-(node + 1))

    def u0(self, theta) -> np.ndarray:
        """The first input of the leaf theta reaches, before clipping to the input bounds."""
        theta = np.asarray(theta, float).reshape(-1)
        leaf = self.leaf(theta)
        if leaf < self.n_laws:
            return self.law_F[leaf] @ theta + self.law_g[leaf]
        b = leaf - self.n_laws
        laws = self.lattice_law[self.lattice_first[b]:self.lattice_first[b + 1]]
        pieces = self.law_F[laws] @ theta + self.law_g[laws]                # (pieces, nu)
        bits = 1 << np.arange(len(laws))
        u = np.empty(self.nu)
        for k in range(self.nu):
            terms = self.term_mask[self.term_first[b * self.nu + k]:self.term_first[b * self.nu + k + 1]]
            u[k] = max(pieces[(mask & bits) != 0, k].min() for mask in terms)
        return u

    def evaluate(self, theta) -> tuple[np.ndarray, int]:
        """(u, status) as in DESIGN.md: status 2 with u = clip(0, u_min, u_max) for a non-finite
        theta; otherwise the leaf's law clipped to the input bounds, with status 1 outside Theta_f
        (a facet violated by more than ``tol.LOCATE``) and 0 inside."""
        theta = np.asarray(theta, float).reshape(-1)
        if theta.shape != (self.n_theta,):
            raise ValueError(f"theta must have {self.n_theta} entries, got {theta.size}")
        if not np.all(np.isfinite(theta)):
            return np.clip(np.zeros(self.nu), self.u_min, self.u_max), 2
        u = np.clip(self.u0(theta), self.u_min, self.u_max)
        outside = np.any(self.feasible_E @ theta - self.feasible_e > tol.LOCATE)
        return u, int(outside)

    def __repr__(self) -> str:
        lattices = f", {self.n_lattices} lattice leaves" if self.n_lattices else ""
        return (f"Tree({self.n_nodes} nodes, depth {self.depth}{lattices}, {self.n_laws} laws, "
                f"{len(self.region_law)} regions, {self.table_bytes()} bytes)")


def _print_progress(info):
    print(f"  tree: {info['nodes']} nodes, {info['elapsed']:.1f} s", file=sys.stderr, flush=True)


def _table_bytes(n_nodes, n_laws, nu, n_theta, n_bounds, n_facets, real_size, lattices=(0, 0, 0, 0)):
    """Bytes of the C tables (Tree.table_bytes); ``lattices``: (leaves, pieces, terms, most pieces of a
    leaf), whose tables (int32 offsets, laws and masks of ``lattice_bytes``) are there only with
    lattice leaves."""
    reals = n_nodes * (n_theta + 1) + n_laws * nu * (n_theta + 1) + n_facets * (n_theta + 1) + 2 * n_bounds + 2 * nu
    size = real_size * reals + _INDEX_BYTES * (2 * n_nodes + n_bounds)
    leaves, pieces, terms, most = lattices
    if leaves:
        law_bytes, mask_bytes = lattice_bytes(n_laws, most)
        size += _INDEX_BYTES * (leaves + 1 + leaves * nu + 1) + law_bytes * pieces + mask_bytes * terms
    return size


def _check_budget(max_table_bytes, shape, n_nodes, lattices=(0, 0, 0, 0)):
    """Raises BudgetError when tables of n_nodes nodes and ``lattices`` (_table_bytes; ``shape`` its other
    arguments) would exceed max_table_bytes (None: no limit)."""
    size = _table_bytes(n_nodes, *shape, lattices)
    if max_table_bytes is not None and size > max_table_bytes:
        raise BudgetError(f"tree would need {size} bytes > max_table_bytes = {max_table_bytes}; "
                          f"shrink the parameter box, raise codegen.max_table_bytes or set "
                          f"codegen.lattice_laws (laws per lattice leaf, up to {LATTICE_BITS}) for smaller tables")


def lattice_bytes(n_laws, most_pieces) -> tuple[int, int]:
    """Bytes of one law index and of one term mask in the C lattice tables: the narrowest of 1, 2, 4
    (C99's uint_least types) that holds n_laws - 1 and most_pieces bits."""
    def narrowest(bits):
        return next(size for size in (1, 2, 4) if bits <= 8 * size)
    return narrowest(max(1, int(n_laws - 1).bit_length())), narrowest(most_pieces)


def build_tree(partition, u0_from_z, u0_from_theta, u_min, u_max, *, max_table_bytes=None,
               real_size: int = 8, progress=None, lattice_laws=None, jobs=1) -> Tree:
    """The binary search tree of a partition's first-input law (Tøndel et al. 2003; module docstring).

    Parameters
    ----------
    partition : Partition
        The explicit solution (``empc.solve_mpqp``), with at least one region.
    u0_from_z, u0_from_theta : (nu, n_z), (nu, n_theta)
        The first input u0 = U_z z + U_theta theta.
    u_min, u_max : (nu,)
        Input bounds (-inf / inf allowed) the evaluation clips to.
    max_table_bytes : int, optional
        Raise :class:`~empc.errors.BudgetError` when the tables would exceed this many bytes; checked
        before building (against the smallest tree possible) and at each node created, so the build
        stops early. The reported size is then what was reached so far, a lower bound.
    real_size : int
        Bytes of one real in the C tables (8 double, 4 float), for the budget.
    progress : callable or True, optional
        Called about once a second with a dict (nodes, elapsed); True prints a line to stderr.
    lattice_laws : int, optional
        A cell where the law takes at most this many pieces (and at least 2) becomes a lattice leaf
        (module docstring, step 6); at most ``LATTICE_BITS``. Default: none in partitions of at most
        ``_EXACT_PARTITION`` regions (every leaf one law), ``_LATTICE_LAWS`` beyond.
    jobs : int
        Processes that build a partition of more than ``_EXACT_PARTITION`` regions (subtrees in worker
        processes started with ``spawn``, so a script calling this with jobs > 1 needs the
        ``if __name__ == "__main__":`` guard); the same tree for any number.

    Returns
    -------
    Tree
    """
    regions = list(partition.regions)
    if not regions:
        raise ValueError("build_tree: the partition has no regions")
    problem = partition.problem
    lb, ub = np.asarray(problem.lb, float), np.asarray(problem.ub, float)
    n = lb.size
    Uz = np.atleast_2d(np.asarray(u0_from_z, float))
    Ut = np.atleast_2d(np.asarray(u0_from_theta, float))
    nu, n_z = Uz.shape
    if Ut.shape != (nu, n) or regions[0].K.shape != (n_z, n):
        raise ValueError(f"build_tree: u0_from_z must be (nu, n_z = {regions[0].K.shape[0]}) and "
                         f"u0_from_theta (nu, n_theta = {n}); got {Uz.shape} and {Ut.shape}")
    u_min = np.broadcast_to(np.asarray(u_min, float).reshape(-1), (nu,)).copy()
    u_max = np.broadcast_to(np.asarray(u_max, float).reshape(-1), (nu,)).copy()
    if np.any(np.isnan(u_min)) or np.any(np.isnan(u_max)) or np.any(u_min > u_max):
        raise ValueError(f"build_tree: need u_min <= u_max, got {u_min} and {u_max}")
    Ef, ef = (np.asarray(v, float) for v in partition.feasible_set)

    c, s = 0.5 * (ub + lb), 0.5 * (ub - lb)
    F = np.einsum("ij,rjk->rik", Uz, np.stack([r.K for r in regions])) + Ut
    g = np.stack([r.k for r in regions]) @ Uz.T
    labels, first = _merge_laws(F, g, c, s)
    n_laws = len(first)

    n_bounds = int(np.sum(np.count_nonzero(Ef, axis=1) == 1))

    if progress is True:
        progress = _print_progress
    started = last_report = time.perf_counter()

    shape = (n_laws, nu, n, n_bounds, len(ef) - n_bounds, real_size)
    check = functools.partial(_check_budget, max_table_bytes, shape)

    def budget(n_nodes, lattices=(0, 0, 0, 0)):
        nonlocal last_report
        if progress is not None and time.perf_counter() - last_report > 1.0:
            last_report = time.perf_counter()
            progress({"nodes": n_nodes, "elapsed": last_report - started})
        check(n_nodes, lattices)

    if lattice_laws is None:
        lattice_laws = _LATTICE_LAWS if len(regions) > _EXACT_PARTITION else 1
    if not 1 <= lattice_laws <= LATTICE_BITS:
        raise ValueError(f"build_tree: lattice_laws must be 1 .. {LATTICE_BITS}, got {lattice_laws}")
    if int(jobs) != jobs or jobs < 1:
        raise ValueError(f"build_tree: jobs must be a positive integer, got {jobs}")
    budget(-(-n_laws // lattice_laws) - 1)    # the fewest nodes: leaves of one law, or of lattice_laws laws
    nodes = _Nodes(n, n_laws, nu)
    laws_t = np.concatenate([F[first] * s, (F[first] @ c + g[first])[:, :, None]], axis=2)   # on [t, 1]
    if n_laws == 1:
        root = -1
    else:
        root = _Builder(regions, labels, budget, check, c, s, laws_t, lattice_laws).build(nodes, int(jobs))
    return Tree(**nodes.arrays(c, s), law_F=F[first], law_g=g[first], feasible_E=Ef, feasible_e=ef, u_min=u_min,
                u_max=u_max, region_law=labels, root=root)


# -- laws and hyperplanes ---------------------------------------------------------------------------

def _merge_laws(F, g, c, s):
    """Law labels of the regions (numbered by first occurrence) and each label's first region.

    Laws i, j are the same when their coefficients on t, [F s, F c + g], agree to tol.SAME_LAW times
    the larger max-abs coefficient of the two."""
    coeffs = np.concatenate([(F * s).reshape(len(F), -1), F @ c + g], axis=1)
    size = np.max(np.abs(coeffs), axis=1)
    pairs = cKDTree(coeffs).query_pairs(tol.SAME_LAW * float(size.max()), p=np.inf, output_type="ndarray")
    if len(pairs):
        gap = np.max(np.abs(coeffs[pairs[:, 0]] - coeffs[pairs[:, 1]]), axis=1)
        pairs = pairs[gap <= tol.SAME_LAW * np.maximum(size[pairs[:, 0]], size[pairs[:, 1]])]
    return _components(len(F), pairs)


def _components(m, pairs):
    """(label of each item, first item of each label) of the graph with edges ``pairs``, labels in
    order of first occurrence."""
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m)) if len(pairs) \
        else coo_matrix((m, m))
    _, comp = connected_components(graph, directed=False)
    _, first, inverse = np.unique(comp, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inverse], first[order]


def _merge_hyperplanes(G, h):
    """Distinct hyperplanes among the rows G t = h (unit normals), either orientation: (A, b, the
    hyperplane of each row)."""
    points = np.hstack([G, h[:, None]])
    m = len(points)
    pairs = cKDTree(np.vstack([points, -points])).query_pairs(tol.SAME_HYPERPLANE, p=np.inf,
                                                              output_type="ndarray") % m
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    label, first = _components(m, pairs)
    return G[first], h[first], label


# -- the tree under construction --------------------------------------------------------------------

class _Nodes:
    """Growing node tables (hyperplanes in the scaled space t), numbered in pre-order, and lattice leaves."""

    def __init__(self, n, n_laws, nu):
        self.n, self.n_laws, self.nu = n, n_laws, nu
        self.a, self.b, self.left, self.right = [], [], [], []
        self.lattice_first, self.lattice_law, self.term_first, self.term_mask = [0], [], [0], []
        self.most = 0                                        # pieces of the largest lattice leaf

    def __len__(self):
        return len(self.b)

    def sizes(self):
        """(nodes, (lattice leaves, pieces, terms, most pieces of a leaf)) so far, for the budget."""
        return len(self.b), (len(self.lattice_first) - 1, len(self.lattice_law), len(self.term_mask), self.most)

    def add_lattice(self, laws, terms):
        """A lattice leaf of pieces ``laws`` and, per input, its term masks: the leaf's child code."""
        self.lattice_law.extend(laws)
        self.lattice_first.append(len(self.lattice_law))
        self.most = max(self.most, len(laws))
        for masks in terms:
            self.term_mask.extend(masks)
            self.term_first.append(len(self.term_mask))
        return -(self.n_laws + len(self.lattice_first) - 1)

    def add(self, a, b):
        self.a.append(a)
        self.b.append(b)
        self.left.append(0)
        self.right.append(0)
        return len(self.b) - 1

    def graft(self, other, code):
        """Appends the tables of a subtree built apart (``other``, numbered from 0, root ``code``); returns
        the root's code here."""
        nodes, lattices = len(self.b), len(self.lattice_first) - 1
        pieces, terms = len(self.lattice_law), len(self.term_mask)

        def moved(c):
            return c + nodes if c >= 0 else c - lattices if c < -self.n_laws else c

        self.a += other.a
        self.b += other.b
        self.left += [moved(c) for c in other.left]
        self.right += [moved(c) for c in other.right]
        self.lattice_law += other.lattice_law
        self.lattice_first += [f + pieces for f in other.lattice_first[1:]]
        self.term_mask += other.term_mask
        self.term_first += [f + terms for f in other.term_first[1:]]
        self.most = max(self.most, other.most)
        return moved(code)

    def renumber(self, root):
        """Numbers the nodes and lattice leaves in pre-order from ``root`` (left first), as one build
        does; returns the root's code."""
        order, leaves, stack = [], [], [root]
        while stack:
            c = stack.pop()
            if c >= 0:
                order.append(c)
                stack += [self.right[c], self.left[c]]
            elif c < -self.n_laws:
                leaves.append(-c - self.n_laws - 1)
        node_at = {old: new for new, old in enumerate(order)}
        leaf_at = {old: new for new, old in enumerate(leaves)}

        def moved(c):
            if c >= 0:
                return node_at[c]
            return -(self.n_laws + leaf_at[-c - self.n_laws - 1] + 1) if c < -self.n_laws else c

        self.a, self.b = [self.a[i] for i in order], [self.b[i] for i in order]
        self.left, self.right = [moved(self.left[i]) for i in order], [moved(self.right[i]) for i in order]
        laws, first, masks, term_first = self.lattice_law, self.lattice_first, self.term_mask, self.term_first
        self.lattice_law, self.lattice_first, self.term_mask, self.term_first = [], [0], [], [0]
        for i in leaves:
            self.lattice_law += laws[first[i]:first[i + 1]]
            self.lattice_first.append(len(self.lattice_law))
            for k in range(i * self.nu, (i + 1) * self.nu):
                self.term_mask += masks[term_first[k]:term_first[k + 1]]
                self.term_first.append(len(self.term_mask))
        return moved(root)

    def arrays(self, c, s):
        """The Tree's node and lattice fields; nodes in theta, unit-norm normals: a_t't <= b_t with
        t = (theta - c) / s is (a_t / s)'theta <= b_t + (a_t / s)'c."""
        lattices = {"lattice_first": self.lattice_first, "lattice_law": self.lattice_law,
                    "term_first": self.term_first, "term_mask": self.term_mask}
        if not self.b:
            return {"node_a": np.zeros((0, self.n)), "node_b": np.zeros(0), "node_left": np.zeros(0, np.int64),
                    "node_right": np.zeros(0, np.int64), **lattices}
        A = np.array(self.a) / s
        norms = np.linalg.norm(A, axis=1)
        return {"node_a": A / norms[:, None], "node_b": (np.array(self.b) + A @ c) / norms,
                "node_left": np.array(self.left, np.int64), "node_right": np.array(self.right, np.int64),
                **lattices}


class _Builder:
    """The construction over the regions' vertex sets (module docstring)."""

    def __init__(self, regions, labels, budget, check, c, s, laws_t, lattice_laws):
        self.labels = labels
        self.budget = budget          # checks the table size (and reports progress) at each node
        self.check = check            # the same check without the reports (for the worker processes)
        self.laws_t = laws_t
        self.lattice_laws = lattice_laws
        large = len(regions) > _EXACT_PARTITION                      # (module docstring, Scale)
        self.exact_regions = _EXACT_REGIONS if large else len(regions)
        rng = np.random.default_rng(0)
        self.lp = LPCounter(warm=False)
        self.n = len(c)
        self.Gb = np.vstack([np.eye(self.n), -np.eye(self.n)])     # the box, |t| <= 1
        self.hb = np.ones(2 * self.n)
        self.cheb = np.stack([(r.center - c) / s for r in regions])
        self.radius = np.array([r.radius for r in regions])
        self.G, self.h, corners = [], [], []
        for r in regions:
            G, h = to_scaled(r.E, r.e, c, s)
            self.G.append(G)
            self.h.append(h)
            corners.append(vertices(self.lp, np.vstack([G, self.Gb]), np.concatenate([h, self.hb]),
                                    (r.center - c) / s))
        self.rows, self.bounds = np.vstack(self.G), np.concatenate(self.h)    # all regions' rows, r's at span[r]
        self.span = _spans([len(h) for h in self.h])
        self.A, self.b, row_plane = _merge_hyperplanes(self.rows, self.bounds)
        row_sign = np.sign(np.einsum("ij,ij->i", self.rows, self.A[row_plane]))     # +1: region on the left
        ends = self.span[:, 1]
        self.facets = list(zip(np.split(row_plane, ends[:-1]), np.split(row_sign, ends[:-1])))
        self.vertices = corners
        samples = 0 if large else _SAMPLES
        self.points = rng.uniform(-1.0, 1.0, (samples, self.n))
        self.point_law = self._point_laws() if samples else np.zeros(0, dtype=np.int64)

    def _point_laws(self):
        """The law at each sample point: of the region among its _NEAREST nearest Chebyshev centres it
        lies deepest in, -1 outside them all (outside Theta_f, or a rare miss near a boundary)."""
        k = min(_NEAREST, len(self.G))
        near = cKDTree(self.cheb).query(self.points, k=k)[1].reshape(len(self.points), k)
        depth = np.full(near.shape, np.inf)
        for r in np.unique(near):
            at = near == r
            rows = np.flatnonzero(at.any(axis=1))
            depth[at] = np.max(self.G[r] @ self.points[rows].T - self.h[r][:, None], axis=0)
        best = np.argmin(depth, axis=1)
        inside = depth[np.arange(len(near)), best] <= tol.LOCATE
        return np.where(inside, self.labels[near[np.arange(len(near)), best]], -1)

    # -- the tree ----------------------------------------------------------------------------------

    def __getstate__(self):
        """What a worker process needs: no progress reports, no HiGHS instance (it makes its own)."""
        return dict(self.__dict__, budget=self.check, lp=None)

    def __setstate__(self, state):
        self.__dict__.update(state, lp=LPCounter(warm=False))

    def build(self, nodes, jobs=1) -> int:
        """Fills ``nodes``; returns the root (child encoding).

        With ``jobs`` > 1 (partitions above ``_EXACT_PARTITION`` regions) that many worker processes
        grow the tree: each takes a cell, builds its subtree and hands back the cells of more than
        1 / (``_TASKS_PER_JOB`` jobs) of the regions below it, which go to the next free worker; the
        subtrees are grafted here and renumbered in pre-order. The tree is the same as built in one
        process: what a node does depends only on its cell (its own sample of normals, no LP warm
        starts, each part's looseness carried with it), and one process numbers in pre-order."""
        root = [0]
        depth = np.min(self.hb[:, None] - self.Gb @ self.cheb.T, axis=0)
        everything = np.arange(len(self.labels))
        # a cell: the parent's child slot as list and index, regions, a ball (centre, radius) in each
        # region's part of the cell, their vertex sets, whether each is loose (a superset, Qhull failed),
        # the sample points in the cell, path of (normal, offset, side, facet hyperplane or -1), how many
        # of the last hyperplanes of the path the vertex sets do not account for yet (coarse splits leave
        # the clipping to the first exact node)
        cell = (root, 0, everything, self.cheb, np.minimum(self.radius, depth), list(self.vertices),
                np.zeros(len(everything), dtype=bool), np.flatnonzero(self.point_law >= 0), (), 0)
        if jobs <= 1 or self.exact_regions == len(self.labels):
            self._grow(nodes, [cell])
            return root[0]
        cap = max(self.exact_regions, len(self.labels) // (_TASKS_PER_JOB * jobs))
        with _pool(jobs, self) as pool:
            running = [(root, 0, pool.apply_async(_subtree, (cell[2:], cap)))]
            while running:
                done = [task for task in running if task[2].ready()]
                if not done:
                    running[0][2].wait(0.01)
                    self.budget(*nodes.sizes())
                    continue
                for task in done:
                    running.remove(task)
                    slot, index, result = task
                    code, subtree, larger = result.get()
                    offset = len(nodes)
                    slot[index] = nodes.graft(subtree, code)
                    for side, node, child in larger:
                        running.append(((nodes.left, nodes.right)[side], node + offset,
                                        pool.apply_async(_subtree, (child, cap))))
                self.budget(*nodes.sizes())
        return nodes.renumber(root[0])

    def _grow(self, nodes, stack, cap=None, defer=None):
        """Builds the subtrees of the cells on ``stack`` into ``nodes``, in pre-order; a child cell of more
        than ``cap`` regions goes to ``defer`` instead, if given."""
        while stack:
            slot, index, S, W, rho, V, loose, X, path, fresh = stack.pop()
            if path:
                S, W, rho, V, loose = self._meeting_cell(S, W, rho, V, loose, path)
            laws = np.unique(self.labels[S])
            if len(laws) < 2:             # one law; or none, a cell that meets no region: keep the default
                if len(laws):
                    slot[index] = -(int(laws[0]) + 1)
                continue
            if len(laws) <= self.lattice_laws:
                if fresh:
                    W, rho, V, loose = self._clip(S, W, rho, V, loose, path, fresh)
                    fresh = 0
                terms = None if loose.any() else self._lattice(S, V, laws)
                if terms is not None:
                    slot[index] = nodes.add_lattice(laws.tolist(), terms)
                    self.budget(*nodes.sizes())
                    continue
            split = self._best(S, V, X, _COARSE_DIRECTIONS) if len(S) > self.exact_regions else None
            if split is not None and max(split[3].sum(), split[4].sum()) > _COARSE_PROGRESS * len(S):
                split = None                  # the unclipped sets no longer tell the regions apart
            if split is None:
                if fresh:
                    W, rho, V, loose = self._clip(S, W, rho, V, loose, path, fresh)
                    fresh = 0
                split = self._best(S, V, X)
                if split is None:
                    split = self._facet_split(S, V, path)
                    if isinstance(split, int):
                        slot[index] = split
                        continue
            a, b, j, inL, inR = split
            node = nodes.add(a, b)
            self.budget(*nodes.sizes())
            slot[index] = node
            children = []
            left = self.points[X] @ a <= b
            for side, inside in ((0, inL), (1, inR)):
                child_slot = nodes.left if side == 0 else nodes.right
                laws = np.unique(self.labels[S[inside]])
                child_slot[node] = -(int(laws[0]) + 1)       # final unless the child is split further
                if len(laws) > 1:
                    child = (child_slot, node, S[inside], W[inside], rho[inside],
                             [V[k] for k in np.flatnonzero(inside)], loose[inside], X[left != side],
                             path + ((a, b, side, j),), fresh + 1)
                    if defer is not None and np.count_nonzero(inside) > cap:
                        defer(side, child)
                    else:
                        children.append(child)
            stack.extend(reversed(children))                  # left subtree first: pre-order

    def _lattice(self, S, V, laws):
        """Per input, the terms (bit masks over ``laws``) of the lattice form of the law on a cell where
        the regions S have the exact vertex sets V of their parts, or None where that form is not the
        law on every part (a part Qhull failed to clip, a discontinuous law, or regions too coarse).

        The form is max over regions i of min over S_i, the laws j >= law i on part i (Tarela and
        Martinez 1999, "Region configurations for realizability of lattice piecewise-linear models",
        Math. Comput. Modelling 30). On part k it is at least law k (the term of k), and at most law k
        where every term i has a law below law k at each point of the part: the value of the matrix
        game max over x in part k of min over j in S_i of (l_j - l_k)(x), x a convex combination of
        the part's vertices, is at most 0. That holds for a continuous law on regions where the laws'
        order is fixed (Xu, van den Boom, De Schutter and Wang 2016, "Irredundant lattice
        representations of continuous piecewise affine functions", Automatica 70), not on every
        partition's regions, nor does it follow from the form at the vertices (a min of affine laws is
        concave): one law of S_i below law k at all of part k's vertices decides it, an LP the rest.
        A term whose set holds another's is never the larger one and is dropped."""
        coeffs = self.laws_t[laws]                                   # (pieces, nu, n + 1)
        slack = _LATTICE_SLACK * max(1.0, float(np.max(np.abs(coeffs))))
        bits = 1 << np.arange(len(laws))
        counts = [len(v) for v in V]                                 # all parts' vertices at once
        first = _spans(counts)[:, 0]
        points = np.vstack(V)
        values = np.einsum("vi,jki->vkj", np.hstack([points, np.ones((len(points), 1))]), coeffs)
        own = np.repeat(np.searchsorted(laws, self.labels[S]), counts)    # each vertex's region's law
        terms = []
        for k in range(coeffs.shape[1]):
            y = values[:, k]                                         # (vertices, pieces)
            d = y - y[np.arange(len(y)), own][:, None]               # l_j - l_k at part k's vertices
            above = np.minimum.reduceat(d, first, axis=0) >= -slack  # (parts, pieces)
            below = np.maximum.reduceat(d, first, axis=0) <= slack
            masks = {int(m) for m in above @ bits}
            masks = sorted(m for m in masks if not any(o != m and o & m == o for o in masks))
            member = (np.array(masks)[:, None] & bits) != 0          # (terms, pieces)
            for i, q in np.argwhere(member.astype(int) @ below.T == 0):
                if self._game_value(d[first[q]:first[q] + counts[q], member[i]]) > 2 * slack:
                    return None
            terms.append(masks)
        return terms

    def _game_value(self, d):
        """max over lambda in the simplex of min_j (lambda' d)_j (the largest of min_j l_j - l_k over a
        part, d their values at its vertices), by HiGHS: minimise -s, s <= lambda' d_j, lambda >= 0."""
        v, m = d.shape
        c = np.zeros(v + 1)
        c[-1] = -1.0
        A = np.block([[-d.T, np.ones((m, 1))], [-np.eye(v), np.zeros((v, 1))]])
        x = self.lp.solve(c, A, np.zeros(m + v), np.append(np.ones(v), 0.0)[None], [1.0], exact=True)
        return np.inf if x is None else x[-1]

    def _meeting_cell(self, S, W, rho, V, loose, path):
        """The regions of S whose part in the node's cell (the box and the half-spaces on its path)
        holds a ball of radius > tol.REDUNDANCY, with such balls (W, rho) and their parent's vertex
        sets (V, loose). The parent's ball of a region still serves if it reaches far enough into the side of
        the last hyperplane; otherwise an LP decides."""
        a, b, side, _ = path[-1]
        sign = 1 - 2 * side                                   # the side is sign * (a't - b) <= 0
        rho = np.minimum(rho, sign * (b - W @ a))
        doubtful = np.flatnonzero(rho <= tol.REDUNDANCY)
        if len(doubtful):
            W = W.copy()
            G, h = _cell(self.Gb, self.hb, path)
            W[doubtful], rho[doubtful] = self._balls(self.rows, self.bounds, self.span[S[doubtful]], G, h, W[doubtful])
        keep = np.flatnonzero(rho > tol.REDUNDANCY)
        return S[keep], W[keep], rho[keep], [V[k] for k in keep], loose[keep]

    def _clip(self, S, W, rho, V, loose, path, fresh):
        """(W, rho, V, loose) with V the vertex sets of the regions' parts in the cell, from those before
        the last ``fresh`` hyperplanes of the path: a part they cut is recomputed from its facets and
        the cutting hyperplanes, about its Chebyshev centre (which gives a new ball W, rho). Should Qhull
        fail, the old vertices stay: a superset, so the sides stay conservative, and the part is loose
        from there on (no lattice leaf holds it, whose form needs the exact part)."""
        Gc, hc = _cell(self.Gb, self.hb, path)
        W, rho, V, loose = W.copy(), rho.copy(), list(V), loose.copy()
        new = slice(len(hc) - fresh, None)                   # the rows of those hyperplanes
        counts = [len(v) for v in V]                         # each part's vertices beyond each new row
        beyond = np.maximum.reduceat(np.vstack(V) @ Gc[new].T - hc[new], _spans(counts)[:, 0], axis=0) > tol.REDUNDANCY
        cut = np.flatnonzero(beyond.any(axis=1))
        if not len(cut):
            return W, rho, V, loose
        parts = []                                           # (k, the rows of a cut part's facets)
        for k in cut:
            G, h = np.vstack([self.G[S[k]], Gc]), np.concatenate([self.h[S[k]], hc])
            facet = np.min(h[:, None] - G @ V[k].T, axis=1) <= _TIGHT
            facet[len(h) - fresh:] |= beyond[k]
            parts.append((k, G[facet], h[facet]))
        centres, radii = self._balls(np.vstack([G for _, G, _ in parts]), np.concatenate([h for _, _, h in parts]),
                                     _spans([len(h) for _, _, h in parts]), self.Gb[:0], self.hb[:0], W[cut])
        larger = radii > rho[cut]
        W[cut[larger]], rho[cut[larger]] = centres[larger], radii[larger]
        for k, G, h in parts:
            try:
                V[k] = vertices(self.lp, G, h, W[k])
            except QhullError:
                loose[k] = True
        return W, rho, V, loose

    def _balls(self, G, h, span, Gc, hc, T0):
        """_ball of each polytope {G[a:b] t <= h[a:b], Gc t <= hc}, (a, b) the rows of ``span``, from its
        row of T0: (centres, radii). The compiled kernel solves them in one call where built (the same LP
        from the same start), and decides without HiGHS the radii near 0 its multipliers prove at most
        tol.REDUNDANCY / 2 (a part too thin to keep); _ball the ones it leaves undecided."""
        centres, radii, decided = self.lp.balls(G, h, span, Gc, hc, T0, _LP_DOUBT, 0.5 * tol.REDUNDANCY)
        for k in np.flatnonzero(~decided):
            a, b = span[k]
            centres[k], radii[k] = self._ball(np.vstack([G[a:b], Gc]), np.concatenate([h[a:b], hc]), T0[k])
        return centres, radii

    def _ball(self, G, h, t0):
        """The largest ball in {G t <= h} (unit-norm rows): centre and radius, capped at 1, negative by
        how much the set is empty. The LP starts from t0 (with the radius its least slack, a feasible
        point): the compiled kernel solves it there when built (an exact vertex), else DAQP; HiGHS
        decides radii within _LP_DOUBT of 0."""
        n = G.shape[1]
        A = np.zeros((len(G) + 1, n + 1))        # rows G t + r <= h, and r <= 1
        A[:-1, :n], A[:-1, n], A[-1, n] = G, 1.0, 1.0
        b = np.append(h, 1.0)
        c = -A[-1]
        x = self.lp.solve(c, A, b, start=np.append(t0, min(1.0, np.min(h - G @ t0))))
        if x is None or abs(x[n]) < _LP_DOUBT:
            x = self.lp.solve(c, A, b, exact=True)
        return (np.zeros(n), -np.inf) if x is None else (x[:n], float(x[n]))

    # -- splits ------------------------------------------------------------------------------------

    def _extents(self, D, V):
        """(lo, hi), each (len(D), len(V)): the smallest and largest D[i]'v over the vertices v in V[k]."""
        first = np.zeros(len(V) + 1, dtype=np.intc)
        np.cumsum([len(v) for v in V], out=first[1:])
        V = np.vstack(V)
        lo, hi = np.empty((len(D), len(first) - 1)), np.empty((len(D), len(first) - 1))
        step = max(1, _BLOCK // len(V))
        for i in range(0, len(D), step):
            P = V @ D[i:i + step].T
            if KERNEL is not None:
                KERNEL.extents(P, first, lo[i:i + step], hi[i:i + step])
            else:
                lo[i:i + step] = np.minimum.reduceat(P, first[:-1], axis=0).T
                hi[i:i + step] = np.maximum.reduceat(P, first[:-1], axis=0).T
        return lo, hi

    def _directions(self, S, count=_MAX_DIRECTIONS):
        """Normals to sweep at a node of regions S: the facet normals of S (a deterministic sample of
        ``count`` beyond that), the axes and the principal axes of the regions' centres."""
        planes = np.unique(np.concatenate([self.facets[r][0] for r in S]))
        if len(planes) > count:                # drawn by the cell's regions: the same in any process
            rng = np.random.default_rng(zlib.crc32(S.astype(np.int64).tobytes()))
            planes = np.sort(rng.choice(planes, count, replace=False))
        centres = self.cheb[S] - self.cheb[S].mean(axis=0)
        principal = np.linalg.svd(centres, full_matrices=False)[2]
        principal *= np.where(principal[np.arange(len(principal)), np.argmax(np.abs(principal), axis=1)] < 0,
                              -1.0, 1.0)[:, None]
        return np.vstack([self.A[planes], np.eye(self.n), principal])

    def _best(self, S, V, X, directions=_MAX_DIRECTIONS):
        """The admissible hyperplane a't = b that best splits the regions S, with sample points X in
        the cell (module docstring): (a, b, -1, inL, inR), or None."""
        laws, law = np.unique(self.labels[S], return_inverse=True)
        n_laws = len(laws)
        X = X[np.isin(self.point_law[X], laws)]               # points of the cell's laws
        point_law = np.searchsorted(laws, self.point_law[X])
        D = self._directions(S, directions)
        best_key, best = None, None
        step = max(1, _BLOCK // (2 * (len(S) + n_laws) + len(X)))
        for i in range(0, len(D), step):
            lo, hi = self._extents(D[i:i + step], V)
            found = _sweep(lo, hi, law, n_laws, D[i:i + step] @ self.points[X].T, point_law)
            if found is not None and (best_key is None or found[0] < best_key):
                best_key, best = found[0], (D[i + found[1]], found[2])
        if best is None:
            return None
        a, b = best
        lo, hi = self._extents(a[None], V)
        inL, inR = _sides(lo[0], hi[0], b)
        if inL.all() or inR.all():          # rounding in the sweep; not seen
            return None
        return a, b, -1, inL, inR

    # -- fallback ----------------------------------------------------------------------------------

    def _facet_split(self, S, V, path):
        """When no hyperplane leaves both children fewer regions (regions that overlap, which a partition
        should not have, or that no hyperplane separates): split along a facet of the smallest region r
        of S with some region beyond it. Each such node adds one of r's facets to the path, so after at
        most all of them the cell lies in r and becomes r's leaf (r wins any overlap)."""
        r = S[np.argmin(self.radius[S])]
        on_path = {j for _, _, _, j in path}
        planes, signs = self.facets[r]
        for j, sign in zip(planes, signs):
            if j in on_path:
                continue
            lo, hi = self._extents(self.A[j][None], V)
            inL, inR = _sides(lo[0], hi[0], self.b[j])
            if np.any(inR if sign > 0 else inL):              # some other region lies beyond
                return self.A[j], self.b[j], j, inL, inR
        return -(int(self.labels[r]) + 1)


#: The builder a worker process grows subtrees with (``_start_worker``).
_WORKER = None


@contextlib.contextmanager
def _pool(jobs, builder):
    """The worker processes (spawned), started with a Ctrl-C deferred until they run: one that came while
    the builder was being written to a starting worker left it a truncated pickle, and its traceback
    followed the CLI's "empc: interrupted". The pool's exit ends the workers."""
    caught, handler = [], signal.getsignal(signal.SIGINT)
    defer = threading.current_thread() is threading.main_thread() and handler is not None
    if defer:
        signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        pool = multiprocessing.get_context("spawn").Pool(jobs, _start_worker, (builder,))
    finally:
        if defer:
            signal.signal(signal.SIGINT, handler)
    with pool:
        if caught:
            signal.raise_signal(signal.SIGINT)      # to the handler restored: KeyboardInterrupt by default
        yield pool


def _start_worker(builder):
    global _WORKER
    _WORKER = builder


def _subtree(cell, cap):
    """A cell's subtree, built in a worker process but for its child cells of more than ``cap`` regions:
    (its root's code, its own _Nodes, those cells as (side, parent node, cell without the slot))."""
    nodes, root, larger = _Nodes(_WORKER.n, *_WORKER.laws_t.shape[:2]), [0], []

    def defer(side, child):
        larger.append((side, child[1], child[2:]))

    with one_blas_thread():
        _WORKER._grow(nodes, [(root, 0) + cell], cap, defer)
    return root[0], nodes, larger


def _cell(Gb, hb, path):
    """The half-spaces G t <= h of a cell: the box Gb t <= hb and the sides on its path."""
    return (np.vstack([Gb] + [(1 - 2 * s) * a[None] for a, _, s, _ in path]),
            np.concatenate([hb] + [[(1 - 2 * s) * b] for _, b, s, _ in path]))


def _spans(counts):
    """(start, stop) of consecutive blocks of ``counts`` rows, one row each."""
    ends = np.cumsum(counts)
    return np.stack([ends - counts, ends], axis=1)


def _sides(lo, hi, b):
    """(inL, inR): a region with vertex extents [lo, hi] along a hyperplane's normal has a part more
    than tol.REDUNDANCY left / right of a't = b (one thinner than that counts as left)."""
    inR = hi - tol.REDUNDANCY > b
    return (lo + tol.REDUNDANCY < b) | ~inR, inR


def _sweep(lo, hi, law, n_laws, x, x_law):
    """The best offset along each of m normals for k regions with vertex extents lo, hi (m, k) and
    law labels ``law`` (k,), and sample points with projections x (m, p) and law labels x_law (p,):
    (key, row, b) of the best, or None when no offset is admissible.

    A region is on the left of a't = b for b > lo + tol.REDUNDANCY, on the right for b < hi -
    tol.REDUNDANCY, a law where one of its regions is. Candidates b are the midpoints between
    consecutive thresholds and points; admissible are those with fewer than k regions on each side.
    Key: the cost sum over sides of N H + _LAW_WEIGHT L log2 L, N H the points' law entropy times
    their number and L the side's number of laws (the expected depth of the subtrees, for points
    drawn uniformly and for laws without points); then the larger and the summed number of laws, the
    larger and the summed number of regions and the widest gap. Without points the compiled
    :data:`KERNEL` does it where built (the same result; about 5x faster on pop_mpqp1_012's sweeps)."""
    m, k = lo.shape
    p = x.shape[1]
    if p == 0 and KERNEL is not None:
        return KERNEL.sweep(lo, hi, law, n_laws)
    enter, leave = lo + tol.REDUNDANCY, hi - tol.REDUNDANCY
    by_law = np.argsort(law, kind="stable")
    starts = np.flatnonzero(np.diff(law[by_law], prepend=-1))
    # entropy increments f(c + 1) - f(c), f(c) = c log2 c, of each point's law count on the left
    # (c its rank among its law's points along the normal) and on the right
    order = np.argsort(x, axis=1, kind="stable")
    x_sorted = np.take_along_axis(x, order, axis=1)
    count = np.bincount(x_law, minlength=n_laws)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    grouped = np.argsort(x_law[order] * p + np.arange(p), axis=1)     # by law, then along the normal
    rank = np.empty((m, p), dtype=np.int64)
    np.put_along_axis(rank, grouped, np.arange(p) - np.repeat(first, count), axis=1)
    c_left = count[x_law[order]]
    gain_left = _xlog2x(rank + 1) - _xlog2x(rank)
    gain_right = _xlog2x(c_left - rank) - _xlog2x(c_left - rank - 1)
    points = np.hstack([enter, leave, np.minimum.reduceat(enter[:, by_law], starts, axis=1),
                        np.maximum.reduceat(leave[:, by_law], starts, axis=1), x_sorted])
    kind = np.repeat(np.arange(5), [k, k, n_laws, n_laws, p])
    weight_left = np.hstack([np.zeros((m, 2 * k + 2 * n_laws)), gain_left])
    weight_right = np.hstack([np.zeros((m, 2 * k + 2 * n_laws)), gain_right])
    order = np.argsort(points, axis=1, kind="stable")
    points = np.take_along_axis(points, order, axis=1)
    count = [np.cumsum(kind[order] == t, axis=1)[:, :-1] for t in range(5)]
    nL, nR, lawsL, lawsR, pL = count[0], k - count[1], count[2], n_laws - count[3], count[4]
    fL = np.cumsum(np.take_along_axis(weight_left, order, axis=1), axis=1)[:, :-1]
    fR = weight_right.sum(axis=1, keepdims=True) - np.cumsum(np.take_along_axis(weight_right, order, axis=1),
                                                             axis=1)[:, :-1]
    cost = (_xlog2x(pL) - fL + _xlog2x(p - pL) - fR
            + _LAW_WEIGHT * (_xlog2x(lawsL) + _xlog2x(lawsR)))
    most = np.maximum(lawsL, lawsR)
    gap = np.diff(points, axis=1)
    ok = (gap > 0) & (nL < k) & (nR < k)
    if not np.any(ok):
        return None
    rows, cols = np.nonzero(ok)
    keys = [np.round(cost[ok], 9) if p >= _MIN_POINTS else np.zeros(ok.sum()), most[ok], (lawsL + lawsR)[ok],
            np.maximum(nL, nR)[ok], (nL + nR)[ok], -gap[ok]]
    i = np.lexsort(keys[::-1])[0]
    key = tuple(float(v[i]) for v in keys)
    r, c = rows[i], cols[i]
    return key, r, 0.5 * (points[r, c] + points[r, c + 1])


def _xlog2x(c):
    """c log2 c, 0 at 0."""
    c = np.asarray(c, float)
    return c * np.log2(np.maximum(c, 1.0))
