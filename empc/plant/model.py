"""Plant models: the discrete-time linear prediction model, and the nonlinear cart-pole.

The cart-pole is the one of Özgür, Özbek and Sarıgeçili (2022), eqs. 1-2, with the pole angle theta
measured from the downward vertical; the controller works with phi = theta - pi (0 = upright). Its
linearisation about the upright is their eq. 7.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from empc.spec import CARTPOLE_DEFAULTS, CARTPOLE_INPUTS, CARTPOLE_STATES  # noqa: F401 (re-exported)


@dataclass(frozen=True)
class LinearModel:
    """Discrete-time model x+ = A x + B u + Bd d, y = C x + D u + Dd d (d: the disturbance model)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Bd: np.ndarray          # (nx, nd)
    Dd: np.ndarray          # (ny, nd)
    sample_time: float
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    measured: tuple[int, ...]

    @property
    def nx(self) -> int:
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        return self.B.shape[1]

    @property
    def nd(self) -> int:
        return self.Bd.shape[1]


def cartpole_linearisation(parameters):
    """Continuous-time (A, B) about the upright, eq. 5/7 of Özgür et al. (2022).

    With p = I (M + m) + M m l^2: A[1] = [0, -(I + m l^2) b / p, m^2 g l^2 / p, 0],
    A[3] = [0, -m l b / p, m g l (M + m) / p, 0], B = [0, (I + m l^2) / p, 0, m l / p].
    """
    M, m, b, l, I, g = (float(parameters[k]) for k in
                        ("cart_mass", "pole_mass", "friction", "pole_length", "pole_inertia", "gravity"))
    p = I * (M + m) + M * m * l ** 2
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [0.0, -(I + m * l ** 2) * b / p, m ** 2 * g * l ** 2 / p, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.0, -m * l * b / p, m * g * l * (M + m) / p, 0.0]])
    B = np.array([[0.0], [(I + m * l ** 2) / p], [0.0], [m * l / p]])
    return A, B


def cartpole_derivative(state, force, parameters):
    """Nonlinear cart-pole, eqs. 1-2 of Özgür et al. (2022), in the controller's coordinates.

    state = (x, x_dot, phi, phi_dot) with phi = theta - pi. Eqs. 1-2 are linear in (x_ddot, theta_ddot):
    [[M + m, m l cos(theta)], [m l cos(theta), I + m l^2]] [x_ddot, theta_ddot]
        = [F - b x_dot + m l theta_dot^2 sin(theta), -m g l sin(theta)].
    """
    M, m, b, l, I, g = (float(parameters[k]) for k in
                        ("cart_mass", "pole_mass", "friction", "pole_length", "pole_inertia", "gravity"))
    x_dot, phi, phi_dot = state[1], state[2], state[3]
    theta = phi + np.pi
    c, s = np.cos(theta), np.sin(theta)
    mass = np.array([[M + m, m * l * c], [m * l * c, I + m * l ** 2]])
    rhs = np.array([force - b * x_dot + m * l * phi_dot ** 2 * s, -m * g * l * s])
    x_ddot, theta_ddot = np.linalg.solve(mass, rhs)
    return np.array([x_dot, x_ddot, phi_dot, theta_ddot])


def zero_order_hold(Ac, Bc, sample_time):
    """Exact discretisation with the input held over each sample: exp([[Ac, Bc], [0, 0]] Ts)."""
    nx, nu = Bc.shape
    block = np.zeros((nx + nu, nx + nu))
    block[:nx, :nx] = Ac
    block[:nx, nx:] = Bc
    phi = expm(block * sample_time)
    return phi[:nx, :nx], phi[:nx, nx:]


def plant_model(spec) -> LinearModel:
    """The discrete-time prediction model of a spec, with its disturbance model (docs/spec.md)."""
    plant = spec.plant
    if plant.model == "cartpole":
        Ac, Bc = cartpole_linearisation(plant.parameters)
        C, D = np.eye(4), np.zeros((4, 1))
        A, B = zero_order_hold(Ac, Bc, spec.sample_time)
    else:
        A, B = np.asarray(plant.A, float), np.asarray(plant.B, float)
        C, D = np.asarray(plant.C, float), np.asarray(plant.D, float)
        if plant.time == "continuous":
            A, B = zero_order_hold(A, B, spec.sample_time)
    ny = C.shape[0]
    if spec.disturbance == "input":
        Bd, Dd = B.copy(), D.copy()
    elif spec.disturbance == "output":
        Bd = np.zeros((A.shape[0], len(plant.measured)))
        Dd = np.zeros((ny, len(plant.measured)))
        Dd[list(plant.measured), range(len(plant.measured))] = 1.0
    else:
        Bd, Dd = np.zeros((A.shape[0], 0)), np.zeros((ny, 0))
    return LinearModel(A=A, B=B, C=C, D=D, Bd=Bd, Dd=Dd, sample_time=spec.sample_time,
                       states=plant.states, inputs=plant.inputs, outputs=plant.outputs,
                       measured=plant.measured)
