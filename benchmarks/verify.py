"""Benchmark: `symilc verify` on the well-posed model (issue budget: 10 s) with its design -- the degree-3
Legendre L of `symilc synthesize --structure poly:3 --global` and the Q-filter at 10 rad/s -- on the default
scenario grid (tau1, mid, tau2, refined to neighbouring radii within 0.01) and on a finer one (0.001).

Prints the wall time of the whole command (a fresh process: imports, compilation, every check) next to the
budget and the CPU time it used (on a loaded machine the wall time is the larger), then the time of each
stage in-process, as side-by-side ratios.

    python benchmarks/verify.py [--markdown FILE] [--findings]
"""

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tables

import symilc
from symilc.bounds import plant_bounds
from symilc.condition import condition, frozen_time_factor, initial_factor, least_squares_gain
from symilc.desired import desired_trajectory
from symilc.synthesis import synthesize
from symilc.verification import verify

ROOT = Path(__file__).resolve().parents[1]
MODEL = "wellposed_example"
BUDGET = 10.0


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(run: tables.Run, markdown: Path | None) -> None:
    problem = symilc.load_problem(MODEL)
    L = synthesize(problem, structure="poly:3", scenarios="global").gain
    commands = []
    with tempfile.TemporaryDirectory() as tmp:
        gain_file = L.save(Path(tmp) / "L.json", problem)
        for extra in (["--delay-tol", "0.01"], ["--delay-tol", "0.001"]):
            cmd = [sys.executable, "-m", "symilc.cli", "verify", str(MODEL), "--gain", str(gain_file), "--q-filter",
                   "10", "--json", *extra]
            cpu = children_cpu()
            proc, wall = timed(lambda c=cmd: subprocess.run(c, capture_output=True, text=True, cwd=ROOT))
            cpu = children_cpu() - cpu
            out = json.loads(proc.stdout) if proc.stdout.strip() else {}
            taus = sorted({sc["delay"] for sc in out.get("scenarios", [])})
            commands.append((f"`symilc verify {MODEL} --gain L.json --q-filter 10 {' '.join(extra)}`",
                             f"{len(taus)}: " + ", ".join(f"{t:.4g}" for t in taus), f"{wall:.2f}", f"{cpu:.2f}",
                             f"{BUDGET:g}", f"{wall / BUDGET:.2f}", f"{cpu / BUDGET:.2f}", str(proc.returncode)))
    desired, t_des = timed(lambda: desired_trajectory(problem))
    stages = {
        "desired x_d, u_d": t_des,
        "bounds (A2-A4)": timed(lambda: plant_bounds(problem, desired))[1],
        "(7) on 10 points per sample": timed(lambda: condition(problem, L, desired=desired))[1],
        "(6) factor": timed(lambda: initial_factor(problem, L, desired=desired))[1],
        "r(w)": timed(lambda: frozen_time_factor(problem, L, desired=desired))[1],
        "verify(), no confirmation": timed(lambda: verify(problem, L, q_filter=10.0, confirm=0))[1],
        "verify() in-process": timed(lambda: verify(problem, L, q_filter=10.0))[1],
    }
    total = stages["verify() in-process"]
    run.emit([
        tables.Table("`symilc verify` on the well-posed design (poly:3 global L, Q 10 rad/s), a fresh process "
                     "each, against the 10 s budget",
                     ("command", "delays checked", "wall s", "CPU s", "budget s", "wall / budget", "CPU / budget",
                      "exit"), commands,
                     ("CPU time counts the process's every thread; on a loaded machine the wall time is the larger.",)),
        tables.Table("the stages of verify() in one process (warm: compiled, imported)",
                     ("stage", "seconds", "share of verify()"),
                     [(name, f"{sec:.3f}", f"{sec / total:.2f}") for name, sec in stages.items()]),
    ], markdown)


def findings() -> None:
    """Measured beside docs/findings.md, every number by symilc's own code (``python benchmarks/verify.py --findings``)."""
    import numpy as np

    from symilc.desired import resample
    from symilc.laws import make_law
    from symilc.lifted import sampled_map

    def row(what, measured, findings_value):
        print(f"  {what:58s} {measured:>28s}   findings: {findings_value}")

    seed = symilc.load_problem("seed_example")
    d = desired_trajectory(seed)
    forward = [b.fold_time for b in d.branches if b.direction == "forward" and not b.covers and b.fold_time > 0
               and np.all(np.abs(b.start) <= [20, 50])]
    print("seed example")
    row("forward folds from roots with |x1| <= 20, |x2| <= 50", f"t in [{min(forward):.3g}, {max(forward):.3g}]",
        "1.28 .. 3.62")
    row("chosen branch min |x1|, min |x2|", f"{np.abs(d.x).min(axis=0).round(1).tolist()}", ">= 97, >= 1000")
    row("(7) sup rho, paper's L, along the chosen branch", f"{condition(seed, desired=d).sup:.4g}", "1.42e3")
    init = initial_factor(seed, desired=d)
    row("||I - L(0) g_x(x_d(0))|| (radius), chosen branch", f"{init.norm:.3g} ({init.spectral_radius:.3g})",
        "22.8 (7.68)")
    stable = symilc.load_problem("stable_variant")
    ds = desired_trajectory(stable)
    L = least_squares_gain(stable)
    print("stable variant (T = 5, [0.02, 0.05], dT = 0.05, true tau = 0.035)")
    row("(7) sup rho with the model's (paper's) L", f"{condition(stable, desired=ds).sup:.4g}", "'passes' (issue text)")
    row("(7) sup rho with a least-squares constant L", f"{condition(stable, L, desired=ds).sup:.4g}", "< 1")
    for dT in (0.05, 0.025):
        p = stable.replace(sample_time=dT, delay=0.035)
        dd = resample(p, desired_trajectory(p), p.timepts, 0.035)
        for kind, opts, ref in (("paper", {}, {0.05: "1.32", 0.025: "1.40"}[dT]),
                                ("paper", {"derivative": "central"}, "0.98 - 1.03"), ("d", {}, "0.474")):
            radius = sampled_map(p, make_law(kind, p, L, **opts), 0.035, dd).full.spectral_radius
            row(f"sampled radius, {kind} {opts.get('derivative', 'forward')}, dT = {dT}", f"{radius:.4g}", ref)
    from symilc.synthesis import synthesize

    well = symilc.load_problem(MODEL)
    dw = desired_trajectory(well)
    print("well-posed model (gains designed for each bound set)")
    for bounds in ((0.02, 0.05), (0.05, 0.08)):
        p = well.replace(delay_bounds=bounds, delay=bounds[0])
        gains = {"least-squares constant L": least_squares_gain(p, dw),
                 "synthesize poly:3, global": synthesize(p, structure="poly:3", scenarios="global").gain}
        for name, Lw in gains.items():
            fr = frozen_time_factor(p, Lw, desired=dw)
            row(f"{bounds}, {name}: r(w) > 1 from, peak", f"{fr.first_above_one:.3g} rad/s, {fr.peak:.3g}",
                "13 - 30 rad/s, ~2")
            row(f"{bounds}, {name}: suggested Q cutoff", f"{fr.suggest_cutoff():.3g} rad/s",
                {0.02: "about 40", 0.05: "about 20"}[bounds[0]])
            radii = []
            for tau in (bounds[0], sum(bounds) / 2, bounds[1]):
                dd = resample(p, dw, p.timepts, tau)
                radii.append(sampled_map(p, make_law("paper", p, Lw, q_filter=10.0), tau, dd).full.spectral_radius)
            row(f"{bounds}, {name}: radius with Q(10) at tau1, mid, tau2", " / ".join(f"{r:.3f}" for r in radii),
                "0.775 - 0.826")


if __name__ == "__main__":
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--findings", action="store_true", help="the measured facts beside docs/findings.md instead")
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    if args.findings:
        findings()
    else:
        main(run, args.markdown)
