"""Benchmark: what the certificate over cells of the box (``symilc.cells``) adds to ``verify``, and the two simulator
builds its maps can come from.

For each model: verify in-process (warm: compiled, imported) with the default budget, which tries the cells once
every searched map converges, against the same verify with a cell budget too small for any cell
(``Budget(box_maps=1)``: the search alone), as a side-by-side ratio, with the cells, the maps they formed and the
largest bound. Then, on the scenario search's delay grid of one model, the formed map from the fixed build (one
compiled trial per delay) against the sweep build (one compiled trial for every delay): seconds per map, warm, and
the largest difference of the two maps.

    python benchmarks/cells.py [--markdown FILE]
"""

import argparse
import time

import numpy as np
import tables

import symilc
from symilc.desired import desired_trajectory, resample
from symilc.laws import make_law
from symilc.lifted import Budget
from symilc.lifted.maps import formed_map
from symilc.verification import delay_grid, verify

MODELS = (("state_dependent_gain", 15.0), ("linear_delay", 10.0), ("uncertain_gain", 20.0))


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def main(run: tables.Run, markdown) -> None:
    rows = []
    for name, cutoff in MODELS:
        problem = symilc.load_problem(name)
        verify(problem, q_filter=cutoff, confirm=0, start=0)   # warm: every build compiled
        full, t_full = timed(lambda p=problem, q=cutoff: verify(p, q_filter=q, confirm=0, start=0))
        alone, t_alone = timed(lambda p=problem, q=cutoff: verify(p, q_filter=q, confirm=0, start=0,
                                                                  budget=Budget(box_maps=1)))
        box = full.coverage.box
        rows.append((name, f"{cutoff:g}", full.coverage.kind, "-" if box is None else str(len(box.closed)),
                     "-" if box is None else str(box.maps),
                     "-" if box is None or box.largest is None else f"{box.largest:.4g}", f"{t_alone:.2f}",
                     f"{t_full:.2f}", f"{t_full / t_alone:.2f}", str(full.exit_code == alone.exit_code)))
    problem = symilc.load_problem("state_dependent_gain")
    law = make_law("paper", problem, problem.gain, q_filter=15.0)
    desired = desired_trajectory(problem)
    taus = delay_grid(problem, Budget())
    maps, seconds = {}, {}
    for build in ("fixed", "sweep"):
        for tau in taus:   # once to compile, once to time
            formed_map(problem, law, tau, resample(problem, desired, problem.timepts, tau), build=build)
        start = time.perf_counter()
        maps[build] = [formed_map(problem, law, tau, resample(problem, desired, problem.timepts, tau),
                                  build=build)[0] for tau in taus]
        seconds[build] = (time.perf_counter() - start) / len(taus)
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(maps["fixed"], maps["sweep"], strict=True))
    scale = max(float(np.max(np.abs(a))) for a in maps["fixed"])
    run.emit([
        tables.Table("verify with the certificate over cells against the search alone (in-process, warm; "
                     "confirm = start = 0)",
                     ("model", "Q rad/s", "coverage", "cells", "maps formed", "largest bound", "search alone s",
                      "with cells s", "ratio", "same exit"), rows,
                     ("cells are tried only when every searched map converges: a divergent box costs nothing more",)),
        tables.Table(f"the formed map on state_dependent_gain's delay grid ({len(taus)} delays), warm",
                     ("build", "s per map", "largest |M_fixed - M_sweep|", "largest |M|"),
                     [("fixed (one compiled trial per delay)", f"{seconds['fixed']:.4f}", f"{diff:.2g}",
                       f"{scale:.3g}"),
                      ("sweep (one compiled trial for every delay)", f"{seconds['sweep']:.4f}", "", "")]),
    ], markdown)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    main(tables.Run.start(), args.markdown)
