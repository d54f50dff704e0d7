"""Bounds and Lipschitz constants of Assumptions 2-4 from CasADi Jacobians, over a domain.

    b_f = sup ||f||, b_B = sup ||B||, b_gx = sup ||g_x||, k_f1 = sup ||f_x||, k_f2 = sup ||f_{x_tau}||,
    k_g = sup ||g_x||, k_gx = sup ||d vec(g_x) / dx||, k_gt = sup ||d g_t / dx||,
    b_w = sup ||w||, b_v = sup ||v'||                                                    (2-norms)

Each sup is taken over dense random samples of the domain (seeded) and refined by local ascent
from the best samples, so every value is an estimate from below of the true sup. The domain is a
tube {x : |x - x_d(t)|_inf <= radius} around x_d (x(t - tau) around x_d(t - tau), tau in [tau1, tau2])
by default, or a box the user gives. The paper asks for global bounds: evaluating the tube at
growing radii shows when one cannot exist (the sup keeps growing with the radius), and so does a sup
found next to the edge of the plant's domain (sqrt or log of a state near 0): from the largest value found,
toward the nearest sample where the quantity is not finite, the value keeps growing as the distance to that
edge halves (``_edge_growth``; c / (2 sqrt(h)) by sqrt(2) per halving).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from symilc.condition import parameter_scenarios
from symilc.errors import SymilcValueError
from symilc.norms import left_inverse

QUANTITIES = {
    "b_f": "sup ||f(x, x_tau, t)||", "b_B": "sup ||B(x, t)||", "b_gx": "sup ||g_x(x, t)||",
    "k_f1": "sup ||df/dx||", "k_f2": "sup ||df/dx_tau||", "k_g": "sup ||dg/dx||",
    "k_gx": "sup ||d vec(g_x)/dx||", "k_gt": "sup ||d g_t/dx||", "b_w": "sup ||w(x, t)||",
    "b_v": "sup ||dv/dt||",
}
STATE_FREE = ("b_B", "b_v")   # b_B only while B does not depend on x
MAX_GROWTH_SCENARIOS = 4   # the growth test samples at most the first few scenarios (nominal first)


@dataclass
class Bound:
    """One sup: ``value`` on the main domain (an estimate from below), attained at ``where``.

    ``growth`` maps tube radius -> sup; ``unbounded`` flags growth that rules out a global bound: with the tube, or
    (``edge``: where, and the values as the distance halves) toward the edge of the plant's domain.
    """

    name: str
    meaning: str
    value: float
    where: dict
    growth: dict = field(default_factory=dict)
    unbounded: bool = False
    edge: dict | None = None


@dataclass
class BoundsResult:
    """All bounds of Assumptions 2 and 4, plus Assumption 3's sigma_min(B) and Itilde(t) deviation."""

    bounds: dict
    domain: str
    sigma_min: float
    sigma_min_time: float
    itilde_deviation: float
    itilde_deviation_time: float
    samples: int
    skipped: int = 0
    evaluated: int = 0

    def __getitem__(self, name: str) -> Bound:
        return self.bounds[name]


def _quantity_functions(plant):
    """A CasADi Function (t, x, x_tau, p) -> the matrix whose 2-norm is each quantity, from the plant's functions."""
    fn = plant.functions()
    x, xt, t, p = ca.SX.sym("x", plant.n), ca.SX.sym("x_tau", plant.n), ca.SX.sym("t"), ca.SX.sym("p", plant.p.numel())
    gx = fn.g_x(t, x, p)
    exprs = {"b_f": fn.f(t, x, xt, p), "b_B": fn.B(t, x, p), "b_gx": gx, "k_f1": fn.f_x(t, x, xt, p),
             "k_f2": fn.f_xtau(t, x, xt, p), "k_g": gx, "k_gx": ca.jacobian(ca.vec(gx), x),
             "k_gt": ca.jacobian(fn.g_t(t, x, p), x), "b_w": fn.w(t, x, p), "b_v": fn.v_t(t, p)}
    return {k: ca.Function(k, [t, x, xt, p], [ca.densify(e)]) for k, e in exprs.items()}


def _norm2_batch(values: np.ndarray, rows: int, count: int) -> np.ndarray:
    mats = values.reshape(rows, count, -1).transpose(1, 0, 2)
    return np.linalg.norm(mats, 2, axis=(1, 2)) if mats.shape[2] > 1 else np.linalg.norm(mats[..., 0], axis=1)


class _Domain:
    """Maps unit coordinates (t in [0, 1], s, s_tau in [-1, 1]^n, tau in [0, 1]) to (t, x, x_tau)."""

    def __init__(self, problem, desired, radius, box):
        self.T = problem.horizon
        self.tau = problem.delay_bounds
        self.desired, self.radius = desired, radius
        self.box = None if box is None else np.asarray(box, dtype=float)
        self.limit = problem.plant.state_bound   # the plant is declared only inside |x_i| <= bound_i

    def __call__(self, z: np.ndarray):
        n = (z.shape[1] - 2) // 2
        t = z[:, 0] * self.T
        s, st, a = z[:, 1:1 + n], z[:, 1 + n:1 + 2 * n], z[:, -1]
        if self.box is not None:
            lo, hi = self.box[:, 0], self.box[:, 1]
            return t, lo + (s + 1) / 2 * (hi - lo), lo + (st + 1) / 2 * (hi - lo)
        tau = self.tau[0] + a * (self.tau[1] - self.tau[0])
        xd, _ = self.desired.evaluate(t)
        xl, _ = self.desired.evaluate(np.maximum(t - tau, 0.0))
        x, xt = xd + self.radius * s, xl + self.radius * st
        if self.limit is not None:
            x, xt = np.clip(x, -self.limit, self.limit), np.clip(xt, -self.limit, self.limit)
        return t, x, xt


def _sup(fun, domain, params, n, rng, samples, ascents, count=None):
    """sup of ||fun|| over the domain: dense samples, then L-BFGS-B ascent from the best ones.

    Non-finite values (samples where the plant is not defined, e.g. sqrt of a negative state) are skipped
    and counted in ``count`` ([skipped, evaluated]); -inf when no sample is finite."""
    rows = fun.size1_out(0)
    lo = np.r_[0.0, -np.ones(2 * n), 0.0]
    hi = np.r_[1.0, np.ones(2 * n), 1.0]
    z = lo + (hi - lo) * rng.random((samples, 2 * n + 2))
    z[:4, 1:1 + 2 * n] = 0.0   # x_d itself and the corners of t
    z[:4, 0] = [0.0, 1.0, 0.5, 0.25]
    batch = fun.map(samples)

    def values(zz, bf=batch, size=samples):
        t, x, xt = domain(zz)
        out = np.asarray(bf(t, x.T, xt.T, params)).reshape(rows, size, -1)
        finite = np.all(np.isfinite(out), axis=(0, 2))
        result = np.full(size, -np.inf)
        if finite.any():
            result[finite] = _norm2_batch(out[:, finite].reshape(rows, -1), rows, int(finite.sum()))
        return result

    vals = values(z)
    if count is not None:
        count[0] += int(np.sum(~np.isfinite(vals)))
        count[1] += samples
    if not np.isfinite(vals).any():
        return -np.inf, {}
    outside = z[~np.isfinite(vals)]
    best = np.argsort(vals)[::-1][:ascents]
    top_v, top_z = float(vals.max()), z[int(np.argmax(vals))]
    single = fun.map(1)
    for k in best:
        res = minimize(lambda zz: -max(values(zz[None], single, 1)[0], 0.0), z[k], method="L-BFGS-B",
                       bounds=list(zip(lo, hi, strict=True)), options={"maxiter": 30})
        if np.isfinite(res.fun) and -res.fun > top_v:
            top_v, top_z = float(-res.fun), res.x
    t, x, xt = domain(top_z[None])
    where = {"t": float(t[0]), "x": x[0].tolist(), "x_tau": xt[0].tolist()}
    if ascents and outside.size:
        edge = _edge_growth(lambda zz: values(zz[None], single, 1)[0], top_z, outside)
        if edge is not None:
            t, x, xt = domain(edge.pop("z")[None])
            where["edge"] = dict(edge, t=float(t[0]), x=x[0].tolist(), x_tau=xt[0].tolist())
    return top_v, where


EDGE_HALVINGS = 8   # halvings of the distance to the domain's edge watched
EDGE_RATIO = 1.1    # each of them must multiply the value by at least this (sqrt(2) for c / (2 sqrt(h)))


def _edge_growth(value, top, outside, bisections: int = 50) -> dict | None:
    """Whether ``value`` (unit coordinates -> the quantity, -inf where not finite) grows without limit toward the
    edge of the plant's domain: the edge is bisected on the segment from ``top`` (the largest value found) to the
    nearest point of ``outside`` (where it is not finite), then the value is read as the distance to the edge halves
    EDGE_HALVINGS times; it grows when every halving multiplies it by EDGE_RATIO or more. Returns the edge point
    ("z") and the values read ("values"), or None."""
    inside, out = top.copy(), outside[int(np.argmin(np.sum((outside - top) ** 2, axis=1)))].copy()
    for _ in range(bisections):
        mid = (inside + out) / 2
        inside, out = (mid, out) if np.isfinite(value(mid)) else (inside, mid)
    step = top - inside
    read = [value(inside + step * 2.0 ** -k) for k in range(EDGE_HALVINGS + 1)]
    grows = all(np.isfinite(v) and v > 0 for v in read) and all(b >= EDGE_RATIO * a for a, b in zip(read, read[1:]))
    return {"z": inside, "values": [float(v) for v in read]} if grows else None


def plant_bounds(problem, desired=None, radius: float = 1.0, box=None, radii=None,
                 samples: int = 2000, ascents: int = 3, seed: int = 0, scenarios=None,
                 a3_scenarios=None) -> BoundsResult:
    """The bounds of Assumptions 2-4 (estimates from below) and the A3 checks on [0, T].

    ``scenarios``: the parameter points (S, n_p) the bounds sample (default the nominal point and the vertices);
    ``a3_scenarios``: those of the A3 checks, a few matrix factorizations per point (default ``scenarios``).

    ``box``: (n, 2) lower/upper state bounds (used for x and x_tau) instead of the tube of
    ``radius`` around x_d. ``radii``: tube radii evaluated to flag growth, default s (1, 10, 100)
    with s = max(1, max |x_d|_inf); a sup that grows by more than 50% from each radius to the next
    is flagged as unbounded (no global bound exists).
    """
    plant = problem.plant
    n = plant.n
    if box is None and desired is None:
        raise SymilcValueError("desired", "is needed for the tube domain", "pass desired= or a box=")
    if box is not None:
        box = np.asarray(box, dtype=float)
        if box.shape != (n, 2) or not np.all(box[:, 0] <= box[:, 1]):
            raise SymilcValueError("box", f"has shape {box.shape} or lower > upper", f"give {n} rows (lower, upper)")
    if not radius > 0:
        raise SymilcValueError("radius", f"is {radius}", "give a positive tube radius")
    scenarios = parameter_scenarios(plant) if scenarios is None else np.atleast_2d(np.asarray(scenarios, float))
    rng = np.random.default_rng(seed)
    funs = _quantity_functions(plant)
    main = _Domain(problem, desired, radius, box)
    if radii is None and desired is not None:
        scale = max(1.0, float(np.max(np.abs(desired.evaluate(np.linspace(0, problem.horizon, 201))[0]))))
        radii = (scale, 10 * scale, 100 * scale)
    out = {}
    skipped = [0, 0]
    for name, fun in funs.items():
        value, where = -np.inf, {}
        if len(scenarios) > 1:   # sample every scenario, ascend only from the worst one
            found = [(_sup(fun, main, ps, n, rng, samples // 4, 0, skipped), ps) for ps in scenarios]
            (value, where), top = max(found, key=lambda item: item[0][0])
            where = dict(where, params=top.tolist())
        for ps in scenarios if len(scenarios) == 1 else [top]:
            v, w = _sup(fun, main, ps, n, rng, samples, ascents, skipped)
            if v > value:
                value, where = v, dict(w, params=ps.tolist())
        growth, unbounded = {}, False
        state_free = name in STATE_FREE and not (name == "b_B" and plant.state_dependent_B)
        if desired is not None and not state_free:
            for rad in radii:
                growth[float(rad)] = max(_sup(fun, _Domain(problem, desired, rad, None), ps, n, rng,
                                              samples // 4, 0)[0] for ps in scenarios[:MAX_GROWTH_SCENARIOS])
            g = np.array(list(growth.values()))
            unbounded = bool(g.size > 1 and np.all(np.isfinite(g)) and np.all(g[1:] > 1.5 * g[:-1] + 1e-12))
        edge = where.pop("edge", None)
        out[name] = Bound(name, QUANTITIES[name], float(value) if np.isfinite(value) else float("nan"), where,
                          growth, unbounded or edge is not None, edge)
    sig, sig_t, dev, dev_t = _assumption3(problem, scenarios if a3_scenarios is None else
                                          np.atleast_2d(np.asarray(a3_scenarios, float)), desired)
    domain = (f"box {box.tolist()}" if box is not None else f"tube of radius {radius:g} (inf-norm) around x_d")
    if plant.state_bound is not None and box is None:
        domain += f" within the state bound {plant.state_bound.tolist()}"
    return BoundsResult(out, domain, sig, sig_t, dev, dev_t, samples, skipped[0], skipped[1])


def require_full_rank(problem, per_sample: int = 10) -> None:
    """Raise the Assumption-3 error of ``norms.left_inverse`` (the one every command gives) when the nominal
    B(t) loses column rank on [0, T], before any numerics that would invert B^T B. A state-dependent B(x, t) is
    taken at x_1(0), the one state known before x_d."""
    plant = problem.plant
    t = np.linspace(0.0, problem.horizon, problem.N * per_sample + 1)
    Bt = plant.functions().input_matrices(t, problem.x0, plant.nominal_params)
    if not np.all(np.isfinite(Bt)):
        k = int(np.argmax(~np.all(np.isfinite(Bt), axis=(1, 2))))
        raise SymilcValueError("plant.B", f"B(t) is not finite at t = {t[k]:.4g}",
                               "give a B(t) that is finite and of full column rank m on [0, T] (Assumption 3)")
    left_inverse(Bt, t)


def _assumption3(problem, scenarios, desired=None, per_sample: int = 10):
    """min sigma_min(B) and max ||Itilde(t) - Itilde(0)||_2 on a fine grid of [0, T], over scenarios; a
    state-dependent B(x, t) along x_d (``desired``), else at x_1(0)."""
    plant = problem.plant
    fn = plant.functions()
    t = np.linspace(0.0, problem.horizon, problem.N * per_sample + 1)
    states = desired.evaluate(t)[0] if plant.state_dependent_B and desired is not None else problem.x0
    sig, sig_t, dev, dev_t = np.inf, 0.0, 0.0, 0.0
    for ps in scenarios:
        Bt = fn.input_matrices(t, states, ps)
        s = np.linalg.svd(Bt, compute_uv=False)[:, -1]
        if s.min() < sig:
            sig, sig_t = float(s.min()), float(t[int(np.argmin(s))])
        U = np.linalg.svd(Bt, full_matrices=False)[0]
        P = U @ U.transpose(0, 2, 1)
        d = np.linalg.norm(P - P[0], 2, axis=(1, 2))
        if d.max() > dev:
            dev, dev_t = float(d.max()), float(t[int(np.argmax(d))])
    return sig, sig_t, dev, dev_t
