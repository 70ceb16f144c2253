"""Rendering: a tree and a Kalman filter to the generated files' contents (docs/design.md, "Generated
controller").

Templates (``codegen_templates/<target>/*.j2``) hold layout only: every number is computed here and
passed in as text, doubles as ``repr(float(x))`` (shortest round trip, valid in C as well), floats as
``%.9g`` of the value rounded to float, with an ``f`` suffix; NaN and infinities are refused (input
bounds excepted: ``math.inf`` / ``REAL_INFINITY``, the C's own, without <math.h>). Output file names come
from the template names, ``controller`` replaced by the controller's name.
"""

from __future__ import annotations

import functools
import math

import jinja2
import numpy as np

from empc import tolerances as tol
from empc.codegen.manifest import manifest, spec_sha256, tube_entry
from empc.codegen.output import MANIFEST, OutputError
from empc.resources import templates_dir

TEMPLATES = templates_dir()
TARGETS = ("python", "c")
#: The spec as TOML (Spec.to_toml), written beside the generated files and hashed in the manifest.
SPEC_FILE = "spec.toml"
REALS = ("double", "float", "fixed")

#: The C99 type of a lattice table entry of each byte size (``tree.lattice_bytes``).
_UINT_LEAST = {1: "uint_least8_t", 2: "uint_least16_t", 4: "uint_least32_t"}

#: Status codes of ``evaluate`` / ``<name>_evaluate`` (docs/design.md).
STATUS_OK, STATUS_OUTSIDE, STATUS_INVALID = 0, 1, 2

#: theta is inside Theta_f when no facet of it is violated by more than this (as in the tree).
FEASIBLE_MARGIN = tol.LOCATE

_FLOAT_MAX = float(np.finfo(np.float32).max)

#: The largest int C99 guarantees (INT_MAX >= 32767).
_INT_GUARANTEED = 32767


# --------------------------------------------------------------------------------------------------
# Rendering: tree + filter -> {file name: bytes}


def render(spec, tree, kf, *, targets=TARGETS, real="double", n_regions=None, coverage=None,
           invariance=None, progress=None) -> dict[str, bytes]:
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
    invariance : str or dict, optional
        The manifest's ``invariance`` entry (:func:`invariance_entry`); default ``"unchecked"``.
    progress : callable, optional
        Called with ``{"files": done, "done": targets done, "total": targets}`` as each target's files
        are rendered (a large controller's take tens of seconds).
    """
    targets, real = check_targets(targets), check_real(real)
    _check_shapes(spec, tree, kf)
    spec_hash = spec_sha256(spec)
    context = _common_context(spec, tree, kf, spec_hash)
    tightening = _tube(spec)
    env = _environment()
    files = {}
    report = progress or (lambda info: None)
    fixed = _fixed(spec, tree, kf) if real == "fixed" else None
    for done, target in enumerate(targets):
        report({"files": len(files), "done": done, "total": len(targets)})
        if fixed is not None:
            tables = _fixed_tables(context, fixed, target, tree)
        else:
            tables = _python_tables(tree, kf) if target == "python" else _c_tables(tree, kf, real)
        tube_tables = _tube_tables(tightening, target, real)
        folder = f"{target}_fixed" if fixed is not None else target
        files.update(_render_target(env, folder, spec.name, {**context, **tables, **tube_tables}))
    report({"files": len(files), "done": len(targets), "total": len(targets)})
    for name, content in files.items():
        text = content.decode("utf-8")
        if "{{" in text or "{%" in text:
            raise RuntimeError(f"template markup left in the rendered {name}")
    files[SPEC_FILE] = spec.to_toml().encode("utf-8")      # load_spec of it gives the same Spec
    files[MANIFEST] = manifest(spec, tree, real, spec_hash, files, targets,
                                len(tree.region_law) if n_regions is None else n_regions,
                                "unchecked" if coverage is None else coverage,
                                "unchecked" if invariance is None else invariance,
                                tube=None if tightening is None else tube_entry(*tightening),
                                fixed=None if fixed is None else _fixed_manifest(fixed))
    return files


def _tube(spec):
    """(Tube, LinearModel) of a tube MPC spec (:func:`empc.formulation.tube`), else None."""
    if spec.mpc.tube is None:
        return None
    from empc.formulation import tube
    from empc.plant.model import plant_model

    model = plant_model(spec)
    return tube(spec, model), model


def _tube_tables(tightening, target, real) -> dict:
    """The tube's gain and nominal model for a target's template (``tube`` False without one)."""
    if tightening is None:
        return {"tube": False}
    found, model = tightening
    number = _double if target == "python" or real == "double" else _single
    if target == "python":
        def rows(M):
            return [_tuple(number(v) for v in row) for row in np.asarray(M, float)]
    else:
        def rows(M):
            return [", ".join(number(v) for v in row) for row in np.asarray(M, float)]
    return {"tube": True, "tube_K": rows(found.K), "tube_A": rows(model.A), "tube_B": rows(model.B)}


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


def _fixed(spec, tree, kf):
    """The fixed-point tables (empc.codegen.fixed); what it cannot represent is a SpecError on
    codegen.real."""
    from empc.codegen.fixed import FixedPointError, fixed_tables
    from empc.errors import SpecError

    check_fixed_tube(spec)
    try:
        return fixed_tables(tree, kf, spec.explicit.theta_min, spec.explicit.theta_max, FEASIBLE_MARGIN)
    except FixedPointError as exc:
        raise SpecError(f"real = \"fixed\": {exc}", spec.source, "codegen.real") from None


def check_fixed_tube(spec) -> None:
    """A SpecError on codegen.real for a fixed-point tube controller (its nominal model is not ported)."""
    from empc.errors import SpecError

    if spec.mpc.tube is not None:
        raise SpecError("real = \"fixed\" does not support the tube controller (its nominal model is not ported)",
                        spec.source, "codegen.real")


def _fixed_manifest(ft) -> dict:
    """The manifest's ``fixed`` entry: the Q formats, the arithmetic and the certified bound."""
    return {"theta_frac_bits": list(ft.theta_frac), "u_frac_bits": list(ft.u_frac),
            "y_frac_bits": list(ft.y_frac), "value": "int32 t = floor(v 2^s + 1/2) saturated; v = t 2^-s",
            "arithmetic": "int32 coefficients, int64 sums (|sum| <= 2^62 for any input), results rounded "
                          "half up and saturated",
            "table_bytes": fixed_table_bytes(ft), "bound": ft.bound}


def fixed_table_bytes(ft) -> int:
    """Bytes of a fixed build's tables: int32 coefficients, int64 offsets and constants, int children and
    bound indices (4), one-byte shifts and bound sides."""
    n = len(ft.theta_frac)
    nodes = len(ft.nodes) * (4 * n + 8 + 8)
    laws = sum(len(rows) for rows in ft.laws) * (4 * n + 8 + 1)
    bounds = len(ft.bound_index) * (4 + 1 + 8) + len(ft.facets) * (4 * n + 8)
    kf = sum(4 * len(r.coef) + 1 for rows in ft.kf.values() for r, _ in rows)
    return nodes + laws + bounds + kf + 3 * 4 * len(ft.u_frac)


def _fixed_tables(context, ft, target, tree) -> dict:
    """The template context of a fixed build's ``target``: the integer tables as text."""
    common = {
        "theta_rows": [f"{i:3d}  {name}  (s = {s})" for i, (name, s) in enumerate(zip(context["theta_names"],
                                                                                     ft.theta_frac))],
        "u_error": repr(float(ft.bound["u_error"])),
        "n_feasible": str(len(ft.bound_index) + len(ft.facets)),
        "n_bounds": str(len(ft.bound_index)), "n_facets": str(len(ft.facets)),
        "table_bytes": str(fixed_table_bytes(ft)),
    }
    if target == "python":
        ints = _tuple

        def row(values):
            return ints(str(int(v)) for v in values)

        return {
            **common,
            "theta_frac_py": row(ft.theta_frac), "u_frac_py": row(ft.u_frac), "y_frac_py": row(ft.y_frac),
            "u_min": row(ft.u_min), "u_max": row(ft.u_max), "u_rest": row(ft.u_rest),
            "node_a": [row(r.coef) for r in ft.nodes], "node_b": [str(r.const * -1) for r in ft.nodes],
            "node_left": [str(int(v)) for v in tree.node_left],
            "node_right": [str(int(v)) for v in tree.node_right],
            "law_F": [ints(row(r.coef) for r in rows) for rows in ft.laws],
            "law_g": [row(r.const for r in rows) for rows in ft.laws],
            "law_shift": [row(shift) for shift in ft.law_shift],
            "bounds": [row(v) for v in zip(ft.bound_index, ft.bound_upper, ft.bound_threshold)],
            "facet_a": [row(r.coef) for r in ft.facets], "facet_b": [str(-r.const) for r in ft.facets],
            **{f"kf_{key}_py": [ints([row(r.coef), str(k)]) for r, k in ft.kf[key]]
               for key in ("innovation", "correct", "predict")},
        }

    def csv(values):
        return ", ".join(str(v) for v in values)

    def lines(values):
        values = [str(int(v)) for v in values]
        return [", ".join(values)] if values else ["0"]

    def int64(values):
        return [f"INT64_C({int(v)})" for v in values] or ["0"]

    return {
        **common,
        "theta_frac": csv(ft.theta_frac), "u_frac": csv(ft.u_frac), "y_frac": csv(ft.y_frac),
        "u_min": csv(ft.u_min), "u_max": csv(ft.u_max), "u_rest": csv(ft.u_rest),
        "node_a": [csv(r.coef) for r in ft.nodes] or ["0"],
        "node_b": int64(-r.const for r in ft.nodes),
        "node_left": lines(tree.node_left), "node_right": lines(tree.node_right),
        "law_F": [csv(r.coef) for rows in ft.laws for r in rows],
        "law_g": int64(r.const for rows in ft.laws for r in rows),
        "law_shift": lines(k for shift in ft.law_shift for k in shift),
        "bound_index": lines(ft.bound_index), "bound_upper": lines(ft.bound_upper),
        "bound_t": int64(ft.bound_threshold),
        "facet_a": [csv(r.coef) for r in ft.facets] or ["0"],
        "facet_b": int64(-r.const for r in ft.facets),
        **{f"kf_{key}": [csv(r.coef) for r, _ in ft.kf[key]] or ["0"]
           for key in ("innovation", "correct", "predict")},
        **{f"kf_{key}_shift": csv(k for _, k in ft.kf[key]) or "1"
           for key in ("innovation", "correct", "predict")},
    }


def check_targets(targets) -> tuple[str, ...]:
    if isinstance(targets, str):
        targets = (targets,)
    targets = tuple(dict.fromkeys(targets))
    bad = [t for t in targets if t not in TARGETS]
    if bad or not targets:
        raise ValueError(f"targets must be a non-empty selection of {TARGETS}, got {targets!r}")
    return tuple(t for t in TARGETS if t in targets)


def check_real(real) -> str:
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
    return ("-REAL_INFINITY" if x < 0 else "REAL_INFINITY") if math.isinf(x) else number(x)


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
    from empc.version import __version__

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
        "kind": tree.kind,
        "n_nodes": str(tree.n_nodes),
        "n_laws": str(tree.n_laws),
        "depth": str(tree.depth),
        "n_lattices": tree.n_lattices,
        "root": str(int(tree.root)),
        **(_tree_counts(tree) if tree.kind == "tree" else _walk_counts(tree)),
        "status_ok": str(STATUS_OK),
        "status_outside": str(STATUS_OUTSIDE),
        "status_invalid": str(STATUS_INVALID),
    }


def _tree_counts(tree) -> dict:
    return {"n_feasible": str(len(tree.feasible_e)), "n_bounds": str(int(tree.feasible_bounds.sum())),
            "n_facets": str(int((~tree.feasible_bounds).sum())), "max_pieces": str(tree.most_pieces)}


def _walk_counts(locator) -> dict:
    return {"n_regions": str(locator.n_regions), "n_planes": str(locator.n_planes),
            "max_steps": str(locator.max_steps)}


def _bounds(tree):
    """Theta_f's rows with one coefficient: (index j, coefficient c, offset e) of c theta_j <= e."""
    E = np.asarray(tree.feasible_E, float)[tree.feasible_bounds]
    j = np.argmax(E != 0, axis=1)
    return j, E[np.arange(len(E)), j], np.asarray(tree.feasible_e, float)[tree.feasible_bounds]


def _python_tables(tree, kf) -> dict:
    def rows(M):
        return [_tuple(_double(v) for v in row) for row in np.asarray(M, float)]

    laws = [_tuple(_tuple(_double(v) for v in row) for row in F) for F in np.asarray(tree.law_F, float)]
    if tree.kind == "walk":
        return {**_python_walk_tables(tree, rows), **_python_common(tree, kf, laws, rows)}
    return {**_python_tree_tables(tree, rows), **_python_common(tree, kf, laws, rows)}


def _python_walk_tables(w, rows) -> dict:
    def ints(values):
        return _tuple(str(int(v)) for v in values)

    first, nfirst = w.region_first, w.nbr_first
    return {
        "box_lo": _tuple(_double(v) for v in w.box_lo),
        "box_hi": _tuple(_double(v) for v in w.box_hi),
        "node_dim": ints(w.node_dim),
        "node_left": ints(w.node_left),
        "node_right": ints(w.node_right),
        "leaf_region": ints(w.leaf_region),
        "leaf_start": ints(w.leaf_start),
        "start_point": rows(w.start_point),
        "plane_a": rows(w.plane_a),
        "plane_b": _tuple(_double(v) for v in w.plane_b),
        "region_rows": [ints(w.row_code[first[r]:first[r + 1]]) for r in range(w.n_regions)],
        "neighbours": [_tuple(ints(w.nbr[nfirst[i]:nfirst[i + 1]]) for i in range(first[r], first[r + 1]))
                       for r in range(w.n_regions)],
        "region_law": ints(w.region_law),
    }


def _python_tree_tables(tree, rows) -> dict:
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
        "bounds": [_tuple([str(j), _double(c), _double(e)]) for j, c, e in zip(*_bounds(tree))],
        "facet_E": rows(np.asarray(tree.feasible_E[~tree.feasible_bounds], float).reshape(-1, tree.n_theta)),
        "facet_e": [_double(v) for v in tree.feasible_e[~tree.feasible_bounds]],
    }


def _python_common(tree, kf, laws, rows) -> dict:
    return {
        "margin": _double(FEASIBLE_MARGIN),
        "law_F": laws,
        "law_g": rows(tree.law_g),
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

    number = _double if real == "double" else _single

    def rows(M, pad_width=1):
        """Lines of a flat C initializer, one per row; one zero when empty (C has no empty arrays)."""
        M = np.asarray(M, float)
        lines = [", ".join(number(v) for v in row) for row in M.reshape(M.shape[0], -1)] if M.size else []
        return lines or [", ".join([number(0.0)] * pad_width)]

    def ints(values, per_line=None):
        values = [str(int(v)) for v in values]
        if not values:
            return ["0"]
        if per_line is None:
            return [", ".join(values)]
        return [", ".join(values[i:i + per_line]) for i in range(0, len(values), per_line)]

    if tree.kind == "walk":
        return {**_c_walk_tables(tree, rows, ints, number), **_c_common(tree, kf, real, rows, number)}
    return {**_c_tree_tables(tree, rows, ints), **_c_common(tree, kf, real, rows, number)}


def _c_walk_tables(w, rows, ints, number) -> dict:
    n = w.n_theta
    # the largest offset formed in the evaluator's index type: a hyperplane's or law's row, a table's index
    offsets = max(w.n_planes * (n + 1), w.n_laws * w.nu * n + n, len(w.start_point) * n, 2 * w.n_planes, len(w.nbr) + 1,
                  w.n_rows + 1, 2 * (w.n_nodes + w.n_leaves))
    return {
        "box_lo": ", ".join(number(v) for v in w.box_lo),
        "box_hi": ", ".join(number(v) for v in w.box_hi),
        "kd": ints(kd_entries(w).reshape(-1), 16),
        "start_point": rows(w.start_point),
        "plane": rows(np.hstack([w.plane_a, np.asarray(w.plane_b, float).reshape(-1, 1)])),
        "row_code": [", ".join(str(int(v)) for v in w.row_code[w.region_first[r]:w.region_first[r + 1]])
                     for r in range(w.n_regions)],
        "region_first": ints(w.region_first, 16),
        **_c_neighbours(w, ints),
        "region_law": ints(w.region_law, 16),
        **_index_types(offsets),
    }


def kd_entries(w) -> np.ndarray:
    """The k-d tree's nodes and leaves as one table in pre-order (left first), two indices an entry: a node
    (d, the entry of its right child), its left child the next entry; a leaf (-(region + 1), start). A
    descent that goes left reads the next entry, often on the same cache line, and a leaf lies beside its
    parent or sibling (cartpole_2n Nu = 20 under cachegrind: 10 % fewer misses of a 1 MB cache than
    separate node and leaf tables)."""
    left, right = np.asarray(w.node_left).tolist(), np.asarray(w.node_right).tolist()
    size = [0] * w.n_nodes                       # entries in each node's subtree; children follow parents
    for c in range(w.n_nodes - 1, -1, -1):
        size[c] = 1 + (size[left[c]] if left[c] >= 0 else 1) + (size[right[c]] if right[c] >= 0 else 1)
    kd = np.zeros((w.n_nodes + w.n_leaves, 2), np.int64)
    at = [0] * w.n_nodes                         # each node's entry
    leaf_at = np.zeros(w.n_leaves, np.int64)
    for c in range(w.n_nodes):
        first_right = at[c] + 1 + (size[left[c]] if left[c] >= 0 else 1)
        for child, entry in ((left[c], at[c] + 1), (right[c], first_right)):
            if child >= 0:
                at[child] = entry
            else:
                leaf_at[-(child + 1)] = entry
        kd[at[c]] = (w.node_dim[c], first_right)
    kd[leaf_at, 0] = -(np.asarray(w.leaf_region, np.int64) + 1)
    kd[leaf_at, 1] = w.leaf_start
    return kd


def _c_neighbours(w, ints) -> dict:
    """Row i's neighbour in place, ``row_nbr[i]``: the region across it, -1 for none (Theta_f's boundary),
    or -(k + 2) for a row with several, listed in ``multi_nbr[multi_first[k] .. multi_first[k + 1] - 1]``."""
    count = np.diff(w.nbr_first)
    several = np.flatnonzero(count > 1)
    row_nbr = np.full(len(count), -1, np.int64)
    one = count == 1
    row_nbr[one] = w.nbr[w.nbr_first[:-1][one]]
    row_nbr[several] = -(np.arange(len(several)) + 2)
    multi_first = np.concatenate([[0], np.cumsum(count[several])])
    multi_nbr = np.concatenate([w.nbr[w.nbr_first[i]:w.nbr_first[i + 1]] for i in several]) if len(several) else []
    return {"row_nbr": ints(row_nbr, 16), "multi_first": ints(multi_first, 16), "multi_nbr": ints(multi_nbr, 16)}


def _c_tree_tables(tree, rows, ints) -> dict:
    from empc.tree import lattice_bytes

    law_bytes, mask_bytes = lattice_bytes(tree.n_laws, tree.most_pieces)
    # The largest offset the evaluator forms in int (node * N_THETA, row * N_THETA, ...): C guarantees
    # int only to 32767, so beyond that the C states its need and refuses a narrower int.
    offsets = max(tree.n_nodes * tree.n_theta, tree.n_laws * tree.nu * tree.n_theta + tree.n_theta,
                  len(tree.feasible_e) * tree.n_theta, len(tree.term_mask), len(tree.lattice_law))
    node_a = np.asarray(tree.node_a, float).reshape(tree.n_nodes, tree.n_theta)
    return {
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
        "bound_index": ints(_bounds(tree)[0]),
        "bound_coef": rows(_bounds(tree)[1].reshape(-1, 1)),
        "bound_e": rows(_bounds(tree)[2].reshape(-1, 1)),
        "facet_E": rows(np.asarray(tree.feasible_E[~tree.feasible_bounds], float).reshape(-1, tree.n_theta)),
        "facet_e": rows(np.asarray(tree.feasible_e[~tree.feasible_bounds], float).reshape(-1, 1)),
        **_index_types(offsets),
    }


def _c_common(tree, kf, real, rows, number) -> dict:
    law_F = np.asarray(tree.law_F, float).reshape(tree.n_laws * tree.nu, tree.n_theta)
    return {
        "real": real,
        "margin": number(FEASIBLE_MARGIN),
        "law_F": rows(law_F),
        "law_g": rows(tree.law_g),
        "u_min": ", ".join(_c_bound(v, number) for v in tree.u_min),
        "u_max": ", ".join(_c_bound(v, number) for v in tree.u_max),
        "u_rest": ", ".join(number(v) for v in _u_rest(tree)),
        "kf_A": rows(kf.A),
        "kf_B": rows(kf.B),
        "kf_C": rows(kf.C),
        "kf_D": rows(kf.D),
        "kf_L": rows(kf.L),
        "table_bytes": str(tree.table_bytes(real_size=8 if real == "double" else 4)),
    }


def _index_types(offsets) -> dict:
    """The C types of the child tables and of the node, leaf and row indices: int while the largest offset
    the evaluator forms fits C's guaranteed int, else int_least32_t and long (and the #error guard on
    INT_MAX for the offsets that stay int)."""
    if offsets > 2**31 - 1:
        raise ValueError(f"the tree's tables are too large to index in C ({offsets} entries)")
    wide = offsets > _INT_GUARANTEED
    return {"wide_index": wide, "child_type": "int_least32_t" if wide else "int",
            "index_type": "long" if wide else "int", "index_limit": offsets if wide else 0}


# --------------------------------------------------------------------------------------------------
# Writing: a temporary folder next to the target, moved into place when complete
