"""The dense parameter sample (``symilc.parameter_sample``): a scrambled Sobol sample is a (0, m, d)-net in base 2
(every elementary box of volume 2^-m holds exactly one of its 2^m points), the property its coverage rests on;
the worst points it hands to the map search and the cells."""

import itertools

import numpy as np
import pytest

from symilc.errors import SymilcValueError
from symilc.lifted import Budget
from symilc.parameter_sample import CheapSample, parameter_sample


@pytest.mark.parametrize("dims", [1, 2])
def test_the_sample_is_a_net_of_the_box_and_the_same_for_the_same_seed(dims):
    """2^8 points in [-1, 3] x [0.5, 0.7] (first dims): in every split of the box into 2^a x 2^b equal boxes with
    a + b = 8 (one dimension: 256 equal intervals) each box holds exactly one point; the same seed gives the same
    points, another seed others."""
    bounds = np.array([[-1.0, 3.0], [0.5, 0.7]])[:dims]
    points = parameter_sample(bounds, 256, seed=6)
    assert points.shape == (256, dims) and np.all(points >= bounds[:, 0]) and np.all(points <= bounds[:, 1])
    unit = (points - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0])
    splits = [(8,)] if dims == 1 else [(a, 8 - a) for a in range(9)]
    for split in splits:
        cells = np.stack([np.floor(unit[:, i] * 2 ** e).astype(int) for i, e in enumerate(split)], axis=1)
        counts = {tuple(c) for c in cells}
        assert len(counts) == 256   # 256 points, 256 boxes, none twice
    assert np.array_equal(points, parameter_sample(bounds, 256, seed=6))
    assert not np.allclose(points, parameter_sample(bounds, 256, seed=7))
    assert parameter_sample(bounds, 100, seed=6).shape == (100, dims)


def test_a_fixed_parameter_and_no_parameters():
    points = parameter_sample(np.array([[0.0, 1.0], [2.0, 2.0]]), 16, seed=0)
    assert np.all(points[:, 1] == 2.0) and np.ptp(points[:, 0]) > 0.8
    assert parameter_sample(np.zeros((0, 2)), 16, seed=0).shape == (0, 0)
    with pytest.raises(SymilcValueError, match="^budget.dense_points"):
        Budget(dense_points=0)


def test_seeds_are_distinct_maxima_of_each_quantity_and_ranked_interleaves():
    """Two quantities on 101 points of [0, 1]: a with its maximum at 0.3 (and a lower one at 0.8), c flat. Three
    seeds of a, half a grid step (0.125) apart: 0.3, then not 0.29 or 0.31 but points beyond 0.125 of it; c gives
    none. ``ranked`` starts with the worst of each quantity."""
    x = np.linspace(0, 1, 101)[:, None]
    a = np.exp(-((x[:, 0] - 0.3) / 0.05) ** 2) + 0.5 * np.exp(-((x[:, 0] - 0.8) / 0.05) ** 2)
    b = x[:, 0]   # worst at 1
    sample = CheapSample(x, {"a": a, "c": np.full(101, 0.7)}, np.array([[0.0, 1.0]]))
    assert sample.informative() == ["a"]
    seeds = [s[0] for s in sample.seeds(3, 0.125)]
    assert seeds[0] == pytest.approx(0.3) and 0.8 in [round(s, 12) for s in seeds] and len(seeds) == 3
    assert all(abs(s - t) >= 0.125 - 1e-12 for s, t in itertools.combinations(seeds, 2))
    both = CheapSample(x, {"a": a, "b": b}, np.array([[0.0, 1.0]]))
    ranked = both.ranked()[:, 0]
    assert ranked[0] == pytest.approx(0.3) and ranked[1] == pytest.approx(1.0) and len(ranked) == 101
    assert sorted(ranked.tolist()) == x[:, 0].tolist()
    nan = CheapSample(x, {"a": np.where(x[:, 0] == 0.5, np.nan, a)}, np.array([[0.0, 1.0]]))
    assert nan.seeds(1, 0.125)[0][0] == pytest.approx(0.5)   # a non-finite value counts as the worst
