"""Learning-loop timings against their goals, printed side by side as ratios (measured / goal).

  1. one 300-iteration learning run of the well-posed model (Q = Butterworth(4), 10 rad/s), after compilation:
     goal <= 1 s;
  2. a sweep of 20 true delays in [0.02, 0.05] x 300 iterations through the batched simulator: goal <= 10 s;
  3. (--full) the whole grid of the paper's figures: `symilc reproduce seed` into a temporary directory.
  4. (--model-laws) side by side on the well-posed model (true tau = 0.035, with w, v): iterations and wall
     time to sup|e| <= 1e-3 and <= 1e-6 for the paper's law with Q and the model-based laws; and one
     norm-optimal iteration at N = 20 000 samples (T = 1000 s), matrix-free (preconditioned CG on J v,
     J^T w to a relative residual of 1e-10; J at the first trial), in a subprocess whose peak memory is
     measured: goals <= 10 s and <= 1 GB; in the same subprocess Newton ILC at N = 20 000 until
     sup|e| <= 1e-6 (at most 8 iterations), with its wall time per iteration.

Run: PYTHONPATH=. python benchmarks/learning.py [--full] [--model-laws] [--markdown FILE]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import tables  # noqa: E402

import symilc  # noqa: E402
from symilc.reproduce import SIM_BOUNDS, reproduce_seed, wellposed_gains  # noqa: E402


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def main(run: tables.Run, markdown: Path | None, full: bool) -> None:
    base = symilc.load_problem("wellposed_example")
    gain = wellposed_gains(base)[0.02, 0.05]  # symilc.synthesize, poly:3, global (7)
    p = base.replace(delay_bounds=SIM_BOUNDS, delay=0.035)
    law = symilc.PaperLaw(p, gain, q_filter=10.0, delay_bounds=(0.02, 0.05))
    delays = np.linspace(0.02, 0.05, 20)
    # untimed first runs of both cases: they build every trial the timed runs need, also those of the trials that
    # are re-run at more substeps than the probe chose (their own error estimate asked for them)
    compile_s, _ = timed(lambda: (symilc.learn(p, law, iterations=300, progress=False),
                                  symilc.learn_sweep(p, law, iterations=300, delays=delays, progress=False)))
    run_s, result = timed(lambda: symilc.learn(p, law, iterations=300, progress=False))
    sweep_s, sweep = timed(lambda: symilc.learn_sweep(p, law, iterations=300, delays=delays, progress=False))
    worst = np.nanmax(sweep.error_sup[:, -1])
    rows = [("300-iteration run, well-posed, Q(10 rad/s)", f"{run_s:.3f}", "1", f"{run_s:.2f}", result.message),
            ("sweep 20 delays x 300 iterations (batched)", f"{sweep_s:.3f}", "10", f"{sweep_s / 10:.2f}",
             f"all {len(sweep.runs)} succeeded: {sweep.success}; worst final sup|e| {worst:.3g}")]
    if full:
        with tempfile.TemporaryDirectory() as tmp:
            full_s, summary = timed(lambda: reproduce_seed(tmp, iterations=300, gain=gain, progress=False))
        rows.append(("symilc reproduce seed (full grid)", f"{full_s:.3f}", "-", "-", f"{len(summary['figures'])} figures"))
    run.emit([tables.Table("learning runs of the well-posed model (tau = 0.035, poly:3 global L), after compilation, "
                           "against their goals", ("case", "measured s", "goal s", "measured / goal", "result"), rows,
                           (f"the first runs of both cases, which build every trial they need (or load it from the "
                            f"compile cache), took {compile_s:.2f} s",))],
             markdown)


def _to(run, tol, design_s, run_s):
    """(iterations, wall time) to sup|e| <= tol: design time + the run's time pro rata (equal cost per trial)."""
    k = run.iterations_to(tol)
    return ("never", "-") if k is None else (str(k), f"{design_s + run_s * k / run.iterations:.2f}")


def model_laws(run: tables.Run, markdown: Path | None) -> None:
    """Item 4 of the module doc: the paper's law with Q against NOILC, Newton and gradient ILC."""
    base = symilc.load_problem("wellposed_example")
    gain = wellposed_gains(base)[0.02, 0.05]
    cases = [("paper (5)+(6), Q 10 rad/s", lambda: symilc.PaperLaw(base, gain, q_filter=10.0), 300),
             ("norm-optimal, J along x_d", lambda: symilc.NormOptimalLaw(base, R=1e-6), 15),
             ("Newton (re-linearized)", lambda: symilc.NewtonLaw(base, R=1e-6), 10),
             ("gradient, J along x_d", lambda: symilc.GradientLaw(base), 100)]
    laws = []
    for name, make, iterations in cases:
        # an untimed first run builds every trial the timed one needs (also those of trials re-run at more substeps)
        symilc.learn(base, make(), iterations=iterations, progress=False)
        design_s, law = timed(make)
        run_s, result = timed(lambda law=law, iterations=iterations: symilc.learn(base, law, iterations=iterations,
                                                                                    progress=False))
        (k3, s3), (k6, s6) = _to(result, 1e-3, design_s, run_s), _to(result, 1e-6, design_s, run_s)
        laws.append((name, f"{design_s:.2f}", k3, s3, k6, s6, f"{result.error_sup[-1]:.3g}"))
    long_rows, notes = [], []
    cold = tempfile.TemporaryDirectory()
    for attempt, cache in (("cold: empty compile cache, builds and compiles", cold.name),
                           ("warm", os.environ.get("SYMILC_CACHE", ""))):
        env = {**os.environ, "SYMILC_CACHE": cache} if cache else dict(os.environ)
        try:
            out = subprocess.run([sys.executable, __file__, "--long-child"], capture_output=True, text=True,
                                 timeout=900, env=env)
        except subprocess.TimeoutExpired:
            notes.append(f"one norm-optimal iteration, N = 20000 ({attempt}): NOT MEASURED, the subprocess took > 900 s")
            break
        peak_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20   # kB -> GB, largest child so far
        if out.returncode != 0:
            last = (out.stderr.strip().splitlines() or ["no message"])[-1]
            notes.append(f"one norm-optimal iteration, N = 20000 ({attempt}): FAILED ({last}); peak memory "
                         f"{peak_gb:.2f} GB (the subprocess is limited to {LONG_MEMORY_LIMIT_GB} GB of address space)")
            break
        child = json.loads(out.stdout.strip().splitlines()[-1])
        met = "met" if child["update_s"] <= 10 and peak_gb <= 1 else "MISSED"
        long_rows.append((f"one norm-optimal iteration, matrix-free ({attempt})", str(child["N"]),
                          f"{child['update_s']:.2f}", "10", f"{child['update_s'] / 10:.2f}", f"{peak_gb:.2f}", "1", met,
                          f"design {child['design_s']:.1f} s; CG {child['cg'][0]} steps, relative residual "
                          f"{child['cg'][1]:.2g}; sup|e| {child['sup'][0]:.3g} -> {child['sup'][1]:.3g}"))
        newton = child["newton"]
        steps = len(newton["sup"]) - 1
        long_rows.append((f"Newton ILC iteration, update + trial ({attempt})", str(child["N"]),
                          f"{newton['seconds'] / max(steps, 1):.2f}", "-", "-", f"{peak_gb:.2f}", "1", "-",
                          "sup|e| " + " -> ".join(f"{v:.2g}" for v in newton["sup"])
                          + f" in {steps} iterations, CG steps {newton['cg']}"))
    run.emit([
        tables.Table("learning laws side by side on the well-posed model (tau = 0.035, with w, v): iterations k and "
                     "seconds (design + run) to sup|e| <= 1e-3 and <= 1e-6",
                     ("law", "design s", "k to 1e-3", "s to 1e-3", "k to 1e-6", "s to 1e-6", "final sup|e|"),
                     laws),
        tables.Table("long horizon, T = 1000 s (N = 20 000 samples), in a subprocess whose peak memory is measured",
                     ("case", "N", "seconds", "goal s", "s / goal", "peak GB", "goal GB", "goals", "detail"),
                     long_rows, tuple(notes)),
    ], markdown)


LONG_MEMORY_LIMIT_GB = 4   # address-space limit of the N = 20 000 subprocess, so a blow-up fails instead of swapping


def long_child() -> None:
    """One norm-optimal update on the well-posed plant over T = 1000 s at dT = 0.05 (N = 20 000), printed as JSON."""
    resource.setrlimit(resource.RLIMIT_AS, (LONG_MEMORY_LIMIT_GB * 2**30,) * 2)
    base = symilc.load_problem("wellposed_example")
    p = symilc.Problem(base.plant, base.reference, 1000.0, base.sample_time, base.delay_bounds, base.delay,
                       base.x0, desired_state=base.desired_state, name="well-posed, T = 1000 s")
    design_s, law = timed(lambda: symilc.NormOptimalLaw(p, R=1e-6, point="first", solver="cg"))
    y = symilc.simulate(p, p.u0).y
    update_s, (u1, x1) = timed(lambda: law.update(p.u0, y, p.x0))
    y1 = symilc.simulate(p, u1, x0=x1).y
    ref = p.reference_samples()
    newton, u, x0, yk, sups, steps = symilc.NewtonLaw(p, R=1e-6, solver="cg"), p.u0, p.x0, y, [], []
    start = time.perf_counter()
    while len(sups) < 9:
        sups.append(float(np.max(np.abs(ref - yk))))
        if sups[-1] <= 1e-6:
            break
        u, x0 = newton.update(u, yk, x0)
        steps.append(newton.cg_info[0])
        yk = symilc.simulate(p, u, x0=x0).y
    print(json.dumps({"N": p.N, "design_s": design_s, "update_s": update_s, "cg": list(law.cg_info),
                      "sup": [float(np.max(np.abs(ref - y))), float(np.max(np.abs(ref - y1)))],
                      "newton": {"sup": sups, "cg": steps, "seconds": time.perf_counter() - start}}))


if __name__ == "__main__":
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="also time `symilc reproduce seed` (the whole grid)")
    parser.add_argument("--model-laws", action="store_true", help="the model-based laws and N = 20 000 instead")
    parser.add_argument("--long-child", action="store_true", help=argparse.SUPPRESS)   # the N = 20 000 subprocess
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    if args.long_child:
        long_child()
    elif args.model_laws:
        model_laws(run, args.markdown)
    else:
        main(run, args.markdown, args.full)
