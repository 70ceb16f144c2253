"""Ill-conditioned and degenerate mpQPs: the partition still matches the online QP, without holes
(sampled) and with region interiors that do not overlap."""

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import PROBLEMS
from empc import MPQP, solve_mpqp
from empc.mpqp.coverage import certify_coverage
from empc.verify.check import sample_partition


def overlap_fraction(partition, samples=3000, seed=3):
    """Fraction of random theta strictly inside more than one region."""
    problem = partition.problem
    rng = np.random.default_rng(seed)
    thetas = rng.uniform(problem.lb, problem.ub, (samples, problem.n_theta))
    return np.mean([np.count_nonzero(partition.violations(t) < -1e-9) > 1 for t in thetas])


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_hard_problems_match_the_online_qp(name):
    partition = solve_mpqp(PROBLEMS[name]())
    report = sample_partition(partition, 1500)
    assert report["mismatches"] == 0, report
    assert report["max_error"] <= 1e-6, report
    assert partition.stats["unresolved_pieces"] == 0
    assert overlap_fraction(partition) < 1e-3


POP_FILE = Path(__file__).resolve().parent.parent / "benchmarks" / "data" / "pop_mpqp1.json"


@pytest.mark.slow
@pytest.mark.parametrize("index", [12, 40])
def test_pop_problems_with_split_ratio_tests(index):
    """POP mpQP1 problems with more constraints than variables (34 and 39 rows on 7 and 6 variables):
    most entering constraints break LICQ, so facets are split by the dual ratio test among several
    exchanges. The partition matches the online QP and its coverage is certified."""
    p = json.loads(POP_FILE.read_text())["problems"][index]
    problem = MPQP(H=p["H"], f=p["f"], F=p["F"], A=p["A"], b=p["b"], B=p["B"], lb=p["lb"], ub=p["ub"])
    partition = solve_mpqp(problem)
    check = sample_partition(partition, 1000)
    assert check["feasible"] > 100 and check["mismatches"] == 0 and check["max_relative_error"] <= 1e-6, check
    assert certify_coverage(partition)["coverage"] == "certified"
