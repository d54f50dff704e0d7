"""``symilc.verify(problem, gain)``: Assumptions 1-4, condition (7), the initial-state condition and
the sampled learning map over every declared uncertainty, as a ``Verdict`` with one typed row per check.

The overall verdict never says "converges" on (7) alone: the proof of the theorem drops the
higher-order terms of its Taylor step (11), so only the sampled trial-to-trial map -- linearized along
x_d, u_d for every checked scenario (parameter point x true delay), certified by some ||M^k||_2 < 1 (matrix-free:
in a time-weighted 2-norm, ``lifted.weighted_contractive_power``), or,
with a semisimple eigenvalue 1 the error does not see, by the same certificate on the other eigenvalues --
can say that the law as it runs converges, and then only locally around x_d.

Scenarios: the nominal parameters and every vertex of the parameter box while there are at most
``Budget.max_vertices`` vertices; beyond that a design of points (nominal, each parameter alone at each bound,
a seeded Latin hypercube of 2 n_p points) plus a coordinate search from the worst one. Delays: tau1,
mid, tau2, refined by bisection where neighbouring radii (capped at ``Budget.clearly_divergent``) differ by more
than ``delay_tol``. Every map's decision and rate is its ``MapVerdict`` (``symilc.lifted.decision``); the rows,
the scenarios, the JSON and the overall sentence read it. The ``Budget`` that ran is in the Verdict.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from symilc.bounds import plant_bounds, require_full_rank
from symilc.condition import condition, frozen_time_factor, initial_factor, parameter_scenarios
from symilc.desired import desired_trajectory, resample
from symilc.errors import SymilcValueError, check_choice
from symilc.gain import as_gain
from symilc.laws import make_law
from symilc.lifted import (
    METHODS,
    Budget,
    Decision,
    SampledMap,
    as_budget,
    first_contractive_power,
    law_jacobians,
    operator_first_contractive_power,
    restricted_operator,
    sampled_map,
    uses_operator,
)
from symilc.norms import parse_norm
from symilc.problem import as_floats, check_problem
from symilc.progress import progress_bar
from symilc.rates import contraction_rate
from symilc.results import Result, axes_for, short

STATUSES = ("pass", "fail", "unknown")
KINDS = ("A1", "A2", "A3", "A4", "(7)", "(6)", "frozen", "sampled", "confirmation", "gain")
PAPER_KINDS = ("A1", "A2", "A3", "A4", "(7)")


@dataclass
class Check:
    """One row: ``status`` is pass | fail | unknown; ``value`` is compared with ``threshold``.

    ``kind`` (one of ``KINDS``), ``delay`` and ``params`` (the scenario the row is about, if any) are
    typed fields for code; ``where`` and ``evidence`` are for people.
    """

    name: str
    value: float | None
    threshold: str
    status: str
    evidence: str
    where: str = ""
    kind: str = ""
    delay: float | None = None
    params: list[float] | None = None

    def __post_init__(self):
        check_choice(self.status, STATUSES, "status")
        if self.kind:
            check_choice(self.kind, KINDS, "kind")
        if self.value is not None:
            self.value = float(self.value)
        if self.delay is not None:
            self.delay = float(self.delay)
        if self.params is not None:
            self.params = [float(v) for v in np.ravel(self.params)]


@dataclass(frozen=True)
class Scenario:
    """One checked scenario: the true delay, the parameters and the sampled map's ``MapVerdict`` there (None: the
    map could not be computed). ``radius`` is the verdict's rate; ``products``: the map's products with M per
    purpose; ``limit``: the budget limit that stopped its certificate search, or None."""

    delay: float
    params: list[float]
    radius: float | None
    decision: str
    verdict: object = None
    products: dict = field(default_factory=dict)
    limit: str | None = None

    def to_dict(self) -> dict:
        out = {"delay": self.delay, "parameters": self.params, "radius": self.radius, "decision": self.decision,
               "products": self.products, "limit": self.limit}
        if self.verdict is not None:
            out["verdict"] = self.verdict.to_dict()
        return out


@dataclass(repr=False)
class Verdict(Result):
    """All checks and the overall verdict.

    ``converges``: True when the sampled law is certified at every checked scenario, False when some
    scenario is shown not to converge, None when it cannot be certified. ``scenarios``: every checked
    (delay, parameters, radius). ``checked``: what was checked, in words.
    """

    problem: str
    checks: list[Check]
    verdict: str
    converges: bool | None
    results: dict = field(default_factory=dict, repr=False)
    scenarios: list[Scenario] = field(default_factory=list)
    checked: str = ""
    budget: Budget = field(default_factory=Budget)

    @property
    def status(self) -> str:
        states = {c.status for c in self.checks}
        return "fail" if "fail" in states else ("pass" if states == {"pass"} else "unknown")

    @property
    def paper_conditions(self) -> dict:
        """pass | fail of the paper's theorem's hypotheses (Assumptions 1-4 and (7)), with the failing rows."""
        return _paper_conditions(self.checks)

    def exit_code_for(self, strict: bool = False) -> int:
        """0 when the law as it runs is certified to converge at every checked scenario (and, with ``strict``,
        the paper's Assumptions 1-4 and (7) hold), else 1."""
        ok = self.converges is True and (not strict or self.paper_conditions["status"] == "pass")
        return 0 if ok else 1

    @property
    def exit_code(self) -> int:
        return self.exit_code_for(False)

    def __getitem__(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def rows(self, kind: str) -> list[Check]:
        return [c for c in self.checks if c.kind == kind]

    def to_dict(self) -> dict:
        return {"problem": self.problem, "checks": [asdict(c) for c in self.checks], "verdict": self.verdict,
                "status": self.status, "converges": self.converges, "paper_conditions": self.paper_conditions,
                "checked": self.checked, "scenarios": [sc.to_dict() for sc in self.scenarios],
                "budget": self.budget.to_dict(), "products": self.products}

    @property
    def products(self) -> dict:
        """Products with M per purpose, summed over the scenarios (the matrix-free maps; empty when all are dense)."""
        total: dict[str, int] = {}
        for sc in self.scenarios:
            for purpose, count in sc.products.items():
                total[purpose] = total.get(purpose, 0) + count
        return total

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    def table(self) -> str:
        rows = [("check", "value", "threshold", "status", "where")]
        for c in self.checks:
            rows.append((c.name, "-" if c.value is None else f"{c.value:.4g}", c.threshold, c.status, c.where))
        widths = [max(len(r[i]) for r in rows) for i in range(5)]
        lines = ["  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        evidence = [f"  {c.name}: {c.evidence}" for c in self.checks]
        paper = self.paper_conditions
        cond = "pass" if paper["status"] == "pass" else "fail (" + ", ".join(paper["failing"]) + ")"
        return "\n".join([f"symilc verify: {self.problem}", *lines, "", "evidence:", *evidence, "",
                          f"checked: {self.checked}", f"paper's conditions (Assumptions 1-4, (7)): {cond}",
                          f"verdict: {self.verdict}"])

    def __str__(self) -> str:
        return self.table()

    # --- the interface every symilc result has (symilc.results) ---------------------------------------
    @property
    def success(self) -> bool:
        """True exactly when ``exit_code`` is 0: the law as it runs is certified to converge at every checked
        scenario (the paper's conditions are ``paper_conditions``)."""
        return self.exit_code == 0

    @property
    def message(self) -> str:
        """The overall verdict in words."""
        return self.verdict

    def __repr__(self) -> str:
        counts = {s: sum(c.status == s for c in self.checks) for s in STATUSES}
        return (f"Verdict({self.problem!r}: {len(self.checks)} checks, {counts['pass']} pass, {counts['fail']} fail, "
                f"{counts['unknown']} unknown; converges={self.converges}; {short(self.verdict, 60)!r})")

    def plot(self, ax=None):
        """rho(t) of (7) against 1 and, on a second Axes, the sampled map's spectral radius per delay.

        ``ax``: None (a new figure with both panels), one Axes (rho(t) only) or two. Returns the Figure.
        """
        axes = axes_for(ax, 2, (6.5, 5))
        rho = self.results.get("condition")
        a = axes[0]
        if rho is not None:
            a.plot(rho.timepts, rho.rho, label=r"$\rho(t)$ of (7)")
        a.axhline(1.0, color="k", lw=0.8, ls=":", label="1")
        a.set_xlabel("t [s]")
        a.set_ylabel(r"$\rho(t)$")
        a.legend(fontsize=8)
        a.set_title(short(self.verdict, 110), fontsize=8)
        if len(axes) > 1:   # one curve per parameter scenario
            curves = {}
            for c in self.checks:
                if c.kind == "sampled" and c.value is not None and c.delay is not None:
                    curves.setdefault(tuple(c.params or ()), []).append((c.delay, c.value))
            for params, points in curves.items():
                points.sort()
                label = "p = " + ", ".join(f"{v:g}" for v in params) if params else "spectral radius"
                axes[1].plot(*zip(*points, strict=True), "o-", ms=3, label=label)
            axes[1].axhline(1.0, color="k", lw=0.8, ls=":", label="1")
            axes[1].set_xlabel(r"true delay $\tau$ [s]")
            axes[1].set_ylabel("sampled-map radius")
            axes[1].legend(fontsize=8)
        return a.figure


def _paper_conditions(checks) -> dict:
    rows = [c for c in checks if c.kind in PAPER_KINDS]
    failing = [c.name for c in rows if c.status != "pass"]
    return {"status": "pass" if rows and not failing else "fail", "failing": failing}


def _status(ok: bool | None) -> str:
    return "unknown" if ok is None else ("pass" if ok else "fail")


def _a1(problem, desired) -> Check:
    end = problem.horizon + problem.delay_bounds[1]
    if desired.x.size == 0:
        return Check("A1 desired trajectory", None, "x_d on [0, T + tau2] with (2)", "fail", desired.message,
                     kind="A1")
    worst = float(np.max(desired.residual))
    covers = desired.timepts[0] <= 1e-12 and desired.timepts[-1] >= end - 1e-12
    size = float(np.max(np.abs(desired.x)))
    gap = float(np.linalg.norm(desired.x[0] - problem.x0))
    evidence = (f"{desired.method} x_d, max |x_d| = {size:.3g}, ||x_d(0) - x_1(0)|| = {gap:.3g}; "
                f"{desired.message}")
    return Check("A1 desired trajectory", worst, "||(I - Itilde)(x_d' - f)|| = 0", _status(desired.success and covers),
                 evidence, f"t = {desired.timepts[int(np.argmax(desired.residual))]:.4g}", kind="A1")


def _a2_a4(problem, desired, scenarios) -> tuple[list[Check], object]:
    bounds = plant_bounds(problem, desired, scenarios=scenarios)
    checks = []
    skipped = (f"; {bounds.skipped} of {bounds.evaluated} samples were non-finite (outside the plant's domain) and "
               "skipped" if bounds.skipped else "")
    for name, label in (("b_f", "A2"), ("b_B", "A2"), ("b_gx", "A2"), ("k_f1", "A2"), ("k_f2", "A2"), ("k_g", "A2"),
                        ("k_gx", "A2"), ("k_gt", "A2"), ("b_w", "A4"), ("b_v", "A4")):
        b = bounds[name]
        growth = ", ".join(f"{v:.3g} (radius {r:.3g})" for r, v in b.growth.items())
        finite = np.isfinite(b.value)
        head = (f"bounded on the checked domain ({b.meaning} = {b.value:.4g} on the {bounds.domain}, an estimate "
                "from below)" if finite else f"{b.meaning}: no finite sample on the {bounds.domain}")
        tail = (f"; no global bound: grows with the tube, {growth} (the paper's theorem asks for one; "
                "information for the local verdict)" if b.unbounded else
                (f"; no growth with the tube: {growth}" if growth else ""))
        where = f"t = {b.where['t']:.4g}" if "t" in b.where else ""
        status = "unknown" if not finite else _status(not b.unbounded)
        checks.append(Check(f"{label} {name}", b.value if finite else None, "finite globally (paper)", status,
                            head + tail + skipped, where, kind=label, params=b.where.get("params")))
    checks.append(Check("A3 sigma_min(B)", bounds.sigma_min, "> 0", _status(bounds.sigma_min > 1e-10),
                        "smallest singular value of B(t) on a grid of 10 points per sample, every parameter scenario",
                        f"t = {bounds.sigma_min_time:.4g}", kind="A3"))
    checks.append(Check("A3 Itilde constant", bounds.itilde_deviation, "max ||Itilde(t) - Itilde(0)|| = 0",
                        _status(bounds.itilde_deviation < 1e-8),
                        "Itilde(t) = B (B^T B)^{-1} B^T, the range projector of B(t)",
                        f"t = {bounds.itilde_deviation_time:.4g}", kind="A3"))
    return checks, bounds


def _condition_checks(problem, gain, desired, norm, per_sample):
    rho = condition(problem, gain, desired=desired, norm=norm, per_sample=per_sample)
    if rho.bound < 1:
        status = "pass"
    elif rho.sup >= 1:
        status = "fail"
    else:
        status = "unknown"
    label = {2: "2-norm", 1: "1-norm", np.inf: "inf-norm"}[rho.norm]
    c7 = Check("(7) sup rho(t)", rho.sup, "< 1", status,
               f"{label}, {rho.timepts.size} points on [0, T]; bound between grid points {rho.bound:.4g}; worst over "
               f"{len(rho.scenarios)} parameter scenario(s); rho(0) = {rho.rho[0]:.4g}",
               f"t = {rho.argmax:.4g}" + (f", p = {rho.worst_scenario.tolist()}" if rho.worst_scenario.size else ""),
               kind="(7)", params=rho.worst_scenario.tolist() if rho.worst_scenario.size else None)
    init = initial_factor(problem, gain, desired=desired, norm=norm)
    note = ""
    if problem.plant.m < problem.plant.n:   # Itilde has rank m: I - Itilde L g_x keeps an eigenvalue 1
        gap = desired.x[0] - problem.x0
        off = float(np.linalg.norm(gap - init.itilde @ gap))
        note = (f"; m < n: law (6) moves x_k(0) only within range B(0), and x_d(0) - x_1(0) is "
                f"{'in it' if off <= 1e-9 * (1 + np.linalg.norm(gap)) else f'{off:.3g} away from it'}")
    c0 = Check("(6) initial-state factor", init.norm, "< 1", _status(init.norm < 1),
               f"||I - Itilde L(0) g_x(x_d(0), 0)|| (the theorem never states it); spectral radius "
               f"{init.spectral_radius:.4g} (law (6) alone converges iff < 1; for n > m its eigenvalue 1 is analysed "
               f"in the sampled map){note}", "t = 0", kind="(6)")
    return [c7, c0], rho, init


def _frozen_check(problem, gain, desired, law, scenarios) -> tuple[Check, object]:
    """r(w) and the Q-filter rule at every parameter scenario; the row names the worst one."""
    shifts = tuple(getattr(law, "shifts", problem.delay_bounds))
    bounds = shifts if len(shifts) == 2 else None
    per = [frozen_time_factor(problem, gain, desired=desired, delay_bounds=bounds, scenarios=[ps]) for ps in scenarios]
    q = getattr(law, "q_filter", None)
    value_of = (lambda f: f.filtered_sup(q.cutoff, q.order)) if q is not None else (lambda f: f.peak)
    worst = int(np.argmax([value_of(f) for f in per]))          # the scenario of the sup, named in the row
    r = np.max([f.r for f in per], axis=0)                      # r(w): the worst scenario at each w
    above, k = np.nonzero(r > 1.0)[0], int(np.argmax(r))
    frozen = replace(per[0], r=r, first_above_one=float(per[0].omegas[above[0]]) if above.size else None,
                     peak=float(r[k]), peak_omega=float(per[0].omegas[k]))
    cutoff = frozen.suggest_cutoff()
    where_p = scenarios[worst].tolist()
    names = _param_text(problem, scenarios[worst])
    over = f"worst of {len(scenarios)} parameter scenario(s) at {names}; " if scenarios.shape[1] else ""
    suggestion = (f"suggested Q: Butterworth(4) forward-backward with cutoff below {cutoff:.3g} rad/s "
                  f"(sup |Q| r < 1 at every scenario)" if cutoff is not None else "no low-pass Q can help: r(0) >= 1")
    first = "never on the grid" if frozen.first_above_one is None else f"from w = {frozen.first_above_one:.3g} rad/s"
    if q is not None:   # the law's digital Q: its response is periodic in w, so only up to the Nyquist rate
        value = frozen.filtered_sup(q.cutoff, q.order)
        return Check("frozen-time sup |Q| r(w)", value, "< 1", _status(value < 1),
                     f"{over}law's Q (cutoff {q.cutoff:g} rad/s) up to the Nyquist rate "
                     f"{np.pi / problem.sample_time:.4g} rad/s; r(w) > 1 {first}, peak {frozen.peak:.3g}; {suggestion}",
                     f"w in [0, {np.pi / problem.sample_time:.4g}] rad/s", kind="frozen",
                     params=where_p or None), frozen
    return Check("frozen-time sup r(w)", frozen.peak, "< 1", _status(frozen.peak < 1),
                 f"{over}r(w) > 1 {first}, peak at w = {frozen.peak_omega:.3g} rad/s (r(0) = {frozen.r[0]:.4g} is (7) "
                 f"on the sample grid); {suggestion}", f"w = {frozen.peak_omega:.4g}", kind="frozen",
                 params=where_p or None), frozen


def _param_text(problem, params) -> str:
    names = [q.name for q in problem.plant.parameters]
    return ", ".join(f"{nm} = {v:.4g}" for nm, v in zip(names, np.ravel(params), strict=True))


def _law(problem, gain, law, q_filter):
    """The law object to verify: the given object, or one of symilc's laws by name."""
    if law is not None and not isinstance(law, str):
        law_gain = getattr(law, "gain", None)
        if law_gain is not None and not np.allclose(law_gain.evaluate(problem.timepts),
                                                    gain.evaluate(problem.timepts), rtol=1e-12, atol=0):
            raise SymilcValueError("gain", "differs from the gain of the law object given",
                                   "pass gain=None (the law's gain is then checked) or build the law with this gain")
        if q_filter is not None:
            raise SymilcValueError("q_filter", "is given together with a law object",
                                   "build the law with q_filter=..., or pass law as a name ('paper', 'd', 'p')")
        return law
    options = {} if q_filter is None else {"q_filter": q_filter}
    return make_law(law or "paper", problem, gain, **options)


def _vertex_count(plant) -> int:
    """How many distinct vertices the parameter box has (1 without parameters)."""
    return int(np.prod([len(set(b)) for b in plant.param_bounds]))


def scenario_design(plant, max_vertices: int = Budget.max_vertices, seed: int = 0) -> tuple[np.ndarray, str]:
    """(S, n_p) parameter points to check and their description.

    At most ``max_vertices`` box vertices: the nominal point and every vertex. Beyond: the nominal point,
    each parameter alone at each bound, and a Latin hypercube of 2 n_p points (seeded); ``verify`` adds a
    coordinate search from the worst of them.
    """
    bounds = plant.param_bounds
    count = bounds.shape[0]
    if count == 0:
        return np.zeros((1, 0)), "no uncertain parameters"
    vertices = _vertex_count(plant)
    if vertices <= max_vertices:
        design = parameter_scenarios(plant)
        values = "; ".join(f"{q.name} in {{{', '.join(f'{v:.4g}' for v in sorted(set(design[:, i])))}}}"
                           for i, q in enumerate(plant.parameters))
        return design, f"{values} (nominal and all {vertices} vertices)"
    nominal = plant.nominal_params
    rows = [nominal]
    for i in range(count):
        for b in bounds[i]:
            row = nominal.copy()
            row[i] = b
            rows.append(row)
    rng = np.random.default_rng(seed)
    samples = 2 * count
    strata = (np.argsort(rng.random((count, samples)), axis=1).T + rng.random((samples, count))) / samples
    rows += list(bounds[:, 0] + strata * (bounds[:, 1] - bounds[:, 0]))
    return np.array(rows), (f"{len(rows)} parameter points: nominal, each of {count} parameters alone at each bound, "
                            f"{samples} Latin-hypercube points (seed {seed}), then a coordinate search from the worst")


def _map_at(problem, law, desired, tau, params, budget: Budget, law_jac=None, method: str = "auto"):
    """The sampled map at one scenario, or the reason it could not be computed."""
    try:
        near = resample(problem, desired, problem.timepts, tau, params=params if params.size else None)
        return sampled_map(problem, law, tau, near, params=params if params.size else None, budget=budget,
                           law_jac=law_jac, first_k=False,
                           build="fixed",   # one compiled trial per delay, whatever the grid's size
                           method=method)
    except SymilcValueError as exc:   # a perturbed trial along x_d failed: no linearization there
        return str(exc)


def _radius(m) -> float:
    return m.rate if isinstance(m, SampledMap) else float("nan")


def _scenario_grid(problem, law, desired, delays, refine: bool, design, search: bool, delay_tol: float,
                   budget: Budget, method: str = "auto"):
    """Sampled maps on design x delays: delays refined where neighbouring radii differ by > ``delay_tol``,
    then (``search``) a coordinate search over the parameter bounds from the worst point."""
    maps: dict[tuple[float, tuple], object] = {}
    points = [tuple(float(v) for v in p) for p in design]
    near = resample(problem, desired, problem.timepts, delays[0])
    # the law's Jacobian once, for dense maps of an affine law (a program's depends on the plant it runs on)
    law_jac = (None if getattr(law, "needs_program", False) or uses_operator(problem, law, method, budget) else
               law_jacobians(law, problem.input_samples(near.u, "u_d"), problem.reference_samples(), near.x[0]))

    def evaluate(taus, pts):
        for tau in taus:
            for pt in pts:
                if (tau, pt) not in maps:
                    maps[(tau, pt)] = _map_at(problem, law, desired, tau, np.array(pt), budget, law_jac, method)

    taus = sorted(set(delays))
    evaluate(taus, points)
    tau1, tau2 = problem.delay_bounds
    min_gap = (tau2 - tau1) / 32
    cap = budget.clearly_divergent   # radii above it count as equal: no verdict can change there
    while refine and len(taus) < budget.max_delays:
        gaps = []
        for a, b in zip(taus[:-1], taus[1:], strict=True):
            diff = max((abs(min(_radius(maps[(a, pt)]), cap) - min(_radius(maps[(b, pt)]), cap)) for pt in points),
                       default=0.0)
            if np.isfinite(diff) and diff > delay_tol and b - a > min_gap:
                gaps.append((diff, a, b))
        if not gaps:
            break
        _, a, b = max(gaps)
        taus = sorted(taus + [0.5 * (a + b)])
        evaluate(taus, points)
    if search:
        bounds = problem.plant.param_bounds
        for _ in range(len(bounds)):
            (tau, pt), _ = max(maps.items(), key=lambda kv: np.nan_to_num(_radius(kv[1]), nan=-np.inf))
            improved = False
            for i in range(len(bounds)):
                for b in bounds[i]:
                    cand = list(pt)
                    cand[i] = float(b)
                    cand = tuple(cand)
                    if (tau, cand) not in maps:
                        evaluate([tau], [cand])
                        improved |= _radius(maps[(tau, cand)]) > _radius(maps[(tau, pt)])
            if not improved:
                break
    return maps, taus


def _first_power_of_worst(maps, budget: Budget) -> dict:
    """``maps`` with the first k with ||M^k||_2 < 1 for the certified map of largest radius (the others keep theirs,
    some k); on the operator path an extra within ``budget.certificate_products`` products (the trials the plain
    2-norm may grow for, or a lower bound on them), so verify stays O(N). A new dict: no map is changed."""
    certified = [key for key, m in maps.items() if isinstance(m, SampledMap) and m.full.first_k is not None]
    if not certified:
        return maps
    key = max(certified, key=lambda key: maps[key].full.spectral_radius)
    worst = maps[key]
    if worst.method == "operator":   # the first k within the product budget, else the k found stays
        k, why = operator_first_contractive_power(restricted_operator(worst.matrix, worst.keep), budget.kmax,
                                                  budget.certificate_products, True, "M", budget)
        if k is not None:
            worst = replace(worst, full=replace(worst.full, first_k=k, first_k_exact=True, weight=0.0,
                                                certified_norm=None), certificate=why)
        else:   # the weighted certificate stands; what the plain 2-norm showed is the transient's size
            worst = replace(worst, certificate=worst.certificate + f"; the plain 2-norm's first k: {why}")
    else:
        Mk = worst.matrix[np.ix_(worst.keep, worst.keep)]
        worst = replace(worst, full=replace(worst.full, first_k=first_contractive_power(Mk, budget.kmax),
                                            first_k_exact=True))
        worst = replace(worst, certificate=worst.full.certificate())
    return {**maps, key: worst}


def _sampled_row(problem, law, key, m) -> Check:
    tau, pt = key
    params = list(pt)
    label = f"sampled map, tau = {tau:.4g}" + (f", {_param_text(problem, pt)}" if pt else "")
    where = f"tau = {tau:.4g}" + (f", {_param_text(problem, pt)}" if pt else "")
    if not isinstance(m, SampledMap):
        return Check(label, None, "spectral radius < 1", "unknown", f"not computed: {m}", where, kind="sampled",
                     delay=tau, params=params or None)
    a, x0, full = m.u_analysis, m.x0_analysis, m.full
    verdict = m.verdict
    status = verdict.status
    cert = m.certificate or full.certificate()
    x0_text = ("x0 fixed (reset)" if x0 is None else
               f"x0 block I - Itilde L(0) g_x(x_d(0)): radius {x0.spectral_radius:.4g}")
    out = m.left_out(problem.plant.n, problem.plant.m)
    shown = ", ".join(out[:6]) + (f", ... ({len(out)} in all)" if len(out) > 6 else "")
    left = f"; left out (never reach the error): {shown}" if out else ""
    neutral = _neutral_text(m)
    return Check(
        label, verdict.rate, "spectral radius < 1 (neutral modes split off)", status,
        f"{verdict.decision.value}: {verdict.evidence}; "
        f"{law.__class__.__name__} as it runs, linearized along x_d, u_d ({full.size} x {full.size}); u block: "
        f"radius {a.spectral_radius:.4g} ({a.radius_source}; Gelfand estimate {a.gelfand:.4g}); {x0_text}; "
        f"coupling ||dx0'/du|| = {m.coupling:.2g}; {cert}; ||M||_2 = {full.norm:.4g} "
        f"({'monotonic' if full.monotone else 'not monotonic'} in the 2-norm){neutral}{left}"
        + ("" if m.error_norm is None or m.by_norm else f"; error map ||I - J K||_Qe = {m.error_norm:.4g} "
           f"({'monotonic' if m.error_norm < 1 else 'not monotonic'} in ||e||_Qe)")
        + (f"; worst case: the program's update is the weighted-sum law of some scenario weights lambda at every "
           f"e_k (KKT), so the certificate is sup over lambda of ||I - J K_lambda||_Qe = {m.error_norm:.4g} "
           f"({'< 1: ||e_k||_Qe decreases whatever lambda the program picks' if m.error_norm < 1 else '>= 1: not certified'}"
           "; searched over the simplex's vertices, edge midpoints, centroid and by Nelder-Mead; M above is the map "
           "of the worst lambda found)" if m.by_norm else ""),
        where, kind="sampled", delay=tau, params=params or None)


def _neutral_text(m: SampledMap) -> str:
    nm = m.neutral
    if nm is None:
        return ""
    head = f"; eigenvalue 1 with {nm.geometric} eigenvector(s)"
    if nm.kind == "jordan":
        return head + f" in a Jordan block (left/right pairing {nm.pairing:.2g}): slow divergence"
    if nm.kind == "drift":
        return head + f", semisimple, but the affine term pushes along it by {nm.drift:.3g} per iteration: drift"
    rest = nm.rest
    cert = rest.certificate().replace("M^", "R^") if rest.first_k is not None else "R not certified"
    seen = (f"seen by e with weight {nm.visibility:.2g} (e_inf depends on x_1(0) too)" if nm.visible else
            f"invisible in e (weight {nm.visibility:.2g})")
    text = (head + f", semisimple, {seen}: a family of fixed points; the other eigenvalues: radius "
            f"{rest.spectral_radius:.4g} ({cert})")
    if m.limit is not None:
        text += (f"; linearization: x_k(0) -> {np.round(m.limit['x0'], 6).tolist()}, sup|e_inf| = "
                 f"{m.limit['e_sup']:.3g}")
    return text


def _confirm(problem, law, iterations, desired, reference: SampledMap | None, tol: float,
             eps: float = 1e-5) -> Check:
    """The rate of the real loop near x_d: a perturbation pushed through trial and law and renormalized
    every iteration (nominal parameters, the problem's delay, no w, v).

    d_{k+1} = (F(z_d + eps d_k) - F(z_d - eps d_k)) / (2 eps), |d_k| = 1, with F(z) = law(u, y(u, x0), x0) run by
    the simulator (central differences: the plant's curvature does not bias the direction); ``tol``: the relative
    agreement with the predicted rate that passes; |d_{k+1}| is the
    growth at iteration k and ``symilc.rates.contraction_rate`` fits the accumulated growth after the transient.
    Coordinates the sampled map leaves out (reset x0, silent samples) and, with a fixed-point family, its
    neutral directions are projected away, so the measured rate is that of the predicted spectrum.
    """
    from symilc.simulation import simulate

    tau = problem.delay
    near = resample(problem, desired, problem.timepts, tau)
    n = problem.plant.n
    u_d, x0_d = problem.input_samples(near.u, "u_d"), near.x[0]

    def F(z):
        u, x0 = z[n:].reshape(u_d.shape), z[:n]
        trial = simulate(problem, u, x0=x0, delay=tau, disturbances=False)
        if not trial.success:
            return None
        un, xn = law.update(u, trial.y, x0)
        return np.concatenate([np.ravel(xn), np.ravel(un)])

    z_d = np.concatenate([x0_d, u_d.reshape(-1)])
    h = eps * max(1.0, float(np.max(np.abs(z_d))))
    keep = np.ones(z_d.size, bool) if reference is None else reference.keep
    proj, where = None, keep
    if reference is not None and reference.neutral is not None and reference.neutral.semisimple:
        proj = reference.neutral.projector
        if proj.shape[0] != int(keep.sum()):   # the matrix-free path's: the x0 block's, whose left eigenvectors
            where = keep.copy()                # [y; 0] read x0 only, so removing P00 d_x0 removes the neutral part
            where[n:] = False
    d = np.where(keep, np.random.default_rng(0).standard_normal(z_d.size), 0.0)
    d /= np.linalg.norm(d)
    logs, why = [0.0], ""
    for k in range(int(iterations)):
        plus, minus = F(z_d + h * d), F(z_d - h * d)
        if plus is None or minus is None:
            why = f"a perturbed trial left the plant's domain at iteration {k + 1}"
            break
        d = np.where(keep, (plus - minus) / (2 * h), 0.0)
        if proj is not None:
            d[where] -= proj @ d[where]
        growth = float(np.linalg.norm(d))
        if not np.isfinite(growth) or growth == 0.0:
            why = "the perturbation vanished (a nilpotent map)" if growth == 0.0 else "non-finite growth"
            break
        logs.append(logs[-1] + np.log(growth))
        d /= growth
    skip = len(logs) // 2        # the first half is the transient of a far-from-normal map
    result = contraction_rate(logs[skip:], floor=0.0, logs=True, start=1.0)
    result.start, result.stop = result.start + skip, result.stop + skip
    predicted = None if reference is None else reference.rate
    measured = result.rate
    status, notes = "unknown", []
    if np.isfinite(measured) and predicted and reference.by_norm:   # a bound on a switching loop, not its rate
        status = "pass" if measured <= (1 + tol) * predicted else "fail"
        notes.append(f"{'within' if status == 'pass' else 'above'} the worst-case bound {predicted:.4g} "
                     f"(+{100 * tol:.3g}%)")
    elif np.isfinite(measured) and predicted:
        off = abs(measured - predicted) / predicted
        # an unsettled fit is a transient, not a rate: it neither confirms nor contradicts the prediction
        status = "pass" if off <= tol else ("fail" if result.settled else "unknown")
        if off > tol:
            first_k = None if reference is None else reference.full.first_k
            cause = ("the fit has not settled: the map is far from normal, so the perturbation reaches the dominant "
                     "mode only slowly" + (f" ({reference.full.certificate()})" if first_k else "")
                     if not result.settled else
                     "the real loop's linearization differs from the sampled map's (nonlinearity at this perturbation "
                     "size, noise amplified by a far-from-normal map, or a fixed point away from x_d)")
            notes.append(f"disagreement {100 * off:.3g}% > {100 * tol:.3g}%: {cause}")
        else:
            notes.append(f"agrees with the prediction to {100 * off:.2g}%")
    told = "" if predicted is None else f"; predicted (sampled map at tau = {tau:.4g}, nominal parameters) {predicted:.4g}"
    return Check("confirmation rate", measured if np.isfinite(measured) else None,
                 f"within {100 * tol:.3g}% of the predicted rate",
                 status, f"perturbation of size {h:.2g} renormalized each iteration through the real trial and law at "
                 f"x_d, u_d ({len(logs) - 1} iterations, central differences): measured {result.describe()}{told}"
                 + "".join(f"; {t}" for t in notes) + (f"; {why}" if why else ""),
                 f"tau = {tau:.4g}", kind="confirmation", delay=tau)


def _parameter_points(plant, parameters) -> np.ndarray | None:
    """``parameters`` as an (S, n_p) array inside the parameter box, or None; a SymilcValueError names the field."""
    if parameters is None:
        return None
    count = plant.param_bounds.shape[0]
    if count == 0:
        raise SymilcValueError("parameters", "were given, but the plant declares no uncertain parameter",
                               "leave parameters out, or declare them with plant.parameter(...)")
    fix = f"give rows of {count} number(s) ({', '.join(q.name for q in plant.parameters)}) within their bounds"
    points = as_floats(parameters, "parameters", fix)
    if points.ndim == 1 and points.size == count:
        points = points[None, :]
    if points.ndim != 2 or points.shape[1] != count or points.shape[0] == 0:
        raise SymilcValueError("parameters", f"has shape {points.shape}", fix)
    if not np.all(np.isfinite(points)):
        raise SymilcValueError("parameters", "has non-finite entries", fix)
    lo, hi = plant.param_bounds[:, 0], plant.param_bounds[:, 1]
    outside = np.any((points < lo) | (points > hi), axis=1)
    if outside.any():
        raise SymilcValueError("parameters", f"row {int(np.argmax(outside))} = {points[outside][0].tolist()} lies "
                               f"outside the bounds {plant.param_bounds.tolist()}", fix)
    return points


def _fmt_set(values) -> str:
    return "{" + ", ".join(f"{v:.4g}" for v in values) + "}"


def verify(problem, gain=None, law=None, q_filter=None, delays=None, norm=2, per_sample: int = 10,
           desired=None, confirm: int = 300, delay_tol: float = 0.01, progress: bool | None = None,
           parameters=None, method: str = "auto", budget: Budget | None = None) -> Verdict:
    """Check ``problem`` with learning gain ``gain`` (default: the model's) and report a ``Verdict``.

    Parameters
    ----------
    problem : Problem
    gain : Gain, array or None
        The learning gain L; None: the model's, else (no gain anywhere) Assumptions 1-4 only and the
        gain ``symilc.synthesize`` would propose.
    law : law object or str
        "paper" (default) | "d" | "p", or any object with ``update(u, y, x0)`` (affine), checked as it runs.
    q_filter : float or QFilter, optional
        A zero-phase Butterworth Q (cutoff in rad/s) for a law given by name.
    delays : sequence of float, optional
        True delays to check, exactly; default tau1, mid, tau2 refined by bisection until neighbouring
        radii differ by less than ``delay_tol`` (at most ``budget.max_delays`` delays).
    norm : 2, 1 or "inf"
        Norm of (7) and (6).
    confirm : int
        Maximum iterations of the confirmation (a renormalized perturbation through the real loop; 0: none).
    progress : bool or None
        A bar on stderr over the stages (None: only when stderr is a terminal).
    parameters : array (S, n_p), optional
        Parameter points checked besides the design of ``scenario_design`` (crossed with the delays like
        it), e.g. the worst plants of a study: ``[s["parameters"] for s in study_result.scenarios()]``.
        Each within the declared parameter bounds.
    method : "auto", "dense" or "operator"
        The sampled maps' path (``lifted.sampled_map``): "auto" forms M up to ``budget.operator_size``
        coordinates and goes matrix-free beyond; "operator" always matrix-free (O(N) memory), "dense" always formed.
    budget : Budget, optional
        Every size, product count, tolerance and seed of the sampled maps and the scenario search
        (``symilc.Budget``; None: its defaults). The Verdict keeps it (``budget``) and its JSON says it.

    Returns
    -------
    Verdict
    """
    problem = check_problem(problem)
    check_choice(method, METHODS, "method")
    budget = as_budget(budget)
    given_points = _parameter_points(problem.plant, parameters)
    norm = parse_norm(norm)
    law_gain = None if law is None or isinstance(law, str) else getattr(law, "gain", None)
    gain = law_gain if gain is None else gain
    if delays is not None:
        delays = [problem.check_delay(d, "delays") for d in np.atleast_1d(delays)]
    if isinstance(confirm, bool) or not isinstance(confirm, (int, np.integer)) or confirm < 0:
        raise SymilcValueError("confirm", f"is {confirm!r}", "give a number of iterations >= 0")
    if not (isinstance(delay_tol, (int, float)) and delay_tol > 0):
        raise SymilcValueError("delay_tol", f"is {delay_tol!r}", "give a positive tolerance on neighbouring radii")
    without_gain = gain is None and problem.gain is None and (law is None or isinstance(law, str))
    model_based = gain is None and problem.gain is None and hasattr(law, "error_map")   # no L: (7), (6) do not apply
    gain = None if without_gain or model_based else as_gain(gain, problem)
    require_full_rank(problem)
    bar = progress_bar(5, "verify", progress)
    bar.set_postfix_str("x_d")
    desired = desired_trajectory(problem) if desired is None else desired
    bar.update()
    bar.set_postfix_str("Assumptions 1-4")
    results = {"desired": desired}
    checks = [_a1(problem, desired)]
    if desired.x.size == 0:
        bar.close()
        checks.append(Check("(7) sup rho(t)", None, "< 1", "unknown", "needs x_d on [0, T + tau2]", kind="(7)"))
        return Verdict(problem.name, checks, "cannot be certified: no desired trajectory x_d (Assumption 1 fails)",
                       None, results, checked="nothing: no x_d")
    design, described = scenario_design(problem.plant, budget.max_vertices, budget.seed)
    if given_points is not None:
        design = np.unique(np.vstack([design, given_points]), axis=0)
        described += f"; plus {len(given_points)} given parameter point(s)"
    a24, results["bounds"] = _a2_a4(problem, desired, design)
    checks += a24
    bar.update()
    if without_gain:
        bar.close()
        return _proposal(problem, checks, results)
    bar.set_postfix_str("(7), (6), r(w)")
    if model_based:
        c = [Check("(7) sup rho(t)", None, "< 1", "unknown", "not applicable: the model-based law has no gain L; (7) "
                   "and (6) are conditions of the paper's law (5)+(6)", kind="(7)")]
    else:
        c, results["condition"], results["initial"] = _condition_checks(problem, gain, desired, norm, per_sample)
    checks += c
    law_obj = _law(problem, gain, law, q_filter)
    if getattr(law_obj, "kind", None) == "paper":   # r(w) is a property of the anticipatory law (5)
        frozen, results["frozen"] = _frozen_check(problem, gain, desired, law_obj, design)
        checks.append(frozen)
    bar.update()
    bar.set_postfix_str("sampled maps")
    tau1, tau2 = problem.delay_bounds
    start = delays if delays is not None else [tau1, 0.5 * (tau1 + tau2), tau2]
    search = len(design) > 1 and _vertex_count(problem.plant) > budget.max_vertices
    maps, taus = _scenario_grid(problem, law_obj, desired, start, delays is None, design, search, delay_tol,
                                budget, method)
    maps = _first_power_of_worst(maps, budget)
    results["sampled_maps"] = maps
    nominal = tuple(float(v) for v in problem.plant.nominal_params)
    results["sampled"] = {tau: m for (tau, pt), m in maps.items() if pt == nominal and isinstance(m, SampledMap)}
    rows = [_sampled_row(problem, law_obj, key, m) for key, m in sorted(maps.items())]
    checks += rows
    scenarios = [_scenario(tau, pt, m) for (tau, pt), m in sorted(maps.items())]
    refined = (f" (tau1, mid, tau2 refined by bisection until neighbouring radii differ by < {delay_tol:g} or "
               f"{budget.max_delays} delays)" if delays is None else " (as given)")
    extra = len({pt for _, pt in maps}) - len(design)
    checked = (("" if not design.shape[1] else described + (f" (+{extra} from the search)" if extra > 0 else "")
                + " x ") + f"tau in {_fmt_set(taus)}{refined}")
    bar.update()
    bar.set_postfix_str("confirmation")
    if confirm:
        key = (problem.delay, nominal)
        ref = maps.get(key) or _map_at(problem, law_obj, desired, problem.delay, np.array(nominal), budget,
                                       method=method)
        checks.append(_confirm(problem, law_obj, confirm, desired, ref if isinstance(ref, SampledMap) else None,
                               budget.confirm_tol))
    bar.update()
    bar.close()
    converges = _converges(maps)
    return Verdict(problem.name, checks, _overall(problem, checks, converges, rows, maps), converges, results,
                   scenarios, checked, budget)


def _proposal(problem, checks, results) -> Verdict:
    """No gain anywhere: the gain ``symilc.synthesize`` would propose (constant L, parameter vertices)."""
    from symilc.synthesis import synthesize

    design = synthesize(problem)
    results["proposal"] = design
    if design.success:
        row = Check("proposed gain", design.rho, "rho* < 1", _status(design.rho < 1),
                    f"symilc synthesize (constant L, nominal and vertex parameters) proposes L = "
                    f"{np.round(design.gain.evaluate([0.0])[0], 4).tolist()} with sup rho = {design.rho:.4g}, "
                    f"rho_0 = {design.rho0:.4g}; save it with `symilc synthesize MODEL -o gain.json` and verify "
                    "with --gain", kind="gain")
    else:
        row = Check("proposed gain", None, "rho* < 1", "unknown", f"synthesize found none: {design.message}",
                    kind="gain")
    checks.append(row)
    return Verdict(problem.name, checks, "cannot be certified: no learning gain (the model proposes none and none "
                   "was given); Assumptions 1-4 were checked and a gain is proposed", None, results,
                   checked="Assumptions 1-4 only (no gain)")


def _scenario(tau, pt, m) -> Scenario:
    if not isinstance(m, SampledMap):
        return Scenario(tau, list(pt), None, Decision.UNKNOWN.value)
    v = m.verdict
    return Scenario(tau, list(pt), v.rate, v.decision.value, v, dict(m.products), m.limit_hit)


def _converges(maps) -> bool | None:
    """True when every map converges, False when one diverges, else None (nothing computed counts as None)."""
    decisions = [m.verdict.decision if isinstance(m, SampledMap) else Decision.UNKNOWN for m in maps.values()]
    if not decisions:
        return None
    if Decision.DIVERGES in decisions:
        return False
    return True if all(d in (Decision.CONVERGES, Decision.FIXED_POINT_FAMILY) for d in decisions) else None


def _overall(problem, checks, converges, rows, maps) -> str:
    c7 = next(c for c in checks if c.kind == "(7)")
    on7 = (f"(7) {'holds' if c7.status == 'pass' else 'fails' if c7.status == 'fail' else 'is undecided'} "
           f"(sup rho = {c7.value:.3g})" if c7.value is not None else "(7) does not apply (no gain L)")
    paper = _paper_conditions(checks)
    cond = ("the paper's conditions hold" if paper["status"] == "pass" else
            "paper's conditions not met: " + ", ".join(paper["failing"]))
    decided = [c for c in rows if c.value is not None]

    def map_of(c):
        return maps.get((c.delay, tuple(c.params or [])))

    def place(c):
        m = map_of(c)
        if isinstance(m, SampledMap) and m.radius_estimated:
            return c.where + f" (power-iteration estimate {c.value:.4g}; {m.full.radius.note})"
        return c.where + f" (rate {c.value:.4g})"

    if converges is True:
        worst = max(decided, key=lambda c: c.value)
        family = [m for m in maps.values() if m.verdict.decision is Decision.FIXED_POINT_FAMILY]
        head = f"converges locally around x_d at every one of the {len(rows)} checked scenarios"
        if family:
            lim = family[0].limit
            where = ("" if lim is None else
                     f": x_k(0) -> {np.round(lim['x0'], 6).tolist()}"
                     + (f", sup|e_inf| = {lim['e_sup']:.3g}" if "e_sup" in lim else "")
                     + f" (linearization at tau = {family[0].delay:.4g})")
            seen = ("seen by e: the limit error depends on x_1(0) as well" if family[0].neutral.visible else
                    "invisible in e")
            head = (f"converges to a fixed point that depends on x_1(0) (eigenvalue 1 semisimple, {seen}"
                    f"{where}); " + head)
        how = "||M^k||_2 < 1" + (" (with the neutral modes split off: ||R^k||_2 < 1, R = M - P1)" if family else "")
        if any(m.full.weight or (m.neutral is not None and m.neutral.rest is not None and m.neutral.rest.weight)
               for m in maps.values()):
            how = ("||M^k||_2 < 1 or, on the matrix-free maps, ||W M^k W^-1||_2 < 1 in a time weight W = e^(-lambda t) "
                   "(the same eigenvalues)" + (" with the neutral modes split off" if family else ""))
        if any(m.by_norm for m in maps.values()):
            how = "sup over the worst-case weights lambda of ||I - J K_lambda||_Qe < 1 (monotone ||e_k||_Qe)"
        return f"{head}; worst {place(worst)}, certified by {how}; {on7}; {cond}"
    if converges is False:
        bad = [c for c in rows if c.status == "fail"]
        worst = max(bad, key=lambda c: np.nan_to_num(c.value if c.value is not None else np.nan, nan=np.inf))
        others = f"{len(bad)} of {len(rows)} checked scenarios fail"
        ok = [c for c in rows if c.status == "pass"]
        nominal_ok = any(c.params is None or np.allclose(c.params, problem.plant.nominal_params) for c in ok)
        note = "; the nominal plant converges" if nominal_ok and problem.plant.parameters else ""
        value = "-" if worst.value is None else f"{worst.value:.4g}"
        return (f"does not converge: the sampled law diverges at {worst.where} (rate {value}); {others}{note}; "
                + (f"although {on7}" if c7.status == "pass" else on7) + f"; {cond}")
    top = max(decided, key=lambda c: c.value) if decided else None
    top_map = None if top is None else map_of(top)
    what = ("power-iteration estimate of the radius" if isinstance(top_map, SampledMap) and top_map.radius_estimated
            else "rate")
    why = ("no sampled map could be computed" if not decided else
           f"the largest {what} is {top.value:.4g} but not every scenario is certified")
    if any(isinstance(m, SampledMap) and m.by_norm and m.error_norm >= 1 for m in maps.values()):
        why += (" (a worst-case law: its certificate, the sup over all scenario weights of ||I - J K||_Qe, is "
                ">= 1 somewhere -- a sufficient bound, not a sign of divergence; the weighted-sum law, robust='sum', "
                "is affine and certified by its sampled map)")
    return f"cannot be certified: {why}; {on7}; {cond}"


def __getattr__(name: str):
    old = {"MAX_VERTICES": "max_vertices", "MAX_DELAYS": "max_delays", "CLEARLY_DIVERGENT": "clearly_divergent"}
    if name in old:
        import warnings

        warnings.warn(f"symilc.verification.{name} is deprecated: use symilc.Budget().{old[name]}",
                      DeprecationWarning, stacklevel=2)
        return getattr(Budget(), old[name])
    if name == "DELAY_TOL":
        import warnings

        warnings.warn("symilc.verification.DELAY_TOL is deprecated: verify's delay_tol argument (default 0.01)",
                      DeprecationWarning, stacklevel=2)
        return 0.01
    raise AttributeError(f"module 'symilc.verification' has no attribute {name!r}")
