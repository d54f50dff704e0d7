"""The trial simulator against an independent reference (scipy DOP853, method of steps)."""


import casadi as ca
import numpy as np
import pytest
from delay_reference import solve_delay_reference
from scipy.linalg import expm

import symilc
from symilc.errors import SymilcValueError
from symilc.simulation import trial_function


@pytest.fixture(scope="module")
def wellposed():
    return symilc.load_problem("wellposed_example")


def wellposed_rhs(t, x, xt, u, disturbances=True):
    """The well-posed model written out in numpy, independently of its CasADi file."""
    B = np.array([[2 + np.sin(0.5 * t), 1], [-0.5, 1 + 0.5 * np.cos(0.3 * t)]])
    f = np.array([-2 * x[0] + 3 * np.sin(xt[1]), -5 * x[1] + 2 * np.cos(xt[0])])
    w = np.array([0.4, 0.6]) * np.cos(0.1 * np.pi * t)
    return f + B @ u + (w if disturbances else 0)


def wellposed_output(x, t):
    v = np.array([0.1, 0.2])[None] * np.sin(0.1 * np.pi * t)[:, None]
    return np.stack([2 * x[:, 0] + np.sin(x[:, 1]), x[:, 1] + 0.5 * np.cos(x[:, 0])], axis=1) + v


@pytest.fixture(scope="module")
def rough_input(wellposed):
    return np.random.default_rng(0).normal(size=(wellposed.N + 1, 2))


@pytest.fixture(scope="module")
def reference_zoh(wellposed, rough_input):
    x = solve_delay_reference(wellposed_rhs, wellposed.x0, rough_input, wellposed.timepts, 0.037)
    return wellposed_output(x, wellposed.timepts)


def test_held_input_matches_reference(wellposed, rough_input, reference_zoh):
    result = symilc.simulate(wellposed, rough_input, delay=0.037)
    assert result.success, result.message
    assert np.max(np.abs(result.y - reference_zoh)) <= 1e-8


def test_linear_input_matches_reference(wellposed, rough_input):
    x = solve_delay_reference(wellposed_rhs, wellposed.x0, rough_input, wellposed.timepts, 0.037, hold="linear")
    result = symilc.simulate(wellposed, rough_input, delay=0.037, hold="linear")
    assert np.max(np.abs(result.y - wellposed_output(x, wellposed.timepts))) <= 1e-6


def test_batched_call_matches_reference_and_single_calls(wellposed, rough_input, reference_zoh):
    delays = np.array([0.02, 0.037, 0.05])
    batch = symilc.simulate_batch(wellposed, np.stack([rough_input] * 3), delay=delays)
    assert np.max(np.abs(batch[1].y - reference_zoh)) <= 1e-8
    for d, res in zip(delays, batch):
        single = symilc.simulate(wellposed, rough_input, delay=d)
        np.testing.assert_array_equal(res.y, single.y)
        assert res.delay == d


def test_order_four_in_the_substeps(wellposed, rough_input, reference_zoh):
    """The grid aligned with the delay's echoes keeps RK4's order: doubling the steps divides the error by ~16."""
    coarse = np.max(np.abs(symilc.simulate(wellposed, rough_input, delay=0.037, substeps=3).y - reference_zoh))
    fine = np.max(np.abs(symilc.simulate(wellposed, rough_input, delay=0.037, substeps=6).y - reference_zoh))
    assert 8 < coarse / fine < 40


@pytest.mark.parametrize("delay", [0.02, 0.05])
def test_delay_at_the_bounds(wellposed, rough_input, delay):
    """tau = dT (tau mod dT = 0) and a delay below half a sample both stay accurate."""
    x = solve_delay_reference(wellposed_rhs, wellposed.x0, rough_input, wellposed.timepts, delay)
    result = symilc.simulate(wellposed, rough_input, delay=delay)
    assert np.max(np.abs(result.y - wellposed_output(x, wellposed.timepts))) <= 2e-8


def test_without_disturbances(wellposed, rough_input):
    x = solve_delay_reference(lambda t, x, xt, u: wellposed_rhs(t, x, xt, u, False), wellposed.x0, rough_input,
                              wellposed.timepts, 0.037)
    y = np.stack([2 * x[:, 0] + np.sin(x[:, 1]), x[:, 1] + 0.5 * np.cos(x[:, 0])], axis=1)
    result = symilc.simulate(wellposed, rough_input, delay=0.037, disturbances=False)
    assert np.max(np.abs(result.y - y)) <= 1e-8


def test_linear_delay_plant_exact_when_delay_is_a_sample():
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
    result = symilc.simulate(problem, u[:, None])
    assert np.max(np.abs(result.x[:, 0] - np.array(x))) <= 1e-9


def test_divergence_stops_with_time_and_state():
    """The paper's example with u = 0 grows like e^{5t}; past a declared bound the trial stops."""
    seed = symilc.load_problem("seed_example")
    free = symilc.simulate(seed, np.zeros((seed.N + 1, 2)))
    assert free.success and free.x[-1, 1] > 1e19  # x2 ~ e^{5t}: FINDINGS.md has x(10) ~ [7.9e8, 8.8e20]
    np.testing.assert_allclose(free.x[40], [89, 3.7e3], rtol=0.02)
    seed = seed.replace(plant=seed.plant.replace(state_bound=1e4))
    result = symilc.simulate(seed, np.zeros((seed.N + 1, 2)))
    assert not result.success
    assert result.message.startswith("trial diverged at t = 2.")
    assert "|x_2|" in result.message and "state bound 1e+04" in result.message
    assert np.isnan(result.y[-1]).all() and np.isfinite(result.y[0]).all()


def test_non_finite_state_stops():
    plant = symilc.Plant(1, 1, 1, name="finite escape")
    plant.set_dynamics(f=plant.x**2, B=1.0)  # x' = x^2 from x(0) = 1 escapes at t = 1
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.1, delay_bounds=(0, 0.1), x0=[1.0])
    result = symilc.simulate(problem, np.zeros((problem.N + 1, 1)))
    assert not result.success and "non-finite" in result.message


def test_history_function_is_used():
    plant = symilc.Plant(1, 1, 1, name="history")
    plant.set_dynamics(f=plant.x_tau, B=1.0)  # x' = x(t - 1): x(t) = 1 + integral of history
    plant.set_output(g=plant.x)
    plant.set_history(plant.t)  # x(t) = t for t < 0
    problem = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.1, delay_bounds=(1.0, 1.0),
                             delay=1.0, x0=[0.0])
    result = symilc.simulate(problem, np.zeros((problem.N + 1, 1)))
    t = problem.timepts
    # on [0, 1]: x' = t - 1; on [1, 2]: x' = x(t - 1) = (t-1)^2/2 - (t-1), from x(1) = -1/2
    exact = np.where(t <= 1, 0.5 * t**2 - t, -0.5 + (t - 1) ** 3 / 6 - (t - 1) ** 2 / 2)
    np.testing.assert_allclose(result.x[:, 0], exact, atol=1e-12)


def test_parameters_and_noise_enter(wellposed):
    plant = symilc.Plant(1, 1, 1, name="param")
    k = plant.parameter("k", nominal=1.0, bounds=(0.5, 2.0))
    plant.set_dynamics(f=-k * plant.x, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0, 0.1), x0=[1.0])
    zero = np.zeros((problem.N + 1, 1))
    result = symilc.simulate(problem, zero, params=[2.0])
    np.testing.assert_allclose(result.x[:, 0], np.exp(-2 * problem.timepts), rtol=1e-7)  # RK4, h = dT/8
    noisy = symilc.simulate(problem, zero, output_noise=np.full((problem.N + 1, 1), 0.5))
    np.testing.assert_allclose(noisy.y[:, 0] - noisy.x[:, 0], 0.5)
    pushed = symilc.simulate(problem, zero, state_noise=np.ones((problem.N + 1, 1)))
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
    A_u, A_x = jac(u.T, x0, 0.037, [1.0], 1.0, 0.0, np.zeros((2, n_s)), np.zeros((2, n_s)))
    A_u = np.array(A_u).reshape(n_s, 2, n_s, 2)  # rows: vec of r x (N+1) = (i, r); cols: (j, m)
    A_x = np.array(A_x).reshape(n_s, 2, 2)
    scale = np.max(np.abs(A_u))
    assert np.max(np.abs(J_u - A_u)) <= 1e-8 * scale
    assert np.max(np.abs(J_x0 - A_x)) <= 1e-8 * np.max(np.abs(A_x))
    assert np.all(J_u[0] == 0) and np.max(np.abs(J_u[:, :, -1, :])) == 0  # causal; u_N is never applied


def test_second_bound_set(wellposed, rough_input):
    """Bounds [0.05, 0.08]: a delay longer than a sample, a buffer of three intervals, fewer in-step lookups."""
    problem = wellposed.replace(delay_bounds=(0.05, 0.08), delay=0.063)
    for delay in (0.05, 0.063, 0.08):
        x = solve_delay_reference(wellposed_rhs, problem.x0, rough_input, problem.timepts, delay)
        result = symilc.simulate(problem, rough_input, delay=delay)
        assert np.max(np.abs(result.y - wellposed_output(x, problem.timepts))) <= 2e-8, delay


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


def test_u_none_is_zero_input(wellposed):
    zero = symilc.simulate(wellposed, np.zeros((wellposed.N + 1, 2)))
    np.testing.assert_array_equal(symilc.simulate(wellposed, None).y, zero.y)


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
