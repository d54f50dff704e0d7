"""Validation of Plant and Problem: each bad input is an error naming the field and the fix."""

import re

import casadi as ca
import numpy as np
import pytest

import symilc
import symilc.shipped
from symilc.errors import SymilcAttributeError, SymilcTypeError, SymilcValueError


def scalar_plant():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="scalar")
    plant.set_dynamics(f=-plant.x + 0.1 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    return plant


def make(**overrides):
    plant = overrides.pop("plant", None) or scalar_plant()
    kwargs = dict(reference=ca.sin(plant.t), horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.2), delay=0.1)
    kwargs.update(overrides)
    return symilc.Problem(plant, **kwargs)


@pytest.mark.parametrize("name", ["seed_example", "stable_variant", "wellposed_example", "linear_delay"])
def test_shipped_models_load(name):
    problem = symilc.load_problem(name)
    assert isinstance(problem, symilc.Problem)
    assert problem.timepts[-1] == pytest.approx(problem.horizon)


def test_seed_example_as_printed():
    problem = symilc.load_problem("seed_example")
    assert problem.delay_bounds == (0.02, 0.05) and problem.delay == 0.035
    assert problem.N == 200 and np.array_equal(problem.x0, [1.0, 0.0])
    L2 = np.array(problem.gain_fn(2.0))
    np.testing.assert_allclose(L2, np.diag([0.01, 0.02]) @ np.array([[5.0, 4.0], [-1.0, 1.0]]))


@pytest.mark.parametrize("field, kwargs", [
    ("f", dict(f=ca.vertcat(1, 2), B=1.0)),
    ("B", dict(f=ca.SX(0), B=ca.DM([[1.0, 2.0]]))),
])
def test_dynamics_shapes(field, kwargs):
    plant = symilc.Plant(1, 1, 1)
    with pytest.raises(SymilcValueError, match=f"^{field}: .*shape"):
        plant.set_dynamics(**kwargs)


def test_output_and_disturbance_shapes():
    plant = symilc.Plant(2, 1, 1)
    with pytest.raises(SymilcValueError, match="^g: "):
        plant.set_output(g=plant.x)
    with pytest.raises(SymilcValueError, match="^w: "):
        plant.set_dynamics(f=plant.x, B=ca.DM([1.0, 0.0]), w=ca.SX.zeros(3, 1))
    with pytest.raises(SymilcValueError, match="^v: "):
        plant.set_output(g=plant.x[0], v=ca.vertcat(plant.t, plant.t))


def test_free_symbols_rejected():
    plant = symilc.Plant(1, 1, 1)
    stranger = ca.SX.sym("k")
    with pytest.raises(SymilcValueError, match=r"^f: depends on \['k'\].*declared parameters"):
        plant.set_dynamics(f=stranger * plant.x, B=1.0)
    with pytest.raises(SymilcValueError, match=r"^B: depends on \['k'\]"):
        plant.set_dynamics(f=plant.x, B=stranger * plant.x)
    with pytest.raises(SymilcValueError, match="^B: depends on plant.x_tau"):
        plant.set_dynamics(f=plant.x, B=plant.x_tau)
    plant.set_dynamics(f=plant.x, B=plant.x)   # B(x, t) is allowed
    assert plant.state_dependent_B


def test_v_may_not_depend_on_x():
    plant = symilc.Plant(1, 1, 1)
    with pytest.raises(SymilcValueError, match=r"^v: depends on \['x'\]"):
        plant.set_output(g=plant.x, v=plant.x)


def test_parameters_usable_and_checked():
    plant = symilc.Plant(1, 1, 1)
    a = plant.parameter("a", nominal=2.0, bounds=(1.5, 2.5))
    plant.set_dynamics(f=-a * plant.x, B=1.0)
    plant.set_output(g=plant.x)
    assert plant.nominal_params.tolist() == [2.0]
    with pytest.raises(SymilcValueError, match="bounds"):
        plant.parameter("b", nominal=3.0, bounds=(0.0, 1.0))
    with pytest.raises(SymilcValueError, match="already used"):
        plant.parameter("a", nominal=2.0)


def test_incomplete_plant():
    plant = symilc.Plant(1, 1, 1)
    with pytest.raises(SymilcValueError, match="set_dynamics"):
        symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0, 0.1))


BAD_TASKS = [
    (dict(delay_bounds=(0.3, 0.2)), "delay_bounds"),
    (dict(delay_bounds=(-0.1, 0.2)), "delay_bounds"),
    (dict(delay_bounds=(0.0, 1.0)), "delay_bounds"),
    (dict(delay=0.3), "delay"),
    (dict(sample_time=0.3), "sample_time"),
    (dict(sample_time=-0.1), "sample_time"),
    (dict(horizon=0.0), "horizon"),
    (dict(x0=[1.0, 2.0]), "x0"),
    (dict(x0=[np.nan]), "x0"),
    (dict(u0=np.zeros((3, 1))), "u0"),
    (dict(gain=np.ones((2, 2))), "gain"),
]


@pytest.mark.parametrize("kwargs, field", BAD_TASKS)
def test_task_validation(kwargs, field):
    with pytest.raises(SymilcValueError, match=f"^{field}: .*; "):
        make(**kwargs)


def test_a_first_input_of_the_wrong_shape_hears_every_form_it_may_take():
    with pytest.raises(SymilcValueError, match=r"^u0: has shape \(3, 1\); give None, 1 number\(s\) \(held over the trial\)"):
        make(u0=np.zeros((3, 1)))
    assert np.array_equal(make(u0=[0.5]).u0, np.full((make().N + 1, 1), 0.5))


def test_reference_must_be_in_t():
    plant = scalar_plant()
    with pytest.raises(SymilcValueError, match="^reference: depends on"):
        make(plant=plant, reference=plant.x)


def test_desired_state_checked_against_reference():
    plant = scalar_plant()
    make(plant=plant, desired_state=ca.sin(plant.t))
    with pytest.raises(SymilcValueError, match="^desired_state: g\\(x_d"):
        make(plant=plant, desired_state=ca.cos(plant.t))


def test_wrong_type_plant():
    with pytest.raises(SymilcTypeError, match="^plant: "):
        symilc.Problem("not a plant", reference=0, horizon=1, sample_time=0.1, delay_bounds=(0, 0.1))


def test_load_problem_errors(tmp_path):
    with pytest.raises(SymilcValueError, match="does not exist"):
        symilc.load_problem(tmp_path / "missing.py")
    broken = tmp_path / "broken.py"
    broken.write_text("import nonexistent_module_xyz\n")
    with pytest.raises(SymilcValueError, match="does not import"):
        symilc.load_problem(broken)
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(SymilcValueError, match="no problem\\(\\) function"):
        symilc.load_problem(empty)


def test_check_problem():
    problem = make()
    assert symilc.problem.check_problem(problem) is problem
    with pytest.raises(SymilcTypeError, match="^model: is a str; pass a symilc.Problem"):
        symilc.problem.check_problem("x", "model")


def test_non_numeric_first_input():
    with pytest.raises(SymilcTypeError, match="^u0: "):
        make(u0="zero")
    with pytest.raises(SymilcTypeError, match="^u: "):
        make().input_samples([["a"]])


def public_attributes(obj):
    deprecated = {"x_delayed"}   # an alias that warns on every read (tests/test_shipped.py)
    return [name for name in dir(obj) if not name.startswith("_") and name not in deprecated
            and not callable(getattr(obj, name))]


def test_problem_is_frozen():
    plant = scalar_plant()
    problem = make(plant=plant, x0=[0.5], gain=[[2.0]], desired_state=ca.sin(plant.t))
    names = public_attributes(problem)
    assert {"plant", "reference", "horizon", "sample_time", "N", "delay_bounds", "delay", "x0", "u0", "gain",
            "desired_state", "name", "timepts"} <= set(names)
    for name in [*names, "replace", "not_an_attribute"]:
        with pytest.raises(SymilcAttributeError, match=rf"^problem\.{name}: is read-only; use problem\.replace"):
            setattr(problem, name, 1.0)
        with pytest.raises(AttributeError, match=rf"^problem\.{name}: cannot be deleted"):
            delattr(problem, name)
    for array in (problem.x0, problem.u0):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 7.0
    expr = problem.reference  # an in-place edit of what is read changes a copy, never the problem
    expr[0] = 7.0
    assert problem.reference_samples([0.5])[0, 0] == pytest.approx(np.sin(0.5))
    assert ca.is_equal(problem.gain, ca.SX(2.0)) and problem.x0[0] == 0.5 and problem.delay == 0.1


def test_plant_is_frozen_once_a_problem_uses_it():
    plant = scalar_plant()
    plant.parameter("a", nominal=1.0)
    plant.set_state_bound(10.0)
    names = public_attributes(plant)
    assert {"n", "m", "r", "name", "x", "x_tau", "u", "t", "p", "parameters", "f", "B", "w", "g", "v", "state_bound",
            "history", "frozen"} <= set(names)
    for name in names:  # read-only even while the plant is being declared
        with pytest.raises(SymilcAttributeError, match=rf"^plant\.{name}: is read-only; declare the plant through"):
            setattr(plant, name, None)
    assert not plant.frozen
    make(plant=plant)
    assert plant.frozen
    for method, args in (("set_dynamics", (plant.x, 1.0)), ("set_output", (plant.x,)), ("set_state_bound", (1.0,)),
                         ("set_history", (1.0,)), ("parameter", ("b", 1.0))):
        with pytest.raises(SymilcValueError, match=rf"^plant\.{method}: 'scalar' is frozen.*; use plant\.replace"):
            getattr(plant, method)(*args)
    with pytest.raises(ValueError, match="read-only"):
        plant.state_bound[0] = 1.0
    with pytest.raises(AttributeError):
        plant.parameters.append(None)  # a tuple
    f = plant.f
    f[0] = 0.0
    assert ca.depends_on(plant.f, plant.x)


def test_compiled_functions_freeze_the_plant():
    plant = scalar_plant()
    assert float(plant.functions().f(0.0, 2.0, 1.0, [])) == pytest.approx(-2.0 + 0.1)
    with pytest.raises(SymilcValueError, match="frozen"):
        plant.set_output(g=2 * plant.x)


def test_replace_gives_a_new_validated_problem():
    problem = make(delay=None, x0=[0.5], u0=[0.25])
    assert problem.delay == pytest.approx(0.1)
    wide = problem.replace(delay_bounds=(0.0, 0.4), horizon=2.0)
    assert wide is not problem and isinstance(wide, symilc.Problem)
    assert wide.delay == pytest.approx(0.2) and wide.N == 20 and wide.plant is problem.plant  # the middle of the bounds
    assert wide.u0.shape == (21, 1) and np.all(wide.u0 == 0.25) and wide.x0[0] == 0.5 and wide.name == "scalar"
    assert problem.delay == pytest.approx(0.1) and problem.N == 10 and problem.delay_bounds == (0.0, 0.2)
    assert problem.replace(delay=0.05).delay == 0.05 and problem.replace(name="other").name == "other"
    assert problem.replace().delay == problem.delay
    with pytest.raises(SymilcTypeError, match=r"^replace: got unknown field\(s\) \['horizn'\]; change only plant"):
        problem.replace(horizn=2.0)


@pytest.mark.parametrize("kwargs, field", BAD_TASKS + [
    (dict(horizon=2.0, u0=np.zeros((11, 1))), "u0"),  # samples of the old grid do not fit the new one
])
def test_replace_rejects_what_the_constructor_rejects(kwargs, field):
    problem = make()
    with pytest.raises(SymilcValueError, match=f"^{field}: .*; "):
        problem.replace(**kwargs)
    with pytest.raises(SymilcValueError, match=f"^{field}: .*; "):
        make(**kwargs)


def test_plant_replace():
    plant = scalar_plant()
    make(plant=plant)
    bounded = plant.replace(state_bound=3.0, name="bounded")
    assert not bounded.frozen and bounded.name == "bounded" and bounded.state_bound.tolist() == [3.0]
    assert plant.state_bound is None and plant.name == "scalar"
    assert ca.is_equal(bounded.f, plant.f) and ca.is_equal(bounded.g, plant.g)
    with pytest.raises(SymilcValueError, match="^f: .*shape"):
        plant.replace(f=ca.vertcat(plant.x, plant.x))
    with pytest.raises(SymilcTypeError, match=r"^replace: got unknown field\(s\) \['n'\]"):
        plant.replace(n=2)


def test_load_problem_by_shipped_name(tmp_path, monkeypatch):
    by_path = symilc.load_problem(symilc.shipped.folder() / "linear_delay.py")
    monkeypatch.chdir(tmp_path)  # a shipped name needs no file in the working folder
    by_name = symilc.load_problem("linear_delay")
    assert by_name.name == by_path.name == "linear delay plant" and by_name.N == by_path.N
    assert {"seed_example", "stable_variant", "wellposed_example", "linear_delay"} <= set(symilc.shipped.names())
    listed = re.escape(", ".join(symilc.shipped.names()))
    with pytest.raises(SymilcValueError, match=rf"^model: 'no_such_model' does not exist; .*model's name \({listed};"):
        symilc.load_problem("no_such_model")
