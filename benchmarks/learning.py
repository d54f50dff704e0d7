"""Learning-loop timings against their goals, printed side by side as ratios (measured / goal).

  1. one 300-iteration learning run of the well-posed model (Q = Butterworth(4), 10 rad/s), after compilation:
     goal <= 1 s;
  2. a sweep of 20 true delays in [0.02, 0.05] x 300 iterations through the batched simulator: goal <= 10 s;
  3. (--full) the whole grid of the paper's figures: `symilc reproduce seed` into a temporary directory.

Run: PYTHONPATH=. python benchmarks/learning.py [--full]
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import symilc  # noqa: E402
from symilc.reproduce import SIM_BOUNDS, reproduce_seed, wellposed_gains  # noqa: E402


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def main() -> None:
    base = symilc.load_problem(Path(__file__).resolve().parent.parent / "models" / "wellposed_example.py")
    gain = wellposed_gains(base)[0.02, 0.05]  # symilc.synthesize, poly:3, global (7)
    p = base.replace(delay_bounds=SIM_BOUNDS, delay=0.035)
    law = symilc.PaperLaw(p, gain, q_filter=10.0, delay_bounds=(0.02, 0.05))
    delays = np.linspace(0.02, 0.05, 20)
    compile_s, _ = timed(lambda: symilc.learn(p, law, iterations=2, progress=False))
    symilc.learn_sweep(p, law, iterations=2, delays=delays, progress=False)  # builds the batched function
    run_s, run = timed(lambda: symilc.learn(p, law, iterations=300, progress=False))
    sweep_s, sweep = timed(lambda: symilc.learn_sweep(p, law, iterations=300, delays=delays, progress=False))
    worst = np.nanmax(sweep.error_sup[:, -1])
    rows = [("300-iteration run, well-posed, Q(10 rad/s)", run_s, 1.0, run.message),
            ("sweep 20 delays x 300 iterations (batched)", sweep_s, 10.0,
             f"all {len(sweep.runs)} succeeded: {sweep.success}; worst final sup|e| {worst:.3g}")]
    print(f"(first call incl. building/compiling the trial: {compile_s:.2f} s)")
    print(f"{'case':46s} {'measured s':>11s} {'goal s':>7s} {'ratio':>6s}  result")
    for name, secs, goal, note in rows:
        print(f"{name:46s} {secs:11.3f} {goal:7.1f} {secs / goal:6.2f}  {note}")
    if "--full" in sys.argv:
        with tempfile.TemporaryDirectory() as tmp:
            full_s, summary = timed(lambda: reproduce_seed(tmp, iterations=300, gain=gain, progress=False))
        print(f"{'symilc reproduce seed (full grid)':46s} {full_s:11.3f} {'-':>7s} {'-':>6s}  "
              f"{len(summary['figures'])} figures")


if __name__ == "__main__":
    main()
