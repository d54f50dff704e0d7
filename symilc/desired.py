"""The desired trajectory of Assumption 1: x_d and u_d on [0, T + tau2] from y_d.

    x_d'(t) = f(x_d(t), x_d(t - tau), t) + B(t) u_d(t),   y_d(t) = g(x_d(t), t)        (2)

u_d = (B^T B)^{-1} B^T (x_d' - f); the residual (I - Itilde)(x_d' - f) must vanish for (2) to hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from symilc.errors import SymilcValueError


@dataclass
class DesiredTrajectory:
    """x_d, u_d sampled at ``timepts``; ``residual`` is ||(I - Itilde)(x_d' - f)|| per time."""

    timepts: np.ndarray
    x: np.ndarray          # (len, n)
    xdot: np.ndarray       # (len, n)
    u: np.ndarray          # (len, m)
    residual: np.ndarray   # (len,)
    method: str
    delay: float
    success: bool = True
    message: str = ""
    folds: list = field(default_factory=list)


def desired_trajectory(problem, timepts=None, delay: float | None = None, params=None) -> DesiredTrajectory:
    """x_d, u_d at ``timepts`` (default: the sample grid extended to cover [0, T + tau2]).

    Uses the model's symbolic ``desired_state``; x_d(t - tau) for t < tau is the same expression
    continued to negative time.
    """
    plant = problem.plant
    if problem.desired_state is None:
        raise SymilcValueError("desired_state", f"model {problem.name!r} gives no x_d(t)",
                               "add desired_state= to the Problem (symilc cannot yet solve g(x, t) = y_d(t) for it)")
    if timepts is None:
        timepts = extended_timepts(problem)
    timepts = np.asarray(timepts, dtype=float).reshape(-1)
    delay = problem.delay if delay is None else problem.check_delay(delay)
    params = plant.nominal_params if params is None else np.asarray(params, dtype=float)
    t = plant.t
    xd_expr = problem.desired_state
    xd_dot = ca.jacobian(xd_expr, t)
    fn = plant.functions()
    xd_delay = ca.substitute(xd_expr, t, t - delay)
    drift = fn.f(t, xd_expr, xd_delay, params)
    Bt = fn.B(t, params)
    gap = xd_dot - drift
    u_d = ca.solve(Bt.T @ Bt, Bt.T @ gap)
    residual = ca.norm_2(gap - Bt @ u_d)
    evaluate = ca.Function("desired", [t], [xd_expr, xd_dot, u_d, residual]).map(timepts.size)
    x, xdot, u, res = (np.asarray(a) for a in evaluate(timepts))
    res = res.reshape(-1)
    worst = float(np.max(res)) if res.size else 0.0
    ok = worst <= 1e-8 * max(1.0, float(np.max(np.abs(xdot))))
    message = ("x_d is realizable: (2) holds with u_d = (B^T B)^{-1} B^T (x_d' - f)" if ok else
               f"x_d is not realizable: (I - Itilde)(x_d' - f) reaches {worst:.3g} "
               f"at t = {timepts[int(np.argmax(res))]:.4g}")
    return DesiredTrajectory(timepts, x.T, xdot.T, u.T, res, "symbolic", delay, ok, message)


def extended_timepts(problem, per_sample: int = 1) -> np.ndarray:
    """A uniform grid of spacing dT/per_sample on [0, T + tau2] (the end point included)."""
    step = problem.sample_time / per_sample
    end = problem.horizon + problem.delay_bounds[1]
    count = int(np.ceil(end / step - 1e-9))
    return np.append(np.arange(count) * step, end)
