"""The polytope primitives of the enumerator against scipy's HiGHS (linprog) and a k-d tree: Chebyshev
balls in a hyperplane, minimal forms (with the compiled LP kernel and without it), the kernel's LPs, and
the pairing of parallel rows."""

import shutil
import subprocess
import sysconfig
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import cKDTree

from empc import tolerances as tol
from empc.mpqp import polytope as polytope_module
from empc.mpqp.kernel import KERNEL
from empc.mpqp.polytope import (
    LPCounter,
    _close_pairs,
    _implied_in_box,
    chebyshev,
    hyperplane_basis,
    minimal_form,
    unique_rows,
)
from empc.mpqp.solver import piece_minus


def unit_rows(rng, m, n):
    G = rng.standard_normal((m, n))
    return G / np.linalg.norm(G, axis=1)[:, None]


def polytope(rng, m, n):
    """m random unit-norm rows around a random interior point, with the box |x| <= 1."""
    G = np.vstack([unit_rows(rng, m, n), np.eye(n), -np.eye(n)])
    x0 = rng.uniform(-0.5, 0.5, n)
    g = G @ x0 + np.concatenate([rng.uniform(0.01, 1.0, m), 1 - x0, 1 + x0])
    return G, g, x0


def highs_radius(G, g, a, offset):
    """Largest ball inside {G x <= g} within the hyperplane a'x = offset (weights: the norms of the
    rows projected onto the hyperplane), by linprog with the equality row."""
    n = G.shape[1]
    u = a / np.linalg.norm(a)
    weights = np.linalg.norm(G - np.outer(G @ u, u), axis=1)
    res = linprog(-np.eye(1, n + 1, n).ravel(), A_ub=np.hstack([G, weights[:, None]]), b_ub=g,
                  A_eq=np.append(a, 0.0)[None], b_eq=[offset], bounds=[(None, None)] * n + [(None, 1.0)],
                  method="highs")
    return -res.fun if res.status == 0 else -np.inf


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_hyperplane_basis_is_orthonormal_and_spans_the_hyperplane(n):
    rng = np.random.default_rng(n)
    for sign in (1.0, -1.0):
        a = rng.standard_normal(n)
        a[0] = sign * abs(a[0])
        x0, N = hyperplane_basis(a, 0.3)
        assert N.shape == (n, n - 1)
        np.testing.assert_allclose(N.T @ N, np.eye(n - 1), atol=1e-14)
        np.testing.assert_allclose(a @ N, 0.0, atol=1e-14)
        assert a @ x0 == pytest.approx(0.3, abs=1e-14)


@pytest.fixture(params=["kernel", "python"])
def kernel(request, monkeypatch):
    """Both ways of solving the small LPs: the compiled kernel, and DAQP from Python (without it)."""
    if request.param == "python":
        monkeypatch.setattr(polytope_module, "KERNEL", None)
    return request.param


@pytest.mark.parametrize("n", [2, 3, 5])
def test_chebyshev_in_a_hyperplane_matches_highs(n, kernel):
    """Facet pieces as the enumerator poses them: a polytope cut by one of its own rows' hyperplanes
    (positive radius), by a shifted hyperplane that misses it (empty), and with a row parallel to the
    hyperplane (constant on it)."""
    rng = np.random.default_rng(10 + n)
    lp = LPCounter()
    for trial in range(30):
        G, g, _ = polytope(rng, 6, n)
        f = trial % len(g)
        others = np.arange(len(g)) != f
        offset = g[f] + (0.0 if trial % 3 else 3.0)        # every third hyperplane misses the polytope
        Gp, gp = G[others], g[others]
        if trial % 5 == 0:                                 # a row parallel to the hyperplane, tight or not
            Gp, gp = np.vstack([Gp, G[f]]), np.append(gp, g[f] + 0.5 * (trial % 2))
        centre, radius = chebyshev(lp, Gp, gp, G[f][None], np.array([offset]))
        expected = highs_radius(Gp, gp, G[f], offset)
        if expected < 1e-9:
            assert centre is None or radius < 1e-9
            continue
        assert radius == pytest.approx(expected, abs=1e-7)
        assert G[f] @ centre == pytest.approx(offset, abs=1e-12)
        assert np.all(Gp @ centre <= gp + 1e-9)


@pytest.mark.parametrize("n", [2, 4, 7])
def test_sliver_balls_match_highs_without_it(n, kernel):
    """The enumeration's slivers: slabs of half-width 1e-9 .. 8e-7 through random polytopes. The Chebyshev
    radius is HiGHS's to 1e-3 of it and the ball lies inside; from 2 MIN_RADIUS up the fast LP's point and
    multipliers fix it to 1e-3 and HiGHS does not run (with the kernel; DAQP's, from Python without it,
    are not that accurate and go to HiGHS as before), below it HiGHS decides, unless the caller compares
    with a coarser threshold (a facet piece with COVERAGE = 1e-7) that the multipliers prove it below."""
    rng = np.random.default_rng(30 + n)
    lp = LPCounter()
    fast = 0
    for trial in range(40):
        w = [1e-9, 5e-9, 2e-8, 1e-7, 8e-7][trial % 5]
        G, g, x0 = polytope(rng, 3 * n, n)
        a = unit_rows(rng, 1, n)
        G, g = np.vstack([G, a, -a]), np.concatenate([g, [a[0] @ x0 + w, -a[0] @ x0 + w]])
        expected = -linprog(-np.eye(1, n + 1, n).ravel(), A_ub=np.column_stack([G, np.ones(len(g))]), b_ub=g,
                            bounds=[(None, None)] * n + [(None, 1.0)], method="highs").fun
        assert expected == pytest.approx(w, rel=1e-6)
        for threshold in (tol.MIN_RADIUS, tol.COVERAGE):
            before = lp.exact
            centre, radius = chebyshev(lp, G, g, threshold=threshold)
            if expected < threshold / 4:               # the caller needs only the side of it
                assert radius < threshold / 2 and np.max(G @ centre - g) <= 1e-9
            else:
                assert radius == pytest.approx(expected, rel=1e-3)
                assert np.max(G @ centre - g) <= -radius * (1 - 1e-3)
            if w >= 2 * tol.MIN_RADIUS:
                fast += lp.exact == before
            elif threshold == tol.MIN_RADIUS:
                assert lp.exact == before + 1
            elif kernel == "kernel":
                assert lp.exact == before
    if kernel == "kernel":
        assert fast == 64


def test_a_sliver_point_off_its_rows_or_unbounded_by_its_multipliers_is_left_to_highs():
    # the ball LP of the slab |x_1| <= 1e-7 in the box, at its optimum (0, 0; 1e-7) with the slab's two
    # multipliers 1/2: fixed; the point moved off a row by 2e-3 r, or multipliers that bound the radius
    # only by 1.01 r, are not
    A = np.array([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, -1.0, 1.0], [0.0, 0.0, 1.0]])
    r = 1e-7
    b = np.array([r, r, 1.0, 1.0, 1.0])
    top, y, lam = A[-1], np.array([0.0, 0.0, r]), np.array([0.5, 0.5, 0.0, 0.0, 0.0])
    assert polytope_module._sliver(A, b, top, y, lam)
    assert not polytope_module._sliver(A, b, top, y + [2e-3 * r, 0.0, 0.0], lam)
    assert not polytope_module._sliver(A, b * [1.02, 1.0, 1.0, 1.0, 1.0], top, y, lam)
    assert not polytope_module._sliver(A, b / 100, top, y / 100, lam)     # below 2 MIN_RADIUS


def test_unique_rows_is_numpys_unique():
    """unique_rows (the vertex sets' de-duplication) returns np.unique(V, axis=0): the same rows in the
    same order, with repeated rows, coarse values that tie in leading columns, and signed zeros."""
    rng = np.random.default_rng(5)
    for trial in range(300):
        n, k = int(rng.integers(1, 9)), int(rng.integers(1, 40))
        V = rng.standard_normal((k, n))
        if trial % 2:
            V = np.round(V, 0)                                # ties in the leading columns
        V = np.vstack([V, V[rng.integers(0, k, 5)]])
        V[rng.integers(0, len(V))] *= -0.0 if trial % 5 == 0 else 1.0
        np.testing.assert_array_equal(unique_rows(V), np.unique(V, axis=0))


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_piece_minus_cuts_along_the_regions_facets_only(n):
    """A facet piece P minus a region R (piece_minus, the enumerator's point-wise cover): each point of
    P lies in R or in exactly one part (sampled away from the boundaries), and every part holds a
    ball. A box strictly inside P, with rows beside it that pass nowhere near P, leaves one part per
    box facet (2n); a region holding P leaves none, one that misses it leaves P whole."""
    rng = np.random.default_rng(90 + n)
    lp = LPCounter()
    for trial in range(12):
        A, b, _ = polytope(rng, 6, n)
        C, c, _ = polytope(rng, 6, n)
        C, c = C[:-2 * n], c[:-2 * n]                        # R: its random rows in |x| <= 0.8, so
        C, c = np.vstack([C, np.eye(n), -np.eye(n)]), np.concatenate([c, np.full(2 * n, 0.8)])   # P pokes out
        parts = piece_minus(lp, A, b, C, c)
        for G, g in parts:
            assert chebyshev(lp, G, g)[1] > 1e-9, trial
        x = rng.uniform(-1, 1, (20000, n))
        rows, offsets = np.vstack([A, C]), np.concatenate([b, c])
        x = x[(x @ A.T <= b).all(axis=1) & (np.abs(x @ rows.T - offsets) > 1e-9).all(axis=1)]
        in_region = (x @ C.T <= c).all(axis=1)
        in_parts = sum((x @ G.T <= g).all(axis=1).astype(int) for G, g in parts)
        assert len(x) > 100 and np.array_equal(in_region + in_parts, np.ones(len(x))), trial
    box = np.vstack([np.eye(n), -np.eye(n)])
    far = unit_rows(rng, 20, n)
    C, c = np.vstack([box, far]), np.concatenate([np.full(2 * n, 0.1), np.full(20, 3.0)])
    assert len(piece_minus(lp, box, np.ones(2 * n), C, c)) == 2 * n
    assert piece_minus(lp, box, np.ones(2 * n), box, np.full(2 * n, 2.0)) == []
    A, b = box, np.ones(2 * n)
    (same,) = piece_minus(lp, A, b, box, 0.1 + box @ np.full(n, -2.0))     # the box about (-2, ..., -2)
    assert same[0] is A and same[1] is b


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_kernel_facet_ball_matches_highs(n):
    """The kernel's radius of a facet piece {G_i x <= g_i, i != f; E x <= e} within G_f x = g_f, as the
    ratio test poses it: extra rows cutting the facet (some pieces empty, some thin), and rows
    parallel to the hyperplane (constant there). A radius it reports is HiGHS's; "empty" only where
    HiGHS finds none; it leaves few to the caller."""
    rng = np.random.default_rng(70 + n)
    left = 0
    for trial in range(60):
        G, g, x0 = polytope(rng, 6, n)
        f = trial % len(g)
        E = unit_rows(rng, 2, n)
        through = x0 + rng.uniform(-1, 1, n) * (0.5 if trial % 4 else 1e-3)
        e = E @ through + (rng.uniform(-0.2, 0.2, 2) if trial % 3 else 1e-10)
        if trial % 5 == 0:                                 # a row parallel to the hyperplane
            E, e = np.vstack([E, G[f]]), np.append(e, g[f] + (0.5 if trial % 2 else -0.5))
        status, radius = KERNEL.facet_ball(G, g, f, np.ascontiguousarray(E), e)
        others = np.arange(len(g)) != f
        expected = highs_radius(np.vstack([G[others], E]), np.concatenate([g[others], e]), G[f], g[f])
        if status == 2:
            left += 1
        elif status == 1:
            assert expected < 1e-9, trial
        elif radius >= 1e-6:
            assert radius == pytest.approx(expected, abs=1e-9), trial
        else:                                              # proved below MIN_RADIUS / 2
            assert radius < 0.5e-9 and expected < 1e-8, trial
    assert left <= 6


@pytest.mark.parametrize("method", ["kernel", "qhull", "python"])
@pytest.mark.parametrize("in_box", [False, True])
@pytest.mark.parametrize("n", [2, 4, pytest.param(6, marks=pytest.mark.slow), pytest.param(8, marks=pytest.mark.slow)])
def test_minimal_form_matches_highs(n, in_box, method, monkeypatch):
    """Redundant and weakly redundant rows (one through a vertex of the others): a row is kept
    exactly when some point of the others' polytope lies more than 1e-9 beyond it (the polytopes lie
    in the box, so the box's shortcut may be taken). Each way: the compiled kernel's LPs, and without
    it Qhull's facets (n <= 6) or DAQP's LPs."""
    if method != "kernel":
        monkeypatch.setattr(polytope_module, "KERNEL", None)
    if method == "python":
        monkeypatch.setattr(polytope_module, "QHULL_MAX_DIM", 0)
    rng = np.random.default_rng(20 + n)
    lp = LPCounter()
    for trial in range(20):
        G, g, x0 = polytope(rng, 4 * n, n)
        if trial % 4 == 0:            # a supporting hyperplane at a vertex only: weakly redundant
            vertex = linprog(-G[0], A_ub=G, b_ub=g, bounds=[(None, None)] * n, method="highs").x
            normal = G[np.abs(G @ vertex - g) < 1e-9].sum(axis=0)
            normal /= np.linalg.norm(normal)
            G, g = np.vstack([G, normal]), np.append(g, normal @ vertex)
        centre, radius = chebyshev(lp, G, g)
        kept = set(minimal_form(lp, G, g, centre, in_box=in_box).tolist())
        for i in range(len(g)):
            relaxed = g + np.eye(1, len(g), i).ravel()      # row i moved out by 1: bounded, same answer
            res = linprog(-G[i], A_ub=G, b_ub=relaxed, bounds=[(None, None)] * n, method="highs")
            facet = -res.fun > g[i] + 1e-9
            assert (i in kept) == facet, (trial, i, -res.fun - g[i])


def test_the_kernel_is_built():
    """This install compiled the LP kernel (the extension is optional so that empc installs without
    a C compiler; here it must not be missing silently)."""
    assert KERNEL is not None


@pytest.mark.parametrize("names", [("mpqp/native/lp.c", "mpqp/native/explore.c"), ("tree/native/tree.c",)])
def test_the_kernel_compiles_warning_free(tmp_path, names):
    # the enumerator's kernel and the tree's sweep
    package = Path(polytope_module.__file__).parent.parent
    sources = [str(package / name) for name in names]
    flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared"]
    subprocess.run([shutil.which("gcc") or "cc", *flags, f"-I{sysconfig.get_paths()['include']}", *sources,
                    "-o", str(tmp_path / "lp.so")], check=True)


@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_kernel_lp_matches_highs_and_certifies_its_optimum(n):
    """max c'x over random bounded polytopes from an interior point, some with many rows through one
    vertex (degenerate, where the simplex may cycle): the kernel's optimum is HiGHS's, its point is
    feasible and its multipliers (>= 0, on at most n rows) prove the bound, c = A'y, y'b = c'x."""
    rng = np.random.default_rng(60 + n)
    for trial in range(40):
        A, b, x0 = polytope(rng, 5 * n, n)
        if trial % 3 == 0:               # rows through the optimal vertex of a random direction
            vertex = linprog(-rng.standard_normal(n), A_ub=A, b_ub=b, bounds=[(None, None)] * n,
                             method="highs").x
            extra = unit_rows(rng, 2 * n, n)
            extra *= np.sign(extra @ (vertex - x0))[:, None]
            A, b = np.vstack([A, extra]), np.concatenate([b, extra @ vertex])
        c = rng.standard_normal(n)
        x = x0.copy()
        status, y = KERNEL.lp_max(np.ascontiguousarray(A), b, c, x)
        expected = -linprog(-c, A_ub=A, b_ub=b, bounds=[(None, None)] * n, method="highs").fun
        assert status == 0, trial
        assert c @ x == pytest.approx(expected, abs=1e-9)
        assert np.max(A @ x - b) <= 1e-9
        assert np.all(y >= 0) and np.count_nonzero(y) <= n
        np.testing.assert_allclose(A.T @ y, c, atol=1e-9)
        assert y @ b == pytest.approx(expected, abs=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("in_box", [False, True])
def test_minimal_form_of_many_rows_matches_highs(in_box):
    """1,300 rows in 3-D (the rays and the box test in blocks of 512 rows, as for a large Theta_f):
    with 300 random tangent planes of a ball (facets) and 1,000 rows beyond them (redundant), the rows
    kept are exactly those some point of the others' polytope lies more than 1e-9 beyond."""
    rng = np.random.default_rng(5)
    normals = unit_rows(rng, 1300, 3)
    G, g = normals, np.concatenate([np.full(300, 0.5), 0.5 + rng.uniform(0.05, 0.5, 1000)])
    lp = LPCounter()
    centre, _ = chebyshev(lp, G, g)
    kept = set(minimal_form(lp, G, g, centre, in_box=in_box).tolist())
    facets = 0
    for i in range(len(g)):
        relaxed = g + np.eye(1, len(g), i).ravel()
        res = linprog(-G[i], A_ub=G, b_ub=relaxed, bounds=[(None, None)] * 3, method="highs")
        facet = -res.fun > g[i] + 1e-9
        facets += facet
        assert (i in kept) == facet, (i, -res.fun - g[i])
    assert 100 < facets < 1300


@pytest.mark.parametrize("n", [1, 3, 6])
def test_rows_implied_in_the_box_are_redundant_by_the_margin(n):
    """Every row that _implied_in_box reports lies at least its margin inside the polytope of the
    other rows (an LP over them), and some rows are reported."""
    rng = np.random.default_rng(40 + n)
    reported = 0
    for trial in range(20):
        G, g, _ = polytope(rng, 6 * n, n)
        rows = np.arange(len(g))
        implied = _implied_in_box(G, g, rows, margin=1e-6)
        reported += implied.sum()
        for i in rows[implied]:
            others = rows != i
            res = linprog(-G[i], A_ub=G[others], b_ub=g[others], bounds=[(None, None)] * n, method="highs")
            assert -res.fun <= g[i] - 1e-6 + 1e-9, (trial, i)
    assert reported > 0


def test_close_pairs_match_a_kd_tree():
    rng = np.random.default_rng(3)
    for trial in range(100):
        m, n = int(rng.integers(2, 50)), int(rng.integers(1, 7))
        G = unit_rows(rng, m, n)
        k = int(rng.integers(0, m))
        near = G[rng.integers(0, m, k)] + rng.choice([0.0, 1e-10, 5e-10, 2e-9], (k, 1)) * rng.standard_normal((k, n))
        G = np.vstack([G, near / np.linalg.norm(near, axis=1)[:, None]])
        expected = set(map(tuple, cKDTree(G).query_pairs(1e-9, p=np.inf, output_type="ndarray").tolist()))
        assert set(map(tuple, _close_pairs(G, 1e-9).tolist())) == expected


def test_highs_model_is_not_the_callers_array():
    """HiGHS keeps its model between LPs on the same constraint matrix (only costs and bounds change);
    a caller that overwrites its array in place (the kernel's region buffers, reused for every region)
    and asks again must get the new LP solved, not the old one."""
    rng = np.random.default_rng(4)
    lp = LPCounter()
    A, b, c = rng.standard_normal((12, 3)), rng.uniform(0.5, 1.0, 12), rng.standard_normal(3)
    lp.solve(c, A, b, exact=True)
    A[:] = rng.standard_normal((12, 3))
    x = lp.solve(c, A, b, exact=True)
    reference = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * 3, method="highs")
    assert reference.status == 0 and np.max(A @ x - b) <= 1e-9
    assert c @ x == pytest.approx(reference.fun, abs=1e-9)


@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_kernel_balls_are_the_single_lps(n, monkeypatch):
    """LPCounter.balls (the tree's balls of parts in a cell, one kernel call) on random polytopes sharing
    common rows, some empty, touching (radius 0) or thin: where decided, the same centre and radius bitwise
    as the LP solved alone by the kernel from the same start, and HiGHS's radius; decided exactly where
    that LP ends at an optimum of radius at least doubt in magnitude, or with multipliers that prove the
    radius at most thin. Without the kernel nothing is decided."""
    rng = np.random.default_rng(80 + n)
    blocks, starts = [], []
    widths = [1e-9, -0.1, 3e-8, 0.0, 2e-10, -1e-9]
    for trial in range(36):
        A, b, x0 = polytope(rng, 4 * n, n)
        if trial % 3 == 2:                   # a slab of half-width w about x0
            a = unit_rows(rng, 1, n)
            w = widths[(trial // 3) % len(widths)]
            A, b = np.vstack([A, a, -a]), np.concatenate([b, [a[0] @ x0 + w, -a[0] @ x0 + w]])
        blocks.append((A, b))
        starts.append(x0)
    Gc, hc = unit_rows(rng, n, n), np.full(n, 2.0)
    G, h = np.vstack([A for A, _ in blocks]), np.concatenate([b for _, b in blocks])
    ends = np.cumsum([len(b) for _, b in blocks])
    span = np.stack([ends - [len(b) for _, b in blocks], ends], axis=1)
    T0 = np.array(starts)
    doubt, thin = 1e-7, 5e-10
    centres, radii, decided = LPCounter().balls(G, h, span, Gc, hc, T0, doubt, thin)
    certified = 0
    for k, ((A, b), t0) in enumerate(zip(blocks, starts)):
        A, b = np.vstack([A, Gc]), np.concatenate([b, hc])
        M = np.zeros((len(A) + 1, n + 1))
        M[:-1, :n], M[:-1, n], M[-1, n] = A, 1.0, 1.0
        rhs = np.append(b, 1.0)
        x = np.append(t0, min(1.0, np.min(b - A @ t0)))
        status, y = KERNEL.lp_max(M, rhs, M[-1].copy(), x)
        optimal = status == 0 and np.max(M @ x - rhs) <= 1e-8
        residual = np.abs(M.T @ y - M[-1]).sum()
        proof = optimal and abs(x[n]) < doubt and residual <= 1e-4 and y @ rhs + 100 * residual <= thin
        assert decided[k] == (optimal and abs(x[n]) >= doubt or proof), k
        certified += proof
        if decided[k]:
            assert centres[k].tobytes() == x[:n].tobytes() and radii[k] == x[n]
            exact = linprog(-M[-1], A_ub=M, b_ub=rhs, bounds=[(None, None)] * (n + 1), method="highs")
            assert radii[k] == pytest.approx(-exact.fun, abs=1e-9)
            assert not proof or -exact.fun <= thin + 1e-9
    assert 24 <= decided.sum() < len(decided) and np.any(radii[decided] < 0) and certified >= 2
    monkeypatch.setattr(polytope_module, "KERNEL", None)
    assert not LPCounter().balls(G, h, span, Gc, hc, T0, doubt, thin)[2].any()
