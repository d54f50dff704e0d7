"""``symilc.verify(problem, gain)``: Assumptions 1-4, condition (7), the initial-state condition and
the sampled learning map over every declared uncertainty, as a ``Verdict`` with one typed row per check.

The overall verdict never says "converges" on (7) alone: the proof of the theorem drops the
higher-order terms of its Taylor step (11), so only the sampled trial-to-trial map -- linearized along
x_d, u_d for every checked scenario (parameter point x true delay), certified by some ||M^k||_2 < 1 (matrix-free:
in a time-weighted 2-norm, ``lifted.weighted_contractive_power``), or,
with a semisimple eigenvalue 1 the error does not see, by the same certificate on the other eigenvalues --
can say that the law as it runs converges near x_d; the run from the declared start then says whether the loop
gets there (``run_from_start``).

Scenarios (``Coverage`` records them): ``delay_grid`` (tau1, tau2 and the multiples of sample_time /
``Budget.tau_per_sample``, with the half-sample resonances), refined by bisection where neighbouring radii (capped at
``Budget.clearly_divergent``) differ by more than ``delay_tol``; the nominal parameters and every vertex while there
are at most ``Budget.max_vertices``, beyond that a design (nominal, each parameter alone at each bound, a seeded
Latin hypercube of 2 n_p points) and the stack-up corners; then the worst points of the cheap quantities (7), (6)
and r(w) on a dense scrambled Sobol sample of the parameter box (``symilc.parameter_sample``, ``Budget.dense_points``),
an axis grid through the worst point, a parabolic refinement from the best starts and the worst point over the delay
grid. When every map converges, the certificate over cells (``symilc.cells.box_certificate``) bounds the certified
norm on cells of the whole box, each cell checked inside at the dense sample's worst points there before it closes;
where every cell closes the coverage is "certified", else the search decides and the coverage says which cell did
not close. (7), (6) and r(w) are evaluated on the dense sample and at every parameter point looked at
(``Coverage.conditions_at``). Every map's decision and rate is its
``MapVerdict`` (``symilc.lifted.decision``); the rows, the scenarios, the JSON and the overall sentence read it. The
affine term of the neutral-mode analysis holds the declared w, v (``symilc.lifted.maps``). The ``Budget`` that ran
is in the Verdict.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from symilc.bounds import plant_bounds, require_full_rank
from symilc.cells import BoxCertificate, box_certificate
from symilc.condition import (
    RelativeDegree,
    condition,
    frozen_from_rows,
    frozen_time_factor,
    initial_factor,
    parameter_scenarios,
    relative_degrees,
)
from symilc.design_model import DesignModel, fixed_point
from symilc.desired import desired_trajectory, resample
from symilc.errors import SymilcValueError, check_choice
from symilc.gain import typed_gain
from symilc.law_protocol import capabilities
from symilc.laws import make_law
from symilc.lifted import (
    METHODS,
    Budget,
    Decision,
    SampledMap,
    as_budget,
    beyond_margin,
    clears_margin,
    first_contractive_power,
    format_rate,
    goal_text,
    law_jacobians,
    on_one_blas_thread,
    operator_first_contractive_power,
    restricted_operator,
    sampled_map,
    uses_operator,
    within_margin,
)
from symilc.norms import parse_norm
from symilc.parameter_sample import CheapSample, parameter_sample
from symilc.problem import as_floats, check_problem
from symilc.progress import progress_bar
from symilc.rates import contraction_rate
from symilc.results import Result, axes_for, short

STATUSES = ("pass", "fail", "unknown")
KINDS = ("A1", "A2", "A3", "A4", "(7)", "(6)", "frozen", "sampled", "confirmation", "start", "gain", "relative degree",
         "fixed point")
PAPER_KINDS = ("A1", "A2", "A3", "A4", "(7)")
# the JSON's old key "status": the rows' summary, kept beside its new name until 0.4.0
DEPRECATED_STATUS = "the same as checks_status (the rows' summary, not whether the law converges); removed in 0.4.0"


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


@dataclass(frozen=True)
class Coverage:
    """What the decision covers: ``kind`` "certified" (every cell of the box closed: ``box``, a
    ``symilc.cells.BoxCertificate``), "searched" (the worst-point search below alone decides; its maps are "checked
    at N points", and ``box`` says why no cell certificate closed, or None when none was tried because a map does not
    converge) or "given" (the delays and points the caller fixed); ``points``: the number of (delay, parameters)
    scenarios whose map the search computed; ``worst``: (delay, parameters, rate) of the largest rate found;
    ``stages``: the search's stages in words, each with its count; ``conditions_at``: the parameter points (7), (6)
    and r(w) were evaluated at (the dense sample, the nominal point, the vertices, the design, the search's and the
    cells' points).
    ``verify --strict`` requires "certified" (see ``Verdict.exit_code_for``)."""

    kind: str
    points: int
    worst: tuple | None
    stages: tuple[str, ...]
    box: BoxCertificate | None = None
    conditions_at: tuple[tuple[float, ...], ...] = ()

    @property
    def certified(self) -> bool:
        return self.kind == "certified"

    def describe(self) -> str:
        if self.worst is None:
            return f"checked at {self.points} points; no map could be computed"
        tau, params, rate = self.worst
        at = f"tau = {tau:.4g}" + (f", p = {[round(v, 6) for v in params]}" if params else "")
        search = f"checked at {self.points} points, worst found at {at} (rate {format_rate(rate)})"
        if self.certified:
            return f"{self.box.describe()}; the search: {search}"
        cells = "" if self.box is None else f"; {self.box.describe()}"
        return f"{search}; not certified over the box ({'; '.join(self.stages)}){cells}"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "certified": self.certified, "points": self.points,
                "worst": None if self.worst is None else {"delay": self.worst[0], "parameters": list(self.worst[1]),
                                                          "rate": self.worst[2]},
                "stages": list(self.stages), "cells": None if self.box is None else self.box.to_dict(),
                "conditions_at": [list(p) for p in self.conditions_at], "text": self.describe()}


@dataclass(frozen=True)
class DelayCurve:
    """The sampled map's rate over the delays checked at one parameter point: the curve a report draws.

    ``role``: "worst" (the point of ``Coverage.worst``, the scenario the verdict names: its largest rate is the
    verdict's) or "nominal" (the nominal parameters, drawn beside the worst point when they differ); ``params``:
    the point, ``where`` it in words ("b = 2.5"; "" without parameters); ``delays``, ``rates``, ``decisions``: one
    per delay with a computed map at that point, increasing in delay."""

    role: str
    params: tuple[float, ...]
    where: str
    delays: tuple[float, ...]
    rates: tuple[float, ...]
    decisions: tuple[str, ...]

    @property
    def label(self) -> str:
        """The curve's name in a figure's legend: "worst point" or "nominal", with the point in words."""
        return ("worst point" if self.role == "worst" else "nominal") + (f": {self.where}" if self.where else "")

    @property
    def line_style(self) -> str:
        """How a figure draws it: the worst point's solid with circles, the nominal one's dashed with squares."""
        return "o-" if self.role == "worst" else "s--"

    @property
    def largest(self) -> tuple[float, float]:
        """(delay, rate) of the largest rate on the curve by the verdict's tie rule (``worst_scenario``: the smallest
        delay whose rate is within ``TIE`` of the top), so that the worst point's curve names the verdict's worst."""
        rates = np.nan_to_num(np.asarray(self.rates, dtype=float), nan=-np.inf)
        i = worst_scenario(list(range(len(rates))), lambda k: float(rates[k]), lambda k: (self.delays[k], ()))
        return self.delays[i], self.rates[i]

    def to_dict(self) -> dict:
        return {"role": self.role, "parameters": list(self.params), "where": self.where,
                "delays": list(self.delays), "rates": list(self.rates), "decisions": list(self.decisions)}


def delay_curves(problem, maps, worst) -> tuple[DelayCurve, ...]:
    """The rate over delay at the worst parameter point of ``worst`` ((delay, parameters) of ``Coverage.worst``),
    then at the nominal point when that differs: the one place the verdict's maps become the curves a report
    draws (so the report's "largest" is the verdict's rate). Empty when no map was computed."""
    if worst is None:
        return ()
    nominal = tuple(float(v) for v in problem.plant.nominal_params)
    points = [("worst", tuple(float(v) for v in worst[1]))]
    if points[0][1] != nominal:
        points.append(("nominal", nominal))
    out = []
    for role, pt in points:
        at = sorted((tau, m) for (tau, p), m in maps.items() if p == pt and isinstance(m, SampledMap))
        if at:
            out.append(DelayCurve(role, pt, _param_text(problem, pt) if pt else "", tuple(float(t) for t, _ in at),
                                  tuple(float(m.verdict.rate) for _, m in at),
                                  tuple(m.verdict.decision.value for _, m in at)))
    return tuple(out)


@dataclass(frozen=True)
class StartRun:
    """The nonlinear loop from the declared x_1(0), u_1 at one scenario (``delay``, ``params``), without w, v.

    ``outcome``: "enters" (for ``Budget.start_window`` trials in a row its step agreed with the certified map's
    prediction to ``Budget.start_tol``: from there the certified linearization governs it), "diverges" (a trial
    failed, or sup|e_k| passed ``Budget.start_divergence`` x max(1, sup|e_1|)), or "undecided" (neither within
    the trials allowed). ``trials``: the trials run; ``entered``: the trial from which it agreed (1-based), else
    None; ``mismatch``: the relative disagreement ||d_{k+1} - M d_k|| / ||d_k|| per trial; ``error_sup``: sup|e_k|
    per trial; ``why``: in words."""

    delay: float
    params: list[float]
    outcome: str
    trials: int
    entered: int | None
    mismatch: list[float]
    error_sup: list[float]
    why: str

    def to_dict(self) -> dict:
        return {"delay": self.delay, "parameters": self.params, "outcome": self.outcome,
                "trials": self.trials, "entered": self.entered, "why": self.why,
                "error_sup": [float(v) for v in self.error_sup]}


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
    start: StartRun | None = None
    coverage: Coverage | None = None
    laws_that_apply: tuple[str, ...] = ()   # non-empty exactly when the law asked for does not apply to the plant

    @property
    def checks_status(self) -> str:
        """The rows' summary, not the verdict: "fail" when some row fails, "pass" when every row passes, else
        "unknown". The rows include the paper's Assumptions 1-4 and (7), which a law may converge without (a
        model-based law has no (7)), so "fail" here sits beside ``converges`` True whenever such a row fails;
        whether the law converges is ``converges`` (and the exit code), never this."""
        states = {c.status for c in self.checks}
        return "fail" if "fail" in states else ("pass" if states == {"pass"} else "unknown")

    @property
    def status(self) -> str:
        """Deprecated (removed in 0.4.0): ``checks_status``, the rows' summary (not whether the law converges)."""
        warnings.warn("Verdict.status is deprecated: it is the rows' summary, now Verdict.checks_status (whether the "
                      "law converges is Verdict.converges)", DeprecationWarning, stacklevel=2)
        return self.checks_status

    @property
    def paper_conditions(self) -> dict:
        """pass | fail | unknown of the paper's theorem's hypotheses (Assumptions 1-4 and (7)), with the rows that
        fail and those undecided (``_paper_conditions``)."""
        return _paper_conditions(self.checks)

    def exit_code_for(self, strict: bool = False) -> int:
        """0 when the law as it runs is certified to converge at every checked scenario and from the declared
        start (and, with ``strict``, the paper's Assumptions 1-4 and (7) hold and the decision is certified over
        the whole box: ``coverage.certified``), else 1."""
        ok = self.converges is True and (not strict or (self.paper_conditions["status"] == "pass" and
                                                         self.coverage is not None and self.coverage.certified))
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
                "converges": self.converges, "checks_status": self.checks_status,
                "status": self.checks_status, "deprecated": {"status": DEPRECATED_STATUS},
                "paper_conditions": self.paper_conditions,
                "checked": self.checked, "scenarios": [sc.to_dict() for sc in self.scenarios],
                "relative_degree": (list(self.results["relative_degree"].degrees)
                                    if "relative_degree" in self.results else None),
                "not_stated": self.results.get("not_stated", []),
                "budget": self.budget.to_dict(), "products": self.products,
                "start": None if self.start is None else self.start.to_dict(),
                "coverage": None if self.coverage is None else self.coverage.to_dict(),
                "laws_that_apply": list(self.laws_that_apply)}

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
            rows.append((c.name, "-" if c.value is None else format_rate(c.value), c.threshold, c.status, c.where))
        widths = [max(len(r[i]) for r in rows) for i in range(5)]
        lines = ["  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        evidence = [f"  {c.name}: {c.evidence}" for c in self.checks]
        paper = self.paper_conditions
        cond = "pass" if paper["status"] == "pass" else f"{paper['status']} ({_paper_names(paper, self.checks)})"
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
        """rho(t) of (7) against 1 and, on a second Axes, the sampled map's rate over delay: the report's curves
        (``delay_curves``: at the worst parameter point the verdict names, whose largest rate is the verdict's, and at
        the nominal point when that differs).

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
        if len(axes) > 1:   # the report's curves: the rate over delay at the worst point, and the nominal one
            for curve in self.results.get("delay_curves") or ():
                axes[1].plot(curve.delays, curve.rates, curve.line_style, ms=3, label=curve.label)
            axes[1].axhline(1.0, color="k", lw=0.8, ls=":", label="1")
            axes[1].set_xlabel(r"true delay $\tau$ [s]")
            axes[1].set_ylabel("sampled-map radius")
            axes[1].legend(fontsize=8)
        return a.figure


def _paper_conditions(checks) -> dict:
    """The paper's rows summed up: "fail" when one fails, "pass" when every one passes, else "unknown" (a row
    undecided, such as (7) within the margin of 1); ``failing`` and ``undecided`` name them."""
    rows = [c for c in checks if c.kind in PAPER_KINDS]
    failing = [c.name for c in rows if c.status == "fail"]
    undecided = [c.name for c in rows if c.status not in ("pass", "fail")]
    status = "fail" if failing else ("pass" if rows and not undecided else "unknown")
    return {"status": status, "failing": failing, "undecided": undecided}


def _paper_names(paper: dict, checks) -> str:
    """The rows of ``paper_conditions`` that do not pass, in words: those that fail, then those undecided; a (7) row
    without a value is "not stated" (no gain L, or no x_d: the verdict says "(7) does not apply")."""
    unstated = {c.name for c in checks if c.kind == "(7)" and c.value is None}
    return ", ".join(paper["failing"] + [f"{name} {'not stated' if name in unstated else 'undecided'}"
                                         for name in paper["undecided"]])


def _status(ok: bool | None) -> str:
    return "unknown" if ok is None else ("pass" if ok else "fail")


def _below_one(value: float, margin: float) -> str:
    """A row's "< 1": pass at most 1 - ``margin`` (``Budget.certificate_margin``), fail from 1 + ``margin`` on, and
    within ``margin`` of 1 unknown: rounding cannot tell such a value from 1 on either side (for n > m the factor of
    (6) has an exact eigenvalue 1, its norm computed as 1 - eps or 1 + eps by the same plant on two machines), as a
    sampled map's rate within the margin of 1 neither converges nor diverges (``symilc.lifted.decision``)."""
    return "pass" if clears_margin(value, margin) else ("fail" if beyond_margin(value, margin) else "unknown")


def _near_one(value: float, margin: float) -> str:
    """The evidence's note on a value ``_below_one`` leaves unknown for its nearness to 1 (else "")."""
    return f"; within {margin:.2g} of 1: rounding cannot tell it from 1" if within_margin(value, margin) else ""


MODEL_LAW_NAMES = ("noilc", "newton", "gradient")
APPLYING_LAWS = "the model-based laws noilc (norm-optimal), newton (Gauss-Newton) and gradient"


def _relative_degree(problem, desired) -> RelativeDegree:
    """Each output's relative degree along x_d (at most 64 of its samples), else at x_1(0) on the sample grid."""
    if desired.x.size:
        pick = np.unique(np.linspace(0, desired.timepts.size - 1, 64).astype(int))
        return relative_degrees(problem, desired.timepts[pick], desired.x[pick], "x_d")
    pick = np.unique(np.linspace(0, problem.N, 64).astype(int))
    return relative_degrees(problem, problem.timepts[pick], problem.x0, "x_1(0)")


def _not_stated(problem, degree: RelativeDegree, desired) -> list[dict]:
    """The paper's conditions that cannot be stated for this plant and task (or only in part), and why."""
    out = []
    if problem.plant.discrete:
        why = ("a discrete-time plant: Assumptions 1-4, (7), (6) and r(w) are stated for x' = f + B u in continuous "
               "time; the sampled map and its certificate are the verdict")
        return [{"condition": c, "stated": "no", "why": why} for c in ("A1", "A2", "A3", "A4", "(7)", "(6)", "r(w)")]
    if desired is None or desired.x.size == 0:
        why = "no desired trajectory x_d with g(x_d, t) = y_d (r < n leaves a family, or none is realizable)"
        out += [{"condition": c, "stated": "no", "why": why} for c in ("A1", "A2", "A3", "A4", "(7)", "(6)")]
    if not degree.one:
        why = f"{degree.describe()}: g_x B is singular, and (7), (6) and r(w) presuppose relative degree one"
        out += [{"condition": c, "stated": "no", "why": why} for c in ("(7)", "(6)", "r(w)")]
    if problem.plant.state_dependent_B:
        why = "B depends on x: B_L, Itilde and g_x B are taken along x_d, not uniformly in x"
        out += [{"condition": c, "stated": "along x_d only", "why": why} for c in ("A3", "(7)", "(6)")]
    return out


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


def _a2_a4(problem, desired, scenarios, seed: int, dense: np.ndarray) -> tuple[list[Check], object]:
    """The rows of Assumptions 2-4: the bounds sampled at ``scenarios`` (the design, seeded by ``seed``), the A3
    checks also at ``dense`` (the dense parameter sample, (S, n_p): they are cheap per point)."""
    a3_points = np.vstack([scenarios, dense]) if dense.size else scenarios
    bounds = plant_bounds(problem, desired, scenarios=scenarios, seed=seed, a3_scenarios=a3_points)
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
        if b.edge is not None:
            read = ", ".join(f"{v:.3g}" for v in b.edge["values"][::4])
            tail = (f"; no global bound: grows without limit toward the edge of the plant's domain (not finite beyond "
                    f"x = {[round(v, 4) for v in b.edge['x']]}, x_tau = {[round(v, 4) for v in b.edge['x_tau']]} at "
                    f"t = {b.edge['t']:.4g}: {read} as the distance to it shrinks 16-fold each step; the paper's "
                    "theorem asks for one; information for the local verdict)")
        elif b.unbounded:
            tail = (f"; no global bound: grows with the tube, {growth} (the paper's theorem asks for one; "
                    "information for the local verdict)")
        else:
            tail = f"; no growth with the tube: {growth}" if growth else ""
        where = f"t = {b.where['t']:.4g}" if "t" in b.where else ""
        status = "unknown" if not finite else _status(not b.unbounded)
        checks.append(Check(f"{label} {name}", b.value if finite else None, "finite globally (paper)", status,
                            head + tail + skipped, where, kind=label, params=b.where.get("params")))
    over = (f", at {len(a3_points)} parameter points (the design and the {len(dense)}-point scrambled Sobol sample "
            "of the box)" if dense.size else "")
    checks.append(Check("A3 sigma_min(B)", bounds.sigma_min, "> 0", _status(bounds.sigma_min > 1e-10),
                        "smallest singular value of B(t) on a grid of 10 points per sample, every parameter scenario"
                        + over, f"t = {bounds.sigma_min_time:.4g}", kind="A3"))
    checks.append(Check("A3 Itilde constant", bounds.itilde_deviation, "max ||Itilde(t) - Itilde(0)|| = 0",
                        _status(bounds.itilde_deviation < 1e-8),
                        "Itilde(t) = B (B^T B)^{-1} B^T, the range projector of B(t)" + over,
                        f"t = {bounds.itilde_deviation_time:.4g}", kind="A3"))
    return checks, bounds


def _condition_checks(problem, gain, desired, norm, per_sample, margin: float, scenarios=None):
    """The rows of (7) and (6), worst over ``scenarios`` (None: the nominal point and the box's vertices); each passes
    at most 1 - ``margin`` (``_below_one``). (7) passes by its bound between the grid points and fails by its sup on
    the grid: a sup below 1 under a bound that is not is unknown (the bound is an upper estimate, no failure)."""
    rho = condition(problem, gain, desired=desired, norm=norm, per_sample=per_sample, scenarios=scenarios,
                    margin=margin)
    on_grid = _below_one(rho.sup, margin)
    status = "pass" if rho.satisfied else ("fail" if on_grid == "fail" else "unknown")
    undecided = ("" if status != "unknown" else _near_one(rho.sup, margin) or _near_one(rho.bound, margin) or
                 "; below 1 on the grid, not between its points: a finer grid (per_sample) decides")
    label = {2: "2-norm", 1: "1-norm", np.inf: "inf-norm"}[rho.norm]
    c7 = Check("(7) sup rho(t)", rho.sup, "< 1", status,
               f"{label}, {rho.timepts.size} points on [0, T]; bound between grid points {rho.bound:.4g} (from rho and rho' "
               f"at the grid points: a change of L, B or g narrower than the grid spacing is not seen); worst over "
               f"{len(rho.scenarios)} parameter scenario(s); rho(0) = {rho.rho[0]:.4g}{undecided}",
               f"t = {rho.argmax:.4g}" + (f", p = {rho.worst_scenario.tolist()}" if rho.worst_scenario.size else ""),
               kind="(7)", params=rho.worst_scenario.tolist() if rho.worst_scenario.size else None)
    init = initial_factor(problem, gain, desired=desired, norm=norm, scenarios=scenarios)
    note = ""
    if problem.plant.m < problem.plant.n:   # Itilde has rank m: I - Itilde L g_x keeps an eigenvalue 1
        gap = desired.x[0] - problem.x0
        off = float(np.linalg.norm(gap - init.itilde @ gap))
        note = (f"; m < n: law (6) moves x_k(0) only within range B(0), and x_d(0) - x_1(0) is "
                f"{'in it' if off <= 1e-9 * (1 + np.linalg.norm(gap)) else f'{off:.3g} away from it'}")
    c0 = Check("(6) initial-state factor", init.norm, "< 1", _below_one(init.norm, margin),
               f"||I - Itilde L(0) g_x(x_d(0), 0)|| (the theorem never states it); spectral radius "
               f"{init.spectral_radius:.4g} (law (6) alone converges iff < 1; for n > m its eigenvalue 1 is analysed "
               f"in the sampled map){note}{_near_one(init.norm, margin)}", "t = 0", kind="(6)")
    return [c7, c0], rho, init


def _frozen_values(problem, gain, desired, law, scenarios, known=None) -> tuple[object, np.ndarray]:
    """(the ``FrozenTimeFactor`` over ``scenarios``, (S,) the frozen-time row's value at each: sup |Q| r(w) with the
    law's Q, else sup r(w)) for a law with anticipation (``capabilities(law).anticipation``); ``known``: a factor
    computed before (the dense sample's), whose rows serve the scenarios it holds."""
    offers = capabilities(law)
    scenarios = np.atleast_2d(np.asarray(scenarios, dtype=float))
    have = {} if known is None else {tuple(p): i for i, p in enumerate(known.scenarios)}
    missing = [p for p in scenarios if tuple(p) not in have]
    frozen = (frozen_time_factor(problem, gain, desired=desired, delay_bounds=offers.anticipation, scenarios=missing)
              if missing else None)
    if have:
        new = {tuple(p): i for i, p in enumerate(missing)}
        rows = [known.by_scenario[have[tuple(p)]] if tuple(p) in have else frozen.by_scenario[new[tuple(p)]]
                for p in scenarios]
        frozen = frozen_from_rows(known.omegas, rows, scenarios, known.delay_bounds, known.sample_time)
    q = offers.q_filter
    return frozen, (frozen.sup_with_by_scenario(q) if q is not None else frozen.by_scenario.max(axis=1))


def _cheap_sample(problem, gain, desired, law, norm, per_sample: int, points: np.ndarray) -> tuple:
    """(the ``CheapSample`` of (7)'s sup rho, the initial-state factor (6) and, for a law with anticipation, the
    frozen-time row's value at each of ``points`` (S, n_p), the dense parameter sample (``symilc.parameter_sample``),
    the ``FrozenTimeFactor`` there or None); (None, None) without uncertain parameters."""
    bounds = problem.plant.param_bounds
    if bounds.shape[0] == 0:
        return None, None
    rho = condition(problem, gain, desired=desired, norm=norm, per_sample=per_sample, scenarios=points)
    init = initial_factor(problem, gain, desired=desired, norm=norm, scenarios=points)
    values = {"(7)": rho.by_scenario.max(axis=1), "(6)": init.by_scenario}
    frozen = None
    if capabilities(law).anticipation is not None:
        frozen, values["r(w)"] = _frozen_values(problem, gain, desired, law, points)
    return CheapSample(points, values, np.asarray(bounds, dtype=float)), frozen


def _frozen_check(problem, gain, desired, law, scenarios, margin: float, known=None) -> tuple[Check, object]:
    """r(w) and the Q-filter rule at every parameter scenario; the row names the worst one and passes at most
    1 - ``margin`` (``_below_one``; ``known``: as for ``_frozen_values``)."""
    frozen, values = _frozen_values(problem, gain, desired, law, scenarios, known)
    q = capabilities(law).q_filter
    worst = int(np.argmax(values))          # the scenario of the sup, named in the row (r: the worst at each w)
    cutoff = frozen.suggest_cutoff(target=1.0 - margin)   # a Q the row passes: sup |Q| r at most 1 - margin
    where_p = scenarios[worst].tolist()
    names = _param_text(problem, scenarios[worst])
    over = f"worst of {len(scenarios)} parameter scenario(s) at {names}; " if scenarios.shape[1] else ""
    suggestion = (f"suggested Q: Butterworth(4) forward-backward with cutoff below {cutoff:.3g} rad/s "
                  f"(sup |Q| r < 1 at every scenario)" if cutoff is not None else
                  "no low-pass Q can help: " + ("r(0) >= 1" if frozen.r[0] >= 1 else
                                                f"r(0) is 1 to within {margin:.2g}"))
    first = "never on the grid" if frozen.first_above_one is None else f"from w = {frozen.first_above_one:.3g} rad/s"
    if q is not None:   # the law's digital Q: its response is periodic in w, so only up to the Nyquist rate
        value = frozen.sup_with(q)
        return Check("frozen-time sup |Q| r(w)", value, "< 1", _below_one(value, margin),
                     f"{over}law's Q (cutoff {q.cutoff:g} rad/s) up to the Nyquist rate "
                     f"{np.pi / problem.sample_time:.4g} rad/s; r(w) > 1 {first}, peak {frozen.peak:.3g}; {suggestion}"
                     f"{_near_one(value, margin)}",
                     f"w in [0, {np.pi / problem.sample_time:.4g}] rad/s", kind="frozen",
                     params=where_p or None), frozen
    return Check("frozen-time sup r(w)", frozen.peak, "< 1", _below_one(frozen.peak, margin),
                 f"{over}r(w) > 1 {first}, peak at w = {frozen.peak_omega:.3g} rad/s (r(0) = {frozen.r[0]:.4g} is (7) "
                 f"on the sample grid); {suggestion}{_near_one(frozen.peak, margin)}", f"w = {frozen.peak_omega:.4g}",
                 kind="frozen",
                 params=where_p or None), frozen


def _param_text(problem, params) -> str:
    names = [q.name for q in problem.plant.parameters]
    return ", ".join(f"{nm} = {v:.4g}" for nm, v in zip(names, np.ravel(params), strict=True))


def _law(problem, gain, law, q_filter):
    """The law object to verify: the given object, or one of symilc's laws by name."""
    if law is not None and not isinstance(law, str):
        law_gain = capabilities(law).gain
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


def _law_update(problem, law, u, y, x0, delay: float, params=None):
    """``law.update`` after one trial (u, y, x0) of the loop at ``delay``, running the experiments of a law that
    measures its gradient by experiments of its own (``extra_trials``) on the same plant; None when one failed."""
    from symilc.simulation import simulate

    if not capabilities(law).extra_trials:
        return law.update(u, y, x0)
    runs = [simulate(problem, ue, x0=xe, delay=delay, disturbances=False, params=params)
            for ue, xe in law.experiment_inputs(u, y, x0)]
    if not all(r.success for r in runs):
        return None
    return law.update(u, y, x0, experiments=[r.y for r in runs])


def model_fixed_point(problem, law):
    """The point a law without a gain L (model-based, inverse-model, model-free; object or name) is verified along on
    a plant linear in the state (its sampled map is the same at every point) or in discrete time (x_d and (2) are
    continuous-time notions): the law's fixed point on the model (``fixed_point``); None for every other law and
    plant (x_d is sought). One decision for verify and the studies."""
    local = law is not None and not isinstance(law, str) and capabilities(law).local
    if not (local or law in MODEL_LAW_NAMES) or not (problem.plant.is_linear or problem.plant.discrete):
        return None
    return fixed_point(problem, delay=_design_delay(law))


def _design_delay(law) -> float | None:
    """The delay of a model-based law's design model (a ``DesignModel``), else None (the inverse-model and
    model-free laws, a law by name: the fixed point is then sought at the problem's delay)."""
    return law.delay if isinstance(law, DesignModel) else None


def _vertex_count(plant) -> int:
    """How many distinct vertices the parameter box has (1 without parameters)."""
    return int(np.prod([len(set(b)) for b in plant.param_bounds]))


def scenario_design(plant, max_vertices: int = Budget.max_vertices, seed: int = 0) -> tuple[np.ndarray, str]:
    """(S, n_p) parameter points to check and their description.

    At most ``max_vertices`` box vertices: the nominal point and every vertex. Beyond: the nominal point,
    each parameter alone at each bound, and a Latin hypercube of 2 n_p points (seeded); ``verify`` adds the
    stack-up corners and the worst-point search (``_scenario_grid``).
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
                            f"{samples} Latin-hypercube points (seed {seed}), then the stack-up corners and the worst-point "
                            "search")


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


def delay_grid(problem, budget: Budget) -> list[float]:
    """The delays the search starts from: tau1, tau2 and every multiple of ``sample_time / budget.tau_per_sample``
    between them, which holds the multiples of sample_time / 2 (the delay/sample resonances: where tau mod
    sample_time crosses a sample or a hold midpoint, the nodes the delayed input jumps reappear at) when
    ``tau_per_sample`` is even. Beyond ``budget.max_delays`` delays: tau1, tau2 and the resonances (an even choice of
    them when they alone are too many), an even grid filling the rest, ``max_delays`` in all."""
    tau1, tau2 = problem.delay_bounds
    if tau2 <= tau1:
        return [float(tau1)]

    def multiples(step):
        return [j * step for j in range(int(np.ceil(tau1 / step + 1e-9)), int(np.floor(tau2 / step - 1e-9)) + 1)]

    fine = sorted({float(tau1), float(tau2), *(round(t, 12) for t in multiples(problem.sample_time
                                                                                  / budget.tau_per_sample))})
    if len(fine) <= budget.max_delays:
        return fine
    chosen = sorted({float(tau1), float(tau2), *(round(t, 12) for t in multiples(problem.sample_time / 2))})
    if len(chosen) > budget.max_delays:   # more resonances than room: an even choice of them, the ends kept
        chosen = [chosen[i] for i in sorted(set(np.round(np.linspace(0, len(chosen) - 1,
                                                                     budget.max_delays)).astype(int)))]
    room = budget.max_delays - len(chosen)
    return sorted(set(chosen) | {float(t) for t in np.linspace(tau1, tau2, room + 2)[1:-1]})


def _law_jacobian(problem, law, desired, delay: float, method: str, budget: Budget) -> dict | None:
    """The law's Jacobians once, for the dense maps of an affine law (None: a program's depends on the plant it runs
    on, a law that measures its gradient by experiments has none of its own, and matrix-free maps need none)."""
    offers = capabilities(law)
    if offers.program or offers.extra_trials or uses_operator(problem, law, method, budget):
        return None
    near = resample(problem, desired, problem.timepts, delay)
    return law_jacobians(law, problem.input_samples(near.u, "u_d"), problem.reference_samples(), near.x[0])


def _points_looked_at(problem, design, maps, box, sample: CheapSample | None = None) -> np.ndarray:
    """Every parameter point the verdict looked at: the nominal point and the box's vertices (where (7) was
    always checked), the design, the search's points, the cells' grid and check points and the dense sample's
    points; (S, n_p)."""
    plant = problem.plant
    points = {tuple(float(v) for v in p) for p in parameter_scenarios(plant)}
    points |= {tuple(float(v) for v in p) for p in design}
    points |= {tuple(float(v) for v in pt) for _, pt in maps}
    if box is not None:
        points |= {tuple(float(v) for v in pt) for pt in box.points}
    if sample is not None:
        points |= {tuple(float(v) for v in pt) for pt in sample.points}
    return np.array(sorted(points), dtype=float).reshape(len(points), plant.param_bounds.shape[0])


def _scenario_grid(problem, law, desired, delays, refine: bool, design, search: bool, delay_tol: float,
                   budget: Budget, method: str = "auto", law_jac: dict | None = None,
                   sample: CheapSample | None = None):
    """Sampled maps on design x delays, delays refined (``refine``: the delays were not given) where neighbouring
    radii differ by > ``delay_tol``; then, with parameters, the worst-point search: the worst points of the cheap
    quantities on the dense parameter sample (``sample``, ``CheapSample.seeds``: ``budget.dense_seeds`` per
    quantity, half an axis-grid step apart) at the worst delay, an axis grid through the worst point, the stack-up
    corners (``search``: the design does not hold every vertex), a parabolic refinement from the best starts, and
    the delay grid again at the worst point found. Returns (maps, taus, stages)."""
    maps: dict[tuple[float, tuple], object] = {}
    points = [tuple(float(v) for v in p) for p in design]
    stages: list[str] = []

    def evaluate(taus, pts):
        for tau in taus:
            for pt in pts:
                if (tau, pt) not in maps:
                    maps[(tau, pt)] = _map_at(problem, law, desired, tau, np.array(pt), budget, law_jac, method)

    def rate(key) -> float:
        return np.nan_to_num(_radius(maps[key]), nan=-np.inf) if key in maps else -np.inf

    def worst_key():
        return max(maps, key=rate)

    def diverged() -> bool:   # a scenario shown to diverge decides the verdict: the search may stop
        return any(isinstance(m, SampledMap) and m.verdict.decision is Decision.DIVERGES for m in maps.values())

    taus = sorted(set(delays))
    evaluate(taus, points)
    stages.append(f"{len(points)} design point(s) x {len(taus)} delay(s)")
    tau1, tau2 = problem.delay_bounds
    min_gap = (tau2 - tau1) / 32
    cap = budget.clearly_divergent   # radii above it count as equal: no verdict can change there
    grid_size = len(taus)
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
    if len(taus) > grid_size:
        stages.append(f"{len(taus) - grid_size} delay(s) by bisection (neighbouring rates within {delay_tol:g})")
    if refine and not diverged():   # the delay grid of quarter samples and the half-sample resonances
        scale = max(abs(tau1), abs(tau2), problem.sample_time)
        extra = [t for t in delay_grid(problem, budget) if all(abs(t - s) > 1e-9 * scale for s in taus)]
        taus = sorted(taus + extra)
        worst_point = worst_key()[1]   # at the worst design point (the worst point found gets them all below)
        evaluate(taus, [worst_point])
        if extra:
            stages.append(f"{len(extra)} delay(s) of the sample-time grid (sample time / {budget.tau_per_sample}, "
                          "the half-sample resonances) at the worst design point")
    bounds = problem.plant.param_bounds
    if bounds.shape[0] == 0 or diverged():
        if diverged() and bounds.shape[0] and refine:
            stages.append("the search stopped: a scenario is shown to diverge")
        return maps, taus, stages
    lo, hi = bounds[:, 0], bounds[:, 1]
    seeds = [] if sample is None else sample.seeds(budget.dense_seeds, 0.5 / (budget.param_grid - 1))
    if seeds:   # where the cheap quantities are worst: the map is evaluated where the plant is worst
        count = len(maps)
        evaluate([worst_key()[0]], seeds)
        stages.append(f"{len(maps) - count} where {', '.join(sample.informative())} are worst on the "
                      f"{len(sample.points)}-point parameter sample (dense_points)")
        if diverged():
            stages.append("the search stopped: a scenario is shown to diverge")
            return maps, taus, stages
    count = len(maps)
    tau_w, pt_w = worst_key()
    axis = []
    for i in range(len(bounds)):   # an interior maximum along one parameter: a grid on each axis
        for value in np.linspace(lo[i], hi[i], budget.param_grid):
            cand = list(pt_w)
            cand[i] = float(value)
            axis.append(tuple(cand))
    evaluate([tau_w], axis)
    stages.append(f"{len(maps) - count} on a {budget.param_grid}-point grid along each parameter's axis through the "
                  f"worst point")
    if search and not diverged():   # the stack-up: corners where several parameters push the same way
        count = len(maps)
        evaluate([tau_w], _corners(bounds, maps, tau_w, rate, budget))
        stages.append(f"{len(maps) - count} stack-up corner(s)")
    count = len(maps)
    starts = sorted({pt for (tau, pt) in maps if tau == tau_w}, key=lambda pt: -rate((tau_w, pt)))[:3]
    for pt in starts if not diverged() else []:   # multi-start: coordinate-wise parabolas, the step halved
        step = (hi - lo) / (2 * (budget.param_grid - 1))
        for _ in range(budget.refine_steps):
            for i in range(len(bounds)):
                if step[i] <= 0:
                    continue
                trio = []
                for shift in (-step[i], 0.0, step[i]):
                    cand = list(pt)
                    cand[i] = float(np.clip(pt[i] + shift, lo[i], hi[i]))
                    trio.append(tuple(cand))
                evaluate([tau_w], trio)
                values = [rate((tau_w, c)) for c in trio]
                best = trio[int(np.argmax(values))]
                curv = values[0] - 2 * values[1] + values[2]
                if np.all(np.isfinite(values)) and curv < 0:   # the vertex of the parabola, within two steps
                    move = float(np.clip(0.5 * step[i] * (values[0] - values[2]) / curv, -2 * step[i], 2 * step[i]))
                    cand = list(pt)
                    cand[i] = float(np.clip(pt[i] + move, lo[i], hi[i]))
                    evaluate([tau_w], [tuple(cand)])
                    if rate((tau_w, tuple(cand))) > rate((tau_w, best)):
                        best = tuple(cand)
                pt = best
            step = step / 2
    if len(maps) > count:
        stages.append(f"{len(maps) - count} by a parabolic refinement (finite differences) from the {len(starts)} "
                      f"best point(s), {budget.refine_steps} rounds")
    count = len(maps)
    if not diverged():
        evaluate(taus, [worst_key()[1]])   # the worst point found, over the whole delay grid
    if len(maps) > count:
        stages.append(f"{len(maps) - count} for the worst point over the delay grid")
    if diverged():
        stages.append("the search stopped: a scenario is shown to diverge")
    return maps, taus, stages


def _corners(bounds, maps, tau, rate, budget: Budget) -> list[tuple]:
    """Box corners for the stack-up search: all of them up to ``budget.max_corners``; beyond, the corner each
    parameter's axis grid points to (its larger-rate bound), its opposite, their one-parameter flips and seeded
    random corners, ``budget.max_corners`` in all."""
    count = len(bounds)
    if 2 ** count <= budget.max_corners:
        return [tuple(float(bounds[i, b]) for i, b in enumerate(bits))
                for bits in np.ndindex(*(2,) * count)]
    toward = []
    for i in range(count):
        ends = [[pt for (t, pt) in maps if t == tau and pt[i] == bounds[i, b]] for b in (0, 1)]
        best = [max((rate((tau, pt)) for pt in e), default=-np.inf) for e in ends]
        toward.append(int(best[1] >= best[0]))
    bits = [toward, [1 - b for b in toward]]
    bits += [[1 - b if j == i else b for j, b in enumerate(toward)] for i in range(count)]
    rng = np.random.default_rng(budget.seed + 5)
    while len(bits) < budget.max_corners:
        bits.append(list(rng.integers(0, 2, count)))
    return [tuple(float(bounds[i, b]) for i, b in enumerate(row)) for row in bits[: budget.max_corners]]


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
        worst = replace(worst, full=replace(worst.full, first_k=first_contractive_power(Mk, budget.kmax,
                                                                                        budget.certificate_margin),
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
               f"x0 block I - Itilde L(0) g_x(x_d(0)): radius {format_rate(x0.spectral_radius)}")
    out = m.left_out(problem.plant.n, problem.plant.m)
    shown = ", ".join(out[:6]) + (f", ... ({len(out)} in all)" if len(out) > 6 else "")
    left = f"; left out (never reach the error): {shown}" if out else ""
    neutral = _neutral_text(m)

    def contracts(bound: float) -> bool:
        return clears_margin(bound, full.margin)

    goal = goal_text(full.margin, 1)
    worst_case = ("" if not m.by_norm else
                  f"< {goal}: ||e_k||_Qe decreases whatever lambda the program picks" if contracts(m.error_norm) else
                  f"not below {goal}: not certified")

    return Check(
        label, verdict.rate, "spectral radius < 1 (neutral modes split off)", status,
        f"{verdict.decision.value}: {verdict.evidence}; "
        f"{law.__class__.__name__} as it runs, linearized along {m.point} ({full.size} x {full.size}); u block: "
        f"radius {format_rate(a.spectral_radius)} ({a.radius_source}"
        + (f"; Gelfand estimate {format_rate(a.gelfand)}" if np.isfinite(a.gelfand) else "") + f"); {x0_text}; "
        f"coupling ||dx0'/du|| = {m.coupling:.2g}; {cert}; ||M||_2 = {format_rate(full.norm)} "
        f"({'monotonic' if full.monotone else 'not monotonic'} in the 2-norm){neutral}{left}"
        + ("" if m.error_norm is None or m.by_norm else f"; error map ||I - J K||_Qe = {format_rate(m.error_norm)} "
           f"({'monotonic' if contracts(m.error_norm) else 'not monotonic'} in ||e||_Qe"
           f"{'' if contracts(m.error_norm) else ': not below ' + goal_text(full.margin, 1)})")
        + (f"; worst case: the program's update is the weighted-sum law of some scenario weights lambda at every "
           f"e_k (KKT), so the certificate is sup over lambda of ||I - J K_lambda||_Qe = {format_rate(m.error_norm)} "
           f"({worst_case}"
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
        return head + (f", semisimple, but the affine term (the declared w, v and the initial error) pushes along it by "
                       f"{nm.drift:.3g} per iteration: drift, no fixed point")
    rest = nm.rest
    cert = rest.certificate().replace("M^", "R^") if rest.first_k is not None else "R not certified"
    seen = (f"seen by e with weight {nm.visibility:.2g} (e_inf depends on x_1(0) too)" if nm.visible else
            f"invisible in e (weight {nm.visibility:.2g})")
    text = (head + f", semisimple, {seen}: a family of fixed points; the other eigenvalues: radius "
            f"{format_rate(rest.spectral_radius)} ({cert})")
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
        out = _law_update(problem, law, u, trial.y, x0, tau)
        return None if out is None else np.concatenate([np.ravel(out[1]), np.ravel(out[0])])

    z_d = np.concatenate([x0_d, u_d.reshape(-1)])
    h = eps * max(1.0, float(np.max(np.abs(z_d))))
    keep = np.ones(z_d.size, bool) if reference is None else reference.keep
    proj, where = None, keep
    if reference is not None and reference.neutral is not None and reference.neutral.semisimple:
        # on the matrix-free path the x0 block's projector: M's left eigenvectors [y; 0] read x0 only, so removing
        # P00 d_x0 removes the neutral part
        proj, where = reference.neutral.projector, reference.neutral.coordinates
        where = keep if where is None else where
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


def run_from_start(problem, law, delay: float, params, reference: SampledMap, iterations: int,
                   budget: Budget) -> StartRun:
    """``StartRun`` of the loop from the problem's x_1(0), u_1 at ``delay``, ``params`` (the worst scenario), with
    ``reference`` the certified map there: each step d_k = z_{k+1} - z_k (z = (x_k(0), vec u_k)) is compared with
    the map's prediction M d_{k-1} (a worst-case law, ``reference.by_norm``: sup|e_{k+1}| / sup|e_k| with its
    bound ``reference.error_norm``); at most ``iterations`` trials."""
    from symilc.simulation import simulate

    p = None if params is None or np.size(params) == 0 else np.asarray(params, float)
    u, x0 = problem.u0.copy(), problem.x0.copy()
    ref = problem.reference_samples()
    keep = reference.keep
    z = np.concatenate([x0, u.reshape(-1)])
    scale = max(1.0, float(np.max(np.abs(z))))
    step, errors, mismatch, agree, entered = None, [], [], 0, None
    outcome, why = "undecided", ""
    for k in range(int(iterations)):
        trial = simulate(problem, u, x0=x0, delay=delay, disturbances=False, params=p)
        if not trial.success:
            outcome, why = "diverges", f"trial {k + 1} from the declared start failed: {trial.message}"
            break
        sup = float(np.max(np.abs(ref - trial.y)))
        errors.append(sup)
        if not np.isfinite(sup) or sup > budget.start_divergence * max(1.0, errors[0]):
            outcome, why = "diverges", (f"sup|e_{k + 1}| = {sup:.3g} exceeds {budget.start_divergence:g} x "
                                        f"max(1, sup|e_1|) = {budget.start_divergence * max(1.0, errors[0]):.3g}")
            break
        out = _law_update(problem, law, u, trial.y, x0, delay, p)
        if out is None:
            outcome, why = "diverges", f"an experiment of trial {k + 1} from the declared start failed"
            break
        un, xn = np.asarray(out[0], float).reshape(u.shape), np.asarray(out[1], float).reshape(-1)
        z_next = np.concatenate([xn, un.reshape(-1)])
        new = np.where(keep, z_next - z, 0.0)
        if step is not None and float(np.linalg.norm(step)) <= 1e-12 * scale:   # settled to rounding
            outcome, entered, why = "enters", k, f"the step vanished at trial {k}"
            break
        if step is not None and reference.by_norm:   # a worst-case law: its certificate bounds the error's decrease
            mismatch.append(max(0.0, errors[-1] / max(errors[-2], 1e-300) / reference.error_norm - 1.0))
            agree = agree + 1 if mismatch[-1] <= budget.start_tol else 0
        elif step is not None:
            before = float(np.linalg.norm(step))
            predicted = np.where(keep, reference.matrix.dot(step), 0.0)
            mismatch.append(float(np.linalg.norm(new - predicted)) / before)
            agree = agree + 1 if mismatch[-1] <= budget.start_tol else 0
        if step is not None and agree >= budget.start_window:
            entered = k + 2 - agree
            what = ("sup|e| decreases by at most the worst-case bound" if reference.by_norm else
                    "steps agree with the certified map's prediction M d")
            outcome, why = "enters", (f"from trial {entered} its {what} to {100 * max(mismatch[-agree:]):.2g}% "
                                      f"(<= {100 * budget.start_tol:g}%)")
            break
        step, z, u, x0 = new, z_next, un, xn
    else:
        why = (f"within {iterations} trials its steps never agreed with the certified map's prediction for "
               f"{budget.start_window} trials in a row (last disagreement "
               f"{100 * mismatch[-1]:.3g}%)" if mismatch else f"{iterations} trial(s) are too few to compare steps")
    return StartRun(float(delay), [] if p is None else p.tolist(), outcome, len(errors), entered, mismatch,
                    errors, why)


def _start_scenarios(maps, design) -> list:
    """The scenarios the run from the declared start is made at: the worst converging one (largest rate), then each
    design point (the nominal point and the vertices, or the design that stands for them) at its own worst
    converging delay; [(key, SampledMap)], the worst first, each scenario once."""
    ok = [(key, m) for key, m in maps.items() if isinstance(m, SampledMap) and m.verdict.converges]
    if not ok:
        return []
    order = [max(ok, key=lambda kv: kv[1].rate)]
    for pt in (tuple(float(v) for v in row) for row in np.atleast_2d(design)):
        at = [(key, m) for key, m in ok if key[1] == pt]
        if at:
            best = max(at, key=lambda kv: kv[1].rate)
            if all(best[0] != key for key, _ in order):
                order.append(best)
    return order


def _start_check(problem, law, maps, iterations: int, budget: Budget, design=()) -> tuple[Check, StartRun] | None:
    """The run from the declared start at the worst converging scenario and at each design point
    (``_start_scenarios``): a start that leaves the basin at one vertex only is seen there. The row reports the first
    run that does not enter the certified neighbourhood, else the worst scenario's; None when no map converges."""
    order = _start_scenarios(maps, design)
    if not order:
        return None
    runs = []
    for (tau, pt), m in order:
        runs.append(((tau, pt), run_from_start(problem, law, tau, np.array(pt), m, iterations, budget)))
        if runs[-1][1].outcome != "enters":
            break
    (tau, pt), run = runs[-1] if runs[-1][1].outcome != "enters" else runs[0]
    where = f"tau = {tau:.4g}" + (f", {_param_text(problem, pt)}" if pt else "")
    status = {"enters": "pass", "diverges": "fail", "undecided": "unknown"}[run.outcome]
    text = {"enters": "enters the certified neighbourhood", "diverges": "diverges",
            "undecided": "does not enter the certified neighbourhood"}[run.outcome]
    which = "the worst converging scenario" if (tau, pt) == order[0][0] else "the design point"
    others = ""
    if run.outcome == "enters" and len(runs) > 1:
        others = (f"; also at the {len(runs) - 1} other design point(s), each at its worst delay: every run enters "
                  f"(the latest at trial {max(r.entered for _, r in runs)})")
    elif run.outcome != "enters" and len(runs) > 1:
        others = f"; the {len(runs) - 1} run(s) before it, at the worst converging scenario and design points, enter"
    return Check("from the declared start", run.error_sup[-1] if run.error_sup else None,
                 "enters the certified neighbourhood", status,
                 f"the loop from the declared x_1(0), u_1 (no w, v) at {which} {where} "
                 f"{text}: {run.why}; sup|e| per trial {_fmt_set(run.error_sup[:6])}"
                 + ("..." if len(run.error_sup) > 6 else "") + others, where, kind="start", delay=tau,
                 params=list(pt) or None), run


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


@on_one_blas_thread
def verify(problem, gain=None, law=None, q_filter=None, delays=None, norm=2, per_sample: int = 10,
           desired=None, confirm: int = 300, delay_tol: float = 0.01, progress: bool | None = None,
           parameters=None, method: str = "auto", budget: Budget | None = None, start: int = 300) -> Verdict:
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
    start : int
        Maximum trials of the run from the declared x_1(0), u_1 at the worst converging scenario (``run_from_start``;
        0: not run, and the verdict says so). A run that diverges makes the verdict "converges near x_d, not from the
        declared start" (``converges`` False); one that does not enter the certified neighbourhood within ``start``
        trials leaves it uncertified (``converges`` None).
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
        The same for the same arguments, whatever ran before in the process, whether the compiled trials came from
        the compile cache or were just built, and whatever the machine's core count: every random start is seeded
        from ``budget.seed`` and the numerics run on one BLAS thread (``lifted.one_blas_thread``).
    """
    problem = check_problem(problem)
    check_choice(method, METHODS, "method")
    budget = as_budget(budget)
    given_points = _parameter_points(problem.plant, parameters)
    norm = parse_norm(norm)
    law_gain = None if law is None or isinstance(law, str) else capabilities(law).gain
    gain = law_gain if gain is None else gain
    if delays is not None:
        delays = [problem.check_delay(d, "delays") for d in np.atleast_1d(delays)]
    for name, value in (("confirm", confirm), ("start", start)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise SymilcValueError(name, f"is {value!r}", "give a number of iterations >= 0")
    start_trials = int(start)
    if not (isinstance(delay_tol, (int, float)) and delay_tol > 0):
        raise SymilcValueError("delay_tol", f"is {delay_tol!r}", "give a positive tolerance on neighbouring radii")
    without_gain = gain is None and problem.gain is None and (law is None or isinstance(law, str))
    # a law without L (model-based, inverse-model, model-free): (7) and (6) are conditions of the paper's law,
    # whatever gain the model file declares for it
    local = law is not None and not isinstance(law, str) and capabilities(law).local
    model_based = gain is None and local
    gain = None if without_gain or model_based else typed_gain(gain, problem)   # coerced here or at the CLI: once
    require_full_rank(problem)
    bar = progress_bar(5, "verify", progress)
    bar.set_postfix_str("x_d")
    gain_law = not (local or law in MODEL_LAW_NAMES)
    own = None if desired is not None else model_fixed_point(problem, law)
    if own is not None:
        desired = own
        why = ("the plant is linear in the state, so the model-based law's sampled map is the same at every point"
               if problem.plant.is_linear else "a discrete-time plant: x_d of (2) is a continuous-time notion")
        checks = [Check("A1 desired trajectory", None, "x_d on [0, T + tau2] with (2)", "unknown", f"not sought: {why}",
                        kind="A1")]
    elif problem.plant.discrete and gain_law:
        bar.close()
        results = {"not_stated": _not_stated(problem, None, None)}
        return Verdict(problem.name, [], "law (5)+(6) does not apply: it and its conditions are stated in continuous "
                       f"time (derivatives of the error at t + tau_j), and the plant is discrete-time; the laws that "
                       f"apply: {APPLYING_LAWS} (symilc verify MODEL --law noilc)", None, results,
                       checked="the plant's time base", laws_that_apply=MODEL_LAW_NAMES)
    else:
        desired = desired_trajectory(problem) if desired is None else desired
        checks = [_a1(problem, desired)]
    bar.update()
    bar.set_postfix_str("Assumptions 1-4")
    results = {"desired": desired}
    design, described = scenario_design(problem.plant, budget.max_vertices, budget.seed)
    if given_points is not None:
        design = np.unique(np.vstack([design, given_points]), axis=0)
        described += f"; plus {len(given_points)} given parameter point(s)"
    degree = _relative_degree(problem, desired)
    results["relative_degree"] = degree
    checks.append(Check("relative degree", max((d for d in degree.degrees if d is not None), default=None),
                        "1 (law (5)+(6): g_x B of full rank)" if gain_law else "any (a model-based law)",
                        _status(degree.one) if gain_law else "pass", degree.describe(), kind="relative degree"))
    if gain_law and not degree.one:
        bar.close()
        results["not_stated"] = _not_stated(problem, degree, desired)
        return Verdict(problem.name, checks, f"law (5)+(6) does not apply: {degree.describe()}, so g_x B has no "
                       f"full rank and the learning gain acts on no first derivative of the error; the laws that "
                       f"apply: {APPLYING_LAWS} (symilc verify MODEL --law noilc)", None, results,
                       checked="the relative degree", laws_that_apply=MODEL_LAW_NAMES)
    if desired.x.size == 0 and gain_law:
        bar.close()
        results["not_stated"] = _not_stated(problem, degree, desired)
        checks.append(Check("(7) sup rho(t)", None, "< 1", "unknown", "needs x_d on [0, T + tau2]", kind="(7)"))
        return Verdict(problem.name, checks, "cannot be certified: no desired trajectory x_d (Assumption 1 fails); "
                       f"the model-based laws need none: {APPLYING_LAWS}", None, results, checked="nothing: no x_d",
                       laws_that_apply=MODEL_LAW_NAMES)
    if desired.x.size == 0 or desired.method == "fixed point":   # a model-based law, along its model's fixed point
        bar.set_postfix_str("fixed point")
        law_obj = _law(problem, None, law, None)
        if desired.method != "fixed point":
            desired = fixed_point(problem, delay=_design_delay(law_obj))
        results["desired"], results["not_stated"] = desired, _not_stated(problem, degree, None)
        checks.append(Check("model fixed point", float(np.max(desired.residual)), "settled",
                            _status(desired.success), desired.message, kind="fixed point"))
        checks.append(Check("(7) sup rho(t)", None, "< 1", "unknown", "not applicable: the model-based law has no gain "
                            "L, and there is no x_d; (7) and (6) are conditions of the paper's law (5)+(6)", kind="(7)"))
        return _sampled_verdict(problem, law_obj, desired, checks, results, delays, design, described, confirm,
                                start_trials, delay_tol, method, bar, budget)
    results["not_stated"] = _not_stated(problem, degree, desired)
    dense = parameter_sample(problem.plant.param_bounds, budget.dense_points, budget.seed + 6)
    a24, results["bounds"] = _a2_a4(problem, desired, design, budget.seed, dense)
    checks += a24
    bar.update()
    if without_gain:
        bar.close()
        return _proposal(problem, checks, results, budget.certificate_margin)
    law_obj = _law(problem, gain, law, q_filter)
    paper = None
    if model_based:
        checks.append(Check("(7) sup rho(t)", None, "< 1", "unknown", "not applicable: the model-based law has no gain "
                            "L; (7) and (6) are conditions of the paper's law (5)+(6)", kind="(7)"))
    else:
        sample, sample_frozen = _cheap_sample(problem, gain, desired, law_obj, norm, per_sample, dense)

        def paper_rows(points) -> list[Check]:
            """(7), (6) and, for the anticipatory law (5), r(w) at every parameter point of the dense sample and
            every point the verdict looked at."""
            margin = budget.certificate_margin
            rows, results["condition"], results["initial"] = _condition_checks(problem, gain, desired, norm,
                                                                               per_sample, margin, points)
            if capabilities(law_obj).anticipation is not None:
                frozen, results["frozen"] = _frozen_check(problem, gain, desired, law_obj, points, margin,
                                                          sample_frozen)
                rows.append(frozen)
            if points.shape[1]:
                for row in rows:
                    row.evidence += (f"; at the {len(points)} parameter point(s): the {len(sample.points)} points of "
                                     "the scrambled Sobol sample of the box (dense_points; seed budget.seed + 6 = "
                                     f"{budget.seed + 6}) and every point the verdict looked at (the nominal point, "
                                     "the vertices, the design, the search's and the cells' points: "
                                     "coverage.conditions_at)")
            return rows

        paper = (len(checks), paper_rows, sample)
    bar.update()
    return _sampled_verdict(problem, law_obj, desired, checks, results, delays, design, described, confirm,
                            start_trials, delay_tol, method, bar, budget, paper)


def _sampled_verdict(problem, law_obj, desired, checks, results, delays, design, described, confirm, start_trials,
                     delay_tol, method, bar, budget, paper=None) -> Verdict:
    """The sampled maps over design x delays along ``desired``, the certificate over cells of the box (when every
    map converges and the delays were not given), the rows of (7), (6), r(w) at every parameter point looked at
    (``paper``: (where in ``checks``, the function that makes them), None for a law without L), the confirmation
    run, the run from the declared start (``start_trials`` trials at most; 0: none) and the overall verdict."""
    bar.set_postfix_str("sampled maps")
    tau1, tau2 = problem.delay_bounds
    start = delays if delays is not None else [tau1, 0.5 * (tau1 + tau2), tau2]
    refine = delays is None
    dT = problem.sample_time
    every = [d * dT for d in range(round(tau1 / dT), round(tau2 / dT) + 1)]
    if problem.plant.discrete and delays is None and len(every) <= budget.max_delays:
        start, refine = every, False   # a discrete-time plant: every whole-sample delay of the bounds
    search = len(design) > 1 and _vertex_count(problem.plant) > budget.max_vertices
    law_jac = _law_jacobian(problem, law_obj, desired, start[0], method, budget)
    sample = None if paper is None else paper[2]
    maps, taus, stages = _scenario_grid(problem, law_obj, desired, start, refine, design, search, delay_tol,
                                        budget, method, law_jac, sample)
    box = None
    if delays is None and _converges(maps) is True:   # every map converges: try to certify the whole box
        bar.set_postfix_str("cells")
        box = box_certificate(problem, law_obj, desired, budget, law_jac, known=maps, compiled=taus,
                              probes=None if sample is None else sample.ranked())
        if box.divergent:   # a cell's centre diverges: a scenario of the box, counted as the search's are
            maps.update(box.divergent)
            stages.append(f"{len(box.divergent)} at the centre of a cell of the box, shown to diverge")
    results["box"] = box
    conditions_at = _points_looked_at(problem, design, maps, box, sample)
    if paper is not None:
        at, make, _ = paper
        checks[at:at] = make(conditions_at)
    maps = _first_power_of_worst(maps, budget)
    results["sampled_maps"] = maps
    nominal = tuple(float(v) for v in problem.plant.nominal_params)
    results["sampled"] = {tau: m for (tau, pt), m in maps.items() if pt == nominal and isinstance(m, SampledMap)}
    computed = [(key, m) for key, m in maps.items() if isinstance(m, SampledMap)]
    top = worst_scenario(computed, lambda kv: np.nan_to_num(kv[1].rate, nan=-np.inf), lambda kv: kv[0]) if computed \
        else None
    kind = "given" if delays is not None else ("certified" if box is not None and box.certified else "searched")
    coverage = Coverage(kind, len(maps), None if top is None else (top[0][0], list(top[0][1]), float(top[1].rate)),
                        tuple(stages), box, tuple(tuple(float(v) for v in pt) for pt in conditions_at)
                        if paper is not None else ())
    results["coverage"] = coverage
    results["delay_curves"] = delay_curves(problem, maps, None if top is None else top[0])
    design_points = {tuple(float(v) for v in p) for p in design}
    shown = {key for key, m in maps.items() if key[1] in design_points or not isinstance(m, SampledMap)
             or not m.verdict.converges} | ({top[0]} if top is not None else set())
    rows = [_sampled_row(problem, law_obj, key, m) for key, m in sorted(maps.items()) if key in shown]
    checks += rows
    scenarios = [_scenario(tau, pt, m) for (tau, pt), m in sorted(maps.items())]
    refined = (" (every whole-sample delay)" if delays is None and not refine else
               f" (tau1, mid, tau2 refined by bisection until neighbouring radii differ by < {delay_tol:g}, then, "
               f"unless a scenario diverges, the multiples of sample time / {budget.tau_per_sample}, which hold the "
               "half-sample resonances)" if delays is None else " (as given)")
    extra = len({pt for _, pt in maps}) - len(design)
    checked = (("" if not design.shape[1] else described + (f" (+{extra} from the search)" if extra > 0 else "")
                + " x ") + f"tau in {_fmt_set(taus)}{refined}; {coverage.describe()}")
    bar.update()
    bar.set_postfix_str("confirmation")
    if confirm:
        key = (problem.delay, nominal)
        ref = maps.get(key) or _map_at(problem, law_obj, desired, problem.delay, np.array(nominal), budget,
                                       method=method)
        checks.append(_confirm(problem, law_obj, confirm, desired, ref if isinstance(ref, SampledMap) else None,
                               budget.confirm_tol))
    converges = _converges(maps)
    start_run = None
    if start_trials and converges is True:
        found = _start_check(problem, law_obj, maps, start_trials, budget, design)
        if found is not None:
            checks.append(found[0])
            start_run = results["start"] = found[1]
    bar.update()
    bar.close()
    around = "the model's own fixed point (no x_d)" if desired.method == "fixed point" else "x_d"
    verdict = _overall(problem, checks, converges, rows, maps, around)
    if start_run is not None and start_run.outcome == "enters":
        verdict += f"; from the declared start: enters the certified neighbourhood at trial {start_run.entered}"
    elif start_run is not None:
        verdict = (f"converges near {around}, not from the declared start: the loop from x_1(0), u_1 "
                   f"{'diverges' if start_run.outcome == 'diverges' else 'does not enter the certified neighbourhood'}"
                   f" at {checks[-1].where} ({start_run.why}); near {around}: {verdict}")
        converges = False if start_run.outcome == "diverges" else None
    elif converges is True:
        verdict += "; from the declared start: not run (start = 0)"
    return Verdict(problem.name, checks, verdict, converges, results, scenarios, checked, budget, start_run, coverage)


def _proposal(problem, checks, results, margin: float) -> Verdict:
    """No gain anywhere: the gain ``symilc.synthesize`` would propose (constant L, parameter vertices), its row passing
    at most 1 - ``margin`` (``_below_one``)."""
    from symilc.synthesis import synthesize

    design = synthesize(problem, margin=margin)
    results["proposal"] = design
    results["more_inputs"] = problem.plant.m > problem.plant.r   # no L of any structure meets (7) then
    if design.success:
        best = (f"symilc synthesize (constant L, nominal and vertex parameters) "
                f"{'proposes' if design.meets else 'finds at best'} L = "
                f"{np.round(design.gain.evaluate([0.0])[0], 4).tolist()} with sup rho = {format_rate(design.rho)}, "
                f"rho_0 = {design.rho0:.4g}")
        row = Check("proposed gain", design.rho, "rho* < 1", _below_one(design.rho, margin),
                    f"{best}; save it with `symilc synthesize MODEL -o gain.json` and verify with --gain" if design.meets
                    else f"{best}, which does not meet (7) (rho* at most 1 - {margin:.2g}): no gain is proposed"
                    + ("; with more inputs than outputs no L of any structure meets it" if results["more_inputs"]
                       else ""), kind="gain")
    else:
        row = Check("proposed gain", None, "rho* < 1", "unknown", f"synthesize found none: {design.message}",
                    kind="gain")
    checks.append(row)
    proposed = ("a gain is proposed" if design.meets else
                "no constant L meets (7)" + (": with more inputs than outputs no L of any structure does"
                                             if results["more_inputs"] else ""))
    return Verdict(problem.name, checks, "cannot be certified: no learning gain (the model proposes none and none "
                   f"was given); Assumptions 1-4 were checked and {proposed}", None, results,
                   checked="Assumptions 1-4 only (no gain)")


def _scenario(tau, pt, m) -> Scenario:
    if not isinstance(m, SampledMap):
        return Scenario(tau, list(pt), None, Decision.UNKNOWN.value)
    v = m.verdict
    return Scenario(tau, list(pt), v.rate, v.decision.value, v, dict(m.products), m.limit_hit)


def _converges(maps) -> bool | None:
    """True when every map converges, False when one diverges, else None (nothing computed counts as None)."""
    verdicts = [m.verdict if isinstance(m, SampledMap) else None for m in maps.values()]
    if not verdicts:
        return None
    if any(v is not None and v.decision is Decision.DIVERGES for v in verdicts):
        return False
    return True if all(v is not None and v.converges for v in verdicts) else None


TIE = 1e-6   # rates this close (relative) name the same worst scenario: the verdict shows 4 digits, and rates that
             # differ further down (the map's slight dependence on tau mod dT, how each radius was computed) would
             # name a scenario no digit on the page sets apart


def worst_scenario(items, value, scenario, rel: float = TIE):
    """The worst of ``items``: the first, in scenario order (``scenario(item)`` = (delay, parameters)), whose ``value``
    is within ``rel`` (relative) of the largest. The verdict's worst and the search's worst (``Coverage``) are both
    named here, so the two lines of one verify name the same scenario."""
    ordered = sorted(items, key=lambda item: _scenario_order(scenario(item)))
    values = [value(item) for item in ordered]
    top = max(values)
    if not np.isfinite(top):
        return ordered[values.index(top)]
    return next(item for item, v in zip(ordered, values, strict=True) if v >= top - rel * abs(top))


def _scenario_order(scenario) -> tuple:
    delay, params = scenario
    return (np.inf if delay is None else float(delay), tuple(float(v) for v in (params or ())))


def _row_scenario(c) -> tuple:
    return c.delay, c.params


def _overall(problem, checks, converges, rows, maps, around: str = "x_d") -> str:
    c7 = next(c for c in checks if c.kind == "(7)")
    on7 = (f"(7) {'holds' if c7.status == 'pass' else 'fails' if c7.status == 'fail' else 'is undecided'} "
           f"(sup rho = {c7.value:.3g})" if c7.value is not None else "(7) does not apply (no gain L)")
    paper = _paper_conditions(checks)
    cond = ("the paper's conditions hold" if paper["status"] == "pass" else
            "paper's conditions not met: " + _paper_names(paper, checks))
    decided = [c for c in rows if c.value is not None]

    def map_of(c):
        return maps.get((c.delay, tuple(c.params or [])))

    def place(c):
        m = map_of(c)
        if isinstance(m, SampledMap) and m.radius_estimated:
            return c.where + f" (power-iteration estimate {format_rate(c.value)}; {m.full.radius.note})"
        return c.where + f" (rate {format_rate(c.value)})"

    if converges is True:
        worst = worst_scenario(decided, lambda c: c.value, _row_scenario)
        family = [m for m in maps.values() if m.verdict.decision is Decision.FIXED_POINT_FAMILY]
        head = f"converges locally around {around} at every one of the {len(maps)} checked scenarios"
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
        # the kind of certificate; each bound, with the margin it clears (Budget.certificate_margin), is in the rows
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
        worst = worst_scenario(bad, lambda c: np.nan_to_num(c.value if c.value is not None else np.nan, nan=np.inf),
                               _row_scenario)
        others = f"{len(bad)} of {len(maps)} checked scenarios fail"
        ok = [c for c in rows if c.status == "pass"]
        nominal_ok = any(c.params is None or np.allclose(c.params, problem.plant.nominal_params) for c in ok)
        note = "; the nominal plant converges" if nominal_ok and problem.plant.parameters else ""
        value = "-" if worst.value is None else format_rate(worst.value)
        return (f"does not converge: the sampled law diverges at {worst.where} (rate {value}); {others}{note}; "
                + (f"although {on7}" if c7.status == "pass" else on7) + f"; {cond}")
    top = worst_scenario(decided, lambda c: c.value, _row_scenario) if decided else None
    top_map = None if top is None else map_of(top)
    what = ("power-iteration estimate of the radius" if isinstance(top_map, SampledMap) and top_map.radius_estimated
            else "rate")
    why = ("no sampled map could be computed" if not decided else
           f"the largest {what} is {format_rate(top.value)} but not every scenario is certified")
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
