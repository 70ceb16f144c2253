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

import contextlib
import multiprocessing
import signal
import threading

from ..blas import one_blas_thread
from .build import Nodes, grow, root_cell

#: Cells of at most 1 / (this x jobs) of the regions go to the workers.
_TASKS_PER_JOB = 8

#: ... but never cells of fewer regions than this (their subtrees are cheaper than the round trip).
_SMALLEST_TASK = 64

#: Seconds between progress and budget checks while waiting for the workers.
_POLL = 0.05

_STATE = None


def _start_worker(facets, law, n_laws):
    global _STATE
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STATE = (facets, law, n_laws)


def _subtree(cell):
    """The subtree of ``cell`` (a worker's task): its nodes (numbered from 0) and its root's code."""
    facets, law, n_laws = _STATE
    nodes = Nodes()
    with one_blas_thread():
        root = grow(facets, law, n_laws, nodes, [(cell, None)])
    return nodes, root


@contextlib.contextmanager
def _pool(jobs, initargs):
    """The spawned worker pool, a Ctrl-C deferred while it starts; its exit ends the workers."""
    caught, handler = [], signal.getsignal(signal.SIGINT)
    defer = threading.current_thread() is threading.main_thread() and handler is not None
    if defer:
        signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        pool = multiprocessing.get_context("spawn").Pool(jobs, _start_worker, initargs)
    finally:
        if defer:
            signal.signal(signal.SIGINT, handler)
    try:
        if caught:
            signal.raise_signal(signal.SIGINT)
        yield pool
    finally:
        pool.terminate()
        pool.join()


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
