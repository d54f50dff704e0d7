"""The zero-phase low-pass Q-filter applied to every learning update: u_{k+1} = Q[u_k + Delta u_k].

Q is a Butterworth low-pass of a given order and cutoff (rad/s), run forward and backward
(``scipy.signal.filtfilt``), so its frequency response is |H(w)|^2: real, non-negative, unit DC gain,
no phase. Edges: the samples are extended by ``padlen`` samples of ODD reflection about each end
point (2 u[0] - u[j]), which continues a ramp exactly, so Q passes ramps and constants without a
bias at t = 0 or t = T. EVEN reflection (the mirror image) bends a ramp at the edge and leaves an
offset there; a D-type law sees only e', so that offset is never learned away and becomes a
permanent error floor (FINDINGS.md: 1e-2). ``padlen`` defaults to the filter's start-up transient,
ceil(50 / (w_c dT)) samples (its slowest mode, exp(-cos(3 pi / 8) w_c t) for order 4, has then decayed
to about 5e-9), capped at N samples.
Q is linear: ``matrix(count)`` returns its lifted (count x count) matrix.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt

from symilc.errors import SymilcTypeError, SymilcValueError

PADTYPES = ("odd", "even", "constant")


class QFilter:
    """Zero-phase Butterworth low-pass: ``QFilter(cutoff, sample_time, order=4)``; ``q(u)`` filters along time.

    ``cutoff`` in rad/s (must lie below the Nyquist rate pi / dT); ``padtype`` "odd" (default and the
    only bias-free choice), "even" or "constant" (kept to demonstrate the offset); ``padlen`` None for
    the default above.
    """

    def __init__(self, cutoff: float, sample_time: float, order: int = 4, padtype: str = "odd",
                 padlen: int | None = None):
        try:
            cutoff, sample_time = float(cutoff), float(sample_time)
        except (TypeError, ValueError) as exc:
            raise SymilcTypeError("q_filter cutoff", f"is {cutoff!r}", "give the cutoff in rad/s as a number") from exc
        if not np.isfinite(sample_time) or sample_time <= 0:
            raise SymilcValueError("q_filter sample_time", f"is {sample_time}", "give the sample period dT > 0")
        nyquist = np.pi / sample_time
        if not (np.isfinite(cutoff) and 0 < cutoff < nyquist):
            raise SymilcValueError("q_filter cutoff", f"is {cutoff} rad/s",
                                   f"give 0 < cutoff < pi/dT = {nyquist:.4g} rad/s (the Nyquist rate)")
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 12:
            raise SymilcValueError("q_filter order", f"is {order!r}", "give an integer order from 1 to 12")
        if padtype not in PADTYPES:
            raise SymilcValueError("q_filter padtype", f"is {padtype!r}", f"use one of {', '.join(PADTYPES)}")
        if padlen is not None and (isinstance(padlen, bool) or not isinstance(padlen, (int, np.integer))
                                   or padlen < 0):
            raise SymilcValueError("q_filter padlen", f"is {padlen!r}", "give a non-negative integer or None")
        self.cutoff = cutoff
        self.sample_time = sample_time
        self.order = int(order)
        self.padtype = padtype
        self.b, self.a = butter(self.order, cutoff / nyquist)
        self._padlen = None if padlen is None else int(padlen)

    def padlen(self, count: int) -> int:
        """Samples of reflection added at each end for a signal of ``count`` samples."""
        want = (int(np.ceil(50.0 / (self.cutoff * self.sample_time))) if self._padlen is None else self._padlen)
        return int(min(max(want, 3 * (self.order + 1)), count - 1))

    def __call__(self, u: np.ndarray, axis: int = -2) -> np.ndarray:
        """Q applied along ``axis`` (default: time, the second-to-last axis of (..., N+1, m) samples)."""
        u = np.asarray(u, dtype=float)
        count = u.shape[axis]
        if count < 2:
            raise SymilcValueError("q_filter input", f"has {count} samples", "filter at least 2 samples")
        return filtfilt(self.b, self.a, u, axis=axis, padtype=self.padtype, padlen=self.padlen(count))

    def frequency_response(self, omega) -> np.ndarray:
        """|Q(i w)| = |H(e^{i w dT})|^2 of the forward-backward filter at the angular frequencies ``omega`` (rad/s)."""
        z = np.exp(-1j * np.asarray(omega, dtype=float) * self.sample_time)
        h = np.polyval(self.b[::-1], z) / np.polyval(self.a[::-1], z)
        return np.abs(h) ** 2

    def matrix(self, count: int) -> np.ndarray:
        """The lifted (count x count) matrix of Q on a scalar signal of ``count`` samples."""
        return self(np.eye(count), axis=0)

    def to_dict(self) -> dict:
        return {"cutoff": self.cutoff, "sample_time": self.sample_time, "order": self.order,
                "padtype": self.padtype, "padlen": self._padlen}

    def __repr__(self) -> str:
        return f"QFilter(Butterworth({self.order}), cutoff={self.cutoff} rad/s, dT={self.sample_time}, {self.padtype})"
