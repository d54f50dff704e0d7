"""Learning laws (5)+(6), D- and P-type; the ILC loop on the simulator; the paper's headline facts."""

import casadi as ca
import numpy as np
import pytest

import symilc
from symilc import DTypeLaw, PaperLaw, PTypeLaw, SymilcValueError
from symilc.laws import shift_matrix


def first_order(x0=0.0, delay_bounds=(0.0, 0.0), horizon=2.0, sample_time=0.05):
    """x' = -x + u, y = x, y_d = sin(2t) + 0.5 t (so e(0) = -x0)."""
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name="first order")
    plant.set_dynamics(f=-plant.x, B=1.0)
    plant.set_output(g=plant.x)
    t = plant.t
    return symilc.Problem(plant, reference=ca.sin(2 * t) + 0.5 * t, horizon=horizon, sample_time=sample_time,
                          delay_bounds=delay_bounds, delay=delay_bounds[0], x0=[x0])


# --- the laws on known sequences (no simulator) ------------------------------------------------------------
def test_dtype_update_equals_closed_form():
    p = first_order(x0=0.3)
    law = DTypeLaw(p, [[0.7]])
    rng = np.random.default_rng(1)
    u, y = rng.normal(size=(2, p.N + 1, 1))
    e = p.reference_samples() - y
    u_next, x0_next = law.update(u, y, [0.3])
    want = u.copy()
    want[:-1] += 0.7 * (e[1:] - e[:-1]) / p.sample_time
    want[-1] += 0.7 * (e[-1] - e[-2]) / p.sample_time  # past T: the last located derivative is held
    np.testing.assert_allclose(u_next, want, rtol=0, atol=1e-12)
    assert x0_next[0] == 0.3  # the classic law keeps a fixed reset


def test_faithful_scheme_at_zero_shifts_is_exactly_the_classic_dtype_law():
    p = symilc.load_problem("models/wellposed_example.py")
    p0 = symilc.Problem(p.plant, p.reference, p.horizon, p.sample_time, (0.0, 0.0), 0.0, p.x0,
                        desired_state=p.desired_state)
    L = np.array([[0.3, -0.1], [0.05, 0.4]])
    paper = PaperLaw(p0, L, initial_state=False)
    classic = DTypeLaw(p0, 2 * L)
    rng = np.random.default_rng(2)
    u, y = rng.normal(size=(2, p.N + 1, 2))
    a, b = paper.update(u, y, p.x0)[0], classic.update(u, y, p.x0)[0]
    assert np.array_equal(a, b)


def test_paper_law_closed_form_with_shifts_and_initial_state():
    """(5) with the shifts located by linear interpolation between the midpoint derivatives; (6) with Itilde = I."""
    p = first_order(delay_bounds=(0.02, 0.07))
    law = PaperLaw(p, [[0.5]])
    rng = np.random.default_rng(3)
    u, y = rng.normal(size=(2, p.N + 1, 1))
    e = (p.reference_samples() - y)[:, 0]
    d = np.diff(e) / p.sample_time
    mid = p.timepts[:-1] + p.sample_time / 2
    s = p.timepts + p.sample_time / 2
    want = u[:, 0] + 0.5 * (np.interp(s + 0.02, mid, d) + np.interp(s + 0.07, mid, d))
    u_next, x0_next = law.update(u, y, [0.0])
    np.testing.assert_allclose(u_next[:, 0], want, atol=1e-10)
    assert x0_next[0] == pytest.approx(0.5 * e[0])


def test_central_differences_and_ptype():
    p = first_order()
    rng = np.random.default_rng(4)
    u, y = rng.normal(size=(2, p.N + 1, 1))
    e = (p.reference_samples() - y)[:, 0]
    central = PaperLaw(p, [[0.5]], derivative="central", initial_state=False).update(u, y, [0.0])[0][:, 0]
    np.testing.assert_allclose(central[1:-1], u[1:-1, 0] + 2 * 0.5 * (e[2:] - e[:-2]) / (2 * p.sample_time), atol=1e-10)
    ptype = PTypeLaw(p, [[0.5]]).update(u, y, [0.0])[0][:, 0]
    np.testing.assert_allclose(ptype, u[:, 0] + 0.5 * np.append(e[1:], e[-1]), atol=1e-12)


def test_update_is_affine_and_batched_and_lifted():
    p = symilc.load_problem("models/linear_delay.py")
    law = PaperLaw(p, q_filter=15.0)
    rng = np.random.default_rng(5)
    u, y = rng.normal(size=(2, 3, p.N + 1, 2))
    x0 = rng.normal(size=(3, 2))
    un, xn = law.update(u, y, x0)
    for j in range(3):
        a, b = law.update(u[j], y[j], x0[j])
        np.testing.assert_allclose(un[j], a, atol=1e-12)
        np.testing.assert_allclose(xn[j], b, atol=1e-14)
    Pu, Pe = law.lifted()
    e = p.reference_samples() - y[0]
    np.testing.assert_allclose(Pu @ u[0].ravel() + Pe @ e.ravel(), un[0].ravel(), atol=1e-10)


def test_shift_matrix_interpolates_and_holds():
    W = shift_matrix(4, 5, 0.25)
    v = np.array([0.0, 1.0, 4.0, 9.0])
    np.testing.assert_allclose(W @ v, [0.25, 1.75, 5.25, 9.0, 9.0])


def test_law_bad_input():
    p = first_order()
    with pytest.raises(SymilcValueError, match="^gain: "):
        PaperLaw(p, np.eye(2))
    with pytest.raises(SymilcValueError, match="^law: "):
        symilc.make_law("pid", p, [[1.0]])
    law = DTypeLaw(p, [[1.0]])
    with pytest.raises(SymilcValueError, match="^y_k: "):
        law.update(np.zeros((p.N + 1, 1)), np.zeros((p.N, 1)), [0.0])
    with pytest.raises(SymilcValueError, match="^iterations: "):
        symilc.learn(p, law, iterations=-3)
    with pytest.raises(SymilcValueError, match="^delay: "):
        symilc.learn(p, law, iterations=3, delay=0.5)
