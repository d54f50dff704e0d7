"""Benchmark: `symilc verify` on the well-posed model (issue budget: 10 s), with a least-squares constant gain.

Prints the wall time of the whole command (a fresh process: imports, compilation, every check) next
to the budget, and the time of each stage in-process, as side-by-side ratios.
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import symilc
from symilc.bounds import plant_bounds
from symilc.condition import condition, frozen_time_factor, initial_factor, least_squares_gain
from symilc.desired import desired_trajectory
from symilc.verify import verify

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "wellposed_example.py"
BUDGET = 10.0


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def main() -> None:
    problem = symilc.load_problem(MODEL)
    L = least_squares_gain(problem)
    with tempfile.TemporaryDirectory() as tmp:
        gain_file = symilc.Gain.constant(L, problem.horizon).save(Path(tmp) / "L.json")
        for extra in ([], ["--q-filter", "10"]):
            cmd = [sys.executable, "-m", "symilc.cli", "verify", str(MODEL), "--gain", str(gain_file), "--json", *extra]
            proc, wall = timed(lambda c=cmd: subprocess.run(c, capture_output=True, text=True, cwd=ROOT))
            print(f"symilc verify {MODEL.name} {' '.join(extra)}: {wall:.2f} s (budget {BUDGET:g} s, "
                  f"ratio {wall / BUDGET:.2f}), exit {proc.returncode}")
    desired, t_des = timed(lambda: desired_trajectory(problem))
    stages = {
        "desired x_d, u_d": t_des,
        "bounds (A2-A4)": timed(lambda: plant_bounds(problem, desired))[1],
        "(7) on 10 pts/sample": timed(lambda: condition(problem, L, desired=desired))[1],
        "(6) factor": timed(lambda: initial_factor(problem, L, desired=desired))[1],
        "r(w)": timed(lambda: frozen_time_factor(problem, L, desired=desired))[1],
        "verify() in-process": timed(lambda: verify(problem, L))[1],
    }
    total = stages["verify() in-process"]
    for name, sec in stages.items():
        print(f"  {name:24s} {sec:7.3f} s   {sec / total:5.2f} of verify()")


if __name__ == "__main__":
    main()
