"""empc.sim, empc.papers.cartpole_study and empc.cli.simulate: the closed loop on the nonlinear cart-pole."""

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from empc import load_spec
from empc.cli.simulate import add_simulate_commands
from empc.codegen.output import read_manifest
from empc.compiler import compile as compile_spec
from empc.plant.model import plant_model
from empc.sim.closed_loop import (
    DISTURBANCE_TIME,
    SimulationError,
    angle_noise_std,
    c_controller,
    cartpole_parameters,
    input_agreement,
    online_controller,
    plant_step,
    python_controller,
    reference_at,
    simulate,
    tracking_metrics,
)
from empc.spec import spec_from_dict

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
GENERATED = ROOT / "generated"

#: Explicit vs online inputs over a whole closed-loop run.
AGREEMENT = 1e-6


@pytest.fixture(scope="module")
def spec_2n():
    return load_spec(EXAMPLES / "cartpole_2n.toml")


@pytest.fixture(scope="module")
def spec_1n():
    return load_spec(EXAMPLES / "cartpole_1n.toml")


# --------------------------------------------------------------------------------------------------
# The plant


def test_upright_at_rest_is_an_equilibrium(spec_2n):
    x = plant_step(np.zeros(4), 0.0, cartpole_parameters(spec_2n), spec_2n.sample_time)
    assert np.max(np.abs(x)) < 1e-14          # sin(pi) = 1.2e-16: the upright is an equilibrium to rounding


def test_one_sample_map_linearises_to_the_zoh_of_eq7(spec_2n):
    """Central differences of the RK4 sample map at the upright equal plant_model's A and B (ZOH of eq. 7)."""
    model = plant_model(spec_2n)
    parameters, ts, h = cartpole_parameters(spec_2n), spec_2n.sample_time, 1e-6
    def step(x, u):
        return plant_step(x, u, parameters, ts)

    A = np.column_stack([(step(h * e, 0.0) - step(-h * e, 0.0)) / (2 * h) for e in np.eye(4)])
    B = (step(np.zeros(4), h) - step(np.zeros(4), -h)) / (2 * h)
    np.testing.assert_allclose(A, model.A, rtol=0, atol=1e-6)
    np.testing.assert_allclose(B, model.B[:, 0], rtol=0, atol=1e-6)


def test_pendulum_falls_without_control(spec_2n):
    """The upright is unstable: with no force, rounding (sin(pi) != 0) grows until the pole falls."""
    class Nothing:
        def step(self, y, r):
            return [0.0]

    run = simulate(Nothing(), spec_2n, "step")
    m = run.metrics
    assert not m["pendulum_up"] and m["pendulum"] == f"fell at t = {m['fall_time']:.2f} s"
    assert run.t[-1] < m["fall_time"] <= run.t[-1] + spec_2n.sample_time
    assert m["iae"] is None and m["steps"][0]["settling_5"] is None
    assert np.all(run.status == -1)          # the controller reports no status


# --------------------------------------------------------------------------------------------------
# Scenarios and metrics


def test_reference_sequences():
    assert [reference_at("step", t) for t in (0.0, 0.999, 1.0, 24.0)] == [0.0, 0.0, 0.2, 0.2]
    assert [reference_at("oscillating", t) for t in (0.5, 1.0, 6.0, 11.0, 16.0, 25.0)] == \
        [0.0, 0.15, -0.15, 0.15, -0.15, -0.15]
    with pytest.raises(SimulationError, match="unknown scenario 'ramp'"):
        reference_at("ramp", 0.0)


def test_noise_is_band_limited_white_noise_of_the_given_power():
    assert angle_noise_std(0.05) == pytest.approx(math.sqrt(1e-9 / 0.05))


def _first_order(tau, t0=1.0, size=0.2, dt=1e-3, duration=25.0):
    t = np.arange(0.0, duration + dt / 2, dt)
    y = np.where(t >= t0, size * (1.0 - np.exp(-(t - t0) / tau)), 0.0)
    reference = np.where(t >= t0, size, 0.0)
    return t, reference, y


def test_metrics_of_a_first_order_step_response():
    tau = 0.8
    t, reference, y = _first_order(tau)
    m = tracking_metrics(t, reference, y, np.zeros_like(t), 0.5 * np.ones_like(t), ((0.0, 0.0), (1.0, 0.2)),
                         duration=25.0, sample_time=1e-3)
    (step,) = m["steps"]
    assert step["rise_time"] == pytest.approx(tau * math.log(9.0), abs=1e-5)
    assert step["settling_2"] == pytest.approx(tau * math.log(50.0), abs=1e-5)
    assert step["settling_5"] == pytest.approx(tau * math.log(20.0), abs=1e-5)
    assert step["overshoot"] == 0.0 and step["undershoot"] == 0.0
    assert m["iae"] == pytest.approx(0.2 * tau, rel=1e-3)
    assert m["pendulum"] == "up" and m["max_abs_u"] == 0.5 and m["final_error"] < 1e-10


def test_metrics_overshoot_and_wrong_way_undershoot():
    t = np.linspace(0.0, 25.0, 2501)
    s = np.clip(t - 1.0, 0.0, None)
    y = 0.2 * (1.0 - np.exp(-s) * (np.cos(3 * s) + 2.0 * np.sin(3 * s))) * (t >= 1.0)   # dips, then overshoots
    m = tracking_metrics(t, np.where(t >= 1.0, 0.2, 0.0), y, 0 * t, 0 * t, ((0.0, 0.0), (1.0, 0.2)),
                         duration=25.0, sample_time=0.01)
    (step,) = m["steps"]
    dip = -np.min(y[t < 2.0]) / 0.2 * 100
    peak = (np.max(y) - 0.2) / 0.2 * 100
    assert dip > 1.0 and step["undershoot"] == pytest.approx(dip)
    assert peak > 1.0 and step["overshoot"] == pytest.approx(peak)


def test_metrics_after_a_fall_are_none():
    t, reference, y = _first_order(0.5, dt=0.05, duration=8.0)          # the run ends at the fall, 8.0 s
    m = tracking_metrics(t, reference, y, np.zeros_like(t), np.zeros_like(t), ((0.0, 0.0), (1.0, 0.2)),
                         duration=25.0, sample_time=0.05, fall_time=8.02)
    assert m["pendulum"] == "fell at t = 8.02 s" and not m["pendulum_up"] and m["fall_time"] == 8.02
    assert m["iae"] is None and m["final_error"] is None and m["disturbance_peak"] is None
    (step,) = m["steps"]
    assert step["rise_time"] == pytest.approx(0.5 * math.log(9.0), abs=0.01)    # complete before the fall
    assert step["settling_2"] is None and step["settling_5"] is None and step["overshoot"] is None


def test_simulate_needs_the_cartpole():
    spec = spec_from_dict({
        "name": "lin", "sample_time": 0.1,
        "plant": {"model": "linear", "time": "discrete", "A": [[0.9]], "B": [[1.0]], "C": [[1.0]]},
        "mpc": {"prediction_horizon": 3, "control_horizon": 1, "weights": {"outputs": {"y1": 1.0}},
                "references": {"tracked": ["y1"]}, "limits": {"input": [-1.0, 1.0]}},
        "disturbance": {"model": "none"},
        "explicit": {"box": {"state": {"x1": 1.0}, "reference": {"y1": 1.0}}}})
    with pytest.raises(SimulationError, match="plant.model: the closed-loop simulation needs the 'cartpole'"):
        simulate(online_controller(spec), spec, "step")


# --------------------------------------------------------------------------------------------------
# Explicit (Python, C) against the online MPC, and the paper's acceptance


@pytest.fixture(scope="module")
def c_2n(tmp_path_factory):
    return c_controller(GENERATED / "cartpole_2n", tmp_path_factory.mktemp("build"))


@pytest.mark.slow
@pytest.mark.parametrize("disturbance_and_noise", [False, True], ids=["clean", "disturbance+noise"])
def test_explicit_and_online_inputs_agree_over_a_run(spec_2n, c_2n, disturbance_and_noise):
    on = disturbance_and_noise
    online = simulate(online_controller(spec_2n), spec_2n, "step", on, on, seed=3)
    for controller in (python_controller(GENERATED / "cartpole_2n"), c_2n):
        run = simulate(controller, spec_2n, "step", on, on, seed=3)
        agreement = input_agreement(run, online)
        assert agreement["samples"] == agreement["samples_inside"] == len(online.t) == 501
        assert agreement["max_du"] <= AGREEMENT
        assert np.all(run.status == 0) and np.all(online.status == 0)
        np.testing.assert_allclose(run.position, online.position, rtol=0, atol=1e-8)


def test_noise_is_seeded(spec_2n):
    controller = python_controller(GENERATED / "cartpole_2n")
    a, b, c = (simulate(controller, spec_2n, "step", False, True, seed=s, duration=5.0) for s in (1, 1, 2))
    assert np.array_equal(a.u, b.u) and not np.array_equal(a.u, c.u)


def test_acceptance_2n_step_clean(spec_2n):
    """Paper, Figure 3: +-2 N tracks the 0.2 m step within about 4 s with slight overshoot at most."""
    m = simulate(python_controller(GENERATED / "cartpole_2n"), spec_2n, "step").metrics
    (step,) = m["steps"]
    assert m["pendulum_up"]
    assert step["settling_5"] <= 5.0
    assert step["overshoot"] <= 5.0
    assert m["iae"] <= 0.45
    assert m["max_abs_u"] <= 2.0


def test_acceptance_1n_step_clean(spec_1n):
    run = simulate(python_controller(GENERATED / "cartpole_1n"), spec_1n, "step")
    assert run.metrics["pendulum_up"]
    assert np.max(np.abs(run.u)) <= 1.0


def test_acceptance_1n_step_fails_with_the_disturbance(spec_1n):
    """Paper, Figure 3: with +-1 N the controller cannot reject the 1 N disturbance."""
    run = simulate(python_controller(GENERATED / "cartpole_1n"), spec_1n, "step", True, True, seed=0)
    m = run.metrics
    after = run.t >= 10.0
    failed = (not m["pendulum_up"]) or np.max(np.abs(run.position[after] - run.reference[after])) > 0.05
    assert failed
    if not m["pendulum_up"]:
        assert m["pendulum"].startswith("fell at t = ") and m["fall_time"] > DISTURBANCE_TIME
        assert m["iae"] is None and m["final_error"] is None and m["steps"][0]["settling_5"] is None


# --------------------------------------------------------------------------------------------------
# The free example and the command line


def test_free_example_is_one_region_and_fast(tmp_path):
    spec = load_spec(EXAMPLES / "cartpole_free.toml")
    assert np.all(np.isinf(spec.mpc.input_min)) and np.all(np.isinf(spec.mpc.input_max))
    folder = compile_spec(spec, tmp_path)
    manifest = read_manifest(folder)
    assert manifest["name"] == "cartpole_free" and manifest["regions"] == 1
    u_prev = [t for t in manifest["theta"] if t["name"] == "u_prev.force"]
    assert u_prev == [{"name": "u_prev.force", "min": -5.0, "max": 5.0}]
    run = simulate(python_controller(folder), spec, "step")
    online = simulate(online_controller(spec), spec, "step")
    assert run.metrics["pendulum_up"] and input_agreement(run, online)["max_du"] <= AGREEMENT


def _cli(argv):
    parser = argparse.ArgumentParser(prog="empc")
    add_simulate_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.run(args)


def test_cli_simulate_writes_json(tmp_path, capsys):
    out = tmp_path / "run.json"
    assert _cli(["simulate", str(GENERATED / "cartpole_1n"), "--scenario", "step", "--disturbance", "--noise",
                 "--seed", "0", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "pendulum fell at t = " in printed
    data = json.loads(out.read_text())
    assert {"t", "reference", "position", "angle", "u", "status", "metrics"} <= set(data)
    assert len(data["t"]) == len(data["u"]) == len(data["status"]) and data["metrics"]["iae"] is None
    assert data["controller"] == "python" and data["scenario"] == "step" and data["disturbance"]


def test_cli_simulate_online_from_a_spec(capsys):
    assert _cli(["simulate", str(EXAMPLES / "cartpole_2n.toml"), "--scenario", "step",
                 "--controller", "online"]) == 0
    assert "pendulum up" in capsys.readouterr().out


def test_cli_simulate_rejects_a_missing_target(tmp_path):
    with pytest.raises(SimulationError, match="no such spec file or controller folder"):
        _cli(["simulate", str(tmp_path / "nothing"), "--scenario", "step"])


def test_cli_simulate_plot(tmp_path):
    out = tmp_path / "run.png"
    assert _cli(["simulate", str(GENERATED / "cartpole_2n"), "--scenario", "oscillating", "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_study_matrix(tmp_path, capsys):
    """The paper's full matrix: every explicit run (Python and C) gives the online MPC's inputs over the
    whole run, and the paper's qualitative results hold (issue 4's acceptance)."""
    assert _cli(["study", "-o", str(tmp_path)]) == 0
    assert "| sequence |" in capsys.readouterr().out
    for name in ("study.md", "study.csv", "study_step.png", "study_oscillating.png"):
        assert (tmp_path / name).stat().st_size > 0
    rows = list(csv.DictReader((tmp_path / "study.csv").open()))
    assert len(rows) == 2 * 3 * 2 * 3
    explicit = [r for r in rows if r["controller"] != "online"]
    assert all(float(r["max_du"]) <= AGREEMENT for r in explicit)
    by = {(r["sequence"], r["limit"], r["conditions"]): r for r in rows if r["controller"] == "python"}
    for limit in ("none", "±2 N"):
        for conditions in ("clean", "disturbance + noise"):
            run = by["step", limit, conditions]
            assert run["pendulum"] == "up" and float(run["max_angle_deg"]) < 3.0
            assert float(run["settling_5"]) <= 5.0 and float(run["overshoot"]) <= 5.0
            assert float(run["iae"]) <= 0.45
            if conditions != "clean":
                assert float(run["disturbance_peak"]) < 0.01 and float(run["final_error"]) < 0.001
    for limit, conditions in (("none", "clean"), ("none", "disturbance + noise"), ("±2 N", "clean")):
        run = by["oscillating", limit, conditions]
        assert run["pendulum"] == "up"
        assert float(run["settling_5"]) <= 5.0 and float(run["overshoot"]) <= 5.0
    run = by["step", "±1 N", "clean"]
    assert run["pendulum"] == "up" and float(run["max_abs_u"]) <= 1.0 + 1e-12
    assert by["step", "±1 N", "disturbance + noise"]["pendulum"].startswith("fell at t = ")
