"""The matrix-free sampled map (M as a LinearOperator through J v, J^T w and the law's transpose) agrees
with the dense one: spectral radius to 1e-6, the first k with ||M^k||_2 < 1 exactly, ||M||_2, the x0 block."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import symilc
from symilc.desired import desired_trajectory, resample
from symilc.lifted import sampled_map


@pytest.fixture(scope="module")
def linear():
    p = symilc.load_problem("linear_delay")
    return p, resample(p, desired_trajectory(p), p.timepts, p.delay)


@pytest.fixture(scope="module")
def both_paths(linear):
    """The sampled map of the paper's law with Q(20) on linear_delay, dense and as an operator."""
    p, desired = linear
    law = symilc.PaperLaw(p, q_filter=20.0)
    return sampled_map(p, law, p.delay, desired, method="dense"), sampled_map(p, law, p.delay, desired, method="operator")


def test_operator_path_agrees_with_the_dense_path(both_paths):
    dense, oper = both_paths
    assert (dense.method, oper.method) == ("dense", "operator")
    assert oper.full.spectral_radius == pytest.approx(dense.full.spectral_radius, abs=1e-6)
    assert oper.full.first_k == dense.full.first_k and oper.full.first_k is not None, oper.certificate
    assert oper.full.norm == pytest.approx(dense.full.norm, rel=1e-8)
    np.testing.assert_array_equal(oper.fixed, dense.fixed)
    np.testing.assert_array_equal(oper.silent, dense.silent)
    if dense.x0_analysis is not None:
        assert oper.x0_analysis.spectral_radius == pytest.approx(dense.x0_analysis.spectral_radius, abs=1e-9)
    assert oper.coupling == pytest.approx(dense.coupling, abs=1e-9)


def test_operator_products_are_the_dense_map(both_paths):
    dense, oper = both_paths
    z = np.random.default_rng(0).standard_normal(dense.matrix.shape[0])
    np.testing.assert_allclose(oper.matrix.matvec(z), dense.matrix @ z, atol=1e-6 * np.abs(dense.matrix).max())
    np.testing.assert_allclose(oper.matrix.rmatvec(z), dense.matrix.T @ z, atol=1e-6 * np.abs(dense.matrix).max())


def test_bad_method_and_causal_laws_stay_dense(linear):
    p, desired = linear
    with pytest.raises(symilc.SymilcValueError, match="^method: "):
        sampled_map(p, symilc.PaperLaw(p), p.delay, desired, method="sparse")
    law = symilc.DTypeLaw(p, np.eye(2))   # block-lower-triangular: ARPACK on it would miss (0.555 vs 0.524)
    assert law.causal and not symilc.PaperLaw(p).causal and not symilc.DTypeLaw(p, np.eye(2), q_filter=20.0).causal
    with pytest.raises(symilc.SymilcValueError, match="^method: 'operator' cannot give the radius"):
        sampled_map(p, law, p.delay, desired, method="operator")


def test_arpack_gets_its_full_budget_only_where_the_radius_is_still_an_estimate(linear, monkeypatch):
    """ARPACK first gets budget.rate_products; a radius it converged to there is final; where it did not, the rest
    of budget.radius_products goes to it, from the same power iteration, certificate or not (the rate reported must
    be the radius). The map says which limit stopped a search and how many products each purpose used."""
    from symilc.lifted import Budget, RadiusFact, maps

    p, desired = linear
    law = symilc.PaperLaw(p, q_filter=20.0)
    calls, budget = [], Budget()
    rest = budget.radius_products - budget.rate_products

    def fake(trusted):
        def arpack(op, power, products, budget=None):
            calls.append((products, power.gelfand))
            return RadiusFact(power.gelfand, "arpack", True) if trusted else RadiusFact(
                power.gelfand, "power iteration", False, f"ARPACK did not converge in {products} products")
        return arpack

    monkeypatch.setattr(maps, "arpack_radius", fake(True))
    certified = maps.operator_sampled_map(p, law, p.delay, desired)
    assert [b for b, _ in calls] == [budget.rate_products] and certified.decision == "converges"
    assert certified.limit_hit is None and certified.products["certificate"] > 0
    monkeypatch.setattr(maps, "arpack_radius", fake(False))
    calls.clear()
    estimated = maps.operator_sampled_map(p, law, p.delay, desired)
    assert [b for b, _ in calls] == [budget.rate_products, rest] and estimated.decision == "converges"
    calls.clear()
    undecided = maps.operator_sampled_map(p, law, p.delay, desired, products=1)
    assert [b for b, _ in calls] == [budget.rate_products, rest]
    assert calls[0][1] == calls[1][1] and undecided.full.first_k is None and undecided.decision == "unknown"
    assert f"did not converge in {rest}" in undecided.full.radius_source and not undecided.full.radius.trusted
    assert undecided.limit_hit in ("products", "gram basis")


@pytest.mark.parametrize("model", ["linear_delay", "wellposed_example"])
def test_the_two_paths_agree_on_the_shipped_models_at_200_samples(model):
    """Issue 12's check at N = 200 (the linear model's horizon scaled at its dT): the first k with ||M^k||_2 < 1
    exactly, the operator certificate within its default budget (k = 66 on the well-posed design: 1 452
    products, most k rejected by a growing vector), and the radius to 1e-6 -- against LAPACK on the formed map.
    The dense path's own radius is its Gelfand estimate at K = 2^13, which a complex pair's phase keeps 2.2e-6
    above that on the well-posed design (the linear model's agrees to 1e-6 as well)."""
    base = symilc.load_problem(model)
    p = base.replace(horizon=200 * base.sample_time)
    gain = p.gain if p.gain is not None else symilc.synthesize(p, structure="constant", scenarios="nominal").gain
    law = symilc.PaperLaw(p, gain, q_filter={"linear_delay": 20.0, "wellposed_example": 10.0}[model])
    desired = resample(p, desired_trajectory(p), p.timepts, p.delay)
    dense = sampled_map(p, law, p.delay, desired, method="dense")
    oper = sampled_map(p, law, p.delay, desired, method="operator", first_k=True)
    assert p.N == 200 and dense.full.first_k is not None
    assert oper.full.first_k == dense.full.first_k, oper.certificate
    lapack = np.max(np.abs(np.linalg.eigvals(dense.matrix[np.ix_(dense.keep, dense.keep)])))
    assert oper.full.spectral_radius == pytest.approx(lapack, abs=1e-6)
    assert dense.full.spectral_radius == pytest.approx(lapack, abs=1e-6 if model == "linear_delay" else 3e-6)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(4, 24), st.floats(0.6, 0.97), st.floats(1.0, 3.0))
def test_operator_certificate_finds_the_dense_first_k(seed, size, radius, skew):
    """The matrix-free certificate (chain and eigsh lower bounds reject a k; a converged eigsh accepts it) finds
    the same first k as the dense scan (and with first=False a k no smaller that certifies) on far-from-normal maps whose
    ||M^k||_2 rises and falls with k (rotations at ``radius`` in a basis of condition about 10^skew)."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import first_contractive_power, operator_first_contractive_power

    rng = np.random.default_rng(seed)
    blocks = np.zeros((size, size))
    for i in range(0, size - 1, 2):
        a = rng.uniform(0.3, np.pi)
        blocks[i:i + 2, i:i + 2] = radius * rng.uniform(0.5, 1.0) ** (i > 0) * np.array(
            [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    if size % 2:
        blocks[-1, -1] = radius * rng.uniform(-1.0, 1.0)
    U, _, Vt = np.linalg.svd(rng.standard_normal((size, size)))
    S = U @ np.diag(np.logspace(0.0, skew, size)) @ Vt
    A = S @ blocks @ np.linalg.inv(S)
    norms = [np.linalg.norm(np.linalg.matrix_power(A, k), 2) for k in range(1, 401)]
    dense = first_contractive_power(A, kmax=400)
    assume(dense is not None and min(abs(np.array(norms[:dense]) - 1.0)) > 1e-6)
    k, why = operator_first_contractive_power(aslinearoperator(A), kmax=400, products=10**6)
    assert k == dense, why
    assert norms[k - 1] < 1.0 <= max(norms[:k - 1], default=0.0) or k == 1
    some, why = operator_first_contractive_power(aslinearoperator(A), kmax=400, products=10**6, first=False)
    assert some is not None and some >= k and norms[some - 1] < 1.0, why


def test_a_budget_too_small_says_what_it_proved():
    """Where the budget runs out the certificate says how far it got and what it proved: ||M^k||_2 >= 1 at the
    last k, from a vector that grew (a lower bound), not a converged value."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import operator_first_contractive_power

    A = np.array([[0.99, 50.0], [0.0, 0.99]])   # ||A^k||_2 >= 1 until k is near 900
    k, why = operator_first_contractive_power(aslinearoperator(A), kmax=2000, products=300)
    assert k is None and "budget of 300 products" in why and "||M^" in why and ">= " in why and "for every k <= " in why, why


def test_the_scan_stops_where_the_budget_cannot_pay_for_the_gram():
    """Where the chain has decayed at k but the budget left is below eigsh's first Lanczos basis (8 k products)
    the scan stops there, having spent k products, and says so; with the budget it certifies the dense first k."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import first_contractive_power
    from symilc.lifted.operator import _scan

    A = 0.9 * np.eye(6) + 2.0 * np.eye(6, k=1)   # a Jordan-like transient: ||A^k||_2 >= 1 up to k = 255
    first = first_contractive_power(A, 5000)
    found = _scan(aslinearoperator(A), 5000, 2000, True, "M")
    assert found.k is None and found.norm is None and found.spent < first and found.limit == "gram basis"
    assert "needs at least" in found.why and "of the budget of 2000" in found.why
    proved = int(found.why.split("for every k <= ")[1].split(" ")[0])
    assert proved < first                      # what it proved is true
    found = _scan(aslinearoperator(A), 5000, 10 ** 5, True, "M")
    assert found.k == first and found.norm < 1.0 and found.spent <= 10 ** 5 and found.limit is None, found.why


def test_radius_of_small_and_nilpotent_operators():
    """ARPACK's sizes 3 to 8 (k + 1 < ncv <= size) and a map that sends a random vector to zero: LAPACK's radius."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import operator_radius

    rng = np.random.default_rng(7)
    for size in range(3, 10):
        S = rng.normal(size=(size, size))
        A = (S + S.T) / (2.0 * size)             # symmetric: its eigenvalues are well-conditioned
        radius, _, _ = operator_radius(aslinearoperator(A))
        assert radius.method == "arpack" and radius.trusted
        assert radius.value == pytest.approx(np.max(np.abs(np.linalg.eigvalsh(A))), abs=1e-10)
    radius, _, _ = operator_radius(aslinearoperator(np.eye(12, k=1)))   # nilpotent: N^12 = 0
    assert radius.value == 0.0 and "= 0 for a random v" in radius.note


def test_a_ritz_value_above_one_must_grow_like_an_eigenvalue():
    """A divergence claim is confirmed by its Ritz vector's growth: an eigenvector of 1.2 grows at 1.2; a
    pseudo-eigenvector of 1.1 (residual 3e-7) of a nilpotent-plus-0.5 Jordan map, whose eigenvalues are all 0.5,
    does not."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import Budget, operator_radius
    from symilc.lifted.operator import _growth

    B = np.diag(np.r_[1.2, np.linspace(0.0, 0.9, 20)])
    radius = operator_radius(aslinearoperator(B))[0]
    assert radius.value == pytest.approx(1.2, abs=1e-12) and radius.method == "arpack" and radius.trusted
    A = 0.5 * np.eye(10) + 3.0 * np.eye(10, k=1)
    x = 0.2 ** np.arange(10)
    assert np.linalg.norm(A @ x - 1.1 * x) < 1e-6
    assert abs(_growth(aslinearoperator(A), x, Budget().confirm_steps) - 1.1) > 0.1


def test_tiny_operators_get_the_exact_norm():
    """Below ARPACK's size (2 x 2) the certificate forms M^k: ||M^k e_1|| alone would be a lower bound."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import first_contractive_power, operator_first_contractive_power

    for A in (np.array([[0.5, 0.0], [3.0, 0.5]]), np.array([[0.5, 3.0], [0.0, 0.5]]), np.array([[0.9]])):
        k, why = operator_first_contractive_power(aslinearoperator(A), kmax=50)
        assert k == first_contractive_power(A) and k is not None, why
    k, why = operator_first_contractive_power(aslinearoperator(np.array([[0.2, 0.0], [0.0, 1.1]])), kmax=50)
    assert k is None and "no k <= 50" in why   # ||A^k e_1|| = 0.2^k < 1 would have passed as a norm


def test_weighted_operator_is_the_similarity():
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import weighted

    rng = np.random.default_rng(1)
    A, w, x = rng.standard_normal((7, 7)), np.exp(rng.uniform(-30.0, 30.0, 7)), rng.standard_normal(7)
    WAW = (w[:, None] * A) / w[None, :]
    np.testing.assert_allclose(weighted(aslinearoperator(A), w).matvec(x), WAW @ x, rtol=1e-12)
    np.testing.assert_allclose(weighted(aslinearoperator(A), w).rmatvec(x), WAW.T @ x, rtol=1e-12)


def test_a_weight_that_overflows_a_product_is_left_out():
    """M = I / 2 + 1e-3 e_0 1^T: the output at t = 0 reads every later input, a coupling that never decays. Under
    W = e^(-lambda (t - t_mid)) with lambda T = 1 000 one product multiplies it by e^(1 000) and overflows; that
    weight is dropped without a warning, lambda T = -1 000 (which discounts it) and the plain norm stay."""
    import warnings

    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import time_weights

    N = 201
    M = 0.5 * np.eye(N)
    M[0] += 1e-3
    times = np.linspace(0.0, 10.0, N)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        spans = {round(lam * 10.0) for lam, _ in time_weights(aslinearoperator(M), times)}
    assert 1000 not in spans and {0, 300, -1000} <= spans


@pytest.mark.parametrize("N", [100, 400, 1000])
def test_time_weights_certify_a_travelling_front_at_a_k_bounded_in_N(N):
    """M = 0.5 I + 0.6 S (S the shift to the next sample): spectrum {0.5}, but an error front that grows by up to
    1.1 per trial while it travels one sample, so ||M^k||_2 < 1 only once it has left the horizon (the first k
    grows with N: checked densely). In the weight e^(-lambda t) the shift costs e^(-lambda dt), and the certificate
    ||W M^k W^-1||_2 < 1 (checked densely) comes at a k that does not grow with N; its bound on rho holds."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import first_contractive_power, weighted_contractive_power

    dt = 0.05
    M = 0.5 * np.eye(N) + 0.6 * np.eye(N, k=-1)
    times = dt * np.arange(N)
    found = weighted_contractive_power(aslinearoperator(M), times, products=20000)
    k, why, lam, norm = found.k, found.why, found.weight, found.norm
    assert k is not None and k <= 40 and lam > 0, why
    w = np.exp(-lam * (times - times.mean()))
    P = np.linalg.matrix_power((w[:, None] * M) / w[None, :], k)
    assert np.linalg.norm(P, 2) <= norm < 1.0
    assert 0.5 <= norm ** (1.0 / k) < 1.0 and f"rho(M) <= {norm ** (1.0 / k):.6g}" in why
    if N <= 400:   # the plain 2-norm needs a k that grows with the horizon
        assert first_contractive_power(M, kmax=5000) > 2 * N // 10 > k


def test_weighted_certificate_bounds_a_closed_form_radius():
    """A tridiagonal Toeplitz map 0.5 + 0.6 (front to the next sample) + 0.05 (smoothing back, as a Q-filter's):
    its eigenvalues are 0.5 + 2 sqrt(0.6 * 0.05) cos(j pi / (N + 1)), radius 0.846 -- where LAPACK on the formed
    400 x 400 matrix returns 1.1 here (rounding in a far-from-normal map) and the plain 2-norm grows for hundreds
    of trials. The weighted certificate proves rho < 1, and its bound lies above the exact radius."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import weighted_contractive_power

    N = 400
    M = 0.5 * np.eye(N) + 0.6 * np.eye(N, k=-1) + 0.05 * np.eye(N, k=1)
    exact = 0.5 + 2.0 * np.sqrt(0.6 * 0.05) * np.cos(np.pi / (N + 1))
    found = weighted_contractive_power(aslinearoperator(M), 0.05 * np.arange(N), products=20000)
    k, why, lam, norm = found.k, found.why, found.weight, found.norm
    assert k is not None and lam > 0, why
    assert exact <= norm ** (1.0 / k) < 1.0


def test_a_target_below_one_proves_a_radius_below_it():
    """weighted_contractive_power(..., target=r): ||W M^k W^-1||_2 < r^k proves rho(M) < r (the dominance proof the
    n > m maps use); M = 0.5 I + 0.6 S has radius 0.5 and a plain 2-norm near 1.1, so a target of 0.7 is proved
    in a weight, one below the radius never is."""
    from scipy.sparse.linalg import aslinearoperator

    from symilc.lifted import weighted_contractive_power

    N, dt = 300, 0.05
    M = 0.5 * np.eye(N) + 0.6 * np.eye(N, k=-1)
    times = dt * np.arange(N)
    found = weighted_contractive_power(aslinearoperator(M), times, products=6000, target=0.7)
    assert found.k is not None and found.norm < 0.7 ** found.k and 0.5 <= found.norm ** (1 / found.k) < 0.7
    assert f"< {0.7:.6g}^{found.k}" in found.why
    w = np.exp(-found.weight * (times - times.mean()))
    assert np.linalg.norm(np.linalg.matrix_power((w[:, None] * M) / w[None, :], found.k), 2) <= found.norm
    assert weighted_contractive_power(aslinearoperator(M), times, products=3000, target=0.45).k is None


def _guarded(A):
    """A as a LinearOperator that refuses a non-finite direction, as a trial's Jacobian does."""
    from scipy.sparse.linalg import LinearOperator

    from symilc.errors import SymilcValueError

    def apply(x, mat):
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            raise SymilcValueError("du", "has non-finite entries", "give finite samples")
        return mat @ x

    return LinearOperator(A.shape, matvec=lambda x: apply(x, A), rmatvec=lambda x: apply(x, A.T), dtype=float)


def test_the_certificate_scan_survives_a_chain_past_the_float_range():
    """M = 2 I: ||M^k v|| = 2^k passes the float range at k = 1024. The scan keeps its chain as a unit vector and a
    logarithm, so it never hands an overflowed direction to M (a trial's Jacobian refuses one) and ends with no
    certificate, as 2^k says. And a far-from-normal M whose powers grow by 1e9 before they decay is certified at the
    first k with ||M^k||_2 < 1 - margin, as numpy's matrix powers say."""
    from symilc.lifted.operator import operator_first_contractive_power

    budget = symilc.Budget()
    k, why = operator_first_contractive_power(_guarded(2.0 * np.eye(8)), kmax=1500, products=20000, budget=budget)
    assert k is None and why.startswith("no k <= 1500") and "grows past the float range" in why
    A = np.diag(np.full(4, 0.5)) + np.diag(np.full(3, 1e3), 1)
    goal = 1.0 - budget.certificate_margin
    first = next(j for j in range(1, 500) if np.linalg.norm(np.linalg.matrix_power(A, j), 2) < goal ** j)
    k, why = operator_first_contractive_power(_guarded(A), kmax=500, products=20000, budget=budget)
    assert k == first
