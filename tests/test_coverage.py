"""The exact coverage certificate: it certifies the partitions empc computes, degenerate ones included,
and finds the holes made by removing or shrinking a region, without trusting the neighbour lists."""

import dataclasses

import numpy as np
import pytest

from conftest import PROBLEMS, box_qp_in_2d, example, random_mpqp
from empc import build_mpqp, solve_mpqp
from empc.mpqp import Partition, solve_qp
from empc.mpqp.coverage import certify_coverage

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
