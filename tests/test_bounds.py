"""Assumptions 2-4: sup estimates from below, growth flags and the A3 checks."""


import numpy as np
import pytest

import symilc
from symilc.bounds import plant_bounds
from symilc.desired import desired_trajectory
from symilc.errors import SymilcValueError


def load(name):
    problem = symilc.load_problem(name)
    return problem, desired_trajectory(problem)


def test_linear_plant_constants_are_exact():
    import symilc.models.linear_delay as lin  # noqa: PLC0415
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
