"""Region counts and enumeration times of the random problems of the test suite, and the cart-pole.

Run on demand: ``python benchmarks/random_problems.py [--samples N]``. Prints one row per problem:
sizes, regions, time, LPs, facets resolved point-wise, unresolved pieces, and a sampled check against
the online QP (clarabel). Times are wall-clock on this machine; compare them within one run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from test_formulation import RANDOM_MPC, linear_spec, random_plant  # noqa: E402
from test_mpqp import random_mpqp  # noqa: E402

from empc import build_mpqp, load_spec, solve_mpqp  # noqa: E402
from empc.verify.check import sample_partition  # noqa: E402


def problems():
    for n_z, m, n_theta, seed in [(2, 4, 2, 0), (3, 8, 2, 1), (4, 10, 3, 2), (3, 12, 2, 4), (5, 20, 4, 3)]:
        yield f"random mpQP n_z={n_z} m={m} seed={seed}", random_mpqp(n_z, m, n_theta, seed)
    for n_z, m, n_theta, seed in [(2, 8, 2, 5), (3, 10, 3, 7)]:
        yield f"partly feasible mpQP n_z={n_z} seed={seed}", random_mpqp(n_z, m, n_theta, seed, partly_feasible=True)
    for nx, nu, N, Nu, x_limit, seed in RANDOM_MPC:
        A, B = random_plant(nx, nu, seed)
        spec = linear_spec(A, B, N=N, Nu=Nu, u_limit=1.0, x_limit=x_limit, box=2.0)
        yield f"MPC nx={nx} nu={nu} N={N} Nu={Nu} x_limit={x_limit}", build_mpqp(spec)
    for name in ("cartpole_2n", "cartpole_1n", "cartpole_free"):
        yield name, build_mpqp(load_spec(ROOT / "examples" / f"{name}.toml"))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1000)
    args = parser.parse_args()
    print(f"| problem | n_z | m | n_theta | regions | time (s) | LPs | point-wise facets | unresolved "
          f"| feasible / {args.samples} | mismatches | max abs z error |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for label, problem in problems():
        partition = solve_mpqp(problem)
        s = partition.stats
        r = sample_partition(partition, args.samples)
        print(f"| {label} | {problem.n_z} | {problem.n_constraints} | {problem.n_theta} | {s['regions']} "
              f"| {s['time']:.3f} | {s['lps']} | {s['fallback_facets']} | {s['unresolved_pieces']} "
              f"| {r['feasible']} | {r['mismatches']} | {r['max_error']:.1e} |", flush=True)


if __name__ == "__main__":
    main()
