"""First-order-held known inputs (``Plant.known_input(..., hold="foh")``): between samples r(t) is the straight line
from r_i to r_{i+1}. Held against scipy's lsim (whose default linear interpolation of the input is a first-order
hold) on a scalar LTI plant, against solve_ivp by the method of steps on a nonlinear delay plant, through the
trial's derivatives, learn and verify from the command line, python-control's bridge, the trial files and the
report's plant section."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.signal as signal
from delay_reference import solve_delay_reference

import symilc
from symilc.cli import main
from symilc.errors import SymilcValueError
from symilc.sensitivities import linearize_trial
from symilc.simulation import exact_flow

A = -2.0   # the scalar plant's pole


def _scalar(delay_bounds, delay, hold="foh") -> symilc.Problem:
    """x' = A x + c x(t - tau) + u + r with c = 0 in [0, 0]: x(t - tau) in f keeps the RK4 builds (delay bounds
    > 0), bounds (0, 0) make the trial the exact flow; y = x; r(t) = sin 3t + t/2 sampled, first-order-held."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="scalar foh")
    r = plant.known_input("r", hold=hold)
    c = plant.parameter("c", 0.0, (0.0, 0.0))
    plant.set_dynamics(f=A * plant.x + c * plant.x_tau + r, B=1)
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.05, delay_bounds=delay_bounds, delay=delay,
                          x0=[0.3], known_inputs={"r": ca.sin(3 * plant.t) + 0.5 * plant.t})


def _lsim(problem, u, r_interp: bool) -> np.ndarray:
    """y of x' = A x + u + r at the sample times by scipy's lsim: u held, r linear (interp=True) or held."""
    t = problem.timepts
    one = signal.lti([[A]], [[1.0]], [[1.0]], [[0.0]])
    _, y_u, _ = signal.lsim(one, u[:, 0], t, X0=[0.0], interp=False)
    _, y_r, _ = signal.lsim(one, problem.known[:, 0], t, X0=[0.3], interp=r_interp)
    return y_u + y_r


def test_foh_scalar_lti_against_lsim_in_both_builds_and_the_exact_flow():
    rk4, exact = _scalar((0.02, 0.08), 0.05), _scalar((0.0, 0.0), 0.0)
    assert not exact_flow(rk4) and exact_flow(exact)
    u = np.cos(2 * rk4.timepts).reshape(-1, 1)
    reference = _lsim(rk4, u, r_interp=True)
    for build in ("fixed", "sweep"):
        assert np.max(np.abs(symilc.simulate(rk4, u, build=build, substeps=20).y[:, 0] - reference)) <= 1e-9
    flow = symilc.simulate(exact, u)
    assert flow.steps.method == "exact" and np.max(np.abs(flow.y[:, 0] - reference)) <= 1e-9
    batch = symilc.simulate_batch(exact, np.stack([u, -u]))
    assert np.max(np.abs(batch[0].y[:, 0] - reference)) <= 1e-9
    # the held r is another signal: the two holds differ by far more than the tolerance, and zoh is lsim's held r
    held = _scalar((0.02, 0.08), 0.05, hold="zoh")
    assert np.max(np.abs(_lsim(held, u, r_interp=False) - reference)) > 1e-3
    assert np.max(np.abs(symilc.simulate(held, u, substeps=20).y[:, 0] - _lsim(held, u, r_interp=False))) <= 1e-9


def test_the_hold_is_part_of_the_trial_key():
    """A held and a first-order-held r with the same f compile different trials (only the second reads the ramp):
    the held one's library, built first, is never loaded for the other."""
    from symilc.simulation import trial_key

    held, foh = _scalar((0.02, 0.08), 0.05, hold="zoh"), _scalar((0.02, 0.08), 0.05)
    for delay in (None, 0.05):
        assert trial_key(held, 7, delay) != trial_key(foh, 7, delay)
    u = np.sin(3 * foh.timepts).reshape(-1, 1)
    for build in ("fixed", "sweep"):
        symilc.simulate(held, u, build=build, substeps=7)
        assert np.max(np.abs(symilc.simulate(foh, u, build=build, substeps=7).y[:, 0] - _lsim(foh, u, True))) <= 1e-9


def _nonlinear() -> symilc.Problem:
    """x1' = -x1 + 0.5 sin x2(t - tau) + u + 2 r + d, x2' = -2 x2 + 0.3 x1^2 - r; y = x1 + 0.5 r; r foh, d held."""
    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="foh delay")
    r = plant.known_input("r", hold="foh")
    d = plant.known_input("d")
    x, xt, t = plant.x, plant.x_tau, plant.t
    plant.set_dynamics(f=ca.vertcat(-x[0] + 0.5 * ca.sin(xt[1]) + 2 * r + d, -2 * x[1] + 0.3 * x[0] ** 2 - r),
                       B=ca.vertcat(1, 0))
    plant.set_output(g=x[0] + 0.5 * r)
    return symilc.Problem(plant, reference=ca.sin(t), horizon=1.0, sample_time=0.05, delay_bounds=(0.02, 0.08),
                          delay=0.037, x0=[0.2, -0.1], known_inputs={"r": ca.sin(4 * t) + t, "d": ca.cos(3 * t)})


def _nonlinear_reference(problem, u) -> np.ndarray:
    """x at the sample times by solve_ivp (method of steps, DOP853 at 1e-13): u and d held, r interpolated linearly
    between its samples by numpy inside the right-hand side."""
    times, r = problem.timepts, problem.known[:, 0]

    def rhs(s, z, z_tau, held):
        r_s = np.interp(s, times, r)
        return np.array([-z[0] + 0.5 * np.sin(z_tau[1]) + held[0] + 2 * r_s + held[1], -2 * z[1] + 0.3 * z[0] ** 2 - r_s])

    return solve_delay_reference(rhs, problem.x0, np.column_stack([u, problem.known[:, 1]]), times, problem.delay)


def test_foh_nonlinear_delay_plant_against_solve_ivp():
    p = _nonlinear()
    assert p.plant.known_holds == ("foh", "zoh")
    u = np.sin(5 * p.timepts).reshape(-1, 1)
    x = _nonlinear_reference(p, u)
    y = x[:, 0] + 0.5 * p.known[:, 0]
    for build in ("fixed", "sweep"):
        run = symilc.simulate(p, u, build=build)
        assert run.success and np.max(np.abs(run.x - x)) <= 1e-8 and np.max(np.abs(run.y[:, 0] - y)) <= 1e-8
    implicit = symilc.simulate(p, u, steps=symilc.StepPolicy(method="implicit"))
    assert implicit.steps.implicit and np.max(np.abs(implicit.x - x)) <= 1e-8
    batch = symilc.simulate_batch(p, np.stack([u, 0.5 * u]), build="sweep")
    assert np.max(np.abs(batch[0].x - x)) <= 1e-8


def test_foh_trial_derivatives_match_differences_of_the_trial():
    """J v of the compiled tangent loop and of CasADi's VM against central differences of the simulated trial, and
    the adjoint against the tangent: the linearization point's trajectory carries the ramp (the plant is
    nonlinear, so a derivative that missed it would be taken along another trajectory)."""
    p = _nonlinear()
    u = np.sin(5 * p.timepts).reshape(-1, 1)
    du = np.cos(7 * p.timepts).reshape(-1, 1)
    h = 1e-6
    plus, minus = (symilc.simulate(p, u + s * h * du, build="fixed").y for s in (1, -1))
    differences = (plus - minus) / (2 * h)
    dy = np.sin(3 * p.timepts).reshape(-1, 1)
    for compile in (True, False):
        lin = linearize_trial(p, u, compile=compile)
        assert np.max(np.abs(lin.jvp(du) - differences)) <= 1e-8
        assert abs(np.sum(lin.vjp(dy)[0] * du) - np.sum(dy * lin.jvp(du))) <= 1e-12


FOH_MODEL = """import casadi as ca
import symilc


def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="foh reference"{discrete})
    r = plant.known_input("r", hold={hold!r})
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    a = plant.parameter("a", nominal=1.0, bounds=(0.8, 1.2))
    plant.set_dynamics(f=-a * x + 0.1 * x_tau + 2 * r, B=1.0)
    plant.set_output(g=x)
    return symilc.Problem(plant, reference=ca.sin(t), horizon=1.0, sample_time=0.05, delay_bounds=(0.01, 0.02),
                          delay=0.015, x0=[0.0], gain=0.5, known_inputs={{"r": 1 + ca.sin(4 * t)}})
"""


def test_learn_and_verify_a_foh_reference_from_the_command_line(tmp_path, capsys):
    """verify exits 0, learn meets its tolerance (exit 0), and the learned u, applied with the foh r to an independent
    solve_ivp of the plant, tracks y_d: the loop learned around the straight-line r, which it never changed (a u
    learned around a held r misses y_d there by far more than the tolerance)."""
    model = tmp_path / "foh_model.py"
    model.write_text(FOH_MODEL.format(discrete="", hold="foh"))
    assert main(["verify", str(model), "-q"]) == 0
    saved = tmp_path / "run.npz"
    assert main(["learn", str(model), "-q", "--iterations", "30", "--save", str(saved)]) == 0
    capsys.readouterr()
    problem = symilc.load_problem(model)
    with np.load(saved) as run:
        u = run["u"][-1]
    times, r = problem.timepts, problem.known[:, 0]
    assert np.array_equal(r, 1 + np.sin(4 * times))   # the task's r, as declared

    def rhs(s, x, x_tau, held, interp=True):
        r_s = np.interp(s, times, r) if interp else r[min(int(s / 0.05 + 1e-9), times.size - 2)]
        return -x + 0.1 * x_tau + held + 2 * r_s

    y = solve_delay_reference(rhs, [0.0], u, times, 0.015)[:, 0]
    assert np.max(np.abs(y - np.sin(times))) <= 1e-6
    staircase = solve_delay_reference(lambda s, x, xt, v: rhs(s, x, xt, v, interp=False), [0.0], u, times, 0.015)
    assert np.max(np.abs(staircase[:, 0] - np.sin(times))) > 1e-2


@pytest.mark.parametrize(("discrete", "hold", "message"), [
    ("", "cubic", "known input 'r' hold: is 'cubic'; use 'zoh' (held between samples) or 'foh'"),
    (", discrete=True", "foh", "known input 'r' hold: is 'foh' on a discrete-time plant; use hold='zoh'"),
])
def test_bad_holds_are_one_line_and_exit_2(tmp_path, capsys, discrete, hold, message):
    model = tmp_path / "bad_hold.py"
    model.write_text(FOH_MODEL.format(discrete=discrete, hold=hold))
    assert main(["verify", str(model)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    with pytest.raises(SymilcValueError, match="^known input 'r' hold: "):
        symilc.Plant(1, 1, 1, discrete=bool(discrete)).known_input("r", hold=hold)


def test_trial_files_record_the_hold(tmp_path):
    from symilc.experiment import read_trial, write_trial

    p = _nonlinear()
    csv = write_trial(tmp_path / "trial_1.csv", p, p.u0, p.x0)
    lines = csv.read_text().splitlines()
    assert lines[1] == "# known hold: r=foh, d=zoh" and lines[2] == "t,u1,r,d,y1"
    assert read_trial(csv, p, need_y=False).u.shape == (p.N + 1, 1)
    npz = write_trial(tmp_path / "trial_1.npz", p, p.u0, p.x0)
    with np.load(npz) as data:
        assert data["known_hold"].tolist() == ["foh", "zoh"] and data["known"].shape == (p.N + 1, 2)
    assert read_trial(npz, p, need_y=False).x0.tolist() == p.x0.tolist()


def test_the_report_states_each_known_inputs_hold():
    from symilc.report import _Context, _plant_section

    rows = dict(_plant_section(_Context(_nonlinear(), None, "", None, None, [], [], None, None, {}, {}))["task"])
    assert "first-order hold" in rows["known input r"] and "zero-order hold" in rows["known input d"]


def test_from_control_takes_the_known_inputs_hold():
    """A python-control system with the reference as a foh known input against lsim (r linear between samples)."""
    control = pytest.importorskip("control")
    system = control.ss([[A]], [[1.0, 1.0]], [[1.0]], [[0.0, 0.0]], inputs=["u", "ref"], outputs=["y"])
    plant = symilc.Plant.from_control(system, known=["ref"], known_hold="foh")
    assert plant.known_holds == ("foh",) and symilc.Plant.from_control(system, known=[1]).known_holds == ("zoh",)
    assert symilc.Plant.from_control(system, known=["ref"], known_hold={1: "foh"}).known_holds == ("foh",)
    p = symilc.Problem(plant, reference=0.0, horizon=2.0, sample_time=0.05, delay_bounds=(0.0, 0.0), x0=[0.3],
                       known_inputs={"ref": ca.sin(3 * plant.t) + 0.5 * plant.t})
    u = np.cos(2 * p.timepts).reshape(-1, 1)
    assert np.max(np.abs(symilc.simulate(p, u).y[:, 0] - _lsim(p, u, r_interp=True))) <= 1e-9
    with pytest.raises(SymilcValueError, match="^known_hold: names 'u', which is not one of the known inputs"):
        symilc.Plant.from_control(system, known=["ref"], known_hold={"u": "foh"})
    with pytest.raises(SymilcValueError, match="^known input 'ref' hold: is 'cubic'"):
        symilc.Plant.from_control(system, known=["ref"], known_hold="cubic")
