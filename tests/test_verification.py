"""symilc.verify and `symilc verify`: rows, statuses, the overall verdict and exit codes."""

import dataclasses
import json
import re

import casadi as ca
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

import symilc
from symilc.cli import main
from symilc.condition import least_squares_gain
from symilc.errors import SymilcValueError
from symilc.verification import Check, verify


@pytest.fixture(scope="module")
def wellposed():
    problem = symilc.load_problem("wellposed_example")
    return problem, least_squares_gain(problem)


@pytest.fixture(scope="module")
def wellposed_verdict(wellposed):
    """The well-posed design of docs/findings.md: a degree-3 Legendre L from the convex program with global (7),
    Q = Butterworth(4), 10 rad/s."""
    from symilc.synthesis import synthesize
    problem = wellposed[0]
    L = synthesize(problem, structure="poly:3", scenarios="global").gain
    return verify(problem, L, q_filter=10.0, delays=[0.02], confirm=40)


def test_stable_variant_verdict():
    problem = symilc.load_problem("stable_variant")
    paper_gain = ca.diag(ca.vertcat(0.01, 0.02)) @ problem.plant.B   # the paper's printed L fails (7) here
    v = verify(problem, paper_gain, delays=[0.035], confirm=0)
    assert v["(7) sup rho(t)"].status == "fail" and v["(7) sup rho(t)"].value == pytest.approx(2.4335, abs=1e-3)
    assert v["A1 desired trajectory"].status == "pass"
    assert v["A2 b_gx"].status == "fail" and "no global bound" in v["A2 b_gx"].evidence
    assert v["A3 sigma_min(B)"].status == "pass"
    assert v.checks_status == "fail" and v.exit_code == 1
    assert v.converges is False and v.verdict.startswith("does not converge")
    assert v.paper_conditions["status"] == "fail" and "(7) sup rho(t)" in v.paper_conditions["failing"]


def test_wellposed_with_a_gain_meeting_7(wellposed_verdict):
    v = wellposed_verdict
    c7 = v["(7) sup rho(t)"]
    assert c7.status == "pass" and c7.value == pytest.approx(0.676, abs=0.005)   # docs/findings.md: 0.6757
    assert v["(6) initial-state factor"].status == "pass"
    assert v.results["initial"].spectral_radius == pytest.approx(0.5576, abs=0.02)  # docs/findings.md
    assert v["frozen-time sup |Q| r(w)"].status == "pass"                      # Q(10) is below the suggested cutoff
    frozen = v.results["frozen"]
    assert 13 < frozen.first_above_one < 30 and 1.8 < frozen.peak < 2.2        # docs/findings.md: 24.2 rad/s, 1.99
    continuous = dataclasses.replace(frozen, sample_time=None)                 # |Q| = 1 / (1 + (w/wc)^8)
    # the largest wc with max_w r(w) / (1 + (w/wc)^8) <= 1, by scipy's root finder on the same r(w)
    wc_ref = brentq(lambda wc: np.max(frozen.r / (1 + (frozen.omegas / wc) ** 8)) - 1, 1.0, 1e3)
    assert continuous.suggest_cutoff() == pytest.approx(wc_ref, rel=1e-6)
    wc = frozen.suggest_cutoff()                     # the digital Q that runs, up to the Nyquist rate
    assert wc < continuous.suggest_cutoff() and frozen.filtered_sup(wc) < 1 <= frozen.filtered_sup(1.01 * wc)
    assert v["A2 b_gx"].status == "pass" and v["A3 Itilde constant"].status == "pass"
    row = v["sampled map, tau = 0.02"]                                          # docs/findings.md: 0.7862
    assert row.status == "pass" and 0.775 <= row.value <= 0.826 and "||M^k||_2 < (1 - 3.5e-09)^k from k" in row.evidence
    assert 80 <= v.results["sampled"][0.02].full.first_k <= 130                 # docs/findings.md: k = 101
    assert v.converges is True and v.verdict.startswith("converges locally") and v.exit_code == 0
    d = v.to_dict()
    assert {"name", "value", "threshold", "status", "evidence", "where", "kind", "delay", "params"} <= set(d["checks"][0])
    assert {"converges", "paper_conditions", "scenarios", "checked"} <= set(d)
    sc = d["scenarios"]
    assert [{k: s[k] for k in ("delay", "parameters", "radius", "decision")} for s in sc] == [
        {"delay": 0.02, "parameters": [], "radius": row.value, "decision": "converges"}]
    assert sc[0]["verdict"]["certificate"] == {"kind": "2-norm", "k": v.results["sampled"][0.02].full.first_k,
                                               "norm": None, "weight": 0.0, "first": True,
                                               "margin": symilc.Budget().certificate_margin}
    assert sc[0]["limit"] is None and d["budget"]["kmax"] == 2000
    # -2 x: a linear drift, no global bound
    assert d["paper_conditions"] == {"status": "fail", "failing": ["A2 b_f"], "undecided": []}
    assert v.exit_code_for(strict=True) == 1


def test_cli_json_and_exit_codes(wellposed, tmp_path, capsys):
    problem, L = wellposed
    gain_file = symilc.Gain.constant(L, problem.horizon).save(tmp_path / "L.json")
    code = main(["verify", "wellposed_example", "--gain", str(gain_file), "--json", "--law", "d",
                 "--delays", "0.035", "--confirm", "0"])
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"checks", "verdict"}
    assert all({"name", "value", "threshold", "status"} <= set(c) for c in out["checks"])
    # expected, independently: the classic D-type law contracts where Arimoto's factor max_t rho(I - L g_x B)
    # along x_d is below 1 (the sampled map differs from it by O(dT)); here it is 0.69
    fn, t = problem.plant.functions(), problem.timepts
    x_d = np.asarray(problem.desired_state_fn.map(t.size)(t)).T
    arimoto = max(max(abs(np.linalg.eigvals(np.eye(2) - L @ np.asarray(fn.g_x(ti, xi, [])) @ np.asarray(fn.B(ti, xi, [])))))
                  for ti, xi in zip(t, x_d, strict=True))
    assert arimoto < 0.75
    sampled = [c for c in out["checks"] if c["kind"] == "sampled"]
    assert code == 0 and out["converges"] is True and [c["status"] for c in sampled] == ["pass"]
    assert main(["verify", "wellposed_example", "--json"]) == 1   # no gain: A1-A4 and a proposal
    out = json.loads(capsys.readouterr().out)
    proposal = [c for c in out["checks"] if c["kind"] == "gain"]
    assert out["converges"] is None and len(proposal) == 1 and "proposes L = " in proposal[0]["evidence"]
    assert not any(c["kind"] == "sampled" for c in out["checks"])
    assert main(["verify", str(tmp_path / "missing.py")]) == 2
    assert main(["verify", "stable_variant", "--norm", "inf", "--delays", "0.05", "--confirm", "0"]) == 1
    assert "verdict:" in capsys.readouterr().out


def test_stable_variant_diverges_although_7_holds():
    # docs/findings.md: faithful scheme, [0.02, 0.05], dT = 0.05, T = 5: radius 1.32 with the model's
    # least-squares gain (recomputed here), which meets (7)
    problem = symilc.load_problem("stable_variant")
    L = least_squares_gain(problem)
    v = verify(problem, L, delays=[0.035], confirm=0)
    assert v["(7) sup rho(t)"].status == "pass"
    row = v["sampled map, tau = 0.035"]
    assert row.status == "fail" and row.value == pytest.approx(1.32, abs=0.01)
    assert v.converges is False and v.verdict.startswith("does not converge")
    assert "although (7) holds" in v.verdict


def test_bad_inputs():
    problem = symilc.load_problem("stable_variant")
    with pytest.raises(SymilcValueError, match="^delays: "):
        verify(problem, delays=[0.5])
    with pytest.raises(SymilcValueError, match="^confirm: "):
        verify(problem, confirm=-1)
    with pytest.raises(SymilcValueError, match="^method: .*use one of auto, dense, operator"):
        verify(problem, method="sparse")
    with pytest.raises(ValueError):
        Check("x", 1.0, "< 1", "maybe", "")


def test_a_plant_that_passes_everything():
    import casadi as ca
    from test_lifted import DType
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="bounded plant")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=-2 * ca.tanh(x) + 0.1 * ca.sin(x_tau[::-1]), B=ca.DM([[1.0, 0.2], [0.0, 1.0]]))
    plant.set_output(g=x + 0.1 * ca.sin(x))
    x_d = 0.5 * ca.vertcat(ca.sin(t), 1 - ca.cos(t))
    problem = symilc.Problem(plant, reference=ca.substitute(plant.g, x, x_d), horizon=1.0, sample_time=0.05,
                             delay_bounds=(0.02, 0.05), desired_state=x_d, x0=[0, 0], gain=0.4 * np.eye(2))
    v = verify(problem, law=DType(problem, 0.6 * np.eye(2)))
    assert all(c.status == "pass" for c in v.checks), v.table()
    assert v.exit_code == 0 and v.converges is True
    assert v.verdict.startswith("converges locally")
    assert not any(c.name.startswith("frozen-time") for c in v.checks)    # r(w) belongs to law (5) only


def random_linear_delay_problem(seed):
    """x' = A x + A_d x(t - tau) + B u, y = C x with random A, A_d, B, C; x_1(0) = x_d(0); a D-type gain
    L = kappa B (C B)^{-1} with kappa in [0.2, 2.6] (the sampled map's radius is about |1 - kappa|)."""
    import casadi as ca
    rng = np.random.default_rng(seed)
    A = -1.5 * np.eye(2) + 0.5 * rng.normal(size=(2, 2))
    Ad = 0.4 * rng.normal(size=(2, 2))
    B = np.eye(2) + 0.3 * rng.normal(size=(2, 2))
    C = np.eye(2) + 0.2 * rng.normal(size=(2, 2))
    kappa = rng.uniform(0.2, 2.6)
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name=f"random linear delay {seed}")
    plant.set_dynamics(f=ca.DM(A) @ plant.x + ca.DM(Ad) @ plant.x_tau, B=ca.DM(B))
    plant.set_output(g=ca.DM(C) @ plant.x)
    t = plant.t
    x_d = ca.vertcat(ca.sin(2 * t), 0.5 * (1 - ca.cos(3 * t)))
    L = kappa * B @ np.linalg.inv(C @ B)
    return symilc.Problem(plant, reference=ca.DM(C) @ x_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                          delay=0.035, desired_state=x_d, x0=[0.0, 0.0], gain=L)


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 2**31 - 1))
@example(1)  # kappa = 0.52: converges
@example(0)  # kappa = 2.27: diverges
def test_converging_verdict_means_a_converging_run(seed):
    """Where the verdict certifies ||M^k||_2 < 1 for the sampled map M, the learning run's input steps
    d_j = u_{j+1} - u_j (which evolve exactly by M: the plant is linear) shrink over those k iterations;
    where the map's radius is >= 1, the run does not converge; undecided only when the radius is below 1 but the
    transient of the far-from-normal map outlasts k = 2000 (e.g. radius 0.979 with 20 equal diagonal blocks:
    ||M^k|| ~ C(k, 19) 0.979^k > 1 there), and then the verdict says so and exits 1."""
    from symilc.learning import learn
    problem = random_linear_delay_problem(seed)
    v = verify(problem, law="d", delays=[problem.delay], confirm=0)
    row = v[f"sampled map, tau = {problem.delay:.4g}"]
    M = v.results["sampled"][problem.delay]
    if v.converges is None:
        Mk = M.matrix[np.ix_(M.keep, M.keep)]
        assert row.status == "unknown" and row.value < 1 and "no k <= 2000" in row.evidence
        assert np.linalg.norm(np.linalg.matrix_power(Mk, 2000), 2) >= 1 and v.exit_code == 1
        assert v.verdict.startswith("cannot be certified")
        return
    if v.converges:
        assert row.status == "pass" and row.value < 1
        k = v.results["sampled"][problem.delay].full.first_k
        run = learn(problem, "d", iterations=k + 2, disturbances=False, progress=False, divergence_factor=1e12,
                    keep="all")
        steps = np.diff(run.u, axis=0)[:, :-1, :].reshape(k + 1, -1)   # u_N never reaches the error: left out
        assert run.iterations == k + 2
        assert np.linalg.norm(steps[k]) < np.linalg.norm(steps[0]), (row.value, k)
    else:
        assert row.status == "fail" and row.value >= 1
        run = learn(problem, "d", iterations=120, disturbances=False, progress=False)
        sup = run.error_sup
        assert sup[-1] > 1e-3 * sup[0]       # the map's own verdict is not contradicted


def test_x0_block_is_the_initial_state_factor_and_confirmation_run(wellposed, wellposed_verdict):
    problem, v = wellposed[0], wellposed_verdict
    sm = v.results["sampled"][0.02]
    n = problem.plant.n
    assert np.allclose(sm.matrix[:n, :n], v.results["initial"].matrix, atol=1e-6)   # exactly I - Itilde L(0) g_x
    assert sm.coupling == 0.0
    assert sm.x0_analysis.spectral_radius == pytest.approx(v.results["initial"].spectral_radius, rel=1e-6)
    confirm = v["confirmation rate"]         # a renormalized perturbation through the real loop, 40 iterations
    assert confirm.kind == "confirmation" and confirm.delay == problem.delay and "40 iterations" in confirm.evidence
    assert "predicted" in confirm.evidence and confirm.value is not None
    # 40 iterations are too few to confirm here: this map is far from normal (||M^k||_2 < 1 only at k = 128 at
    # the problem's delay), so the fit has not settled on the dominant mode: the row says so and stays undecided
    assert confirm.status == "unknown" and "the fit has not settled" in confirm.evidence
    assert re.search(r"\|\|M\^\d+\|\|_2 < \(1 - 3\.5e-09\)\^\d+", confirm.evidence)   # the certificate, its k



def test_a_law_object_and_a_different_gain_are_refused():
    problem = symilc.load_problem("stable_variant")
    law = symilc.PaperLaw(problem)
    with pytest.raises(SymilcValueError, match="^gain: differs from the gain of the law"):
        verify(problem, np.eye(2), law=law, delays=[0.035], confirm=0)
    with pytest.raises(SymilcValueError, match="^q_filter: is given together with a law object"):
        verify(problem, law=law, q_filter=10.0, delays=[0.035], confirm=0)


UNCERTAIN_MODEL = """
import casadi as ca
import symilc


def problem():
    # x' = -x + 0.3 x(t - tau) + b u, y = x, b in [0.5, 2.5] (nominal 1): the paper's law with L = 0.45 is
    # fine for b = 1 (rho = 0.1) and overshoots for b = 2.5 (rho = 1.25)
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="uncertain input gain")
    b = plant.parameter("b", nominal=1.0, bounds=(0.5, 2.5))
    plant.set_dynamics(f=-plant.x + 0.3 * plant.x_tau, B=b)
    plant.set_output(g=plant.x)
    x_d = ca.sin(2 * plant.t)
    return symilc.Problem(plant, reference=x_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                          desired_state=x_d, x0=[0.0], gain=0.45)
"""


@pytest.fixture
def uncertain_model(tmp_path):
    path = tmp_path / "uncertain.py"
    path.write_text(UNCERTAIN_MODEL)
    return path


def test_worst_vertex_decides(uncertain_model):
    problem = symilc.load_problem(uncertain_model)
    v = verify(problem, q_filter=8.0, confirm=60)
    rows = v.rows("sampled")
    assert {(r.delay, r.params[0]) for r in rows} == {(t, b) for t in (0.02, 0.035, 0.05) for b in (0.5, 1.0, 2.5)}
    nominal = [r for r in rows if r.params == [1.0]]
    worst = [r for r in rows if r.params == [2.5]]
    assert all(r.status == "pass" for r in nominal) and all(r.status == "fail" and r.value > 1 for r in worst)
    assert v.converges is False and v.exit_code == 1
    assert v.verdict.startswith("does not converge: the sampled law diverges at tau = 0.02, b = 2.5")
    assert "the nominal plant converges" in v.verdict
    assert v.checked.startswith("b in {0.5, 1, 2.5}") and "tau in {0.02, 0.035, 0.05}" in v.checked
    assert len(v.scenarios) == 9 and max(sc.radius for sc in v.scenarios) == max(r.value for r in worst)
    # a diverging scenario decides: the search stops, and says so
    assert v.coverage.worst[1] == [2.5] and "the search stopped" in v.checked


def test_cli_exit_codes_for_a_diverging_vertex(uncertain_model, capsys):
    code = main(["verify", str(uncertain_model), "--q-filter", "8", "--delays", "0.02", "--confirm", "0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["converges"] is False
    assert [sc["parameters"] for sc in out["scenarios"] if sc["decision"] == "diverges"] == [[2.5]]


def test_delay_grid_is_refined_until_neighbours_agree():
    """tau1 = 0 and tau2 = 0.05 with a D-type law whose radius moves with the true delay: bisection until
    neighbouring radii differ by less than delay_tol (or the grid is 1/32 of the interval)."""
    problem = random_linear_delay_problem(3)
    problem = symilc.Problem(problem.plant, problem.reference, 1.0, 0.05, (0.0, 0.05), 0.025,
                             desired_state=problem.desired_state, x0=[0.0, 0.0], gain=problem.gain)
    v = verify(problem, law="p", confirm=0, delay_tol=1e-4)
    taus = sorted({r.delay for r in v.rows("sampled")})
    radii = {r.delay: r.value for r in v.rows("sampled")}
    assert len(taus) > 3 and taus[0] == 0.0 and taus[-1] == 0.05
    for a, b in zip(taus[:-1], taus[1:], strict=True):
        assert abs(radii[a] - radii[b]) < 1e-4 or b - a <= 0.05 / 32 + 1e-12 or len(taus) == 17
    assert "refined by bisection" in v.checked


def n_greater_m_problem(q_filter=8.0):
    """n = 2 states, m = 1 input: z1' = -z1 + 0.2 z2(t - tau) + u, z2' = -0.5 z2 + 0.3 z1, y = z1 + 0.2 z2, seen
    through x = T z (so B = T e1 is not a coordinate axis). Law (6) moves x_k(0) only along B(0): the x0 block
    has an eigenvalue exactly 1, and x_k(0) settles where e_k(0) = 0 along x_1(0) + span B(0)."""
    T = np.array([[1.0, 0.5], [0.5, 1.0]])
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="n > m plant")
    z, zt = ca.DM(np.linalg.inv(T)) @ plant.x, ca.DM(np.linalg.inv(T)) @ plant.x_tau
    plant.set_dynamics(f=ca.DM(T) @ ca.vertcat(-z[0] + 0.2 * zt[1], -0.5 * z[1] + 0.3 * z[0]), B=ca.DM(T[:, :1]))
    plant.set_output(g=z[0] + 0.2 * z[1])
    t = plant.t
    z_d = ca.vertcat(ca.sin(t) + 0.5 * (1 - ca.cos(t)), 0.3 * (1 - ca.cos(t)))
    problem = symilc.Problem(plant, reference=z_d[0] + 0.2 * z_d[1], horizon=2.0, sample_time=0.05,
                             delay_bounds=(0.02, 0.05), delay=0.035, desired_state=ca.DM(T) @ z_d,
                             x0=T @ [0.1, 0.2], gain=0.4375 * T[:, :1])
    return problem, T


def test_n_greater_m_neutral_mode_against_a_long_run():
    from symilc.rates import contraction_rate
    problem, T = n_greater_m_problem()
    v = verify(problem, q_filter=8.0, delays=[0.035], confirm=120)
    sm = v.results["sampled"][0.035]
    assert sm.full.spectral_radius == pytest.approx(1.0, abs=1e-9) and sm.full.first_k is None
    assert sm.neutral.geometric == 1 and sm.neutral.semisimple and sm.decision == "fixed-point family"
    assert v.converges is True and v.exit_code == 0
    assert v.verdict.startswith("converges to a fixed point that depends on x_1(0)")
    # e_k(0) -> 0 within x_1(0) + span B(0): z1(0) + 0.2 z2(0) = y_d(0) = 0 with z2(0) = 0.2 kept
    expected_x0 = T @ [-0.04, 0.2]
    assert np.allclose(sm.limit["x0"], expected_x0, atol=1e-6)
    run = symilc.learn(problem, symilc.PaperLaw(problem, q_filter=8.0), iterations=150, disturbances=False,
                       progress=False, keep="all")
    assert run.success and np.allclose(run.x0[-1], expected_x0, atol=1e-9)
    assert run.error_sup[-1] == pytest.approx(sm.limit["e_sup"], rel=0.05, abs=1e-6)   # e_inf of the linearization
    steps = np.max(np.abs(np.diff(run.u, axis=0)), axis=(1, 2))
    measured = contraction_rate(steps, floor=1e-11).rate
    assert measured == pytest.approx(sm.rate, rel=0.10)
    assert v["confirmation rate"].status == "pass"
    # without Q the fixed points all have e = 0: the neutral direction is invisible in e
    d_law = symilc.DTypeLaw(problem, initial_state=True)
    vd = verify(problem, law=d_law, delays=[0.035], confirm=0)
    smd = vd.results["sampled"][0.035]
    assert smd.decision == "fixed-point family" and not smd.neutral.visible and smd.limit["e_sup"] < 1e-9
    assert "semisimple, invisible in e" in vd.verdict and np.allclose(smd.limit["x0"], expected_x0, atol=1e-6)


def test_sqrt_of_a_state_does_not_crash():
    """A tank: h' = -sqrt(h) + u, y = h; around h_d = 0.3 the tube of the bounds reaches h < 0 (NaN)."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="tank")
    h = plant.x[0]
    plant.set_dynamics(f=-ca.sqrt(h) + 0.1 * plant.x_tau[0], B=ca.DM([[1.0]]))
    plant.set_output(g=h)
    h_d = 0.3 + 0.1 * ca.sin(plant.t)
    problem = symilc.Problem(plant, reference=h_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                             desired_state=h_d, x0=[0.3], gain=0.4)
    v = verify(problem, law="d", delays=[0.035], confirm=20)
    a2 = v["A2 k_f1"]
    assert "non-finite" in a2.evidence and "skipped" in a2.evidence
    assert v.converges is True and v.exit_code == 0


def test_singular_B_is_one_line_exit_2(tmp_path, capsys):
    model = tmp_path / "singular.py"
    model.write_text(
        "import casadi as ca\nimport symilc\n\ndef problem():\n"
        "    plant = symilc.Plant(states=2, inputs=2, outputs=2, name='rank-deficient B')\n"
        "    plant.set_dynamics(f=-plant.x, B=ca.DM([[1.0, 2.0], [0.5, 1.0]]))\n"
        "    plant.set_output(g=plant.x)\n"
        "    return symilc.Problem(plant, reference=ca.vertcat(plant.t, plant.t), horizon=1.0, sample_time=0.1,\n"
        "                          delay_bounds=(0.0, 0.05), gain=[[0.5, 0], [0, 0.5]])\n")
    assert main(["verify", str(model)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Assumption 3" in err[0] and err[0].startswith("symilc verify: plant.B: ")


def test_internal_errors_are_not_verdicts(tmp_path, capsys, monkeypatch):
    import symilc.verification as verification

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")
    monkeypatch.setattr(verification, "verify", broken)
    assert main(["verify", "stable_variant"]) == 3
    err = capsys.readouterr().err
    assert "Traceback" in err and "internal error" in err and "not a verdict" in err


def test_typed_rows():
    with pytest.raises(SymilcValueError, match="^kind: "):
        Check("x", 1.0, "< 1", "pass", "", kind="nonsense")
    row = Check("x", 1, "< 1", "pass", "", kind="sampled", delay=0.02, params=np.array([2.5]))
    assert row.delay == 0.02 and row.params == [2.5] and isinstance(row.value, float)


def test_many_parameters_design_and_search():
    """Five parameters (32 vertices > MAX_VERTICES): b = 1 + 0.3 (p1 + ... + p5), p_i in [-0.3, 1]. The design
    (nominal, axis points, Latin hypercube) misses the corner p = 1 where b = 2.5 diverges; the stack-up corners
    hold it."""
    from symilc.verification import scenario_design
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="five parameters")
    ps = [plant.parameter(f"p{i}", nominal=0.0, bounds=(-0.3, 1.0)) for i in range(5)]
    plant.set_dynamics(f=-plant.x + 0.3 * plant.x_tau, B=1 + 0.3 * sum(ps))
    plant.set_output(g=plant.x)
    x_d = ca.sin(2 * plant.t)
    problem = symilc.Problem(plant, reference=x_d, horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                             desired_state=x_d, x0=[0.0], gain=0.45)
    design, text = scenario_design(plant)
    assert len(design) == 1 + 10 + 10 and "Latin-hypercube" in text
    assert not any(np.allclose(row, 1.0) for row in design)
    v = verify(problem, q_filter=8.0, delays=[0.02], confirm=0)
    worst = max(v.rows("sampled"), key=lambda r: r.value)
    corner = [r for r in v.rows("sampled") if r.params == [1.0] * 5]
    assert corner and corner[0].status == "fail" and v.converges is False
    assert np.all(np.array(worst.params) > 0.95) and worst.status == "fail"   # the refinement: near the corner
    assert "stack-up corner" in v.checked and "from the search" in v.checked


def test_matrix_free_verify_agrees_with_the_dense_one(wellposed):
    """verify(method="operator") at the shipped N: the same verdict and radii as the formed maps (ARPACK on the
    time-weighted map against LAPACK, 1e-6); the worst map's plain first k on both paths, the other map certified
    in the weighted norm at a k below the plain one's (66)."""
    problem, _ = wellposed
    L = symilc.synthesize(problem, structure="constant", scenarios="nominal").gain
    dense = verify(problem, L, q_filter=10.0, delays=[0.02, 0.05], confirm=0)
    oper = verify(problem, L, q_filter=10.0, delays=[0.02, 0.05], confirm=0, method="operator")
    assert dense.converges is True and oper.converges is True
    for key, m in dense.results["sampled_maps"].items():
        o = oper.results["sampled_maps"][key]
        assert (m.method, o.method) == ("dense", "operator")
        lapack = np.max(np.abs(np.linalg.eigvals(m.matrix[np.ix_(m.keep, m.keep)])))
        assert o.full.spectral_radius == pytest.approx(lapack, abs=1e-6), o.full.radius_source
        assert o.full.first_k is not None
        if m.full.first_k_exact:   # the worst map: its plain first k, exactly, on both paths
            assert o.full.first_k == m.full.first_k and o.full.weight == 0.0
        else:                      # the others: the weighted certificate, at a k below the plain one's
            assert o.full.weight > 0 and o.full.certificate_fact.kind == "weighted 2-norm" and o.full.first_k < 66
    assert "time weight" in oper.verdict and "time weight" not in dense.verdict


def test_a_norm_of_one_minus_rounding_is_no_certificate_relative_degree_two_noilc(capsys):
    """relative_degree_two with --law noilc: its map keeps an eigenvalue 1 at every delay (r < n), and at tau = 0.06
    its computed ||M||_2 comes out 1 - O(eps), which once read as "converges, certified by ||M^k||_2 < 1 from k = 1".
    Within Budget.certificate_margin of 1 that is rounding: the map goes to the eigenvalue-1 analysis and is the
    fixed-point family its neighbours are, at their rate (the other eigenvalues' radius, 1 - 1e-5). Every rendering
    says the same: the rows' value, the JSON's decision and certificate, the sentence."""
    from symilc.lifted import norm2

    delays = ["0.055", "0.06", "0.065"]
    code = main(["verify", "relative_degree_two", "--law", "noilc", "--delays", *delays, "--confirm", "0",
                 "--start", "0", "--json", "-q"])
    out = json.loads(capsys.readouterr().out)
    margin = out["budget"]["certificate_margin"]
    assert code == 0 and out["converges"] is True
    for sc in out["scenarios"]:
        v = sc["verdict"]
        assert sc["decision"] == v["decision"] == "fixed-point family" and v["certificate"] is None, sc["delay"]
        assert v["neutral"]["kind"] == "fixed-point family" and v["neutral"]["rest_certificate"]["margin"] == margin
        assert v["radius"]["value"] == pytest.approx(1.0, abs=1e-12)            # the eigenvalue 1 itself
        assert 1 - 1e-3 < sc["radius"] < 1 - 10 * margin                        # the rate clears the margin
    rows = [c for c in out["checks"] if c["kind"] == "sampled"]
    assert [c["status"] for c in rows] == ["pass"] * 3 and all("fixed-point family:" in c["evidence"] for c in rows)
    # the map at 0.06 is one whose computed 2-norm is within the margin of 1: the case the margin is for
    p = symilc.load_problem("relative_degree_two")
    v = verify(p, law=symilc.NormOptimalLaw(p), delays=[0.06], confirm=0, start=0, progress=False)   # --law noilc
    sm = v.results["sampled"][0.06]
    assert abs(norm2(sm.matrix[np.ix_(sm.keep, sm.keep)]) - 1.0) < margin and sm.verdict.facts.certificate is None
    text = v.table()
    assert re.search(r"sampled map, tau = 0\.06 +1 - 1e-05 ", text) and "rate 1 - 1e-05" in text
    assert "||R^k||_2 < (1 - 3.5e-09)^k from k = 1" in sm.verdict.evidence


def test_the_json_names_the_rows_summary_checks_status_beside_converges(capsys):
    """"status" was the rows' summary ("fail" when any row fails, the paper's conditions' rows among them), which sat
    as "fail" beside "converges": true; it is "checks_status" now, the old key kept (the same value) until 0.4.0,
    and Verdict.status warns."""
    p = symilc.load_problem("relative_degree_two")
    v = verify(p, law=symilc.NormOptimalLaw(p), delays=[0.05], confirm=0, start=0, progress=False)
    d = v.to_dict()
    assert d["converges"] is True and v.exit_code == 0
    assert d["checks_status"] == d["status"] == "fail" and "A1 desired trajectory" in d["paper_conditions"]["failing"]
    assert "checks_status" in d["deprecated"]["status"] and "0.4.0" in d["deprecated"]["status"]
    with pytest.warns(DeprecationWarning, match="checks_status"):
        assert v.status == v.checks_status


def _projector_plant(c: float, w: float):
    """n = 2 > m = 1, B = (1, w), g = x_1 + w x_2, L = c (1, w): Itilde L g_x = c (1 + w^2) P with P the orthogonal
    projector onto range B, so I - Itilde L g_x is symmetric with eigenvalues 1 - c (1 + w^2) and exactly 1: its
    2-norm, the factor of (6), is exactly 1 whenever 0 < c (1 + w^2) < 2."""
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="projector")
    x, xt, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.1 * xt[1], -x[1] + 0.1 * xt[0]), B=ca.vertcat(1.0, w))
    plant.set_output(g=x[0] + w * x[1])
    xd = ca.vertcat(0.5 * ca.sin(t), 0.5 * w * ca.sin(t))
    return symilc.Problem(plant, reference=(1 + w * w) * 0.5 * ca.sin(t), horizon=1.0, sample_time=0.05,
                          delay_bounds=(0.04, 0.08), delay=0.06, x0=[0.0, 0.0], gain=[[c], [c * w]], desired_state=xd)


def test_an_initial_factor_of_exactly_one_is_unknown_however_it_rounds():
    """The factor of (6) is exactly 1 for both plants (``_projector_plant``); LAPACK gives 1.0 for one and 1 - eps for
    the other. Within Budget.certificate_margin of 1 rounding decides the side, so both rows say unknown (never pass
    on 1 - eps, never fail on 1.0 where the twin is unknown), and the evidence says why."""
    from symilc.desired import desired_trajectory
    from symilc.verification import _condition_checks

    margin = symilc.Budget().certificate_margin
    seen = set()
    for c, w in ((0.2, 1.0), (0.24049217002237136, 0.7)):
        problem = _projector_plant(c, w)
        rows, _, init = _condition_checks(problem, None, desired_trajectory(problem), 2, 10, margin)
        six = next(r for r in rows if r.kind == "(6)")
        assert abs(init.norm - 1) <= 4 * np.finfo(float).eps and init.spectral_radius == pytest.approx(1, abs=1e-12)
        assert six.status == "unknown" and "rounding cannot tell it from 1" in six.evidence, (init.norm, six)
        seen.add(init.norm < 1)
    assert seen == {True, False}   # one computed below 1, one not: the two sides of the rounding


def test_condition_seven_below_one_on_the_grid_under_a_bound_above_one_is_unknown():
    """A gain oscillating at 40 rad/s: on the coarse grid (one point per sample) sup rho = 0.90 while the bound between
    the grid points exceeds 1. That bound is an upper estimate, no failure: the row is unknown and says a finer grid
    decides, and the finer grid (20 points per sample) proves (7), its bound below 1 - margin, so the row passes there
    and ``ConditionResult.satisfied`` agrees with it."""
    from symilc.condition import condition
    from symilc.desired import desired_trajectory
    from symilc.verification import _condition_checks

    problem = symilc.load_problem("state_dependent_gain")
    problem = problem.replace(gain=0.3 + 0.25 * ca.sin(40 * problem.plant.t))
    margin = symilc.Budget().certificate_margin
    desired = desired_trajectory(problem)
    coarse = condition(problem, per_sample=1)
    assert coarse.sup < 0.95 and coarse.bound > 1 and not coarse.satisfied
    rows, *_ = _condition_checks(problem, None, desired, 2, 1, margin)
    seven = next(r for r in rows if r.kind == "(7)")
    assert seven.status == "unknown" and "a finer grid" in seven.evidence
    fine = condition(problem, per_sample=20)
    assert fine.bound <= 1 - margin and fine.satisfied
    rows, *_ = _condition_checks(problem, None, desired, 2, 20, margin)
    assert next(r for r in rows if r.kind == "(7)").status == "pass"


@pytest.mark.parametrize(("value", "status"), [(1 - 1e-8, "pass"), (1 - 1e-12, "unknown"), (1.0, "unknown"),
                                                (1 + 1e-12, "unknown"), (1 + 1e-8, "fail"), (np.inf, "fail"),
                                                (np.nan, "unknown")])
def test_a_row_below_one_decides_only_outside_the_margin(value, status):
    """pass at most 1 - margin, fail from 1 + margin on, unknown within the margin of 1 on either side (and for a
    value that is no number), as a sampled map's rate (symilc.lifted.decision)."""
    from symilc.verification import _below_one

    assert _below_one(value, symilc.Budget().certificate_margin) == status


def test_a_seven_row_that_cannot_be_stated_is_named_not_stated_not_undecided():
    """A law without a gain L (model-based) has no (7): the verdict says "(7) does not apply", and the paper's
    conditions name that row "not stated" (as the JSON's not_stated does), not "undecided" beside it."""
    from symilc.verification import Check, Verdict, _overall

    rows = [Check("A1 desired trajectory", 0.0, "= 0", "pass", "", kind="A1"),
            Check("(7) sup rho(t)", None, "< 1", "unknown", "not applicable: the model-based law has no gain L",
                  kind="(7)")]
    sentence = _overall(None, rows, None, [], {})
    assert "(7) does not apply" in sentence and "(7) sup rho(t) not stated" in sentence
    assert "undecided" not in sentence
    assert "unknown ((7) sup rho(t) not stated)" in Verdict("toy", rows, sentence, None).table()


def test_the_papers_conditions_with_an_undecided_row_are_unknown_not_failed():
    """No paper row fails, (7) is undecided: the summary is "unknown" (naming it as undecided), not "fail"; a failing
    row makes it "fail" whatever else is undecided; --strict needs "pass" either way."""
    from symilc.verification import Check, Verdict, _paper_conditions

    rows = [Check("A1 desired trajectory", 0.0, "= 0", "pass", "", kind="A1"),
            Check("(7) sup rho(t)", 1.0, "< 1", "unknown", "", kind="(7)")]
    assert _paper_conditions(rows) == {"status": "unknown", "failing": [], "undecided": ["(7) sup rho(t)"]}
    verdict = Verdict("toy", rows, "converges", True)
    assert "paper's conditions (Assumptions 1-4, (7)): unknown ((7) sup rho(t) undecided)" in verdict.table()
    assert verdict.exit_code_for(strict=True) == 1 and verdict.exit_code_for() == 0
    rows.append(Check("A2 b_f", 5.0, "finite", "fail", "", kind="A2"))
    assert _paper_conditions(rows) == {"status": "fail", "failing": ["A2 b_f"], "undecided": ["(7) sup rho(t)"]}
