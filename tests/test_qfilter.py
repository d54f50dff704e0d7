"""The zero-phase Q-filter: zero phase, unit DC gain, odd padding passes ramps without an edge offset;
its response against the analytic Butterworth at the extremes it accepts; its transpose."""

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


def butterworth_squared(omega, cutoff, sample_time, order):
    """|H|^2 of the bilinear-transform Butterworth with the cutoff prewarped, derived by hand.

    The analog prototype |H_a(i W)|^2 = 1 / (1 + (W / W_c)^(2n)) maps through s = (2/dT)(z - 1)/(z + 1):
    z = e^{i w dT} gives s = i (2/dT) tan(w dT / 2), and prewarping W_c = (2/dT) tan(w_c dT / 2) puts the
    -3 dB point at w_c, so |H(e^{i w dT})|^2 = 1 / (1 + (tan(w dT/2) / tan(w_c dT/2))^(2n)); Q runs H
    forward and backward, so its response is that squared magnitude.
    """
    ratio = np.tan(np.asarray(omega) * sample_time / 2) / np.tan(cutoff * sample_time / 2)
    return 1.0 / (1.0 + ratio ** (2 * order))


def test_magnitude_is_butterworth_squared():
    q = QFilter(10.0, DT, order=4)
    assert q.frequency_response([10.0])[0] == pytest.approx(0.5, abs=1e-13)  # -3 dB per pass, -6 dB both ways
    assert q.frequency_response([40.0])[0] < 1e-4


@pytest.mark.parametrize("order, cutoff, sample_time", [
    (8, 1.0, 0.01), (8, 1.0, 1e-4), (8, 1.0, 1e-5), (8, 1.0, 1e-6), (8, 1.0, 1e-7), (8, 1.0, 1e-8), (8, 1.0, 1e-9),
    (12, 1.0, 1e-4), (12, 1.0, 1e-9), (1, 1.0, 1e-4), (1, 1.0, 1e-9), (4, 10.0, DT), (12, 60.0, DT)])
def test_frequency_response_is_the_analytic_butterworth_at_the_extremes(order, cutoff, sample_time):
    """Agreement to the rounding of the poles: a pole p = 1 - O(w_c dT) in double precision is off by a few
    eps, a relative error delta <= 4 eps / (w_c dT) of 1 - p, i.e. of the cutoff; 1 / (1 + r^2n) moves by at
    most n delta / 2 under it, and evaluating the sections at z = e^{i w dT} cancels the same way: in all
    n 4 eps / (w_c dT) (7e-13 at order 8, dT = 0.01; 7e-6 at dT = 1e-9, where the measured gap is 1.7e-7)."""
    omega = cutoff * np.array([0.0, 0.1, 0.5, 0.9, 1.0, 1.1, 2.0, 5.0])
    q = QFilter(cutoff, sample_time, order=order)
    bound = max(1e-13, order * 4 * np.finfo(float).eps / (cutoff * sample_time))
    np.testing.assert_allclose(q.frequency_response(omega), butterworth_squared(omega, cutoff, sample_time, order),
                               rtol=0, atol=bound)
    assert q.frequency_response([cutoff])[0] == pytest.approx(0.5, abs=bound)   # -3 dB per pass at the cutoff


@pytest.mark.parametrize("order, cutoff, sample_time", [(8, 1.0, 0.01), (4, 0.5, 5e-4), (12, 10.0, DT)])
def test_filtering_a_unit_sine_is_exact_where_the_polynomial_form_broke(order, cutoff, sample_time):
    """A sine with a whole number of half periods on [0, T] extends by odd reflection into a sine, so Q
    returns |Q(w)| sin(w t) up to the start-up transient the default padlen lets decay (about 5e-9)."""
    N = 200_000
    t = np.arange(N + 1) * sample_time
    w = 16 * np.pi / t[-1]
    out = QFilter(cutoff, sample_time, order=order)(np.sin(w * t), axis=0)
    want = butterworth_squared(w, cutoff, sample_time, order) * np.sin(w * t)
    assert np.max(np.abs(out - want)) < 1e-8


@pytest.mark.parametrize("padtype", ["odd", "even", "constant"])
@pytest.mark.parametrize("count", [12, 201])
def test_transpose_is_the_adjoint(padtype, count):
    q = QFilter(10.0, DT, padtype=padtype)
    Q = q(np.eye(count), axis=0)
    np.testing.assert_allclose(q.transpose(np.eye(count), axis=0), Q.T, rtol=0, atol=1e-14)
    w = np.random.default_rng(1).normal(size=(3, count, 2))
    np.testing.assert_allclose(q.transpose(w), np.einsum("ji,bjm->bim", Q, w), rtol=0, atol=1e-13)


def test_the_transpose_stays_the_adjoint_under_a_long_time_weight():
    """The verifier's time-weighted map W Q W^-1, W = e^(-lambda (t - t_mid)), over lambda T = 1 000 (weights within
    e^(+-500)): Q^T's free response from the unit state decays into subnormal numbers, where it stalls far above the
    true e^(-rate t); the weight multiplied that into <x, W^-1 Q^T W y> off by 1e108. It is cut at the smallest
    normal number, so the identity holds to rounding."""
    count, q = 20_001, QFilter(10.0, 0.05)
    t = np.arange(count) * 0.05
    w = np.exp(-(1000.0 / t[-1]) * (t - t[-1] / 2))[:, None]
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(count, 2)), rng.normal(size=(count, 2))
    forward, back = w * q(x / w, axis=0), q.transpose(w * y, axis=0) / w
    assert np.all(np.isfinite(back))
    assert abs(np.sum(forward * y) - np.sum(x * back)) < 1e-12 * np.linalg.norm(forward) * np.linalg.norm(y)
    assert np.linalg.norm(back) < 2 * np.linalg.norm(y)   # W Q W^-1 is a bounded smoother here, and so its transpose


@pytest.mark.parametrize("padtype", ["odd", "even", "constant"])
@pytest.mark.parametrize("count, padlen", [(2, None), (12, None), (201, None), (201, 0), (5000, 7)])
def test_the_recursion_is_scipys_sosfiltfilt(padtype, count, padlen):
    """Q's own forward-backward pass (its sections' steady state computed once) against scipy.signal.sosfiltfilt
    on the same sections, padding and axis: equal to rounding."""
    from scipy.signal import sosfiltfilt

    q = QFilter(7.0, DT, order=5, padtype=padtype, padlen=padlen)
    u = np.random.default_rng(count).normal(size=(3, count, 2))
    want = sosfiltfilt(q.sos, u, axis=1, padtype=padtype, padlen=q.padlen(count)).real
    np.testing.assert_allclose(q(u, axis=1), want, rtol=0, atol=1e-13)
    np.testing.assert_allclose(q(u[0, :, 1], axis=0), want[0, :, 1], rtol=0, atol=1e-13)


def test_odd_padding_leaves_no_offset_on_a_ramp_even_padding_does():
    ramp = (1.0 + 2.0 * T)[:, None]
    odd = QFilter(10.0, DT)(ramp)
    assert np.max(np.abs(odd - ramp)) < 1e-8
    even = QFilter(10.0, DT, padtype="even")(ramp)
    # even padding mirrors the ramp into a V at t = 0 that the low-pass rounds off: a bias there that a
    # D-type law (which learns only from e') never removes
    assert abs(even[0, 0] - ramp[0, 0]) > 0.1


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


def test_the_first_order_kind_is_t_t_transpose_in_closed_form():
    """FirstOrderQFilter: one pass y[i] = p y[i-1] + (1 - p) u[i-1] from y[0] = 0 (written here as a loop), the
    backward pass first; Q = T T^T in closed form, symmetric, its transpose the adjoint, |Q| at the analytic
    (1 - p)^2 / |e^{i w dT} - p|^2 (the steady response of a long sine, away from the edges)."""
    from symilc import FirstOrderQFilter

    q = FirstOrderQFilter(8.0, DT)
    p = np.exp(-8.0 * DT)

    def one_pass(u):
        y = np.zeros_like(u)
        for i in range(1, u.size):
            y[i] = p * y[i - 1] + (1 - p) * u[i - 1]
        return y

    u = np.random.default_rng(4).standard_normal(T.size)
    expected = one_pass(one_pass(u[::-1])[::-1])
    np.testing.assert_allclose(q(u[:, None])[:, 0], expected, atol=1e-13)
    Q = q.matrix(T.size)
    np.testing.assert_allclose(Q @ u, expected, atol=1e-13)
    assert np.array_equal(Q, Q.T) and np.all(Q[0] == 0.0)
    w = np.random.default_rng(5).standard_normal((T.size, 2))
    v = np.random.default_rng(6).standard_normal((T.size, 2))
    assert np.sum(q(v) * w) == pytest.approx(np.sum(v * q.transpose(w)), rel=1e-12)
    omega = 3.0
    long = np.arange(4001) * DT
    out = q(np.sin(omega * long)[:, None])[:, 0]
    middle = slice(1500, 2500)
    gain = np.max(np.abs(out[middle])) / 1.0
    assert gain == pytest.approx(float(q.frequency_response(omega)[0]), rel=1e-3)
    assert float(q.frequency_response(omega)[0]) == pytest.approx((1 - p) ** 2 / abs(np.exp(1j * omega * DT) - p) ** 2)


def test_a_q_filter_by_its_kinds_name_and_its_checks():
    from symilc import FirstOrderQFilter, make_q_filter
    from symilc.laws import as_q_filter
    from symilc.problem import load_model_module

    assert isinstance(make_q_filter("butterworth", 10.0, DT), QFilter)
    assert isinstance(make_q_filter("first-order", 10.0, DT), FirstOrderQFilter)
    assert make_q_filter("first-order", 10.0, DT).to_dict() == {"kind": "first-order", "cutoff": 10.0,
                                                                 "sample_time": DT}
    with pytest.raises(SymilcValueError, match="^q_filter kind: "):
        make_q_filter("chebyshev", 10.0, DT)
    with pytest.raises(SymilcValueError, match="^q_filter cutoff: "):
        FirstOrderQFilter(0.0, DT)
    problem = load_model_module("linear_delay").problem()
    with pytest.raises(SymilcValueError, match="^q_filter: runs at dT"):
        as_q_filter(FirstOrderQFilter(10.0, 2 * problem.sample_time), problem)
