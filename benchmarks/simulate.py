"""symilc's trial beside jitcdde and scipy on the same trial, in one process run.

The trial: the shipped wellposed_example (w and v on) with a rough held input u_i ~ N(0, 1) (seed 0),
tau = 0.037, x0 = [1, 0]. Every method's max |y - y_ref| is measured against a DOP853
method-of-steps reference at rtol 1e-13 (tests/delay_reference.py). Timings are medians over
interleaved rounds (each round times every method once), so a load change hits all methods alike.
Wall time and CPU time are both printed: on a loaded machine the wall time of a single-threaded
call is its CPU time plus the time other processes hold the core, so CPU time estimates an idle
machine (for the 2-thread batch: CPU time / cores) and the goals are judged on both.

jitcdde gets a correct held-input harness: it lands exactly on every sample instant, sets the input
there with ``set_parameters``, marks the derivative's jump with ``adjust_diff(shift_ratio=1e-8)``
(the default 1e-4 leaves an error floor near 9e-9) and steps with ``try_single_step`` up to the next
instant, at rtol 1e-9, atol 1e-11.

The table that follows runs every shipped model and a 2-state plant written once with tanh / atan /
sqrt and once with sin / cos / exp (input 0.3 N(0, 1), seed 0): one trial through ``simulate``, 1000
trials through ``simulate_batch`` (SIMD lanes on every core), jitcdde with the same harness on the
same plant (translated from the model's CasADi expressions), and symilc's states against jitcdde's.

Run: `python benchmarks/simulate.py [--rounds 7] [--plants] [--markdown FILE]` (`--plants`: only the table;
`--markdown`: also write the tables there, benchmarks/tables.py); `--compile` measures instead the cold
compile time of the fixed build at N = 200, 20 000 and 200 000 (horizon scaled at the shipped sample time,
also with `--markdown`), each in a fresh process with an empty compile cache: the library does not
depend on N (the time tables are run-time data), so the time should not grow with N.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tables

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from delay_reference import seed_rhs, solve_delay_reference, wellposed_output, wellposed_rhs  # noqa: E402

import symilc  # noqa: E402

MODEL = "wellposed_example"
TAU = 0.037
WARM_START = f"""
import time
start = time.perf_counter()
import numpy as np
import symilc
imported = time.perf_counter()
problem = symilc.load_problem({str(MODEL)!r})
u = np.random.default_rng(0).normal(size=(problem.N + 1, 2))
result = symilc.simulate(problem, u, delay={TAU})
done = time.perf_counter()
assert result.success
print(imported - start, done - imported)
"""


COLD_BUILD = """
import sys, time
import numpy as np
import symilc
base = symilc.load_problem({model!r})
problem = base.replace(horizon={N} * base.sample_time)
start = time.perf_counter()
symilc.simulate(problem, np.zeros((problem.N + 1, 2)), delay={tau}, build="fixed")
first = time.perf_counter() - start
start = time.perf_counter()
symilc.simulate(problem, np.zeros((problem.N + 1, 2)), delay={tau}, build="fixed")
print(problem.N, first, time.perf_counter() - start)
"""


def compile_times(sizes=(200, 20_000, 200_000)) -> tables.Table:
    """The fixed build's first call (compile + one trial) and a second call, at each N, cold cache."""
    rows = []
    for N in sizes:
        with tempfile.TemporaryDirectory() as cache:
            out = subprocess.run([sys.executable, "-c", COLD_BUILD.format(model=MODEL, N=N, tau=TAU)], check=True,
                                 capture_output=True, text=True, env={**os.environ, "SYMILC_CACHE": cache})
        n, first, second = out.stdout.split()
        rows.append((f"{int(n):,}".replace(",", " "), f"{float(first):.2f}", f"{float(second) * 1e3:.2f}"))
    return tables.Table(f"the fixed build of {MODEL} at tau = {TAU}: cold compile cache, a fresh process per N "
                        "(goal: independent of N)",
                        ("N", "first call: compile + one trial, s", "then one trial, ms"), rows,
                        ("The compiled library does not depend on N (the time tables are run-time data), so the "
                         "first column should not grow with N.",))


_SYMENGINE_OPS = {
    "ADD": lambda a, b: a + b, "SUB": lambda a, b: a - b, "MUL": lambda a, b: a * b, "DIV": lambda a, b: a / b,
    "NEG": lambda a: -a, "SQ": lambda a: a**2, "TWICE": lambda a: 2 * a, "INV": lambda a: 1 / a,
    "POW": lambda a, b: a**b, "CONSTPOW": lambda a, b: a**b,
}
_SYMENGINE_FUNCTIONS = {"SQRT": "sqrt", "SIN": "sin", "COS": "cos", "TAN": "tan", "EXP": "exp", "LOG": "log",
                        "TANH": "tanh", "SINH": "sinh", "COSH": "cosh", "ATAN": "atan", "ASIN": "asin",
                        "ACOS": "acos", "FABS": "Abs", "ATAN2": "atan2", "ERF": "erf"}


def to_symengine(expr, names: dict):
    """A scalar CasADi SX expression as a symengine one; ``names`` maps SX symbol names to symengine."""
    import casadi as ca
    import symengine as se

    ops = {getattr(ca, f"OP_{k}"): v for k, v in _SYMENGINE_OPS.items()}
    ops.update({getattr(ca, f"OP_{k}"): getattr(se, v) for k, v in _SYMENGINE_FUNCTIONS.items()})
    memo: dict = {}

    def convert(e):
        if e.is_constant():
            return se.RealDouble(float(ca.DM(e)))
        if e.is_symbolic():
            return names[e.name()]
        key = e.element_hash()
        if key not in memo:
            memo[key] = ops[e.op()](*(convert(e.dep(i)) for i in range(e.n_dep())))
        return memo[key]

    return convert(expr)


def jitcdde_trial(problem, u, delay: float):
    """The problem's plant (nominal parameters, w on) in jitcdde with the input and the known inputs as control
    parameters: u held, the known inputs' forcing E r_i plus (t - t_i) times its ramp (nonzero for the
    first-order-held ones, ``Problem.known_ramp``), as symilc's trial has them; returns trial() -> (x at the sample
    times, step attempts). Expressions are translated from the model's CasADi graph."""
    import casadi as ca
    import symengine as se
    from jitcdde import jitcdde, t, y

    plant = problem.plant
    n, m = plant.n, plant.m
    us = [se.Symbol(f"u{j}") for j in range(m)]
    levels, slopes, start = [se.Symbol(f"e{i}") for i in range(n)], [se.Symbol(f"s{i}") for i in range(n)], se.Symbol("ti")
    forcing, ramp = problem.known_forcing[0], problem.known_ramp
    names = {plant.t.name(): t}
    names.update({plant.x[j].name(): y(j) for j in range(n)})
    names.update({plant.x_tau[j].name(): y(j, t - delay) for j in range(n)})
    rhs = ca.substitute(plant.f + plant.w, plant.p, ca.DM(plant.nominal_params))
    B = ca.substitute(plant.B, plant.p, ca.DM(plant.nominal_params))
    f = []
    for i in range(n):
        row = to_symengine(rhs[i], names)
        for j in range(m):
            if not B[i, j].is_zero():
                row = row + to_symengine(B[i, j], names) * us[j]
        if plant.known_count:
            row = row + levels[i] + (t - start) * slopes[i]
        f.append(row)
    known = (levels + slopes + [start]) if plant.known_count else []
    dde = jitcdde(f, control_pars=us + known, max_delay=max(delay, 1e-6), verbose=False)
    here = os.getcwd()
    with tempfile.TemporaryDirectory() as build:  # jitcdde's setuptools build must not read our pyproject
        os.chdir(build)
        try:
            dde.compile_C(verbose=False)
        finally:
            os.chdir(here)
    times = problem.timepts

    def trial():
        dde.purge_past()
        dde.constant_past(problem.x0, time=0.0)
        dde.set_integration_parameters(rtol=1e-9, atol=1e-11, first_step=1e-4, max_step=problem.sample_time)
        out, attempts = [np.array(problem.x0)], 0
        for i in range(problem.N):
            dde.set_parameters(*u[i], *((*forcing[i], *ramp[i], times[i]) if plant.known_count else ()))
            dde.adjust_diff(shift_ratio=1e-8)
            target = times[i + 1]
            while target - dde.t > 1e-12:
                free = dde.dt
                dde.dt = min(free, target - dde.t)  # land exactly on the next sample instant
                attempts += 1
                if dde.try_single_step(dde.dt):
                    dde.DDE.accept_step()
                    if dde.dt < free and target - dde.t <= 1e-12:
                        dde.dt = free          # the cut was only to land; keep the step size
            out.append(dde.DDE.get_recent_state(target))
            dde.DDE.forget(dde.max_delay)
        return np.array(out), attempts

    return trial


def function_plant(kind: str):
    """The 2-state plant of the issue written with tanh / atan / sqrt, or with sin / cos / exp."""
    import casadi as ca

    plant = symilc.Plant(2, 1, 1, name=f"two states, {kind}")
    x, xt = plant.x, plant.x_tau
    if kind == "tanh/atan/sqrt":
        f = ca.vertcat(-x[0] + ca.tanh(xt[1]) + 0.3 * ca.atan(x[1]),
                       -2 * x[1] + ca.sqrt(1 + xt[0] ** 2) - 1 + 0.2 * ca.tanh(x[0]))
    else:
        f = ca.vertcat(-x[0] + ca.sin(xt[1]) + 0.3 * ca.cos(x[1]),
                       -2 * x[1] + ca.exp(-xt[0] ** 2) - 1 + 0.2 * ca.sin(x[0]))
    plant.set_dynamics(f=f, B=ca.vertcat(1.0, 0.5))
    plant.set_output(g=x[0])
    return symilc.Problem(plant, reference=0.0, horizon=10.0, sample_time=0.05, delay_bounds=(0.02, 0.05),
                          delay=0.035, x0=[0.5, -0.2])


def plants_table(rounds: int) -> list[tables.Table]:
    """Every shipped model and the two function plants: one trial, 1000 trials, jitcdde on the same plant."""
    cases = [(name, symilc.load_problem(name)) for name in symilc_models()]
    cases += [(kind, function_plant(kind)) for kind in ("tanh/atan/sqrt", "sin/cos/exp")]
    cores = os.cpu_count() or 1
    rows = []
    for name, problem in cases:
        m, tau = problem.plant.m, problem.delay
        u = np.random.default_rng(0).normal(size=(problem.N + 1, m)) * 0.3
        batch_u = np.random.default_rng(1).normal(size=(1000, problem.N + 1, m)) * 0.3
        first = symilc.simulate(problem, u, delay=tau)
        symilc.simulate_batch(problem, batch_u[:8], delay=tau)
        comparable = not problem.plant.discrete   # jitcdde integrates a continuous-time delay equation
        jit = jitcdde_trial(problem, u, tau) if comparable else None
        x_jit = jit()[0] if comparable else None
        single, batch, jit_times = [], [], []
        for _ in range(rounds):
            single.append(timed(lambda: symilc.simulate(problem, u, delay=tau), 200))
            batch.append(timed(lambda: symilc.simulate_batch(problem, batch_u, delay=tau), 1))
            if comparable:
                jit_times.append(timed(jit, 1))
        med = [tuple(float(np.median([r[k] for r in v])) for k in (0, 1)) if v else None
               for v in (single, batch, jit_times)]
        rows.append((name, problem.N, "exact" if symilc.simulation.exact_flow(problem) else first.steps.substeps, med,
                     float(np.max(np.abs(first.x - x_jit) / np.maximum(1.0, np.abs(x_jit)))) if comparable else None))
    worst_one = max(r[3][0][1] for r in rows)
    worst_batch = max(r[3][1][1] / cores for r in rows)
    table = tables.Table(
        f"every shipped model and two function plants: symilc beside jitcdde on the same plant, medians of {rounds} "
        "rounds, input u ~ 0.3 N(0, 1)",
        ("plant", "N", "substeps", "one trial (wall / CPU)", "1000 trials (wall / CPU per core)",
         "jitcdde one trial", "jitcdde / symilc", "x vs jitcdde"),
        [(name, str(N), str(sub), f"{one[0] * 1e6:.0f} / {one[1] * 1e6:.0f} us",
          f"{thousand[0] * 1e3:.1f} / {thousand[1] / cores * 1e3:.1f} ms",
          "-" if jt is None else f"{jt[0] * 1e3:.1f} ms", "-" if jt is None else f"{jt[0] / one[0]:.0f}x",
          "-" if diff is None else f"{diff:.1e}") for name, N, sub, (one, thousand, jt), diff in rows],
        ("x vs jitcdde: max |x - x_jitcdde| / max(1, |x_jitcdde|) over the trial; '-': a discrete-time plant, which "
         "has no jitcdde counterpart.",
         "substeps 'exact': a linear time-invariant plant, whose trial is its exact sampled flow (matrix "
         "exponentials), no RK4 step.",
         f"CPU per core: the batch's CPU time over the {cores} cores it runs on.",
         f"goal one trial <= 50 us: {'met' if worst_one <= 50e-6 else 'MISSED'} (worst CPU {worst_one * 1e6:.0f} us); "
         f"goal 1000 trials <= 20 ms: {'met' if worst_batch <= 20e-3 else 'MISSED'} "
         f"(worst CPU per core {worst_batch * 1e3:.1f} ms)."))
    return [table]


def seed_window_table() -> tables.Table:
    """The paper's example on [0, 2] with the plants table's input: symilc and jitcdde against a DOP853
    method-of-steps reference (rtol 1e-13), the largest relative state error up to each time. Its x_2 grows like
    e^(5t), so f's term 3 sin(x_2(t - tau)) oscillates at about 5 |x_2| rad/s: once that is large against the
    fixed RK4 step, the step no longer resolves the trajectory (jitcdde's adaptive step does)."""
    problem = symilc.load_problem("seed_example").replace(horizon=2.0)
    u = np.random.default_rng(0).normal(size=(problem.N + 1, 2)) * 0.3  # the plants table's first samples
    times = problem.timepts
    ref = solve_delay_reference(seed_rhs, problem.x0, u, times, problem.delay, rtol=1e-13, atol=1e-13)
    ours = symilc.simulate(problem, u)
    x_jit = jitcdde_trial(problem, u, problem.delay)()[0]

    def upto(x, i):
        return float(np.max(np.abs(x[:i + 1] - ref[:i + 1]) / np.maximum(1.0, np.abs(ref[:i + 1]))))

    rows = []
    for t in (0.5, 1.0, 1.2, 1.4, 1.6, 2.0):
        i = int(round(t / problem.sample_time))
        h = problem.sample_time / ours.steps.substeps
        rows.append((f"{t:g}", f"{abs(ref[i, 1]):.3g}", f"{5 * abs(ref[i, 1]) * h:.2g}", f"{upto(ours.x, i):.1e}",
                     f"{upto(x_jit, i):.1e}"))
    return tables.Table(
        "seed_example on [0, 2]: against a DOP853 method-of-steps reference (rtol 1e-13), input u ~ 0.3 N(0, 1)",
        ("t", "|x_2(t)|", "5 |x_2| h", "symilc, max rel. error up to t", "jitcdde, max rel. error up to t"), rows,
        (f"h = dT / {ours.steps.substeps}, the longest RK4 step. 3 sin(x_2(t - tau)) in f oscillates at about "
         "5 |x_2| rad/s; the fixed step resolves it only while 5 |x_2| h is small.",
         f"symilc's result: success {ours.success}, its own error estimate {ours.error_estimate:.2g}: "
         f"{ours.message}"))


def symilc_models() -> list[str]:
    from symilc.shipped import names

    return names()


def timed(fn, repeat: int = 1) -> tuple[float, float]:
    """(wall, CPU) seconds per call; CPU time counts every thread of the process."""
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - wall) / repeat, (time.process_time() - cpu) / repeat


def main() -> None:
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--compile", action="store_true", help="the fixed build's cold compile time against N")
    parser.add_argument("--plants", action="store_true", help="only the table over the shipped models and the "
                        "function plants")
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    if args.compile:
        run.emit([compile_times()], args.markdown)
        return
    if args.plants:
        run.emit([*plants_table(args.rounds), seed_window_table()], args.markdown)
        return

    problem = symilc.load_problem(MODEL)
    N, times = problem.N, problem.timepts
    u = np.random.default_rng(0).normal(size=(N + 1, 2))
    batch_u = np.random.default_rng(1).normal(size=(1000, N + 1, 2))
    y_ref = wellposed_output(solve_delay_reference(wellposed_rhs, problem.x0, u, times, TAU), times)

    start = time.perf_counter()
    for _ in range(2):  # a delay that repeats: the fixed build (compiled once, then on disk)
        first = symilc.simulate(problem, u, delay=TAU)
    symilc.simulate_batch(problem, batch_u[:8], delay=TAU)  # the SIMD build
    prepared = time.perf_counter() - start
    warm = [float(v) for v in subprocess.run([sys.executable, "-c", WARM_START], capture_output=True, text=True,
                                             check=True).stdout.split()]
    sweep = symilc.simulate(problem, u, delay=TAU, build="sweep")
    jit = jitcdde_trial(problem, u, TAU)
    x_jit, attempts = jit()

    def scipy_trial():
        return solve_delay_reference(wellposed_rhs, problem.x0, u, times, TAU, rtol=1e-10, atol=1e-10,
                                     cache=False)   # timed: every call solves

    errors = {
        "symilc.simulate (fixed build)": np.max(np.abs(first.y - y_ref)),
        "symilc.simulate (sweep build)": np.max(np.abs(sweep.y - y_ref)),
        "jitcdde (rtol 1e-9, atol 1e-11)": np.max(np.abs(wellposed_output(x_jit, times) - y_ref)),
        "scipy DOP853, method of steps (rtol 1e-10)": np.max(np.abs(wellposed_output(scipy_trial(), times) - y_ref)),
    }
    batch_error = max(np.max(np.abs(r.y - symilc.simulate(problem, batch_u[k], delay=TAU).y))
                      for k, r in enumerate(symilc.simulate_batch(problem, batch_u[:16], delay=TAU)))

    delays = np.linspace(*problem.delay_bounds, 1000)
    cases = {
        "symilc.simulate (fixed build)": (lambda: symilc.simulate(problem, u, delay=TAU), 200),
        "symilc.simulate (sweep build)": (lambda: symilc.simulate(problem, u, delay=TAU, build="sweep"), 50),
        "batch": (lambda: symilc.simulate_batch(problem, batch_u, delay=TAU), 1),
        "sweep batch": (lambda: symilc.simulate_batch(problem, batch_u, delay=delays), 1),
        "jitcdde (rtol 1e-9, atol 1e-11)": (jit, 1),
        "scipy DOP853, method of steps (rtol 1e-10)": (scipy_trial, 1),
    }
    rounds = {name: [] for name in cases}
    for _ in range(args.rounds):
        for name, (fn, repeat) in cases.items():
            rounds[name].append(timed(fn, repeat))
    wall = {name: float(np.median([w for w, _ in v])) for name, v in rounds.items()}
    cpu = {name: float(np.median([c for _, c in v])) for name, v in rounds.items()}
    cores = os.cpu_count() or 1

    fast, jit_name = "symilc.simulate (fixed build)", "jitcdde (rtol 1e-9, atol 1e-11)"
    trial = tables.Table(
        f"one {N + 1}-sample trial of {MODEL}, tau = {TAU}, rough held input: error against a DOP853 method-of-steps "
        f"reference (rtol 1e-13), medians of {args.rounds} interleaved rounds",
        ("method", "max |y - y_ref|", "wall us", "CPU us", "wall / symilc", "CPU / symilc"),
        [(name, f"{err:.1e}", f"{wall[name] * 1e6:.1f}", f"{cpu[name] * 1e6:.1f}", f"{wall[name] / wall[fast]:.1f}",
          f"{cpu[name] / cpu[fast]:.1f}") for name, err in errors.items()],
        (f"jitcdde step attempts per sample: {attempts / N:.0f}.",
         f"symilc's trials compiled (or loaded from the compile cache) in {prepared:.1f} s before the rounds."))
    batches = tables.Table(
        f"many trials and a warm process start ({cores} threads)",
        ("measured", "wall", "CPU", f"CPU / {cores} cores", "check"),
        [(f"simulate_batch, 1000 trials at tau = {TAU} (SIMD lanes)", f"{wall['batch'] * 1e3:.1f} ms",
          f"{cpu['batch'] * 1e3:.1f} ms", f"{cpu['batch'] / cores * 1e3:.1f} ms",
          f"max |y - y_single| = {batch_error:.1e}"),
         ("simulate_batch, 1000 trials over 1000 delays (sweep build)", f"{wall['sweep batch'] * 1e3:.1f} ms",
          f"{cpu['sweep batch'] * 1e3:.1f} ms", f"{cpu['sweep batch'] / cores * 1e3:.1f} ms", "-"),
         ("warm process start: import symilc", f"{warm[0]:.2f} s", "-", "-", "-"),
         ("warm process start: `load_problem` + first trial", f"{warm[1]:.3f} s", "-", "-", "-")])

    err = max(errors[fast], errors["symilc.simulate (sweep build)"])
    goals = [("one trial through symilc.simulate <= 100 us", wall[fast] <= 100e-6, cpu[fast] <= 100e-6,
              f"wall {wall[fast] * 1e6:.0f} us, CPU {cpu[fast] * 1e6:.0f} us"),
             (">= 300x jitcdde", wall[jit_name] / wall[fast] >= 300, cpu[jit_name] / cpu[fast] >= 300,
              f"wall {wall[jit_name] / wall[fast]:.0f}x, CPU {cpu[jit_name] / cpu[fast]:.0f}x"),
             ("1000 trials <= 20 ms through simulate_batch", wall["batch"] <= 20e-3, cpu["batch"] / cores <= 20e-3,
              f"wall {wall['batch'] * 1e3:.1f} ms, CPU / {cores} cores {cpu['batch'] / cores * 1e3:.1f} ms"),
             ("warm start (load_problem + first trial) <= 0.5 s", warm[1] <= 0.5, warm[1] <= 0.5, f"{warm[1]:.3f} s"),
             ("every symilc error <= 1e-8", err <= 1e-8, err <= 1e-8, f"{err:.1e}")]
    verdicts = tables.Table(
        "the goals, judged on wall and on CPU time",
        ("goal", "measured", "verdict"),
        [(goal, value, "met" if met_wall else ("met on CPU time" if met_cpu else "MISSED"))
         for goal, met_wall, met_cpu, value in goals],
        ("A single-threaded call's wall time is its CPU time plus the time other processes hold the core, so "
         "CPU time (for the threaded batch: CPU time over the cores) is what an idle machine would show.",))
    run.emit([trial, batches, verdicts, *plants_table(args.rounds), seed_window_table()], args.markdown)


if __name__ == "__main__":
    main()
