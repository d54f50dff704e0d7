"""The lifted functions whose arguments became a ``Budget`` (or ``products=``) keep their old keywords and result
shapes behind a DeprecationWarning, and the old spelling steers the same numerics as the new one."""

import numpy as np
import pytest
from scipy.sparse.linalg import aslinearoperator

import symilc
from symilc.desired import desired_trajectory, resample
from symilc.errors import SymilcValueError
from symilc.lifted import (
    Budget,
    RadiusFact,
    analyze,
    arpack_radius,
    operator_first_contractive_power,
    operator_norm,
    operator_radius,
    power_estimate,
    sampled_map,
    weighted_contractive_power,
)


@pytest.fixture(scope="module")
def linear():
    p = symilc.load_problem("linear_delay")
    return p, symilc.PaperLaw(p, q_filter=20.0), resample(p, desired_trajectory(p), p.timepts, p.delay)


def test_sampled_map_kmax_keyword_is_budget_kmax(linear):
    """The first k with ||M^k||_2 < 1 of the formed map (10 on linear_delay): the old kmax = k finds it, kmax = k - 1
    cannot, exactly as Budget(kmax=...) does; an int in budget's place is the old positional kmax."""
    p, law, desired = linear
    k = sampled_map(p, law, p.delay, desired, method="dense").full.first_k
    assert k is not None and k > 1
    with pytest.warns(DeprecationWarning, match=r"sampled_map\(kmax=.*budget=symilc.Budget\(kmax="):
        old = sampled_map(p, law, p.delay, desired, method="dense", kmax=k - 1)
    new = sampled_map(p, law, p.delay, desired, method="dense", budget=Budget(kmax=k - 1))
    assert old.full.first_k is None and new.full.first_k is None and old.full.kmax == k - 1
    with pytest.warns(DeprecationWarning, match="kmax"):
        positional = sampled_map(p, law, p.delay, desired, None, k, method="dense")
    assert positional.full.first_k == k and positional.full.kmax == k


def test_operator_sampled_map_kmax_keyword(linear):
    p, law, desired = linear
    with pytest.warns(DeprecationWarning, match="operator_sampled_map"):
        old = symilc.lifted.operator_sampled_map(p, law, p.delay, desired, kmax=3000)
    assert old.full.kmax == max(3000, Budget().certificate_budget(p.N))


def test_analyze_old_keywords():
    """The first contractive power of a lower-triangular 2 x 2 by hand, the radius of a full one by LAPACK."""
    A = np.array([[0.5, 0.0], [4.0, 0.5]])
    k = next(j for j in range(1, 100) if np.linalg.norm(np.linalg.matrix_power(A, j), 2) < 1)
    with pytest.warns(DeprecationWarning, match=r"analyze\(kmax="):
        assert analyze(A, kmax=k).first_k == k
    with pytest.warns(DeprecationWarning):
        assert analyze(A, kmax=k - 1).first_k is None
    with pytest.warns(DeprecationWarning):
        assert analyze(A, k).first_k == k   # an int in budget's place: the old positional kmax
    B = np.array([[0.5, 1.0], [0.0, 0.5]])   # one 2 x 2 Jordan block: small_block = 1 sends it to
    exact = float(np.max(np.abs(np.linalg.eigvals(B))))   # the condition numbers, which refuse it: Gelfand
    with pytest.warns(DeprecationWarning, match="small_block=1"):
        out = analyze(B, small_block=1, squarings=20)
    assert out.radius.method == "gelfand" and out.radius.value == pytest.approx(exact, rel=1e-4)
    assert analyze(B).radius.method == "diagonal blocks"   # the default small_block (8) reads the blocks


def test_certificate_searches_take_the_old_budget_keyword():
    """budget=<int> was the count of products: the old spelling finds the k the new one does (by hand: the first k
    with ||A^k||_2 < 1), and too few products find none either way."""
    A = 0.7 * np.eye(20) + 0.4 * np.eye(20, k=1)   # far from normal: ||A^k||_2 >= 1 up to k = 101
    k = next(j for j in range(1, 400) if np.linalg.norm(np.linalg.matrix_power(A, j), 2) < 1)
    op = aslinearoperator(A)
    with pytest.warns(DeprecationWarning, match=r"operator_first_contractive_power\(budget=<int>\).*products=100000"):
        assert operator_first_contractive_power(op, kmax=400, budget=100_000)[0] == k
    assert operator_first_contractive_power(op, kmax=400, products=100_000)[0] == k
    with pytest.warns(DeprecationWarning):
        assert operator_first_contractive_power(op, kmax=400, budget=k)[0] is None
    with pytest.raises(SymilcValueError, match="products=<int> alone"):
        operator_first_contractive_power(op, products=10, budget=10)
    times = 0.05 * np.arange(20)
    with pytest.warns(DeprecationWarning, match="weighted_contractive_power"):
        old = weighted_contractive_power(op, times, budget=20_000)
    new = weighted_contractive_power(op, times, products=20_000)
    assert old == new and new.k is not None
    with pytest.warns(DeprecationWarning, match=r"\(k, why, lambda, norm\)"):
        k_, why, lam, norm = new
    assert (k_, why, lam, norm) == (new.k, new.why, new.weight, new.norm)


def test_radius_functions_keep_their_old_shapes():
    """operator_radius(steps=, seed=, budget=<int>) returns the old (value, source, gelfand, history); a RadiusFact
    unpacks as arpack_radius's old (value, source). The radius: LAPACK's of a symmetric matrix."""
    rng = np.random.default_rng(1)
    S = rng.normal(size=(12, 12))
    A = (S + S.T) / 24.0
    exact = float(np.max(np.abs(np.linalg.eigvalsh(A))))
    op = aslinearoperator(A)
    with pytest.warns(DeprecationWarning, match="operator_radius"):
        value, source, gelfand, history = operator_radius(op, steps=50, seed=2, budget=3000)
    assert value == pytest.approx(exact, abs=1e-10) and source == "arpack" and history.ndim == 1
    fact, _, _ = operator_radius(op)
    assert isinstance(fact, RadiusFact) and fact.value == pytest.approx(exact, abs=1e-10)
    with pytest.warns(DeprecationWarning, match="arpack_radius"):
        fact = arpack_radius(op, power_estimate(op), budget=3000)
    with pytest.warns(DeprecationWarning, match=r"\(radius, source\)"):
        value, source = fact
    assert (value, source) == (fact.value, "arpack")
    assert RadiusFact(0.9, "power iteration", False, "ARPACK did not converge")._source() == \
        "power iteration (ARPACK did not converge)"


def test_operator_norm_old_order():
    A = np.diag([3.0, 1.0, 0.5])
    with pytest.warns(DeprecationWarning, match="tol"):
        assert operator_norm(aslinearoperator(A), 1e-12) == pytest.approx(3.0, rel=1e-10)
    with pytest.warns(DeprecationWarning, match="operator_norm"):
        assert operator_norm(aslinearoperator(A), budget=3000) == pytest.approx(3.0, rel=1e-10)
