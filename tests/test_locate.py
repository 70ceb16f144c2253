"""empc.locate: the walk locator of large partitions against the partition's own laws and the online QP,
at random points, on and near facets, at vertices, outside Theta_f and at NaN; the compiled walk against
the Python one; the same locator on every run and for any number of jobs; the compile path that uses it,
with wide C index types."""

import copy
import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import linprog

import empc
import empc.codegen.render
from empc.codegen.render import kd_entries
import empc.compiler
import empc.locate.build as locate_build
from empc import tolerances as tol
from empc.errors import BudgetError
from empc.locate import build_locator, kernel, parallel
from empc.locate.hyperplanes import distinct_hyperplanes
from empc.mpqp.polytope import LPCounter, to_scaled, vertices
from empc.mpqp.qp import solve_qp
from empc.spec import spec_from_dict
from empc.verify.check import verify_controller
from empc.verify.generated import C_FLAGS, find_compiler, import_generated, load_c

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_tree import random_mpqp

ROOT = Path(__file__).resolve().parent.parent
POP_FILE = ROOT / "benchmarks" / "data" / "pop_mpqp1.json"
LAW = 1e-9                  # agreement of two evaluations of one law, relative to max(1, |u|)
ONLINE = 1e-6               # the online QP's u0 against the tree's (clarabel, polished)
LOCATOR_ARRAYS = ("node_dim", "node_left", "node_right", "leaf_region", "leaf_start", "start_point", "plane_a",
                  "plane_b", "row_code", "region_first", "nbr_first", "nbr", "region_law", "law_F", "law_g")


def make_case(problem, Uz, Ut, u_min, u_max, **options):
    partition = empc.solve_mpqp(problem)
    tree = build_locator(partition, Uz, Ut, u_min, u_max, **options)
    return SimpleNamespace(problem=problem, partition=partition, tree=tree, Uz=np.atleast_2d(Uz),
                           Ut=np.atleast_2d(Ut), u_min=np.asarray(u_min, float), u_max=np.asarray(u_max, float))


def cartpole_problem(control_horizon):
    spec = empc.load_spec(ROOT / "examples" / "cartpole_2n.toml")
    raw = copy.deepcopy(spec.raw)
    raw["mpc"]["control_horizon"] = control_horizon
    spec = spec_from_dict(raw, "cartpole_2n.toml")
    return spec, empc.build_mpqp(spec)


def pop_problem(index):
    p = json.loads(POP_FILE.read_text())["problems"][index - 1]
    return empc.MPQP(H=p["H"], f=p["f"], F=p["F"], A=p["A"], b=p["b"], B=p["B"], lb=p["lb"], ub=p["ub"])


def degenerate_mpqp():
    """A random mpQP with every constraint row written twice and one redundant copy scaled (LICQ fails
    at every vertex of the active sets)."""
    p = random_mpqp(4, 5, 3, 14)
    A, b, B = np.vstack([p.A, p.A, 2 * p.A[:3]]), np.concatenate([p.b, p.b, 2 * p.b[:3]]), \
        np.vstack([p.B, p.B, 2 * p.B[:3]])
    return empc.MPQP(p.H, p.f, p.F, A, b, B, p.lb, p.ub)


def build(name):
    if name == "random-3d":
        return make_case(random_mpqp(0, 5, 3, 16), np.eye(1, 5), np.zeros((1, 3)), [-0.5], [0.5])
    if name == "random-2u":
        return make_case(random_mpqp(3, 5, 3, 16), np.eye(2, 5), np.zeros((2, 3)), [-0.5] * 2, [0.5] * 2)
    if name == "degenerate":
        return make_case(degenerate_mpqp(), np.eye(1, 5), np.zeros((1, 3)), [-0.5], [0.5])
    if name == "pop_041":           # 523 regions, 513 laws, unbounded inputs
        p = pop_problem(41)
        return make_case(p, np.eye(1, p.n_z), np.zeros((1, p.n_theta)), [-np.inf], [np.inf])
    if name.startswith("cartpole"):  # degenerate: saturated laws shared by many regions
        spec, p = cartpole_problem(int(name.split("-")[1]))
        return make_case(p, p.u0_from_z, p.u0_from_theta, spec.mpc.input_min, spec.mpc.input_max)
    if name == "quadtank-3":         # 3,163 regions in 9 parameters, 2 inputs (examples/quadtank.toml)
        spec = empc.load_spec(ROOT / "examples" / "quadtank.toml")
        p = empc.build_mpqp(spec)
        return make_case(p, p.u0_from_z, p.u0_from_theta, spec.mpc.input_min, spec.mpc.input_max)
    if name == "random-2425":        # 2,425 regions in 3 parameters
        return make_case(random_mpqp(0, 8, 3, 40), np.eye(1, 8), np.zeros((1, 3)), [-0.5], [0.5])
    raise KeyError(name)


@pytest.fixture(scope="module")
def built():
    cases = {}

    def get(name):
        if name not in cases:
            cases[name] = build(name)
        return cases[name]
    return get


CASES = ["random-3d", "random-2u", "degenerate", "pop_041", "cartpole-6", "cartpole-10",
         pytest.param("random-2425", marks=pytest.mark.slow), pytest.param("quadtank-3", marks=pytest.mark.slow)]


@pytest.fixture(params=CASES)
def case(request, built):
    return built(request.param)


def region_u0(case, i, theta):
    region = case.partition[i]
    return case.Uz @ (region.K @ theta + region.k) + case.Ut @ theta


def close(u, v, rel=LAW):
    return np.all(np.abs(u - v) <= rel * np.maximum(1.0, np.abs(v)))


def box_samples(problem, count, seed=1):
    rng = np.random.default_rng(seed)
    return problem.lb + (problem.ub - problem.lb) * rng.random((count, problem.n_theta))


def containing(case, theta, margin=empc.tolerances.LOCATE):
    """The regions that hold theta to ``margin``."""
    return np.flatnonzero(case.partition.violations(theta) <= margin)


def is_some_regions_law(case, theta):
    """The tree's u0 at theta is the law of a region that holds theta (to tol.LOCATE)."""
    u = case.tree.u0(theta)
    return any(close(u, region_u0(case, i, theta), 1e-8) for i in containing(case, theta))


def facet_points(case, count, offset, seed=3):
    """Points on region facets: Chebyshev centres projected onto a random facet each, moved ``offset``
    (scaled units) along its outward normal."""
    problem = case.problem
    c, s = (problem.ub + problem.lb) / 2, (problem.ub - problem.lb) / 2
    rng = np.random.default_rng(seed)
    points = []
    for r in rng.choice(len(case.partition), min(count, len(case.partition)), replace=False):
        region = case.partition[r]
        G, h = to_scaled(region.E, region.e, c, s)
        t = (region.center - c) / s
        f = rng.integers(len(h))
        t = t + (h[f] - G[f] @ t + offset) * G[f]
        points.append(c + s * t)
    return np.array(points)


# -- point location -------------------------------------------------------------------------------------

def test_random_points_get_the_located_regions_law(case):
    inside = 0
    for theta in box_samples(case.problem, 2000):
        i = case.partition.locate(theta)
        if i is None:
            continue
        inside += 1
        assert is_some_regions_law(case, theta), theta
    assert inside > 200


@pytest.mark.parametrize("offset", [0.0, 1e-7, -1e-7, 1e-10])
def test_points_on_and_near_facets_get_a_containing_regions_law(case, offset):
    for theta in facet_points(case, 300, offset):
        if len(containing(case, theta)):
            assert is_some_regions_law(case, theta), (theta, offset)


def test_vertices_get_a_containing_regions_law(case):
    problem = case.problem
    c, s = (problem.ub + problem.lb) / 2, (problem.ub - problem.lb) / 2
    rng = np.random.default_rng(5)
    lp = LPCounter(warm=False)
    checked = 0
    for r in rng.choice(len(case.partition), min(20, len(case.partition)), replace=False):
        region = case.partition[r]
        G, h = to_scaled(region.E, region.e, c, s)
        for t in vertices(lp, G, h, (region.center - c) / s)[:10]:
            theta = c + s * t
            if len(containing(case, theta)):
                checked += 1
                assert is_some_regions_law(case, theta), theta
    assert checked > 0


def test_online_qp_agrees(case):
    problem = case.problem
    Uz, Ut = case.Uz, case.Ut
    checked = 0
    for theta in box_samples(problem, 200, seed=7):
        if case.partition.locate(theta) is None:
            continue
        z, status = solve_qp(problem, theta)
        assert status == "optimal"
        u_qp = np.clip(Uz @ z + Ut @ theta, case.u_min, case.u_max)
        u, st = case.tree.evaluate(theta)
        assert st == 0
        assert np.all(np.abs(u - u_qp) <= ONLINE * np.maximum(1.0, np.abs(u_qp))), theta
        checked += 1
    assert checked > 20


def test_outside_theta_f_is_status_1_within_bounds(case):
    problem = case.problem
    found = 0
    for theta in box_samples(problem, 3000, seed=11):
        if case.partition.in_feasible_set(theta):
            continue
        u, status = case.tree.evaluate(theta)
        assert status == 1 and np.all(u >= case.u_min) and np.all(u <= case.u_max)
        found += 1
    beyond = problem.ub + 1.0              # outside the box too
    u, status = case.tree.evaluate(beyond)
    assert status == 1 and np.all(u >= case.u_min) and np.all(u <= case.u_max)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_theta_is_status_2(case, bad):
    theta = (case.problem.lb + case.problem.ub) / 2
    theta[0] = bad
    u, status = case.tree.evaluate(theta)
    assert status == 2 and np.array_equal(u, np.clip(np.zeros(case.tree.nu), case.u_min, case.u_max))


def test_compiled_walk_is_the_python_walk(case):
    thetas = np.vstack([box_samples(case.problem, 300, seed=13), facet_points(case, 100, 0.0)])
    region, status, steps = case.tree.locate_many(thetas)
    for theta, r, st in zip(thetas, region, status):
        assert case.tree.locate(theta) == (r, st)
    assert np.any(steps > 0) and np.all(steps >= -1)


def test_the_c_tables_kd_entries_descend_to_the_locators_leaf(case):
    # the generated C's one pre-order table of nodes and leaves, read as the C reads it, reaches the leaf
    # that Locator.start reaches: the same start region, start kind and walk start point
    w = case.tree
    kd = kd_entries(w)
    assert len(kd) == w.n_nodes + w.n_leaves and sorted(-kd[kd[:, 0] < 0, 0] - 1) == sorted(w.leaf_region)
    for theta in np.vstack([box_samples(case.problem, 200, seed=17), facet_points(case, 50, 0.0)]):
        lo, hi, entry = w.box_lo.copy(), w.box_hi.copy(), 0
        while kd[entry, 0] >= 0:
            d = kd[entry, 0]
            mid = (lo[d] + hi[d]) / 2
            if theta[d] <= mid:
                hi[d], entry = mid, entry + 1
            else:
                lo[d], entry = mid, kd[entry, 1]
        p0, region, _ = w.start(theta)
        start = kd[entry, 1]
        assert region == -(kd[entry, 0] + 1)
        assert np.array_equal(p0, (lo + hi) / 2 if start < 0 else w.start_point[start])


def test_each_leaf_starts_in_a_region_that_holds_its_start(case):
    tree = case.tree
    # the start of each leaf, from a point of its cell: the walk needs it only to lie in its region
    lo, hi = [tree.box_lo.copy()], [tree.box_hi.copy()]
    cells = {}

    def visit(c, lo, hi):
        if c < 0:
            cells[-(c + 1)] = (lo, hi)
            return
        d = tree.node_dim[c]
        mid = 0.5 * (lo[d] + hi[d])
        h, l2 = hi.copy(), lo.copy()
        h[d], l2[d] = mid, mid
        visit(tree.node_left[c], lo, h)
        visit(tree.node_right[c], l2, hi)
    visit(tree.root, lo[0], hi[0])
    assert sorted(cells) == list(range(tree.n_leaves))
    rng = np.random.default_rng(19)
    inside = 0
    for leaf, (lo, hi) in cells.items():
        k = tree.leaf_start[leaf]
        p0 = 0.5 * (lo + hi) if k < 0 else tree.start_point[k]
        assert case.partition.violations(p0)[tree.leaf_region[leaf]] <= empc.tolerances.LOCATE
        if k == -2 and inside < 200:          # a cell that lies in its region: its corners do too
            inside += 1
            corner = np.where(rng.random(len(lo)) < 0.5, lo, hi)
            assert case.partition.violations(corner)[tree.leaf_region[leaf]] <= empc.tolerances.LOCATE


def test_a_capped_walk_searches_every_region(case):
    tree = dataclasses.replace(case.tree, max_steps=1)
    thetas = box_samples(case.problem, 300, seed=17)
    region, status, steps = tree.locate_many(thetas)
    _, full_status, _ = case.tree.locate_many(thetas)
    assert np.array_equal(status, full_status)
    for theta, r, st in zip(thetas, region, status):
        if st == 0:
            assert case.partition.violations(theta)[r] <= empc.tolerances.LOCATE
    assert np.any(steps == -1) or np.all(steps <= 1)


# -- structure and options ---------------------------------------------------------------------------

def test_tables_are_within_twice_the_information(case):
    # the bound: the laws' and hyperplanes' reals plus each region's rows and law index
    tree = case.tree
    assert tree.table_bytes() <= 2 * tree.info_bytes()
    assert tree.info_bytes() > tree.info_bytes(indices=False) > 0


def test_shared_facets_are_one_hyperplane(built):
    case = built("pop_041")
    problem = case.problem
    regions = case.partition.regions
    planes = distinct_hyperplanes(regions.E, regions.e, problem.lb, problem.ub)
    # every row is its hyperplane exactly, and a facet with a neighbour across is the neighbour's too,
    # seen from the other side
    sign = np.where(planes.code & 1, -1.0, 1.0)
    assert np.allclose(sign[:, None] * planes.A[planes.code >> 1], regions.E, atol=1e-9)
    assert np.allclose(sign * planes.b[planes.code >> 1], regions.e, atol=1e-9)
    shared = 0
    for r in range(0, len(regions), 7):
        for row in range(regions.offsets[r], regions.offsets[r + 1]):
            for q in regions.neighbours[row]:
                theirs = planes.code[regions.offsets[q]:regions.offsets[q + 1]]
                shared += int((planes.code[row] ^ 1) in theirs)
    assert shared > 0


@pytest.mark.parametrize("name", ["pop_041", "cartpole-10"])
def test_every_run_and_any_jobs_give_the_same_locator(built, name, monkeypatch):
    case = built(name)
    monkeypatch.setattr(parallel, "_MIN_PARALLEL", 1)     # every batch cut into chunks on the threads
    for jobs in (1, 2, 3):
        tree = build_locator(case.partition, case.Uz, case.Ut, case.u_min, case.u_max, jobs=jobs)
        for name in LOCATOR_ARRAYS:
            assert getattr(tree, name).tobytes() == getattr(case.tree, name).tobytes(), name
        assert (tree.root, tree.max_steps) == (case.tree.root, case.tree.max_steps)


@pytest.mark.skipif(not kernel.AVAILABLE, reason="empc was built without its C kernel")
def test_compiled_cell_test_is_the_python_one(built, monkeypatch):
    case = built("cartpole-10")
    w = locate_build.walk_tables(case.partition)
    lb, ub = np.asarray(case.partition.problem.lb), np.asarray(case.partition.problem.ub)
    rng = np.random.default_rng(3)
    centre = lb + (ub - lb) * rng.random((4000, len(lb)))
    half = (ub - lb) * 0.5 ** rng.integers(2, 14, centre.shape)
    start = case.tree.locate_many(centre)[0]
    with parallel.Chunks(2) as chunks:
        inside, share = kernel.inside(w, start, centre - half, centre + half, tol.LOCATE, chunks)
    monkeypatch.setattr(kernel, "AVAILABLE", False)
    inside_py, share_py = locate_build._inside_start(w, start, centre - half, centre + half)
    assert 0 < inside.sum() < len(inside)                 # both verdicts occur
    assert np.array_equal(inside, inside_py)
    assert np.allclose(share, share_py, atol=1e-12)


def test_budget_and_time_limit_stop_the_build(built):
    case = built("pop_041")
    size = case.tree.table_bytes()
    with pytest.raises(BudgetError, match=rf"point location would need \d+ bytes > max_table_bytes = {size // 2}"):
        build_locator(case.partition, case.Uz, case.Ut, case.u_min, case.u_max, max_table_bytes=size // 2)
    with pytest.raises(BudgetError, match="point location not finished within max_seconds = 0"):
        build_locator(case.partition, case.Uz, case.Ut, case.u_min, case.u_max, max_seconds=0)


def test_one_law_is_a_leaf_without_nodes():
    # an unconstrained QP: one region, one law
    p = random_mpqp(1, 3, 2, 4)
    problem = empc.MPQP(p.H, p.f, p.F, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2)), p.lb, p.ub)
    case = make_case(problem, np.eye(1, 3), np.zeros((1, 2)), [-np.inf], [np.inf])
    assert case.tree.n_regions == 1 and case.tree.n_laws == 1
    u, status = case.tree.evaluate(np.zeros(2))
    assert status == 0 and close(u, region_u0(case, 0, np.zeros(2)))


def test_progress_is_reported(built, monkeypatch):
    case = built("pop_041")
    calls = []
    ticks = iter(np.arange(0.0, 1e6, 0.6))
    monkeypatch.setattr(empc.locate.time, "perf_counter", lambda: next(ticks))
    build_locator(case.partition, case.Uz, case.Ut, case.u_min, case.u_max, progress=calls.append)
    assert calls and {"nodes", "leaves", "elapsed"} <= set(calls[-1])


# -- compile ----------------------------------------------------------------------------------------

def test_compile_with_the_walk_and_wide_indices_verifies(tmp_path, monkeypatch):
    # cartpole_2n through build_locator, its C with the wide index types: builds warning-free with
    # -Wall -Wextra -Werror -pedantic, agrees with the online QP in Python and C (double and float), and
    # is the same bytes for 1 and 2 jobs
    monkeypatch.setattr(empc.compiler, "LOCATOR_REGIONS", 0)
    monkeypatch.setattr(empc.codegen.render, "_INT_GUARANTEED", 0)
    spec = empc.load_spec(ROOT / "examples" / "cartpole_2n.toml")
    folder = empc.compile(spec, tmp_path / "out", jobs=1)
    text = (folder / "cartpole_2n.c").read_text()
    assert "static const int_least32_t kd[]" in text and "long cartpole_2n_locate" in text
    assert json.loads((folder / "manifest.json").read_text())["point_location"]["kind"] == "walk"
    report = verify_controller(folder, samples=300, steps=50)
    assert report["passed"], report
    again = empc.compile(spec, tmp_path / "again", jobs=2)
    for path in folder.iterdir():
        assert (again / path.name).read_bytes() == path.read_bytes(), path.name
    single = empc.compile(spec, tmp_path / "float", real="float")
    assert verify_controller(single, samples=300, steps=50)["passed"]
    for built in (folder, single):              # the hyperplanes start on a cache line (LINE_ALIGNED)
        probe = built / "probe.c"
        probe.write_text('#include <stdint.h>\n#include <stdio.h>\n#include "cartpole_2n.c"\n'
                         'int main(void) { printf("%d", (int)((uintptr_t)plane % 64)); return 0; }\n')
        subprocess.run([find_compiler(), *C_FLAGS, "-I", str(built), "-o", str(built / "probe"), str(probe)],
                       check=True)
        assert subprocess.run([str(built / "probe")], capture_output=True, text=True, check=True).stdout == "0"


def test_rows_with_several_neighbours_walk_in_the_generated_code(tmp_path, monkeypatch):
    # the quadruple tank at Nu = 2 (351 regions, 9 parameters) has rows with several regions across them,
    # which the C lists apart (row_nbr -(k + 2)). Random walks seldom cross one, so the locator is given
    # one k-d leaf that starts in such a row's region, and theta is put just beyond the row's facet: the
    # C's walk crosses it and agrees with the Python walk
    raw = copy.deepcopy(empc.load_spec(ROOT / "examples" / "quadtank.toml").raw)
    raw["mpc"]["control_horizon"] = 2
    spec = spec_from_dict(raw, "quadtank.toml")
    problem = empc.build_mpqp(spec)
    partition = empc.solve_mpqp(problem)
    real = build_locator(partition, problem.u0_from_z, problem.u0_from_theta, spec.mpc.input_min, spec.mpc.input_max)
    several = np.flatnonzero(np.diff(real.nbr_first) > 1)
    owner = np.searchsorted(real.region_first, several, side="right") - 1
    checked = 0
    for row, r in zip(several[:6], owner[:6]):
        code = real.row_code[real.region_first[r]:real.region_first[r + 1]]
        sign = np.where(code & 1, -1.0, 1.0)
        A, b = real.plane_a[code >> 1] * sign[:, None], real.plane_b[code >> 1] * sign
        k, others = row - real.region_first[r], np.delete(np.arange(len(b)), row - real.region_first[r])
        # the facet's Chebyshev centre: the widest ball in the facet's hyperplane inside the other rows
        lp = linprog(np.r_[np.zeros(A.shape[1]), -1.0], A_ub=np.c_[A[others], np.linalg.norm(A[others], axis=1)],
                     b_ub=b[others], A_eq=np.r_[A[k], 0.0][None], b_eq=[b[k]],
                     bounds=[*zip(problem.lb, problem.ub), (0, None)])
        if lp.status != 0 or lp.x[-1] < 1e-6:
            continue
        one_leaf = dataclasses.replace(
            real, node_dim=np.zeros(0, np.int64), node_left=np.zeros(0, np.int64), node_right=np.zeros(0, np.int64),
            root=-1, leaf_region=np.array([r]), leaf_start=np.array([0]), start_point=partition.regions.centers[r][None])
        theta = lp.x[:-1] + 1e-6 * A[k]
        region, status, steps = one_leaf._located(theta)
        assert status == 0 and steps == 2 and region in real.nbr[real.nbr_first[row]:real.nbr_first[row + 1]]
        monkeypatch.setattr(empc.locate, "build_locator", lambda *args, **kwargs: one_leaf)
        folder = empc.compile(spec, tmp_path / f"out{row}", targets=("c", "python"))
        manifest = json.loads((folder / "manifest.json").read_text())
        (tmp_path / f"build{row}").mkdir()
        c = load_c(folder, tmp_path / f"build{row}", manifest)
        u_c, status_c = c.evaluate(theta)
        u_gen, status_gen = import_generated(folder / "quadtank.py").evaluate(theta)
        u_py, status_py = one_leaf.evaluate(theta)
        assert status_c == status_gen == status_py == 0
        assert np.allclose(u_c, u_py, atol=1e-9) and np.allclose(u_gen, u_py, atol=1e-9)
        checked += 1
        if checked == 2:
            break
    assert checked == 2


def test_point_location_key_chooses(tmp_path):
    raw = copy.deepcopy(empc.load_spec(ROOT / "examples" / "cartpole_2n.toml").raw)
    raw.setdefault("codegen", {})["point_location"] = "walk"
    folder = empc.compile(spec_from_dict(raw, "walk.toml"), tmp_path / "walk", targets=("python",))
    assert json.loads((folder / "manifest.json").read_text())["point_location"]["kind"] == "walk"
    raw["codegen"]["point_location"] = "sideways"
    with pytest.raises(empc.SpecError, match="point_location"):
        spec_from_dict(raw, "walk.toml")
