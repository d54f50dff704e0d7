"""One trial of the delay system (1) on the sample grid, compiled; many trials at once.

    x'(t) = f(x(t), x(t - tau), t) + B(t) u(t) + w(x, t) + w_i,    x(t) = history(t) for t < 0
    y_i   = g(x(t_i), t_i) + v(t_i) + v_i

u(t) is held between the samples u_i at t_i = i dT (zero-order hold, or linear). Every sample
interval has ``substeps`` uniform RK4 steps plus nodes at the offsets tau mod dT and 2 tau mod dT,
where the input jumps reappear through the delay, so no step straddles a kink of x' or x''.
x(t - tau) at every RK stage is the cubic Hermite interpolant of the stored nodes (state and
one-sided derivative at both ends of every step). The node grid repeats with the sample period, so
the segment and weight of every lookup are computed once per trial.

The true delay tau is an input of the compiled trial Function (one compiled function serves a whole
delay sweep); the node buffer is sized for the largest delay, the upper bound tau2. A delay shorter
than one step reads from the step's own finished part, extrapolating the last node's cubic.

Contract for derived functions (sensitivities, Jacobians):

- ``trial_function(problem, delay=None, substeps=6)`` is the UNcompiled trial as a CasADi Function,
  differentiable by CasADi (``.forward(k)``, ``.reverse(k)``, ``.jacobian()``). Named inputs, in
  order: ``u`` (m x N+1, sample i in column i), ``x0`` (n), ``tau`` (1; only when ``delay`` is None,
  the sweep build), ``p`` (n_p), ``disturbances`` (1: adds w and v, 0: not), ``linear_hold`` (0 zoh,
  1 linear), ``state_noise`` (n x N+1, held per sample), ``output_noise`` (r x N+1). Outputs ``x``
  (n x N+1) and ``y`` (r x N+1). With a float ``delay`` the delay is fixed at build time and the
  ``tau`` input is absent.
- ``compile_function(function)`` compiles any such Function (or one derived from it) to C and caches
  it on disk; None when no C compiler is found (then use the Function as it is, on CasADi's VM).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from symilc.errors import SymilcValueError
from symilc.problem import as_floats, check_problem
from symilc.results import Result, axes_for, shape, short

HOLDS = ("zoh", "linear")


@dataclass(repr=False)
class SimulationResult(Result):
    """One trial: states and measured outputs at the sample times; ``success`` False on divergence."""

    timepts: np.ndarray  # (N+1,)
    x: np.ndarray        # (N+1, n)
    y: np.ndarray        # (N+1, r)
    u: np.ndarray        # (N+1, m)
    delay: float
    success: bool
    message: str

    def __repr__(self) -> str:
        return (f"SimulationResult(tau = {self.delay:g}, x {shape(self.x)}, y {shape(self.y)}, "
                f"success={self.success}: {short(self.message, 60)!r})")

    def plot(self, ax=None):
        """Outputs over time (up to the failure, when there is one) on ``ax`` or a new Axes; returns the Figure."""
        ax = axes_for(ax, 1, (6, 3.5))[0]
        ax.plot(self.timepts, self.y, label=[f"$y_{j + 1}$" for j in range(np.shape(self.y)[1])])
        ax.set_xlabel("t [s]")
        ax.set_ylabel("y")
        ax.legend(fontsize=8)
        ax.set_title(short(self.message, 110) if not self.success else f"trial at tau = {self.delay:g}", fontsize=9)
        return ax.figure


def cache_dir() -> Path:
    """Where compiled trials are kept: $SYMILC_CACHE, else ~/.cache/symilc, else the temp folder.

    The first of these that can be created and written is used.
    """
    candidates = [os.environ.get("SYMILC_CACHE")]
    try:
        candidates.append(Path.home() / ".cache" / "symilc")
    except RuntimeError:  # no home folder known
        pass
    candidates.append(Path(tempfile.gettempdir()) / "symilc-cache")
    for candidate in filter(None, candidates):
        folder = Path(candidate)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder
    raise SymilcValueError("SYMILC_CACHE", "no writable folder for compiled trials",
                           "set SYMILC_CACHE to a writable folder")


class TrialSimulator:
    """The compiled trial of one problem (built once; every call is a fresh, stateless trial).

    Inputs of the trial Function, in order: u (m x N+1), x0 (n), tau, p, disturbance flag (1 adds
    w and v), hold flag (0 zoh, 1 linear), state noise (n x N+1, held), output noise (r x N+1).
    Outputs: x (n x N+1), y (r x N+1).
    """

    def __init__(self, problem, substeps: int = 6, compile: bool = True):
        _check_substeps(substeps)
        self.problem = problem
        self.substeps = int(substeps)
        self.function = build_trial_function(problem, self.substeps)
        self.compiled = False
        if compile:
            compiled = compile_function(self.function)
            if compiled is not None:
                self.function, self.compiled = compiled, True
        self._buffer = self.function.buffer()
        self._batched: dict[int, ca.Function] = {}

    def _arguments(self, u, x0, delay, params, disturbances, hold, state_noise, output_noise, K=None):
        """The trial Function's inputs, checked; with K, every one has a leading axis of K trials."""
        p = self.problem
        plant = p.plant
        lead = () if K is None else (K,)
        n_samples = p.N + 1

        def per_trial(value, default, field, shape, fix):
            arr = np.broadcast_to(default, shape) if value is None else as_floats(value, field, fix)
            if arr.shape not in (shape, lead + shape):
                raise SymilcValueError(field, f"has shape {arr.shape}", fix)
            if not np.all(np.isfinite(arr)):
                raise SymilcValueError(field, "has non-finite entries", "give finite numbers")
            return np.ascontiguousarray(np.broadcast_to(arr, lead + shape), dtype=float)

        u = per_trial(u, 0.0, "u", (n_samples, plant.m), f"give one row per sample time: {lead + (n_samples, plant.m)}")
        x0 = per_trial(x0, p.x0, "x0", (plant.n,), f"give {plant.n} initial states per trial")
        delay = per_trial(delay, p.delay, "delay", (), "give one true delay per trial")
        for tau in np.unique(delay):  # the problem's own check, once per distinct delay
            p.check_delay(float(tau))
        params = per_trial(params, plant.nominal_params, "params", (len(plant.parameters),),
                           f"give {len(plant.parameters)} parameter values per trial")
        if hold not in HOLDS:
            raise SymilcValueError("hold", f"is {hold!r}", f"use one of {', '.join(HOLDS)}")
        flags = [np.full(lead + (1,), 1.0 if disturbances else 0.0), np.full(lead + (1,), 1.0 if hold == "linear" else 0.0)]
        state_noise = per_trial(state_noise, 0.0, "state_noise", (n_samples, plant.n),
                                f"give samples of shape {(n_samples, plant.n)}")
        output_noise = per_trial(output_noise, 0.0, "output_noise", (n_samples, plant.r),
                                 f"give samples of shape {(n_samples, plant.r)}")
        return [u, x0, delay.reshape(lead + (1,)), params, *flags, state_noise, output_noise]

    def run(self, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
            state_noise=None, output_noise=None) -> SimulationResult:
        """One trial (see ``simulate``)."""
        args = self._arguments(u, x0, delay, params, disturbances, hold, state_noise, output_noise)
        p = self.problem
        x = np.empty((p.N + 1, p.plant.n))
        y = np.empty((p.N + 1, p.plant.r))
        buf, trigger = self._buffer
        for i, a in enumerate(args):
            buf.set_arg(i, memoryview(a))
        buf.set_res(0, memoryview(x))
        buf.set_res(1, memoryview(y))
        trigger()
        return self._result(x, y, args[0], float(args[2][0]))

    def run_batch(self, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
                  state_noise=None, output_noise=None) -> list[SimulationResult]:
        """K trials in one batched call; every argument is per trial (leading axis K) or shared."""
        p = self.problem
        u = as_floats(u, "u", f"give K trials of input samples: shape (K, {p.N + 1}, {p.plant.m})")
        if u.ndim != 3:
            raise SymilcValueError("u", f"has shape {u.shape}", f"give K trials: shape (K, {p.N + 1}, {p.plant.m})")
        K = u.shape[0]
        inputs = self._arguments(u, x0, delay, params, disturbances, hold, state_noise, output_noise, K)
        if K not in self._batched:
            mapped = self.function.map(K, "thread", max(1, os.cpu_count() or 1))
            self._batched[K] = (mapped, mapped.buffer())
        _, (buf, trigger) = self._batched[K]
        n, r, n_samples = p.plant.n, p.plant.r, p.N + 1
        x_all, y_all = np.empty((K, n_samples, n)), np.empty((K, n_samples, r))
        for i, a in enumerate(inputs):  # trial k's C-ordered block is the k-th column block of the mapped input
            buf.set_arg(i, memoryview(a.reshape(-1)))
        buf.set_res(0, memoryview(x_all.reshape(-1)))
        buf.set_res(1, memoryview(y_all.reshape(-1)))
        trigger()
        return [self._result(x_all[k], y_all[k], inputs[0][k], float(inputs[2][k, 0])) for k in range(K)]

    def _result(self, x, y, u, delay) -> SimulationResult:
        p = self.problem
        timepts = p.timepts
        bound = p.plant.state_bound
        bad = ~np.all(np.isfinite(x), axis=1)
        if bound is not None:
            bad |= np.any(np.abs(np.where(np.isfinite(x), x, np.inf)) > bound, axis=1)
        if not bad.any():
            return SimulationResult(timepts, x, y, np.array(u), delay, True, "trial completed")
        i = int(np.argmax(bad))
        state = x[i]
        if not np.all(np.isfinite(state)):
            what = f"the state turned non-finite ({_fmt_vec(state)})"
        else:
            j = int(np.argmax(np.abs(state) / bound))
            what = f"|x_{j + 1}| = {abs(state[j]):.4g} crossed the state bound {bound[j]:.4g}"
        x, y = x.copy(), y.copy()
        x[i:] = np.nan
        y[i:] = np.nan
        last = f"; last good state x({timepts[i - 1]:.4g}) = {_fmt_vec(x[i - 1])}" if i > 0 else ""
        return SimulationResult(timepts, x, y, np.array(u), delay, False,
                                f"trial diverged at t = {timepts[i]:.4g}: {what}{last}")


def _fmt_vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{a:.4g}" for a in v) + "]"


def build_trial_function(problem, substeps: int) -> ca.Function:
    """The trial as one CasADi Function: a step per sample interval, unrolled with ``mapaccum``."""
    plant = problem.plant
    n, m, r = plant.n, plant.m, plant.r
    N, dT = problem.N, problem.sample_time
    S = substeps + 2                                   # RK4 steps per sample interval
    L = int(np.ceil(problem.delay_bounds[1] / dT)) + 1  # buffered intervals, enough for tau <= tau2
    seg = 4 * n                                        # per step: x_a, x'_a, x_b, x'_b
    n_p = len(plant.parameters)
    fn = plant.functions()

    # --- per trial: the step offsets in a sample interval and every lookup's segment and weight ----
    tau = ca.SX.sym("tau")
    sigma = tau - dT * ca.floor(tau / dT)
    sigma = ca.if_else(sigma > dT * (1 - 1e-12), 0, sigma)
    sigma2 = 2 * sigma - dT * ca.floor(2 * sigma / dT)
    starts = [k * dT / substeps for k in range(substeps)]
    for node in (ca.fmin(sigma, sigma2), ca.fmax(sigma, sigma2)):  # insert into the sorted step starts
        bounded = [-np.inf, *starts, np.inf]
        starts = [ca.fmax(bounded[k], ca.fmin(node, bounded[k + 1])) for k in range(len(starts) + 1)]
    lengths = [b - a for a, b in zip(starts, starts[1:] + [dT])]
    starts_v, lengths_v = ca.vertcat(*starts), ca.vertcat(*lengths)

    def lookup(s, newest: int):
        """Segment index, weight and length for x(t_i + s), using segments up to index ``newest``."""
        m_int = ca.floor(s / dT)
        within = s - m_int * dT
        j = ca.sum1(ca.le(starts_v, within)) - 1
        index = ca.fmin((L + m_int) * S + j, newest)
        interval = ca.floor(index / S)
        jj = index - interval * S
        pick = ca.vertcat(*[ca.eq(jj, k) for k in range(S)])
        start = (interval - L) * dT + ca.dot(pick, starts_v)
        length = ca.dot(pick, lengths_v)
        theta = ca.if_else(length > 1e-14 * dT, (s - start) / ca.fmax(length, 1e-300), 0)
        return index, theta, length

    table = [lookup(-tau, L * S - 1)]                 # the interval start, before any new step
    for j in range(S):
        table.append(lookup(starts[j] + 0.5 * lengths[j] - tau, L * S + j - 1))
        table.append(lookup(starts[j] + lengths[j] - tau, L * S + j - 1))
    index_v = ca.vertcat(*[e[0] for e in table])
    theta_v = ca.vertcat(*[e[1] for e in table])
    hseg_v = ca.vertcat(*[e[2] for e in table])

    # history buffer: the L intervals before t = 0
    x0 = ca.SX.sym("x0", n)
    p_sym = ca.SX.sym("p", n_p)
    if plant.history is None:
        hist = lambda _t: x0  # noqa: E731
        hist_dot = lambda _t: ca.SX.zeros(n, 1)  # noqa: E731
    else:
        h_expr = ca.substitute(plant.history, plant.p, p_sym)
        h_fun = ca.Function("history", [plant.t, p_sym], [h_expr, ca.jacobian(h_expr, plant.t)])
        hist = lambda t_: h_fun(t_, p_sym)[0]  # noqa: E731
        hist_dot = lambda t_: h_fun(t_, p_sym)[1]  # noqa: E731
    history = []
    for i in range(-L, 0):
        for j in range(S):
            a = i * dT + starts[j]
            b = a + lengths[j]
            history += [hist(a), hist_dot(a), hist(b), hist_dot(b)]
    gather_v = ca.vertcat(*[ca.fmin(index_v[k], L * S - 1) * seg + c for k in range(2 * S + 1) for c in range(seg)])
    setup = ca.Function("setup", [tau, x0, p_sym], [index_v, theta_v, hseg_v, starts_v, lengths_v,
                                                    ca.vertcat(*history), gather_v])

    # --- one sample interval: S RK4 steps as one SX Function ---------------------------------------
    # Lookups into the buffer are gathered (one parametric read per interval) before the step; a
    # lookup that falls into the interval being computed (tau < dT) picks among its finished steps.
    n_look = 2 * S + 1
    X = ca.SX.sym("x", n)
    G = ca.SX.sym("gathered", seg, n_look)
    u_i, u_next = ca.SX.sym("u_i", m), ca.SX.sym("u_next", m)
    t_i, w_i = ca.SX.sym("t_i"), ca.SX.sym("w_i", n)
    idx, th, hs = ca.SX.sym("idx", n_look), ca.SX.sym("theta", n_look), ca.SX.sym("hseg", n_look)
    st, ln = ca.SX.sym("starts", S), ca.SX.sym("lengths", S)
    P, dist, lin = ca.SX.sym("p", n_p), ca.SX.sym("dist"), ca.SX.sym("lin")

    def hermite(data, k):
        x_a, d_a, x_b, d_b = data[:n], data[n:2 * n], data[2 * n:3 * n], data[3 * n:]
        t_, h_ = th[k], hs[k]
        return ((2 * t_**3 - 3 * t_**2 + 1) * x_a + (t_**3 - 2 * t_**2 + t_) * h_ * d_a
                + (-2 * t_**3 + 3 * t_**2) * x_b + (t_**3 - t_**2) * h_ * d_b)

    tau_min = problem.delay_bounds[0]

    def delayed(k, finished, latest):
        """x(t_i + offset - tau) for lookup k, whose offset is at most ``latest``.

        Step c starts at or after (c - 2) dT / substeps, so a lookup can land in it only when
        (c - 2) dT / substeps <= latest - tau1; the other finished steps need no test.
        """
        data = G[:, k]
        for c, segment in enumerate(finished):  # idx == L S + c: the c-th finished step of this interval
            if (c - 2) * dT / substeps <= latest - tau_min + 1e-12 * dT:
                data = ca.if_else(ca.eq(idx[k], L * S + c), segment, data)
        return hermite(data, k)

    def time_terms(offset):
        t_ = t_i + offset
        return t_, ca.mtimes(fn.B(t_, P), u_i + lin * (offset / dT) * (u_next - u_i))

    def F(terms, x, xt):
        t_, Bu = terms
        return fn.f(t_, x, xt, P) + Bu + dist * fn.w(t_, x, P) + w_i

    x = X
    d = F(time_terms(0), x, delayed(0, [], 0.0))
    finished = []
    for j in range(S):
        a, h = st[j], ln[j]
        mid, end = time_terms(a + h / 2), time_terms(a + h)
        latest = min(j + 1, substeps) * dT / substeps  # step j ends at or before this offset
        xt_mid, xt_end = delayed(1 + 2 * j, finished, latest), delayed(2 + 2 * j, finished, latest)
        k1 = d
        k2 = F(mid, x + h / 2 * k1, xt_mid)
        k3 = F(mid, x + h / 2 * k2, xt_mid)
        k4 = F(end, x + h * k3, xt_end)
        x_new = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        d_new = F(end, x_new, xt_end)   # x' at the step's end: u still from this interval
        finished.append(ca.vertcat(x, d, x_new, d_new))
        x, d = x_new, d_new
    outputs = ca.cse([x, ca.vertcat(*finished)])  # k2, k3 and k4, x' share their times and lookups
    interval = ca.Function("interval", [X, G, u_i, u_next, t_i, w_i, idx, th, hs, st, ln, P, dist, lin], outputs)

    # the step of the unrolled trial: gather, integrate, shift the buffer
    Xm, buf = ca.MX.sym("x", n), ca.MX.sym("buf", L * S * seg)
    gather = ca.MX.sym("gather", seg * n_look)
    args = [ca.MX.sym(interval.name_in(i), interval.sparsity_in(i)) for i in range(2, interval.n_in())]
    x_end, fresh = interval(Xm, ca.reshape(buf[gather], seg, n_look), *args)
    step = ca.Function("step", [Xm, buf, *args[:4], gather, *args[4:]],
                       [x_end, ca.vertcat(buf[S * seg:], fresh), x_end])

    # --- the trial --------------------------------------------------------------------------------
    U = ca.MX.sym("u", m, N + 1)
    X0, TAU, PP = ca.MX.sym("x0", n), ca.MX.sym("tau"), ca.MX.sym("p", n_p)
    DIST, LIN = ca.MX.sym("disturbances"), ca.MX.sym("linear_hold")
    W, V = ca.MX.sym("state_noise", n, N + 1), ca.MX.sym("output_noise", r, N + 1)
    idx0, th0, hs0, st0, ln0, hist0, gather0 = setup(TAU, X0, PP)
    times = ca.DM(problem.timepts).T
    trial = step.mapaccum("trial", N, 2, {"base": N})
    _, _, xs = trial(X0, hist0, U[:, :N], U[:, 1:], times[:, :N], W[:, :N], gather0, idx0, th0, hs0, st0, ln0,
                     PP, DIST, LIN)
    X_all = ca.horzcat(X0, xs)
    tt, xx, pp, dd = ca.SX.sym("t"), ca.SX.sym("x", n), ca.SX.sym("p", n_p), ca.SX.sym("d")
    output = ca.Function("output", [tt, xx, pp, dd], [fn.g(tt, xx, pp) + dd * fn.v(tt, pp)]).map(N + 1)
    Y_all = output(times, X_all, PP, DIST) + V
    return ca.Function("symilc_trial", [U, X0, TAU, PP, DIST, LIN, W, V], [X_all, Y_all],
                       ["u", "x0", "tau", "p", "disturbances", "linear_hold", "state_noise", "output_noise"],
                       ["x", "y"])


def trial_function(problem, delay: float | None = None, substeps: int = 6) -> ca.Function:
    """The uncompiled trial Function (see the module docstring for its inputs and outputs).

    Parameters
    ----------
    problem : Problem
    delay : float or None
        None: the sweep build, the true delay is the input ``tau``. A number: the delay fixed at build time.
    substeps : int
        Uniform RK4 steps per sample interval, before the nodes at the delay's echoes.

    Returns
    -------
    casadi.Function
    """
    p = check_problem(problem)
    _check_substeps(substeps)
    sweep = build_trial_function(p, int(substeps))
    if delay is None:
        return sweep
    tau = p.check_delay(delay)
    args = sweep.mx_in()
    outs = sweep(*args[:2], tau, *args[3:])
    names = [sweep.name_in(i) for i in range(sweep.n_in()) if i != 2]
    return ca.Function("symilc_trial_fixed", args[:2] + args[3:], outs, names, ["x", "y"])


def _check_substeps(substeps) -> None:
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise SymilcValueError("substeps", f"is {substeps!r}", "give a positive integer (RK4 steps per piece)")


def compile_function(function: ca.Function, flags: tuple[str, ...] = ("-O2", "-fPIC", "-shared")) -> ca.Function | None:
    """``function`` compiled to C with the machine's gcc, cached on disk under a hash of the function.

    Returns None (callers keep the CasADi VM) when no C compiler is found.
    """
    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None:
        return None
    key = hashlib.sha256("\n".join([function.serialize(), ca.__version__, compiler, " ".join(flags),
                                    sys.platform]).encode()).hexdigest()[:24]
    folder = cache_dir()
    library = folder / f"{function.name()}_{key}.so"
    if not library.exists():
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            source = f"{function.name()}_{key}.c"
            generator = ca.CodeGenerator(source)
            generator.add(function)
            generator.generate(tmp + os.sep)
            built = Path(tmp) / "lib.so"
            result = subprocess.run([compiler, *flags, "-o", str(built), str(Path(tmp) / source), "-lm"],
                                    capture_output=True, text=True)
            if result.returncode != 0:
                return None
            os.replace(built, library)  # atomic: a concurrent build never sees a half-written library
    return ca.external(function.name(), str(library))


def simulate(problem, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
             state_noise=None, output_noise=None, substeps: int = 6) -> SimulationResult:
    """One trial of ``problem`` with input samples ``u`` (N+1, m); see the module docstring.

    ``u`` None means zero input (u_i = 0 at every sample). ``delay`` is the true tau (default the
    problem's), ``x0`` the initial state (default ``problem.x0``), ``params`` the plant parameters
    (default nominal), ``disturbances`` adds the plant's w and v, ``state_noise`` (N+1, n) is added to
    x' (held per sample) and ``output_noise`` (N+1, r) to y. Non-numeric arguments raise a
    SymilcTypeError naming them, wrong shapes or values a SymilcValueError, before the trial runs.
    """
    return simulator(problem, substeps).run(u, x0, delay, disturbances, params, hold, state_noise, output_noise)


def simulate_batch(problem, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
                   state_noise=None, output_noise=None, substeps: int = 6) -> list[SimulationResult]:
    """K trials in one batched call: ``u`` is (K, N+1, m); x0 (K, n), delay (K,), params (K, n_p),
    noises (K, N+1, .) are per trial, or shared when given for one trial."""
    return simulator(problem, substeps).run_batch(u, x0, delay, disturbances, params, hold, state_noise, output_noise)


def simulate_jacobian(problem, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
                      step: float = 1e-5, substeps: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """dy/du and dy/dx0 of one trial at the sample times, by central differences in one batched call.

    Returns (J_u, J_x0) with J_u[i, :, j, :] = d y_i / d u_j, shape (N+1, r, N+1, m), and
    J_x0 shape (N+1, r, n). The step is ``step`` scaled by max(1, |entry|); the error is
    O(step^2) (about 1e-10 relative) -- checked against CasADi forward AD in the tests. Batched
    differences beat compiled AD here: the derivative of the unrolled trial takes minutes to compile.
    """
    p = check_problem(problem)
    n, m, n_samples = p.plant.n, p.plant.m, p.N + 1
    u = p.input_samples(u)
    x0 = p.x0 if x0 is None else p._vector(x0, "x0", n)
    size = n_samples * m + n
    base = np.concatenate([u.reshape(-1), x0])
    h = step * np.maximum(1.0, np.abs(base))
    shifted = np.concatenate([base + np.diag(h), base - np.diag(h)])  # (2 size, size)
    runs = simulate_batch(p, shifted[:, :n_samples * m].reshape(-1, n_samples, m), x0=shifted[:, n_samples * m:],
                          delay=delay, disturbances=disturbances, params=params, hold=hold, substeps=substeps)
    failed = [r for r in runs if not r.success]
    if failed:
        raise SymilcValueError("u", f"a perturbed trial failed ({failed[0].message})",
                               "linearize along a trajectory that stays finite and within the state bound")
    y = np.stack([r.y for r in runs])                     # (2 size, N+1, r)
    J = (y[:size] - y[size:]) / (2 * h)[:, None, None]    # (size, N+1, r)
    J_u = J[:n_samples * m].reshape(n_samples, m, n_samples, p.plant.r).transpose(2, 3, 0, 1)
    J_x0 = J[n_samples * m:].transpose(1, 2, 0)
    return J_u, J_x0


def simulator(problem, substeps: int = 6) -> TrialSimulator:
    """The problem's compiled trial (built on first use, kept on the problem object: a Problem is frozen)."""
    check_problem(problem)
    cache = problem.__dict__.setdefault("_simulators", {})
    if substeps not in cache:
        cache[substeps] = TrialSimulator(problem, substeps)
    return cache[substeps]
