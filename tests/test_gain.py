"""Gain: every structure against its closed form, persistence, and the conversions of as_gain."""

import json

import casadi as ca
import numpy as np
import pytest

import symilc
from symilc.errors import SymilcValueError
from symilc.gain import Gain, as_gain


@pytest.fixture(scope="module")
def seed():
    return symilc.load_problem("seed_example")


def test_structures_against_closed_forms():
    T = 4.0
    t = np.array([0.0, 1.0, 2.5, 4.0])
    C = np.arange(8.0).reshape(2, 2, 2)
    pwc = Gain("pwc", C, T).evaluate(t)
    np.testing.assert_array_equal(pwc[:2], [C[0], C[0]])
    np.testing.assert_array_equal(pwc[2:], [C[1], C[1]])      # t = T belongs to the last segment
    s = 2 * t / T - 1                                         # P0 = 1, P1 = s
    poly = Gain("poly", C, T).evaluate(t)
    np.testing.assert_allclose(poly, C[0][None] + s[:, None, None] * C[1][None], rtol=1e-14)
    samples = Gain("samples", C, T, timepts=[0.0, 4.0]).evaluate([2.0])
    np.testing.assert_allclose(samples[0], 0.5 * (C[0] + C[1]))


def test_model_expression_matches_the_formula(seed):
    gain = as_gain(None, seed)
    assert gain.structure == "expression"
    for t in (0.0, 1.3, 7.0):
        B = np.array([[2 * t + 1, t**2], [1 - t, 1]])
        np.testing.assert_allclose(gain(t), np.diag([0.01, 0.02]) @ B, rtol=1e-14)


def test_save_load_round_trip(tmp_path, seed):
    for gain in (as_gain(None, seed), Gain("poly", np.random.default_rng(0).normal(size=(4, 2, 2)), 10.0),
                 Gain.constant(np.eye(2), 10.0)):
        back = Gain.load(gain.save(tmp_path / "g.json"))
        np.testing.assert_array_equal(back.evaluate(seed.timepts), gain.evaluate(seed.timepts))


def test_as_gain_accepts_arrays_callables_and_expressions(seed):
    np.testing.assert_array_equal(as_gain(np.eye(2), seed)(3.0), np.eye(2))
    np.testing.assert_allclose(as_gain(lambda t: t * np.eye(2), seed)(2.0), 2 * np.eye(2))
    expr = ca.diag(ca.vertcat(1.0, 2.0)) * seed.plant.t
    np.testing.assert_allclose(as_gain(expr, seed)(0.5), np.diag([0.5, 1.0]))


@pytest.mark.parametrize("value, match", [
    (np.eye(3), "^gain: L is 3 x 3"),
    (Gain("poly", np.ones((2, 2, 2)), 5.0), r"^gain: L\(t\) was designed on \[0, 5\]"),
])
def test_as_gain_rejects(seed, value, match):
    with pytest.raises(SymilcValueError, match=match):
        as_gain(value, seed)


def test_gain_files_that_are_not_gains(tmp_path, seed):
    listed = tmp_path / "list.json"
    listed.write_text(json.dumps([1, 2, 3]))
    with pytest.raises(SymilcValueError, match="^gain file: holds a JSON list"):
        as_gain(listed, seed)
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"structure": "constant"}))
    with pytest.raises(SymilcValueError, match="^gain file: lacks the key"):
        as_gain(partial, seed)
    with pytest.raises(SymilcValueError, match="^gain file: .* does not exist"):
        as_gain(tmp_path / "missing.json", seed)
    garbage = tmp_path / "garbage.json"
    garbage.write_text("{not json")
    with pytest.raises(SymilcValueError, match="^gain file: .* is not JSON"):
        as_gain(garbage, seed)


def test_unknown_structure():
    with pytest.raises(SymilcValueError, match="^structure: "):
        Gain("spline", np.ones((1, 2, 2)), 1.0)


# --- the fingerprint of the model and task a gain file was made for ----------------------------------------
def _changed(problem, **task):
    from symilc.problem import Problem

    args = dict(reference=problem.reference, horizon=problem.horizon, sample_time=problem.sample_time,
                delay_bounds=problem.delay_bounds, delay=None, x0=problem.x0)
    args.update(task)
    return Problem(problem.plant, **args)


def test_a_gain_file_is_accepted_for_its_own_problem_only(tmp_path, seed):
    path = Gain.constant(np.eye(2), seed.horizon).save(tmp_path / "g.json", seed)
    assert as_gain(path, seed).fingerprint == symilc.gain.fingerprint(seed)
    other = _changed(seed, delay_bounds=(0.05, 0.08))
    with pytest.raises(SymilcValueError, match=r"delay bounds: \[0.02, 0.05\] \(gain\) vs \[0.05, 0.08\] \(here\)"):
        as_gain(path, other)
    with pytest.raises(SymilcValueError, match="reference y_d differs.*--force"):
        as_gain(path, _changed(seed, reference=ca.vertcat(seed.plant.t, 1)))
    with pytest.raises(SymilcValueError, match=r"sample time dT: 0.05 \(gain\) vs 0.1 \(here\)"):
        as_gain(path, _changed(seed, sample_time=0.1))
    forced = as_gain(path, other, force=True)
    assert forced.info["forced"] == ["delay bounds: [0.02, 0.05] (gain) vs [0.05, 0.08] (here)"]
    assert as_gain(path, _changed(seed, x0=[0.5, 0.5])).shape == (2, 2)   # x_1(0) is not part of the design


def test_a_changed_plant_changes_the_fingerprint(seed):
    linear = symilc.load_problem("linear_delay")
    gain = Gain.constant(np.eye(2), seed.horizon)
    gain.fingerprint = symilc.gain.fingerprint(seed)
    differs = symilc.gain.fingerprint_differences(gain, linear)
    assert "plant (f, B, w, g, v, history or parameters) differs" in differs and any("model name" in d for d in differs)


def test_hand_written_gain_files_without_a_fingerprint_are_taken_as_they_are(tmp_path, seed):
    path = tmp_path / "hand.json"
    path.write_text(json.dumps({"structure": "constant", "coefficients": [[1.0, 0.0], [0.0, 1.0]], "horizon": 10.0}))
    assert as_gain(path, seed).fingerprint is None


def test_synthesize_stamps_its_gain(seed):
    problem = symilc.load_problem("linear_delay")
    assert symilc.synthesize(problem).gain.fingerprint == symilc.gain.fingerprint(problem)
