"""The ``empc robust`` subcommand: the LMI MPCs of seed 001 in closed loop, their J0 table and figures.

:func:`add_robust_commands` adds it to the ``empc`` parser's subparsers; its ``run`` returns the exit status
and raises :class:`empc.errors.EmpcError` on a user error.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from empc.errors import EmpcError


def add_robust_commands(subparsers) -> None:
    """Add ``robust`` to an argparse subparsers object."""
    rob = subparsers.add_parser(
        "robust", help="robust LMI MPC (seed 001): MPDC and state feedback in closed loop, J0 table",
        description="Run the three LMI MPCs of seed 001 (MPDC with LMI 26 corrected and a sound ellipsoid "
        "condition, MPDC as printed, and the KBM state feedback with the Lipschitz S-procedure) in closed "
        "loop on the spec's plant, one SDP (clarabel) per sample, with the certificates checked each "
        "sample; print the J0 table with a lower bound on J0 for any controller (docs/robust.md).")
    rob.add_argument("spec", help="robust spec (TOML), e.g. examples/mpdc_linear.toml")
    rob.add_argument("--json", metavar="FILE", help="write the lower bound and each controller's status, "
                     "gamma0, J0, max_abs_u and median_solve_ms as JSON")
    rob.add_argument("--plot", metavar="DIR", help="write u.png, x1.png.., gamma.png (Figs. 1-5) into DIR")
    rob.set_defaults(run=run_robust)


def run_robust(args) -> int:
    """``empc robust``: the table printed, optionally the JSON and the figures."""
    from empc.papers.robust_lmi import load_robust_spec, run_study

    spec = load_robust_spec(args.spec)
    study = run_study(spec)
    print(format_study(study))
    if args.json:
        _write(Path(args.json), (json.dumps(study.to_json(), indent=2, allow_nan=False) + "\n").encode())
        print(f"wrote {args.json}")
    if args.plot:
        written = plot_study(study, Path(args.plot))
        print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


def _write(path, data):
    from empc.papers.cartpole_study import write_atomic

    try:
        write_atomic(path, data)
    except OSError as exc:
        raise EmpcError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _number(value, fmt):
    """``value`` formatted, or a dash as wide as the format's width."""
    width = int(fmt.split(".")[0] or 0)
    return f"{'—':>{width}}" if value is None else format(value, fmt)


def format_study(study) -> str:
    """The spec in one line, the lower bound, the Lipschitz constant seen, and one row per controller."""
    spec, p, b = study.spec, study.spec.problem, study.bound
    f = spec.nonlinearity
    lines = [f"{spec.name}: {spec.steps} samples from x(0) = {np.array2string(spec.x0, separator=', ')}, "
             f"||u|| <= {p.u_max:g}, f = {f.scale:g} * {f.kind}, design Lp = {p.Lp:g} "
             f"(mpdc decrease: {p.lipschitz_term})"]
    how = ("the optimum, convex QP" if b.local is None else
           f"QP relaxation on interval enclosures of the reachable states, first {b.certified_samples} samples")
    lines.append(f"lower bound on J0 of any controller with ||u|| <= {p.u_max:g}: {b.value:.4f} "
                 f"(certified bound on the optimal {b.horizon}-sample cost J_N: {how})")
    if b.local is not None:
        lines.append(f"  best local optimum of J_N ({b.starts} L-BFGS-B starts): {b.local:.4f}, "
                     f"so J_N lies in [{b.value:.4f}, {b.local:.4f}]")
    lo, hi = study.box
    lines.append(f"Lipschitz constant of f on the visited box [{', '.join(f'{a:.3g}' for a in lo)}] x "
                 f"[{', '.join(f'{a:.3g}' for a in hi)}]: {study.lipschitz:.4f}")
    lines.append(f"{'controller':<15} {'status':<11} {'gamma0':>10} {'J0':>10} {'max|u|':>8} {'median ms':>9} "
                 f"{'promised':>10} {'robust':>10} {'realised':>10} {'held':>4}")
    for name, run in study.runs.items():
        s = run.summary()
        certificates = [c for c in run.certificates if c is not None]
        promised = min((c.promised for c in certificates), default=None)
        robust = min((c.robust for c in certificates), default=None)
        realised = float(run.realised.min()) if run.realised.size else None
        lines.append(f"{name:<15} {s['status']:<11} {_number(s['gamma0'], '10.4f')} {_number(s['J0'], '10.4f')} "
                     f"{_number(s['max_abs_u'], '8.4f')} {_number(s['median_solve_ms'], '9.1f')} "
                     f"{_number(promised, '10.2e')} {_number(robust, '10.2e')} {_number(realised, '10.2e')} "
                     f"{run.held:>4}")
        if s["status"] != "ok":
            lines.append(f"  {name}: {run.message}")
    lines.append("margins (minimum over the samples, relative; >= 0 holds): promised = Lyapunov decrease, input "
                 "bound and ellipsoid as the LMI promises; robust = decrease for every f with ||f(x)|| <= Lp "
                 "||x||; realised = decrease on the actual step")
    return "\n".join(lines)


def plot_study(study, folder) -> list[Path]:
    """Figs. 1-5 of seed 001: u(k), each state x_i(k), gamma(k); one line per controller that ran.

    The figures are drawn into a temporary folder beside ``folder`` and moved in when all are written.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {name: run for name, run in study.runs.items() if run.status == "ok"}
    n = study.spec.problem.n
    panels = [("u", "u(k)", lambda r: r.u[:, 0], False)]
    panels += [(f"x{i + 1}", f"x{i + 1}(k)", lambda r, i=i: r.x[:, i], False) for i in range(n)]
    panels += [("gamma", "gamma(k)", lambda r: r.gamma, True)]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        written = []
        with tempfile.TemporaryDirectory(prefix=".empc-robust-", dir=folder) as work:
            for stem, label, series, log in panels:
                fig, ax = plt.subplots(figsize=(6, 3.5))
                for name, run in runs.items():
                    y = series(run)
                    ax.plot(np.arange(len(y)), y, marker=".", label=name)
                if log:
                    ax.set_yscale("log")
                ax.set_xlabel("k")
                ax.set_ylabel(label)
                ax.grid(True, alpha=0.3)
                ax.legend()
                ax.set_title(f"{study.spec.name}: {label}")
                fig.tight_layout()
                fig.savefig(Path(work) / f"{stem}.png", dpi=110)
                plt.close(fig)
            for stem, *_ in panels:
                target = folder / f"{stem}.png"
                (Path(work) / f"{stem}.png").replace(target)
                written.append(target)
    except OSError as exc:
        raise EmpcError(f"{folder}: cannot write the figures: {exc.strerror or exc}") from None
    return written
