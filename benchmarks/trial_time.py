"""Where a trial's time goes: wellposed_example as hand-written C beside symilc's, and seed_example's growth.

The hand-written trial does what symilc's fixed build does and nothing else: RK4 on symilc's grid (each sample
interval cut at tau and 2 tau mod dT, ``symilc.simulation.fixed_grid``), x(t - tau) by cubic Hermite
interpolation of the finished steps (their x and x' at both ends), B(t) and w(t) tabulated at the stage times
before the timed trials, each stage's B u + w once, the delayed state's sin and cos once per stage time, the
same per-step error estimate, and y = g(x) + v at the samples. Its sin and cos are libmvec's 4-wide ones on a
broadcast scalar where the C library has them (as symilc's C build calls them), the C library's otherwise.
The model's f, B, w, g and v are written out in C here, and where x(t - tau) is read is worked out here from
the grid, not taken from symilc. The two trials' x and y must agree to rounding (printed).

So the ratio "symilc C call / hand-written" says how far the generated code is from the design's floor, and
"simulate() / hand-written" adds what the Python around the call costs (input checks, the result).

A second table runs the paper's example (seed_example) on [0, H] for growing H with the same input: its state
grows like e^(5t) (its linear part's eigenvalues are 2 and 5), and what a further sample of the compiled trial
costs grows once |x(t - tau)| passes about 1e8, where the C library reduces the arguments of sin and cos by its
slow large-argument path (symilc's C build hands it every argument beyond 2^24).

Run: `python benchmarks/trial_time.py [--rounds 7] [--markdown FILE]` (needs gcc; `--markdown`: also write the
tables there, benchmarks/tables.py).
"""

from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tables

import symilc
from symilc.simulation import FixedTrial, _shapes, _simulator, _trial_for, fixed_grid

C_TEMPLATE = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#if defined(USE_MVEC) && defined(__AVX2__)
#define MVEC 1
typedef double v4 __attribute__((vector_size(32)));
v4 _ZGVdN4v_sin(v4); v4 _ZGVdN4v_cos(v4);
static inline double SIN(double x) { return _ZGVdN4v_sin(x - (v4){0})[0]; }
static inline double COS(double x) { return _ZGVdN4v_cos(x - (v4){0})[0]; }
#else
#define MVEC 0
#define SIN sin
#define COS cos
#endif
#define S @S@
#define K (2 * S + 1)          /* stage times per interval: the start, then the middle and end of each step */
static const double start[S] = {@STARTS@}, len[S] = {@LENGTHS@};
/* per stage time: the interval it reads (0 this one, 1 the one before, ...), the step, the Hermite theta */
static const int lag[K] = {@LAGS@}, seg[K] = {@SEGS@};
static const double theta[K] = {@THETAS@};

static void hermite(const double *d, double t, double h, double out[2]) {   /* d: x_a, x'_a, x_b, x'_b */
  double c0 = 2*t*t*t - 3*t*t + 1, c1 = (t*t*t - 2*t*t + t) * h, c2 = -2*t*t*t + 3*t*t, c3 = (t*t*t - t*t) * h;
  for (int c = 0; c < 2; c++) out[c] = c0 * d[c] + c1 * d[2 + c] + c2 * d[4 + c] + c3 * d[6 + c];
}

int main(int argc, char **argv) {
  int N = atoi(argv[1]), R = atoi(argv[2]);
  double dT = atof(argv[3]), x0[2] = {atof(argv[4]), atof(argv[5])};
  double *u = malloc(sizeof(double) * 2 * (N + 1)), *x = malloc(sizeof(double) * 2 * (N + 1));
  double *y = malloc(sizeof(double) * 2 * (N + 1)), *est = malloc(sizeof(double) * (N + 1));
  FILE *in = fopen(argv[6], "rb");
  if (fread(u, sizeof(double), 2 * (N + 1), in) != (size_t)(2 * (N + 1))) return 1;
  fclose(in);
  /* the tables, once per horizon: B(t) u + w(t) needs B, w at every stage time; v at every sample */
  double *B = malloc(sizeof(double) * N * K * 4), *w = malloc(sizeof(double) * N * K * 2);
  double *v = malloc(sizeof(double) * (N + 1) * 2);
  for (int i = 0; i < N; i++)
    for (int k = 0; k < K; k++) {
      double t = i * dT + (k == 0 ? 0.0 : start[(k - 1) / 2] + len[(k - 1) / 2] * (k % 2 ? 0.5 : 1.0));
      double *b = B + (i * K + k) * 4;
      b[0] = 2 + sin(0.5 * t); b[1] = 1; b[2] = -0.5; b[3] = 1 + 0.5 * cos(0.3 * t);   /* row-major */
      w[(i * K + k) * 2] = 0.4 * cos(0.1 * M_PI * t); w[(i * K + k) * 2 + 1] = 0.6 * cos(0.1 * M_PI * t);
    }
  for (int i = 0; i <= N; i++) {
    v[2 * i] = 0.1 * sin(0.1 * M_PI * i * dT); v[2 * i + 1] = 0.2 * sin(0.1 * M_PI * i * dT);
  }
  double (*steps)[S][8] = malloc(sizeof(double) * 8 * S * (N + @LAGMAX@));   /* the finished steps, history first */
  struct timespec a, b;
  clock_gettime(CLOCK_MONOTONIC, &a);
  for (int r = 0; r < R; r++) {
    double X[2] = {x0[0], x0[1]}, D = 0;
    for (int i = 0; i < @LAGMAX@; i++)          /* no declared history: x = x0, x' = 0 before t = 0 */
      for (int j = 0; j < S; j++) {
        double *s = steps[i][j];
        s[0] = s[4] = X[0]; s[1] = s[5] = X[1]; s[2] = s[3] = s[6] = s[7] = 0;
      }
    x[0] = X[0]; x[1] = X[1];
    y[0] = 2 * X[0] + SIN(X[1]) + v[0]; y[1] = X[1] + 0.5 * COS(X[0]) + v[1];
    est[0] = 0;
    for (int i = 0; i < N; i++) {
      double (*now)[8] = steps[i + @LAGMAX@], g[K][2], forcing[K][2];
      const double *ui = u + 2 * i;
      double scale[2] = {1 / (1 + fabs(X[0])), 1 / (1 + fabs(X[1]))}, total = 0, squares = 0;
      for (int k = 0; k < K; k++) {   /* B u + w per stage time; the delayed terms once they can be read */
        const double *bk = B + (i * K + k) * 4, *wk = w + (i * K + k) * 2;
        forcing[k][0] = bk[0] * ui[0] + bk[1] * ui[1] + wk[0];
        forcing[k][1] = bk[2] * ui[0] + bk[3] * ui[1] + wk[1];
      }
#define DELAYED(k) do { double xt[2]; \
        hermite(lag[k] ? steps[i + @LAGMAX@ - lag[k]][seg[k]] : now[seg[k]], theta[k], len[seg[k]], xt); \
        g[k][0] = 3 * SIN(xt[1]); g[k][1] = 2 * COS(xt[0]); } while (0)
#define F(k, s, out) do { out[0] = -2 * s[0] + g[k][0] + forcing[k][0]; \
        out[1] = -5 * s[1] + g[k][1] + forcing[k][1]; } while (0)
      double d[2];
      DELAYED(0);
      F(0, X, d);
      for (int j = 0; j < S; j++) {
        int mid = 1 + 2 * j, end = 2 + 2 * j;
        double h = len[j], s[2], k2[2], k3[2], k4[2], xn[2], dn[2];
        DELAYED(mid);
        DELAYED(end);
        s[0] = X[0] + h / 2 * d[0]; s[1] = X[1] + h / 2 * d[1]; F(mid, s, k2);
        s[0] = X[0] + h / 2 * k2[0]; s[1] = X[1] + h / 2 * k2[1]; F(mid, s, k3);
        s[0] = X[0] + h * k3[0]; s[1] = X[1] + h * k3[1]; F(end, s, k4);
        for (int c = 0; c < 2; c++) xn[c] = X[c] + h / 6 * (d[c] + 2 * k2[c] + 2 * k3[c] + k4[c]);
        F(end, xn, dn);
        double e = h / 6 * fmax(fabs(k4[0] - dn[0]) * scale[0], fabs(k4[1] - dn[1]) * scale[1]);
        total += e; squares += e * e;
        double *fin = now[j];
        fin[0] = X[0]; fin[1] = X[1]; fin[2] = d[0]; fin[3] = d[1];
        fin[4] = xn[0]; fin[5] = xn[1]; fin[6] = dn[0]; fin[7] = dn[1];
        X[0] = xn[0]; X[1] = xn[1]; d[0] = dn[0]; d[1] = dn[1];
      }
      D += sqrt(sqrt(total * total * total * squares));
      x[2 * (i + 1)] = X[0]; x[2 * (i + 1) + 1] = X[1];
      y[2 * (i + 1)] = 2 * X[0] + SIN(X[1]) + v[2 * (i + 1)];
      y[2 * (i + 1) + 1] = X[1] + 0.5 * COS(X[0]) + v[2 * (i + 1) + 1];
      est[i + 1] = D;
    }
  }
  clock_gettime(CLOCK_MONOTONIC, &b);
  printf("%.17g %d\n", ((b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec)) / R, MVEC);
  FILE *out = fopen(argv[7], "wb");
  fwrite(x, sizeof(double), 2 * (N + 1), out);
  fwrite(y, sizeof(double), 2 * (N + 1), out);
  fclose(out);
  return 0;
}
"""


def lookups(starts: list[float], lengths: list[float], tau: float, dT: float) -> list[tuple[int, int, float]]:
    """Where each stage time of an interval reads x(t - tau): (intervals back, step, theta). Worked out here from
    the grid; a read of a step that is not finished yet (which symilc extrapolates) is refused."""
    eps = 1e-9 * dT
    times = [(0.0, 0)] + [(a + c * h, j) for j, (a, h) in enumerate(zip(starts, lengths)) for c in (0.5, 1.0)]
    out = []
    for s, j in times:
        target = s - tau
        back = -math.floor(target / dT + 1e-12)
        r = target + back * dT
        step = max(k for k, a in enumerate(starts) if a <= r + eps)
        if back == 0 and step >= j:
            raise SystemExit(f"stage time {s} reads step {step} of its own interval before it is finished")
        out.append((back, step, (r - starts[step]) / lengths[step]))
    return out


def hand_written(problem, u: np.ndarray, substeps: int, rounds: int, repeat: int) -> tuple[float, np.ndarray,
                                                                                       np.ndarray, str]:
    """(seconds per trial, the trial's x and y, which sin and cos) of the hand-written C trial at symilc's grid."""
    compiler = shutil.which("gcc")
    if compiler is None:
        raise SystemExit("trial_time.py needs gcc")
    dT, tau = problem.sample_time, float(problem.delay)
    starts, lengths = fixed_grid(dT, substeps, tau, 2)
    located = lookups(starts, lengths, tau, dT)
    fill = {"S": str(len(starts)), "STARTS": ", ".join(map(repr, starts)), "LENGTHS": ", ".join(map(repr, lengths)),
            "LAGS": ", ".join(str(b) for b, _, _ in located), "SEGS": ", ".join(str(s) for _, s, _ in located),
            "THETAS": ", ".join(repr(t) for _, _, t in located), "LAGMAX": str(max(1, max(b for b, _, _ in located)))}
    source = C_TEMPLATE
    for key, value in fill.items():
        source = source.replace(f"@{key}@", value)
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        (folder / "trial.c").write_text(source)
        flags = ["-O3", "-march=native", "-ffp-contract=off"]
        if subprocess.run([compiler, *flags, "-DUSE_MVEC", "trial.c", "-o", "trial", "-lmvec", "-lm"],
                          cwd=folder, capture_output=True).returncode != 0:   # no libmvec: the C library's
            subprocess.run([compiler, *flags, "trial.c", "-o", "trial", "-lm"], cwd=folder, check=True)
        np.ascontiguousarray(u, dtype=float).tofile(folder / "u.bin")
        args = [str(folder / "trial"), str(problem.N), str(repeat), repr(dT), *map(repr, map(float, problem.x0)),
                str(folder / "u.bin"), str(folder / "out.bin")]
        printed = [subprocess.run(args, capture_output=True, text=True, check=True).stdout.split()
                   for _ in range(rounds)]
        out = np.fromfile(folder / "out.bin").reshape(2, problem.N + 1, 2)
    seconds, mvec = min(float(p[0]) for p in printed), printed[0][1] == "1"
    return seconds, out[0], out[1], ("libmvec's 4-wide sin, cos on a broadcast scalar" if mvec else
                                     "the C library's sin, cos")


def best(fn, rounds: int, repeat: int) -> float:
    """The fastest of ``rounds`` means over ``repeat`` calls, in seconds per call."""
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(repeat):
            fn()
        times.append((time.perf_counter() - start) / repeat)
    return min(times)


def compiled_call(problem, u: np.ndarray):
    """symilc's compiled fixed trial of ``problem`` under ``u`` as a call without the Python of ``simulate`` around
    it, and the substeps it runs at."""
    substeps = symilc.simulate(problem, u).steps.substeps
    simulator = _simulator(problem, None, None)
    args = [a for a, _ in simulator._common(u, None, None, True, "zoh", None, None)]
    trial, fixed = _trial_for(problem, substeps, float(problem.delay), "auto", simulator.method)
    if not (fixed and isinstance(trial, FixedTrial)):
        raise SystemExit("the fixed build did not compile here: nothing to compare")
    call_args, shapes = [*args, simulator.decay], _shapes(problem)
    return (lambda: trial.call(call_args, *shapes)), substeps


def floor_table(rounds: int, repeat: int = 2000) -> tables.Table:
    """wellposed_example: the hand-written trial, symilc's C call and ``simulate``; fails when they differ."""
    problem = symilc.load_problem("wellposed_example")
    u = np.random.default_rng(0).normal(size=(problem.N + 1, 2)) * 0.3   # the plants table's input
    tau = float(problem.delay)
    call, substeps = compiled_call(problem, u)
    seconds, x, y, functions = hand_written(problem, u, substeps, rounds, repeat)
    ours = best(call, rounds, repeat)
    whole = best(lambda: symilc.simulate(problem, u), rounds, repeat)
    trial = symilc.simulate(problem, u)
    diff = float(max(np.max(np.abs(x - trial.x)), np.max(np.abs(y - trial.y))))
    if diff > 1e-10:
        sys.exit(f"the two trials differ by {diff:.1e}: the hand-written one is not the same algorithm")
    steps = len(fixed_grid(problem.sample_time, substeps, tau, 2)[0])
    return tables.Table(
        f"one {problem.N + 1}-sample trial of wellposed_example (rough input 0.3 N(0, 1), tau = {tau:g}): symilc "
        f"beside a hand-written C trial of the same algorithm, fastest of {rounds} rounds of {repeat} calls",
        ("trial", "us per trial", "/ hand-written"),
        [("hand-written C", f"{seconds * 1e6:.1f}", "1.00"),
         ("symilc's compiled trial (the C call)", f"{ours * 1e6:.1f}", f"{ours / seconds:.2f}"),
         ("symilc.simulate (the whole call)", f"{whole * 1e6:.1f}", f"{whole / seconds:.2f}")],
        (f"the grid: {substeps} substeps, cut at tau and 2 tau mod dT: {steps} RK4 steps, {4 * steps} evaluations "
         "of f per sample interval",
         f"the hand-written trial's sin and cos: {functions}",
         f"max |x, y hand-written - x, y symilc| = {diff:.1e} (the same algorithm: equal to rounding)"))


def seed_table(rounds: int, repeat: int = 500) -> tables.Table:
    """seed_example on [0, H]: the compiled trial's time and what each further sample costs."""
    problem = symilc.load_problem("seed_example")
    u = np.random.default_rng(0).normal(size=(problem.N + 1, 2)) * 0.3
    rows, before, per_sample = [], None, []
    for horizon in (2.0, 4.0, 6.0, 8.0, 10.0):
        part = problem.replace(horizon=horizon)
        call, substeps = compiled_call(part, u[:part.N + 1])
        seconds = best(call, rounds, repeat)
        size = float(np.abs(symilc.simulate(part, u[:part.N + 1]).x).max())
        if before is not None:
            per_sample.append((seconds - before[1]) / (part.N - before[0]))
        rows.append((f"{horizon:g}", str(part.N), str(substeps), f"{size:.3g}", f"{seconds * 1e6:.1f}",
                     f"{per_sample[-1] * 1e6:.2f}" if before is not None else "-"))
        before = (part.N, seconds)
    small, large = per_sample[0], float(np.mean(per_sample[1:]))   # [2, 4]: |x| < 1e8; from 4 on: beyond
    return tables.Table(
        f"seed_example on [0, H], input u ~ 0.3 N(0, 1): symilc's compiled trial (the C call), fastest of {rounds} "
        f"rounds of {repeat} calls",
        ("H", "N", "substeps", "max |x| on [0, H]", "us per trial", "us per sample since the row above"), rows,
        (f"A sample costs {large / small:.1f}x as much once |x(t - tau)| passes about 1e8 (the mean of the rows from "
         f"H = 6 on over the H = 4 row): the C library's sin and cos reduce such arguments by their slow "
         "large-argument path.",))


def main() -> None:
    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    tables.add_markdown_option(parser)
    options = parser.parse_args()
    run.emit([floor_table(options.rounds), seed_table(options.rounds)], options.markdown)


if __name__ == "__main__":
    main()
