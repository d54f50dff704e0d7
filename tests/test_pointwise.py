"""symilc.pointwise.evaluate against CasADi's own map call, on per-point and shared arguments of every shape."""

import casadi as ca
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from symilc import pointwise


def function():
    t, x, P = ca.SX.sym("t"), ca.SX.sym("x", 2), ca.SX.sym("P", 2, 3)
    return ca.Function("f", [t, x, P], [ca.sin(t) * x + P[:, 0], ca.vertcat(x.T @ P, t * P), ca.exp(-t) * x[0]])


@given(st.integers(1, 5000), st.integers(0, 2 ** 31), st.booleans(), st.booleans())
def test_evaluate_equals_the_map_call(K, seed, shared_x, shared_p):
    fun = function()
    rng = np.random.default_rng(seed)
    t = rng.standard_normal(K)                                   # a 1-D array for a scalar input
    x = rng.standard_normal(2) if shared_x else rng.standard_normal((2, K))
    P = rng.standard_normal((2, 3)) if shared_p else rng.standard_normal((2, 3 * K))
    expected = [np.asarray(a) for a in fun.map(K)(t, x, P)]
    got = pointwise.evaluate(fun, K, t, x, P)
    assert len(got) == 3
    for a, b in zip(got, expected, strict=True):
        assert a.shape == b.shape and np.array_equal(a, b)


def test_evaluate_takes_dm_and_numbers_and_works_across_chunks():
    fun = function()
    K = 2 * pointwise.CHUNK + 7
    t = np.linspace(0.0, 1.0, K)
    got = pointwise.evaluate(fun, K, t, ca.DM([1.0, 2.0]), np.ones((2, 3)))
    expected = fun.map(K)(t, ca.DM([1.0, 2.0]), np.ones((2, 3)))
    assert all(np.array_equal(a, np.asarray(b)) for a, b in zip(got, expected, strict=True))
