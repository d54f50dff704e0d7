"""What "converges" covers: the whole declared box, the declared start, the declared disturbances.

One plant per way a verdict built on a few points, on x_d alone or on the linear part alone goes wrong; each verdict
is checked against a truth that does not use verify: a long run of the learning loop (``symilc.learn_sweep``) or
the exact recursion of the initial-state law (6).
"""

import bump_plant
import casadi as ca
import numpy as np
import pytest

import symilc
from symilc.verification import verify


def input_gain_problem(b_of, params, bounds, nominal):
    """x' = -x + 0.3 x(t - tau) + b(p) u, y = x, x_d = sin 2t, the paper's law with L = 0.45: (7) is
    |1 - 0.9 b|, so the loop diverges where b(p) > 2.22 and converges where b is near 1."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="input gain b(p)")
    ps = [plant.parameter(name, nominal=nominal, bounds=bounds) for name in params]
    plant.set_dynamics(f=-plant.x + 0.3 * plant.x_tau, B=b_of(ps))
    plant.set_output(g=plant.x)
    x_d = ca.sin(2 * plant.t)
    return symilc.Problem(plant, reference=x_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                          desired_state=x_d, x0=[0.0], gain=0.45)


def long_run(problem, params, delay, iterations=300):
    """The real loop (paper's law, Q = 8 rad/s) at one scenario: (diverged, sup|e| of the first and last trial)."""
    law = symilc.PaperLaw(problem, q_filter=8.0)
    run = symilc.learn_sweep(problem, law, iterations=iterations, delays=[delay], disturbances=False,
                             params=np.atleast_2d(params) if params else None, progress=False).runs[0]
    return bool(not run.success or run.error_sup[-1] > 10 * run.error_sup[0]), run.error_sup[0], run.error_sup[-1]


def test_worst_parameter_inside_the_box():
    """b = 1 + 1.5 exp(-((p - 0.37) / 0.15)^2), p in [0, 1]: b is 1 at the nominal point and at both bounds, 2.5 at
    p = 0.37, off every axis grid point. The dense sample's worst points of (7) and r(w) lead the map there; without
    them (dense_seeds = 0) the search refines to p = 0.37 alone; the long run there diverges, at p = 0 it
    converges."""
    problem = input_gain_problem(lambda ps: 1 + 1.5 * ca.exp(-((ps[0] - 0.37) / 0.15) ** 2), ["p"], (0.0, 1.0), 0.0)
    seeded = verify(problem, q_filter=8.0, confirm=0, start=0)
    assert seeded.converges is False and "worst on the 256-point parameter sample" in seeded.checked
    assert seeded.coverage.worst[1][0] == pytest.approx(0.37, abs=0.02) and "parabolic" not in seeded.checked
    v = verify(problem, q_filter=8.0, confirm=0, start=0, budget=symilc.Budget(dense_seeds=0))
    cov = v.to_dict()["coverage"]
    assert v.converges is False and v.exit_code == 1
    assert cov["kind"] == "searched" and not cov["certified"] and cov["points"] == len(v.scenarios)
    assert cov["worst"]["parameters"][0] == pytest.approx(0.37, abs=0.02) and cov["worst"]["rate"] > 1
    assert "checked at" in v.checked and "worst found at" in v.checked and "parabolic refinement" in v.checked
    tau = cov["worst"]["delay"]
    assert long_run(problem, [0.37], tau)[0] is True
    assert long_run(problem, [0.0], tau)[0] is False


def test_a_narrow_bump_inside_the_box_is_found_by_the_dense_sample():
    """The bump of ``bump_plant``, 0.16 of the box wide: the axis grid and a refinement toward p = 0 never see it,
    and the cells of [0.5, 1] close on a remainder estimated from p = 0.5, 0.75, 1. The cheap quantities on the
    dense parameter sample find it: (7) fails at the sample point nearest 0.62 (its value the closed form there),
    the map search seeded there diverges, and the verdict names p near 0.62. The real loop at that scenario
    diverges; at p = 0 it converges."""
    problem = bump_plant.problem()
    v = verify(problem, q_filter=20.0, confirm=0, start=0)
    assert v.converges is False and v.exit_code == 1 and not v.coverage.certified and v.coverage.box is None
    tau, (p,), rate = v.coverage.worst
    assert p == pytest.approx(0.62, abs=0.02) and rate > 1
    assert v.verdict.startswith("does not converge: the sampled law diverges at") and "p = 0.6" in v.verdict
    assert "worst on the 256-point parameter sample" in v.checked
    c7 = v["(7) sup rho(t)"]
    closed_form = [abs(1 - bump_plant.gain(q) / bump_plant.gain(0.0)) for (q,) in v.coverage.conditions_at]
    assert len(closed_form) >= 256 and c7.status == "fail"
    assert c7.value == pytest.approx(max(closed_form), rel=1e-9) and c7.params[0] == pytest.approx(0.62, abs=0.005)
    law = symilc.PaperLaw(problem, q_filter=20.0)
    run = symilc.learn_sweep(problem, law, iterations=60, delays=[tau, tau], params=[[p], [0.0]], disturbances=False,
                             progress=False).runs
    assert not run[0].success or run[0].error_sup[-1] > 10 * run[0].error_sup[0]
    assert run[1].success and run[1].error_sup[-1] < 1e-2 * run[1].error_sup[0]


def test_five_parameters_worst_at_a_stack_up_corner():
    """b = 1 + 1.55 max(0, (p1 + ... + p5 - 3) / 2)^2, p_i in [-1, 1]: b = 1 wherever fewer than four parameters
    push together -- at the nominal point, at every axis point and at almost every Latin-hypercube point -- and
    2.55 at the corner p = 1, where the loop diverges with radius near 1.09. The corner search finds it; the long
    run there diverges."""
    b_of = lambda ps: 1 + 1.55 * ca.fmax(0, (sum(ps) - 3) / 2) ** 2   # noqa: E731
    problem = input_gain_problem(b_of, [f"p{i}" for i in range(5)], (-1.0, 1.0), 0.0)
    v = verify(problem, q_filter=8.0, confirm=0, start=0)
    cov = v.coverage
    assert v.converges is False
    assert cov.worst[1] == [1.0] * 5 and 1.05 < cov.worst[2] < 1.15
    assert "32 stack-up corner(s)" in v.checked
    assert long_run(problem, [1.0] * 5, cov.worst[0])[0] is True
    assert long_run(problem, [1.0, 1.0, 1.0, 1.0, -1.0], cov.worst[0])[0] is False


def spike_problem(K=12.0):
    """x' = Phi(x - x(t - tau)) + u, y = x, x_d = t (also before 0), Phi' = K exp(-((d - 0.09) / 0.003)^2): along
    the ramp x_d(t) - x_d(t - tau) = tau, so the plant is x' = u except for tau within a few 0.003 of 0.09
    (2.25 samples of 0.04 s), where it is x' = K (x - x(t - tau)) + u, an input gain near 1 / (1 - K tau)."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="delay spike")
    x, xt, t = plant.x[0], plant.x_tau[0], plant.t
    w = 0.003
    plant.set_dynamics(f=K * w * np.sqrt(np.pi) / 2 * ca.erf((x - xt - 0.09) / w), B=1.0)
    plant.set_output(g=x)
    plant.set_history(t)   # the ramp before t = 0 too: x_d(t) - x_d(t - tau) = tau at every t, u_d constant
    return symilc.Problem(plant, reference=t, horizon=1.0, sample_time=0.04, delay_bounds=(0.04, 0.1),
                          desired_state=t, x0=[0.0], gain=0.45, delay=0.07)


def test_a_narrow_spike_of_the_radius_in_tau():
    """tau1, mid, tau2 = 0.04, 0.07, 0.1 all see the radius of x' = u, so no bisection starts; the grid
    of quarter samples holds 0.09, where the radius is above 2 (a coarse delay_tol: the grid alone must find it).
    The long run at 0.09 diverges, at 0.07 it converges."""
    problem = spike_problem()
    v = verify(problem, q_filter=8.0, confirm=0, start=0, delay_tol=1.0)
    assert v.converges is False
    assert v.coverage.kind == "searched" and v.coverage.box is None   # a divergent box: no cell is even tried
    worst = v.coverage.worst
    assert worst[0] == pytest.approx(0.09, abs=1e-9) and worst[2] > 2
    assert {0.07, 0.09} <= {sc.delay for sc in v.scenarios}
    assert max(near_run(problem, 0.09)) > 1e3   # a perturbation of x_d's input grows until Phi saturates
    assert near_run(problem, 0.07)[-1] < 1e-3


def test_the_spike_map_against_a_method_of_steps_reference():
    """At tau = 0.09 the simulator's Jacobian of y in u (the fixed build, with the ramp history) equals finite
    differences of scipy's method-of-steps solution, and the lifted map built from those differences has the
    map's radius: the spike is the plant's, neither the simulator's nor the map's."""
    from delay_reference import solve_delay_reference
    from scipy.special import erf

    from symilc.lifted.dense import compose_trial_map
    from symilc.lifted.maps import law_jacobians, sampled_map
    from symilc.simulation import simulate_jacobian

    problem, tau, h = spike_problem(), 0.09, 1e-6
    t, count = problem.timepts, problem.N + 1
    phi = lambda d: 12.0 * 0.003 * np.sqrt(np.pi) / 2 * erf((d - 0.09) / 0.003)   # noqa: E731
    u_d = np.full((count, 1), 1 - phi(tau))
    rhs = lambda s, x, xt, u: phi(x - xt) + u   # noqa: E731

    def y(u):
        return solve_delay_reference(rhs, [0.0], u, t, tau, history=lambda s: np.array([s]), cache=False).reshape(-1)

    base = y(u_d)
    assert np.max(np.abs(base - t)) < 1e-12
    fd = np.column_stack([(y(u_d + h * np.eye(count)[:, [j]]) - base) / h for j in range(count)])
    dy_du, dy_dx0 = (np.asarray(a, float) for a in simulate_jacobian(problem, u_d, x0=[0.0], delay=tau,
                                                                          disturbances=False, build="fixed")[:2])
    dy_du, dy_dx0 = dy_du.reshape(count, count), dy_dx0.reshape(count, 1)
    assert np.max(np.abs(dy_du - fd)) < 1e-4 * np.max(np.abs(fd))
    law = symilc.PaperLaw(problem, q_filter=8.0)
    truth = compose_trial_map(law_jacobians(law, u_d, problem.reference_samples(), np.zeros(1)), fd, dy_dx0)
    rho = max(abs(np.linalg.eigvals(truth)))
    near = symilc.desired.resample(problem, symilc.desired.desired_trajectory(problem), t, tau)
    m = sampled_map(problem, law, tau, near, first_k=False, build="fixed")
    assert rho > 2 and m.rate == pytest.approx(rho, rel=1e-3)


def near_run(problem, delay, size=1e-8, iterations=30):
    """How much the real loop (paper's law, Q = 8 rad/s) amplifies a perturbation of ``size`` of u_d, trial by
    trial: two runs, from u_d and from u_d + the perturbation, and max|u_b - u_a| at each trial over the first.
    The spike is a property of the linearization, so its truth is the loop near x_d. u_d in closed form: along
    x_d = t, u_d = 1 - Phi(tau), a constant the hold reproduces exactly.

    Read a divergence as the largest amplification, never the last: where the map's radius is above 1 (about 7
    at 0.09, as a lifted map from finite differences of a method-of-steps solution also says) the run from u_d
    leaves x_d too, from its round-off (1e-15, times 7 per trial), and once both runs are out of the spike's
    0.003-wide linear zone they settle in the same saturated regime of Phi, so their gap shrinks back (to 0.27
    of the first after 30 trials). Which saturated state each run reaches hangs on its round-off: before the
    simulator cut its grid at the history's echoes the two runs happened to end apart and the last gap looked
    right. Where the loop converges the last gap is the one to read."""
    from scipy.special import erf

    t = problem.timepts
    w, K = 0.003, 12.0
    u_d = np.full(t.size, 1 - K * w * np.sqrt(np.pi) / 2 * erf((delay - 0.09) / w))
    push = size * np.random.default_rng(1).standard_normal(t.size)
    runs = []
    for u0 in (u_d, u_d + push):
        start = problem.replace(u0=u0.reshape(-1, 1))
        runs.append(symilc.learn(start, symilc.PaperLaw(start, q_filter=8.0), iterations=iterations, delay=delay,
                                 disturbances=False, progress=False, keep="all"))
    gap = np.max(np.abs(runs[1].u - runs[0].u), axis=(1, 2))
    return gap / gap[0]


def cubic_output_problem(u0):
    """x' = -x + 0.3 x(t - tau) + u, y = x + x^3, x_d = 0.3 sin 2t, a norm-optimal law with J fixed along x_d:
    near x_d it converges (rate 0.13); from u_1 = 3 the plant's gain is about 1 + 3 x^2 ~ 30 times the model's,
    and the loop overshoots further every trial."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="cubic output")
    x = plant.x
    plant.set_dynamics(f=-x + 0.3 * plant.x_tau, B=1.0)
    plant.set_output(g=x + x ** 3)
    x_d = 0.3 * ca.sin(2 * plant.t)
    return symilc.Problem(plant, reference=x_d + x_d ** 3, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                          desired_state=x_d, x0=[0.0], u0=u0)


def test_a_start_outside_the_basin_of_a_model_based_law():
    far, near = cubic_output_problem(3.0), cubic_output_problem(0.0)
    v = verify(far, law=symilc.NormOptimalLaw(far, R=1e-4), delays=[0.035], confirm=0, start=30)
    assert v.converges is False and v.exit_code == 1
    assert v.verdict.startswith("converges near x_d, not from the declared start")
    assert v["from the declared start"].status == "fail" and v.to_dict()["start"]["outcome"] == "diverges"
    truth = symilc.learn(far, symilc.NormOptimalLaw(far, R=1e-4), iterations=30, delay=0.035, disturbances=False,
                         progress=False)
    assert not truth.success and "diverged" in truth.message
    w = verify(near, law=symilc.NormOptimalLaw(near, R=1e-4), delays=[0.035], confirm=0, start=30)
    assert w.converges is True and w.start.outcome == "enters" and "from the declared start: enters" in w.verdict
    truth = symilc.learn(near, symilc.NormOptimalLaw(near, R=1e-4), iterations=30, delay=0.035, disturbances=False,
                         progress=False)
    assert truth.success and truth.error_sup[-1] < 1e-9


def offset_problem(v):
    """n = 2 > m = 1: x1' = -x1 + 0.2 x2(t - tau) + u, x2' = -x2 + 0.5 x1, y = x2 + (1 - e^(-10 t)) x1 + v. At t = 0
    the output sees only x2, which law (6) (it moves x(0) along B = e1) cannot move: e_k(0) = y_d(0) - x2(0) - v is
    the same every trial, and x1_{k+1}(0) = x1_k(0) + L1 e_k(0) = x1_1(0) - k L1 v exactly."""
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="output offset, n > m")
    x, xt, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.2 * xt[1], -x[1] + 0.5 * x[0]), B=ca.DM([[1.0], [0.0]]))
    plant.set_output(g=x[1] + (1 - ca.exp(-10 * t)) * x[0], v=None if v is None else ca.DM([v]))
    y_d = 0.5 * ca.sin(2 * t) * (1 - ca.exp(-10 * t)) + ca.sin(t) ** 2
    return symilc.Problem(plant, reference=y_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                          delay=0.035, x0=[0.0, 0.0], gain=[[0.5], [0.0]])


def test_drift_from_a_declared_output_offset():
    with_v, without = offset_problem(0.05), offset_problem(None)
    v = verify(with_v, q_filter=8.0, delays=[0.035], confirm=0, start=0)
    sm = v.results["sampled"][0.035]
    assert v.converges is False and sm.neutral.kind == "drift" and sm.verdict.decision == "diverges"
    assert v.to_dict()["scenarios"][0]["verdict"]["neutral"]["kind"] == "drift"
    op = verify(with_v, q_filter=8.0, delays=[0.035], confirm=0, start=0, method="operator")   # the same decision
    assert op.results["sampled"][0.035].method == "operator" and op.results["sampled"][0.035].neutral.kind == "drift"
    assert op.converges is False
    run = symilc.learn(with_v, symilc.PaperLaw(with_v, q_filter=8.0), iterations=40, disturbances=True,
                       progress=False, keep="all")
    k = np.arange(run.x0.shape[0])
    assert np.allclose(run.x0[:, 0], -k * 0.5 * 0.05, atol=1e-12)        # the exact recursion of law (6)
    assert run.error_sup[-1] > 2 * run.error_sup[10]                     # and the error grows with it
    w = verify(without, q_filter=8.0, delays=[0.035], confirm=0, start=0)
    assert w.converges is True and w.results["sampled"][0.035].neutral.kind == "fixed-point family"
    op = verify(without, q_filter=8.0, delays=[0.035], confirm=0, start=0, method="operator")
    assert op.converges is True and op.results["sampled"][0.035].neutral.kind == "fixed-point family"
    run = symilc.learn(without, symilc.PaperLaw(without, q_filter=8.0), iterations=40, disturbances=True,
                       progress=False)
    assert run.success and np.allclose(run.x0[-1], [0.0, 0.0]) and run.error_sup[-1] < 1e-2


INTERIOR_MODEL = '''
import casadi as ca
import symilc


def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="interior worst")
    p = plant.parameter("p", nominal=0.0, bounds=(0.0, 1.0))
    plant.set_dynamics(f=-plant.x + 0.3 * plant.x_tau, B=1 + 1.5 * ca.exp(-((p - 0.37) / 0.15) ** 2))
    plant.set_output(g=plant.x)
    x_d = ca.sin(2 * plant.t)
    return symilc.Problem(plant, reference=x_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                          desired_state=x_d, x0=[0.0], gain=0.45)
'''

CONVERGING_MODEL = '''
import casadi as ca
import symilc


def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="bounded, converging")
    x = plant.x
    plant.set_dynamics(f=-2 * ca.tanh(x) + 0.1 * ca.sin(plant.x_tau), B=1.0)
    plant.set_output(g=x + 0.1 * ca.sin(x))
    x_d = 0.5 * ca.sin(plant.t)
    return symilc.Problem(plant, reference=x_d + 0.1 * ca.sin(x_d), horizon=1.0, sample_time=0.05,
                          delay_bounds=(0.02, 0.05), desired_state=x_d, x0=[0.0], gain=0.4)
'''


def test_cli_names_what_was_checked_and_strict_asks_for_a_box_certificate(tmp_path, capsys):
    import json

    from symilc.cli import main

    model = tmp_path / "interior.py"
    model.write_text(INTERIOR_MODEL)
    assert main(["verify", str(model), "--q-filter", "8", "--confirm", "0", "--start", "0", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["coverage"]["kind"] == "searched" and out["coverage"]["text"].startswith("checked at")
    assert out["coverage"]["worst"]["parameters"][0] == pytest.approx(0.37, abs=0.02)
    model = tmp_path / "converging.py"
    model.write_text(CONVERGING_MODEL)
    assert main(["verify", str(model), "--law", "d", "--confirm", "0", "--start", "20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["converges"] is True and out["start"]["outcome"] == "enters" and out["start"]["trials"] <= 20
    assert out["paper_conditions"]["status"] == "pass"
    cells = out["coverage"]["cells"]   # the search converges, and every cell of the box closes
    assert out["coverage"]["kind"] == "certified" and cells["certified"] and cells["cells"] >= 1
    assert 0 < cells["largest_bound"] < 1 and "estimated" in cells["rests_on"]
    assert out["coverage"]["text"].startswith("certified over the box tau in [0.02, 0.05]")
    assert "certified over the box tau in [0.02, 0.05]" in out["checked"]
    assert main(["verify", str(model), "--law", "d", "--confirm", "0", "--start", "0", "--strict"]) == 0
    capsys.readouterr()
    # the same plant with a budget too small for any cell to close: the search decides, and --strict refuses
    from symilc.lifted import Budget

    problem = symilc.load_problem(str(model))
    v = verify(problem, law="d", confirm=0, start=0, budget=Budget(box_maps=1))
    assert v.converges is True and v.coverage.kind == "searched" and not v.coverage.certified
    assert v.exit_code == 0 and v.exit_code_for(strict=True) == 1
    assert "not certified over the box" in v.checked and "the budget ran out" in v.checked


def test_delay_grid_follows_the_sample_time():
    """tau1, tau2 and the quarter samples between them (which hold the half-sample resonances); a wide interval
    keeps its ends and an even choice of the resonances, max_delays in all."""
    from symilc.lifted import Budget
    from symilc.verification import delay_grid

    problem = spike_problem()                      # dT = 0.04, tau in [0.04, 0.1]
    assert np.allclose(delay_grid(problem, Budget()), np.arange(0.04, 0.1 + 1e-9, 0.01))
    wide = problem.replace(delay_bounds=(0.0, 0.96), delay=0.5)
    grid = delay_grid(wide, Budget())
    assert len(grid) == 17 and grid[0] == 0.0 and grid[-1] == 0.96
    assert all(abs(t / 0.02 - round(t / 0.02)) < 1e-9 for t in grid)   # each a multiple of dT / 2
    assert max(np.diff(grid)) < 0.1


def test_assumption_3_is_checked_on_the_dense_sample():
    """B(p) = 1 - 0.99 exp(-((p - 0.62) / 0.02)^2), p in [0, 1]: B is 1 at the vertices and 0.01 at p = 0.62. The A3
    row's sigma_min is the smallest closed-form B over the design and the dense sample (every 1/256 of the range:
    below 0.05 at the sample point nearest 0.62), not the vertices' 1."""
    from symilc.desired import desired_trajectory
    from symilc.parameter_sample import parameter_sample
    from symilc.verification import _a2_a4, scenario_design

    b = lambda p: 1 - 0.99 * np.exp(-((p - 0.62) / 0.02) ** 2)   # noqa: E731
    problem = input_gain_problem(lambda ps: 1 - 0.99 * ca.exp(-((ps[0] - 0.62) / 0.02) ** 2), ["p"], (0.0, 1.0), 0.0)
    budget = symilc.Budget()
    design = scenario_design(problem.plant, budget.max_vertices, budget.seed)[0]
    dense = parameter_sample(problem.plant.param_bounds, budget.dense_points, budget.seed + 6)
    rows, _ = _a2_a4(problem, desired_trajectory(problem), design, budget.seed, dense)
    a3 = next(r for r in rows if r.name == "A3 sigma_min(B)")
    assert a3.value == pytest.approx(min(b(q) for q in np.vstack([design, dense])[:, 0]), rel=1e-9)
    assert a3.value < 0.05 and min(b(q) for q in design[:, 0]) > 0.99
    assert f"at {len(design) + 256} parameter points" in a3.evidence


def spike_between_grid_problem(horizon=0.6):
    """``spike_problem``'s plant with the spike narrowed (0.001 wide) and moved to tau = 0.085, halfway between the
    quarter-sample grid points 0.08 and 0.09: the search's seven delays all see the radius of x' = u (0.55). The
    cells of the box [0.08, 0.1] split where an interior check refutes the estimate, and the half [0.08, 0.09] has
    its centre at the spike."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="delay spike between grid points")
    x, xt, t = plant.x[0], plant.x_tau[0], plant.t
    w, K = 0.001, 12.0
    plant.set_dynamics(f=K * w * np.sqrt(np.pi) / 2 * ca.erf((x - xt - 0.085) / w), B=1.0)
    plant.set_output(g=x)
    plant.set_history(t)
    return symilc.Problem(plant, reference=t, horizon=horizon, sample_time=0.04, delay_bounds=(0.04, 0.1),
                          desired_state=t, x0=[0.0], gain=0.45, delay=0.07)


def test_a_cell_centre_that_diverges_makes_the_verdict_diverge():
    """Every map of the search converges, but the cells' map at tau = 0.085 (a cell's centre) diverges: that scenario
    of the box counts as the search's do, so the verdict is "does not converge" there, not "converges" with exit 0.
    The truth, without verify: the real loop from the declared start at 0.085 falls to a few 1e-3 and then stalls
    above it (its linearization at x_d diverges), while at the grid's 0.07 it converges to rounding."""
    problem = spike_between_grid_problem()
    v = verify(problem, q_filter=8.0, confirm=0, start=0)
    assert v.converges is False and v.exit_code == 1
    assert v.coverage.worst[0] == pytest.approx(0.085, abs=1e-9) and v.coverage.worst[2] > 2
    assert v.coverage.kind == "searched" and not v.coverage.box.certified
    assert [d["delay"] for d in v.coverage.box.to_dict()["divergent"]] == [pytest.approx(0.085)]
    assert "diverges at tau = 0.085" in v.verdict
    law = symilc.PaperLaw(problem, q_filter=8.0)
    bad, good = (symilc.learn(problem, law, iterations=40, delay=tau, progress=False).error_sup for tau in (0.085, 0.07))
    assert bad[-1] > 3 * min(bad) and bad[-1] > 1e-3
    assert good[-1] < 1e-10


def far_gain_problem():
    """x' = -x + 0.5 x(t - tau) + B(x, p) u, y = x, x_d = 0.5 sin t, B = 1 + 0.2 sin x + 6 p (1 - exp(-(x / 1.5)^6)),
    p in [0, 1], from u_1 = 3: near x_d (|x| <= 0.5) B hardly depends on p, so every map has the same radius (0.7,
    the x(0) block) and the worst scenario is the nominal p = 0; far from x_d, where u_1 = 3 drives x, the gain at
    p = 1 is up to 7 times the model's and the loop overshoots further every trial."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="far gain")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    p = plant.parameter("p", nominal=0.0, bounds=(0.0, 1.0))
    plant.set_dynamics(f=-x + 0.5 * x_tau, B=1 + 0.2 * ca.sin(x) + 6 * p * (1 - ca.exp(-(x / 1.5) ** 6)))
    plant.set_output(g=x)
    x_d = 0.5 * ca.sin(t)
    return symilc.Problem(plant, reference=x_d, horizon=1.0, sample_time=0.02, delay_bounds=(0.04, 0.08),
                          delay=0.06, x0=[0.0], u0=[3.0], desired_state=x_d, gain=[[0.3]])


def test_the_declared_start_is_run_at_every_vertex_not_only_at_the_worst_rate():
    """The worst rate is at p = 0, where the loop from u_1 = 3 converges; at the vertex p = 1 the same start diverges.
    verify runs the start at the vertices too, so it says "not from the declared start" there (exit 1), not
    "converges" from a run at p = 0 alone. The truth, without verify: the real loop from the declared start."""
    problem = far_gain_problem()
    v = verify(problem, q_filter=15.0, confirm=0)
    assert v.converges is False and v.exit_code == 1
    assert v.start.outcome == "diverges" and v.start.params == [1.0]
    assert v.verdict.startswith("converges near x_d, not from the declared start") and "p = 1" in v.verdict
    law = symilc.PaperLaw(problem, q_filter=15.0)
    runs = {p: symilc.learn(problem, law, iterations=60, delay=0.04, params=[p], progress=False) for p in (0.0, 1.0)}
    assert runs[0.0].success and runs[0.0].error_sup[-1] < 1e-3
    assert not runs[1.0].success and max(runs[1.0].error_sup) > 1e3 * runs[1.0].error_sup[0]
