"""Subtrees in worker processes.

This process grows the tree from the root as :func:`.build.grow` does, but hands every cell of at most
``cap`` regions (1 / (``_TASKS_PER_JOB`` jobs) of the partition, at least ``_SMALLEST_TASK``) to a pool of
``jobs`` spawned workers, each of which grows that cell's whole subtree and sends its nodes back; they are
grafted where the cell hangs, and the tree is renumbered in pre-order at the end (``Nodes.preorder``).
A node's decision depends on its cell only, so the tree is the same bitwise for any number of jobs.

Workers ignore SIGINT: a Ctrl-C reaches this process, whose pool exit ends them, with no traceback of
theirs; a Ctrl-C that comes while the pool starts is deferred until the workers run (a worker being
sent its state then would be left a truncated pickle).
"""

from __future__ import annotations

from empc.blas import one_blas_thread
from empc.locate.build import Nodes, grow, root_cell
from empc.processes import spawn_pool

#: Cells of at most 1 / (this x jobs) of the regions go to the workers.
_TASKS_PER_JOB = 8

#: ... but never cells of fewer regions than this (their subtrees are cheaper than the round trip).
_SMALLEST_TASK = 64

#: Seconds between progress and budget checks while waiting for the workers.
_POLL = 0.05

_STATE = None


def _start_worker(facets, law, n_laws):
    global _STATE
    _STATE = (facets, law, n_laws)


def _subtree(cell):
    """The subtree of ``cell`` (a worker's task): its nodes (numbered from 0) and its root's code."""
    facets, law, n_laws = _STATE
    nodes = Nodes()
    with one_blas_thread():
        root = grow(facets, law, n_laws, nodes, [(cell, None)])
    return nodes, root


def _pool(jobs, initargs):
    """The spawned worker pool (:func:`empc.processes.spawn_pool`: the workers start with SIGINT ignored,
    a Ctrl-C while they start is deferred until they run); its exit ends the workers."""
    return spawn_pool(jobs, _start_worker, initargs)


def grow_parallel(facets, law, n_laws, nodes, jobs, tick):
    """The tree of all regions grown into ``nodes`` with ``jobs`` worker processes (module docstring);
    returns the root's code. ``tick(n_nodes)`` is called at each node here and while waiting."""
    cap = max(_SMALLEST_TASK, len(facets.radii) // (_TASKS_PER_JOB * jobs))
    with _pool(jobs, (facets, law, n_laws)) as pool:
        running = []

        def defer(cell, slot):
            if len(cell) > cap:
                return False
            running.append((slot, pool.apply_async(_subtree, (cell,))))
            return True

        root = grow(facets, law, n_laws, nodes, [(root_cell(facets), None)], tick, defer)
        while running:
            done = [task for task in running if task[1].ready()]
            if not done:
                running[0][1].wait(_POLL)
                tick(len(nodes))
                continue
            for task in done:
                running.remove(task)
                slot, result = task
                subtree, code = result.get()
                nodes.set(slot, nodes.graft(subtree, code))
            tick(len(nodes))
    return root
