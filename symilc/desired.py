"""The desired trajectory of Assumption 1: x_d and u_d on [0, T + tau2] from y_d.

    x_d'(t) = f(x_d(t), x_d(t - tau), t) + B(x_d(t), t) u_d(t),   y_d(t) = g(x_d(t), t)        (2)

x_d comes (a) from the model's symbolic ``desired_state``, (b) when r = n, from Newton
continuation of g(x, t) = y_d(t) in t (forward from roots at t = 0 and backward from roots at
t = T + tau2), with folds (det g_x -> 0) reported, or (c) from a CasADi NLP (IPOPT) fitting y_d
subject to the dynamics. u_d = (B^T B)^{-1} B^T (x_d' - f); the residual
(I - Itilde)(x_d' - f) must vanish for (2) to hold.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from symilc import pointwise
from symilc.errors import SymilcValueError, check_choice

METHODS = ("auto", "symbolic", "continuation", "nlp")


@dataclass
class Branch:
    """One continuation branch of g(x, t) = y_d(t): from ``start_time`` toward ``end_time``.

    ``fold_time`` is the last time reached when the branch folded (det g_x -> 0, Newton failed or
    the branch jumped), None when it covered the interval. ``size`` is max |x|_inf along it.
    """

    direction: str
    start_time: float
    start: np.ndarray
    end_time: float
    fold_time: float | None
    size: float
    timepts: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    xdot: np.ndarray = field(repr=False)

    @property
    def covers(self) -> bool:
        return self.fold_time is None


@dataclass
class DesiredTrajectory:
    """x_d, u_d sampled at ``timepts``; ``residual`` is ||(I - Itilde)(x_d' - f)|| per time.

    ``evaluate(t)`` gives x_d and x_d' anywhere on the covered interval (exactly for a symbolic
    x_d, by cubic Hermite interpolation of the continuation's fine samples otherwise).
    ``branches`` lists every continuation branch tried (empty for a symbolic x_d).
    """

    timepts: np.ndarray
    x: np.ndarray          # (len, n)
    xdot: np.ndarray       # (len, n)
    u: np.ndarray          # (len, m)
    residual: np.ndarray   # (len,)
    method: str
    delay: float
    success: bool = True
    message: str = ""
    branches: list = field(default_factory=list)
    exact: ca.Function | None = field(default=None, repr=False)
    spline: CubicHermiteSpline | CubicSpline | None = field(default=None, repr=False)

    @property
    def folds(self) -> list[tuple[str, float]]:
        """(direction, time) of every branch that folded."""
        return [(b.direction, b.fold_time) for b in self.branches if b.fold_time is not None]

    def evaluate(self, timepts) -> tuple[np.ndarray, np.ndarray]:
        """x_d(t) and x_d'(t) at ``timepts``, each (len, n)."""
        t = np.asarray(timepts, dtype=float).reshape(-1)
        if self.exact is not None:
            x, xdot = (a.T for a in pointwise.evaluate(self.exact, t.size, t))
            return x.reshape(t.size, -1), xdot.reshape(t.size, -1)
        if self.spline is None:
            raise SymilcValueError("desired trajectory", "has no x_d to evaluate", "compute it first")
        lo, hi = self.spline.x[0], self.spline.x[-1]
        if t.size and (t.min() < lo - 1e-12 or t.max() > hi + 1e-12):
            raise SymilcValueError("timepts", f"reach outside [{lo:.4g}, {hi:.4g}] where x_d is known",
                                   "evaluate x_d within the interval it was computed on")
        return self.spline(t), self.spline(t, 1)


def desired_trajectory(problem, timepts=None, delay: float | None = None, params=None, method: str = "auto",
                       starts=None, step: float | None = None) -> DesiredTrajectory:
    """x_d, u_d at ``timepts`` (default: the sample grid extended to cover [0, T + tau2]).

    ``method``: "symbolic" (the model's ``desired_state``; x_d(t - tau) for t < tau is the same
    expression continued to negative time), "continuation" (r = n; ``starts`` are initial guesses,
    default x_1(0) and a grid, ``step`` the continuation step, default dT/2; x_d(t - tau) for
    t < tau is the constant x_d(0), the plant's default history), "nlp" (any r: ``fit_output``), or
    "auto" (symbolic when the model gives x_d, else continuation when r = n, else nlp).
    """
    plant = problem.plant
    check_choice(method, METHODS, "method")
    if method == "auto":
        method = ("symbolic" if problem.desired_state is not None else
                  "continuation" if plant.r == plant.n else "nlp")
    if timepts is None:
        timepts = extended_timepts(problem)
    timepts = np.asarray(timepts, dtype=float).reshape(-1)
    delay = problem.delay if delay is None else problem.check_delay(delay)
    params = plant.nominal_params if params is None else np.asarray(params, dtype=float)
    if method == "symbolic":
        if problem.desired_state is None:
            raise SymilcValueError("desired_state", f"model {problem.name!r} gives no x_d(t)",
                                   "add desired_state= to the Problem, or use method='continuation' (r = n)")
        t = plant.t
        exact = ca.Function("x_d", [t], [problem.desired_state, ca.jacobian(problem.desired_state, t)])
        desired = DesiredTrajectory(timepts, np.empty(0), np.empty(0), np.empty(0), np.empty(0), "symbolic", delay,
                                    exact=exact)
        x, xdot = desired.evaluate(timepts)
        x_lag, _ = desired.evaluate(timepts - delay)
    else:
        desired = (continue_output(problem, params=params, starts=starts, step=step) if method == "continuation"
                   else fit_output(problem, params=params, delay=delay))
        desired.delay = delay
        if not desired.success:
            return desired
        x, xdot = desired.evaluate(timepts)
        x_lag, _ = desired.evaluate(np.maximum(timepts - delay, 0.0))
    u, res = _input_and_residual(plant, timepts, x, xdot, x_lag, params)
    worst = float(np.max(res)) if res.size else 0.0
    # an NLP x_d satisfies (2) only to the collocation's accuracy
    ok = worst <= (1e-3 if method == "nlp" else 1e-8) * max(1.0, float(np.max(np.abs(xdot))))
    message = ("x_d is realizable: (2) holds with u_d = (B^T B)^{-1} B^T (x_d' - f)"
               + (f" (to the collocation accuracy: residual {worst:.2g})" if method == "nlp" else "") if ok else
               f"x_d is not realizable: (I - Itilde)(x_d' - f) reaches {worst:.3g} "
               f"at t = {timepts[int(np.argmax(res))]:.4g}")
    if desired.message:
        message = f"{desired.message}; {message}"
    desired.timepts, desired.x, desired.xdot, desired.u, desired.residual = timepts, x, xdot, u, res
    desired.success, desired.message = ok, message
    return desired


def resample(problem, desired: DesiredTrajectory, timepts, delay: float, params=None) -> DesiredTrajectory:
    """The same x_d at other ``timepts``, with u_d and the residual for true delay ``delay``. A model's fixed
    point (``fixed_point``) keeps its input and trajectory on its sample grid (there is no x_d to resample)."""
    plant = problem.plant
    timepts = np.asarray(timepts, dtype=float).reshape(-1)
    if desired.method == "fixed point":
        if not (timepts.shape == desired.timepts.shape and np.allclose(timepts, desired.timepts)):
            raise SymilcValueError("timepts", "differ from the fixed point's sample grid",
                                   "resample a model's fixed point on its own sample grid only")
        return dataclasses.replace(desired, delay=float(delay))
    params = plant.nominal_params if params is None else np.asarray(params, dtype=float)
    x, xdot = desired.evaluate(timepts)
    lag = timepts - delay if desired.exact is not None else np.maximum(timepts - delay, 0.0)
    x_lag, _ = desired.evaluate(lag)
    u, res = _input_and_residual(plant, timepts, x, xdot, x_lag, params)
    return DesiredTrajectory(timepts, x, xdot, u, res, desired.method, float(delay), desired.success, desired.message,
                             desired.branches, desired.exact, desired.spline)


def _input_and_residual(plant, timepts, x, xdot, x_lag, params):
    """u_d = (B^T B)^{-1} B^T (x_d' - f) and ||(I - Itilde)(x_d' - f)|| at each time."""
    fn = plant.functions()
    K = timepts.size
    drift = pointwise.evaluate(fn.f, K, timepts, x.T, x_lag.T, params)[0].T.reshape(K, plant.n)
    Bt = fn.input_matrices(timepts, x, params)
    gap = xdot - drift
    u = np.stack([np.linalg.lstsq(Bk, gk, rcond=None)[0] for Bk, gk in zip(Bt, gap, strict=True)])
    res = np.linalg.norm(gap - np.einsum("kij,kj->ki", Bt, u), axis=1)
    return u, res


def extended_timepts(problem, per_sample: int = 1) -> np.ndarray:
    """A uniform grid of spacing dT/per_sample on [0, T + tau2] (the end point included)."""
    step = problem.sample_time / per_sample
    end = problem.horizon + problem.delay_bounds[1]
    count = int(np.ceil(end / step - 1e-9))
    return np.append(np.arange(count) * step, end)


# --- (b) Newton continuation of g(x, t) = y_d(t) ------------------------------------------------------

def _output_functions(problem, params):
    """Vectorizable h(t, x) = g(x, t) - y_d(t), its x-Jacobian and its t-derivative."""
    plant = problem.plant
    t, x = plant.t, plant.x
    g = ca.substitute(plant.g, plant.p, ca.DM(params)) if plant.parameters else plant.g
    h = g - problem.reference
    return ca.Function("h", [t, x], [h, ca.jacobian(h, x), ca.jacobian(h, t)])


def _newton(fun, t, x, iters: int = 30, tol: float = 1e-10):
    """Batched Newton on h(t, x) = 0 for columns x (n, K); returns x, converged (K,), scaled |det|."""
    K = x.shape[1]
    batch = fun.map(K)
    tt = np.broadcast_to(np.asarray(t, dtype=float), (K,))
    n = x.shape[0]
    ok = np.zeros(K, dtype=bool)
    for _ in range(iters):
        h, hx, _ = (np.asarray(a) for a in batch(tt, x))
        J = hx.reshape(n, K, n).transpose(1, 0, 2)
        good = np.all(np.isfinite(J), axis=(1, 2)) & (np.abs(np.linalg.det(J)) > 0)
        dx = np.zeros_like(x)
        if np.any(good):
            dx[:, good] = np.linalg.solve(J[good], h.T[good][..., None])[..., 0].T
        x = x - dx
        ok = good & (np.linalg.norm(dx, axis=0) <= tol * (1.0 + np.linalg.norm(x, axis=0)))
        if np.all(ok | ~good):
            break
    h, hx, _ = (np.asarray(a) for a in batch(tt, x))
    J = hx.reshape(n, K, n).transpose(1, 0, 2)
    ok &= np.linalg.norm(h, axis=0) <= 1e-8 * (1.0 + np.max(np.abs(h), axis=0) + np.linalg.norm(x, axis=0))
    return x, ok, _scaled_det(J)


def _scaled_det(J):
    """|det J| / prod of row norms (in [0, 1]; 0 at a fold)."""
    rows = np.prod(np.linalg.norm(J, axis=2), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(rows > 0, np.abs(np.linalg.det(J)) / rows, 0.0)


def _unique_roots(x, tol=1e-6):
    keep = []
    for j in range(x.shape[1]):
        if all(np.linalg.norm(x[:, j] - x[:, k]) > tol * (1 + np.linalg.norm(x[:, j])) for k in keep):
            keep.append(j)
    return x[:, keep]


def _seeds(problem, t0: float, starts, n: int) -> np.ndarray:
    """Initial guesses (n, K): the given ``starts``, else x_1(0) and a grid whose axes hold 0 and
    +-s 10^(-3..0) (log-spaced, so roots of every magnitude up to s are near a seed), s = 2 max(1, |y_d(t0)|)."""
    if starts is not None:
        arr = np.atleast_2d(np.asarray(starts, dtype=float))
        if arr.shape[-1] != n:
            raise SymilcValueError("starts", f"have shape {arr.shape}", f"give guesses of {n} numbers each")
        return arr.T.copy()
    scale = 2.0 * max(1.0, float(np.max(np.abs(problem.reference_samples([t0])))))
    levels = {1: 24, 2: 12, 3: 5}.get(n, 1)
    mags = scale * np.logspace(-3, 0, levels)
    axis = np.concatenate([-mags[::-1], [0.0], mags])
    grid = np.stack([a.reshape(-1) for a in np.meshgrid(*[axis] * n)]) if n <= 3 else np.zeros((n, 0))
    return np.hstack([problem.x0.reshape(n, 1), grid])


def continue_output(problem, params=None, starts=None, step: float | None = None,
                    fold_tol: float = 1e-6) -> DesiredTrajectory:
    """Newton continuation of g(x, t) = y_d(t) over [0, T + tau2] (requires r = n).

    Predictor: RK4 on x' = -h_x^{-1} h_t; corrector: Newton. A branch folds where the scaled
    det g_x drops below ``fold_tol``, Newton fails, or the correction exceeds the step (a jump).
    Continues forward from the roots at t = 0 and backward from the roots at t = T + tau2; of the
    branches covering the interval it keeps the one whose x_d(0) is nearest x_1(0) (law (6) has to
    move x_k(0) there), the smaller max |x| on a tie.
    """
    plant = problem.plant
    if plant.r != plant.n:
        raise SymilcValueError("desired_state", f"continuation needs r = n (here r = {plant.r}, n = {plant.n})",
                               "give desired_state= in the Problem")
    params = plant.nominal_params if params is None else np.asarray(params, dtype=float)
    fun = _output_functions(problem, params)
    end = problem.horizon + problem.delay_bounds[1]
    step = problem.sample_time / 2 if step is None else float(step)
    branches: list[Branch] = []
    for direction, t0, t1 in (("forward", 0.0, end), ("backward", end, 0.0)):
        roots, ok, _ = _newton(fun, t0, _seeds(problem, t0, starts, plant.n))
        roots = _unique_roots(roots[:, ok])
        if roots.shape[1]:
            branches += _continue(fun, roots, t0, t1, step, fold_tol, direction)
    covering = [b for b in branches if b.covers]
    if covering:
        best = min(covering, key=lambda b: (round(float(np.linalg.norm(_at_zero(b) - problem.x0)), 9), b.size))
        order = np.argsort(best.timepts)
        t, x, xdot = best.timepts[order], best.x[order], best.xdot[order]
        notes = []
        for direction in ("forward", "backward"):
            mine = [b for b in branches if b.direction == direction]
            folds = [b.fold_time for b in mine if b.fold_time is not None]
            if mine:
                notes.append(f"{direction}: {len(folds)} of {len(mine)} branches fold" +
                             (f" (at t in [{min(folds):.3g}, {max(folds):.3g}])" if folds else ""))
        msg = (f"x_d by {best.direction} continuation from t = {best.start_time:.4g}: of {len(covering)} covering "
               f"branches the one starting nearest x_1(0) (|x| up to {best.size:.3g}); " + "; ".join(notes))
        return DesiredTrajectory(t, x, xdot, np.empty(0), np.empty(0), "continuation", problem.delay,
                                 True, msg, branches, spline=CubicHermiteSpline(t, x, xdot, axis=0))
    folds = [b.fold_time for b in branches if b.fold_time is not None]
    msg = ("no root of g(x, t) = y_d(t) found at t = 0 or at T + tau2 from the starts tried" if not branches else
           f"every branch folds (det g_x -> 0) before covering [0, {end:.4g}]: {len(branches)} branches, "
           f"folds at t in [{min(folds):.3g}, {max(folds):.3g}]")
    empty = np.zeros((0, plant.n))
    return DesiredTrajectory(np.empty(0), empty, empty, np.zeros((0, plant.m)), np.empty(0), "continuation",
                             problem.delay, False, msg, branches)


def _at_zero(branch: Branch) -> np.ndarray:
    """x at t = 0 on a branch (its first point forward, its last backward)."""
    return branch.x[0] if branch.direction == "forward" else branch.x[-1]


def _continue(fun, roots, t0: float, t1: float, step: float, fold_tol: float, direction: str) -> list[Branch]:
    """Continue every root column from t0 to t1 at once; each stops at its own fold."""
    n, K = roots.shape
    steps = int(np.ceil(abs(t1 - t0) / step - 1e-9))
    times = np.linspace(t0, t1, steps + 1)
    batch = fun.map(K)

    def slope(t, x):
        _, hx, ht = (np.asarray(a) for a in batch(np.full(K, t), x))
        J = hx.reshape(n, K, n).transpose(1, 0, 2)
        with np.errstate(all="ignore"):
            try:
                return -np.linalg.solve(J, ht.T[..., None])[..., 0].T
            except np.linalg.LinAlgError:
                return np.full_like(x, np.nan)

    xs = np.full((steps + 1, n, K), np.nan)
    xdots = np.full((steps + 1, n, K), np.nan)
    alive = np.ones(K, dtype=bool)
    last = np.zeros(K, dtype=int)
    x = roots.copy()
    xs[0], xdots[0] = x, slope(t0, x)
    for i in range(steps):
        ta, tb = times[i], times[i + 1]
        h = tb - ta
        with np.errstate(all="ignore"):
            k1 = xdots[i]
            k2 = slope(ta + h / 2, x + h / 2 * k1)
            k3 = slope(ta + h / 2, x + h / 2 * k2)
            k4 = slope(tb, x + h * k3)
            pred = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        pred = np.where(np.isfinite(pred), pred, x)
        corr, ok, det = _newton(fun, tb, pred, iters=8)
        moved = np.linalg.norm(pred - x, axis=0)
        jump = np.linalg.norm(corr - pred, axis=0) > 0.1 * moved + 1e-8 * (1 + np.linalg.norm(x, axis=0))
        alive &= ok & ~jump & (det > fold_tol)
        if not np.any(alive):
            break
        x = np.where(alive, corr, x)
        xs[i + 1] = x
        xdots[i + 1] = slope(tb, x)
        last[alive] = i + 1
    out = []
    for j in range(K):
        k = last[j] + 1
        covered = last[j] == steps
        out.append(Branch(direction, t0, roots[:, j].copy(), t1, None if covered else float(times[last[j]]),
                          float(np.max(np.abs(xs[:k, :, j]))), times[:k].copy(), xs[:k, :, j].copy(),
                          xdots[:k, :, j].copy()))
    return out


# --- (c) a CasADi NLP: fit y_d subject to the dynamics ---------------------------------------------------

def _pointwise_guess(problem, params, timepts, iters: int = 20) -> np.ndarray:
    """(n, K): minimum-norm Gauss-Newton steps on g(x, t_i) = y_d(t_i), node by node from x_1(0)."""
    fun = _output_functions(problem, params)
    x = problem.x0.astype(float).copy()
    out = np.zeros((x.size, timepts.size))
    for i, t in enumerate(timepts):
        for _ in range(iters):
            h, hx, _ = (np.asarray(a) for a in fun(t, x))
            step = np.linalg.lstsq(hx, h.reshape(-1), rcond=None)[0]
            x = x - step
            if np.linalg.norm(step) <= 1e-12 * (1 + np.linalg.norm(x)):
                break
        out[:, i] = x
    return out


def fit_output(problem, params=None, delay: float | None = None, timepts=None, regularization: float = 1e-10,
               tol: float = 1e-6) -> DesiredTrajectory:
    """min sum_i ||g(x_i, t_i) - y_d(t_i)||^2 + reg sum_i ||u_i||^2 over x_i, u_i (IPOPT), subject to
    trapezoidal collocation of x' = f(x, x(t - tau), t) + B u on ``timepts`` (default: the sample grid
    on [0, T + tau2]); x(t - tau) by linear interpolation between nodes, x(0) for t < tau; x(0) free,
    started from a pointwise Gauss-Newton fit of g(x, t_i) = y_d(t_i) warm-started from x_1(0).
    x_d(t) is the cubic spline through the nodes (the collocation slopes carry an odd-even mode that
    u leaves free, so x_d' comes from the spline, and u_d from it by the usual formula; the residual
    of (2) is then at the collocation's O(dT^2) accuracy). Success needs the fit to reach y_d:
    max |g - y_d| <= ``tol`` (1 + max |y_d|).
    """
    plant = problem.plant
    params = plant.nominal_params if params is None else np.asarray(params, dtype=float)
    delay = problem.delay if delay is None else float(delay)
    t = extended_timepts(problem) if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
    fn = plant.functions()
    n, m, K = plant.n, plant.m, t.size
    opti = ca.Opti()
    X, U = opti.variable(n, K), opti.variable(m, K)
    lag_pos = np.interp(t - delay, t, np.arange(K), left=0.0)
    lo = np.minimum(np.floor(lag_pos).astype(int), K - 2)
    w = lag_pos - lo
    X_lag = ca.horzcat(*[(1 - w[i]) * X[:, lo[i]] + w[i] * X[:, lo[i] + 1] for i in range(K)])
    F = fn.f.map(K)(t, X, X_lag, params) + ca.horzcat(*[fn.B(t[i], X[:, i], params) @ U[:, i] for i in range(K)])
    h = np.diff(t)
    opti.subject_to(X[:, 1:] - X[:, :-1] == (F[:, 1:] + F[:, :-1]) @ ca.diag(ca.DM(h)) / 2)
    yd = problem.reference_samples(t).T
    miss = fn.g.map(K)(t, X, params) - yd
    opti.minimize(ca.sumsqr(miss) + regularization * ca.sumsqr(U))
    opti.set_initial(X, _pointwise_guess(problem, params, t))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": 500, "tol": 1e-12})
    try:
        sol = opti.solve()
        x, u_sol, ok_solver = np.asarray(sol.value(X)).reshape(n, K), np.asarray(sol.value(U)).reshape(m, K), True
    except RuntimeError:
        x, u_sol, ok_solver = (np.asarray(opti.debug.value(X)).reshape(n, K),
                               np.asarray(opti.debug.value(U)).reshape(m, K), False)
    spline = CubicSpline(t, x.T, axis=0)
    fit = float(np.max(np.abs(pointwise.evaluate(fn.g, K, t, x, params)[0] - yd)))
    ok = ok_solver and fit <= tol * (1.0 + float(np.max(np.abs(yd))))
    msg = (f"x_d by an NLP fit of y_d subject to the dynamics (IPOPT{'' if ok_solver else ' failed'}): "
           f"max |g(x_d) - y_d| = {fit:.3g} on {K} nodes")
    if not ok:
        empty = np.zeros((0, n))
        return DesiredTrajectory(np.empty(0), empty, empty, np.zeros((0, m)), np.empty(0), "nlp", delay, False, msg)
    return DesiredTrajectory(t, x.T, spline(t, 1), u_sol.T, np.empty(0), "nlp", delay, True, msg, spline=spline)
