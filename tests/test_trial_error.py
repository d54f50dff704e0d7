"""Every RK4 trial's own error estimate (symilc.stepping: the embedded order-3 companion, damped and calibrated on
the probe) against independent references: the closed form of a mode, tight scipy DOP853 solutions by the method
of steps."""

import importlib.util
import math
import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from delay_reference import seed_rhs, solve_delay_reference, wellposed_rhs

import symilc
from symilc import simulation, stepping

MODELS = Path(__file__).resolve().parents[1] / "models"


def _rk4_pair(mu: complex, h: float, x: complex = 1.0):
    """One RK4 step on x' = mu x and its embedded companion with the FSAL stage, written out here."""
    f = lambda v: mu * v  # noqa: E731
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    x4 = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    k5 = f(x4)
    return x4, x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k5), k4, k5


def test_the_embedded_companion_is_order_three_and_bounds_rk4():
    """x3 = x + h/6 (k1 + 2 k2 + 2 k3 + k5): its local error falls like h^4 (order 3), RK4's like h^5, and the
    difference h/6 |k4 - k5| is |z^4 / 72 (1 - z/2)| (the docstring's closed form), against e^z."""
    mu = -3.0 + 4.0j
    for h in (0.02, 0.01):
        x4, x3, k4, k5 = _rk4_pair(mu, h)
        x4_half, x3_half, _, _ = _rk4_pair(mu, h / 2)
        exact = np.exp(mu * h)
        assert abs(x3 - exact) / abs(x3_half - np.exp(mu * h / 2)) == pytest.approx(16, rel=0.05)
        assert abs(x4 - exact) / abs(x4_half - np.exp(mu * h / 2)) == pytest.approx(32, rel=0.05)
        z = mu * h
        assert abs(h / 6 * (k4 - k5)) == pytest.approx(abs(z**4 / 72 * (1 - z / 2)), rel=1e-9)
        assert abs(x4 - exact) < abs(x4 - x3)
        # RK4's own local error is C_MODE est^(5/4) on a mode at unit amplitude, to leading order
        assert abs(x4 - exact) == pytest.approx(stepping.C_MODE * abs(x4 - x3) ** 1.25, rel=0.1)
    scale = stepping.relative_scale(ca.DM([1.0, -3.0]))
    est = float(ca.Function("e", [], [stepping.embedded_estimate(0.1 / 6, ca.DM([1.0, 4.0]), ca.DM([2.0, 1.0]),
                                                                 scale)])()["o0"])
    assert est == pytest.approx(0.1 / 6 * max(1.0 / 2, 3.0 / 4))   # max over components, relative to 1 + |x|


def _true_error(x, reference) -> float:
    """The trial's largest error, relative where |x| > 1 (as the estimate's)."""
    return float(np.max(np.abs(x - reference) / np.maximum(1.0, np.abs(reference))))


def test_the_papers_example_is_no_longer_a_silent_success():
    """seed_example on [0, 2] under u ~ 0.3 N(0, 1): its term 3 sin(x_2(t - tau)) oscillates faster than any step
    within max_substeps resolves; the trial is inaccurate (1e-3 off a tight DOP853 reference) and now says so, with
    an estimate of that size, where, and what to do."""
    problem = symilc.load_problem("seed_example").replace(horizon=2.0)
    u = np.random.default_rng(0).normal(size=(problem.N + 1, 2)) * 0.3
    reference = solve_delay_reference(seed_rhs, problem.x0, u, problem.timepts, problem.delay, rtol=1e-12,
                                      atol=1e-12)
    result = symilc.simulate(problem, u)
    true = _true_error(result.x, reference)
    assert true > 1e-5
    assert not result.success and result.inaccurate
    assert true / 2 <= result.error_estimate   # the probe's measured error, which this trial shares
    message = result.message
    assert message.startswith("trial inaccurate: its error estimate") and "from t = " in message
    assert "max_substeps = 128" in message and "--substeps" in message and "--method implicit" in message
    assert "smoother input" in message
    batch = symilc.simulate_batch(problem, np.stack([u, u]))
    assert all(r.inaccurate and r.error_estimate == result.error_estimate for r in batch)


def test_a_probe_whose_own_error_the_modes_miss_gets_the_steps_it_needs():
    """seed_example on [0, 1]: the Jacobian's modes ask for one step per sample, the probe's own error there is far
    above the tolerance (the oscillation of 3 sin(x_2(t - tau))); the choice grows the steps by RK4's h^4 rule until
    the probe meets the tolerance, and a trial under u ~ 0.3 N(0, 1) is then within it of a tight DOP853 reference,
    and says so."""
    problem = symilc.load_problem("seed_example").replace(horizon=1.0)
    choice = simulation.step_choice(problem)
    assert choice.ok and choice.substeps > 6 and "the probe trial's own error at fewer steps" in choice.message
    u = np.random.default_rng(0).normal(size=(problem.N + 1, 2)) * 0.3
    reference = solve_delay_reference(seed_rhs, problem.x0, u, problem.timepts, problem.delay, rtol=1e-12,
                                      atol=1e-12)
    result = symilc.simulate(problem, u)
    assert result.success and result.steps.substeps == choice.substeps
    assert _true_error(result.x, reference) <= choice.policy.tolerance and result.error_estimate <= 1e-8


@pytest.fixture(scope="module")
def wellposed():
    return symilc.load_problem("wellposed_example")


@pytest.mark.parametrize("scale, build, below", [(1.0, "fixed", 1.0), (1.0, "sweep", 1.0), (0.3, "fixed", 1.05),
                                                 (0.3, "sweep", 1.05)])
def test_wellposed_trials_succeed_below_their_estimate(wellposed, scale, build, below):
    """The well-posed model under the benchmarks' rough held inputs: success (at the chosen substeps, or re-run at
    those their estimate asks for), and the true error against DOP853 (rtol 1e-13) below the estimate in both
    builds. Under u ~ N(0, 1) the estimate is about twice the true error; under 0.3 N(0, 1), closer to the probe,
    it is the error itself, 1 % (fixed) and 3 % (sweep) below it: ``below`` is how far the true error may exceed
    it."""
    u = np.random.default_rng(0).normal(size=(wellposed.N + 1, 2)) * scale
    reference = solve_delay_reference(wellposed_rhs, wellposed.x0, u, wellposed.timepts, 0.037)
    result = symilc.simulate(wellposed, u, delay=0.037, build=build)
    assert result.success and result.steps.chosen and result.steps.substeps >= symilc.step_choice(wellposed).substeps
    assert _true_error(result.x, reference) <= below * result.error_estimate
    assert result.error_estimate <= symilc.StepPolicy().tolerance


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, MODELS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_linear_delay_succeeds_below_its_estimate():
    """x' = A x + A_d x(t - tau) + B u (the shipped linear_delay, matrices from its file), u ~ N(0, 1)."""
    problem = symilc.load_problem("linear_delay")
    model = _module("linear_delay")
    rhs = lambda t, x, xt, u: model.A @ x + model.A_D @ xt + model.B @ u  # noqa: E731
    for scale in (0.3, 1.0):
        u = np.random.default_rng(1).normal(size=(problem.N + 1, 2)) * scale
        reference = solve_delay_reference(rhs, problem.x0, u, problem.timepts, problem.delay)
        result = symilc.simulate(problem, u)
        assert result.success and result.steps.substeps == symilc.step_choice(problem).substeps
        assert _true_error(result.x, reference) <= result.error_estimate <= 1e-8


def _casadi_rhs(problem):
    """x' = f + w + B u of a plant at its nominal parameters, through its CasADi expressions, for scipy."""
    plant = problem.plant
    F = ca.Function("F", [plant.t, plant.x, plant.x_tau], [ca.substitute(ca.vertcat(plant.f + plant.w,
                                                                                      ca.vec(plant.B)),
                                                                          plant.p, ca.DM(plant.nominal_params))])

    def rhs(t, x, xt, u):
        out = np.array(F(t, x, xt)).ravel()
        return out[:plant.n] + out[plant.n:].reshape(plant.m, plant.n).T @ u
    return rhs


@pytest.mark.parametrize("name", ["multi_sample_delay", "relative_degree_two", "stable_variant",
                                  "state_dependent_gain", "uncertain_gain"])
def test_shipped_models_normal_trials_succeed_below_their_estimate(name):
    """Every other shipped model integrated by RK4, under the benchmark's input u ~ 0.3 N(0, 1): success at the
    substeps chosen along the probe or re-run at those the estimate asks for, the true error (DOP853, rtol 1e-11)
    below the estimate."""
    problem = symilc.load_problem(name)
    assert not problem.plant.known_count and problem.plant.history is None
    u = np.random.default_rng(0).normal(size=(problem.N + 1, problem.plant.m)) * 0.3
    reference = solve_delay_reference(_casadi_rhs(problem), problem.x0, u, problem.timepts, problem.delay,
                                      rtol=1e-11, atol=1e-11)
    result = symilc.simulate(problem, u)
    assert result.success and result.steps.substeps >= symilc.step_choice(problem).substeps
    assert _true_error(result.x, reference) <= result.error_estimate <= 1e-8


def test_a_rougher_trial_is_rerun_at_the_substeps_its_estimate_asks_for(wellposed):
    """At tolerance 1e-9 the probe (u = 0) is met at the chosen step, the rough trial (u ~ N(0, 1)) is not: it is
    re-run with more substeps, recorded in its StepChoice, and is then within the tolerance of DOP853."""
    steps = symilc.StepPolicy(tolerance=1e-9)
    u = np.random.default_rng(0).normal(size=(wellposed.N + 1, 2))
    choice = symilc.step_choice(wellposed, steps=steps)
    result = symilc.simulate(wellposed, u, delay=0.037, steps=steps)
    reference = solve_delay_reference(wellposed_rhs, wellposed.x0, u, wellposed.timepts, 0.037)
    assert result.success and result.steps.substeps > choice.substeps
    assert "re-run" in result.steps.message and f"estimate at {choice.substeps} steps" in result.steps.message
    assert _true_error(result.x, reference) <= result.error_estimate <= 1e-9
    probe = symilc.simulate(wellposed, None, steps=steps)
    assert probe.success and probe.steps is choice
    batch = symilc.simulate_batch(wellposed, np.stack([np.zeros_like(u), u]), delay=0.037, steps=steps)
    assert batch[0].steps is choice and batch[1].steps is result.steps
    np.testing.assert_array_equal(batch[1].x, result.x)


def test_given_substeps_are_not_overridden():
    """With given substeps (an override) the inaccurate trial stands, flagged and naming the substeps it needs,
    instead of being re-run: a model law's trials at a peer's discretisation must run (the rockit example)."""
    problem = symilc.load_problem("seed_example").replace(horizon=1.0)
    result = symilc.simulate(problem, None, substeps=6)
    assert result.success and result.inaccurate and not result.steps.chosen and result.error_estimate > 1e-8
    assert result.message.startswith("trial completed") and "(given)" in result.message and "substeps=" in result.message
    # the advice is the h^4 rule's own number of steps, not the re-run rung (m 2^k) above it
    advised = int(re.search(r"substeps=(\d+)", result.message).group(1))
    goal = symilc.StepPolicy().tolerance / stepping.MARGIN
    assert advised == math.ceil(6 * (result.error_estimate / goal) ** 0.25)


def test_the_vm_and_the_compiled_trial_give_one_estimate(wellposed, tmp_path, monkeypatch):
    """The CasADi VM (no compiler) accumulates the same estimate as the compiled C loop."""
    u = np.random.default_rng(2).normal(size=(wellposed.N + 1, 2)) * 0.3
    compiled = symilc.simulate(wellposed, u)
    monkeypatch.setattr(simulation, "_TRIALS", type(simulation._TRIALS)())
    monkeypatch.setenv("CC", str(tmp_path / "no-cc"))
    monkeypatch.setenv("CXX", str(tmp_path / "no-c++"))
    vm = symilc.simulate(wellposed, u)
    assert vm.error_estimate == pytest.approx(compiled.error_estimate, rel=1e-9)


def test_the_implicit_step_and_the_exact_flow_carry_no_estimate():
    servo = symilc.load_problem("double_mass_servo")
    assert symilc.simulate(servo, None).error_estimate is None
    implicit = symilc.simulate(symilc.load_problem("linear_delay"), None, steps=symilc.StepPolicy(method="implicit"))
    assert implicit.success and implicit.error_estimate is None


def test_learn_records_every_trials_estimate(tmp_path):
    problem = symilc.load_problem("linear_delay")
    run = symilc.learn(problem, "paper", iterations=3, keep="last")
    assert run.trial_error.shape == (3,) and np.all(run.trial_error >= 0) and np.all(run.trial_error <= 1e-8)
    assert run.trial_error[0] == 0 and run.trial_error[-1] > 0   # u_1 = 0 and x_1(0) = 0: the state stays at 0
    loaded = symilc.ILCResult.load(run.save(tmp_path / "run.npz"))
    np.testing.assert_array_equal(loaded.trial_error, run.trial_error)


def test_a_zero_estimate_leaves_the_trials_derivatives_finite():
    """linear_delay at u_1 = 0, x_1(0) = 0: every step's estimate is 0, where the interval's fourth root has an
    infinite slope; the trial's adjoint on CasADi's VM (reverse mode through the whole trial, estimate included)
    stays finite and equals the compiled loop's, which leaves the estimate out."""
    from symilc.sensitivities import linearize_trial

    problem = symilc.load_problem("linear_delay")
    seed = np.random.default_rng(1).standard_normal((1, problem.N + 1, problem.plant.r))
    vm = linearize_trial(problem, compile=False).vjp(seed)
    compiled = linearize_trial(problem).vjp(seed)
    for a, b in zip(vm, compiled, strict=True):
        assert np.all(np.isfinite(a)) and np.allclose(a, b, rtol=1e-12, atol=1e-14)


def test_a_rerun_meets_its_estimate_on_few_rungs():
    """A re-run's substeps meet RK4's h^4 rule for the estimate (m (error / (tolerance / MARGIN))^(1/4)) with less
    than a factor 2 to spare, on the rungs m 2^k or max_substeps: a trial whose error grows run by run (a diverging
    learning run) compiles one build per rung, five from 5 steps, where the step choice's rungs m 2^(k/2) are ten."""
    policy = symilc.StepPolicy()
    goal = policy.tolerance / stepping.MARGIN
    rungs = set()
    for error in np.geomspace(policy.tolerance * 1.001, goal * (policy.max_substeps / 5) ** 4, 400):
        need = 5 * (error / goal) ** 0.25
        m = stepping.rerun_substeps(5, error, policy, stepping.RERUN_RUNG)
        assert need <= m and (m < 2 * need or m == policy.max_substeps), (error, need, m)
        rungs.add(m)
    assert rungs == {10, 20, 40, 80, policy.max_substeps}
    fine = {stepping.rerun_substeps(5, e, policy) for e in np.geomspace(policy.tolerance * 1.001, goal * 25.6 ** 4, 400)}
    assert len(fine) == 10
    assert stepping.rerun_substeps(5, goal * 30 ** 4, policy, stepping.RERUN_RUNG) > policy.max_substeps


def test_a_rerun_of_a_rerun_names_the_probes_choice_once(wellposed):
    """A trial re-run at 10 steps whose estimate still misses the tolerance is re-run again; its recorded choice
    says where it came from (10 steps) and the probe's choice, not the first re-run's message inside its own."""
    choice = symilc.step_choice(wellposed)
    first = simulation._rerun_choice(wellposed, choice, 2 * choice.substeps)
    second = simulation._rerun_choice(wellposed, first, 4 * choice.substeps)
    assert first.probe is choice and second.probe is choice
    assert second.message.count("re-run:") == 1 and f"estimate at {first.substeps} steps" in second.message
    assert second.message.endswith(f"along the probe: {choice.message})")
