"""rockit's ILC example side by side: symilc's Newton and norm-optimal laws with the inner solve against rockit's
published error norms.

rockit (meco-group/rockit, examples/iterative_learning.py) solves the model-corrected problem with IPOPT every
trial; its error norms ||y_ref - y_k||_2 for trials 0..10 start 6.884485, 0.601923, 0.210806, 0.152830, 0.133913
and end at 0.092626. This prints symilc's norms with Newton's default inner solve, with one Gauss-Newton step per
trial, and with the norm-optimal law's inner solve (``NormOptimalLaw(inner=20)``, J fixed at the first trial for
its first step: the same model-corrected problem), the ratio to rockit's for the trials it publishes, the inner
steps per update and the wall time.

Run: PYTHONPATH=. python benchmarks/rockit_ilc.py
"""

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import rockit_pendulum as rp  # noqa: E402

import symilc  # noqa: E402

PUBLISHED = {**dict(enumerate(rp.ERROR_NORMS)), 10: rp.LAST_ERROR_NORM}


def run(inner: int, law_class=symilc.NewtonLaw, **options) -> tuple[np.ndarray, list, float]:
    problem = rp.problem()
    law = law_class(problem, R=rp.MOVE_PENALTY, params=rp.MODEL, substeps=rp.MODEL_SUBSTEPS, initial_state=False,
                    inner=inner, **options)
    steps = []
    start = time.perf_counter()
    u, x0 = problem.u0, problem.x0
    norms = []
    for _ in range(11):
        y = symilc.simulate(problem, u, x0=x0).y
        norms.append(float(np.linalg.norm(problem.reference_samples() - y)))
        u, x0 = law.update(u, y, x0)
        steps.append(law.last_inner.iterations)
    return np.array(norms), steps[:-1], time.perf_counter() - start


def main() -> None:
    print(f"{'trial':>5} {'rockit':>10} {'inner (default)':>16} {'ratio':>7} {'one step':>10} {'ratio':>7} "
          f"{'noilc inner':>12} {'ratio':>7}")
    solved, steps, t_solved = run(20)
    once, _, t_once = run(1)
    noilc, noilc_steps, t_noilc = run(20, symilc.NormOptimalLaw, point="first")
    for k in range(11):
        ref = PUBLISHED.get(k)
        ratio = (lambda v: f"{v / ref:7.4f}") if ref else (lambda v: f"{'':>7}")
        print(f"{k:5d} {ref if ref else '':>10} {solved[k]:16.6f} {ratio(solved[k])} {once[k]:10.6f} {ratio(once[k])} "
              f"{noilc[k]:12.6f} {ratio(noilc[k])}")
    print(f"inner steps per update: {steps} (newton), {noilc_steps} (noilc); wall time {t_solved:.2f} s (inner) vs "
          f"{t_once:.2f} s (one step), noilc {t_noilc:.2f} s")


if __name__ == "__main__":
    main()
