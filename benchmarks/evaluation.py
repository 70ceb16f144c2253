"""Evaluation time of the committed cart-pole controllers against online QP solvers on the same QP, and
tree sizes and C times of larger cart-pole partitions.

Run on demand: ``python benchmarks/evaluation.py [--seed S] [--horizons H ...]``. For each controller in
``generated/`` (cartpole_2n, cartpole_1n), one pool of theta is drawn uniform in the manifest's parameter
box with a fixed seed, and every method runs on (a prefix of) that same pool:

- the generated C, included by a small harness compiled with the project's ``C_FLAGS`` (-O2) into a
  temporary folder: 10^6 evaluations cycling over the pool, timed with ``clock_gettime(CLOCK_MONOTONIC)``
  inside C, best of 5 repeats; also over 10^6 distinct theta (a pool of 10^4 repeats often enough for
  the branch predictor to learn part of the walks). Each run also times the parts alone (tree walk,
  law, Theta_f test), the harness loop alone, and the bound kernel: depth rows of the node table tested
  against each theta, depth x (n_theta + 1) multiply-adds without branches, the arithmetic of the
  deepest walk at the machine's throughput (with lattice leaves: the rows of the worst walk and its
  leaf's laws beyond one, ``bound_rows``);
- the generated Python ``evaluate(theta)``, 10^4 calls (best of 3 repeats);
- the online QP of the same spec (``build_mpqp``), 500 calls each (best of 3 repeats), each solver
  called as a user would through its Python API: clarabel direct (a ``DefaultSolver`` per call on the
  condensed QP, as ``empc/mpqp/qp.py`` but without its tight tolerances and polishing), cvxpy + clarabel
  (a Parameter-based problem built once), DAQP (``daqp.solve``), OSQP (set up once, ``update`` of q and u
  per theta, warm start off); clarabel and OSQP also with tight tolerances, since at their defaults the
  ill-conditioned H (cond ~5e5) leaves u0 inaccurate. OSQP's adaptive rho carries over from one solve to
  the next, so its errors vary a little from run to run.

Prints one markdown table per controller: time per evaluation, ratio to the generated C and the largest
|u - u_C| on theta inside Theta_f (``--skip-controllers`` leaves them out). Then one row per control
horizon of cartpole_2n's spec (``--horizons``, default 5 .. 9, 99 .. 993 regions; horizon 10 has 1615,
whose tree takes long): regions, laws, enumeration and tree build time, depth, nodes, lattice leaves,
table bytes against nodes x (n_theta + 1) + laws x n_u x (n_theta + 1) doubles, C time against the bound
kernel. Then one row per POP mpQP1 problem (``--pop``, default pop_mpqp1_013 and pop_mpqp1_041, 391 and
523 regions) for the law u0 = z_1: the same tree columns, the worst-case multiply-adds, and the walk with
its leaf's law timed in Python (``Tree.u0``), since without a spec there is no generated C. Larger builds
are long (horizon 9: 5 min of CPU; pop_mpqp1_012, 1047 regions: 47 s): ``--pop`` with no names skips
these rows. ``--random N_Z,M,N_THETA,SEED ...`` adds such rows for random mpQPs of the test suite's
generator (``tests/test_mpqp.py``), e.g. 10,60,3,1 / 14,120,3,2 / 16,160,3,4 for 12,304 / 51,093 / 99,208
regions in 3 parameters. Partitions are cached
in ``benchmarks/.cache/`` (gitignored), keyed by the spec (or the problem's matrices) and the
enumerator's sources. Tree build times are CPU seconds (numpy on one thread), the others wall-clock on
this machine; compare them within one run. With ``--jobs N`` each larger tree is built a second time by N
worker processes (``build_tree(..., jobs=N)``, as ``empc compile`` does on all cores), its wall time
beside the first build's CPU time, and the two trees must be bitwise the same.
"""

from __future__ import annotations

import argparse
import copy
import functools
import hashlib
import pickle
import subprocess
import sys
import tempfile
import time
import timeit
import tomllib
from pathlib import Path

import clarabel
import cvxpy as cp
import daqp
import numpy as np
import osqp
from scipy import sparse
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from empc import build_mpqp, load_spec, solve_mpqp  # noqa: E402
from empc.codegen.manifest import spec_sha256
from empc.codegen.render import render  # noqa: E402
from empc.plant.estimator import kalman_filter  # noqa: E402
from empc.spec import spec_from_dict  # noqa: E402
from empc.tree import build_tree  # noqa: E402
from empc.codegen.output import read_manifest  # noqa: E402
from empc.verify.check import C_FLAGS, find_compiler, import_generated  # noqa: E402
from enumeration import pop_problems  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))
from test_mpqp import random_mpqp  # noqa: E402

CONTROLLERS = ("cartpole_2n", "cartpole_1n")
POOL = 10_000               # theta drawn per controller; the Python evaluate uses all of them
C_EVALUATIONS = 1_000_000   # C evaluations per repeat, cycling over the pool
C_REPEATS = 5
PYTHON_REPEATS = 3
ONLINE_CALLS = 500          # calls per online solver and repeat, on the pool's first theta
ONLINE_REPEATS = 3
DAQP_INF = 1e30             # DAQP's "no lower bound"
# Tight tolerances, for rows whose accuracy matches the explicit law's: H is ill-conditioned (cond ~5e5),
# so the solvers' default tolerances leave errors up to ~1e-2 (clarabel) and ~1 (OSQP) in u0.
CLARABEL_TIGHT = 1e-10      # tol_gap_abs, tol_gap_rel and tol_feas, as empc/mpqp/qp.py
OSQP_TIGHT = 1e-7           # eps_abs and eps_rel

# The harness includes the generated .c (so its static tables and helpers are visible to the compiler
# exactly as in a user's build). Arguments: theta file (n * N_THETA doubles), n, evaluations, repeats,
# u file (the first pass's u, n * N_U doubles). Each repeat runs the evaluations cycling over the pool
# for: the whole evaluate; its parts alone (the tree walk, the leaf's law at a precomputed leaf, the
# Theta_f test); the bound kernel, {bound_rows} rows of the node table tested against every theta
# ({bound_rows} x (N_THETA + 1) multiply-adds with no branch and no dependence between rows: the
# arithmetic of the deepest walk at the machine's throughput; with lattice leaves the walk to one and
# its pieces beyond one law); the loop alone (reading theta, the checksum). Prints the best ns per
# evaluation of each, then a checksum.
HARNESS = r"""#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "{name}.c"

#define N_THETA {prefix}_N_THETA
#define N_U {prefix}_N_U
#define N_NODES {prefix}_N_NODES
#define KINDS 6

static double seconds(void)
{{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}}

static double run(int kind, const double *theta, const int *leaf, long n, long evaluations)
{{
    double u[N_U], checksum = 0.0;
    long i, j;
    int k;
    for (i = 0, j = 0; i < evaluations; ++i) {{
        const double *t = &theta[j * N_THETA];
        switch (kind) {{
        case 0:
            checksum += {name}_evaluate(t, u);
            checksum += u[0];
            break;
        case 1:
            checksum += {name}_locate(t);
            break;
        case 2:
            for (k = 0; k < N_U; ++k) {{
                const int row = leaf[j] * N_U + k;
                checksum += {law};
            }}
            break;
        case 3:
            checksum += outside(t);
            break;
        case 4:
            for (k = 0; k < {bound_rows}; ++k) {{
                checksum += dot(&node_a[(k % N_NODES) * N_THETA], t, N_THETA) <= node_b[k % N_NODES];
            }}
            break;
        default:
            checksum += t[0];
        }}
        if (++j == n) {{
            j = 0;
        }}
    }}
    return checksum;
}}

int main(int argc, char **argv)
{{
    long n, evaluations, repeats, i, r;
    int kind, *leaf;
    double *theta, *u_all, best[KINDS], checksum = 0.0;
    FILE *f;
    if (argc != 6) {{
        fprintf(stderr, "usage: %s theta.bin n evaluations repeats u.bin\n", argv[0]);
        return 2;
    }}
    n = atol(argv[2]);
    evaluations = atol(argv[3]);
    repeats = atol(argv[4]);
    theta = malloc((size_t)n * N_THETA * sizeof *theta);
    u_all = malloc((size_t)n * N_U * sizeof *u_all);
    leaf = malloc((size_t)n * sizeof *leaf);
    if (n <= 0 || theta == NULL || u_all == NULL || leaf == NULL) {{
        fprintf(stderr, "bad n or out of memory\n");
        return 2;
    }}
    f = fopen(argv[1], "rb");
    if (f == NULL || fread(theta, sizeof *theta, (size_t)n * N_THETA, f) != (size_t)n * N_THETA) {{
        fprintf(stderr, "cannot read %s\n", argv[1]);
        return 2;
    }}
    fclose(f);
    for (i = 0; i < n; ++i) {{
        {name}_evaluate(&theta[i * N_THETA], &u_all[i * N_U]);
        leaf[i] = {name}_locate(&theta[i * N_THETA]);
    }}
    for (kind = 0; kind < KINDS; ++kind) {{
        best[kind] = -1.0;
    }}
    for (r = 0; r < repeats; ++r) {{
        for (kind = 0; kind < KINDS; ++kind) {{
            double start = seconds(), elapsed;
            checksum += run(kind, theta, leaf, n, evaluations);
            elapsed = seconds() - start;
            if (best[kind] < 0.0 || elapsed < best[kind]) {{
                best[kind] = elapsed;
            }}
        }}
    }}
    f = fopen(argv[5], "wb");
    if (f == NULL || fwrite(u_all, sizeof *u_all, (size_t)n * N_U, f) != (size_t)n * N_U || fclose(f) != 0) {{
        fprintf(stderr, "cannot write %s\n", argv[5]);
        return 2;
    }}
    for (kind = 0; kind < KINDS; ++kind) {{
        printf("%.6f ", 1e9 * best[kind] / (double)evaluations);
    }}
    printf("%.17g\n", checksum);
    free(theta);
    free(u_all);
    free(leaf);
    return 0;
}}
"""
PARTS = ("evaluate", "walk", "law", "Theta_f", "bound", "loop")


def _run(command):
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"{command[0]} failed (status {result.returncode}): {result.stderr.strip()}")
    return result.stdout


def compile_harness(folder, name, build_dir, bound_rows, lattices=False):
    """The harness binary for the generated C in ``folder``, whose bound kernel tests ``bound_rows`` rows
    (``bound_rows(tree)``); ``lattices``: the tree has lattice leaves."""
    build_dir = Path(build_dir)
    source, binary = build_dir / f"bench_{name}.c", build_dir / f"bench_{name}"
    prefix = name.upper()
    law = "dot(&law_f[row * N_THETA], t, N_THETA) + law_g[row]"
    if lattices:
        law = f"(leaf[j] >= {prefix}_N_LAWS ? lattice(leaf[j] - {prefix}_N_LAWS, k, t) : {law})"
    source.write_text(HARNESS.format(name=name, prefix=prefix, law=law, bound_rows=bound_rows), encoding="utf-8")
    _run([find_compiler(), *C_FLAGS, "-I", str(folder), "-o", str(binary), str(source), "-lm"])
    return binary


def bound_rows(tree):
    """Rows of the bound kernel: the worst walk and law's rows beyond one law (the depth without lattice
    leaves)."""
    return tree.worst_rows - tree.nu


def time_c(binary, thetas, nu, build_dir, evaluations=C_EVALUATIONS):
    """({part: ns per evaluation}, u of every theta) of the generated C, measured inside the harness."""
    build_dir = Path(build_dir)
    theta_file, u_file = build_dir / f"{binary.name}_theta.bin", build_dir / f"{binary.name}_u.bin"
    np.ascontiguousarray(thetas, dtype=np.float64).tofile(theta_file)
    out = _run([str(binary), str(theta_file), str(len(thetas)), str(evaluations), str(C_REPEATS), str(u_file)])
    ns = dict(zip(PARTS, map(float, out.split()[:len(PARTS)])))
    return ns, np.fromfile(u_file, dtype=np.float64).reshape(len(thetas), nu)


def time_python(module, thetas):
    """(seconds per call, u of every theta) of the generated Python ``evaluate``."""
    rows = [[float(t) for t in theta] for theta in thetas]
    evaluate = module.evaluate

    def loop():
        for row in rows:
            evaluate(row)

    best = min(timeit.repeat(loop, number=1, repeat=PYTHON_REPEATS))
    return best / len(rows), np.array([evaluate(row)[0] for row in rows])


# Online solvers: each factory takes the MPQP and returns solve(theta) -> z (None when it does not solve).

def clarabel_direct(problem, tol=None):
    P = sparse.triu(sparse.csc_matrix(problem.H), format="csc")
    A = sparse.csc_matrix(problem.A)
    cones = [clarabel.NonnegativeConeT(problem.n_constraints)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    if tol is not None:
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol

    def solve(theta):
        q = problem.f + problem.F @ theta
        b = problem.b + problem.B @ theta
        sol = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
        return np.asarray(sol.x) if str(sol.status) == "Solved" else None

    return solve


def cvxpy_clarabel(problem):
    z = cp.Variable(problem.n_z)
    theta_p = cp.Parameter(problem.n_theta)
    objective = 0.5 * cp.quad_form(z, cp.psd_wrap(problem.H)) + (problem.f + problem.F @ theta_p) @ z
    qp = cp.Problem(cp.Minimize(objective), [problem.A @ z <= problem.b + problem.B @ theta_p])
    if not qp.is_dpp():
        raise RuntimeError("the cvxpy problem is not DPP: each solve would recompile it")

    def solve(theta):
        theta_p.value = theta
        qp.solve(solver=cp.CLARABEL)
        return z.value if qp.status == cp.OPTIMAL else None

    return solve


def daqp_solve(problem):
    H = np.array(problem.H, dtype=float)     # writable copies: daqp.solve refuses read-only buffers
    A = np.array(problem.A, dtype=float)
    lower = np.full(problem.n_constraints, -DAQP_INF)
    sense = np.zeros(problem.n_constraints, dtype=np.int32)

    def solve(theta):
        z, _, flag, _ = daqp.solve(H, problem.f + problem.F @ theta, A, problem.b + problem.B @ theta,
                                   lower, sense)
        return np.asarray(z) if flag >= 1 else None

    return solve


def osqp_solve(problem, tol=None):
    solver = osqp.OSQP()
    lower = np.full(problem.n_constraints, -np.inf)
    tolerances = {} if tol is None else {"eps_abs": tol, "eps_rel": tol}
    solver.setup(sparse.triu(sparse.csc_matrix(problem.H), format="csc"), problem.f.copy(),
                 sparse.csc_matrix(problem.A), lower, problem.b.copy(), verbose=False, warm_starting=False,
                 **tolerances)

    def solve(theta):
        solver.update(q=problem.f + problem.F @ theta, u=problem.b + problem.B @ theta)
        res = solver.solve()
        return np.asarray(res.x) if res.info.status == "solved" else None

    return solve


ONLINE = (("clarabel direct", clarabel_direct),
          (f"clarabel direct, tolerances {CLARABEL_TIGHT:g}",
           functools.partial(clarabel_direct, tol=CLARABEL_TIGHT)),
          ("cvxpy + clarabel", cvxpy_clarabel),
          ("DAQP", daqp_solve),
          ("OSQP", osqp_solve),
          (f"OSQP, eps_abs = eps_rel = {OSQP_TIGHT:g}", functools.partial(osqp_solve, tol=OSQP_TIGHT)))


def time_online(problem, factory, thetas):
    """(seconds per call, u of every theta, NaN where the solver failed) of one online solver."""
    solve = factory(problem)
    solve(thetas[0])                # warm-up: imports, cvxpy's first canonicalisation
    zs = []

    def loop():
        zs[:] = [solve(theta) for theta in thetas]

    elapsed = min(timeit.repeat(loop, number=1, repeat=ONLINE_REPEATS))
    u = np.array([problem.u0(z, theta) if z is not None else np.full(problem.u0_from_z.shape[0], np.nan)
                  for z, theta in zip(zs, thetas)])
    return elapsed / len(thetas), u


def _time(seconds):
    if seconds < 1e-6:
        return f"{seconds * 1e9:.1f} ns"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.2f} us"
    return f"{seconds * 1e3:.3f} ms"


def _error(u, u_c, inside):
    """The largest |u - u_C| over theta inside Theta_f, and the number of failed solves there."""
    d = np.abs(u[inside] - u_c[inside])
    failed = int(np.sum(np.any(np.isnan(d), axis=1)))
    finite = d[~np.any(np.isnan(d), axis=1)]
    text = f"{finite.max():.1e}" if finite.size else "-"
    return text + (f" ({failed} failed)" if failed else "")


def _c_line(ns, depth, n_theta):
    bound = depth * (n_theta + 1)
    return (f"evaluate {ns['evaluate']:.1f} ns = walk {ns['walk']:.1f} + law {ns['law']:.1f} + Theta_f "
            f"{ns['Theta_f']:.1f} (each alone; harness loop {ns['loop']:.1f}); bound kernel ({bound} "
            f"multiply-adds) {ns['bound']:.1f} ns, evaluate / bound = {ns['evaluate'] / ns['bound']:.2f}")


def _formula_bytes(tree_stats, n_theta, nu, real_size=8):
    """Bytes of nodes x (n_theta + 1) + laws x n_u x (n_theta + 1) reals (the issue's memory yardstick)."""
    return real_size * (tree_stats["nodes"] + tree_stats["laws"] * nu) * (n_theta + 1)


def benchmark(name, seed, build_dir):
    folder = ROOT / "generated" / name
    manifest = read_manifest(folder)
    spec = load_spec(ROOT / "examples" / f"{name}.toml")
    if spec_sha256(spec) != manifest["spec_sha256"]:
        raise RuntimeError(f"examples/{name}.toml does not match generated/{name} (regenerate it)")
    problem = build_mpqp(spec)
    module = import_generated(folder / f"{name}.py")
    lo = np.array([t["min"] for t in manifest["theta"]])
    hi = np.array([t["max"] for t in manifest["theta"]])
    n_theta, nu = len(lo), len(manifest["inputs"])
    rng = np.random.default_rng(seed)
    thetas = rng.uniform(lo, hi, size=(POOL, n_theta))
    distinct = rng.uniform(lo, hi, size=(C_EVALUATIONS, n_theta))

    binary = compile_harness(folder, name, build_dir, manifest["depth"], manifest["lattice_leaves"] > 0)
    c_ns, u_c = time_c(binary, thetas, nu, build_dir)
    c_distinct, _ = time_c(binary, distinct, nu, build_dir)
    status = np.array([module.evaluate(list(theta))[1] for theta in thetas])
    inside = status == module.STATUS_OK
    online = thetas[:ONLINE_CALLS]
    rows = []
    py_s, u_py = time_python(module, thetas)
    rows.append(("generated Python `evaluate`", py_s, _error(u_py, u_c, inside)))
    for label, factory in ONLINE:
        s, u = time_online(problem, factory, online)
        rows.append((label, s, _error(u, u_c[:ONLINE_CALLS], inside[:ONLINE_CALLS])))

    depth = manifest["depth"]
    formula = _formula_bytes(manifest, n_theta, nu)
    print(f"### {name}\n")
    print(f"Tree: depth {depth}, {manifest['nodes']} nodes, {manifest['laws']} laws, "
          f"{manifest['table_bytes']} table bytes ({manifest['table_bytes'] / formula:.2f} x the {formula} "
          f"bytes of nodes x (n_theta + 1) + laws x n_u x (n_theta + 1) doubles). QP: n_z={problem.n_z}, "
          f"m={problem.n_constraints}, n_theta={n_theta}. Theta: {POOL} uniform in the box (seed {seed}), "
          f"{int(inside.sum())} inside Theta_f; online solvers on the first {ONLINE_CALLS}.\n")
    print(f"- C, {C_EVALUATIONS:.0e} evaluations cycling over the {POOL} theta: {_c_line(c_ns, depth, n_theta)}")
    print(f"- C, {C_EVALUATIONS:.0e} distinct theta (no pattern for the branch predictor to learn): "
          f"{_c_line(c_distinct, depth, n_theta)}\n")
    print("| method | time per evaluation | ratio to generated C | max abs u error vs C (inside Theta_f) |")
    print("|---|---|---|---|")
    print(f"| generated C (`{name}_evaluate`, {' '.join(C_FLAGS)}) | {c_ns['evaluate']:.1f} ns | 1 | 0 |")
    for label, s, err in rows:
        print(f"| {label} | {_time(s)} | {s * 1e9 / c_ns['evaluate']:,.0f} | {err} |")
    print(flush=True)


# -- larger partitions ------------------------------------------------------------------------------

CACHE = ROOT / "benchmarks" / ".cache"
LARGE_HORIZONS = (5, 6, 7, 8, 9)     # cart-pole control horizons: 99 .. 993 regions
TREE_ARRAYS = ("node_a", "node_b", "node_left", "node_right", "lattice_first", "lattice_law", "term_first",
               "term_mask")         # a tree's tables, compared between one process and many
LARGE_POP = ("pop_mpqp1_013", "pop_mpqp1_041")   # POP mpQP1 problems of 391 and 523 regions
PYTHON_WALKS = 10_000       # theta per Python tree walk timing


def _source_hash(*folders):
    """sha256 over the Python sources of ``folders`` (a cached partition is stale once they change)."""
    digest = hashlib.sha256()
    for folder in folders:
        for path in sorted(Path(folder).glob("*.py")):
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cached_partition(problem, key):
    """(partition, seconds to enumerate it), from benchmarks/.cache/ when the problem (named by ``key``)
    and the enumerator are unchanged."""
    path = CACHE / f"{key}-{_source_hash(ROOT / 'empc' / 'mpqp')}.pkl"
    if path.exists():
        with path.open("rb") as f:
            return pickle.load(f)
    start = time.perf_counter()
    partition = solve_mpqp(problem)
    result = (partition, time.perf_counter() - start)
    CACHE.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        pickle.dump(result, f)
    return result


def _problem_hash(problem):
    """sha256 of an MPQP's matrices and box."""
    digest = hashlib.sha256()
    for name in ("H", "f", "F", "A", "b", "B", "lb", "ub"):
        digest.update(np.ascontiguousarray(getattr(problem, name), dtype=float).tobytes())
    return digest.hexdigest()[:16]


def _timed_tree(partition, Uz, Ut, u_min, u_max, jobs):
    """(tree, CPU seconds to build it in this process, numpy on one thread (the machine is shared), and
    the wall seconds of the build by ``jobs`` worker processes, text: "-" for jobs = 1). The second build
    must give the same tree bitwise."""
    with threadpool_limits(1):
        start = time.process_time()
        tree = build_tree(partition, Uz, Ut, u_min, u_max)
        cpu = time.process_time() - start
        if jobs == 1:
            return tree, cpu, "-"
        start = time.perf_counter()
        again = build_tree(partition, Uz, Ut, u_min, u_max, jobs=jobs)
        wall = time.perf_counter() - start
    if any(getattr(tree, f).tobytes() != getattr(again, f).tobytes() for f in TREE_ARRAYS):
        raise AssertionError(f"the tree built by {jobs} processes differs from the one of one process")
    return tree, cpu, f"{wall:.1f} ({cpu / wall:.2f}x)"


def large(seed, build_dir, horizons, jobs):
    """One row per cart-pole control horizon: partition and tree sizes, build times, C against the bound."""
    raw = tomllib.loads((ROOT / "examples" / "cartpole_2n.toml").read_text(encoding="utf-8"))
    print("### Larger partitions: cart-pole (cartpole_2n with longer control horizons)\n")
    print(f"C: {C_EVALUATIONS:.0e} distinct theta uniform in the box; bound: the kernel of bound rows x "
          f"(n_theta + 1) multiply-adds (see the controllers above; the depth without lattice leaves, with them "
          f"the worst walk and its leaf's pieces beyond one law).\n")
    print(f"| control horizon | regions | enumeration (s) | laws | tree build (CPU s) | {jobs} processes (wall s) "
          "| depth | nodes | lattice leaves | table bytes | / formula | bound rows | C evaluate (ns) "
          "| bound kernel (ns) | evaluate / bound |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for horizon in horizons:
        data = copy.deepcopy(raw)
        data["name"] = f"cartpole_nu{horizon}"
        data["mpc"]["control_horizon"] = horizon
        spec = spec_from_dict(data)
        problem = build_mpqp(spec)
        partition, enumeration = cached_partition(problem, f"{spec.name}-{spec_sha256(spec)[:16]}")
        tree, build, parallel = _timed_tree(partition, problem.u0_from_z, problem.u0_from_theta,
                                            spec.mpc.input_min, spec.mpc.input_max, jobs)
        folder = Path(build_dir) / spec.name
        folder.mkdir()
        for file_name, content in render(spec, tree, kalman_filter(spec), targets=("c",)).items():
            (folder / file_name).write_bytes(content)
        thetas = np.random.default_rng(seed).uniform(problem.lb, problem.ub, size=(C_EVALUATIONS, problem.n_theta))
        ns, _ = time_c(compile_harness(folder, spec.name, build_dir, bound_rows(tree), tree.n_lattices > 0),
                       thetas, spec.nu, build_dir)
        stats = tree.stats()
        formula = _formula_bytes(stats, problem.n_theta, spec.nu)
        print(f"| {horizon} | {len(partition)} | {enumeration:.1f} | {stats['laws']} | {build:.1f} | {parallel} | "
              f"{stats['depth']} | {stats['nodes']} | {stats['lattice_leaves']} | {stats['table_bytes']} | "
              f"{stats['table_bytes'] / formula:.2f} | {bound_rows(tree)} | {ns['evaluate']:.1f} | {ns['bound']:.1f} "
              f"| {ns['evaluate'] / ns['bound']:.2f} |", flush=True)
    print()


def large_mpqps(seed, title, problems, jobs):
    """One row per mpQP of ``problems`` ((name, MPQP) pairs; ``--pop``, ``--random``): the tree of u0 = z_1,
    unbounded. These problems have no spec, hence no generated C (the C renders a spec's controller): the
    walk is timed in Python."""
    print(f"### Larger partitions: {title} (u0 = z_1, no input bounds)\n")
    print(f"No spec, so no generated C: the walk and the leaf's law are ``Tree.u0`` in Python on {PYTHON_WALKS} "
          f"theta uniform in the box (seed {seed}).\n")
    print(f"| problem | regions | enumeration (s) | laws | tree build (CPU s) | {jobs} processes (wall s) | depth "
          "| nodes | lattice leaves | table bytes | / formula | n_theta | worst multiply-adds | Python Tree.u0 (us) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, problem in problems:
        partition, enumeration = cached_partition(problem, f"{name.replace(' ', '_')}-{_problem_hash(problem)}")
        tree, build, parallel = _timed_tree(partition, np.eye(1, problem.n_z), np.zeros((1, problem.n_theta)),
                                            [-np.inf], [np.inf], jobs)
        thetas = np.random.default_rng(seed).uniform(problem.lb, problem.ub, size=(PYTHON_WALKS, problem.n_theta))
        walk = min(timeit.repeat(lambda: [tree.u0(theta) for theta in thetas], number=1,
                                 repeat=PYTHON_REPEATS)) / PYTHON_WALKS
        stats = tree.stats()
        formula = _formula_bytes(stats, problem.n_theta, 1)
        print(f"| {name} | {len(partition)} | {enumeration:.1f} | {stats['laws']} | {build:.1f} | {parallel} | "
              f"{stats['depth']} | {stats['nodes']} | {stats['lattice_leaves']} | {stats['table_bytes']} | "
              f"{stats['table_bytes'] / formula:.2f} | {problem.n_theta} | {stats['multiply_adds']} | "
              f"{walk * 1e6:.1f} |", flush=True)
    print()


def _random_problem(text):
    """argparse type: N_Z,M,N_THETA,SEED as four integers."""
    values = tuple(int(v) for v in text.split(","))
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"expected N_Z,M,N_THETA,SEED, got {text!r}")
    return values


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--horizons", type=int, nargs="*", default=list(LARGE_HORIZONS),
                        help="cart-pole control horizons of the larger partitions (none: skip them)")
    parser.add_argument("--pop", nargs="*", default=list(LARGE_POP),
                        help="POP mpQP1 problems (by name) of the larger partitions (none: skip them)")
    parser.add_argument("--random", type=_random_problem, nargs="*", default=[], metavar="N_Z,M,N_THETA,SEED",
                        help="random mpQPs (tests/test_mpqp.py's random_mpqp) of the larger partitions, e.g. "
                        "16,160,3,4 (99,208 regions in 3 parameters); default none")
    parser.add_argument("--jobs", type=int, default=1,
                        help="also build each larger partition's tree with this many worker processes (wall "
                        "time, the same tree asserted; default 1: not)")
    parser.add_argument("--skip-controllers", action="store_true",
                        help="only the larger partitions, not the committed controllers against online solvers")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="empc_bench_") as build_dir:
        if not args.skip_controllers:
            for name in CONTROLLERS:
                benchmark(name, args.seed, build_dir)
        if args.horizons:
            large(args.seed, build_dir, args.horizons, args.jobs)
        if args.pop:
            pop = dict((label.split(" ")[1].strip("()"), problem) for label, problem in pop_problems())
            large_mpqps(args.seed, "POP mpQP1", [(name, pop[name]) for name in args.pop], args.jobs)
        if args.random:
            problems = [(f"random n_z={n_z} m={m} n_theta={n_theta} seed={s}", random_mpqp(n_z, m, n_theta, s))
                        for n_z, m, n_theta, s in args.random]
            large_mpqps(args.seed, "random mpQPs of the test suite's kind", problems, args.jobs)


if __name__ == "__main__":
    main()
