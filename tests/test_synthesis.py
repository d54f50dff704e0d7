"""The convex program for L: closed forms, brute force, independent re-evaluation, robustness, bad input."""

import json

import casadi as ca
import matplotlib
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

import symilc
from symilc.cli import main
from symilc.errors import SymilcValueError

matplotlib.use("Agg")
TAU = (0.02, 0.05)


@pytest.fixture(scope="module")
def wellposed():
    return symilc.load_problem("wellposed_example")


# --- independent numpy model of the well-posed example (no symilc code) -------------------------------
def wp_B(t):
    t = np.asarray(t, dtype=float)
    return np.stack([np.stack([2 + np.sin(0.5 * t), np.ones_like(t)], -1),
                     np.stack([-0.5 * np.ones_like(t), 1 + 0.5 * np.cos(0.3 * t)], -1)], -2)


def wp_xd(t):
    return np.stack([0.5 + 0.3 * np.sin(0.5 * t), 1 + 0.5 * np.cos(0.3 * t)], -1)


def wp_gx(x):
    one = np.ones(x.shape[:-1])
    return np.stack([np.stack([2 * one, np.cos(x[..., 1])], -1), np.stack([-0.5 * np.sin(x[..., 0]), one], -1)], -2)


def wp_rho(L_t, t, G1=None, G2=None):
    """max_i ||I - A L C||_2 with C built from g_x along x_d (or the given g_x values)."""
    B = wp_B(t)
    A = np.linalg.inv(B)  # (B^T B)^{-1} B^T for square B
    G1 = wp_gx(wp_xd(t + TAU[0])) if G1 is None else G1
    G2 = wp_gx(wp_xd(t + TAU[1])) if G2 is None else G2
    C = G1 @ wp_B(t + TAU[0]) + G2 @ wp_B(t + TAU[1])
    return np.linalg.norm(np.eye(2) - A @ L_t @ C, 2, axis=(1, 2))


# --- a scalar plant whose best gain is known in closed form --------------------------------------------
def scalar_problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="scalar")
    t = plant.t
    plant.set_dynamics(f=-plant.x + 0.2 * plant.x_tau, B=1 + 0.5 * ca.sin(t))
    plant.set_output(g=2 * plant.x)
    return symilc.Problem(plant, reference=2 * ca.sin(t), horizon=4.0, sample_time=0.02, delay_bounds=TAU,
                          desired_state=ca.sin(t))


def scalar_k(t):
    b = lambda s: 1 + 0.5 * np.sin(s)  # noqa: E731
    return 2 * (b(t + TAU[0]) + b(t + TAU[1])) / b(t)


@pytest.mark.parametrize("norm", [2, 1, "inf"])
def test_scalar_constant_equioscillation(norm):
    problem = scalar_problem()
    k = scalar_k(problem.timepts)
    res = symilc.synthesize(problem, norm=norm)
    assert res.success, res.message
    # min_L max_i |1 - L k_i| = (k_max - k_min) / (k_max + k_min) at L = 2 / (k_max + k_min)
    assert res.rho == pytest.approx((k.max() - k.min()) / (k.max() + k.min()), abs=1e-7)
    assert res.gain(0.0)[0, 0] == pytest.approx(2 / (k.max() + k.min()), rel=1e-6)


@settings(max_examples=15, deadline=None)
@given(amp=st.floats(0.0, 0.9), freq=st.floats(0.1, 4.0), phase=st.floats(0.0, 6.3), gx=st.floats(-3.0, 3.0))
def test_scalar_closed_form_for_random_plants(amp, freq, phase, gx):
    assume(abs(gx) > 0.05)
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="random scalar")
    t = plant.t
    plant.set_dynamics(f=-plant.x, B=1 + amp * ca.sin(freq * t + phase))
    plant.set_output(g=gx * plant.x)
    problem = symilc.Problem(plant, reference=gx * ca.cos(t), horizon=2.0, sample_time=0.05, delay_bounds=TAU,
                             desired_state=ca.cos(t))
    b = lambda s: 1 + amp * np.sin(freq * s + phase)  # noqa: E731
    tt = problem.timepts
    k = gx * (b(tt + TAU[0]) + b(tt + TAU[1])) / b(tt)  # one sign throughout: B > 0
    res = symilc.synthesize(problem, norm=1)
    kmin, kmax = np.abs(k).min(), np.abs(k).max()
    assert res.success, res.message
    assert res.rho == pytest.approx((kmax - kmin) / (kmax + kmin), abs=1e-7)


def test_scalar_piecewise_constant_is_equioscillation_per_segment():
    problem = scalar_problem()
    t = problem.timepts
    k = scalar_k(t)
    K = 7
    seg = np.clip((t / problem.horizon * K).astype(int), 0, K - 1)
    best = max((k[seg == s].max() - k[seg == s].min()) / (k[seg == s].max() + k[seg == s].min()) for s in range(K))
    res = symilc.synthesize(problem, structure=f"pwc:{K}")
    assert res.success and res.gain.structure == "pwc"
    assert res.rho == pytest.approx(best, abs=1e-7)


# --- brute force on a 2 x 2 case ------------------------------------------------------------------------
def test_inf_norm_matches_an_independent_linear_program(wellposed):
    """min s s.t. sum_l |M_jl(t_i)| <= s, M = I - A L C, written as an LP for scipy's HiGHS by hand."""
    t = np.linspace(0, 10, 41)
    res = symilc.synthesize(wellposed, norm="inf", grid=t)
    B = wp_B(t)
    A = np.linalg.inv(B)
    C = wp_gx(wp_xd(t + TAU[0])) @ wp_B(t + TAU[0]) + wp_gx(wp_xd(t + TAU[1])) @ wp_B(t + TAU[1])
    # variables: L (4), s, T (P, 2, 2) >= |M|
    P = t.size
    nvar = 5 + 4 * P
    rows, rhs = [], []
    for i in range(P):
        for j in range(2):
            for l in range(2):
                dM = np.array([-A[i, j, a] * C[i, b, l] for a in range(2) for b in range(2)])
                const = float(j == l)
                tidx = 5 + 4 * i + 2 * j + l
                for sign in (1, -1):  # sign * (const + dM L) <= T
                    row = np.zeros(nvar)
                    row[:4] = sign * dM
                    row[tidx] = -1
                    rows.append(row)
                    rhs.append(-sign * const)
            row = np.zeros(nvar)
            row[5 + 4 * i + 2 * j: 5 + 4 * i + 2 * j + 2] = 1
            row[4] = -1
            rows.append(row)
            rhs.append(0.0)
    cost = np.zeros(nvar)
    cost[4] = 1
    lp = linprog(cost, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=[(None, None)] * 5 + [(0, None)] * (4 * P))
    assert lp.status == 0
    assert res.rho == pytest.approx(lp.fun, abs=1e-7)


def test_spectral_design_is_not_improved_by_any_perturbation(wellposed):
    t = np.linspace(0, 10, 51)
    res = symilc.synthesize(wellposed, grid=t)
    L = res.gain(0.0)
    rng = np.random.default_rng(5)
    for _ in range(300):
        trial = L + rng.normal(scale=10 ** rng.uniform(-5, -1), size=(2, 2))
        assert wp_rho(np.broadcast_to(trial, (t.size, 2, 2)), t).max() >= res.rho - 1e-8


# --- the returned rho is what an independent evaluation measures -------------------------------------------
@pytest.mark.parametrize("structure", ["constant", "pwc:6", "pwl:5", "poly:3"])
def test_rho_equals_independent_reevaluation(wellposed, structure):
    res = symilc.synthesize(wellposed, structure=structure)
    t = wellposed.timepts
    rho_t = wp_rho(res.gain.evaluate(t), t)
    assert res.rho == pytest.approx(rho_t.max(), abs=1e-10)
    assert res.rho_xd == pytest.approx(rho_t.max(), abs=1e-10)
    np.testing.assert_allclose(res.rho_t, rho_t, atol=1e-10)
    assert res.rho <= res.objective + 1e-7  # the active set converged to the program's optimum


@pytest.mark.parametrize("structure,norm", [("constant", 2), ("pwc:5", 2), ("poly:2", "inf"), ("poly:2", 1)])
def test_active_set_equals_full_program(wellposed, structure, norm):
    kw = dict(structure=structure, norm=norm, grid=1001)
    active = symilc.synthesize(wellposed, **kw)
    full = symilc.synthesize(wellposed, method="full", **kw)
    assert active.success and full.success
    assert active.active_times.size < full.active_times.size == 1001
    assert active.rho == pytest.approx(full.rho, abs=1e-6)


def test_wellposed_global_degree3_design(wellposed):
    res = symilc.synthesize(wellposed, structure="poly:3", scenarios="global")
    assert res.success, res.message
    assert res.n_scenarios == 16
    np.testing.assert_allclose(res.info["g_x_box"], [[[2, 2], [-1, 1]], [[-0.5, 0.5], [1, 1]]], atol=1e-8)
    assert res.rho == pytest.approx(0.794, abs=1e-3)
    assert res.rho_xd == pytest.approx(0.676, abs=1e-3)
    # independently: all 16 vertex pairs of {[[2, +-1], [+-0.5, 1]]} at t + tau1 and t + tau2
    t = wellposed.timepts
    L_t = res.gain.evaluate(t)
    vertices = [np.array([[2, a], [b, 1]]) for a in (-1, 1) for b in (-0.5, 0.5)]
    worst = max(wp_rho(L_t, t, np.broadcast_to(V1, (t.size, 2, 2)), np.broadcast_to(V2, (t.size, 2, 2))).max()
                for V1 in vertices for V2 in vertices)
    assert res.rho == pytest.approx(worst, abs=1e-10)
    # the initial-state law (6): Itilde = I (B square), G(0) = g_x(x_d(0))
    rho0 = np.linalg.norm(np.eye(2) - res.gain(0.0) @ wp_gx(wp_xd(np.array(0.0))), 2)
    assert res.rho0 == pytest.approx(rho0, abs=1e-10) and rho0 < 1


def test_wellposed_global_design_learns_with_a_q_filter(wellposed):
    """With Q = Butterworth(4) forward-backward at 10 rad/s the design converges below 1e-3 within 250
    iterations and x_k(0) -> x_d(0) to machine precision."""
    res = symilc.synthesize(wellposed, structure="poly:3", scenarios="global")
    law = symilc.make_law("paper", wellposed, res.gain, q_filter=10.0)
    run = symilc.learn(wellposed, law, iterations=250, progress=False)
    # the first trial is the model's u_1 = 0: its error is the free response's (test_simulation checks that
    # trial against scipy's DOP853)
    free = symilc.simulate(wellposed, None)
    assert run.error_sup[0] == pytest.approx(np.max(np.abs(wellposed.reference_samples() - free.y)), rel=1e-12)
    assert run.error_sup[-1] < 1e-3
    np.testing.assert_allclose(run.x0[-1], wp_xd(np.array(0.0)), atol=1e-12)


# --- robust design over parameter scenarios -------------------------------------------------------------
def uncertain_problem():
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="uncertain B")
    x, t = plant.x, plant.t
    a = plant.parameter("a", nominal=0.0, bounds=(-0.4, 0.6))
    plant.set_dynamics(f=-x, B=ca.blockcat([[1 + a + 0.3 * ca.sin(t), 0.3], [0.2 * a, 1 + 0.2 * ca.cos(t)]]))
    g = ca.vertcat(x[0] + 0.2 * ca.sin(x[1]), x[1])
    plant.set_output(g=g)
    x_d = ca.vertcat(ca.sin(t), 0.5 * ca.cos(t))
    return symilc.Problem(plant, reference=ca.substitute(g, x, x_d), horizon=3.0, sample_time=0.05, delay_bounds=TAU,
                          desired_state=x_d)


def rho_on_scenario(problem, gain, a):
    """||I - A_nominal L C_a|| along x_d, evaluated with CasADi functions built here."""
    plant = problem.plant
    t = problem.timepts
    B = ca.Function("B", [plant.t, plant.p], [plant.B])
    gx = ca.Function("gx", [plant.x], [ca.jacobian(plant.g, plant.x)])
    xd = ca.Function("xd", [plant.t], [problem.desired_state])
    out = []
    for ti, L in zip(t, gain.evaluate(t), strict=True):
        Bn = np.array(B(ti, 0.0))
        C = sum(np.array(gx(xd(ti + tau))) @ np.array(B(ti + tau, a)) for tau in TAU)
        out.append(np.linalg.norm(np.eye(2) - np.linalg.pinv(Bn) @ L @ C, 2))
    return max(out)


def test_robust_design_never_worse_on_its_worst_scenario():
    problem = uncertain_problem()
    robust = symilc.synthesize(problem, structure="poly:2", scenarios="vertices")
    nominal = symilc.synthesize(problem, structure="poly:2", scenarios="nominal")
    assert robust.success and nominal.success and robust.n_scenarios == 3
    scenarios = (0.0, -0.4, 0.6)
    worst_robust = max(rho_on_scenario(problem, robust.gain, a) for a in scenarios)
    worst_nominal = max(rho_on_scenario(problem, nominal.gain, a) for a in scenarios)
    assert robust.rho == pytest.approx(worst_robust, abs=1e-9)
    assert nominal.rho == pytest.approx(rho_on_scenario(problem, nominal.gain, 0.0), abs=1e-9)
    assert worst_robust <= worst_nominal + 1e-7
    # and samples given explicitly are the same scenarios
    samples = symilc.synthesize(problem, structure="poly:2", scenarios=np.array([[0.0], [-0.4], [0.6]]))
    assert samples.rho == pytest.approx(robust.rho, abs=1e-7)


# --- other shapes: 3 x 3 blocks (LMIs) and m < n (Itilde a projector) -------------------------------------
def three_state_problem():
    plant = symilc.Plant(states=3, inputs=3, outputs=3, name="three states")
    x, t = plant.x, plant.t
    B = ca.DM.eye(3) + 0.3 * ca.blockcat([[ca.sin(t), 0.2, 0], [0, ca.cos(t), 0.1], [0.1, 0, ca.sin(2 * t)]])
    plant.set_dynamics(f=-x, B=B)
    g = x + 0.1 * ca.sin(ca.vertcat(x[1], x[2], x[0]))
    plant.set_output(g=g)
    x_d = ca.vertcat(ca.sin(t), ca.cos(t), 0.5 * ca.sin(2 * t))
    return symilc.Problem(plant, reference=ca.substitute(g, x, x_d), horizon=2.0, sample_time=0.05, delay_bounds=TAU,
                          desired_state=x_d)


def test_three_by_three_blocks_use_lmis_and_agree(tmp_path):
    problem = three_state_problem()
    plant = problem.plant
    t = np.linspace(0, 2, 21)
    active = symilc.synthesize(problem, structure="poly:1", grid=t)
    full = symilc.synthesize(problem, structure="poly:1", grid=t, method="full")
    assert active.success and full.success
    assert active.rho == pytest.approx(full.rho, abs=1e-6)
    B = ca.Function("B", [plant.t], [plant.B])
    gx = ca.Function("gx", [plant.x], [ca.jacobian(plant.g, plant.x)])
    xd = ca.Function("xd", [plant.t], [problem.desired_state])
    rho = max(np.linalg.norm(np.eye(3) - np.linalg.inv(np.array(B(ti))) @ L @ sum(
        np.array(gx(xd(ti + tau))) @ np.array(B(ti + tau)) for tau in TAU), 2)
        for ti, L in zip(t, active.gain.evaluate(t), strict=True))
    assert active.rho == pytest.approx(rho, abs=1e-9)


def test_fewer_inputs_than_states_keeps_rho0_at_one():
    """With m < n, Itilde = B (B^T B)^{-1} B^T is a rank-m projector: I - Itilde L G keeps the eigenvalue 1 on
    the null space of B^T, so rho_0 >= 1 whatever L is."""
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="underactuated")
    x, t = plant.x, plant.t
    plant.set_dynamics(f=-x, B=ca.vertcat(1.0, 0.5))
    plant.set_output(g=x[0] + x[1])
    x_d = ca.vertcat(ca.sin(t), ca.cos(t))
    problem = symilc.Problem(plant, reference=ca.sin(t) + ca.cos(t), horizon=2.0, sample_time=0.05, delay_bounds=TAU,
                             desired_state=x_d)
    res = symilc.synthesize(problem)
    assert res.success and res.rho < 1e-6  # (7) can be met exactly: B_L C = 1
    assert res.rho0 >= 1 - 1e-9
    assert symilc.synthesize(problem, rho0_max=0.9).solver_status.startswith("infeasible")


def test_global_box_over_a_given_domain_is_exact(wellposed):
    domain = [[-0.1, 0.3], [0.2, 0.5]]
    res = symilc.synthesize(wellposed, structure="constant", scenarios="global", domain=domain, grid=21)
    # g_x = [[2, cos x2], [-0.5 sin x1, 1]]: the extremes sit on the domain's faces
    expected = [[[2, 2], [np.cos(0.5), np.cos(0.2)]], [[-0.5 * np.sin(0.3), 0.5 * np.sin(0.1)], [1, 1]]]
    np.testing.assert_allclose(res.info["g_x_box"], expected, atol=1e-9)
    assert res.success and res.n_scenarios == 16


def box_problem(g_of_x):
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="box")
    x, t = plant.x, plant.t
    plant.set_dynamics(f=-x, B=ca.DM.eye(2))
    g = g_of_x(x)
    plant.set_output(g=g)
    x_d = ca.vertcat(0.3 * ca.sin(t), 0.2 * ca.cos(t))
    return symilc.Problem(plant, reference=ca.substitute(g, x, x_d), horizon=1.0, sample_time=0.1, delay_bounds=TAU,
                          desired_state=x_d)


def test_interval_box_encloses_the_sampled_box():
    from symilc.synthesis import g_x_box

    problem = box_problem(lambda x: ca.vertcat(x[0] * x[0] - 2 * x[0] + ca.sin(x[1]), x[1] + 0.3 * x[0] * x[1]))
    domain = np.array([[-1.0, 2.0], [-0.5, 1.5]])
    params = np.zeros((1, 0))
    outer, how = g_x_box(problem, domain, params, "interval")
    inner, _ = g_x_box(problem, domain, params, "samples")
    assert how == "interval arithmetic"
    assert np.all(outer[..., 0] <= inner[..., 0] + 1e-12) and np.all(outer[..., 1] >= inner[..., 1] - 1e-12)
    # d/dx1 (x1^2 - 2 x1) = 2 x1 - 2 on [-1, 2]: [-4, 2], exact both ways; cos x2 on [-0.5, 1.5]: [cos 1.5, 1]
    np.testing.assert_allclose(outer[0, 0], [-4, 2], atol=1e-12)
    np.testing.assert_allclose(inner[0, 1], [np.cos(1.5), 1], atol=1e-9)
    np.testing.assert_allclose(outer[0, 1], [np.cos(1.5), 1], atol=1e-12)


def test_interval_rules_enclose_every_value():
    from symilc.synthesis import _interval_evaluate

    x, t = ca.SX.sym("x", 2), ca.SX.sym("t")
    e = ca.vertcat(ca.exp(0.3 * x[0]) * ca.sqrt(1 + x[1] ** 2) / (2 + ca.sin(x[0] * t)), x[0] ** 3 - ca.fabs(x[1]),
                   ca.tanh(x[0] - x[1]) + ca.cosh(0.5 * x[1]),
                   ca.log(3 + ca.cos(x[1])) * ca.atan(x[0]) - x[0] / (1.5 + ca.sin(x[1] + t)) ** 1.5)
    fun = ca.Function("e", [t, x], [ca.jacobian(e, x)])
    lower, upper = [np.array([0.0]), np.array([-1.5, -0.7])], [np.array([2.0]), np.array([0.8, 2.5])]
    lo, hi = _interval_evaluate(fun, lower, upper)
    rng = np.random.default_rng(7)
    pts = rng.uniform(np.r_[lower[0], lower[1]], np.r_[upper[0], upper[1]], size=(3000, 3))
    values = np.asarray(fun.map(3000)(pts[:, 0], pts[:, 1:].T)).reshape(4, 3000, 2).transpose(1, 0, 2)
    assert np.all(values >= lo - 1e-12) and np.all(values <= hi + 1e-12)


def test_interval_box_falls_back_to_samples_without_a_rule():
    from scipy.special import erfinv

    problem = box_problem(lambda x: ca.vertcat(x[0] + 0.1 * ca.erfinv(0.5 * x[1]), x[1]))
    res = symilc.synthesize(problem, scenarios="global", domain=[[-1, 1], [-1, 1]], grid=11)
    assert res.success and "samples" in res.info["g_x_box_method"] and "no interval rule" in res.info["g_x_box_method"]
    # d/dx2 0.1 erfinv(x2 / 2) = 0.05 sqrt(pi)/2 exp(erfinv(x2 / 2)^2), smallest at 0, largest at +-1
    slope = lambda v: 0.05 * np.sqrt(np.pi) / 2 * np.exp(erfinv(v / 2) ** 2)  # noqa: E731
    np.testing.assert_allclose(res.info["g_x_box"][0][1], [slope(0.0), slope(1.0)], atol=1e-8)


def test_global_with_parameters_is_more_conservative():
    problem = uncertain_problem()
    robust = symilc.synthesize(problem, structure="poly:2")
    worst = symilc.synthesize(problem, structure="poly:2", scenarios="global")
    assert worst.success and worst.n_scenarios == 3 * 2 * 2  # parameters x (one varying g_x entry)^2
    np.testing.assert_allclose(worst.info["g_x_box"][0][1], [-0.2, 0.2], atol=1e-9)
    assert worst.rho >= robust.rho - 1e-9


# --- constraints ----------------------------------------------------------------------------------------
def test_rho0_and_gain_bounds_hold_and_cost_rho(wellposed):
    free = symilc.synthesize(wellposed, structure="poly:3")
    assert free.rho0 > 0.5 and free.gain.norm_sup(wellposed.timepts) > 0.5  # both bounds below bind
    initial = symilc.synthesize(wellposed, structure="poly:3", rho0_max=0.3)
    assert initial.success, initial.message
    rho0 = np.linalg.norm(np.eye(2) - initial.gain(0.0) @ wp_gx(wp_xd(np.array(0.0))), 2)
    assert initial.rho0 == pytest.approx(rho0, abs=1e-12) and rho0 <= 0.3 + 1e-7
    small = symilc.synthesize(wellposed, structure="poly:3", gain_bound=0.45)
    assert small.success, small.message
    fine = np.linspace(0, wellposed.horizon, 2001)
    assert small.gain.norm_sup(wellposed.timepts) <= 0.45 + 1e-7
    assert small.gain.norm_sup(fine) <= 0.45 + 1e-4  # imposed on the grid; between grid times L is smooth
    assert min(initial.rho, small.rho) >= free.rho - 1e-9


def test_infeasible_program_says_so(wellposed):
    # ||I - L G|| >= 1 - ||L|| ||G|| > 0.5 when ||L|| <= 1e-3
    res = symilc.synthesize(wellposed, rho0_max=0.5, gain_bound=1e-3)
    assert not res.success and res.gain is None
    assert res.solver_status.startswith("infeasible") and "infeasible" in res.message


def test_mask_fixes_entries_to_zero(wellposed):
    res = symilc.synthesize(wellposed, structure="poly:2", mask=np.eye(2, dtype=bool))
    assert res.success
    assert np.all(res.gain.coefficients[:, 0, 1] == 0) and np.all(res.gain.coefficients[:, 1, 0] == 0)
    t = wellposed.timepts
    assert res.rho == pytest.approx(wp_rho(res.gain.evaluate(t), t).max(), abs=1e-10)


def test_piecewise_linear_gain_is_continuous_and_between_pwc_and_poly(wellposed):
    res = symilc.synthesize(wellposed, structure="pwl:4")
    assert res.success and res.gain.structure == "samples" and res.gain.coefficients.shape == (5, 2, 2)
    np.testing.assert_allclose(res.gain.timepts, [0, 2.5, 5, 7.5, 10])
    t = np.linspace(0, 10, 1001)
    assert np.max(np.abs(np.diff(res.gain.evaluate(t), axis=0))) < 0.01  # no jumps
    constant = symilc.synthesize(wellposed)
    assert res.rho <= constant.rho + 1e-9  # a constant L is one of its members


@pytest.mark.parametrize("structure", ["pwc:4", "pwl:3"])
def test_plot_and_gain_round_trip(wellposed, tmp_path, structure):
    res = symilc.synthesize(wellposed, structure=structure)
    fig = res.plot()
    assert len(fig.axes) == 2
    path = res.gain.save(tmp_path / "g.json")
    back = symilc.Gain.load(path)
    t = np.linspace(0, 10, 57)
    np.testing.assert_array_equal(back.evaluate(t), res.gain.evaluate(t))
    assert res.build_seconds >= 0 and res.total_seconds >= res.solve_seconds


# --- bad input -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs,field", [
    (dict(structure="pwc"), "structure"), (dict(structure="poly:-1"), "structure"),
    (dict(structure="spline:3"), "structure"), (dict(structure="pwc:x"), "structure"),
    (dict(structure="pwl:0"), "structure"),
    (dict(rho0_max=0), "rho0_max"), (dict(rho0_max=-0.5), "rho0_max"),
    (dict(mask=np.ones((3, 2), bool)), "mask"), (dict(mask=np.zeros((2, 2), bool)), "mask"),
    (dict(norm="fro"), "norm"), (dict(gain_bound=0.0), "gain_bound"), (dict(grid=1), "grid"),
    (dict(domain=[[0, 1], [0, 1]]), "domain"), (dict(scenarios="everything"), "scenarios"),
    (dict(scenarios=np.ones((2, 3))), "scenarios"), (dict(method="fast"), "method"),
])
def test_bad_input_names_the_field(wellposed, kwargs, field):
    with pytest.raises(SymilcValueError, match=f"^{field}: "):
        symilc.synthesize(wellposed, **kwargs)


def test_too_large_a_program_is_refused_before_it_is_built(wellposed):
    with pytest.raises(SymilcValueError, match="^grid: "):
        symilc.synthesize(wellposed, structure="pwc:200", grid=20001, scenarios="global")


def test_problem_without_x_d_is_a_clear_error():
    """y = x^2 never equals y_d = -1 - t: no x_d exists, whatever method looks for one. (The seed example
    has no desired_state either, but x_d-by-continuation finds one for it at |x| ~ 1e3.)"""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="unreachable")
    plant.set_dynamics(f=-plant.x, B=1.0)
    plant.set_output(g=plant.x ** 2)
    problem = symilc.Problem(plant, reference=-1 - plant.t, horizon=1.0, sample_time=0.1, delay_bounds=TAU)
    with pytest.raises(SymilcValueError, match="^desired_state: "):
        symilc.synthesize(problem)


def test_rho_agrees_with_the_verifier(wellposed):
    from symilc import condition
    for structure, scenarios in (("pwc:5", "vertices"), ("poly:3", "global")):
        res = symilc.synthesize(wellposed, structure=structure, scenarios=scenarios)
        check = condition.condition(wellposed, res.gain, timepts=wellposed.timepts, norm=2)
        assert check.sup == pytest.approx(res.rho_xd, abs=1e-9)
        np.testing.assert_allclose(check.rho, res.rho_xd_t, atol=1e-9)
        assert condition.initial_factor(wellposed, res.gain).norm == pytest.approx(res.rho0, abs=1e-9)
    problem = uncertain_problem()
    res = symilc.synthesize(problem, structure="poly:2")
    assert condition.condition(problem, res.gain, timepts=problem.timepts).sup == pytest.approx(res.rho, abs=1e-9)


# --- command line ---------------------------------------------------------------------------------------
def test_cli_writes_the_gain_and_prints_json(tmp_path, capsys):
    out = tmp_path / "sub" / "gain.json"
    code = main(["synthesize", "wellposed_example", "-o", str(out), "--structure", "poly:3",
                 "--global", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["solver_status"] == "optimal" and report["rho"] == pytest.approx(0.794, abs=1e-3)
    gain = symilc.Gain.load(out)
    assert gain.structure == "poly" and gain.info["rho"] == pytest.approx(report["rho"])
    assert [p.name for p in out.parent.iterdir()] == ["gain.json"]  # no temporary file left behind


def test_cli_failures(tmp_path, capsys):
    out = tmp_path / "gain.json"
    assert main(["synthesize", "wellposed_example", "--structure", "pwc"]) == 2
    assert capsys.readouterr().err.startswith("symilc synthesize: structure: ")
    assert main(["synthesize", "wellposed_example", "-o", str(out), "--rho0-max", "0.5",
                 "--gain-bound", "0.001", "--json"]) == 1
    report = json.loads(capsys.readouterr().out, parse_constant=lambda token: pytest.fail(f"non-JSON {token}"))
    assert report["solver_status"].startswith("infeasible") and report["rho"] is None
    assert not out.exists()
    assert main(["synthesize", "wellposed_example", "--global", "--domain", "0:1,2"]) == 2
    assert capsys.readouterr().err.startswith("symilc synthesize: --domain: ")
    assert main(["synthesize", "wellposed_example", "--global", "--domain", "0:1,0:1:2"]) == 2
    assert main(["synthesize", "wellposed_example", "--global", "--domain=-4:4,-4:4",
                 "--box", "samples"]) == 0
    assert "box by dense samples" in capsys.readouterr().out


_PROJECTOR_MODEL = '''
import casadi as ca
import symilc


def problem(w={w}):
    """m = 2 > r = 1: I - B_L(t) g_x B is I minus a rank-one matrix, its eigenvalue 1 exact, so rho* = 1 exactly."""
    plant = symilc.Plant(states=2, inputs=2, outputs=1, name="more inputs than outputs")
    x, xt, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.1 * xt[1], -x[1] + 0.1 * xt[0]), B=ca.DM.eye(2))
    plant.set_output(g=x[0] + w * x[1])
    return symilc.Problem(plant, reference=0.5 * ca.sin(t), horizon=1.0, sample_time=0.05,
                          delay_bounds=(0.04, 0.08), delay=0.06, x0=[0.0, 0.0])
'''


@pytest.mark.parametrize("w", [1.0, 0.7])
def test_an_optimum_of_exactly_one_meets_nothing_however_it_rounds(tmp_path, capsys, w):
    """With more inputs than outputs (m > r) no gain reaches below 1: I - B_L G keeps the eigenvalue 1 of G's null
    space, and the optimum B_L = G^T / (2 |G|^2) gives exactly 1, which numpy computes as 1 - eps for w = 1 and as
    1.0 for w = 0.7. Neither meets (7) (rho* <= 1 - Budget.certificate_margin, what verify's row asks), so
    ``symilc synthesize`` exits 1 and writes nothing in both, and the message says why."""
    model = tmp_path / "projector.py"
    model.write_text(_PROJECTOR_MODEL.format(w=w))
    from symilc.problem import load_problem

    result = symilc.synthesize(load_problem(str(model)))
    assert result.success and abs(result.rho - 1) <= 4 * np.finfo(float).eps and not result.meets
    assert "rounding cannot tell it from 1" in result.message
    out = tmp_path / "gain.json"
    assert main(["synthesize", str(model), "-o", str(out)]) == 1 and not out.exists()
    printed = capsys.readouterr().out
    assert "not below 1 - 3.5e-09" in printed
    assert "no structure can" in printed and "richer --structure" not in printed   # every L(t) keeps the eigenvalue 1


def test_without_a_gain_a_plant_with_more_inputs_than_outputs_is_sent_to_a_model_based_law(tmp_path, capsys):
    """No gain anywhere and m > r: the best constant L gives rho* = 1 exactly (the eigenvalue 1 of G's null space
    stays for every L(t)), so verify proposes none and does not send the user to synthesize (which writes nothing
    for this plant, whatever --structure), and learn refuses naming the same next step."""
    model = tmp_path / "projector.py"
    model.write_text(_PROJECTOR_MODEL.format(w=1.0))
    assert main(["verify", str(model)]) == 1
    out = capsys.readouterr().out
    (row,) = [line for line in out.splitlines() if line.startswith("  proposed gain:")]
    assert "does not meet (7)" in row and "save it with" not in row
    assert "a gain is proposed" not in out and "no L of any structure" in out
    assert out.strip().splitlines()[-1].startswith(f"next: symilc verify {model} --law noilc")
    assert main(["learn", str(model)]) == 2
    captured = capsys.readouterr()
    assert f"symilc verify {model} --law noilc" in captured.err and "synthesize" not in captured.err


@pytest.mark.parametrize("bad", ["x", -1.0, 1.0, float("nan")])
def test_a_bad_margin_names_the_field_and_the_fix(bad):
    """synthesize's and condition's margin: a number in [0, 1), else an error naming "margin" and the default."""
    from symilc.condition import condition
    from symilc.errors import SymilcError

    problem = symilc.load_problem("linear_delay")
    for call in (lambda: symilc.synthesize(problem, margin=bad, progress=False), lambda: condition(problem, margin=bad)):
        with pytest.raises(SymilcError, match=r"margin: .*give a number in \[0, 1\)"):
            call()
