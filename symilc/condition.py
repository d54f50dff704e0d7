"""Condition (7), the initial-state factor of law (6) and the frozen-time factor r(w).

    rho(t) = || I - B_L(t) [g_x(x_d(t+tau1), t+tau1) B(t+tau1) + g_x(x_d(t+tau2), t+tau2) B(t+tau2)] ||   (7)
    rho_0  = || I - Itilde L(0) g_x(x_d(0), 0) ||                                                        (6)
    r(w)   = sup_t || I - B_L(t) sum_j g_x(x_d(t+tau_j)) B(t+tau_j) e^{i w tau_j} ||

B_L(t) = (B^T B)^{-1} B^T L(t) and Itilde = B (B^T B)^{-1} B^T use the nominal model's B (the law
knows only that); g_x and B inside the bracket belong to the true plant, taken at every parameter
scenario (nominal and the vertices of the parameter box). x_d is the nominal desired state.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from symilc.desired import DesiredTrajectory, desired_trajectory
from symilc.errors import SymilcValueError
from symilc.gain import as_gain


def parameter_scenarios(plant) -> np.ndarray:
    """(S, n_p): the nominal parameters first, then every distinct vertex of the parameter box."""
    nominal = plant.nominal_params
    if nominal.size == 0:
        return np.zeros((1, 0))
    bounds = plant.param_bounds
    rows = [nominal] + [np.array(v) for v in itertools.product(*[sorted(set(b)) for b in bounds])]
    unique = []
    for row in rows:
        if not any(np.array_equal(row, u) for u in unique):
            unique.append(row)
    return np.array(unique)


def _norms(M: np.ndarray, ord) -> np.ndarray:
    return np.linalg.norm(M, ord=ord, axis=(-2, -1))


def _check_ord(ord):
    if ord not in (1, 2, np.inf, "inf"):
        raise SymilcValueError("ord", f"{ord!r} is not a supported norm", "use 2 (default), 1 or inf")
    return np.inf if ord == "inf" else ord


class _Bracket:
    """Compiled M(t) = I - B_L(t) S(t), S = sum_j g_x B(t + tau_j), and dM/dt by forward AD."""

    def __init__(self, problem):
        plant = problem.plant
        fn = plant.functions()
        n, m, r = plant.n, plant.m, plant.r
        t = ca.SX.sym("t")
        xa, xb, va, vb = (ca.SX.sym(s, n) for s in ("xa", "xb", "va", "vb"))
        L, Ld = ca.SX.sym("L", n, r), ca.SX.sym("Ld", n, r)
        tau = ca.SX.sym("tau", 2)
        pn, ps = ca.SX.sym("pn", plant.p.numel()), ca.SX.sym("ps", plant.p.numel())
        Bn = fn.B(t, pn)
        BL = ca.solve(Bn.T @ Bn, Bn.T @ L)
        G1 = BL @ fn.g_x(t + tau[0], xa, ps) @ fn.B(t + tau[0], ps)
        G2 = BL @ fn.g_x(t + tau[1], xb, ps) @ fn.B(t + tau[1], ps)
        M = ca.SX.eye(m) - G1 - G2
        args = ca.vertcat(t, xa, xb, ca.vec(L))
        Md = ca.reshape(ca.jtimes(ca.vec(M), args, ca.vertcat(1, va, vb, ca.vec(Ld))), m, m)
        self.fun = ca.Function("bracket", [t, xa, xb, va, vb, L, Ld, tau, pn, ps], [M, Md, G1, G2])
        self.m = m

    def __call__(self, timepts, xa, xb, va, vb, L, Ld, taus, pn, ps):
        K = timepts.size
        Lf = L.transpose(1, 0, 2).reshape(L.shape[1], -1)   # n x (r K), CasADi's horizontal stacking
        Ldf = Ld.transpose(1, 0, 2).reshape(L.shape[1], -1)
        out = self.fun.map(K)(timepts, xa.T, xb.T, va.T, vb.T, Lf, Ldf, np.asarray(taus, float), pn, ps)
        return [np.asarray(a).reshape(self.m, K, self.m).transpose(1, 0, 2) for a in out]


@dataclass
class ConditionResult:
    """rho(t) of (7) on ``timepts`` (worst over scenarios) with its sup and a bound between grid points.

    ``bound`` is max over cells of (rho_i + rho_{i+1} + D_i h)/2 with D_i = max ||M'|| at the cell
    ends plus half its change across the cell: a certified sup when ||M'|| varies at most linearly
    within a cell (an estimate to second order in h otherwise; a piecewise-constant L jumps, and the
    bound does not cover a jump inside a cell). ``by_scenario`` is (S, len).
    """

    timepts: np.ndarray
    rho: np.ndarray
    derivative: np.ndarray
    by_scenario: np.ndarray
    scenarios: np.ndarray
    delay_bounds: tuple[float, float]
    ord: object
    sup: float
    argmax: float
    worst_scenario: np.ndarray
    bound: float
    satisfied: bool = field(init=False)

    def __post_init__(self):
        self.satisfied = bool(self.bound < 1.0)

    def plot(self, ax=None):
        import matplotlib.pyplot as plt
        if ax is None:
            _, ax = plt.subplots()
        for s, row in zip(self.scenarios, self.by_scenario, strict=True):
            ax.plot(self.timepts, row, lw=0.8, label=f"p = {np.round(s, 4).tolist()}" if s.size else "nominal")
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(r"$\rho(t)$ of (7)")
        ax.legend(fontsize="small")
        return ax


def _desired(problem, desired):
    if desired is None:
        desired = desired_trajectory(problem)
    if not isinstance(desired, DesiredTrajectory) or (desired.exact is None and desired.spline is None):
        raise SymilcValueError("desired", "has no x_d to evaluate (continuation failed?)",
                               desired.message if isinstance(desired, DesiredTrajectory) else "pass a DesiredTrajectory")
    return desired


def fine_timepts(problem, per_sample: int = 10) -> np.ndarray:
    """[0, T] with ``per_sample`` points per sample period (at least 10 by default)."""
    if int(per_sample) < 1:
        raise SymilcValueError("per_sample", f"is {per_sample}", "give a positive number of points per sample")
    return np.linspace(0.0, problem.horizon, problem.N * int(per_sample) + 1)


def condition(problem, gain=None, timepts=None, ord=2, per_sample: int = 10, scenarios=None, desired=None,
              delay_bounds=None) -> ConditionResult:
    """rho(t) of (7) on a fine grid, worst case over the parameter scenarios; sup, argmax and bound."""
    ord = _check_ord(ord)
    plant = problem.plant
    gain = as_gain(gain, problem)
    timepts = fine_timepts(problem, per_sample) if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
    desired = _desired(problem, desired)
    scenarios = parameter_scenarios(plant) if scenarios is None else np.atleast_2d(np.asarray(scenarios, float))
    delay_bounds = problem.delay_bounds if delay_bounds is None else tuple(float(b) for b in delay_bounds)
    tau1, tau2 = delay_bounds
    xa, va = desired.evaluate(timepts + tau1)
    xb, vb = desired.evaluate(timepts + tau2)
    L, Ld = gain.evaluate(timepts), gain.derivative(timepts)
    bracket = _Bracket(problem)
    rhos, ders = [], []
    for ps in scenarios:
        M, Md, _, _ = bracket(timepts, xa, xb, va, vb, L, Ld, delay_bounds, plant.nominal_params, ps)
        rhos.append(_norms(M, ord))
        ders.append(_norms(Md, ord))
    by_scenario, dnorm = np.array(rhos), np.array(ders)
    worst = np.argmax(by_scenario, axis=0)
    rho = by_scenario[worst, np.arange(timepts.size)]
    deriv = dnorm.max(axis=0)
    i = int(np.argmax(rho))
    if timepts.size > 1:
        h = np.diff(timepts)
        D = np.maximum(deriv[:-1], deriv[1:]) + 0.5 * np.abs(np.diff(deriv))
        bound = float(max(np.max((rho[:-1] + rho[1:] + D * h) / 2), rho.max()))
    else:
        bound = float(rho[0])
    return ConditionResult(timepts, rho, deriv, by_scenario, scenarios, delay_bounds, ord, float(rho[i]),
                           float(timepts[i]), scenarios[worst[i]], bound)


@dataclass
class InitialFactor:
    """I - Itilde L(0) g_x(x_d(0), 0) of law (6): its norm and spectral radius, worst over scenarios."""

    matrix: np.ndarray
    norm: float
    spectral_radius: float
    eigenvalues: np.ndarray
    itilde: np.ndarray
    ord: object


def initial_factor(problem, gain=None, desired=None, ord=2, scenarios=None) -> InitialFactor:
    """rho_0 = ||I - Itilde L(0) g_x(x_d(0), 0)||; Itilde from the nominal B(0), g_x at each scenario."""
    ord = _check_ord(ord)
    plant = problem.plant
    fn = plant.functions()
    L0 = as_gain(gain, problem).evaluate([0.0])[0]
    x0, _ = _desired(problem, desired).evaluate([0.0])
    B0 = np.asarray(fn.B(0.0, plant.nominal_params))
    itilde = B0 @ np.linalg.solve(B0.T @ B0, B0.T)
    scenarios = parameter_scenarios(plant) if scenarios is None else np.atleast_2d(np.asarray(scenarios, float))
    best = None
    for ps in scenarios:
        A = np.eye(plant.n) - itilde @ L0 @ np.asarray(fn.g_x(0.0, x0[0], ps))
        eig = np.linalg.eigvals(A)
        cand = (float(np.linalg.norm(A, ord)), float(np.max(np.abs(eig))), A, eig)
        if best is None or cand[:2] > best[:2]:
            best = cand
    return InitialFactor(best[2], best[0], best[1], best[3], itilde, ord)


def butterworth_magnitude(omegas, cutoff: float, order: int = 4) -> np.ndarray:
    """|Q(w)| of an order-p Butterworth filter run forward and backward: 1 / (1 + (w / wc)^{2p})."""
    return 1.0 / (1.0 + (np.asarray(omegas, dtype=float) / float(cutoff)) ** (2 * int(order)))


@dataclass
class FrozenTimeFactor:
    """r(w) = sup_t ||I - G1(t) e^{i w tau1} - G2(t) e^{i w tau2}|| on ``omegas`` (r(0) is (7)'s sup).

    ``first_above_one``: the first w where r > 1 (None if never on the grid); ``peak``/``peak_omega``.
    With ``sample_time``, |Q| is the response of the digital filter that runs (``symilc.QFilter``), up to
    the Nyquist rate pi/dT; without it, the continuous 1 / (1 + (w/wc)^{2p}).
    """

    omegas: np.ndarray
    r: np.ndarray
    first_above_one: float | None
    peak: float
    peak_omega: float
    delay_bounds: tuple[float, float]
    sample_time: float | None = None

    def q_magnitude(self, cutoff: float, order: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """(mask of ``omegas`` used, |Q(w)| there) of the zero-phase Butterworth of ``order`` and ``cutoff`` (rad/s)."""
        if self.sample_time is None:
            return np.ones(self.omegas.size, bool), butterworth_magnitude(self.omegas, cutoff, order)
        from symilc.qfilter import QFilter  # the filter the learning laws run
        band = self.omegas <= np.pi / self.sample_time + 1e-12
        return band, QFilter(cutoff, self.sample_time, order).frequency_response(self.omegas[band])

    def filtered_sup(self, cutoff: float, order: int = 4) -> float:
        """sup_w |Q(w)| r(w) for the zero-phase Butterworth |Q| of ``order`` and ``cutoff`` (rad/s)."""
        band, magnitude = self.q_magnitude(cutoff, order)
        return float(np.max(magnitude * self.r[band]))

    def suggest_cutoff(self, order: int = 4, target: float = 1.0) -> float | None:
        """The largest cutoff wc with sup_w |Q(w)| r(w) < target (bisection; it grows with wc).

        None when r(0) >= target: no low-pass Q (|Q(0)| = 1) can help then.
        """
        if self.r[0] >= target:
            return None
        positive = self.omegas[self.omegas > 0]
        lo = positive[0] * 1e-3
        hi = positive[-1] * 1e3 if self.sample_time is None else np.pi / self.sample_time * (1 - 1e-6)
        if self.filtered_sup(hi, order) < target:
            return float(hi)
        for _ in range(80):
            mid = np.sqrt(lo * hi)
            lo, hi = (mid, hi) if self.filtered_sup(mid, order) < target else (lo, mid)
        return float(lo)

    def plot(self, ax=None, cutoff: float | None = None, order: int = 4):
        import matplotlib.pyplot as plt
        if ax is None:
            _, ax = plt.subplots()
        ax.plot(self.omegas, self.r, label=r"$r(\omega)$")
        if cutoff is not None:
            band, magnitude = self.q_magnitude(cutoff, order)
            ax.plot(self.omegas[band], magnitude * self.r[band],
                    label=rf"$|Q(\omega)| r(\omega)$, $\omega_c$ = {cutoff:g}")
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_xlabel(r"$\omega$ [rad/s]")
        ax.legend(fontsize="small")
        return ax


def frozen_time_factor(problem, gain=None, omegas=None, timepts=None, desired=None, scenarios=None,
                       delay_bounds=None, ord=2) -> FrozenTimeFactor:
    """r(w) on ``omegas`` (default 0..max(2 pi / tau1, pi / dT) in 2001 points), worst over scenarios and t.

    ``timepts`` defaults to the sample grid of [0, T].
    """
    ord = _check_ord(ord)
    plant = problem.plant
    gain = as_gain(gain, problem)
    delay_bounds = problem.delay_bounds if delay_bounds is None else tuple(float(b) for b in delay_bounds)
    tau1, tau2 = delay_bounds
    if omegas is None:
        top = max(2 * np.pi / tau1 if tau1 > 0 else 0.0, 2 * np.pi / tau2 if tau2 > 0 else 0.0,
                  np.pi / problem.sample_time)
        omegas = np.linspace(0.0, top, 2001)
    omegas = np.asarray(omegas, dtype=float).reshape(-1)
    timepts = problem.timepts if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
    desired = _desired(problem, desired)
    scenarios = parameter_scenarios(plant) if scenarios is None else np.atleast_2d(np.asarray(scenarios, float))
    xa, va = desired.evaluate(timepts + tau1)
    xb, vb = desired.evaluate(timepts + tau2)
    L, Ld = gain.evaluate(timepts), gain.derivative(timepts)
    bracket = _Bracket(problem)
    eye = np.eye(plant.m)
    r = np.zeros(omegas.size)
    for ps in scenarios:
        _, _, G1, G2 = bracket(timepts, xa, xb, va, vb, L, Ld, delay_bounds, plant.nominal_params, ps)
        for chunk in np.array_split(np.arange(omegas.size), max(1, omegas.size * timepts.size // 200000)):
            z1 = np.exp(1j * omegas[chunk] * tau1)[:, None, None, None]
            z2 = np.exp(1j * omegas[chunk] * tau2)[:, None, None, None]
            F = eye - G1[None] * z1 - G2[None] * z2
            r[chunk] = np.maximum(r[chunk], _norms(F, ord).max(axis=1))
    above = np.nonzero(r > 1.0)[0]
    k = int(np.argmax(r))
    return FrozenTimeFactor(omegas, r, float(omegas[above[0]]) if above.size else None, float(r[k]),
                            float(omegas[k]), delay_bounds, problem.sample_time)


def least_squares_gain(problem, desired=None, timepts=None) -> np.ndarray:
    """A constant n x r L minimizing sum_i ||I - B_L(t_i) S(t_i)||_F^2 along x_d (nominal plant).

    B_L S is linear in L, so this is one linear least-squares problem: a quick gain to check (7)
    with, not the convex synthesis of sup rho (``symilc.synthesize``).
    """
    plant = problem.plant
    desired = _desired(problem, desired)
    timepts = problem.timepts if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
    tau1, tau2 = problem.delay_bounds
    fn = plant.functions()
    p = plant.nominal_params
    xa, _ = desired.evaluate(timepts + tau1)
    xb, _ = desired.evaluate(timepts + tau2)
    rows = []
    for t, a, b in zip(timepts, xa, xb, strict=True):
        B = np.asarray(fn.B(t, p))
        S = sum(np.asarray(fn.g_x(t + tau, x, p)) @ np.asarray(fn.B(t + tau, p)) for tau, x in ((tau1, a), (tau2, b)))
        rows.append(np.kron(S.T, np.linalg.solve(B.T @ B, B.T)))   # vec(P L S) = (S^T kron P) vec L
    target = np.tile(np.eye(plant.m).reshape(-1, order="F"), len(rows))
    vec = np.linalg.lstsq(np.vstack(rows), target, rcond=None)[0]
    return vec.reshape(plant.n, plant.r, order="F")
