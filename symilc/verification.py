"""``symilc.verify(problem, gain)``: Assumptions 1-4, condition (7), the initial-state condition and
the sampled learning map, as a ``Verdict`` with one row per check.

The overall verdict never says "converges" on (7) alone: the proof of the theorem drops the
higher-order terms of its Taylor step (11), so only the sampled trial-to-trial map (linearized
along x_d, u_d for the true delay at tau1, mid and tau2, certified by some ||M^k||_2 < 1) can say
that the law as it runs converges, and then only locally around x_d.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from symilc.bounds import plant_bounds
from symilc.condition import condition, frozen_time_factor, initial_factor, parse_norm
from symilc.desired import desired_trajectory, resample
from symilc.errors import SymilcValueError, check_choice
from symilc.gain import as_gain
from symilc.laws import LearningLaw, make_law
from symilc.learning import learn
from symilc.lifted import sampled_map
from symilc.problem import check_problem

STATUSES = ("pass", "fail", "unknown")


@dataclass
class Check:
    """One row: ``status`` is pass | fail | unknown; ``value`` is compared with ``threshold``."""

    name: str
    value: float | None
    threshold: str
    status: str
    evidence: str
    where: str = ""

    def __post_init__(self):
        check_choice(self.status, STATUSES, "status")
        if self.value is not None:
            self.value = float(self.value)


@dataclass
class Verdict:
    """All checks and the overall verdict; ``converges`` is True/False only when the sampled map decides it."""

    problem: str
    checks: list[Check]
    verdict: str
    converges: bool | None
    results: dict = field(default_factory=dict, repr=False)

    @property
    def status(self) -> str:
        states = {c.status for c in self.checks}
        return "fail" if "fail" in states else ("pass" if states == {"pass"} else "unknown")

    @property
    def exit_code(self) -> int:
        """0 when every check passes, 1 otherwise (a failed or undecided check)."""
        return 0 if self.status == "pass" else 1

    def __getitem__(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self) -> dict:
        return {"problem": self.problem, "checks": [asdict(c) for c in self.checks], "verdict": self.verdict,
                "status": self.status, "converges": self.converges}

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
        return "\n".join([f"symilc verify: {self.problem}", *lines, "", "evidence:", *evidence, "",
                          f"verdict: {self.verdict}"])

    def __str__(self) -> str:
        return self.table()


def _status(ok: bool | None) -> str:
    return "unknown" if ok is None else ("pass" if ok else "fail")


def _a1(problem, desired) -> Check:
    end = problem.horizon + problem.delay_bounds[1]
    if desired.x.size == 0:
        return Check("A1 desired trajectory", None, "x_d on [0, T + tau2] with (2)", "fail", desired.message)
    worst = float(np.max(desired.residual))
    covers = desired.timepts[0] <= 1e-12 and desired.timepts[-1] >= end - 1e-12
    size = float(np.max(np.abs(desired.x)))
    gap = float(np.linalg.norm(desired.x[0] - problem.x0))
    evidence = (f"{desired.method} x_d, max |x_d| = {size:.3g}, ||x_d(0) - x_1(0)|| = {gap:.3g}; "
                f"{desired.message}")
    return Check("A1 desired trajectory", worst, "||(I - Itilde)(x_d' - f)|| = 0", _status(desired.success and covers),
                 evidence, f"t = {desired.timepts[int(np.argmax(desired.residual))]:.4g}")


def _a2_a4(problem, desired) -> tuple[list[Check], object]:
    bounds = plant_bounds(problem, desired)
    checks = []
    for name, label in (("b_f", "A2"), ("b_B", "A2"), ("b_gx", "A2"), ("k_f1", "A2"), ("k_f2", "A2"), ("k_g", "A2"),
                        ("k_gx", "A2"), ("k_gt", "A2"), ("b_w", "A4"), ("b_v", "A4")):
        b = bounds[name]
        growth = ", ".join(f"{v:.3g} (radius {r:.3g})" for r, v in b.growth.items())
        evidence = (f"{b.meaning} on the {bounds.domain} (an estimate from below)"
                    + (f"; grows with the tube: {growth}: no global bound exists" if b.unbounded else
                       (f"; no growth with the tube: {growth}" if growth else "")))
        where = f"t = {b.where['t']:.4g}" if "t" in b.where else ""
        checks.append(Check(f"{label} {name}", b.value, "finite globally", _status(not b.unbounded), evidence, where))
    checks.append(Check("A3 sigma_min(B)", bounds.sigma_min, "> 0", _status(bounds.sigma_min > 1e-10),
                        "smallest singular value of B(t) on a grid of 10 points per sample, every parameter scenario",
                        f"t = {bounds.sigma_min_time:.4g}"))
    checks.append(Check("A3 Itilde constant", bounds.itilde_deviation, "max ||Itilde(t) - Itilde(0)|| = 0",
                        _status(bounds.itilde_deviation < 1e-8),
                        "Itilde(t) = B (B^T B)^{-1} B^T, the range projector of B(t)",
                        f"t = {bounds.itilde_deviation_time:.4g}"))
    return checks, bounds


def _condition_checks(problem, gain, desired, norm, per_sample):
    rho = condition(problem, gain, desired=desired, norm=norm, per_sample=per_sample)
    if rho.bound < 1:
        status = "pass"
    elif rho.sup >= 1:
        status = "fail"
    else:
        status = "unknown"
    kind = {2: "2-norm", 1: "1-norm", np.inf: "inf-norm"}[rho.norm]
    c7 = Check("(7) sup rho(t)", rho.sup, "< 1", status,
               f"{kind}, {rho.timepts.size} points on [0, T]; bound between grid points {rho.bound:.4g}; worst over "
               f"{len(rho.scenarios)} parameter scenario(s); rho(0) = {rho.rho[0]:.4g}",
               f"t = {rho.argmax:.4g}" + (f", p = {rho.worst_scenario.tolist()}" if rho.worst_scenario.size else ""))
    init = initial_factor(problem, gain, desired=desired, norm=norm)
    note = ""
    if problem.plant.m < problem.plant.n:   # Itilde has rank m: I - Itilde L g_x keeps an eigenvalue 1
        gap = desired.x[0] - problem.x0
        off = float(np.linalg.norm(gap - init.itilde @ gap))
        note = (f"; m < n: law (6) moves x_k(0) only within range B(0), and x_d(0) - x_1(0) is "
                f"{'in it' if off <= 1e-9 * (1 + np.linalg.norm(gap)) else f'{off:.3g} away from it'}")
    c0 = Check("(6) initial-state factor", init.norm, "< 1", _status(init.norm < 1),
               f"||I - Itilde L(0) g_x(x_d(0), 0)|| (the theorem never states it); spectral radius "
               f"{init.spectral_radius:.4g} (law (6) converges iff < 1){note}", "t = 0")
    return [c7, c0], rho, init


def _frozen_check(problem, gain, desired, law) -> tuple[Check, object]:
    shifts = tuple(getattr(law, "shifts", problem.delay_bounds))
    frozen = frozen_time_factor(problem, gain, desired=desired, delay_bounds=shifts if len(shifts) == 2 else None)
    q = getattr(law, "q_filter", None)
    cutoff = frozen.suggest_cutoff()
    suggestion = (f"suggested Q: Butterworth(4) forward-backward with cutoff below {cutoff:.3g} rad/s "
                  f"(sup |Q| r < 1)" if cutoff is not None else "no low-pass Q can help: r(0) >= 1")
    first = "never on the grid" if frozen.first_above_one is None else f"from w = {frozen.first_above_one:.3g} rad/s"
    if q is not None:   # the law's digital Q: its response is periodic in w, so only up to the Nyquist rate
        value = frozen.filtered_sup(q.cutoff, q.order)
        return Check("frozen-time sup |Q| r(w)", value, "< 1", _status(value < 1),
                     f"law's Q (cutoff {q.cutoff:g} rad/s) up to the Nyquist rate {np.pi / problem.sample_time:.4g} "
                     f"rad/s; r(w) > 1 {first}, peak {frozen.peak:.3g}; {suggestion}",
                     f"w in [0, {np.pi / problem.sample_time:.4g}] rad/s"), frozen
    return Check("frozen-time sup r(w)", frozen.peak, "< 1", _status(frozen.peak < 1),
                 f"r(w) > 1 {first}, peak at w = {frozen.peak_omega:.3g} rad/s (r(0) = {frozen.r[0]:.4g} is (7) "
                 f"on the sample grid); {suggestion}", f"w = {frozen.peak_omega:.4g}"), frozen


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


def _sampled_checks(problem, law, desired_fn, delays):
    checks, maps = [], {}
    for tau in delays:
        try:
            analysis = sampled_map(problem, law, tau, desired_fn(tau))
        except SymilcValueError as exc:   # a perturbed trial along x_d failed: no linearization there
            checks.append(Check(f"sampled map, tau = {tau:.4g}", None, "spectral radius < 1", "unknown",
                                f"not computed: {exc}", f"tau = {tau:.4g}"))
            continue
        maps[tau] = analysis
        a, x0, full = analysis.u_analysis, analysis.x0_analysis, analysis.full
        radius = full.spectral_radius
        if full.first_k is not None:
            status = "pass"
        elif radius >= 1 and (full.radius_source == "diagonal blocks" or full.gelfand >= 1):
            status = "fail"
        else:
            status = "unknown"
        cert = (f"||M^k||_2 < 1 from k = {full.first_k}" if full.first_k is not None else
                "no k <= 2000 with ||M^k||_2 < 1")
        x0_text = ("x0 fixed (reset)" if x0 is None else
                   f"x0 block I - Itilde L(0) g_x(x_d(0)): radius {x0.spectral_radius:.4g}")
        out = analysis.left_out(problem.plant.n, problem.plant.m)
        shown = ", ".join(out[:6]) + (f", ... ({len(out)} in all)" if len(out) > 6 else "")
        left = f"; left out (never reach the error): {shown}" if out else ""
        checks.append(Check(
            f"sampled map, tau = {tau:.4g}", radius, "spectral radius < 1", status,
            f"{law.__class__.__name__} as it runs, linearized along x_d, u_d at the nominal parameters "
            f"({full.size} x {full.size}); u block: "
            f"radius {a.spectral_radius:.4g} ({a.radius_source}; Gelfand estimate {a.gelfand:.4g})"
            f"; {x0_text}; coupling ||dx0'/du|| = {analysis.coupling:.2g}; {cert}; ||M||_2 = "
            f"{full.norm:.4g} ({'monotonic' if full.monotone else 'not monotonic'} in the 2-norm){left}"
            + ("" if analysis.error_norm is None else f"; error map ||I - J K||_Qe = {analysis.error_norm:.4g} "
               f"({'monotonic' if analysis.error_norm < 1 else 'not monotonic'} in ||e||_Qe)"),
            f"tau = {tau:.4g}"))
    return checks, maps


def verify(problem, gain=None, law=None, q_filter=None, delays=None, norm=2, per_sample: int = 10,
           desired=None, confirm: int = 30) -> Verdict:
    """Check ``problem`` with learning gain ``gain`` (default: the model's) and report a ``Verdict``.

    ``law``: a law object or "paper" (default) | "d" | "p" for the sampled-map check, with ``q_filter``
    (a cutoff in rad/s or a QFilter). ``delays``: true delays for the sampled map (default tau1,
    (tau1 + tau2)/2, tau2). ``confirm``: iterations of the confirmation learning run near x_d (0: none;
    only for symilc's own laws). ``norm``: of (7) and (6), 2 (default), 1 or inf.
    """
    problem = check_problem(problem)
    norm = parse_norm(norm)
    if gain is None and law is not None and not isinstance(law, str) and getattr(law, "gain", None) is not None:
        gain = law.gain
    gain = as_gain(gain, problem)
    if delays is None:
        tau1, tau2 = problem.delay_bounds
        delays = sorted({tau1, 0.5 * (tau1 + tau2), tau2})
    delays = [problem.check_delay(d, "delays") for d in np.atleast_1d(delays)]
    if isinstance(confirm, bool) or not isinstance(confirm, (int, np.integer)) or confirm < 0:
        raise SymilcValueError("confirm", f"is {confirm!r}", "give a number of iterations >= 0")
    desired = desired_trajectory(problem) if desired is None else desired
    results = {"desired": desired}
    checks = [_a1(problem, desired)]
    if desired.x.size == 0:
        checks.append(Check("(7) sup rho(t)", None, "< 1", "unknown", "needs x_d on [0, T + tau2]"))
        return Verdict(problem.name, checks, "convergence unknown: no desired trajectory x_d (Assumption 1 fails)",
                       None, results)
    a24, results["bounds"] = _a2_a4(problem, desired)
    checks += a24
    c, results["condition"], results["initial"] = _condition_checks(problem, gain, desired, norm, per_sample)
    checks += c
    law_obj = _law(problem, gain, law, q_filter)
    if getattr(law_obj, "kind", "paper") == "paper":   # r(w) is a property of the anticipatory law (5)
        frozen, results["frozen"] = _frozen_check(problem, gain, desired, law_obj)
        checks.append(frozen)
    sampled_rows, results["sampled"] = _sampled_checks(
        problem, law_obj, lambda tau: resample(problem, desired, problem.timepts, tau), delays)
    checks += sampled_rows
    if confirm and isinstance(law_obj, LearningLaw):  # a law of the user's own cannot be run by learn()
        checks.append(_confirm(problem, law_obj, confirm, results, desired, sampled_rows))
    return Verdict(problem.name, checks, _overall(checks), _converges(checks), results)


def _confirm(problem, law, iterations, results, desired, sampled_rows) -> Check:
    """A short learning run near x_d: from u_d plus a small seeded perturbation and x_d(0), without w, v.

    ||u_{k+1} - u_k|| contracts at the sampled map's spectral radius whatever the law's fixed point
    (a Q-filter moves it off u_d), so its measured rate per iteration confirms or refutes the map.
    """
    tau = problem.delay
    near = resample(problem, desired, problem.timepts, tau)
    u0 = near.u + 1e-3 * np.random.default_rng(0).standard_normal(near.u.shape)
    start = problem.replace(delay=tau, x0=near.x[0], u0=u0)
    run = learn(start, law, iterations=iterations, disturbances=False, progress=False)
    results["confirmation"] = run
    steps = np.max(np.abs(np.diff(run.u, axis=0)), axis=(1, 2))     # ||u_{k+1} - u_k||_inf
    steps = steps[np.isfinite(steps) & (steps > 0)]
    half = steps.size // 2
    rate = float((steps[-1] / steps[half]) ** (1.0 / (steps.size - 1 - half))) if steps.size - 1 > half else None
    sampled = [c for c in sampled_rows if c.value is not None]
    predicted = (min(sampled, key=lambda c: abs(float(c.where.split("=")[1]) - tau)).value if sampled else None)
    if rate is None:
        status, what = "fail", "too few finite iterations to measure a rate"
    else:
        status = "pass" if run.success and rate < 1 else "fail"
        what = f"||u_(k+1) - u_k|| changes by a factor {rate:.4g} per iteration"
    told = "" if predicted is None else f" (sampled map predicts {predicted:.4g})"
    return Check("confirmation run", rate, "rate < 1", status,
                 f"{iterations} iterations at tau = {tau:.4g} from u_d + 1e-3 noise and x_d(0), without w, v: "
                 f"{what}{told}; {run.message}", f"tau = {tau:.4g}")


def _converges(checks) -> bool | None:
    rows = [c for c in checks if c.name.startswith("sampled map")]
    if not rows or any(c.status == "unknown" for c in rows):
        return False if any(c.status == "fail" for c in rows) else None
    return all(c.status == "pass" for c in rows)


def _overall(checks) -> str:
    rows = [c for c in checks if c.name.startswith("sampled map")]
    c7 = next(c for c in checks if c.name == "(7) sup rho(t)")
    on7 = f"(7) {'holds' if c7.status == 'pass' else 'fails' if c7.status == 'fail' else 'is undecided'} " \
          f"(sup rho = {c7.value:.3g})"
    failed_assumptions = [c.name for c in checks if c.status == "fail" and c.name.startswith("A")]
    assumptions = ("; assumptions not met: " + ", ".join(failed_assumptions)) if failed_assumptions else ""
    conv = _converges(checks)
    if conv is True:
        worst = max(c.value for c in rows)
        confirm = next((c for c in checks if c.name == "confirmation run"), None)
        tail = "" if confirm is None else f"; confirmation run: {confirm.status}"
        return (f"the sampled law converges locally around x_d for every checked delay (spectral radius <= "
                f"{worst:.3g}, certified by ||M^k||_2 < 1); {on7}{assumptions}{tail}")
    if conv is False:
        worst = max(c.value for c in rows if c.value is not None)
        return (f"the sampled law diverges: its trial-to-trial map has spectral radius {worst:.3g} >= 1 "
                f"although {on7}" if c7.status == "pass" else
                f"the sampled law diverges: spectral radius {worst:.3g} >= 1; {on7}") + assumptions
    radii = [c.value for c in rows if c.value is not None]
    why = (f"the sampled map's radius is {max(radii):.4g} but no power is certified contractive"
           if radii else "the sampled map could not be computed")
    return f"convergence not established: {why}; {on7}{assumptions}"
