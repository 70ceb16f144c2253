"""Time of the coverage certificate (empc.mpqp.coverage.certify_coverage) before and after the batched C path.

Run on demand::

    python benchmarks/coverage.py [--cartpole 10,15,20] [--pop 1,5,8,...] [--jobs N] [--old-timeout S]
                                  [--old-rev REV] [--no-old] [--json FILE]

Problems: ``examples/cartpole_2n.toml`` with the control horizons of ``--cartpole`` (issue 28: 10, 15 and
20), and the POP mpQP1 problems of ``--pop`` (their numbers in the names, pop_mpqp1_NNN; the file of
benchmarks/data/README.md). Each is enumerated once (``solve_mpqp(jobs=--jobs)``, timed), then certified:

- ``old``: the certificate of git revision ``--old-rev`` (default dc0e513, before this change), its
  module read with ``git show`` and imported on the current package, in a forked child stopped after
  ``--old-timeout`` seconds (reported as ``> S``);
- ``new``: today's ``certify_coverage(partition)`` on one thread, and with ``jobs=--jobs`` threads when
  that is more than one (the same report, checked).

Prints one markdown table: regions, facets, enumeration time, old and new times (wall clock; the CPU
time of the new one's thread too), old / new, both verdicts and the new one's LP count. Times are on a
possibly shared machine: compare them within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import multiprocessing
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from empc import MPQP, build_mpqp, load_spec, solve_mpqp  # noqa: E402
from empc.mpqp.coverage import certify_coverage  # noqa: E402

POP_FILE = ROOT / "benchmarks" / "data" / "pop_mpqp1.json"
CARTPOLE_SPEC = ROOT / "examples" / "cartpole_2n.toml"
# POP mpQP1 problems of 10^3 to 2 10^4 regions whose enumeration takes at most ~10 s, and two small ones
DEFAULT_POP = "1,6,12,17,18,19,23,37,49,77,83,86,97"


def old_module(rev):
    """The coverage module of git revision ``rev``, imported against the installed package."""
    text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:empc/mpqp/coverage.py"], check=True,
                          capture_output=True, text=True).stdout
    text = (text.replace("from .. import", "from empc import").replace("from ..blas", "from empc.blas")
            .replace("from .polytope", "from empc.mpqp.polytope").replace("from .qp", "from empc.mpqp.qp")
            .replace("from .kernel", "from empc.mpqp.kernel"))
    path = Path(tempfile.mkdtemp()) / "coverage_old.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("coverage_old", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def problems(cartpole, pop):
    if cartpole:
        spec = load_spec(CARTPOLE_SPEC)
        for Nu in cartpole:
            changed = dataclasses.replace(spec, mpc=dataclasses.replace(spec.mpc, control_horizon=Nu))
            yield f"cartpole_2n Nu={Nu}", build_mpqp(changed)
    if pop:
        data = json.loads(POP_FILE.read_text())
        by_name = {p["name"]: p for p in data["problems"]}
        for number in pop:
            p = by_name[f"pop_mpqp1_{number:03d}"]
            yield p["name"], MPQP(H=p["H"], f=p["f"], F=p["F"], A=p["A"], b=p["b"], B=p["B"], lb=p["lb"],
                                  ub=p["ub"])


_PARTITION = None      # for the forked child of the old certificate


def _old_child(rev, conn):
    module = old_module(rev)
    wall, cpu = time.perf_counter(), time.process_time()
    report = module.certify_coverage(_PARTITION)
    conn.send((time.perf_counter() - wall, time.process_time() - cpu, report))


def run_old(partition, rev, timeout):
    """(wall s, cpu s, report) of the old certificate, or None after the timeout."""
    global _PARTITION
    _PARTITION = partition
    context = multiprocessing.get_context("fork")
    parent, child = context.Pipe(duplex=False)
    process = context.Process(target=_old_child, args=(rev, child))
    process.start()
    child.close()
    result = parent.recv() if parent.poll(timeout) else None
    if result is None:
        process.kill()
    process.join()
    return result


def run_new(partition, jobs=1):
    wall, cpu = time.perf_counter(), time.thread_time()
    report = certify_coverage(partition, jobs=jobs)
    return time.perf_counter() - wall, time.thread_time() - cpu, report


def verdict(report):
    if report["coverage"] == "certified":
        return "certified"
    return f"{report['coverage']} (region {report['region']}, facet {report['facet']})"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cartpole", default="10,15,20", help="control horizons of cartpole_2n ('' for none)")
    parser.add_argument("--pop", default=DEFAULT_POP, help="POP mpQP1 problem numbers ('' for none)")
    parser.add_argument("--jobs", type=int, default=2, help="threads of the enumeration and the new certificate")
    parser.add_argument("--old-timeout", type=float, default=600.0)
    parser.add_argument("--old-rev", default="dc0e513")
    parser.add_argument("--no-old", action="store_true")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    cartpole = [int(x) for x in args.cartpole.split(",") if x]
    pop = [int(x) for x in args.pop.split(",") if x]

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; old = {args.old_rev}, "
          f"timeout {args.old_timeout:g} s; new with 1 and {args.jobs} threads")
    print()
    head = ["problem", "regions", "facets", "enumeration s", "old s", "new s (cpu)", f"new s, {args.jobs} threads",
            "old / new", "old verdict", "new verdict", "new LPs"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    records = []
    for name, problem in problems(cartpole, pop):
        start = time.perf_counter()
        partition = solve_mpqp(problem, jobs=args.jobs)
        enumeration = time.perf_counter() - start
        regions, facets = len(partition.regions), len(partition.regions.e)
        wall, cpu, report = run_new(partition)
        wall_jobs = None
        if args.jobs > 1:
            wall_jobs, _, report_jobs = run_new(partition, args.jobs)
            assert report_jobs == report, (report_jobs, report)
        old = None if args.no_old else run_old(partition, args.old_rev, args.old_timeout)
        old_text = "-" if args.no_old else (f"> {args.old_timeout:g}" if old is None else f"{old[0]:.2f}")
        ratio = "-" if old is None else f"{old[0] / wall:.1f}x"
        if old is None and not args.no_old:
            ratio = f"> {args.old_timeout / wall:.0f}x"
        row = [name, f"{regions:,}", f"{facets:,}", f"{enumeration:.2f}", old_text, f"{wall:.2f} ({cpu:.2f})",
               "-" if wall_jobs is None else f"{wall_jobs:.2f}", ratio,
               "-" if old is None else verdict(old[2]), verdict(report), f"{report['lps']:,}"]
        print("| " + " | ".join(row) + " |", flush=True)
        records.append({"problem": name, "regions": regions, "facets": facets, "enumeration": enumeration,
                        "new_wall": wall, "new_cpu": cpu, "new_wall_jobs": wall_jobs, "new": report,
                        "old_wall": None if old is None else old[0], "old": None if old is None else old[2]})
    if args.json:
        args.json.write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
