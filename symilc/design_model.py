"""The design model of the model-based laws: its scenarios, its point, its linearizations and G d, G^T w.

A model-based law (``symilc.model_laws``) predicts e_{k+1} ~ e_k - G d with G = [J_u, J_x0 P0] of the design
model's trial (``symilc.sensitivities``) at every scenario (delay, parameters, weight); this mixin owns where G
is taken and the products with it on the decision vector d = (vec du, c). It reads the law's ``problem``,
``count``, ``m``, ``r``, ``n``, ``delay``, ``params``, ``P0``, ``dense``, ``disturbances``, ``substeps`` and
``compile``.
"""

from __future__ import annotations

import numpy as np

from symilc.condition import parameter_scenarios
from symilc.errors import SymilcTypeError, SymilcValueError
from symilc.problem import as_floats, as_vector
from symilc.sensitivities import linearize_trial


def weight_vector(value, width: int, field: str, positive: bool) -> np.ndarray:
    """``value`` as ``width`` finite weights (> 0, or >= 0 when not ``positive``), one number broadcast; else a
    SymilcValueError naming ``field``."""
    arr = as_floats(value, field, f"give a number or {width} numbers")
    arr = np.broadcast_to(arr, (width,)) if arr.ndim == 0 or arr.size == 1 else arr.reshape(-1)
    lowest = "> 0" if positive else ">= 0"
    if arr.shape != (width,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0 if positive else arr < 0):
        raise SymilcValueError(field, f"is {np.asarray(value).tolist()!r}",
                               f"give a finite number {lowest}, or {width} of them (one per channel)")
    return np.array(arr, dtype=float)


def bound_vector(value, m: int, field: str) -> np.ndarray | None:
    """None, or ``value`` as ``m`` positive bounds (one per channel)."""
    return None if value is None else weight_vector(value, m, field, positive=True)


class DesignModel:
    """Design point and linearization of a model-based law (the module doc)."""

    def _scenarios(self, scenarios, weights) -> list[tuple[float, np.ndarray, float]]:
        """(delay, params, weight) of every scenario model; the design point alone when ``scenarios`` is None."""
        p = self.problem
        if scenarios is None:
            if weights is not None:
                raise SymilcValueError("weights", "are given without scenarios", "give scenarios= too, or no weights")
            return [(self.delay, self.params, 1.0)]
        if isinstance(scenarios, str):
            if scenarios != "vertices":
                raise SymilcValueError("scenarios", f"is {scenarios!r}",
                                       "give 'vertices' (tau1, mid, tau2 x parameter vertices) or (delay, params) pairs")
            tau1, tau2 = p.delay_bounds
            delays = sorted({tau1, 0.5 * (tau1 + tau2), tau2})
            pairs = [(d, q) for d in delays for q in parameter_scenarios(p.plant)]
        else:
            try:
                pairs = [(p.check_delay(d, "scenarios"), as_vector(q, "scenarios", len(p.plant.parameters)))
                         for d, q in scenarios]
            except (TypeError, ValueError) as exc:
                if isinstance(exc, SymilcValueError):
                    raise
                raise SymilcTypeError("scenarios", f"is {scenarios!r}", "give a list of (delay, params) pairs") from exc
        w = np.ones(len(pairs)) if weights is None else weight_vector(weights, len(pairs), "weights", positive=True)
        w = w / w.sum()
        return [(float(d), np.asarray(q, dtype=float), float(wi)) for (d, q), wi in zip(pairs, w, strict=True)]

    def _point(self, point) -> tuple[np.ndarray, np.ndarray]:
        """(u, x0) of the design linearization: x_d, u_d ("desired"), the first trial ("first"), or given."""
        p = self.problem
        if isinstance(point, str):
            if point == "first":
                return p.u0, p.x0
            if point == "desired":
                from symilc.desired import desired_trajectory, resample

                desired = desired_trajectory(p, delay=self.delay, params=self.params)
                if not desired.success:
                    raise SymilcValueError("point", f"no desired trajectory to linearize along ({desired.message})",
                                           "use point='first' (the first trial) or give (u, x0)")
                near = resample(p, desired, p.timepts, self.delay, self.params)
                return p.input_samples(near.u, "u_d"), near.x[0]
            raise SymilcValueError("point", f"is {point!r}", "give 'desired', 'first' or a pair (u, x0)")
        try:
            u, x0 = point
        except (TypeError, ValueError) as exc:
            raise SymilcTypeError("point", f"is a {type(point).__name__}", "give 'desired', 'first' or (u, x0)") from exc
        return p.input_samples(u, "point"), as_vector(x0, "point", self.n)

    def _linearize(self, u, x0) -> list:
        """[(linearization, weight, G)] per scenario at (u, x0); G dense when the law solves densely, else None."""
        return self._with_matrices(self._trials(u, x0))

    def _trials(self, u, x0) -> list:
        """[(linearization, weight)] per scenario: the design model's trials at (u, x0), J as products."""
        return [(linearize_trial(self.problem, u, x0, delay=delay, params=params, disturbances=self.disturbances,
                                 substeps=self.substeps, compile=self.compile), w) for delay, params, w in self.scenarios]

    def _with_matrices(self, trials) -> list:
        """The trials with their dense G = [J_u, J_x0 P0] when the law solves densely (else None)."""
        models = []
        for lin, w in trials:
            G = None
            if self.dense:
                dy_du, dy_dx0 = lin.dense()
                G = np.hstack([dy_du, dy_dx0 @ self.P0])
            models.append((lin, w, G))
        return models

    # --- G d and G^T w on the decision vector d = (vec du, c) ---------------------------------------
    @property
    def size(self) -> int:
        return self.count * self.m + self.P0.shape[1]

    def _apply(self, lin, G, d: np.ndarray) -> np.ndarray:
        """G d for d (K, size) -> (K, (N+1) r)."""
        if G is not None:
            return d @ G.T
        du = d[:, :self.count * self.m].reshape(-1, self.count, self.m)
        return lin.jvp(du, d[:, self.count * self.m:] @ self.P0.T).reshape(d.shape[0], -1)

    def _adjoint(self, lin, G, w: np.ndarray) -> np.ndarray:
        """G^T w for w (K, (N+1) r) -> (K, size)."""
        if G is not None:
            return w @ G
        gu, gx = lin.vjp(w.reshape(-1, self.count, self.r))
        return np.hstack([gu.reshape(w.shape[0], -1), gx @ self.P0])
