"""empc.verify.online: the reference MPC solved online, checked against LQR and against its own constraints."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from empc.plant.model import plant_model
from empc.spec import spec_from_dict
from empc.verify.online import OnlineMPC, solve_online

EXAMPLE = tomllib.loads((Path(__file__).resolve().parent.parent / "examples" / "cartpole_2n.toml")
                        .read_text(encoding="utf-8"))
FEAS = 1e-8         # constraint and dynamics residuals of the returned trajectory


def cartpole(**mpc):
    """The cartpole_2n example with some [mpc] keys replaced (dotted keys below mpc allowed)."""
    data = copy.deepcopy(EXAMPLE)
    for path, value in mpc.items():
        *parents, last = path.split("__")
        table = data["mpc"]
        for key in parents:
            table = table.setdefault(key, {})
        table[last] = value
    return spec_from_dict(data)


def random_plant(seed, radius):
    """A discrete 3-state, 2-input plant with spectral radius ``radius``, C = I, D = 0."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((3, 3))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((3, 2))


@pytest.mark.parametrize("radius", [0.9, 1.3])
@pytest.mark.parametrize("prestabilise, Nu", [(False, 6), (True, 6), (True, 1)])
def test_unconstrained_with_dare_terminal_cost_is_lqr(radius, prestabilise, Nu):
    A, B = random_plant(seed=7, radius=radius)
    wy, wu = np.array([1.0, 0.5, 2.0]), np.array([0.3, 0.7])
    spec = spec_from_dict({
        "name": "lqr", "sample_time": 1.0,
        "plant": {"model": "linear", "time": "discrete", "A": A.tolist(), "B": B.tolist(),
                  "C": np.eye(3).tolist()},
        "mpc": {"prediction_horizon": 6, "control_horizon": Nu, "terminal_cost": "dare",
                "prestabilise": prestabilise,
                "weights": {"outputs": dict(zip(("y1", "y2", "y3"), wy.tolist())), "input": wu.tolist()}},
        "disturbance": {"model": "none"},
        "explicit": {"box": {"state": {"x1": 1.0, "x2": 1.0, "x3": 1.0}}}})
    Q, R = np.diag(wy ** 2), np.diag(wu ** 2)
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    mpc = OnlineMPC(spec)
    assert mpc.problem.is_dpp()
    for x in np.random.default_rng(3).uniform(-1, 1, (4, 3)):
        solution = mpc.solve(x)
        assert solution.status == "optimal"
        np.testing.assert_allclose(solution.u0, -K @ x, rtol=0, atol=1e-6)
        # x_N' P x_N + the stage costs from k = 1 (k = 0 output term is not in J): the LQR value.
        assert solution.cost == pytest.approx(x @ P @ x - x @ Q @ x, rel=1e-6)


def part(spec, theta, prefix):
    """The components of theta named prefix.*"""
    return np.array([t for t, name in zip(theta, spec.theta_names) if name.startswith(prefix + ".")])


def mpc_cost(spec, model, theta, solution):
    """J of docs/spec.md from the returned trajectory (terminal_cost = "none")."""
    mpc = spec.mpc
    r = np.zeros(model.C.shape[0])
    r[list(mpc.tracked)] = part(spec, theta, "r")
    du = np.diff(np.vstack([part(spec, theta, "u_prev"), solution.u]), axis=0)
    return (np.sum((mpc.output_weights * (solution.y[1:] - r)) ** 2)
            + np.sum((mpc.input_weights * solution.u) ** 2) + np.sum((mpc.input_rate_weights * du) ** 2)
            + (mpc.soft_weight * solution.eps) ** 2)


def test_constraints_hold_on_the_returned_trajectory():
    spec = cartpole(prediction_horizon=20, soft_weight=10.0, limits__input_rate=[-0.5, 0.3],
                    limits__outputs={"position": {"min": -0.1, "max": 0.05},
                                     "angle": {"min": -0.05, "max": 0.05, "soft": True}})
    model = plant_model(spec)
    theta = np.array([0.0, 0.0, 0.0, 0.2, 0.1, -1.0, 0.3])
    s = solve_online(spec, theta)
    assert s.status == "optimal"
    N, Nu = 20, 5
    assert s.u.shape == (N, 1) and s.x.shape == (N + 1, 4) and s.y.shape == (N + 1, 4)
    x, u, y, d = s.x, s.u, s.y, theta[4]
    np.testing.assert_allclose(x[0], theta[:4], atol=FEAS)
    np.testing.assert_allclose(x[1:], x[:-1] @ model.A.T + (u + d) @ model.B.T, atol=FEAS)
    np.testing.assert_allclose(y, x @ model.C.T + (np.vstack([u, u[-1:]]) + d) @ model.D.T, atol=FEAS)
    np.testing.assert_allclose(u[Nu:], np.repeat(u[Nu - 1:Nu], N - Nu, axis=0), atol=FEAS)
    du = np.diff(np.r_[theta[5], u[:, 0]])
    position, angle = y[1:, 0], y[1:, 2]
    # within the limits, and each limit reached (else this test would not test it)
    assert np.all(np.abs(u) <= 2 + FEAS) and np.min(u) == pytest.approx(-2, abs=FEAS)
    assert np.all((-0.5 - FEAS <= du) & (du <= 0.3 + FEAS))
    assert np.min(du) == pytest.approx(-0.5, abs=FEAS) and np.max(du) == pytest.approx(0.3, abs=FEAS)
    assert np.all((-0.1 - FEAS <= position) & (position <= 0.05 + FEAS))
    assert np.min(position) == pytest.approx(-0.1, abs=FEAS)
    assert s.eps > 1e-4 and np.all(np.abs(angle) <= 0.05 + s.eps + FEAS)
    assert np.max(np.abs(angle)) == pytest.approx(0.05 + s.eps, abs=FEAS)
    assert s.cost == pytest.approx(mpc_cost(spec, model, theta, s), rel=1e-9)


def test_outputs_and_limits_cover_k_1_to_N():
    """D != 0 (y_N uses u_{N-1}); a soft limit violated at k = 1 whatever the input sets eps."""
    spec = spec_from_dict({
        "name": "di", "sample_time": 0.1,
        "plant": {"model": "linear", "time": "discrete", "A": [[1.0, 0.1], [0.0, 1.0]],
                  "B": [[0.005], [0.1]], "C": [[1.0, 0.0], [0.0, 1.0]], "D": [[0.0], [0.5]],
                  "outputs": ["p", "q"]},
        "mpc": {"prediction_horizon": 8, "control_horizon": 3,
                "weights": {"outputs": {"p": 1.0, "q": 0.5}, "input": 0.1, "input_rate": 0.2},
                "references": {"tracked": ["p"]},
                "limits": {"input": [-2.0, 2.0],
                           "outputs": {"p": {"max": 0.1, "soft": True}, "q": {"min": -1.0, "max": 1.0}}}},
        "explicit": {"box": {"state": {"x1": 1.0, "x2": 1.0}, "disturbance": 1.0, "reference": {"p": 1.0}}}})
    model = plant_model(spec)
    theta = np.array([0.3, 0.0, 0.2, 0.4, -0.2])       # x = (0.3, 0), d, u_prev, r
    s = solve_online(spec, theta)
    assert s.status == "optimal"
    u_out = np.vstack([s.u, s.u[-1:]]) + theta[2]
    np.testing.assert_allclose(s.y, s.x @ model.C.T + u_out @ model.D.T, atol=FEAS)
    np.testing.assert_allclose(s.x[1:], s.x[:-1] @ model.A.T + (s.u + theta[2]) @ model.B.T, atol=FEAS)
    assert s.y[1, 0] - 0.1 == pytest.approx(s.eps, abs=FEAS) and s.eps > 0.1
    assert np.all(s.y[1:, 0] <= 0.1 + s.eps + FEAS) and np.all(np.abs(s.y[1:, 1]) <= 1 + FEAS)
    assert s.cost == pytest.approx(mpc_cost(spec, model, theta, s), rel=1e-9)


def test_example_solves_without_soft_limits():
    spec = cartpole()
    mpc = OnlineMPC(spec)
    rng = np.random.default_rng(0)
    box = spec.explicit
    for theta in box.theta_min + rng.random((5, spec.n_theta)) * (box.theta_max - box.theta_min):
        s = mpc.solve(theta)
        assert s.status == "optimal" and s.eps == 0.0
        assert np.all(np.abs(s.u) <= 2 + FEAS)
        assert s.cost == pytest.approx(mpc_cost(spec, mpc.model, theta, s), rel=1e-9)
    np.testing.assert_allclose(solve_online(spec, theta).u0, s.u[0], rtol=0, atol=1e-9)


def test_infeasible_hard_output_limit_is_a_status():
    spec = cartpole(limits__outputs={"position": {"max": 0.3}})
    mpc = OnlineMPC(spec)
    s = mpc.solve(np.array([0.45, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))     # already past the limit
    assert s.status == "infeasible"
    assert np.all(np.isnan(s.u)) and np.all(np.isnan(s.x)) and np.all(np.isnan(s.y))
    assert np.isnan(s.eps) and np.isnan(s.cost) and s.u.shape == (30, 1)
    assert mpc.solve(np.zeros(spec.n_theta)).status == "optimal"     # the problem is reusable


def test_prestabilised_equals_plain_when_Nu_is_N():
    plain = cartpole(prediction_horizon=10, control_horizon=10, terminal_cost="dare",
                     limits__input=[-1.0, 1.0])
    pre = cartpole(prediction_horizon=10, control_horizon=10, terminal_cost="dare",
                   limits__input=[-1.0, 1.0], prestabilise=True)
    saturated = 0
    for theta in ([0.1, 0.2, 0.05, 0.3, 0.2, 0.5, 0.3], [-0.3, 0.0, -0.02, 0.1, -0.5, -1.0, 0.2],
                  [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]):
        a, b = solve_online(plain, theta), solve_online(pre, theta)
        assert a.status == b.status == "optimal"
        np.testing.assert_allclose(a.u0, b.u0, rtol=0, atol=1e-6)
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-6)
        assert a.cost == pytest.approx(b.cost, rel=1e-7, abs=1e-9)
        saturated += np.any(np.abs(a.u) >= 1 - FEAS)
    assert saturated >= 1


def test_bad_theta_is_rejected():
    mpc = OnlineMPC(cartpole())
    with pytest.raises(ValueError, match="length 7"):
        mpc.solve(np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        mpc.solve(np.full(7, np.nan))
