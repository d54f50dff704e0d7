"""Output and total-input constraints in the constrained norm-optimal law: its update against an independent cvxpy
solve of the same program written here from the lifted J, and the active set it names."""

import cvxpy as cp
import numpy as np
import pytest

import symilc
from symilc.problem import load_model_module as load_model


@pytest.fixture(scope="module")
def linear():
    return load_model("linear_delay").problem(horizon=0.5)     # N = 10, two inputs, two outputs


def test_the_constrained_update_is_the_independent_optimum_and_names_its_active_set(linear):
    p, R = linear, 1e-3
    dT, count = p.sample_time, p.N + 1
    y = symilc.simulate(p, p.u0).y
    e = (p.reference_samples() - y).reshape(-1)
    G = symilc.linearize_trial(p, p.u0, p.x0, delay=0.5 * sum(p.delay_bounds), compile=False).dense()[0]
    free = np.linalg.solve(G.T @ G + R * np.eye(G.shape[1]), G.T @ e)          # the update without bounds
    total_free = np.sum(np.abs((p.u0.reshape(-1) + free).reshape(count, 2)), axis=0) * dT
    y_max, u_total_max = np.array([10.0, 0.3]), np.array([0.8 * total_free[0], 10.0])

    d = cp.Variable(G.shape[1])                                                  # the program, written directly
    u_next = cp.reshape(p.u0.reshape(-1) + d, (count, 2), order="C")
    constraints = [cp.abs(cp.reshape(y.reshape(-1) + G @ d, (count, 2), order="C")) <= np.tile(y_max, (count, 1)),
                   cp.sum(cp.abs(u_next), axis=0) * dT <= u_total_max]
    cp.Problem(cp.Minimize(cp.sum_squares(e - G @ d) + R * cp.sum_squares(d)), constraints).solve(
        solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    reference = p.u0 + d.value.reshape(count, 2)

    law = symilc.NormOptimalLaw(p, R=R, initial_state=False, point="first", y_max=y_max, u_total_max=u_total_max,
                                compile=False)
    u1, _ = law.update(p.u0, y, p.x0)
    assert np.max(np.abs(u1 - reference)) <= 1e-6 * max(1.0, np.max(np.abs(reference)))
    active = law.last_active
    assert set(active.names) == {"y_max", "u_total_max"}
    assert active.active["u_total_max"] == [(None, 0)]                           # input 1's total, not input 2's
    assert all(channel == 1 for _, channel in active.active["y_max"])           # only output 2 reaches 0.3
    assert np.all(np.abs(p.reference_samples()[[i for i, _ in active.active["y_max"]], 1]) > 0.3)
    run = symilc.simulate(p, u1, delay=0.5 * sum(p.delay_bounds))              # the linear plant at the design delay
    assert np.max(np.abs(run.y[:, 1])) <= 0.3 + 1e-6


def test_bounds_are_checked_and_the_certificate_needs_the_reference_inside_them(linear):
    with pytest.raises(symilc.SymilcValueError, match="y_max"):
        symilc.NormOptimalLaw(linear, y_max=-1.0, compile=False)
    with pytest.raises(symilc.SymilcValueError, match="u_total_max"):
        symilc.NormOptimalLaw(linear, u_total_max=[1.0, 2.0, 3.0], compile=False)
    law = symilc.NormOptimalLaw(linear, y_max=0.3, compile=False)
    with pytest.raises(symilc.SymilcValueError, match="y_max"):     # y_d leaves the bound: e = 0 is not reachable
        law.local_law(linear.u0, linear.x0, np.zeros((22, 22)), np.zeros((22, 2)))


@pytest.mark.parametrize("bound", ["u_max", "u_total_max"])
def test_verify_predicts_the_rate_of_a_constrained_law_over_a_30_iteration_run(bound):
    """A bounded law on a plant whose input gain the model underestimates (model b = 0.75, true 1): its updates
    overshoot u_d by a third, so u_max = 1.1 max |u_d| (or the total input at 1.1 that of u_d) is active in the
    first update, and inactive near the fixed point, where verify certifies the unbounded twin with the rate
    |1 - 1 / 0.75| = 1/3. The run's rate, measured above the cone solver's accuracy (Clarabel's 1e-8: the error
    settles there), within 10 % of verify's."""
    from test_newton_inner import _gain_mismatch

    from symilc.design_model import fixed_point
    from symilc.rates import contraction_rate

    p = _gain_mismatch()
    u_d = fixed_point(p).u          # the held input samples with y = y_d at the samples: where the law converges
    limit = np.max(np.abs(u_d)) if bound == "u_max" else np.sum(np.abs(u_d)) * p.sample_time
    law = symilc.NormOptimalLaw(p, R=1e-9, params=[0.75], initial_state=False, **{bound: 1.1 * limit})
    verdict = symilc.verify(p, law=law, delays=[p.delay], confirm=0, progress=False)
    rate = {tuple(s["parameters"]): s["radius"] for s in verdict.to_dict()["scenarios"]}[(1.0,)]
    assert verdict.converges is True and rate == pytest.approx(1 / 3, rel=1e-3)
    u, x0, norms, active = p.u0, p.x0, [], []
    for _ in range(30):
        y = symilc.simulate(p, u, x0=x0).y
        norms.append(float(np.linalg.norm(p.reference_samples() - y)))
        u, x0 = law.update(u, y, x0)
        active.append(law.last_active.names)
    assert active[0] == [bound] and not any(active[3:])
    measured = contraction_rate(np.array(norms), floor=1e-6 * norms[0]).rate
    assert measured == pytest.approx(rate, rel=0.1)
