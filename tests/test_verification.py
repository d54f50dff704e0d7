"""symilc.verify and `symilc verify`: rows, statuses, the overall verdict and exit codes."""

import dataclasses
import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import symilc
from symilc.cli import main
from symilc.condition import least_squares_gain
from symilc.errors import SymilcValueError
from symilc.verification import Check, verify

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def wellposed():
    problem = symilc.load_problem(MODELS / "wellposed_example.py")
    return problem, least_squares_gain(problem)


@pytest.fixture(scope="module")
def wellposed_verdict(wellposed):
    """FINDINGS.md's design: a degree-3 Legendre L from the convex program with global (7), Q = Butterworth(4), 10 rad/s."""
    from symilc.synthesis import synthesize
    problem = wellposed[0]
    L = synthesize(problem, structure="poly:3", scenarios="global").gain
    return verify(problem, L, q_filter=10.0, delays=[0.02], confirm=40)


def test_stable_variant_verdict():
    problem = symilc.load_problem(MODELS / "stable_variant.py")
    paper_gain = ca.diag(ca.vertcat(0.01, 0.02)) @ problem.plant.B   # the paper's printed L fails (7) here
    v = verify(problem, paper_gain, delays=[0.035])
    assert v["(7) sup rho(t)"].status == "fail" and v["(7) sup rho(t)"].value == pytest.approx(2.4335, abs=1e-3)
    assert v["A1 desired trajectory"].status == "pass"
    assert v["A2 b_gx"].status == "fail" and "no global bound" in v["A2 b_gx"].evidence
    assert v["A3 sigma_min(B)"].status == "pass"
    assert v.status == "fail" and v.exit_code == 1
    if v.converges is None:
        assert "converges" not in v.verdict


def test_wellposed_with_a_gain_meeting_7(wellposed_verdict):
    v = wellposed_verdict
    c7 = v["(7) sup rho(t)"]
    assert c7.status == "pass" and c7.value == pytest.approx(0.676, abs=0.005)   # FINDINGS.md: 0.676 along x_d
    assert v["(6) initial-state factor"].status == "pass"
    assert v.results["initial"].spectral_radius == pytest.approx(0.55, abs=0.02)  # FINDINGS.md: factor 0.55
    assert v["frozen-time sup |Q| r(w)"].status == "pass"                      # Q(10) is below the suggested cutoff
    frozen = v.results["frozen"]
    assert 13 < frozen.first_above_one < 30 and 1.8 < frozen.peak < 2.2        # FINDINGS.md: 13-30 rad/s, peak ~ 2
    continuous = dataclasses.replace(frozen, sample_time=None)                 # |Q| = 1 / (1 + (w/wc)^8)
    assert 35 < continuous.suggest_cutoff() < 45                                # FINDINGS.md: about 40 rad/s
    wc = frozen.suggest_cutoff()                     # the digital Q that runs, up to the Nyquist rate
    assert wc < continuous.suggest_cutoff() and frozen.filtered_sup(wc) < 1 <= frozen.filtered_sup(1.01 * wc)
    assert v["A2 b_gx"].status == "pass" and v["A3 Itilde constant"].status == "pass"
    row = v["sampled map, tau = 0.02"]                                          # FINDINGS.md: 0.775 - 0.826
    assert row.status == "pass" and 0.775 <= row.value <= 0.826 and "||M^k||_2 < 1 from k" in row.evidence
    assert 80 <= v.results["sampled"][0.02].full.first_k <= 130                 # FINDINGS.md: from k ~ 100
    assert v.converges is True and v.verdict.startswith("the sampled law converges locally")
    d = v.to_dict()
    assert {"name", "value", "threshold", "status", "evidence", "where"} <= set(d["checks"][0])


def test_cli_json_and_exit_codes(wellposed, tmp_path, capsys):
    problem, L = wellposed
    gain_file = symilc.Gain.constant(L, problem.horizon).save(tmp_path / "L.json")
    code = main(["verify", str(MODELS / "wellposed_example.py"), "--gain", str(gain_file), "--json", "--law", "d",
                 "--delays", "0.035"])
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"checks", "verdict"}
    assert all({"name", "value", "threshold", "status"} <= set(c) for c in out["checks"])
    assert code == (0 if all(c["status"] == "pass" for c in out["checks"]) else 1)
    assert main(["verify", str(MODELS / "wellposed_example.py")]) == 2          # no gain anywhere: bad input
    assert "gain: " in capsys.readouterr().err
    assert main(["verify", str(tmp_path / "missing.py")]) == 2
    assert main(["verify", str(MODELS / "stable_variant.py"), "--norm", "inf", "--delays", "0.05"]) == 1
    assert "verdict:" in capsys.readouterr().out


def test_stable_variant_diverges_although_7_holds():
    # FINDINGS.md: faithful scheme, [0.02, 0.05], dT = 0.05, T = 5: radius 1.32 with a gain meeting (7)
    # (FINDINGS does not name that gain; the model proposes the least-squares one, recomputed here)
    problem = symilc.load_problem(MODELS / "stable_variant.py")
    L = least_squares_gain(problem)
    v = verify(problem, L, delays=[0.035])
    assert v["(7) sup rho(t)"].status == "pass"
    row = v["sampled map, tau = 0.035"]
    assert row.status == "fail" and row.value == pytest.approx(1.32, abs=0.01)
    assert v.converges is False and v.verdict.startswith("the sampled law diverges")
    assert "although (7) holds" in v.verdict


def test_bad_inputs():
    problem = symilc.load_problem(MODELS / "stable_variant.py")
    with pytest.raises(SymilcValueError, match="^delays: "):
        verify(problem, delays=[0.5])
    with pytest.raises(SymilcValueError, match="^confirm: "):
        verify(problem, confirm=-1)
    with pytest.raises(ValueError):
        Check("x", 1.0, "< 1", "maybe", "")


def test_a_plant_that_passes_everything():
    import casadi as ca

    from tests.test_lifted import DType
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
    assert v.verdict.startswith("the sampled law converges locally")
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


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_converging_verdict_means_a_converging_run(seed):
    """Where the verdict certifies ||M^k||_2 < 1 for the sampled map M, the learning run's input steps
    d_j = u_{j+1} - u_j (which evolve exactly by M: the plant is linear) shrink over those k iterations;
    where the map's radius is >= 1, the run does not converge."""
    from symilc.learning import learn
    problem = random_linear_delay_problem(seed)
    v = verify(problem, law="d", delays=[problem.delay], confirm=0)
    row = v[f"sampled map, tau = {problem.delay:.4g}"]
    if v.converges:
        k = v.results["sampled"][problem.delay].full.first_k
        run = learn(problem, "d", iterations=k + 2, disturbances=False, progress=False, divergence_factor=1e12,
                    keep="all")
        steps = np.diff(run.u, axis=0)[:, :-1, :].reshape(k + 1, -1)   # u_N never reaches the error: left out
        assert run.iterations == k + 2
        assert np.linalg.norm(steps[k]) < np.linalg.norm(steps[0]), (row.value, k)
    elif row.status == "fail":
        run = learn(problem, "d", iterations=120, disturbances=False, progress=False)
        sup = run.error_sup
        assert row.value >= 1 and sup[-1] > 1e-3 * sup[0]       # the map's own verdict is not contradicted


def test_x0_block_is_the_initial_state_factor_and_confirmation_run(wellposed, wellposed_verdict):
    problem, v = wellposed[0], wellposed_verdict
    sm = v.results["sampled"][0.02]
    n = problem.plant.n
    assert np.allclose(sm.matrix[:n, :n], v.results["initial"].matrix, atol=1e-6)   # exactly I - Itilde L(0) g_x
    assert sm.coupling == 0.0
    assert sm.x0_analysis.spectral_radius == pytest.approx(v.results["initial"].spectral_radius, rel=1e-6)
    confirm = v["confirmation run"]
    assert confirm.status in ("pass", "unknown") and "40 iterations" in confirm.evidence



def test_a_law_object_and_a_different_gain_are_refused():
    problem = symilc.load_problem(MODELS / "stable_variant.py")
    law = symilc.PaperLaw(problem)
    with pytest.raises(SymilcValueError, match="^gain: differs from the gain of the law"):
        verify(problem, np.eye(2), law=law, delays=[0.035], confirm=0)
    with pytest.raises(SymilcValueError, match="^q_filter: is given together with a law object"):
        verify(problem, law=law, q_filter=10.0, delays=[0.035], confirm=0)
