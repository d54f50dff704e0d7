"""The trial simulator against an independent reference (scipy DOP853, method of steps)."""

import math
import os
import subprocess
import sys
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np
import pytest
from delay_reference import solve_delay_reference, wellposed_output, wellposed_rhs, wellposed_rhs_undisturbed
from scipy.linalg import expm

import symilc
from symilc import simulation
from symilc.errors import SymilcValueError, SymilcWarning
from symilc.simulation import trial_function


@pytest.fixture(scope="module")
def wellposed():
    return symilc.load_problem("wellposed_example")


@pytest.fixture(scope="module")
def rough_input(wellposed):
    return np.random.default_rng(0).normal(size=(wellposed.N + 1, 2))


@pytest.fixture(scope="module")
def reference_zoh(wellposed, rough_input):
    x = solve_delay_reference(wellposed_rhs, wellposed.x0, rough_input, wellposed.timepts, 0.037)
    return wellposed_output(x, wellposed.timepts)


BUILDS = ["fixed", "sweep"]


@pytest.mark.parametrize("build", BUILDS)
def test_held_input_matches_reference(wellposed, rough_input, reference_zoh, build):
    result = symilc.simulate(wellposed, rough_input, delay=0.037, build=build)
    assert result.success, result.message
    assert np.max(np.abs(result.y - reference_zoh)) <= 1e-8


@pytest.mark.parametrize("build", BUILDS)
def test_linear_input_matches_reference(wellposed, rough_input, build):
    x = solve_delay_reference(wellposed_rhs, wellposed.x0, rough_input, wellposed.timepts, 0.037, hold="foh")
    result = symilc.simulate(wellposed, rough_input, delay=0.037, hold="foh", build=build)
    assert np.max(np.abs(result.y - wellposed_output(x, wellposed.timepts))) <= 1e-6


def test_batches_match_reference_and_single_calls(wellposed, rough_input, reference_zoh):
    """A batch gives bit-identical results to single calls of its build: the sweep build in CasADi's
    threaded map, the fixed build (one per delay) in SIMD lanes or in C on threads."""
    delays = np.array([0.02, 0.037, 0.05])
    for build in BUILDS:
        batch = symilc.simulate_batch(wellposed, np.stack([rough_input] * 3), delay=delays, build=build)
        assert np.max(np.abs(batch[1].y - reference_zoh)) <= 1e-8
        for d, res in zip(delays, batch):
            np.testing.assert_array_equal(res.y, symilc.simulate(wellposed, rough_input, delay=d, build=build).y)
            assert res.delay == d
    inputs = rough_input + np.random.default_rng(3).normal(scale=0.1, size=(9, *rough_input.shape))
    lanes = symilc.simulate_batch(wellposed, inputs, delay=0.037)  # 9 trials: whole chunks of lanes and a rest
    threads = simulation.simulator(wellposed).run_batch(inputs, delay=0.037, simd=False)
    for k in range(9):
        single = symilc.simulate(wellposed, inputs[k], delay=0.037, build="fixed")
        np.testing.assert_array_equal(lanes[k].y, single.y)
        np.testing.assert_array_equal(threads[k].y, single.y)


def test_order_four_in_the_substeps(wellposed, rough_input, reference_zoh):
    """The grid aligned with the delay's echoes keeps RK4's order: halving the steps divides the error by ~16.

    Sweep build: 3 or 6 uniform steps plus the two echo nodes; fixed build: longest step dT/6 or dT/12
    (every piece of the balanced grid gets exactly twice the steps)."""
    def error(substeps, build):
        y = symilc.simulate(wellposed, rough_input, delay=0.037, substeps=substeps, build=build).y
        return np.max(np.abs(y - reference_zoh))
    assert 8 < error(3, "sweep") / error(6, "sweep") < 40
    assert 8 < error(6, "fixed") / error(12, "fixed") < 40


@pytest.mark.parametrize("build", BUILDS)
@pytest.mark.parametrize("delay", [0.02, 0.05])
def test_delay_at_the_bounds(wellposed, rough_input, delay, build):
    """tau = dT (tau mod dT = 0) and a delay below half a sample both stay accurate."""
    x = solve_delay_reference(wellposed_rhs, wellposed.x0, rough_input, wellposed.timepts, delay)
    result = symilc.simulate(wellposed, rough_input, delay=delay, build=build)
    assert np.max(np.abs(result.y - wellposed_output(x, wellposed.timepts))) <= 1e-8


@pytest.mark.parametrize("build", BUILDS)
def test_without_disturbances(wellposed, rough_input, build):
    x = solve_delay_reference(wellposed_rhs_undisturbed, wellposed.x0, rough_input, wellposed.timepts, 0.037)
    y = np.stack([2 * x[:, 0] + np.sin(x[:, 1]), x[:, 1] + 0.5 * np.cos(x[:, 0])], axis=1)
    result = symilc.simulate(wellposed, rough_input, delay=0.037, disturbances=False, build=build)
    assert np.max(np.abs(result.y - y)) <= 1e-8


@pytest.mark.parametrize("build", BUILDS)
def test_linear_delay_plant_exact_when_delay_is_a_sample(build):
    """x' = a x + b x(t - dT) + u, held u, history 1: exact by the method of steps.

    On [t_i, t_{i+1}], y_j(s) = x(t_{i-j} + s) for j = 0..i obey y_j' = a y_j + b y_{j+1} + u_{i-j}
    (y_{i+1} = 1, the history): a constant-coefficient system, solved exactly by one expm.
    """
    a, b, dT = -1.0, 0.5, 0.1
    plant = symilc.Plant(1, 1, 1, name="scalar delay")
    plant.set_dynamics(f=a * plant.x + b * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=ca.sin(plant.t), horizon=2.0, sample_time=dT,
                             delay_bounds=(dT, dT), delay=dT, x0=[1.0])
    u = np.cos(np.arange(problem.N + 1))
    x = [1.0]
    for i in range(problem.N):
        k = i + 1                       # chain y_0..y_i, plus a constant state 1 in the last slot
        A = np.zeros((k + 1, k + 1))
        for j in range(k):
            A[j, j] = a
            A[j, k] += u[i - j]
            if j + 1 < k:
                A[j, j + 1] = b
            else:
                A[j, k] += b            # y_{i+1} is the history x = 1
        start = np.array([x[i - j] for j in range(k)] + [1.0])
        x.append((expm(A * dT) @ start)[0])
    result = symilc.simulate(problem, u[:, None], build=build)
    assert np.max(np.abs(result.x[:, 0] - np.array(x))) <= 1e-9


def test_divergence_stops_with_time_and_state():
    """The paper's example with u = 0 grows like e^{5t}; past a declared bound the trial stops. Without one it runs
    to the end, and its own error estimate says that the fixed step does not resolve it (below)."""
    seed = symilc.load_problem("seed_example")
    free = symilc.simulate(seed, np.zeros((seed.N + 1, 2)))
    assert not free.success and free.inaccurate and free.error_estimate > 1e-4
    assert free.message.startswith("trial inaccurate: its error estimate") and "--method implicit" in free.message

    def seed_rhs(t, x, xt, u):  # the printed example, u = 0, with its w (written out here, not read from the model)
        w = np.array([0.4, 0.6]) * np.cos(0.1 * np.pi * t)
        return np.array([2 * x[0] + 3 * np.sin(xt[1]), 5 * x[1] + 2 * np.cos(xt[0])]) + w

    early = seed.timepts[:41]  # [0, 2] against the independent reference, then a bound for the rest
    x = solve_delay_reference(seed_rhs, seed.x0, np.zeros((41, 2)), early, seed.delay, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(free.x[:21], x[:21], rtol=5e-7)  # [0, 1]
    # past t = 1 the term 3 sin(x2(t - tau)) oscillates at about 5 x2 > 100 rad/s, faster than the fixed RK4 step
    # dT/6 resolves; its amplitude is bounded, so the state still follows the reference to 1 % up to t = 2
    np.testing.assert_allclose(free.x[21:41], x[21:], rtol=1e-2)
    # from t = 2 on, x2' = 5 x2 + d with |d| <= 2 + 0.6: x2(10) lies within (x2(2) -+ 2.6/5) e^{5 * 8}
    low, high = ((free.x[40, 1] + s * 2.6 / 5) * np.exp(40.0) for s in (-1, 1))
    assert low * (1 - 1e-6) <= free.x[-1, 1] <= high * (1 + 1e-6) and low > 8e20
    seed = seed.replace(plant=seed.plant.replace(state_bound=1e4))
    result = symilc.simulate(seed, np.zeros((seed.N + 1, 2)))
    assert not result.success
    assert result.message.startswith("trial diverged at t = 2.")
    assert "|x_2|" in result.message and "state bound 1e+04" in result.message
    assert np.isnan(result.y[-1]).all() and np.isfinite(result.y[0]).all()


@pytest.mark.parametrize("build", BUILDS)
def test_non_finite_state_stops(build):
    plant = symilc.Plant(1, 1, 1, name="finite escape")
    plant.set_dynamics(f=plant.x**2, B=1.0)  # x' = x^2 from x(0) = 1 escapes at t = 1
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.1, delay_bounds=(0, 0.1), x0=[1.0])
    result = symilc.simulate(problem, np.zeros((problem.N + 1, 1)), build=build)
    assert not result.success and ("non-finite" in result.message or "crossed the state limit" in result.message)
    assert result.message.startswith(("trial diverged at t = 1", "trial diverged at t = 0.9"))


@pytest.mark.parametrize("build", BUILDS)
def test_history_function_is_used(build):
    plant = symilc.Plant(1, 1, 1, name="history")
    plant.set_dynamics(f=plant.x_tau, B=1.0)  # x' = x(t - 1): x(t) = 1 + integral of history
    plant.set_output(g=plant.x)
    plant.set_history(plant.t)  # x(t) = t for t < 0
    problem = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.1, delay_bounds=(1.0, 1.0),
                             delay=1.0, x0=[0.0])
    result = symilc.simulate(problem, np.zeros((problem.N + 1, 1)), build=build)
    t = problem.timepts
    # on [0, 1]: x' = t - 1; on [1, 2]: x' = x(t - 1) = (t-1)^2/2 - (t-1), from x(1) = -1/2
    exact = np.where(t <= 1, 0.5 * t**2 - t, -0.5 + (t - 1) ** 3 / 6 - (t - 1) ** 2 / 2)
    np.testing.assert_allclose(result.x[:, 0], exact, atol=1e-12)


@pytest.mark.parametrize("build", BUILDS)
def test_parameters_and_noise_enter(build):
    plant = symilc.Plant(1, 1, 1, name="param")
    k = plant.parameter("k", nominal=1.0, bounds=(0.5, 2.0))
    plant.set_dynamics(f=-k * plant.x, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0, 0.1), x0=[1.0])
    zero = np.zeros((problem.N + 1, 1))
    result = symilc.simulate(problem, zero, params=[2.0], build=build)
    np.testing.assert_allclose(result.x[:, 0], np.exp(-2 * problem.timepts), rtol=1e-7)  # RK4, h = dT/8
    noisy = symilc.simulate(problem, zero, output_noise=np.full((problem.N + 1, 1), 0.5), build=build)
    np.testing.assert_allclose(noisy.y[:, 0] - noisy.x[:, 0], 0.5)
    pushed = symilc.simulate(problem, zero, state_noise=np.ones((problem.N + 1, 1)), build=build)
    np.testing.assert_allclose(pushed.x[:, 0], 1.0, atol=1e-12)  # x' = -x + 1 from x(0) = 1 stays at 1


@pytest.mark.parametrize("kwargs, field", [
    (dict(u=np.zeros((3, 2))), "u"),
    (dict(u=np.full((201, 2), np.nan)), "u"),
    (dict(delay=0.06), "delay"),
    (dict(x0=[1.0]), "x0"),
    (dict(hold="cubic"), "hold"),
    (dict(state_noise=np.zeros((5, 2))), "state_noise"),
    (dict(params=[1.0]), "params"),
    (dict(substeps=0), "substeps"),
])
def test_bad_input(wellposed, kwargs, field):
    kwargs.setdefault("u", np.zeros((wellposed.N + 1, 2)))
    with pytest.raises(SymilcValueError, match=f"^{field}: .*; "):
        symilc.simulate(wellposed, **kwargs)


def test_the_old_name_of_the_first_order_hold_still_runs_it(wellposed):
    """hold="linear", the old name of "foh" for u, runs the first-order hold's trial and warns with the new word."""
    u = np.random.default_rng(4).normal(size=(wellposed.N + 1, 2))
    with pytest.warns(DeprecationWarning, match="hold='foh'"):
        old = symilc.simulate(wellposed, u, hold="linear")
    assert np.array_equal(old.y, symilc.simulate(wellposed, u, hold="foh").y)
    assert not np.allclose(old.y, symilc.simulate(wellposed, u).y)   # not the zero-order hold


def test_batch_bad_input(wellposed):
    with pytest.raises(SymilcValueError, match="^u: "):
        symilc.simulate_batch(wellposed, np.zeros((201, 2)))
    with pytest.raises(SymilcValueError, match="^delay: "):
        symilc.simulate_batch(wellposed, np.zeros((2, 201, 2)), delay=[0.03, 0.07])


def test_jacobian_matches_forward_ad():
    """The batched central differences against CasADi forward AD through the (uncompiled) trial."""
    problem = symilc.load_problem("linear_delay")  # small: N = 40
    plant = problem.plant.replace(f=problem.plant.f + 0.3 * ca.sin(problem.plant.x))  # make it nonlinear
    problem = problem.replace(plant=plant, delay=0.037)
    rng = np.random.default_rng(1)
    u = rng.normal(size=(problem.N + 1, 2))
    x0 = np.array([0.3, -0.2])
    J_u, J_x0 = symilc.simulate_jacobian(problem, u, x0=x0)
    trial = trial_function(problem)
    args = trial.mx_in()
    _, y = trial(*args)
    jac = ca.Function("trial_jacobian", args, [ca.jacobian(ca.vec(y), ca.vec(args[0])), ca.jacobian(ca.vec(y), args[1])])
    n_s = problem.N + 1
    A_u, A_x = jac(u.T, x0, 0.037, [1.0], 1.0, 0.0, np.zeros((2, n_s)), np.zeros((2, n_s)), np.zeros((2, n_s)))
    A_u = np.array(A_u).reshape(n_s, 2, n_s, 2)  # rows: vec of r x (N+1) = (i, r); cols: (j, m)
    A_x = np.array(A_x).reshape(n_s, 2, 2)
    scale = np.max(np.abs(A_u))
    assert np.max(np.abs(J_u - A_u)) <= 1e-8 * scale
    assert np.max(np.abs(J_x0 - A_x)) <= 1e-8 * np.max(np.abs(A_x))
    assert np.all(J_u[0] == 0) and np.max(np.abs(J_u[:, :, -1, :])) == 0  # causal; u_N is never applied


@pytest.mark.parametrize("build", BUILDS)
def test_second_bound_set(wellposed, rough_input, build):
    """Bounds [0.05, 0.08]: a delay longer than a sample, a buffer of three intervals, fewer in-step lookups."""
    problem = wellposed.replace(delay_bounds=(0.05, 0.08), delay=0.063)
    for delay in (0.05, 0.063, 0.08):
        x = solve_delay_reference(wellposed_rhs, problem.x0, rough_input, problem.timepts, delay)
        result = symilc.simulate(problem, rough_input, delay=delay, build=build)
        assert np.max(np.abs(result.y - wellposed_output(x, problem.timepts))) <= 1e-8, delay


@pytest.mark.parametrize("kwargs, field", [
    (dict(u="zero"), "u"),
    (dict(u=[[0.0, 1.0], [2.0]]), "u"),
    (dict(delay="tau2"), "delay"),
    (dict(x0=["a", "b"]), "x0"),
    (dict(params="nominal"), "params"),
    (dict(output_noise=object()), "output_noise"),
])
def test_non_numeric_input_names_the_field(wellposed, kwargs, field):
    kwargs.setdefault("u", np.zeros((wellposed.N + 1, 2)))
    with pytest.raises(symilc.SymilcTypeError, match=f"^{field}: .*; "):
        symilc.simulate(wellposed, **kwargs)
    with pytest.raises(symilc.SymilcTypeError, match="^u: "):
        symilc.simulate_batch(wellposed, "zero")


@pytest.mark.parametrize("build", BUILDS)
def test_u_none_is_zero_input(wellposed, build):
    zero = symilc.simulate(wellposed, np.zeros((wellposed.N + 1, 2)), build=build)
    np.testing.assert_array_equal(symilc.simulate(wellposed, None, build=build).y, zero.y)


@pytest.mark.parametrize("call", [symilc.simulate, symilc.simulate_batch, symilc.simulate_jacobian])
def test_not_a_problem(call):
    with pytest.raises(symilc.SymilcTypeError, match="^problem: is a NoneType; "):
        call(None, np.zeros((3, 1)))


def test_a_changed_plant_is_a_new_problem_with_its_own_trial():
    plant = symilc.Plant(1, 1, 1, name="changed")
    plant.set_dynamics(f=-plant.x, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0, 0.1), x0=[1.0])
    zero = np.zeros((problem.N + 1, 1))
    first = symilc.simulate(problem, zero).x[-1, 0]
    with pytest.raises(symilc.SymilcValueError, match="^plant.set_dynamics: 'changed' is frozen"):
        plant.set_dynamics(f=-2 * plant.x, B=1.0)
    faster = problem.replace(plant=plant.replace(f=-2 * plant.x))
    second = symilc.simulate(faster, zero).x[-1, 0]
    assert first == pytest.approx(np.exp(-1.0), rel=1e-7) and second == pytest.approx(np.exp(-2.0), rel=1e-7)
    assert symilc.simulate(problem, zero).x[-1, 0] == first


def test_cache_folder_falls_back_when_unwritable(tmp_path, monkeypatch):
    from symilc.simulation import cache_dir
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("SYMILC_CACHE", str(blocked / "sub"))   # cannot be created under a file
    assert cache_dir() != blocked / "sub"
    monkeypatch.setenv("SYMILC_CACHE", str(tmp_path / "cache"))
    assert cache_dir() == tmp_path / "cache" and (tmp_path / "cache").is_dir()


def decay_problem(horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.1), name="decay"):
    """x' = -x from x(0) = 1 (x(t) = e^-t), with a delay the dynamics ignore."""
    plant = symilc.Plant(1, 1, 1, name=name)
    plant.set_dynamics(f=-plant.x + 0 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=0.0, horizon=horizon, sample_time=sample_time,
                          delay_bounds=delay_bounds, delay=0.05, x0=[1.0])


def test_cache_key_follows_everything_the_trial_depends_on(wellposed):
    """Problems that differ only in horizon (same N) or delay bounds never share a compiled trial; a
    new but identical Problem does."""
    twin = symilc.load_problem("wellposed_example")
    assert simulation.trial_key(twin, 6, 0.037) == simulation.trial_key(wellposed, 6, 0.037)
    assert simulation._compiled_trial(twin, 6, 0.037) is simulation._compiled_trial(wellposed, 6, 0.037)
    short, long_ = decay_problem(1.0, 0.1), decay_problem(2.0, 0.2)  # N = 10 both
    narrow, wide = decay_problem(delay_bounds=(0.0, 0.1)), decay_problem(delay_bounds=(0.0, 0.3))
    for delay in (None, 0.05):
        assert simulation.trial_key(short, 6, delay) != simulation.trial_key(long_, 6, delay)
        assert simulation.trial_key(narrow, 6, delay) != simulation.trial_key(wide, 6, delay)
    assert simulation.trial_key(narrow, 6, None) != simulation.trial_key(narrow, 7, None)
    assert simulation.trial_key(wellposed, 6, 0.037) != simulation.trial_key(wellposed, 7, 0.037)
    assert simulation.trial_key(wellposed, 6, 0.037) != simulation.trial_key(wellposed, 6, 0.038)
    # the decay ignores its delay: an exact flow, whose fixed build depends on neither the substeps nor the delay
    assert simulation.exact_flow(narrow) and not simulation.exact_flow(wellposed)
    assert simulation.trial_key(narrow, 6, 0.05) == simulation.trial_key(narrow, 7, 0.06)
    for build in BUILDS:
        for p in (short, long_, narrow, wide):
            result = symilc.simulate(p, None, build=build)
            np.testing.assert_allclose(result.x[:, 0], np.exp(-p.timepts), rtol=1e-7)


def test_a_warm_start_builds_no_graph(wellposed, monkeypatch):
    """With the library on disk, a fresh process (nothing in memory) runs the trial without building a graph."""
    expected = symilc.simulate(wellposed, None, delay=0.037, build="fixed").y
    monkeypatch.setattr(simulation, "_TRIALS", OrderedDict())
    monkeypatch.setattr(simulation, "_PROBLEMS", OrderedDict())
    for name in ("_fixed_parts", "_fixed_trial", "_sweep_trial"):
        monkeypatch.setattr(simulation, name, lambda *a: pytest.fail("a graph was built"))
    fresh = symilc.load_problem("wellposed_example")
    result = symilc.simulate(fresh, None, delay=0.037)  # automatic: the fixed build, found on disk
    np.testing.assert_array_equal(result.y, expected)


def test_the_build_is_chosen_automatically(tmp_path, monkeypatch):
    """The fixed build for single trials and batches over up to 8 delays, the sweep build for more: the
    choice depends on the call alone."""
    monkeypatch.setenv("SYMILC_CACHE", str(tmp_path))  # nothing on disk
    monkeypatch.setattr(simulation, "_TRIALS", OrderedDict())
    plant = symilc.Plant(1, 1, 1, name="automatic choice")
    plant.set_dynamics(f=-plant.x + 0.5 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.1),
                             delay=0.05, x0=[1.0])
    m = simulation.step_choice(problem).substeps
    built = lambda delay: any(k.startswith(simulation.trial_key(problem, m, delay)) for k in simulation._TRIALS)  # noqa: E731
    single = symilc.simulate(problem, None, delay=0.03)
    assert built(0.03) and not built(None)
    reference = solve_delay_reference(lambda t, x, xt, u: -x + 0.5 * xt + u, [1.0], np.zeros((problem.N + 1, 1)),
                                      problem.timepts, 0.03)
    np.testing.assert_allclose(single.x, reference, rtol=1e-7)
    delays = np.linspace(0.0, 0.1, 9)
    symilc.simulate_batch(problem, np.zeros((9, problem.N + 1, 1)), delay=delays)
    assert built(None) and not built(delays[1])
    symilc.simulate_batch(problem, np.zeros((2, problem.N + 1, 1)), delay=delays[:2])
    assert built(delays[1])
    # a plant that ignores its delay is an exact flow: one fixed build for every delay, never the sweep
    decay = decay_problem(name="automatic choice, exact")
    symilc.simulate_batch(decay, np.zeros((9, decay.N + 1, 1)), delay=delays)
    m = simulation.step_choice(decay).substeps
    assert not any(k.startswith(simulation.trial_key(decay, m, None)) for k in simulation._TRIALS)
    assert any(k.startswith(simulation.trial_key(decay, m, 0.05)) for k in simulation._TRIALS)


HISTORY_MODEL = """
import symilc

def problem():
    plant = symilc.Plant(1, 1, 1, name="history independence")
    plant.set_dynamics(f=-plant.x + 0.5 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=0.0, horizon=0.6, sample_time=0.1, delay_bounds=(0.0, 0.1),
                          delay=0.05, x0=[1.0])
"""
HISTORY_CALLS = """
import sys, numpy as np, symilc
problem = symilc.load_problem(sys.argv[1])
u = np.random.default_rng(4).normal(size=(problem.N + 1, 1))
for delay in np.linspace(0.0, 0.1, int(sys.argv[3])):
    symilc.simulate(problem, u, delay=delay)
single = symilc.simulate(problem, u, delay=0.037).y
batch = np.stack([r.y for r in symilc.simulate_batch(problem, np.stack([u, -u]), delay=[0.037, 0.061])])
sweep = symilc.simulate(problem, u, delay=0.037, build="sweep").y
np.savez(sys.argv[2], single=single, batch=batch, sweep=sweep)
"""


def test_the_same_call_gives_the_same_bits_whatever_ran_before(tmp_path):
    """The build follows from the call's arguments alone: a trial and a batch at tau = 0.037 are bit-identical
    whether they run first in a fresh process or after 12 other delays (each process with an empty cache; the
    old rule gave the first 8 delays the fixed build, later ones the sweep build)."""
    model = tmp_path / "history.py"
    model.write_text(HISTORY_MODEL)
    runs = {}
    for others in (0, 12):
        env = dict(os.environ, SYMILC_CACHE=str(tmp_path / f"cache{others}"))
        subprocess.run([sys.executable, "-c", HISTORY_CALLS, str(model), str(tmp_path / f"{others}.npz"), str(others)],
                       env=env, check=True)
        runs[others] = np.load(tmp_path / f"{others}.npz")
    for name in ("single", "batch"):
        np.testing.assert_array_equal(runs[12][name], runs[0][name])
    assert 0 < np.max(np.abs(runs[0]["sweep"] - runs[0]["single"])) < 1e-6   # the builds differ: a switch would show


def test_threads_give_the_serial_results(wellposed, rough_input):
    """simulate and simulate_batch on one Problem from 8 threads: the same results as serial calls."""
    inputs = rough_input + np.random.default_rng(5).normal(scale=0.2, size=(8, *rough_input.shape))
    jobs = [("simulate", k, build) for k in range(8) for build in BUILDS] + [("batch", k, None) for k in range(4)]

    def run(job):
        kind, k, build = job
        if kind == "simulate":
            return symilc.simulate(wellposed, inputs[k], delay=0.037, build=build).y
        return np.stack([r.y for r in symilc.simulate_batch(wellposed, inputs[k:k + 5], delay=0.037)])

    serial = [run(job) for job in jobs]
    with ThreadPoolExecutor(8) as pool:
        threaded = list(pool.map(run, jobs * 4))
    for got, want in zip(threaded, serial * 4):
        np.testing.assert_array_equal(got, want)


def test_without_any_compiler_the_casadi_vm_runs(tmp_path, monkeypatch):
    monkeypatch.setattr(simulation, "_TRIALS", OrderedDict())
    monkeypatch.setenv("CC", str(tmp_path / "no-cc"))
    monkeypatch.setenv("CXX", str(tmp_path / "no-c++"))
    problem = decay_problem(name="no compiler")
    for build in BUILDS:
        result = symilc.simulate(problem, None, build=build)
        np.testing.assert_allclose(result.x[:, 0], np.exp(-problem.timepts), rtol=1e-7)
        assert not simulation._compiled_trial(problem, 6, None if build == "sweep" else 0.05).compiled
    batch = symilc.simulate_batch(problem, np.zeros((3, problem.N + 1, 1)), delay=[0.0, 0.05, 0.1])
    for r in batch:
        np.testing.assert_allclose(r.x[:, 0], np.exp(-problem.timepts), rtol=1e-7)


def test_without_a_cxx_compiler_batches_run_the_c_build_on_threads(monkeypatch):
    monkeypatch.setattr(simulation, "_TRIALS", OrderedDict())
    monkeypatch.setenv("CXX", "/no/such/c++")
    problem = decay_problem(name="no c++")
    inputs = np.random.default_rng(2).normal(size=(5, problem.N + 1, 1))
    batch = symilc.simulate_batch(problem, inputs, delay=0.05)
    assert simulation._compiled_trial(problem, 6, 0.05).lanes() is None
    for k in range(5):
        np.testing.assert_array_equal(batch[k].y, symilc.simulate(problem, inputs[k], build="fixed").y)


def _history_jump_problem(dT: float) -> symilc.Problem:
    """u' = -u(t - 1) on [0, 10], history 0 for t < 0, u(0) = 1 (the DDE test problem with a jump at t = 0)."""
    plant = symilc.Plant(1, 1, 1, name="history jump")
    plant.set_dynamics(f=-plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    plant.set_history(0 * plant.t)
    return symilc.Problem(plant, reference=0.0, horizon=10.0, sample_time=dT, delay_bounds=(1.0, 1.0),
                          delay=1.0, x0=[1.0])


def _steps_solution(t: np.ndarray) -> np.ndarray:
    """u' = -u(t - 1), u = 0 for t < 0, u(0) = 1, by the method of steps: on [k, k+1],
    u(t) = sum_{j <= k} (-1)^j (t - j)^j / j! (each step integrates the previous piece once)."""
    out = np.zeros_like(t)
    for j in range(int(np.ceil(t.max())) + 1):
        out += np.where(t >= j, (-1.0) ** j * np.maximum(t - j, 0.0) ** j / math.factorial(j), 0.0)
    return out


@pytest.mark.parametrize("build", BUILDS)
@pytest.mark.parametrize("dT", [0.1, 0.05])
def test_a_history_jump_keeps_the_smooth_error(build, dT):
    """The history (0) differs from x(0) = 1: x' jumps at t = tau; the step ending there reads the
    delayed state from the left of t - tau = 0, the step starting there from the right."""
    problem = _history_jump_problem(dT)
    result = symilc.simulate(problem, None, build=build)
    assert result.success, result.message
    assert np.max(np.abs(result.x[:, 0] - _steps_solution(problem.timepts))) <= 1e-8


@pytest.mark.parametrize("build", BUILDS)
def test_a_history_jump_off_the_sample_grid(build):
    """tau = 0.37 with dT = 0.1: the jumps at tau, 2 tau, 3 tau fall inside sample intervals, where the
    grid is cut; against a DOP853 method-of-steps reference."""
    tau = 0.37
    plant = symilc.Plant(1, 1, 1, name="history jump, off grid")
    plant.set_dynamics(f=-0.5 * plant.x + ca.sin(plant.x_tau), B=1.0)
    plant.set_output(g=plant.x)
    plant.set_history(0.2 + 0 * plant.t)
    problem = symilc.Problem(plant, reference=0.0, horizon=3.0, sample_time=0.1, delay_bounds=(0.3, 0.4),
                             delay=tau, x0=[1.0])
    result = symilc.simulate(problem, None, build=build)

    def rhs(t, x, xt, u):
        return -0.5 * x + np.sin(xt) + u

    x = solve_delay_reference(rhs, [1.0], np.zeros((problem.N + 1, 1)), problem.timepts, tau, history=lambda t: [0.2])
    assert np.max(np.abs(result.x - x)) <= 1e-8


def _stiff_problem(lam: float) -> symilc.Problem:
    plant = symilc.Plant(1, 1, 1, name=f"stiff {lam:g}")
    plant.set_dynamics(f=lam * plant.x + 0.3 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.05, delay_bounds=(0.3, 0.4), delay=0.35,
                          x0=[1.0])


def _stiff_exact(lam: float, N: int, lag: int = 7, b: float = 0.3, dT: float = 0.05) -> np.ndarray:
    """x' = lam x + b x(t - lag dT), x = 1 for t <= 0, exactly: on [t_i, t_{i+1}] the chain y_q(s) =
    x(t_{i - q lag} + s), q = 0 .. i // lag, obeys y_q' = lam y_q + b y_{q+1} (the last reads the history
    1), a constant-coefficient system solved by one expm per interval."""
    x = [1.0]
    for i in range(N):
        k = i // lag + 1
        A = np.zeros((k + 1, k + 1))
        for q in range(k):
            A[q, q] = lam
            A[q, q + 1 if q + 1 < k else k] = b
        start = np.array([x[i - q * lag] for q in range(k)] + [1.0])
        x.append((expm(A * dT) @ start)[0])
    return np.array(x)


@pytest.mark.parametrize("lam", [-100.0, -500.0, -1000.0, -5000.0])
def test_stiff_plants_match_the_exact_solution_or_fail(lam):
    """The step is chosen from rho(df/dx) along a probe and the mode error: every trial is within 1e-8
    of the exact solution or says it failed."""
    problem = _stiff_problem(lam)
    result = symilc.simulate(problem, None)
    assert result.steps.chosen and result.steps.stability <= 2.5
    if result.success:
        assert np.max(np.abs(result.x[:, 0] - _stiff_exact(lam, problem.N))) <= 1e-8
    else:
        assert "too stiff" in result.message


def test_a_step_outside_the_stability_region_is_refused():
    """The issue's case: lambda = -500 and 6 given substeps used to grow to 1e30 and report success."""
    result = symilc.simulate(_stiff_problem(-500.0), None, substeps=6)
    assert not result.success and not result.steps.chosen
    assert "outside its stability region" in result.message and "give at least 11 substeps" in result.message
    assert np.isnan(result.x).all()
    batch = symilc.simulate_batch(_stiff_problem(-500.0), np.zeros((3, 41, 1)), substeps=6)
    assert all(not r.success and "stability region" in r.message for r in batch)


def test_a_budget_too_small_for_the_tolerance_is_a_failure():
    """RK4 alone (method "rk4") fails; the default "auto" takes the implicit step instead (tests/test_implicit.py)."""
    steps = symilc.StepPolicy(max_substeps=16, method="rk4")
    result = symilc.simulate(_stiff_problem(-100.0), None, steps=steps)
    assert not result.success and "too stiff for explicit RK4" in result.message and "max_substeps" in result.message
    assert result.message.startswith("trial not run") and "flagged" not in result.message   # no trial ran to flag
    auto = symilc.simulate(_stiff_problem(-100.0), None, steps=symilc.StepPolicy(max_substeps=48))
    assert auto.success and auto.steps.implicit and auto.steps.substeps <= 48
    assert np.max(np.abs(auto.x[:, 0] - _stiff_exact(-100.0, 40))) <= 1e-8
    loose = symilc.simulate(_stiff_problem(-100.0), None, steps=symilc.StepPolicy(tolerance=1e-4, max_substeps=16))
    assert loose.success and loose.steps.substeps <= 16 and not loose.steps.implicit
    assert np.max(np.abs(loose.x[:, 0] - _stiff_exact(-100.0, 40))) <= 1e-4


def test_the_wellposed_step_meets_the_tolerance_with_fewer_than_six_steps(wellposed):
    """The choice takes fewer steps than a fixed minimum of 6 where the tolerance allows, and the probe trial at
    them is within half the tolerance of DOP853 (rtol 1e-13)."""
    choice = simulation.step_choice(wellposed)
    assert choice.ok and choice.chosen and choice.substeps < 6 and choice.radius == pytest.approx(5.0)
    u = np.zeros((wellposed.N + 1, 2))
    reference = solve_delay_reference(wellposed_rhs, wellposed.x0, u, wellposed.timepts, wellposed.delay)
    error = lambda m: np.max(np.abs(symilc.simulate(wellposed, u, substeps=m).x - reference))  # noqa: E731
    assert error(choice.substeps) <= symilc.StepPolicy().tolerance / 2


def test_a_state_past_the_limit_is_a_failure_naming_the_time():
    plant = symilc.Plant(1, 1, 1, name="growth")
    plant.set_dynamics(f=plant.x, B=1.0)  # x = e^t
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=5.0, sample_time=0.1, delay_bounds=(0, 0.1), x0=[1.0])
    result = symilc.simulate(problem, None, steps=symilc.StepPolicy(state_limit=100.0))
    assert not result.success
    assert result.message.startswith("trial diverged at t = 4.7") and "state limit" in result.message


def test_bad_step_policies_name_the_field():
    for kwargs, field in [({"tolerance": 0.0}, "tolerance"), ({"max_substeps": 0}, "max_substeps"),
                          ({"min_substeps": 8, "max_substeps": 4}, "max_substeps"), ({"state_limit": -1}, "state_limit")]:
        with pytest.raises(SymilcValueError, match=field):
            symilc.StepPolicy(**kwargs)
    with pytest.raises(symilc.SymilcTypeError, match="steps"):
        symilc.simulate(_stiff_problem(-100.0), None, steps={"tolerance": 1e-6})


def test_every_function_in_simd_lanes_matches_the_scalar_library():
    """A plant with every elementary function: the SIMD lanes (libmvec, vector instructions) give the
    single trial's bits, and both agree with CasADi's VM (the scalar C library) to rounding."""
    plant = symilc.Plant(2, 1, 1, name="every function")
    x, xt = plant.x, plant.x_tau
    a = 0.5 * ca.tanh(x[0])
    terms = [ca.tanh(xt[1]), ca.atan(x[1]), ca.sqrt(1 + x[0] ** 2), ca.sin(x[1]) * ca.cos(xt[0]), ca.exp(-x[0] ** 2),
             ca.log(2 + x[1] ** 2), ca.tan(a), ca.asin(a), ca.acos(a), ca.sinh(a), ca.cosh(a), ca.asinh(x[1]),
             ca.acosh(2 + x[0] ** 2), ca.atanh(a), ca.expm1(a), ca.log1p(a + 1), ca.erf(x[1]),
             ca.atan2(x[0], 1 + x[1] ** 2), ca.hypot(x[0], x[1]), ca.fabs(x[1]), ca.fmin(x[0], x[1]),
             ca.fmax(x[0], xt[1]), ca.power(1 + x[0] ** 2, 0.7), ca.sign(x[1]), ca.floor(3 * x[0]), ca.ceil(3 * x[1]),
             ca.if_else(x[0] > 0, x[0], -x[1]), ca.log10(1 + x[1] ** 2), ca.copysign(x[0], x[1])]
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.05 * sum(terms), -2 * x[1] + ca.sqrt(1 + xt[0] ** 2) - 1),
                       B=ca.vertcat(1.0, 0.5))
    plant.set_output(g=x[0])
    problem = symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.02, delay_bounds=(0.01, 0.1),
                             delay=0.037, x0=[0.5, -0.3])
    u = np.random.default_rng(0).normal(size=(9, problem.N + 1, 1))
    batch = symilc.simulate_batch(problem, u, substeps=6)
    assert simulation._compiled_trial(problem, 6, 0.037).lanes() is not None  # the C++ lanes compiled
    vm = trial_function(problem, 0.037)
    zeros = np.zeros((2, problem.N + 1)), np.zeros((1, problem.N + 1)), np.zeros((2, problem.N + 1))
    for k in (0, 4, 8):
        single = symilc.simulate(problem, u[k], substeps=6)
        assert np.array_equal(single.x, batch[k].x)
        scalar = np.array(vm(u[k].T, problem.x0, [], 1, 0, *zeros)[0]).T
        assert np.max(np.abs(scalar - single.x)) <= 1e-13


def test_fmax_and_fmin_break_ties_of_signed_zeros_alike_in_every_build():
    """fmax and fmin of -0 and +0 give the first argument in a lane as in the C build (glibc's choice, which CasADi's
    VM makes too): atan2 of the result against -1 then says -pi or +pi, so a differing sign would move x by 2 pi."""
    plant = symilc.Plant(1, 1, 1, name="signed zero ties")
    q = plant.parameter("q", 0.0)   # a runtime +0: -q is -0, which no constant folding sees
    x = plant.x
    plant.set_dynamics(f=-x + 0.1 * ca.atan2(ca.fmax(-q, q), -1.0) + 0.2 * ca.atan2(ca.fmin(q, -q), -1.0), B=1.0)
    plant.set_output(g=x)
    problem = symilc.Problem(plant, reference=0.0, horizon=0.5, sample_time=0.05, delay_bounds=(0.0, 0.0))
    u = np.zeros((3, problem.N + 1, 1))
    batch = symilc.simulate_batch(problem, u)
    single = symilc.simulate(problem, u[0])
    assert np.array_equal(single.x, batch[2].x)
    exact = (0.1 * -np.pi + 0.2 * np.pi) * (1 - np.exp(-problem.timepts))   # x' = -x + c, x(0) = 0
    np.testing.assert_allclose(single.x[:, 0], exact, atol=1e-9)


_OWN_MATH_CHECK = r"""
#include <stdio.h>
#include <math.h>
#include "vector_math.h"
#include <string.h>
int main(void) {  /* the largest error of our vector tanh and atan against the C library's, in ulp; and how many
                     arguments the scalar forms give other bits than the vector forms */
  double worst_t = 0, worst_a = 0;
  long differ = 0;
  for (long k = 0; k < 400000; ++k) {
    double x = k < 200000 ? -30.0 + 60.0 * k / 200000.0
                          : (k % 2 ? -1 : 1) * pow(10.0, -300.0 + 310.0 * (k - 200000) / 200000.0);
    symilc_v v = (symilc_v){0} + x;
    double t = symilc_own_tanh(v)[0], a = symilc_own_atan(v)[0];
    double t1 = symilc_own_tanh1(x), a1 = symilc_own_atan1(x);
    differ += memcmp(&t, &t1, sizeof t) != 0 || memcmp(&a, &a1, sizeof a) != 0;
    double et = fabs(t - tanh(x)) / fmax(fabs(tanh(x)), 1e-300), ea = fabs(a - atan(x)) / fmax(fabs(atan(x)), 1e-300);
    if (et > worst_t) worst_t = et;
    if (ea > worst_a) worst_a = ea;
  }
  double mz = -0.0;   /* -0 keeps its sign, as in the C library: tanh(-0) = atan(-0) = -0 */
  symilc_v vmz = mz - (symilc_v){0};
  long zeros = !signbit(symilc_own_tanh1(mz)) + !signbit(symilc_own_tanh(vmz)[0]) + !signbit(symilc_own_atan1(mz))
               + !signbit(symilc_own_atan(vmz)[0]);
  printf("%.17g %.17g %ld %ld\n", worst_t / 2.220446049250313e-16, worst_a / 2.220446049250313e-16, differ, zeros);
  return 0;
}
"""


@pytest.mark.parametrize("mvec", [False, True], ids=["own exp", "libmvec exp"])
def test_own_vector_tanh_and_atan_match_the_scalar_library(tmp_path, mvec):
    """Both builds use symilc's own tanh and atan: the vector forms within 2 ulp of the C library's on
    [-30, 30] and on |x| from 1e-300 to 1e10, and the scalar forms (the C build's, which branch) bit for bit
    the vector forms' lane, with the C library's exp and with libmvec's."""
    compiler = simulation._compiler()
    if compiler is None:
        pytest.skip("no C compiler")
    if mvec and not simulation._has_mvec(compiler):
        pytest.skip("no libmvec")
    (tmp_path / "vector_math.h").write_text(simulation._template("vector_math.h"))
    (tmp_path / "check.c").write_text(_OWN_MATH_CHECK)
    flags, libraries = (["-march=native"], ["-lmvec", "-lm"]) if mvec else (["-DSYMILC_NO_MVEC"], ["-lm"])
    subprocess.run([compiler, "-O2", "-ffp-contract=off", *flags, "-o", str(tmp_path / "check"),
                    str(tmp_path / "check.c"), *libraries], check=True)
    *ulps, differ, zeros = [float(v) for v in subprocess.run([str(tmp_path / "check")], capture_output=True,
                                                             text=True, check=True).stdout.split()]
    assert max(ulps) <= 2.0, ulps
    assert differ == 0 and zeros == 0


def test_jacobian_spectra_are_each_sample_times_own_eigenvalues():
    """The stepping module's eigenvalues of d(f + w)/dx at each sample time equal numpy's on the Jacobian evaluated
    there alone (a time-varying 3-state plant, so that mixing up the times or the columns shows)."""
    from symilc.stepping import jacobian_spectra

    plant = symilc.Plant(3, 1, 1, name="three modes")
    x, t = plant.x, plant.t
    A = ca.SX([[-1.0, 2.0, 0.0], [0.0, -30.0, 1.0], [0.5, 0.0, -400.0]]) * (1 + 0.5 * ca.sin(t))
    plant.set_dynamics(f=ca.mtimes(A, x) + 0.1 * plant.x_tau, B=ca.DM([[1.0], [0.0], [0.0]]))
    plant.set_output(g=x[0])
    problem = symilc.Problem(plant, reference=0.0 * t, horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.05))
    states = np.random.default_rng(0).standard_normal((problem.N + 1, 3))
    eigs, radii = jacobian_spectra(problem, states, states, [np.zeros(0)])
    for i, ti in enumerate(problem.timepts):
        exact = np.linalg.eigvals(np.array([[-1.0, 2.0, 0.0], [0.0, -30.0, 1.0], [0.5, 0.0, -400.0]])
                                  * (1 + 0.5 * np.sin(ti)))
        np.testing.assert_allclose(np.sort_complex(eigs[0, i]), np.sort_complex(exact), rtol=1e-12)
        assert radii[0, i] == pytest.approx(0.1, rel=1e-12)


def _linear_stiff_problem():
    """x' = A(k) x + B u + w with a fast mode (-2000 at k = 1) and x(t - tau) = x (delay bounds 0): an exact flow."""
    plant = symilc.Plant(2, 1, 1, name="linear stiff")
    x, xt = plant.x, plant.x_tau
    k = plant.parameter("k", 1.0, (0.5, 1.5))
    plant.set_dynamics(f=ca.vertcat(-2000 * k * x[0] + 3 * x[1], -x[1] + 0.5 * xt[0]), B=ca.vertcat(1.0, 2.0),
                       w=ca.vertcat(0.2, -0.1))
    plant.set_output(g=x[0] + x[1])
    return symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.05, delay_bounds=(0.0, 0.0), x0=[1.0, -1.0])


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_a_linear_time_invariant_plant_is_its_exact_flow(hold):
    """A stiff linear plant: every sample interval its matrix exponential (no RK4 step to choose), against
    scipy's Radau on every interval at rtol 1e-12, for two parameter values, the held and the linear input and
    a state noise; a batch gives the single trials' bits."""
    from scipy.integrate import solve_ivp

    problem = _linear_stiff_problem()
    assert simulation.exact_flow(problem)
    rng = np.random.default_rng(3)
    u = rng.normal(size=(problem.N + 1, 1))
    noise = 0.1 * rng.normal(size=(problem.N + 1, 2))
    for k in (0.5, 1.5):
        result = symilc.simulate(problem, u, params=[k], hold=hold, state_noise=noise)
        assert result.success and result.steps.message.startswith("exact") and result.steps.ok
        A = np.array([[-2000 * k, 3.0], [0.5, -1.0]])
        b, w, dT = np.array([1.0, 2.0]), np.array([0.2, -0.1]), problem.sample_time
        x, xs = np.array([1.0, -1.0]), [np.array([1.0, -1.0])]
        for i in range(problem.N):
            def rhs(t, z, i=i):
                s = (t - i * dT) / dT if hold == "foh" else 0.0
                return A @ z + b * ((1 - s) * u[i, 0] + s * u[i + 1, 0]) + w + noise[i]
            x = solve_ivp(rhs, (i * dT, (i + 1) * dT), x, method="Radau", rtol=1e-12, atol=1e-14).y[:, -1]
            xs.append(x)
        assert np.max(np.abs(result.x - np.array(xs))) <= 1e-9
    batch = symilc.simulate_batch(problem, np.stack([u, 2 * u]), params=[1.5], hold=hold, state_noise=noise)
    assert np.array_equal(batch[0].x, symilc.simulate(problem, u, params=[1.5], hold=hold, state_noise=noise).x)


def test_large_sine_arguments_give_the_lanes_bits():
    """The paper's example grows like e^{5t} (|x| ~ 1e21 at T): sin and cos of |x| >= 2^24 are the C library's in
    the single trial (called once) and in the SIMD lanes (libmvec hands each such lane to it), the same bits."""
    problem = symilc.load_problem("seed_example")
    u = 0.3 * np.random.default_rng(0).normal(size=(3, problem.N + 1, 2))
    batch = symilc.simulate_batch(problem, u)
    single = symilc.simulate(problem, u[1])
    assert np.abs(single.x).max() > 1e20
    assert np.array_equal(single.x, batch[1].x) and np.array_equal(single.y, batch[1].y)


def test_the_exact_flows_derivative_loops_are_its_linear_map():
    """An exact flow's trial is affine in (u, x0): its compiled tangent J v is y(u + du, x0 + dx0) - y(u, x0), and
    its adjoint is the tangent's transpose (<J^T dy, v> = <dy, J v>)."""
    from symilc.sensitivities import trial_derivatives

    problem = _linear_stiff_problem()
    derivatives = trial_derivatives(problem, problem.delay)
    assert derivatives.compiled
    rng = np.random.default_rng(5)
    u, x0 = rng.normal(size=(problem.N + 1, 1)), np.array([1.0, -1.0])
    du, dx0, dy = rng.normal(size=(3, problem.N + 1, 1)), rng.normal(size=(3, 2)), rng.normal(size=(3, problem.N + 1, 1))
    point = (u, x0, np.array([1.2]), np.ones(1), np.ones(1))   # disturbances on, linear hold
    tangent = derivatives.jvp(point, du, dx0)
    base = symilc.simulate(problem, u, x0=x0, params=[1.2], hold="foh").y
    for k in range(3):
        moved = symilc.simulate(problem, u + du[k], x0=x0 + dx0[k], params=[1.2], hold="foh").y
        np.testing.assert_allclose(tangent[k], moved - base, atol=1e-11 * max(1.0, np.abs(base).max()))
    gu, gx = derivatives.vjp(point, dy)
    for j in range(3):
        for k in range(3):
            left = np.sum(gu[j] * du[k]) + gx[j] @ dx0[k]
            assert left == pytest.approx(np.sum(dy[j] * tangent[k]), rel=1e-10, abs=1e-12)


def _fake_compiler(folder, script: str):
    path = folder / "cc"
    path.write_text("#!/bin/sh\n" + script)
    path.chmod(0o755)
    return str(path)


def test_a_compiler_failure_is_said_and_never_silently_gives_a_build_without_vector_math(tmp_path):
    """The probe finds libmvec; the real compile then fails (no memory): a warning with the compiler's own line,
    and no second build without libmvec (whose results would differ in the last digits) under the same key."""
    calls = tmp_path / "calls"
    cc = _fake_compiler(tmp_path, f'echo "$@" >> {calls}\ncase "$*" in *probe*) exit 0;; esac\n'
                                  'echo "cc1: out of memory allocating 65536 bytes" >&2; exit 1\n')
    with pytest.warns(SymilcWarning, match="out of memory.*virtual machine"):
        assert not simulation._compile_fixed("int x;", tmp_path / "lib.so", cc, lanes=False)
    assert "SYMILC_NO_MVEC" not in calls.read_text() and not (tmp_path / "lib.so").exists()


def test_a_machine_without_libmvec_builds_without_it(tmp_path):
    cc = _fake_compiler(tmp_path, 'case "$*" in *-lmvec*) exit 1;; esac\nexit 0\n')
    assert not simulation._has_mvec(cc)


def test_richardson_compares_with_the_grid_that_halves_the_longest_step():
    """x' = -3 x + sin t + 0 x(t - tau), x(0) = 1 (x = (3 sin t - cos t) / 10 + 1.1 e^(-3t)), dT = 0.1, tau = 0.035:
    the cuts at tau and 2 tau give pieces shorter than dT / 2, so 1 and 2 substeps are one grid (twice the steps
    would measure no error); ``refinement`` finds the grid whose longest step is half as long, and Richardson against
    it is the true error of the coarse trial to within 10 %."""
    from symilc import stepping

    plant = symilc.Plant(1, 1, 1, name="forced decay")
    plant.set_dynamics(f=-3 * plant.x + ca.sin(plant.t) + 0 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.1, delay_bounds=(0.02, 0.05),
                             delay=0.035, x0=[1.0])
    assert not simulation.exact_flow(problem)
    assert simulation.fixed_grid(0.1, 1, 0.035) == simulation.fixed_grid(0.1, 2, 0.035)
    finer, ratio = simulation.refinement(problem, 1)
    longest = max(simulation.fixed_grid(0.1, 1, 0.035)[1])
    assert max(simulation.fixed_grid(0.1, finer, 0.035)[1]) == pytest.approx(ratio * longest) and ratio <= 0.5
    assert max(simulation.fixed_grid(0.1, finer - 1, 0.035)[1]) > longest / 2   # the fewest such steps
    t = problem.timepts
    exact = (3 * np.sin(t) - np.cos(t)) / 10 + 1.1 * np.exp(-3 * t)
    coarse, fine = (symilc.simulate(problem, None, substeps=m).x[:, 0] for m in (1, finer))
    true = np.max(np.abs(coarse - exact))
    assert stepping.richardson(coarse, symilc.simulate(problem, None, substeps=2).x[:, 0], 4) == 0.0
    assert stepping.richardson(coarse, fine, 4, ratio) == pytest.approx(true, rel=0.1)
