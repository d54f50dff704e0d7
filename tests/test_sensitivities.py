"""Lifted sensitivities J v, J^T w against independent references: finite differences of the simulator's
fixed build (the build J is taken of), the exact linear case (y is affine in (u, x0); J against a
matrix-exponential method-of-steps reference), the adjoint identity, and symilc.simulate_jacobian.
Both the compiled tangent/adjoint loops and CasADi's VM (compile=False)."""


import casadi as ca
import numpy as np
import pytest

import symilc
from symilc.problem import load_model_module
from symilc.sensitivities import linearize_trial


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


@pytest.mark.parametrize("compile", [True, False])
@pytest.mark.parametrize("delay", [0.02, 0.06, 0.08])   # dT = 0.05: within one interval and beyond it
def test_jvp_and_vjp_match_central_differences_of_the_simulator(small, delay, compile):
    """w depends on x, the output on x nonlinearly, p is off nominal; J of the fixed build at that delay."""
    u, x0 = point(small)
    lin = linearize_trial(small, u, x0, delay=delay, params=[1.3], compile=compile)
    assert lin.derivatives.compiled == compile
    rng = np.random.default_rng(1)
    du, dx0 = rng.standard_normal(u.shape), rng.standard_normal(2)
    h = 1e-5

    def y(v, z):
        return symilc.simulate(small, v, x0=z, delay=delay, params=[1.3], build="fixed").y

    reference = (y(u + h * du, x0 + h * dx0) - y(u - h * du, x0 - h * dx0)) / (2 * h)
    assert np.max(np.abs(lin.jvp(du, dx0) - reference)) <= 1e-7 * np.max(np.abs(reference))
    assert np.array_equal(lin.y, y(u, x0))
    # one entry of J^T w by differences along an input sample and along x0
    dy = rng.standard_normal(lin.y.shape)
    gu, gx = lin.vjp(dy)
    e = np.zeros(u.shape)
    e[7, 1] = 1.0
    along_u = np.sum(dy * (y(u + h * e, x0) - y(u - h * e, x0))) / (2 * h)
    along_x0 = np.sum(dy * (y(u, x0 + [h, 0]) - y(u, x0 - [h, 0]))) / (2 * h)
    assert gu[7, 1] == pytest.approx(along_u, rel=1e-7, abs=1e-9)
    assert gx[0] == pytest.approx(along_x0, rel=1e-7, abs=1e-9)


def test_compiled_loops_equal_the_vm(small):
    """The C tangent/adjoint loops and CasADi's forward/reverse mode of the whole fixed trial: same numbers."""
    u, x0 = point(small, 9)
    compiled = linearize_trial(small, u, x0, delay=0.07, compile=True)
    vm = linearize_trial(small, u, x0, delay=0.07, compile=False)
    rng = np.random.default_rng(10)
    du, dy = rng.standard_normal((3,) + u.shape), rng.standard_normal((3,) + compiled.y.shape)
    scale = np.max(np.abs(vm.jvp(du)))
    assert np.max(np.abs(compiled.jvp(du) - vm.jvp(du))) <= 1e-13 * scale
    for a, b in zip(compiled.vjp(dy), vm.vjp(dy)):
        assert np.max(np.abs(a - b)) <= 1e-13 * np.max(np.abs(b))


@pytest.mark.parametrize("compile", [True, False])
def test_vjp_is_the_adjoint_of_jvp_batched(small, compile):
    u, x0 = point(small, 2)
    lin = linearize_trial(small, u, x0, delay=0.03, compile=compile)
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
    lin = linearize_trial(small, u, x0, delay=0.05)
    dy_du, dy_dx0 = lin.dense()
    J_u, J_x0 = symilc.simulate_jacobian(small, u, x0=x0, delay=0.05, build="fixed")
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
    p = load_model_module("linear_delay").problem()
    u, x0 = point(p, 7)
    lin = linearize_trial(p, u, x0, delay=0.045)
    du, dx0 = 3.0 * np.random.default_rng(8).standard_normal(u.shape), np.array([1.0, -2.0])
    moved = symilc.simulate(p, u + du, x0=x0 + dx0, delay=0.045, build="fixed").y
    assert np.max(np.abs(lin.y + lin.jvp(du, dx0) - moved)) <= 1e-11 * np.max(np.abs(moved))
    dy_du, _ = lin.dense()
    count, m, r = lin.shape
    blocks = dy_du.reshape(count, r, count, m)
    upper = max(np.max(np.abs(blocks[i, :, i:, :])) for i in range(count))   # y_i does not see u_j, j >= i
    assert upper == 0.0


@pytest.mark.parametrize("delay", [0.037, 0.05, 0.09])
def test_dense_of_the_linear_plant_against_a_matrix_exponential_reference(delay):
    """The linear delay plant at tau below, at and above dT = 0.05: dense() against the method of steps with
    matrix exponentials (tests/test_lifted.py), which knows nothing of RK4 or Hermite lookups."""
    from test_lifted import delay_reference
    model = load_model_module("linear_delay")
    p = model.problem(delay_bounds=(0.02, 0.1), delay=delay, horizon=0.4)
    lin = linearize_trial(p, *point(p, 11), delay=delay)
    dy_du, dy_dx0 = lin.dense()
    Gx, Gu = delay_reference(model.A, model.A_D, model.B, model.C, 2, p.N, 2, p.sample_time, delay, p.horizon)
    assert np.max(np.abs(dy_du - Gu)) <= 1e-8 * np.max(np.abs(Gu))
    assert np.max(np.abs(dy_dx0 - Gx)) <= 1e-8 * np.max(np.abs(Gx))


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
