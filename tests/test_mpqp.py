"""empc.mpqp: the MPQP form, and the enumerator against exhaustive enumeration and the online QP."""

import collections
import itertools
import json
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.optimize import linprog
from threadpoolctl import threadpool_info

from conftest import EXAMPLES, PROBLEMS, assert_matches_online, box_qp_in_2d, overlapping_regions, random_mpqp
from empc import MPQP, MPQPError, build_mpqp, load_spec, solve_mpqp, solve_qp
from empc import tolerances as tol
from empc.blas import one_blas_thread
from empc.errors import BudgetError, InfeasibleError
from empc.mpqp import lexicographic, polytope, solver
from empc.mpqp.kernel import KERNEL, Explorer

POP_FILE = Path(__file__).resolve().parent.parent / "benchmarks" / "data" / "pop_mpqp1.json"


# -- the standard form -------------------------------------------------------------------------------

def test_mpqp_validates_its_data():
    good = dict(H=np.eye(2), f=np.zeros(2), F=np.zeros((2, 1)), A=np.eye(2), b=np.ones(2),
                B=np.zeros((2, 1)), lb=[-1.0], ub=[1.0])
    MPQP(**good)
    bad = [
        (dict(H=np.eye(3)), "f must have shape"),
        (dict(F=np.zeros((2, 2))), "F must have shape"),
        (dict(b=np.ones(3)), "b must have shape"),
        (dict(H=np.array([[1.0, 2.0], [0.0, 1.0]])), "not symmetric"),
        (dict(H=np.diag([1.0, -1.0])), "not positive definite"),
        (dict(H=np.diag([1.0, 0.0])), "not positive definite"),
        (dict(f=[np.nan, 0.0]), "non-finite"),
        (dict(B=np.array([[np.inf], [0.0]])), "non-finite"),
        (dict(lb=[1.0], ub=[1.0]), "parameter box is empty"),
        (dict(lb=[2.0], ub=[1.0]), "parameter box is empty"),
        (dict(lb=[-np.inf], ub=[1.0]), "non-finite"),
    ]
    for change, message in bad:
        with pytest.raises(MPQPError, match=message):
            MPQP(**{**good, **change})


def test_mpqp_saves_and_loads(tmp_path):
    problem = random_mpqp(3, 6, 2, seed=0)
    problem.save(tmp_path / "p.npz")
    again = MPQP.load(tmp_path / "p.npz")
    for name in ("H", "f", "F", "A", "b", "B", "lb", "ub"):
        np.testing.assert_array_equal(getattr(problem, name), getattr(again, name))
    np.savez(tmp_path / "partial.npz", H=np.eye(2))
    with pytest.raises(MPQPError, match="missing arrays"):
        MPQP.load(tmp_path / "partial.npz")


# -- a published example -----------------------------------------------------------------------------

def bemporad_2002(box):
    """Bemporad, Morari, Dua, Pistikopoulos (2002), Automatica 38, sec. 7.1: x+ = A x + B u, |u| <= 2,
    Q = I, R = 0.01, Ny = Nu = 2, terminal weight P from the Riccati equation; z = (u0, u1)."""
    A = np.array([[0.7326, -0.0861], [0.1722, 0.9909]])
    B = np.array([[0.0609], [0.0064]])
    Q, R, N = np.eye(2), 0.01, 2
    P = solve_discrete_are(A, B, Q, np.array([[R]]))
    Sx = [np.linalg.matrix_power(A, k) for k in range(N + 1)]
    Su = [np.hstack([np.linalg.matrix_power(A, k - 1 - j) @ B if j < k else np.zeros((2, 1))
                     for j in range(N)]) for k in range(N + 1)]
    W = [Q] * N + [P]
    H = 2 * sum(Su[k].T @ W[k] @ Su[k] for k in range(1, N + 1)) + 2 * R * np.eye(N)
    F = 2 * sum(Su[k].T @ W[k] @ Sx[k] for k in range(1, N + 1))
    return MPQP(H, np.zeros(N), F, np.vstack([np.eye(N), -np.eye(N)]), 2 * np.ones(2 * N),
                np.zeros((2 * N, 2)), -box * np.ones(2), box * np.ones(2))


def exhaustive_active_sets(problem):
    """Every active set whose critical region is full-dimensional (MPT's enumeration, Gupta et al.)."""
    e = solver._Enumerator(problem, 10 ** 6, None)
    m, n_z = problem.n_constraints, problem.n_z
    return {s for r in range(n_z + 1) for s in itertools.combinations(range(m), r) if e.region(s) is not None}


@pytest.mark.parametrize("box, regions", [(1.5, 5), (1000.0, 7), (1e4, 9)])
def test_bemporad_2002_example(box, regions):
    # Near the origin only u0 saturates (5 regions); 7 (the count quoted for this example) once the box
    # holds the states where u1 alone saturates; far out every sign pattern does (9). The seeds do not
    # give the paper's domain, so the count is pinned to exhaustive enumeration as well.
    problem = bemporad_2002(box)
    partition = solve_mpqp(problem)
    assert len(partition) == regions
    assert {r.active for r in partition} == exhaustive_active_sets(problem)
    assert_matches_online(partition, samples=500)


# -- random problems -----------------------------------------------------------------------------------

@pytest.mark.parametrize("n_z, m, n_theta, seed", [(2, 4, 2, 0), pytest.param(3, 8, 2, 1, marks=pytest.mark.slow),
                                                   pytest.param(4, 10, 3, 2, marks=pytest.mark.slow), (3, 12, 2, 4)])
def test_random_mpqp_matches_online_qp(n_z, m, n_theta, seed):
    partition = solve_mpqp(random_mpqp(n_z, m, n_theta, seed))
    assert_matches_online(partition)
    assert partition.stats["regions"] == len(partition) > 1


@pytest.mark.parametrize("n_z, m, n_theta, seed", [(2, 8, 2, 5), (2, 8, 2, 6), (3, 10, 3, 7)])
def test_partly_feasible_box(n_z, m, n_theta, seed):
    problem = random_mpqp(n_z, m, n_theta, seed, partly_feasible=True)
    partition = solve_mpqp(problem)
    report = assert_matches_online(partition)
    assert 0 < report["feasible"] < report["samples"], "the box should be only partly feasible"
    # Theta_f's H-representation agrees with the QP's feasibility.
    rng = np.random.default_rng(2)
    for theta in rng.uniform(-1, 1, (500, n_theta)):
        feasible = solve_qp(problem, theta)[1] == "optimal"
        E, e = partition.feasible_set
        margin = np.max(E @ theta - e)
        if abs(margin) > 1e-7:
            assert feasible == (margin < 0)


def test_regions_are_minimal_and_neighbours_are_symmetric():
    partition = solve_mpqp(random_mpqp(3, 8, 2, seed=1))
    for i, region in enumerate(partition):
        assert region.radius > 0 and region.contains(region.center)
        assert len(region.neighbours) == len(region.e)
        for facet, neighbours in enumerate(region.neighbours):
            # every facet row is needed: some point violates it alone (max of E_f over the others > e_f)
            others = np.delete(np.arange(len(region.e)), facet)
            res = linprog(-region.E[facet], A_ub=region.E[others], b_ub=region.e[others],
                          bounds=[(-2, 2)] * 2, method="highs")
            assert -res.fun > region.e[facet] + 1e-9
            for j in neighbours:
                assert i in {n for nb in partition[j].neighbours for n in nb}


def test_infeasible_everywhere_is_an_error():
    problem = MPQP(np.eye(1), [0.0], [[0.0]], [[1.0], [-1.0]], [-1.0, -1.0], [[0.0], [0.0]], [-1.0], [1.0])
    with pytest.raises(InfeasibleError, match="infeasible everywhere"):
        solve_mpqp(problem)


def test_max_regions_budget():
    with pytest.raises(BudgetError, match="max_regions"):
        solve_mpqp(random_mpqp(4, 10, 3, seed=2), max_regions=5)


def test_progress_is_reported(monkeypatch):
    """About once a second of (here: a clock that jumps 2 s per reading; the enumeration itself takes
    less than a second) the enumeration reports its counts."""
    clock = iter(range(0, 10**6, 2))
    monkeypatch.setattr(solver.time, "perf_counter", lambda: float(next(clock)))
    calls = []
    solve_mpqp(random_mpqp(5, 20, 4, seed=3), progress=calls.append)
    assert calls and {"regions", "frontier", "lps", "elapsed"} <= set(calls[0])


# -- degenerate problems -----------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["duplicated rows", "weakly redundant at a vertex", "three through a point",
                                  "parallel in z", "weakly active everywhere"])
def test_degenerate_problems_have_no_holes(case):
    if case == "duplicated rows":
        problem = box_qp_in_2d(duplicate=True)
    elif case == "weakly redundant at a vertex":
        problem = box_qp_in_2d(extra_A=[[1.0, 1.0]], extra_b=[2.0], extra_B=[[0.0, 0.0]])
    elif case == "three through a point":
        # z1 + z2 <= 1 and z1 - z2 <= 1 meet z1 <= 1 at (1, 0): more active rows than variables there
        problem = box_qp_in_2d(extra_A=[[1.0, 1.0], [1.0, -1.0]], extra_b=[1.0, 1.0], extra_B=[[0, 0], [0, 0]])
    elif case == "parallel in z":
        # a parameter-dependent row parallel to z1 <= 1: LICQ fails where both are active (theta2 = 0)
        problem = box_qp_in_2d(extra_A=[[2.0, 0.0]], extra_b=[2.0], extra_B=[[0.0, 1.0]])
    else:
        # z1 - z2 <= theta1 - theta2 passes through the unconstrained optimum z = theta for every theta:
        # active with a multiplier identically 0 wherever the box is not
        problem = box_qp_in_2d(extra_A=[[1.0, -1.0]], extra_b=[0.0], extra_B=[[1.0, -1.0]])
    partition = solve_mpqp(problem)
    assert_matches_online(partition)
    assert partition.stats["unresolved_pieces"] == 0


def fan_through_a_vertex():
    """box_qp_in_2d with z1 + z2 <= 2, 2 z1 + z2 <= 3 and z1 + 2 z2 <= 3 through its corner (1, 1): there
    all five rows are active for every theta >= (1, 1), and any two of them with theta - (1, 1) in the
    cone of their normals give the law z = (1, 1)."""
    return box_qp_in_2d(extra_A=[[1.0, 1.0], [2.0, 1.0], [1.0, 2.0]], extra_b=[2.0, 3.0, 3.0],
                        extra_B=[[0.0, 0.0]] * 3)


def test_admitted_sets_tile_a_degenerate_vertex():
    """Of the 10 pairs of rows active at the fan's corner (all independent, all with the law z = (1, 1)
    on a full-dimensional cone), the lexicographic rule admits the one the perturbation d_i + eps_i,
    eps_0 << eps_1 << ..., picks, z1 <= 1 and z2 <= 1, whose region is all of theta >= (1, 1): the other
    nine overlap it. From any pair optimal at a point, lexicographic.admitted steps to that pair."""
    enumerator = solver._Enumerator(fan_through_a_vertex(), 100_000, None)
    corner = (0, 2, 4, 5, 6)
    pairs = list(itertools.combinations(corner, 2))
    admitted = [key for key in pairs if enumerator._region(key) is not None]
    assert admitted == [(0, 2)]
    if enumerator.kernel is not None:
        assert [key for key in pairs if enumerator._compiled_region(key) is not None] == admitted
    rng = np.random.default_rng(0)
    steps = 0
    for t in rng.uniform(0.5, 1.0, (20, 2)):       # theta = 2 t >= (1, 1): the corner's law
        for key in pairs:
            _, R = np.linalg.qr(enumerator.M[list(key)].T)
            lam = -np.linalg.solve(R, np.linalg.solve(R.T, enumerator.dD[list(key)])) @ np.r_[1.0, t]
            if np.all(lam >= 0):                    # key is optimal at t
                steps += key != (0, 2)
                assert lexicographic.admitted(enumerator.M, enumerator.dD, enumerator.usable, key, t) == (0, 2)
    assert steps > 20


NO_OVERLAP_CASES = {
    "mass example": lambda: build_mpqp(load_spec(EXAMPLES / "mass.toml")),
    "fan through a vertex": fan_through_a_vertex,
    "duplicated rows": lambda: box_qp_in_2d(duplicate=True),
    "weakly redundant at a vertex": lambda: box_qp_in_2d(extra_A=[[1.0, 1.0]], extra_b=[2.0], extra_B=[[0.0, 0.0]]),
    "three through a point": lambda: box_qp_in_2d(extra_A=[[1.0, 1.0], [1.0, -1.0]], extra_b=[1.0, 1.0],
                                                  extra_B=[[0, 0], [0, 0]]),
    "parallel in z": lambda: box_qp_in_2d(extra_A=[[2.0, 0.0]], extra_b=[2.0], extra_B=[[0.0, 1.0]]),
    "zero multiplier": lambda: box_qp_in_2d(extra_A=[[1.0, -1.0]], extra_b=[0.0], extra_B=[[1.0, -1.0]]),
    "one parameter, three rows": lambda: MPQP(np.eye(1), np.zeros(1), -np.eye(1), [[1.0], [1.0], [-1.0]],
                                              [1.0, 0.5, 1.0], [[0.0], [0.5], [0.0]], -2 * np.ones(1),
                                              2 * np.ones(1)),
    **{name: make for name, make in PROBLEMS.items() if not name.startswith("cart-pole")},
}


@pytest.mark.parametrize("case", sorted(NO_OVERLAP_CASES))
def test_degenerate_regions_do_not_overlap(case):
    """Region interiors do not overlap (docs/design.md), where several active sets give one law: the
    mass example's soft velocity limit, held at the limit along the horizon, makes 19 rows active at
    once on full-dimensional regions, any 2 of them with the input's row giving the law (312 pairs of
    regions overlapped, by balls of radius up to 0.065, before the lexicographic rule), and the
    degenerate problems of the tests. No ball of radius 1e-6 (scaled) in two regions."""
    partition = solve_mpqp(NO_OVERLAP_CASES[case]())
    assert len(partition) > 1 or case == "weakly active everywhere"
    assert overlapping_regions(partition) == []
    assert partition.stats["unresolved_pieces"] == 0


@pytest.mark.parametrize("rows", [
    ([[1.0], [1.0]], [1.0, 1.0], [[0.0], [0.0]]),                    # z <= 1 twice
    ([[1.0], [1.0]], [1.0, 0.5], [[0.0], [0.5]]),                    # z <= (1 + theta) / 2 meets z <= 1 at 1
    ([[1.0], [1.0], [-1.0]], [1.0, 0.5, 1.0], [[0.0], [0.5], [0.0]])], ids=["duplicated", "meeting", "three"])
def test_one_parameter_facets_covered_point_wise(rows):
    """min 1/2 z^2 - theta z with degenerate rows, theta in [-2, 2]: a facet is a point, which the
    enumerator covers point-wise (its pieces live on a 0-dimensional plane); no holes."""
    A, b, B = rows
    partition = solve_mpqp(MPQP(np.eye(1), np.zeros(1), -np.eye(1), A, b, B, -2 * np.ones(1), 2 * np.ones(1)))
    assert partition.stats["fallback_facets"] >= 1 and partition.stats["unresolved_pieces"] == 0
    assert_matches_online(partition)


def test_degenerate_clip_law_is_exact():
    partition = solve_mpqp(box_qp_in_2d(duplicate=True))
    rng = np.random.default_rng(0)
    for theta in rng.uniform(-2, 2, (1000, 2)):
        np.testing.assert_allclose(partition.evaluate(theta), np.clip(theta, -1, 1), atol=1e-12)
    with pytest.raises(ValueError, match="outside"):
        partition.evaluate([5.0, 0.0])
    assert partition.locate([np.nan, 0.0]) is None


@pytest.mark.slow
@pytest.mark.parametrize("problem", [random_mpqp(4, 14, 3, seed=8), random_mpqp(3, 12, 5, seed=9),
                                     box_qp_in_2d(extra_A=[[1.0, 1.0]], extra_b=[2.0], extra_B=[[0.0, 0.0]])],
                         ids=["n=3", "n=5", "degenerate"])
def test_qhull_and_lp_minimal_forms_give_the_same_partition(problem, monkeypatch):
    """Without the compiled kernel, regions' facets from Qhull (up to QHULL_MAX_DIM parameters) and
    from one LP per undecided row: the same regions, with their facets, laws and neighbours, for a
    fraction of the LPs."""
    monkeypatch.setattr(polytope, "KERNEL", None)
    with_qhull = solve_mpqp(problem)
    monkeypatch.setattr(polytope, "QHULL_MAX_DIM", 0)
    with_lps = solve_mpqp(problem)
    assert len(with_qhull) == len(with_lps) > 1
    for a, b in zip(sorted(with_qhull, key=lambda r: r.active), sorted(with_lps, key=lambda r: r.active)):
        assert a.active == b.active and len(a.e) == len(b.e)
        np.testing.assert_allclose(np.hstack([a.E, a.e[:, None]]), np.hstack([b.E, b.e[:, None]]), atol=1e-9)
        np.testing.assert_allclose(a.K, b.K, atol=1e-9)
    assert with_qhull.stats["lps"] < with_lps.stats["lps"]
    assert_matches_online(with_qhull)


@pytest.mark.slow
@pytest.mark.parametrize("problem", [random_mpqp(4, 14, 3, seed=8), random_mpqp(3, 16, 7, seed=10),
                                     box_qp_in_2d(extra_A=[[1.0, 1.0]], extra_b=[2.0], extra_B=[[0.0, 0.0]])],
                         ids=["n=3", "n=7", "degenerate"])
def test_compiled_and_python_lps_give_the_same_partition(problem, monkeypatch):
    """The minimal forms' and Chebyshev balls' LPs by the compiled kernel (exact vertices) and by DAQP
    from Python: the same regions, facets, laws and neighbours (the balls' centres may differ)."""
    monkeypatch.setattr(polytope, "QHULL_MAX_DIM", 0)
    compiled = solve_mpqp(problem)
    monkeypatch.setattr(polytope, "KERNEL", None)
    python = solve_mpqp(problem)
    assert len(compiled) == len(python) > 1

    def neighbours(partition, region):
        return [sorted(partition.regions[j].active for j in nbs) for nbs in region.neighbours]

    for a, b in zip(sorted(compiled, key=lambda r: r.active), sorted(python, key=lambda r: r.active)):
        assert a.active == b.active and len(a.e) == len(b.e)
        np.testing.assert_allclose(np.hstack([a.E, a.e[:, None]]), np.hstack([b.E, b.e[:, None]]), atol=1e-9)
        np.testing.assert_allclose(a.K, b.K, atol=1e-9)
        assert neighbours(compiled, a) == neighbours(python, b)
    assert_matches_online(compiled)


def pop_problem(index):
    p = json.loads(POP_FILE.read_text())["problems"][index]
    return MPQP(H=p["H"], f=p["f"], F=p["F"], A=p["A"], b=p["b"], B=p["B"], lb=p["lb"], ub=p["ub"])


REGION_CASES = {
    "n=3": random_mpqp(4, 14, 3, seed=8),
    "n=7": random_mpqp(3, 16, 7, seed=10),
    "partly feasible": random_mpqp(4, 12, 3, seed=3, partly_feasible=True),
    "duplicated rows": box_qp_in_2d(duplicate=True),
    "three through a point": box_qp_in_2d(extra_A=[[1.0, 1.0], [1.0, -1.0]], extra_b=[1.0, 1.0],
                                          extra_B=[[0, 0], [0, 0]]),
    "zero multiplier": box_qp_in_2d(extra_A=[[1.0, -1.0]], extra_b=[0.0], extra_B=[[1.0, -1.0]]),
    "pop_mpqp1_021": pop_problem(20),
}


def test_the_tree_of_boxes_locates_as_a_scan_of_every_region():
    """RegionIndex from its tree of proved boxes (forced on pop_mpqp1_006's 2,375 regions: 256 leaves)
    names the same regions, in the same order, as the C test of every region: at random points, at the
    regions' centres and at points of their facets' hyperplanes; and the regions named hold the point."""
    from empc.mpqp import coverage
    from empc.mpqp.region_index import RegionIndex
    if KERNEL is None:
        pytest.skip("no compiled kernel")
    scaled = coverage._Scaled(solve_mpqp(pop_problem(5)))
    centres = (scaled.centers - scaled.c) / scaled.s
    grid = RegionIndex(scaled.E, scaled.e, scaled.offsets, centres, boxes_from=0)
    scan = RegionIndex(scaled.E, scaled.e, scaled.offsets, centres, boxes_from=np.inf)
    assert grid._index().leaves == 256 and not scan._index()
    rng = np.random.default_rng(4)
    rows = rng.choice(len(scaled.e), 300, replace=False)
    owner = np.searchsorted(scaled.offsets, rows, side="right") - 1
    on_facets = centres[owner] - (np.einsum("ij,ij->i", scaled.E[rows], centres[owner]) - scaled.e[rows])[:, None] * scaled.E[rows]
    points = np.vstack([rng.uniform(-1, 1, (300, centres.shape[1])), centres[rng.choice(len(centres), 300)], on_facets])
    named = 0
    for t in points:
        found = grid.containing(t)
        assert found == scan.containing(t)
        for r in found:
            G, g = scaled.rows(r)
            assert np.max(G @ t - g) <= tol.LOCATE + 1e-15
        named += len(found)
    assert named > 600          # each centre in its region at least; most facet points in two


def test_the_pieces_left_are_located_by_the_regions_boxes_as_by_a_scan(monkeypatch):
    """The facet pieces that cover_facet leaves (26 on pop_mpqp1_040) are checked against the finished
    partition (_settle_deferred), their points located by a RegionIndex: from _INDEXED_PIECES pieces
    among the regions whose proved boxes may hold them (forced here), else by a test of every region.
    Each point's regions are those a brute-force test finds (to rounding), and the partition, Theta_f and
    every count are the same either way."""
    from empc.mpqp.region_index import RegionIndex
    if KERNEL is None:
        pytest.skip("no compiled kernel")
    problem = pop_problem(39)
    located = collections.Counter()

    def checked(self, points, _holding=RegionIndex.holding_any):
        found = _holding(self, points)
        v = np.min([np.maximum.reduceat(self.E @ t - self.e, self.offsets[:-1]) for t in points], axis=0)
        # to rounding (C and BLAS sums)
        assert set(np.flatnonzero(v <= tol.LOCATE - 1e-15)) <= set(found) <= set(np.flatnonzero(v <= tol.LOCATE + 1e-15))
        assert found == sorted(found)
        located["boxes" if self._tree else "scan"] += 1
        located["found"] += len(found)
        return found

    monkeypatch.setattr(RegionIndex, "holding_any", checked)
    scanned = solve_mpqp(problem)
    monkeypatch.setattr(solver, "_INDEXED_PIECES", 0)
    monkeypatch.setattr(solver, "INDEX_MIN", 0)
    boxed = solve_mpqp(problem)
    assert located["scan"] == located["boxes"] > 26 and located["found"] > 0
    assert [r.active for r in boxed] == [r.active for r in scanned]
    for a, b in zip(boxed.feasible_set, scanned.feasible_set):
        assert np.array_equal(a, b)
    assert {k: v for k, v in boxed.stats.items() if k != "time"} == \
        {k: v for k, v in scanned.stats.items() if k != "time"}


def test_the_last_check_of_the_pieces_left_reports_its_progress(monkeypatch, capsys):
    """The last check of the facet pieces left takes minutes on 10^6 regions, so it reports, as the
    exploration does, once a second (here every call, the solver's clock stepping 2 s): pieces done of
    all, and the CLI's line gives the time left. pop_mpqp1_040 leaves 26 pieces."""
    import types
    clock = itertools.count(0.0, 2.0)
    monkeypatch.setattr(solver, "time", types.SimpleNamespace(perf_counter=lambda: next(clock)))
    reports = []
    solve_mpqp(pop_problem(39), progress=reports.append)
    checks = [r for r in reports if "checking" in r]
    assert [r["done"] for r in checks] == list(range(26)) and {r["total"] for r in checks} == {26}
    assert all(r["regions"] == reports[-1]["regions"] > 1000 for r in checks)
    solver._print_progress(checks[-1])
    assert capsys.readouterr().err.startswith(f"  {checks[-1]['regions']} regions, checking the facet pieces left: 25 of 26, about ")


def test_feasible_set_holds_every_region_and_feasible_theta():
    """Theta_f's rows hold on the whole feasible set: on pop_mpqp1_040 a point-wise cover meets the
    boundary at a piece near a corner of Theta_f, and that facet's row, taken as a facet of Theta_f,
    cut off regions; such rows are kept only where an LP over the QP's feasible (z, theta) proves them.
    Every region's centre and every theta at which the QP is feasible lies in Theta_f; one where it is
    infeasible lies outside."""
    problem = pop_problem(39)
    partition = solve_mpqp(problem)
    assert partition.stats["fallback_facets"] > 0
    E, e = partition.feasible_set
    centers = np.array([region.center for region in partition])
    assert np.max(centers @ E.T - e) <= 1e-9
    rng = np.random.default_rng(3)
    thetas = rng.uniform(problem.lb, problem.ub, (300, problem.n_theta))
    feasible = np.array([solve_qp(problem, theta)[1] == "optimal" for theta in thetas])
    margin = np.max(thetas @ E.T - e, axis=1)
    clear = np.abs(margin) > 1e-7
    assert feasible.any() and np.array_equal(feasible[clear], margin[clear] < 0)


def chebyshev_radius(G, g):
    """HiGHS's Chebyshev radius of {G x <= g} (unit-norm rows), capped at 1 as the enumerator's."""
    n = G.shape[1]
    res = linprog(-np.eye(1, n + 1, n)[0], A_ub=np.column_stack([G, np.ones(len(g))]), b_ub=g,
                  bounds=[(None, None)] * n + [(None, 1.0)], method="highs")
    assert res.status == 0
    return -res.fun


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(REGION_CASES))
def test_compiled_region_is_the_python_region(case):
    """critical_region in C against the enumerator's Python for the same active sets: every region of
    the partition, and random sets of up to n_z constraints (mostly dependent, empty or
    lower-dimensional; with z1 - z2 <= theta1 - theta2, through the unconstrained optimum, a multiplier
    identically 0: "zero multiplier"). The same outcome each time, and for a region the
    same facets with the same tags, multipliers, law and Chebyshev radius, a ball inside the region and
    not smaller than HiGHS's (to 1e-9; HiGHS's own optimum falls short by up to 4e-8 here, within its
    tolerances; the kernel LP's fell short by 2e-8, its point drifting off its working rows where c
    nearly lies in their span, before the step direction was projected twice there); a sliver's ball
    (radius 2e-9 .. 1e-6) decided by the kernel where its point holds its rows to 1e-3 of the radius
    (pop_mpqp1_021's of 1.6e-7); the C leaves some balls and rows to the Python, exercised here too."""
    enumerator = solver._Enumerator(REGION_CASES[case], 100_000, None)
    assert enumerator.kernel is not None
    enumerator.run()
    rng = np.random.default_rng(0)
    nv, m = enumerator.M.shape[1], enumerator.m
    keys = [r.active for r in enumerator.regions]
    keys += [tuple(sorted(rng.choice(m, rng.integers(1, nv + 1), replace=False).tolist())) for _ in range(300)]
    outcomes = collections.Counter()
    for key in keys:
        compiled, python = enumerator._compiled_region(key), enumerator._region(key)
        outcomes[type(python).__name__] += 1
        if not isinstance(python, solver._Candidate):
            assert compiled == python, key              # both None, or the same weakly active row
            continue
        assert compiled.tags == python.tags, key
        np.testing.assert_allclose(np.column_stack([compiled.G, compiled.g]),
                                   np.column_stack([python.G, python.g]), atol=1e-9)
        np.testing.assert_allclose(compiled.lam, python.lam, atol=1e-9)
        np.testing.assert_allclose(np.column_stack([compiled.Kz, compiled.kz]),
                                   np.column_stack([python.Kz, python.kz]), atol=1e-9)
        for (Qt, W), basis in ((compiled.basis, "compiled"), (python.basis, "python")):   # M_key' = Q R
            M_key = enumerator.M[list(key)]
            np.testing.assert_allclose(Qt @ Qt.T, np.eye(len(key)), atol=1e-12, err_msg=basis)
            np.testing.assert_allclose(Qt.T @ (Qt @ M_key.T), M_key.T, atol=1e-12, err_msg=basis)
            np.testing.assert_allclose(W @ M_key.T, np.eye(len(key)), atol=1e-9, err_msg=basis)
        assert compiled.radius == pytest.approx(python.radius, abs=1e-9)
        assert compiled.radius >= chebyshev_radius(compiled.G, compiled.g) - 1e-9     # not short of HiGHS's
        assert np.max(compiled.G @ compiled.center - compiled.g) <= -compiled.radius + 1e-12
        if compiled.radius < 1e3 * tol.MIN_RADIUS and enumerator.kernel(key) != solver.REGION_BALL:
            outcomes["sliver by the kernel"] += 1
    assert outcomes["_Candidate"] > len(enumerator.regions) and outcomes["NoneType"] > 0
    assert (outcomes["sliver by the kernel"] > 0) == (case == "pop_mpqp1_021")     # radius 1.6e-7
    assert (outcomes["int"] > 0) == (case == "zero multiplier")


EXPLORATION_CASES = {name: REGION_CASES[name] for name in
                     ("n=7", "partly feasible", "duplicated rows", "three through a point", "zero multiplier")}
EXPLORATION_CASES["pop_mpqp1_017"] = pop_problem(16)
CALLBACKS = ("_finish", "_cover", "_width")


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(EXPLORATION_CASES))
def test_compiled_exploration_is_the_python_one(case, monkeypatch):
    """The exploration in C (_explore.c) and the enumerator's Python loop, both with the kernel's
    regions: the same regions in the same order, bitwise the same facets, laws, balls and neighbours,
    the same feasible set, LPs and QPs. pop_mpqp1_017 (6 parameters, 4,142 regions) takes each callback
    to the Python: regions the kernel leaves, facets covered point-wise, exchange pieces it leaves
    (pop_mpqp1_070's 703 regions did until the kernel decided slivers' balls)."""
    calls = collections.Counter()
    for name in CALLBACKS:
        def counted(self, *args, _call=getattr(solver._CompiledEnumerator, name), _name=name):
            calls[_name] += 1
            return _call(self, *args)
        monkeypatch.setattr(solver._CompiledEnumerator, name, counted)
    compiled = solve_mpqp(EXPLORATION_CASES[case])
    monkeypatch.setattr(solver, "COMPILED_EXPLORATION", False)
    python = solve_mpqp(EXPLORATION_CASES[case])
    assert [r.active for r in compiled] == [r.active for r in python] and len(compiled) > 1
    for a, b in zip(compiled, python):
        for field in ("E", "e", "K", "k", "center"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), (a.active, field)
        assert a.radius == b.radius and a.neighbours == b.neighbours, a.active
    for a, b in zip(compiled.feasible_set, python.feasible_set):
        assert np.array_equal(a, b)
    assert {k: v for k, v in compiled.stats.items() if k != "time"} == \
        {k: v for k, v in python.stats.items() if k != "time"}
    if case == "pop_mpqp1_017":
        assert all(calls[name] > 0 for name in CALLBACKS), calls
    assert_matches_online(compiled)


def _threads():
    return len(os.listdir("/proc/self/task"))


THREAD_CASES = dict(EXPLORATION_CASES, pop_mpqp1_088=pop_problem(87))


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(THREAD_CASES))
def test_worker_threads_give_the_same_partition(case):
    """solve_mpqp(jobs=N): worker threads compute regions ahead of the exploration's loop, and the
    partition is bitwise the one of one thread (regions in order, facets, laws, balls, neighbours,
    feasible set, and every count). pop_mpqp1_088 (5 parameters, 62,318 regions) has facets covered
    point-wise and exchanges with several pieces; the threads end with the enumeration."""
    problem = THREAD_CASES[case]
    one = solve_mpqp(problem)
    before = _threads()
    for jobs in (2, 3):
        more = solve_mpqp(problem, jobs=jobs)
        assert [r.active for r in more] == [r.active for r in one] and len(one) > 1
        for a, b in zip(more, one):
            for field in ("E", "e", "K", "k", "center"):
                assert np.array_equal(getattr(a, field), getattr(b, field)), (jobs, a.active, field)
            assert a.radius == b.radius and a.neighbours == b.neighbours, (jobs, a.active)
        for a, b in zip(more.feasible_set, one.feasible_set):
            assert np.array_equal(a, b)
        assert {k: v for k, v in more.stats.items() if k != "time"} == \
            {k: v for k, v in one.stats.items() if k != "time"}
        assert _threads() == before
    assert_matches_online(one, samples=500)


def test_the_explorer_holds_the_multipliers_of_the_frontier_only():
    """The C explorer drops the multipliers and alpha of the regions it has crossed as its pools grow
    (reclaim in explore.c: only crossing reads them), and frees each pool as the partition is copied out
    (Explorer.stacked): at the end of the exploration its pools hold fewer multipliers than the regions
    have (pop_mpqp1_017: the frontier is a large part of its 4,142 regions, so a fifth are dropped), and
    after the partition none of its pools, and it refuses to explore on. The partition is the same as without the reclaiming:
    test_compiled_exploration_is_the_python_one (slow) compares it with the Python loop's."""
    problem = pop_problem(16)
    enumerator = solver._CompiledEnumerator(problem, 100_000, None)
    try:
        elapsed = enumerator.run()
        explorer, state = enumerator.explorer, enumerator.explorer.state
        k, nf, lam_at, alpha_at = (explorer._pool(name) for name in ("k", "nf", "lam_at", "alpha_at"))
        assert state.head == state.order.n == len(k) > 4000
        assert state.lam.n == np.sum((k * (problem.n_theta + 1))[lam_at >= 0]) < 0.9 * np.sum(k * (problem.n_theta + 1))
        assert state.alpha.n == np.sum((nf * k)[alpha_at >= 0]) < 0.9 * np.sum(nf * k)
        assert np.mean(lam_at < 0) > 0.15
        partition = enumerator.partition(elapsed)
        assert all(getattr(state, name).n == 0 for name in ("G", "g", "Kz", "kz", "lam", "alpha", "keys", "nbs"))
        with pytest.raises(RuntimeError, match="released"):
            explorer.lookup(partition[0].active)
    finally:
        enumerator.close()
    assert len(partition) == len(k)
    assert_matches_online(partition, samples=200)


def test_compiled_exploration_raises_what_stops_it(monkeypatch):
    """More regions than max_regions stop the C exploration with BudgetError; an exception in a Python
    callback stops it and is raised from solve_mpqp (the C's state is dropped with it), also one raised
    before the callback's own handler (ctypes then hands the C a void value and the exception to
    sys.unraisablehook). With worker threads too, which end with it."""
    problem = pop_problem(16)
    before = _threads()
    for jobs in (1, 2):
        with pytest.raises(BudgetError, match="max_regions = 100"):
            solve_mpqp(problem, max_regions=100, jobs=jobs)

    def broken(self, *args):
        raise RuntimeError("a callback's error")

    for name, guarded, jobs in itertools.product(CALLBACKS, (True, False), (1, 2)):
        with monkeypatch.context() as patch:
            patch.setattr(solver._CompiledEnumerator, name, broken)
            if not guarded:       # raised past the guard, as a signal's handler raises at a callback's start
                patch.setattr(Explorer, "_guard", lambda self, call: call)
            with pytest.raises(RuntimeError, match="a callback's error"):
                solve_mpqp(problem, jobs=jobs)
    assert _threads() == before            # the worker threads joined on every way out
    assert len(solve_mpqp(problem)) == 4142


def test_compiled_ratio_test_is_the_python_one():
    """The dual ratio test's pieces across each exchange facet of pop_mpqp1_021 (7 parameters, 679
    regions), by exchange_pieces in C and by the enumerator's Python: the same clear winner, and the
    same pieces of positive width (Chebyshev LPs in the facet)."""
    enumerator = solver._Enumerator(pop_problem(20), 100_000, None)
    enumerator.run()
    decided = 0
    for cand in enumerator.regions:
        for f, tags in enumerate(cand.tags):
            if len(tags) != 1 or tags[0][0] != solver.PRIMAL:
                continue
            steps = enumerator._steps(cand, f)
            if steps == "boundary" or len(steps[0]) == 1:
                continue
            exchange, positive, alpha = steps
            ratios = cand.lam[positive] / alpha[positive, None]
            keep, _ = KERNEL.exchange_pieces(cand.G, cand.g, f, cand.center, ratios, [False] * len(exchange),
                                             solver.WINNER_MARGIN)
            winner = enumerator._clear_winner(cand, f, ratios)
            for k, kept in enumerate(keep):
                if kept != 2:
                    assert kept == (k == winner or enumerator._piece_has_width(cand, f, ratios, k)), (cand.active, f)
                    decided += 1
    assert decided > 1000


def test_one_blas_thread_limits_and_restores_blas():
    """The enumerator's BLAS limit (a cached threadpoolctl controller) holds inside and is undone after."""
    before = {(p["filepath"], p["num_threads"]) for p in threadpool_info() if p["user_api"] == "blas"}
    with one_blas_thread():
        inside = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    assert inside and set(inside) == {1}
    assert {(p["filepath"], p["num_threads"]) for p in threadpool_info() if p["user_api"] == "blas"} == before


def test_partition_regions_are_stacked_and_made_as_indexed():
    """A Partition keeps its regions stacked (Regions): from the enumerator's arrays, or from a list of
    Region, the same regions come back (fields, order, negative indices and slices), through pickling too;
    locate and evaluate read the stacked rows."""
    import pickle

    from empc.mpqp.partition import Partition, Regions
    part = solve_mpqp(pop_problem(16))
    assert isinstance(part.regions, Regions) and len(part.regions) == 4142
    again = Partition(part.problem, list(part.regions), part.feasible_set, part.stats)
    copied = pickle.loads(pickle.dumps(part))
    for other in (again, copied):
        assert isinstance(other.regions, Regions) and len(other) == len(part)
        for a, b in zip(other, part):
            assert a.active == b.active and a.neighbours == b.neighbours and a.radius == b.radius
            assert len(a.neighbours) == len(a.e) and all(isinstance(nb, tuple) for nb in a.neighbours)
            for name in ("E", "e", "K", "k", "center"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert [r.active for r in part.regions[-3:]] == [part.regions[i].active for i in (-3, -2, -1)]
    with pytest.raises(IndexError):
        part.regions[len(part)]
    rng = np.random.default_rng(3)
    for theta in rng.uniform(part.problem.lb, part.problem.ub, (50, len(part.problem.lb))):
        i = part.locate(theta)
        assert i == again.locate(theta)
        if i is not None:
            assert part.regions[i].contains(theta) and np.array_equal(part.evaluate(theta), again.evaluate(theta))
    empty = Partition(part.problem, [], part.feasible_set)
    assert len(empty) == 0 and empty.locate(np.zeros(len(part.problem.lb))) is None


def test_unique_rows_is_numpys():
    """solver._unique_rows (a hash of the rows' bits first) gives np.unique(X, axis=0) bitwise: rows
    repeated many times, rows one ulp apart, and -0.0 against 0.0."""
    rng = np.random.default_rng(5)
    base = rng.standard_normal((40, 6))
    base[:5, 2] = 0.0
    X = base[rng.integers(0, 40, 20_000)]
    X[::7, 1] = np.nextafter(X[::7, 1], np.inf)
    X[::11, 2] = -X[::11, 2]                       # -0.0 in the rows whose entry is 0.0
    unique = np.unique(X + 0.0, axis=0)
    assert len(unique) > 40
    assert np.array_equal(solver._unique_rows(X).view(np.uint64), unique.view(np.uint64))
    assert np.array_equal(solver._unique_rows(X[:1]), X[:1])


@pytest.mark.parametrize("index, regions", [(5, 2375), (69, 703)], ids=["pop_mpqp1_006", "pop_mpqp1_070"])
def test_facet_pieces_beyond_thin_gaps_are_resolved(index, regions):
    """Facets covered point-wise where a piece comes back whole: the region the QP names just beyond
    touches the facet only in a lower-dimensional set, past a gap thinner than the tolerances (a
    region of Chebyshev radius below MIN_RADIUS, rejected, or a thin one the QP's active set does not
    name). Covered as the coverage certificate covers (regions relaxed by COVER_SLACK), during the
    exploration and then against the finished partition: no piece unresolved (11 and 6 before), the
    same regions, and the certificate passes."""
    from empc.mpqp.coverage import certify_coverage
    partition = solve_mpqp(pop_problem(index))
    assert len(partition) == regions and partition.stats["fallback_facets"] > 0
    assert partition.stats["unresolved_pieces"] == 0
    assert_matches_online(partition, samples=500)
    if index == 69:
        assert certify_coverage(partition)["coverage"] == "certified"


@pytest.mark.slow
def test_cartpole_long_control_horizon_has_no_unresolved_pieces():
    """examples/cartpole_2n.toml at control_horizon = 16 (20,761 regions): two facets of slivers of
    radius 5e-9 whose neighbour across (one more input saturated) has radius 8e-10 and is rejected;
    the region beyond has 14 facets within 3e-3 rad of the facet's hyperplane, touching it in a point.
    2 pieces were unresolved; none now, and the partition matches the online QP."""
    import tomllib

    from empc import build_mpqp
    from empc.spec import spec_from_dict
    data = tomllib.loads((Path(__file__).resolve().parent.parent / "examples" / "cartpole_2n.toml").read_text())
    data["mpc"]["control_horizon"] = 16
    partition = solve_mpqp(build_mpqp(spec_from_dict(data)), max_regions=200_000, jobs=2)
    assert len(partition) == 20761 and partition.stats["unresolved_pieces"] == 0
    assert_matches_online(partition, samples=500)
