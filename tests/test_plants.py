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
