"""Point location for large partitions: a binary search tree over the regions' facets, built without
clipping polytopes (ParametricDAQP's ``build_tree``, Arnström and Axehill 2024).

The pipeline, one module each:

- :mod:`.hyperplanes`: the regions' rows in the scaled box t = (theta - c) / s, merged into distinct
  hyperplanes by hashing, each row a (hyperplane, side) of its region;
- :mod:`.split`: a node's candidate hyperplanes and their order, scored from the regions' points;
- :mod:`.build`: the node cells, the regions placed on each side by a point and one LP, the tree grown
  in pre-order;
- :mod:`.lp` and ``native/locate.c``: a node's LPs in one compiled call;
- :mod:`.parallel`: subtrees grown in worker processes, the same tree for any number of them.

:func:`build_locator` returns an :class:`empc.tree.Tree` (no lattice leaves), so the code generator,
its templates and the verification take it as they take today's tree.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from empc.errors import BudgetError
from empc.locate.build import Nodes, grow, root_cell
from empc.locate.hyperplanes import scaled_facets
from empc.locate.parallel import grow_parallel
from empc.tree import Tree
from empc.tree.laws import merge_laws as _merge_laws

__all__ = ["build_locator"]

#: Partitions of at most this many regions are built in this process whatever ``jobs`` says (starting
#: the spawned workers costs about 3 s, more than such a build).
_PARALLEL_REGIONS = 2000

#: Bytes of one child index in the C tables (int32, or int_least32_t in large trees).
_INDEX_BYTES = 4


def _print_progress(info):
    print(f"  locate: {info['nodes']} nodes, {info['elapsed']:.1f} s", file=sys.stderr, flush=True)


def table_bytes(n_nodes, n_laws, nu, n_theta, n_bounds, n_facets, real_size) -> int:
    """Bytes of a tree's C tables without lattice leaves (as :meth:`empc.tree.Tree.table_bytes`)."""
    reals = (n_nodes + n_facets) * (n_theta + 1) + n_laws * nu * (n_theta + 1) + 2 * n_bounds + 2 * nu
    return real_size * reals + _INDEX_BYTES * (2 * n_nodes + n_bounds)


def build_locator(partition, u0_from_z, u0_from_theta, u_min, u_max, *, max_table_bytes=None, real_size=8,
                  progress=None, jobs=1, max_seconds=None) -> Tree:
    """The point-location tree of a partition's first-input law, for partitions of thousands to millions
    of regions (module docstring).

    Parameters
    ----------
    partition : Partition
        The explicit solution (``empc.solve_mpqp``), with at least one region.
    u0_from_z, u0_from_theta : (nu, n_z), (nu, n_theta)
        The first input u0 = U_z z + U_theta theta.
    u_min, u_max : (nu,)
        Input bounds (-inf / inf allowed) the evaluation clips to.
    max_table_bytes : int, optional
        Raise :class:`~empc.errors.BudgetError` when the tables would exceed this many bytes: checked
        before building (the fewest nodes, n_laws - 1) and as nodes are added.
    real_size : int
        Bytes of one real in the C tables (8 double, 4 float), for the budget.
    progress : callable or True, optional
        Called about once a second with a dict (nodes, elapsed); True prints a line to stderr.
    jobs : int
        Processes that grow the tree (subtrees in spawned worker processes, so a script calling this with
        jobs > 1 needs the ``if __name__ == "__main__":`` guard); the same tree for any number.
    max_seconds : float, optional
        Raise :class:`~empc.errors.BudgetError` once the build has run this long.

    Returns
    -------
    Tree
    """
    regions = partition.regions
    if not len(regions):
        raise ValueError("build_locator: the partition has no regions")
    problem = partition.problem
    lb, ub = np.asarray(problem.lb, float), np.asarray(problem.ub, float)
    n = lb.size
    Uz = np.atleast_2d(np.asarray(u0_from_z, float))
    Ut = np.atleast_2d(np.asarray(u0_from_theta, float))
    K = np.asarray(regions.K, float)
    nu, n_z = Uz.shape
    if Ut.shape != (nu, n) or K.shape[1:] != (n_z, n):
        raise ValueError(f"build_locator: u0_from_z must be (nu, n_z = {K.shape[1]}) and u0_from_theta "
                         f"(nu, n_theta = {n}); got {Uz.shape} and {Ut.shape}")
    u_min = np.broadcast_to(np.asarray(u_min, float).reshape(-1), (nu,)).copy()
    u_max = np.broadcast_to(np.asarray(u_max, float).reshape(-1), (nu,)).copy()
    if np.any(np.isnan(u_min)) or np.any(np.isnan(u_max)) or np.any(u_min > u_max):
        raise ValueError(f"build_locator: need u_min <= u_max, got {u_min} and {u_max}")
    if int(jobs) != jobs or jobs < 1:
        raise ValueError(f"build_locator: jobs must be a positive integer, got {jobs}")
    Ef, ef = (np.asarray(v, float) for v in partition.feasible_set)
    n_bounds = int(np.sum(np.count_nonzero(Ef, axis=1) == 1))

    c, s = 0.5 * (ub + lb), 0.5 * (ub - lb)
    F = np.einsum("ij,rjk->rik", Uz, K) + Ut
    g = np.asarray(regions.k, float) @ Uz.T
    law, first = _merge_laws(F, g, c, s)
    n_laws = len(first)

    if progress is True:
        progress = _print_progress
    started = last = time.perf_counter()

    def check(n_nodes):
        size = table_bytes(n_nodes, n_laws, nu, n, n_bounds, len(ef) - n_bounds, real_size)
        if max_table_bytes is not None and size > max_table_bytes:
            raise BudgetError(f"tree would need {size} bytes > max_table_bytes = {max_table_bytes}; "
                              f"shrink the parameter box or raise codegen.max_table_bytes")

    def tick(n_nodes):
        nonlocal last
        now = time.perf_counter()
        if max_seconds is not None and now - started > max_seconds:
            raise BudgetError(f"point location not finished within max_seconds = {max_seconds:g} "
                              f"({n_nodes} nodes so far); raise it or shrink the parameter box")
        if progress is not None and now - last > 1.0:
            last = now
            progress({"nodes": n_nodes, "elapsed": now - started})
        check(n_nodes)

    check(n_laws - 1)
    nodes = Nodes()
    if n_laws == 1:
        root = -1
    else:
        facets = scaled_facets(regions, c, s)
        if jobs == 1 or len(regions) <= _PARALLEL_REGIONS:
            root = grow(facets, law, n_laws, nodes, [(root_cell(facets), None)], tick)
        else:
            root = grow_parallel(facets, law, n_laws, nodes, int(jobs), tick)
    plane, left, right, root = nodes.preorder(root)
    if len(plane):
        At = facets.A[plane] / s
        norms = np.linalg.norm(At, axis=1)
        node_a, node_b = At / norms[:, None], (facets.b[plane] + At @ c) / norms
    else:
        node_a, node_b = np.zeros((0, n)), np.zeros(0)
    return Tree(node_a=node_a, node_b=node_b, node_left=left, node_right=right, law_F=F[first], law_g=g[first],
                feasible_E=Ef, feasible_e=ef, u_min=u_min, u_max=u_max, region_law=law, root=root)
