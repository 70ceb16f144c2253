"""The ``empc simulate`` and ``empc study`` subcommands: closed-loop runs on the nonlinear cart-pole.

:func:`add_simulate_commands` adds both to the ``empc`` parser's subparsers; each sets ``run`` to its
function, which returns the exit status and raises :class:`empc.errors.EmpcError` on a user error.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from empc.sim.closed_loop import SCENARIOS

CONTROLLER_KINDS = ("python", "c", "online")


def add_simulate_commands(subparsers) -> None:
    """Add ``simulate`` and ``study`` to an argparse subparsers object."""
    sim = subparsers.add_parser(
        "simulate", help="run a controller in closed loop on the nonlinear cart-pole",
        description="Run the explicit controller (generated Python or compiled C) or the online MPC on the "
        "nonlinear cart-pole (Özgür et al. 2022, eqs. 1-2, RK4) through one of the paper's reference "
        "sequences, and print the tracking metrics. TARGET is a spec (.toml; compiled into a temporary "
        "folder when an explicit controller is asked for) or a compiled controller folder (manifest.json).")
    sim.add_argument("target", metavar="TARGET", help="spec (.toml) or generated controller folder")
    sim.add_argument("--scenario", choices=tuple(SCENARIOS), required=True,
                     help="step: 0.2 m at 1 s (Sequence 1); oscillating: +-0.15 m at 1, 6, 11, 16 s (Sequence 2)")
    sim.add_argument("--disturbance", action="store_true", help="add 1 N to the cart force from 7 s")
    sim.add_argument("--noise", action="store_true",
                     help="band-limited white noise of power 1e-9 on the angle reading")
    sim.add_argument("--controller", choices=CONTROLLER_KINDS, default="python",
                     help="generated Python (default), compiled C, or the online MPC (QP each sample)")
    sim.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    sim.add_argument("--json", metavar="FILE", help="write t, reference, position, angle, u, status and the "
                     "metrics as JSON")
    sim.add_argument("--plot", metavar="FILE.png", help="plot position, force and angle (needs matplotlib)")
    sim.set_defaults(run=run_simulate)

    study = subparsers.add_parser(
        "study", help="run the paper's scenario matrix and write the metrics table and figures",
        description="Two reference sequences x input limits none / +-2 N / +-1 N (examples/cartpole_free, "
        "cartpole_2n, cartpole_1n) x (clean, disturbance + noise), each with the explicit controller as "
        "Python and as C and with the online MPC. Prints the metrics table; writes study.md, study.csv, "
        "study_step.png and study_oscillating.png into DIR, and the compiled controllers into "
        "DIR/controllers.")
    study.add_argument("-o", "--output", default="study", metavar="DIR", help="output folder (default: study)")
    study.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    study.set_defaults(run=run_study_command)


def _load_target(target):
    """(spec, folder or None) of a spec file or a compiled controller folder."""
    from empc.sim.closed_loop import SimulationError, spec_of_folder
    from empc.spec import load_spec

    path = Path(target)
    if path.is_dir():
        return spec_of_folder(path), path
    if path.is_file():
        return load_spec(path), None
    raise SimulationError(f"{target}: no such spec file or controller folder")


def run_simulate(args) -> int:
    """``empc simulate``: one run, its metrics printed, optionally as JSON and a plot."""
    from empc.codegen.output import read_manifest
    from empc.compiler import compile as compile_spec
    from empc.sim.closed_loop import SimulationError, c_controller, online_controller, python_controller, simulate

    spec, folder = _load_target(args.target)
    with tempfile.TemporaryDirectory(prefix="empc-simulate-") as work:
        if args.controller == "online":
            controller = online_controller(spec)
        else:
            if folder is None:
                folder = compile_spec(spec, Path(work) / "compiled", targets=(args.controller,))
            elif args.controller not in read_manifest(folder).get("targets", []):
                raise SimulationError(f"{folder}: the folder has no generated {args.controller} target")
            if args.controller == "python":
                controller = python_controller(folder)
            else:
                build = Path(work) / "build"
                build.mkdir()
                controller = c_controller(folder, build)
        conditions = [c for c, on in (("disturbance", args.disturbance), ("noise", args.noise)) if on]
        label = f"{spec.name}, {args.scenario}, {' + '.join(conditions) or 'clean'}, {args.controller}"
        run = simulate(controller, spec, args.scenario, args.disturbance, args.noise, args.seed, label=label)

    print(format_metrics(run, label))
    if args.json:
        data = {"spec": spec.name, "controller": args.controller, "target": str(args.target), **run.to_json()}
        _write(args.json, json.dumps(data, allow_nan=False) + "\n")
        print(f"wrote {args.json}")
    if args.plot:
        from empc.papers.cartpole_study import plot_runs

        try:
            plot_runs([run], args.plot, title=label)
        except OSError as exc:
            raise SimulationError(f"{args.plot}: cannot write: {exc.strerror or exc}") from None
        print(f"wrote {args.plot}")
    return 0


def _write(path, text):
    from empc.papers.cartpole_study import write_atomic
    from empc.sim.closed_loop import SimulationError

    try:
        write_atomic(path, text.encode("utf-8"))
    except OSError as exc:
        raise SimulationError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _number(value, fmt, unit=""):
    return "—" if value is None else fmt.format(value) + unit


def format_metrics(run, label) -> str:
    """The metrics of a run as a few readable lines."""
    m = run.metrics
    outside = int((run.status != 0).sum())
    lines = [f"{label} (seed {run.seed}): pendulum {m['pendulum']}, max |angle| {m['max_angle_deg']:.2f} deg, "
             f"{len(run.t)} samples ({outside} with status != 0)"]
    for s in m["steps"]:
        lines.append(f"  step at {s['time']:g} s, {s['from']:g} -> {s['to']:g} m: "
                     f"rise {_number(s['rise_time'], '{:.2f}', ' s')}, "
                     f"settling 2 % {_number(s['settling_2'], '{:.2f}', ' s')}, "
                     f"5 % {_number(s['settling_5'], '{:.2f}', ' s')}, "
                     f"overshoot {_number(s['overshoot'], '{:.2f}', ' %')}, "
                     f"undershoot {_number(s['undershoot'], '{:.2f}', ' %')}")
    lines.append(f"  IAE {_number(m['iae'], '{:.4f}', ' m s')}, max |u| {m['max_abs_u']:.3f} N, "
                 f"peak |e| after 7 s {_number(m['disturbance_peak'], '{:.4f}', ' m')}, "
                 f"mean |e| 24-25 s {_number(m['final_error'], '{:.2e}', ' m')}")
    return "\n".join(lines)


def run_study_command(args) -> int:
    """``empc study``: the full matrix; the table printed, the report written into DIR."""
    from empc.papers.cartpole_study import markdown_table, run_study, write_report

    out = Path(args.output)
    result = run_study(out, seed=args.seed, progress=print)
    print()
    print(markdown_table(result.rows), end="")
    command = f"empc study -o {args.output}" + (f" --seed {args.seed}" if args.seed else "")
    try:
        written = write_report(result, out, seed=args.seed, command=command)
    except OSError as exc:
        from empc.sim.closed_loop import SimulationError

        raise SimulationError(f"{out}: cannot write the report: {exc.strerror or exc}") from None
    print()
    print("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items()))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0
