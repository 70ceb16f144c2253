"""Enumeration time of empc's mpQP solver against PPOPT's mpQP algorithms, on the same problems.

Run on demand::

    python benchmarks/enumeration.py [--set pop|cartpole|random|all] [--timeout S] [--limit N] [--only I,J]
                                     [--tools empc,ppopt_graph,...] [--samples N] [--json FILE]
                                     [--clock wall|cpu] [--jobs N]

Problem sets: ``pop``, the 100 mpQPs of the POP mpQP1 test set (``--pop FILE``, see
benchmarks/data/README.md); ``cartpole``, ``examples/cartpole_2n.toml`` with control horizons
Nu = 2..8; ``random``, random-plant MPC problems of growing size (the helpers of tests/test_formulation.py).

Every (tool, problem) runs in a forked process of its own, started in a new session so that a timeout
kills it with all its children (PPOPT's parallel pools). Only the enumeration is timed (wall clock, or
with ``--clock cpu`` the child's CPU time, which a loaded machine inflates less), not the imports or
the conversion to the tool's form; PPOPT's ``MPQP_Program`` constructor is timed with it, since it
removes redundant constraints with LPs before the algorithm starts. Before the clock starts, each
tool enumerates a 9-region warm-up problem in its child (:func:`warm_up_problem`), so that one-time
costs of a fresh process are not timed; an enumeration shorter than 1 s is repeated until the runs fill
1 s (at most 100 runs) and their mean is reported, since this machine's CPU clock advances in ticks
of ~10 ms for a child process (a 2 ms enumeration read 0 or 10 ms). An enumeration still running
after ``--timeout`` seconds is stopped (status ``timeout``); a process that does not answer at all is
killed (``killed``), one that raises reports ``error``: all three count as unsolved. ``--jobs N`` runs
empc on N threads (``solve_mpqp(jobs=N)``: the same partition), to be timed on the wall clock (the CPU
clock adds up the threads).

Both partitions then go through the same sampled check, :func:`empc.verify.check.sample_partition` (the online
QP, clarabel, at ``--samples`` uniform theta in the box, the same theta for every tool): PPOPT's critical
regions are wrapped as an empc Partition (rows scaled to unit norm), so both are located by the same code.
A problem counts as solved by a tool only if that check finds no feasibility mismatch and
max |z - z_QP| <= 1e-6 max(1, |z_QP|) (some POP problems have |z| ~ 5e4, where two certified QP answers
differ by 3e-6).

PPOPT runs with free solvers only: LPs with GLPK (through cvxopt), QPs with DAQP. gurobipy, which PPOPT
installs and calls by default, is blocked in this process; PPOPT's full-dimension test of a critical
region (``CriticalRegion.is_full_dimension``, used by its graph and combinatorial algorithms) hard-codes
Gurobi, so it is routed here to the same LP solver. BLAS is limited to one thread for PPOPT, as empc
limits it for itself.

Prints the machine, one markdown table per problem set (time, regions and check per tool, PPOPT's fastest
over empc), a summary per tool (solved within 1 / 10 / 100 s, time ratios, regions per second), the
issue's targets next to the measured values, and the problems empc does not solve or solves slower than
PPOPT's fastest. Times are wall-clock (or CPU) on a shared machine; compare them within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import multiprocessing
import os
import platform
import signal
import sys
import time
from functools import partial
from pathlib import Path
from statistics import median

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from test_formulation import linear_spec, random_plant  # noqa: E402

from empc import MPQP, Partition, Region, build_mpqp, load_spec, solve_mpqp  # noqa: E402
from empc.blas import one_blas_thread  # noqa: E402
from empc.verify.check import sample_partition  # noqa: E402

POP_FILE = ROOT / "benchmarks" / "data" / "pop_mpqp1.json"     # the POP mpQP1 set (data/README.md)
CARTPOLE_SPEC = ROOT / "examples" / "cartpole_2n.toml"
CARTPOLE_HORIZONS = range(2, 9)
RANDOM_MPC = [  # nx, nu, N, Nu, state limit, seed: growing decision vector and parameter count
    (2, 1, 6, 2, 1.5, 10), (2, 1, 8, 4, 1.5, 11), (3, 1, 8, 4, 1.5, 12), (3, 2, 8, 3, 1.5, 13),
    (4, 2, 10, 3, 1.5, 14), (4, 2, 10, 4, 1.5, 15), (5, 2, 12, 4, 1.5, 16), (6, 3, 12, 3, 1.5, 17),
]

PPOPT_ALGORITHMS = ("combinatorial_graph", "graph", "geometric", "combinatorial_parallel", "graph_parallel")
TOOLS = ("empc",) + tuple(f"ppopt_{a}" for a in PPOPT_ALGORITHMS)
DEFAULT_TOOLS = TOOLS[:4]           # the parallel variants compete for the 2 shared cores: opt in
PPOPT_SOLVERS = {"lp": "glpk", "qp": "daqp"}
FASTEST = "ppopt_fastest"           # per problem, the fastest PPOPT algorithm among those that solve it

BUDGETS = (1.0, 10.0, 100.0)        # s, for "solved within"
MAX_ERROR = 1e-6                    # max |z - z_QP| / max(1, |z_QP|) of a solved problem
REPEAT_BUDGET = 1.0                 # s: enumerations shorter than this are repeated to fill it ...
MAX_RUNS = 100                      # ... up to this many times, and their mean time reported
START_GRACE = 60.0                  # s a child may take beyond the timeout to report its enumeration
CHECK_GRACE = 300.0                 # s it may then take for the sampled check

# The targets: (fraction of POP solved, within budget) and the PPOPT/empc time ratios.
POP_TARGETS = ((0.90, 10.0), (0.97, 100.0))
MEDIAN_RATIO_TARGET = 10.0
WORST_RATIO_TARGET = 1.0


# --------------------------------------------------------------------------------------------------
# Problem sets: (label, MPQP) in a fixed order

def pop_problems(path=POP_FILE):
    """The POP mpQP1 problems as empc MPQPs, labelled by their index in the file."""
    data = json.loads(Path(path).read_text())
    for i, p in enumerate(data["problems"]):
        yield f"{i} ({p['name']})", MPQP(H=p["H"], f=p["f"], F=p["F"], A=p["A"], b=p["b"], B=p["B"],
                                         lb=p["lb"], ub=p["ub"])


def cartpole_problems():
    spec = load_spec(CARTPOLE_SPEC)
    for Nu in CARTPOLE_HORIZONS:
        changed = dataclasses.replace(spec, mpc=dataclasses.replace(spec.mpc, control_horizon=Nu))
        yield f"cartpole_2n Nu={Nu}", build_mpqp(changed)


def random_problems():
    for nx, nu, N, Nu, x_limit, seed in RANDOM_MPC:
        A, B = random_plant(nx, nu, seed)
        spec = linear_spec(A, B, N=N, Nu=Nu, u_limit=1.0, x_limit=x_limit, box=2.0)
        yield f"MPC nx={nx} nu={nu} N={N} Nu={Nu} seed={seed}", build_mpqp(spec)


# --------------------------------------------------------------------------------------------------
# PPOPT: conversion, routing to free solvers, and its solution as an empc Partition

def import_ppopt():
    """Import PPOPT with gurobipy blocked and its region full-dimension test routed to the free LP solver."""
    sys.modules["gurobipy"] = None          # any Gurobi call now fails instead of using Gurobi
    import ppopt.critical_region
    from ppopt.utils.chebyshev_ball import chebyshev_ball
    ppopt.critical_region.chebyshev_ball = partial(chebyshev_ball, deterministic_solver=PPOPT_SOLVERS["lp"])


def ppopt_program(problem):
    """The MPQP in PPOPT's form: min 1/2 x'Qx + (c + H theta)'x s.t. A x <= b + F theta, A_t theta <= b_t."""
    from ppopt.mpqp_program import MPQP_Program
    from ppopt.solver import Solver

    eye = np.eye(problem.n_theta)
    return MPQP_Program(A=np.array(problem.A), b=problem.b.reshape(-1, 1), c=problem.f.reshape(-1, 1),
                        H=np.array(problem.F), Q=np.array(problem.H), A_t=np.vstack([eye, -eye]),
                        b_t=np.concatenate([problem.ub, -problem.lb]).reshape(-1, 1), F=np.array(problem.B),
                        solver=Solver(dict(PPOPT_SOLVERS)))


def ppopt_partition(problem, solution):
    """PPOPT's critical regions as an empc Partition, for :func:`sample_partition`, which uses only
    ``locate`` and the laws: no neighbours (none across each facet), centres or active sets (PPOPT numbers
    the constraints of its reduced program), and the box stands in for the feasible set (not checked)."""
    n = problem.n_theta
    regions = []
    for cr in solution.critical_regions:
        E, e = np.asarray(cr.E, float), np.asarray(cr.f, float).reshape(-1)
        norms = np.linalg.norm(E, axis=1)
        keep = norms > 0
        regions.append(Region(E=E[keep] / norms[keep, None], e=e[keep] / norms[keep],
                              K=np.asarray(cr.A, float), k=np.asarray(cr.b, float).reshape(-1),
                              active=(), neighbours=((),) * int(keep.sum()),
                              center=np.full(n, np.nan), radius=float("nan")))
    box = (np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([problem.ub, -problem.lb]))
    return Partition(problem, regions, feasible_set=box)


#: empc's region budget here: the timeout bounds the enumeration, not the default max_regions = 100,000
#: (pop_mpqp1_002 and _024 have more than that and reach it within 100 s).
MAX_REGIONS = 10_000_000


def enumerate_with(tool, problem, jobs=1):
    """One tool's enumeration, the call the benchmark times: an empc Partition (on ``jobs`` threads) or a
    PPOPT Solution."""
    if tool == "empc":
        return solve_mpqp(problem, max_regions=MAX_REGIONS, jobs=jobs)
    from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp as ppopt_solve

    with one_blas_thread():
        solution = ppopt_solve(ppopt_program(problem), getattr(mpqp_algorithm, tool.removeprefix("ppopt_")))
    return solution


# --------------------------------------------------------------------------------------------------
# One (tool, problem) in a child process

class _Timeout(BaseException):
    """Raised in the child by SIGALRM; a BaseException so that no ``except Exception`` swallows it."""


def _alarm(signum, frame):
    raise _Timeout


#: --clock: (interval timer, its signal, the clock that times the enumeration)
CLOCKS = {"wall": (signal.ITIMER_REAL, signal.SIGALRM, time.perf_counter),
          "cpu": (signal.ITIMER_PROF, signal.SIGPROF, time.process_time)}


def warm_up_problem():
    """A 2-parameter mpQP with 9 regions (z = -theta clipped to [-1, 1]^2), enumerated by each tool in
    its child before the clock starts: the first call in a fresh process pays one-time costs (pages the
    fork shares are copied as they are touched, solvers and libraries initialise) that are no part of
    either tool's enumeration, and on the smallest problems they are most of the time."""
    eye = np.eye(2)
    return MPQP(H=eye, f=np.zeros(2), F=eye, A=np.vstack([eye, -eye]), b=np.ones(4), B=np.zeros((4, 2)),
                lb=-2 * np.ones(2), ub=2 * np.ones(2))


def _child(tool, problem, timeout, samples, conn, clock, jobs):
    os.setsid()                             # its own process group: the parent kills it with its children
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)   # PPOPT prints progress on stdout, into the tables
    timer, alarm, now = CLOCKS[clock]
    signal.signal(alarm, _alarm)
    try:
        enumerate_with(tool, warm_up_problem(), jobs)
        start = now()
        signal.setitimer(timer, timeout)
        result = enumerate_with(tool, problem, jobs)
        runs = 1                            # a short enumeration is repeated: its mean is timed
        while runs < MAX_RUNS and (now() - start) * (runs + 1) / runs < min(REPEAT_BUDGET, 0.5 * timeout):
            enumerate_with(tool, problem, jobs)
            runs += 1
        signal.setitimer(timer, 0)
        elapsed = (now() - start) / runs
        partition = result if tool == "empc" else ppopt_partition(problem, result)
        conn.send({"status": "done", "time": elapsed, "regions": len(partition)})
        check = sample_partition(partition, samples, feasible_set=tool == "empc")    # PPOPT gives no Theta_f
        conn.send({"feasible": check["feasible"], "mismatches": check["mismatches"],
                   "max_error": check["max_relative_error"]})
    except _Timeout:
        conn.send({"status": "timeout", "time": timeout})
    except Exception as exc:                # any failure of a tool is a result: unsolved, with its reason
        signal.setitimer(timer, 0)
        conn.send({"status": "error", "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:120]})
    finally:
        conn.close()


def run_one(tool, problem, timeout, samples, clock="wall", jobs=1):
    """Enumerate ``problem`` with ``tool`` in a forked child with a ``timeout`` (s) on ``clock``
    (:data:`CLOCKS`), empc on ``jobs`` threads.

    Returns a dict: status (done, timeout, error, killed), time (s, the enumeration alone), regions,
    feasible, mismatches, max_error (the sampled check, relative to max(1, |z_QP|)), solved (done, checked, 0 mismatches, error
    <= :data:`MAX_ERROR`), error (a failure's message).
    """
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_child, args=(tool, problem, timeout, samples, sender, clock, jobs))
    child.start()
    sender.close()
    record = {"status": "killed", "time": None, "regions": None}
    wait = (timeout if clock == "wall" else 3 * timeout) + START_GRACE   # CPU time runs slower on a busy machine
    try:
        while receiver.poll(wait):
            record.update(receiver.recv())
            if record["status"] != "done" or "mismatches" in record:
                break
            wait = CHECK_GRACE
    except EOFError:                        # the child died without a word
        record["error"] = "the process ended without a result"
    finally:
        try:
            os.killpg(child.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        child.join()
        receiver.close()
    record["solved"] = bool(record["status"] == "done" and record.get("mismatches") == 0
                            and record["max_error"] <= MAX_ERROR)
    return record


# --------------------------------------------------------------------------------------------------
# Tables

def machine():
    cpuinfo = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    model = next((line.split(":", 1)[1].strip() for line in cpuinfo.splitlines()
                  if line.startswith("model name")), platform.processor() or "unknown cpu")
    return f"{model}, {len(os.sched_getaffinity(0))} cores available ({os.cpu_count()} online)"


def versions(tools):
    names = ["empc", "numpy", "scipy", "highspy", "clarabel"]
    if any(t.startswith("ppopt") for t in tools):
        names += ["ppopt", "cvxopt", "daqp"]
    return ", ".join(f"{n} {importlib.metadata.version(n)}" for n in names)


def cell(record):
    if record["status"] == "error":
        return "error: " + record["error"][:60].replace("|", "/")
    if record["status"] != "done":
        return record["status"]
    text = f"{record['time']:.3g} s, {record['regions']}"
    if "mismatches" not in record:
        return text + ", unchecked"
    if record["solved"]:
        return text + " ok"
    return text + f" FAIL ({record['mismatches']} mism., err {record['max_error']:.1e})"


def fastest_ppopt(records):
    """The fastest solving PPOPT record of one problem, or None."""
    solved = [r for tool, r in records.items() if tool.startswith("ppopt") and r["solved"]]
    return min(solved, key=lambda r: r["time"]) if solved else None


def problem_table(rows, tools):
    ppopt = [t for t in tools if t.startswith("ppopt")]
    head = ["problem", "n_z", "m", "n_theta", *tools]
    if ppopt and "empc" in tools:
        head += ["regions agree", "fastest PPOPT / empc"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        records = row["records"]
        cells = [row["label"], str(row["n_z"]), str(row["m"]), str(row["n_theta"]),
                 *(cell(records[t]) for t in tools)]
        if ppopt and "empc" in tools:
            done = [t for t in ppopt if records[t]["status"] == "done"]
            if records["empc"]["status"] != "done" or not done:
                cells.append("-")
            else:
                cells.append("yes" if all(records[t]["regions"] == records["empc"]["regions"] for t in done)
                             else "no")
            best = fastest_ppopt(records)
            cells.append(f"{best['time'] / records['empc']['time']:.3g}"
                         if best and records["empc"]["solved"] else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def with_fastest(rows, tools):
    """Per problem, the records of ``tools`` and of :data:`FASTEST` (when PPOPT tools ran)."""
    for row in rows:
        records = {t: row["records"][t] for t in tools}
        if any(t.startswith("ppopt") for t in tools):
            best = fastest_ppopt(row["records"])
            records[FASTEST] = best or {"status": "none", "solved": False, "time": None, "regions": None}
        yield records


def summarise(rows, tools, timeout):
    """Per tool: solved fractions within each budget, PPOPT/empc ratios, regions per second."""
    table = list(with_fastest(rows, tools))
    summary = {}
    for tool in table[0] if table else ():
        solved = [r[tool] for r in table if r[tool]["solved"]]
        within = {b: (sum(x["time"] <= b for x in solved) / len(table) if b <= timeout else None)
                  for b in BUDGETS}
        both = [r for r in table if tool != "empc" and "empc" in r and r[tool]["solved"] and r["empc"]["solved"]]
        ratios = [r[tool]["time"] / r["empc"]["time"] for r in both]
        total = sum(x["time"] for x in solved)
        summary[tool] = {"solved": len(solved), "problems": len(table), "within": within,
                         "median_ratio": median(ratios) if ratios else None,
                         "worst_ratio": min(ratios) if ratios else None, "ratios": len(ratios),
                         "same_regions": sum(r[tool]["regions"] == r["empc"]["regions"] for r in both),
                         "only_this": sum(r[tool]["solved"] and not r["empc"]["solved"] for r in table
                                          if tool != "empc" and "empc" in r),
                         "regions_per_second": sum(x["regions"] for x in solved) / total if total else None}
    return summary


def summary_table(summary, timeout):
    budgets = " | ".join(f"solved <= {b:g} s" for b in BUDGETS)
    lines = [f"| tool | {budgets} | median PPOPT/empc | worst (min) PPOPT/empc | problems both solve "
             f"| same regions as empc | solved, empc not | regions / s |", "|" + "---|" * (len(BUDGETS) + 7)]
    for tool, s in summary.items():
        fractions = " | ".join("n/a (timeout)" if s["within"][b] is None else f"{100 * s['within'][b]:.0f} %"
                               for b in BUDGETS)
        ratio = (lambda x: "-" if x is None else f"{x:.3g}")
        rate = "-" if s["regions_per_second"] is None else f"{s['regions_per_second']:.0f}"
        counts = (" | ".join(str(s[k]) for k in ("ratios", "same_regions", "only_this")) if tool != "empc"
                  else "- | - | -")
        lines.append(f"| {tool} | {fractions} | {ratio(s['median_ratio'])} | {ratio(s['worst_ratio'])} "
                     f"| {counts} | {rate} |")
    return "\n".join(lines)


def targets_table(set_name, summary):
    lines = ["| target | measured | met |", "|---|---|---|"]
    empc = summary.get("empc")
    if empc and set_name == "pop":
        for fraction, budget in POP_TARGETS:
            got = empc["within"][budget]
            lines.append(f"| empc solves >= {100 * fraction:.0f} % of POP mpQP1 within {budget:g} s "
                         f"| {'not measured (timeout below budget)' if got is None else f'{100 * got:.0f} %'} "
                         f"| {'-' if got is None else ('yes' if got >= fraction else 'no')} |")
    best = summary.get(FASTEST)
    if empc and best:
        m, w = best["median_ratio"], best["worst_ratio"]
        lines.append(f"| empc >= {MEDIAN_RATIO_TARGET:g}x faster than PPOPT's fastest (median ratio) "
                     f"| {'-' if m is None else f'{m:.3g}x'} "
                     f"| {'-' if m is None else ('yes' if m >= MEDIAN_RATIO_TARGET else 'no')} |")
        met = (w is None or w >= WORST_RATIO_TARGET) and best["only_this"] == 0
        lines.append(f"| empc never slower than PPOPT's fastest (worst ratio >= {WORST_RATIO_TARGET:g}, and no "
                     f"problem solved by PPOPT only) | {'-' if w is None else f'{w:.3g}x'}; "
                     f"{best['only_this']} solved by PPOPT only | {'yes' if met else 'no'} |")
    return "\n".join(lines)


def empc_problems(rows):
    """Problems empc does not solve, or solves slower than PPOPT's fastest (which may not solve them)."""
    lines = ["| problem | n_z | m | n_theta | empc | fastest PPOPT (algorithm) |", "|---|---|---|---|---|---|"]
    for row in rows:
        records = row["records"]
        empc, best = records["empc"], fastest_ppopt(records)
        slower = best is not None and empc["solved"] and best["time"] < empc["time"]
        if not empc["solved"] or slower:
            name = next(t for t, r in records.items() if r is best) if best else None
            ran = any(t.startswith("ppopt") for t in records)
            ppopt = (f"{cell(best)} ({name.removeprefix('ppopt_')})" if best
                     else "none solves it" if ran else "not run")
            lines.append(f"| {row['label']} | {row['n_z']} | {row['m']} | {row['n_theta']} | {cell(empc)} "
                         f"| {ppopt} |")
    return "\n".join(lines) if len(lines) > 2 else "none"


# --------------------------------------------------------------------------------------------------

SETS = {"pop": pop_problems, "cartpole": cartpole_problems, "random": random_problems}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", choices=[*SETS, "all"], default="all")
    parser.add_argument("--timeout", type=float, default=100.0, help="s per tool and problem")
    parser.add_argument("--limit", type=int, help="only the first N problems of each set")
    parser.add_argument("--only", type=lambda text: {int(i) for i in text.split(",")},
                        help="only these problems of each set (comma-separated indices, as in the tables)")
    parser.add_argument("--tools", default=",".join(DEFAULT_TOOLS),
                        help=f"comma-separated, from {', '.join(TOOLS)}")
    parser.add_argument("--samples", type=int, default=500, help="theta of the sampled check")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="time (and time out) the enumeration on the wall clock or the child's CPU time")
    parser.add_argument("--jobs", type=int, default=1,
                        help="empc's threads (solve_mpqp(jobs=)); time them on the wall clock")
    parser.add_argument("--pop", type=Path, default=POP_FILE, help="the POP mpQP1 JSON file")
    parser.add_argument("--json", type=Path, help="also write every record to this file")
    args = parser.parse_args()
    tools = args.tools.split(",")
    unknown = sorted(set(tools) - set(TOOLS))
    if unknown:
        parser.error(f"unknown tools {unknown}; choose from {', '.join(TOOLS)}")
    if any(t.startswith("ppopt") for t in tools):
        import_ppopt()                      # once here: the forked children inherit it, untimed
    sets = list(SETS) if args.set == "all" else [args.set]

    print(f"# mpQP enumeration: {', '.join(tools)}\n")
    print(f"- machine: {machine()}; load average {os.getloadavg()[0]:.2f} at start")
    print(f"- {versions(tools)}; Python {platform.python_version()}")
    print(f"- empc on {args.jobs} thread{'s' if args.jobs > 1 else ''} (--jobs)")
    print(f"- timeout {args.timeout:g} s ({args.clock} clock) per tool and problem; sampled check at {args.samples} theta, "
          f"solved = 0 mismatches and max |z - z_QP| <= {MAX_ERROR:g} max(1, |z_QP|)")
    if any(t.startswith("ppopt") for t in tools):
        print(f"- PPOPT solvers {PPOPT_SOLVERS} (gurobipy blocked; region full-dimension LPs routed to "
              f"{PPOPT_SOLVERS['lp']}); {FASTEST} = per problem the fastest PPOPT algorithm run that solves it")
    results = {}
    for set_name in sets:
        problems = SETS[set_name](args.pop) if set_name == "pop" else SETS[set_name]()
        rows = []
        print(f"\n## {set_name}\n", flush=True)
        for i, (label, problem) in enumerate(problems):
            if args.limit is not None and i >= args.limit:
                break
            if args.only is not None and i not in args.only:
                continue
            records = {tool: run_one(tool, problem, args.timeout, args.samples, args.clock, args.jobs)
                       for tool in tools}
            rows.append({"label": label, "n_z": problem.n_z, "m": problem.n_constraints,
                         "n_theta": problem.n_theta, "records": records})
            print(f"  {label}: " + "; ".join(f"{t} {cell(r)}" for t, r in records.items()),
                  file=sys.stderr, flush=True)
        summary = summarise(rows, tools, args.timeout)
        print(problem_table(rows, tools) + "\n")
        print(summary_table(summary, args.timeout) + "\n")
        print(targets_table(set_name, summary) + "\n")
        if "empc" in tools:
            print("empc unsolved, or slower than PPOPT's fastest:\n")
            print(empc_problems(rows), flush=True)
        results[set_name] = {"rows": rows, "summary": {t: {**s, "within": {str(b): v for b, v in s["within"].items()}}
                                                       for t, s in summary.items()}}
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), "tools": tools, "timeout": args.timeout,
                                         "clock": args.clock, "samples": args.samples, "sets": results},
                                        indent=1))


if __name__ == "__main__":
    main()
