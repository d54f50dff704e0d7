"""``symilc reproduce seed``: the paper's Figures 1-4, run truthfully, and the same on the well-posed model.

Figures 1-4 of Section 4: sup_t |e_k(t)| per iteration k for tau in [0.02, 0.05] (Figs. 1, 2) and
[0.05, 0.08] (Figs. 3, 4), with (1, 3) and without (2, 4) the disturbances w, v, each at the true
delays tau1, mid and tau2. First on the shipped seed_example with the paper's L as printed, then on
wellposed_example with a gain meeting (7) and Q = Butterworth(4), 10 rad/s. Then: the stable
variant (the law diverges although (7) holds along x_d with the model's gain), the well-posed model
without Q (where (7) holds and the law still diverges), disturbances that change every trial, and the
paper's closing claim that tighter delay bounds converge faster (measured contraction per iteration for
bounds of different width around the same delay). Every caption states what was measured.

The well-posed gains, unless one is given: for each bound set, ``symilc.synthesize`` with a degree-3
Legendre L(t) and (7) imposed over the whole g_x polytope ("global", the design in docs/findings.md).
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np

from symilc.condition import condition
from symilc.errors import writable_folder
from symilc.files import save_figure, write_text
from symilc.gain import typed_gain
from symilc.laws import PaperLaw
from symilc.learning import ILCResult, learn, learn_sweep
from symilc.problem import Problem, load_problem
from symilc.rates import contraction_rate
from symilc.simulation import simulate
from symilc.synthesis import synthesize

BOUND_SETS = ((0.02, 0.05), (0.05, 0.08))
FIGURES = ((1, BOUND_SETS[0], True), (2, BOUND_SETS[0], False), (3, BOUND_SETS[1], True), (4, BOUND_SETS[1], False))
TOL = 1e-3
SIM_BOUNDS = (0.02, 0.08)  # the simulated problem holds every true delay; each law carries its own estimate


def rho_along_xd(problem: Problem, gain, bounds=None) -> np.ndarray:
    """rho(t_i) of (7) at the sample times along x_d, for the estimated ``bounds`` (default the problem's)."""
    return condition(problem, gain, timepts=problem.timepts, delay_bounds=bounds).rho


def caption_of(run: ILCResult, tol: float = TOL) -> str:
    """What one run did, in words: converged to what in how many iterations, or diverged where and why."""
    sup = run.error_sup
    head = f"tau = {run.delay:g}: "
    if not run.success:
        floor = f"; smallest sup|e| {np.min(sup):.3g}" if sup.size else ""
        return head + run.message + floor
    k = run.iterations_to(tol)
    if k is None:
        return head + f"bounded, not below {tol:g}: sup|e| {sup[0]:.3g} -> {sup[-1]:.3g} after {run.iterations} " \
                      f"iterations (smallest {np.min(sup):.3g})"
    return head + f"converged: sup|e| {sup[0]:.3g} -> {sup[-1]:.3g}, below {tol:g} from k = {k} " \
                  f"(peak {np.max(sup):.3g}; contraction {_run_rate(run):.3g} per iteration)"


def _run_rate(run: ILCResult, floor: float = 1e-9) -> float:
    """Asymptotic contraction per iteration of ||e_{k+1} - e_k||_2 (``symilc.rates.contraction_rate``: from 1e-2 x
    its peak down to ``floor`` x its peak, the geometric phase before round-off)."""
    return contraction_rate(run.error_change, floor=floor).rate


def _figure(runs: list[ILCResult], title: str, captions: list[str], path: Path, labels=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    for j, run in enumerate(runs):
        k = np.arange(1, run.iterations + 1)
        label = f"tau = {run.delay:g}" if labels is None else labels[j]
        ax.semilogy(k, run.error_sup, label=label + ("" if run.success else " (failed)"))
    ax.axhline(TOL, color="k", lw=0.6, ls=":", label=f"{TOL:g} (counted as converged)")
    ax.set_xlabel("iteration k")
    ax.set_ylabel(r"$\sup_t \|e_k(t)\|_\infty$")
    ax.set_title(textwrap.fill(title, 95), fontsize=8.5)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    lines = [textwrap.fill(c, 150, subsequent_indent="    ") for c in captions]
    fig.text(0.01, 0.01, "\n".join(lines), fontsize=6.5, va="bottom")
    fig.subplots_adjust(bottom=0.12 + 0.027 * sum(line.count("\n") + 1 for line in lines), top=0.9)
    save_figure(fig, path, dpi=130)
    plt.close(fig)


def wellposed_gains(problem: Problem) -> dict:
    """One gain meeting (7) per bound set (see the module doc): {bounds: Gain}."""
    gains = {}
    for bounds in BOUND_SETS:
        result = synthesize(problem.replace(delay_bounds=bounds, delay=None), structure="poly:3", scenarios="global")
        gains[bounds] = result.gain
        gains[bounds].info = {**gains[bounds].info, "method": "symilc.synthesize poly:3 global", "rho": result.rho,
                              "rho_along_xd": result.rho_xd}
    return gains


def _simulated(problem: Problem) -> Problem:
    """The problem with the bounds SIM_BOUNDS: itself when it has them, so its compiled trial serves every run."""
    return problem if problem.delay_bounds == SIM_BOUNDS else problem.replace(delay_bounds=SIM_BOUNDS, delay=None)


def _paper_figures(problem: Problem, gains: dict, q_filter, prefix: str, label: str, outdir: Path, iterations: int,
                   progress) -> list[dict]:
    entries = []
    p = _simulated(problem)
    for number, bounds, disturbances in FIGURES:
        law = PaperLaw(p, gains[bounds], q_filter=q_filter, delay_bounds=bounds)
        delays = [bounds[0], 0.5 * (bounds[0] + bounds[1]), bounds[1]]
        sweep = learn_sweep(p, law, iterations, delays=delays, disturbances=disturbances, progress=progress)
        captions = [caption_of(run) for run in sweep.runs]
        if not any(run.success for run in sweep.runs):
            first = min(float(run.error_sup[0]) for run in sweep.runs)
            ratio = min(float(np.min(run.error_sup) / run.error_sup[0]) for run in sweep.runs)
            sim = simulate(p, p.u0, delay=delays[1], disturbances=disturbances)
            x_end = ", ".join(f"{v:.3g}" for v in sim.x[-1])
            captions.append(f"no run converged: the first trial (u = 0) already ends at x(T) = [{x_end}] and misses "
                            f"y_d by sup|e_1| >= {first:.3g}; no iteration of any run brought the error below "
                            f"{ratio:.3g} x its first")
        rho = None
        if p.desired_state is not None:
            rho = float(np.max(rho_along_xd(p, law.gain, bounds)))
            gap = np.linalg.norm(sweep.runs[0].x0 - np.asarray(p.desired_state_fn(0.0)).ravel(), axis=1)
            k0 = np.flatnonzero(gap < 1e-12)
            captions.append(f"x_k(0) -> x_d(0) by law (6): |x_k(0) - x_d(0)| {gap[0]:.3g} -> {gap[-1]:.2g}"
                            + (f", below 1e-12 from k = {k0[0] + 1}" if k0.size else ""))
        what = f"{label}, tau in [{bounds[0]}, {bounds[1]}], {'with' if disturbances else 'without'} w, v"
        if rho is not None:
            what += f"; (7) along x_d: rho = {rho:.3g}"
        if law.gain.info.get("method"):
            what += f"; L: {law.gain.info['method']}" + (f", global rho* = {law.gain.info['rho']:.3g}"
                                                        if "rho" in law.gain.info else "")
        path = outdir / f"{prefix}_fig{number}.png"
        _figure(sweep.runs, f"Fig. {number}: {what}", captions, path)
        entries.append({"figure": str(path), "paper_figure": number, "model": problem.name, "bounds": list(bounds),
                        "disturbances": disturbances, "rho7_along_xd": rho, "captions": captions,
                        "runs": [{"delay": r.delay, "success": r.success, "message": r.message,
                                  "iterations": r.iterations, "iterations_to_1e-3": r.iterations_to(TOL),
                                  "error_sup": r.error_sup.tolist()} for r in sweep.runs]})
    return entries


def reproduce_seed(outdir="reports", iterations: int = 300, gain=None, progress: bool | None = None) -> dict:
    """Write the figures and ``reproduce_seed.json`` into ``outdir``; return the summary."""
    outdir = writable_folder(outdir, "outdir")   # symilc's one rule: output folders must exist
    seed = load_problem("seed_example")
    wellposed = _simulated(load_problem("wellposed_example"))  # one compiled trial for all its runs
    stable = load_problem("stable_variant")
    summary: dict = {"tolerance": TOL, "iterations": iterations, "figures": []}

    summary["figures"] += _paper_figures(seed, dict.fromkeys(BOUND_SETS), None, "seed",
                                         "seed example, the paper's L = diag(0.01, 0.02) B(t)",
                                         outdir, iterations, progress)
    gains = wellposed_gains(wellposed) if gain is None else dict.fromkeys(BOUND_SETS, typed_gain(gain, wellposed))
    wp_gain = gains[BOUND_SETS[0]]
    summary["wellposed_gains"] = {f"{b[0]}-{b[1]}": g.to_dict() for b, g in gains.items()}
    summary["figures"] += _paper_figures(wellposed, gains, 10.0, "wellposed",
                                         "well-posed model, L meeting (7), Q = Butterworth(4) 10 rad/s",
                                         outdir, iterations, progress)

    # without Q the same design diverges
    p = _simulated(wellposed)  # every run below names its true delays
    noq = learn_sweep(p, PaperLaw(p, wp_gain, delay_bounds=BOUND_SETS[0]), iterations, delays=[0.02, 0.035, 0.05],
                      disturbances=False, progress=progress)
    captions = [caption_of(r) for r in noq.runs]
    path = outdir / "wellposed_without_q.png"
    _figure(noq.runs, "well-posed model, same L, NO Q-filter, tau in [0.02, 0.05], without w, v", captions, path)
    summary["figures"].append({"figure": str(path), "model": wellposed.name, "q_filter": None, "captions": captions})

    # disturbances that change every trial
    noisy = learn_sweep(p, PaperLaw(p, wp_gain, q_filter=10.0, delay_bounds=BOUND_SETS[0]), iterations,
                        seeds=[1, 2, 3], delays=[0.035],
                        noise=(0.05, 0.01), progress=progress)
    captions = [caption_of(r) + f" (seed {s}; mean sup|e| over the last 100: {np.mean(r.error_sup[-100:]):.3g})"
                for r, s in zip(noisy.runs, noisy.seeds, strict=True)]
    path = outdir / "wellposed_trial_varying_noise.png"
    _figure(noisy.runs, "well-posed model with Q, w, v plus fresh noise every trial (state 0.05, output 0.01)",
            captions, path, labels=[f"tau = {r.delay:g}, noise seed {s}" for r, s in zip(noisy.runs, noisy.seeds,
                                                                                          strict=True)])
    summary["figures"].append({"figure": str(path), "model": wellposed.name, "noise": [0.05, 0.01],
                               "captions": captions})

    # the stable variant: the law diverges although (7) holds along x_d with the model's (least-squares) gain
    run = learn(stable, "paper", iterations, disturbances=False, progress=progress)
    rho_t = rho_along_xd(stable, None)
    fails = stable.timepts[rho_t >= 1]
    holds = (f"(7) along x_d with the model's L: rho = {rho_t[0]:.3g} at t = 0, sup {np.max(rho_t):.3g}; "
             + ("rho < 1 on all of [0, T]" if not fails.size else
                f"rho >= 1 from t = {fails[0]:.3g} s, so (7) holds only on [0, {fails[0] - stable.sample_time:.3g}]"))
    captions = [holds, caption_of(run)]
    path = outdir / "stable_variant.png"
    verdict7 = "meets (7) along x_d" if not fails.size else "fails (7) along x_d"
    _figure([run], f"stable variant, the model's least-squares L ({verdict7}), no Q", captions, path)
    summary["figures"].append({"figure": str(path), "model": stable.name, "rho7_along_xd_sup": float(np.max(rho_t)),
                               "rho7_first_failure": float(fails[0]) if fails.size else None, "captions": captions,
                               "success": run.success, "message": run.message})

    summary["delay_width"] = delay_width_study(wellposed, wp_gain, iterations, outdir, progress)
    write_text(outdir / "reproduce_seed.json", json.dumps(summary, indent=1))
    return summary


def delay_width_study(problem: Problem, gain, iterations: int, outdir: Path | None = None, progress=None) -> dict:
    """The paper's closing claim, tested at the true tau = 0.05: bounds of width 0, 0.02, 0.06 around it, and the
    paper's two sets (equal width 0.03, different mean); measured contraction per iteration, iterations to 1e-3."""
    cases = [(0.05, 0.05), (0.04, 0.06), (0.02, 0.08), *BOUND_SETS]
    rows = []
    runs = []
    p = _simulated(problem)
    for bounds in cases:
        delay = 0.05
        run = learn(p, PaperLaw(p, gain, q_filter=10.0, delay_bounds=bounds), iterations, delay=delay,
                    disturbances=False, progress=progress)
        runs.append(run)
        rows.append({"bounds": list(bounds), "width": round(bounds[1] - bounds[0], 12), "delay": delay,
                     "rate": _run_rate(run), "iterations_to_1e-3": run.iterations_to(TOL),
                     "success": run.success, "message": run.message})
    widths = rows[:3]
    spread = max(r["rate"] for r in widths) / min(r["rate"] for r in widths) - 1.0
    tighter_faster = widths[0]["rate"] < widths[1]["rate"] < widths[2]["rate"]
    rates = ", ".join(f"{r['rate']:.4g}" for r in widths)
    iters = ", ".join(str(r["iterations_to_1e-3"]) for r in widths)
    a, b = rows[3], rows[4]
    verdict = (f"width 0 / 0.02 / 0.06 around tau = 0.05: contraction {rates} per iteration, below 1e-3 from k = {iters}; "
               f"the width moves the rate by {100 * spread:.2g}% "
               + ("(tighter is faster, by that margin only)" if tighter_faster else "(tighter is NOT monotonically faster)")
               + f". The paper's two sets (equal width 0.03, means 0.035 and 0.065): [{a['bounds'][0]}, {a['bounds'][1]}] "
               f"{a['rate']:.4g} vs [{b['bounds'][0]}, {b['bounds'][1]}] {b['rate']:.4g} "
               f"({100 * (b['rate'] / a['rate'] - 1):+.2g}%)")
    out = {"cases": rows, "spread": spread, "tighter_converge_faster": tighter_faster, "verdict": verdict}
    if outdir is not None:
        _figure(runs, "delay-bound width with Q (well-posed model): the paper's closing claim",
                [verdict] + [f"[{r['bounds'][0]}, {r['bounds'][1]}]: rate {r['rate']:.4g}, below 1e-3 from k = "
                             f"{r['iterations_to_1e-3']}" for r in rows], outdir / "delay_width.png",
                labels=[f"[{r['bounds'][0]}, {r['bounds'][1]}], tau = {r['delay']:g}" for r in rows])
    return out
