"""Plants beyond the paper's class: a state-dependent input matrix B(x, t)."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from delay_reference import solve_delay_reference

import symilc
from symilc.cli import main
from symilc.errors import SymilcValueError
from symilc.rates import contraction_rate


def shipped_module(name: str):
    """A shipped model file as a module (its constants and its problem() with arguments)."""
    import importlib.util

    from symilc.shipped import model_file

    spec = importlib.util.spec_from_file_location(f"shipped_{name}", model_file(name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def gain_plant():
    """x' = -x + 0.5 x(t - tau) + (1 + 0.2 sin x) u, y = x (the shipped state_dependent_gain)."""
    return symilc.load_problem("state_dependent_gain")


def _rhs(t, x, x_tau, u):
    return -x + 0.5 * x_tau + (1 + 0.2 * np.sin(x)) * u


@pytest.mark.parametrize("build", ["fixed", "sweep"])
def test_state_dependent_B_simulates_like_scipy(gain_plant, build):
    """The compiled trial with B(x) against scipy's DOP853 by the method of steps (held input)."""
    p = gain_plant
    u = (np.sin(3 * p.timepts) + 0.5 * np.cos(7 * p.timepts)).reshape(-1, 1)
    x = solve_delay_reference(_rhs, [0.3], u, p.timepts, 0.06)
    result = symilc.simulate(p, u, x0=[0.3], delay=0.06, build=build)
    assert result.success, result.message
    assert np.max(np.abs(result.y[:, 0] - x[:, 0])) <= 1e-8


def test_state_dependent_B_verdict_and_rate_agree_with_a_100_iteration_run(gain_plant):
    """verify linearizes the sampled map along x_d (B(x) u differentiated in x too); the loop's input steps
    contract at the map's rate (within 10 %)."""
    p = gain_plant
    law = symilc.PaperLaw(p, q_filter=15.0, initial_state=False)
    v = symilc.verify(p, law=law, delays=[p.delay], confirm=0)
    sm = v.results["sampled"][p.delay]
    assert v.converges is True and v.exit_code == 0 and sm.rate < 1
    run = symilc.learn(p, law, iterations=100, disturbances=False, progress=False, keep="all")
    assert run.success
    steps = np.max(np.abs(np.diff(run.u, axis=0)), axis=(1, 2))
    assert contraction_rate(steps, floor=1e-11).rate == pytest.approx(sm.rate, rel=0.10)
    # without Q the paper's law diverges although (7) holds: the verdict and the loop agree on that too
    bare = symilc.verify(p, delays=[p.delay], confirm=0)
    assert bare.converges is False and bare["(7) sup rho(t)"].status == "pass"


def test_condition_7_takes_B_along_x_d(gain_plant):
    """(7) for y = x: rho(t) = |1 - L/B(x_d(t)) (B(x_d(t + tau1)) + B(x_d(t + tau2)))| in closed form."""
    p = gain_plant
    t = np.linspace(0.0, p.horizon, 41)
    res = symilc.condition.condition(p, timepts=t)

    def B(s):
        return 1 + 0.2 * np.sin(0.5 * np.sin(s))

    expected = np.abs(1 - 0.3 / B(t) * (B(t + 0.04) + B(t + 0.08)))
    assert np.allclose(res.rho, expected, atol=1e-12)


def test_delayed_state_in_B_is_refused_naming_the_fix():
    plant = symilc.Plant(states=1, inputs=1, outputs=1)
    with pytest.raises(SymilcValueError, match="B.*x_tau.*move the delayed-state terms into f"):
        plant.set_dynamics(f=-plant.x, B=1 + ca.sin(plant.x_tau))


def test_learn_report_and_study_run_on_it(tmp_path, capsys):
    assert main(["learn", "state_dependent_gain", "--q-filter", "15", "--iterations", "30", "-q"]) == 0
    assert "met the tolerance" in capsys.readouterr().out
    pdf = tmp_path / "gain.pdf"
    assert main(["report", "state_dependent_gain", "--q-filter", "15", "--iterations", "30", "-o", str(pdf), "-q"]) == 0
    assert pdf.stat().st_size > 10_000
    capsys.readouterr()
    code = main(["study", "state_dependent_gain", "--q-filter", "15", "--samples", "3", "--what", "both",
                 "--iterations", "20", "--workers", "1", "--out", str(tmp_path / "study"), "--json", "-q"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["converged"] == 3, summary


# --- relative degree and no x_d ------------------------------------------------------------------------

def _chain(outputs):
    """x1' = x2, x2' = x3, x3' = -x1 - x2 - x3 + 0.2 x1(t - tau) + u: y = x1, x2, x3 have degrees 3, 2, 1."""
    plant = symilc.Plant(states=3, inputs=1, outputs=len(outputs), name="chain")
    x, xt = plant.x, plant.x_tau
    plant.set_dynamics(f=ca.vertcat(x[1], x[2], -x[0] - x[1] - x[2] + 0.2 * xt[0]), B=ca.vertcat(0, 0, 1))
    plant.set_output(g=ca.vertcat(*[x[i] for i in outputs]))
    return symilc.Problem(plant, reference=ca.DM.zeros(len(outputs), 1), horizon=1.0, sample_time=0.05,
                          delay_bounds=(0.05, 0.1))


def test_relative_degrees_of_an_integrator_chain():
    from symilc.condition import relative_degrees

    p = _chain([0, 1, 2])
    rd = relative_degrees(p, p.timepts, np.zeros(3), "x = 0")
    assert rd.degrees == (3, 2, 1) and not rd.one
    assert "y_1: 3" in rd.describe() and "y_3: 1" in rd.describe()


def test_paper_law_refused_for_relative_degree_two_naming_the_laws_that_apply(capsys):
    code = main(["verify", "relative_degree_two", "--json", "-q"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["converges"] is None and out["relative_degree"] == [2]
    assert "relative degree y_1: 2" in out["verdict"] and "noilc" in out["verdict"] and "gradient" in out["verdict"]
    assert {"condition": "(7)", "stated": "no"}.items() <= next(c for c in out["not_stated"]
                                                              if c["condition"] == "(7)").items()
    assert out["laws_that_apply"] == ["noilc", "newton", "gradient"]
    assert main(["verify", "relative_degree_two"]) == 1   # the next step: a law that applies, by name
    assert "next: symilc verify relative_degree_two --law noilc" in capsys.readouterr().out


def test_nonlinear_relative_degree_two_verdict_and_rate_agree_with_a_30_iteration_run():
    """No x_d (r < n, the NLP finds none to (2)'s accuracy): the norm-optimal law is verified along its own fixed
    point on the model (Gauss-Newton); the rate of its sampled map is the rate of the loop's input steps."""
    p = symilc.load_problem("relative_degree_two")
    law = symilc.NormOptimalLaw(p, R=1e-11, initial_state=False)
    v = symilc.verify(p, law=law, delays=[p.delay], confirm=0)
    sm = v.results["sampled"][p.delay]
    assert v.converges is True and v.exit_code == 0 and 0.3 < sm.rate < 1
    assert v.results["desired"].method == "fixed point" and "fixed point" in v.verdict
    row = next(c for c in v.rows("sampled"))   # the row says where the map was built: not along an x_d
    assert sm.point.startswith("the model's own fixed point") and f"linearized along {sm.point}" in row.evidence
    run = symilc.learn(p, law, iterations=30, disturbances=False, progress=False, keep="all")
    steps = np.max(np.abs(np.diff(run.u, axis=0)), axis=(1, 2))
    assert contraction_rate(steps, floor=1e-11).rate == pytest.approx(sm.rate, rel=0.10)


def test_fixed_point_of_a_linear_plant_is_the_least_squares_input():
    """For a plant linear in the state one Gauss-Newton step is the exact least-squares input: against numpy's
    lstsq on the trial's dense Jacobian (the trial is affine)."""
    from symilc.design_model import fixed_point
    from symilc.sensitivities import linearize_trial

    p = _chain([1])
    p = p.replace(reference=0.1 + 0.5 * ca.sin(3 * p.plant.t))   # y(0) = x2(0) = 0 misses 0.1: least squares
    fp = fixed_point(p)
    lin = linearize_trial(p, np.zeros((p.N + 1, 1)))
    J = lin.dense()[0]
    target = (p.reference_samples() - lin.y).reshape(-1)
    best = np.linalg.norm(J @ np.linalg.lstsq(J, target, rcond=None)[0] - target)
    reached = np.linalg.norm(p.reference_samples() - symilc.simulate(p, fp.u).y)
    assert fp.success and best == pytest.approx(0.1, rel=1e-6) and reached == pytest.approx(best, rel=1e-8)


# --- known inputs ----------------------------------------------------------------------------------------

def _known_plant():
    """x1' = -x1 + 0.3 x2(t - tau) + u + 2 r,  x2' = -2 x2 + x1 - r;  y = x1 + 0.5 r (r a held reference)."""
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="known input")
    r = plant.known_input("r")
    x, xt = plant.x, plant.x_tau
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.3 * xt[1] + 2 * r, -2 * x[1] + x[0] - r), B=ca.vertcat(1, 0))
    plant.set_output(g=x[0] + 0.5 * r)
    return plant


def test_known_inputs_are_held_and_enter_as_E_r_and_F_r():
    """Against scipy by the method of steps with r held between samples like u (an independent integration)."""
    plant = _known_plant()
    t = plant.t
    p = symilc.Problem(plant, reference=ca.sin(t), horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.08),
                       delay=0.05, known_inputs={"r": ca.cos(3 * t)})
    assert np.allclose(plant.E.ravel(), [2, -1]) and np.allclose(plant.F.ravel(), [0.5])
    u = np.sin(5 * p.timepts).reshape(-1, 1)
    held = np.hstack([u, p.known])

    def rhs(s, x, x_tau, v):
        return np.array([-x[0] + 0.3 * x_tau[1] + v[0] + 2 * v[1], -2 * x[1] + x[0] - v[1]])

    x = solve_delay_reference(rhs, [0.0, 0.0], held, p.timepts, 0.05)
    for build in ("fixed", "sweep"):
        y = symilc.simulate(p, u, build=build).y[:, 0]
        assert np.max(np.abs(y - (x[:, 0] + 0.5 * p.known[:, 0]))) <= 1e-8


def test_known_inputs_in_trial_files_and_never_learned(tmp_path):
    from symilc.experiment import read_trial, write_trial

    plant = _known_plant()
    p = symilc.Problem(plant, reference=ca.sin(plant.t), horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.08),
                       known_inputs={"r": np.linspace(0, 1, 21)})
    path = write_trial(tmp_path / "trial_1.csv", p, p.u0, p.x0)
    lines = path.read_text().splitlines()
    assert lines[1:3] == ["# known hold: r=zoh", "t,u1,r,y1"] and float(lines[-1].split(",")[2]) == 1.0
    assert read_trial(path, p, need_y=False).u.shape == (21, 1)
    law = symilc.NormOptimalLaw(p, R=1e-8, initial_state=False)
    run = symilc.learn(p, law, iterations=4, disturbances=False, progress=False, keep="all")
    assert run.u.shape[-1] == 1 and run.error_sup[-1] < 1e-3 * run.error_sup[0]


def test_known_input_errors_name_the_fix():
    plant = symilc.Plant(states=1, inputs=1, outputs=1)
    r = plant.known_input("r")
    with pytest.raises(SymilcValueError, match="^f: uses a known input other than as a constant times it"):
        plant.set_dynamics(f=-plant.x + plant.x * r, B=1)
    plant.set_dynamics(f=-plant.x + r, B=1)
    plant.set_output(g=plant.x)
    with pytest.raises(SymilcValueError, match="^known_inputs: are missing: the plant declares r"):
        symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0, 0.1))
    with pytest.raises(SymilcValueError, match=r"^known_inputs\['r'\]: has shape"):
        symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0, 0.1),
                       known_inputs={"r": np.zeros(5)})
    with pytest.raises(SymilcValueError, match="^known input name"):
        symilc.Plant(1, 1, 1).known_input("y1")


# --- discrete-time plants --------------------------------------------------------------------------------

def _markov_lifted(d: int, N: int) -> np.ndarray:
    """dy_i/du_j of the shipped discrete_delay plant from the Markov parameters of its augmented state
    (x_i, x_{i-1}, ..., x_{i-d}), in numpy alone."""
    model = shipped_module("discrete_delay")
    n = model.A.shape[0]
    Aa = np.zeros((n * (d + 1), n * (d + 1)))
    Aa[:n, :n] = model.A
    Aa[:n, n * d:] += model.A_D
    Aa[n:, :-n] = np.eye(n * d)
    Ba = np.vstack([model.B, np.zeros((n * d, 1))])
    Ca = np.hstack([model.C, np.zeros((1, n * d))])
    markov = [(Ca @ np.linalg.matrix_power(Aa, k) @ Ba).item() for k in range(N)]
    J = np.zeros((N + 1, N + 1))
    for i in range(1, N + 1):
        J[i, :i] = markov[i - 1::-1]
    return J


@pytest.fixture(scope="module")
def discrete():
    return symilc.load_problem("discrete_delay")


def test_discrete_trial_is_the_recursion(discrete):
    model = shipped_module("discrete_delay")
    p = discrete
    u = np.cos(7 * p.timepts).reshape(-1, 1)
    x = np.zeros((p.N + 1, 2))
    for i in range(p.N):
        lag = x[i - 3] if i >= 3 else x[0]
        x[i + 1] = model.A @ x[i] + model.A_D @ lag + model.B[:, 0] * u[i, 0]
    y = symilc.simulate(p, u, delay=0.06).y[:, 0]
    assert np.max(np.abs(y - x @ model.C[0])) <= 1e-12
    assert np.allclose(symilc.simulate(p, u, delay=0.06).y, symilc.simulate_batch(p, u[None], delay=[0.06])[0].y)


def test_discrete_verdict_against_the_markov_lifted_matrix(discrete):
    """The norm-optimal law designed at d = 4 (the middle of [2, 5] samples, 3.5, rounded), run at d = 3:
    u_{k+1} = u_k + (J4^T J4 + R)^-1 J4^T e_k, so M = I - (J4^T J4 + R)^-1 J4^T J3 on the inputs that reach the
    error. verify's sampled map is that matrix to 1e-10, and its rate that matrix's radius to 1e-10: M is one full
    50 x 50 block (the law reads the whole trial), whose top eigenvalues' condition numbers prove LAPACK's radius of
    it to about 1e-10 (lifted.dense.conditioned_radius)."""
    p = discrete
    law = symilc.NormOptimalLaw(p, R=0.05, initial_state=False)
    v = symilc.verify(p, law=law, delays=[0.06], confirm=0)
    sm = v.results["sampled"][0.06]
    J3, J4 = _markov_lifted(3, p.N), _markov_lifted(4, p.N)
    M = np.eye(p.N + 1) - np.linalg.solve(J4.T @ J4 + 0.05 * np.eye(p.N + 1), J4.T @ J3)
    kept = np.flatnonzero(sm.keep)
    n = p.plant.n
    assert np.array_equal(kept, np.arange(n, n + p.N))   # u_0 .. u_{N-1}; x(0) fixed, u_N never reaches e
    assert np.max(np.abs(np.asarray(sm.matrix)[n:, n:] - M)) <= 1e-10
    exact = np.max(np.abs(np.linalg.eigvals(M[:p.N, :p.N])))
    assert v.converges is True and sm.rate == pytest.approx(exact, rel=1e-10)
    assert sm.full.radius.method == "diagonal blocks" and "condition numbers" in sm.full.radius.note


def test_discrete_plant_refuses_the_paper_law_and_runs_learn_report_study(tmp_path, capsys):
    assert main(["verify", "discrete_delay", "-q"]) == 1
    assert "discrete-time; the laws that apply" in capsys.readouterr().out
    noilc = ["--law", "noilc", "--weights", "1", "0.05", "--fixed-x0"]
    assert main(["verify", "discrete_delay", *noilc, "--confirm", "0", "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)   # every whole-sample delay of d in [2, 5], no delay between samples
    assert [sc["delay"] for sc in out["scenarios"]] == [0.04, 0.06, 0.08, 0.1] and "(7)" in [
        c["condition"] for c in out["not_stated"]]
    assert main(["learn", "discrete_delay", *noilc, "--iterations", "10", "-q"]) == 0
    pdf = tmp_path / "discrete.pdf"
    # the report's analyses are the paper law's (a synthesized L): written, with the failing analyses named (exit 1)
    assert main(["report", "discrete_delay", "--structure", "constant", "--laws", "-o", str(pdf), "--iterations", "5",
                 "-q"]) in (0, 1) and pdf.stat().st_size > 10_000
    capsys.readouterr()
    code = main(["study", "discrete_delay", *noilc, "--samples", "3", "--what", "both", "--iterations", "10",
                 "--workers", "1", "--out", str(tmp_path / "study"), "--json", "-q"])
    assert code == 0 and json.loads(capsys.readouterr().out)["converged"] == 3


def test_discrete_delays_are_whole_samples():
    plant = symilc.Plant(1, 1, 1, discrete=True)
    plant.set_dynamics(f=0.5 * plant.x_tau, B=1)
    plant.set_output(g=plant.x)
    with pytest.raises(SymilcValueError, match="^delay_bounds: 0.03 is not a whole number of samples"):
        symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.02, delay_bounds=(0.03, 0.1))


# --- python-control --------------------------------------------------------------------------------------

def test_from_control_transfer_function_and_nonlinear_system():
    """1/(s + 1)^2 from a TransferFunction: its held unit step is 1 - (1 + t) e^-t at the samples (closed form);
    a NonlinearIOSystem x' = -x + (1 + 0.2 sin x) u becomes the state_dependent_gain plant's dynamics."""
    ct = pytest.importorskip("control")
    plant = symilc.Plant.from_control(ct.tf([1], [1, 2, 1]), delay_matrix=np.zeros((2, 2)), name="tf")
    p = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.05, delay_bounds=(0, 0))
    y = symilc.simulate(p, np.ones((p.N + 1, 1))).y[:, 0]
    t = p.timepts
    assert plant.is_linear and np.max(np.abs(y - (1 - (1 + t) * np.exp(-t)))) <= 1e-8

    system = ct.nlsys(lambda t, x, u, params: -x + (1 + 0.2 * np.sin(x)) * u[0],
                      lambda t, x, u, params: x, inputs=1, outputs=1, states=1)
    nl = symilc.Plant.from_control(system, delay_matrix=[[0.5]], name="nl")
    assert nl.state_dependent_B
    reference = symilc.load_problem("state_dependent_gain")
    p2 = symilc.Problem(nl, reference=0.5 * ca.sin(nl.t), horizon=2.0, sample_time=0.02, delay_bounds=(0.04, 0.08),
                        delay=0.06)
    u = np.sin(3 * p2.timepts).reshape(-1, 1)
    assert np.allclose(symilc.simulate(p2, u).y, symilc.simulate(reference, u).y, atol=1e-12)
    with pytest.raises(SymilcValueError, match="^system: has a direct feedthrough D from u to y"):
        symilc.Plant.from_control(ct.ss([[-1.0]], [[1.0]], [[1.0]], [[1.0]]))
    with pytest.raises(SymilcValueError, match="^system: is discrete-time"):
        symilc.Plant.from_control(ct.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], dt=0.1))


def test_a_model_based_law_pickles_for_a_study(gain_plant):
    """A study ships its law to the workers: the compiled trial derivatives inside a model-based law pickle as
    their library's path, and the unpickled law updates exactly as the original."""
    import pickle

    law = symilc.NormOptimalLaw(gain_plant, R=1e-6)
    with ca.global_pickle_context():
        payload = pickle.dumps(law)
    with ca.global_unpickle_context():
        copy = pickle.loads(payload)
    y = symilc.simulate(gain_plant, gain_plant.u0).y
    for a, b in zip(law.update(gain_plant.u0, y, gain_plant.x0), copy.update(gain_plant.u0, y, gain_plant.x0)):
        assert np.array_equal(a, b)


def test_a_parameter_and_a_known_input_cannot_share_a_name():
    """Both are symbols of f and g and names in files: either order is refused, naming the field and the other use."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1)
    plant.known_input("r")
    with pytest.raises(SymilcValueError, match="^parameter name: 'r' is already used, as a known input's name"):
        plant.parameter("r", nominal=1.0)
    other = symilc.Plant(states=1, inputs=1, outputs=1)
    other.parameter("k", nominal=1.0)
    with pytest.raises(SymilcValueError, match="^known input name: 'k' is already used, as a parameter's name"):
        other.known_input("k")
    with pytest.raises(SymilcValueError, match="^parameter name: 't' is already used, as the plant's symbol plant.t"):
        other.parameter("t", nominal=1.0)
