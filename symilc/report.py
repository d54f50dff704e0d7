"""The PDF report: plant and task, verdict, gain, figures, and what failed, typeset with typst.

``write_report(problem, path, gain=None, verdict=None, synthesis=None, learning=None)`` reads only
what it is given and runs no analysis (``symilc.pipeline`` does; ``report_model`` is the two in a row);
a section whose result is missing says that the analysis was not run, or, for those named in
``failed``, that it failed and why. A section is a function of the results (``_Context``) that returns
the dict the template typesets and puts its figures into ``ctx.files`` (see ``SECTIONS``). What it
reads (duck-typed, nothing else):

- verdict: ``.verdict`` (str) and ``.checks``, rows with ``name, value, threshold, status, evidence,
  where`` (attributes or mapping keys); for the figures, ``.results`` when present (see
  ``_verdict_results``: rho(t) of (7), the sampled map's rate per delay at the verdict's worst parameter point
  (and at the nominal one), r(w)).
- synthesis: ``.gain`` (anything ``symilc.as_gain`` accepts), ``.rho``, ``.solver_status``, ``.message``,
  ``.active_times``; for the rho(t) figure, when present, ``.timepts`` with ``.rho_t`` and ``.rho_xd_t``.
- law: the law object verified and run (``describe()``; its gain through ``symilc.law_protocol``), when
  given; without one the law is read from the first learning run's ``.metadata["law"]``.
- learning: one ILCResult, a sequence of them, or sweeps holding them in ``.runs`` (a delay sweep, with
  and without disturbances), each with ``.error_sup`` (one per iteration), ``.success``, ``.message``,
  ``.timepts`` (N+1,), ``.y`` (iterations, N+1, r), ``.u`` (iterations, N+1, m), and, to label it,
  ``.delay`` and ``.disturbances`` or ``.metadata["disturbances"]`` (and ``.metadata["law"]``) when
  present. The first run is the one whose y_k and u_k are drawn.

The typst template (package data ``templates/report.typ``) gets its text from ``data.json``; the
numbers behind the report go into ``results.json``, attached to the PDF. Fonts are typst's embedded
ones only, figures are SVG, typst warnings are errors, and the same inputs give the same bytes. The
file appears atomically: built in memory, written to a temporary file in the target folder, then
``os.replace``d; a failed build leaves the previous file as it was.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from symilc.errors import SymilcTypeError, SymilcValueError, output_file
from symilc.files import write_bytes
from symilc.gain import Gain
from symilc.law_protocol import capabilities
from symilc.learning import settled_iteration
from symilc.lifted.decision import split_near_one
from symilc.mathfmt import escape, format_number, plant_symbols, prose, to_typst, unsupported_characters
from symilc.pipeline import ANALYSES, LAW_GAIN, MODEL_GAIN, OPTIONAL, Analyses, choose_gain, run_analyses
from symilc.problem import check_problem, load_problem
from symilc.progress import progress_bar
from symilc.results import decimated
from symilc.verification import PAPER_KINDS, worst_scenario
from symilc.version import version

FORMAT_VERSION = 1
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


# --- small formatting helpers -----------------------------------------------------------------------
def format_value(value, digits: int = 4) -> str:
    """A number as table text: 4 significant digits, 1.42×10³ outside [1e-3, 1e5), "1 − 6×10⁻¹⁶" where 4 digits would
    round a value other than 1 to "1" (``symilc.lifted.decision.split_near_one``: a rate next to "< 1" must show on
    which side of 1 it is); strings as they are."""
    if value is None:
        return "–"
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    near = split_near_one(v, digits)
    if near is not None:
        return f"1 {'−' if near[0] == '-' else '+'} {format_value(near[1], 2)}"
    if v == 0 or 1e-3 <= abs(v) < 1e5:
        text = f"{v:.{digits}g}"
        if "e" not in text:
            return text.replace("-", "−")
    mantissa, exponent = f"{v:.{digits - 1}e}".split("e")
    mantissa = mantissa.rstrip("0").rstrip(".")
    return f"{mantissa.replace('-', '−')}×10{str(int(exponent)).translate(_SUPERSCRIPT)}"


def _clip(text, limit: int) -> str:
    """``text`` cut to ``limit`` characters at a word boundary, with an ellipsis (the JSON keeps it whole)."""
    text = "" if text is None else str(text)
    if len(text) <= limit:
        return text
    cut = text[:limit].rsplit(" ", 1)[0]
    return cut.rstrip(",;:") + " … (in full in the attached results.json)"


def _field(row, name: str):
    return row.get(name) if isinstance(row, dict) else getattr(row, name, None)


def _jsonable(value):
    """numpy and non-finite numbers as plain JSON (inf, -inf, nan as strings)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if value is None or isinstance(value, str):
        return value
    return str(value)


def _row_math(values) -> str:
    """A vector as a tuple, ``(1, 0)``, to keep table rows low."""
    entries = [format_number(v, 6) for v in np.asarray(values, dtype=float).reshape(-1)]
    return entries[0] if len(entries) == 1 else "(" + ", ".join(entries) + ")"


# --- figures ----------------------------------------------------------------------------------------
def _svg(fig) -> bytes:
    """A matplotlib figure as deterministic SVG (text as paths, fixed hash salt, no date)."""
    import matplotlib

    buf = io.BytesIO()
    with matplotlib.rc_context({"svg.hashsalt": "symilc", "svg.fonttype": "path"}):
        fig.savefig(buf, format="svg", metadata={"Date": None}, bbox_inches="tight")
    return buf.getvalue()


def _figure(width: float = 6.2, height: float = 2.6, ncols: int = 1):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
    return fig, axes


def _gain_figure(gain: Gain, timepts: np.ndarray) -> bytes:
    values = gain.evaluate(timepts)
    fig, (ax,) = _figure()
    n, r = gain.shape
    for i in range(n):
        for j in range(r):
            ax.plot(timepts, values[:, i, j], lw=1.2, label=f"$L_{{{i + 1}{j + 1}}}(t)$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("entries of L(t)")
    ax.legend(fontsize=7, ncols=min(4, n * r))
    return _svg(fig)


def _run_label(run, index: int, markup: bool = False) -> str:
    """``τ = 0.02, b = 2.5, with w, v`` (or typst markup with math when ``markup``), else ``run i``: the delay,
    the parameters it ran at (``metadata["params"]``, when the plant has any) and the disturbances."""
    parts = []
    delay = getattr(run, "delay", None)
    if delay is not None:
        parts.append(f"$tau = {format_number(float(delay), 6)}$" if markup else f"τ = {format_value(delay)}")
    params = (getattr(run, "metadata", None) or {}).get("params") or {}
    for name, value in params.items():
        parts.append(_literal(name) + f" $= {format_number(float(value), 6)}$" if markup
                     else f"{name} = {format_value(value)}")
    dist = _disturbances(run)
    if dist is not None:
        parts.append(("with" if dist else "without") + (" $w, v$" if markup else " w, v"))
    return ", ".join(parts) if parts else f"run {index + 1}"


def _error_figure(runs: list) -> bytes:
    groups = {}
    for i, run in enumerate(runs):
        groups.setdefault(_disturbances(run), []).append((i, run))
    keys = sorted(groups, key=lambda k: (k is None, not k))
    fig, axes = _figure(height=2.8, ncols=len(keys))
    for ax, key in zip(axes, keys, strict=True):
        for i, run in groups[key]:
            err = np.asarray(run.error_sup, dtype=float)
            ax.semilogy(np.arange(1, err.size + 1), np.where(err > 0, err, np.nan), lw=1.1,
                        label=_run_label(run, i).split(", with")[0])
        ax.set_xlabel("iteration k")
        ax.set_ylabel(r"$\sup_t\,|e_k(t)|$")
        ax.set_title({True: "with disturbances w, v", False: "without disturbances", None: "learning runs"}[key],
                     fontsize=9)
        ax.legend(fontsize=7)
    return _svg(fig)


def _pair(value, field: str) -> tuple[np.ndarray, np.ndarray] | None:
    if value is None:
        return None
    try:
        a, b = (np.asarray(v, dtype=float).reshape(-1) for v in value)
    except (TypeError, ValueError) as exc:
        raise SymilcValueError(field, "is not a pair of number sequences", "give (x values, y values)") from exc
    if a.size != b.size:
        raise SymilcValueError(field, f"has {a.size} x values and {b.size} y values", "give two sequences of one length")
    return (a, b) if a.size else None


def _verdict_results(verdict) -> dict:
    """The curves behind a verdict, when it carries them in ``.results`` (symilc.verify's Verdict):
    "condition" (``.timepts``, ``.rho``), "delay_curves" (``symilc.verification.delay_curves``: the rate over delay
    at the worst parameter point the verdict names, then at the nominal one when that differs; each with
    ``.delays``, ``.rates``, ``.decisions``, ``.where``, ``.params``), "frozen" (``.omegas``, ``.r``)."""
    results = getattr(verdict, "results", None) or {}
    out = {"rho_curve": None, "spectral": None, "frozen": None, "spectral_curves": ()}
    cond = results.get("condition")
    if getattr(cond, "timepts", None) is not None and getattr(cond, "rho", None) is not None:
        out["rho_curve"] = (cond.timepts, cond.rho)
    curves = tuple(results.get("delay_curves") or ())
    if curves:   # the first is the worst point's: the figure's "largest" is the verdict's rate
        out["spectral"] = (list(curves[0].delays), list(curves[0].rates))
        out["decisions"] = list(curves[0].decisions)
        out["spectral_curves"] = curves
    frozen = results.get("frozen")
    if getattr(frozen, "omegas", None) is not None and getattr(frozen, "r", None) is not None:
        out["frozen"] = _pair((frozen.omegas, frozen.r), "verdict frozen-time factor")
    return out


def _frozen_figure(omegas: np.ndarray, r: np.ndarray) -> bytes:
    fig, (ax,) = _figure(height=2.4)
    ax.plot(omegas, r, lw=1.2, label=r"$r(\omega)$")
    ax.axhline(1.0, color="k", ls="--", lw=0.9, label="bound 1")
    ax.fill_between(omegas, 1.0, r, where=r > 1, color="tab:red", alpha=0.25, label=r"$r > 1$")
    ax.set_xscale("symlog", linthresh=max(float(omegas[omegas > 0].min()) if np.any(omegas > 0) else 1.0, 1e-3))
    _log_if_large(ax, float(np.max(r)))
    ax.set_xlabel(r"$\omega$ [rad/s]")
    ax.set_ylabel(r"$r(\omega)$")
    ax.legend(fontsize=7)
    return _svg(fig)


def _rho_curves(rho_curve, synthesis) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, timepts, rho) curves of (7): the one given (or the verdict's), then the synthesis's worst
    scenario, and its curve along x_d only when no other curve along x_d is given."""
    out = []
    pair = _pair(rho_curve, "rho_curve")
    if pair is not None:
        out.append(("rho(t) of (7) along x_d (verification)", *pair))
    t = getattr(synthesis, "timepts", None)
    wanted = [("rho_t", "worst scenario of the synthesis")] + ([("rho_xd_t", "along x_d (synthesis)")] if not out else [])
    for attr, label in wanted:
        values = getattr(synthesis, attr, None)
        if t is not None and values is not None and 0 < np.size(values) == np.size(t):
            out.append((label, *_pair((t, values), f"synthesis.{attr}")))
    return out


def _log_if_large(ax, top: float) -> None:
    """A log y axis when the values dwarf the bound 1 (which a linear axis would flatten to its floor)."""
    if top > 30:
        ax.set_yscale("log")


def _rho_figure(curves) -> bytes:
    fig, (ax,) = _figure(height=2.4)
    top = max(float(np.max(rho)) for _, _, rho in curves)
    for label, t, rho in curves:
        ax.plot(t, rho, lw=1.2, label=label.replace("rho(t)", r"$\rho(t)$").replace("x_d", "$x_d$"))
    ax.axhline(1.0, color="k", ls="--", lw=0.9, label="bound 1")
    label, t, rho = curves[0]
    if top > 1:
        ax.fill_between(t, 1.0, rho, where=rho > 1, color="tab:red", alpha=0.25, label=r"$\rho > 1$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\rho(t)$ of (7)")
    _log_if_large(ax, top)
    ax.legend(fontsize=7)
    return _svg(fig)


def _frozen_reading(verdict, r0: float) -> str:
    """What the frozen-time figure says about (7), as verify's (7) row says it (r(0) is (7) on the sample grid;
    within ``Budget.certificate_margin`` of 1 the row is undecided); without a verdict, from r(0)."""
    seven = next((c for c in getattr(verdict, "checks", ()) if c.kind == "(7)" and c.value is not None), None)
    status = seven.status if seven is not None else ("fail" if r0 >= 1 else "pass")
    if status == "fail":
        return "Since $r(0) >= 1$, (7) itself fails and no low-pass $Q$ can help."
    if status == "unknown" and seven is not None and abs(r0 - 1) <= verdict.budget.certificate_margin:
        return "$r(0)$ is 1 to within rounding: (7) is undecided, and no low-pass $Q$ lowers $r(0)$."
    return "Above 1 the anticipatory law amplifies those frequencies unless a low-pass $Q$ removes them."


def _spectral_figure(delays: np.ndarray, radii: np.ndarray, curves=()) -> bytes:
    """The rate over delay: the given pair, or the verdict's ``curves`` (the worst parameter point's first, solid;
    the nominal point's dashed)."""
    fig, (ax,) = _figure(height=2.4)
    lines = ([(np.asarray(c.delays), np.asarray(c.rates), c.label, c.line_style) for c in curves]
             or [(delays, radii, "rate of the sampled map", "o-")])
    for d, r, label, style in lines:
        order = np.argsort(d)
        ax.plot(d[order], r[order], style, lw=1.2, ms=4, label=label)
    ax.axhline(1.0, color="k", ls="--", lw=0.9, label="bound 1")
    _log_if_large(ax, max(float(np.max(r)) for _, r, _, _ in lines))
    ax.set_xlabel(r"true delay $\tau$ [s]")
    ax.set_ylabel("rate (spectral radius)")
    ax.legend(fontsize=7)
    return _svg(fig)


LAW_NAMES = {"paper": "the paper's law (5)–(6)", "d": "the classic D-type law", "p": "the P-type law",
             "noilc": "the norm-optimal law", "newton": "the Newton law", "gradient": "the gradient law",
             "inverse": "the inverse-model law", "model-free": "the model-free gradient law"}
GAIN_LAWS = ("paper", "d", "p")   # the kinds that learn with a gain L, and whose x(0) update is law (6)


def _law_name(law: dict) -> str:
    kind = law.get("kind")
    return LAW_NAMES.get(kind, str(kind or "a learning law"))


def _law_text(law: dict | None) -> str:
    """A law in words, from its ``describe()`` (empty if none)."""
    if not isinstance(law, dict):
        return ""
    kind = law.get("kind")
    parts = [_law_name(law)]
    if law.get("derivative"):
        parts.append(f"{law['derivative']} differences")
    if "q_filter" in law:
        q = law["q_filter"]
        shape = ("first-order (zero-order hold, zero state)" if q and q.get("kind") == "first-order"
                 else f"Butterworth({q.get('order', '?')})" if q else "")
        parts.append("no Q filter" if not q else f"zero-phase {shape} Q with cutoff {format_value(q.get('cutoff'))} rad/s")
    if "initial_state" in law:
        on = bool(law["initial_state"])
        parts.append(("initial-state law (6) " + ("on" if on else "off")) if kind in GAIN_LAWS
                     else ("x(0) learned" if on else "x(0) kept"))
    return ", ".join(parts)


def _log_note(threshold: float | None, what: str) -> str:
    if threshold is None:
        return ""
    return (f" Beyond $abs({what}) = {_math_value(threshold)}$ the vertical axis is logarithmic (symmetric), so that "
            f"the diverging iterations fit beside {'$y_d$' if what == 'y' else 'the others'}.")


def _chosen_iterations(run) -> list[tuple[int, int]]:
    """(iteration, row) of the first, the worst and the last of the trials the run kept (``run.kept``;
    a run without it holds every iteration), rows indexing ``run.y`` and ``run.u``."""
    kept = [int(k) for k in getattr(run, "kept", range(len(run.y)))]
    if not kept:
        return []
    err = np.asarray(run.error_sup, dtype=float)
    sup = [err[k] if k < err.size and np.isfinite(err[k]) else -np.inf for k in kept]
    return [(kept[j], j) for j in sorted({0, int(np.argmax(sup)), len(kept) - 1})]


def _trajectory_figure(run, reference: np.ndarray | None, what: str) -> tuple[bytes, float | None]:
    """y_k (with y_d) or u_k at the chosen iterations. When diverging iterations would flatten the rest,
    the vertical axis turns symmetric-logarithmic beyond the size of y_d (for u: of the iterations whose
    error stayed within 10x the first); returns the figure and that threshold (None: a linear axis).
    Long trials are decimated for drawing (``symilc.results.decimated``); the scales come from the full data."""
    data = np.asarray(run.y if what == "y" else run.u, dtype=float)
    t = np.asarray(run.timepts, dtype=float)
    chosen = _chosen_iterations(run)
    rows = [row for _, row in chosen]
    err = np.asarray(run.error_sup, dtype=float)
    calm = [row for k, row in chosen if k < err.size and np.isfinite(err[k]) and err[k] <= 10 * err[0]]
    frame = reference if reference is not None else data[calm]
    frame = np.abs(frame[np.isfinite(frame)]) if np.size(frame) else np.zeros(0)
    size = float(frame.max()) if frame.size and frame.max() > 0 else None   # u_1 = 0 alone sets no scale
    shown = np.abs(data[rows])
    big = float(np.nanmax(np.where(np.isfinite(shown), shown, np.nan))) if np.any(np.isfinite(shown)) else 0.0
    threshold = size if size is not None and big > 30 * size else None
    width = data.shape[2]
    fig, axes = _figure(height=2.6, ncols=width)
    for j, ax in enumerate(axes):
        if reference is not None:
            ax.plot(*decimated(t, reference[:, j]), color="k", lw=2.2, alpha=0.35, label="$y_d$")
        for k, row in chosen:
            ax.plot(*decimated(t, data[row, :, j]), lw=1.0, label=f"k = {k + 1}")
        if threshold is not None:
            from matplotlib.ticker import FixedLocator

            low, high = math.ceil(math.log10(threshold)), math.ceil(math.log10(big))
            step = max(1, math.ceil((high - low) / 3))
            powers = [10.0 ** e for e in range(low + step, high + 1, step)] or [10.0 ** high]   # none crowding 0
            ax.set_yscale("symlog", linthresh=threshold, linscale=2.0)
            ax.yaxis.set_major_locator(FixedLocator([-p for p in reversed(powers)] + [0.0] + powers))
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"${what}_{{k,{j + 1}}}(t)$")
        ax.legend(fontsize=7)
    return _svg(fig), threshold


# --- what the sections read -----------------------------------------------------------------------
@dataclass
class _Context:
    """The inputs of every section: the problem, the results (missing ones are None or empty), why an
    analysis has no result (``skipped``) or failed (``failed``), and ``files``, where sections put figures."""

    problem: object
    gain: Gain | None
    source: str
    verdict: object
    synthesis: object
    runs: list
    curves: list
    spectral: tuple | None
    frozen: tuple | None
    skipped: dict
    failed: dict
    study: object = None
    files: dict = field(default_factory=dict)
    laws: object = None   # a symilc.comparison.LawComparison, when the laws were compared
    law: dict | None = None   # the verified and run law's describe(), when known
    decisions: list | None = None   # the sampled maps' decisions at the delays of ``spectral`` (from the verdict)
    spectral_curves: tuple = ()   # the verdict's DelayCurves (worst point first), when ``spectral`` is the verdict's

    def result(self, key: str):
        return {"verification": self.verdict, "synthesis": self.synthesis, "learning": self.runs or None,
                "laws": self.laws}[key]

    @property
    def trials(self) -> list:
        """The learning runs with at least one completed trial (a run whose first trial diverged has none)."""
        return [r for r in self.runs if len(r.error_sup)]


def _gainless(ctx: _Context) -> bool:
    """Whether the law of the report learns without a gain L (a model-based, inverse-model or model-free law)."""
    return ctx.law is not None and ctx.law.get("kind") not in GAIN_LAWS


def _missing(ctx: _Context, key: str) -> list[str]:
    """Why an analysis has no result (or a failed one): it failed and why, else "not run" and the caller's reason."""
    if key in ctx.failed:
        return _user(f"{key.capitalize()}: failed", f" ({ctx.failed[key]}).")
    reason = ctx.skipped.get(key)
    return _user(f"{key.capitalize()}: not run", f" ({reason})." if reason else ".")


# --- the sections ----------------------------------------------------------------------------------
def _plant_section(ctx: _Context) -> dict:
    problem = ctx.problem
    plant = problem.plant
    s = plant_symbols(plant)
    eqs = [("f", plant.f), ("B(x, t)" if plant.state_dependent_B else "B(t)", plant.B), ("w", plant.w),
           ("g", plant.g), ("v(t)", plant.v), ("y_d (t)", problem.reference)]
    if plant.known_inputs:   # x' = ... + E r, y = ... + F r, r the known inputs (never learned)
        eqs += [("E", plant.E), ("F", plant.F)]
    if problem.desired_state is not None:
        eqs.append(("x_d (t)", problem.desired_state))
    equations = [{"lhs": lhs, "rhs": to_typst(expr, s)} for lhs, expr in eqs]
    for e in equations:   # long right-hand sides get the full width, the others go two to a row
        e["wide"] = e["lhs"].startswith(("y_d", "x_d")) or len(e["rhs"]) > 90
    tau1, tau2 = problem.delay_bounds
    task = [
        ["delay bounds", f"tau_1 = {format_number(tau1, 6)}, quad tau_2 = {format_number(tau2, 6)}"],
        ["true delay (simulation)", f"tau = {format_number(problem.delay, 6)}"],
        ["horizon, sampling", f"T = {format_number(problem.horizon, 6)} \"s\", quad Delta T = "
                              f"{format_number(problem.sample_time, 6)} \"s\", quad N = {problem.N}"],
        ["first initial state", f"x_1(0) = {_row_math(problem.x0)}"],
        ["first input", "u_1(t) = 0" if not np.any(problem.u0) else
         f"u_1 \"given by samples\", max |u_1| = {format_number(float(np.max(np.abs(problem.u0))), 4)}"],
    ]
    for q in plant.parameters:
        task.append([f"parameter {q.name}", f"{to_typst(q.symbol, s)} = {format_number(q.nominal, 6)} "
                     f"in [{format_number(q.bounds[0], 6)}, {format_number(q.bounds[1], 6)}]"])
    for k in plant.known_inputs:   # how each known input runs between its samples
        task.append([f"known input {k.name}", f"{k.size} \"channel{'s' if k.size > 1 else ''}, \" "
                     + ("\"first-order hold: the straight line from \" r_i \" to \" r_(i+1)" if k.hold == "foh"
                        else "\"held between samples (zero-order hold)\"")])
    if plant.state_bound is not None:
        task.append(["state bound", f"abs(x_i) <= {_row_math(plant.state_bound)}"])
    notes = []
    if problem.desired_state is None:
        notes.append(_say("The model gives no desired state $x_d (t)$; $y_d$ is only required to be realizable "
                          "(Assumption 1)."))
    return {"n": plant.n, "m": plant.m, "r": plant.r, "task": task,
            "equations": equations, "notes": notes}


def _verdict_rows(verdict) -> list[dict]:
    return [{k: _field(row, k) for k in ("name", "value", "threshold", "status", "evidence", "where")}
            for row in verdict.checks]


def _verdict_section(ctx: _Context) -> dict:
    """{"verdict", "rows"} of the verification, or {"missing": why there is none}."""
    if ctx.verdict is None:
        key = "verification"
        if key in ctx.failed:
            return {"missing": f"The verification failed: {ctx.failed[key]}"}
        reason = ctx.skipped.get(key)
        return {"missing": "The verification was not run: no verdict is given." + (f" ({reason})" if reason else "")}
    rows = [{"name": prose(str(row["name"])), "value": format_value(row["value"]),   # markup: formulas typeset
             "threshold": prose(format_value(row["threshold"])), "status": str(row["status"] or "unknown"),
             "evidence": prose(_clip(row["evidence"], 420)),
             "where": prose(format_value(row["where"])) if row["where"] is not None else "–"}
            for row in _verdict_rows(ctx.verdict)]
    return {"verdict": prose(str(ctx.verdict.verdict)), "rows": rows}


def _say(markup: str, plain: str = "") -> list[str]:
    """A text item for the template: typst markup written here, then text from a result, escaped except
    for its ASCII formulas, which ``mathfmt.prose`` typesets."""
    return [markup, prose(plain)]


def _user(markup: str, text: str = "") -> list[str]:
    """A text item for the template: typst markup written here, then text a user gave (a name, a path, a
    failure reason, a gain's record), shown literally (``_literal``). The template evaluates every piece of
    an item on its own, so nothing after a piece can change how it reads."""
    return [markup, _literal(text)]


def _literal(text) -> str:
    """Text a user gave as markup that shows it character for character: escaped by ``mathfmt.escape`` (no
    formula typeset, no markup obeyed) and never hyphenated (a path or a name split by a hyphen would lie)."""
    return f"#text(hyphenate: false)[{escape(text)}]" if str(text) else ""


def _recorded(symbol: str, value) -> list[str]:
    """``symbol = value`` of a gain's own record as text pieces: math for a number, the text shown literally for
    anything else (a hand-edited file may hold a string where a number belongs)."""
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if number:
        return [f"${symbol + ' = ' if symbol else ''}{_math_value(value)}$"]
    return [f"${symbol}$ = " if symbol else "", _literal(value)]


def _num(value, digits: int = 4) -> str:
    """A number as inline typst math, 4 significant digits."""
    return f"${_math_value(value, digits)}$"


def _math_value(value, digits: int = 4) -> str:
    v = float(value)
    if not math.isfinite(v):
        return format_number(v)
    return format_number(float(f"{v:.{digits}g}"), digits)


def _gain_section(ctx: _Context) -> dict:
    problem, gain, source, synthesis = ctx.problem, ctx.gain, ctx.source, ctx.synthesis
    out = {"paragraphs": [], "math": None, "lhs": "L", "figures": []}
    if gain is None and _gainless(ctx):
        out["paragraphs"].append(_say(f"No gain: {escape(_law_name(ctx.law))} has none. It computes each update from "
                                      "the model, so condition (7) and the initial-state condition (6), conditions "
                                      "of the paper's law (5)–(6), do not apply; the verdict linearizes the law as it "
                                      "runs, along $x_d$ or, where there is none, along the law's own fixed point on "
                                      "the model."))
        return out
    if gain is None:
        found = "the synthesis failed" if "synthesis" in ctx.failed else "no synthesis was run"
        out["paragraphs"].append(_say(f"No gain: none was given, the model proposes none, and {found}, so "
                                      "condition (7) and the learning runs could not be evaluated."))
        return out
    n, r = gain.shape
    out["paragraphs"].append([f"$L$ is {n} × {r}, ", _literal(source), f"; structure: {_structure_text(gain)}."])
    grid = np.linspace(0.0, problem.horizon, 201)
    if source == MODEL_GAIN and problem.gain is not None:
        out["math"] = to_typst(problem.gain, plant_symbols(problem.plant))
        out["lhs"] = "L(t)" if gain.structure != "constant" else "L"
    else:
        out["math"], out["lhs"] = _gain_math(gain, _cleaned(gain, synthesis), problem.horizon)
        if out["math"] is None:
            out["paragraphs"].append(_say(f"Its {gain.coefficients.shape[0]} coefficient matrices are too many to "
                                          "typeset; the figure shows $L(t)$ and results.json holds them."))
    if gain.structure != "constant":
        ctx.files["gain.svg"] = _gain_figure(gain, grid)
        out["figures"].append({"file": "gain.svg", "caption": "The entries of the gain $L(t)$ over the horizon."})
    out["paragraphs"].append(_say(f"$sup_t norm(L(t))_2 = {_math_value(gain.norm_sup(grid))}$."))
    if synthesis is None:
        info = gain.info or {}
        if info.get("synthesized") and info.get("rho") is not None:
            out["paragraphs"].append([
                "This gain records its own synthesis: ", *_recorded("rho^*", info["rho"]),
                *([", along $x_d$ ", *_recorded("", info["rho_xd"])] if info.get("rho_xd") is not None else []),
                *([", ", *_recorded("rho_0", info["rho0"])] if info.get("rho0") is not None else []), "; ",
                _literal(f"structure {info.get('structure')}, norm {info.get('norm')}, "
                         f"scenarios: {info.get('scenarios')}."), ""])
            return out
        if "synthesis" in ctx.failed:
            out["paragraphs"].append(_user("The synthesis failed, so no optimal $rho^*$ is reported",
                                           f" ({ctx.failed['synthesis']})."))
            return out
        reason = ctx.skipped.get("synthesis")
        out["paragraphs"].append(_user("No synthesis was run, so no optimal $rho^*$ is reported",
                                       f" ({reason})." if reason else "."))
        return out
    rho, status = getattr(synthesis, "rho", None), getattr(synthesis, "solver_status", None)
    active = _active_times(synthesis)
    rho_text = f"$rho^* = {_math_value(rho)}$" if rho is not None else "$rho^*$: none"
    text = (f"{rho_text}: the smallest $sup_t$ of the left side of (7) that the convex program "
            f"(cvxpy + Clarabel) reached for this structure of $L$; solver status: ")
    out["paragraphs"].append(_say(text, str(status)))
    if active.size:
        shown = ", ".join(_math_value(a) for a in active[:10]) + (", ..." if active.size > 10 else "")
        out["paragraphs"].append(_say(f"It was found on an active set of {active.size} times: $t in {{{shown}}}$."))
    message = getattr(synthesis, "message", None)
    if message:
        out["paragraphs"].append(_say("Solver message: ", str(message)))
    return out


TYPESET_MATRICES = 8   # a gain with more coefficient matrices is shown by its figure only


def _cleaned(gain: Gain, synthesis) -> np.ndarray:
    """The gain's coefficients with entries below the solver's tolerance (relative to the largest) set to 0."""
    tol = float((getattr(synthesis, "info", None) or {}).get("tol", 1e-7))
    coeffs = np.array(gain.coefficients, dtype=float)
    coeffs[np.abs(coeffs) < tol * max(1.0, float(np.max(np.abs(coeffs))))] = 0.0
    return coeffs


def _gain_math(gain: Gain, coeffs: np.ndarray, horizon: float) -> tuple[str | None, str]:
    """(typst math, left side) of L(t) for every structure, or (None, "L") when it has too many matrices."""
    count = coeffs.shape[0]
    mats = [to_typst(c, digits=4) for c in coeffs]
    if gain.structure == "constant":
        return mats[0], "L"
    if count > TYPESET_MATRICES or gain.structure == "expression":
        return None, "L"
    if gain.structure == "poly":
        terms = [c + ("" if k == 0 else f" P_{k}(s)") for k, c in enumerate(mats)]
        lines = [" + ".join(terms[i:i + 2]) for i in range(0, len(terms), 2)]   # two matrices to a line
        return " \\ & + ".join(lines) + ", quad s = frac(2 t, T) - 1", "L(t) &"
    if gain.structure == "pwc":
        edges = [format_number(k * horizon / count, 4) for k in range(count + 1)]
        rows = [f"{c} & \"if\" {edges[k]} <= t {'<=' if k == count - 1 else '<'} {edges[k + 1]}"
                for k, c in enumerate(mats)]
        return "cases(" + ", ".join(rows) + ")", "L(t)"
    times = [format_number(float(t), 4) for t in gain.timepts]       # samples: linear in between, held outside
    rows = [f"{c} & \"at\" t = {times[k]}" for k, c in enumerate(mats)]
    return "cases(" + ", ".join(rows) + ", \"linear in between, held outside\")", "L(t)"


def _active_times(synthesis) -> np.ndarray:
    active = getattr(synthesis, "active_times", None)
    return np.asarray([] if active is None else active, dtype=float).reshape(-1)


def _structure_text(gain: Gain) -> str:
    k = gain.coefficients.shape[0]
    return {"constant": "constant",
            "pwc": f"piecewise constant on {k} equal segments of $[0, T]$",
            "poly": f"Legendre polynomial of degree {k - 1} in $2t slash T - 1$",
            "samples": f"{k} samples, linear in between",
            "expression": "an expression in $t$"}[gain.structure]


def _figures_section(ctx: _Context) -> dict:
    """The figures of (7), the sampled map, r(w) and the learning runs, with a note for each one missing."""
    figures, notes, problem = [], [], ctx.problem
    curves, spectral, frozen = ctx.curves, ctx.spectral, ctx.frozen
    if curves:
        ctx.files["rho.svg"] = _rho_figure(curves)
        worst = "; ".join(f"{label.replace('rho(t)', '$rho(t)$').replace('x_d', '$x_d$')}: largest "
                          f"{_num(np.max(rho))} at $t = {_math_value(t[int(np.argmax(rho))])}$"
                          for label, t, rho in curves)
        figures.append({"file": "rho.svg", "caption": "The left side $rho(t)$ of condition (7) against the bound 1 ("
                        + worst + ")."})
    elif _gainless(ctx):
        notes.append("Condition (7) is a condition of the paper's law and does not apply to this law: no ρ(t) figure.")
    else:
        notes.append("No ρ(t) curve was given: the figure of condition (7) over t is not shown.")
    if spectral is not None:
        ctx.files["spectral.svg"] = _spectral_figure(*spectral, ctx.spectral_curves)
        delays, radii = spectral
        figures.append({"file": "spectral.svg", "caption": "Spectral radius of the sampled trial-to-trial map across "
                        "the delay interval (with a family of fixed points, that of the other eigenvalues: the "
                        "rate; below 1 and certified: convergence)" + _spectral_where(ctx.spectral_curves)
                        + f"; largest {_num(np.max(radii))} at $tau = {_math_value(delays[_worst_delay(delays, radii)])}$"
                        + (f", {prose(ctx.spectral_curves[0].where)}" if ctx.spectral_curves
                           and ctx.spectral_curves[0].where else "") + "."})
    else:
        notes.append("No spectral radii of the sampled learning map were given: that figure is not shown.")
    if frozen is not None:
        omegas, r = frozen
        ctx.files["frozen.svg"] = _frozen_figure(omegas, r)
        above = np.flatnonzero(r > 1)
        where = (f"it exceeds 1 from $omega = {_math_value(omegas[above[0]])}$ rad/s" if above.size
                 else "it stays below 1 on the grid")
        figures.append({"file": "frozen.svg", "caption": "Frozen-time factor $r(omega) = sup_t norm(I - B_L (t) "
                        "sum_j g_x B(t + tau_j) e^(i omega tau_j))$ against 1 ($r(0)$ is the sup of (7)); "
                        f"{where}, peak {_num(np.max(r))} at $omega = {_math_value(omegas[int(np.argmax(r))])}$ "
                        "rad/s. " + _frozen_reading(ctx.verdict, float(r[0]))})
    runs = ctx.trials
    if runs:
        ctx.files["errors.svg"] = _error_figure(runs)
        delays = sorted({float(r.delay) for r in runs if getattr(r, "delay", None) is not None})
        sweep = f" over the true delays $tau in {{{', '.join(_math_value(d) for d in delays)}}}$" if delays else ""
        points = sorted({tuple((getattr(r, "metadata", None) or {}).get("params", {}).items()) for r in runs} - {()})
        if points:   # where in the parameter box the runs ran (each run's label says it too)
            sweep += ", at " + " and ".join(", ".join(f"{_literal(nm)} $= {_math_value(v)}$" for nm, v in pt)
                                            for pt in points)
        law = _law_text(ctx.law)
        figures.append({"file": "errors.svg", "caption": "Tracking error $sup_t abs(e_k (t))$ per iteration (log axis)"
                        f"{sweep}, for {len(runs)} learning run{'s' if len(runs) > 1 else ''}"
                        + (f"; {escape(law)}." if law else ".")})
        first = runs[0]
        ks = ", ".join(str(k + 1) for k, _ in _chosen_iterations(first))
        ctx.files["outputs.svg"], log_y = _trajectory_figure(first, problem.reference_samples(first.timepts), "y")
        figures.append({"file": "outputs.svg", "caption": f"Outputs $y_k$ against $y_d$ at iterations $k = {ks}$ "
                        f"({_run_label(first, 0, True)}): the first, the one with the largest error, the last."
                        + _log_note(log_y, "y")})
        ctx.files["inputs.svg"], log_u = _trajectory_figure(first, None, "u")
        figures.append({"file": "inputs.svg", "caption": f"Inputs $u_k$ at iterations $k = {ks}$ "
                        f"({_run_label(first, 0, True)})." + _log_note(log_u, "u")})
    elif ctx.runs:
        notes.append(f"No trial of the {len(ctx.runs)} learning run{'s' if len(ctx.runs) > 1 else ''} completed (the "
                     f"first: {ctx.runs[0].message}): the error norms per iteration, y_k against y_d and u_k are not shown.")
    else:
        reason = ctx.failed.get("learning")
        reason = f"the learning failed: {reason}" if reason else ctx.skipped.get("learning")
        notes.append("No learning runs were given" + (f" ({reason})" if reason else "")
                     + ": the error norms per iteration, y_k against y_d and u_k are not shown.")
    return {"title": "Figures", "paragraphs": [], "figures": figures, "notes": notes}


def _worst_delay(delays, radii) -> int:
    """The index of the delay the figure names as the largest: verify's tie rule (``verification.worst_scenario``),
    so that the caption names the scenario the verdict names."""
    return worst_scenario(list(range(len(radii))), lambda k: float(radii[k]), lambda k: (float(delays[k]), ()))


def _spectral_where(curves) -> str:
    """Where the rate-over-delay figure was evaluated, in words (empty for a curve the caller gave)."""
    if not curves:
        return ""
    worst = curves[0]
    if not worst.where:
        return ", at every delay the verification checked (the plant has no uncertain parameters)"
    text = (f", at the parameter point of the verification's worst scenario, {prose(worst.where)}"
            + (" (the nominal point)" if len(curves) == 1 else ""))
    if len(curves) > 1:
        text += f", and dashed at the nominal point, {prose(curves[1].where)}"
    return text


def _laws_figure(laws) -> bytes:
    fig, (ax,) = _figure(height=2.8)
    for name, err in zip(laws.names, laws.error_sup, strict=True):
        err = np.asarray(err, dtype=float)
        if err.size:
            ax.semilogy(np.arange(1, err.size + 1), np.where(err > 0, err, np.nan), lw=1.1, label=name)
    ax.set_xlabel("iteration k")
    ax.set_ylabel(r"$\sup_t\,|e_k(t)|$")
    ax.legend(fontsize=7)
    return _svg(fig)


def _laws_section(ctx: _Context) -> dict | None:
    """The laws side by side (``symilc.comparison.compare_laws``): error norms on one log figure, certificates in
    one table; None when the comparison was not asked for."""
    laws = ctx.laws
    if laws is None:
        if "laws" not in ctx.failed:
            return None
        return {"title": "The laws side by side", "paragraphs": [_missing(ctx, "laws")], "figures": [], "notes": []}
    title = "The laws side by side"
    if not laws.learnable:
        return {"title": title, "paragraphs": [_say("*No law can learn this task.* ", laws.message + ".")],
                "figures": [], "notes": []}
    ctx.files["laws.svg"] = _laws_figure(laws)
    rows = []
    trials = laws.experiments or [np.asarray(err).size for err in laws.error_sup]
    worst = laws.worst or [None] * len(laws.names)
    names = [q.name for q in ctx.problem.plant.parameters]
    for name, err, radius, norm, ran, at in zip(laws.names, laws.error_sup, laws.radius, laws.error_norm, trials,
                                                worst, strict=True):
        err = np.asarray(err, dtype=float)
        place = "" if at is None else (f" at $tau = {_math_value(at[0])}$" + "".join(
            f", {_literal(nm)} $= {_math_value(v)}$" for nm, v in zip(names, at[1], strict=True)))
        rows.append([escape(name), "–" if radius is None else _num(radius) + place,
                     "–" if norm is None else _num(norm),
                     str(err.size) if ran == err.size else f"{err.size} ({ran} trials)",
                     "–" if not err.size else _num(float(err[-1])),
                     "–" if not err.size else ("yes" if float(err[-1]) < float(err[0]) else "no")])
    delays = ", ".join(_math_value(d) for d in laws.delays)
    where = laws.where
    nominal = ", ".join(f"{_literal(q.name)} $= {_math_value(q.nominal)}$" for q in ctx.problem.plant.parameters)
    paragraphs = [_say("Every law learns at the true delay "
                       f"$tau = {_math_value(ctx.problem.delay)}$" + (f" and the nominal parameters ({nominal})"
                                                                     if nominal else "")
                       + " with the plant's $w, v$, from the same first trial "
                       f"($sup_t abs(e_1) = {_math_value(laws.first_sup)}$). Certificate: the largest spectral radius "
                       f"of the sampled trial-to-trial map along $x_d$ over $tau in {{{delays}}}$"
                       + (" at the parameter points of the verification's design and its worst scenario (the "
                          "radius column says where the largest is)" if where else "")
                       + " (below 1: convergence), and for the model-based laws the largest $norm(I - J K)_(Q_e)$ "
                       "of the error map (below 1: $norm(e_k)_(Q_e)$ decreases monotonically).",
                       (f" Parameter points: {where}. " if where else "") + laws.message)]
    table = {"header": ["law", "radius (worst scenario)" if where else "radius", "||I - JK||_Qe", "iterations",
                        "final sup|e|", "below the first"],
             "rows": rows}   # cells are typst markup; the header is plain text
    return {"title": title, "paragraphs": paragraphs, "table": table, "notes": [],
            "figures": [{"file": "laws.svg", "caption": "Tracking error $sup_t abs(e_k (t))$ per iteration of each "
                         "law (log axis)."}]}


def _learning_runs(learning) -> list:
    """The runs in ``learning``: one run, a sequence or dict of them, or sweeps (objects with ``.runs``)."""
    if learning is None:
        return []
    if isinstance(learning, dict):
        learning = list(learning.values())
    if not (isinstance(learning, Sequence) and not isinstance(learning, (str, bytes))):
        learning = [learning]
    out = []
    for item in learning:
        out.extend(item.runs if hasattr(item, "runs") else [item])
    return out


def _disturbances(run):
    value = getattr(run, "disturbances", None)
    if value is None:
        value = (getattr(run, "metadata", None) or {}).get("disturbances")
    return value


CONVERGED = 1e-3   # sup|e_k| below this, and staying there, counts as "converged" in the findings' sentences


def _findings(ctx: _Context) -> list[list[str]]:
    """What failed and why, one sentence per fact, from the numbers."""
    verdict, synthesis, runs = ctx.verdict, ctx.synthesis, ctx.runs
    out = [_user(f"The {key} failed: ", f"{reason}.") for key, reason in ctx.failed.items()]
    failed_checks = {"sufficient": [], "necessary": [], "other": []}
    diverging = []   # (delay, params) of the sampled maps shown to diverge
    if verdict is not None:
        for row, check in zip(_verdict_rows(verdict), verdict.checks, strict=True):
            status, name = str(row["status"]), str(row["name"])
            where, evidence = row["where"], row["evidence"]
            place = f" (at {format_value(where)})" if where not in (None, "") else ""
            if status == "fail":
                kind = _field(check, "kind")
                group = ("sufficient" if kind in SUFFICIENT_KINDS else "necessary" if kind == "sampled" else "other")
                failed_checks[group].append(name)
                if kind == "sampled":
                    diverging.append((_field(check, "delay"), _field(check, "params")))
                out.append(_say("", f"{name} fails: {format_value(row['value'])}, required "
                                f"{format_value(row['threshold'])}{place}."
                                + (f" {_clip(evidence, 260)}" if evidence else "")))
            elif status != "pass":
                out.append(_say("", f"{name} could not be decided ({status})."
                                + (f" {_clip(evidence, 260)}" if evidence else "")))
    if synthesis is not None:
        rho = getattr(synthesis, "rho", None)
        if rho is None or not np.isfinite(float(rho)):
            out.append(_say("The synthesis returned no finite $rho^*$: ",
                            f"status {getattr(synthesis, 'status', None)}. {getattr(synthesis, 'message', '') or ''}"))
        elif float(rho) >= 1:
            out.append(_say(f"The best gain of this structure reaches only $rho^* = {_math_value(rho)} >= 1$: "
                            "condition (7) cannot be met with it."))
    converged, failed = [], [(i, r) for i, r in enumerate(runs) if not getattr(r, "success", True)]
    if len(failed) > 2:
        counts = [len(r.error_sup) for _, r in failed]
        span = f"{min(counts)}" if min(counts) == max(counts) else f"{min(counts)} to {max(counts)}"
        i, r = failed[0]
        out.append(_say(f"{len(failed)} of {len(runs)} learning runs failed, after {span} iterations; the first "
                        f"({_run_label(r, i, markup=True)}): ", str(r.message)))
    else:
        for i, r in failed:
            out.append(_say(f"The learning run ({_run_label(r, i, markup=True)}) failed after {len(r.error_sup)} "
                            "iterations: ", str(r.message)))
    for i, run in enumerate(runs):
        err = np.asarray(run.error_sup, dtype=float)
        label = _run_label(run, i, markup=True)
        if not getattr(run, "success", True):
            continue
        elif err.size >= 2 and np.isfinite(err[-1]) and err[-1] >= err[0]:
            out.append(_say(f"The learning run ({label}) did not reduce the error: $sup_t abs(e_k)$ went from "
                            f"{_num(err[0])} to {_num(err[-1])} in {err.size} iterations."))
        elif settled_iteration(err, CONVERGED) is not None:
            converged.append((run, err))
    if converged:
        first = max(e[0] for _, e in converged)
        last = max(e[-1] for _, e in converged)
        settle = max(settled_iteration(e, CONVERGED) for _, e in converged)
        out.append(_say(f"{len(converged)} of {len(runs)} learning run{'s' if len(runs) > 1 else ''} converged: "
                        f"$sup_t abs(e_k)$ fell from at most {_num(first)} to at most {_num(last)}, below "
                        f"${format_number(CONVERGED)}$ from iteration {settle} on."))
        out += _converged_although(failed_checks, diverging, converged, runs)
    done = [key for key in ANALYSES if ctx.result(key) is not None]
    if not out and done:
        out.append(_say("Nothing failed in the analyses that were run (" + ", ".join(done) + ")."))
    for key in ANALYSES:
        if ctx.result(key) is None and key not in ctx.failed:
            out.append(_missing(ctx, key))
    if ctx.gain is None and not _gainless(ctx):
        out.append(_say("There was no gain to judge."))
    return out


# the failing rows a converging run does not contradict: the paper's Assumptions 1-4 and (7), the bound (6) and the
# frozen-time factor r(w) are sufficient conditions or global bounds; a sampled map shown to diverge is not (its
# rate >= 1 is necessary for convergence near x_d, and proves divergence there)
SUFFICIENT_KINDS = (*PAPER_KINDS, "(6)", "frozen")


def _ran_at(run, delay, params) -> bool:
    """Whether ``run`` ran at the scenario (``delay``, ``params``; None: the nominal point or no parameters)."""
    ran = [float(v) for v in ((getattr(run, "metadata", None) or {}).get("params") or {}).values()]
    return (delay is not None and getattr(run, "delay", None) is not None and math.isclose(float(run.delay), delay)
            and len(ran) == len(params or ran) and np.allclose(ran, params or ran))


def _labels(chosen, runs) -> str:
    """The labels of the runs in ``chosen`` (numbered as in ``runs``)."""
    return "; ".join(_run_label(r, next(i for i, x in enumerate(runs) if x is r), markup=True) for r in chosen)


def _converged_although(failed_checks: dict, diverging: list, converged: list, runs: list) -> list[list[str]]:
    """What the converged runs say about the failing rows: nothing against a sufficient condition; a sampled map
    shown to diverge (a necessary condition) is never explained away: the runs ran elsewhere, or too few trials."""
    out = []
    if failed_checks["sufficient"]:
        out.append(_say("These runs converged although ", "; ".join(failed_checks["sufficient"])
                        + " failed: the paper's Assumptions 1-4 and condition (7), (6) and r(w) are sufficient "
                        "conditions or global bounds, not necessary ones."))
    if failed_checks["other"]:
        out.append(_say("These runs converged although ", "; ".join(failed_checks["other"]) + " failed."))
    if failed_checks["necessary"]:
        ran = [(run, err) for run, err in converged if any(_ran_at(run, d, p) for d, p in diverging)]
        if ran:
            out.append(_say("The sampled map diverges (rate at least 1: a necessary condition of convergence "
                            "fails, so the law diverges near $x_d$) where these runs converged within their "
                            f"{'/'.join(str(e.size) for _, e in ran)} trials: {_labels([r for r, _ in ran], runs)}; "
                            "the map's rate decides (its growth can start after a long transient): ",
                            "; ".join(failed_checks["necessary"]) + "."))
        else:
            runs_ok = [r for r, _ in converged]
            out.append(_say("The runs that converged ran at other scenarios "
                            f"({_labels(runs_ok, runs)}) than those where the sampled map diverges: a rate of at "
                            "least 1 is a necessary condition failing, not a sufficient one, and proves divergence "
                            "near $x_d$ there: ", "; ".join(failed_checks["necessary"]) + "."))
    return out


def _summary(ctx: _Context) -> list[list[str]]:
    problem, verdict, synthesis = ctx.problem, ctx.verdict, ctx.synthesis
    p = problem.plant
    out = [_say(f"$n = {p.n}$ states, $m = {p.m}$ inputs, $r = {p.r}$ outputs, $T = {_math_value(problem.horizon)}$ s, "
                f"delay $tau in [{_math_value(problem.delay_bounds[0])}, {_math_value(problem.delay_bounds[1])}]$.")]
    if "verification" in ctx.failed or verdict is None:
        out.append(_missing(ctx, "verification"))
    else:
        out.append(_say("Verdict: ", str(verdict.verdict)))
    if "synthesis" in ctx.failed or synthesis is None:
        out.append(_missing(ctx, "synthesis"))
    else:
        out.append(_say(f"Synthesis: $rho^* = {_math_value(synthesis.rho)}$." if synthesis.rho is not None
                        else "Synthesis: no $rho^*$."))
    runs, trials = ctx.runs, ctx.trials
    if "learning" in ctx.failed or not runs:
        out.append(_missing(ctx, "learning"))
    elif not trials:
        out.append(_say(f"Learning: {len(runs)} run{'s' if len(runs) > 1 else ''}, none completed a trial: ",
                        f"{runs[0].message}."))
    else:
        first = [float(np.asarray(r.error_sup, dtype=float)[0]) for r in trials]
        last = [float(np.asarray(r.error_sup, dtype=float)[-1]) for r in trials]
        iters = sorted({len(r.error_sup) for r in runs})
        failed = sum(not getattr(r, "success", True) for r in runs)
        span = (f"{_num(min(last))}" if min(last) == max(last) else f"between {_num(min(last))} and {_num(max(last))}")
        law = _law_text(ctx.law)
        out.append(_say(f"Learning: {len(runs)} run{'s' if len(runs) > 1 else ''}"
                        + (f" ({escape(law)})" if law else "") + ", $sup_t abs(e_k)$ from up to "
                        f"{_num(max(first))} to {span} after {'/'.join(map(str, iters))} iterations"
                        + (f"; {failed} failed." if failed else "; none failed.")))
    return out


def _results(ctx: _Context) -> dict:
    """The numbers behind the report (attached as results.json)."""
    problem, gain, synthesis, spectral, frozen = ctx.problem, ctx.gain, ctx.synthesis, ctx.spectral, ctx.frozen
    return _jsonable({
        "rho_curves": [{"label": label, "timepts": t, "rho": rho} for label, t, rho in ctx.curves] or None,
        "spectral": None if spectral is None else {"delays": spectral[0], "radius": spectral[1],
                                                   **({} if ctx.decisions is None else {"decision": ctx.decisions}),
                                                   **({} if not ctx.spectral_curves else
                                                      {"curves": [c.to_dict() for c in ctx.spectral_curves]})},
        "frozen": None if frozen is None else {"omegas": frozen[0], "r": frozen[1]},
        "format": FORMAT_VERSION, "model": problem.name,
        "problem": {"n": problem.plant.n, "m": problem.plant.m, "r": problem.plant.r, "horizon": problem.horizon,
                    "sample_time": problem.sample_time, "N": problem.N, "delay_bounds": list(problem.delay_bounds),
                    "delay": problem.delay, "x0": problem.x0,
                    "parameters": [{"name": q.name, "nominal": q.nominal, "bounds": list(q.bounds)}
                                   for q in problem.plant.parameters]},
        "gain": None if gain is None else {"source": ctx.source, **_gain_dict(gain)},
        "law": ctx.law,
        "verdict": None if ctx.verdict is None else {"verdict": str(ctx.verdict.verdict),
                                                     "checks": _verdict_rows(ctx.verdict)},
        "synthesis": None if synthesis is None else {
            "rho": getattr(synthesis, "rho", None), "solver_status": getattr(synthesis, "solver_status", None),
            "message": getattr(synthesis, "message", None), "active_times": _active_times(synthesis)},
        "learning": None if not ctx.runs else [
            {"label": _run_label(r, i), "delay": getattr(r, "delay", None),
             "disturbances": _disturbances(r), "success": getattr(r, "success", None),
             "law": (getattr(r, "metadata", None) or {}).get("law"),
             "message": getattr(r, "message", None), "error_sup": np.asarray(r.error_sup, dtype=float)}
            for i, r in enumerate(ctx.runs)],
        "analyses": {"failed": ctx.failed, "skipped": ctx.skipped},
        "study": None if ctx.study is None else {**ctx.study.summary(), "settings": ctx.study.plan.to_dict()},
        **({} if ctx.laws is None else {"laws": ctx.laws.to_dict()}),
    })


def _study_section(ctx: _Context) -> dict | None:
    """A Monte Carlo study (``symilc.study``): what was sampled, P(converge) with its interval, the radius
    distribution, the worst samples; None (no section) when no study was given."""
    result = ctx.study
    if result is None:
        return None
    from matplotlib.figure import Figure

    plan, summary = result.plan, result.summary()
    lo, hi = summary["interval"]
    dists = ", ".join(f"{escape(name)} {escape(str(d))}" for name, d in zip(plan.parameters, plan.distributions,
                                                                                 strict=True))
    tau1, tau2 = plan.delay_bounds
    delays = {"uniform": f"uniform on [{_math_value(tau1)}, {_math_value(tau2)}]", "fixed": escape(str(plan.delays[1])),
              "grid": f"{plan.delays[1]} evenly spaced in [{_math_value(tau1)}, {_math_value(tau2)}]"}[plan.delays[0]]
    judged = {"verify": "the spectral radius of its sampled map (converged: below 1)",
              "learn": f"a learning run of {plan.iterations} trials (converged: it reached {escape(f'{plan.tol:g}')})",
              "both": f"its sampled map and a learning run of {plan.iterations} trials (converged: the run)"}[plan.what]
    paragraphs = [
        _say(f"{len(result)} sampled plants (seed {plan.seed}; {dists or 'no uncertain parameter'}; true delay "
             f"{delays}), each judged by {judged}. "
             f"Converged: {summary['converged']} of {len(result)}, $P = {_math_value(summary['probability'])}$ with "
             f"95 % Wilson interval $[{_math_value(lo)}, {_math_value(hi)}]$."),
    ]
    if "radius" in summary:
        r = summary["radius"]
        paragraphs.append(_say(f"Spectral radius: smallest {_num(r['min'])}, median {_num(r['median'])}, 95th "
                               f"percentile {_num(r['p95'])}, largest {_num(r['max'])}"
                               + (f"; {r['missing']} not computed." if r["missing"] else ".")))
    worst = "; ".join(", ".join([*(f"{k} = {v:.4g}" for k, v in zip(plan.parameters, s["parameters"], strict=True)),
                                 f"τ = {s['delay']:.4g}"]) for s in summary["worst"][:3])
    paragraphs.append(_say("Worst samples (scenarios for the verifier): ", worst))
    fig = Figure(figsize=(6.2, 2.6), layout="constrained")
    result.plot(fig)
    ctx.files["study.svg"] = _svg(fig)
    what = "final error" if plan.what == "learn" else "spectral radius"
    figures = [{"file": "study.svg", "caption": f"Distribution of the {what} over the sampled plants (left; the "
                "line marks 1), and against each sampled quantity; red: not converged."}]
    return {"title": "Robustness study", "paragraphs": paragraphs, "figures": figures, "notes": []}


# The sections of data.json, each a function of the context: the template typesets "plant", "verdict"
# and "gain" in their own layouts, and every entry of "sections" (a dict with "title", "paragraphs"
# (items of ``_say``), "figures", "notes" and optionally a "table" {"header", "rows"}) in one generic layout,
# in order. A new section is one more
# function in SECTIONS that adds its figures to ``ctx.files``.
SECTIONS = (_figures_section, _laws_section, _study_section)   # a section may be None: not shown


# --- the build ------------------------------------------------------------------------------------
def _check_glyphs(problem) -> None:
    """Refuse names the PDF's fonts cannot show (they would print as missing-glyph boxes)."""
    names = [("model name", problem.name), ("plant name", problem.plant.name)]
    names += [(f"parameter {q.name!r}", q.name) for q in problem.plant.parameters]
    for what, text in names:
        bad = unsupported_characters(text)
        if bad:
            shown = ", ".join(f"{c!r} (U+{ord(c):04X})" for c in bad[:5])
            raise SymilcValueError(what, f"{text!r} has characters the report's fonts cannot show: {shown}",
                                   "use Latin, Greek or Cyrillic letters in names that go into the PDF "
                                   "(it embeds no CJK or emoji font)")


def _check_path(path) -> Path:
    """The PDF's path, checked by symilc's one rule for outputs (``errors.output_file``)."""
    return output_file(path, "output", (".pdf",), "reports/NAME")


def _compile(files: dict[str, bytes]) -> bytes:
    import typst

    with tempfile.TemporaryDirectory(prefix="symilc-report-") as tmp:
        root = Path(tmp)
        for name, content in files.items():
            (root / name).write_bytes(content)
        fonts = typst.Fonts(include_system_fonts=False, include_embedded_fonts=True)
        try:
            pdf, warnings = typst.compile_with_warnings(
                str(root / "report.typ"), root=str(root), font_paths=fonts, ignore_system_fonts=True, format="pdf",
                timestamp=0)
        except typst.TypstError as exc:
            raise RuntimeError(f"typst failed to build the report: {exc.diagnostic or exc.message}") from exc
    if warnings:
        raise RuntimeError("typst warned while building the report (warnings are errors here): "
                           + "; ".join(w.diagnostic or w.message for w in warnings))
    return pdf


def _reasons(value, field: str) -> dict[str, str]:
    out = {str(k): str(v) for k, v in (value or {}).items()}
    unknown = set(out) - set(ANALYSES + OPTIONAL)
    if unknown:
        raise SymilcValueError(field, f"names {sorted(unknown)}", "use the keys verification, synthesis, learning")
    return out


def _check_study(study):
    from symilc.studies import StudyResult

    if study is not None and not isinstance(study, StudyResult):
        raise SymilcTypeError("study", f"is a {type(study).__name__}", "give the result of symilc.study, or None")
    return study


def write_report(problem, path, gain=None, verdict=None, synthesis=None, learning=None, rho_curve=None,
                 spectral=None, skipped: dict | None = None, failed: dict | None = None,
                 progress: bool | None = None, study=None, laws=None, law=None) -> Path:
    """Write the PDF report of ``problem`` to ``path`` (see the module docstring for what is read).

    Parameters
    ----------
    problem : Problem
        The plant and task.
    path : str or os.PathLike
        The PDF to write (its folder must exist); replaced only by a complete PDF.
    gain : optional
        Anything ``as_gain`` accepts; default the synthesized gain, else the model's.
    verdict, synthesis, learning : optional
        Results of ``verify``, ``synthesize`` and ``learn`` / ``learn_sweep`` (or objects with their fields).
    rho_curve : (timepts, rho), optional
        The left side of (7) over [0, T] for that gain (default: the synthesis's ``.timepts`` with
        ``.rho_t`` and ``.rho_xd_t`` when it has them).
    spectral : (delays, radii), optional
        The sampled learning map's spectral radius across [tau1, tau2].
    skipped : dict, optional
        Why an analysis was not run, {"verification" | "synthesis" | "learning": reason}.
    failed : dict, optional
        The analyses that failed and why (same keys); the report names them, with or without a result.
    progress : bool, optional
        A progress bar on stderr (default: only when stderr is a terminal).
    study : StudyResult, optional
        A ``symilc.study`` result: adds the section "Robustness study" (and its summary to results.json).
    laws : LawComparison, optional
        A ``symilc.comparison.compare_laws`` result: adds the section "The laws side by side" (one log figure
        of the error norms, one table of the certificates).
    law : law object, optional
        The law verified and run (``run_analyses``' ``law``): the report names it, and a law without a gain L
        (model-based, inverse-model, model-free) is reported without one. Default: the first learning run's law.

    Returns
    -------
    Path
        The path written. A bad path or gain is a SymilcValueError before any work.
    """
    problem = check_problem(problem)
    path = _check_path(path)
    _check_glyphs(problem)
    skipped, failed = _reasons(skipped, "skipped"), _reasons(failed, "failed")
    runs = _learning_runs(learning)
    gain_obj, source = _law_gain(problem, gain, synthesis, law)
    description = law.describe() if law is not None else \
        (getattr(runs[0], "metadata", None) or {}).get("law") if runs else None
    from_verdict = _verdict_results(verdict)
    ctx = _Context(problem, gain_obj, source, verdict, synthesis, runs,
                   _rho_curves(rho_curve if rho_curve is not None else from_verdict["rho_curve"], synthesis),
                   _pair(spectral if spectral is not None else from_verdict["spectral"], "spectral"),
                   from_verdict["frozen"], skipped, failed, _check_study(study), laws=laws,
                   decisions=from_verdict.get("decisions") if spectral is None else None, law=description,
                   spectral_curves=from_verdict["spectral_curves"] if spectral is None else ())
    bar = progress_bar(6 + len(SECTIONS), "symilc report", progress)

    def step(what: str) -> None:
        bar.set_postfix_str(what)  # refreshed: a report's few steps each show
        bar.update()

    data = {"title": f"symilc report: {problem.name}", "model": problem.name, "version": f"symilc {version()}"}
    for key, build in (("plant", _plant_section), ("verdict", _verdict_section), ("gain", _gain_section)):
        step(key)
        data[key] = build(ctx)
    data["sections"] = []
    for build in SECTIONS:
        step(build.__name__.strip("_").replace("_section", ""))
        section = build(ctx)
        if section is not None:   # a section of an optional analysis that was not asked for
            data["sections"].append(section)
    step("findings")
    data["summary"], data["findings"] = _summary(ctx), _findings(ctx)
    files = dict(ctx.files)
    files["results.json"] = json.dumps(_results(ctx), indent=1, sort_keys=True, allow_nan=False).encode()
    files["data.json"] = json.dumps(_jsonable(data), sort_keys=True, allow_nan=False).encode()
    files["report.typ"] = resources.files("symilc").joinpath("templates/report.typ").read_bytes()

    step("typesetting")
    pdf = _compile(files)
    step("writing")
    write_bytes(path, pdf)
    bar.close()
    return path


def _law_gain(problem, gain, synthesis, law) -> tuple[Gain | None, str]:
    """The gain the report shows and where it comes from: ``choose_gain``'s, unless ``law`` is given and learns with
    another gain (its own) or with none (a law without L: then no gain may be given)."""
    if law is None:
        return choose_gain(problem, gain, synthesis)
    own = capabilities(law).gain
    if own is None:
        if gain is not None:
            raise SymilcValueError("gain", "is given with a law that has no gain L", "leave it out, or give the law "
                                   "that learns with it")
        return None, ""
    chosen, source = choose_gain(problem, gain, synthesis)
    if chosen is None or not np.array_equal(chosen.evaluate(problem.timepts), own.evaluate(problem.timepts)):
        return own, LAW_GAIN
    return chosen, source


def _gain_dict(gain: Gain) -> dict:
    out = gain.to_dict()
    out.pop("expression", None)   # a serialized CasADi function: not a number; the samples below carry L
    grid = np.linspace(0.0, gain.horizon, 201)
    if gain.structure != "constant":
        out["samples"] = {"timepts": grid, "values": gain.evaluate(grid)}
    return out


@dataclass(frozen=True)
class ReportResult:
    """A written report: its ``path`` and the ``analyses`` behind it; ``success`` when none failed."""

    path: Path
    analyses: Analyses

    @property
    def success(self) -> bool:
        return self.analyses.success

    @property
    def message(self) -> str:
        return f"report written to {self.path}" + ("" if self.success else f"; {self.analyses.message}")


def report_model(model, path, gain=None, structure: str = "poly:3", scenarios="global", iterations: int = 300,
                 q_filter=None, skip=(), progress: bool | None = None, laws: bool = False, law="paper",
                 law_options=None) -> ReportResult:
    """``symilc.pipeline.run_analyses`` (same options: ``law`` a name of the paper's family or any law object),
    then ``write_report`` of its results (what ``symilc report`` does). The path and the names the PDF shows are
    checked before any analysis runs."""
    _check_path(path)
    model = load_problem(model) if isinstance(model, (str, os.PathLike)) else check_problem(model, "model")
    _check_glyphs(model)
    analyses = run_analyses(model, gain=gain, structure=structure, scenarios=scenarios, iterations=iterations,
                            q_filter=q_filter, skip=skip, progress=progress, laws=laws, law=law,
                            law_options=law_options)
    written = write_report(analyses.problem, path, gain=gain, verdict=analyses.result("verification"),
                           synthesis=analyses.result("synthesis"), learning=analyses.result("learning"),
                           skipped=analyses.reasons("skipped"), failed=analyses.reasons("failed"), progress=progress,
                           laws=analyses.result("laws") if "laws" in analyses.records else None, law=analyses.law)
    return ReportResult(written, analyses)
