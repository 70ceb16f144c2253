"""benchmarks/enumeration.py: the POP conversion, the per-tool child process, and PPOPT's form."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from empc import solve_qp

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("enumeration", ROOT / "benchmarks" / "enumeration.py")
enumeration = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(enumeration)

POP = [2, 19]   # two small POP mpQP1 problems (n_theta = 1, 29 and 5 regions)

@pytest.fixture(scope="module")
def pop():
    data = json.loads(enumeration.POP_FILE.read_text())["problems"]
    problems = [problem for _, problem in enumeration.pop_problems()]
    return [(data[i], problems[i]) for i in POP]


def test_pop_conversion_and_empc_child(pop):
    for raw, problem in pop:
        assert (problem.n_z, problem.n_constraints, problem.n_theta) == (raw["n_z"], raw["n_constraints"],
                                                                         raw["n_theta"])
        np.testing.assert_array_equal(problem.B, raw["B"])
        record = enumeration.run_one("empc", problem, timeout=10, samples=50)
        assert record["status"] == "done" and record["solved"], record


def test_ppopt_form_agrees_with_the_qp(pop):
    enumeration.import_ppopt()
    rng = np.random.default_rng(0)
    for _, problem in pop:
        program = enumeration.ppopt_program(problem)
        for theta in rng.uniform(problem.lb, problem.ub, size=(20, problem.n_theta)):
            z, status = solve_qp(problem, theta)
            ppopt = program.solve_theta(theta.reshape(-1, 1))
            assert (ppopt is not None) == (status == "optimal")
            if ppopt is not None:
                np.testing.assert_allclose(ppopt.sol.reshape(-1), z, atol=1e-6)
        record = enumeration.run_one("ppopt_geometric", problem, timeout=10, samples=50)
        assert record["status"] == "done" and record["solved"], record
        assert record["regions"] == enumeration.run_one("empc", problem, timeout=10, samples=50)["regions"]


def test_warm_up_problem_is_solved_by_both_tools():
    """Every timed enumeration follows one of the warm-up problem in the same child: both tools must
    solve it (9 regions, z = clip(-theta, -1, 1))."""
    enumeration.import_ppopt()
    problem = enumeration.warm_up_problem()
    partition = enumeration.enumerate_with("empc", problem)
    assert len(partition) == 9
    rng = np.random.default_rng(1)
    for theta in rng.uniform(-2, 2, (200, 2)):
        np.testing.assert_allclose(partition.evaluate(theta), np.clip(-theta, -1, 1), atol=1e-9)
    solution = enumeration.enumerate_with("ppopt_combinatorial_graph", problem)
    assert len(enumeration.ppopt_partition(problem, solution)) == 9
