"""The point-location tree of an explicit law (Tøndel, Johansen and Bemporad 2003, "Evaluation of
piecewise affine control via binary search tree", Automatica 39): its arrays, their checks, its
evaluation, and the sizes and bytes of the C tables it becomes (which the build's budget checks)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from empc import tolerances as tol
from empc.errors import BudgetError
from empc.spec import LATTICE_BITS

#: Bytes of one child index in the C tables (int32).
_INDEX_BYTES = 4

_FLOAT_FIELDS = ("node_a", "node_b", "law_F", "law_g", "feasible_E", "feasible_e", "u_min", "u_max")


def freeze_arrays(obj, float_fields, scalars=()) -> None:
    """Each field of the frozen dataclass ``obj`` as a read-only array, float for ``float_fields`` and int64
    otherwise; the ``scalars`` as ints."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        if f.name in scalars:
            object.__setattr__(obj, f.name, int(value))
            continue
        value = np.array(value, dtype=float if f.name in float_fields else np.int64)
        value.setflags(write=False)
        object.__setattr__(obj, f.name, value)


class LawSizes:
    """The sizes of the law tables ``law_F`` (n_laws, nu, n_theta) and ``law_g`` of a point-location
    structure."""

    @property
    def n_laws(self) -> int:
        return len(self.law_g)

    @property
    def n_theta(self) -> int:
        return self.law_F.shape[2]

    @property
    def nu(self) -> int:
        return self.law_F.shape[1]


@dataclass(frozen=True, eq=False)
class Tree(LawSizes):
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
    the leaf's laws (bit i: its i-th law). By default only large partitions' trees have them
    (:func:`empc.tree.build_tree`).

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
        freeze_arrays(self, _FLOAT_FIELDS, ("root",))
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

    #: What the code generator emits for it (empc.locate.Locator's is "walk").
    kind = "tree"

    # -- sizes -------------------------------------------------------------------------------------

    @property
    def n_nodes(self) -> int:
        return len(self.node_b)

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
        """(u, status) as in docs/design.md: status 2 with u = clip(0, u_min, u_max) for a non-finite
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


def check_budget(max_table_bytes, shape, n_nodes, lattices=(0, 0, 0, 0)):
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
