"""The build's walks and cell tests as Dask tasks (``dask.distributed``), in place of
:class:`empc.locate.parallel.Chunks`' threads.

The walk tables are scattered to the workers once per build; each round's batch of walks (the new
cells' centres, then their sampled points) and of cell tests is cut into contiguous parts, a few a
worker, and each part runs the compiled kernel alone on its rows (:func:`walk_part`,
:func:`inside_part`): every walk and cell is computed on its own, so the concatenated results, and the
tree, are those of one thread. The round's bookkeeping (picking the cells, the start points, the random
samples) stays on the driver. Batches too small to outweigh a task's round trip run on the driver; a part
whose task is lost for good (its worker killed more often than Dask retries) is computed there too.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import itertools

import numpy as np

from empc.errors import DistributedError
from empc.locate import kernel

#: Batches of fewer rows run on the driver: a round trip of tasks costs 5-30 ms on a loaded 2-core machine,
#: a walk 1-5 us (docs/performance.md).
MIN_REMOTE = 32768

#: Parts of a batch per worker: a few, so that uneven walks balance.
PARTS_PER_WORKER = 2


def walk_part(w, theta, start, start_region, margin, max_steps, blame):
    """The task: :func:`empc.locate.kernel.walk` of some rows on the worker's copy of the tables."""
    return kernel.walk(w, theta, start, start_region, margin, max_steps, blame)


def inside_part(w, start_region, lo, hi, margin):
    """The task: :func:`empc.locate.kernel.inside` of some cells on the worker's copy of the tables."""
    return kernel.inside(w, start_region, lo, hi, margin)


class DaskChunks:
    """The build's batches on a Dask cluster (module docstring): ``walk`` and ``inside`` as the kernel's,
    on the tables ``w`` scattered once. A context manager, as :class:`~empc.locate.parallel.Chunks`."""

    remote = True

    def __init__(self, client, w):
        from empc.mpqp.distributed import _distributed, _scheduler_calls

        self._distributed = _distributed()
        self.client, self.w = client, w
        self.address = getattr(client.scheduler, "address", "")
        self._calls = lambda: _scheduler_calls(self.address)
        self.tasks = 0
        with self._calls():
            self.workers = max(1, len(client.nthreads()))
            self.data = client.scatter(w, broadcast=True)

    def walk(self, theta, start, start_region, margin, max_steps, blame=False):
        """(region, status, steps[, shares]) of the walks, as :func:`empc.locate.kernel.walk`."""
        parts = self._run(walk_part, (theta, start, start_region), (margin, max_steps, blame),
                          lambda *rows: kernel.walk(self.w, *rows, margin, max_steps, blame))
        return tuple(np.concatenate(column) for column in zip(*parts))

    def inside(self, start_region, lo, hi, margin):
        """(inside, share) of the cells, as :func:`empc.locate.kernel.inside`."""
        parts = self._run(inside_part, (start_region, lo, hi), (margin,),
                          lambda *rows: kernel.inside(self.w, *rows, margin))
        return tuple(np.concatenate(column) for column in zip(*parts))

    def _run(self, task, rows, constants, local):
        """The results of ``task`` over contiguous parts of ``rows`` (arrays of one length), in order;
        on the driver (``local``) when the batch is small or a part's task was lost."""
        count = len(rows[0])
        if count < MIN_REMOTE:
            return [local(*rows)]
        bounds = np.linspace(0, count, PARTS_PER_WORKER * self.workers + 1).astype(np.int64)
        spans = [(int(a), int(b)) for a, b in itertools.pairwise(bounds) if b > a]
        futures = []
        try:
            with self._calls():
                futures = [self.client.submit(task, self.data, *(r[a:b] for r in rows), *constants, pure=False,
                                              retries=2) for a, b in spans]
                self.tasks += len(futures)
                return [self._result(future, local, [r[a:b] for r in rows]) for future, (a, b) in zip(futures, spans)]
        finally:
            if futures:
                with contextlib.suppress(Exception):
                    self.client.cancel([f for f in futures if not f.done()])

    def _result(self, future, local, rows):
        try:
            return future.result()
        except self._distributed.KilledWorker:
            return local(*rows)                 # its worker lost once too often: the same rows here
        except (OSError, TimeoutError, asyncio.CancelledError, concurrent.futures.CancelledError):
            raise                               # the scheduler lost: _scheduler_calls' one line
        except Exception as error:  # noqa: BLE001 (a task's own failure: one line, not the remote traceback)
            from empc.mpqp.distributed import _one_line

            raise DistributedError(f"a point-location task failed on its worker: {_one_line(error)}") from None

    def close(self):
        """Release the scattered tables."""
        self.data = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
