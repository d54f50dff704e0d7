"""Condition (7), the initial-state factor and r(w) against direct numpy evaluations."""


import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import symilc
from symilc.condition import (
    ConditionMatrices,
    butterworth_magnitude,
    condition,
    fine_timepts,
    frozen_from_rows,
    frozen_time_factor,
    initial_factor,
    parameter_scenarios,
)
from symilc.desired import desired_trajectory
from symilc.errors import SymilcValueError
from symilc.norms import left_inverse, matrix_norms


def random_plant(seed):
    """x' = A x + A_d x(t - tau) + (B0 + B1 sin t) u, y = C x + c sin(x) (elementwise), L(t) = L0 + L1 t / T."""
    rng = np.random.default_rng(seed)
    n = 2
    A, Ad, B0, B1, C = (rng.normal(size=(n, n)) for _ in range(5))
    B0, B1 = 3 * np.eye(n) + 0.3 * B0, 0.3 * B1       # well conditioned, so rho(t) is smooth
    c = 0.3 * rng.normal(size=n)
    L0, L1 = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    plant = symilc.Plant(states=n, inputs=n, outputs=n, name=f"random {seed}")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.DM(A) @ x + ca.DM(Ad) @ x_tau, B=ca.DM(B0) + ca.DM(B1) * ca.sin(t))
    plant.set_output(g=ca.DM(C) @ x + ca.DM(c) * ca.sin(x))
    x_d = ca.vertcat(ca.sin(t), ca.cos(0.5 * t))
    T = 1.0
    problem = symilc.Problem(plant, reference=ca.substitute(plant.g, x, x_d), horizon=T, sample_time=0.1,
                             delay_bounds=(0.02, 0.07), delay=0.03, desired_state=x_d,
                             gain=ca.DM(L0) + ca.DM(L1) * t / T)
    def direct(tt, tau1, tau2):
        Bf = lambda s: B0 + B1 * np.sin(s)                                   # noqa: E731
        gx = lambda s: C + np.diag(c * np.cos([np.sin(s), np.cos(0.5 * s)]))  # noqa: E731
        BL = np.linalg.solve(Bf(tt).T @ Bf(tt), Bf(tt).T @ (L0 + L1 * tt / T))
        return np.eye(n) - BL @ (gx(tt + tau1) @ Bf(tt + tau1) + gx(tt + tau2) @ Bf(tt + tau2))
    return problem, direct


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([2, 1, np.inf]))
def test_rho_matches_numpy(seed, ord):
    problem, direct = random_plant(seed)
    result = condition(problem, norm=ord, per_sample=3)
    expected = np.array([np.linalg.norm(direct(t, 0.02, 0.07), ord) for t in result.timepts])
    assert np.max(np.abs(result.rho - expected)) <= 1e-10 * max(1.0, expected.max())
    assert result.sup == pytest.approx(expected.max(), rel=1e-12)
    finer = condition(problem, norm=ord, per_sample=60)
    assert finer.sup <= result.bound + 1e-12          # the bound between grid points holds


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_condition_matrices_and_their_derivative_match_numpy(seed):
    """M(t) = I - A L C and dM/dt (AD of g_x B along x_d, the derivative of B^+) against (7) written out in
    numpy and its central difference in t."""
    problem, direct = random_plant(seed)
    t = np.linspace(0.0, 1.0, 7)
    data = ConditionMatrices(problem, t)
    gain = symilc.as_gain(None, problem)
    M, dM = data.bracket(gain.evaluate(t), gain.derivative(t))
    h = 1e-5
    for i, ti in enumerate(t):
        assert np.allclose(M[0, i], direct(ti, 0.02, 0.07), atol=1e-12)
        central = (direct(ti + h, 0.02, 0.07) - direct(ti - h, 0.02, 0.07)) / (2 * h)
        assert np.allclose(dM[0, i], central, atol=1e-6 * max(1.0, np.abs(central).max()))
    assert np.allclose(data.terms(gain.evaluate(t)).sum(axis=1), np.eye(2) - M)


def test_left_inverse_is_the_pseudo_inverse_without_normal_equations():
    rng = np.random.default_rng(3)
    U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    B = U[:, :2] @ np.diag([1.0, 1e-5]) @ V.T          # cond(B) = 1e5: cond(B^T B) = 1e10
    pinv, itilde = left_inverse(B[None])
    assert np.allclose(pinv[0], np.linalg.pinv(B), rtol=1e-9, atol=1e-9)
    assert np.allclose(pinv[0] @ B, np.eye(2), atol=1e-10)
    assert np.allclose(itilde[0], U[:, :2] @ U[:, :2].T, atol=1e-10)
    square = np.array([[1.0, 0.0], [0.5, 1.0]])            # m = n: B^+ = B^{-1}, Itilde = I exactly
    pinv, itilde = left_inverse(square[None])
    assert np.array_equal(pinv[0] @ square, np.eye(2)) and np.array_equal(itilde[0], np.eye(2))
    with pytest.raises(SymilcValueError, match="^plant.B: B\\(t\\) loses column rank near t = 0.5 "):
        left_inverse(np.stack([B, np.ones((3, 2))]), [0.0, 0.5])


def paper_gain(problem):
    """The paper's printed gain diag(0.01, 0.02) B(t), on the model's own plant."""
    return ca.diag(ca.vertcat(0.01, 0.02)) @ problem.plant.B


def test_stable_variant_numbers():
    problem = symilc.load_problem("stable_variant")
    assert condition(problem).sup < 0.9                 # the model's least-squares gain meets (7) along x_d
    result = condition(problem, paper_gain(problem))    # the paper's printed gain does not
    assert result.timepts.size == problem.N * 10 + 1
    assert result.sup == pytest.approx(2.4335, abs=1e-3) and result.argmax == pytest.approx(5.0)
    assert result.rho[0] == pytest.approx(0.98444, abs=1e-4)
    assert not result.satisfied
    fine = condition(problem, paper_gain(problem), timepts=np.linspace(0, 5, 20001))
    assert fine.sup <= result.bound
    init = initial_factor(problem, paper_gain(problem))
    assert init.norm < 1


def test_frozen_time_factor_and_q():
    problem = symilc.load_problem("wellposed_example")
    L = 0.35 * np.eye(2)
    frozen = frozen_time_factor(problem, L)
    direct = condition(problem, L, timepts=problem.timepts)
    assert frozen.r[0] == pytest.approx(direct.sup, rel=1e-12)
    assert frozen.first_above_one is not None and frozen.peak > 1.5
    wc = frozen.suggest_cutoff(order=4)
    assert wc is not None and frozen.filtered_sup(wc) < 1 <= frozen.filtered_sup(1.01 * wc)
    assert butterworth_magnitude([0.0, 10.0], 10.0, 4) == pytest.approx([1.0, 0.5])


@pytest.mark.parametrize("below_one", [1e-16, 1e-12, 1e-3])
def test_the_suggested_cutoff_is_one_the_frozen_time_row_passes(below_one):
    """r(0) = 1 - d: a low-pass Q keeps sup |Q| r >= r(0) (|Q(0)| = 1), so verify's row, which passes at most
    1 - margin, can pass under some cutoff only when d clears the margin; the hint names a cutoff exactly then."""
    from types import SimpleNamespace

    from symilc.hints import cutoff_bound, suggested_cutoff
    from symilc.lifted.budget import CERTIFICATE_MARGIN

    w = np.linspace(0.0, 100.0, 2001)
    r = (1 - below_one) * np.sqrt(1 + (w / 20.0) ** 2)   # rises above 1 from w = 20 sqrt(d (2 - d)) / (1 - d)
    frozen = frozen_from_rows(w, r[None], np.zeros((1, 0)), (0.1, 0.2), None)
    verdict = SimpleNamespace(results={"frozen": frozen}, budget=symilc.Budget())
    wc = cutoff_bound(verdict)
    if below_one <= CERTIFICATE_MARGIN:
        assert wc is None and suggested_cutoff(verdict) is None
        assert frozen.suggest_cutoff() is not None   # what a bare "< 1" would have offered
    else:
        assert frozen.filtered_sup(wc) < 1 - CERTIFICATE_MARGIN <= frozen.filtered_sup(1.01 * wc)
        assert suggested_cutoff(verdict) <= 0.7 * wc


def test_parameter_scenarios_and_robust_worst_case():
    problem = symilc.load_problem("linear_delay")
    scen = parameter_scenarios(problem.plant)
    assert scen.tolist() == [[1.0], [0.8], [1.2]]
    result = condition(problem)
    assert result.by_scenario.shape == (3, result.timepts.size)
    assert np.allclose(result.rho, result.by_scenario.max(axis=0))


def test_bad_inputs():
    problem = symilc.load_problem("stable_variant")
    for run in (lambda: condition(problem, norm=3), lambda: symilc.verify(problem, norm="fro"),
                lambda: symilc.synthesize(problem, norm=True), lambda: symilc.as_gain(None, problem).norm_sup([0.0], 0)):
        with pytest.raises(SymilcValueError, match="^norm: "):   # one parser, one name, before any numerics
            run()
    with pytest.raises(SymilcValueError, match="^per_sample: "):
        fine_timepts(problem, 0)
    with pytest.raises(SymilcValueError, match="^gain: "):
        condition(problem, np.eye(3))


def test_initial_factor_matches_numpy():
    problem = symilc.load_problem("stable_variant")
    d = desired_trajectory(problem)
    x = d.evaluate([0.0])[0][0]
    gx = np.array([[2 * np.sin(x[1]), 2 * x[0] * np.cos(x[1])], [-x[1] * np.sin(x[0]), np.cos(x[0])]])
    L0 = np.diag([0.01, 0.02]) @ np.array([[1.0, 0.0], [1.0, 1.0]])
    A = np.eye(2) - L0 @ gx
    init = initial_factor(problem, paper_gain(problem), desired=d)
    assert init.norm == pytest.approx(np.linalg.norm(A, 2), rel=1e-12)
    assert init.spectral_radius == pytest.approx(max(abs(np.linalg.eigvals(A))), rel=1e-12)
    assert np.allclose(init.itilde, np.eye(2))


@given(st.integers(0, 2 ** 31), st.sampled_from([1, 2, 3]), st.booleans(), st.sampled_from([2, 1, np.inf]))
def test_matrix_norms_against_numpy_one_matrix_at_a_time(seed, size, complex_, norm):
    """The vectorized induced norms (2 x 2 in closed form, real and complex) against np.linalg.norm per matrix,
    on well- and ill-conditioned stacks (a rank-one matrix and a near-identity one included)."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((6, size, size)) * 10.0 ** rng.uniform(-3, 3, (6, 1, 1))
    if complex_:
        M = M + 1j * rng.standard_normal(M.shape)
    M[0] = np.outer(M[0][:, 0], M[0][0])          # rank one
    M[1] = np.eye(size) + 1e-9 * M[1]              # nearly the identity
    expected = [np.linalg.norm(A, norm) for A in M]
    assert np.allclose(matrix_norms(M, norm), expected, rtol=1e-10, atol=0)


def test_the_factors_per_scenario_are_those_of_each_scenario_alone():
    """One evaluation over many parameter scenarios keeps each scenario's r(w) and (6) norm: row s equals the factor
    computed for scenario s alone, and r is their largest (uncertain_gain, b at five points of [0.5, 2.5])."""
    problem = symilc.load_problem("uncertain_gain")
    points = np.array([[0.5], [1.0], [1.7], [2.2], [2.5]])
    frozen = frozen_time_factor(problem, scenarios=points)
    init = initial_factor(problem, scenarios=points)
    assert frozen.by_scenario.shape == (5, frozen.omegas.size) and init.by_scenario.shape == (5,)
    for row, norm, p in zip(frozen.by_scenario, init.by_scenario, points, strict=True):
        alone = frozen_time_factor(problem, scenarios=[p])
        assert np.array_equal(row, alone.r)
        assert norm == initial_factor(problem, scenarios=[p]).norm
    assert np.array_equal(frozen.r, frozen.by_scenario.max(axis=0))
    halves = [frozen_time_factor(problem, scenarios=part) for part in (points[:2], points[2:])]
    joined = frozen_from_rows(frozen.omegas, np.vstack([h.by_scenario for h in halves]), points,
                              frozen.delay_bounds, frozen.sample_time)
    assert np.array_equal(joined.r, frozen.r) and joined.peak == frozen.peak
    assert joined.first_above_one == frozen.first_above_one and np.array_equal(joined.scenarios, points)
    # b enters (7) as |1 - L b / b_nominal| at w = 0 (L = 0.5 x 2 delay terms = 1 per unit b): r_s(0) = |1 - b_s|
    assert frozen.by_scenario[:, 0] == pytest.approx(np.abs(1 - points[:, 0]), rel=1e-9)
