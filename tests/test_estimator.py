"""empc.plant.estimator: the steady-state Kalman filter on the disturbance-augmented plant, and the reference
controller loop."""

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from conftest import linear
from empc.errors import SpecError
from empc.plant.estimator import ReferenceController, augmented_model, kalman_filter
from empc.plant.model import plant_model
from empc.spec import spec_from_dict

EXAMPLE = tomllib.loads((Path(__file__).resolve().parent.parent / "examples" / "cartpole_2n.toml")
                        .read_text(encoding="utf-8"))


def converged_gain(A, C, Q, R, steps=20000):
    """The filter gain from the Riccati recursion of the prediction covariance, run to convergence."""
    P = Q.copy()
    for _ in range(steps):
        S = C @ P @ C.T + R
        gain = P @ C.T @ np.linalg.inv(S)
        P_next = A @ (P - gain @ C @ P) @ A.T + Q
        if np.max(np.abs(P_next - P)) < 1e-15 * max(1.0, np.max(np.abs(P))):
            P = P_next
            break
        P = P_next
    return P @ C.T @ np.linalg.inv(C @ P @ C.T + R), P


@pytest.mark.parametrize("spec", [spec_from_dict(EXAMPLE), linear(), linear(disturbance__model="output"),
                                  linear(disturbance__model="none", explicit__box__disturbance=None)],
                         ids=["cartpole", "linear-input", "linear-output", "linear-none"])
def test_gain_matches_the_covariance_recursion(spec):
    kf = kalman_filter(spec)
    A, B, C, D, Q, R = augmented_model(spec)
    L, P = converged_gain(A, C, Q, R)
    assert kf.L.shape == (spec.nx + spec.nd, len(spec.plant.measured))
    np.testing.assert_allclose(kf.L, L, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(kf.P, P, rtol=1e-7, atol=1e-12)
    assert np.max(np.abs(np.linalg.eigvals(kf.A - kf.A @ kf.L @ kf.C))) < 1.0


def test_augmented_model_layout():
    spec = linear()
    model = plant_model(spec)
    A, B, C, D, Q, R = augmented_model(spec)
    np.testing.assert_array_equal(A[:3, :3], model.A)
    np.testing.assert_array_equal(A[:3, 3:], model.B)              # input disturbance: Bd = B
    np.testing.assert_array_equal(A[3:], [[0.0, 0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(B, np.vstack([model.B, [[0.0]]]))
    np.testing.assert_array_equal(C, np.hstack([model.C, model.D]))
    np.testing.assert_array_equal(np.diag(Q), [1e-3, 1e-3, 1e-3, 1e-1])
    np.testing.assert_array_equal(np.diag(R), [1e-3, 2e-3])


@pytest.mark.parametrize("model", ["input", "output"])
def test_estimate_converges_offset_free(model):
    """A constant disturbance on a simulated linear plant: the estimate converges to (x, d)."""
    spec = linear(disturbance__model=model)
    kf = kalman_filter(spec)
    plant = plant_model(spec)
    d = np.array([0.3]) if model == "input" else np.array([0.2, -0.4])
    x = np.array([0.5, -0.2, 0.1])
    x_hat = np.zeros(kf.n_state)
    u_prev = np.zeros(1)
    for k in range(300):
        y = plant.C @ x + plant.D @ u_prev + plant.Dd @ d
        x_hat = kf.correct(x_hat, y, u_prev)
        u = np.array([0.5 * np.sin(0.1 * k)])
        x_hat = kf.predict(x_hat, u)
        x = plant.A @ x + plant.B @ u + plant.Bd @ d
        u_prev = u
    np.testing.assert_allclose(x_hat[:3], x, atol=1e-8)
    np.testing.assert_allclose(x_hat[3:], d, atol=1e-8)


def test_cartpole_disturbance_estimate_converges():
    """The example's unstable cart-pole, held by a simple state feedback on the true state, with a 1 N
    force on the cart: the filter's force estimate goes to 1 N."""
    spec = spec_from_dict(EXAMPLE)
    kf = kalman_filter(spec)
    plant = plant_model(spec)
    P = solve_discrete_are(plant.A, plant.B, np.eye(4), np.eye(1))
    K = np.linalg.solve(np.eye(1) + plant.B.T @ P @ plant.B, plant.B.T @ P @ plant.A)
    x, x_hat, u_prev, d = np.array([0.05, 0.0, 0.02, 0.0]), np.zeros(5), np.zeros(1), np.array([1.0])
    for _ in range(400):
        y = plant.C[[0, 2]] @ x
        x_hat = kf.correct(x_hat, y, u_prev)
        u = -K @ x
        x_hat = kf.predict(x_hat, u)
        x = plant.A @ x + plant.B @ (u + d)
        u_prev = u
    assert abs(x_hat[4] - 1.0) < 1e-6
    np.testing.assert_allclose(x_hat[:4], x, atol=1e-6)


def test_undetectable_unstable_mode_is_a_spec_error():
    spec = linear(plant__A=[[1.1, 0.0, 0.0], [0.0, 0.7, 0.1], [0.0, 0.0, 0.5]],
                  plant__C=[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], estimator__measurement_noise=1e-3)
    with pytest.raises(SpecError, match="not detectable") as info:
        kalman_filter(spec)
    assert info.value.key == "estimator"


def test_output_disturbance_on_an_integrator_is_not_detectable():
    """x+ = x + u, y = x + d: the state and the output disturbance cannot be told apart."""
    spec = linear(plant__A=[[1.0]], plant__B=[[1.0]], plant__C=[[1.0]],
                  disturbance__model="output", estimator__measurement_noise=1e-3,
                  explicit__box__state={"x1": 1.0})
    with pytest.raises(SpecError, match="estimator: .*not detectable"):
        kalman_filter(spec)


def test_reference_controller_forms_theta_and_keeps_u_prev():
    spec = linear()
    kf = kalman_filter(spec)
    seen = []

    def law(theta):
        seen.append(theta.copy())
        return np.array([5.0]), 0                   # clipped to the bound 1

    ctrl = ReferenceController(kf, law, spec.mpc.input_min, spec.mpc.input_max, spec.mpc.uses_input_rate)
    y1, y2, r = np.array([0.1, 0.2]), np.array([0.3, -0.1]), np.array([0.7])
    x = kf.correct(np.zeros(4), y1, np.zeros(1))
    u = ctrl.step(y1, r)
    np.testing.assert_array_equal(u, [1.0])
    np.testing.assert_allclose(seen[0], np.concatenate([x, [0.0], r]))
    x = kf.predict(x, u)
    np.testing.assert_allclose(ctrl.x, x)
    ctrl.step(y2, r)
    x = kf.correct(x, y2, u)
    np.testing.assert_allclose(seen[1], np.concatenate([x, [1.0], r]))
    # a non-finite measurement skips the correction, and reset() starts over
    before = ctrl.x.copy()
    ctrl.step(np.array([np.nan, 0.0]), r)
    np.testing.assert_allclose(seen[2][:4], before)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.x, np.zeros(4))
    np.testing.assert_array_equal(ctrl.u_prev, [0.0])
