"""The zero-phase low-pass Q-filter applied to every learning update: u_{k+1} = Q[u_k + Delta u_k].

Q is a Butterworth low-pass of a given order and cutoff (rad/s), designed by the bilinear transform
with the cutoff prewarped (scipy's ``butter``), so one pass is |H(e^{iw dT})|^2 =
1 / (1 + (tan(w dT / 2) / tan(w_c dT / 2))^(2n)), and run forward and backward
(``scipy.signal.sosfiltfilt``), so its frequency response is |H|^2: real, non-negative, unit DC
gain, no phase. The recursion runs in first-order sections, one per pole p: (1 - p)/2 (1 + z^-1) /
(1 - p z^-1), complex for complex poles (the product is real; its imaginary part is rounding and is
dropped). The poles are stored themselves, so |1 - p| ~ w_c dT is known to a few eps (relative error
eps / (w_c dT): |Q| is within 1.2e-11 of the analytic response at order 8, 1 rad/s, dT = 1e-4 and
within 1.7e-7 at dT = 1e-9, tests/test_qfilter.py); the single (b, a) polynomial rounds its poles
outside the unit circle at order 8, 1 rad/s, dT = 0.01 (output 2.4e37), and real second-order
sections 1 + a1 z^-1 + a2 z^-2 lose |1 - p|^2 ~ (w_c dT)^2 to the rounding of a1 (|H|^2 off by
1.4e-8 at order 8, 1 rad/s, dT = 1e-4; these sections: 1e-11).
Each section has unit DC gain. Edges: the samples are extended by ``padlen`` samples of ODD
reflection about each end point (2 u[0] - u[j]), which continues a ramp exactly, so Q passes ramps
and constants without a bias at t = 0 or t = T. EVEN reflection (the mirror image) bends a ramp at
the edge and leaves an offset there; a D-type law sees only e', so that offset is never learned away
and becomes a permanent error floor (docs/findings.md: 1e-2). ``padlen`` defaults to the filter's
start-up transient: its slowest mode decays as exp(-sin(pi / 2n) w_c t), so ceil(50 / (w_c dT)) samples
at order 4 (exp(-50 sin(pi / 8)) = 5e-9), scaled by sin(pi / 8) / sin(pi / 2n) at order n to reach the
same 5e-9, capped at N samples (scipy's limit: on a horizon shorter than that transient the edges
keep part of it).

Q is linear and costs O(N) per signal: ``q(u)`` applies it, ``q.transpose(w)`` its exact adjoint
Q^T (the same recursions in reverse order), ``q.matrix(count)`` forms the (count x count) matrix
(O(count^2): only for small problems and tests).

A second kind, ``FirstOrderQFilter`` ("first-order"), is the Q of IterativeLearningControl2.jl's
``HeuristicILC`` and of MATLAB-style heuristic designs: the zero-order-hold sampling of 1 / (s / w_c + 1),
q(z) = (1 - p) / (z - p) with p = exp(-w_c dT), run backward and then forward in time from zero state
(the peer's ``lsim_zerophase``). One pass is strictly causal (a one-sample delay), its lifted matrix T
strictly lower triangular Toeplitz, and the two passes are T (R T R) = T T^T (R the time reversal):
symmetric, |Q| = (1 - p)^2 / |e^{i w dT} - p|^2, and its first output sample is always 0, so an update
filtered by it never moves u_0. Both kinds share the interface of ``ZeroPhaseFilter``; ``make_q_filter``
builds one by its kind's name (``Q_KINDS``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.signal import butter, lfilter, sosfilt, sosfilt_zi, sosfreqz

from symilc.errors import SymilcTypeError, SymilcValueError

PADTYPES = ("odd", "even", "constant")


def _extension(count: int, edge: int, padtype: str) -> sp.csr_array:
    """The (count + 2 edge) x count sparse matrix of scipy's odd/even/constant edge extension."""
    inner = np.arange(count)
    left, right = np.arange(edge, 0, -1), count - 2 - np.arange(edge)      # x[edge..1], x[N-1..N-edge]
    rows = np.arange(count + 2 * edge)
    if padtype == "constant":
        cols = [np.concatenate([np.zeros(edge, int), inner, np.full(edge, count - 1)])]
        vals = [np.ones(rows.size)]
    else:
        cols = [np.concatenate([left, inner, right])]
        vals = [np.concatenate([np.full(edge, -1.0 if padtype == "odd" else 1.0), np.ones(count),
                                np.full(edge, -1.0 if padtype == "odd" else 1.0)])]
        if padtype == "odd":                                                  # + 2 x[0], + 2 x[N]
            cols.append(np.concatenate([np.zeros(edge, int), np.full(edge, count - 1)]))
            vals.append(np.full(2 * edge, 2.0))
            rows = np.concatenate([rows, np.arange(edge), count + edge + np.arange(edge)])
    return sp.csr_array((np.concatenate(vals), (rows, np.concatenate(cols))), shape=(count + 2 * edge, count))


class ZeroPhaseFilter:
    """The interface of a Q-filter: a linear, zero-phase low-pass on the sample grid, applied along time.

    ``q(u, axis)`` applies Q, ``q.transpose(w, axis)`` its exact adjoint, ``q.matrix(count)`` its lifted matrix,
    ``q.frequency_response(omega)`` |Q| at angular frequencies (rad/s, real and >= 0: no phase), ``q.cutoff``
    (rad/s), ``q.sample_time``, ``q.kind`` (the name ``make_q_filter`` takes) and ``q.to_dict()``.
    """

    kind = "abstract"

    def _set_grid(self, cutoff, sample_time) -> None:
        """Check and keep the cutoff (rad/s, finite and > 0) and the sample period dT (> 0)."""
        try:
            cutoff, sample_time = float(cutoff), float(sample_time)
        except (TypeError, ValueError) as exc:
            raise SymilcTypeError("q_filter cutoff", f"is {cutoff!r}", "give the cutoff in rad/s as a number") from exc
        if not np.isfinite(sample_time) or sample_time <= 0:
            raise SymilcValueError("q_filter sample_time", f"is {sample_time}", "give the sample period dT > 0")
        if not (np.isfinite(cutoff) and cutoff > 0):
            raise SymilcValueError("q_filter cutoff", f"is {cutoff} rad/s", "give a cutoff > 0 in rad/s")
        self.cutoff, self.sample_time = cutoff, sample_time

    def _count(self, u: np.ndarray, axis: int) -> int:
        count = u.shape[axis]
        if count < 2:
            raise SymilcValueError("q_filter input", f"has {count} samples", "filter at least 2 samples")
        return count

    def matrix(self, count: int) -> np.ndarray:
        """The lifted (count x count) matrix of Q on a scalar signal of ``count`` samples (O(count^2): small N only)."""
        return self(np.eye(count), axis=0)


class FirstOrderQFilter(ZeroPhaseFilter):
    """IterativeLearningControl2.jl's heuristic Q: ``FirstOrderQFilter(cutoff, sample_time)`` (the module doc).

    q(z) = (1 - p) / (z - p), p = exp(-cutoff dT): the zero-order-hold sampling of 1 / (tau s + 1) with
    tau = 1 / cutoff (the peer's ``c2d(tf(1, [tau, 1]), Ts)``), run backward then forward from zero state. Q = T T^T
    with T the strictly lower triangular Toeplitz matrix of one pass, T[i, j] = (1 - p) p^(i - j - 1) for i > j.

    Parameters
    ----------
    cutoff : float
        1 / tau in rad/s (> 0; |Q| = 1/2 near it when cutoff dT is small).
    sample_time : float
        The sample period dT > 0.
    """

    kind = "first-order"
    order = 1

    def __init__(self, cutoff: float, sample_time: float):
        self._set_grid(cutoff, sample_time)
        self.pole = float(np.exp(-self.cutoff * self.sample_time))

    def _pass(self, u: np.ndarray) -> np.ndarray:
        """T u along axis 0: y[i] = p y[i-1] + (1 - p) u[i-1], y[0] = 0 (zero state)."""
        return lfilter([0.0, 1.0 - self.pole], [1.0, -self.pole], u, axis=0)

    def __call__(self, u: np.ndarray, axis: int = -2) -> np.ndarray:
        """Q u = T R T R u along ``axis`` (default time, the second-to-last axis): backward, then forward."""
        u = np.moveaxis(np.asarray(u, dtype=float), axis, 0)
        self._count(u, 0)
        return np.moveaxis(self._pass(self._pass(u[::-1])[::-1]), 0, axis)

    def transpose(self, w: np.ndarray, axis: int = -2) -> np.ndarray:
        """Q^T w: Q = T T^T is symmetric, so the same two passes (exact)."""
        return self(w, axis)

    def frequency_response(self, omega) -> np.ndarray:
        """|Q(i w)| = (1 - p)^2 / |e^{i w dT} - p|^2 of the two passes away from the edges."""
        z = np.exp(1j * np.atleast_1d(np.asarray(omega, dtype=float)) * self.sample_time)
        return (1.0 - self.pole) ** 2 / np.abs(z - self.pole) ** 2

    def matrix(self, count: int) -> np.ndarray:
        """Q = T T^T formed from T's closed form (exact: Q is linear)."""
        lag = np.subtract.outer(np.arange(count), np.arange(count)) - 1.0
        T = np.where(lag >= 0, (1.0 - self.pole) * self.pole ** np.maximum(lag, 0.0), 0.0)
        return T @ T.T

    def to_dict(self) -> dict:
        return {"kind": self.kind, "cutoff": self.cutoff, "sample_time": self.sample_time}

    def __repr__(self) -> str:
        return (f"FirstOrderQFilter(zoh 1/(s/{self.cutoff:g} + 1), backward-forward from zero state, "
                f"dT={self.sample_time})")


class QFilter(ZeroPhaseFilter):
    """Zero-phase Butterworth low-pass: ``QFilter(cutoff, sample_time, order=4)``; ``q(u)`` filters along time.

    Parameters
    ----------
    cutoff : float
        Cutoff in rad/s, below the Nyquist rate pi / dT (|Q| = 1/2 there: -3 dB per pass).
    sample_time : float
        The sample period dT > 0.
    order : int
        Butterworth order, 1 to 12.
    padtype : str
        "odd" (default and the only bias-free choice), "even" or "constant" (kept to show the offset).
    padlen : int or None
        Samples of reflection at each end; None for the default above.
    """

    kind = "butterworth"

    def __init__(self, cutoff: float, sample_time: float, order: int = 4, padtype: str = "odd",
                 padlen: int | None = None):
        self._set_grid(cutoff, sample_time)
        cutoff, sample_time = self.cutoff, self.sample_time
        nyquist = np.pi / sample_time
        if not cutoff < nyquist:
            raise SymilcValueError("q_filter cutoff", f"is {cutoff} rad/s",
                                   f"give 0 < cutoff < pi/dT = {nyquist:.4g} rad/s (the Nyquist rate)")
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 12:
            raise SymilcValueError("q_filter order", f"is {order!r}", "give an integer order from 1 to 12")
        if padtype not in PADTYPES:
            raise SymilcValueError("q_filter padtype", f"is {padtype!r}", f"use one of {', '.join(PADTYPES)}")
        if padlen is not None and (isinstance(padlen, bool) or not isinstance(padlen, (int, np.integer))
                                   or padlen < 0):
            raise SymilcValueError("q_filter padlen", f"is {padlen!r}", "give a non-negative integer or None")
        self.order = int(order)
        self.padtype = padtype
        _, poles, _ = butter(self.order, cutoff / nyquist, output="zpk")
        self.sos = np.zeros((self.order, 6), dtype=complex)                  # one first-order section per pole
        self.sos[:, 0] = self.sos[:, 1] = (1.0 - poles) / 2.0
        self.sos[:, 3], self.sos[:, 4] = 1.0, -poles
        self._zi = sosfilt_zi(self.sos)
        self._padlen = None if padlen is None else int(padlen)

    def padlen(self, count: int) -> int:
        """Samples of reflection added at each end for a signal of ``count`` samples."""
        decay = np.sin(np.pi / 8) / np.sin(np.pi / (2 * self.order))     # 1 at order 4
        want = (int(np.ceil(50.0 * decay / (self.cutoff * self.sample_time))) if self._padlen is None
                else self._padlen)
        return int(min(max(want, 3 * (self.order + 1)), count - 1))

    def __call__(self, u: np.ndarray, axis: int = -2) -> np.ndarray:
        """Q applied along ``axis`` (default: time, the second-to-last axis of (..., N+1, m) samples).

        scipy's ``sosfiltfilt`` step by step, y = C R F R F_0 E u (see ``transpose``), with the sections'
        steady state (``sosfilt_zi``) computed once per filter instead of on every call, which was half of
        the filter's time in the matrix-free verifier's products (equal to ``sosfiltfilt``:
        tests/test_qfilter.py).
        """
        u = np.moveaxis(np.asarray(u, dtype=float), axis, 0)
        count = self._count(u, 0)
        edge = self.padlen(count)
        shape = u.shape
        x = _extension(count, edge, self.padtype) @ u.reshape(count, -1)     # E
        zi = self._zi[:, :, None]
        y = sosfilt(self.sos, x, axis=0, zi=zi * x[:1])[0]                   # F_0
        y = sosfilt(self.sos, y[::-1], axis=0, zi=zi * y[-1:])[0][::-1]      # R F R
        return np.moveaxis(y[edge:edge + count].real.reshape(shape), 0, axis)   # C

    def transpose(self, w: np.ndarray, axis: int = -2) -> np.ndarray:
        """Q^T applied along ``axis``: the exact adjoint of ``__call__`` (<Q u, w> = <u, Q^T w>), O(N).

        sosfiltfilt is y = C R F R F_0 E u: E the edge extension, F_0 the forward pass started from
        the steady state of its first sample (F + h e_0^T, h the free response of ``sosfilt_zi``), R
        time reversal, F the same pass from that state of its own first sample, C the crop. F is lower
        triangular Toeplitz, so F^T = R F R, and the adjoint is E^T (R F R + e_0 h^T)(F + e_L h_R^T) C^T.
        """
        w = np.moveaxis(np.asarray(w, dtype=float), axis, 0)
        count = self._count(w, 0)
        edge = self.padlen(count)
        length = count + 2 * edge
        shape = w.shape
        flat = w.reshape(count, -1)
        h = sosfilt(self.sos, np.zeros(length), zi=self._zi)[0]                # free response from the unit state
        h[np.abs(h) < np.finfo(float).tiny] = 0.0   # subnormal: the decay stalls there, orders of magnitude above
        #   the true e^(-rate t), which a time weight e^(lambda t) over a long horizon amplifies (adjoint off by 1e108)
        v = np.zeros((length, flat.shape[1]))
        v[edge:edge + count] = flat                                           # C^T
        v1 = sosfilt(self.sos, v, axis=0)                                     # (R F R + ...)^T of the 2nd pass = F
        v1[-1] += h[::-1] @ v
        v2 = sosfilt(self.sos, v1[::-1], axis=0)[::-1]                        # F^T of the 1st pass = R F R
        v2[0] += h @ v1
        out = _extension(count, edge, self.padtype).T @ v2
        return np.moveaxis(np.asarray(out).real.reshape(shape), 0, axis)

    def frequency_response(self, omega) -> np.ndarray:
        """|Q(i w)| = |H(e^{i w dT})|^2 of the forward-backward filter at the angular frequencies ``omega`` (rad/s)."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        _, h = sosfreqz(self.sos, worN=omega * self.sample_time)
        return np.abs(h) ** 2

    def to_dict(self) -> dict:
        return {"kind": self.kind, "cutoff": self.cutoff, "sample_time": self.sample_time, "order": self.order,
                "padtype": self.padtype, "padlen": self._padlen}

    def __repr__(self) -> str:
        return f"QFilter(Butterworth({self.order}), cutoff={self.cutoff} rad/s, dT={self.sample_time}, {self.padtype})"


Q_KINDS = {"butterworth": QFilter, "first-order": FirstOrderQFilter}


def make_q_filter(kind: str, cutoff: float, sample_time: float) -> ZeroPhaseFilter:
    """A Q-filter by its kind's name (what ``--q-kind`` selects).

    Parameters
    ----------
    kind : str
        "butterworth" (``QFilter``, order 4, odd reflection) or "first-order" (``FirstOrderQFilter``).
    cutoff : float
        The cutoff in rad/s.
    sample_time : float
        The problem's sample period dT.

    Returns
    -------
    ZeroPhaseFilter
        The filter; an unknown ``kind`` is a SymilcValueError naming "q_filter kind".
    """
    if kind not in Q_KINDS:
        raise SymilcValueError("q_filter kind", f"is {kind!r}", f"use one of {', '.join(Q_KINDS)}")
    return Q_KINDS[kind](cutoff, sample_time)
