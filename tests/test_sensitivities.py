"""Lifted sensitivities J v, J^T w against independent references: finite differences of the simulator,
the exact linear case (y is affine in (u, x0)), the adjoint identity, and symilc.simulate_jacobian."""

import importlib.util

import casadi as ca
import numpy as np
import pytest

import symilc
import symilc.models
from symilc.sensitivities import linearize_trial


def load_model(name):
    spec = importlib.util.spec_from_file_location(f"model_{name}", symilc.models.FOLDER / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def small_nonlinear(horizon=1.0, sample_time=0.05):
    """A nonlinear delayed plant with x-dependent w, a parameter and a state-dependent output."""
    plant = symilc.Plant(states=2, inputs=2, outputs=2, name="small nonlinear")
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    a = plant.parameter("a", nominal=1.0, bounds=(0.5, 1.5))
    plant.set_dynamics(f=ca.vertcat(-x[0] + a * ca.sin(x_tau[1]), -2 * x[1] + ca.cos(x_tau[0]) * x[0]),
                       B=ca.blockcat([[1 + 0.2 * ca.sin(t), 0.3], [0.1, 1.0]]),
                       w=ca.vertcat(0.1 * ca.sin(x[1]), 0.05 * t))
    plant.set_output(g=ca.vertcat(x[0] + 0.3 * x[1] ** 2, ca.sin(x[1]) + x[0]), v=ca.vertcat(0.01 * t, 0.0))
    return symilc.Problem(plant, reference=ca.vertcat(ca.sin(t), t), horizon=horizon, sample_time=sample_time,
                          delay_bounds=(0.02, 0.08), delay=0.06, x0=[0.3, -0.2])


@pytest.fixture(scope="module")
def small():
    return small_nonlinear()


def point(p, seed=0):
    rng = np.random.default_rng(seed)
    return 0.5 * rng.standard_normal((p.N + 1, p.plant.m)), p.x0 + 0.1 * rng.standard_normal(p.plant.n)


def test_jvp_matches_central_differences_of_the_simulator(small):
    u, x0 = point(small)
    lin = linearize_trial(small, u, x0, delay=0.06, params=[1.3], compile=False)
    rng = np.random.default_rng(1)
    du, dx0 = rng.standard_normal(u.shape), rng.standard_normal(2)
    h = 1e-5
    plus = symilc.simulate(small, u + h * du, x0=x0 + h * dx0, delay=0.06, params=[1.3], build="sweep").y
    minus = symilc.simulate(small, u - h * du, x0=x0 - h * dx0, delay=0.06, params=[1.3], build="sweep").y
    reference = (plus - minus) / (2 * h)
    assert np.max(np.abs(lin.jvp(du, dx0) - reference)) <= 1e-7 * np.max(np.abs(reference))
    assert np.array_equal(lin.y, symilc.simulate(small, u, x0=x0, delay=0.06, params=[1.3], build="sweep").y)


def test_vjp_is_the_adjoint_of_jvp_batched(small):
    u, x0 = point(small, 2)
    lin = linearize_trial(small, u, x0, delay=0.03, compile=False)
    rng = np.random.default_rng(3)
    K = 5
    du, dx0, dy = rng.standard_normal((K,) + u.shape), rng.standard_normal((K, 2)), rng.standard_normal((K,) + lin.y.shape)
    Jv = lin.jvp(du, dx0)
    gu, gx = lin.vjp(dy)
    lhs = np.einsum("kij,kij->k", Jv, dy)
    rhs = np.einsum("kij,kij->k", gu, du) + np.einsum("kj,kj->k", gx, dx0)
    assert np.allclose(lhs, rhs, rtol=1e-12, atol=1e-12)
    assert np.allclose(lin.jvp(du[2], dx0[2]), Jv[2], rtol=0, atol=1e-14)   # batch == one at a time
    assert np.allclose(lin.vjp(dy[4])[0], gu[4], rtol=0, atol=1e-14)


def test_dense_matches_simulate_jacobian_and_the_operator(small):
    u, x0 = point(small, 4)
    lin = linearize_trial(small, u, x0, delay=0.05, compile=False)
    dy_du, dy_dx0 = lin.dense()
    J_u, J_x0 = symilc.simulate_jacobian(small, u, x0=x0, delay=0.05)
    count, m, r = lin.shape
    scale = np.max(np.abs(dy_du))
    assert np.max(np.abs(dy_du - J_u.reshape(count * r, count * m))) <= 1e-8 * scale
    assert np.max(np.abs(dy_dx0 - J_x0.reshape(count * r, 2))) <= 1e-8 * scale
    op = lin.operator(include_x0=True)
    v = np.random.default_rng(5).standard_normal(op.shape[1])
    assert np.allclose(op @ v, np.hstack([dy_du, dy_dx0]) @ v, rtol=0, atol=1e-12 * scale)
    w = np.random.default_rng(6).standard_normal(op.shape[0])
    assert np.allclose(op.T @ w, np.hstack([dy_du, dy_dx0]).T @ w, rtol=0, atol=1e-12 * scale)


def test_linear_plant_is_exact_and_causal_compiled():
    """y is affine in (u, x0): y(u + du) - y(u) = J du to rounding, whatever du's size; J_u is block-lower-triangular."""
    p = load_model("linear_delay").problem()
    u, x0 = point(p, 7)
    lin = linearize_trial(p, u, x0, delay=0.045)
    du, dx0 = 3.0 * np.random.default_rng(8).standard_normal(u.shape), np.array([1.0, -2.0])
    moved = symilc.simulate(p, u + du, x0=x0 + dx0, delay=0.045, build="sweep").y
    assert np.max(np.abs(lin.y + lin.jvp(du, dx0) - moved)) <= 1e-11 * np.max(np.abs(moved))
    dy_du, _ = lin.dense()
    count, m, r = lin.shape
    blocks = dy_du.reshape(count, r, count, m)
    upper = max(np.max(np.abs(blocks[i, :, i:, :])) for i in range(count))   # y_i does not see u_j, j >= i
    assert upper == 0.0


def test_bad_input_names_the_field(small):
    lin = linearize_trial(small, compile=False)
    with pytest.raises(symilc.SymilcValueError, match="du"):
        lin.jvp(np.zeros((3, 2)))
    with pytest.raises(symilc.SymilcValueError, match="dx0"):
        lin.jvp(np.zeros((small.N + 1, 2)), np.zeros(3))
    with pytest.raises(symilc.SymilcValueError, match="dy"):
        lin.vjp(np.full((small.N + 1, 2), np.nan))
    with pytest.raises(symilc.SymilcValueError, match="delay"):
        linearize_trial(small, delay=0.5, compile=False)
    with pytest.raises(symilc.SymilcValueError, match="hold"):
        linearize_trial(small, hold="cubic", compile=False)
    with pytest.raises(symilc.SymilcTypeError, match="problem"):
        linearize_trial("wellposed_example")
    bounded = small_nonlinear()
    bounded = bounded.replace(plant=bounded.plant.replace(state_bound=[1e-3, 1e-3]))
    with pytest.raises(symilc.SymilcValueError, match="linearization point failed"):
        linearize_trial(bounded, compile=False)
