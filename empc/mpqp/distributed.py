"""The enumeration with its critical regions computed on a Dask cluster (``dask.distributed``).

The unit of work is a batch of active sets (32 to 2,000 a task, the frontier over three tasks a worker:
Dask's overhead is about a millisecond a task, a region 0.1-0.3 ms). A task (:func:`compute_batch`)
computes each set's critical region with the compiled kernel (critical_region, by ex_compute), finishes
those the C leaves to the Python (:func:`empc.mpqp.solver.finish_region`), and lists the sets one step
across the facets of the regions it finds (ex_ahead: the candidates of the next BFS level). It is a pure
function of the problem's data (scattered to every worker once) and of the sets, so Dask may run it
again on another worker when one is lost. The driver de-duplicates the sets by hash (those across the
facets of the regions found first, then the tasks' candidates), keeps up to three tasks per worker
running, and offers what comes back to the compiled exploration (ex_offer), which takes an offered
result in place of calling critical_region for that set, with the same LPs counted.

The exploration itself (the crossing of facets in BFS order, the ratio test's pieces, the facets covered
point by point) stays one loop on the driver: it decides every region, its number and its neighbours as
the serial run does. It crosses a found region once the sets across its facets are back (it computes
them itself only where a task was lost for good). So the partition, its statistics and every generated
byte are those of ``solve_mpqp(problem)`` on one thread for any cluster, any timing and any worker lost;
the speed-up is bounded by the loop's share and by the BFS levels' round trips (docs/performance.md).

Dask is the optional extra ``empc[dask]``; nothing of it is imported until a client is opened.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from collections import deque

import numpy as np

from empc.blas import one_blas_thread
from empc.errors import DistributedError, EmpcError
from empc.mpqp import polytope
from empc.mpqp.kernel import (
    REGION_BALL,
    REGION_OK,
    REGION_REJECTED,
    REGION_ROW,
    REGION_WEAK,
    Computed,
    Explorer,
    RegionKernel,
    flat_sets,
)
from empc.mpqp.polytope import SAME_CLOSE, LPCounter

#: The sets of one task: at least (after the first waves), at most; and tasks in flight per worker.
BATCH_MIN, BATCH_MAX, TASKS_PER_WORKER = 32, 2000, 3
#: The tasks' candidates kept to send when the cluster is idle, at most: beyond, a candidate is left
#: (queued again if a found region's facet leads to it). They are sent only once the sets across the
#: found regions' facets are all out, so on a growing frontier they piled up (pop_mpqp1_095: 551,543 at
#: 150,000 regions found, 88 MB with their hashes, of the driver's 908 MB).
SPECULATIVE_MAX = 20_000
#: The sets across found regions' facets waiting to be sent before more found regions are listed, at
#: most: this many rounds of full tasks, and at least SURE_MIN sets. On a growing frontier the regions found
#: ran far ahead of the tasks (pop_mpqp1_095 on 2 workers: 398,131 sets waiting, about 70 MB as tuples,
#: at 150,000 regions found).
SURE_ROUNDS, SURE_MIN = 8, 100_000
#: Found regions listed at a time (one ex_ahead call) while the queue is short.
LIST_CHUNK = 1024
#: Seconds between the driver's counts of the workers: each is a round trip to the scheduler that blocks
#: the loop (24 ms on the loaded 2-core machine: 0.55 s of a 26 s cart-pole run when counted every second).
WORKERS_EVERY = 5.0
#: Seconds the scheduler may stay unreachable (the client reconnecting) before the run ends.
RECONNECT_SECONDS = 10.0
INSTALL = "the Dask scale-out needs the dask extra: pip install 'empc[dask]'"


class MissingDaskError(EmpcError, ImportError):
    """``--dask`` or ``client=`` without dask.distributed installed."""


def _distributed():
    """dask.distributed, or MissingDaskError naming the extra."""
    try:
        import distributed
    except ImportError:
        raise MissingDaskError(INSTALL) from None
    return distributed


@dataclasses.dataclass(frozen=True)
class RegionData:
    """What critical_region reads of one least-distance mpQP (:class:`RegionKernel`'s arrays), scattered
    once to the workers, and a name of the problem for error messages."""

    M: np.ndarray
    dD: np.ndarray
    usable: np.ndarray
    L: np.ndarray
    Hinv_F: np.ndarray
    Hinv_f: np.ndarray
    label: str


class TaskError(Exception):
    """A task's failure, with the problem and the active set it was computing."""


def compute_batch(data: RegionData, keys, sizes) -> list[Computed]:
    """The task: the critical regions of the sorted active sets ``keys`` (flat, ``sizes`` ints each:
    numpy arrays, which Dask passes without walking them) and of the sets an identically zero multiplier
    reduces them to (the enumerator drops it and computes the rest), with the sets one step across their
    facets. Pure: the same result on any worker, any number of times."""
    ends = np.cumsum(sizes).tolist()
    flat = np.asarray(keys).tolist()
    sets = [tuple(flat[a:b]) for a, b in zip([0] + ends[:-1], ends)]
    if polytope.KERNEL is None:
        raise TaskError(f"{data.label}: empc on this worker has no compiled kernel (install it with a C compiler)")
    m = len(data.usable)
    for key in sets:
        if any(not 0 <= i < m for i in key) or list(key) != sorted(set(key)):
            raise TaskError(f"{data.label}: active set {tuple(key)} is not a sorted set of constraints 0..{m - 1}")
    try:
        kernel = RegionKernel(polytope.KERNEL, data.M, data.dD, data.usable, data.L, data.Hinv_F, data.Hinv_f)
        explorer = Explorer(polytope.KERNEL, kernel, 1, 0.0, SAME_CLOSE, *(_unused,) * 4)
    except Exception as error:
        raise TaskError(f"{data.label}: the worker's kernel: {_one_line(error)}") from None
    results, lp = [], LPCounter()
    try:
        with one_blas_thread():
            while sets:
                try:
                    computed, finished = _compute(data, kernel, explorer, lp, sets)
                except TaskError:
                    raise
                except Exception as error:
                    raise TaskError(f"{data.label}: active set {_first_failing(data, sets)}: "
                                    f"{_one_line(error)}") from None
                results.extend(part for part in (computed, finished) if part is not None)
                reduced = [tuple(i for i in key if i != weak) for key, status, weak in
                           zip(computed.sets(), computed.status.tolist(), computed.weak.tolist())
                           if status == REGION_WEAK]
                sets = list(dict.fromkeys(reduced))
    finally:
        explorer.close()
    return results


def _compute(data, kernel, explorer, lp, sets):
    """The regions of ``sets``: critical_region's (Computed) and those the Python finished (or None)."""
    computed = explorer.compute(sets)
    return computed, _finish(data, kernel, explorer, lp, computed)


def _finish(data, kernel, explorer, lp, computed) -> Computed | None:
    """The regions critical_region left to the Python (REGION_BALL, REGION_ROW), finished as the
    enumerator finishes them (:func:`~empc.mpqp.solver.finish_region`, each from a cold HiGHS) and
    stored: their Computed (REGION_OK or REGION_REJECTED, the Python's LPs counted), or None."""
    from empc.mpqp.solver import finish_region

    left = [key for key, status in zip(computed.sets(), computed.status.tolist())
            if status in (REGION_BALL, REGION_ROW)]
    if not left:
        return None
    first = explorer.state.k.n
    status, lps, exact = (np.empty(len(left), np.intc) for _ in range(3))
    for s, key in enumerate(left):
        lp.cold()
        count, highs = lp.count, lp.exact
        code = kernel(key)
        lps[s] = kernel.out.lps
        cand = finish_region(kernel, lp, key, code) if code in (REGION_BALL, REGION_ROW) else None
        if cand is None:
            status[s] = REGION_REJECTED
        else:
            if cand.outside is None:
                cand.span(data.M)
            explorer.store(key, cand.G, cand.g, cand.tags, cand.outside, cand.alpha, cand.lam, cand.center,
                           cand.radius, cand.Kz, cand.kz)
            status[s] = REGION_OK
        lps[s] += lp.count - count
        exact[s] = lp.exact - highs
    keys, sizes = flat_sets(left)
    ahead = explorer.ahead(np.arange(first, explorer.state.k.n, dtype=np.intc))
    return Computed(keys, sizes, status, np.full(len(left), -1, np.intc), lps, exact, explorer.regions_from(first),
                    [key for _, key in ahead])


def _first_failing(data, sets):
    """The first of ``sets`` whose region fails alone (or the batch's first)."""
    for key in sets:
        try:
            kernel = RegionKernel(polytope.KERNEL, data.M, data.dD, data.usable, data.L, data.Hinv_F, data.Hinv_f)
            explorer = Explorer(polytope.KERNEL, kernel, 1, 0.0, SAME_CLOSE, *(_unused,) * 4)
            try:
                _compute(data, kernel, explorer, LPCounter(), [key])
            finally:
                explorer.close()
        except Exception:
            return tuple(key)
    return tuple(sets[0])


def _unused(*args):
    raise AssertionError("ex_compute calls no callback")


@dataclasses.dataclass
class ClusterStats:
    """What the cluster did in one enumeration: workers (at the start), tasks, sets sent, regions
    offered, bytes of results moved back, the driver's seconds in Dask calls (submitting, taking
    results) and waiting for results, tasks lost for good (their sets computed by the driver)."""

    workers: int = 0
    tasks: int = 0
    sets: int = 0
    regions_offered: int = 0
    bytes_moved: int = 0
    driver_dask_seconds: float = 0.0
    driver_wait_seconds: float = 0.0
    lost_tasks: int = 0


@contextlib.contextmanager
def _scheduler_calls(address):
    """A connection to the scheduler that fails in a Dask call, as DistributedError."""
    import asyncio
    import concurrent.futures

    try:
        yield
    except DistributedError:
        raise
    except (OSError, TimeoutError, asyncio.CancelledError, concurrent.futures.CancelledError) as error:
        raise DistributedError(f"lost the Dask scheduler {address}: {_one_line(error)}") from None


def _one_line(error) -> str:
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0] if lines else ''}".rstrip(": ")


class DaskDriver:
    """The driver's side of one enumeration: the sets to send (de-duplicated by hash), the tasks in
    flight, their results offered to ``explorer``. The loop crosses a found region only once the sets
    across its facets have come back (:meth:`ready_until`), so that it computes none of them itself."""

    def __init__(self, client, data: RegionData, explorer: Explorer, max_offered):
        self.client, self.explorer, self.max_offered = client, explorer, max_offered
        self.stats = ClusterStats()
        self._distributed = _distributed()
        self._unreachable = None
        self.address = getattr(client.scheduler, "address", "")
        started = time.perf_counter()
        self._check_client()
        with _scheduler_calls(self.address):
            self.workers = max(1, len(self.client.nthreads()))
        self.stats.workers = self.workers
        with _scheduler_calls(self.address):
            self.data = self.client.scatter(data, broadcast=True)
        self.stats.driver_dask_seconds += time.perf_counter() - started
        self.label = data.label
        # hash() of every set requested (an int, not the tuple: a third of the bytes a set). Two sets of one
        # hash (about N^2 / 2^65 for N sets) would leave one unsent: the loop computes it itself, the same region.
        self.requested: set[int] = set()
        self.sure = deque()             # (found region, set) across the found regions' facets, in order
        self.speculative = deque()      # the tasks' candidates (one level further), sent when idle
        self.unsent: set[tuple] = set()  # of those, the ones not sent yet
        self.running: dict = {}         # future: the first found region whose sets it holds
        self.batches: dict = {}         # future: its sets
        self.inflight: dict = {}        # set: the future computing it
        self.completed = self._distributed.as_completed(loop=client.loop, with_results=True,  # not the default
                                                        raise_errors=False)                   # client's loop
        self.listed = 0                 # the found regions whose sets are queued
        self._counted = time.perf_counter()             # when the workers were counted

    def _check_client(self):
        """DistributedError once the scheduler has been unreachable for RECONNECT_SECONDS (the client
        reconnects by itself within them)."""
        status = self.client.status
        if status == "running":
            self._unreachable = None
            return
        now = time.perf_counter()
        self._unreachable = self._unreachable or now
        if status != "connecting" or now - self._unreachable > RECONNECT_SECONDS:
            raise DistributedError(f"lost the Dask scheduler {self.address} (the client is {status})")

    def queue_found(self, order):
        """Queue the sets across the facets of the regions found since the last call (``order``: the
        found regions' ids), each with the position of the region it crosses from, while few enough wait
        to be sent (SURE_ROUNDS; the loop crosses only listed regions)."""
        most = max(SURE_MIN, SURE_ROUNDS * BATCH_MAX * TASKS_PER_WORKER * self.workers)
        while len(order) > self.listed and (len(self.sure) < most or not self.sure):
            end = min(len(order), self.listed + LIST_CHUNK)
            for r, key in self.explorer.ahead(order[self.listed:end]):
                if key in self.inflight:        # a candidate under way: its task now holds region r's
                    future = self.inflight[key]
                    self.running[future] = min(self.running[future], self.listed + r)
                elif hash(key) not in self.requested or key in self.unsent:     # new, or a candidate not sent yet
                    self.requested.add(hash(key))
                    self.unsent.discard(key)
                    self.sure.append((self.listed + r, key))
            self.listed = end

    def ready_until(self) -> float:
        """The first found region whose sets have not all come back (inf: all have)."""
        first = min(self.running.values(), default=np.inf)
        return min(first, self.sure[0][0]) if self.sure else first

    def step(self, head):
        """Take the results that have arrived and send more, without waiting (``head``: the next found
        region the loop crosses)."""
        started = time.perf_counter()
        with _scheduler_calls(self.address):
            self._step(head, started)
        self.stats.driver_dask_seconds += time.perf_counter() - started

    def _step(self, head, started):
        for future, result in self.completed.next_batch(block=False) if self.completed.has_ready() else ():
            self._take(future, result)
        self._check_client()
        if started - self._counted > WORKERS_EVERY:     # a blocking round trip to the scheduler
            self.workers, self._counted = max(1, len(self.client.nthreads())), started
        slots = TASKS_PER_WORKER * self.workers
        while len(self.running) < slots and (self.sure or self.speculative):
            if not self.sure and self.stats.regions_offered > self.max_offered:
                break
            size = min(BATCH_MAX, max(BATCH_MIN, (len(self.sure) + len(self.speculative)) // slots))
            first, batch = self._batch(size, head)
            if not batch:
                break
            future = self.client.submit(compute_batch, self.data, *flat_sets(batch), pure=False, retries=2)
            self.completed.add(future)          # its result fetched by Dask's thread as it finishes
            self.running[future], self.batches[future] = first, batch
            self.inflight.update(dict.fromkeys(batch, future))
            self.stats.tasks += 1
            self.stats.sets += len(batch)

    def _batch(self, size, head):
        """Up to ``size`` sets and the first found region they cross from (inf for candidates only):
        those across the facets of found regions the loop has not crossed yet, then the tasks'
        candidates."""
        first, batch = np.inf, []
        while self.sure and len(batch) < size:
            r, key = self.sure.popleft()
            if r >= head:
                first = min(first, r)
                batch.append(key)
        while self.speculative and len(batch) < size:
            key = self.speculative.popleft()
            if key in self.unsent:                  # else queued since as a found region's
                self.unsent.discard(key)
                batch.append(key)
        return first, batch

    def wait(self):
        """Until a task in flight finishes (a second at most: the scheduler checked in between)."""
        started = time.perf_counter()
        while self.running and not self.completed.has_ready() and time.perf_counter() - started < 1.0:
            time.sleep(0.0005)
        self._check_client()
        self.stats.driver_wait_seconds += time.perf_counter() - started

    def _take(self, future, result):
        self.running.pop(future)
        for key in self.batches.pop(future):
            del self.inflight[key]
        if future.status == "error":
            error = result[1] if isinstance(result, tuple) and len(result) == 3 else future.exception()
            if isinstance(error, TaskError):
                raise DistributedError(f"a Dask task failed: {error}") from None
            if isinstance(error, self._distributed.KilledWorker):
                self.stats.lost_tasks += 1          # its sets the loop computes itself
                return
            raise DistributedError(f"a Dask task failed on {self.label}: {_one_line(error)}") from None
        if future.status != "finished":         # cancelled: the scheduler gone
            self._check_client()
            self.stats.lost_tasks += 1
            return
        for computed in result:
            self.explorer.offer(computed)
            self.stats.regions_offered += len(computed.regions["nf"])
            self.stats.bytes_moved += computed.nbytes
            self._queue_speculative(computed.ahead)

    def _queue_speculative(self, sets):
        for key in sets:
            if len(self.speculative) >= SPECULATIVE_MAX:
                return
            if hash(key) not in self.requested:
                self.requested.add(hash(key))
                self.unsent.add(key)
                self.speculative.append(key)

    def close(self):
        """Cancel what still runs."""
        if self.running:
            with contextlib.suppress(Exception):
                self.client.cancel(list(self.running))
        self.running.clear()
        self.batches.clear()
        self.inflight.clear()


def fast_cover_on_dask(client, arrays, rows, owner, per_worker=4):
    """The coverage certificate's fast path (:func:`empc.mpqp.coverage.fast_verdicts`) for facet rows
    ``rows`` on the cluster: the partition's arrays scattered once, the rows in ``per_worker`` tasks a
    worker (each facet is decided alone: the same verdicts as on one thread). Returns the verdict and
    LP count of every facet row (those not in ``rows``: 1 and 0)."""
    from empc.mpqp.coverage import fast_verdicts

    verdict, lps = np.ones(len(owner), dtype=np.uint8), np.zeros(len(owner), dtype=np.intc)
    if not len(rows):
        return verdict, lps
    tasks = _facet_tasks(client, fast_verdicts, arrays, rows, owner, lambda workers: per_worker * workers,
                         lambda chunk: fast_verdicts(arrays, chunk, owner[chunk]))
    for chunk, (v, n) in tasks:
        verdict[chunk], lps[chunk] = v, n
    return verdict, lps


#: Tasks at most for the certificate's thorough path: one facet a task up to this many facets (then
#: consecutive facets a task), since one facet takes from a millisecond to minutes and a task's overhead is
#: about a millisecond. Batches of consecutive facets left the run's tail in one task: the 978 thorough
#: facets of the cart-pole at Nu = 30 (seconds to over ten minutes each), the slowest near one region,
#: rows after one another.
THOROUGH_MAX_TASKS = 4096


def thorough_on_dask(client, scaled, rows, owner, progress=None):
    """The certificate's thorough path (:func:`empc.mpqp.coverage.thorough_verdicts`) for facet rows
    ``rows`` on the cluster: the scaled partition scattered once, a task a facet (up to
    THOROUGH_MAX_TASKS tasks, in row order, which the scheduler runs first to last). Yields (row,
    verdict, LP count) in row order as the tasks come back, ``progress(row)`` after each task's; each
    facet is decided alone, so these are the serial run's. Closing the generator (at a failure) cancels
    the tasks still running."""
    from empc.mpqp.coverage import thorough_verdicts

    if not len(rows):
        return
    tasks = _facet_tasks(client, thorough_verdicts, scaled, rows, owner, lambda workers: THOROUGH_MAX_TASKS,
                         lambda chunk: thorough_verdicts(scaled, chunk, owner[chunk]))
    try:
        for chunk, (verdicts, lps) in tasks:
            yield from zip(chunk.tolist(), verdicts, lps)
            if progress is not None:
                progress(int(chunk[-1]))
    finally:
        tasks.close()


def _facet_tasks(client, function, data, rows, owner, tasks, locally):
    """Yields (chunk, function(data, chunk, owner[chunk])) for consecutive chunks of ``rows``, in order,
    computed on the cluster (``data`` scattered once, ``tasks(workers)`` chunks at most). A task whose
    workers were lost for good (KilledWorker) is computed here, by ``locally(chunk)``; an exception in
    a task ends the run with one line. Closing the generator cancels the tasks not yet taken."""
    distributed = _distributed()
    address = getattr(client.scheduler, "address", "")
    with _scheduler_calls(address):
        workers = max(1, len(client.nthreads()))
        scattered = client.scatter(data, broadcast=True, hash=False)    # no hash of a large partition
        bounds = np.linspace(0, len(rows), min(len(rows), tasks(workers)) + 1).astype(int)
        parts = [(rows[a:b], client.submit(function, scattered, rows[a:b], owner[rows[a:b]], pure=False, retries=2))
                 for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    try:
        for chunk, future in parts:
            try:
                with _scheduler_calls(address):
                    result = future.result()
            except distributed.KilledWorker:
                result = locally(chunk)             # every worker that tried it died: a lost task
            except DistributedError:
                raise
            except Exception as error:
                raise DistributedError(f"a Dask task ({function.__name__}, facet rows {int(chunk[0])}.."
                                       f"{int(chunk[-1])}) failed: {_one_line(error)}") from None
            yield chunk, result
    finally:
        pending = [future for _, future in parts if not future.done()]
        if pending:
            with contextlib.suppress(Exception):
                client.cancel(pending)


@contextlib.contextmanager
def open_client(address: str, progress=True):
    """A dask.distributed Client for ``address``: ``tcp://host:port`` (a running ``dask scheduler``), or
    ``local:N`` (a LocalCluster of N worker processes of one thread each, closed at the end, on an error
    and on Ctrl-C). Prints the dashboard's address when Dask serves one."""
    import logging

    distributed = _distributed()
    loggers = [logging.getLogger(name) for name in ["distributed", *logging.root.manager.loggerDict]
               if name.split(".")[0] == "distributed"]
    levels = [logger.level for logger in loggers]
    for logger in loggers:                  # its reconnect errors and tracebacks (and the scheduler's on a
        logger.setLevel(logging.CRITICAL + 1)   # closed comm at the end): the run's one line instead
    try:
        yield from _open(distributed, address, progress)
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


@contextlib.contextmanager
def _sigint_deferred():
    """SIGINT noted, not raised, in the block (on the main thread: as empc.processes.spawn_pool defers
    it while its workers start, so that the cluster is never left half-started): the list of those
    caught."""
    caught, handler = [], signal.getsignal(signal.SIGINT)
    defer = threading.current_thread() is threading.main_thread() and handler is not None
    if defer:
        signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield caught
    finally:
        if defer:
            signal.signal(signal.SIGINT, handler)


def _open(distributed, address, progress):
    import logging
    import sys

    if address.startswith("local:"):
        count = address[len("local:"):]
        if not count.isdigit() or int(count) < 1:
            raise DaskAddressError(f"--dask {address}: expected local:N with N >= 1 worker processes")
        with _sigint_deferred() as caught:      # a Ctrl-C while the workers start: raised once they run
            cluster = distributed.LocalCluster(n_workers=int(count), threads_per_worker=1, processes=True,
                                               dashboard_address=":0", silence_logs=logging.CRITICAL)
        with cluster, distributed.Client(cluster) as client:
            if caught:
                signal.raise_signal(signal.SIGINT)
            _announce(client, sys.stderr if progress else None)
            yield client
        return
    if "://" not in address:
        raise DaskAddressError(f"--dask {address}: expected tcp://host:port of a dask scheduler, or local:N")
    try:
        client = distributed.Client(address, timeout="10s")
    except (OSError, TimeoutError) as error:
        raise DistributedError(f"no Dask scheduler answers at {address}: {_one_line(error)}") from None
    with client:
        _announce(client, sys.stderr if progress else None)
        yield client


class DaskAddressError(EmpcError, ValueError):
    """A ``--dask`` address that is neither tcp://host:port nor local:N."""


def _announce(client, stream):
    if stream is None:
        return
    workers = len(client.nthreads())
    link = _dashboard(client.dashboard_link) if getattr(client, "dashboard_link", None) else ""
    dashboard = f", dashboard {link}" if link else ""
    print(f"empc: Dask scheduler {client.scheduler.address}, {workers} workers{dashboard}", file=stream, flush=True)


def _dashboard(link) -> str:
    """The dashboard's address if the scheduler serves it (it may name one it does not), else ""."""
    import urllib.request

    try:
        with urllib.request.urlopen(link, timeout=1.0) as answer:
            page = answer.read(4096)
    except (OSError, ValueError):
        return ""
    return f"{link} (needs bokeh on the scheduler)" if b"needs bokeh" in page else link


def dask_enumerator(problem, max_regions, progress, client):
    """The enumerator of :func:`empc.solve_mpqp` with ``client``: the compiled one, its critical regions
    computed ahead on the cluster (needs the compiled kernel)."""
    from empc.mpqp.solver import _CompiledEnumerator, _kernel_fits, _unique_rows

    if not _kernel_fits(problem):
        raise MissingDaskError("the Dask scale-out needs empc's compiled kernel (installed with a C compiler), "
                               "for n_z and n_theta + 1 up to its MAX_N")

    class _DaskEnumerator(_CompiledEnumerator):
        """The compiled enumeration on one thread, taking the cluster's regions where they arrived first."""

        def run(self):
            started = last_report = time.perf_counter()
            self.add(self.first_region())
            data = RegionData(self.M, self.dD, self.usable, self.L, self.Hinv_F, self.Hinv_f,
                              f"the mpQP of {problem.n_z} variables, {problem.n_constraints} constraints and "
                              f"{problem.n_theta} parameters")
            driver = DaskDriver(client, data, self.explorer, max_offered=2 * max_regions)
            state = self.explorer.state
            try:
                while True:
                    driver.queue_found(self.explorer._pool("order", copy=False))
                    driver.step(state.head)
                    ready = min(driver.ready_until(), driver.listed)    # not those found since: unlisted
                    if ready <= state.head:
                        driver.wait()
                        continue
                    if self.explorer.explore(int(min(ready - state.head, 256))):
                        break
                    now = time.perf_counter()
                    if self.progress is not None and now - last_report > 1.0:
                        last_report = now
                        self.progress({"regions": state.order.n, "frontier": state.order.n - state.head,
                                       "lps": self.lp.count + state.lps, "workers": driver.workers,
                                       "tasks": driver.stats.tasks, "elapsed": now - started})
            finally:
                driver.close()
            self.cluster = dataclasses.asdict(driver.stats)
            self.lp.count += state.lps
            self.lp.exact += state.exact_lps
            self.boundary.extend(_unique_rows(rows) for rows in self.explorer.boundary())
            return time.perf_counter() - started

        def partition(self, elapsed):
            result = super().partition(elapsed)
            result.stats["cluster"] = self.cluster
            return result

    return _DaskEnumerator(problem, max_regions, progress, jobs=1)
