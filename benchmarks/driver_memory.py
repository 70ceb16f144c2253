"""Where an enumeration's memory goes on the driver (docs/performance.md, "Where the driver's memory goes"):
the process's resident set sampled every 50 ms by phase (the exploration; the partition's construction
after it), the explorer's C pools at the end of the exploration, bytes a region, and the partition's own.

    python benchmarks/driver_memory.py cartpole20 serial                      # or local:2
    python benchmarks/driver_memory.py pop095 local:2 --max 150000            # stopped at max_regions
    python benchmarks/driver_memory.py pop095 local:2 --seconds 1500 --limit-gb 11   # a line every 30 s

Cases and modes as in benchmarks/certify_saved.py. With ``--seconds`` or ``--limit-gb`` the run stops
there (its processes' resident sets, the workers' through psutil, checked each second) and reports
regions found, crossed and the frontier. One JSON object a line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import resource
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:] = [entry for entry in sys.path if Path(entry or ".").resolve() != HERE]   # see certify_saved.py

import numpy as np

_spec = importlib.util.spec_from_file_location("certify_saved", HERE / "certify_saved.py")
saved = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(saved)


def rss() -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith("VmRSS"))


class Sampler(threading.Thread):
    """The resident set's peak by phase, sampled every 50 ms."""

    def __init__(self):
        super().__init__(daemon=True)
        self.phase, self.peaks = "setup", {}

    def run(self):
        while True:
            self.peaks[self.phase] = max(self.peaks.get(self.phase, 0), rss())
            time.sleep(0.05)


class Stop(Exception):
    pass


def pools(explorer) -> dict:
    """Bytes used of each of the explorer's C pools."""
    from empc.mpqp.kernel import _POOLS

    return {name: getattr(explorer.state, name).n * np.dtype(dtype).itemsize for name, dtype in _POOLS.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case")
    parser.add_argument("mode")
    parser.add_argument("--max", type=int, default=10**6, help="max_regions")
    parser.add_argument("--seconds", type=float, default=None)
    parser.add_argument("--limit-gb", type=float, default=None)
    parser.add_argument("--save", default=None, help="pickle the partition here (for certify_saved.py certify)")
    args = parser.parse_args()
    import empc
    from empc.errors import BudgetError
    from empc.mpqp import solver

    seen = {}
    partition_of, close_of = solver._CompiledEnumerator.partition, solver._CompiledEnumerator.close

    def snapshot(explorer):
        seen.update(pools=pools(explorer), found=explorer.state.order.n, crossed=explorer.state.head)

    def at_partition(self, elapsed):               # the exploration is over: its pools, then the partition
        snapshot(self.explorer)
        sampler.phase = "partition"
        return partition_of(self, elapsed)

    def at_close(self):                            # a run stopped early: its pools as they were
        if "pools" not in seen and self.explorer.state is not None:
            snapshot(self.explorer)
        close_of(self)

    solver._CompiledEnumerator.partition, solver._CompiledEnumerator.close = at_partition, at_close
    sampler = Sampler()
    sampler.start()
    problem = saved.problem_of(args.case)
    start, last, started = rss(), [0.0], time.perf_counter()
    try:
        import psutil
    except ImportError:
        psutil = None

    def progress(info):
        now = time.perf_counter()
        children = sum(c.memory_info().rss for c in psutil.Process().children(recursive=True)) if psutil else 0
        over = (args.seconds is not None and info["elapsed"] > args.seconds or
                args.limit_gb is not None and rss() + children > args.limit_gb * 1e9)
        if now - last[0] >= 30 or over:
            last[0] = now
            saved.report(seconds=round(info["elapsed"], 1), found=info["regions"], frontier=info["frontier"],
                         crossed=info["regions"] - info["frontier"], tasks=info.get("tasks"),
                         driver_gb=round(rss() / 1e9, 3), workers_gb=round(children / 1e9, 3),
                         driver_bytes_a_region_found=round(rss() / max(1, info["regions"])))
        if over:
            raise Stop(f"stopped at {info['elapsed']:.0f} s")

    watch = args.seconds is not None or args.limit_gb is not None
    with saved.client_of(args.mode) as client:
        sampler.phase = "exploration"
        try:
            partition = empc.solve_mpqp(problem, max_regions=args.max, client=client,
                                        progress=progress if watch else None)
        except (BudgetError, Stop) as stopped:
            partition = None
            seen["stopped"] = str(stopped).splitlines()[0]
    sampler.phase = "done"
    time.sleep(0.1)
    regions = len(partition.regions) if partition is not None else seen["found"]
    per = {phase: round((peak - start) / regions) for phase, peak in sampler.peaks.items() if phase != "setup"}
    out = {"case": args.case, "mode": args.mode, "regions" if partition is not None else "found": regions,
           "crossed": seen.get("crossed"), "seconds": round(time.perf_counter() - started, 1),
           "peak_bytes_a_region": per, "pools_bytes_a_region": {name: round(b / regions) for name, b in
                                                                sorted(seen["pools"].items(), key=lambda kv: -kv[1])
                                                                if b},
           "pools_total_a_region": round(sum(seen["pools"].values()) / regions),
           "process_peak_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 3)}
    if partition is not None:
        r = partition.regions
        arrays = [r.E, r.e, r.offsets, r.K, r.k, r.centers, r.radii, *(np.asarray(getattr(ragged, name)) for ragged
                  in (r.actives, r.neighbours) for name in ("values", "at", "count"))]
        out.update(partition_bytes_a_region=round(sum(a.nbytes for a in arrays) / regions),
                   hash=saved.digest(partition), stats={k: v for k, v in partition.stats.items() if k != "cluster"})
        if args.save:
            import pickle

            Path(args.save).write_bytes(pickle.dumps(partition, protocol=5))
    else:
        out["stopped"] = seen["stopped"]
    saved.report(**out)


if __name__ == "__main__":
    main()
