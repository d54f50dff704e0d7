"""Assumptions 2-4: sup estimates from below, growth flags and the A3 checks."""


import numpy as np
import pytest

import symilc
from symilc.bounds import plant_bounds
from symilc.desired import desired_trajectory
from symilc.errors import SymilcValueError
from symilc.problem import load_model_module


def load(name):
    problem = symilc.load_problem(name)
    return problem, desired_trajectory(problem)


def test_linear_plant_constants_are_exact():
    lin = load_model_module("linear_delay")
    problem, desired = load("linear_delay")
    b = plant_bounds(problem, desired, samples=400)
    assert b["k_f1"].value == pytest.approx(np.linalg.norm(lin.A, 2), rel=1e-9)
    assert b["k_f2"].value == pytest.approx(1.2 * np.linalg.norm(lin.A_D, 2), rel=1e-9)   # worst vertex a = 1.2
    assert b["k_f2"].where["params"] == [1.2]
    assert b["b_B"].value == pytest.approx(np.linalg.norm(lin.B, 2), rel=1e-12)
    assert b["k_g"].value == pytest.approx(1.0) and b["k_gx"].value == 0.0 and b["k_gt"].value == 0.0
    assert b.sigma_min == pytest.approx(np.linalg.svd(lin.B, compute_uv=False)[-1], rel=1e-12)
    assert b.itilde_deviation < 1e-12
    assert b["b_f"].unbounded and not b["k_f1"].unbounded      # a linear drift has no global bound


def test_wellposed_versus_stable_variant():
    problem, desired = load("wellposed_example")
    b = plant_bounds(problem, desired, samples=400)
    assert not b["b_gx"].unbounded and b["b_gx"].value <= np.linalg.norm([[2, 1], [0.5, 1]], 2) + 1e-9
    assert b["k_gx"].value == pytest.approx(1.0, abs=1e-6)         # |d sin / dx| reaches 1
    assert b["b_w"].value == pytest.approx(np.hypot(0.4, 0.6), rel=1e-9)
    assert b["b_v"].value == pytest.approx(0.1 * np.pi * np.hypot(0.1, 0.2), rel=1e-6)
    assert b.sigma_min > 0.5
    problem, desired = load("stable_variant")
    s = plant_bounds(problem, desired, samples=400)
    assert s["b_gx"].unbounded and s["k_gx"].unbounded           # g_x of the paper's g grows with |x|


def test_user_box_and_errors():
    problem, desired = load("stable_variant")
    small = plant_bounds(problem, box=[[-1, 1], [-1, 1]], samples=400)
    large = plant_bounds(problem, box=[[-20, 20], [-50, 50]], samples=400)
    assert small["b_gx"].value < large["b_gx"].value <= 2 * 50 + 1e-9 + 2 * 20
    assert small.domain.startswith("box")
    with pytest.raises(SymilcValueError, match="^box: "):
        plant_bounds(problem, box=[[1, -1], [0, 1]])
    with pytest.raises(SymilcValueError, match="^desired: "):
        plant_bounds(problem)
    with pytest.raises(SymilcValueError, match="^radius: "):
        plant_bounds(problem, desired, radius=0)


def test_non_finite_samples_are_skipped_and_the_state_bound_is_kept():
    """h' = -sqrt(h) + u around h_d = 0.3: a unit tube reaches h < 0 where f is NaN; those samples are counted
    and skipped. With the state bound |h| <= 0.5 the tube stays below it: sup |f_x| = 1 / (2 sqrt(h)) is then
    taken on (0, 0.5] only, and sup |f| <= sqrt(0.5)."""
    import casadi as ca
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="tank")
    plant.set_dynamics(f=-ca.sqrt(plant.x[0]), B=ca.DM([[1.0]]))
    plant.set_output(g=plant.x)
    h_d = 0.3 + 0.1 * ca.sin(plant.t)
    problem = symilc.Problem(plant, reference=h_d, horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.05),
                             desired_state=h_d, x0=[0.3])
    desired = desired_trajectory(problem)
    b = plant_bounds(problem, desired, samples=400)
    assert b.skipped > 0 and b.evaluated > b.skipped and np.isfinite(b["b_f"].value)
    assert b["b_f"].value <= np.sqrt(1.4) + 1e-9
    bounded = plant_bounds(problem.replace(plant=plant.replace(state_bound=0.5)), desired, samples=400)
    assert bounded["b_f"].value <= np.sqrt(0.5) + 1e-9 and "state bound" in bounded.domain


def test_a_derivative_singular_at_the_domains_edge_has_no_global_bound():
    """h' = -sqrt(h) + u: f_x = -1 / (2 sqrt(h)) has no bound as h -> 0+, inside the tube, however the tube is sized.
    k_f1 is flagged (its values grow by sqrt(2) each time the distance to h = 0 halves), b_f = sup sqrt(h) is not:
    it shrinks toward the edge. The plant x' = -x (no edge) flags nothing."""
    import casadi as ca

    def tank(f):
        plant = symilc.Plant(states=1, inputs=1, outputs=1, name="tank")
        plant.set_dynamics(f=f(plant.x[0]), B=ca.DM([[1.0]]))
        plant.set_output(g=plant.x)
        h_d = 0.3 + 0.1 * ca.sin(plant.t)
        problem = symilc.Problem(plant, reference=h_d, horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.05),
                                 desired_state=h_d, x0=[0.3])
        return plant_bounds(problem, desired_trajectory(problem), samples=400)

    b = tank(lambda h: -ca.sqrt(h))
    assert b["k_f1"].unbounded and b["k_f1"].edge is not None
    values = np.array(b["k_f1"].edge["values"])
    np.testing.assert_allclose(values[1:] / values[:-1], np.sqrt(2), rtol=0.05)
    assert abs(b["k_f1"].edge["x"][0]) < 1e-9 and b["b_f"].edge is None
    linear = tank(lambda h: -h)
    assert not any(linear[name].edge for name in linear.bounds)


def test_rank_deficient_B_is_an_assumption_3_error():
    import casadi as ca

    from symilc.bounds import require_full_rank
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="rank-deficient B")
    plant.set_dynamics(f=-plant.x, B=ca.vertcat(ca.horzcat(1, plant.t), ca.horzcat(0.5, 0.5 * plant.t)))
    plant.set_output(g=plant.x)
    problem = symilc.Problem(plant, reference=ca.vertcat(plant.t, plant.t), horizon=1.0, sample_time=0.1,
                             delay_bounds=(0.0, 0.05))
    with pytest.raises(SymilcValueError, match=r"^plant.B: B\(t\) loses column rank .*Assumption 3"):
        require_full_rank(problem)
