"""empc.spec: loading, defaults and validation of controller specs (docs/spec.md)."""

import copy
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from empc.cli.main import main
from empc.errors import SpecError
from empc.plant.model import CARTPOLE_DEFAULTS, plant_model, zero_order_hold
from empc.spec import load_spec, spec_from_dict

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
DELETE = object()


def cartpole(**changes):
    """A small valid cart-pole spec, with ``changes`` = {dotted key: value or DELETE} applied."""
    data = {"name": "cp", "sample_time": 0.05, "plant": {"model": "cartpole"},
            "mpc": {"prediction_horizon": 30, "control_horizon": 5,
                    "weights": {"outputs": {"position": 0.75, "velocity": 0.7, "angle": 1.0},
                                "input_rate": 0.02},
                    "references": {"tracked": ["position"]},
                    "limits": {"input": [-2.0, 2.0]}},
            "explicit": {"box": {"state": {"position": 0.5, "velocity": 1.0, "angle": 0.35,
                                           "angle_rate": 3.0},
                                 "disturbance": 2.0, "reference": {"position": 0.3}}}}
    return changed(data, changes)


def linear(**changes):
    data = {"name": "lin", "sample_time": 0.1,
            "plant": {"model": "linear", "A": [[0.0, 1.0], [-2.0, -3.0]], "B": [[0.0], [1.0]],
                      "C": [[1.0, 0.0]]},
            "mpc": {"weights": {"outputs": {"y1": 1.0}, "input": 0.1}},
            "explicit": {"box": {"state": {"x1": 1.0, "x2": 1.0}, "disturbance": 0.5}}}
    return changed(data, changes)


def changed(data, changes):
    data = copy.deepcopy(data)
    for path, value in changes.items():
        *parents, last = path.split(".")
        table = data
        for key in parents:
            table = table.setdefault(key, {})
        if value is DELETE:
            del table[last]
        else:
            table[last] = value
    return data


def test_examples_load():
    for name, limit in (("cartpole_2n", 2.0), ("cartpole_1n", 1.0)):
        path = EXAMPLES / f"{name}.toml"
        spec = load_spec(path)
        assert spec.name == name and spec.sample_time == 0.05
        assert spec.source == str(path)
        assert spec.raw == tomllib.loads(path.read_text(encoding="utf-8"))
        plant = spec.plant
        assert plant.model == "cartpole" and plant.time == "continuous"
        assert dict(plant.parameters) == {"cart_mass": 1.0, "pole_mass": 1.0, "friction": 10.0,
                                          "pole_length": 0.5, "pole_inertia": 0.0, "gravity": 9.81}
        assert plant.states == plant.outputs == ("position", "velocity", "angle", "angle_rate")
        assert plant.inputs == ("force",) and plant.measured == (0, 2)
        mpc = spec.mpc
        assert (mpc.prediction_horizon, mpc.control_horizon) == (30, 5)
        np.testing.assert_array_equal(mpc.output_weights, [0.75, 0.7, 1.0, 0.0])
        np.testing.assert_array_equal(mpc.input_weights, [0.0])
        np.testing.assert_array_equal(mpc.input_rate_weights, [0.02])
        assert mpc.tracked == (0,) and mpc.output_limits == ()
        np.testing.assert_array_equal(mpc.input_min, [-limit])
        np.testing.assert_array_equal(mpc.input_max, [limit])
        assert np.all(np.isinf(mpc.input_rate_min)) and np.all(np.isinf(mpc.input_rate_max))
        assert (mpc.terminal_cost, mpc.prestabilise, mpc.soft_weight) == ("none", False, 1000.0)
        assert spec.disturbance == "input" and spec.nd == 1
        np.testing.assert_array_equal(spec.estimator.process_noise, 1e-4 * np.eye(4))
        np.testing.assert_array_equal(spec.estimator.disturbance_noise, [[100.0]])
        np.testing.assert_array_equal(spec.estimator.measurement_noise, 1e-4 * np.eye(2))
        assert spec.theta_names == ("x.position", "x.velocity", "x.angle", "x.angle_rate", "d.force",
                                    "u_prev.force", "r.position")
        np.testing.assert_array_equal(spec.explicit.theta_max, [0.5, 1.0, 0.35, 3.0, 2.0, limit, 0.3])
        np.testing.assert_array_equal(spec.explicit.theta_min, -spec.explicit.theta_max)
        assert spec.explicit.max_regions == 100000
        assert (spec.codegen.real, spec.codegen.max_table_bytes) == ("double", 4194304)


def test_defaults():
    data = {"name": "cp", "sample_time": 0.1, "plant": {},
            "explicit": {"box": {"state": {"position": 1, "velocity": 2, "angle": 0.5, "angle_rate": 4},
                                 "disturbance": 1}}}
    spec = spec_from_dict(data)
    assert spec.source is None and spec.raw == data
    assert spec.plant.model == "cartpole" and dict(spec.plant.parameters) == CARTPOLE_DEFAULTS
    assert spec.plant.measured == (0, 2)
    mpc = spec.mpc
    assert (mpc.prediction_horizon, mpc.control_horizon, mpc.terminal_cost, mpc.prestabilise,
            mpc.soft_weight) == (10, 2, "none", False, 1000.0)
    for array in (mpc.output_weights, mpc.input_weights, mpc.input_rate_weights):
        assert not np.any(array)
    assert mpc.tracked == () and mpc.output_limits == () and not mpc.uses_input_rate
    assert np.all(mpc.input_min == -math.inf) and np.all(mpc.input_max == math.inf)
    assert spec.disturbance == "input"
    np.testing.assert_array_equal(spec.estimator.disturbance_noise, [[1.0]])
    assert spec.estimator.kind == "kalman"
    assert spec.theta_names == ("x.position", "x.velocity", "x.angle", "x.angle_rate", "d.force")
    np.testing.assert_array_equal(spec.explicit.theta_min, [-1, -2, -0.5, -4, -1])
    assert (spec.codegen.real, spec.codegen.max_table_bytes, spec.codegen.lattice_laws,
            spec.explicit.max_regions) == ("double", 4194304, None, 100000)
    assert spec_from_dict({**data, "codegen": {"lattice_laws": 8}}).codegen.lattice_laws == 8
    with pytest.raises(ValueError):
        spec.explicit.theta_min[0] = 0.0          # specs are immutable


def test_box_defaults_and_forms():
    # Reference from the output's finite limits; u_prev by name, the rest from the input limits;
    # disturbance by name; [lo, hi] entries.
    spec = spec_from_dict(linear(**{
        "plant.B": [[0.0, 1.0], [1.0, 0.0]], "plant.D": [[0.0, 0.5]], "plant.inputs": ["f", "g"],
        "mpc.references.tracked": ["y1"], "mpc.weights.input_rate": [0.1, 0.0],
        "mpc.limits.input": [[-1.0, -3.0], [1.0, 4.0]],
        "mpc.limits.outputs.y1": {"min": -0.4, "max": 0.6, "soft": True},
        "explicit.box.disturbance": {"f": [-0.1, 0.2], "g": 0.3},
        "explicit.box.previous_input": {"f": 0.5},
        "explicit.box.state.x2": [-2.0, 1.0]}))
    assert spec.theta_names == ("x.x1", "x.x2", "d.f", "d.g", "u_prev.f", "u_prev.g", "r.y1")
    np.testing.assert_array_equal(spec.explicit.theta_min, [-1, -2, -0.1, -0.3, -0.5, -3, -0.4])
    np.testing.assert_array_equal(spec.explicit.theta_max, [1, 1, 0.2, 0.3, 0.5, 4, 0.6])
    (limit,) = spec.mpc.output_limits
    assert (limit.output, limit.min, limit.max, limit.soft) == (0, -0.4, 0.6, True)
    assert spec.mpc.has_soft_limits


def test_output_disturbance_names_measured_outputs():
    spec = spec_from_dict(linear(**{"plant.C": [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]],
                                    "plant.outputs": ["p", "v", "s"], "plant.measured": ["s", "p"],
                                    "mpc.weights.outputs": {"p": 1.0},
                                    "disturbance.model": "output",
                                    "explicit.box.disturbance": {"s": 1.0, "p": 2.0},
                                    "estimator.measurement_noise": [1e-3, 2e-3],
                                    "estimator.disturbance_noise": [[2.0, 1.0], [1.0, 2.0]]}))
    assert spec.plant.measured == (2, 0) and spec.nd == 2
    assert spec.theta_names == ("x.x1", "x.x2", "d.s", "d.p")
    np.testing.assert_array_equal(spec.explicit.theta_max, [1, 1, 1, 2])
    np.testing.assert_array_equal(spec.estimator.measurement_noise, np.diag([1e-3, 2e-3]))
    np.testing.assert_array_equal(spec.estimator.disturbance_noise, [[2, 1], [1, 2]])


def test_linear_continuous_plant():
    spec = spec_from_dict(linear())
    plant = spec.plant
    assert (plant.model, plant.time, dict(plant.parameters)) == ("linear", "continuous", {})
    assert plant.states == ("x1", "x2") and plant.inputs == ("u1",) and plant.outputs == ("y1",)
    assert plant.measured == (0,)
    np.testing.assert_array_equal(plant.D, [[0.0]])
    model = plant_model(spec)
    A, B = zero_order_hold(np.array([[0.0, 1.0], [-2.0, -3.0]]), np.array([[0.0], [1.0]]), 0.1)
    np.testing.assert_allclose(model.A, A, rtol=0, atol=1e-15)
    np.testing.assert_allclose(model.B, B, rtol=0, atol=1e-15)


def test_linear_discrete_plant():
    A = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.9]]
    spec = spec_from_dict(linear(**{
        "plant.time": "discrete", "plant.A": A, "plant.B": [[0.0], [0.0], [1.0]],
        "plant.C": [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], "plant.D": [[0.0], [0.2]],
        "plant.states": ["p", "v", "a"], "plant.inputs": ["j"], "plant.outputs": ["pos", "acc"],
        "mpc.weights.outputs": {"pos": 1.0}, "disturbance.model": "none",
        "explicit.box": {"state": {"p": 1.0, "v": 1.0, "a": 1.0}}}))
    assert spec.plant.time == "discrete" and spec.plant.measured == (0, 1)
    assert spec.theta_names == ("x.p", "x.v", "x.a")
    model = plant_model(spec)
    np.testing.assert_array_equal(model.A, A)
    np.testing.assert_array_equal(model.D, [[0.0], [0.2]])


def test_load_spec_file_errors(tmp_path):
    with pytest.raises(SpecError, match=re.escape(f"{tmp_path / 'missing.toml'}: no such file")):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nsample_time = = 0.1\n')
    with pytest.raises(SpecError, match=re.escape(f"{bad}: invalid TOML: ") + ".*line 2"):
        load_spec(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('name = "x"\nsample_time = 0.1\n[plant]\nmodel = "linear"\n')
    with pytest.raises(SpecError, match=re.escape(f"{wrong}: plant.A: required key is missing")) as info:
        load_spec(wrong)
    assert (info.value.path, info.value.key) == (str(wrong), "plant.A")


INF, NAN = math.inf, math.nan
ANGLE_4x4 = [[1e-4, 1e-5, 0, 0], [0, 1e-4, 0, 0], [0, 0, 1e-4, 0], [0, 0, 0, 1e-4]]

# (spec, key path, message regex)
BAD = [
    (cartpole(sample_tim=0.1), "sample_tim", r"unknown key 'sample_tim' \(did you mean 'sample_time'\?\)"),
    (cartpole(name=DELETE), "name", "required key is missing"),
    (cartpole(name="2fast"), "name", "'2fast' is not a C identifier"),
    (cartpole(name="static"), "name", "'static' is a C or Python keyword"),
    (cartpole(name="lambda"), "name", "'lambda' is a C or Python keyword"),
    (cartpole(name=3), "name", "expected a string, got an integer"),
    (cartpole(sample_time=0), "sample_time", "must be > 0, got 0"),
    (cartpole(sample_time=True), "sample_time", "expected a number, got a boolean"),
    (cartpole(sample_time=INF), "sample_time", "must be finite, got inf"),
    (cartpole(sample_time=NAN), "sample_time", "must not be nan"),
    (cartpole(plant=DELETE), "plant", "required key is missing"),
    (cartpole(plant="cartpole"), "plant", "expected a table, got a string"),
    (cartpole(**{"plant.model": "cartpol"}), "plant.model",
     r"must be one of 'cartpole' \| 'linear', got 'cartpol' \(did you mean 'cartpole'\?\)"),
    (cartpole(**{"plant.A": [[1.0]]}), "plant.A", "unknown key 'A' for model 'cartpole'"),
    (cartpole(**{"plant.pole_lenght": 0.5}), "plant.pole_lenght",
     r"unknown key 'pole_lenght' for model 'cartpole' \(did you mean 'pole_length'\?\)"),
    (cartpole(**{"plant.pole_length": -0.5}), "plant.pole_length", "must be > 0, got -0.5"),
    (cartpole(**{"plant.pole_inertia": -1}), "plant.pole_inertia", "must be >= 0, got -1"),
    (cartpole(**{"plant.friction": 0}), "plant.friction", "must be > 0"),
    (cartpole(**{"plant.measured": ["angel"]}), "plant.measured",
     r"unknown output 'angel' \(did you mean 'angle'\?\)"),
    (cartpole(**{"plant.measured": ["angle", "angle"]}), "plant.measured", "'angle' appears twice"),
    (cartpole(**{"plant.measured": []}), "plant.measured", "at least one output must be measured"),
    (cartpole(**{"mpc.prediction_horizon": 10.0}), "mpc.prediction_horizon",
     "expected an integer, got a float"),
    (cartpole(**{"mpc.prediction_horizon": 0}), "mpc.prediction_horizon", "must be >= 1, got 0"),
    (cartpole(**{"mpc.control_horizon": 31}), "mpc.control_horizon",
     "must be at most the prediction horizon N = 30, got 31"),
    (cartpole(**{"mpc.control_horizon": 0}), "mpc.control_horizon", "must be >= 1, got 0"),
    (cartpole(**{"mpc.horizon": 0}), "mpc.horizon", "unknown key 'horizon'"),
    (cartpole(**{"mpc.terminal_cost": "DARE"}), "mpc.terminal_cost", r"must be one of 'none' \| 'dare'"),
    (cartpole(**{"mpc.prestabilise": 1}), "mpc.prestabilise", "expected true or false, got an integer"),
    (cartpole(**{"mpc.soft_weight": 0}), "mpc.soft_weight", "must be > 0"),
    (cartpole(**{"mpc.weights.outputs.angel": 1.0}), "mpc.weights.outputs.angel",
     r"unknown output 'angel' \(did you mean 'angle'\?\)"),
    (cartpole(**{"mpc.weights.outputs.angle": -1.0}), "mpc.weights.outputs.angle", "must be >= 0"),
    (cartpole(**{"mpc.weights.outputs.angle": INF}), "mpc.weights.outputs.angle", "must be finite"),
    (cartpole(**{"mpc.weights.input": "0.1"}), "mpc.weights.input", "expected a number, got a string"),
    (cartpole(**{"mpc.weights.input_rate": [0.1, 0.2]}), "mpc.weights.input_rate",
     r"expected 1 entries \(one per input: force\), got 2"),
    (cartpole(**{"mpc.references.tracked": ["angle_rate"]}), "mpc.references.tracked",
     "tracked output 'angle_rate' needs a nonzero weight"),
    (cartpole(**{"mpc.references.tracked": ["posit"]}), "mpc.references.tracked",
     r"unknown output 'posit' \(did you mean 'position'\?\)"),
    (cartpole(**{"mpc.limits.input": [2.0, -2.0]}), "mpc.limits.input",
     r"min must be less than max for input 'force', got \[2.0, -2.0\]"),
    (cartpole(**{"mpc.limits.input": [INF, 2.0]}), "mpc.limits.input", "min: must be finite, got inf"),
    (cartpole(**{"mpc.limits.input": [-2.0, 0.0, 2.0]}), "mpc.limits.input",
     r"expected 2 entries \(\[min, max\]\)"),
    (cartpole(**{"mpc.limits.input_rate": [0.1, 1.0]}), "mpc.limits.input_rate",
     r"needs min <= 0 <= max for input 'force', got \[0.1, 1.0\]"),
    (cartpole(**{"mpc.limits.input": [-INF, 2.0]}), "explicit.box.previous_input.force",
     "required: input 'force' has no finite min and max limits to default to"),
    (cartpole(**{"mpc.limits.outputs.angle": {"min": 0.3, "max": -0.3}}), "mpc.limits.outputs.angle",
     "min must be less than max"),
    (cartpole(**{"mpc.limits.outputs.angle": {"maximum": 0.3}}), "mpc.limits.outputs.angle.maximum",
     r"unknown key 'maximum' \(did you mean 'max'\?\)"),
    (cartpole(**{"mpc.limits.outputs.angle": {"soft": True}}), "mpc.limits.outputs.angle",
     "limits nothing"),
    (cartpole(**{"mpc.limits.outputs.anlge": {"max": 0.3}}), "mpc.limits.outputs.anlge",
     r"unknown output 'anlge' \(did you mean 'angle'\?\)"),
    (cartpole(**{"disturbance.model": "inputs"}), "disturbance.model",
     r"must be one of 'input' \| 'output' \| 'none', got 'inputs' \(did you mean 'input'\?\)"),
    (cartpole(**{"estimator.process_noise": ANGLE_4x4}), "estimator.process_noise", "must be symmetric"),
    (cartpole(**{"estimator.process_noise": [1, 1, 0, 1]}), "estimator.process_noise",
     "entry 3: must be > 0"),
    (cartpole(**{"estimator.process_noise": [1, 1, 1]}), "estimator.process_noise",
     r"expected 4 entries \(nx\), got 3"),
    (cartpole(**{"estimator.measurement_noise": [[1.0, 2.0], [2.0, 1.0]]}), "estimator.measurement_noise",
     "must be positive definite"),
    (cartpole(**{"estimator.disturbance_noise": -1.0}), "estimator.disturbance_noise", "must be >= 0"),
    (cartpole(**{"estimator.disturbance_noise": [[-1.0]]}), "estimator.disturbance_noise",
     "must be positive semidefinite"),
    (cartpole(**{"estimator.kind": "luenberger"}), "estimator.kind", "must be one of 'kalman'"),
    (cartpole(**{"explicit.box.state.angle_rate": DELETE}), "explicit.box.state.angle_rate",
     "required key is missing"),
    (cartpole(**{"explicit.box.state": DELETE}), "explicit.box.state", "required key is missing"),
    (cartpole(**{"explicit.box.state.angle": 0}), "explicit.box.state.angle", "must be > 0, got 0"),
    (cartpole(**{"explicit.box.state.angle": [0.3, -0.3]}), "explicit.box.state.angle",
     r"needs lo < hi, got \[0.3, -0.3\]"),
    (cartpole(**{"explicit.box.state.angle": [-INF, 1.0]}), "explicit.box.state.angle",
     "lo: must be finite"),
    (cartpole(**{"explicit.box.state.angle": "wide"}), "explicit.box.state.angle",
     r"expected a number a \(for \[-a, a\]\) or \[lo, hi\], got a string"),
    (cartpole(**{"explicit.box.state.angel": 0.3}), "explicit.box.state.angel",
     r"unknown state 'angel' \(did you mean 'angle'\?\)"),
    (cartpole(**{"explicit.box.disturbance": DELETE}), "explicit.box.disturbance", "required key is missing"),
    (cartpole(**{"explicit.box.disturbance": {"forc": 1.0}}), "explicit.box.disturbance.forc",
     r"unknown input 'forc' \(did you mean 'force'\?\)"),
    (cartpole(**{"disturbance.model": "none"}), "explicit.box.disturbance",
     "the disturbance model is 'none': there is no disturbance box"),
    (cartpole(**{"explicit.box.reference": DELETE}), "explicit.box.reference.position",
     "required: output 'position' has no finite min and max limits"),
    (cartpole(**{"explicit.box.reference.angle": 0.1}), "explicit.box.reference.angle",
     "unknown tracked output 'angle'"),
    (cartpole(**{"explicit.box.previous_input": 1.0, "mpc.weights.input_rate": 0.0}),
     "explicit.box.previous_input", "u_prev is not a parameter"),
    (cartpole(**{"explicit.max_regions": 0}), "explicit.max_regions", "must be >= 1, got 0"),
    (cartpole(**{"explicit.max_regions": True}), "explicit.max_regions",
     "expected an integer, got a boolean"),
    (cartpole(**{"codegen.real": "single"}), "codegen.real", r"must be one of 'double' \| 'float'"),
    (cartpole(**{"codegen.max_table_bytes": 1.5}), "codegen.max_table_bytes", "expected an integer"),
    (cartpole(**{"codegen.lattice_laws": 0}), "codegen.lattice_laws", "must be >= 1, got 0"),
    (cartpole(**{"codegen.lattice_laws": 33}), "codegen.lattice_laws", "must be <= 32, got 33"),
    (linear(**{"plant.A": DELETE}), "plant.A", "required key is missing"),
    (linear(**{"plant.time": "discret"}), "plant.time",
     r"must be one of 'continuous' \| 'discrete', got 'discret' \(did you mean 'discrete'\?\)"),
    (linear(**{"plant.cart_mass": 1.0}), "plant.cart_mass", "unknown key 'cart_mass' for model 'linear'"),
    (linear(**{"plant.A": [[0.0, 1.0]]}), "plant.A", r"must be square \(nx x nx\), got 1 x 2"),
    (linear(**{"plant.A": [[0.0, 1.0], [2.0]]}), "plant.A", "row 2 has 1 entries, row 1 has 2"),
    (linear(**{"plant.A": [0.0, 1.0]}), "plant.A", "expected a non-empty matrix"),
    (linear(**{"plant.A": [[0.0, "1"], [2.0, 3.0]]}), "plant.A",
     "row 1, column 2: expected a number, got a string"),
    (linear(**{"plant.A": [[0.0, INF], [2.0, 3.0]]}), "plant.A", "row 1, column 2: must be finite"),
    (linear(**{"plant.B": [[0.0], [1.0], [2.0]]}), "plant.B", r"expected 2 rows \(nx, from A\), got 3"),
    (linear(**{"plant.C": [[1.0, 0.0, 0.0]]}), "plant.C", r"expected 2 columns \(nx, from A\), got 3"),
    (linear(**{"plant.D": [[0.0, 0.0]]}), "plant.D", r"expected 1 columns \(ny from C, nu from B\), got 2"),
    (linear(**{"plant.states": ["a"]}), "plant.states", r"expected 2 entries \(nx\), got 1"),
    (linear(**{"plant.states": ["a", "a"]}), "plant.states", "'a' appears twice"),
    (linear(**{"plant.outputs": ["y.1"]}), "plant.outputs", "names must be identifiers"),
    # more of the same kinds: negative sample time, C / Python keywords, names that are no identifier,
    # negative weights, NaN anywhere, an empty box interval, typos in tables, wrong shapes and types
    (cartpole(sample_time=-0.05), "sample_time", "must be > 0, got -0.05"),
    (cartpole(sample_time="0.05"), "sample_time", "expected a number, got a string"),
    (cartpole(name="int"), "name", "'int' is a C or Python keyword"),
    (cartpole(name="class"), "name", "'class' is a C or Python keyword"),
    (cartpole(name="None"), "name", "'None' is a C or Python keyword"),
    (cartpole(name="my-ctrl"), "name", "'my-ctrl' is not a C identifier"),
    (cartpole(name=""), "name", "'' is not a C identifier"),
    (cartpole(**{"mpc.weights.input": -0.1}), "mpc.weights.input", "must be >= 0, got -0.1"),
    (cartpole(**{"mpc.weights.input_rate": -0.02}), "mpc.weights.input_rate", "must be >= 0, got -0.02"),
    (cartpole(**{"mpc.weights.outputs.angle": NAN}), "mpc.weights.outputs.angle", "must not be nan"),
    (cartpole(**{"mpc.weights.outputs": [1.0, 0.0, 1.0, 0.0]}), "mpc.weights.outputs",
     "expected a table, got an array"),
    (cartpole(**{"mpc.weight": {}}), "mpc.weight", r"unknown key 'weight' \(did you mean 'weights'\?\)"),
    (cartpole(**{"mpc.control_horizon": 2.5}), "mpc.control_horizon", "expected an integer, got a float"),
    (cartpole(**{"mpc.limits.input": [-2.0, NAN]}), "mpc.limits.input", "max: must not be nan"),
    (cartpole(**{"mpc.limits.input": [-2.0, -2.0]}), "mpc.limits.input",
     r"min must be less than max for input 'force', got \[-2.0, -2.0\]"),
    (cartpole(**{"mpc.limits.input_rate": [-0.1]}), "mpc.limits.input_rate",
     r"expected 2 entries \(\[min, max\]\), got 1"),
    (cartpole(**{"mpc.limits.outputs.angle": {"max": INF}}), "mpc.limits.outputs.angle", "limits nothing"),
    (cartpole(**{"plant.cart_mass": NAN}), "plant.cart_mass", "must not be nan"),
    (cartpole(**{"estimator.process_noise": [[1e-4] * 4] * 3}), "estimator.process_noise",
     r"expected 4 rows \(nx\), got 3"),
    (cartpole(**{"explicit.box.state.angle": [0.3, 0.3]}), "explicit.box.state.angle",
     r"needs lo < hi, got \[0.3, 0.3\]"),
    (cartpole(**{"explicit.box.state.angle": NAN}), "explicit.box.state.angle", "must not be nan"),
    (cartpole(**{"explicit.box.reference.position": [0.3, -0.3]}), "explicit.box.reference.position",
     r"needs lo < hi, got \[0.3, -0.3\]"),
    (cartpole(**{"explicit.max_region": 10}), "explicit.max_region",
     r"unknown key 'max_region' \(did you mean 'max_regions'\?\)"),
    (linear(**{"plant.A": [[0.0, NAN], [2.0, 3.0]]}), "plant.A", "row 1, column 2: must not be nan"),
]


@pytest.mark.parametrize("data, key, message", BAD, ids=[f"{i}-{key}" for i, (_, key, _) in enumerate(BAD)])
def test_bad_spec(data, key, message):
    with pytest.raises(SpecError, match=re.escape(f"bad.toml: {key}: ") + message) as info:
        spec_from_dict(data, "bad.toml")
    assert info.value.key == key


def test_bad_table_is_valid_without_the_change():
    """The base specs of BAD are valid, so each bad case fails for its own reason."""
    spec_from_dict(cartpole())
    spec_from_dict(linear())


def _toml_value(value) -> str:
    """A value as TOML (inline tables and arrays): enough to write the specs of BAD as files."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(value)


def to_toml(data) -> str:
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in data.items())


def test_toml_writer_round_trips():
    for data, _, _ in BAD:
        text = to_toml(data)
        back = tomllib.loads(text)
        assert json.dumps(back, sort_keys=True) == json.dumps(data, sort_keys=True)


@pytest.mark.parametrize("data, key, message", BAD, ids=[f"{i}-{key}" for i, (_, key, _) in enumerate(BAD)])
def test_bad_spec_through_the_cli(tmp_path, capsys, data, key, message):
    """empc compile bad.toml -o out: exit 2, one line 'empc: error: <file>: <key>: ...', no folder."""
    bad = tmp_path / "bad.toml"
    bad.write_text(to_toml(data), encoding="utf-8")
    out_dir = tmp_path / "out"
    status = main(["compile", str(bad), "-o", str(out_dir)])
    out, err = capsys.readouterr()
    assert status == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert re.match(re.escape(f"empc: error: {bad}: {key}: ") + message, lines[0]), lines[0]
    assert not out_dir.exists()
