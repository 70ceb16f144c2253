"""The paper's test matrix (Özgür et al. 2022, Tables 2-3, Figures 3-4) on the nonlinear cart-pole.

Two reference sequences x three input limits (none, +-2 N, +-1 N) x two conditions (clean; the 1 N
disturbance from 7 s plus noise on the angle reading), each run with the explicit controller as generated
Python, as compiled C, and with the online MPC it was compiled from. Reports the tracking metrics of
:func:`empc.sim.metrics.tracking_metrics` as a markdown table and a CSV, the regression of the explicit
inputs against the online ones per run, and figures in the style of the paper's Figures 3 and 4.
"""

from __future__ import annotations

import csv
import io
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from empc.sim.closed_loop import (
    SCENARIOS,
    SimulationError,
    c_controller,
    input_agreement,
    online_controller,
    python_controller,
    simulate,
    worst_step,
)

#: Input limit of each configuration and the example spec that has it (the same tuning otherwise).
LIMITS = (("none", "cartpole_free"), ("±2 N", "cartpole_2n"), ("±1 N", "cartpole_1n"))

#: Conditions: (name, disturbance, noise).
CONDITIONS = (("clean", False, False), ("disturbance + noise", True, True))

#: Controllers run for every configuration; the explicit ones are compared with the last.
CONTROLLERS = ("python", "c", "online")

#: Paper names of the sequences.
SEQUENCE_NAMES = {"step": "Sequence 1 (step)", "oscillating": "Sequence 2 (oscillating)"}

#: Columns of the table and the CSV: (key, heading, format).
COLUMNS = (
    ("sequence", "sequence", "{}"),
    ("limit", "limit", "{}"),
    ("conditions", "conditions", "{}"),
    ("controller", "controller", "{}"),
    ("pendulum", "pendulum", "{}"),
    ("rise_time", "rise (s)", "{:.2f}"),
    ("settling_2", "settle 2 % (s)", "{:.2f}"),
    ("settling_5", "settle 5 % (s)", "{:.2f}"),
    ("overshoot", "overshoot (%)", "{:.2f}"),
    ("undershoot", "undershoot (%)", "{:.2f}"),
    ("iae", "IAE (m s)", "{:.4f}"),
    ("max_abs_u", "max abs u (N)", "{:.3f}"),
    ("disturbance_peak", "peak e after 7 s (m)", "{:.4f}"),
    ("final_error", "e 24-25 s (m)", "{:.2e}"),
    ("disturbance_effect", "peak dist. effect (m)", "{:.4f}"),
    ("max_du_inside", "max du vs online, status 0", "{:.1e}"),
    ("max_du", "max du vs online, run", "{:.1e}"),
)


@dataclass(frozen=True)
class Configuration:
    """One cell of the matrix."""

    scenario: str           # "step" | "oscillating"
    limit: str              # "none" | "±2 N" | "±1 N"
    spec_name: str          # the example spec with that limit
    conditions: str         # "clean" | "disturbance + noise"
    disturbance: bool
    noise: bool

    @property
    def label(self) -> str:
        return f"{self.limit}, {self.conditions}"


def configurations() -> list[Configuration]:
    """The 12 configurations, in table order."""
    return [Configuration(scenario, limit, spec_name, cond, dist, noise)
            for scenario in SCENARIOS for limit, spec_name in LIMITS for cond, dist, noise in CONDITIONS]


def examples_dir() -> Path:
    """The ``examples/`` folder with the cart-pole specs (:func:`empc.resources.examples_dir`)."""
    from empc.resources import examples_dir as installed

    folder = installed()
    if not folder.is_dir():
        raise SimulationError(f"{folder}: the example specs are not there (the study needs the repository's "
                              f"examples/cartpole_*.toml)")
    return folder


def compiled_controller(spec, out_dir) -> Path:
    """``out_dir/<name>``, freshly compiled with :func:`empc.compile` (Python and C). Not cached: a
    controller compiled by another empc build may differ for the same spec."""
    from empc.compiler import compile as compile_spec

    return compile_spec(spec, out_dir, targets=("python", "c"))


@dataclass
class StudyResult:
    """Rows (one per configuration and controller, flat metrics) and the runs behind them."""

    rows: list[dict]
    runs: dict              # (Configuration, controller) -> Run
    timings: dict           # "compile" and per controller: seconds


def run_study(out_dir, seed=0, examples=None, controllers=CONTROLLERS, progress=None) -> StudyResult:
    """Run the matrix; controllers are compiled into ``out_dir/controllers`` as needed.

    Parameters
    ----------
    out_dir : path
        Where the compiled controllers go (``out_dir/controllers/<name>``).
    seed : int
        Noise seed, the same for every run.
    examples : path, optional
        Folder with cartpole_free.toml, cartpole_2n.toml and cartpole_1n.toml; default :func:`examples_dir`.
    controllers : sequence of {"python", "c", "online"}
    progress : callable, optional
        Called with one line of text per configuration.
    """
    from empc.spec import load_spec

    examples = examples_dir() if examples is None else Path(examples)
    controllers = tuple(controllers)
    timings = {"compile": 0.0, **{c: 0.0 for c in controllers}}
    specs, folders = {}, {}
    start = time.perf_counter()
    for _, name in LIMITS:
        specs[name] = load_spec(examples / f"{name}.toml")
        if set(controllers) & {"python", "c"}:
            folders[name] = compiled_controller(specs[name], Path(out_dir) / "controllers")
    timings["compile"] = time.perf_counter() - start

    rows, runs = [], {}
    with tempfile.TemporaryDirectory(prefix="empc-study-") as build_dir:
        c_built = {}
        for config in configurations():
            spec = specs[config.spec_name]
            for kind in controllers:
                start = time.perf_counter()
                if kind == "python":
                    controller = python_controller(folders[config.spec_name])
                elif kind == "c":
                    if config.spec_name not in c_built:
                        build = Path(build_dir) / config.spec_name
                        build.mkdir()
                        c_built[config.spec_name] = c_controller(folders[config.spec_name], build)
                    controller = c_built[config.spec_name]
                else:
                    controller = online_controller(spec)
                runs[config, kind] = simulate(controller, spec, config.scenario, config.disturbance,
                                              config.noise, seed, label=f"{config.label} ({kind})")
                timings[kind] += time.perf_counter() - start
            reference = runs.get((config, "online"))
            clean = next(c for c in configurations() if (c.scenario, c.limit, c.disturbance, c.noise)
                         == (config.scenario, config.limit, False, False))
            for kind in controllers:
                run = runs[config, kind]
                agreement = (input_agreement(run, reference) if reference is not None and kind != "online"
                             else {})
                effect = disturbance_effect(run, runs[clean, kind]) if config.disturbance else None
                rows.append(_row(config, kind, run, agreement, effect))
            if progress is not None:
                progress(f"{SEQUENCE_NAMES[config.scenario]}, {config.label}: "
                         f"{runs[config, controllers[0]].metrics['pendulum']}")
    return StudyResult(rows=rows, runs=runs, timings=timings)


def disturbance_effect(run, clean_run):
    """Peak deviation the disturbance causes: max |position - position of the clean run| from the
    disturbance onset on (same scenario and controller); None when either run fell."""
    from empc.sim.closed_loop import DISTURBANCE_TIME

    if run.fall_time is not None or clean_run.fall_time is not None:
        return None
    after = run.t >= DISTURBANCE_TIME - 1e-9
    return float(np.max(np.abs(run.position[after] - clean_run.position[after])))


def _row(config, kind, run, agreement, effect) -> dict:
    m = run.metrics
    row = {"sequence": config.scenario, "limit": config.limit, "conditions": config.conditions,
           "controller": kind, "pendulum": m["pendulum"]}
    for key in ("rise_time", "settling_2", "settling_5", "overshoot", "undershoot"):
        row[key] = worst_step(m, key)
    for key in ("iae", "max_abs_u", "disturbance_peak", "final_error"):
        row[key] = m[key]
    row["disturbance_effect"] = effect
    row["max_du_inside"] = agreement.get("max_du_inside")
    row["max_du"] = agreement.get("max_du")
    row["seed"] = run.seed
    row["max_angle_deg"] = m["max_angle_deg"]
    for i, step in enumerate(m["steps"], 1):
        for key in ("time", "from", "to", "rise_time", "settling_2", "settling_5", "overshoot", "undershoot"):
            row[f"step{i}_{key}"] = step[key]
    return row


# --------------------------------------------------------------------------------------------------
# Reports


def _cell(value, fmt) -> str:
    return "—" if value is None else fmt.format(value)


def markdown_table(rows) -> str:
    """The metrics as a markdown table (the per-step metrics as their worst over the run's steps)."""
    lines = ["| " + " | ".join(heading for _, heading, _ in COLUMNS) + " |",
             "|" + "|".join("---" for _ in COLUMNS) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(_cell(row.get(key), fmt) for key, _, fmt in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def csv_text(rows) -> str:
    """All metrics, per step included, as CSV (empty cells for None; floats with repr precision)."""
    keys = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=keys, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row.get(k) is None else row[k] for k in keys})
    return out.getvalue()


MARKDOWN_NOTES = """\
Plant: the nonlinear cart-pole of Özgür et al. (2022), eqs. 1-2, RK4 with {substeps} steps per sample,
force held over the sample; the controllers see the cart position and the pole angle. Disturbance: +1 N
on the cart from 7 s. Noise: band-limited white noise of power 1e-9 on the angle reading (std
sqrt(1e-9 / Ts) per sample), seed {seed}. A run stops when |angle| reaches 90 degrees ("fell").

Per-step columns (rise 10-90 %, settling, overshoot, wrong-way undershoot) give the worst over the run's
reference steps (Sequence 2: four steps, the first 0.15 m, the others 0.3 m; settling within the step's
window up to the next reference change). "—": not reached or not settled within the window, or the
pendulum fell before the window ended. Peak e after 7 s: max |position - reference| from 7 s to the next
reference change (Sequence 1: the end; Sequence 2: 11 s, so it includes the tail of the 6 s step), also
for the clean runs, as the baseline. Peak dist. effect: max |position - position of the clean run (same
controller)| from 7 s to the end, the disturbance's (and the noise's) own effect; "—" if either fell.
Max du vs online: max |u - u_online| of the explicit controller's own closed loop against the online
MPC's (same seed), over the samples before either first reports status != 0 (theta outside the explicit
law's box), and over the whole run.
"""


def write_report(result, out_dir, seed=0, command="empc study") -> list[Path]:
    """study.md, study.csv and the figures study_step.png, study_oscillating.png into out_dir."""
    from empc.sim.closed_loop import SUBSTEPS

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    timing = ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items())
    md = (f"# Closed-loop study: the paper's matrix\n\n`{command}` ({timing})\n\n"
          + MARKDOWN_NOTES.format(substeps=SUBSTEPS, seed=seed) + "\n" + markdown_table(result.rows))
    written = []
    for name, text in (("study.md", md), ("study.csv", csv_text(result.rows))):
        write_atomic(out_dir / name, text.encode("utf-8"))
        written.append(out_dir / name)
    kind = next((k for k in ("python", "c", "online") if any(key[1] == k for key in result.runs)), None)
    for scenario in SCENARIOS:
        runs = [result.runs[config, kind] for config in configurations()
                if config.scenario == scenario and (config, kind) in result.runs]
        if not runs:
            continue
        cells = [config for config in configurations() if config.scenario == scenario]
        path = out_dir / f"study_{scenario}.png"
        plot_runs(runs, path, title=f"{SEQUENCE_NAMES[scenario]}, explicit MPC ({kind}), nonlinear cart-pole",
                  styles=[_style(config) for config in cells], labels=[config.label for config in cells])
        written.append(path)
    return written


def write_atomic(path, data: bytes) -> None:
    """Write a file through a temporary file next to it, renamed into place when complete."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, "wb") as handle:
            handle.write(data)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


_COLOURS = {"none": "tab:blue", "±2 N": "tab:orange", "±1 N": "tab:green"}


def _style(config) -> dict:
    return {"color": _COLOURS[config.limit], "linestyle": "-" if config.conditions == "clean" else "--"}


def plot_runs(runs, path, title="", styles=None, labels=None) -> Path:
    """Position and reference, force and angle of runs over time, one line per run, as a PNG
    (the layout of the paper's Figures 3 and 4, with the input and the angle added).

    Parameters
    ----------
    runs : sequence of Run
    path : path of the PNG
    title : str
    styles : sequence of dict, optional
        matplotlib line properties per run (color, linestyle).
    labels : sequence of str, optional
        Legend entry per run; default the runs' labels.

    Needs matplotlib (imported here, with the Agg backend).
    """
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise SimulationError("plotting needs matplotlib (pip install matplotlib)") from None

    styles = styles or [{} for _ in runs]
    labels = labels or [run.label for run in runs]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, height_ratios=(2, 1, 1))
    longest = max(runs, key=lambda r: len(r.t))
    axes[0].step(longest.t, longest.reference, where="post", color="black", linewidth=0.8, label="reference")
    for run, style, label in zip(runs, styles, labels):
        label = label + ("" if run.fall_time is None else f" (fell at {run.fall_time:.2f} s)")
        axes[0].plot(run.t, run.position, linewidth=1.2, label=label, **style)
        axes[1].step(run.t, run.u, where="post", linewidth=1.0, **style)
        axes[2].plot(run.t, np.degrees(run.angle), linewidth=1.0, **style)
        if run.fall_time is not None:
            axes[0].plot(run.t[-1], run.position[-1], marker="x", color=style.get("color", "black"))
    axes[0].set_ylabel("position (m)")
    axes[1].set_ylabel("force u (N)")
    axes[2].set_ylabel("angle (deg)")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, linewidth=0.3)
    axes[0].legend(fontsize=7, loc="best")
    if title:
        axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    write_atomic(path, buffer.getvalue())
    return Path(path)
