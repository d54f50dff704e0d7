"""Condition (7), the initial-state factor of law (6) and the frozen-time factor r(w).

    rho(t) = || I - B_L(t) [g_x(x_d(t+tau1), t+tau1) B(t+tau1) + g_x(x_d(t+tau2), t+tau2) B(t+tau2)] ||   (7)
    rho_0  = || I - Itilde L(0) g_x(x_d(0), 0) ||                                                        (6)
    r(w)   = sup_t || I - B_L(t) sum_j g_x(x_d(t+tau_j)) B(t+tau_j) e^{i w tau_j} ||

B_L(t) = (B^T B)^{-1} B^T L(t) and Itilde = B (B^T B)^{-1} B^T use the nominal model's B (the law
knows only that), a state-dependent B(x, t) taken along x_d(t) (``nominal_input_matrix``); g_x and B
inside the bracket belong to the true plant, taken at every parameter scenario (nominal and the vertices of
the parameter box), B(x, t) at x_d(t + tau_j). x_d is the nominal desired state.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from symilc import pointwise
from symilc.desired import DesiredTrajectory, desired_trajectory
from symilc.errors import SymilcValueError
from symilc.gain import typed_gain
from symilc.lifted.budget import CERTIFICATE_MARGIN, checked_margin
from symilc.lifted.decision import clears_margin
from symilc.norms import left_inverse, matrix_norms, parse_norm
from symilc.results import single_axes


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


def _pieces(plant) -> tuple[ca.Function, list[tuple[int, int]]]:
    """(s, x, v, p) -> B(x, s), dB/ds, g_x(x, s), C = g_x B and dC/ds along x' = v (forward AD), stacked into
    one column (one conversion to numpy per evaluation), and the shapes of the five."""
    fn = plant.functions()
    s, x, v = ca.SX.sym("s"), ca.SX.sym("x", plant.n), ca.SX.sym("v", plant.n)
    p = ca.SX.sym("p", plant.p.numel())
    B, gx = fn.B(s, x, p), fn.g_x(s, x, p)
    C = gx @ B
    dB = ca.jtimes(ca.vec(B), ca.vertcat(s, x), ca.vertcat(1, v))
    dC = ca.jtimes(ca.vec(C), ca.vertcat(s, x), ca.vertcat(1, v))
    shapes = [B.shape, B.shape, gx.shape, C.shape, C.shape]
    stacked = ca.densify(ca.vertcat(ca.vec(B), dB, ca.vec(gx), ca.vec(C), dC))
    return ca.Function("pieces", [s, x, v, p], [stacked]), shapes


def _evaluate(pieces, times: np.ndarray, x: np.ndarray, v: np.ndarray, p: np.ndarray) -> list[np.ndarray]:
    """The five outputs of ``_pieces`` at every time at once, each (len, rows, cols)."""
    fun, shapes = pieces
    K = times.size
    out = pointwise.evaluate(fun, K, times[None], x.T, v.T, p)[0]
    sizes = np.cumsum([0] + [a * b for a, b in shapes])
    return [out[i:j].reshape(b, a, K).transpose(2, 1, 0) for i, j, (a, b) in zip(sizes[:-1], sizes[1:], shapes,
                                                                                  strict=True)]


class ConditionMatrices:
    """The data of (7) and (6) on ``timepts`` for every parameter scenario p_s, affine in L:

        M_s(t) = I - A(t) L(t) C_s(t),   A = B_n^+ = (B_n^T B_n)^{-1} B_n^T   (B_n: the nominal model's B)
        C_s(t) = sum_j C_s,j(t),         C_s,j = g_x(x_d(t + tau_j), t + tau_j; p_s) B(t + tau_j; p_s)
        I - Itilde L(0) G0_s,            Itilde = B_n(0) B_n(0)^+,  G0_s = g_x(x_d(0), 0; p_s)

    Attributes: ``timepts`` (P,), ``scenarios`` (S, n_p; default the nominal parameters and the vertices of
    their box), ``delay_bounds``, ``A`` and its time derivative ``dA`` (P, m, n), ``B_shift`` (S, 2, P, n, m)
    = B(t + tau_j; p_s), ``C_parts`` (S, 2, P, r, m), ``C`` and ``dC`` (S, P, r, m) (dC/dt by forward AD of
    g_x B along x_d, x_d' included), ``x_shift`` (2, P, n) = x_d(t + tau_j), ``itilde`` (n, n), ``G0`` (S, r, n).
    x_d is the nominal desired trajectory (``desired``; default symilc's).
    """

    def __init__(self, problem, timepts, scenarios=None, desired=None, delay_bounds=None):
        plant = problem.plant
        self.timepts = t = np.asarray(timepts, dtype=float).reshape(-1)
        self.scenarios = parameter_scenarios(plant) if scenarios is None else np.atleast_2d(
            np.asarray(scenarios, dtype=float))
        self.delay_bounds = problem.delay_bounds if delay_bounds is None else tuple(float(b) for b in delay_bounds)
        desired = _desired(problem, desired)
        shifted = [desired.evaluate(t + tau) for tau in self.delay_bounds]
        x0, v0 = desired.evaluate([0.0])
        self.x_shift = np.stack([x for x, _ in shifted])
        if not (np.all(np.isfinite(self.x_shift)) and np.all(np.isfinite(x0))):
            raise SymilcValueError("desired_state", f"x_d is not finite on [0, T + tau2] for model {problem.name!r}",
                                   "give desired_state= in the Problem (a realizable x_d(t) with g(x_d, t) = y_d)")
        fun = _pieces(plant)
        here = np.append(t, 0.0)
        Bn, dBn, *_ = _evaluate(fun, here, *desired.evaluate(here), plant.nominal_params)
        pinv, projector = left_inverse(Bn, here)
        self.A, self.itilde = pinv[:-1], projector[-1]
        A, dB = self.A, dBn[:-1]
        # d(B^+)/dt = -B^+ B' B^+ + (B^T B)^{-1} B'^T (I - B B^+), with (B^T B)^{-1} = B^+ B^{+T}
        self.dA = -A @ dB @ A + A @ np.swapaxes(A, 1, 2) @ np.swapaxes(dB, 1, 2) @ (np.eye(plant.n) - projector[:-1])
        # one evaluation per scenario at t + tau1, t + tau2 and 0
        times = np.concatenate([t + self.delay_bounds[0], t + self.delay_bounds[1], [0.0]])
        xs, vs = (np.concatenate([shifted[0][k], shifted[1][k], (x0, v0)[k]]) for k in (0, 1))
        B, _, gx, C, dC = (np.stack(a) for a in zip(*(_evaluate(fun, times, xs, vs, p) for p in self.scenarios),
                                                     strict=True))
        S, P = len(self.scenarios), t.size
        self.B_shift = B[:, :-1].reshape(S, 2, P, plant.n, plant.m)
        self.C_parts = C[:, :-1].reshape(S, 2, P, plant.r, plant.m)
        self.C = self.C_parts.sum(axis=1)
        self.dC = dC[:, :-1].reshape(S, 2, P, plant.r, plant.m).sum(axis=1)
        self.G0 = gx[:, -1]
        if not np.all(np.isfinite(self.C)):
            raise SymilcValueError("plant.g", "g_x B along x_d is not finite on [0, T + tau2]",
                                   "check g and B of the model on the desired trajectory")

    def bracket(self, L: np.ndarray, dL: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """M_s(t) = I - A L C_s (S, P, m, m) for L (P, n, r) on the grid, and dM_s/dt when L' (``dL``) is given."""
        AL = self.A @ L
        M = np.eye(AL.shape[1]) - AL[None] @ self.C
        if dL is None:
            return M, None
        return M, -((self.dA @ L + self.A @ dL)[None] @ self.C + AL[None] @ self.dC)

    def terms(self, L: np.ndarray) -> np.ndarray:
        """A L C_s,j (S, 2, P, m, m): the two delayed terms of (7) apart, as r(w) needs them."""
        return (self.A @ L)[None, None] @ self.C_parts

    def initial(self, L0: np.ndarray) -> np.ndarray:
        """I - Itilde L(0) G0_s (S, n, n), the matrix of law (6)."""
        return np.eye(self.itilde.shape[0]) - self.itilde @ L0 @ self.G0


@dataclass
class ConditionResult:
    """rho(t) of (7) on ``timepts`` (worst over scenarios) with its sup and a bound between grid points.

    ``bound`` is max over cells of (rho_i + rho_{i+1} + D_i h)/2 with D_i = max ||M'|| at the cell
    ends plus half its change across the cell: a certified sup when ||M'|| varies at most linearly
    within a cell (an estimate to second order in h otherwise; a piecewise-constant L jumps, and the
    bound does not cover a jump inside a cell). ``by_scenario`` is (S, len); ``norm`` is 2, 1 or inf.
    ``satisfied``: the bound clears 1 by ``margin`` (``Budget.certificate_margin``), as verify's (7) row passes.
    """

    timepts: np.ndarray
    rho: np.ndarray
    derivative: np.ndarray
    by_scenario: np.ndarray
    scenarios: np.ndarray
    delay_bounds: tuple[float, float]
    norm: float
    sup: float
    argmax: float
    worst_scenario: np.ndarray
    bound: float
    margin: float = CERTIFICATE_MARGIN
    satisfied: bool = field(init=False)

    def __post_init__(self):
        self.satisfied = clears_margin(self.bound, self.margin)

    def plot(self, ax=None):
        """rho(t) of every scenario and the line rho = 1 on ``ax`` or a new Axes; returns the Figure."""
        ax = single_axes(ax)
        for s, row in zip(self.scenarios, self.by_scenario, strict=True):
            ax.plot(self.timepts, row, lw=0.8, label=f"p = {np.round(s, 4).tolist()}" if s.size else "nominal")
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(r"$\rho(t)$ of (7)")
        ax.legend(fontsize="small")
        return ax.figure


def _desired(problem, desired) -> DesiredTrajectory:
    """The x_d to evaluate (7) along: ``desired``, else symilc's; a SymilcValueError when there is none."""
    if desired is None:
        desired = desired_trajectory(problem)
        if desired.exact is None and desired.spline is None:
            raise SymilcValueError("desired_state", f"symilc has no x_d on [0, T + tau2] for model {problem.name!r} "
                                   f"({desired.message or 'no x_d found'})",
                                   "give desired_state= in the Problem (a realizable x_d(t) with g(x_d, t) = y_d)")
    if not isinstance(desired, DesiredTrajectory) or (desired.exact is None and desired.spline is None):
        raise SymilcValueError("desired", "has no x_d to evaluate (continuation failed?)",
                               desired.message if isinstance(desired, DesiredTrajectory) else "pass a DesiredTrajectory")
    return desired


@dataclass(frozen=True)
class RelativeDegree:
    """The relative degree of each output y_i with respect to u(t), along ``along`` (in words).

    ``degrees[i]`` is the smallest k with d/dx(L_f^{k-1} g_i) B != 0 at some checked point (L_f the derivative
    along x' = f(x, x_tau, t), the terms through x(t - tau) left out: they carry u(t - tau), not u(t)); None
    when u(t) reaches y_i within no k <= n. For a discrete-time plant it is the delay in samples from u_i to
    y_{i+k}: L_f^{k-1} g is g composed k - 1 times with x -> f(x, x_tau, t) + w. The paper's law (5)+(6) needs
    every degree to be 1 (g_x B of full
    rank); the model-based laws (norm-optimal, Newton, gradient) need none of it.
    """

    degrees: tuple[int | None, ...]
    along: str

    @property
    def one(self) -> bool:
        return all(d == 1 for d in self.degrees)

    def describe(self) -> str:
        parts = [f"y_{i + 1}: {'none (u never reaches it)' if d is None else d}" for i, d in enumerate(self.degrees)]
        return f"relative degree {', '.join(parts)} (along {self.along})"


def relative_degrees(problem, timepts, states, along: str, tol: float = 1e-10) -> RelativeDegree:
    """Each output's relative degree, tested at the points (timepts[k], states[k]) at the nominal parameters.

    A coefficient counts as zero when it is below ``tol`` times max(1, ||d h / dx|| ||B||) at every point.
    """
    plant = problem.plant
    timepts = np.asarray(timepts, dtype=float).reshape(-1)
    states = np.broadcast_to(np.asarray(states, dtype=float), (timepts.size, plant.n))
    x, xt, t = plant.x, plant.x_tau, plant.t
    args = [t, x, xt, plant.p]
    drift = plant.f + plant.w
    b_scale = max(1.0, float(np.max(np.abs(plant.functions().input_matrices(timepts, states, plant.nominal_params)))))
    degrees = []
    for i in range(plant.r):
        h, found = plant.g[i], None
        for k in range(1, plant.n + 1):
            hx = ca.jacobian(h, x)
            fun = ca.Function("coefficient", args, [ca.densify(hx @ plant.B), ca.densify(hx)])
            coef, grad = pointwise.evaluate(fun, timepts.size, timepts, states.T, states.T, plant.nominal_params)
            scale = max(1.0, float(np.max(np.abs(grad)))) * b_scale
            if float(np.max(np.abs(coef))) > tol * scale:
                found = k
                break
            h = ca.substitute(h, x, drift) if plant.discrete else hx @ drift + ca.jacobian(h, t)
        degrees.append(found)
    return RelativeDegree(tuple(degrees), along)


def nominal_input_matrix(problem, timepts, desired=None) -> np.ndarray:
    """The nominal model's B at ``timepts``, (K, n, m): B(t), or a state-dependent B(x_d(t), t) along the nominal
    x_d (``desired``, default symilc's; a SymilcValueError naming desired_state when there is none), the one
    state trajectory the law (5) and condition (7) are stated along."""
    plant = problem.plant
    timepts = np.asarray(timepts, dtype=float).reshape(-1)
    states = _desired(problem, desired).evaluate(timepts)[0] if plant.state_dependent_B else np.zeros(plant.n)
    return plant.functions().input_matrices(timepts, states, plant.nominal_params)


def fine_timepts(problem, per_sample: int = 10) -> np.ndarray:
    """[0, T] with ``per_sample`` points per sample period (at least 10 by default)."""
    if int(per_sample) < 1:
        raise SymilcValueError("per_sample", f"is {per_sample}", "give a positive number of points per sample")
    return np.linspace(0.0, problem.horizon, problem.N * int(per_sample) + 1)


def condition(problem, gain=None, timepts=None, norm=2, per_sample: int = 10, scenarios=None, desired=None,
              delay_bounds=None, margin: float = CERTIFICATE_MARGIN) -> ConditionResult:
    """rho(t) of (7) on a fine grid, worst case over the parameter scenarios; sup, argmax and bound; ``satisfied``
    where the bound is at most 1 - ``margin`` (``Budget.certificate_margin``: within it of 1, rounding decides)."""
    norm = parse_norm(norm)
    margin = checked_margin(margin)
    gain = typed_gain(gain, problem)
    timepts = fine_timepts(problem, per_sample) if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
    data = ConditionMatrices(problem, timepts, scenarios, desired, delay_bounds)
    M, dM = data.bracket(gain.evaluate(timepts), gain.derivative(timepts))
    by_scenario = matrix_norms(M, norm)
    worst = np.argmax(by_scenario, axis=0)
    rho = by_scenario[worst, np.arange(timepts.size)]
    deriv = matrix_norms(dM, norm).max(axis=0)
    i = int(np.argmax(rho))
    if timepts.size > 1:
        h = np.diff(timepts)
        D = np.maximum(deriv[:-1], deriv[1:]) + 0.5 * np.abs(np.diff(deriv))
        bound = float(max(np.max((rho[:-1] + rho[1:] + D * h) / 2), rho.max()))
    else:
        bound = float(rho[0])
    return ConditionResult(timepts, rho, deriv, by_scenario, data.scenarios, data.delay_bounds, norm, float(rho[i]),
                           float(timepts[i]), data.scenarios[worst[i]], bound, margin)


@dataclass
class InitialFactor:
    """I - Itilde L(0) g_x(x_d(0), 0) of law (6): its norm (of kind ``norm_type``: 2, 1 or inf) and spectral
    radius, worst over scenarios; ``by_scenario``: (S,) the norm at each parameter scenario."""

    matrix: np.ndarray
    norm: float
    spectral_radius: float
    eigenvalues: np.ndarray
    itilde: np.ndarray
    norm_type: float
    by_scenario: np.ndarray | None = None


def initial_factor(problem, gain=None, desired=None, norm=2, scenarios=None) -> InitialFactor:
    """rho_0 = ||I - Itilde L(0) g_x(x_d(0), 0)||; Itilde from the nominal B(0), g_x at each scenario."""
    norm = parse_norm(norm)
    L0 = typed_gain(gain, problem).evaluate([0.0])[0]
    data = ConditionMatrices(problem, np.zeros(1), scenarios, desired)
    best, norms = None, []
    for A in data.initial(L0):
        eig = np.linalg.eigvals(A)
        cand = (float(matrix_norms(A, norm)), float(np.max(np.abs(eig))), A, eig)
        norms.append(cand[0])
        if best is None or cand[:2] > best[:2]:
            best = cand
    return InitialFactor(best[2], best[0], best[1], best[3], data.itilde, norm, np.array(norms))


def butterworth_magnitude(omegas, cutoff: float, order: int = 4) -> np.ndarray:
    """|Q(w)| of an order-p Butterworth filter run forward and backward: 1 / (1 + (w / wc)^{2p})."""
    return 1.0 / (1.0 + (np.asarray(omegas, dtype=float) / float(cutoff)) ** (2 * int(order)))


@dataclass
class FrozenTimeFactor:
    """r(w) = sup_t ||I - G1(t) e^{i w tau1} - G2(t) e^{i w tau2}|| on ``omegas`` (r(0) is (7)'s sup).

    ``first_above_one``: the first w where r > 1 (None if never on the grid); ``peak``/``peak_omega``;
    ``by_scenario``: (S, len) r(w) of each parameter scenario apart (``r`` is their largest), ``scenarios`` (S, n_p)
    those parameter points. With
    ``sample_time``, |Q| is the response of the digital filter that runs (``symilc.QFilter``), up to the Nyquist
    rate pi/dT; without it, the continuous 1 / (1 + (w/wc)^{2p}).
    """

    omegas: np.ndarray
    r: np.ndarray
    first_above_one: float | None
    peak: float
    peak_omega: float
    delay_bounds: tuple[float, float]
    sample_time: float | None = None
    by_scenario: np.ndarray | None = None
    scenarios: np.ndarray | None = None

    def q_magnitude(self, cutoff: float, order: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """(mask of ``omegas`` used, |Q(w)| there) of the zero-phase Butterworth of ``order`` and ``cutoff`` (rad/s)."""
        if self.sample_time is None:
            return np.ones(self.omegas.size, bool), butterworth_magnitude(self.omegas, cutoff, order)
        from symilc.qfilter import QFilter  # the filter the learning laws run
        band = self.omegas <= np.pi / self.sample_time + 1e-12
        return band, QFilter(cutoff, self.sample_time, order).frequency_response(self.omegas[band])

    def sup_with(self, q_filter) -> float:
        """sup_w |Q(w)| r(w) for a law's digital Q-filter (its own ``frequency_response``), w up to its Nyquist rate."""
        return float(np.max(self.sup_with_by_scenario(q_filter)))

    def sup_with_by_scenario(self, q_filter) -> np.ndarray:
        """(S,): sup_w |Q(w)| r_s(w) of each parameter scenario, w up to the Nyquist rate of ``q_filter``."""
        band = self.omegas <= np.pi / q_filter.sample_time + 1e-12
        rows = self.r[None] if self.by_scenario is None else self.by_scenario
        return np.max(q_filter.frequency_response(self.omegas[band])[None] * rows[:, band], axis=1)

    def filtered_sup(self, cutoff: float, order: int = 4) -> float:
        """sup_w |Q(w)| r(w) for the zero-phase Butterworth |Q| of ``order`` and ``cutoff`` (rad/s)."""
        band, magnitude = self.q_magnitude(cutoff, order)
        return float(np.max(magnitude * self.r[band]))

    def suggest_cutoff(self, order: int = 4, target: float = 1.0) -> float | None:
        """The largest cutoff wc with sup_w |Q(w)| r(w) < target (bisection; it grows with wc). verify asks for
        target = 1 - ``Budget.certificate_margin``, the value at which its frozen-time row passes.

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
        """r(w), and |Q(w)| r(w) for a Q of ``cutoff`` and ``order``, with the line 1 on ``ax`` or a new Axes;
        returns the Figure."""
        ax = single_axes(ax)
        ax.plot(self.omegas, self.r, label=r"$r(\omega)$")
        if cutoff is not None:
            band, magnitude = self.q_magnitude(cutoff, order)
            ax.plot(self.omegas[band], magnitude * self.r[band],
                    label=rf"$|Q(\omega)| r(\omega)$, $\omega_c$ = {cutoff:g}")
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_xlabel(r"$\omega$ [rad/s]")
        ax.legend(fontsize="small")
        return ax.figure


def frozen_time_factor(problem, gain=None, omegas=None, timepts=None, desired=None, scenarios=None,
                       delay_bounds=None, norm=2) -> FrozenTimeFactor:
    """r(w) on ``omegas`` (default 0..max(2 pi / tau1, pi / dT) in 2001 points), worst over scenarios and t.

    ``timepts`` defaults to the sample grid of [0, T].
    """
    norm = parse_norm(norm)
    gain = typed_gain(gain, problem)
    timepts = problem.timepts if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
    data = ConditionMatrices(problem, timepts, scenarios, desired, delay_bounds)
    tau1, tau2 = data.delay_bounds
    if omegas is None:
        top = max(2 * np.pi / tau1 if tau1 > 0 else 0.0, 2 * np.pi / tau2 if tau2 > 0 else 0.0,
                  np.pi / problem.sample_time)
        omegas = np.linspace(0.0, top, 2001)
    omegas = np.asarray(omegas, dtype=float).reshape(-1)
    eye = np.eye(problem.plant.m)
    terms = data.terms(gain.evaluate(timepts))
    by_scenario = np.zeros((len(terms), omegas.size))
    for s, (G1, G2) in enumerate(terms):
        for chunk in np.array_split(np.arange(omegas.size), max(1, omegas.size * timepts.size // 200000)):
            z1 = np.exp(1j * omegas[chunk] * tau1)[:, None, None, None]
            z2 = np.exp(1j * omegas[chunk] * tau2)[:, None, None, None]
            F = eye - G1[None] * z1 - G2[None] * z2
            by_scenario[s, chunk] = matrix_norms(F, norm).max(axis=1)
    return frozen_from_rows(omegas, by_scenario, data.scenarios, data.delay_bounds, problem.sample_time)


def frozen_from_rows(omegas, by_scenario, scenarios, delay_bounds, sample_time) -> FrozenTimeFactor:
    """The ``FrozenTimeFactor`` of the rows r_s(w) (S, len(omegas)) of the parameter ``scenarios`` (S, n_p): r is
    their largest at each w. Rows computed apart on the same ``omegas`` join into one factor this way."""
    by_scenario = np.atleast_2d(np.asarray(by_scenario, dtype=float))
    r = by_scenario.max(axis=0)
    above = np.nonzero(r > 1.0)[0]
    k = int(np.argmax(r))
    return FrozenTimeFactor(omegas, r, float(omegas[above[0]]) if above.size else None, float(r[k]),
                            float(omegas[k]), tuple(delay_bounds), sample_time, by_scenario,
                            np.atleast_2d(np.asarray(scenarios, dtype=float)))


def least_squares_gain(problem, desired=None, timepts=None) -> np.ndarray:
    """A constant n x r L minimizing sum_i ||I - B_L(t_i) S(t_i)||_F^2 along x_d (nominal plant).

    B_L S is linear in L, so this is one linear least-squares problem: a quick gain to check (7)
    with, not the convex synthesis of sup rho (``symilc.synthesize``).
    """
    plant = problem.plant
    timepts = problem.timepts if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
    data = ConditionMatrices(problem, timepts, plant.nominal_params[None], desired)
    rows = [np.kron(S.T, A) for A, S in zip(data.A, data.C[0], strict=True)]   # vec(A L S) = (S^T kron A) vec L
    target = np.tile(np.eye(plant.m).reshape(-1, order="F"), len(rows))
    vec = np.linalg.lstsq(np.vstack(rows), target, rcond=None)[0]
    return vec.reshape(plant.n, plant.r, order="F")
