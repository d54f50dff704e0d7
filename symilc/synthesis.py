"""Synthesis of the learning gain L: the convex program for the smallest sup-rho of condition (7).

    minimize_L  max_{i, theta}  || I - A(t_i) L(t_i) C_theta(t_i) ||                          (7)
    A(t) = (B^T B)^{-1} B^T  (nominal model),
    C_theta(t) = g_x(x_d(t + tau1), t + tau1) B(t + tau1) + g_x(x_d(t + tau2), t + tau2) B(t + tau2)  (plant theta)

The matrix is affine in the coefficients of L (constant, piecewise constant or a Legendre
polynomial in t), so the program is convex; cvxpy builds it, Clarabel solves it. Norm 2 becomes
second-order cones for 2 x 2 blocks (sigma_max = (|z1| + |z2|) / 2, exact) and vectors, an LMI
[[s I, M], [M^T, s I]] >= 0 otherwise; norms 1 and inf are linear. Optional constraints:
rho_0 = ||I - Itilde L(0) g_x(x_d(0), 0)|| <= rho0_max (the initial-state law (6)), ||L(t)|| <= gain_bound
and a mask of entries fixed to zero.

Scenarios: parameter samples (default: the nominal plant and the vertices of ``plant.param_bounds``)
or "global": every g_x(x) with x in a state domain, replaced by the vertices of an interval box that
holds the entries of g_x over the domain (interval arithmetic through g_x's CasADi graph, an outer
box; or dense samples polished by a bounded local search, an inner one). The norm is convex in
(g_x(t + tau1), g_x(t + tau2)), so its max over the box pair is attained at a vertex pair: the
vertex pairs are exact scenarios for the box.

The solve runs on an active set: the program on a coarse grid, rho evaluated exactly on the fine
grid with numpy, the worst local maxima added, re-solved, until the fine-grid sup is within ``tol``
of the program's optimum. Every block type is one vectorized cvxpy constraint.
"""

from __future__ import annotations

import itertools
import math
import time
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from symilc import pointwise
from symilc.condition import ConditionMatrices, parameter_scenarios
from symilc.errors import SymilcTypeError, SymilcValueError, check_choice
from symilc.gain import Gain, fingerprint
from symilc.lifted.budget import CERTIFICATE_MARGIN, checked_margin
from symilc.lifted.decision import beyond_margin, clears_margin
from symilc.norms import Z_2X2, matrix_norms, parse_norm
from symilc.problem import as_floats, finite_float
from symilc.progress import progress_bar
from symilc.results import Result, axes_for

METHODS = ("active-set", "full", "loop")
_MAX_GLOBAL_VERTICES = 64
_MAX_ENTRIES = 5e7  # numbers in the stacked program data (400 MB)


# --- input parsing (all before any numerics) ---------------------------------------------------------
def parse_structure(structure: str) -> tuple[str, int]:
    """'constant' | 'pwc:K' | 'pwl:K' | 'poly:D' -> (Gain structure, number of basis functions).

    pwl:K is continuous and piecewise linear on K equal segments (a linear spline): a Gain of
    structure "samples" at the K + 1 knots."""
    fix = "use 'constant', 'pwc:K' (K >= 1 segments), 'pwl:K' (K >= 1 linear segments) or 'poly:D' (degree D >= 0)"
    if not isinstance(structure, str):
        raise SymilcTypeError("structure", f"is a {type(structure).__name__}", fix)
    text = structure.strip().lower()
    if text == "constant":
        return "constant", 1
    kind, sep, count = text.partition(":")
    if sep and kind in ("pwc", "pwl", "poly"):
        try:
            value = int(count)
        except ValueError:
            value = -1
        if kind == "pwc" and value >= 1:
            return "pwc", value
        if kind == "pwl" and value >= 1:
            return "samples", value + 1
        if kind == "poly" and value >= 0:
            return "poly", value + 1
    raise SymilcValueError("structure", f"{structure!r} does not parse", fix)


def _positive(value, field: str, fix: str) -> float | None:
    if value is None:
        return None
    out = finite_float(value, field, fix)
    if out <= 0:
        raise SymilcValueError(field, f"is {out}", fix)
    return out


def _check_mask(mask, n: int, r: int) -> np.ndarray:
    if mask is None:
        return np.ones((n, r), dtype=bool)
    arr = np.asarray(mask)
    if arr.shape != (n, r):
        raise SymilcValueError("mask", f"has shape {arr.shape}",
                               f"give an n x r = {n} x {r} array, True where L may be nonzero")
    if arr.dtype != bool and not np.all(np.isin(arr, (0, 1))):
        raise SymilcValueError("mask", "has entries other than True/False", "give a boolean n x r array")
    arr = arr.astype(bool)
    if not arr.any():
        raise SymilcValueError("mask", "fixes every entry of L to zero", "leave at least one entry free (True)")
    return arr


def _check_grid(grid, horizon: float, default: np.ndarray) -> np.ndarray:
    if grid is None:
        return default
    if np.ndim(grid) == 0:
        if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or grid < 2:
            raise SymilcValueError("grid", f"is {grid!r}", "give a number of grid points >= 2 or an array of times")
        return np.linspace(0.0, horizon, int(grid))
    arr = np.asarray(grid, dtype=float).reshape(-1)
    if arr.size < 1 or not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > horizon \
            or np.any(np.diff(arr) <= 0):
        raise SymilcValueError("grid", "is not an increasing array of times in [0, T]",
                               f"give increasing times within [0, {horizon}]")
    return arr


SCENARIOS = ("vertices", "nominal", "global")   # the named scenario sets; or an (S, n_p) array of parameter values


def parse_scenarios(plant, scenarios) -> tuple[np.ndarray, str, bool]:
    """The parameter scenarios of (7): ((S, n_p) values, a description, whether (7) is imposed globally).

    ``scenarios``: "vertices" (the nominal parameters and the vertices of their box, as
    ``condition.parameter_scenarios`` defines them), "nominal", "global" (the vertices, and every g_x over a
    state domain) or an (S, n_p) array of parameter values. Raises a SymilcError naming ``scenarios``.
    """
    fix = f"use {', '.join(repr(s) for s in SCENARIOS)} or an (S, {plant.nominal_params.size}) array of parameter values"
    nominal = plant.nominal_params
    if isinstance(scenarios, str):
        if scenarios not in SCENARIOS:
            raise SymilcValueError("scenarios", f"{scenarios!r} is unknown", fix)
        if scenarios == "nominal":
            return nominal[None], "nominal", False
        points = parameter_scenarios(plant)
        return points, (f"nominal + {len(points) - 1} parameter vertices" if len(points) > 1
                        else "nominal (no uncertain parameters)"), scenarios == "global"
    arr = as_floats(scenarios, "scenarios", fix)
    if arr.ndim == 1 and nominal.size:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != nominal.size or arr.shape[0] < 1 or not np.all(np.isfinite(arr)):
        raise SymilcValueError("scenarios", f"parameter samples have shape {arr.shape}", fix)
    return arr, f"{arr.shape[0]} parameter samples", False


def _check_domain(domain, n: int) -> np.ndarray | None:
    if domain is None:
        return None
    arr = np.asarray(domain, dtype=float)
    if arr.shape != (n, 2) or not np.all(np.isfinite(arr)) or np.any(arr[:, 0] > arr[:, 1]):
        raise SymilcValueError("domain", f"has shape {arr.shape} or lower > upper",
                               f"give an (n, 2) = ({n}, 2) array of finite [lower, upper] state bounds")
    return arr


# --- the result --------------------------------------------------------------------------------------
@dataclass(repr=False)
class SynthesisResult(Result):
    """The synthesized gain and its certificate.

    ``rho`` is rho* = max over the fine grid and every scenario of ||I - A L C_theta|| for the returned
    gain, evaluated with numpy (not the solver's objective, ``objective``). ``rho_t`` is its worst
    value over the scenarios at each of ``timepts``; ``rho_xd_t``/``rho_xd`` the same along x_d for
    the nominal plant; ``rho0`` is ||I - Itilde L(0) g_x(x_d(0), 0)|| (worst parameter scenario). ``meets``: the
    gain meets (7), rho* at most 1 - ``margin`` (``Budget.certificate_margin``, as verify's rows ask: within it of 1
    rounding decides, and for m > r the optimum is exactly 1).
    """

    gain: Gain | None
    rho: float
    objective: float
    solver_status: str
    success: bool
    message: str
    timepts: np.ndarray
    rho_t: np.ndarray
    rho_xd_t: np.ndarray
    rho_xd: float
    rho0: float
    active_times: np.ndarray
    rounds: int
    structure: str
    norm: float
    scenarios: str
    n_scenarios: int
    method: str
    build_seconds: float
    solve_seconds: float
    total_seconds: float
    info: dict = field(default_factory=dict)
    margin: float = CERTIFICATE_MARGIN

    @property
    def meets(self) -> bool:
        """Whether the program succeeded and rho* <= 1 - ``margin``: a gain that meets (7) on the fine grid."""
        return bool(self.success and clears_margin(self.rho, self.margin))

    def __repr__(self) -> str:
        return (f"SynthesisResult({self.structure}, norm {self.norm:g}, rho* = {self.rho:.4g}, rho_0 = {self.rho0:.4g}, "
                f"{self.timepts.size} times x {self.n_scenarios} scenarios, {self.solver_status}, success={self.success})")

    def plot(self, ax=None):
        """rho(t) (worst scenario and along x_d) with rho* and the active times; L(t) below (when two Axes).

        ``ax``: None (a new figure with both panels), one Axes (rho only) or two. Returns the Figure.
        """
        axes = axes_for(ax, 2, (7, 5.5))
        fig = axes[0].figure
        a = axes[0]
        a.plot(self.timepts, self.rho_t, label=f"worst of {self.n_scenarios} scenarios")
        a.plot(self.timepts, self.rho_xd_t, "--", label="along $x_d$ (nominal)")
        a.axhline(self.rho, color="k", lw=0.8, label=f"$\\rho^*$ = {self.rho:.4g}")
        if self.active_times.size:
            a.plot(self.active_times, np.full(self.active_times.size, self.rho), "|", color="C3", ms=10,
                   label="active times")
        a.set_ylabel(r"$\|I - B_L C\|$")
        a.legend(fontsize=8)
        a.set_title(f"synthesized L: {self.structure}, norm {self.norm:g}, {self.solver_status}")
        if self.gain is not None and len(axes) > 1:
            values = self.gain.evaluate(self.timepts)
            n, r = self.gain.shape
            for i, j in itertools.product(range(n), range(r)):
                axes[1].plot(self.timepts, values[:, i, j], label=f"$L_{{{i + 1}{j + 1}}}$")
            axes[1].set_xlabel("t [s]")
            axes[1].set_ylabel("L(t)")
            axes[1].legend(fontsize=8, ncol=min(4, n * r))
        return fig

    def to_dict(self) -> dict:
        """A JSON-ready summary (what ``symilc synthesize --json`` prints); NaN (no solution) becomes null."""
        out = {"rho": self.rho, "objective": self.objective, "solver_status": self.solver_status,
                "success": self.success, "message": self.message, "rho_xd": self.rho_xd, "rho0": self.rho0,
                "structure": self.structure, "norm": "inf" if math.isinf(self.norm) else int(self.norm),
                "scenarios": self.scenarios,
                "n_scenarios": self.n_scenarios, "grid_points": int(self.timepts.size),
                "active_times": int(self.active_times.size),
                "active_rows": self.info.get("active_rows"), "rows": self.info.get("rows"), "rounds": self.rounds,
                "method": self.method,
                "build_seconds": self.build_seconds, "solve_seconds": self.solve_seconds,
                "total_seconds": self.total_seconds}
        return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in out.items()}


# --- the blocks: affine matrix functions M_p(c) = H_p + G_p c whose norms are constrained ------------
@dataclass
class _Family:
    """Rows p of ||H_p + G_p c|| <= bound (None: the objective variable s; inf: evaluated, never imposed)."""

    name: str
    G: np.ndarray        # (R, a, b, nv)
    H: np.ndarray        # (R, a, b)
    bound: float | None
    time_index: np.ndarray  # (R,) index into the fine grid (-1: not a grid row)

    def values(self, c: np.ndarray, ord: float) -> np.ndarray:
        return matrix_norms(self.H + self.G @ c, ord)


def _norm_constraints(G: np.ndarray, H: np.ndarray, c, bound, ord: float, vectorized: bool) -> list:
    """cvxpy constraints ||H_p + G_p c||_ord <= bound for every row p (one constraint per block type)."""
    import cvxpy as cp

    R, a, b, nv = G.shape
    if ord == 1:  # the 1-norm is the inf-norm of the transpose
        G, H, a, b = G.transpose(0, 2, 1, 3), H.transpose(0, 2, 1), b, a
    square2 = ord == 2 and a == b == 2
    if vectorized and (ord != 2 or square2 or min(a, b) == 1):
        if square2:
            G = np.einsum("qe,rev->rqv", Z_2X2, G.reshape(R, 4, nv))
            H = H.reshape(R, 4) @ Z_2X2.T
        flat = G.reshape(-1, nv) @ c + H.reshape(-1)
        if square2:
            E = cp.reshape(flat, (R, 4), order="C")
            return [cp.norm(E[:, :2], 2, axis=1) + cp.norm(E[:, 2:], 2, axis=1) <= 2 * bound]
        if ord == 2:
            return [cp.norm(cp.reshape(flat, (R, a * b), order="C"), 2, axis=1) <= bound]
        return [cp.sum(cp.abs(cp.reshape(flat, (R * a, b), order="C")), axis=1) <= bound]
    # one constraint per block: the naive formulation, and the LMI of general 2-norm blocks
    out = []
    for p in range(R):
        Mp = cp.reshape(G[p].reshape(-1, nv) @ c + H[p].reshape(-1), (a, b), order="C")
        out.append((cp.sigma_max(Mp) if ord == 2 else cp.norm(Mp, "inf")) <= bound)
    return out


def _solve_restricted(families, active, nv, ord, vectorized):
    """One cvxpy/Clarabel solve over the active rows; returns (c, s, status, solve_seconds)."""
    import cvxpy as cp

    c = cp.Variable(nv)
    s = cp.Variable()
    constraints = []
    for fam, rows in zip(families, active, strict=True):
        if rows.size:
            constraints += _norm_constraints(fam.G[rows], fam.H[rows], c, s if fam.bound is None else fam.bound,
                                             ord, vectorized)
    program = cp.Problem(cp.Minimize(s), constraints)
    try:
        with warnings.catch_warnings():  # an inaccurate solve is reported through the status instead
            warnings.simplefilter("ignore", UserWarning)
            program.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        return None, math.nan, f"solver_error ({exc})", 0.0
    stats = program.solver_stats
    seconds = float(stats.solve_time or 0.0) if stats is not None else 0.0
    if c.value is None or s.value is None:
        return None, math.nan, program.status, seconds
    return np.asarray(c.value, dtype=float), float(s.value), program.status, seconds


def _new_rows(fam: _Family, viol: np.ndarray, active_mask: np.ndarray, tol: float, count: int) -> np.ndarray:
    """The worst violated rows that are local maxima in time (per scenario), at most ``count``."""
    candidates = np.flatnonzero((viol > tol) & ~active_mask)
    if candidates.size == 0:
        return candidates
    if fam.time_index.min() >= 0:
        n_t = int(fam.time_index.max()) + 1
        if viol.size % n_t == 0:
            V = viol.reshape(n_t, -1)
            left = np.vstack([np.full((1, V.shape[1]), -np.inf), V[:-1]])
            right = np.vstack([V[1:], np.full((1, V.shape[1]), -np.inf)])
            peaks = ((V >= left) & (V >= right)).reshape(-1)
            peak_candidates = candidates[peaks[candidates]]
            if peak_candidates.size:
                candidates = peak_candidates
    order = np.argsort(viol[candidates])[::-1]
    return candidates[order[:count]]


# --- problem data ------------------------------------------------------------------------------------
def _eval_map(fun: ca.Function, rows: int, cols: int, *args) -> np.ndarray:
    """Evaluate a CasADi Function on K points at once; (K, rows, cols)."""
    K = np.asarray(args[0]).reshape(-1).size
    out = pointwise.evaluate(fun, K, *args)[0]
    return out.reshape(rows, K, cols).transpose(1, 0, 2)


def _knots(kind: str, count: int, horizon: float) -> np.ndarray | None:
    return np.linspace(0.0, horizon, count) if kind == "samples" else None


def _basis(kind: str, count: int, horizon: float, timepts: np.ndarray) -> np.ndarray:
    """phi (len, count) with L(t) = sum_k phi_k(t) C_k, taken from Gain itself (one definition of L)."""
    unit = Gain(kind, np.eye(count)[:, None, :], horizon, timepts=_knots(kind, count, horizon))
    return unit.evaluate(timepts)[:, 0, :]


def _default_domain(plant, x_d: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, str]:
    if plant.state_bound is not None:
        b = plant.state_bound
        return np.column_stack([-b, b]), "the plant's state bound |x_i| <= b_i"
    pts = np.vstack([x_d, x0[None]])
    lo, hi = pts.min(axis=0) - np.pi, pts.max(axis=0) + np.pi
    return np.column_stack([lo, hi]), "the box around x_d and x_1(0), widened by pi in every state"


def g_x_box(problem, domain: np.ndarray, params: np.ndarray, method: str = "interval",
            samples: int = 20000) -> tuple[np.ndarray, str]:
    """(r, n, 2) lower/upper bounds of the entries of g_x(x, t, p) over x in ``domain``, t in [0, T + tau2]
    and p in the given parameter values, and how they were found.

    "interval": interval arithmetic through g_x's CasADi expression graph over the box (with p over
    the range of the given values): an outer box, exact for entries in which every variable appears
    once; falls back to "samples" when an operation has no interval rule or the bound is unbounded.
    "samples": the extremes of a dense grid, each polished by a bounded L-BFGS-B search (an inner box).
    """
    plant = problem.plant
    t_end = problem.horizon + problem.delay_bounds[1]
    if method == "interval":
        lower = [np.zeros(1), domain[:, 0], params.min(axis=0)]
        upper = [np.full(1, t_end), domain[:, 1], params.max(axis=0)]
        try:
            lo, hi = _interval_evaluate(plant.functions().g_x, lower, upper)
        except _NoIntervalRule as exc:
            box, text = g_x_box(problem, domain, params, "samples", samples)
            return box, f"{text} ({exc})"
        if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
            return np.stack([lo, hi], axis=-1), "interval arithmetic"
        box, text = g_x_box(problem, domain, params, "samples", samples)
        return box, f"{text} (interval bounds are unbounded)"
    n, r = plant.n, plant.r
    fn = plant.functions()
    z = ca.vertcat(plant.x, plant.t)
    depends_t = ca.depends_on(ca.jacobian(plant.g, plant.x), plant.t)
    per = max(2, int(round(samples ** (1.0 / n))))
    axes = [np.linspace(lo, hi, per) if hi > lo else np.array([lo]) for lo, hi in domain]
    X = np.array(np.meshgrid(*axes, indexing="ij")).reshape(n, -1)
    times = np.linspace(0.0, t_end, 21) if depends_t else np.array([0.0])
    box = np.full((r, n, 2), np.nan)
    bounds = list(zip(np.append(domain[:, 0], 0.0), np.append(domain[:, 1], t_end if depends_t else 0.0), strict=True))
    gx = ca.jacobian(plant.g, plant.x)
    for p in params:
        values = np.concatenate([_eval_map(fn.g_x, r, n, np.full((1, X.shape[1]), tk), X, p) for tk in times])
        Z = np.vstack([np.tile(X, times.size), np.repeat(times, X.shape[1])[None]])
        for i, j in itertools.product(range(r), range(n)):
            entry = values[:, i, j]
            expr = ca.substitute(gx[i, j], plant.p, ca.DM(p)) if p.size else gx[i, j]
            entry_fn = ca.Function("entry", [z], [expr, ca.gradient(expr, z)])
            spread = entry.max() - entry.min() > 1e-12 * max(1.0, float(np.abs(entry).max()))
            for col, sign in ((0, 1.0), (1, -1.0)):
                k = int(np.argmin(sign * entry))
                best = sign * entry[k]
                if spread:
                    best = min(best, _polish(entry_fn, sign, Z[:, k], bounds))
                best *= sign
                old = box[i, j, col]
                box[i, j, col] = best if np.isnan(old) else (min(old, best) if col == 0 else max(old, best))
    return box, f"dense samples ({X.shape[1]} states x {times.size} times) polished by L-BFGS-B"


class _NoIntervalRule(Exception):
    """An operation of the expression graph has no interval rule here."""


def _interval_sin(lo: float, hi: float) -> tuple[float, float]:
    if hi - lo >= 2 * np.pi:
        return -1.0, 1.0

    def reaches(c):  # some c + 2 k pi lies in [lo, hi]
        return c + 2 * np.pi * np.ceil((lo - c) / (2 * np.pi)) <= hi

    ends = (np.sin(lo), np.sin(hi))
    return (-1.0 if reaches(-np.pi / 2) else min(ends)), (1.0 if reaches(np.pi / 2) else max(ends))


def _interval_pow(lo: float, hi: float, e: float) -> tuple[float, float]:
    if float(e).is_integer():
        k = int(e)
        if k < 0 and lo <= 0 <= hi:
            raise _NoIntervalRule("x^k with k < 0 over an interval holding 0")
        ends = sorted((lo ** k, hi ** k))
        if k % 2 == 0 and lo < 0 < hi:
            return 0.0, ends[1] if k > 0 else math.inf
        return ends[0], ends[1]
    if lo < 0:
        raise _NoIntervalRule("x^e, e non-integer, over negative x")
    return tuple(sorted((lo ** e, hi ** e)))


def _interval_evaluate(fun: ca.Function, lower: list, upper: list) -> tuple[np.ndarray, np.ndarray]:
    """Interval enclosure of the first output of an SX Function over the input box [lower, upper]
    (dense (rows, cols) lower and upper arrays), one instruction of the algorithm at a time."""
    lo, hi = np.zeros(fun.sz_w()), np.zeros(fun.sz_w())
    sp = fun.sparsity_out(0)
    out_lo, out_hi = np.zeros(sp.shape), np.zeros(sp.shape)
    rows, cols = sp.get_triplet()
    monotone = {ca.OP_EXP: np.exp, ca.OP_TANH: np.tanh, ca.OP_ATAN: np.arctan, ca.OP_SINH: np.sinh,
                ca.OP_SQRT: np.sqrt, ca.OP_LOG: np.log}
    for k in range(fun.n_instructions()):
        op, args, res = fun.instruction_id(k), fun.instruction_input(k), fun.instruction_output(k)
        if op == ca.OP_INPUT:
            lo[res[0]], hi[res[0]] = lower[args[0]][args[1]], upper[args[0]][args[1]]
            continue
        if op == ca.OP_OUTPUT:
            if res[0] == 0:
                out_lo[rows[res[1]], cols[res[1]]], out_hi[rows[res[1]], cols[res[1]]] = lo[args[0]], hi[args[0]]
            continue
        if op == ca.OP_CONST:
            lo[res[0]] = hi[res[0]] = fun.instruction_constant(k)
            continue
        a, b = lo[args[0]], hi[args[0]]
        c, d = (lo[args[1]], hi[args[1]]) if len(args) > 1 else (0.0, 0.0)
        if op == ca.OP_ASSIGN:
            new = (a, b)
        elif op == ca.OP_ADD:
            new = (a + c, b + d)
        elif op == ca.OP_SUB:
            new = (a - d, b - c)
        elif op == ca.OP_NEG:
            new = (-b, -a)
        elif op == ca.OP_TWICE:
            new = (2 * a, 2 * b)
        elif op in (ca.OP_MUL, ca.OP_DIV, ca.OP_INV):
            if op != ca.OP_MUL:
                den = (a, b) if op == ca.OP_INV else (c, d)
                if den[0] <= 0 <= den[1]:
                    raise _NoIntervalRule("division by an interval holding 0")
                inv = (1 / den[1], 1 / den[0])
                a, b, c, d = (1.0, 1.0, *inv) if op == ca.OP_INV else (a, b, *inv)
            prods = (a * c, a * d, b * c, b * d)
            new = (min(prods), max(prods))
        elif op == ca.OP_SQ:
            new = _interval_pow(a, b, 2)
        elif op in (ca.OP_CONSTPOW, ca.OP_POW):
            if c != d:
                raise _NoIntervalRule("x^y with a variable exponent")
            new = _interval_pow(a, b, c)
        elif op == ca.OP_SIN:
            new = _interval_sin(a, b)
        elif op == ca.OP_COS:
            new = _interval_sin(a + np.pi / 2, b + np.pi / 2)
        elif op == ca.OP_FABS:
            new = (0.0 if a <= 0 <= b else min(abs(a), abs(b)), max(abs(a), abs(b)))
        elif op == ca.OP_COSH:
            new = (1.0 if a <= 0 <= b else min(np.cosh(a), np.cosh(b)), max(np.cosh(a), np.cosh(b)))
        elif op in (ca.OP_FMIN, ca.OP_FMAX):
            f = min if op == ca.OP_FMIN else max
            new = (f(a, c), f(b, d))
        elif op in (ca.OP_LT, ca.OP_LE):  # a truth value: 1, 0 or either
            strict = op == ca.OP_LT
            new = (1.0, 1.0) if (b < c if strict else b <= c) else (0.0, 0.0) if (a >= d if strict else a > d) \
                else (0.0, 1.0)
        elif op == ca.OP_NOT:
            new = (1.0 - b, 1.0 - a) if (a, b) in ((0.0, 0.0), (1.0, 1.0), (0.0, 1.0)) else (0.0, 1.0)
        elif op == ca.OP_SIGN:
            new = (float(np.sign(a)), float(np.sign(b)))
        elif op == ca.OP_IF_ELSE_ZERO:  # condition ? value : 0
            new = (0.0, 0.0) if a == b == 0 else (c, d) if not a <= 0 <= b else (min(c, 0.0), max(d, 0.0))
        elif op in monotone:
            if op in (ca.OP_SQRT, ca.OP_LOG) and a < 0 or op == ca.OP_LOG and a == 0:
                raise _NoIntervalRule("sqrt or log outside its domain")
            new = (monotone[op](a), monotone[op](b))
        else:
            raise _NoIntervalRule(f"CasADi operation {op} has no interval rule")
        lo[res[0]], hi[res[0]] = new
    return out_lo, out_hi


def _polish(entry_fn: ca.Function, sign: float, z0: np.ndarray, bounds: list) -> float:
    """min of sign * entry(z) over the box, by L-BFGS-B from z0."""
    from scipy.optimize import minimize

    def fun(z):
        value, grad = entry_fn(z)
        return sign * float(value), sign * np.asarray(grad, dtype=float).reshape(-1)

    return float(minimize(fun, z0, jac=True, method="L-BFGS-B", bounds=bounds).fun)


def _box_vertices(box: np.ndarray) -> np.ndarray:
    """(V, r, n) vertices of the interval box (entries with lower == upper are not doubled)."""
    lo, hi = box[..., 0], box[..., 1]
    varying = np.flatnonzero((hi - lo).reshape(-1) > 1e-12 * np.maximum(1.0, np.abs(hi).reshape(-1)))
    if 2 ** varying.size > _MAX_GLOBAL_VERTICES:
        raise SymilcValueError("scenarios", f"the global g_x box has {varying.size} varying entries "
                               f"({2 ** varying.size} vertices)",
                               "narrow the domain, or use parameter scenarios instead of 'global'")
    out = []
    for corner in itertools.product((0, 1), repeat=varying.size):
        V = lo.reshape(-1).copy()
        V[varying] = np.where(np.array(corner, dtype=bool), hi.reshape(-1)[varying], lo.reshape(-1)[varying])
        out.append(V.reshape(lo.shape))
    return np.array(out)


# --- the program -------------------------------------------------------------------------------------
def synthesize(problem, structure: str = "constant", norm=2, scenarios="vertices", domain=None,
               rho0_max: float | None = None, gain_bound: float | None = None, mask=None, grid=None,
               tol: float = 1e-7, method: str = "active-set", max_rounds: int = 60,
               box: str = "interval", progress: bool | None = None,
               margin: float = CERTIFICATE_MARGIN) -> SynthesisResult:
    """The gain L minimizing rho* = max_{i, theta} ||I - A(t_i) L(t_i) C_theta(t_i)|| (condition (7)).

    Parameters
    ----------
    problem : Problem
        The plant and task (x_d is computed when the model gives none).
    structure : str
        'constant' | 'pwc:K' | 'pwl:K' | 'poly:D' (Legendre of degree D).
    norm : 2, 1 or inf
        The norm of (7).
    scenarios : str or array_like
        'vertices' (nominal and the vertices of the parameter bounds), 'nominal', 'global' (the g_x box
        over ``domain``) or an (S, n_p) array of parameter samples.
    domain : array_like, optional
        The (n, 2) state box of 'global' (default the plant's state bound or x_d's range widened by pi).
    rho0_max : float, optional
        An upper bound imposed on the initial-state factor of law (6).
    gain_bound : float, optional
        A bound on ||L(t)||.
    mask : array_like, optional
        A boolean n x r array: the entries of L that may be nonzero (False fixes one to zero).
    grid : array_like or int, optional
        The fine grid (default the sample times; an int is a uniform grid on [0, T]).
    tol : float
        The active set stops when the fine-grid sup exceeds the program's optimum by at most tol * max(1, rho*).
    method : str
        'active-set' (default), 'full' (every grid row at once, vectorized) or 'loop' (one cvxpy constraint
        per row: the naive formulation).
    max_rounds : int
        Active-set rounds at most.
    box : str
        How the global g_x box is found: 'interval' (interval arithmetic, an outer box; samples where it
        has no rule) or 'samples'.
    progress : bool, optional
        A bar on stderr (None: only when stderr is a terminal).
    margin : float
        How far below 1 rho* must be for the gain to meet (7) (``SynthesisResult.meets``; default
        ``Budget.certificate_margin``, what verify's (7) row asks).

    Returns
    -------
    SynthesisResult
        The gain (None when the program fails), rho* and its curves, ``solver_status``, ``success`` and
        ``message``.
    """
    from symilc.problem import check_problem

    start = time.perf_counter()
    problem = check_problem(problem)
    plant = problem.plant
    n, m, r = plant.n, plant.m, plant.r
    kind, n_basis = parse_structure(structure)
    ord = parse_norm(norm)
    rho0_max = _positive(rho0_max, "rho0_max", "give a bound rho0_max > 0 on ||I - Itilde L(0) g_x(x_d(0))||, or None")
    gain_bound = _positive(gain_bound, "gain_bound", "give a bound > 0 on ||L(t)||, or None")
    free = _check_mask(mask, n, r)
    timepts = _check_grid(grid, problem.horizon, problem.timepts)
    tol = _positive(tol, "tol", "give a tolerance > 0 on rho, relative to max(1, rho) (e.g. 1e-7)")
    margin = checked_margin(margin)
    check_choice(method, METHODS, "method")
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, (int, np.integer)) or max_rounds < 1:
        raise SymilcValueError("max_rounds", f"is {max_rounds!r}", "give a positive integer")
    params, scen_text, is_global = parse_scenarios(plant, scenarios)
    domain = _check_domain(domain, n)
    if box not in ("interval", "samples"):
        raise SymilcValueError("box", f"{box!r} is unknown", "use 'interval' or 'samples'")
    if domain is not None and not is_global:
        raise SymilcValueError("domain", "is only used with scenarios='global'", "pass scenarios='global' or drop domain")

    bar = progress_bar(2, "synthesize", progress)
    bar.set_postfix_str("the matrices of (7)")
    data = _condition_data(problem, timepts, params, is_global, domain, box)
    bar.update()
    bar.set_postfix_str("solving")
    if is_global:
        scen_text = f"global: {data.info['vertices']}^2 g_x box vertex pairs x {len(params)} parameter scenario(s) " \
                    f"over {data.info['domain_text']}, box by {data.info['g_x_box_method']}"
    phi = _basis(kind, n_basis, problem.horizon, timepts)                             # (P, K)
    cols = np.flatnonzero(np.tile(free.reshape(-1), n_basis))                         # the free coefficients
    families = _families(data, phi, _basis(kind, n_basis, problem.horizon, np.zeros(1)), cols, rho0_max, gain_bound)
    n_start = max(11, 4 * n_basis + 1) if method == "active-set" else None
    c_opt, s_opt, status, rounds, active_masks, solve_seconds = _solve(families, cols.size, ord, method, tol, max_rounds,
                                                                       n_start)
    bar.update()
    bar.close()
    P, S = timepts.size, data.C.shape[0]
    total = time.perf_counter() - start
    active_times = timepts[np.unique(families[0].time_index[active_masks[0]])]
    info = dict(data.info, rho0_max=rho0_max, gain_bound=gain_bound, mask=free.tolist(), tol=tol, grid_points=int(P),
                active_rows=int(active_masks[0].sum()), rows=int(active_masks[0].size))
    common = dict(timepts=timepts, active_times=active_times, rounds=rounds, structure=structure, norm=ord,
                  scenarios=scen_text, n_scenarios=S, method=method, solve_seconds=solve_seconds,
                  build_seconds=total - solve_seconds, total_seconds=total, info=info)
    if c_opt is None:
        why = f"the solver failed ({status})"
        if status.startswith("infeasible"):
            why = f"the program is {status.replace('_', ' ')}" + (
                f" (rho0_max = {rho0_max} or gain_bound = {gain_bound} cannot be met)" if rho0_max or gain_bound else "")
        nan_t = np.full(P, np.nan)
        return SynthesisResult(None, math.nan, math.nan, status, False, why, rho_t=nan_t, rho_xd_t=nan_t,
                               rho_xd=math.nan, rho0=math.nan, **common)
    coeffs = np.zeros(n_basis * n * r)
    coeffs[cols] = c_opt
    coeffs = coeffs.reshape(n_basis, n, r)
    rho_t = families[0].values(c_opt, ord).reshape(P, S).max(axis=1)
    rho = float(rho_t.max())
    rho_xd_t = matrix_norms(np.eye(m) - data.A @ np.einsum("pk,kab->pab", phi, coeffs) @ data.C_xd, ord)
    rho0 = float(families[-1].values(c_opt, ord).max())
    gap = rho - s_opt
    converged = gap <= tol * max(1.0, abs(s_opt))
    feasible = all(float((f.values(c_opt, ord) - f.bound).max()) <= tol * max(1.0, f.bound)
                   for f in families[1:] if np.isfinite(f.bound))
    success = converged and feasible and status == "optimal"
    gain = Gain(kind, coeffs, problem.horizon, timepts=_knots(kind, n_basis, problem.horizon), info={
        "synthesized": True, "structure": structure, "norm": "inf" if math.isinf(ord) else int(ord),
        "rho": rho, "rho_xd": float(rho_xd_t.max()), "rho0": rho0, "scenarios": scen_text, "model": problem.name},
        fingerprint=fingerprint(problem))
    if success:
        message = (f"rho* = {rho:.6g} over {P} times x {S} scenarios ({scen_text}); {rounds} round(s), "
                   f"{active_times.size} active times; rho along x_d = {rho_xd_t.max():.6g}, rho_0 = {rho0:.4g}; "
                   + ("condition (7) holds (rho* < 1)" if clears_margin(rho, margin) else
                      f"rho* is 1 to within {margin:.2g}: rounding cannot tell it from 1 (for m > r it is exactly 1), "
                      "so no gain of this structure is shown to meet condition (7)" if not beyond_margin(rho, margin)
                      else "rho* >= 1: no gain of this structure meets condition (7) on these scenarios"))
    elif status != "optimal":
        message = f"the solver returned {status}: rho* = {rho:.6g} may be inaccurate (program optimum {s_opt:.6g})"
    elif not converged:
        message = (f"the active set did not converge in {rounds} rounds: fine-grid rho = {rho:.6g} exceeds the "
                   f"program's optimum {s_opt:.6g} by {gap:.3g} > tol = {tol:g} (relative to max(1, rho))")
    else:
        message = "the solution violates rho0_max or gain_bound on the fine grid by more than tol"
    return SynthesisResult(gain, rho, s_opt, status, success, message, margin=margin, rho_t=rho_t, rho_xd_t=rho_xd_t,
                           rho_xd=float(rho_xd_t.max()), rho0=rho0, **common)


@dataclass
class _ConditionData:
    """The matrices of (7) and (6) on the grid (from ``condition.ConditionMatrices``): A (P, m, n), C (S, P, r, m)
    over the program's scenarios, C along x_d for the nominal plant (P, r, m), Itilde (n, n) and G(0) per
    parameter scenario (Sp, r, n)."""

    A: np.ndarray
    C: np.ndarray
    C_xd: np.ndarray
    Itilde: np.ndarray
    G0: np.ndarray
    info: dict


def _condition_data(problem, timepts: np.ndarray, params: np.ndarray, is_global: bool, domain,
                    box_method: str) -> _ConditionData:
    plant = problem.plant
    P, r, m = timepts.size, plant.r, plant.m
    # the nominal plant first (for rho along x_d), then the program's parameter scenarios
    data = ConditionMatrices(problem, timepts, np.vstack([plant.nominal_params[None], params]))
    info = {"params": params.tolist()}
    if is_global:
        if domain is None:
            domain, info["domain_text"] = _default_domain(plant, data.x_shift.reshape(-1, plant.n), problem.x0)
        else:
            info["domain_text"] = "the given domain"
        box, info["g_x_box_method"] = g_x_box(problem, domain, params, box_method)
        V = _box_vertices(box)
        # scenario s = (parameter, vertex at t + tau1, vertex at t + tau2)
        VB1 = np.einsum("arn,spnm->saprm", V, data.B_shift[1:, 0])
        VB2 = np.einsum("brn,spnm->sbprm", V, data.B_shift[1:, 1])
        C = (VB1[:, :, None] + VB2[:, None, :]).reshape((-1, P, r, m))              # (S, P, r, m)
        info.update(domain=domain.tolist(), g_x_box=box.tolist(), vertices=V.shape[0])
    else:
        C = data.C[1:]
    return _ConditionData(data.A, C, data.C[0], data.itilde, data.G0[1:], info)


def _families(data: _ConditionData, phi: np.ndarray, phi0: np.ndarray, cols: np.ndarray, rho0_max, gain_bound) -> list:
    """The blocks: rho (the objective), ||L(t_i)|| <= gain_bound (optional) and rho_0 (last; bound inf when
    unconstrained, so that it is evaluated but never enters the program)."""
    S, P, r, m = data.C.shape
    n = data.Itilde.shape[0]

    def lift(left, right, weights):
        """G[p, j, l, v] = weights[p, k] left[p, j, a] right[p, b, l] for v = (k, a, b) (free ones only)."""
        full = np.einsum("pk,pja,pbl->pjlkab", weights, left, right)
        return full.reshape(full.shape[:3] + (-1,))[..., cols]

    size = P * S * m * m * cols.size
    if size > _MAX_ENTRIES:
        raise SymilcValueError("grid", f"{P} times x {S} scenarios x {cols.size} coefficients need {size:.3g} numbers "
                               f"(limit {_MAX_ENTRIES:.0g})", "use a coarser grid, fewer scenarios or a smaller structure")
    # objective rows ordered (time, scenario): a row's time is row // S
    C_rows = data.C.transpose(1, 0, 2, 3).reshape(P * S, r, m)
    families = [_Family("rho", -lift(np.repeat(data.A, S, axis=0), C_rows, np.repeat(phi, S, axis=0)),
                        np.broadcast_to(np.eye(m), (P * S, m, m)).copy(), None, np.repeat(np.arange(P), S))]
    if gain_bound is not None:  # ||L(t_i)|| <= gain_bound at the grid times (once per distinct basis row)
        where = np.sort(np.unique(np.round(phi, 14), axis=0, return_index=True)[1])
        Gl = lift(np.repeat(np.eye(n)[None], where.size, 0), np.repeat(np.eye(r)[None], where.size, 0), phi[where])
        families.append(_Family("gain", Gl, np.zeros((where.size, n, r)), gain_bound,
                                where if where.size == P else np.full(where.size, -1)))
    # rho_0 = ||I - Itilde L(0) G(0)|| for every parameter scenario
    Sp = data.G0.shape[0]
    families.append(_Family("rho0", -lift(np.repeat(data.Itilde[None], Sp, 0), data.G0, np.repeat(phi0, Sp, 0)),
                            np.broadcast_to(np.eye(n), (Sp, n, n)).copy(), math.inf if rho0_max is None else rho0_max,
                            np.full(Sp, -1)))
    return families


def _solve(families: list, nv: int, ord: float, method: str, tol: float, max_rounds: int, n_start: int | None):
    """Solve on an active set (``n_start`` coarse times first) or on every row (``n_start`` None).
    Returns (c, s, status, rounds, active masks, solve seconds)."""
    objective = families[0]
    P = int(objective.time_index.max()) + 1
    masks = [np.full(f.G.shape[0], f.bound is None or np.isfinite(f.bound)) for f in families]
    if n_start is not None:
        masks[0] = np.isin(objective.time_index, np.unique(np.linspace(0, P - 1, min(P, n_start)).round().astype(int)))
    solve_seconds, rounds, c_opt, s_opt = 0.0, 0, None, math.nan
    while True:
        rounds += 1
        c_new, s_new, status, seconds = _solve_restricted(families, [np.flatnonzero(a) for a in masks], nv, ord,
                                                          vectorized=method != "loop")
        solve_seconds += seconds
        if c_new is None or status not in ("optimal", "optimal_inaccurate"):
            return None, math.nan, status, rounds, masks, solve_seconds
        c_opt, s_opt = c_new, s_new
        if n_start is None:
            break
        added = 0
        for k, fam in enumerate(families):
            bound = s_opt if fam.bound is None else fam.bound
            rows = _new_rows(fam, fam.values(c_opt, ord) - bound, masks[k], tol * max(1.0, abs(bound)), max(4, nv))
            masks[k][rows] = True
            added += rows.size
        if added == 0 or rounds >= max_rounds:
            break
    return c_opt, s_opt, status, rounds, masks, solve_seconds
