"""The exact coverage certificate: it certifies the partitions empc computes, degenerate ones included,
and finds the holes made by removing or shrinking a region, without trusting the neighbour lists."""

import dataclasses

import numpy as np
import pytest

from conftest import PROBLEMS, box_qp_in_2d, example, random_mpqp
from empc import build_mpqp, solve_mpqp
from empc.mpqp import MPQP, Partition, solve_qp
from empc.mpqp.coverage import certify_coverage
from empc.mpqp.partition import Ragged, Region

CASES = {
    **PROBLEMS,
    "random 4/10/3": lambda: random_mpqp(4, 10, 3, 2),
    "random 3/12/2": lambda: random_mpqp(3, 12, 2, 4),
    "partly feasible 3/10/3": lambda: random_mpqp(3, 10, 3, 7, partly_feasible=True),
    "duplicated rows": lambda: box_qp_in_2d(duplicate=True),
    "three rows through a point": lambda: box_qp_in_2d(extra_A=[[1.0, 1.0], [1.0, -1.0]], extra_b=[1.0, 1.0],
                                                       extra_B=[[0, 0], [0, 0]]),
    "parallel in z (LICQ fails)": lambda: box_qp_in_2d(extra_A=[[2.0, 0.0]], extra_b=[2.0], extra_B=[[0.0, 1.0]]),
    "cart-pole 1 N": lambda: build_mpqp(example("cartpole_1n")),
}


@pytest.fixture(scope="module")
def partitions():
    return {}


def solved(partitions, name):
    if name not in partitions:
        partitions[name] = solve_mpqp(CASES[name]())
    return partitions[name]


def without(partition, k):
    """The partition with region k removed (neighbour indices renumbered)."""
    def renumber(neighbours):
        return tuple(tuple(j - (j > k) for j in nb if j != k) for nb in neighbours)
    regions = [dataclasses.replace(r, neighbours=renumber(r.neighbours))
               for i, r in enumerate(partition.regions) if i != k]
    return Partition(partition.problem, regions, partition.feasible_set, partition.stats)


def assert_is_hole(partition, report):
    theta = np.array(report["point"])
    assert report["coverage"] == "hole", report
    assert partition.locate(theta) is None
    assert solve_qp(partition.problem, theta)[1] == "optimal"


@pytest.mark.parametrize("name", sorted(CASES))
def test_partitions_are_certified(partitions, name):
    report = certify_coverage(solved(partitions, name))
    assert report["coverage"] == "certified", report
    assert report["facets"] >= len(solved(partitions, name).regions)


@pytest.mark.parametrize("name", sorted(set(CASES) - {"weakly active everywhere"}))
def test_a_removed_region_is_a_hole(partitions, name):
    partition = solved(partitions, name)
    holed = without(partition, len(partition.regions) // 2)
    assert_is_hole(holed, certify_coverage(holed))


def test_a_thin_gap_is_a_hole(partitions):
    """One facet of an interior region pulled in by 1e-4: the sliver between it and its neighbour."""
    partition = solved(partitions, "random 4/10/3")
    k, f = next((i, f) for i, r in enumerate(partition.regions) for f, nb in enumerate(r.neighbours) if nb)
    r = partition.regions[k]
    e = r.e.copy()
    e[f] -= 1e-4 * np.max(partition.problem.ub - partition.problem.lb)
    regions = list(partition.regions)
    regions[k] = dataclasses.replace(r, e=e)
    shrunk = Partition(partition.problem, regions, partition.feasible_set, partition.stats)
    assert_is_hole(shrunk, certify_coverage(shrunk))


def test_the_neighbour_lists_are_not_trusted(partitions):
    """With every neighbour list emptied the certificate finds the regions beyond by itself."""
    partition = solved(partitions, "cart-pole 1 N")
    blind = Partition(partition.problem,
                      [dataclasses.replace(r, neighbours=tuple(() for _ in r.neighbours)) for r in partition.regions],
                      partition.feasible_set, partition.stats)
    assert certify_coverage(blind)["coverage"] == "certified"


def test_progress_is_reported(partitions):
    calls = []
    certify_coverage(solved(partitions, "random 3/12/2"), progress=lambda done, total: calls.append((done, total)))
    assert calls[-1][0] == calls[-1][1] == len(solved(partitions, "random 3/12/2").regions)


# --------------------------------------------------------------------------------------------------
# The fast path (C, in batch) against the thorough one (Python, every facet), on large partitions

def same_report(a, b):
    """Two certificates' reports agree: the verdict, and for a failure where and at which point."""
    assert a["coverage"] == b["coverage"], (a, b)
    if a["coverage"] != "certified":
        assert (a["region"], a["facet"], a["facets"]) == (b["region"], b["facet"], b["facets"]), (a, b)
        np.testing.assert_array_equal(a["point"], b["point"])


@pytest.fixture(scope="module")
def cartpole_nu(partitions):
    """examples/cartpole_2n.toml with control horizon Nu, solved (Nu = 6: 370 regions, Nu = 10: 1,615)."""
    def solve(Nu):
        key = f"cartpole_2n Nu={Nu}"
        if key not in partitions:
            partitions[key] = solve_mpqp(build_mpqp(example("cartpole_2n", **{"mpc.control_horizon": Nu})))
        return partitions[key]
    return solve


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_fast_and_thorough_paths_agree(partitions, name):
    partition = solved(partitions, name)
    same_report(certify_coverage(partition), certify_coverage(partition, thorough=True))
    holed = without(partition, len(partition.regions) // 3)
    same_report(certify_coverage(holed), certify_coverage(holed, thorough=True))


def test_the_fast_path_settles_the_facets_between_neighbours(cartpole_nu):
    """On cart-pole Nu = 10 every facet with a neighbour listed is covered by the C, no facet left to the
    Python, and with far fewer LPs than the thorough path solves."""
    from empc.mpqp import coverage, region_index
    from empc.mpqp.kernel import KERNEL
    if KERNEL is None:
        pytest.skip("no compiled kernel")
    partition = cartpole_nu(10)
    scaled = coverage._Scaled(partition)
    nb = partition.regions.neighbours
    owner = np.repeat(np.arange(len(partition.regions)), np.diff(partition.regions.offsets))
    rows = np.flatnonzero(~coverage._on_boundary(scaled))
    verdict, lps = coverage._fast(coverage._fast_arrays(scaled), rows, owner, None, 1)
    assert len(rows) > 10_000 and not verdict.any()
    assert lps.sum() < 3 * len(rows)
    # without the neighbour lists the C finds the regions beyond by point location, still all of them
    scaled.neighbours = Ragged.of([() for _ in range(len(nb))])
    verdict, lps = coverage._fast(coverage._fast_arrays(scaled), rows, owner, None, 1)
    assert not verdict.any()


def test_a_removed_region_is_a_hole_in_a_large_partition(cartpole_nu):
    """Regions of Chebyshev radius 1e-3 or more (scaled) taken out one at a time (a sliver's hole, as the
    last region's of radius 4e-7 on Theta_f's boundary, may be only 'undecided', as before)."""
    partition = cartpole_nu(10)
    wide = np.flatnonzero(partition.regions.radii >= 1e-3)
    for k in (wide[0], wide[len(wide) // 2], wide[-1], int(np.argmax(partition.regions.radii))):
        holed = without(partition, k)
        report = certify_coverage(holed)
        assert_is_hole(holed, report)
        # the hole lies across a facet of a neighbour of the removed region
        assert report["region"] in {j - (j > k) for nbs in partition.regions[k].neighbours for j in nbs}


def test_a_thin_gap_is_a_hole_in_a_large_partition(cartpole_nu):
    """A facet between two regions pulled in by 1e-6 (scaled): the C leaves it, the Python finds the sliver."""
    partition = cartpole_nu(10)
    k = len(partition.regions) // 2
    r = partition.regions[k]
    f = next(f for f, nb in enumerate(r.neighbours) if nb)
    scale = np.linalg.norm(r.E[f] * 0.5 * (partition.problem.ub - partition.problem.lb))
    e = r.e.copy()
    e[f] -= 1e-6 * scale
    regions = list(partition.regions)
    regions[k] = dataclasses.replace(r, e=e)
    shrunk = Partition(partition.problem, regions, partition.feasible_set, partition.stats)
    report = certify_coverage(shrunk)
    assert_is_hole(shrunk, report)
    same_report(report, certify_coverage(shrunk, jobs=2))


def test_any_number_of_jobs_gives_the_same_report(cartpole_nu):
    partition = cartpole_nu(10)
    one = certify_coverage(partition)
    assert one["coverage"] == "certified"
    assert certify_coverage(partition, jobs=2) == one
    holed = without(partition, 100)
    assert certify_coverage(holed, jobs=2) == certify_coverage(holed)


def test_cartpole_fast_and_thorough_agree(cartpole_nu):
    partition = cartpole_nu(6)
    fast, thorough = certify_coverage(partition), certify_coverage(partition, thorough=True)
    assert fast["coverage"] == thorough["coverage"] == "certified"
    assert fast["facets"] == thorough["facets"]
    holed = without(partition, 50)
    same_report(certify_coverage(holed), certify_coverage(holed, thorough=True))


@pytest.mark.slow
def test_cartpole_nu_10_fast_and_thorough_agree(cartpole_nu):
    partition = cartpole_nu(10)
    assert certify_coverage(partition)["coverage"] == certify_coverage(partition, thorough=True)["coverage"] \
        == "certified"
    holed = without(partition, 800)
    same_report(certify_coverage(holed), certify_coverage(holed, thorough=True))


def test_without_the_kernel_the_thorough_path_decides(partitions, monkeypatch):
    """No compiled kernel (empc installed without a C compiler): every facet by the Python, same reports."""
    from empc.mpqp import coverage
    partition = solved(partitions, "random 4/10/3")
    holed = without(partition, len(partition.regions) // 2)
    with_kernel = certify_coverage(partition), certify_coverage(holed)
    monkeypatch.setattr(coverage, "KERNEL", None)
    same_report(certify_coverage(partition), with_kernel[0])
    same_report(certify_coverage(holed), with_kernel[1])


def fan(sectors):
    """theta in [-1, 1]^3 (a QP feasible everywhere): the region theta_1 <= 0, and beyond its facet
    theta_1 = 0 a fan of ``sectors`` thin wedges around an axis, listed in a shuffled order. Each wedge's
    two sides, lines through the axis within the facet, cross the pieces the others leave."""
    p = MPQP(np.eye(1), np.zeros(1), np.zeros((1, 3)), [[1.0], [-1.0]], [1.0, 1.0], np.zeros((2, 3)),
             -np.ones(3), np.ones(3))
    box = [(s * np.eye(3)[i], 1.0) for i in range(3) for s in (1.0, -1.0)]
    axis = np.array([0.0, 0.13, -0.07])
    rng = np.random.default_rng(0)
    phi = 2 * np.pi * (np.arange(sectors) + 0.5 * rng.random(sectors)) / sectors

    def region(rows, neighbours, centre):
        return Region(np.array([r for r, _ in rows]), np.array([b for _, b in rows]), np.zeros((1, 3)),
                      np.zeros(1), (), tuple(neighbours), centre, 1e-3)

    regions = [region([(np.eye(3)[0], 0.0)] + box[1:], [tuple(rng.permutation(sectors) + 1)] + [()] * 5,
                      np.array([-0.5, 0.0, 0.0]))]
    for k in range(sectors):
        a, b = phi[k], phi[(k + 1) % sectors]
        left, right = np.array([0.0, np.sin(a), -np.cos(a)]), np.array([0.0, -np.sin(b), np.cos(b)])
        middle = 0.5 * (a + b) + (np.pi if b < a else 0.0)
        centre = np.array([0.5, *(axis[1:] + 0.05 * np.array([np.cos(middle), np.sin(middle)]))])
        regions.append(region([(-np.eye(3)[0], 0.0), (left, left @ axis), (right, right @ axis), box[0], *box[2:]],
                              [(0,), ((k - 1) % sectors + 1,), ((k + 1) % sectors + 1,)] + [()] * 5, centre))
    return Partition(p, regions, (np.array([r for r, _ in box]), np.ones(6)))


def test_a_facet_tiled_by_a_fan_of_thin_regions_is_certified_in_few_lps():
    """150 wedges beyond one facet: both paths certify it with a few LPs a facet (4,879 and 5,086 for
    1,206 facets; before neighbours that miss a piece were passed over, cutting by them sliced it:
    26,109 in the fast path, 15,091 in the thorough one), and find the hole a missing wedge leaves."""
    partition = fan(150)
    for thorough in (False, True):
        report = certify_coverage(partition, thorough=thorough)
        assert report["coverage"] == "certified", report
        assert report["lps"] < 8 * report["facets"], report
    holed = without(partition, 40)
    assert_is_hole(holed, certify_coverage(holed))
    same_report(certify_coverage(holed), certify_coverage(holed, thorough=True))


# --------------------------------------------------------------------------------------------------
# Regions at the tolerances' scale (pop_mpqp1_007, _061, _088)

def _region(rows, neighbours, centre):
    """A region of a constructed partition (law 0) from rows (normal, offset) and their neighbours."""
    n = len(centre)
    return Region(np.array([r for r, _ in rows], dtype=float), np.array([b for _, b in rows], dtype=float),
                  np.zeros((1, n)), np.zeros(1), (), tuple(neighbours), np.array(centre, dtype=float), 1e-3)


def theta_f_sliver(gap=0.0):
    """theta in [-1, 1]^2 with Theta_f = {theta_2 >= a - 3 theta_1}, a = -0.5 + 1.5e-7, as pop_mpqp1_088's
    facet: R = {theta_1 <= 0} reaches 3e-7 past Theta_f's boundary (by rounding), so a sliver of its facet
    theta_1 = 0 (half-length 1.5e-7) lies outside Theta_f while the points 1e-7 beyond it are inside. Beyond:
    R1 above theta_2 = a (listed), and R2 the wedge below it along Theta_f's boundary, from theta_1 = ``gap``
    on (0: no hole; R2 holds the points 1e-7 beyond the sliver, not the sliver)."""
    a = -0.5 + 1.5e-7
    p = MPQP(np.eye(1), np.zeros(1), np.zeros((1, 2)), [[1.0], [-1.0]], [-a, 0.0], [[3.0, 1.0], [0.0, 0.0]],
             -np.ones(2), np.ones(2))
    e1, e2, floor = np.eye(2)[0], np.eye(2)[1], np.array([-3.0, -1.0])
    regions = [_region([(e1, 0.0), (floor, -a + 3e-7), (-e1, 1.0), (e2, 1.0)], [(1,), (), (), ()], [-0.1, 0.5]),
               _region([(-e1, 0.0), (-e2, -a), (e1, 1.0), (e2, 1.0)], [(0,), (2,), (), ()], [0.5, 0.5]),
               _region([(-e1, -gap), (e2, a), (floor, -a), (e1, 1.0), (-e2, 1.0)], [(0,), (1,), (), (), ()],
                       [0.5, -0.7])]
    box = [(s * np.eye(2)[i], 1.0) for i in range(2) for s in (1.0, -1.0)]
    return Partition(p, regions, (np.array([r for r, _ in box] + [floor]), np.array([1.0] * 4 + [-a])))


def test_a_sliver_at_the_boundary_of_theta_f_is_covered_from_one_margin_beyond():
    """pop_mpqp1_088's facet: the sliver's points are infeasible, and the QP is feasible 1e-7 (tol.DEPTH)
    beyond them, where R2 holds them. The point looked at beyond is there, where the LP proved it feasible
    (before, at a quarter of the sliver's radius, infeasible: 'undecided'), and R2 taken relaxed by
    tol.COVER_OFFSET along the facet's normal covers the sliver (before, it left it whole: 'undecided')."""
    partition = theta_f_sliver()
    for thorough in (False, True):
        assert certify_coverage(partition, thorough=thorough)["coverage"] == "certified"


def test_a_gap_just_wider_than_the_margin_is_a_hole():
    """The same with R2 from theta_1 = 2e-7 on: a gap twice tol.COVER_OFFSET along the normal, inside
    Theta_f, is a hole (the online QP feasible there, no region holding it)."""
    holed = theta_f_sliver(gap=2e-7)
    report = certify_coverage(holed)
    assert_is_hole(holed, report)
    assert 0 < report["point"][0] < 2e-7
    same_report(report, certify_coverage(holed, thorough=True))


def comb(teeth):
    """theta in [-1, 1]^3 (feasible everywhere): R = {theta_1 <= 0}; beyond its facet theta_1 = 0, a band
    L = {theta_3 <= -0.05} and ``teeth`` columns above it, no neighbours listed. Each column is found first
    (it holds the pieces' centres) and cut, in its rows' order, leaves the part of its strip in L last."""
    I = np.eye(3)
    p = MPQP(np.eye(1), np.zeros(1), np.zeros((1, 3)), [[1.0], [-1.0]], [1.0, 1.0], np.zeros((2, 3)),
             -np.ones(3), np.ones(3))
    box = [(s * I[i], 1.0) for i in range(3) for s in (1.0, -1.0)]
    c, a = -0.05, np.linspace(-1, 1, teeth + 1)
    regions = [_region([(I[0], 0.0)] + box[1:], [()] * 6, [-0.5, 0, 0]),
               _region([(-I[0], 0.0), (I[2], c), box[0], box[2], box[3], box[5]], [()] * 6, [0.5, 0, (c - 1) / 2])]
    regions += [_region([(-I[0], 0.0), (I[1], a[k + 1]), (-I[1], -a[k]), (-I[2], -c), box[0], box[4]], [()] * 6,
                        [0.5, (a[k] + a[k + 1]) / 2, (c + 1) / 2]) for k in range(teeth)]
    return Partition(p, regions, (np.array([r for r, _ in box]), np.ones(6)))


def test_a_region_found_beyond_many_pieces_is_removed_from_them_at_once(monkeypatch):
    """pop_mpqp1_007's facet in small: the band L meets the pieces every column leaves. Found once, it is
    removed from every pending piece it meets (before: found again beyond each, 50 times here; on 007 one
    region 14,131 times, with no verdict after 50,000 pieces); the holes are still found."""
    from empc.mpqp import coverage
    from empc.mpqp.polytope import LPCounter
    partition = comb(50)
    found = []
    region_beyond = coverage._region_beyond
    monkeypatch.setattr(coverage, "_region_beyond", lambda *a: found.append(region_beyond(*a)) or found[-1])
    lp = LPCounter(warm=False)
    assert coverage._facet(coverage._Scaled(partition), lp, 0, 0) is None
    assert found.count(1) == 1 and len(found) == 51, found
    monkeypatch.undo()
    for thorough in (False, True):
        assert certify_coverage(partition, thorough=thorough)["coverage"] == "certified"
    for k in (1, 20):
        holed = without(partition, k)
        report = certify_coverage(holed)
        assert_is_hole(holed, report)
        same_report(report, certify_coverage(holed, thorough=True))


def test_the_point_location_index_gives_the_full_scan(cartpole_nu, monkeypatch):
    """The regions' boxes and the sorted scan of a large partition (here forced on a small one) locate
    the same regions in the same order as a scan of every region: the same reports, LP counts included."""
    from empc.mpqp import coverage, region_index
    from empc.mpqp.kernel import KERNEL
    if KERNEL is None:
        pytest.skip("no compiled kernel")
    partition = cartpole_nu(6)
    cases = [(partition, True), (without(partition, 92), False), (without(partition, 92), True),
             (without(partition, 178), True), (without(fan(60), 20), False)]
    scanned = [certify_coverage(p, thorough=t) for p, t in cases]
    assert [r["coverage"] for r in scanned] == ["certified", "hole", "hole", "undecided", "hole"]
    monkeypatch.setattr(region_index, "INDEX_MIN", 0)
    assert [certify_coverage(p, thorough=t) for p, t in cases] == scanned
    scaled = coverage._Scaled(partition)
    lo, hi = scaled.boxes()
    assert np.all(lo <= hi) and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    rng = np.random.default_rng(3)
    for t in rng.uniform(-1, 1, (200, partition.problem.n_theta)):
        held = [r for r in range(len(partition.regions)) if np.all(scaled.rows(r)[0] @ t - scaled.rows(r)[1] <= 1e-8)]
        assert sorted(scaled.containing(t)) == held
        assert all(np.all(lo[r] <= t) and np.all(t <= hi[r]) for r in held)
