"""The dense, deterministic sample of the parameter box and the worst points a cheap quantity finds on it.

A sampled map costs one trial Jacobian; (7)'s rho, the initial-state factor (6) and the frozen-time factor r(w) cost
a few matrix norms per parameter point. So verify evaluates the cheap quantities on ``Budget.dense_points``
scrambled Sobol points of the box (``parameter_sample``, seeded from ``Budget.seed`` + 6: the same points for the
same budget), and their worst points go where the expensive evaluations go: they seed the sampled-map search
(``CheapSample.seeds``) and are the first interior checks of the box certificate's cells (``CheapSample.ranked``).

A sample is not a proof: a maximum narrower than the sample's spacing (about (1 / dense_points)^(1 / n_p) of each
parameter's range) can fall between its points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from symilc.errors import SymilcValueError


def parameter_sample(bounds: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, n_p): the first ``count`` points of a scrambled Sobol sequence (seed ``seed``) in the box ``bounds``
    ((n_p, 2) lower and upper bounds; a parameter with equal bounds keeps its value); (0, 0) without parameters."""
    bounds = np.asarray(bounds, dtype=float).reshape(-1, 2)
    if bounds.shape[0] == 0:
        return np.zeros((0, 0))
    if count < 1:
        raise SymilcValueError("budget.dense_points", f"is {count}", "give at least 1 point")
    unit = qmc.Sobol(bounds.shape[0], scramble=True, seed=seed).random_base2(int(np.ceil(np.log2(count))))[:count]
    return bounds[:, 0] + unit * (bounds[:, 1] - bounds[:, 0])


@dataclass(frozen=True)
class CheapSample:
    """Cheap quantities on a sample of the parameter box: ``points`` (S, n_p), ``values`` {name: (S,)} (larger is
    worse; a non-finite value counts as the worst), ``bounds`` (n_p, 2) of the box."""

    points: np.ndarray
    values: dict
    bounds: np.ndarray

    def order(self, name: str) -> np.ndarray:
        """The indices of ``points``, worst ``name`` first (ties in the sample's order)."""
        value = np.nan_to_num(np.asarray(self.values[name], dtype=float), nan=np.inf)
        return np.argsort(-value, kind="stable")

    def ranked(self) -> np.ndarray:
        """(S, n_p): every point once, the quantities' rankings interleaved (the worst of each quantity, then the
        second worst of each, ...): the points to look at first."""
        orders = [self.order(name) for name in sorted(self.values)]
        seen, out = set(), []
        for row in zip(*orders, strict=True):
            for i in row:
                if int(i) not in seen:
                    seen.add(int(i))
                    out.append(int(i))
        return self.points[out] if out else self.points[:0]

    def informative(self) -> list[str]:
        """The quantities that differ across the sample (more than 1e-12, relative): one that is the same at every
        point points nowhere."""
        out = []
        for name in sorted(self.values):
            value = np.asarray(self.values[name], dtype=float)
            if not (np.all(np.isfinite(value)) and np.ptp(value) <= 1e-12 * max(1.0, float(np.max(np.abs(value))))):
                out.append(name)
        return out

    def seeds(self, count: int, spacing: float) -> list[tuple[float, ...]]:
        """Up to ``count`` points per quantity, its worst first, each at least ``spacing`` (a fraction of each
        parameter's range, in the largest coordinate) from the seeds taken before it: distinct maxima, not one
        maximum's neighbours; none from a quantity that is not ``informative``."""
        span = np.where(self.bounds[:, 1] > self.bounds[:, 0], self.bounds[:, 1] - self.bounds[:, 0], 1.0)
        scaled = self.points / span
        chosen: list[int] = []
        for name in self.informative():
            taken = 0
            for i in self.order(name):
                if taken >= count:
                    break
                if int(i) in chosen or all(np.max(np.abs(scaled[i] - scaled[j])) >= spacing for j in chosen):
                    chosen += [] if int(i) in chosen else [int(i)]
                    taken += 1
        return [tuple(float(v) for v in self.points[i]) for i in chosen]
