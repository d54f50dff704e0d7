"""The certificate over cells of the box (``symilc.cells``) against maps built another way at random points.

The bound of each closed cell must hold at every point of the cell, not only at the grid it was computed from:
random points are checked against the linear delay plant's lifted map written with matrix exponentials (an
independent construction, ``test_lifted.delay_reference``) and, on a nonlinear plant, against the map evaluated
densely at random delays.
"""

import importlib.util
import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import symilc
from symilc.cells import box_certificate, delay_cuts
from symilc.desired import desired_trajectory, resample
from symilc.laws import make_law
from symilc.lifted import Budget
from symilc.lifted.maps import formed_map
from symilc.verification import verify

MODELS = Path(__file__).resolve().parents[1] / "models"


def linear_delay(**kwargs):
    spec = importlib.util.spec_from_file_location("linear_delay", MODELS / "linear_delay.py")
    lin = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lin)
    return lin, lin.problem(**kwargs)


def norm_of_power(M, keep, k, weight, times):
    """||W M^k W^-1||_2 on the kept coordinates, W = e^(-weight t)."""
    scale = np.exp(-weight * times)
    P = np.linalg.matrix_power(M[np.ix_(keep, keep)], k)
    return float(np.linalg.norm(scale[:, None] * P / scale[None, :], 2))


def cell_of(box, theta):
    return next(c for c in box.closed if all(a - 1e-12 <= v <= b + 1e-12 for v, a, b in zip(theta, c.lo, c.hi,
                                                                                           strict=True)))


@pytest.mark.parametrize("q_filter", [None, 10.0])
def test_cell_bounds_hold_against_an_expm_lifted_map_at_random_points(q_filter):
    """The linear delay plant (a in [0.8, 1.2], tau in [0.02, 0.05], N = 6): verify certifies the box; at 40 random
    (tau, a) the lifted map built from matrix exponentials and the law's own lifted matrices has ||M^k||_2 within
    the bound of its cell (k of that cell), and equals symilc's map there."""
    from test_lifted import delay_reference

    lin, problem = linear_delay(horizon=0.3)
    v = verify(problem, q_filter=q_filter, confirm=0, start=0)
    box = v.coverage.box
    assert v.converges is True and v.coverage.kind == "certified" and box.certified
    d = v.to_dict()["coverage"]["cells"]
    assert d["cells"] == len(box.closed) >= 1 and d["largest_bound"] == box.largest < 1
    law = make_law("paper", problem, problem.gain, **({} if q_filter is None else {"q_filter": q_filter}))
    P_u, P_e = law.lifted()
    K0 = law.x0_gain
    n, N, m = 2, problem.N, 2
    times = np.concatenate([np.zeros(n), np.repeat(problem.timepts, m)])
    desired = desired_trajectory(problem)
    rng = np.random.default_rng(7)
    worst = 0.0
    for tau, a in zip(rng.uniform(0.02, 0.05, 40), rng.uniform(0.8, 1.2, 40), strict=True):
        Gx, Gu = delay_reference(lin.A, a * lin.A_D, lin.B, lin.C, n, N, m, problem.sample_time, tau,
                                 problem.horizon)
        ref = np.block([[np.eye(n) - K0 @ Gx[:n], -K0 @ Gu[:n]], [-P_e @ Gx, P_u - P_e @ Gu]])
        cell = cell_of(box, (tau, a))
        M, fixed, silent = formed_map(problem, law, tau, resample(problem, desired, problem.timepts, tau,
                                                                  params=[a]), [a], build="sweep")
        assert np.max(np.abs(M - ref)) < 1e-7
        keep = ~(fixed | silent)
        value = norm_of_power(ref, keep, cell.k, cell.weight, times[keep])
        assert value <= cell.bound
        worst = max(worst, value / cell.bound)
    assert worst > 0.5   # the bound is not vacuous: somewhere the norm comes near it


BOUNDED_MODEL = '''
import casadi as ca
import symilc


def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="bounded, uncertain gain")
    x = plant.x
    b = plant.parameter("b", nominal=1.0, bounds=(0.8, 1.2))
    plant.set_dynamics(f=-2 * ca.tanh(x) + 0.1 * ca.sin(plant.x_tau), B=b)
    plant.set_output(g=x + 0.1 * ca.sin(x))
    x_d = 0.5 * ca.sin(plant.t)
    return symilc.Problem(plant, reference=x_d + 0.1 * ca.sin(x_d), horizon=1.0, sample_time=0.05,
                          delay_bounds=(0.02, 0.07), desired_state=x_d, x0=[0.0], gain=0.4)
'''


def test_strict_passes_with_a_box_certificate_and_the_bound_holds_at_random_points(tmp_path, capsys):
    """A bounded nonlinear plant (the paper's conditions hold) with an uncertain input gain and a delay interval
    across a sample time: ``verify --strict`` exits 0, the JSON names the cells and their largest bound, the cuts
    fall on the multiples of the sample time, and the map evaluated densely at 30 random (tau, b) stays within
    the bound of its cell."""
    from symilc.cli import main

    model = tmp_path / "bounded.py"
    model.write_text(BOUNDED_MODEL)
    assert main(["verify", str(model), "--law", "d", "--confirm", "0", "--start", "0", "--strict", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    cells = out["coverage"]["cells"]
    assert out["coverage"]["kind"] == "certified" and out["paper_conditions"]["status"] == "pass"
    assert cells["dims"] == ["tau", "b"] and cells["box"] == [[0.02, 0.07], [0.8, 1.2]]
    assert cells["root_cells"] == 2 and cells["cells"] >= 2 and 0 < cells["largest_bound"] < 1
    at = out["coverage"]["conditions_at"]   # (7), (6) at every parameter point looked at, the cells' among them
    assert {(0.8,), (1.0,), (1.2,), (1.0002,), (0.9998,)} <= {tuple(p) for p in at}
    row = next(c for c in out["checks"] if c["kind"] == "(7)")
    assert row["status"] == "pass" and f"at the {len(at)} parameter point(s)" in row["evidence"]
    problem = symilc.load_problem(str(model))
    assert delay_cuts(problem) == [0.02, 0.05, 0.07]
    law = make_law("d", problem, problem.gain)
    desired = desired_trajectory(problem)
    box = box_certificate(problem, law, desired, Budget())
    assert box.certified and box.largest == pytest.approx(cells["largest_bound"], rel=1e-6)
    times = np.concatenate([np.zeros(1), problem.timepts])
    rng = np.random.default_rng(3)
    for tau, b in zip(rng.uniform(0.02, 0.07, 30), rng.uniform(0.8, 1.2, 30), strict=True):
        cell = cell_of(box, (tau, b))
        M, fixed, silent = formed_map(problem, law, tau, resample(problem, desired, problem.timepts, tau,
                                                                  params=[b]), [b], build="sweep")
        keep = ~(fixed | silent)
        assert norm_of_power(M, keep, cell.k, cell.weight, times[keep]) <= cell.bound


def test_no_box_certificate_where_the_box_holds_a_divergent_plant():
    """uncertain_gain diverges at its vertex b = 2.5 (Q = 20 rad/s): the search says so and no cell is tried; the
    certificate alone, asked anyway, does not close, and names the cell where it stopped."""
    problem = symilc.load_problem("uncertain_gain")
    v = verify(problem, q_filter=20.0, confirm=0, start=0)
    assert v.converges is False and v.coverage.kind == "searched" and v.coverage.box is None
    law = make_law("paper", problem, problem.gain, q_filter=20.0)
    box = box_certificate(problem, law, desired_trajectory(problem), Budget())
    assert not box.certified and box.failing is not None and "b in" in box.describe()
    assert box.to_dict()["not_closed"] and box.to_dict()["not_closed"][0]["closed"] is False


def test_what_is_not_bounded_is_named():
    """A box beyond box_dims and a single point are refused, with the reason."""
    lin, problem = linear_delay(horizon=0.3)
    law = make_law("paper", problem, problem.gain)
    box = box_certificate(problem, law, desired_trajectory(problem), Budget(box_dims=1))
    assert not box.certified and "more than box_dims = 1" in box.why
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="no box")
    plant.set_dynamics(f=-plant.x + 0.2 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    point = symilc.Problem(plant, reference=ca.sin(plant.t), horizon=0.3, sample_time=0.05, delay_bounds=(0.03, 0.03),
                           desired_state=ca.sin(plant.t), x0=[0.0], gain=0.5)
    box = box_certificate(point, make_law("paper", point, point.gain), desired_trajectory(point), Budget())
    assert not box.certified and box.why == "the box is a single point"


def test_a_shipped_model_is_certified_over_its_delay_interval():
    """state_dependent_gain with the Q-filter (15 rad/s) verify names as its cure: the search converges and the cells
    certify tau in [0.04, 0.08] (cut at the sample time); the map evaluated densely at 12 random delays stays within
    its cell's bound. --strict still refuses: the paper's Assumption 2 fails (no global bound), not the box."""
    problem = symilc.load_problem("state_dependent_gain")
    v = verify(problem, q_filter=15.0, confirm=0, start=0)
    box = v.coverage.box
    assert v.converges is True and v.coverage.kind == "certified" and v.exit_code == 0
    assert box.dims == ("tau",) and box.largest < 1 and len(box.closed) >= 2
    assert v.exit_code_for(strict=True) == 1 and v.paper_conditions["status"] == "fail"
    law = make_law("paper", problem, problem.gain, q_filter=15.0)
    desired = v.results["desired"]
    times = np.concatenate([np.zeros(problem.plant.n), np.repeat(problem.timepts, problem.plant.m)])
    for tau in np.random.default_rng(5).uniform(*problem.delay_bounds, 12):
        cell = cell_of(box, (tau,))
        M, fixed, silent = formed_map(problem, law, tau, resample(problem, desired, problem.timepts, tau),
                                      build="sweep")
        keep = ~(fixed | silent)
        assert norm_of_power(M, keep, cell.k, cell.weight, times[keep]) <= cell.bound


def test_a_cell_does_not_close_on_an_estimate_its_interior_refutes():
    """The bump plant (``bump_plant``, b peaks at p = 0.62 inside [0, 1]): the cell [0.5, 1] sees b(0.5), b(0.75),
    b(1) <= 1.16 on its 3^d grid, and its estimated remainder would close it. Its interior check at the sample point
    verify ranks worst (given here as the probe p = 0.62) refutes the estimate, the cell splits, and the centre of
    [0.5, 0.75] diverges: no certificate, and the cell named holds p = 0.62, where the map formed independently of
    the cells (``formed_map``, its eigenvalues by LAPACK) has radius above 1."""
    import bump_plant

    problem = bump_plant.problem()
    law = make_law("paper", problem, problem.gain, q_filter=20.0)
    desired = desired_trajectory(problem)
    box = box_certificate(problem, law, desired, Budget(), probes=[[0.62]])
    assert not box.certified and box.refuted >= 1
    bad = box.failing
    assert box.dims == ("tau", "p") and bad.lo[1] <= 0.62 <= bad.hi[1] and "diverges" in bad.why
    assert "refuted" in box.describe() and box.to_dict()["refuted"] == box.refuted
    tau = 0.5 * (bad.lo[0] + bad.hi[0])
    M, fixed, silent = formed_map(problem, law, tau, resample(problem, desired, problem.timepts, tau, params=[0.62]),
                                  [0.62], build="sweep")
    keep = ~(fixed | silent)
    assert max(abs(np.linalg.eigvals(M[np.ix_(keep, keep)]))) > 1
    for cell in box.closed:   # every cell that closed was checked inside, and its checks stayed within its bound
        assert cell.checked == Budget().box_checks and cell.checked_max <= cell.bound
