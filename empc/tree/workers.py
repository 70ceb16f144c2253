"""The worker processes that grow a large partition's tree.

The subtrees of distinct cells are independent, so ``jobs`` processes can grow them: each takes a cell,
builds its subtree but for the child cells of more than a share of the regions, which it hands back
for the next free worker, and this process grafts the subtrees and numbers the nodes in pre-order.
Nothing a node does depends on the order the cells are built in (its sample of normals is drawn from
its regions, the LPs start cold, a part Qhull failed to clip is marked on the part), so the tree is the
same bitwise for any number of processes. Each worker holds a copy of the builder (the regions' rows
and vertex sets).
"""

from __future__ import annotations

from empc.blas import one_blas_thread
from empc.processes import spawn_pool
from empc.tree.nodes import Nodes

#: With jobs > 1, subtrees below cells of at most 1 / (this x jobs) of the regions go to the workers.
_TASKS_PER_JOB = 8

#: The builder a worker process grows subtrees with (``_start_worker``).
_WORKER = None


def grow_in_workers(builder, nodes, cell, jobs) -> int:
    """Fills ``nodes`` with the tree below the root ``cell``, its subtrees grown by ``jobs`` worker
    processes; returns the root (child encoding). Cells of more than 1 / (``_TASKS_PER_JOB`` jobs) of
    the regions are handed back by the workers and sent out again; the budget is checked (and progress
    reported) here as subtrees arrive."""
    root = [0]
    cap = max(builder.exact_regions, len(builder.labels) // (_TASKS_PER_JOB * jobs))
    with _pool(jobs, builder) as pool:
        running = [(root, 0, pool.apply_async(_subtree, (cell, cap)))]
        while running:
            done = [task for task in running if task[2].ready()]
            if not done:
                running[0][2].wait(0.01)
                builder.budget(*nodes.sizes())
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
            builder.budget(*nodes.sizes())
    return nodes.renumber(root[0])


def _pool(jobs, builder):
    """The worker processes, each holding the builder (:func:`empc.processes.spawn_pool`: a Ctrl-C
    reaches only this process, which ends them)."""
    return spawn_pool(jobs, _start_worker, (builder,))


def _start_worker(builder):
    global _WORKER
    _WORKER = builder


def _subtree(cell, cap):
    """A cell's subtree, built in a worker process but for its child cells of more than ``cap`` regions:
    (its root's code, its own Nodes, those cells as (side, parent node, cell))."""
    nodes, root, larger = Nodes(_WORKER.n, *_WORKER.laws_t.shape[:2]), [0], []

    def defer(side, node, child):
        larger.append((side, node, child))

    with one_blas_thread():
        _WORKER.grow(nodes, [(root, 0, cell)], cap, defer)
    return root[0], nodes, larger
