"""Seed 001's example (eq. 71) and its variants: per controller, J0, gamma0, max |u| and the solve time per
sample (one SDP, clarabel, wall clock including cvxpy's parameter update), with the lower bound on J0.

    python benchmarks/robust_solve_time.py [--steps N]

Rows: the example as printed (c = 1, Lp = 0.5), then f scaled by c in {0, 0.05, 0.1} with the design
Lipschitz constant Lp in {0, 0.05, 0.1}. The lower bound is certified (c = 0: the optimum of the
N-sample cost; otherwise a QP relaxation on interval enclosures, see empc.papers.robust_lmi.LowerBound); "local
optimum" is the best local optimum found, an upper estimate of the same optimum. "L(visited)" is the Lipschitz constant of c f on the box the
trajectories visit; a design with Lp below it has no guarantee on this run. For Lp > 0 a fourth row
runs mpdc with lipschitz_term = "s-procedure" (a decrease robust to every f with that constant).
"""

import argparse
import dataclasses
import warnings
from pathlib import Path

import numpy as np

from empc.papers.robust_lmi import Nonlinearity, load_robust_spec, run_study, simulate

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "mpdc_paper.toml"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60, help="samples per run (default 60)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")         # clarabel's "solution may be inaccurate": the certificates judge
    paper = dataclasses.replace(load_robust_spec(EXAMPLE), steps=args.steps)
    cases = [(1.0, 0.5)] + [(c, Lp) for c in (0.0, 0.05, 0.1) for Lp in (0.0, 0.05, 0.1)]
    print("| c | design Lp | L(visited) | lower bound | controller | status | gamma0 | J0 | max abs u "
          "| median ms | max ms | robust margin |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for c, Lp in cases:
        spec = dataclasses.replace(paper, nonlinearity=Nonlinearity("paper", c),
                                   problem=dataclasses.replace(paper.problem, Lp=Lp))
        study = run_study(spec)
        b = study.bound
        bound = f"{b.value:.3f}" + ("" if b.local is None else f" (local optimum {b.local:.3f})")
        runs = dict(study.runs)
        if Lp > 0:
            robust = dataclasses.replace(spec.problem, lipschitz_term="s-procedure")
            runs["mpdc (s-procedure)"] = simulate("mpdc", robust, spec.nonlinearity, spec.x0, spec.steps)
        for name, run in runs.items():
            s = run.summary()
            margin = min((x.robust for x in run.certificates if x is not None), default=None)

            def fmt(v, f=".3f"):
                return "—" if v is None else format(v, f)
            print(f"| {c:g} | {Lp:g} | {study.lipschitz:.3f} | {bound} | {name} | {s['status']} "
                  f"| {fmt(s['gamma0'])} | {fmt(s['J0'])} | {fmt(s['max_abs_u'])} | {fmt(s['median_solve_ms'], '.1f')} "
                  f"| {np.max(run.solve_ms):.1f} | {fmt(margin, '.2e')} |", flush=True)


if __name__ == "__main__":
    main()
