"""Model-based laws: convergence where the paper's law fails, constrained optimum against scipy on the
plant itself, robust design against the nominal one, CG against the dense solve, bad input."""

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize
from test_sensitivities import small_nonlinear

import symilc
from symilc.desired import desired_trajectory, resample
from symilc.model_laws import conjugate_gradients
from symilc.problem import load_model_module as load_model


def weighted_norms(run, Qe=1.0):
    return np.sqrt(np.sum(Qe * run.e ** 2, axis=(1, 2)))


@pytest.fixture(scope="module")
def wellposed():
    return load_model("wellposed_example").problem()


@pytest.fixture(scope="module")
def long_delay():
    return load_model("multi_sample_delay").problem()


def test_newton_learns_the_wellposed_model_at_every_delay(wellposed):
    """Designed at the nominal delay, run at tau1, mid, tau2 without w, v: 1.67 -> <= 1e-6 within 10, monotonically."""
    law = symilc.NewtonLaw(wellposed, R=1e-6, disturbances=False)   # the design model is the plant without w, v
    assert law.delay == pytest.approx(0.035)
    sweep = symilc.learn_sweep(wellposed, law, iterations=7, delays=[0.02, 0.035, 0.05], disturbances=False,
                               progress=False)
    for run in sweep.runs:
        assert run.error_sup[0] == pytest.approx(1.67, abs=0.01)
        assert run.error_sup[-1] <= 1e-6, run.error_sup
        assert np.all(np.diff(weighted_norms(run)) < 0)


def test_newton_learns_the_papers_repeating_disturbances_away(wellposed):
    """With the paper's w, v (the same every trial) in plant and model, designed at the nominal delay, run at tau2."""
    run = symilc.learn(wellposed, symilc.NewtonLaw(wellposed, R=1e-6), iterations=7, delay=0.05, progress=False)
    assert run.error_sup[0] == pytest.approx(1.67, abs=0.01)
    assert run.error_sup[-1] <= 1e-6 and np.all(np.diff(weighted_norms(run)) < 0), run.error_sup


def test_multi_sample_delay_paper_law_diverges_model_laws_converge(long_delay):
    paper = symilc.learn(long_delay, "paper", iterations=40, disturbances=False, progress=False)
    assert not paper.success and "diverged" in paper.message
    noilc = symilc.NormOptimalLaw(long_delay, R=1e-6)
    sweep = symilc.learn_sweep(long_delay, noilc, iterations=15, delays=[0.04, 0.07, 0.1], progress=False)
    for run in sweep.runs:
        assert run.success and run.iterations_to(1e-6) is not None and run.iterations_to(1e-6) <= 15
    newton = symilc.learn(long_delay, symilc.NewtonLaw(long_delay, R=1e-6), iterations=8, delay=0.1, progress=False)
    assert newton.error_sup[-1] <= 1e-6


def test_trial_varying_noise_keeps_the_error_at_the_noise_level(long_delay):
    """Output noise of std 1e-3, fresh every trial: the error stays within a few times the largest noise sample."""
    law = symilc.NormOptimalLaw(long_delay, R=1e-6)
    run = symilc.learn(long_delay, law, iterations=25, noise=(0.0, 1e-3), seed=3, progress=False)
    noise = np.random.default_rng(3)
    largest = max(np.max(np.abs(noise.normal(0.0, 1e-3, (long_delay.N + 1, 2)))) for _ in range(25))
    late = run.error_sup[5:]
    assert np.max(late) <= 3 * largest, (np.max(late), largest)


def test_initial_state_moves_only_within_range_B0():
    """n = 2, m = 1: x_{k+1}(0) - x_k(0) lies in range B(0); with initial_state=False it does not move."""
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="one input")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.3 * x_tau[1], -x[1] + 0.2 * ca.sin(x[0])), B=ca.DM([[1.0], [0.5]]))
    plant.set_output(g=x[0] + x[1])
    p = symilc.Problem(plant, reference=ca.sin(t), horizon=0.5, sample_time=0.05, delay_bounds=(0.02, 0.04),
                       x0=[0.4, -0.3])
    law = symilc.NormOptimalLaw(p, R=1e-4, point="first", compile=False)
    y = symilc.simulate(p, p.u0).y
    _, x0_next = law.update(p.u0, y, p.x0)
    step = x0_next - p.x0
    b = np.array([1.0, 0.5]) / np.linalg.norm([1.0, 0.5])
    assert np.linalg.norm(step) > 1e-3 and np.linalg.norm(step - b * (b @ step)) <= 1e-12
    fixed = symilc.NormOptimalLaw(p, R=1e-4, point="first", initial_state=False, compile=False)
    assert np.array_equal(fixed.update(p.u0, y, p.x0)[1], p.x0)


def test_constrained_law_reaches_the_constrained_optimum_of_the_plant():
    """|u| <= 0.6 active: Newton ILC with the bound converges to argmin ||y_d - y(u)||^2 s.t. |u| <= 0.6,
    solved directly by scipy (L-BFGS-B on the simulated plant, finite-difference gradients); never violates it."""
    p = small_nonlinear(horizon=0.6, sample_time=0.05)
    reference = p.reference_samples()
    law = symilc.NewtonLaw(p, R=1e-6, u_max=0.6, initial_state=False, delay=p.delay, disturbances=True,
                           compile=False)
    run = symilc.learn(p, law, iterations=12, progress=False)
    assert np.max(np.abs(run.u)) <= 0.6 + 1e-7
    count = p.N   # u[N] never reaches an output sample: the optimum is over u[0..N-1]

    def cost(z):
        u = np.vstack([z.reshape(count, 2), np.zeros((1, 2))])
        return float(np.sum((reference - symilc.simulate(p, u).y) ** 2))

    best = minimize(cost, np.zeros(2 * count), method="L-BFGS-B", bounds=[(-0.6, 0.6)] * (2 * count),
                    options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 500})
    unconstrained = symilc.learn(p, symilc.NewtonLaw(p, R=1e-6, initial_state=False, delay=p.delay, compile=False),
                                 iterations=8, progress=False)
    assert np.max(np.abs(unconstrained.u[-1])) > 0.7          # the bound is active at the unconstrained optimum
    final = run.u[-1][:count].reshape(-1)
    assert cost(final) == pytest.approx(best.fun, rel=1e-6, abs=1e-12)
    assert np.max(np.abs(final - best.x)) <= 1e-4


def robust_plant(uncertain_gain: bool = True):
    """Input gain b in [0.5, 3] (nominal 1) and the delay in [0.02, 0.06]: the near-inverse nominal design
    overshoots by the factor 1 - 3 = -2 at b = 3. The best uniform contraction over b in [0.5, 3] is
    (6 - 1) / (6 + 1) = 0.714 (worst case) and 0.78 for the equal-weight sum, before the delay's share.
    ``uncertain_gain=False``: b = 1 known, only the delay uncertain."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="uncertain gain" if uncertain_gain else "uncertain delay")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    b = plant.parameter("b", nominal=1.0, bounds=(0.5, 3.0)) if uncertain_gain else 1.0
    plant.set_dynamics(f=-x[0] + 0.5 * ca.sin(x_tau[0]), B=b * (1 + 0.1 * ca.cos(t)))
    plant.set_output(g=x[0] + 0.1 * x[0] ** 3)
    return symilc.Problem(plant, reference=0.5 * ca.sin(2 * t), horizon=1.0, sample_time=0.05,
                          delay_bounds=(0.02, 0.06), x0=[0.0])


@pytest.mark.parametrize("robust", ["worst", "sum"])
def test_robust_law_converges_at_every_vertex_where_the_nominal_does_not(robust):
    p = robust_plant()
    nominal = symilc.NormOptimalLaw(p, R=1e-8, point="first", initial_state=False, compile=False)
    design = symilc.NormOptimalLaw(p, R=1e-8, point="first", initial_state=False, scenarios="vertices", robust=robust,
                                   compile=False)
    assert len(design.scenarios) == 3 * 3   # tau1, mid, tau2 x (nominal, 0.5, 3)
    plants = [(delay, b) for delay in (0.02, 0.04, 0.06) for b in (0.5, 3.0)]
    for delay, b in plants:
        sups = {}
        for name, law in (("nominal", nominal), ("robust", design)):
            u, x0, sup = p.u0, p.x0, []
            for _ in range(40):
                y = symilc.simulate(p, u, delay=delay, params=[b]).y
                sup.append(np.max(np.abs(p.reference_samples() - y)))
                if not np.isfinite(sup[-1]) or sup[-1] > 1e3:
                    break
                u, x0 = law.update(u, y, x0)
            sups[name] = sup
        robust_sup = np.array(sups["robust"])
        rate = (robust_sup[-1] / robust_sup[-11]) ** 0.1     # contraction per iteration over the last 10
        assert len(robust_sup) == 40 and rate < 0.95 and robust_sup[-1] < 1e-2 * robust_sup[0], (delay, b, rate)
        if b == 3.0:
            assert sups["nominal"][-1] > sups["nominal"][0], (delay, b, sups["nominal"])


def test_cg_update_equals_the_dense_update():
    p = small_nonlinear()
    rng = np.random.default_rng(0)
    u, y = 0.3 * rng.standard_normal((p.N + 1, 2)), rng.standard_normal((3, p.N + 1, 2))
    dense = symilc.NormOptimalLaw(p, R=1e-3, S=1e-2, point="first", solver="dense", compile=False)
    cg = symilc.NormOptimalLaw(p, R=1e-3, S=1e-2, point="first", solver="cg", compile=False)
    for a, b in zip(dense.update(np.broadcast_to(u, (3,) + u.shape), y, np.broadcast_to(p.x0, (3, 2))),
                    cg.update(np.broadcast_to(u, (3,) + u.shape), y, np.broadcast_to(p.x0, (3, 2))), strict=True):
        assert np.max(np.abs(a - b)) <= 1e-7 * max(1.0, np.max(np.abs(a)))
    H = np.array([[4.0, 1.0], [1.0, 3.0]])
    x, (steps, residual) = conjugate_gradients(lambda v: v @ H, np.eye(2), 1e-14, 10)
    assert np.allclose(x, np.linalg.inv(H), rtol=0, atol=1e-13) and steps <= 3 and residual <= 1e-14


def test_local_inverse_preconditioner_is_symmetric_and_cuts_cg_steps():
    """M^-1 = P Qe^-1 P^T + eps I is symmetric positive definite (P^T is P's transpose), and CG with it needs
    fewer steps than without on the same normal equations (same solution)."""
    from symilc.model_laws import LocalInverse
    p = small_nonlinear(horizon=2.0)
    law = symilc.NormOptimalLaw(p, Qe=[1.0, 2.0], R=1e-6, point="first", solver="cg")
    lin = law._models[0][0]
    M = LocalInverse(law, lin)
    rng = np.random.default_rng(4)
    e, d = rng.standard_normal((3, law.count, law.r)), rng.standard_normal((3, law.size))
    assert np.allclose(np.einsum("ki,ki->k", M._p(e), d), np.einsum("kij,kij->k", e, M._pt(d)), rtol=1e-12, atol=0)
    dense = np.stack([M(row[None])[0] for row in np.eye(law.size)])
    assert np.allclose(dense, dense.T, rtol=0, atol=1e-10 * np.max(np.abs(dense)))
    assert np.min(np.linalg.eigvalsh(0.5 * (dense + dense.T))) > 0
    qe, reg = law._qe(), law._reg()

    def normal(v):
        return law._adjoint(lin, None, law._apply(lin, None, v) * qe) + v * reg

    rhs = rng.standard_normal((1, law.size))
    plain, (plain_steps, _) = conjugate_gradients(normal, rhs, 1e-10, 5000)
    pre, (pre_steps, residual) = conjugate_gradients(normal, rhs, 1e-10, 5000, M)
    assert residual <= 1e-10 and pre_steps < plain_steps / 5, (pre_steps, plain_steps)
    assert np.max(np.abs(pre - plain)) <= 1e-6 * np.max(np.abs(plain))


def test_gradient_law_is_monotone_with_the_exact_model():
    p = load_model("linear_delay").problem()
    law = symilc.GradientLaw(p, point="first", delay=p.delay, compile=False)
    dy_du, dy_dx0 = symilc.linearize_trial(p, compile=False).dense()
    G = np.hstack([dy_du, dy_dx0 @ law.P0])
    exact = np.linalg.norm(G, 2) ** 2                      # LAPACK's SVD of the formed J
    assert law.norm.method == "Lanczos" and law.norm.products > 0
    assert law.norm.value == pytest.approx(exact, rel=1e-9)   # converged to norm_tol, not a fixed count
    assert exact <= law.norm.bound * (1 + 1e-12) and law.beta * exact <= law.step
    low, high = law.certified_step
    assert 0 < low <= law.beta * exact * (1 + 1e-12) and law.beta * exact <= high < 2
    with pytest.warns(DeprecationWarning, match="power_iterations"):
        symilc.GradientLaw(p, point="first", delay=p.delay, compile=False, power_iterations=200)
    run = symilc.learn(p, law, iterations=20, disturbances=False, progress=False)
    assert np.all(np.diff(weighted_norms(run)) < 0)


def test_next_trial_and_the_law_jacobians(tmp_path):
    """The experiment API runs a model law trial by trial; its Jacobians match basis differences (affine law)."""
    from symilc.lifted import law_jacobians

    p = small_nonlinear()
    law = symilc.NormOptimalLaw(p, R=1e-3, point="first", compile=False)
    y = symilc.simulate(p, p.u0).y
    symilc.write_trial(tmp_path / "t1.csv", p, p.u0, p.x0, y)
    trial = symilc.next_trial(law, tmp_path / "t1.csv", tmp_path / "t2.csv")
    u_next, x0_next = law.update(p.u0, y, p.x0)
    assert np.allclose(trial.u, u_next) and np.allclose(trial.x0, x0_next)
    mine, reference = law.jacobians(p.u0, y, p.x0), law_jacobians(_Affine(law), p.u0, y, p.x0)
    for key in reference:
        assert np.allclose(mine[key], reference[key], rtol=0, atol=1e-9), key


class _Affine:
    """The law seen only through update(), so law_jacobians takes basis differences."""

    def __init__(self, law):
        self.update = law.update


def test_bad_input_names_the_field(long_delay):
    for options, field in ((dict(R=0.0), "R"), (dict(Qe=[1.0, 2.0, 3.0]), "Qe"), (dict(S=-1.0), "S"),
                           (dict(solver="lu"), "solver"), (dict(robust="best"), "robust"),
                           (dict(scenarios="all"), "scenarios"), (dict(point="middle"), "point"),
                           (dict(u_max=-1.0), "u_max"), (dict(delay=0.5), "delay"),
                           (dict(u_max=1.0, solver="cg"), "solver"), (dict(weights=[1.0]), "weights")):
        with pytest.raises(symilc.SymilcError, match=field):
            symilc.NormOptimalLaw(long_delay, compile=False, **options)
    with pytest.raises(symilc.SymilcValueError, match="step"):
        symilc.GradientLaw(long_delay, step=2.5, compile=False)
    with pytest.raises(symilc.SymilcValueError, match="R"):
        symilc.GradientLaw(long_delay, R=1.0, compile=False)
    law = symilc.NormOptimalLaw(long_delay, compile=False)
    with pytest.raises(symilc.SymilcValueError, match="y_k"):
        law.update(long_delay.u0, np.zeros((3, 2)), long_delay.x0)
    with pytest.raises(symilc.SymilcTypeError, match="problem"):
        symilc.NewtonLaw("multi_sample_delay")


def test_cli_learn_with_a_model_law(capsys):
    import json

    from symilc.cli import main

    model = "multi_sample_delay"
    assert main(["learn", model, "--law", "noilc", "--weights", "1", "1e-6", "--iterations", "12", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["success"] and out["law"] == "noilc" and out["error_sup"][-1] <= 1e-6 and len(out["error_sup"]) == 12
    for argv, field in ((["--law", "paper", "--u-max", "1"], "--u-max"),
                        (["--law", "noilc", "--q-filter", "10"], "--q-filter"),
                        (["--law", "noilc", "--weights", "1"], "--weights"),
                        (["--law", "gradient", "--robust"], "--robust"),
                        (["--law", "gradient", "--inner", "3"], "--inner"),
                        (["--law", "paper", "--inner", "3"], "--inner"),
                        (["--law", "newton", "--inner", "0"], "inner")):
        assert main(["learn", model, *argv]) == 2
        assert field in capsys.readouterr().err


def test_verify_certifies_the_norm_optimal_law_where_the_papers_diverges(long_delay):
    """The sampled map of NOILC on the true plant at tau1 and tau2: radius < 1, error map ||I - J K||_Qe < 1;
    the error map predicts what one update does to a small error on the simulated plant."""
    law = symilc.NormOptimalLaw(long_delay, R=1e-6)
    verdict = symilc.verify(long_delay, law=law, delays=[0.04, 0.1], confirm=0)
    assert verdict.converges is True
    maps = verdict.results["sampled"]
    assert all(m.error_norm is not None and m.error_norm < 1 for m in maps.values())
    assert all("||I - J K||_Qe" in c.evidence for c in verdict.checks if c.name.startswith("sampled map"))
    # independent check of the error map at tau2: a small perturbation from the converged input
    run = symilc.learn(long_delay, law, iterations=12, delay=0.1, disturbances=False, progress=False)
    u, x0 = run.u[-1] + 1e-4 * np.random.default_rng(0).standard_normal(run.u[-1].shape), run.x0[-1]
    e0 = long_delay.reference_samples() - symilc.simulate(long_delay, u, x0=x0, delay=0.1, disturbances=False).y
    u1, x1 = law.update(u, long_delay.reference_samples() - e0, x0)
    e1 = long_delay.reference_samples() - symilc.simulate(long_delay, u1, x0=x1, delay=0.1, disturbances=False).y
    dy_du, dy_dx0 = symilc.linearize_trial(long_delay, run.u[-1], run.x0[-1], delay=0.1, disturbances=False).dense()
    predicted = law.error_map(dy_du, dy_dx0) @ e0.reshape(-1)
    assert np.max(np.abs(predicted - e1.reshape(-1))) <= 1e-2 * np.max(np.abs(e0))


def test_report_section_compares_the_laws_and_says_when_none_can_learn(tmp_path, long_delay):
    import json

    import pypdf

    from symilc.comparison import LawComparison, compare_laws

    seed = load_model("seed_example").problem()
    unlearnable = compare_laws(seed)
    assert not unlearnable.learnable and unlearnable.first_sup >= 1e20     # the first trial reaches 1e20
    path = symilc.write_report(seed, tmp_path / "seed.pdf", laws=unlearnable)
    text = " ".join("\n".join(page.extract_text() for page in pypdf.PdfReader(path).pages).split())
    assert "No law can learn this task" in text
    made = LawComparison(["paper (5)+(6)", "norm-optimal (J along x_d)"], [np.array([0.4, 2.0, 9.0]),
                         np.array([0.4, 1e-3, 1e-9])], [1.61, 0.0127], [None, 0.093], ["diverged", "ran 3"],
                         [0.04, 0.07, 0.1], 0.4, True, "")
    path = symilc.write_report(long_delay, tmp_path / "laws.pdf", laws=made)
    reader = pypdf.PdfReader(path)
    text = " ".join("\n".join(page.extract_text() for page in reader.pages).split())
    assert "The laws side by side" in text and "0.0127" in text and "1.61" in text
    (data,) = reader.attachments["results.json"]
    assert json.loads(data)["laws"]["radius"] == [1.61, 0.0127]


def test_verify_a_model_law_on_a_model_without_a_gain():
    """A model that proposes no L (the linear plant without its gain): verify still certifies NOILC; (7) does not apply."""
    p = load_model("linear_delay").problem().replace(gain=None)
    law = symilc.NormOptimalLaw(p, R=1e-6, point="first", compile=False)
    verdict = symilc.verify(p, law=law, delays=[0.02, 0.05], confirm=0)
    assert verdict.converges is True and "(7) does not apply" in verdict.verdict
    assert verdict["(7) sup rho(t)"].value is None


def test_verify_a_bounded_law_inside_and_at_its_bounds():
    """Bounds that u_d stays strictly inside: near x_d the bounded update is the unbounded one (its minimizer is
    feasible), so the certificate is the unbounded law's; a bound u_d reaches: not certified, and the row says why."""
    p = robust_plant(uncertain_gain=False)
    u_d = p.input_samples(resample(p, desired_trajectory(p), p.timepts, p.delay).u, "u_d")   # bounds well away from it
    top = float(np.max(np.abs(u_d)))
    free = symilc.NormOptimalLaw(p, R=1e-6, point="first", initial_state=False, compile=False)
    loose = symilc.NormOptimalLaw(p, R=1e-6, point="first", initial_state=False, u_max=2 * top, compile=False)
    tight = symilc.NormOptimalLaw(p, R=1e-6, point="first", initial_state=False, u_max=0.8 * top, compile=False)
    delays = [0.02, 0.06]
    reference, bounded = (symilc.verify(p, law=law, delays=delays, confirm=0) for law in (free, loose))
    assert bounded.converges is True and bounded.exit_code == 0
    for key, m in reference.results["sampled_maps"].items():
        b = bounded.results["sampled_maps"][key]
        assert b.rate == pytest.approx(m.rate, rel=1e-12) and b.error_norm == pytest.approx(m.error_norm, rel=1e-12)
    at_bound = symilc.verify(p, law=tight, delays=delays, confirm=0)
    assert at_bound.converges is None and at_bound.exit_code == 1 and at_bound.verdict.startswith("cannot be certified")
    rows = [c for c in at_bound.checks if c.kind == "sampled"]
    assert all(c.status == "unknown" and "u_max" in c.evidence and "reaches the bound" in c.evidence for c in rows)


def test_verify_a_worst_case_law_by_its_sup_over_the_scenario_weights():
    """The worst-case update is, at every e_k, the weighted-sum law of some weights lambda (KKT), so verify
    certifies it by sup_lambda ||I - J K_lambda||_Qe < 1. Checked: the sup against a dense grid over lambda (two
    scenarios: lambda in [0, 1]); the real loop at the checked delays decreases ||e_k||_Qe monotonically and by at
    most the certified factor per trial. Where the scenarios differ much (b in [0.5, 3]) the bound is not < 1: the
    verdict is "cannot be certified", never "does not converge", and names the weighted-sum law as the way out."""
    p = robust_plant(uncertain_gain=False)
    scenarios = [(0.02, []), (0.06, [])]
    law = symilc.NormOptimalLaw(p, R=1e-6, point="first", initial_state=False, scenarios=scenarios, compile=False)
    assert law.needs_program
    delays = [0.02, 0.04, 0.06]
    verdict = symilc.verify(p, law=law, delays=delays, confirm=0)
    assert verdict.converges is True and "sup over the worst-case weights" in verdict.verdict
    reference = p.reference_samples()
    for (delay, _), m in verdict.results["sampled_maps"].items():
        assert m.by_norm and m.error_norm < 1
        near = resample(p, desired_trajectory(p), p.timepts, delay)   # where verify linearizes the true plant
        lin = symilc.linearize_trial(p, p.input_samples(near.u, "u_d"), near.x[0], delay=delay, disturbances=False,
                                     compile=False)
        dy_du, dy_dx0 = lin.dense()
        grid = max(law._twin([1 - a, a]).error_norm(dy_du, dy_dx0) for a in np.linspace(0, 1, 201))
        assert m.error_norm >= grid - 1e-6, (delay, m.error_norm, grid)
        u, x0, norms = p.u0, p.x0, []
        for _ in range(8):
            e = reference - symilc.simulate(p, u, x0=x0, delay=delay).y
            norms.append(float(np.linalg.norm(e[1:])))    # e(0) = 0 for every trial: x(0) is fixed at x_d(0)
            u, x0 = law.update(u, reference - e, x0)
        ratios = np.array(norms[1:]) / np.array(norms[:-1])
        assert np.all(ratios < m.error_norm * 1.05 + 1e-3), (delay, ratios, m.error_norm)
    p = robust_plant()
    wide = symilc.NormOptimalLaw(p, R=1e-6, point="first", initial_state=False, scenarios="vertices", compile=False)
    broad = symilc.verify(p, law=wide, delays=[0.04], confirm=0)
    assert broad.converges is None and broad.exit_code == 1 and broad.verdict.startswith("cannot be certified")
    assert "robust='sum'" in broad.verdict
