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
