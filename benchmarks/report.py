"""How long a report of the well-posed model takes: from a cold start (a fresh interpreter running
`symilc report` with an empty compiled-trial cache, so gcc builds the trials), again with that cache
warm, and phase by phase in one process (synthesis, verification, learning, the PDF).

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


def fresh_interpreter(folder: Path, name: str) -> float:
    env = dict(os.environ, PYTHONPATH=str(ROOT), SYMILC_CACHE=str(folder / "cache"))
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "symilc.cli", "report", str(MODEL), "--q-filter", "10", "-o",
                    str(folder / f"{name}.pdf")], check=True, env=env)
    return time.perf_counter() - start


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
    run.emit([
        tables.Table(f"`symilc report {MODEL} --q-filter 10` in a fresh process, against the 30 s goal",
                     ("start", "seconds", "goal s", "seconds / goal"),
                     [("cold (empty compiled-trial cache)", f"{cold:.1f}", "30", f"{cold / 30:.2f}"),
                      ("compiled-trial cache warm", f"{warm:.1f}", "30", f"{warm / 30:.2f}")]),
        tables.Table("the same report phase by phase in one process (cache warm)", ("phase", "seconds"),
                     [(name, f"{seconds:.1f}") for name, seconds in laps.items()]),
    ], markdown)


if __name__ == "__main__":
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    tables.add_markdown_option(parser)
    main(run, parser.parse_args().markdown)
