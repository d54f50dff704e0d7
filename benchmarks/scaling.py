"""Cost of symilc's commands against the number of samples N: wall time and peak memory, fitted exponents.

Each measurement runs in its own subprocess (peak memory from resource.getrusage(RUSAGE_SELF).ru_maxrss
of that process; an address-space cap, --cap-gb, keeps a runaway size from taking the shared machine),
with an empty compile cache unless --warm, so the time includes building and compiling the trial for
that N, as a new user's first run does:

  learn   K iterations (default 100) of the paper's law (5)+(6) with a zero-phase Q;
  verify  symilc.verify with the same law, no confirmation run, at tau1, mid, tau2 (the same scenarios at
          every N; --refine: verify's own refinement, which adds delays where the radius varies; --method
          operator: the matrix-free path at every N, also where "auto" forms M, so its own exponent shows).

Models: the linear delay model (L = 0.5 I, Q 20 rad/s) and the well-posed model (constant L from
symilc.synthesize at the shipped N, Q 10 rad/s), the horizon scaled at the shipped sample time
(problem.replace(horizon=N dT)); --models n_greater_m: the tests' n > m plant (tests/nm_plant.py, dT = 0.01,
Q 20 rad/s), whose verdict is a fixed-point family at every N. Costs are fitted above the baseline of a process
that only imports symilc and builds the problem at the smallest N (its wall time and peak memory), so a constant
start-up does not flatten the fit: the exponent printed is the least-squares slope of log(cost) on
log(N) over the sizes measured, and beside it the slope between the two largest sizes (a constant compile
time flattens the small sizes; verify's default forms M up to 800 coordinates, 4 times faster at N = 200 than
its matrix-free path); the goal column says on which of the two the goal is met. Goals (issue 12): exponent
<= 1.15 for every command; at N = 20 000 learn <= 1 GB and verify <= 2 GB.

Run: PYTHONPATH=. python benchmarks/scaling.py [--learn 200,2000,20000,200000] [--verify 200,2000,20000]
     [--models linear_delay,wellposed_example] [--iterations 100] [--cap-gb 8] [--warm] [--json out.json]
     [--method auto|dense|operator] [--refine] [--markdown FILE]   (--markdown: also write the tables there,
                                                                    benchmarks/tables.py)
     PYTHONPATH=. python benchmarks/scaling.py --verdict --models n_greater_m --verify 2000,20000 --learn 20000
     [--tols 1e-2,1e-3]   (one table: verify's cost, products and decisions against the goals of issue 22, and
                           `symilc learn` with a --tol it meets and one it misses: the hint's cost)
     PYTHONPATH=. python benchmarks/scaling.py --dense-reference N [--delay TAU] [--model M]   (the map at N formed:
                                                                                    LAPACK vs matrix-free)
     PYTHONPATH=. python benchmarks/scaling.py --count-products N [--model M] [--method ...]   (where verify's
                                                                                    products with M go)
     PYTHONPATH=. python benchmarks/scaling.py --transient N STEPS   (the plain 2-norm's transient, matrix-free)
     PYTHONPATH=. python benchmarks/scaling.py --long-run N ITERATIONS   (verify's verdict against the loop at N)
     PYTHONPATH=. python benchmarks/scaling.py --u-block 200,500 [--feedback A]   (the n > m plant's u block formed:
                                                                  ||A_uu^k||_2 against the x0 block's rate^k)
"""

from __future__ import annotations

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
import tables

ROOT = Path(__file__).resolve().parent.parent
Q_CUTOFF = {"linear_delay": 20.0, "wellposed_example": 10.0, "n_greater_m": 20.0}
REFINE = os.environ.get("SYMILC_SCALING_REFINE") == "1"   # --refine: verify's own delay refinement (more delays
#   where the radius varies along the delay interval, which it does more at long horizons)
METHOD = os.environ.get("SYMILC_SCALING_METHOD", "auto")   # --method: verify's sampled-map path


def scaled_design(model: str, N: int):
    """(problem, law): the shipped model with horizon N dT at its own sample time dT, and the paper's law with
    the benchmark's Q and gain (the model's own L, or for the well-posed model, which proposes none, the
    constant L of smallest (7) at the shipped N)."""
    import symilc

    if model == "n_greater_m":   # the tests' n > m plant (3 states, 2 inputs), exact x_d at any horizon
        sys.path.insert(0, str(ROOT / "tests"))
        import nm_plant

        p = nm_plant.problem(N)
        return p, nm_plant.law(p)
    base = symilc.load_problem(model)
    gain = None
    if base.gain is None:
        gain = symilc.synthesize(base, structure="constant", scenarios="nominal").gain.evaluate([0.0])[0]
    p = base.replace(horizon=N * base.sample_time)
    return p, symilc.PaperLaw(p, gain, q_filter=Q_CUTOFF[model])


def child(command: str, model: str, N: int, iterations: int, tol: float | None = None) -> dict:
    """One measurement, in this (fresh) process; returns what the parent prints."""
    import symilc

    start = time.perf_counter()
    if command == "learn-cli":   # the command line builds its own problem, from a model file
        out = learn_command(model, N, iterations, tol)
        setup = 0.0
    else:
        p, law = scaled_design(model, N)
        setup = time.perf_counter() - start
    if command == "baseline":
        out = {"ok": True, "message": "import symilc and build the problem"}
    elif command == "learn":
        run = symilc.learn(p, law, iterations=iterations, disturbances=True, progress=False)
        out = {"ok": bool(np.isfinite(run.error_sup[-1])), "message": run.message}
    elif command == "verify":   # the same scenarios at every N (tau1, mid, tau2 x the parameter design): equal work
        tau1, tau2 = p.delay_bounds
        v = symilc.verify(p, law=law, confirm=0, delays=None if REFINE else [tau1, 0.5 * (tau1 + tau2), tau2],
                          method=METHOD)
        decisions = sorted({str(sc.decision) for sc in v.scenarios})
        rates = [sc.radius for sc in v.scenarios if sc.radius is not None]
        out = {"ok": True, "message": v.verdict,   # ran to its verdict (which may be "cannot be certified")
               "products": int(sum(v.products.values())), "decisions": decisions, "scenarios": len(v.scenarios),
               "rate": max(rates) if rates else None}
    out.update(wall=time.perf_counter() - start, setup=setup,
               peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    return out


MAP_BUILDERS = ("formed_map", "sampled_map", "operator_sampled_map", "trial_map_operator")


def count_map_builds() -> list[str]:
    """Wrap symilc's sampled-map builders (``symilc.lifted.maps``) under every name a loaded symilc module holds
    them by, and return the list that each call appends its builder's name to: empty after a run that built no
    sampled map. Modules imported later bind the wrapped names (they import them from these modules)."""
    import functools

    import symilc.lifted.maps as maps

    calls: list[str] = []

    def counted(builder):
        @functools.wraps(builder)
        def wrapper(*args, **kwargs):
            calls.append(builder.__name__)
            return builder(*args, **kwargs)
        return wrapper

    wrapped = {id(getattr(maps, name)): counted(getattr(maps, name)) for name in MAP_BUILDERS}
    for name, module in list(sys.modules.items()):
        if module is not None and (name == "symilc" or name.startswith("symilc.")):
            for attr, value in list(vars(module).items()):
                if id(value) in wrapped and callable(value):
                    setattr(module, attr, wrapped[id(value)])
    return calls


def learn_command(model: str, N: int, iterations: int, tol: float) -> dict:
    """``symilc learn`` as a user runs it (the command line: the run, its message and, when the run misses
    ``tol``, learn's hint) on ``model`` at N, through a model file whose ``problem()`` is :func:`scaled_design`'s
    and the law flags of its law (the paper's law with the model's own L and its Q), with ``--json``, whose
    message carries the hint as the text output does; the sampled maps built on the way are counted
    (:func:`count_map_builds`)."""
    import contextlib
    import io

    from symilc import cli

    calls = count_map_builds()
    with tempfile.TemporaryDirectory(prefix="symilc-scaling-model-") as folder:
        path = Path(folder) / f"{model}_{N}.py"
        path.write_text(f"import sys\nsys.path.insert(0, {str(ROOT / 'benchmarks')!r})\n"
                        "from scaling import scaled_design\n\n\n"
                        f"def problem():\n    return scaled_design({model!r}, {N})[0]\n")
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            status = cli.main(["learn", str(path), "--iterations", str(iterations), "--tol", repr(tol),
                               "--q-filter", repr(Q_CUTOFF[model]), "--json"])
    lines = [ln for ln in printed.getvalue().splitlines() if ln.startswith("{")]
    if status not in (0, 1) or not lines:
        return {"ok": False, "message": f"symilc learn exit {status}: {printed.getvalue().strip()[-200:]}"}
    run = json.loads(lines[-1])
    return {"ok": True, "met": bool(run["success"]), "message": run["message"], "tol": tol,
            "final_error_sup": run["final_error_sup"], "map_builds": calls}


def measure(command: str, model: str, N: int, iterations: int, cap_gb: float, warm: bool,
            tol: float | None = None) -> dict:
    """Run ``child`` in a subprocess under an address-space cap; a crash or the cap gives ok = False. ``cpu``: the
    CPU time (user + system) of that process and of every process it waited for (the C compiler's), in s."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    tmp = None
    if not warm:
        tmp = tempfile.TemporaryDirectory(prefix="symilc-scaling-")
        env["SYMILC_CACHE"] = tmp.name
    cap = int(cap_gb * 2 ** 30)

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--child", command, model, str(N), str(iterations),
                           *([] if tol is None else [repr(tol)])],
                          capture_output=True, text=True, env=env, preexec_fn=limit)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if tmp is not None:
        tmp.cleanup()
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"command": command, "model": model, "N": N, "ok": False, "wall": wall, "cpu": cpu, "peak_mb": None,
                "message": f"exit {proc.returncode} (cap {cap_gb:g} GB): {tail}"}
    inside = json.loads(lines[-1])
    inside["inside"] = inside.pop("wall")   # the child's own time after its imports; wall is the whole process
    return {"command": command, "model": model, "N": N, **inside, "wall": wall, "cpu": cpu}


def exponent(sizes, costs) -> float | None:
    """Least-squares slope of log(cost) against log(N) (None with fewer than two positive points)."""
    pts = [(n, c) for n, c in zip(sizes, costs, strict=True) if c is not None and c > 0]
    if len(pts) < 2:
        return None
    x, y = np.log([n for n, _ in pts]), np.log([c for _, c in pts])
    return float(np.polyfit(x, y, 1)[0])


def _reference_map(N: int, delay: float | None = None, model: str = "wellposed_example"):
    """The benchmark's design of ``model`` at N and ``delay`` (None: the nominal one), at its nominal parameters:
    (problem, M restricted to the coordinates verify keeps, times)."""
    from symilc.desired import desired_trajectory, resample
    from symilc.lifted import restricted_operator, trial_map_operator

    p, law = scaled_design(model, N)
    p = p if delay is None else p.replace(delay=float(delay))
    near = resample(p, desired_trajectory(p), p.timepts, p.delay)
    M, _ = trial_map_operator(p, law, p.delay, near)
    n, m = p.plant.n, p.plant.m
    keep = np.ones(M.shape[0], dtype=bool)
    keep[:n] = np.any(np.asarray(law.x0_gain) != 0.0, axis=1)   # x0 entries the law never moves
    times = np.concatenate([np.zeros(n), np.repeat(p.timepts, m)])[keep]
    return p, restricted_operator(M, keep), times


def dense_reference(N: int, delay: float | None = None, model: str = "wellposed_example") -> None:
    """What the matrix-free verifier is up against at N: M formed from N products; LAPACK's eigenvalues of M and
    of the similar W M W^-1 (W = e^(-lambda t), the weight verify picks), ARPACK on both, the certificates."""
    from scipy.linalg import lu_factor, lu_solve

    from symilc import lifted

    p, M, times = _reference_map(N, delay, model)
    D = M.matmat(np.eye(M.shape[0]))
    lam, w = lifted.time_weights(M, times)[0]
    DW = (w[:, None] * D) / w[None, :]
    for name, A, op in (("M", D, M), (f"W M W^-1 (lambda = {lam:.4g} /s)", DW, lifted.weighted(M, w))):
        values = np.linalg.eigvals(A)
        moduli = np.sort(np.abs(values))[::-1]
        radius, gelfand, _ = lifted.operator_radius(op)
        print(f"N = {N}, tau = {p.delay:g}, {name}: LAPACK radius {moduli[0]:.6f} "
              f"(next {np.round(moduli[1:4], 6).tolist()}); matrix-free {radius.value:.6f} ({radius.describe()}), "
              f"power iteration {gelfand:.6f}", flush=True)
    top = values[np.argmax(np.abs(values))]   # of W M W^-1: where in t its eigenvector lives (inverse iteration)
    shifted = lu_factor(DW - top * (1 + 1e-10) * np.eye(DW.shape[0]))
    x = np.random.default_rng(0).standard_normal(DW.shape[0]) + 0j
    for _ in range(3):
        x = lu_solve(shifted, x)
        x /= np.linalg.norm(x)
    mass = np.abs(x) / np.abs(x).max()
    span = times[mass > 1e-6]
    print(f"  the top eigenvector of W M W^-1 ({top:.6f}): above 1e-6 of its peak only for t in [{span.min():g}, "
          f"{span.max():g}] s of [0, {times.max():g}], its peak at t = {times[np.argmax(mass)]:g} s")
    print(f"  first power of two with ||M^k||_2 < 1 (dense squaring): {lifted.contractive_power_of_two(D)}")
    found = lifted.weighted_contractive_power(M, times, products=20000)
    k, why, lam = found.k, found.why, found.weight
    print(f"  weighted certificate: {why}")
    if k is not None:
        wc = lifted.time_weight(lam, times)
        P = np.linalg.matrix_power((wc[:, None] * D) / wc[None, :], k)
        print(f"  the same formed densely: ||W M^{k} W^-1||_2 = {np.linalg.norm(P, 2):.6f} (LAPACK SVD)")


def count_products(N: int, model: str, method: str) -> None:
    """verify at tau1, mid and tau2 (as the verify rows) and the products with M each purpose spent (the Verdict's
    own count, ``Verdict.products``): where the time goes at N; then each sampled map's row (radius, its
    source, the certificate) and the limit that stopped a search."""
    import symilc

    p, law = scaled_design(model, N)
    tau1, tau2 = p.delay_bounds
    start = time.perf_counter()
    v = symilc.verify(p, law=law, confirm=0, delays=[tau1, 0.5 * (tau1 + tau2), tau2], method=method)
    wall = time.perf_counter() - start
    total = sum(v.products.values())
    print(f"{model}, N = {N}: verify {wall:.1f} s, {total} products with M"
          + (f" ({1e3 * wall / total:.2f} ms per product, everything included)" if total else " (the maps are formed)"))
    for name, used in v.products.items():
        print(f"  {name:34} {used:>7} products")
    for sc in v.scenarios:
        print(f"  tau = {sc.delay:g}: {sc.decision}, rate {sc.radius:.6g}, products {sc.products}, limit {sc.limit}")
    for c in v.checks:
        if c.kind == "sampled":
            print(f"  {c.name}: {c.evidence}")
    print(f"  verdict: {v.verdict[:160]}")


def transient(N: int, steps: int) -> None:
    """||M^j v|| of one seeded unit vector v, j up to ``steps``, without forming M: how long and how far the plain
    2-norm's transient grows before it decays (a lower bound on ||M^j||_2 wherever it is >= 1)."""
    import time as clock

    _, M, _ = _reference_map(N)
    v = np.random.default_rng(3).standard_normal(M.shape[0])
    v /= np.linalg.norm(v)
    log, start = 0.0, clock.perf_counter()
    for j in range(1, steps + 1):
        v = M.matvec(v)
        norm = float(np.linalg.norm(v))
        log += np.log(norm)
        v /= norm
        if j & (j - 1) == 0 or j % 1000 == 0:
            print(f"N = {N}: ||M^{j} v|| = {np.exp(log):.4g} ({clock.perf_counter() - start:.0f} s)", flush=True)


def long_run(N: int, iterations: int) -> None:
    """verify's verdict on the well-posed design at N against the loop itself: ``iterations`` trials of the same law
    at tau1, mid and tau2 (``learn_sweep``, no disturbances, so the linearized verdict is what is tested), with
    sup|e| at the first trial, its peak and the last, and the trial from which it stays below its first value."""
    import symilc

    p, law = scaled_design("wellposed_example", N)
    tau1, tau2 = p.delay_bounds
    delays = [tau1, 0.5 * (tau1 + tau2), tau2]
    start = time.perf_counter()
    v = symilc.verify(p, law=law, confirm=0, delays=delays)
    print(f"N = {N}: verify ({time.perf_counter() - start:.0f} s): {v.verdict[:160]}", flush=True)
    for check in v.checks:
        if check.kind == "sampled" and "plain 2-norm" in check.evidence:
            print(f"  {check.where}: {check.evidence[check.evidence.index('the plain 2-norm'):][:260]}")
    start = time.perf_counter()
    sweep = symilc.learn_sweep(p, law, iterations=iterations, delays=delays, disturbances=False, progress=False)
    print(f"  {iterations} trials at each delay ({time.perf_counter() - start:.0f} s):")
    for tau, sup in zip(delays, sweep.error_sup, strict=True):
        sup = sup[np.isfinite(sup)]
        settled = int(np.flatnonzero(sup >= sup[0])[-1]) + 2   # the last trial at or above the first, plus one
        print(f"  tau = {tau:g}: sup|e| {sup[0]:.3g} at trial 1, peak {sup.max():.3g} at trial {int(sup.argmax()) + 1}, "
              f"{sup[-1]:.3g} at trial {sup.size}; below its first value from trial {settled} on", flush=True)


def u_block(sizes: list[int], feedback: float) -> None:
    """The tests' n > m plant's u block A_uu formed at each N (its sampled map at the nominal delay): its radius,
    its largest singular values, and ||A_uu^k||_2 against r^k, r the x0 block's closed-form rate. ``feedback`` a > 0:
    the variant whose actuated states feel -a (x1, 2 x2), where ||A_uu^k||_2 stays near 1 for longer the longer the
    horizon."""
    sys.path.insert(0, str(ROOT / "tests"))
    import nm_plant

    from symilc.desired import desired_trajectory, resample
    from symilc.lifted import sampled_map

    rate = nm_plant.x0_eigenvalues()[1]
    for N in sizes:
        p = nm_plant.problem(N, feedback)
        desired = resample(p, desired_trajectory(p), p.timepts, p.delay)
        m = sampled_map(p, nm_plant.law(p), p.delay, desired, method="dense")
        ku = m.keep.copy()
        ku[:p.plant.n] = False
        A = m.matrix[np.ix_(ku, ku)]
        sv = np.linalg.svd(A, compute_uv=False)
        print(f"N = {N}, feedback {feedback:g}: rho(A_uu) = {np.max(np.abs(np.linalg.eigvals(A))):.4f}, the map's "
              f"rate {m.rate:.6f} (closed form {rate:.6f}); singular values {np.round(sv[:6], 3).tolist()}", flush=True)
        P, row = np.eye(A.shape[0]), []
        for k in range(1, 101):
            P = P @ A
            if k in (1, 5, 10, 15, 20, 40, 60, 100):
                row.append(f"k = {k}: {np.linalg.norm(P, 2):.3g} (r^k {rate ** k:.3g})")
        print("  ||A_uu^k||_2: " + "; ".join(row), flush=True)


VERIFY_SECONDS = {2000: 20.0, 20000: 120.0}   # issue 22: verify of the n > m plant within these at these N
VERDICT_MB = 1024.0                            # and its peak under 1 GB
HINT_RATIO = 1.1                               # learn that misses --tol within 1.1x the run that meets it


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _verify_row(row: dict) -> tuple[str, ...]:
    """A verify measurement as a row of the verdict table: its cost, its products with M, its decisions and rate,
    and the goals of its N (time on wall and on CPU, memory)."""
    if not row["ok"]:
        return ("verify", row["model"], str(row["N"]), "-", f"{row['wall']:.1f}", f"{row['cpu']:.1f}", "-", "-",
                f"FAILED: {row['message'][:90]}", "-")
    rate = "-" if row["rate"] is None else f"{row['rate']:.6g}"
    verdict = f"{' / '.join(row['decisions'])} ({row['scenarios']} scenarios), rate {rate}"
    seconds = VERIFY_SECONDS.get(row["N"])
    goals = [] if seconds is None else [f"<= {seconds:g} s: wall {_met(row['wall'] <= seconds)}, "
                                        f"CPU {_met(row['cpu'] <= seconds)}"]
    goals.append(f"<= {VERDICT_MB:.0f} MB: {_met(row['peak_mb'] <= VERDICT_MB)}")
    return ("verify", row["model"], str(row["N"]), "-", f"{row['wall']:.1f}", f"{row['cpu']:.1f}",
            f"{row['peak_mb']:.0f}", str(row["products"]), verdict, "; ".join(goals))


def _learn_rows(meets: dict, misses: dict) -> list[tuple[str, ...]]:
    """The pair of learn measurements (the same run, a --tol it meets and one it misses) as two rows; the second
    gives the time of the one that misses over the one that meets, against the goal HINT_RATIO, and whether its
    hint built a sampled map."""
    def row(r: dict, goal: str) -> tuple[str, ...]:
        if not r["ok"]:
            return ("learn", r["model"], str(r["N"]), "-", f"{r['wall']:.1f}", f"{r['cpu']:.1f}", "-", "-",
                    f"FAILED: {r['message'][:90]}", goal)
        maps = len(r["map_builds"])
        said = (f"--tol {'met' if r['met'] else 'missed'} (last sup|e| {r['final_error_sup']:.3g}); "
                f"sampled maps built: {maps}")
        return ("learn", r["model"], str(r["N"]), f"{r['tol']:g}", f"{r['wall']:.1f}", f"{r['cpu']:.1f}",
                f"{r['peak_mb']:.0f}", "0" if maps == 0 else "-", said, goal)

    goal = "-"
    if meets["ok"] and misses["ok"]:
        if not meets["met"] or misses["met"]:
            goal = "not measured: choose --tols so that the first is met and the second missed"
        else:
            wall, cpu = misses["wall"] / meets["wall"], misses["cpu"] / meets["cpu"]
            goal = (f"x{wall:.2f} wall, x{cpu:.2f} CPU of the run that meets it; <= x{HINT_RATIO:g}: wall "
                    f"{_met(wall <= HINT_RATIO)}, CPU {_met(cpu <= HINT_RATIO)}; no map built: "
                    f"{_met(not misses['map_builds'])}")
    return [row(meets, "-"), row(misses, goal)]


def verdict_table(args, sizes: dict) -> tuple[tables.Table, list[dict]]:
    """--verdict: verify of each model at the --verify sizes (cost, products, decisions, goals) and, at each --learn
    size, ``symilc learn`` run twice, with the first of --tols (which it should meet) and the second (which it
    should miss, so that it prints its hint); one table, and the measurements."""
    tol_meets, tol_misses = (float(t) for t in args.tols.split(","))
    cells, rows = [], []
    for model in args.models.split(","):
        for N in sizes["verify"]:
            row = measure("verify", model, N, args.iterations, args.cap_gb, args.warm)
            rows.append(row)
            cells.append(_verify_row(row))
            print(" | ".join(cells[-1]), flush=True)
        for N in sizes["learn"]:
            pair = [measure("learn-cli", model, N, args.iterations, args.cap_gb, args.warm, tol)
                    for tol in (tol_meets, tol_misses)]
            rows += pair
            cells += _learn_rows(*pair)
            print(" | ".join(cells[-2]), "\n" + " | ".join(cells[-1]), flush=True)
    cache = "the compile cache kept from run to run (--warm)" if args.warm else "an empty compile cache per process"
    table = tables.Table(
        f"the verdict's cost: verify (no confirmation run, at tau1, mid, tau2; method {args.method}) and "
        f"`symilc learn` ({args.iterations} iterations) with a --tol it meets and one it misses, a fresh process "
        f"each, {cache}",
        ("command", "model", "N", "--tol", "wall s", "CPU s", "peak MB", "products with M", "result", "goal"),
        cells,
        ("CPU s: user + system time of the process and of the C compiler it ran; wall s: the whole process, "
         "its start-up and the compiling of the trial for that N included.",
         "products with M: the products with the sampled map that verify spent, over every purpose "
         "(`--count-products N --model MODEL` splits them); learn builds no sampled map (counted: calls to the "
         "map builders of symilc.lifted.maps).",
         f"Goals: verify within {', '.join(f'{s:g} s at N = {n}' for n, s in VERIFY_SECONDS.items())}, peak "
         f"under {VERDICT_MB:.0f} MB; learn that misses --tol (its message then carries the hint) within "
         f"{HINT_RATIO:g}x the time of the same run that meets it, building no sampled map."))
    return table, rows


def main() -> None:
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--learn", default="200,2000,20000,200000")
    parser.add_argument("--verify", default="200,2000,20000")
    parser.add_argument("--models", default="linear_delay,wellposed_example")
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--cap-gb", type=float, default=8.0)
    parser.add_argument("--method", default="auto", choices=["auto", "dense", "operator"],
                        help="verify's sampled-map path (auto: formed up to 800 coordinates, matrix-free beyond)")
    parser.add_argument("--refine", action="store_true",
                        help="verify with its default delay refinement instead of the fixed tau1, mid, tau2")
    parser.add_argument("--warm", action="store_true", help="reuse the compile cache (SYMILC_CACHE) instead of a fresh one")
    parser.add_argument("--json", help="also write the rows here")
    parser.add_argument("--verdict", action="store_true",
                        help="instead: one table of verify's cost at the --verify sizes and of `symilc learn` at the "
                             "--learn sizes run with each of --tols, against the goals of the verdict's cost")
    parser.add_argument("--tols", default="1e-2,1e-3", metavar="MEETS,MISSES",
                        help="with --verdict: a --tol the learn run meets and one it misses (default 1e-2,1e-3)")
    parser.add_argument("--child", nargs="+", help=argparse.SUPPRESS)   # COMMAND MODEL N ITERATIONS [TOL]
    parser.add_argument("--dense-reference", type=int, metavar="N",
                        help="instead: the well-posed model's sampled map at N formed densely (N products), its "
                             "eigenvalues by LAPACK unweighted and time-weighted, against ARPACK, the certificates")
    parser.add_argument("--delay", type=float, help="with --dense-reference: the delay tau (default: the nominal)")
    parser.add_argument("--model", default="wellposed_example", choices=sorted(Q_CUTOFF),
                        help="with --dense-reference or --count-products: the model (default wellposed_example)")
    parser.add_argument("--count-products", type=int, metavar="N",
                        help="instead: verify at N with its products with M counted by the part that spends them")
    parser.add_argument("--long-run", type=int, nargs=2, metavar=("N", "ITERATIONS"),
                        help="instead: verify's verdict on the well-posed design at N against ITERATIONS trials of the loop")
    parser.add_argument("--transient", type=int, nargs=2, metavar=("N", "STEPS"),
                        help="instead: ||M^j v|| of a unit vector on the well-posed model's map at N, j <= STEPS")
    parser.add_argument("--u-block", metavar="N,N",
                        help="instead: the n > m plant's u block formed at these N, ||A_uu^k||_2 against r^k")
    parser.add_argument("--feedback", type=float, default=0.0,
                        help="with --u-block: the n > m plant's variant with feedback -a (x1, 2 x2) on its states")
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    if args.refine:
        os.environ["SYMILC_SCALING_REFINE"] = "1"   # the children inherit these
    os.environ["SYMILC_SCALING_METHOD"] = args.method
    if args.dense_reference:
        dense_reference(args.dense_reference, args.delay, args.model)
        return
    if args.transient:
        transient(*args.transient)
        return
    if args.u_block:
        u_block([int(n) for n in args.u_block.split(",")], args.feedback)
        return
    if args.long_run:
        long_run(*args.long_run)
        return
    if args.count_products:
        count_products(args.count_products, args.model, args.method)
        return
    if args.child:
        command, model, N, iterations, *tol = args.child
        print(json.dumps(child(command, model, int(N), int(iterations), *map(float, tol))))
        return
    sizes = {"learn": [int(s) for s in args.learn.split(",") if s],
             "verify": [int(s) for s in args.verify.split(",") if s]}
    if args.verdict:
        table, rows = verdict_table(args, sizes)
        run.emit([table], args.markdown)
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1))
        return
    rows, cost_rows, fit_rows = [], [], []
    for model in args.models.split(","):
        base = measure("baseline", model, min(min(sizes["learn"] or [200]), 200), 1, args.cap_gb, True)
        cost_rows.append(("import", model, str(base["N"]), f"{base['wall']:.2f}", f"{base['cpu']:.2f}", "-",
                          f"{base['peak_mb'] or float('nan'):.0f}", "-", "baseline (import, problem)"))
        print(f"import  {model} N = {base['N']}: {base['wall']:.2f} s, {base['peak_mb'] or float('nan'):.0f} MB",
              flush=True)
        for command in ("learn", "verify"):
            got = []
            goal = 1024.0 if command == "learn" else 2048.0
            for N in sizes[command]:
                row = measure(command, model, N, args.iterations, args.cap_gb, args.warm)
                rows.append(row)
                got.append(row)
                peak = row["peak_mb"]
                result = f"{'ok' if row['ok'] else 'FAILED'}: {row['message'][:90]}"
                cost_rows.append((command, model, str(N), f"{row['wall']:.2f}", f"{row['cpu']:.2f}",
                                  f"{1e6 * (row['wall'] - base['wall']) / N:.1f}" if row["ok"] else "-",
                                  f"{peak:.0f}" if peak else "-", f"{peak / goal:.2f}" if peak else "-", result))
                print(f"{command:7} {model} N = {N}: {row['wall']:.2f} s, {peak or float('nan'):.0f} MB, {result}",
                      flush=True)
            ok = [r for r in got if r["ok"]]
            sizes_ok = [r["N"] for r in ok]
            wall = [r["wall"] - base["wall"] for r in ok]
            memory = [r["peak_mb"] - base["peak_mb"] for r in ok]
            fit = {"time": (exponent(sizes_ok, wall), exponent(sizes_ok[-2:], wall[-2:])),
                   "memory": (exponent(sizes_ok, memory), exponent(sizes_ok[-2:], memory[-2:]))}
            if len(ok) >= 2:
                at = next((r for r in ok if r["N"] == 20000), None)
                mem = ("not measured" if at is None else
                       f"{at['peak_mb']:.0f} MB, goal <= {goal:.0f}: {'met' if at['peak_mb'] <= goal else 'NOT met'}")
                last = [v[1] for v in fit.values() if v[1] is not None]
                every = [v[0] for v in fit.values() if v[0] is not None]
                verdict = ("met on all sizes" if every and max(every) <= 1.15 else
                           "met between the two largest sizes only" if last and max(last) <= 1.15 else "NOT met")
                slope = lambda a, b: "-" if a is None else f"N^{a:.2f} (N^{b:.2f})"  # noqa: E731
                fit_rows.append((command, model, ", ".join(map(str, sizes_ok)), slope(*fit["time"]),
                                 slope(*fit["memory"]), verdict, mem))
            rows.append({"command": f"{command} fit", "model": model, "sizes": sizes_ok,
                         "time_exponent": fit["time"][0], "time_exponent_largest": fit["time"][1],
                         "memory_exponent": fit["memory"][0], "memory_exponent_largest": fit["memory"][1],
                         "baseline_s": base["wall"], "baseline_mb": base["peak_mb"]})
    cache = "the compile cache kept from run to run (--warm)" if args.warm else "an empty compile cache per process"
    scenarios = "verify's own delay refinement" if REFINE else "verify at tau1, mid, tau2"
    run.emit([
        tables.Table(f"wall time and peak memory of each command against N, a fresh process each, {cache}; "
                     f"learn: {args.iterations} iterations; {scenarios} (method {args.method})",
                     ("command", "model", "N", "wall s", "CPU s", "wall above baseline per sample, us", "peak MB",
                      "peak / goal", "result"), cost_rows,
                     ("The baseline is a process that only imports symilc and builds the problem; its time and "
                      "memory are taken off before fitting.",
                      "CPU s: user + system time of the process and of the C compiler it ran.",
                      "Memory goals at N = 20 000: learn <= 1024 MB, verify <= 2048 MB (peak / goal uses the same "
                      "goal at every N).")),
        tables.Table("fitted exponents of the cost above the baseline against N (goal: exponent <= 1.15)",
                     ("command", "model", "sizes", "time: all sizes (two largest)", "memory: all sizes (two largest)",
                      "exponent goal", "peak at N = 20 000"), fit_rows,
                     ("The exponent is the least-squares slope of log(cost) on log(N); in brackets the slope between "
                      "the two largest sizes, which a constant compile time flattens less.",)),
    ], args.markdown)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
