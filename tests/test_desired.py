"""Assumption 1: x_d, u_d from a symbolic x_d and by Newton continuation of g(x, t) = y_d(t)."""


import casadi as ca
import numpy as np
import pytest

import symilc
from symilc.condition import condition, initial_factor
from symilc.desired import continue_output, desired_trajectory
from symilc.errors import SymilcValueError


@pytest.fixture(scope="module")
def seed_branch():
    problem = symilc.load_problem("seed_example")
    return problem, desired_trajectory(problem)


def test_symbolic_and_continuation_agree_on_the_stable_variant():
    problem = symilc.load_problem("stable_variant")
    exact = desired_trajectory(problem)
    assert exact.success and exact.method == "symbolic"
    cont = desired_trajectory(problem, method="continuation")
    assert cont.success and cont.method == "continuation"
    assert np.max(np.abs(cont.x - exact.x)) < 1e-9
    later = exact.timepts >= problem.delay             # before tau the two read x_d(t - tau) differently
    assert np.max(np.abs(cont.u[later] - exact.u[later])) < 1e-6
    t = np.linspace(0.0, problem.horizon + 0.05, 777)     # off the continuation nodes: Hermite interpolation
    assert np.max(np.abs(cont.evaluate(t)[0] - exact.evaluate(t)[0])) < 1e-7
    assert np.max(exact.residual) < 1e-12


def test_seed_forward_folds_from_small_starts():
    problem = symilc.load_problem("seed_example")
    grid = np.stack([a.ravel() for a in np.meshgrid(np.linspace(-20, 20, 9), np.linspace(-50, 50, 9))], axis=1)
    result = continue_output(problem, starts=grid)
    forward = [b for b in result.branches if b.direction == "forward"]
    assert forward and all(not b.covers for b in forward)
    folds = [b.fold_time for b in forward]
    assert 1.2 < min(folds) and max(folds) < 3.7          # docs/findings.md: between t = 1.275 and 3.675


def test_seed_backward_branch_is_huge(seed_branch):
    problem, desired = seed_branch
    assert desired.success and desired.method == "continuation"
    assert "backward" in desired.message
    assert desired.timepts[-1] == pytest.approx(problem.horizon + problem.delay_bounds[1])
    x = desired.x
    assert np.min(np.abs(x[:, 0])) > 97 and np.min(np.abs(x[:, 1])) > 1000   # |x| ~ 1e3, far from x(0) = [1, 0]
    y = np.asarray(problem.plant.functions().g.map(x.shape[0])(desired.timepts, x.T, []))
    assert np.max(np.abs(y.T - problem.reference_samples(desired.timepts))) < 1e-7 * 1e3
    assert desired.folds                                   # other branches did fold


def seed_gx(x):
    """g_x of the printed g = [2 x1 sin x2, x2 cos x1], written out here."""
    return np.array([[2 * np.sin(x[1]), 2 * x[0] * np.cos(x[1])], [-x[1] * np.sin(x[0]), np.cos(x[0])]])


def seed_B(t):
    return np.array([[2 * t + 1, t**2], [1 - t, 1.0]])


def test_seed_condition_along_the_branch(seed_branch):
    """(7) and (6) along the branch x_d that symilc found, against the closed forms in numpy: with L = diag(0.01,
    0.02) B(t) and B square, B_L = B^-1 L and Itilde = I. The values depend on the branch (a different covering
    branch gives others); what holds on every one is that both fail by far."""
    problem, desired = seed_branch
    tau1, tau2 = problem.delay_bounds
    t = problem.timepts
    rho = condition(problem, desired=desired, timepts=t)
    xs = {tau: desired.evaluate(t + tau)[0] for tau in (tau1, tau2)}
    expected = [np.linalg.norm(np.eye(2) - np.linalg.solve(seed_B(ti), np.diag([0.01, 0.02]) @ seed_B(ti)) @ sum(
        seed_gx(xs[tau][i]) @ seed_B(ti + tau) for tau in (tau1, tau2)), 2) for i, ti in enumerate(t)]
    np.testing.assert_allclose(rho.rho, expected, rtol=1e-10)
    assert rho.sup > 1e3  # (7) fails by three orders of magnitude
    init = initial_factor(problem, desired=desired)
    A0 = np.eye(2) - np.diag([0.01, 0.02]) @ seed_B(0.0) @ seed_gx(desired.evaluate([0.0])[0][0])
    assert init.norm == pytest.approx(np.linalg.norm(A0, 2), rel=1e-10) and init.norm > 10
    assert init.spectral_radius == pytest.approx(max(abs(np.linalg.eigvals(A0))), rel=1e-10)
    assert init.spectral_radius > 1  # law (6) expands x_k(0) - x_d(0) too


def test_errors():
    problem = symilc.load_problem("seed_example")
    with pytest.raises(SymilcValueError, match="^desired_state: "):
        desired_trajectory(problem, method="symbolic")
    with pytest.raises(SymilcValueError, match="^method: "):
        desired_trajectory(problem, method="magic")
    with pytest.raises(SymilcValueError, match="^starts: "):
        continue_output(problem, starts=[[1.0, 2.0, 3.0]])
    plant = symilc.Plant(states=2, inputs=1, outputs=1)
    plant.set_dynamics(f=-plant.x, B=ca.DM([1.0, 0.0]))
    plant.set_output(g=plant.x[0])
    p = symilc.Problem(plant, reference=ca.sin(plant.t), horizon=1.0, sample_time=0.1, delay_bounds=(0, 0.1))
    with pytest.raises(SymilcValueError, match="^desired_state: "):
        desired_trajectory(p, method="continuation")        # needs r = n


def test_nlp_fit():
    problem = symilc.load_problem("stable_variant")
    exact = desired_trajectory(problem)
    fit = desired_trajectory(problem, method="nlp")
    assert fit.success and fit.method == "nlp"
    assert np.max(np.abs(fit.x - exact.x)) < 1e-6
    later = exact.timepts >= problem.delay
    assert np.max(np.abs(fit.u[later] - exact.u[later])) < 1e-4
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="chain")       # r < n: only the NLP applies
    x, t = plant.x, plant.t
    plant.set_dynamics(f=ca.vertcat(x[1], -x[0] - 0.5 * plant.x_tau[1]), B=ca.DM([0.0, 1.0]))
    plant.set_output(g=x[0])
    p = symilc.Problem(plant, reference=ca.sin(t), horizon=2.0, sample_time=0.05, delay_bounds=(0.02, 0.05), x0=[0, 1])
    chain = desired_trajectory(p)
    assert chain.method == "nlp" and chain.success
    assert np.max(np.abs(chain.x[:, 0] - np.sin(chain.timepts))) < 1e-6
