"""The zero-phase Q-filter: zero phase, unit DC gain, odd padding passes ramps without an edge offset."""

import numpy as np
import pytest

from symilc import QFilter, SymilcValueError

DT = 0.05
T = np.arange(201) * DT


def test_unit_dc_gain_and_constant_passes():
    q = QFilter(10.0, DT)
    assert q.frequency_response([0.0])[0] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(q(np.full((201, 2), 3.5)), 3.5, atol=1e-12)


def test_zero_phase_symmetric_impulse_response():
    q = QFilter(10.0, DT)
    pulse = np.zeros(201)
    pulse[100] = 1.0
    h = q(pulse, axis=0)
    np.testing.assert_allclose(h[100 - 60:100], h[100 + 60:100:-1], atol=1e-10)  # symmetric about the impulse
    assert np.argmax(h) == 100  # no delay
    assert np.allclose(q.matrix(201).sum(axis=1), 1.0, atol=1e-10)  # unit DC gain at every sample, edges included


def test_magnitude_is_butterworth_squared():
    q = QFilter(10.0, DT, order=4)
    mag = q.frequency_response([10.0])[0]
    assert mag == pytest.approx(0.5, rel=0.05)  # -3 dB per pass, -6 dB forward-backward (bilinear warp ~2%)
    assert q.frequency_response([40.0])[0] < 1e-4


def test_odd_padding_leaves_no_offset_on_a_ramp_even_padding_does():
    ramp = (1.0 + 2.0 * T)[:, None]
    odd = QFilter(10.0, DT)(ramp)
    assert np.max(np.abs(odd - ramp)) < 1e-8
    even = QFilter(10.0, DT, padtype="even")(ramp)
    assert abs(even[0, 0] - ramp[0, 0]) > 0.1  # the bias at t = 0 a D-type law never removes (FINDINGS)


def test_linear_and_batched():
    q = QFilter(20.0, DT)
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 201, 2))
    np.testing.assert_allclose(q(2 * a - 3 * b), 2 * q(a) - 3 * q(b), atol=1e-12)
    batch = q(np.stack([a, b]))
    np.testing.assert_allclose(batch[1], q(b), atol=1e-14)
    np.testing.assert_allclose(q.matrix(201) @ a[:, 0], q(a)[:, 0], atol=1e-12)


@pytest.mark.parametrize("kwargs, field", [({"cutoff": 100.0}, "q_filter cutoff"), ({"cutoff": -1.0}, "q_filter cutoff"),
                                           ({"order": 0}, "q_filter order"), ({"padtype": "zero"}, "q_filter padtype")])
def test_bad_input(kwargs, field):
    args = {"cutoff": 10.0, "sample_time": DT, **kwargs}
    with pytest.raises(SymilcValueError, match=f"^{field}: "):
        QFilter(**args)
