"""Fuzzing the product users hold and its front door: the generated controller (Python and C, the C built
with AddressSanitizer and UndefinedBehaviorSanitizer) against docs/design.md's "Generated controller"
contract, and the spec loader against "every bad input is a SpecError".

Invariants (docs/design.md): status in {0, 1, 2}; status 2 exactly when an input is NaN/Inf; u finite and
within [U_MIN, U_MAX]; status 0 only inside Theta_f; a controller's estimate is not poisoned by a bad
measurement. Hypothesis runs derandomised without an example database; numpy draws use fixed seeds.
"""

import copy
import json
import math
import os
import subprocess
import tempfile
import tomllib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import empc
from empc.errors import SpecError
from empc.spec import Spec, load_spec, spec_from_dict
from empc.verify.check import C_FLAGS, find_compiler, import_generated

ROOT = Path(__file__).resolve().parent.parent
FOLDER = ROOT / "generated" / "cartpole_2n"
HARNESS = Path(__file__).resolve().parent / "fuzz_harness.c"
EXAMPLES = ("cartpole_2n", "cartpole_1n", "cartpole_free")

SANITIZE = ("-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-g")
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=1",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}

#: Hypothesis: deterministic, no example database written into the tree.
FUZZ = dict(deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])

#: Vectors fed to each C harness run (the brief: at least 100,000).
C_VECTORS = 120_000

#: Slack on the feasibility test beyond the generated margin: the rounding of E theta - e in the real type.
FEASIBILITY_SLACK = {"double": 1e-12, "float": 1e-6}

MAX = np.finfo(float).max
SPECIALS = (math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, MAX, -MAX, 5e-324, -5e-324,
            2.2250738585072014e-308, -2.2250738585072014e-308, 1e300, -1e300, 1e-300, -1e-300)


@pytest.fixture(scope="module")
def py():
    return import_generated(FOLDER / "cartpole_2n.py")


@pytest.fixture(scope="module")
def manifest():
    return json.loads((FOLDER / "manifest.json").read_text())


@pytest.fixture(scope="module")
def law(py, manifest):
    """What the invariants need: bounds, box, the feasible set's tables."""
    return Law(py, manifest)


class Law:
    def __init__(self, py, manifest):
        self.n_theta, self.nu = py.N_THETA, py.N_U
        self.n_measured, self.n_reference, self.n_state = py.N_MEASURED, py.N_REFERENCE, py.N_STATE
        self.u_min, self.u_max = np.array(py.U_MIN), np.array(py.U_MAX)
        self.lb = np.array([t["min"] for t in manifest["theta"]])
        self.ub = np.array([t["max"] for t in manifest["theta"]])
        bounds = np.zeros((len(py._BOUNDS), self.n_theta))          # rows c theta_j <= e, then the others
        for i, (j, c, _) in enumerate(py._BOUNDS):
            bounds[i, j] = c
        self.E = np.vstack([bounds, np.array(py._FACET_E).reshape(-1, self.n_theta)])
        self.e = np.array([e for _, _, e in py._BOUNDS] + list(py._FACET_e))
        self.margin = py._MARGIN
        assert [t["name"] for t in manifest["theta"]] == list(py.THETA_NAMES)
        assert self.E.shape == (len(self.e), self.n_theta) and len(self.e) > 0

    def check(self, thetas, u, status, real="double"):
        """The invariants of ``evaluate`` on rows of thetas (n x n_theta), u (n x nu), status (n,)."""
        thetas, u, status = np.atleast_2d(thetas), np.atleast_2d(u), np.asarray(status).reshape(-1)
        finite = np.isfinite(thetas).all(axis=1)
        bad = ~np.isin(status, (0, 1, 2))
        assert not bad.any(), _rows(bad, "status not in {0, 1, 2}", theta=thetas, status=status)
        bad = (status == 2) != ~finite
        assert not bad.any(), _rows(bad, "status 2 iff theta non-finite violated", theta=thetas, status=status)
        bad = ~np.isfinite(u).all(axis=1) | (u < self.u_min).any(axis=1) | (u > self.u_max).any(axis=1)
        assert not bad.any(), _rows(bad, "u not finite within [U_MIN, U_MAX]", theta=thetas, u=u, status=status)
        slack = self.margin + FEASIBILITY_SLACK[real]
        with np.errstate(all="ignore"):
            violation = (thetas @ self.E.T - self.e).max(axis=1)
            in_box = ((thetas >= self.lb - slack) & (thetas <= self.ub + slack)).all(axis=1)
        bad = (status == 0) & ~((violation <= slack) & in_box)
        assert not bad.any(), _rows(bad, "status 0 outside Theta_f or the box", theta=thetas)
        bad = finite & (status == 1) & (violation <= self.margin - FEASIBILITY_SLACK[real])
        assert not bad.any(), _rows(bad, "status 1 inside Theta_f", theta=thetas)
        return Counter(int(s) for s in status)


def _rows(bad, what, **columns):
    """An assertion message: how many rows break an invariant and the first few of them."""
    first = np.flatnonzero(bad)[:5]
    shown = "\n".join(f"  row {i}: " + ", ".join(f"{k} = {np.asarray(v)[i].tolist()!r}" for k, v in columns.items())
                      for i in first)
    return f"{what}: {int(np.sum(bad))} of {len(bad)} rows, first:\n{shown}"


# --------------------------------------------------------------------------------------------------
# Python: evaluate

MODERATE = st.floats(-5.0, 5.0)
HUGE = st.floats(1e250, MAX) | st.floats(-MAX, -1e250)
TINY = st.floats(-1e-290, 1e-290)                       # includes subnormals and signed zeros
SUBNORMAL = st.floats(5e-324, 2.225073858507201e-308) | st.floats(-2.225073858507201e-308, -5e-324)
SPECIAL = st.sampled_from(SPECIALS)
NON_FINITE = st.sampled_from((math.nan, -math.nan, math.inf, -math.inf))
ANY_FLOAT = st.floats()                                 # NaN and infinities allowed
ELEMENT = st.one_of(MODERATE, HUGE, TINY, SUBNORMAL, SPECIAL, ANY_FLOAT)

BOX = json.loads((FOLDER / "manifest.json").read_text())["theta"]
#: Near the box's facets and a bit beyond: exercises status 0 against 1 at the margin.
NEAR_BOX = st.tuples(*[st.one_of(st.floats(1.3 * t["min"], 1.3 * t["max"]),
                                 st.sampled_from([t["min"], t["max"]]).flatmap(
                                     lambda b: st.sampled_from([b - 2e-8, b - 5e-9, b, b + 5e-9, b + 2e-8])))
                       for t in BOX]).map(list)
INSIDE = st.tuples(*[st.floats(t["min"], t["max"]) for t in BOX]).map(list)
THETA = st.one_of(st.lists(ELEMENT, min_size=len(BOX), max_size=len(BOX)), INSIDE,
                  st.lists(st.one_of(HUGE, SPECIAL), min_size=len(BOX), max_size=len(BOX)),
                  st.lists(st.one_of(TINY, SUBNORMAL), min_size=len(BOX), max_size=len(BOX)),
                  NEAR_BOX)


def test_python_evaluate_fuzz(py, law):
    seen = Counter()

    @settings(max_examples=1000, **FUZZ)
    @given(theta=THETA, kind=st.sampled_from(["list", "tuple", "ndarray"]))
    def run(theta, kind):
        arg = {"list": list, "tuple": tuple, "ndarray": np.array}[kind](theta)
        u, status = py.evaluate(arg)
        assert isinstance(status, int) and isinstance(u, list) and len(u) == py.N_U
        assert all(type(v) is float for v in u)
        seen.update(f"status {k}" for k in law.check(theta, u, status).elements())
        seen["cases"] += 1

    run()
    print(f"python evaluate: {dict(seen)}")
    assert seen["cases"] >= 1000
    assert min(seen["status 0"], seen["status 1"], seen["status 2"]) >= 50, seen


def test_python_evaluate_extreme_regression(py, law):
    """Fixed extreme vectors, one class at a time (found nothing; kept as a cheap regression)."""
    rows = [[v] * py.N_THETA for v in SPECIALS]
    rows += [[MAX, -MAX] * 3 + [MAX], [-MAX, MAX] * 3 + [-MAX], [1e307, -1e307] * 3 + [1e307]]
    for theta in rows:
        u, status = py.evaluate(theta)
        law.check(theta, u, status)


@settings(max_examples=400, **FUZZ)
@given(n=st.integers(0, 40).filter(lambda n: n != len(BOX)), values=st.data())
def test_python_evaluate_wrong_length_is_a_value_error(py, n, values):
    theta = values.draw(st.lists(ELEMENT, min_size=n, max_size=n))
    with pytest.raises(ValueError, match=rf"theta must have {len(BOX)} entries, got {n}"):
        py.evaluate(theta)


NOT_A_NUMBER = st.one_of(st.none(), st.text(alphabet="abcxyz ,[]", min_size=1), st.lists(st.floats(), max_size=3),
                         st.dictionaries(st.text(max_size=3), st.integers(), max_size=2), st.complex_numbers())


@settings(max_examples=400, **FUZZ)
@given(theta=st.one_of(
    st.lists(st.one_of(ELEMENT, NOT_A_NUMBER), min_size=len(BOX), max_size=len(BOX)).filter(
        lambda t: any(not isinstance(v, float) for v in t)),
    st.one_of(st.none(), st.floats(), st.integers(), st.complex_numbers())))
def test_python_evaluate_bad_types(py, law, theta):
    """Items float() cannot convert, or a non-iterable theta: a clean TypeError or ValueError; items it can
    convert ('1.5', 'nan', True) are numbers: the invariants hold."""
    try:
        u, status = py.evaluate(theta)
    except (TypeError, ValueError):
        return
    law.check([float(v) for v in theta], u, status)


# --------------------------------------------------------------------------------------------------
# Python: Controller.step

Y_FINITE = st.floats(-1.0, 1.0)
R_GOOD = st.floats(-0.36, 0.36)


def _run_steps(py, law, steps):
    """Steps a fresh controller; checks the invariants of every step; returns the statuses."""
    c = py.Controller()
    statuses = []
    for y, r in steps:
        u = c.step(y, r)
        assert isinstance(u, list) and len(u) == py.N_U
        assert all(math.isfinite(v) and lo <= v <= hi for v, lo, hi in zip(u, law.u_min, law.u_max)), (y, r, u)
        assert c.status in (0, 1, 2)
        assert (c.status == 2) == (not all(math.isfinite(v) for v in r)), (y, r, c.status, c.x)
        assert all(math.isfinite(v) for v in c.x), f"estimate poisoned after y = {y}, r = {r}: {c.x}"
        assert all(math.isfinite(v) for v in c.u_prev)
        statuses.append(c.status)
    return statuses


def test_python_step_nonfinite_measurements_do_not_poison(py, law):
    """NaN/Inf in y skips the correction: the next finite y gives a finite u within bounds and a finite
    estimate; status 2 exactly when r is non-finite (the state never is)."""
    seen = Counter()
    y_item = st.one_of(Y_FINITE, NON_FINITE, Y_FINITE)
    r_item = st.one_of(R_GOOD, R_GOOD, R_GOOD, NON_FINITE)

    @settings(max_examples=600, **FUZZ)
    @given(steps=st.lists(st.tuples(st.lists(y_item, min_size=2, max_size=2), st.lists(r_item, min_size=1,
                                                                                      max_size=1)),
                          min_size=1, max_size=30))
    def run(steps):
        statuses = _run_steps(py, law, steps)
        seen["cases"] += 1
        seen["steps"] += len(steps)
        seen["nonfinite y"] += sum(not all(map(math.isfinite, y)) for y, _ in steps)
        seen.update(f"status {s}" for s in statuses)

    run()
    print(f"python step (NaN/Inf measurements): {dict(seen)}")
    assert seen["cases"] >= 600 and seen["nonfinite y"] >= 1000


def test_python_step_extreme_finite_measurements(py, law):
    """Finite but huge, tiny or subnormal y: still finite inputs, so never status 2 and a finite estimate.

    Fails on the generated cartpole_2n (double): a finite y above about 4e305 (|y| * |L| ~ 174 |y|) overflows the estimate to inf
    and then NaN, and from then on every step returns status 2 with u = U_REST, whatever y and r are
    (reproducer: test_python_step_recovers_after_a_huge_measurement)."""
    seen = Counter()
    y_item = st.one_of(Y_FINITE, HUGE, TINY, SUBNORMAL, st.floats(allow_nan=False, allow_infinity=False))

    @settings(max_examples=300, **FUZZ)
    @given(steps=st.lists(st.tuples(st.lists(y_item, min_size=2, max_size=2), st.lists(R_GOOD, min_size=1,
                                                                                      max_size=1)),
                          min_size=1, max_size=20))
    def run(steps):
        _run_steps(py, law, steps)
        seen["cases"] += 1

    try:
        run()
    finally:
        print(f"python step (extreme finite measurements): {dict(seen)}")


def test_python_step_recovers_after_a_huge_measurement(py):
    c = py.Controller()
    c.step([1e308, -1e308], [0.0])
    u = c.step([0.0, 0.0], [0.0])
    assert all(math.isfinite(v) for v in c.x), f"estimate after y = [1e308, -1e308] then [0, 0]: {c.x}"
    assert c.status != 2, f"finite y and r, yet status 2 (u = {u})"


@pytest.mark.parametrize("y, r", [([0.0], [0.0]), ([0.0, 0.0, 0.0], [0.0]), ([0.0, 0.0], []),
                                  ([0.0, 0.0], [0.0, 0.0]), ([], [])])
def test_python_step_wrong_lengths_raise_and_leave_the_state(py, y, r):
    c = py.Controller()
    c.step([0.01, 0.02], [0.1])
    before = (list(c.x), list(c.u_prev), c.status)
    with pytest.raises(ValueError, match=r"must have \d+ entries, got \d+"):
        c.step(y, r)
    assert (c.x, c.u_prev, c.status) == before


# --------------------------------------------------------------------------------------------------
# C: sanitizer build of tests/fuzz_harness.c around the generated .c, fed by numpy


def test_sanitizer_toolchain_is_available(tmp_path):
    """Not skipped when missing: the C fuzz tests below need it."""
    source = tmp_path / "t.c"
    source.write_text("int main(void) { return 0; }\n")
    result = subprocess.run([find_compiler(), *SANITIZE, "-o", str(tmp_path / "t"), str(source)],
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0, f"no -fsanitize=address,undefined toolchain: {result.stderr.strip()}"


def build_harness(folder, out_dir):
    m = json.loads((Path(folder) / "manifest.json").read_text())
    name = m["name"]
    defines = {"EMPC_SOURCE": f'"{name}.c"', "EMPC_NAME": name, "H_N_THETA": len(m["theta"]),
               "H_N_U": len(m["inputs"]), "H_N_MEASURED": len(m["measured"]),
               "H_N_REFERENCE": len(m["references"]), "H_N_STATE": len(m["estimator_states"])}
    exe = Path(out_dir) / f"fuzz_{name}_{m['real']}"
    command = [find_compiler(), *C_FLAGS, *SANITIZE, *(f"-D{k}={v}" for k, v in defines.items()),
               "-I", str(folder), "-o", str(exe), str(HARNESS), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    assert result.returncode == 0, f"harness build failed: {' '.join(command)}\n{result.stderr}"
    return exe, m["real"]


def run_harness(exe, mode, records, n_out, cwd):
    env = {**os.environ, **SANITIZER_ENV}
    result = subprocess.run([str(exe), mode], input=records.tobytes(), capture_output=True, check=False,
                            cwd=cwd, env=env, timeout=120)
    stderr = result.stderr.decode(errors="replace")
    assert result.returncode == 0, f"{exe.name} {mode}: exit status {result.returncode}\n{stderr[:4000]}"
    assert stderr == "", f"{exe.name} {mode}: sanitizer or other output on stderr:\n{stderr[:4000]}"
    out = np.frombuffer(result.stdout, dtype=np.float64)
    assert out.size == len(records) * n_out, (out.size, len(records), n_out)
    return out.reshape(len(records), n_out)


@pytest.fixture(scope="module")
def harnesses(tmp_path_factory):
    """The committed double controller and a float variant compiled here, each in a sanitizer harness."""
    build = tmp_path_factory.mktemp("fuzz_build")
    spec = load_spec(ROOT / "examples" / "cartpole_2n.toml")
    float_folder = empc.compile(spec, tmp_path_factory.mktemp("fuzz_float"), targets=("c",), real="float")
    assert "typedef float cartpole_2n_real;" in (float_folder / "cartpole_2n.h").read_text()
    out = {}
    for folder in (FOLDER, float_folder):
        exe, real = build_harness(folder, build)
        out[real] = exe
    assert set(out) == {"double", "float"}
    return out, build


def fuzz_values(rng, shape, dtype, classes="all"):
    """Random values of one of the classes per entry: moderate, huge, tiny, subnormal, special, raw bits."""
    info = np.finfo(dtype)
    n = int(np.prod(shape))
    log_max, log_tiny = math.log10(info.max), math.log10(info.tiny)
    sign = rng.choice([-1.0, 1.0], n)
    with np.errstate(over="ignore"):
        pools = {
            "moderate": rng.normal(0.0, 1.0, n) * rng.choice([0.1, 1.0, 3.0], n),
            "huge": sign * np.minimum(10.0 ** rng.uniform(log_max - 30, log_max, n), float(info.max)),
            "tiny": sign * 10.0 ** rng.uniform(log_tiny, log_tiny + 20, n),
            "subnormal": sign * rng.uniform(float(info.smallest_subnormal), float(info.tiny), n),
            "special": rng.choice(np.array([np.nan, -np.nan, np.inf, -np.inf, 0.0, -0.0, info.max, -info.max,
                                            info.smallest_subnormal, -info.smallest_subnormal, info.tiny,
                                            -info.eps], dtype=dtype), n),
            "nonfinite": rng.choice(np.array([np.nan, -np.nan, np.inf, -np.inf]), n),
        }
    unsigned = np.uint64 if np.dtype(dtype).itemsize == 8 else np.uint32
    pools["bits"] = rng.integers(0, np.iinfo(unsigned).max, n, dtype=unsigned, endpoint=True).view(dtype)
    names = list(pools) if classes == "all" else list(classes)
    which = rng.integers(0, len(names), n)
    with np.errstate(over="ignore", invalid="ignore"):      # float: a double pool value may round to inf
        values = np.choose(which, [pools[k].astype(dtype) for k in names])
    return values.reshape(shape)


def fuzz_thetas(law, dtype, n, seed):
    """n theta rows: a third near the box (statuses 0 and 1), a third one class per row, a third mixed."""
    rng = np.random.default_rng(seed)
    k = n // 3
    centre, half = 0.5 * (law.ub + law.lb), 0.5 * (law.ub - law.lb)
    near = rng.uniform(centre - 1.3 * half, centre + 1.3 * half, size=(k, law.n_theta)).astype(dtype)
    single = np.concatenate([fuzz_values(rng, (k // 7 + 1, law.n_theta), dtype, [c]) for c in
                             ("moderate", "huge", "tiny", "subnormal", "special", "nonfinite", "bits")])[:k]
    mixed = fuzz_values(rng, (n - 2 * k, law.n_theta), dtype)
    return np.concatenate([near, single, mixed])


@pytest.mark.slow
@pytest.mark.parametrize("real", ["double", "float"])
def test_c_evaluate_fuzz_under_sanitizers(harnesses, law, py, real):
    exes, build = harnesses
    dtype = np.float64 if real == "double" else np.float32
    big = float(np.finfo(dtype).max)
    fixed = np.array([[v] * law.n_theta for v in SPECIALS] + [     # then one reproducer per bug found
        [1e38, 0, 0, 0, 0, 0, 1e38], [big, 0, 0, 0, 0, 0, big], [-big, 0, 0, 0, 0, 0, -big]])
    with np.errstate(over="ignore"):
        thetas = np.concatenate([fixed.astype(dtype), fuzz_thetas(law, dtype, C_VECTORS, seed=11)])
    out = run_harness(exes[real], "evaluate", thetas, law.nu + 1, build)
    u, status = out[:, :law.nu], out[:, law.nu]
    with np.errstate(invalid="ignore"):     # signalling NaNs among the raw bit patterns
        wide = thetas.astype(float)
    print(f"C {real} evaluate: {len(thetas)} vectors, statuses {dict(Counter(status.tolist()))}")
    counts = law.check(wide, u, status, real)
    assert len(thetas) >= 100_000 and min(counts[0], counts[1], counts[2]) >= 1000, counts
    if real == "double":        # the same IEEE operations in the same order as the Python
        for theta, u_c, s_c in zip(thetas[::20], u[::20], status[::20]):
            u_py, s_py = py.evaluate(theta)
            assert s_py == s_c, (theta, s_py, s_c)
            np.testing.assert_allclose(u_c, u_py, rtol=0, atol=1e-12, err_msg=str(theta))


def fuzz_steps(law, dtype, n, seed, y_classes):
    """n records (reset, y, r): episodes of 1..60 steps; y from y_classes, r mostly in the box."""
    rng = np.random.default_rng(seed)
    reset = np.zeros(n)
    starts = np.cumsum(rng.integers(1, 61, n))
    reset[starts[starts < n]] = 1.0
    reset[0] = 1.0
    y = fuzz_values(rng, (n, law.n_measured), dtype, y_classes)
    y = np.where(rng.random((n, law.n_measured)) < 0.5, rng.normal(0.0, 0.1, (n, law.n_measured)).astype(dtype), y)
    r_lo, r_hi = law.lb[-law.n_reference:], law.ub[-law.n_reference:]
    r = rng.uniform(r_lo, r_hi, (n, law.n_reference)).astype(dtype)
    r = np.where(rng.random((n, law.n_reference)) < 0.05, fuzz_values(rng, (n, law.n_reference), dtype,
                                                                       ["nonfinite"]), r)
    return np.column_stack([reset.astype(dtype), y, r])


def check_steps(law, records, out):
    n_out = law.nu + 1
    u, status, x = out[:, :law.nu], out[:, law.nu], out[:, n_out:]
    r = records[:, 1 + law.n_measured:].astype(float)
    assert np.isin(status, (0, 1, 2)).all()
    y = records[:, 1:1 + law.n_measured]
    bad = ~np.isfinite(u).all(axis=1) | (u < law.u_min).any(axis=1) | (u > law.u_max).any(axis=1)
    assert not bad.any(), _rows(bad, "u not finite within [U_MIN, U_MAX]", record=records, u=u)
    bad = ~np.isfinite(x).all(axis=1)
    assert not bad.any(), _rows(bad, "estimate not finite (first: the step that poisoned it)", record=records,
                                x=x, status=status)
    bad = (status == 2) != ~np.isfinite(r).all(axis=1)
    assert not bad.any(), _rows(bad, "status 2 iff r non-finite violated", y=y, r=r, status=status)
    return Counter(int(s) for s in status)


@pytest.mark.parametrize("real", ["double", "float"])
def test_c_step_nonfinite_measurements_do_not_poison(harnesses, law, real):
    exes, build = harnesses
    records = fuzz_steps(law, np.float64 if real == "double" else np.float32, C_VECTORS, seed=12,
                         y_classes=["moderate", "nonfinite"])
    out = run_harness(exes[real], "step", records, law.nu + 1 + law.n_state, build)
    counts = check_steps(law, records, out)
    print(f"C {real} step (NaN/Inf y): {len(records)} records, {int(records[:, 0].sum())} episodes, "
          f"{int((~np.isfinite(records[:, 1:1 + law.n_measured])).any(axis=1).sum())} non-finite y, "
          f"statuses {dict(counts)}")


@pytest.mark.parametrize("real", ["double", "float"])
def test_c_step_extreme_finite_measurements(harnesses, law, real):
    """As the Python: fails on the committed generator (huge finite y overflows the estimate, status 2 for
    good). The sanitizer part (exit 0, clean stderr) is checked first and passes."""
    exes, build = harnesses
    dtype = np.float64 if real == "double" else np.float32
    records = fuzz_steps(law, dtype, C_VECTORS, seed=13, y_classes=["moderate", "huge", "tiny", "subnormal",
                                                                     "special", "bits"])
    out = run_harness(exes[real], "step", records, law.nu + 1 + law.n_state, build)
    finite_y = np.isfinite(records[:, 1:]).all(axis=1)
    print(f"C {real} step (extreme y): {len(records)} records, {int(finite_y.sum())} with finite y and r")
    check_steps(law, records, out)


# --------------------------------------------------------------------------------------------------
# The spec loader: every input gives a Spec or a SpecError

#: A linear plant, so that mutations reach the matrix, names and output-limit paths too.
LINEAR = {
    "name": "limited", "sample_time": 0.1,
    "plant": {"model": "linear", "time": "discrete", "A": [[0.9, 0.2, 0.0], [0.0, 0.7, 0.1], [0.0, 0.0, 0.5]],
              "B": [[0.0], [0.3], [1.0]], "C": [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], "D": [[0.0], [0.0]],
              "states": ["a", "b", "c"], "inputs": ["u"], "outputs": ["y1", "y2"], "measured": ["y1", "y2"]},
    "mpc": {"prediction_horizon": 5, "control_horizon": 2, "soft_weight": 100.0,
            "weights": {"outputs": {"y1": 1.0}, "input_rate": [0.1], "input": 0.01},
            "references": {"tracked": ["y1"]},
            "limits": {"input": [-1.0, 1.0], "input_rate": [[-0.5], [0.5]],
                       "outputs": {"y1": {"min": -1.5, "max": 1.5, "soft": True}}}},
    "disturbance": {"model": "output"},
    "estimator": {"process_noise": [1e-3, 1e-3, 1e-3], "disturbance_noise": [[0.1, 0.0], [0.0, 0.1]],
                  "measurement_noise": [1e-3, 2e-3]},
    "explicit": {"max_regions": 1000, "box": {"state": {"a": 2.0, "b": [-2.0, 2.0], "c": 2.0},
                                              "disturbance": {"y1": 0.5, "y2": 0.5},
                                              "previous_input": {"u": 1.0}, "reference": {"y1": 1.0}}},
    "codegen": {"real": "float", "max_table_bytes": 100000},
}
BASES = [tomllib.loads((ROOT / "examples" / f"{name}.toml").read_text()) for name in EXAMPLES] + [LINEAR]


def _known_keys(node, keys):
    if isinstance(node, dict):
        for k, v in node.items():
            keys.add(k)
            _known_keys(v, keys)
    elif isinstance(node, list):
        for v in node:
            _known_keys(v, keys)
    return keys


KNOWN_KEYS = sorted(_known_keys(BASES, set()) | {"kind", "min", "max", "soft", "A", "B", "C", "D", "time",
                                                 "terminal_cost", "prestabilise", "real", "position"})
KNOWN_STRINGS = ("cartpole", "linear", "input", "output", "none", "kalman", "dare", "double", "float",
                 "continuous", "discrete", "position", "angle", "velocity", "angle_rate", "force", "y1", "u",
                 "x1", "int", "", "1x", "a b")
NEAR_VALID = st.sampled_from([0, 1, -1, 2, 0.0, -0.0, 1.0, -1.0, 0.5, 1e-300, 5e-324, 1e300, MAX, -MAX,
                              math.inf, -math.inf, math.nan, 10 ** 400, -10 ** 400, 2 ** 63, 2 ** 64, -2 ** 63,
                              True, False])
SCALAR = st.one_of(NEAR_VALID, st.booleans(), st.integers(), st.floats(), st.text(max_size=12),
                   st.sampled_from(KNOWN_STRINGS), st.datetimes(), st.dates())
VALUE = st.recursive(SCALAR, lambda inner: st.one_of(
    st.lists(inner, max_size=5),
    st.dictionaries(st.one_of(st.sampled_from(KNOWN_KEYS), st.text(max_size=8)), inner, max_size=5)),
    max_leaves=8)


def _paths(node, prefix=()):
    """Every key path (dict keys and list indices) below node."""
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return
    for k, v in items:
        yield prefix + (k,)
        yield from _paths(v, prefix + (k,))


def _tables(node, prefix=()):
    if isinstance(node, dict):
        yield prefix
        for k, v in node.items():
            yield from _tables(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _tables(v, prefix + (i,))


def _at(node, path):
    for k in path:
        node = node[k]
    return node


@st.composite
def mutated_specs(draw):
    """A valid spec with one to three mutations: delete a key, replace a value, add an unknown key."""
    data = copy.deepcopy(draw(st.sampled_from(BASES)))
    kinds = []
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 3]))):
        kind = draw(st.sampled_from(["delete", "replace", "add", "number"]))
        if kind == "number":        # a number where one is expected, but a bad or extreme one
            paths = [p for p in _paths(data) if isinstance(_at(data, p), (int, float))]
            if not paths:
                continue
            path = draw(st.sampled_from(paths))
            _at(data, path[:-1])[path[-1]] = draw(NEAR_VALID)
        elif kind == "add":
            path = draw(st.sampled_from(list(_tables(data))))
            table = _at(data, path)
            key = draw(st.one_of(st.text(min_size=1, max_size=10), st.sampled_from(KNOWN_KEYS)))
            table[key] = draw(VALUE)
        else:
            paths = list(_paths(data))
            if not paths:
                continue
            path = draw(st.sampled_from(paths))
            parent = _at(data, path[:-1])
            if kind == "delete":
                del parent[path[-1]]
            else:
                parent[path[-1]] = draw(VALUE)
        kinds.append(kind)
    return data, tuple(kinds)


def _loads(data):
    try:
        spec = spec_from_dict(data, source="fuzz.toml")
    except SpecError as exc:
        assert str(exc), "SpecError without a message"
        return "SpecError"
    assert isinstance(spec, Spec)
    return "Spec"


class Failures:
    """Exceptions other than SpecError, collected over a whole run (one shortest reproducer per kind), so
    that one bug does not hide the others and the case count is the full run's."""

    def __init__(self):
        self.kinds = {}

    def add(self, exc, case):
        kind = f"{type(exc).__name__}: {str(exc)[:80]}"
        text = repr(case)
        n, shortest = self.kinds.get(kind, (0, text))
        self.kinds[kind] = (n + 1, min(text, shortest, key=len))

    def check(self, what):
        if self.kinds:
            pytest.fail(f"{what} raised other than SpecError:\n{self.report()}", pytrace=False)

    def report(self):
        return "\n".join(f"{n} x {kind}\n    shortest case: {text[:600]}"
                         for kind, (n, text) in sorted(self.kinds.items()))


@pytest.mark.slow
def test_spec_loader_mutated_dicts():
    seen, failures = Counter(), Failures()

    @settings(max_examples=2000, **FUZZ)
    @given(case=mutated_specs())
    def run(case):
        data, kinds = case
        seen["cases"] += 1
        seen.update(kinds)
        try:
            seen[_loads(data)] += 1
        except Exception as exc:        # noqa: BLE001 (collected, asserted below)
            seen["other exception"] += 1
            failures.add(exc, data)

    run()
    print(f"spec loader, mutated dicts: {dict(seen)}")
    failures.check("spec_from_dict")
    assert seen["cases"] >= 2000 and seen["Spec"] >= 50 and seen["SpecError"] >= 1000, seen


@pytest.mark.slow
def test_spec_loader_arbitrary_values():
    seen, failures = Counter(), Failures()

    @settings(max_examples=300, **FUZZ)
    @given(data=st.one_of(VALUE, st.dictionaries(st.sampled_from(KNOWN_KEYS), VALUE, max_size=8)))
    def run(data):
        seen["cases"] += 1
        try:
            seen[_loads(data)] += 1
        except Exception as exc:        # noqa: BLE001 (collected, asserted below)
            failures.add(exc, data)

    run()
    print(f"spec loader, arbitrary values: {dict(seen)}")
    failures.check("spec_from_dict")
    assert seen["cases"] >= 300


def _toml_value(v):
    """A TOML literal for v (a mini serializer: inline tables and arrays)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return v.isoformat()


def _toml_document(data):
    return "".join(f"{json.dumps(str(k))} = {_toml_value(v)}\n" for k, v in data.items())


EXAMPLE_TEXT = (ROOT / "examples" / "cartpole_2n.toml").read_text()


@st.composite
def toml_texts(draw):
    kind = draw(st.sampled_from(["text", "edited", "serialized", "nested", "bytes"]))
    if kind == "text":
        return kind, draw(st.text(max_size=300)).encode("utf-8", "surrogatepass")
    if kind == "bytes":
        return kind, draw(st.binary(max_size=200))
    if kind == "serialized":
        data, _ = draw(mutated_specs())
        return kind, _toml_document(data).encode("utf-8", "surrogatepass")
    if kind == "nested":
        depth = draw(st.sampled_from([1, 2, 10, 50, 100, 2000, 10000]))     # >= ~400: beyond the stack
        opening, closing = draw(st.sampled_from([("[", "]"), ("{a = ", "}"), ("[{b = ", "}]")]))
        return kind, f'name = "x"\nsample_time = {opening * depth}1{closing * depth}\n'.encode()
    text = EXAMPLE_TEXT
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(text)))
        j = draw(st.integers(i, min(len(text), i + 40)))
        insert = draw(st.one_of(st.just(""), st.text(max_size=20), st.sampled_from(
            ["[", "]", "=", '"', "\n", "inf", "nan", "1e999", "-", "[mpc]\n", "[[x]]\n", "0x", "#"])))
        text = text[:i] + insert + text[j:]
    return kind, text.encode("utf-8", "surrogatepass")


@pytest.mark.slow
def test_spec_loader_toml_text():
    seen, failures = Counter(), Failures()
    with tempfile.TemporaryDirectory(prefix="empc-fuzz-") as folder:
        path = Path(folder) / "fuzz.toml"

        @settings(max_examples=1500, **FUZZ)
        @given(case=toml_texts())
        def run(case):
            kind, payload = case
            path.write_bytes(payload)
            seen[kind] += 1
            seen["cases"] += 1
            try:
                spec = load_spec(path)
            except SpecError as exc:
                assert str(path) in str(exc)
                seen["SpecError"] += 1
            except Exception as exc:    # noqa: BLE001 (collected, asserted below)
                seen["other exception"] += 1
                failures.add(exc, payload if len(payload) < 200 else f"{payload[:100]!r}... ({len(payload)} bytes)")
            else:
                assert isinstance(spec, Spec)
                seen["Spec"] += 1

        run()
    print(f"spec loader, TOML text: {dict(seen)}")
    failures.check("load_spec")
    assert seen["cases"] >= 1500, seen


def test_spec_loader_huge_integer():
    """Reproducer: an integer beyond the double range where a number is expected (TOML allows it in
    Python's tomllib) escapes as OverflowError from float()."""
    data = copy.deepcopy(BASES[0])
    data["sample_time"] = 10 ** 400
    with pytest.raises(SpecError, match="sample_time"):
        spec_from_dict(data)


def test_spec_loader_deeply_nested_toml(tmp_path):
    """Reproducer: tomllib recurses per nesting level; load_spec lets the RecursionError out."""
    path = tmp_path / "deep.toml"
    path.write_text('name = "x"\nsample_time = ' + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(SpecError):
        load_spec(path)
