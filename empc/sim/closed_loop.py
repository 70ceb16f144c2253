"""Closed-loop simulation of a controller on the nonlinear cart-pole (docs/design.md, "Closed loop").

The plant is the cart-pole of Özgür, Özbek and Sarıgeçili (2022), eqs. 1-2
(:func:`empc.plant.model.cartpole_derivative`, in the controller's coordinates phi = theta - pi), integrated with
classical RK4 in :data:`SUBSTEPS` steps per sample, the force held over the sample (zero-order hold, as the
prediction model assumes). The controller sees only the measured outputs (cart position and pole angle) at
the sample instants, the angle reading with band-limited white noise of power :data:`NOISE_POWER` (sampled
at the controller's period Ts: a Gaussian sequence of standard deviation sqrt(power / Ts)). The scenarios
are those of the paper's Table 2: Sequence 1 ("step", 0.2 m at 1 s) and Sequence 2 ("oscillating",
+-0.15 m switching at 1, 6, 11, 16 s), 25 s each, optionally with a 1 N force disturbance on the cart
from 7 s.

Any object with ``step(y, r) -> u`` (and optionally ``reset()`` and a ``status`` attribute) is a controller:
the generated Python ``Controller``, the compiled C through :func:`empc.verify.generated.load_c`, or the online MPC of
:func:`online_controller`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from empc.sim.metrics import FALL_ANGLE, input_agreement, tracking_metrics, worst_step  # noqa: F401 (re-exported)
from empc.sim.scenarios import (  # noqa: F401
    DISTURBANCE_FORCE,
    DISTURBANCE_TIME,
    DURATION,
    NOISE_POWER,
    SAME_INSTANT,
    SCENARIOS,
    SimulationError,
    angle_noise_std,
    reference_at,
    reference_steps,
)

#: RK4 steps per sample; the force is held over the sample.
SUBSTEPS = 10


#: Status recorded when a controller does not report one.
NO_STATUS = -1


@dataclass
class Run:
    """One closed-loop run, sampled at the controller's period.

    Attributes
    ----------
    t : (n,) ndarray
        Sample times, s (0, Ts, ..., up to the end of the run or the last sample before the fall).
    reference : (n,) ndarray
        Position reference, m.
    position, angle : (n,) ndarray
        True cart position (m) and pole angle phi from the upright (rad) at the samples (not the noisy
        readings).
    u : (n,) ndarray
        The controller's force, N, held from t[k] to t[k] + Ts (without the disturbance).
    status : (n,) ndarray of int
        The controller's status after each step (0 inside Theta_f, 1 outside, 2 invalid input; -1 when the
        controller reports none).
    metrics : dict
        See :func:`tracking_metrics`.
    scenario : str
    disturbance, noise : bool
    seed : int
    fall_time : float or None
        When |phi| reached 90 degrees (the run ends at the sample before), None if the pendulum stayed up.
    label : str
    """

    t: np.ndarray
    reference: np.ndarray
    position: np.ndarray
    angle: np.ndarray
    u: np.ndarray
    status: np.ndarray
    metrics: dict
    scenario: str
    disturbance: bool
    noise: bool
    seed: int
    fall_time: float | None = None
    label: str = ""

    def to_json(self) -> dict:
        """The run as JSON data: the arrays as lists, the metrics, and how it was run."""
        return {"scenario": self.scenario, "disturbance": self.disturbance, "noise": self.noise,
                "seed": self.seed, "label": self.label, "fall_time": self.fall_time,
                "t": self.t.tolist(), "reference": self.reference.tolist(), "position": self.position.tolist(),
                "angle": self.angle.tolist(), "u": self.u.tolist(), "status": self.status.tolist(),
                "metrics": self.metrics}


# --------------------------------------------------------------------------------------------------
# The plant


def cartpole_parameters(spec) -> dict:
    """The physical parameters of a cart-pole spec (the simulated plant is the one the spec describes)."""
    if spec.plant.model != "cartpole":
        raise SimulationError(f"{spec.source or spec.name}: plant.model: the closed-loop simulation needs the "
                              f"'cartpole' plant, not '{spec.plant.model}'")
    return {k: float(v) for k, v in spec.plant.parameters.items()}


def rk4_step(state, force, parameters, dt):
    """One classical Runge-Kutta step of the nonlinear cart-pole with the force held."""
    from empc.plant.model import cartpole_derivative

    k1 = cartpole_derivative(state, force, parameters)
    k2 = cartpole_derivative(state + 0.5 * dt * k1, force, parameters)
    k3 = cartpole_derivative(state + 0.5 * dt * k2, force, parameters)
    k4 = cartpole_derivative(state + dt * k3, force, parameters)
    return state + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def plant_step(state, force, parameters, sample_time, substeps=SUBSTEPS):
    """The plant one sample ahead: ``substeps`` RK4 steps with the force held over the sample."""
    state = np.asarray(state, float)
    dt = sample_time / substeps
    for _ in range(substeps):
        state = rk4_step(state, float(force), parameters, dt)
    return state


# --------------------------------------------------------------------------------------------------
# Scenarios


# --------------------------------------------------------------------------------------------------
# Running


def simulate(controller, spec, scenario, disturbance=False, noise=False, seed=0, *, duration=DURATION,
             substeps=SUBSTEPS, label="") -> Run:
    """Run a controller in closed loop on the nonlinear cart-pole of ``spec``.

    Parameters
    ----------
    controller : object
        ``step(y, r) -> u`` with y = the measured outputs (spec order: position, angle) and r = the
        references; ``reset()`` is called first when present; ``status`` is read after each step when present.
    spec : Spec
        A cart-pole spec: the plant's parameters, the sample time, the measured outputs.
    scenario : {"step", "oscillating"}
        The paper's Sequence 1 or Sequence 2.
    disturbance : bool
        Add :data:`DISTURBANCE_FORCE` to the cart force from :data:`DISTURBANCE_TIME`.
    noise : bool
        Band-limited white noise of power :data:`NOISE_POWER` on the angle reading.
    seed : int
        Seed of the noise (``numpy.random.default_rng(seed)``).
    duration : float
        Length of the run, s.
    substeps : int
        RK4 steps per sample.
    label : str
        A name for tables and plots.

    Returns
    -------
    Run
        The run is cut at the sample before the pendulum falls (|phi| >= 90 degrees at any RK4 step); then
        ``fall_time`` is the time of that RK4 step.
    """
    steps = reference_steps(scenario)
    parameters = cartpole_parameters(spec)
    ts = float(spec.sample_time)
    outputs = spec.plant.outputs
    measured = [outputs[i] for i in spec.plant.measured]
    if len(spec.mpc.tracked) != 1 or outputs[spec.mpc.tracked[0]] != "position":
        raise SimulationError(f"{spec.source or spec.name}: mpc.references.tracked: the scenarios give a "
                              f"position reference; the spec must track exactly ['position']")
    state_index = [spec.plant.states.index(name) for name in measured]
    noise_index = measured.index("angle") if "angle" in measured else None
    rng = np.random.default_rng(seed)
    std = angle_noise_std(ts)
    n = int(round(duration / ts)) + 1
    dt = ts / substeps

    record = {key: [] for key in ("t", "reference", "position", "angle", "u", "status")}
    if hasattr(controller, "reset"):
        controller.reset()
    x = np.zeros(4)
    fall_time = None
    for k in range(n):
        t = k * ts
        r = reference_at(scenario, t, ts)
        y = x[state_index].copy()
        if noise and noise_index is not None:
            y[noise_index] += std * rng.standard_normal()
        u = np.asarray(controller.step(y.tolist(), [r]), float).reshape(-1)
        status = getattr(controller, "status", None)
        for key, value in (("t", t), ("reference", r), ("position", x[0]), ("angle", x[2]), ("u", u[0]),
                           ("status", NO_STATUS if status is None else int(status))):
            record[key].append(value)
        force = float(u[0]) + (DISTURBANCE_FORCE if disturbance and t >= DISTURBANCE_TIME - SAME_INSTANT * ts
                               else 0.0)
        if k == n - 1:
            break
        for j in range(substeps):
            x = rk4_step(x, force, parameters, dt)
            if not abs(x[2]) < FALL_ANGLE:          # also catches NaN
                fall_time = t + (j + 1) * dt
                break
        if fall_time is not None:
            break

    arrays = {key: np.array(value, dtype=int if key == "status" else float) for key, value in record.items()}
    metrics = tracking_metrics(arrays["t"], arrays["reference"], arrays["position"], arrays["angle"],
                               arrays["u"], steps, duration=duration, sample_time=ts,
                               disturbance_time=DISTURBANCE_TIME, fall_time=fall_time)
    return Run(**arrays, metrics=metrics, scenario=scenario, disturbance=bool(disturbance), noise=bool(noise),
               seed=int(seed), fall_time=fall_time, label=label)


# --------------------------------------------------------------------------------------------------
# Metrics


# --------------------------------------------------------------------------------------------------
# Controllers


class OnlineLaw:
    """The online MPC as a law ``theta -> (u, status)``: the QP of ``build_mpqp(spec)`` solved at each
    theta by :func:`empc.solve_qp`, u = its first input.

    Status 0 when the QP is feasible and theta lies in the spec's parameter box (where the explicit law
    is defined), 1 when theta is outside the box (the QP's u is still used) or the QP is infeasible (u = 0
    clipped to the input bounds).
    """

    def __init__(self, spec, problem=None):
        from empc.formulation import build_mpqp

        self.problem = build_mpqp(spec) if problem is None else problem
        self.u_rest = np.clip(np.zeros(spec.nu), spec.mpc.input_min, spec.mpc.input_max)

    def __call__(self, theta):
        from empc.mpqp import solve_qp

        z, status = solve_qp(self.problem, theta)
        if status != "optimal":
            return self.u_rest.copy(), 1
        inside = bool(np.all(theta >= self.problem.lb) and np.all(theta <= self.problem.ub))
        return self.problem.u0(z, theta), 0 if inside else 1


def online_controller(spec, problem=None):
    """The online MPC with the spec's Kalman filter: a :class:`empc.plant.estimator.ReferenceController`
    around :class:`OnlineLaw`."""
    from empc.plant.estimator import ReferenceController, kalman_filter

    return ReferenceController(kalman_filter(spec), OnlineLaw(spec, problem), spec.mpc.input_min,
                               spec.mpc.input_max, spec.mpc.uses_input_rate)


def spec_of_folder(folder):
    """The spec a generated controller folder was compiled from (from its manifest)."""
    from empc.codegen.manifest import spec_from_json
    from empc.codegen.output import read_manifest
    from empc.spec import spec_from_dict

    manifest = read_manifest(folder)
    return spec_from_dict(spec_from_json(manifest["spec"]), source=str(Path(folder) / "manifest.json"))


def python_controller(folder):
    """The generated Python ``Controller`` of a compiled folder."""
    from empc.codegen.output import read_manifest
    from empc.verify.check import import_generated

    manifest = read_manifest(folder)
    return import_generated(Path(folder) / f"{manifest['name']}.py").Controller()


def c_controller(folder, build_dir):
    """The generated C controller of a compiled folder, built into ``build_dir`` (which must outlive it)."""
    from empc.codegen.output import read_manifest
    from empc.verify.check import load_c

    return load_c(folder, build_dir, read_manifest(folder))


