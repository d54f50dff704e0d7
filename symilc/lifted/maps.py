"""Sampled trial-to-trial maps built from the simulator: ``sampled_map`` (dense or matrix-free) and ``SampledMap``.

z = (x_k(0), vec u_k); the map z_{k+1} = law(u_k, y(u_k, x_k(0)), x_k(0)) linearized along x_d, u_d (or, for a
model-based law without x_d, along the model's own fixed point: ``SampledMap.point`` says which). The dense path forms
M from the compiled trial's Jacobian (``symilc.simulation.simulate_jacobian``); the matrix-free path applies it
through J v / J^T w (``symilc.sensitivities``) and the law's transpose. Both yield the same typed facts, which
``symilc.lifted.decision.decide`` turns into the map's ``MapVerdict``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from symilc.errors import SymilcValueError, check_choice
from symilc.law_protocol import capabilities
from symilc.lifted.budget import Budget, legacy_budget
from symilc.lifted.decision import MapFacts, MapVerdict, RadiusFact, decide, largest_radius
from symilc.lifted.dense import (
    LiftedAnalysis,
    NeutralModes,
    affine_limit,
    analyze,
    compose_trial_map,
    contractive_power_of_two,
    first_contractive_power,
    irrelevant_coordinates,
    neutral_modes,
    norm2,
    on_one_blas_thread,
)
from symilc.lifted.operator import (
    arpack_radius,
    operator_first_contractive_power,
    operator_norm,
    power_estimate,
    restricted_operator,
    time_weights,
    weighted,
    weighted_contractive_power,
)

METHODS = ("auto", "dense", "operator")
# M Z with this many columns or more (and fewer than the compiled trial's SIMD lanes) is padded to a full set of
# lanes, which cost less: on the n > m test plant at N = 20 000 one M Z took 115 ms with 16 columns (SIMD), 124 ms
# with 9 and 133 ms with 11 (no SIMD), 13.5 ms with one
PAD_LANES_FROM = 9


def law_jacobians(law, u: np.ndarray, y: np.ndarray, x0: np.ndarray) -> dict:
    """Jacobians of an affine law ``law.update(u, y, x0) -> (u_next, x0_next)`` from basis vectors.

    Exact for an affine law: column j is update(base + e_j) - update(base). All basis vectors go
    in one call when the law accepts a leading batch axis, else one call each. A law with its own
    ``jacobians(u, y, x0)`` (the model-based laws: exact, also where the law is not affine) gives them itself.
    """
    if capabilities(law).jacobians:
        return law.jacobians(u, y, x0)
    u, y, x0 = (np.asarray(a, dtype=float) for a in (u, y, x0))
    sizes = [u.size, y.size, x0.size]
    total = sum(sizes)
    batch = [np.broadcast_to(a, (total + 1,) + a.shape).copy() for a in (u, y, x0)]
    offset = 1
    for arr, size in zip(batch, sizes, strict=True):
        arr.reshape(total + 1, -1)[offset:offset + size] += np.eye(size)
        offset += size
    try:
        un, xn = law.update(*batch)
        un = np.asarray(un, dtype=float).reshape(total + 1, -1)
        xn = np.asarray(xn, dtype=float).reshape(total + 1, -1)
    except (ValueError, TypeError, IndexError):
        outs = [law.update(batch[0][k], batch[1][k], batch[2][k]) for k in range(total + 1)]
        un = np.stack([np.asarray(o[0], dtype=float).reshape(-1) for o in outs])
        xn = np.stack([np.asarray(o[1], dtype=float).reshape(-1) for o in outs])
    du, dx = (un[1:] - un[0]).T, (xn[1:] - xn[0]).T
    out, offset = {}, 0
    for name, size in zip(("u", "y", "x0"), sizes, strict=True):
        out[f"u_{name}"], out[f"x0_{name}"] = du[:, offset:offset + size], dx[:, offset:offset + size]
        offset += size
    return out


@dataclass(frozen=True)
class SampledMap:
    """The sampled trial-to-trial map M of a law at one true delay, split into its blocks.

    z = (x_k(0), vec u_k); M = [[A00, A0u], [Au0, Auu]] with A0u = 0 for laws whose x0 update reads
    only e_k(0) (``coupling`` = ||A0u||), so spec M = spec A00 U spec Auu. A00 is I - Itilde L(0) g_x(x_d(0)).
    The analyses use the output-relevant coordinates only (``fixed``/``silent`` masks: see
    ``irrelevant_coordinates``); ``u_analysis`` and ``x0_analysis`` are those parts of M. ``params``: the
    parameters the trial ran with (None: nominal). When M is not certified and has an eigenvalue 1,
    ``neutral`` holds its analysis (``NeutralModes``; on the matrix-free path that of the x0 block, which holds
    the eigenvalue 1 when A0u = 0) and, for a fixed-point family, ``limit`` where the linearization says the loop
    settles from the problem's first trial: "x0" (x_inf(0)), "e_sup" (sup|e_inf|, dense path only).
    ``certificate``: the certificate search in words; ``products``: products with M per purpose (matrix-free
    path); ``limit_hit``: the budget limit that stopped a certificate search without a certificate, or None.
    ``verdict`` (``MapVerdict``) is the map's decision, rate and evidence: read it, never re-derive it; its margin
    (``Budget.certificate_margin``) is ``full.margin``.
    ``point``: where the map was linearized, in words ("x_d, u_d", or the model's own fixed point for a model-based
    law without x_d).
    """

    delay: float
    matrix: object
    full: LiftedAnalysis
    u_analysis: LiftedAnalysis
    x0_analysis: LiftedAnalysis | None
    coupling: float
    fixed: np.ndarray
    silent: np.ndarray
    params: np.ndarray | None = None
    neutral: NeutralModes | None = None
    limit: dict | None = None
    method: str = "dense"
    certificate: str | None = None
    error_norm: float | None = None   # model-based laws: ||Qe^(1/2) (I - J K) Qe^(-1/2)||_2 (< 1: monotone ||e||_Qe)
    by_norm: bool = False             # a worst-case law: error_norm is the sup over its weights and alone certifies
    products: dict = field(default_factory=dict)
    limit_hit: str | None = None
    point: str = "x_d, u_d"   # where the map was linearized: x_d, u_d or the model's own fixed point

    @property
    def keep(self) -> np.ndarray:
        return ~(self.fixed | self.silent)

    @property
    def facts(self) -> MapFacts:
        """The typed facts ``decide`` reads."""
        return MapFacts(self.full.radius, self.full.certificate_fact,
                        None if self.neutral is None else self.neutral.fact, self.error_norm, self.by_norm,
                        self.full.margin)

    @property
    def verdict(self) -> MapVerdict:
        """The map's decision, rate and evidence (``symilc.lifted.decision``)."""
        return decide(self.facts)

    @property
    def decision(self) -> str:
        """``verdict.decision`` as a string: "converges" | "fixed-point family" | "diverges" | "unknown"."""
        return self.verdict.decision.value

    @property
    def rate(self) -> float:
        """``verdict.rate``: the predicted asymptotic rate."""
        return self.verdict.rate

    @property
    def radius_estimated(self) -> bool:
        """Whether the radius is an estimate (the power iteration's growth where ARPACK did not converge)."""
        return not self.full.radius.trusted

    def left_out(self, n: int, m: int) -> list[str]:
        """Names of the coordinates left out of the spectrum: "x0[i]" and "u[i][j]"."""
        names = [f"x0[{i}]" for i in range(n)] + [f"u[{i // m}][{i % m}]" for i in range(self.matrix.shape[0] - n)]
        return [nm for nm, out in zip(names, self.fixed | self.silent, strict=True) if out]


def uses_operator(problem, law, method: str = "auto", budget: Budget | None = None) -> bool:
    """Whether ``sampled_map`` takes the matrix-free path: ``method`` "operator", or "auto" beyond
    ``budget.operator_size`` coordinates for a law with a transpose whose map is neither causal nor a program's."""
    check_choice(method, METHODS, "method")
    budget = Budget() if budget is None else budget
    size = problem.plant.n + (problem.N + 1) * problem.plant.m
    offers = capabilities(law)
    return method == "operator" or (method == "auto" and size > budget.operator_size
                                    and offers.transpose and not offers.causal and not offers.program)


@on_one_blas_thread
def sampled_map(problem, law, delay: float, desired, params=None, budget: Budget | None = None,
                law_jac: dict | None = None, first_k: bool = True, build: str = "auto",
                method: str = "auto", products: int | None = None, *, kmax: int | None = None) -> SampledMap:
    """Linearize z_{k+1} = law(u_k, y(u_k, x_k(0)), x_k(0)) along x_d, u_d (``desired`` on the sample grid).

    ``method``: "dense" forms M (below), "operator" never does (``operator_sampled_map``), "auto" the
    dense path up to ``budget.operator_size`` coordinates, for laws without a transpose and for causal laws
    (their radius needs the diagonal blocks), else operators.

    dy/du, dy/dx0 come from ``symilc.simulate_jacobian`` (the compiled trial from x_d(0) with u_d, without
    w and v; on [0, tau] the simulated history is the plant's, so the point is x_d only as far as the
    history agrees with x_d on [-tau, 0]), the law's Jacobians from basis vectors (exact: the law is affine).
    ``first_k=False`` certifies with some k instead of the first (dense: a power of two, ``contractive_power_of_two``;
    operator: in a time-weighted norm, ``weighted_contractive_power``), up to ``budget.kmax``.
    ``build``: the simulator build of the Jacobian's trials ("auto" | "fixed" | "sweep", see ``simulate_batch``).
    ``products``: the operator path's products with M for the certificate (None: ``budget.certificate_budget(N)``).
    ``kmax`` (or an int ``budget``, its old place) is deprecated: ``budget=Budget(kmax=...)``.
    """
    budget = legacy_budget(budget, "sampled_map", kmax=kmax)
    n = problem.plant.n
    if uses_operator(problem, law, method, budget):
        return operator_sampled_map(problem, law, delay, desired, params, budget, first_k, products)
    kmax = budget.kmax
    formed = _form(problem, law, delay, desired, params, law_jac, build)
    M, fixed, silent, law = formed.M, formed.fixed, formed.silent, formed.law
    keep = ~(fixed | silent)
    kx, ku = keep.copy(), keep.copy()
    kx[n:], ku[:n] = False, False
    sub = lambda mask: M[np.ix_(mask, mask)]  # noqa: E731
    coupling = float(np.max(np.abs(M[np.ix_(kx, ku)]))) if kx.any() and ku.any() else 0.0
    u_part = analyze(sub(ku), budget, certify=False)
    x0_part = analyze(sub(kx), budget, certify=False) if kx.any() else None
    if coupling == 0.0:   # block-triangular: spec M = spec of the parts; certify on the whole
        parts = [a for a in (u_part, x0_part) if a is not None]
        worst = max(parts, key=lambda a: a.spectral_radius)
        radius = largest_radius([a.radius for a in parts], ["u block", "x0 block"][:len(parts)])
        Mk = sub(keep)
        block_radii = [a.block_radius for a in parts]
        k, exact = None, True
        if worst.spectral_radius < 1 - budget.neutral_trigger:   # at 1: the neutral split below decides
            k = None if first_k else contractive_power_of_two(Mk, kmax, budget.certificate_margin)
            exact = k is None            # no power of two <= kmax certifies: look at every k
            k = first_contractive_power(Mk, kmax, budget.certificate_margin) if exact else k
        full = LiftedAnalysis(radius, None if None in block_radii else max(block_radii),
                              [b for a in parts for b in a.block_sizes], max(a.gelfand for a in parts),
                              worst.gelfand_history, None, norm2(Mk), k, Mk.shape[0], exact, kmax=kmax,
                              margin=budget.certificate_margin)
    else:
        full = analyze(sub(keep), budget)
    out = SampledMap(float(delay), M, full, u_part, x0_part, coupling, fixed, silent,
                     None if params is None else np.asarray(params, dtype=float).reshape(-1),
                     error_norm=formed.error_norm, by_norm=formed.by_norm, certificate=full.certificate(),
                     point=_point(desired))
    if full.first_k is None and abs(full.spectral_radius - 1.0) < budget.neutral_trigger:
        neutral, limit = _split_neutral(out, problem, law, delay, desired, params, formed.sensitivity, budget, build)
        out = replace(out, neutral=neutral, limit=limit)
    return out


def _point(desired) -> str:
    """Where a map along ``desired`` is linearized, in words."""
    if desired.method == "fixed point":
        return "the model's own fixed point x*, u* (no x_d)"
    return "x_d, u_d"


def _affine_offset(problem, law, delay, desired, params, build: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """(c, e_d): the affine term c = law(x_d, u_d) - z_d of the map at x_d and the error there, from one trial
    WITH the plant's declared w and v: the loop repeats them every trial, so they are part of the affine term whose
    component along a neutral mode is drift (a constant output offset v that law (6) cannot cancel moves x_k(0)
    by the same step every trial)."""
    from symilc.simulation import simulate

    u_d = problem.input_samples(desired.u, "u_d")
    z_d = np.concatenate([desired.x[0], u_d.reshape(-1)])
    trial = simulate(problem, u_d, x0=desired.x[0], delay=delay, disturbances=True, params=params,
                     build=build)   # the build of the Jacobian's trials (one delay: "auto" is "fixed")
    u_next, x0_next = law.update(u_d, trial.y, desired.x[0])
    offset = np.concatenate([np.asarray(x0_next, float).reshape(-1), np.asarray(u_next, float).reshape(-1)]) - z_d
    return offset, problem.reference_samples() - trial.y


def _split_neutral(out: SampledMap, problem, law, delay, desired, params, G: np.ndarray, budget: Budget,
                   build: str = "auto") -> tuple[NeutralModes | None, dict | None]:
    """(neutral, limit) of a dense map: the eigenvalue-1 analysis and, for a fixed-point family, where the
    linearization says z_k = (x_k(0), u_k) settles from the problem's first trial, and the error e_inf there."""
    n, keep, fixed, M = problem.plant.n, out.keep, out.fixed, out.matrix
    u_d = problem.input_samples(desired.u, "u_d")
    z_d = np.concatenate([desired.x[0], u_d.reshape(-1)])
    offset, e_d = _affine_offset(problem, law, delay, desired, params, build)
    start = np.concatenate([problem.x0, problem.u0.reshape(-1)]) - z_d
    Mk = M[np.ix_(keep, keep)]
    forced = offset[keep] + M[np.ix_(keep, fixed)] @ start[fixed]   # fixed coordinates keep their first value
    neutral = neutral_modes(Mk, G[:, keep], forced, budget)
    neutral = None if neutral is None else replace(neutral, coordinates=keep)
    if neutral is None or neutral.kind != "fixed-point family":
        return neutral, None
    delta = start.copy()
    delta[keep] = affine_limit(Mk, neutral, forced, start[keep])
    e_inf = e_d.reshape(-1) - G @ delta   # silent coordinates have zero columns in G
    return neutral, {"x0": (desired.x[0] + delta[:n]).tolist(), "e_sup": float(np.max(np.abs(e_inf))),
                     "e_at_x_d": float(np.max(np.abs(e_d)))}


# --- the matrix-free path: M as a LinearOperator through the trial's J v / J^T w and the law's sparse Jacobian ----


def trial_map_operator(problem, law, delay: float, desired, params=None, counter: list | None = None):
    """(M, J) as scipy LinearOperators: M z = law's Jacobian applied to (du, J (du, dx0), dx0), z = (x0, vec u),
    and J = dy/d(u, x0) of the trial along x_d, u_d (``symilc.sensitivities``: CasADi forward/reverse mode).
    M^T w = (gx0 + J_x0^T gy, gu + J_u^T gy) with (gu, gy, gx0) the law's transpose. O(N) per product;
    ``counter`` (a list of one int), when given, counts the products (M z and M^T w alike; M Z counts one per
    column). ``M.matmat(Z)`` runs Z's columns as one batch of directions through the trial's J v (SIMD lanes from
    16 columns on: a third of the cost per column of single products) and the law's update (its leading batch
    axis); the columns are those of single products, bit for bit."""
    from scipy.sparse.linalg import LinearOperator

    from symilc.sensitivities import SIMD_DIRECTIONS, linearize_trial

    offers = capabilities(law)
    if not offers.transpose:
        raise SymilcValueError("method", f"'operator' needs a law with linear_update and its transpose "
                               f"({type(law).__name__} has none)", "use method='dense' for this law")
    if offers.causal:
        raise SymilcValueError("method", f"'operator' cannot give the radius of {type(law).__name__}'s causal map: "
                               "it is block-lower-triangular and defective, so its eigenvalues must come from the "
                               "diagonal blocks, which the matrix-free path does not form",
                               "use method='dense' (or 'auto') for this law")
    n, m, count = problem.plant.n, problem.plant.m, problem.N + 1
    u_d = problem.input_samples(desired.u, "u_d")
    lin = linearize_trial(problem, u_d, x0=desired.x[0], delay=delay, params=params, disturbances=False)
    size = n + count * m

    counter = [0] if counter is None else counter

    def matvec(z):
        counter[0] += 1
        z = np.asarray(z, dtype=float).reshape(-1)
        du, dx0 = z[n:].reshape(count, m), z[:n]
        un, xn = law.linear_update(du, lin.jvp(du, dx0), dx0)
        return np.concatenate([xn, un.reshape(-1)])

    def matmat(Z):
        Z = np.asarray(Z, dtype=float)
        K = Z.shape[1]
        counter[0] += K
        if PAD_LANES_FROM <= K < SIMD_DIRECTIONS:   # a full set of lanes costs less than K directions one by one
            Z = np.hstack([Z, np.repeat(Z[:, :1], SIMD_DIRECTIONS - K, axis=1)])
        lanes = Z.shape[1]
        du, dx0 = np.ascontiguousarray(Z[n:].T).reshape(lanes, count, m), np.ascontiguousarray(Z[:n].T)
        un, xn = law.linear_update(du, lin.jvp(du, dx0), dx0)
        return np.concatenate([np.asarray(xn).reshape(lanes, n), np.asarray(un).reshape(lanes, -1)], axis=1)[:K].T

    def rmatvec(w):
        counter[0] += 1
        w = np.asarray(w, dtype=float).reshape(-1)
        gu, gy, gx0 = law.linear_update_transpose(w[n:].reshape(count, m), w[:n])
        hu, hx0 = lin.vjp(gy)
        return np.concatenate([gx0 + hx0, (gu + hu).reshape(-1)])

    return LinearOperator((size, size), matvec=matvec, rmatvec=rmatvec, matmat=matmat, dtype=float), lin


def _unmoved_initial_state(law, n: int, count: int, m: int) -> np.ndarray:
    """The x_k(0) entries the law never moves (for the paper's law: the zero rows of K0 = Itilde L(0)): x0_{k+1}[i]
    reads nothing but x0_k[i] exactly when the transpose of the law's Jacobian sends e_i to zero (n products of
    the law alone, whatever law it is)."""
    zeros = np.zeros((count, m))
    unmoved = np.zeros(n, dtype=bool)
    for i in range(n):
        gu, gy, _ = law.linear_update_transpose(zeros, np.eye(n)[i])
        unmoved[i] = not (np.any(gu) or np.any(gy))
    return unmoved


def operator_sampled_map(problem, law, delay: float, desired, params=None, budget: Budget | None = None,
                         first_k: bool = True, products: int | None = None, *,
                         kmax: int | None = None) -> SampledMap:
    """``sampled_map`` without forming M (``method="operator"``): the same fields, ``matrix`` a LinearOperator.

    Coordinates left out as in ``irrelevant_coordinates``: x_k(0) entries the law never moves (rows of
    its gain K0 that are zero) and the coordinates the trial's J has a zero column for (found exactly from
    one J^T w of a random w) that M moves only onto themselves (one product each). The x0 block (n x n)
    and the coupling dx0'/du are formed from n products; the u block's radius by ARPACK cross-checked by
    power iteration; the certificate as in ``operator_first_contractive_power`` (``first_k``) or, for some k,
    ``weighted_contractive_power`` in a time-weighted 2-norm (``certificate`` says which, or why it was not
    computed).

    Neutral modes: when the x0 block has an eigenvalue 1 (law (6) cannot move x_k(0) out of range B(0) when n > m)
    and the x0 update reads no input sample (coupling 0), M is block-lower-triangular, its eigenvalue 1 is that of
    the n x n x0 block, and the other eigenvalues are the x0 block's others and the u block's: the formed x0 block
    gets ``neutral_modes`` (with the affine term, from one trial), the u block alone gets the certificate, and the
    map's certificate is the u block's when the x0 block's other eigenvalues are certified too. The u block is first
    asked for more (``_dominated``, half the certificate's products): some ||W A_uu^k W^-1||_2 < r^k, r the x0
    block's other eigenvalues' radius; found, it proves rho(A_uu) < r, so the rate is r exactly, and no product goes
    to ARPACK on the u block, whose top eigenvalues crowd on long horizons. ``products``
    counts products with M per purpose ("structure", "weights", "radius", "certificate", "norm"). ``kmax`` (or an
    int ``budget``, its old place) is deprecated: ``budget=Budget(kmax=...)``.
    """
    budget = legacy_budget(budget, "operator_sampled_map", kmax=kmax)
    n = problem.plant.n
    counter = [0]
    M, lin = trial_map_operator(problem, law, delay, desired, params, counter)
    used: dict[str, int] = {}

    def spend(purpose: str, before: int) -> None:
        used[purpose] = used.get(purpose, 0) + counter[0] - before

    size = M.shape[0]
    count, m, r = lin.shape
    fixed = np.zeros(size, dtype=bool)
    fixed[:n] = _unmoved_initial_state(law, n, count, m)
    gu, gx = lin.vjp(np.random.default_rng(budget.seed + 2).standard_normal((count, r)))
    quiet = np.concatenate([gx, gu.reshape(-1)]) == 0.0          # zero columns of J = dy/dz
    silent = np.zeros(size, dtype=bool)
    before = counter[0]
    for j in np.flatnonzero(quiet & ~fixed):
        col = M.matvec(np.eye(1, size, j).ravel())
        col[j] = 0.0
        if not np.any(col[~(fixed | silent)]):
            silent[j] = True
    keep = ~(fixed | silent)
    kx, ku = keep.copy(), keep.copy()
    kx[n:], ku[:n] = False, False
    coupling, x0_part, rows = 0.0, None, None
    if kx.any():
        rows = np.stack([M.rmatvec(np.eye(1, size, i).ravel()) for i in np.flatnonzero(kx)])
        coupling = float(np.max(np.abs(rows[:, ku]))) if ku.any() else 0.0
        x0_part = analyze(rows[:, kx], budget, certify=False)
    spend("structure", before)
    neutral = None
    if coupling == 0.0 and rows is not None and abs(x0_part.spectral_radius - 1.0) < budget.neutral_trigger:
        neutral = _x0_neutral(problem, law, delay, desired, params, lin, rows, kx, fixed, budget)
    split = neutral is not None and neutral.kind == "fixed-point family"
    cert_mask = ku if split else keep   # with a fixed-point family in the x0 block: certify the u block alone
    Mk = restricted_operator(M, cert_mask)
    times = np.concatenate([np.zeros(n), np.repeat(problem.timepts, m)])
    before = counter[0]
    weights = time_weights(Mk, times[cert_mask], budget)   # W M W^-1 has M's spectrum; the best-conditioned to ARPACK
    spend("weights", before)
    rate, w = weights[0]
    scale = np.ones(size)
    scale[cert_mask] = w
    named = f"on W M W^-1 (lambda = {rate:.4g} /s)" if rate else ""
    Mu = restricted_operator(M, ku)
    op_u = weighted(Mu, scale[ku]) if rate else Mu
    cert_products = budget.certificate_budget(problem.N) if products is None else int(products)
    kmax = max(budget.kmax, cert_products)   # the products, not kmax, bound k here
    x0_ok = not split or neutral.rest.first_k is not None
    names = ("u block", "x0 block")
    before = counter[0]
    dominated = _dominated(Mu, times[ku], neutral.rest.radius, kmax, cert_products // 2, weights, budget) \
        if split and x0_ok else None
    spend("certificate", before)
    if dominated is not None:   # the u block's radius is proved below the x0 block's: the rest radius is exact
        u_radius, found = dominated
        power_u = None
        worst = largest_radius([u_radius, neutral.rest.radius], names)
        gel, hist = neutral.rest.gelfand, neutral.rest.gelfand_history
        k, why, lam, value, limit_hit = found.k, found.why, found.weight, found.norm, None
        if first_k:   # asked for the first k with ||M_u^k||_2 < 1 (the proof's k need not be the first)
            before = counter[0]
            k, why = operator_first_contractive_power(Mk, kmax, max(cert_products - used["certificate"], 1), True,
                                                      "M", budget)
            lam, value = 0.0, None
            spend("certificate", before)
            if k is None:   # the first-k search ran out: the proof's k certifies all the same
                k, why, lam, value, first_k = found.k, found.why, found.weight, found.norm, False
    else:
        before = counter[0]
        power_u = power_estimate(op_u, budget.power_steps, budget.seed)
        u_radius = _named(arpack_radius(op_u, power_u, budget.rate_products, budget), named)
        op_full = (weighted(Mk, w) if rate else Mk) if coupling != 0.0 else None   # coupled: spec M is not the blocks'
        power_full = power_estimate(op_full, budget.power_steps, budget.seed) if op_full is not None else None
        full_radius = (_named(arpack_radius(op_full, power_full, budget.rate_products, budget), named)
                       if op_full is not None else None)
        spend("radius", before)

        def worst_of(u_radius, full_radius) -> tuple[RadiusFact, float, np.ndarray]:
            if full_radius is not None:
                return full_radius, power_full.gelfand, power_full.history
            if x0_part is None:
                return u_radius, power_u.gelfand, power_u.history
            x0 = x0_part if not split else neutral.rest
            u_top = u_radius.value >= x0.radius.value
            return (largest_radius([u_radius, x0.radius], names), *((power_u.gelfand, power_u.history) if u_top else
                                                                     (x0.gelfand, x0.gelfand_history)))

        worst, gel, hist = worst_of(u_radius, full_radius)
        spent_before = used.get("certificate", 0)
        k, why, lam, value, limit_hit = None, f"not computed: the spectral radius {worst.value:.6g} is not below 1", \
            0.0, None, None
        before = counter[0]
        if (worst.value < 1 or not worst.trusted) and x0_ok:
            left = max(cert_products - spent_before, 1)
            if first_k:
                k, why = operator_first_contractive_power(Mk, kmax, left, True, "M", budget)
            else:
                found = weighted_contractive_power(Mk, times[cert_mask], kmax, left, weights, budget)
                k, why, lam, value, limit_hit = found.k, found.why, found.weight, found.norm, found.limit
        elif not x0_ok:
            why = f"not computed: the x0 block's other eigenvalues are not certified ({neutral.rest.certificate()})"
        spend("certificate", before)
        if k is None or not worst.trusted:   # the verdict or the rate rests on the radii: the rest of their products
            before = counter[0]
            rest = budget.radius_products - budget.rate_products
            if not u_radius.trusted:
                u_radius = _named(arpack_radius(op_u, power_u, rest, budget), named)
            if full_radius is not None and not full_radius.trusted:
                full_radius = _named(arpack_radius(op_full, power_full, rest, budget), named)
            spend("radius", before)
            worst, gel, hist = worst_of(u_radius, full_radius)
    if split:
        why = f"u block: {why}; x0 block (formed, eigenvalue 1 split off): {neutral.rest.certificate()}"
    u_part = LiftedAnalysis(u_radius, None, [int(ku.sum())], np.nan if power_u is None else power_u.gelfand,
                            np.zeros(0) if power_u is None else power_u.history, None, None, None, int(ku.sum()),
                            margin=budget.certificate_margin)
    before = counter[0]
    norm = operator_norm(restricted_operator(M, keep) if split else Mk, budget.radius_products)
    spend("norm", before)
    if split:   # R = M - P1 is block-lower-triangular too: its spectrum is the x0 block's rest and the u block's
        neutral = replace(neutral, rest=replace(neutral.rest, radius=worst, first_k=k, first_k_exact=first_k,
                                                weight=lam, certified_norm=value, blocks=True))
        if x0_part.radius.value > worst.value:   # M's own radius is the neutral eigenvalue 1
            worst, gel, hist = x0_part.radius, x0_part.gelfand, x0_part.gelfand_history
    full = LiftedAnalysis(worst, None, [int(keep.sum())], gel, hist, None, norm, None if split else k,
                          int(keep.sum()), first_k or k is None, weight=lam, kmax=kmax, certified_norm=value,
                          margin=budget.certificate_margin)
    return SampledMap(float(delay), M, full, u_part, x0_part, coupling, fixed, silent,
                      None if params is None else np.asarray(params, dtype=float).reshape(-1), neutral=neutral,
                      method="operator", certificate=why, products=used, limit_hit=None if k is not None else
                      (limit_hit or "products"), point=_point(desired))


def _dominated(Mu, times: np.ndarray, x0_rest: RadiusFact, kmax: int, products: int, weights: list,
               budget: Budget) -> tuple[RadiusFact, object] | None:
    """(u block's radius fact, its certificate ``Search``) when some ||W Mu^k W^-1||_2 <= c < r^k, r the x0
    block's other eigenvalues' radius (formed, so trusted): rho(Mu) <= c^(1/k) < r, so M's rest radius is r exactly,
    without the u block's own radius (its top eigenvalues crowd, and ARPACK does not converge on them in hundreds of
    products), and c < 1 certifies the u block too. None when no such k is found within ``products``."""
    r = x0_rest.value
    if not (x0_rest.trusted and 0.0 < r < 1.0):
        return None
    found = weighted_contractive_power(Mu, times, kmax, products, weights, budget, target=r)
    if found.k is None:
        return None
    bound = float(found.norm ** (1.0 / found.k))
    where = f"; on W M W^-1 (lambda = {found.weight:.4g} /s)" if found.weight else ""
    return RadiusFact(bound, "norm bound", False, f"||A_uu^{found.k}||_2^(1/{found.k}), below the x0 block's "
                      f"{r:.6g}{where}", bound), found


def _named(radius: RadiusFact, named: str) -> RadiusFact:
    """``radius`` with the operator it was computed on in its note."""
    if not named:
        return radius
    return replace(radius, note=f"{radius.note}; {named}" if radius.note else named)


def _x0_neutral(problem, law, delay, desired, params, lin, rows: np.ndarray, kx: np.ndarray, fixed: np.ndarray,
                budget: Budget) -> NeutralModes | None:
    """The eigenvalue-1 analysis of the formed x0 block of a block-lower-triangular map (coupling 0).

    ``rows``: the x0 block's rows of M (kept x0 coordinates ``kx``). Its left eigenvectors [y; 0] are M's, so the
    affine term's x0 part (one trial at x_d; fixed coordinates keep their first value and enter through their
    columns) decides drift; visibility in e is read from J_x0 on the x0 block's eigenvectors (the u block's response
    to them left out)."""
    n = problem.plant.n
    count, m, _ = lin.shape
    u_d = problem.input_samples(desired.u, "u_d")
    offset, _ = _affine_offset(problem, law, delay, desired, params)
    start = np.concatenate([problem.x0, problem.u0.reshape(-1)]) - np.concatenate([desired.x[0], u_d.reshape(-1)])
    forced = offset[kx] + rows[:, fixed] @ start[fixed]
    G = np.stack([lin.jvp(np.zeros((count, m)), np.eye(1, n, i).ravel()).reshape(-1)
                  for i in np.flatnonzero(kx[:n])], axis=1)
    neutral = neutral_modes(rows[:, kx], G, forced, budget)
    return None if neutral is None else replace(neutral, coordinates=kx)


def formed_map(problem, law, delay: float, desired, params=None, law_jac: dict | None = None,
               build: str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, fixed, silent) of the dense path alone: the formed trial-to-trial map along ``desired`` at ``delay``,
    ``params`` and its left-out coordinates (``irrelevant_coordinates``), without any spectral analysis -- what a
    caller that evaluates M at many points of the box (``symilc.cells``) needs; ``sampled_map``'s dense path forms
    it the same way (``_form``)."""
    formed = _form(problem, law, delay, desired, params, law_jac, build)
    return formed.M, formed.fixed, formed.silent


@dataclass(frozen=True)
class _Formed:
    """The dense path's formed map and what was learned forming it (``_form``)."""

    M: np.ndarray
    fixed: np.ndarray
    silent: np.ndarray
    sensitivity: np.ndarray     # [dy/dx0, dy/du], rows (sample, channel)
    law: object                 # the affine law M is built from: a model-based law's local law on this plant
    error_norm: object          # the local law's error-map norm (None for an affine law)
    by_norm: bool


def _form(problem, law, delay: float, desired, params, law_jac: dict | None, build: str) -> _Formed:
    """M along ``desired`` at ``delay`` and ``params``: the trial's Jacobian by ``simulate_jacobian`` (``build``;
    the compiled trial from x_d(0) with u_d, without w and v), a model-based law's local affine law on this plant,
    the law's Jacobians (``law_jac``, for an affine law whose Jacobians do not depend on the point), composed."""
    from symilc.simulation import simulate_jacobian  # the simulator module owns the trial's derivatives

    n = problem.plant.n
    u_d = problem.input_samples(desired.u, "u_d")
    x0 = desired.x[0]
    jac = simulate_jacobian(problem, u_d, x0=x0, delay=delay, disturbances=False, params=params, build=build)
    count, r, m = problem.N + 1, problem.plant.r, problem.plant.m
    dy_du = np.asarray(jac[0], dtype=float).reshape(count * r, count * m)  # row-major (sample, channel)
    dy_dx0 = np.asarray(jac[1], dtype=float).reshape(count * r, n)
    error_norm, by_norm = None, False
    if capabilities(law).local:   # a model-based law: the affine law its update equals near x_d on this plant
        local, error_norm, by_norm = law.local_law(u_d, x0, dy_du, dy_dx0)
        law, law_jac = local, (law_jac if local is law else None)
    if law_jac is None:   # an affine law's Jacobians do not depend on the point: callers may pass them once
        law_jac = law_jacobians(law, u_d, problem.reference_samples(), x0)
    M = compose_trial_map(law_jac, dy_du, dy_dx0)
    sensitivity = np.hstack([dy_dx0, dy_du])
    fixed, silent = irrelevant_coordinates(M, sensitivity)
    return _Formed(M, fixed, silent, sensitivity, law, error_norm, by_norm)
