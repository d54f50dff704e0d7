"""The ILC loop: run trial k on the simulator, update (u, x(0)) with a law, repeat; many delays at once.

    trial k:  x_k' = f(x_k, x_k(t - tau), t) + B u_k + w [+ state noise],  y_k = g(x_k) + v [+ output noise]
    update:   (u_{k+1}, x_{k+1}(0)) = law.update(u_k, y_k, x_k(0))

``learn`` runs one true delay; ``learn_sweep`` runs the same learning for many true delays and noise
seeds through the batched simulator. A run stops early (``success`` False, ``message`` naming the
iteration) when a trial's simulation fails or turns non-finite, or when sup|e_k| exceeds
``divergence_factor`` times max(1, sup|e_1|). Disturbances that change every trial: ``noise`` =
(state_std, output_std) adds fresh Gaussian samples, held per sample, to x' and y in every trial, drawn
from an explicit seed (required when the noise is nonzero).
"""

from __future__ import annotations

import ctypes
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from symilc.errors import SymilcTypeError, SymilcValueError, existing_file, output_file
from symilc.files import atomic_write, parse_json, read_npz, write_npz
from symilc.law_protocol import capabilities
from symilc.laws import LearningLaw, make_law
from symilc.problem import as_floats, check_problem, finite_float
from symilc.progress import progress_bar
from symilc.rates import contraction_rate
from symilc.results import Result, axes_for, decimated, shape, short, single_axes


def as_law(law, problem, gain=None) -> LearningLaw:
    """``law`` checked against ``problem``: a law object built for it (or for a problem with the same plant,
    sample grid and reference), or a name ("paper" | "d" | "p") made with ``gain``; else a SymilcError."""
    if isinstance(law, LearningLaw):
        if law.problem is not problem:
            other = law.problem
            same = (other.plant is problem.plant and law.count == problem.N + 1
                    and other.sample_time == problem.sample_time
                    and np.array_equal(law.reference, problem.reference_samples()))
            if not same:
                raise SymilcValueError("law", "was built for another problem (plant, sample grid or reference differ)",
                                       "build the law from the same problem you learn on")
        return law
    if isinstance(law, str):
        return make_law(law, problem, gain)
    raise SymilcTypeError("law", f"is a {type(law).__name__}", "give a law object (e.g. symilc.PaperLaw) or 'paper'|'d'|'p'")


def _check_options(noise, seeds, divergence_factor, checkpoint, checkpoint_every, seed_field: str = "seed") -> float:
    """The run's options checked before the first trial; returns the divergence factor as a float."""
    try:
        factor = float(divergence_factor)
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError("divergence_factor", f"is {divergence_factor!r}", "give a number > 0, e.g. 1e3") from exc
    if not (np.isfinite(factor) and factor > 0):
        raise SymilcValueError("divergence_factor", f"is {factor}", "give a finite number > 0, e.g. 1e3")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, (int, np.integer)) or checkpoint_every < 1:
        raise SymilcValueError("checkpoint_every", f"is {checkpoint_every!r}", "give a positive whole number of iterations")
    for seed in seeds:
        if isinstance(seed, np.random.SeedSequence):
            continue
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise SymilcTypeError(seed_field, f"holds {seed!r}", f"give None or whole numbers, e.g. {seed_field}=0")
        if seed is not None and seed < 0:
            raise SymilcValueError(seed_field, f"holds {seed!r}", f"give None or whole numbers >= 0, e.g. {seed_field}=0")
    if any(noise) and any(seed is None for seed in seeds):
        raise SymilcValueError(seed_field, "is None while noise is nonzero",
                               f"pass {seed_field}=... so the noise can be reproduced")
    if checkpoint is not None:
        if not isinstance(checkpoint, (str, Path)):
            raise SymilcTypeError("checkpoint", f"is a {type(checkpoint).__name__}", "give a file path (.npz) or None")
        output_file(checkpoint, "checkpoint", (".npz",), "run")
    return factor


def as_noise(noise) -> tuple[float, float]:
    """``noise`` (None, one std, (state_std, output_std) or {"state": .., "output": ..}) as two stds >= 0."""
    if noise is None:
        return 0.0, 0.0
    if isinstance(noise, dict):
        noise = (noise.get("state", 0.0), noise.get("output", 0.0))
    try:
        state, output = (float(v) for v in (noise if np.ndim(noise) else (noise, noise)))
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError("noise", f"is {noise!r}", "give None, a std, or (state_std, output_std)") from exc
    if not (np.isfinite(state) and np.isfinite(output) and state >= 0 and output >= 0):
        raise SymilcValueError("noise", f"is ({state}, {output})", "give non-negative finite standard deviations")
    return state, output


def _check_tol(tol) -> float | None:
    if tol is None:
        return None
    fix = "give a finite tolerance on sup|e_K| > 0, e.g. 1e-3"
    tol = finite_float(tol, "tol", fix)
    if tol <= 0:
        raise SymilcValueError("tol", f"is {tol}", fix)
    return tol


def check_iterations(iterations) -> int:
    """``iterations`` as a positive int (the number of trials of a run), else a SymilcValueError naming it."""
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise SymilcValueError("iterations", f"is {iterations!r}", "give a positive whole number of trials, e.g. 300")
    return int(iterations)


def settled_iteration(error_sup, tol: float) -> int | None:
    """The first iteration (1-based) from which ``error_sup`` (one value per iteration) stays below ``tol``
    (non-finite values are not below), or None when its last value is not."""
    err = np.asarray(error_sup, dtype=float)
    below = np.isfinite(err) & (err < tol)
    if not below.size or not below[-1]:
        return None
    above = np.flatnonzero(~below)
    return int(above[-1] + 2) if above.size else 1


RISEN = 2.0   # a last quarter whose median is this many times the run's best is no floor: noise and a Q-filter's fixed
              # point keep sup|e| scattered about its floor, they do not double it
TREND_RUN = 8   # fewer iterations have no last quarter to read a floor or a rise after the best from


@dataclass(frozen=True)
class ErrorTrend:
    """What a run's sup|e_k| did (``error_trend``).

    ``kind``: "diverged" (a value not finite); "rising" (it fell to ``best`` at iteration ``best_iteration`` and the
    median of its last quarter after that lies above RISEN times it, or it ends above its start: growth, not a
    floor); "settled" (it stopped falling: its last value above 0.9 times the value three quarters of the way
    through, and no rise); "unclear" (fewer than TREND_RUN values, not ending above the start nor at the
    smallest: too few to tell a floor from a rise); "falling". ``last`` is the last value, ``floor`` the largest of
    the last quarter (a tolerance above it is met by the same run)."""

    kind: str
    best: float
    best_iteration: int
    last: float
    floor: float

    def growth(self) -> str:
        """How a "rising" run's error grew, in words: from its start, or after falling to its best."""
        if self.best_iteration == 1:
            return f"sup|e| grew from {self.best:.3g} (k = 1) to {self.last:.3g}"
        return f"sup|e| fell to {self.best:.3g} (k = {self.best_iteration}) and then grew to {self.last:.3g}"


def error_trend(error_sup) -> ErrorTrend:
    """The ``ErrorTrend`` of a run's sup|e_k| (one value per iteration, at least one)."""
    sup = np.asarray(error_sup, dtype=float)
    if not np.all(np.isfinite(sup)):
        return ErrorTrend("diverged", float("nan"), 0, float(sup[-1]), float("nan"))
    k, start = int(np.argmin(sup)), (3 * sup.size) // 4
    best, last, floor = float(sup[k]), float(sup[-1]), float(sup[start:].max())
    after = sup[max(start, k + 1):]   # the last quarter's values after the best
    if sup.size >= TREND_RUN and after.size and float(np.median(after)) > RISEN * best or sup[-1] > sup[0]:
        kind = "rising"
    elif sup.size >= TREND_RUN and sup[-1] > 0.9 * sup[(3 * sup.size) // 4]:
        kind = "settled"
    elif sup.size < TREND_RUN and k + 1 < sup.size:
        kind = "unclear"
    else:
        kind = "falling"
    return ErrorTrend(kind, best, k + 1, last, floor)


NORMS = ("error_sup", "error_rms", "error_change", "input_change")
KEEP_MODES = ("summary", "last", "all")


def _as_keep(keep, iterations: int):
    """"summary" | "last" | "all", or the set of 0-based iterations from a list of 1-based ones."""
    if isinstance(keep, str):
        if keep not in KEEP_MODES:
            raise SymilcValueError("keep", f"is {keep!r}", f"use one of {', '.join(KEEP_MODES)} or a list of iterations")
        return keep
    try:
        wanted = [int(k) for k in keep if not isinstance(k, bool) and int(k) == k]
        ok = len(wanted) == len(keep)
    except (TypeError, ValueError):
        ok = False
    if not ok or not all(1 <= k <= iterations for k in wanted):
        raise SymilcValueError("keep", f"is {keep!r}",
                               f"give 'summary', 'last', 'all' or whole iterations from 1 to {iterations}")
    return {k - 1 for k in wanted}


def _norm(name: str) -> property:
    """The per-iteration norm ``name`` of NORMS (defined in ILCResult's docstring) as a read-only array."""
    return property(lambda self: self.norms[name], doc=f"``norms[{name!r}]``, one value per iteration.")


@dataclass(repr=False)
class ILCResult(Result):
    """What one learning run did over iterations k = 1..K (array index 0 is the first trial).

    Every iteration: ``x0`` (K, n) the initial states, ``error_sup`` (K,) = max_i ||e_k[i]||_inf,
    ``error_rms`` (K,) = the RMS of all entries of e_k, ``error_change`` (K-1,) = ||e_{k+1} - e_k||_2
    (all entries) and ``input_change`` (K-1,) = max |u_{k+1} - u_k|, all computed on the full trials.
    The trials kept (``learn(..., keep=...)``; by default the first, the worst and the last, which is
    what the report shows): ``kept`` their 0-based iterations (increasing), ``e`` = y_d - y_k,
    ``u`` (the inputs applied) and ``y`` (the measured outputs), each (len(kept), N+1, .).
    ``trial(k)`` is one of them by its 1-based number. Built from ``e``, ``u`` alone (``kept`` None),
    every iteration is taken as kept and the norms are computed. ``trial_error`` (K,): every trial's own error
    estimate (``SimulationResult.error_estimate``; NaN where the simulator has none), or None when not recorded.
    """

    timepts: np.ndarray
    e: np.ndarray
    u: np.ndarray
    y: np.ndarray
    x0: np.ndarray
    delay: float
    success: bool
    message: str
    metadata: dict = field(default_factory=dict)
    kept: np.ndarray | None = None
    norms: dict | None = None
    trial_error: np.ndarray | None = None

    def __post_init__(self):
        if self.kept is None:
            self.kept = np.arange(self.e.shape[0])
        self.kept = np.asarray(self.kept, dtype=int)
        if self.norms is None:
            if self.kept.size != self.x0.shape[0]:
                raise SymilcValueError("norms", "are missing while not every trial is kept",
                                       "pass the per-iteration norms, or every trial")
            e, u = np.asarray(self.e, dtype=float), np.asarray(self.u, dtype=float)
            self.norms = {"error_sup": np.max(np.abs(e), axis=(1, 2)) if e.size else np.zeros(0),
                          "error_rms": np.sqrt(np.mean(e ** 2, axis=(1, 2))) if e.size else np.zeros(0),
                          "error_change": np.sqrt(np.sum(np.diff(e, axis=0) ** 2, axis=(1, 2))),
                          "input_change": (np.max(np.abs(np.diff(u, axis=0)), axis=(1, 2)) if len(u) > 1
                                           else np.zeros(0))}
        self.norms = {k: np.asarray(self.norms[k], dtype=float) for k in NORMS}
        if self.trial_error is not None:
            self.trial_error = np.asarray(self.trial_error, dtype=float)

    @property
    def iterations(self) -> int:
        return int(self.norms["error_sup"].size)

    error_sup = _norm("error_sup")
    error_rms = _norm("error_rms")
    error_change = _norm("error_change")
    input_change = _norm("input_change")

    def trial(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u_k, y_k, e_k) of iteration k (1-based), if it was kept."""
        rows = np.flatnonzero(self.kept == int(k) - 1)
        if not rows.size:
            raise SymilcValueError("k", f"iteration {k} was not kept (kept: {(self.kept + 1).tolist()})",
                                   f"run learn(..., keep=[{k}]) or keep='all'")
        j = int(rows[0])
        return self.u[j], self.y[j], self.e[j]

    def lambda_norm(self, lam: float) -> np.ndarray:
        """sup_t e^{-lam t} ||e_k(t)||_inf per iteration (the paper's lambda-norm); needs every trial kept."""
        if self.kept.size != self.iterations:
            raise SymilcValueError("lambda_norm", f"needs every trial; this run kept {self.kept.size} of "
                                   f"{self.iterations}", "run learn(..., keep='all')")
        weight = np.exp(-float(lam) * self.timepts)
        return np.max(weight[None, :] * np.max(np.abs(self.e), axis=2), axis=1)

    def iterations_to(self, tol: float) -> int | None:
        """The first iteration (1-based) from which sup|e_k| stays below ``tol``, or None."""
        return settled_iteration(self.error_sup, tol)

    def summary(self) -> dict:
        sup = self.error_sup
        return {"success": bool(self.success), "message": self.message, "iterations": self.iterations,
                "delay": self.delay, "error_sup": sup.tolist(), "error_rms": self.error_rms.tolist(),
                "first_error_sup": float(sup[0]) if sup.size else None,
                "final_error_sup": float(sup[-1]) if sup.size else None, **self.metadata}

    # --- persistence --------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """One .npz file: the arrays plus the JSON metadata (delay, success, message, law, ...); its folder must exist."""
        path = output_file(path, "result file", (".npz",), "run")
        meta = {"delay": self.delay, "success": bool(self.success), "message": self.message, **self.metadata}
        with atomic_write(path) as fh:
            errors = {} if self.trial_error is None else {"trial_error": self.trial_error}
            write_npz(fh, dict(timepts=self.timepts, e=self.e, u=self.u, y=self.y, x0=self.x0, kept=self.kept,
                               metadata=np.array(json.dumps(meta)), **self.norms, **errors), compress=True)
        return path

    @classmethod
    def load(cls, path) -> ILCResult:
        fix = "give a file written by ILCResult.save"
        path = existing_file(path, "result file", fix)
        names = ("metadata", "timepts", "e", "u", "y", "x0", "kept", "trial_error", *NORMS)
        arrays = read_npz(path, "result file", fix, dict.fromkeys(names), optional=("kept", "trial_error", *NORMS),
                          text=("metadata",))
        meta = parse_json(str(arrays.pop("metadata")), repr(str(path)), "result file", fix)
        if not isinstance(meta, dict) or not {"delay", "success", "message"} <= set(meta):
            raise SymilcValueError("result file", f"{str(path)!r} is not an ILCResult (its metadata)", fix)
        norms = {k: arrays.pop(k) for k in NORMS if k in arrays}
        if "kept" in arrays:   # files of symilc before the kept trials have neither: every trial, norms computed
            if len(norms) != len(NORMS):
                raise SymilcValueError("result file", f"{str(path)!r} lacks the arrays "
                                       f"{[k for k in NORMS if k not in norms]}", fix)
            arrays["norms"] = norms
        delay, success, message = meta.pop("delay"), meta.pop("success"), meta.pop("message")
        return cls(delay=delay, success=success, message=message, metadata=meta, **arrays)

    def __repr__(self) -> str:
        sup = self.error_sup
        errors = f", sup|e| {sup[0]:.3g} -> {sup[-1]:.3g}" if sup.size else ""
        return (f"ILCResult({self.iterations} iterations, tau = {self.delay:g}, e {shape(self.e)}{errors}, "
                f"success={self.success}: {short(self.message, 60)!r})")

    def plot(self, ax=None, label: str | None = None):
        """sup|e_k| against k (log scale), y_k against y_d, and u_k, for the first and last kept trials
        (long trials decimated for drawing).

        Parameters
        ----------
        ax : None, one Axes or three Axes
            None: a new figure with the three panels. One Axes: the error norms only.
        label : str, optional
            Legend entry of the error-norm curve (default the delay).

        Returns
        -------
        matplotlib.figure.Figure
        """
        axes = axes_for(ax, 3, (7, 8))
        k = np.arange(1, self.iterations + 1)
        a = axes[0]
        a.semilogy(k, self.error_sup, label=label or f"$\\tau$ = {self.delay:g}")
        a.set_xlabel("iteration k")
        a.set_ylabel(r"$\sup_t |e_k(t)|$")
        a.grid(True, which="both", alpha=0.3)
        if label is None:
            if self.metadata.get("tol") is not None:
                a.axhline(self.metadata["tol"], color="k", lw=0.8, ls=":", label=f"tol = {self.metadata['tol']:g}")
            a.legend(fontsize=8)
            a.set_title(short(self.message, 110), fontsize=8)
        if len(axes) >= 3 and self.kept.size:
            picks = [(int(self.kept[row]), row) for row in sorted({0, self.kept.size - 1})]   # first and last kept
            y_d = self.y[0] + self.e[0]
            t = self.timepts
            for j in range(y_d.shape[1]):
                axes[1].plot(*decimated(t, y_d[:, j]), "k--", lw=1, label=f"$y_{{d,{j + 1}}}$")
                for kk, row in picks:
                    axes[1].plot(*decimated(t, self.y[row, :, j]), label=f"$y_{{{kk + 1},{j + 1}}}$")
            for j in range(self.u.shape[2]):
                for kk, row in picks:
                    axes[2].plot(*decimated(t, self.u[row, :, j]), label=f"$u_{{{kk + 1},{j + 1}}}$")
            axes[1].set_ylabel("$y_k(t)$, $y_d(t)$")
            axes[2].set_ylabel("$u_k(t)$")
            for a in axes[1:3]:
                a.set_xlabel("t [s]")
                a.grid(True, alpha=0.3)
                a.legend(fontsize=7, ncol=4)
        return axes[0].figure


@dataclass(repr=False)
class SweepResult(Result):
    """The same learning run for many (delay, seed) pairs: ``runs`` in the order of ``delays``/``seeds``."""

    delays: np.ndarray
    seeds: list
    runs: list

    @property
    def error_sup(self) -> np.ndarray:
        """(runs, K) sup|e_k| per run, NaN after a run stopped."""
        K = max(r.iterations for r in self.runs)
        out = np.full((len(self.runs), K), np.nan)
        for j, r in enumerate(self.runs):
            out[j, :r.iterations] = r.error_sup
        return out

    @property
    def success(self) -> bool:
        return all(r.success for r in self.runs)

    @property
    def message(self) -> str:
        """One line per run: its delay, seed and message."""
        return "\n".join(f"tau = {r.delay:g}" + ("" if s is None else f", seed {s}") + f": {r.message}"
                         for r, s in zip(self.runs, self.seeds, strict=True))

    def __repr__(self) -> str:
        ok = sum(r.success for r in self.runs)
        return (f"SweepResult({len(self.runs)} runs, delays {np.round(self.delays, 6).tolist()}, "
                f"{ok}/{len(self.runs)} succeeded)")

    def plot(self, ax=None):
        """sup|e_k| against k for every run on one Axes (``ax`` or a new one); returns the Figure."""
        a = single_axes(ax)
        for r, s in zip(self.runs, self.seeds, strict=True):
            r.plot(a, label=f"$\\tau$ = {r.delay:g}" + ("" if s is None else f", seed {s}"))
        a.legend(fontsize=7)
        return a.figure


def _verdict(sup: np.ndarray, tol: float | None = None) -> tuple[bool, str]:
    """(success, message) of a run that went all the way.

    With ``tol``: it succeeds exactly when its last error sup|e_K| <= tol. Without: only when it ends
    below its first error. A run that ends above both its first error and ten times its smallest one
    is reported as growing."""
    K, k_min = sup.size, int(np.argmin(sup))
    text = (f"ran {K} iterations: sup|e| {sup[0]:.3g} (k = 1) -> {sup[-1]:.3g} (k = {K}); "
            f"smallest {sup[k_min]:.3g} at k = {k_min + 1}")
    if tol is not None:
        below = sup <= tol
        since = int(K - np.argmin(below[::-1])) + 1 if not below.all() else 1
        if sup[-1] <= tol:
            return True, text + f"; met the tolerance: sup|e_K| <= tol = {tol:g} (below it from k = {since})"
        growing = sup[-1] > max(sup[0], 10.0 * sup[k_min])
        return False, text + (f"; NOT met: sup|e_K| = {sup[-1]:.3g} > tol = {tol:g}"
                              + ("; the error is growing" if growing else ""))
    if sup[-1] > max(sup[0], 10.0 * sup[k_min]):
        window = min(50, K - 1)
        rate = contraction_rate(sup[-1 - window:], minimum=1)
        return False, text + (f"; NOT converged: growing by a factor {rate.rate:.3g} per iteration over "
                              f"k = {K - window + rate.start}..{K - window + rate.stop}")
    if K > 1 and not sup[-1] < sup[0]:
        return False, text + "; NOT converged: the last error is not below the first"
    return True, text


class _Trials:
    """What one run records, trial by trial: the norms of every trial and the trials ``keep`` asks for."""

    def __init__(self, keep, count: int, m: int, r: int, n: int):
        self.keep, self.shape = keep, (count, m, r, n)
        self.norms = {k: [] for k in NORMS}
        self.x0, self.stored = [], {}
        self.errors: list[float] = []   # every trial's own error estimate (NaN: none)
        self.inaccurate: list[int] = []   # the trials whose estimate exceeded the tolerance (0-based)
        self.last = self.worst = None
        self.worst_sup = -np.inf

    def add(self, k: int, u: np.ndarray, y: np.ndarray, e: np.ndarray, x0: np.ndarray, sim) -> float:
        """Record trial k (0-based) and its SimulationResult ``sim``; returns its sup|e|. ``u``, ``y`` and ``e`` are
        kept as they are (the trial's own arrays, never changed afterwards: no copies of long trials)."""
        self.errors.append(np.nan if sim.error_estimate is None else float(sim.error_estimate))
        if sim.inaccurate:
            self.inaccurate.append(k)
        sup = float(np.max(np.abs(e)))
        self.norms["error_sup"].append(sup)
        self.norms["error_rms"].append(float(np.sqrt(np.mean(e ** 2))))
        if self.last is not None:
            u_prev, _, e_prev = self.last[1]
            self.norms["error_change"].append(float(np.sqrt(np.sum((e - e_prev) ** 2))))
            self.norms["input_change"].append(float(np.max(np.abs(u - u_prev))))
        self.x0.append(np.array(x0, dtype=float))
        trial = (u, y, e)
        if self.keep == "all" or (isinstance(self.keep, set) and k in self.keep) or (self.keep == "summary" and k == 0):
            self.stored[k] = trial
        if self.keep == "summary" and sup > self.worst_sup:
            self.worst_sup, self.worst = sup, (k, trial)
        self.last = (k, trial)
        return sup

    def result(self, timepts, delay: float, success: bool, message: str, meta: dict) -> ILCResult:
        rows = dict(self.stored)
        for extra in ((self.last, self.worst) if self.keep == "summary" else (self.last,) if self.keep == "last" else ()):
            if extra is not None:
                rows[extra[0]] = extra[1]
        kept = sorted(rows)
        count, m, r, n = self.shape
        stack = lambda j, width: (np.stack([rows[k][j] for k in kept]) if kept  # noqa: E731
                                  else np.zeros((0, count, width)))
        x0 = np.array(self.x0) if self.x0 else np.zeros((0, n))
        if self.inaccurate:   # never silently: the run says which trials' simulation exceeded its tolerance
            worst = int(np.nanargmax(self.errors))
            last = self.inaccurate[-1] == len(self.errors) - 1
            message += (f"; {len(self.inaccurate)} of {len(self.errors)} trials' simulations are inaccurate (their own "
                        f"error estimate exceeds the tolerance; the largest {self.errors[worst]:.2g} at iteration "
                        f"{worst + 1}{', the last one among them' if last else ''}): give more --substeps, "
                        "--method implicit or a smoother input")
            success = success and not last
        return ILCResult(timepts, stack(2, r), stack(0, m), stack(1, r), x0, delay, success, message, meta,
                         kept=np.array(kept, dtype=int), norms={k: np.array(v) for k, v in self.norms.items()},
                         trial_error=np.array(self.errors, dtype=float))


TRIM_BYTES = 2 ** 20   # trials at least this large (all runs of a batch) give freed heap pages back every iteration


def _heap_trimmer(trial_bytes: int):
    """glibc's ``malloc_trim(0)`` when a batch of trials holds at least ``TRIM_BYTES``, else (or without glibc) a no-op.

    Every iteration frees and allocates trial-sized arrays (inputs, outputs, the law's filter passes)
    between the long-lived ones (the loop's state, the kept trials). glibc serves them from its heap once
    its mmap threshold has grown past their size, and the holes they leave are not given back: at
    N = 200 000 (well-posed model, 100 iterations) the peak RSS was 1.02 GB, with the trim 0.43 GB (what
    is alive), in the same time (``benchmarks/scaling.py``).
    """
    if trial_bytes >= TRIM_BYTES:
        try:
            trim = ctypes.CDLL(None).malloc_trim
        except (AttributeError, OSError, TypeError):   # not glibc
            return lambda: None
        trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
        return lambda: trim(0)
    return lambda: None


def _seed_record(seed):
    """A seed as JSON holds it: None, an int, or [entropy, *spawn_key] of a numpy SeedSequence."""
    return [seed.entropy, *seed.spawn_key] if isinstance(seed, np.random.SeedSequence) else seed


def _run(problem, law: LearningLaw, iterations: int, delays, seeds, disturbances: bool, noise, divergence_factor,
         progress, checkpoint, checkpoint_every, simulate_many, keep, tol=None, params=None) -> list[ILCResult]:
    """The loop shared by learn and learn_sweep; ``simulate_many(u, x0, state_noise, output_noise)`` runs a batch.
    ``params``: the plant parameters of the batch's runs, (n_p,) or (B, n_p) (None: nominal), recorded in each
    run's ``metadata["params"]`` ({name: value}).

    Memory: O(B N) for the current trials plus the kept ones, whatever the number of iterations (large
    trials: freed heap pages are given back every iteration, ``_heap_trimmer``).
    """
    B, count = len(delays), problem.N + 1
    n, m, r = problem.plant.n, problem.plant.m, problem.plant.r
    state_std, output_std = noise
    rngs = [np.random.default_rng(s) for s in seeds]
    u = np.broadcast_to(problem.u0, (B, count, m)).copy()
    x0 = np.broadcast_to(problem.x0, (B, n)).copy()
    y_now = np.zeros((B, count, r))
    records = [_Trials(keep, count, m, r, n) for _ in range(B)]
    active = np.ones(B, dtype=bool)
    stop = [None] * B
    bar = progress_bar(iterations, "learn", progress)
    meta = {"law": law.describe(), "problem": problem.name, "disturbances": bool(disturbances), "tol": tol,
            "noise": {"state": state_std, "output": output_std}, "divergence_factor": divergence_factor}
    extra = capabilities(law).extra_trials   # experiments besides the trial itself, per update
    names = [q.name for q in problem.plant.parameters]
    rows = np.broadcast_to(problem.plant.nominal_params if params is None else np.asarray(params, dtype=float),
                           (B, len(names)))
    ran_at = [{nm: float(v) for nm, v in zip(names, row, strict=True)} for row in rows]
    extra_run = np.zeros(B, dtype=int)

    def results() -> list[ILCResult]:
        out = []
        for b, rec in enumerate(records):
            sup = np.array(rec.norms["error_sup"])
            if stop[b] is not None or not sup.size:
                success, message = False, stop[b] or "no trial ran"
            else:
                success, message = _verdict(sup, tol)
            counted = {"experiments": int(len(rec.norms["error_sup"]) + extra_run[b])} if extra else {}
            out.append(rec.result(problem.timepts, float(delays[b]), success, message,
                                  {**meta, "seed": _seed_record(seeds[b]), "params": ran_at[b], **counted}))
        return out

    first_sup = np.ones(B)
    trim = _heap_trimmer(B * count * (n + m + r) * 8)
    for k in range(iterations):
        sn = np.stack([g.normal(0.0, state_std, (count, n)) for g in rngs]) if state_std > 0 else None
        on = np.stack([g.normal(0.0, output_std, (count, r)) for g in rngs]) if output_std > 0 else None
        sims = simulate_many(u, x0, sn, on)
        sups = []
        for b in np.flatnonzero(active):
            sim = sims[b]
            usable = sim.success or sim.inaccurate   # an inaccurate trial's outputs are kept, and the run says so
            y = np.asarray(sim.y, dtype=float).reshape(count, r) if usable else None
            e = None if y is None else law.reference - y
            if y is None or not np.all(np.isfinite(e)):
                stop[b] = (f"diverged at iteration {k + 1}: the trial's simulation failed ({sim.message})"
                           if not usable else f"diverged at iteration {k + 1}: the measured output is not finite")
                active[b] = False
                continue
            y_now[b] = y
            sup = records[b].add(k, sim.u, y, e, x0[b], sim)   # sim.u: the trial's own copy of u[b]
            sups.append(sup)
            if k == 0:
                first_sup[b] = max(1.0, sup)
            elif sup > divergence_factor * first_sup[b]:
                stop[b] = (f"diverged at iteration {k + 1}: sup|e| = {sup:.3g} exceeds {divergence_factor:g} x "
                           f"max(1, sup|e_1|) = {divergence_factor * first_sup[b]:.3g}")
                active[b] = False
        if not active.any():
            break
        if k + 1 < iterations:
            idx = np.flatnonzero(active)
            if extra:
                idx, measured = _experiments(law, u, x0, y_now, idx, simulate_many, rngs, noise, k, stop, active)
                extra_run[idx] += extra
                u_next, x0_next = law.update(u[idx], y_now[idx], x0[idx], experiments=measured) if idx.size \
                    else (u[idx], x0[idx])
            else:
                u_next, x0_next = law.update(u[idx], y_now[idx], x0[idx])
            u[idx], x0[idx] = u_next, x0_next
        bar.set_postfix_str(f"sup|e| = {max(sups):.3g}", refresh=False)
        bar.update()
        trim()
        if checkpoint is not None and (k + 1) % checkpoint_every == 0:
            _checkpoint(results(), checkpoint)
    bar.close()
    out = results()
    if checkpoint is not None:
        _checkpoint(out, checkpoint)
    return out


def _experiments(law, u, x0, y_now, idx, simulate_many, rngs, noise, k, stop, active):
    """Run the law's extra experiments for the active runs ``idx`` (each with fresh noise); (runs whose
    experiments all ran, [their measured outputs per experiment]). A failed experiment stops its run."""
    count, r = y_now.shape[1:]
    state_std, output_std = noise
    measured = []
    for u_e, x0_e in law.experiment_inputs(u[idx], y_now[idx], x0[idx]):
        full_u, full_x0 = u.copy(), x0.copy()
        full_u[idx], full_x0[idx] = u_e, x0_e
        sn = np.stack([g.normal(0.0, state_std, (count, x0.shape[1])) for g in rngs]) if state_std > 0 else None
        on = np.stack([g.normal(0.0, output_std, (count, r)) for g in rngs]) if output_std > 0 else None
        sims = simulate_many(full_u, full_x0, sn, on)
        ys = np.zeros((len(idx), count, r))
        for j, b in enumerate(idx):
            if not (sims[b].success or sims[b].inaccurate):   # an inaccurate one is kept, as in the run
                stop[b] = (f"diverged at iteration {k + 1}: an experiment of the law's update failed "
                           f"({sims[b].message})")
                active[b] = False
                continue
            ys[j] = np.asarray(sims[b].y, dtype=float).reshape(count, r)
        measured.append(ys)
    ran = active[idx]
    return idx[ran], [ys[ran] for ys in measured]


def _checkpoint(runs: list[ILCResult], path) -> None:
    path = Path(path)
    if len(runs) == 1:
        runs[0].save(path)
    else:
        for j, run in enumerate(runs):
            run.save(path.with_name(f"{path.stem}_{j}{path.suffix or '.npz'}"))


def learn(problem, law="paper", iterations: int = 300, delay: float | None = None, disturbances: bool = True,
          seed=None, noise=None, gain=None, divergence_factor: float = 1e3, progress: bool | None = None,
          checkpoint=None, checkpoint_every: int = 25, keep="summary", tol: float | None = None,
          substeps: int | None = None, steps=None, params=None) -> ILCResult:
    """Run ``iterations`` trials of the law on the simulated plant at the true ``delay`` and parameters ``params``.

    Parameters
    ----------
    problem : Problem
        The plant and task.
    law : LearningLaw or str
        A law object, or "paper" | "d" | "p" (then ``gain`` is its L).
    iterations : int
        The number of trials K.
    delay : float, optional
        The true tau (default the problem's).
    disturbances : bool
        Add the plant's w and v.
    seed : int, optional
        Seed of the per-trial noise (required when ``noise`` is nonzero).
    noise : float or (float, float), optional
        Fresh state/output noise every trial (standard deviations).
    gain : optional
        The L of a law given by name (anything ``as_gain`` accepts; default the model's).
    divergence_factor : float
        A trial whose sup|e| exceeds this times max(1, sup|e_1|) stops the run as divergent.
    progress : bool, optional
        A bar on stderr (None: only when stderr is a terminal).
    checkpoint : str or os.PathLike, optional
        Save the result there (atomically) every ``checkpoint_every`` iterations, so a long run is never lost.
    checkpoint_every : int
        Iterations between checkpoints.
    keep : str or list of int
        Which trials (u, y, e) the result holds: "summary" (the first, the worst and the last: what the
        report shows), "last", "all", or a list of 1-based iterations; the norms of every trial are kept
        whatever ``keep`` says, so memory does not grow with the iterations.
    tol : float, optional
        The run succeeds exactly when its last sup|e_K| <= tol (None: when it ends below its first error).
    substeps : int, optional
        RK4 steps per sample interval of every trial (default: chosen from the plant's stiffness,
        ``symilc.simulation.step_choice``).
    steps : StepPolicy, optional
        The accuracy, budget and method (RK4, the implicit step, or "auto") of every trial's step
        (default ``StepPolicy()``; see ``symilc.simulate``).
    params : array_like, optional
        The true plant's parameters (n_p,) (default nominal); the law keeps its nominal model.

    Returns
    -------
    ILCResult
        e, u, y, x0 per iteration, error norms, ``success`` and ``message``; ``metadata["params"]`` the
        parameters it ran at ({name: value}).
    """
    from symilc.simulation import simulate

    problem = check_problem(problem)
    iterations = check_iterations(iterations)
    keep = _as_keep(keep, iterations)
    noise = as_noise(noise)
    divergence_factor = _check_options(noise, [seed], divergence_factor, checkpoint, checkpoint_every)
    tol = _check_tol(tol)
    law = as_law(law, problem, gain)
    delay = problem.delay if delay is None else problem.check_delay(delay)
    params = _per_run_params(problem, params, 1)

    def simulate_many(u, x0, sn, on):
        return [simulate(problem, u[0], x0=x0[0], delay=delay, disturbances=disturbances, substeps=substeps,
                         steps=steps, params=params, state_noise=None if sn is None else sn[0],
                         output_noise=None if on is None else on[0])]

    return _run(problem, law, iterations, [delay], [seed], disturbances, noise, divergence_factor, progress,
                checkpoint, checkpoint_every, simulate_many, keep, tol, params)[0]


def learn_sweep(problem, law="paper", iterations: int = 300, delays=None, seeds=None, disturbances: bool = True,
                noise=None, gain=None, divergence_factor: float = 1e3, progress: bool | None = None,
                checkpoint=None, checkpoint_every: int = 25, keep="summary", tol: float | None = None, params=None,
                build: str = "auto") -> SweepResult:
    """The same learning run for every (delay, seed[, params]) at once, through ``simulate_batch``.

    Parameters
    ----------
    problem, law, iterations, disturbances, noise, gain, divergence_factor, progress, checkpoint,
    checkpoint_every, keep, tol
        As for ``learn``.
    delays : array_like, optional
        True delays (default tau1, mid, tau2), broadcast against ``seeds``.
    seeds : array_like, optional
        Noise seeds (whole numbers or numpy SeedSequences), one per run.
    params : array_like, optional
        The plant parameters: (n_p,) for every run or (B, n_p), one row per run (default nominal).
    build : str
        The simulator build of every trial, as for ``simulate_batch`` (default "auto").

    Returns
    -------
    SweepResult
        One ILCResult per (delay, seed) pair.
    """
    from symilc.simulation import BUILDS, simulate_batch

    problem = check_problem(problem)
    iterations = check_iterations(iterations)
    keep = _as_keep(keep, iterations)
    tau1, tau2 = problem.delay_bounds
    delays = np.array([tau1, 0.5 * (tau1 + tau2), tau2]) if delays is None else np.atleast_1d(
        as_floats(delays, "delays", "give true delays within delay_bounds"))
    for tau in delays:
        problem.check_delay(tau, "delays")
    seeds = [None] if seeds is None else list(np.atleast_1d(seeds))
    if len(seeds) not in (1, len(delays)) and len(delays) != 1:
        raise SymilcValueError("seeds", f"has {len(seeds)} entries for {len(delays)} delays",
                               "give one seed, or one per delay")
    count = max(len(delays), len(seeds))
    delays = np.broadcast_to(delays, (count,)).copy()
    seeds = [seeds[0]] * count if len(seeds) == 1 else seeds
    noise = as_noise(noise)
    divergence_factor = _check_options(noise, seeds, divergence_factor, checkpoint, checkpoint_every, "seeds")
    tol = _check_tol(tol)
    seeds = [s if s is None or isinstance(s, np.random.SeedSequence) else int(s) for s in seeds]
    params = _per_run_params(problem, params, count)
    if build not in BUILDS:
        raise SymilcValueError("build", f"is {build!r}", f"use one of {', '.join(BUILDS)}")
    law = as_law(law, problem, gain)

    def simulate_many(u, x0, sn, on):
        return simulate_batch(problem, u, x0=x0, delay=delays, disturbances=disturbances, params=params,
                              state_noise=sn, output_noise=on, build=build)

    runs = _run(problem, law, iterations, delays, seeds, disturbances, noise, divergence_factor, progress,
                checkpoint, checkpoint_every, simulate_many, keep, tol, params)
    return SweepResult(delays, [_seed_record(s) for s in seeds], runs)


def _per_run_params(problem, params, count: int) -> np.ndarray | None:
    """``params`` as (n_p,) or (count, n_p) finite values (None: nominal), else a SymilcValueError."""
    if params is None:
        return None
    n_p = len(problem.plant.parameters)
    fix = f"give {n_p} finite parameter values, or ({count}, {n_p}): one row per run"
    arr = as_floats(params, "params", fix)
    if arr.shape not in ((n_p,), (count, n_p)) or not np.all(np.isfinite(arr)):
        raise SymilcValueError("params", f"has shape {arr.shape} or non-finite entries", fix)
    return arr
