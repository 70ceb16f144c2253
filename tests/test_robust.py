"""empc.papers.robust_lmi: the LMI MPCs of seed 001, their certificates, the lower bound, and ``empc robust``."""

import dataclasses
import json
import warnings

import numpy as np
import pytest

from empc.cli.main import main
from empc.papers.robust_lmi import (
    CONTROLLERS,
    MPDC,
    Nonlinearity,
    Problem,
    _cost_and_gradient,
    lipschitz_on_box,
    lower_bound,
    simulate,
)

Ap = np.array([[0.9, 0.8, 0.1], [-0.1, 0.7, 0.2], [-0.2, -0.4, -0.2]])
Bp = np.array([[0.0], [0.0], [1.0]])
Cp = np.array([[1.0, 0.0, 0.0]])
X0 = np.array([1.0, 2.0, 1.0])
TOLERANCE = 1e-6        # relative margin accepted as "holds"


def example(Lp, u_max=0.5):
    return Problem(Ap=Ap, Bp=Bp, Cp=Cp, Q=np.eye(3), R=np.eye(1), u_max=u_max, Lp=Lp)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)       # clarabel "inaccurate": the certificates judge
        yield


@pytest.fixture(scope="module")
def linear_runs():
    """c = 0, Lp = 0: the three controllers for 25 samples, and the 25-sample lower bound."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        runs = {name: simulate(name, example(0.0), Nonlinearity("paper", 0.0), X0, 25) for name in CONTROLLERS}
        return runs, lower_bound(example(0.0), Nonlinearity("paper", 0.0), X0, 25)


@pytest.mark.parametrize("name", ["mpdc", "state_feedback"])
@pytest.mark.parametrize("c, Lp", [(0.0, 0.0), (0.05, 0.05)])
def test_certificates_hold_at_every_sample(name, c, Lp):
    run = simulate(name, example(Lp), Nonlinearity("paper", c), X0, 12)
    assert run.status == "ok" and run.held == 0
    for k, cert in enumerate(run.certificates):
        assert cert.lyapunov >= -TOLERANCE, (k, cert)
        assert cert.input >= -TOLERANCE, (k, cert)
        assert cert.ellipsoid >= -TOLERANCE, (k, cert)
    assert np.abs(run.u).max() <= 0.5 * (1 + TOLERANCE)
    # The state-feedback LMI is the S-procedure itself: robust for every f with ||f(x)|| <= Lp ||x||.
    if name == "state_feedback":
        assert min(cert.robust for cert in run.certificates) >= -TOLERANCE


def test_mpdc_theorem1_is_not_a_robust_bound():
    """Theorem 1's (13) treats f as Lp xi; its decrease fails for some other f of Lipschitz constant Lp."""
    run = simulate("mpdc", example(0.1), Nonlinearity("paper", 0.1), X0, 3)
    assert min(cert.lyapunov for cert in run.certificates) >= -TOLERANCE
    assert min(cert.robust for cert in run.certificates) < -1e-3


def test_mpdc_with_the_s_procedure_is_robust():
    """lipschitz_term = "s-procedure": the decrease holds for every f with ||f(xp)|| <= Lp ||xp||, and the
    robust gamma0 is no smaller than the state feedback's on this example (docs/robust.md, 2.7)."""
    problem = dataclasses.replace(example(0.05), lipschitz_term="s-procedure")
    run = simulate("mpdc", problem, Nonlinearity("paper", 0.05), X0, 6)
    assert run.status == "ok" and run.held == 0
    for cert in run.certificates:       # 1e-5: the recovery is worse conditioned than with LMI 26
        assert min(cert.lyapunov, cert.robust, cert.input, cert.ellipsoid) >= -1e-5, cert
    feedback = simulate("state_feedback", example(0.05), Nonlinearity("paper", 0.05), X0, 1)
    assert run.gamma[0] >= feedback.gamma[0]


def test_printed_reading_leaves_the_ellipsoid(linear_runs):
    """V free in (25): the carried closed-loop state lies outside the true ellipsoid xi' P xi <= gamma."""
    runs, _ = linear_runs
    certificates = runs["mpdc_printed"].certificates
    assert min(cert.lyapunov for cert in certificates) >= -TOLERANCE
    assert min(cert.ellipsoid for cert in certificates) < -1.0


@pytest.mark.parametrize("name", ["state_feedback", "mpdc"])
def test_gamma_bounds_the_realised_cost_and_both_exceed_the_lower_bound(linear_runs, name):
    runs, bound = linear_runs
    run = runs[name]
    assert bound.local is None and bound.certified_samples == 25
    assert bound.value <= run.J0 * (1 + TOLERANCE)
    assert run.J0 <= run.gamma[0] * (1 + TOLERANCE)
    # gamma(k) bounds the cost to go from sample k as well, and does not increase (recursive feasibility).
    stage = np.einsum("ki,ij,kj->k", run.x[:-1], np.eye(3), run.x[:-1]) + run.u[:, 0] ** 2
    to_go = np.cumsum(stage[::-1])[::-1]
    assert np.all(to_go <= run.gamma * (1 + TOLERANCE))
    assert np.all(np.diff(run.gamma) <= TOLERANCE * run.gamma[:-1])
    assert np.all(run.realised >= -TOLERANCE)


def test_mpdc_factorisation_recovers_X_and_Y():
    """P / gamma = Pi2 Pi1^-1 has X as its (1,1) block and Y as that of its inverse (eqs. 33-35)."""
    controller = MPDC(example(0.05), printed=False)
    status, _, design, _, _ = controller.design(X0, np.zeros(3), first=True)
    assert status == "ok"
    v = {k: x.value for k, x in controller.sdps[True].variables.items()}
    s2 = X0 @ X0                        # the LMI was solved for x0 / ||x0||
    Pn = design.Pn * s2
    np.testing.assert_allclose(Pn[:3, :3], v["X"], rtol=1e-7, atol=1e-9 * np.abs(v["X"]).max())
    np.testing.assert_allclose(np.linalg.inv(Pn)[:3, :3], v["Y"], rtol=1e-6, atol=1e-8 * np.abs(v["Y"]).max())
    assert design.gamma == pytest.approx(s2 * float(v["gamma"]))


def test_infeasible_is_a_status():
    """The printed example (Lp = 0.5, |u| <= 0.5): the LMI problems are infeasible at x(0). Clarabel proves
    it for the state feedback's; on the MPDC's it may prove it or fail (with an AMD EPYC's OpenBLAS kernels
    it fails on the printed form's), and either ends the run as infeasible, saying which."""
    for name in CONTROLLERS:
        run = simulate(name, example(0.5), Nonlinearity("paper", 1.0), X0, 5)
        assert run.status == "infeasible"
        proved = run.message.startswith("sample 0: the LMI problem is infeasible")
        assert proved or (name != "state_feedback" and
                          run.message.startswith("sample 0: the LMI problem could not be solved")), run.message
        summary = run.summary()
        assert summary["J0"] is None and summary["gamma0"] is None and summary["max_abs_u"] is None


def test_adjoint_gradient_matches_finite_differences():
    p, f, N = example(0.1), Nonlinearity("paper", 1.0), 8
    u = np.random.default_rng(0).uniform(-0.5, 0.5, N)
    _, grad = _cost_and_gradient(u, p, f, X0, N)
    h = 1e-6
    numeric = [(_cost_and_gradient(u + h * e, p, f, X0, N)[0] - _cost_and_gradient(u - h * e, p, f, X0, N)[0])
               / (2 * h) for e in np.eye(N)]
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-6)


def test_nonlinear_bounds_bracket_the_optimum():
    p, f = example(0.1), Nonlinearity("paper", 0.1)
    run = simulate("state_feedback", p, f, X0, 20)
    bound = lower_bound(p, f, X0, 20, [run.u])
    assert bound.local is not None
    assert np.abs(bound.u).max() <= 0.5
    assert bound.value <= bound.local * (1 + TOLERANCE)
    assert bound.local <= run.J0 * (1 + TOLERANCE)


def test_printed_example_cannot_reach_table_1():
    """Any |u| <= 0.5 from x(0) = [1, 2, 1] on eq. 71: the first samples alone cost more than 60.12."""
    bound = lower_bound(example(0.5), Nonlinearity("paper", 1.0), X0, 10)
    assert bound.value > 80.1314
    # The bound is sound: no input sequence does better, e.g. the best local optimum or random ones.
    assert bound.value <= bound.local
    rng = np.random.default_rng(1)
    for _ in range(20):
        u = rng.uniform(-0.5, 0.5, 10)
        assert bound.value <= _cost_and_gradient(u, example(0.5), Nonlinearity("paper", 1.0), X0, 10)[0]


def test_lipschitz_constant_on_a_box():
    assert lipschitz_on_box(Nonlinearity("paper", 1.0), [-0.01] * 3, [0.01] * 3) == pytest.approx(0.5, rel=1e-3)
    assert lipschitz_on_box(Nonlinearity("tanh", 0.3), [-1.0] * 2, [1.0] * 2) == pytest.approx(0.3)
    assert lipschitz_on_box(Nonlinearity("paper", 0.0), [-1.0] * 3, [1.0] * 3) == 0.0


SPEC = """\
name = "tiny"

[plant]
A = [[0.9, 0.8, 0.1], [-0.1, 0.7, 0.2], [-0.2, -0.4, -0.2]]
B = [[0.0], [0.0], [1.0]]
C = [[1.0, 0.0, 0.0]]
nonlinearity = "paper"
scale = 0.0

[design]
lipschitz = 0.0
u_max = 0.5

[simulation]
x0 = [1.0, 2.0, 1.0]
steps = 6
"""


@pytest.mark.slow
def test_cli_json_schema_and_figures(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out.json"
    assert main(["robust", str(spec), "--json", str(out), "--plot", str(tmp_path / "fig")]) == 0
    data = json.loads(out.read_text())
    assert set(data) == {"lower_bound", "controllers"}
    assert set(data["controllers"]) == set(CONTROLLERS)
    for summary in data["controllers"].values():
        assert set(summary) == {"status", "gamma0", "J0", "max_abs_u", "median_solve_ms"}
        assert summary["status"] == "ok"
        assert data["lower_bound"] <= summary["J0"] * (1 + TOLERANCE)
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == ["gamma.png", "u.png", "x1.png", "x2.png",
                                                                      "x3.png"]
    assert "lower bound on J0" in capsys.readouterr().out


def test_cli_reports_infeasible(tmp_path, capsys):
    spec = tmp_path / "hard.toml"
    spec.write_text(SPEC.replace("scale = 0.0", "scale = 1.0").replace("lipschitz = 0.0", "lipschitz = 0.5"))
    out = tmp_path / "out.json"
    assert main(["robust", str(spec), "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert {s["status"] for s in data["controllers"].values()} == {"infeasible"}
    assert "sample 0: the LMI problem is infeasible" in capsys.readouterr().out


@pytest.mark.parametrize("change, key, problem", [
    (("lipschitz = 0.0", "lipschitz = 1.5"), "design.lipschitz", "must be < 1"),
    (("nonlinearity = \"paper\"", "nonlinearity = \"papr\""), "plant.nonlinearity", "did you mean 'paper'"),
    (("u_max = 0.5", "u_max = 0.5\nQ = [1.0, 2.0]"), "design.Q", "expected 3 entries"),
    (("steps = 6", "steps = 6\nstep = 3"), "simulation.step", "unknown key 'step'"),
    (("x0 = [1.0, 2.0, 1.0]", "x0 = [1.0, 2.0]"), "simulation.x0", "expected 3 entries"),
])
def test_cli_bad_spec_is_one_line_and_exit_2(tmp_path, capsys, change, key, problem):
    spec = tmp_path / "bad.toml"
    spec.write_text(SPEC.replace(*change))
    assert main(["robust", str(spec)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"empc: error: {spec}: {key}: ")
    assert problem in err


def test_cli_missing_file(tmp_path, capsys):
    assert main(["robust", str(tmp_path / "none.toml")]) == 2
    assert capsys.readouterr().err == f"empc: error: {tmp_path / 'none.toml'}: no such file\n"


def test_paper_spec_is_the_printed_example():
    from empc.papers.robust_lmi import load_robust_spec

    spec = load_robust_spec("examples/mpdc_paper.toml")
    assert spec.problem.Lp == 0.5 and spec.problem.u_max == 0.5 and spec.nonlinearity == Nonlinearity("paper", 1.0)
    np.testing.assert_array_equal(spec.problem.Ap, Ap)
    np.testing.assert_array_equal(spec.x0, X0)
    linear = load_robust_spec("examples/mpdc_linear.toml")
    assert linear.nonlinearity.is_zero and linear.problem.Lp == 0.05 and linear.steps == 50
    for a, b in zip(dataclasses.astuple(linear.problem)[:5], dataclasses.astuple(spec.problem)[:5]):
        np.testing.assert_array_equal(a, b)
