"""Gain synthesis: the active-set solve against the full program, built vectorized and built naively.

    PYTHONPATH=. python benchmarks/synthesize.py [--no-loop] [--loop-grid N] [--markdown FILE]

Cases (the shipped wellposed_example, norm 2): a constant 2 x 2 L on 10 001 grid times, 20 piecewise-
constant segments on 10 001 times, and the "global" degree-3 Legendre design (201 times x 16 g_x
vertex pairs). Methods: ``active-set`` (symilc's default), ``full`` (every grid row at once, one
vectorized constraint per block type) and ``loop`` (one cvxpy constraint per row: the naive
formulation). Each row gives rho*, its distance to the full program's, build/solve/total seconds and
total time relative to the active set. The last lines time the command line end to end (a fresh
process: Python start-up, imports, model load, solve, JSON written).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tables

import symilc

ROOT = Path(__file__).resolve().parents[1]
MODEL = "wellposed_example"
CASES = [
    ("constant, 10 001 times", dict(structure="constant", grid=10001), "2 s"),
    ("pwc:20, 10 001 times", dict(structure="pwc:20", grid=10001), "5 s"),
    ("global poly:3, 201 x 16", dict(structure="poly:3", scenarios="global"), "5 s"),
]


def solve(problem, method: str, kwargs: dict):
    start = time.perf_counter()
    result = symilc.synthesize(problem, method=method, **kwargs)
    return result, time.perf_counter() - start


def main() -> None:
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-loop", action="store_true", help="skip the naive one-constraint-per-row formulation")
    parser.add_argument("--loop-grid", type=int, default=None,
                        help="grid size for the naive formulation (default: the case's own grid)")
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    problem = symilc.load_problem(MODEL)
    symilc.synthesize(problem, grid=11)  # imports cvxpy and warms the solver once, outside the timings
    solves = []
    for name, kwargs, goal in CASES:
        methods = ["active-set", "full"] + ([] if args.no_loop else ["loop"])
        results = {}
        for method in methods:
            kw = dict(kwargs)
            if method == "loop" and args.loop_grid and "grid" in kw:
                kw["grid"] = args.loop_grid
            results[method] = solve(problem, method, kw) + (kw,)
        ref = results["full"][0].rho
        base = results["active-set"][1]
        for method in methods:
            res, wall, kw = results[method]
            same_grid = kw.get("grid") == kwargs.get("grid")
            diff = f"{abs(res.rho - ref):.1e}" if same_grid else f"(grid {kw['grid']})"
            solves.append((name, method, str(res.info["active_rows"]), f"{res.rho:.9f}", diff, str(res.rounds),
                           f"{res.build_seconds:.3f}", f"{res.solve_seconds:.3f}", f"{wall:.3f}", f"{wall / base:.1f}",
                           f"<= {goal}" if method == "active-set" else "",
                           "solved" if res.success else res.solver_status))
    cli = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in (("constant, 10 001 times", ["--grid", "10001"]),
                            ("global poly:3", ["--structure", "poly:3", "--global"])):
            cmd = [sys.executable, "-m", "symilc.cli", "synthesize", str(MODEL), "-o", str(Path(tmp) / "gain.json"),
                   "--json", *extra]
            start = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                                  env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
            wall = time.perf_counter() - start
            cli.append((name, f"`symilc synthesize {MODEL} -o gain.json --json {' '.join(extra)}`", f"{wall:.2f}",
                        str(proc.returncode)))
    run.emit([
        tables.Table(f"gain synthesis on {problem.name}, norm 2 (cvxpy + Clarabel, one process): symilc's active set "
                     "against the full program (vectorized) and the naive one-constraint-per-row program",
                     ("case", "method", "rows", "rho*", "|rho* - full|", "rounds", "build s", "solve s",
                      "total s", "x active-set", "goal", "status"), solves,
                     ("rows: grid rows in the final program; |rho* - full|: distance to the full program's optimum "
                      "(on the same grid)",)),
        tables.Table("the command line end to end (a fresh process: start-up, imports, model, solve, JSON written)",
                     ("case", "command", "seconds", "exit"), cli),
    ], args.markdown)


if __name__ == "__main__":
    main()
