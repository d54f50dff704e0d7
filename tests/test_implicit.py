"""The implicit Radau IIA step for stiff plants (symilc.implicit) and the re-check of RK4's stability
region along every trial, against exact solutions and scipy's Radau by the method of steps."""

import json

import casadi as ca
import numpy as np
import pytest
from delay_reference import solve_delay_reference
from scipy.linalg import expm
from test_cli_fuzz import model_text
from test_simulation import _history_jump_problem, _steps_solution, _stiff_exact, _stiff_problem

import symilc
from symilc import implicit, simulation, stepping
from symilc.cli import main
from symilc.errors import SymilcValueError
from symilc.simulation import _Jacobians


def test_radau_coefficients_are_the_collocation_method():
    """Order conditions B(5) of the nodes with the weights, C(3) of the matrix, and R(z) = e^z + O(z^6)."""
    c, A = np.array(implicit.NODES), implicit.COEFFICIENTS
    b = A[-1]
    for k in range(1, 6):
        assert b @ c ** (k - 1) == pytest.approx(1 / k, abs=1e-14)
    for k in range(1, 4):
        np.testing.assert_allclose(A @ c ** (k - 1), c**k / k, atol=1e-14)
    for z in (0.04, -0.04, 0.04j):    # the local error falls as z^6: order 5
        ratio = abs(implicit.stability_function(2 * z) - np.exp(2 * z)) / abs(implicit.stability_function(z) - np.exp(z))
        assert ratio == pytest.approx(2**6, rel=0.1)
    assert abs(implicit.stability_function(-1e8)) < 1e-7          # L-stable
    assert np.all(np.abs(implicit.stability_function(-np.logspace(-3, 6, 50) + 1j * np.linspace(-1e3, 1e3, 50))) <= 1)


@pytest.mark.parametrize("lam", [-100.0, -1000.0, -5000.0, -5e4, -1e6])
def test_the_stiff_delay_equation_matches_its_exact_solution(lam):
    """x' = lam x + 0.3 x(t - tau), dT = 0.05, against the method of steps in closed form: RK4 where it
    needs at most max_substeps, the implicit step beyond."""
    problem = _stiff_problem(lam)
    result = symilc.simulate(problem, None)
    assert result.success, result.message
    exact = _stiff_exact(lam, problem.N)
    assert np.max(np.abs(result.x[:, 0] - exact)) <= 1e-8
    assert result.steps.method == ("rk4" if lam >= -5000 else "implicit")
    assert result.steps.radius == pytest.approx(-lam)
    if result.steps.implicit:
        assert "Radau IIA" in result.steps.message and "RK4 would need more than 128" in result.steps.message


def _forced_exact(lam: float, u: np.ndarray, lag: int = 7, b: float = 0.3, dT: float = 0.05) -> np.ndarray:
    """x' = lam x + b x(t - lag dT) - lam u(t), u held, x = 1 for t <= 0: the chain of ``_stiff_exact``
    with every link's held input as one more constant state."""
    x, flows = [1.0], {}
    for i in range(u.size - 1):
        k = i // lag + 1
        if k not in flows:   # the chain's flow over one step, the first row (the one link x is read from)
            A = np.zeros((2 * k + 1, 2 * k + 1))
            for q in range(k):
                A[q, q] = lam
                A[q, q + 1 if q + 1 < k else 2 * k] = b
                A[q, k + q] = -lam
            flows[k] = expm(A * dT)[0]
        start = np.array([x[i - q * lag] for q in range(k)] + [u[i - q * lag] for q in range(k)] + [1.0])
        x.append(flows[k] @ start)
    return np.array(x)


@pytest.mark.parametrize("lam", [-5e4, -1e6])
def test_a_forced_stiff_plant_stays_accurate_at_order_one_states(lam):
    """x' = lam (x - u) + 0.3 x(t - tau): the state follows u (order 1), exactly by the method of steps."""
    plant = symilc.Plant(1, 1, 1, name=f"forced stiff {lam:g}")
    plant.set_dynamics(f=lam * plant.x + 0.3 * plant.x_tau, B=-lam)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.05, delay_bounds=(0.3, 0.4),
                             delay=0.35, x0=[1.0])
    u = np.cos(3 * problem.timepts)
    result = symilc.simulate(problem, u[:, None])
    assert result.success and result.steps.implicit, result.message
    assert np.max(np.abs(result.x[:, 0] - _forced_exact(lam, u))) <= 1e-8


def _actuator_problem() -> symilc.Problem:
    """A fast first-order actuator x1' = -1e4 (x1 - u) driving a slow delayed nonlinear state."""
    plant = symilc.Plant(2, 1, 1, name="fast actuator")
    x, xt = plant.x, plant.x_tau
    plant.set_dynamics(f=ca.vertcat(-1e4 * x[0], -0.5 * x[1] + ca.sin(x[0]) + 0.4 * ca.tanh(xt[1])),
                       B=ca.vertcat(1e4, 0))
    plant.set_output(g=x[1])
    return symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.05, delay_bounds=(0.2, 0.3), delay=0.23,
                          x0=[0.0, 0.5])


def _actuator_rhs(t, x, xt, u):
    return np.array([-1e4 * (x[0] - u[0]), -0.5 * x[1] + np.sin(x[0]) + 0.4 * np.tanh(xt[1])])


def test_a_stiff_nonlinear_plant_against_scipy_radau():
    problem = _actuator_problem()
    u = np.sin(2 * problem.timepts)[:, None] + 0.5 * (problem.timepts > 0.6)[:, None]
    result = symilc.simulate(problem, u)
    assert result.success and result.steps.implicit, result.message
    reference = solve_delay_reference(_actuator_rhs, problem.x0, u, problem.timepts, problem.delay, method="Radau",
                                      rtol=1e-11, atol=1e-13)
    assert np.max(np.abs(result.x - reference)) <= 1e-8
    batch = symilc.simulate_batch(problem, np.stack([u, 0.5 * u]))
    np.testing.assert_allclose(batch[0].x, result.x, rtol=0, atol=1e-14)
    assert batch[1].success and batch[1].steps.implicit


def test_the_implicit_step_can_be_forced_and_rk4_alone_refuses():
    forced = symilc.simulate(_stiff_problem(-100.0), None, steps=symilc.StepPolicy(method="implicit"))
    assert forced.success and forced.steps.implicit and forced.steps.chosen
    assert np.max(np.abs(forced.x[:, 0] - _stiff_exact(-100.0, 40))) <= 1e-8
    given = symilc.simulate(_stiff_problem(-1e6), None, substeps=7, steps=symilc.StepPolicy(method="implicit"))
    assert given.success and given.steps.implicit and not given.steps.chosen and given.steps.substeps == 7
    # RK4 would need 20 000 steps per sample: refused at any budget below, here 24
    explicit = symilc.simulate(_stiff_problem(-1e6), None, steps=symilc.StepPolicy(method="rk4", max_substeps=24))
    assert not explicit.success and "too stiff for explicit RK4" in explicit.message
    for field, value in [("method", "euler"), ("newton_iterations", 1)]:
        with pytest.raises(SymilcValueError, match=field):
            symilc.StepPolicy(**{field: value})


@pytest.mark.parametrize("build", ["fixed", "sweep"])
@pytest.mark.parametrize("dT", [0.1, 0.05])
def test_the_implicit_step_steps_onto_the_history_jumps(dT, build):
    """u' = -u(t - 1), history 0, u(0) = 1 (the jump at 0 reappears at 1, 2, 3): forced implicit, within
    1e-8 of the method of steps, in both builds."""
    problem = _history_jump_problem(dT)
    result = symilc.simulate(problem, None, steps=symilc.StepPolicy(method="implicit"), build=build)
    assert result.success and result.steps.implicit, result.message
    assert np.max(np.abs(result.x[:, 0] - _steps_solution(problem.timepts))) <= 1e-8


def _stiff_family() -> symilc.Problem:
    """x' = lam x + 0.3 x(t - tau) - lam u, lam a parameter in [-5000, -100], x = 1 for t <= 0, dT = 0.05,
    tau in [0.3, 0.4]: one plant (one compiled sweep) for the whole range of stiffness."""
    plant = symilc.Plant(1, 1, 1, name="stiff family")
    lam = plant.parameter("lam", nominal=-1000.0, bounds=(-5000.0, -100.0))
    plant.set_dynamics(f=lam * plant.x + 0.3 * plant.x_tau, B=-lam)
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.05, delay_bounds=(0.3, 0.4), delay=0.35,
                          x0=[1.0])


def _family_exact(lam: float, u: np.ndarray, tau: float, fine: int = 5) -> np.ndarray:
    """``_forced_exact`` at a delay of whole hundredths: on the grid dT / 5 = 0.01, where tau is a whole number
    of steps and u (held per sample) is held per fine step too; every fifth point."""
    lag = round(tau / (0.05 / fine))
    assert abs(lag * 0.05 / fine - tau) < 1e-12
    return _forced_exact(lam, np.repeat(u, fine)[:(u.size - 1) * fine + 1], lag, dT=0.05 / fine)[::fine]


def test_the_sweep_build_takes_the_implicit_step_over_many_delays():
    """11 delays, 3 stiffnesses, with and without an input, in one batch: more than 8 delays, so the sweep build
    with the implicit step (it refused before); every trial within 1e-8 of the exact solution. The fixed build
    at the same delay steps on another grid (balanced between the cuts, where the sweep's is uniform with the
    cuts inserted): the two agree to 1e-10 where both resolve the transients (lam <= -1000: to 1e-15), and
    at lam = -100, where each build's own error is a few 1e-9 (the step is chosen for the box, 5000), to 5e-9. The
    fixed build's batch runs its C on threads (its SIMD lanes give the same bits; the implicit step's lanes are held
    to the single trial in ``test_a_stiff_nonlinear_plant_against_scipy_radau``)."""
    problem = _stiff_family()
    steps = symilc.StepPolicy(method="implicit")
    delays = np.round(np.linspace(0.3, 0.4, 11), 12)
    lams = np.array([-100.0, -1000.0, -5000.0])
    t = problem.timepts
    inputs = np.stack([0 * t, np.cos(3 * t)])[:, :, None]
    grid = [(tau, lam, k) for tau in delays for lam in lams for k in range(2)]
    taus, params, u = (np.array([g[0] for g in grid]), np.array([[g[1]] for g in grid]),
                       inputs[[g[2] for g in grid]])
    runs = symilc.simulate_batch(problem, u, delay=taus, params=params, steps=steps)
    assert all(r.success and r.steps.implicit for r in runs), runs[0].message
    exact = np.array([_family_exact(lam, inputs[k, :, 0], tau) for tau, lam, k in grid])
    assert np.max(np.abs(np.array([r.x[:, 0] for r in runs]) - exact)) <= 1e-8
    alone = symilc.simulate(problem, u[0], delay=taus[0], params=params[0], steps=steps, build="sweep")
    np.testing.assert_array_equal(alone.x, runs[0].x)     # the batch ran the sweep build
    rows = np.flatnonzero(np.isin(taus, [0.31, 0.35]))     # the fixed build at two of the delays, its C on threads
    fixed = simulation.simulator(problem, None, steps).run_batch(u[rows], delay=taus[rows], params=params[rows],
                                                                 build="fixed", simd=False)
    differences = np.abs(np.array([r.x[:, 0] for r in fixed]) - np.array([runs[k].x[:, 0] for k in rows])).max(axis=1)
    slow = params[rows, 0] == -100.0
    assert differences[~slow].max() <= 1e-10 and differences[slow].max() <= 5e-9


def test_a_stiff_plant_at_a_million_in_the_sweep_build_is_the_fixed_build():
    """lam = -1e6 takes the implicit step by itself (RK4 would need more than 128 steps): the sweep build gives
    the exact solution like the fixed build."""
    problem = _stiff_problem(-1e6)
    fixed, sweep = (symilc.simulate(problem, None, build=build) for build in ("fixed", "sweep"))
    assert sweep.success and sweep.steps.implicit, sweep.message
    assert np.max(np.abs(sweep.x[:, 0] - _stiff_exact(-1e6, problem.N))) <= 1e-8
    assert np.max(np.abs(sweep.x - fixed.x)) <= 1e-10


def test_an_unconverged_newton_iteration_fails_the_sweep_trial_too():
    """x' = -1e4 x^3 + 0.3 x(t - tau) from x = 1 at 6 given steps: simplified Newton from the step's start does not
    converge in the first sample interval, and both builds stop there with a message instead of a state."""
    plant = symilc.Plant(1, 1, 1, name="cubic stiff")
    plant.set_dynamics(f=-1e4 * plant.x**3 + 0.3 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=0.5, sample_time=0.05, delay_bounds=(0.3, 0.4),
                             delay=0.35, x0=[1.0])
    steps = symilc.StepPolicy(method="implicit")
    for build in ("fixed", "sweep"):
        result = symilc.simulate(problem, None, substeps=6, steps=steps, build=build)
        assert not result.success and "at t = 0.05" in result.message and "Newton" in result.message, result.message
        assert np.isnan(result.x[1:]).all() and result.x[0, 0] == 1.0


def test_implicit_steps_are_no_longer_than_the_shortest_delay():
    """tau1 = 0.004 with dT = 0.05: at least 13 steps per sample, so the delayed state is read from finished steps."""
    plant = symilc.Plant(1, 1, 1, name="short delay, stiff")
    plant.set_dynamics(f=-1e4 * plant.x + 0.3 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=0.2, sample_time=0.05, delay_bounds=(0.004, 0.006),
                             delay=0.005, x0=[1.0])
    choice = symilc.step_choice(problem)
    assert choice.implicit and choice.substeps >= 13
    tight = symilc.step_choice(problem, steps=symilc.StepPolicy(max_substeps=10))
    assert not tight.ok and "shortest delay" in tight.message


def _leaving_problem() -> symilc.Problem:
    """x1' = u, x2' = -(1 + 1000 x1^2) x2 with x2(0) = 0: the probe (u = 0) sees rho(A) = 1; a trial with
    u = 1 has rho = 1 + 1000 t^2, past RK4's region at the chosen m steps of dT / m once h rho > 2.5 (m = 2:
    t > 0.35); x2 stays 0, so nothing diverges and only the re-check can tell."""
    plant = symilc.Plant(2, 1, 1, name="stiffening")
    x = plant.x
    plant.set_dynamics(f=ca.vertcat(0, -(1 + 1000 * x[0] ** 2) * x[1]), B=ca.vertcat(1, 0))
    plant.set_output(g=x[0])
    return symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.05, delay_bounds=(0.1, 0.1), delay=0.1,
                          x0=[0.0, 0.0])


def test_a_trajectory_that_leaves_the_stability_region_is_refused_naming_the_time():
    problem = _leaving_problem()
    m = symilc.step_choice(problem).substeps
    assert symilc.step_choice(problem).method == "rk4"
    ones = np.ones((problem.N + 1, 1))
    result = symilc.simulate(problem, ones)
    assert not result.success and np.isnan(result.x).all()
    first = problem.timepts[np.argmax(problem.sample_time / m * (1 + 1000 * problem.timepts**2) > stepping.STABLE)]
    assert f"trial refused at t = {first:.4g}" in result.message and "stability region" in result.message
    assert symilc.simulate(problem, 0.1 * ones).success      # rho <= 11 stays inside
    batch = symilc.simulate_batch(problem, np.stack([0.1 * ones, ones, 0.1 * ones]))
    assert [r.success for r in batch] == [True, False, True] and batch[1].message == result.message


def test_the_safe_radius_is_the_closed_form_of_the_interval_bound():
    """||A||_inf + ||A_tau||_inf of the stiffening plant within |x| <= R is 1 + 3000 R^2 (row 2: 2000 R^2 + 1 + 1000
    R^2): the largest R keeping h times it <= 2.5 at h = dT / 6, and no trial within it is re-checked."""
    problem = _leaving_problem()
    h = problem.sample_time / 6
    assert stepping.jacobian_bound(problem, 0.2) == pytest.approx(1 + 3000 * 0.04)
    radius = stepping.safe_radius(problem, stepping.STABLE / h, 1e50)
    assert radius == pytest.approx(np.sqrt((stepping.STABLE / h - 1) / 3000), rel=1e-6)
    checker = _Jacobians(problem, radius)
    assert not checker.needed(np.full((3, 2), 0.9 * radius), np.zeros(0)) and checker.needed(np.full(2, 1.1 * radius),
                                                                                              np.zeros(0))


def test_the_recheck_finds_the_first_sample_outside():
    """stability_along against the closed form h (1 + 1000 x1^2) at the states of two trials."""
    problem = _leaving_problem()
    choice = symilc.step_choice(problem)
    t = problem.timepts
    states = np.stack([np.stack([s * t, 0 * t], axis=1) for s in (0.1, 1.0, 2.0)])
    first = stepping.stability_along(problem, choice, states, np.zeros((3, 0)), problem.delay, _Jacobians(problem))
    h = problem.sample_time / choice.substeps
    expected = [next((i for i in range(t.size) if h * (1 + 1000 * (s * t[i]) ** 2) > 2.5), -1)
                for s in (0.1, 1.0, 2.0)]
    assert first.tolist() == expected and expected[0] == -1 and expected[2] < expected[1]


def test_an_implicit_step_that_misses_the_tolerance_on_the_probe_is_refused():
    """x' = -1e4 x^3 + 0.3 x(t - tau) from x = 1: a nonlinear stiff transient between the first two samples,
    where simplified Newton from the step's start does not converge in 4 iterations. The probe at m and 2m
    steps measures it, and the trial is refused rather than reported as a success: at any budget, and at 12 the
    step grows from 4 through both measures (4 against the grid that halves its steps, then m/2 against m) to it."""
    plant = symilc.Plant(1, 1, 1, name="cubic stiff")
    plant.set_dynamics(f=-1e4 * plant.x**3 + 0.3 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=0.5, sample_time=0.05, delay_bounds=(0.3, 0.4),
                             delay=0.35, x0=[1.0])
    result = symilc.simulate(problem, None, steps=symilc.StepPolicy(max_substeps=12))
    assert not result.success and result.steps.implicit and not result.steps.ok and result.steps.substeps == 12
    assert "own error on the probe trial" in result.message and "newton_iterations" in result.message


def test_learn_takes_the_method_from_the_command_line(tmp_path, capsys):
    """``symilc learn --method implicit`` runs every trial with the implicit step, shows it and records it
    in the JSON; on a non-stiff plant its run matches RK4's."""
    path = tmp_path / "tiny.py"
    path.write_text(model_text())
    runs = {}
    for method in ("implicit", "rk4"):
        assert main(["learn", str(path), "--iterations", "5", "-q", "--json", "--method", method]) in (0, 1)
        runs[method] = json.loads(capsys.readouterr().out)
    assert runs["implicit"]["method"] == "implicit" and "Radau IIA" in runs["implicit"]["steps"]
    assert runs["rk4"]["method"] == "rk4" and runs["rk4"]["steps"].startswith("RK4")
    assert runs["implicit"]["error_sup"] == pytest.approx(runs["rk4"]["error_sup"], rel=1e-6)


def test_the_trial_jacobian_of_a_stiff_plant_through_the_sweep_build():
    """verify's box certificate forms its maps on the sweep build (``symilc.cells``) from the trial's Jacobian: for
    the stiff x' = -2e4 x + 0.3 x(t - tau) + 2e4 u (the implicit step, chosen) through the sweep build it is the
    method of steps in matrix exponentials (``test_lifted.delay_reference``), on and off the sample grid."""
    from test_lifted import delay_reference

    plant = symilc.Plant(1, 1, 1, name="stiff linear delay")
    plant.set_dynamics(f=-2e4 * plant.x + 0.3 * plant.x_tau, B=2e4)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=0.5, sample_time=0.05, delay_bounds=(0.1, 0.2),
                             delay=0.15, x0=[0.0])
    assert symilc.step_choice(problem).implicit
    N = problem.N
    for tau in (0.1, 0.137):
        J_u, J_x0 = symilc.simulate_jacobian(problem, np.zeros((N + 1, 1)), delay=tau, build="sweep")
        Gx, Gu = delay_reference(np.array([[-2e4]]), np.array([[0.3]]), np.array([[2e4]]), np.eye(1), 1, N, 1,
                                 problem.sample_time, tau, problem.horizon)
        assert np.max(np.abs(J_u.reshape(N + 1, N + 1) - Gu)) <= 1e-8 * np.abs(Gu).max()
        assert np.max(np.abs(J_x0.reshape(N + 1, 1) - Gx)) <= 1e-8


def test_the_sweep_build_from_a_delay_of_zero():
    """tau in [0, 0.1] (steps no longer than tau1 = 0 cannot be had: one step may hold several delays): nine delays
    from 0 in one batch, the sweep build; at tau = 0 the delayed state is the stage's own, iterated inside Newton
    as in the fixed build, and the trial is the scalar flow x' = (-1e4 + 0.3) x + 1e4 u exactly; at the other
    delays (whole multiples of dT / 4) the method of steps."""
    plant = symilc.Plant(1, 1, 1, name="stiff, delay from 0")
    plant.set_dynamics(f=-1e4 * plant.x + 0.3 * plant.x_tau, B=1e4)
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.05, delay_bounds=(0.0, 0.1), delay=0.05,
                             x0=[1.0])
    u = np.cos(3 * problem.timepts)
    delays = np.arange(9) * 0.0125
    runs = symilc.simulate_batch(problem, np.stack([u[:, None]] * 9), delay=delays)
    assert all(r.success and r.steps.implicit for r in runs), runs[0].message
    a, flow = -1e4 + 0.3, [1.0]
    for i in range(problem.N):
        flow.append(np.exp(a * 0.05) * flow[-1] + np.expm1(a * 0.05) / a * 1e4 * u[i])
    assert np.max(np.abs(runs[0].x[:, 0] - flow)) <= 1e-12
    for tau, run in zip(delays[1:], runs[1:], strict=True):
        exact = _forced_exact(-1e4, np.repeat(u, 4)[:problem.N * 4 + 1], round(tau / 0.0125), dT=0.0125)[::4]
        assert np.max(np.abs(run.x[:, 0] - exact)) <= 1e-8
