"""A large partition's enumeration and its coverage certificate as two runs, the partition saved between
them (docs/performance.md, "Scale-out on Dask": the certificate on the cluster), each on one thread or on
a Dask LocalCluster, with one JSON line a step (times, counts, the process's peak memory) and a hash of
the partition (its regions' active sets, E and e, offsets) to compare runs.

    python benchmarks/certify_saved.py solve cartpole30 local:2 /tmp/cp30.pkl          # enumerate, save
    python benchmarks/certify_saved.py solve cartpole20 serial /tmp/cp20.pkl --certify  # and certify
    python benchmarks/certify_saved.py certify /tmp/cp30.pkl local:2                    # certify a saved one
    python benchmarks/certify_saved.py thorough /tmp/cp30.pkl local:2 --tasks 128,4096  # the thorough path alone

Cases as in benchmarks/distributed.py (``cartpoleNU``, ``popNNN``); MODE ``serial`` (one thread) or
``local:N`` (a LocalCluster of N workers, ``empc[dask]``). ``max_regions`` is 10^6.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.util
import json
import pickle
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# This folder holds distributed.py, which would hide dask's ``distributed`` (see benchmarks/distributed.py).
sys.path[:] = [entry for entry in sys.path if Path(entry or ".").resolve() != HERE]

import numpy as np


def problem_of(case):
    spec = importlib.util.spec_from_file_location("large_controllers", HERE / "large_controllers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.problem_of(case)[1]


def digest(partition) -> str:
    """The first 16 hex digits of a SHA-256 of the regions' active sets (each region's, in order: the
    flat store may hold unused sets after a cluster's run), rows and offsets."""
    r, h = partition.regions, hashlib.sha256()
    sets = r.actives
    for array in (sets.packed().astype(np.int64), np.asarray(sets.count, np.int64), r.E, r.e, r.offsets):
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()[:16]


def report(**fields):
    fields["at"] = time.strftime("%H:%M:%S", time.gmtime())
    fields["peak_gb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 3)
    print(json.dumps(fields, default=str), flush=True)


def client_of(mode):
    if mode == "serial":
        return contextlib.nullcontext()
    from empc.mpqp.distributed import open_client

    return open_client(mode)


def certify(partition, client):
    from empc.mpqp.coverage import certify_coverage

    started, last = time.perf_counter(), [0.0]

    def progress(done, total):
        now = time.perf_counter()
        if now - last[0] > 60:
            last[0] = now
            report(regions_done=done, of=total, seconds=round(now - started, 1))

    result = certify_coverage(partition, client=client, progress=progress)
    report(coverage=result, certificate_s=round(time.perf_counter() - started, 1))


def thorough(partition, client, tasks, rows_file=None):
    """The certificate's thorough path alone on the cluster, once per THOROUGH_MAX_TASKS value in
    ``tasks`` (the facets the fast path leaves: from ``rows_file`` if it exists, else found by the fast
    path on the cluster and saved there): wall time, the longest task's compute time and each worker's,
    from Dask's task stream, and whether the verdicts are the same in every run."""
    import distributed

    import empc.mpqp.distributed as on_dask
    from empc.mpqp import coverage

    scaled = coverage._Scaled(partition)
    owner = np.repeat(np.arange(len(partition.regions)), np.diff(partition.regions.offsets))
    if rows_file is not None and Path(rows_file).exists():
        rows = np.load(rows_file)
    else:
        settled = coverage._on_boundary(scaled)
        rows = np.flatnonzero(~settled)
        verdict, _ = on_dask.fast_cover_on_dask(client, coverage._fast_arrays(scaled), rows, owner)
        rows = rows[verdict[rows] != 0]
        if rows_file is not None:
            np.save(rows_file, rows)
    runs = []
    for count in tasks:
        on_dask.THOROUGH_MAX_TASKS = count
        started = time.perf_counter()
        with distributed.get_task_stream(client) as stream:
            runs.append(list(on_dask.thorough_on_dask(client, scaled, rows, owner)))
        wall = time.perf_counter() - started
        spans = [(task["worker"], sum(s["stop"] - s["start"] for s in task["startstops"] if s["action"] == "compute"))
                 for task in stream.data if task["key"].startswith("thorough_verdicts")]
        busy = {}
        for worker, seconds in spans:
            busy[worker] = busy.get(worker, 0.0) + seconds
        report(max_tasks=count, tasks=len(spans), facets=len(rows), wall_s=round(wall, 1),
               longest_task_s=round(max(s for _, s in spans), 1),
               workers_busy_s=sorted(round(b, 1) for b in busy.values()),
               failures=sum(v is not None for _, v, _ in runs[-1]), lps=int(sum(n for _, _, n in runs[-1])))
    report(identical=all(run == runs[0] for run in runs))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    solve = sub.add_parser("solve")
    solve.add_argument("case")
    solve.add_argument("mode")
    solve.add_argument("output")
    solve.add_argument("--certify", action="store_true")
    check = sub.add_parser("certify")
    check.add_argument("partition")
    check.add_argument("mode")
    tail = sub.add_parser("thorough")
    tail.add_argument("partition")
    tail.add_argument("mode")
    tail.add_argument("--tasks", default="128,4096", help="THOROUGH_MAX_TASKS values, one run each")
    tail.add_argument("--rows", default=None, help="an .npy of the thorough facet rows (made if missing)")
    args = parser.parse_args()
    import empc

    if args.command == "thorough":
        partition = pickle.loads(Path(args.partition).read_bytes())
        with client_of(args.mode) as client:
            thorough(partition, client, [int(t) for t in args.tasks.split(",")], args.rows)
        return
    if args.command == "certify":
        partition = pickle.loads(Path(args.partition).read_bytes())
        report(loaded=len(partition.regions), hash=digest(partition))
        with client_of(args.mode) as client:
            certify(partition, client)
        return
    problem = problem_of(args.case)
    started = time.perf_counter()
    with client_of(args.mode) as client:
        partition = empc.solve_mpqp(problem, max_regions=10**6, client=client)
        stats = {k: v for k, v in partition.stats.items() if k != "cluster"}
        report(case=args.case, mode=args.mode, regions=len(partition.regions),
               wall_s=round(time.perf_counter() - started, 1), hash=digest(partition), stats=stats, cluster=partition.stats.get("cluster"))
        Path(args.output).write_bytes(pickle.dumps(partition, protocol=5))
        if args.certify:
            certify(partition, client)


if __name__ == "__main__":
    main()
