"""The one estimator of an asymptotic rate per iteration: rate = (d_stop / d_start)^(1 / (stop - start)).

``contraction_rate(d)`` takes a positive sequence d_k (for instance ||e_{k+1} - e_k|| of a learning run, or the
accumulated growth of a renormalized perturbation) and fits it on its geometric phase:

- a sequence that falls below ``start`` x its peak after the peak: from there until it falls below ``floor``
  x its peak (round-off) or ends;
- otherwise (growing, or not yet two orders down): its second half (after the transient).

``settled`` says whether the rates over the two halves of that phase agree within ``settle``: a rate
that has not settled is a transient, not an asymptotic rate, and is reported as such.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RateEstimate:
    """``rate`` per iteration over iterations [start, stop] of the sequence (nan when fewer than ``minimum``)."""

    rate: float
    start: int
    stop: int
    settled: bool
    halves: tuple[float, float]

    @property
    def span(self) -> int:
        return self.stop - self.start

    def describe(self) -> str:
        if not np.isfinite(self.rate):
            return "too few iterations to fit a rate"
        state = "settled" if self.settled else (f"not settled: {self.halves[0]:.4g} then {self.halves[1]:.4g} "
                                                 "over the two halves")
        return f"{self.rate:.4g} per iteration over k = {self.start}..{self.stop} ({state})"


def contraction_rate(values, floor: float = 1e-9, start: float = 1e-2, minimum: int = 5, settle: float = 0.02,
                     logs: bool = False) -> RateEstimate:
    """Asymptotic rate per iteration of the positive sequence ``values`` (``logs``: values are log d_k).

    Parameters
    ----------
    values : array_like
        d_k > 0 (or log d_k with ``logs=True``); the sequence is cut at its first non-finite entry.
    floor : float
        The phase ends where d_k < floor x peak (round-off); 0 for a sequence without a floor.
    start : float
        The phase starts where d_k < start x peak after the peak (the transient has passed).
    minimum : int
        Fewer iterations in the phase give rate nan.
    settle : float
        Relative agreement of the rates over the phase's two halves for ``settled``.

    Returns
    -------
    RateEstimate
    """
    arr = np.asarray(values, dtype=float).reshape(-1)
    with np.errstate(divide="ignore"):
        lg = arr if logs else np.log(np.where(arr > 0, arr, np.nan))
    bad = np.flatnonzero(~np.isfinite(lg))
    lg = lg[:bad[0]] if bad.size else lg
    nan = RateEstimate(float("nan"), 0, max(lg.size - 1, 0), False, (float("nan"), float("nan")))
    if lg.size < 2:
        return nan
    peak = int(np.argmax(lg))
    after = np.flatnonzero(lg[peak:] < lg[peak] + np.log(start))
    if after.size:
        first = peak + int(after[0])
        below = np.flatnonzero(lg[first:] < lg[peak] + np.log(floor)) if floor > 0 else np.zeros(0, int)
        last = first + int(below[0]) if below.size else lg.size - 1
    else:
        first, last = lg.size // 2, lg.size - 1
    if last - first < minimum:
        return RateEstimate(float("nan"), first, last, False, (float("nan"), float("nan")))
    mid = (first + last) // 2
    rate = float(np.exp((lg[last] - lg[first]) / (last - first)))
    halves = (float(np.exp((lg[mid] - lg[first]) / (mid - first))), float(np.exp((lg[last] - lg[mid]) / (last - mid))))
    settled = abs(halves[1] - halves[0]) <= settle * max(halves)
    return RateEstimate(rate, first, last, bool(settled), halves)
