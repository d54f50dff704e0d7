"""How long a report of the well-posed model takes: from a cold start (fresh interpreters running
`symilc synthesize` for the gain, then `symilc report` with it, on an empty compiled-trial cache, so gcc
builds the trials), again with that cache warm, and phase by phase in one process (synthesis,
verification, learning, the PDF).

The goal is 30 s from a cold start. Run: `python benchmarks/report.py [--markdown FILE]`.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tables

ROOT = Path(__file__).resolve().parents[1]
MODEL = "wellposed_example"


SYNTHESIZE = ["synthesize", MODEL, "--structure", "poly:3", "--global", "-o"]   # the design phases() uses
REPORT = ["report", MODEL, "--q-filter", "10", "--gain"]


def fresh_interpreter(folder: Path, name: str) -> tuple[float, float]:
    """(seconds of `symilc synthesize`, seconds of `symilc report`), each a fresh process on the folder's cache."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), SYMILC_CACHE=str(folder / "cache"))
    gain = folder / f"{name}-gain.json"
    seconds = []
    for args in ([*SYNTHESIZE, str(gain)], [*REPORT, str(gain), "-o", str(folder / f"{name}.pdf")]):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "symilc.cli", *args], check=True, env=env)
        seconds.append(time.perf_counter() - start)
    return seconds[0], seconds[1]


def phases(folder: Path) -> dict[str, float]:
    sys.path.insert(0, str(ROOT))
    import symilc
    from symilc.laws import make_law
    from symilc.learning import learn_sweep
    from symilc.synthesis import synthesize
    from symilc.verification import verify

    out, clock = {}, time.perf_counter()

    def lap(name):
        nonlocal clock
        now = time.perf_counter()
        out[name] = now - clock
        clock = now

    problem = symilc.load_problem(MODEL)
    synthesis = synthesize(problem, structure="poly:3", scenarios="global")
    lap("synthesis")
    law = make_law("paper", problem, synthesis.gain, q_filter=10.0)
    verdict = verify(problem, synthesis.gain, law=law)
    lap("verification")
    runs = [learn_sweep(problem, law, iterations=300, disturbances=d, progress=False) for d in (True, False)]
    lap("learning (2 x 3 delays x 300 iterations)")
    symilc.write_report(problem, folder / "warm.pdf", verdict=verdict, synthesis=synthesis, learning=runs)
    lap("write_report (figures + typst)")
    return out


def main(run: tables.Run, markdown: Path | None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cold = fresh_interpreter(folder, "cold")
        warm = fresh_interpreter(folder, "warm-cache")
        os.environ["SYMILC_CACHE"] = str(folder / "cache")
        laps = phases(folder)
    rows = []
    for start, (synthesis, report) in (("cold (empty compiled-trial cache)", cold),
                                       ("compiled-trial cache warm", warm)):
        rows.append((start, f"{synthesis:.1f}", f"{report:.1f}", f"{synthesis + report:.1f}", "30",
                     f"{(synthesis + report) / 30:.2f}"))
    run.emit([
        tables.Table(f"`symilc {' '.join(SYNTHESIZE)} gain.json`, then `symilc {' '.join(REPORT)} gain.json`, each a "
                     "fresh process, against the 30 s goal",
                     ("start", "synthesize s", "report s", "total s", "goal s", "total / goal"), rows),
        tables.Table("the same report phase by phase in one process (cache warm)", ("phase", "seconds"),
                     [(name, f"{seconds:.1f}") for name, seconds in laps.items()]),
    ], markdown)


if __name__ == "__main__":
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    tables.add_markdown_option(parser)
    main(run, parser.parse_args().markdown)
