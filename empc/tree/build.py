"""The construction of the tree (:func:`build_tree`), which ties the split search, the clipped parts,
the lattice leaves and the worker processes together.

Everything is decided in the parameter space scaled to the box, t = (theta - c) / s in [-1, 1]^n, where
the absolute tolerances of :mod:`empc.tolerances` apply. The regions' first-input laws are merged
(:mod:`empc.tree.laws`); the leaves are the distinct laws, and the tree is exact as long as every
leaf's cell meets the regions of one law only. From the root, each node's :class:`Cell` holds the
regions that meet it and their parts in it (:mod:`empc.tree.clip`); a cell of one law is a leaf, a cell
of few laws in a large partition may be a lattice leaf (:mod:`empc.tree.lattice`), and any other is
split by the best hyperplane (:mod:`empc.tree.split`) into two child cells.

Small partitions (at most ``_EXACT_PARTITION`` regions, the usual controllers) are built exactly
throughout, with the split cost weighted by volume: the smallest expected depth, in seconds. Larger
ones would need a Qhull call for every part each node's hyperplane cuts, and most nodes cut many; and
the volume weights there buy a smaller expected depth with a worst case that grows without bound,
while the worst case bounds a controller's time. So in a large partition:

- a node of more than ``_EXACT_REGIONS`` regions is split coarsely: the sweep over a deterministic
  sample of ``_COARSE_DIRECTIONS`` facet normals (plus the axes and principal axes), on the vertex
  sets the regions had when an ancestor last clipped them (a superset of each part, so the sides stay
  conservative and each child still gets fewer regions than the node), without recomputing vertices.
  The balls and LPs still drop the regions that miss the cell. The first node at or below
  ``_EXACT_REGIONS`` regions clips its parts by all the hyperplanes since, and the construction goes
  on exactly below it; so does a node whose best coarse split leaves a child more than
  ``_COARSE_PROGRESS`` of its regions (regions meeting along one face, which unclipped sets cannot
  tell apart);
- no sample points are drawn: splits follow Tøndel's worst-case criteria throughout;
- cells of at most ``_LATTICE_LAWS`` laws become lattice leaves;
- ``jobs`` worker processes can grow the subtrees (:mod:`empc.tree.workers`), with the same tree.

The table-size budget is checked before building (against the smallest tree possible: n_laws - 1
nodes, or n_laws / lattice_laws - 1 with lattice leaves) and at every node.
"""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import dataclass

import numpy as np

from empc.mpqp.polytope import LPCounter, to_scaled
from empc.spec import LATTICE_BITS
from empc.tree.clip import clip, meeting_cell, root_parts
from empc.tree.lattice import lattice_terms
from empc.tree.laws import first_input_laws, merge_hyperplanes
from empc.tree.model import Tree, check_budget
from empc.tree.nodes import Nodes
from empc.tree.split import best_split, facet_split, sample_points, spans
from empc.tree.workers import grow_in_workers

#: Partitions of at most this many regions are built exactly throughout, with volume weights.
_EXACT_PARTITION = 256

#: In a larger partition, a cell where the law takes at most this many pieces is a lattice leaf.
_LATTICE_LAWS = 8

#: In a larger partition, nodes of more regions than this are split coarsely.
_EXACT_REGIONS = 16

#: A coarse split that leaves a child more than this fraction of the node's regions is dropped for
#: an exact one.
_COARSE_PROGRESS = 0.9

#: Normals sampled among the facets of a coarsely split node (besides the axes and principal axes).
_COARSE_DIRECTIONS = 64


@dataclass(frozen=True, eq=False)
class Cell:
    """A node's cell under construction (the box and the half-spaces on its path): the regions that
    meet it and their parts in it. Pickled to the worker processes."""

    regions: np.ndarray     # indices of the regions that meet the cell
    centres: np.ndarray     # (regions, n) the centre of a ball in each region's part of the cell ...
    radii: np.ndarray       # ... and its radius
    parts: list             # vertex sets of the parts (supersets where loose or before clipping)
    loose: np.ndarray       # bool per region: its vertex set stays a superset (Qhull failed to clip it)
    points: np.ndarray      # indices of the sample points in the cell
    path: tuple             # (normal, offset, side, facet hyperplane or -1) of each node from the root
    unclipped: int          # the last hyperplanes of the path the vertex sets do not account for yet


def _print_progress(info):
    print(f"  tree: {info['nodes']} nodes, {info['elapsed']:.1f} s", file=sys.stderr, flush=True)


def build_tree(partition, u0_from_z, u0_from_theta, u_min, u_max, *, max_table_bytes=None,
               real_size: int = 8, progress=None, lattice_laws=None, jobs=1) -> Tree:
    """The binary search tree of a partition's first-input law (module docstring).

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
        (:mod:`empc.tree.lattice`); at most ``LATTICE_BITS``. Default: none in partitions of at most
        ``_EXACT_PARTITION`` regions (every leaf one law), ``_LATTICE_LAWS`` beyond.
    jobs : int
        Processes that build a partition of more than ``_EXACT_PARTITION`` regions (subtrees in worker
        processes started with ``spawn``, so a script calling this with jobs > 1 needs the
        ``if __name__ == "__main__":`` guard); the same tree for any number.

    Returns
    -------
    Tree
    """
    laws = first_input_laws(partition, u0_from_z, u0_from_theta, u_min, u_max, "build_tree")
    regions = list(partition.regions)
    problem = partition.problem
    lb, ub = np.asarray(problem.lb, float), np.asarray(problem.ub, float)
    n = lb.size
    nu, n_laws = laws.F.shape[1], len(laws.F)
    Ef, ef = (np.asarray(v, float) for v in partition.feasible_set)
    c, s = 0.5 * (ub + lb), 0.5 * (ub - lb)

    n_bounds = int(np.sum(np.count_nonzero(Ef, axis=1) == 1))

    if progress is True:
        progress = _print_progress
    started = last_report = time.perf_counter()

    shape = (n_laws, nu, n, n_bounds, len(ef) - n_bounds, real_size)
    check = functools.partial(check_budget, max_table_bytes, shape)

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
    nodes = Nodes(n, n_laws, nu)
    laws_t = np.concatenate([laws.F * s, (laws.F @ c + laws.g)[:, :, None]], axis=2)   # on [t, 1]
    if n_laws == 1:
        root = -1
    else:
        root = _Builder(regions, laws.label, budget, check, c, s, laws_t, lattice_laws).build(nodes, int(jobs))
    return Tree(**nodes.arrays(c, s), law_F=laws.F, law_g=laws.g, feasible_E=Ef, feasible_e=ef, u_min=laws.u_min,
                u_max=laws.u_max, region_law=laws.label, root=root)


class _Builder:
    """The construction over the regions' vertex sets: the regions' data in the scaled space, which the
    split search (:mod:`empc.tree.split`) and the clipping (:mod:`empc.tree.clip`) read, and the growth
    of the tree from cell to cell.

    Region r has the unit-norm rows ``G[r] t <= h[r]`` (also stacked in ``rows``, ``bounds``, r's at
    ``span[r]``), Chebyshev centre ``cheb[r]`` and radius ``radius[r]``, and its facets are the merged
    hyperplanes ``A[j] t = b[j]`` for j in ``facets[r][0]`` (``facets[r][1]``: +1 where r is on the
    left). ``Gb t <= hb`` is the box; ``points`` the sample points, of laws ``point_law``."""

    def __init__(self, regions, labels, budget, check, c, s, laws_t, lattice_laws):
        self.labels = labels
        self.budget = budget          # checks the table size (and reports progress) at each node
        self.check = check            # the same check without the reports (for the worker processes)
        self.laws_t = laws_t
        self.lattice_laws = lattice_laws
        large = len(regions) > _EXACT_PARTITION
        self.exact_regions = _EXACT_REGIONS if large else len(regions)
        self.lp = LPCounter(warm=False)
        self.n = len(c)
        self.Gb = np.vstack([np.eye(self.n), -np.eye(self.n)])     # the box, |t| <= 1
        self.hb = np.ones(2 * self.n)
        self.cheb = np.stack([(r.center - c) / s for r in regions])
        self.radius = np.array([r.radius for r in regions])
        scaled = [to_scaled(r.E, r.e, c, s) for r in regions]
        self.G, self.h = [G for G, _ in scaled], [h for _, h in scaled]
        self.root_parts = root_parts(self.lp, self.G, self.h, self.Gb, self.hb, [(r.center - c) / s for r in regions])
        self.rows, self.bounds = np.vstack(self.G), np.concatenate(self.h)
        self.span = spans([len(h) for h in self.h])
        self.A, self.b, row_plane = merge_hyperplanes(self.rows, self.bounds)
        row_sign = np.sign(np.einsum("ij,ij->i", self.rows, self.A[row_plane]))     # +1: region on the left
        ends = self.span[:, 1]
        self.facets = list(zip(np.split(row_plane, ends[:-1]), np.split(row_sign, ends[:-1])))
        self.points, self.point_law = sample_points(self.n, self.cheb, self.G, self.h, labels, weighted=not large)

    def __getstate__(self):
        """What a worker process needs: no progress reports, no HiGHS instance (it makes its own)."""
        return dict(self.__dict__, budget=self.check, lp=None)

    def __setstate__(self, state):
        self.__dict__.update(state, lp=LPCounter(warm=False))

    def build(self, nodes, jobs=1) -> int:
        """Fills ``nodes``; returns the root (child encoding). With ``jobs`` > 1, in a large partition,
        worker processes grow the subtrees (:func:`~empc.tree.workers.grow_in_workers`)."""
        depth = np.min(self.hb[:, None] - self.Gb @ self.cheb.T, axis=0)
        everything = np.arange(len(self.labels))
        cell = Cell(regions=everything, centres=self.cheb, radii=np.minimum(self.radius, depth),
                    parts=list(self.root_parts), loose=np.zeros(len(everything), dtype=bool),
                    points=np.flatnonzero(self.point_law >= 0), path=(), unclipped=0)
        if jobs <= 1 or self.exact_regions == len(self.labels):
            root = [0]
            self.grow(nodes, [(root, 0, cell)])
            return root[0]
        return grow_in_workers(self, nodes, cell, jobs)

    def grow(self, nodes, stack, cap=None, defer=None):
        """Builds the subtrees of the cells on ``stack`` into ``nodes``, in pre-order. An entry of the stack
        is (slot, index, cell): the subtree's root code goes to ``slot[index]`` (a parent's child list, or
        the root's). A child cell of more than ``cap`` regions goes to ``defer(side, parent node, cell)``
        instead, if given."""
        while stack:
            slot, index, cell = stack.pop()
            if cell.path:
                cell = meeting_cell(self, cell)
            S = cell.regions
            laws = np.unique(self.labels[S])
            if len(laws) < 2:             # one law; or none, a cell that meets no region: keep the default
                if len(laws):
                    slot[index] = -(int(laws[0]) + 1)
                continue
            if len(laws) <= self.lattice_laws:
                if cell.unclipped:
                    cell = clip(self, cell)
                terms = None if cell.loose.any() else lattice_terms(self.lp, self.laws_t, laws, self.labels[S],
                                                                    cell.parts)
                if terms is not None:
                    slot[index] = nodes.add_lattice(laws.tolist(), terms)
                    self.budget(*nodes.sizes())
                    continue
            split = best_split(self, S, cell.parts, cell.points, _COARSE_DIRECTIONS) if len(S) > self.exact_regions \
                else None
            if split is not None and max(split.left.sum(), split.right.sum()) > _COARSE_PROGRESS * len(S):
                split = None                  # the unclipped sets no longer tell the regions apart
            if split is None:
                if cell.unclipped:
                    cell = clip(self, cell)
                split = best_split(self, S, cell.parts, cell.points)
                if split is None:
                    split = facet_split(self, S, cell.parts, cell.path)
                    if isinstance(split, int):
                        slot[index] = split
                        continue
            a, b, j, inL, inR = split
            node = nodes.add(a, b)
            self.budget(*nodes.sizes())
            slot[index] = node
            children = []
            left = self.points[cell.points] @ a <= b
            for side, inside in ((0, inL), (1, inR)):
                child_slot = nodes.left if side == 0 else nodes.right
                laws = np.unique(self.labels[S[inside]])
                child_slot[node] = -(int(laws[0]) + 1)       # final unless the child is split further
                if len(laws) > 1:
                    child = Cell(regions=S[inside], centres=cell.centres[inside], radii=cell.radii[inside],
                                 parts=[cell.parts[k] for k in np.flatnonzero(inside)], loose=cell.loose[inside],
                                 points=cell.points[left != side], path=cell.path + ((a, b, side, j),),
                                 unclipped=cell.unclipped + 1)
                    if defer is not None and np.count_nonzero(inside) > cap:
                        defer(side, node, child)
                    else:
                        children.append((child_slot, node, child))
            stack.extend(reversed(children))                  # left subtree first: pre-order
