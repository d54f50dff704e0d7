"""symilc's compiled trial beside jitcdde and scipy solve_ivp, on the same trials, in one process run.

The trials: the shipped wellposed_example with u = 0 (so every tool integrates exactly the same
delay ODE, driven by the paper's w and the delayed nonlinearity) at delays spread over
[tau1, tau2]. Accuracy is measured against a DOP853 method-of-steps reference (rtol 1e-13) and
jitcdde's tolerance is the loosest that reaches symilc's error. Run: `python benchmarks/simulate.py`.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from delay_reference import solve_delay_reference  # noqa: E402

import symilc  # noqa: E402
from symilc.simulation import simulator  # noqa: E402


def rhs(t, x, xt, u):
    B = np.array([[2 + np.sin(0.5 * t), 1], [-0.5, 1 + 0.5 * np.cos(0.3 * t)]])
    f = np.array([-2 * x[0] + 3 * np.sin(xt[1]), -5 * x[1] + 2 * np.cos(xt[0])])
    return f + B @ u + np.array([0.4, 0.6]) * np.cos(0.1 * np.pi * t)


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def jitcdde_trial_factory(problem, delays):
    """One compiled jitcdde per delay (numeric delays let it step on the propagated discontinuities)."""
    import symengine
    from jitcdde import jitcdde, t, y

    compiled = {}
    here = os.getcwd()
    for delay in delays:
        f = [-2 * y(0) + 3 * symengine.sin(y(1, t - delay)) + 0.4 * symengine.cos(0.1 * symengine.pi * t),
             -5 * y(1) + 2 * symengine.cos(y(0, t - delay)) + 0.6 * symengine.cos(0.1 * symengine.pi * t)]
        dde = jitcdde(f, max_delay=problem.delay_bounds[1], verbose=False)
        with tempfile.TemporaryDirectory() as build:  # jitcdde's setuptools build must not read our pyproject
            os.chdir(build)
            try:
                dde.compile_C(verbose=False)
            finally:
                os.chdir(here)
        compiled[delay] = dde

    def trial(delay, tolerance):
        dde = compiled[delay]
        dde.purge_past()
        dde.constant_past(problem.x0, time=0.0)
        dde.set_integration_parameters(atol=tolerance, rtol=tolerance, first_step=1e-4, max_step=problem.sample_time)
        dde.step_on_discontinuities(propagations=1)  # up to t = tau <= t_1: no sample is skipped
        out = [np.array(problem.x0)]
        for ti in problem.timepts[1:]:
            out.append(dde.integrate(ti))
        return np.array(out)

    return trial


def main() -> None:
    problem = symilc.load_problem("wellposed_example")
    N, m = problem.N, problem.plant.m
    zero = np.zeros((N + 1, m))
    delays = np.linspace(*problem.delay_bounds, 7)[1:-1]
    reference = {d: solve_delay_reference(rhs, problem.x0, zero, problem.timepts, d) for d in delays}

    start = time.perf_counter()
    sim = simulator(problem)
    print(f"symilc: compiled trial ready in {time.perf_counter() - start:.2f} s (C: {sim.compiled}, cached on disk)")
    err_symilc = max(np.max(np.abs(sim.run(zero, delay=d).x - reference[d])) for d in delays)
    t_symilc = best_of(lambda: [sim.run(zero, delay=d) for d in delays], 20) / len(delays)

    batch_u = np.zeros((1000, N + 1, m))
    batch_d = np.linspace(*problem.delay_bounds, 1000)
    sim.run_batch(batch_u, delay=batch_d)
    t_batch = best_of(lambda: sim.run_batch(batch_u, delay=batch_d), 3)

    t_scipy = best_of(lambda: solve_delay_reference(rhs, problem.x0, zero, problem.timepts, delays[0],
                                                    rtol=1e-10, atol=1e-10), 1)
    err_scipy = np.max(np.abs(solve_delay_reference(rhs, problem.x0, zero, problem.timepts, delays[0],
                                                    rtol=1e-10, atol=1e-10) - reference[delays[0]]))

    jit_trial = jitcdde_trial_factory(problem, delays)
    chosen = None
    for tol in (1e-8, 1e-9, 1e-10, 1e-11):
        try:
            err = max(np.max(np.abs(jit_trial(d, tol) - reference[d])) for d in delays)
        except Exception as exc:  # jitcdde raises UnsuccessfulIntegration when the tolerance is too tight
            print(f"jitcdde at tolerance {tol:.0e}: {type(exc).__name__}")
            break
        print(f"jitcdde at tolerance {tol:.0e}: error {err:.1e}")
        chosen = (tol, err)
        if err <= err_symilc:
            break
    tol, err_jit = chosen
    t_jit = best_of(lambda: [jit_trial(d, tol) for d in delays], 3) / len(delays)

    print(f"\none trial, {N + 1} samples, max |x - x_ref| over {len(delays)} delays")
    print(f"  symilc (compiled RK4, aligned grid)  {t_symilc * 1e6:10.1f} us   error {err_symilc:.1e}")
    print(f"  jitcdde (tol {tol:.0e})               {t_jit * 1e6:10.1f} us   error {err_jit:.1e}")
    print(f"  scipy solve_ivp DOP853 (rtol 1e-10)   {t_scipy * 1e6:10.1f} us   error {err_scipy:.1e}")
    print(f"  ratio jitcdde / symilc: {t_jit / t_symilc:8.1f}x    scipy / symilc: {t_scipy / t_symilc:8.1f}x")
    print(f"\nbatch of 1000 trials (delay sweep) in one call: {t_batch * 1e3:.1f} ms "
          f"({t_batch / 1000 * 1e6:.1f} us per trial; single calls: {t_symilc * 1e6:.1f} us)")
    print("goals (2 cores): one trial <= 100 us, 1000 trials <= 100 ms, >= 300x faster than jitcdde")


if __name__ == "__main__":
    main()
