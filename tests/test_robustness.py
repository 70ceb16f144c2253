"""Ill-conditioned and degenerate mpQPs: the partition still matches the online QP, without holes
(sampled) and with region interiors that do not overlap."""

import json
from pathlib import Path

import numpy as np
import pytest

from empc import MPQP, build_mpqp, solve_mpqp
from empc.mpqp.coverage import certify_coverage
from empc.verify import sample_partition

from test_formulation import example


def overlap_fraction(partition, samples=3000, seed=3):
    """Fraction of random theta strictly inside more than one region."""
    problem = partition.problem
    rng = np.random.default_rng(seed)
    thetas = rng.uniform(problem.lb, problem.ub, (samples, problem.n_theta))
    return np.mean([np.count_nonzero(partition.violations(t) < -1e-9) > 1 for t in thetas])


def ill_conditioned(condition):
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    H = Q @ np.diag(np.logspace(0, -np.log10(condition), 4)) @ Q.T
    return MPQP(H, np.zeros(4), rng.standard_normal((4, 2)), np.vstack([np.eye(4), -np.eye(4)]), np.ones(8),
                np.zeros((8, 2)), -np.ones(2), np.ones(2))


def projection(A, b, box=2.0, scale=(1.0, 1.0)):
    """min 1/2 |z - S theta|^2 over A z <= b: the projection of S theta onto a polygon."""
    S = np.diag(scale)
    return MPQP(np.eye(2), np.zeros(2), -S, A, b, np.zeros((len(b), 2)), -box / np.diag(S), box / np.diag(S))


BOX = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])

PROBLEMS = {
    "cond(H) = 1e8": lambda: ill_conditioned(1e8),
    "near-parallel rows (1e-7)": lambda: projection(np.vstack([BOX, [[1.0, 1e-7], [1.0, 1.0]]]),
                                                    np.array([1, 1, 1, 1, 1, 1.5])),
    "parameters scaled 1e-3 and 1e3": lambda: projection(BOX, np.ones(4), scale=(1e-3, 1e3)),
    "nearly empty region (1e-6)": lambda: projection(np.vstack([BOX, [[1.0, 1.0]]]),
                                                     np.array([1, 1, 1, 1, 2 - 1e-6])),
    "weakly active everywhere": lambda: MPQP(np.eye(2), np.zeros(2), -np.eye(2), BOX, np.array([0, 1, 1, 1.0]),
                                             np.array([[1.0, 0], [0, 0], [0, 0], [0, 0]]), -np.ones(2),
                                             np.ones(2)),
    "cart-pole, N = 40, cond(H) ~ 8e7": lambda: build_mpqp(example("cartpole_2n",
                                                                   **{"mpc.prediction_horizon": 40})),
}


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_hard_problems_match_the_online_qp(name):
    partition = solve_mpqp(PROBLEMS[name]())
    report = sample_partition(partition, 1500)
    assert report["mismatches"] == 0, report
    assert report["max_error"] <= 1e-6, report
    assert partition.stats["unresolved_pieces"] == 0
    assert overlap_fraction(partition) < 1e-3


POP_FILE = Path(__file__).resolve().parent.parent / "benchmarks" / "data" / "pop_mpqp1.json"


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
