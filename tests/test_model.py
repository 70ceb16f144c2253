"""empc.plant.model: the cart-pole linearisation, zero-order hold and the disturbance models."""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from empc.plant.model import (
    CARTPOLE_DEFAULTS,
    cartpole_derivative,
    cartpole_linearisation,
    plant_model,
    zero_order_hold,
)
from empc.spec import spec_from_dict


def test_cartpole_linearisation_is_eq_7():
    A, B = cartpole_linearisation(CARTPOLE_DEFAULTS)
    np.testing.assert_array_equal(A, [[0, 1, 0, 0], [0, -10, 9.81, 0], [0, 0, 0, 1], [0, -20, 39.24, 0]])
    np.testing.assert_array_equal(B, [[0], [1], [0], [2]])


@pytest.mark.parametrize("parameters", [
    CARTPOLE_DEFAULTS,
    {"cart_mass": 0.7, "pole_mass": 0.3, "friction": 2.5, "pole_length": 0.4, "pole_inertia": 0.02,
     "gravity": 9.81}])
def test_linearisation_is_the_jacobian_at_the_upright(parameters):
    """Central differences of the nonlinear model about x = 0, F = 0 (the upright is an equilibrium)."""
    h = 1e-6
    np.testing.assert_allclose(cartpole_derivative(np.zeros(4), 0.0, parameters), 0.0, atol=1e-12)
    A = np.column_stack([(cartpole_derivative(h * e, 0.0, parameters)
                          - cartpole_derivative(-h * e, 0.0, parameters)) / (2 * h) for e in np.eye(4)])
    x0 = np.zeros(4)
    B = (cartpole_derivative(x0, h, parameters) - cartpole_derivative(x0, -h, parameters)) / (2 * h)
    A_lin, B_lin = cartpole_linearisation(parameters)
    np.testing.assert_allclose(A, A_lin, rtol=0, atol=1e-6)
    np.testing.assert_allclose(B, B_lin[:, 0], rtol=0, atol=1e-6)


def test_zero_order_hold_matches_scipy():
    rng = np.random.default_rng(1)
    for nx, nu, Ts in ((1, 1, 0.3), (3, 2, 0.05), (5, 1, 1.0)):
        Ac, Bc = rng.standard_normal((nx, nx)), rng.standard_normal((nx, nu))
        A, B = zero_order_hold(Ac, Bc, Ts)
        A_ref, B_ref, *_ = cont2discrete((Ac, Bc, np.eye(nx), np.zeros((nx, nu))), Ts, method="zoh")
        np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(B, B_ref, rtol=1e-12, atol=1e-13)


def _plant(disturbance):
    """Discrete 2-state, 2-input, 3-output plant with D != 0, measuring outputs y3 and y1."""
    return spec_from_dict({
        "name": "p", "sample_time": 0.1,
        "plant": {"model": "linear", "time": "discrete", "A": [[0.9, 0.1], [0.0, 0.8]],
                  "B": [[1.0, 0.0], [0.5, 2.0]], "C": [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]],
                  "D": [[0.0, 0.1], [0.0, 0.0], [0.3, 0.0]], "measured": ["y3", "y1"]},
        "mpc": {"weights": {"outputs": {"y1": 1.0}, "input": 1.0}},
        "disturbance": {"model": disturbance},
        "explicit": {"box": {"state": {"x1": 1.0, "x2": 1.0}} | ({} if disturbance == "none"
                                                                 else {"disturbance": 1.0})}})


def test_input_disturbance_enters_like_the_input():
    model = plant_model(_plant("input"))
    np.testing.assert_array_equal(model.Bd, model.B)
    np.testing.assert_array_equal(model.Dd, model.D)
    assert model.nd == 2


def test_output_disturbance_adds_to_each_measured_output():
    model = plant_model(_plant("output"))
    np.testing.assert_array_equal(model.Bd, np.zeros((2, 2)))
    np.testing.assert_array_equal(model.Dd, [[0, 1], [0, 0], [1, 0]])     # d = (d.y3, d.y1)
    assert model.measured == (2, 0)


def test_no_disturbance():
    model = plant_model(_plant("none"))
    assert model.Bd.shape == (2, 0) and model.Dd.shape == (3, 0) and model.nd == 0


def test_cartpole_plant_model():
    spec = spec_from_dict({"name": "cp", "sample_time": 0.05, "plant": {},
                           "explicit": {"box": {"state": {"position": 1, "velocity": 1, "angle": 1,
                                                          "angle_rate": 1}, "disturbance": 1}}})
    model = plant_model(spec)
    A, B = zero_order_hold(*cartpole_linearisation(CARTPOLE_DEFAULTS), 0.05)
    np.testing.assert_array_equal(model.A, A)
    np.testing.assert_array_equal(model.B, B)
    np.testing.assert_array_equal(model.C, np.eye(4))
    np.testing.assert_array_equal(model.D, np.zeros((4, 1)))
    np.testing.assert_array_equal(model.Bd, B)
    assert model.measured == (0, 2) and model.sample_time == 0.05
