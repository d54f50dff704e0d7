"""Products with the matrix-free sampled map in batches (the compiled trial's SIMD lanes) are the single products, bit
for bit, so the weight probe that runs its chains side by side ranks the weights exactly as one chain at a time."""

import numpy as np
import pytest

import symilc
from symilc.desired import desired_trajectory, resample
from symilc.lifted import power_estimate, restricted_operator, time_weight, time_weights, weighted
from symilc.lifted.maps import PAD_LANES_FROM, trial_map_operator
from symilc.lifted.operator import _probe_chains
from symilc.sensitivities import SIMD_DIRECTIONS


@pytest.fixture(scope="module")
def operator():
    p = symilc.load_problem("linear_delay")
    desired = resample(p, desired_trajectory(p), p.timepts, p.delay)
    counter = [0]
    M, _ = trial_map_operator(p, symilc.PaperLaw(p, q_filter=20.0), p.delay, desired, counter=counter)
    return p, M, counter


@pytest.mark.parametrize("K", [2, PAD_LANES_FROM, SIMD_DIRECTIONS - 1, SIMD_DIRECTIONS, SIMD_DIRECTIONS + 3])
def test_matmat_is_the_columns_matvecs(operator, K):
    _, M, counter = operator
    Z = np.random.default_rng(K).standard_normal((M.shape[0], K))
    singles = np.column_stack([M.matvec(Z[:, j]) for j in range(K)])
    before = counter[0]
    batch = M.matmat(Z)
    assert counter[0] - before == K   # padded lanes are not products anyone asked for
    np.testing.assert_array_equal(batch, singles)
    keep = np.ones(M.shape[0], dtype=bool)
    keep[::3] = False
    w = np.linspace(0.5, 2.0, keep.sum())
    op = weighted(restricted_operator(M, keep), w)
    X = Z[keep]
    np.testing.assert_array_equal(op.matmat(X), np.column_stack([op.matvec(X[:, j]) for j in range(K)]))


def test_probe_chains_are_power_estimates(operator):
    """Each chain's log-norm is power_estimate's on W M W^-1 alone, including the overflowing weights (inf)."""
    p, M, _ = operator
    times = np.concatenate([np.zeros(p.plant.n), np.repeat(p.timepts, p.plant.m)])
    T = times.max()
    lams = [s / T for s in (-1000.0, -10.0, 0.0, 3.0, 30.0, 1000.0)]
    ws = [time_weight(lam, times) for lam in lams]
    with np.errstate(over="ignore", invalid="ignore"):
        singles = [power_estimate(weighted(M, w), 32, seed=4).log_norm for w in ws]
    assert np.inf in singles and np.isfinite(singles).sum() >= 3
    assert _probe_chains(M, ws, 32, 4) == singles
    ranked = [lam for lam, _ in time_weights(M, times)]   # best first, by the batched chains
    with np.errstate(over="ignore", invalid="ignore"):
        alone = {lam: power_estimate(weighted(M, time_weight(lam, times)), 32, seed=4).log_norm for lam in ranked}
    assert len(ranked) > 5 and ranked == sorted(ranked, key=lambda lam: (alone[lam], lam))
