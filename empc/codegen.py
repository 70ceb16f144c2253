"""Code generation: from a spec to the generated controller folder (DESIGN.md, "Generated controller").

:func:`compile` is the pipeline, one line per stage; every stage is a function from one value to the
next and can be used alone: :func:`render` turns a tree and a Kalman filter into file contents,
:func:`write_folder` puts them in place atomically.

Templates (``codegen_templates/<target>/*.j2``) hold layout only: every number is computed here and
passed in as text, doubles as ``repr(float(x))`` (shortest round trip, valid in C as well), floats as
``%.9g`` of the value rounded to float, with an ``f`` suffix; NaN and infinities are refused (input
bounds excepted: ``math.inf`` / ``INFINITY``). Output file names come from the template names, ``controller`` replaced
by the controller's name.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import hashlib
import json
import math
from pathlib import Path

import jinja2
import numpy as np

from . import tolerances as tol
from .blas import one_blas_thread
from .errors import BudgetError, EmpcError, InfeasibleError
from .output import MANIFEST, OutputError, check_output_dir, check_replaceable, clean_stale, write_folder

TEMPLATES = Path(__file__).resolve().parent.parent / "codegen_templates"
TARGETS = ("python", "c")
REALS = ("double", "float")

#: The C99 type of a lattice table entry of each byte size (``tree.lattice_bytes``).
_UINT_LEAST = {1: "uint_least8_t", 2: "uint_least16_t", 4: "uint_least32_t"}

#: Status codes of ``evaluate`` / ``<name>_evaluate`` (DESIGN.md).
STATUS_OK, STATUS_OUTSIDE, STATUS_INVALID = 0, 1, 2

#: theta is inside Theta_f when no facet of it is violated by more than this (as in the tree).
FEASIBLE_MARGIN = tol.LOCATE

_FLOAT_MAX = float(np.finfo(np.float32).max)

#: Partitions of more regions than this get :func:`empc.locate.build_locator`'s tree, smaller ones
#: :func:`empc.tree.build_tree`'s: its lattice leaves keep the cart-pole's tables 7-10x smaller (Nu = 10,
#: 1,615 regions: 1.6 MB against 11 MB), in minutes up to about 2,000 regions and hours beyond.
LOCATOR_REGIONS = 2000

#: The largest index C99's int is sure to hold (16 bits); trees with a larger one use wider types.
_INT_MAX = 32767


def compile(spec, out_dir, targets=TARGETS, real=None, progress=None, force=False, jobs=1) -> Path:  # noqa: A001 (the public name)
    """Compile a spec into ``out_dir/<name>/``: its explicit law, estimator and manifest.

    Parameters
    ----------
    spec : Spec
        From :func:`empc.load_spec` or :func:`empc.spec.spec_from_dict`.
    out_dir : str or os.PathLike
        Parent folder; created if missing. An existing ``out_dir/<name>`` is replaced only when it
        holds an empc ``manifest.json`` for the same name (any folder with ``force``), and only once
        the new folder is complete (:func:`write_folder`); a failed compile leaves it as it was.
    targets : sequence of {"python", "c"}
        What to generate besides ``manifest.json``.
    real : {"double", "float"}, optional
        The C real type; default ``spec.codegen.real``.
    progress : callable or True, optional
        Passed to :func:`empc.solve_mpqp` and :func:`empc.tree.build_tree` (True: a line on stderr
        about once a second).
    force : bool
        Replace an existing ``out_dir/<name>`` folder even if it is not an empc output folder
        (never a file or a symbolic link).
    jobs : int
        Threads that compute the critical regions (:func:`empc.solve_mpqp`) and processes that build
        the tree (:func:`empc.tree.build_tree`: above 256 regions, in worker processes, so a script
        calling this with jobs > 1 needs the ``if __name__ == "__main__":`` guard); the same files for
        any number.

    Returns
    -------
    Path
        The folder written.

    Raises
    ------
    SpecError, InfeasibleError, BudgetError, MPQPError
        From the stages (bad spec, infeasible MPC, region or table budget exceeded).
    OutputError
        When the output folder cannot be written or is not ours to replace.
    """
    from .estimator import kalman_filter
    from .formulation import build_mpqp
    from .mpqp import solve_mpqp
    from .mpqp.coverage import certify_coverage
    from .locate import build_locator
    from .tree import build_tree

    targets, real = _check_targets(targets), _check_real(spec.codegen.real if real is None else real)
    out_dir = Path(out_dir)
    check_output_dir(out_dir)                  # fail before the long stages, not after them
    if out_dir.is_dir():
        clean_stale(out_dir, spec.name)
    check_replaceable(out_dir / spec.name, spec.name, force)
    # One BLAS thread: the same numbers, to the last bit, whatever the machine's core count.
    with one_blas_thread():
        problem = build_mpqp(spec)
        kf = kalman_filter(spec)                # before the enumeration: a bad estimator fails fast
        with _budget(spec, "explicit.max_regions"), _infeasible(spec, problem):
            partition = solve_mpqp(problem, max_regions=spec.explicit.max_regions, progress=progress, jobs=jobs)
        coverage = certify_coverage(partition)
        with _budget(spec, "codegen.max_table_bytes"):
            if len(partition) > LOCATOR_REGIONS and spec.codegen.lattice_laws is None:
                tree = build_locator(partition, problem.u0_from_z, problem.u0_from_theta, spec.mpc.input_min,
                                     spec.mpc.input_max, max_table_bytes=spec.codegen.max_table_bytes,
                                     real_size=8 if real == "double" else 4, progress=progress, jobs=jobs)
            else:
                tree = build_tree(partition, problem.u0_from_z, problem.u0_from_theta, spec.mpc.input_min,
                                  spec.mpc.input_max, max_table_bytes=spec.codegen.max_table_bytes,
                                  progress=progress, lattice_laws=spec.codegen.lattice_laws, jobs=jobs)
        files = render(spec, tree, kf, targets=targets, real=real, n_regions=len(partition),
                       coverage=coverage_entry(coverage))
    return write_folder(files, out_dir, spec.name, force=force)


@contextlib.contextmanager
def _budget(spec, key):
    """A BudgetError from a stage, with the spec file and the key that sets the limit in front."""
    try:
        yield
    except BudgetError as exc:
        where = ": ".join(part for part in (spec.source, key) if part)
        raise BudgetError(f"{where}: {exc}") from None


@contextlib.contextmanager
def _infeasible(spec, problem):
    """An InfeasibleError from the enumerator, with the spec file and the key to change in front:
    the hard output limit without which the QP is feasible somewhere in the box, else ``explicit.box``."""
    try:
        yield
    except InfeasibleError as exc:
        key = _infeasibility_key(spec, problem)
        where = ": ".join(part for part in (spec.source, key) if part)
        raise InfeasibleError(f"{where}: {exc}") from None


def _feasible_somewhere(problem) -> bool:
    """Is there a theta in the box with a feasible QP? (One LP over (z, theta).)"""
    from scipy.optimize import linprog

    nz, nt = problem.A.shape[1], problem.lb.size
    result = linprog(np.zeros(nz + nt), A_ub=np.hstack([problem.A, -problem.B]), b_ub=problem.b,
                     bounds=[(None, None)] * nz + list(zip(problem.lb, problem.ub)), method="highs")
    return result.status != 2                   # 2: infeasible


def _infeasibility_key(spec, problem) -> str:
    from .formulation import build_mpqp
    from .spec import spec_from_dict

    hard = [spec.plant.outputs[limit.output] for limit in spec.mpc.output_limits if not limit.soft]
    if not hard or _feasible_somewhere(problem):
        return "explicit.box"
    for name in hard:
        raw = copy.deepcopy(spec.raw)
        del raw["mpc"]["limits"]["outputs"][name]
        try:
            if _feasible_somewhere(build_mpqp(spec_from_dict(raw, spec.source))):
                return f"mpc.limits.outputs.{name}"
        except (EmpcError, KeyError, TypeError):
            continue
    return "explicit.box"


# --------------------------------------------------------------------------------------------------
# Rendering: tree + filter -> {file name: bytes}


def render(spec, tree, kf, *, targets=TARGETS, real="double", n_regions=None, coverage=None) -> dict[str, bytes]:
    """The generated files (name -> content), ``manifest.json`` included.

    Parameters
    ----------
    spec : Spec
    tree : empc.tree.Tree
        The point-location tree of the spec's explicit law.
    kf : KalmanFilter
        The spec's estimator.
    targets, real
        As in :func:`compile`.
    n_regions : int, optional
        Critical regions of the partition; default ``len(tree.region_law)``.
    coverage : str or dict, optional
        The manifest's ``coverage`` entry (:func:`coverage_entry`); default ``"unchecked"``.
    """
    targets, real = _check_targets(targets), _check_real(real)
    _check_shapes(spec, tree, kf)
    spec_hash = spec_sha256(spec)
    context = _common_context(spec, tree, kf, spec_hash)
    env = _environment()
    files = {}
    if "python" in targets:
        files.update(_render_target(env, "python", spec.name, {**context, **_python_tables(tree, kf)}))
    if "c" in targets:
        files.update(_render_target(env, "c", spec.name, {**context, **_c_tables(tree, kf, real)}))
    for name, content in files.items():
        text = content.decode("utf-8")
        if "{{" in text or "{%" in text:
            raise RuntimeError(f"template markup left in the rendered {name}")
    files[MANIFEST] = _manifest(spec, tree, real, spec_hash, files, targets,
                                len(tree.region_law) if n_regions is None else n_regions,
                                "unchecked" if coverage is None else coverage)
    return files


def coverage_entry(report) -> str | dict:
    """The manifest's record of :func:`empc.mpqp.coverage.certify_coverage`: ``"certified"``, or the
    first failure with its point (``{"status": "hole" | "undecided", "point": theta, ...}``)."""
    if report["coverage"] == "certified":
        return "certified"
    return {"status": report["coverage"], "point": [float(x) for x in report["point"]],
            "region": int(report["region"]), "facet": int(report["facet"])}


def spec_sha256(spec) -> str:
    """sha256 of the spec as given (its canonical JSON)."""
    return hashlib.sha256(_canonical_json(spec_to_json(spec.raw)).encode("utf-8")).hexdigest()


def spec_to_json(raw):
    """The spec's parsed TOML as JSON data: non-finite floats become ``{"$float": "inf"}`` etc."""
    if isinstance(raw, dict):
        return {str(k): spec_to_json(v) for k, v in raw.items()}
    if isinstance(raw, (list, tuple)):
        return [spec_to_json(v) for v in raw]
    if isinstance(raw, float) and not math.isfinite(raw):
        return {"$float": repr(raw)}
    if isinstance(raw, (bool, int, float, str)):
        return raw
    raise OutputError(f"the spec holds a value JSON cannot store: {raw!r}")


def spec_from_json(data):
    """Inverse of :func:`spec_to_json`."""
    if isinstance(data, dict):
        if set(data) == {"$float"}:
            return float(data["$float"])
        return {k: spec_from_json(v) for k, v in data.items()}
    if isinstance(data, list):
        return [spec_from_json(v) for v in data]
    return data


def _canonical_json(data) -> str:
    return json.dumps(data, sort_keys=True, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


@functools.lru_cache(maxsize=1)
def _environment() -> jinja2.Environment:
    """The one jinja Environment of the code generator (STYLE.md)."""
    if not TEMPLATES.is_dir():
        raise OutputError(f"the code templates are missing: {TEMPLATES}")
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), undefined=jinja2.StrictUndefined,
                              keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True,
                              autoescape=False)


def _render_target(env, target, name, context) -> dict[str, bytes]:
    files = {}
    for template in sorted(p.name for p in (TEMPLATES / target).glob("*.j2")):
        out = template[:-len(".j2")].replace("controller", name, 1)
        files[out] = env.get_template(f"{target}/{template}").render(context).encode("utf-8")
    return files


def _check_targets(targets) -> tuple[str, ...]:
    if isinstance(targets, str):
        targets = (targets,)
    targets = tuple(dict.fromkeys(targets))
    bad = [t for t in targets if t not in TARGETS]
    if bad or not targets:
        raise ValueError(f"targets must be a non-empty selection of {TARGETS}, got {targets!r}")
    return tuple(t for t in TARGETS if t in targets)


def _check_real(real) -> str:
    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, got {real!r}")
    return real


def _check_shapes(spec, tree, kf):
    nt, nu = spec.n_theta, spec.nu
    if tree.n_theta != nt or tree.nu != nu or kf.nu != nu:
        raise ValueError(f"tree ({tree.n_theta} parameters, {tree.nu} inputs) and filter ({kf.nu} inputs) "
                         f"do not match the spec ({nt} parameters, {nu} inputs)")
    n_up = nu if spec.mpc.uses_input_rate else 0
    if kf.n_state + n_up + len(spec.mpc.tracked) != nt:
        raise ValueError("the filter's state, u_prev and references do not make up theta")


# --------------------------------------------------------------------------------------------------
# Numbers as text


def _double(x) -> str:
    """A finite double as the shortest text that reads back the same, in Python and C."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write the non-finite number {x!r} into a table")
    return repr(x)


def _single(x) -> str:
    """A finite double rounded to float, as %.9g (a float round trip) with '.' or 'e' and 'f'."""
    x = float(x)
    if not math.isfinite(x) or abs(x) > _FLOAT_MAX:
        raise ValueError(f"cannot write {x!r} into a float table")
    text = "%.9g" % float(np.float32(x))        # the float's own shortest-safe text: C reads it back exactly
    if "." not in text and "e" not in text:
        text += ".0"
    return text + "f"


def _python_bound(x) -> str:
    x = float(x)
    if math.isnan(x):
        raise ValueError("an input bound is nan")
    return ("-math.inf" if x < 0 else "math.inf") if math.isinf(x) else _double(x)


def _c_bound(x, number) -> str:
    x = float(x)
    if math.isnan(x):
        raise ValueError("an input bound is nan")
    return ("-INFINITY" if x < 0 else "INFINITY") if math.isinf(x) else number(x)


def _tuple(items) -> str:
    """A Python tuple display of already formatted items."""
    items = list(items)
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


# --------------------------------------------------------------------------------------------------
# Template contexts


def _u_rest(tree) -> np.ndarray:
    """The fallback and initial input: 0 clipped to the input bounds."""
    return np.clip(np.zeros(tree.nu), tree.u_min, tree.u_max)


def _common_context(spec, tree, kf, spec_hash) -> dict:
    from . import __version__

    plant = spec.plant
    n_up = spec.nu if spec.mpc.uses_input_rate else 0
    theta_names = list(spec.theta_names)
    return {
        "name": spec.name,
        "NAME": spec.name.upper(),
        "version": __version__,
        "spec_sha256": spec_hash,
        "sample_time": _double(spec.sample_time),
        "theta_names": theta_names,
        "theta_rows": [f"{i:3d}  {n}" for i, n in enumerate(theta_names)],
        "theta_names_py": _tuple(repr(n) for n in theta_names),
        "input_names_py": _tuple(repr(n) for n in plant.inputs),
        "measured_names_py": _tuple(repr(plant.outputs[i]) for i in plant.measured),
        "reference_names_py": _tuple(repr(plant.outputs[i]) for i in spec.mpc.tracked),
        "input_names": ", ".join(plant.inputs),
        "measured_names": ", ".join(plant.outputs[i] for i in plant.measured),
        "reference_names": ", ".join(plant.outputs[i] for i in spec.mpc.tracked) or "(none)",
        "n_theta": str(spec.n_theta),
        "nu": str(spec.nu),
        "n_measured": str(kf.n_measured),
        "n_reference": str(len(spec.mpc.tracked)),
        "n_state": str(kf.n_state),
        "n_u_prev": str(n_up),
        "n_nodes": str(tree.n_nodes),
        "n_laws": str(tree.n_laws),
        "n_feasible": str(len(tree.feasible_e)),
        "n_bounds": str(int(tree.feasible_bounds.sum())),
        "n_facets": str(int((~tree.feasible_bounds).sum())),
        "depth": str(tree.depth),
        "n_lattices": tree.n_lattices,
        "max_pieces": str(tree.most_pieces),
        "root": str(int(tree.root)),
        "status_ok": str(STATUS_OK),
        "status_outside": str(STATUS_OUTSIDE),
        "status_invalid": str(STATUS_INVALID),
    }


def _bounds(tree):
    """Theta_f's rows with one coefficient: (index j, coefficient c, offset e) of c theta_j <= e."""
    E = np.asarray(tree.feasible_E, float)[tree.feasible_bounds]
    j = np.argmax(E != 0, axis=1)
    return j, E[np.arange(len(E)), j], np.asarray(tree.feasible_e, float)[tree.feasible_bounds]


def _python_tables(tree, kf) -> dict:
    def rows(M):
        return [_tuple(_double(v) for v in row) for row in np.asarray(M, float)]

    laws = [_tuple(_tuple(_double(v) for v in row) for row in F) for F in np.asarray(tree.law_F, float)]
    return {
        "margin": _double(FEASIBLE_MARGIN),
        "node_a": rows(np.asarray(tree.node_a, float).reshape(tree.n_nodes, tree.n_theta)),
        "node_b": [_double(v) for v in tree.node_b],
        "node_left": [str(int(v)) for v in tree.node_left],
        "node_right": [str(int(v)) for v in tree.node_right],
        "lattice_law": [_tuple(str(int(v)) for v in tree.lattice_law[i:j])
                        for i, j in zip(tree.lattice_first[:-1], tree.lattice_first[1:])],
        "term_mask": [_tuple(_tuple(str(int(v)) for v in tree.term_mask[i:j])
                             for i, j in zip(first[:-1], first[1:]))
                      for first in _lattice_term_first(tree)],
        "law_F": laws,
        "law_g": rows(tree.law_g),
        "bounds": [_tuple([str(j), _double(c), _double(e)]) for j, c, e in zip(*_bounds(tree))],
        "facet_E": rows(np.asarray(tree.feasible_E[~tree.feasible_bounds], float).reshape(-1, tree.n_theta)),
        "facet_e": [_double(v) for v in tree.feasible_e[~tree.feasible_bounds]],
        "u_min": _tuple(_python_bound(v) for v in tree.u_min),
        "u_max": _tuple(_python_bound(v) for v in tree.u_max),
        "u_rest": _tuple(_double(v) for v in _u_rest(tree)),
        "kf_A": rows(kf.A),
        "kf_B": rows(kf.B),
        "kf_C": rows(kf.C),
        "kf_D": rows(kf.D),
        "kf_L": rows(kf.L),
    }


def _lattice_term_first(tree):
    """Per lattice leaf, the offsets of its inputs' term lists in ``term_mask`` (nu + 1 each)."""
    return [tree.term_first[b * tree.nu:(b + 1) * tree.nu + 1] for b in range(tree.n_lattices)]


def _c_tables(tree, kf, real) -> dict:
    from .tree import lattice_bytes

    number = _double if real == "double" else _single

    def rows(M, pad_width=1):
        """Lines of a flat C initializer, one per row; one zero when empty (C has no empty arrays)."""
        M = np.asarray(M, float)
        lines = [", ".join(number(v) for v in row) for row in M.reshape(M.shape[0], -1)] if M.size else []
        return lines or [", ".join([number(0.0)] * pad_width)]

    def ints(values):
        return [", ".join(str(int(v)) for v in values)] if len(values) else ["0"]

    law_bytes, mask_bytes = lattice_bytes(tree.n_laws, tree.most_pieces)
    node_a = np.asarray(tree.node_a, float).reshape(tree.n_nodes, tree.n_theta)
    law_F = np.asarray(tree.law_F, float).reshape(tree.n_laws * tree.nu, tree.n_theta)
    return {
        "real": real,
        "margin": number(FEASIBLE_MARGIN),
        "node_a": rows(node_a),
        "node_b": rows(np.asarray(tree.node_b, float).reshape(-1, 1)),
        "node_left": ints(tree.node_left),
        "node_right": ints(tree.node_right),
        "lattice_first": ints(tree.lattice_first),
        "lattice_law": ints(tree.lattice_law),
        "term_first": ints(tree.term_first),
        "term_mask": [", ".join(f"{int(v)}U" for v in tree.term_mask)],
        "law_index_type": _UINT_LEAST[law_bytes],
        "mask_type": _UINT_LEAST[mask_bytes],
        "law_F": rows(law_F),
        "law_g": rows(tree.law_g),
        "bound_index": ints(_bounds(tree)[0]),
        "bound_coef": rows(_bounds(tree)[1].reshape(-1, 1)),
        "bound_e": rows(_bounds(tree)[2].reshape(-1, 1)),
        "facet_E": rows(np.asarray(tree.feasible_E[~tree.feasible_bounds], float).reshape(-1, tree.n_theta)),
        "facet_e": rows(np.asarray(tree.feasible_e[~tree.feasible_bounds], float).reshape(-1, 1)),
        "u_min": ", ".join(_c_bound(v, number) for v in tree.u_min),
        "u_max": ", ".join(_c_bound(v, number) for v in tree.u_max),
        "u_rest": ", ".join(number(v) for v in _u_rest(tree)),
        "kf_A": rows(kf.A),
        "kf_B": rows(kf.B),
        "kf_C": rows(kf.C),
        "kf_D": rows(kf.D),
        "kf_L": rows(kf.L),
        "table_bytes": str(tree.table_bytes(real_size=8 if real == "double" else 4)),
        **_index_types(tree),
    }


def _index_types(tree) -> dict:
    """The C types of the child tables and of the node, leaf and row indices: int while every index
    (times n_theta, as the code forms it) fits a 16-bit int, else int_least32_t and long."""
    largest = max(tree.n_nodes, tree.n_laws * tree.nu, len(tree.feasible_e)) * tree.n_theta
    if largest > 2**31 - 1:
        raise ValueError(f"the tree's tables are too large to index in C ({largest} entries)")
    wide = largest > _INT_MAX
    return {"wide_index": wide, "child_type": "int_least32_t" if wide else "int",
            "index_type": "long" if wide else "int"}


def _manifest(spec, tree, real, spec_hash, files, targets, n_regions, coverage) -> bytes:
    from . import __version__

    file_hashes = {name: hashlib.sha256(content).hexdigest() for name, content in sorted(files.items())}
    content = hashlib.sha256("".join(f"{h}  {n}\n" for n, h in file_hashes.items()).encode()).hexdigest()
    real_size = 8 if real == "double" else 4
    theta = [{"name": n, "min": float(lo), "max": float(hi)}
             for n, lo, hi in zip(spec.theta_names, spec.explicit.theta_min, spec.explicit.theta_max)]
    plant = spec.plant
    manifest = {
        "name": spec.name,
        "empc_version": __version__,
        "generator": "empc",
        "targets": list(targets),
        "real": real,
        "spec": spec_to_json(spec.raw),
        "spec_sha256": spec_hash,
        "content_sha256": content,
        "files": file_hashes,
        "sample_time": float(spec.sample_time),
        "theta": theta,
        "inputs": [{"name": n, "min": _json_bound(lo), "max": _json_bound(hi)}
                   for n, lo, hi in zip(plant.inputs, tree.u_min, tree.u_max)],
        "measured": [plant.outputs[i] for i in plant.measured],
        "references": [plant.outputs[i] for i in spec.mpc.tracked],
        "estimator_states": [f"x.{s}" for s in plant.states] + list(spec.theta_names[spec.nx:spec.nx + spec.nd]),
        "regions": int(n_regions),
        "coverage": coverage,
        "laws": int(tree.n_laws),
        "depth": int(tree.depth),
        "nodes": int(tree.n_nodes),
        "lattice_leaves": int(tree.n_lattices),
        "table_bytes": int(tree.table_bytes(real_size=real_size)),
        "worst_case_multiply_adds": int(tree.worst_case_multiply_adds()),
        "status": {"0": "inside Theta_f", "1": "outside Theta_f (fallback law, clipped)",
                   "2": "non-finite input (u = 0 clipped to the bounds)"},
    }
    return _canonical_json(manifest).encode("utf-8")


def _json_bound(x):
    x = float(x)
    return x if math.isfinite(x) else None


# --------------------------------------------------------------------------------------------------
# Writing: a temporary folder next to the target, moved into place when complete
