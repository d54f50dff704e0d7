"""What every result object shares: ``success`` and ``message``, a short repr, no truth value, and
``.plot(ax=None)`` returning the matplotlib Figure it drew into.

``bool(result)`` raises TypeError: a result is neither true nor false; ask ``result.success`` (did it
do what it set out to) or, for a Verdict, ``verdict.converges`` (what the sampled map says).
"""

from __future__ import annotations

import numpy as np


class Result:
    """Mixin of symilc's result classes (they define ``success``, ``message`` and ``plot``)."""

    def __bool__(self) -> bool:
        raise TypeError(f"the truth value of a {type(self).__name__} is ambiguous: "
                        "use .success (or, for a Verdict, .converges)")


def shape(arr) -> str:
    """'K x N x r' for an array (or '-' for None)."""
    return "-" if arr is None else " x ".join(str(d) for d in np.shape(arr)) or "scalar"


def short(text: str, width: int = 70) -> str:
    """``text`` cut to ``width`` characters with an ellipsis."""
    text = str(text)
    return text if len(text) <= width else text[:width - 3] + "..."


def axes_for(ax, panels: int, figsize: tuple[float, float]) -> list:
    """The Axes to draw into: ``panels`` new stacked Axes when ``ax`` is None, else the Axes given
    (one Axes or a sequence). Figures are made with the constrained layout, so labels stay inside."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig, axes = plt.subplots(panels, 1, figsize=figsize, layout="constrained", squeeze=False)
        return list(axes[:, 0])
    return list(np.ravel(np.asarray(ax, dtype=object)))


def single_axes(ax, figsize: tuple[float, float] = (6, 3.5)):
    """The one Axes a single-panel ``plot(ax=None)`` draws into: ``ax``, or a new one (``axes_for``)."""
    return axes_for(ax, 1, figsize)[0]


PLOT_POINTS = 1500


def decimated(t: np.ndarray, v: np.ndarray, points: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, v) thinned for a line plot to the smallest and largest sample of each of ``points`` buckets (and
    both ends), in time order: the curve's envelope survives, the figure no longer grows with N.

    Parameters
    ----------
    t, v : arrays (N+1,)
        Sample times and values of one curve.
    points : int
        Buckets; curves of at most 2 points + 2 samples are returned unchanged.

    Returns
    -------
    (t, v) : the kept samples (at most 2 points + 2), O(N) to compute. Norms belong on the full data.
    """
    size = v.size
    if size <= 2 * points + 2:
        return t, v
    step = -(-size // points)
    padded = np.full(points * step, np.nan)
    padded[:size] = v
    blocks = padded.reshape(points, step)
    base = np.arange(points) * step
    finite = np.isfinite(blocks).any(axis=1)
    lo = base[finite] + np.nanargmin(blocks[finite], axis=1)
    hi = base[finite] + np.nanargmax(blocks[finite], axis=1)
    idx = np.unique(np.concatenate([[0, size - 1], lo, hi]))
    return t[idx], v[idx]
