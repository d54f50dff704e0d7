"""Newton ILC with an inner solve on the model, against rockit's ILC example (meco-group/rockit,
examples/iterative_learning.py): the same plant, model, penalty and discretisation (``rockit_pendulum``), whose
published error norms are the reference."""

import numpy as np
import pytest
import rockit_pendulum as rp

import symilc


@pytest.fixture(scope="module")
def pendulum():
    return rp.problem()


def test_the_inner_solve_matches_rockit_trial_by_trial(pendulum):
    law = symilc.NewtonLaw(pendulum, R=rp.MOVE_PENALTY, params=rp.MODEL, substeps=rp.MODEL_SUBSTEPS,
                           initial_state=False)
    run = symilc.learn(pendulum, law, iterations=11, progress=False, keep="all")
    norms = np.sqrt(np.sum(run.e ** 2, axis=(1, 2)))          # ||y_ref - y_k||_2 over the 100 samples, as rockit
    assert norms[0] == pytest.approx(rp.ERROR_NORMS[0], abs=1e-6)   # trial 0: the same task
    assert norms[1] == pytest.approx(rp.ERROR_NORMS[1], rel=0.05)
    assert norms[2] == pytest.approx(rp.ERROR_NORMS[2], rel=0.05)
    assert norms[10] == pytest.approx(rp.LAST_ERROR_NORM, abs=1e-4)
    assert law.last_inner.iterations >= 2 and law.last_inner.stopped in ("converged", "damping")
    assert law.last_inner.objective < law.last_inner.start


def test_one_inner_step_is_the_one_step_gauss_newton_law(pendulum):
    """inner=1 linearizes once at the last trial: the same fixed point, one to two trials later than rockit."""
    law = symilc.NewtonLaw(pendulum, R=rp.MOVE_PENALTY, params=rp.MODEL, substeps=rp.MODEL_SUBSTEPS,
                           initial_state=False, inner=1)
    run = symilc.learn(pendulum, law, iterations=11, progress=False, keep="all")
    norms = np.sqrt(np.sum(run.e ** 2, axis=(1, 2)))
    assert norms[1] > 3 * rp.ERROR_NORMS[1]                     # one step falls far short of the solved problem
    assert norms[10] == pytest.approx(rp.LAST_ERROR_NORM, abs=1e-4)
    assert law.last_inner.iterations == 1 and law.last_inner.stopped == "budget"


def test_inner_options_are_checked(pendulum):
    for options, field in ((dict(inner=0), "inner"), (dict(inner=2.5), "inner"), (dict(inner_tol=-1.0), "inner_tol")):
        with pytest.raises(symilc.SymilcValueError, match=field):
            symilc.NewtonLaw(pendulum, compile=False, **options)


def test_the_matrix_free_inner_solve_agrees_with_the_dense_one(pendulum):
    """solver='cg': every Gauss-Newton step by conjugate gradients on J v and J^T w (J never formed)."""
    options = dict(R=rp.MOVE_PENALTY, params=rp.MODEL, substeps=rp.MODEL_SUBSTEPS, initial_state=False)
    y = symilc.simulate(pendulum, pendulum.u0).y
    dense = symilc.NewtonLaw(pendulum, solver="dense", **options)
    free = symilc.NewtonLaw(pendulum, solver="cg", cg_tol=1e-12, **options)
    u_dense, _ = dense.update(pendulum.u0, y, pendulum.x0)
    u_free, _ = free.update(pendulum.u0, y, pendulum.x0)
    assert not free.dense and free.last_inner.iterations == dense.last_inner.iterations
    assert np.max(np.abs(u_free - u_dense)) <= 1e-6 * np.max(np.abs(u_dense))


def _gain_mismatch():
    """x1' = -x1 + 0.3 x2(t - tau) + b u, x2' = x1 - 2 x2, y = x1: a linear plant whose input gain b the model
    overestimates (model b = 1.5, true 1), so near e = 0 the error shrinks by 1 - 1/1.5 = 1/3 per trial."""
    import casadi as ca

    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="gain mismatch")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    b = plant.parameter("b", nominal=1.0, bounds=(0.9, 1.1))
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.3 * x_tau[1], x[0] - 2 * x[1]), B=ca.vertcat(b, 0))
    plant.set_output(g=x[0])
    return symilc.Problem(plant, reference=ca.sin(3 * t), horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05))


def test_verify_predicts_the_rate_of_a_30_iteration_run():
    from symilc.rates import contraction_rate

    problem = _gain_mismatch()
    law = symilc.NewtonLaw(problem, R=1e-9, params=[1.5], initial_state=False)
    verdict = symilc.verify(problem, law=law, delays=[problem.delay], confirm=0, progress=False)
    rate = max(m.rate for m in verdict.results["sampled"].values())
    assert verdict.converges is True and rate == pytest.approx(1 / 3, rel=0.02)
    run = symilc.learn(problem, law, iterations=30, progress=False, keep="all")
    measured = contraction_rate(np.sqrt(np.sum(run.e ** 2, axis=(1, 2))), floor=1e-12).rate
    assert measured == pytest.approx(rate, rel=0.1)


# --- norm-optimal with an inner solve: Newton's model-corrected problem with the norm-optimal weights ------------

def _model_trial(u: np.ndarray) -> np.ndarray:
    """rockit's model (``rp.MODEL``) by RK4 with ``rp.MODEL_SUBSTEPS`` steps per held input, written here: rows of u
    (B, N + 1), real or complex, to the outputs y = x1 at the samples (B, N + 1), from x(0) = 0."""
    m, inertia, length, c = rp.MODEL
    dT, steps = 0.1, rp.MODEL_SUBSTEPS
    h = dT / steps

    def f(x, ui):
        return np.stack([x[:, 1], (-c * x[:, 1] - 9.81 * m * length * np.sin(x[:, 0]) + ui)
                         / (inertia + m * length ** 2)], axis=1)

    u = np.atleast_2d(u)
    x = np.zeros((u.shape[0], 2), dtype=u.dtype)
    ys = [x[:, 0]]
    for i in range(u.shape[1] - 1):
        for _ in range(steps):
            k1 = f(x, u[:, i])
            k2 = f(x + h / 2 * k1, u[:, i])
            k3 = f(x + h / 2 * k2, u[:, i])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(x + h * k3, u[:, i]))
        ys.append(x[:, 0])
    return np.stack(ys, axis=1)


def _model_jacobian(u: np.ndarray) -> np.ndarray:
    """dy/du of ``_model_trial`` by complex steps (exact to rounding)."""
    return (_model_trial(u[None, :] + 1e-30j * np.eye(u.size)).imag / 1e-30).T


def _model_corrected_optimum(u: np.ndarray, e: np.ndarray) -> np.ndarray:
    """u_k + argmin_du ||e_k - (y(u_k + du) - y(u_k))||^2 + R ||du||^2 on the model, by scipy's least_squares."""
    from scipy.optimize import least_squares

    base, root = _model_trial(u)[0], np.sqrt(rp.MOVE_PENALTY)
    found = least_squares(lambda du: np.concatenate([e - (_model_trial(u + du)[0] - base), root * du]),
                          np.zeros_like(u), jac=lambda du: np.vstack([-_model_jacobian(u + du), root * np.eye(u.size)]),
                          method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return u + found.x


def test_norm_optimal_with_an_inner_solve_solves_the_model_corrected_problem(pendulum):
    """noilc's inner=K: every trial's update is the optimum of the model-corrected problem (an independent solve
    on the model written above), the same as NewtonLaw's, and rockit's error norms follow; inner=1 is the affine
    law d = (G^T G + R)^-1 G^T e_k with G the model's J at the first trial."""
    options = dict(R=rp.MOVE_PENALTY, params=rp.MODEL, substeps=rp.MODEL_SUBSTEPS, initial_state=False, point="first")
    u_first = pendulum.u0[:, 0]
    assert np.max(np.abs(_model_trial(u_first + 0.3)[0]
                         - symilc.simulate(pendulum, pendulum.u0 + 0.3, params=rp.MODEL, substeps=4).y[:, 0])) < 1e-12
    solved = symilc.NormOptimalLaw(pendulum, inner=20, **options)
    run = symilc.learn(pendulum, solved, iterations=4, progress=False, keep="all")
    for k in range(3):
        reference = _model_corrected_optimum(run.u[k][:, 0], run.e[k][:, 0])
        step = np.max(np.abs(reference - run.u[k][:, 0]))
        assert np.max(np.abs(run.u[k + 1][:, 0] - reference)) <= 1e-5 * step
    newton = symilc.NewtonLaw(pendulum, **{**options, "point": "auto"})
    u_newton, _ = newton.update(run.u[1], run.y[1], pendulum.x0)
    assert np.max(np.abs(u_newton - run.u[2])) <= 1e-5 * np.max(np.abs(run.u[2] - run.u[1]))
    norms = np.sqrt(np.sum(run.e ** 2, axis=(1, 2)))
    assert norms[1] == pytest.approx(rp.ERROR_NORMS[1], rel=0.05) and norms[2] == pytest.approx(rp.ERROR_NORMS[2], rel=0.05)

    one = symilc.NormOptimalLaw(pendulum, **options)
    assert one.inner == 1 and symilc.law_protocol.capabilities(one).transpose
    G = _model_jacobian(u_first)
    u1, _ = one.update(run.u[0], run.y[0], pendulum.x0)
    affine = u_first + np.linalg.solve(G.T @ G + rp.MOVE_PENALTY * np.eye(G.shape[1]), G.T @ run.e[0][:, 0])
    assert np.max(np.abs(u1[:, 0] - affine)) <= 1e-9 * np.max(np.abs(affine))
    assert one.last_inner is None                      # no model trial, no inner solve
    assert not symilc.law_protocol.capabilities(solved).transpose   # the inner solve is not affine in e_k


def _cubic_mismatch():
    """x1' = -x1 - x1^3 + 0.3 x2(t - tau) + b u, x2' = x1 - 2 x2, y = x1, y_d = 1.5 sin 3t: J depends on the point."""
    import casadi as ca

    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="cubic gain mismatch")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    b = plant.parameter("b", nominal=1.0, bounds=(0.9, 1.1))
    plant.set_dynamics(f=ca.vertcat(-x[0] - x[0] ** 3 + 0.3 * x_tau[1], x[0] - 2 * x[1]), B=ca.vertcat(b, 0))
    plant.set_output(g=x[0])
    return symilc.Problem(plant, reference=1.5 * ca.sin(3 * t), horizon=1.0, sample_time=0.05,
                          delay_bounds=(0.02, 0.05))


def test_verify_predicts_the_rate_of_norm_optimal_with_an_inner_solve():
    """Designed at the first trial (x = 0, where the cubic term is absent) on a model with b = 1.5: with the inner
    solve the law's J near the fixed point is the model's at u_d, not the design J, so its rate differs from the
    one-step law's; verify's rate at the nominal plant within 10 % of a 30-iteration run's."""
    from symilc.rates import contraction_rate

    problem = _cubic_mismatch()
    rates = {}
    for inner in (1, 5):
        law = symilc.NormOptimalLaw(problem, R=1e-9, params=[1.5], initial_state=False, point="first", inner=inner)
        verdict = symilc.verify(problem, law=law, delays=[problem.delay], confirm=0, progress=False)
        assert verdict.converges is True
        rates[inner] = {tuple(s["parameters"]): s["radius"] for s in verdict.to_dict()["scenarios"]}[(1.0,)]
    assert abs(rates[5] - rates[1]) > 0.05
    run = symilc.learn(problem, law, iterations=30, progress=False, keep="all")
    measured = contraction_rate(np.sqrt(np.sum(run.e ** 2, axis=(1, 2))), floor=1e-12).rate
    assert measured == pytest.approx(rates[5], rel=0.1)


def test_the_cli_takes_inner_for_noilc_and_refuses_it_with_bounds(capsys):
    from symilc.cli import main

    assert main(["learn", "linear_delay", "--law", "noilc", "--inner", "3", "--iterations", "2", "-q"]) in (0, 1)
    out = capsys.readouterr().out
    assert "NormOptimalLaw(" in out and "inner=3" in out
    assert main(["learn", "linear_delay", "--law", "noilc", "--inner", "3", "--u-max", "5", "--iterations", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ": inner: " in err[0]
