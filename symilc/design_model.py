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
from symilc.desired import DesiredTrajectory
from symilc.errors import SymilcTypeError, SymilcValueError, check_choice
from symilc.problem import as_floats, as_vector
from symilc.sensitivities import linearize_trial

POINTS = ("auto", "desired", "fixed point", "first")   # the named linearization points of a model-based law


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
        """(u, x0) of the design linearization: x_d, u_d ("desired"), the first trial ("first"), the model's own
        fixed point ("fixed point", ``fixed_point``), or given; "auto": the first trial for a plant
        linear in the state (J is the same everywhere), else x_d, u_d when there is an x_d, else the fixed point."""
        p = self.problem
        if isinstance(point, str):
            from symilc.desired import desired_trajectory, resample

            check_choice(point, POINTS, "point")
            if point == "auto" and p.plant.is_linear:
                point = "first"
            if point == "first":
                return p.u0, p.x0
            desired = desired_trajectory(p, delay=self.delay, params=self.params) if point != "fixed point" else None
            if point == "fixed point" or (point == "auto" and not desired.success):
                found = fixed_point(p, delay=self.delay, params=self.params)
                return p.input_samples(found.u, "u"), found.x[0]
            if not desired.success:
                raise SymilcValueError("point", f"no desired trajectory to linearize along ({desired.message})",
                                       "use point='fixed point' (the model's own), 'first' (the first trial) "
                                       "or give (u, x0)")
            near = resample(p, desired, p.timepts, self.delay, self.params)
            return p.input_samples(near.u, "u_d"), near.x[0]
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


# --- the model's own fixed point: where a model-based law is linearized without x_d ---------------------------

def fixed_point(problem, delay: float | None = None, params=None, iterations: int = 30, tol: float = 1e-8,
                damping: float = 1e-14, dense_size: int = 1500, lsqr_steps: int = 2000) -> DesiredTrajectory:
    """The input a model-based law converges to on the model, and its trajectory: Gauss-Newton on the model.

    Minimizes ||y_d - y(u, x_1(0))||^2 over the input samples u (x(0) kept at x_1(0)) from the first trial u_1:
    u <- u + du with du the least-squares solution of J_u du = y_d - y(u): minimum-norm on the dense J_u (numpy's
    SVD-based lstsq) up to ``dense_size`` input samples, else scipy's LSQR on J v and J^T w of the trial with
    ``damping`` ||du||^2, at most ``lsqr_steps`` steps. It stops when max |y_d - y| <= ``tol`` (1 + max |y_d|), when
    ||y_d - y|| decreased by less than 0.1 % in a step (the least-squares minimum), when the step is below
    ``tol`` relative to u, or after ``iterations`` steps. For a plant that is linear in the state
    (``plant.is_linear``) the trial is affine and one step reaches the least-squares input. It is the point the
    verifier linearizes a model-based law at when there is no x_d (r < n, relative degree above one): a law
    that drives e_k to its least-squares minimum on the model has it as a fixed point.

    Returns a DesiredTrajectory (method "fixed point") on the sample grid, ``success`` when the steps settled;
    ``residual`` is |y_d - y| per sample (not (2)'s residual: no x_d is claimed).
    """
    from scipy.interpolate import CubicSpline
    from scipy.sparse.linalg import lsqr

    plant = problem.plant
    delay = problem.delay if delay is None else problem.check_delay(delay)
    params = plant.nominal_params if params is None else np.asarray(params, dtype=float)
    u, x0, yd = problem.u0.copy(), problem.x0, problem.reference_samples()
    steps, settled, last, lin = 0, False, np.inf, None
    for step in range(1, iterations + 1):
        steps = step
        lin = linearize_trial(problem, u, x0, delay=delay, params=params)
        e = yd - lin.y
        size = float(np.linalg.norm(e))
        if float(np.max(np.abs(e))) <= tol * (1.0 + float(np.max(np.abs(yd)))) or size >= (1.0 - 1e-3) * last:
            settled = True   # tracks y_d, or the least-squares error no longer decreases
            break
        if u.size <= dense_size:   # a dense least-squares solve: J's conditioning (dT^k at degree k) costs it nothing
            J = lin.dense()[0]
            du = np.linalg.lstsq(J, e.reshape(-1), rcond=1e-13)[0].reshape(u.shape)
        else:
            du = lsqr(lin.operator(), e.reshape(-1), damp=np.sqrt(damping), atol=1e-14, btol=1e-14,
                      iter_lim=lsqr_steps)[0].reshape(u.shape)
        u, last, lin = u + du, size, None   # lin was at the previous u
        if plant.is_linear or np.linalg.norm(du) <= tol * max(1.0, np.linalg.norm(u)):
            settled = True
            break
    if lin is None:   # the loop did not stop where it had just linearized
        lin = linearize_trial(problem, u, x0, delay=delay, params=params)
    miss = np.linalg.norm(yd - lin.y, axis=1)
    t = problem.timepts
    spline = CubicSpline(t, lin.x, axis=0)
    message = (f"the model's own fixed point by Gauss-Newton on the model ({steps} step(s), "
               f"{'settled' if settled else 'not settled'}): max |y_d - y| = {float(np.max(miss)):.3g}")
    return DesiredTrajectory(t, lin.x, spline(t, 1), u, miss, "fixed point", float(delay), settled, message,
                             spline=spline)
