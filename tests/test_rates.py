"""symilc.rates.contraction_rate on sequences whose rate is known in closed form."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from symilc.rates import contraction_rate


@settings(max_examples=30, deadline=None)
@given(st.floats(0.05, 0.98), st.floats(1.0, 1e3))
def test_geometric_tail_after_a_transient(rate, bump):
    k = np.arange(400)
    d = np.where(k < 10, bump * (1 + k), bump * 11 * rate ** (k - 10.0))
    d = np.maximum(d, 1e-16 * d.max())             # a round-off floor that must not enter the fit
    est = contraction_rate(d, floor=1e-9)
    assert est.rate == pytest.approx(rate, rel=1e-9) and est.settled and est.start > 10
    assert d[est.stop] >= 1e-9 * d.max() * rate or est.stop == d.size - 1


def test_growth_logs_and_too_short():
    growth = 1.3 ** np.arange(60)
    est = contraction_rate(growth)
    assert est.rate == pytest.approx(1.3) and est.start == 30
    logs = np.cumsum(np.log(np.full(100, 0.7)))
    assert contraction_rate(logs, logs=True, floor=0.0, start=1.0).rate == pytest.approx(0.7)
    assert np.isnan(contraction_rate([1.0, 0.5, 0.25]).rate)
    assert np.isnan(contraction_rate([1.0, np.nan, 0.5]).rate)
    slowing = np.cumprod(np.linspace(0.5, 0.9, 200))
    assert not contraction_rate(slowing, floor=0.0).settled
