"""One trial of the delay system (1) on the sample grid, compiled; many trials at once.

    x'(t) = f(x(t), x(t - tau), t) + B(x, t) u(t) + w(x, t) + w_i,    x(t) = history(t) for t < 0
    y_i   = g(x(t_i), t_i) + v(t_i) + v_i

Known inputs r (``Plant.known_input``) enter as E r(t) and F r: E r_i joins w_i and F r_i joins v_i, and a
first-order-held known input (``hold="foh"``) adds the ramp (t - t_i) E_foh (r_{i+1} - r_i) / dT over interval i
(``Problem.known_ramp``), so that between samples it is the straight line from r_i to r_{i+1}. ``simulate``
and ``simulate_batch`` add them; the trial Functions take them through ``state_noise``, ``output_noise`` and
``state_ramp``.

u(t) is held between the samples u_i at t_i = i dT (zero-order hold, or linear). Every sample
interval is cut at the offsets tau mod dT and 2 tau mod dT, where the input jumps reappear through
the delay, so no RK4 step straddles a kink of x' or x''. x(t - tau) at every RK stage is the cubic
Hermite interpolant of the stored nodes (state and one-sided derivative at both ends of every step).
The node grid repeats with the sample period, so every lookup's segment and weight depend on tau only.

A declared history may differ from x(0): the jump at t = 0 reappears in x' at tau, in x'' at 2 tau and
in the third derivative at 3 tau. The grid of such a plant is also cut at 3 tau mod dT, and a lookup
that lands on a node reads the step ending there for a step's end stages and the step starting there
for its first stage, so the step that ends at t = tau sees the history's h(0) and the next one x(0).

The number of RK4 steps per sample interval (``substeps``) is chosen from the plant's stiffness and a
stated accuracy (``step_choice``, ``symilc.stepping``) unless given; a step that cannot be trusted makes
the trial a failure that says why, and a state past ``StepPolicy.state_limit`` stops it as diverged.
A plant too stiff for RK4 within ``StepPolicy.max_substeps`` takes the implicit Radau IIA step instead
(``symilc.implicit``; in both builds), and every RK4 trial is re-checked at the states it visited
(``stepping.stability_along``): one that left RK4's stability region is refused, naming the time.

A linear time-invariant plant whose f does not read x(t - tau) (or whose delay bounds are both 0) is not
integrated at all: its fixed build is the exact sampled flow, x_{i+1} = Phi x_i + Gamma_0 c_0 + Gamma_1 c_1 with
the matrix exponential and its integrals computed once per trial from the parameters (``exact_flow``,
``_exact_parts``); it does not depend on tau, so it serves every delay and every build.

Two builds of one trial, chosen automatically:

- the *fixed* build, one per delay value: tau is a number at build time, so the grid is balanced
  (each piece between the cuts gets ceil(length / (dT / substeps)) equal steps), the lookups'
  segments and Hermite weights are constants, B(t), w(t) and v(t) that depend on t alone are tables
  computed once at build time, and the trial is an explicit loop of one compiled interval function.
  It runs wherever trials repeat at one delay (learning and confirmation runs, Jacobians): for
  every ``simulate`` call and every batch over at most 8 distinct delays (it compiles in about a
  second per delay, once; the choice depends on the call alone, so results never depend on what
  ran before). Batches run in SIMD lanes: the same C compiled
  as C++ with ``casadi_real`` a vector of doubles, chunks of lanes on every core; the C build on
  every core when no C++ compiler is found. Both use glibc's vector sin/cos/exp/log and no fused
  multiply-adds, so a trial gives bit-identical results alone or in a batch.
- the *sweep* build: tau is an input, the grid has ``substeps`` uniform steps plus the cut nodes
  (and, for the implicit step, the graded steps' nodes after every cut, ``_sweep_trial``), the node
  buffer is sized for tau2; one compiled function serves a whole delay sweep (CasADi's threaded
  ``map`` for batches). It runs for batches over more than 8 delays and with ``build="sweep"``
  (single calls over many delays).

A delay shorter than one step reads from the step's own finished part, extrapolating the last
node's cubic (both builds).

Compiled trials are cached on disk (a private folder, see ``symilc.cache``) and in memory under a key
computed from the plant's expressions and every option the trial depends on (N, dT, T, delay bounds,
history, substeps, the build and its delay) and from the text of the code that writes the trial (this
module, ``symilc.implicit``, ``symilc.plant``, ``symilc.stepping``, the C templates) before any graph is built,
so a warm process loads the library without building anything, and never a library other code wrote. The fixed build's
library leaves N and T out: its time tables (B, w, v at the stage times) are run-time data the library
fills once per horizon, so its source and compile time do not grow with N and one library serves every
horizon at one sample time.
Calls are thread-safe (a call buffer per thread). The CasADi VM runs the trial when no C compiler is
found.

Contract for derived functions (sensitivities, Jacobians):

- ``trial_function(problem, delay=None, substeps=6)`` is the UNcompiled trial as a CasADi Function,
  differentiable by CasADi (``.forward(k)``, ``.reverse(k)``, ``.jacobian()``). Named inputs, in
  order: ``u`` (m x N+1, sample i in column i), ``x0`` (n), ``tau`` (1; only when ``delay`` is None,
  the sweep build), ``p`` (n_p), ``disturbances`` (1: adds w and v, 0: not), ``linear_hold`` (0 zoh,
  1 linear), ``state_noise`` (n x N+1, held per sample), ``output_noise`` (r x N+1), ``state_ramp``
  (n x N+1: column i is the slope s_i of a forcing (t - t_i) s_i added to x' over interval i; the last column
  is not used; read only when the plant declares a first-order-held known input). Outputs ``x``
  (n x N+1) and ``y`` (r x N+1). With a float ``delay`` the delay is fixed at build time (the fixed
  build) and the ``tau`` input is absent.
  For an ``exact_flow`` problem the fixed build is the exact flow (``substeps`` unused); ``delay=None``
  still gives the RK4 sweep at ``substeps``, which ``simulate`` never runs for such a problem.
- ``compile_function(function)`` compiles any such Function (or one derived from it) to C and caches
  it on disk under a hash of the function; None when no C compiler is found (then use the Function as
  it is, on CasADi's VM). ``simulate`` itself runs the fixed build as symilc's C loop over the same
  interval function (with libmvec's sin/cos), so the two may differ in the last bits.
- ``fixed_derivatives(problem, substeps, delay)`` is the fixed build's C loop compiled with tangent
  and adjoint loops over the intervals (CasADi forward / reverse mode of the interval, history and
  output pieces): exact J v and J^T w of the fixed trial at O(N) cost, batched over directions
  (``symilc.sensitivities`` uses it).
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from symilc.cache import build_folder, cache_dir, read_trusted_text, store_file, store_text, trusted
from symilc.errors import SymilcTypeError, SymilcValueError, SymilcWarning
from symilc.implicit import NAME, NODES, ORDER, ImplicitStep, delay_floor, radau_step
from symilc.packed_calls import packed
from symilc.plant import KNOWN_HOLDS
from symilc.problem import Problem, as_floats, as_vector, check_problem
from symilc.results import Result, shape, short, single_axes
from symilc.stepping import (
    MARGIN,
    RERUN_RUNG,
    STABLE,
    StepChoice,
    StepPolicy,
    choose_step,
    decay_rate,
    embedded_estimate,
    error_time,
    excitation,
    interval_estimate,
    jacobian_spectra,
    mode_error,
    modes_of,
    parameter_box,
    probe_calibration,
    relative_scale,
    rerun_substeps,
    richardson,
    safe_radius,
    stability_along,
    trial_errors,
)
from symilc.version import version

HOLDS = KNOWN_HOLDS   # the input u between samples, in the known inputs' words: "zoh" held, "foh" the straight line
_OLD_HOLDS = {"linear": "foh"}   # the old name of "foh" for u, deprecated (removed in 0.4.0)
BUILDS = ("auto", "fixed", "sweep")
_VERSION = "symilc-trial-15"   # part of every cache key: change it when the generated trial changes
# the files whose text writes a trial's library: their digest is part of every cache key too (``_generator``)
_GENERATOR_FILES = ("simulation.py", "implicit.py", "plant.py", "stepping.py", "packed_calls.py",
                    "templates/fixed_trial.c", "templates/vector_math.h", "templates/scalar_math.h",
                    "templates/simd_lanes.hpp")
# the fixed build and its SIMD lanes: no fused multiply-adds, so a lane and the C build round alike
# -fno-semantic-interposition: CasADi's helpers (casadi_fabs, casadi_fmax, casadi_sq) are global functions, which
# -fPIC alone never inlines
_FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fPIC", "-fno-semantic-interposition", "-shared")
_SWEEP_FLAGS = ("-O2", "-fPIC", "-fno-semantic-interposition", "-shared")  # the sweep build (-O3 compiles 5x longer)
_KEPT = 32                      # compiled trials kept in memory, least recently used dropped first
# from this many trial-samples (trials x (N + 1)) on, ``simulate_jacobian``'s central differences run in the fixed
# build's SIMD lanes: a smaller batch takes less time in C on every core than compiling the lanes once (seconds, per
# delay: verify forms a map at each delay of its search)
_JACOBIAN_LANES_FROM = 1_000_000


@dataclass(repr=False)
class SimulationResult(Result):
    """One trial: states and measured outputs at the sample times; ``success`` False on divergence, when the
    RK4 step cannot be trusted (``steps`` says how the step was chosen and why) or when the trial's own error
    estimate exceeds the tolerance (``error_estimate``).

    ``error_estimate``: the trial's estimated largest error at the sample times, relative to 1 + |x|
    (``stepping.trial_errors``: RK4's embedded order-3 estimate accumulated over the trial, calibrated on the
    probe); None where the trial has none (the implicit step, the exact flow, a discrete-time plant, a trial
    not run). ``inaccurate``: that estimate exceeds the tolerance; where symilc chose the step this alone made the
    trial fail, where the caller gave the substeps the trial stands (``success``) and says so; either way its x
    and y are the simulator's (finite, within the state bound), to be used knowing that."""

    timepts: np.ndarray  # (N+1,)
    x: np.ndarray        # (N+1, n)
    y: np.ndarray        # (N+1, r)
    u: np.ndarray        # (N+1, m)
    delay: float
    success: bool
    message: str
    steps: StepChoice | None = None
    error_estimate: float | None = None
    inaccurate: bool = False

    def __repr__(self) -> str:
        return (f"SimulationResult(tau = {self.delay:g}, x {shape(self.x)}, y {shape(self.y)}, "
                f"success={self.success}: {short(self.message, 60)!r})")

    def plot(self, ax=None):
        """Outputs over time (up to the failure, when there is one) on ``ax`` or a new Axes; returns the Figure."""
        ax = single_axes(ax)
        ax.plot(self.timepts, self.y, label=[f"$y_{j + 1}$" for j in range(np.shape(self.y)[1])])
        ax.set_xlabel("t [s]")
        ax.set_ylabel("y")
        ax.legend(fontsize=8)
        ax.set_title(short(self.message, 110) if not self.success else f"trial at tau = {self.delay:g}", fontsize=9)
        return ax.figure


# --- per problem: cache keys (before any graph is built), the step choices, the exact-flow test --------
@dataclass
class _Known:
    """What symilc keeps per problem object: its trial keys, its step choices, whether its flow is exact, its
    known inputs' forcing and nominal parameters, and what re-checks each step choice along the trials."""

    problem: object
    plant: object
    keys: dict
    choices: dict
    exact: bool | None = None
    forcing: tuple | None = None   # the known inputs' (E r_i, F r_i, ramp_i), read-only
    nominal: np.ndarray | None = None  # the nominal parameters, read-only
    bounds: dict = field(default_factory=dict)   # state limit -> the state bound (``_bound``)
    rechecks: dict = field(default_factory=dict)   # id(choice) -> (choice, its ``_recheck_jacobians``)
    simulators: dict = field(default_factory=dict)   # (substeps, policy) -> the TrialSimulator ``simulate`` runs


_PROBLEMS: OrderedDict[int, _Known] = OrderedDict()  # id(problem) -> _Known (the one per-problem cache)
_LOCK = threading.RLock()


def _known(problem) -> _Known:
    """The per-problem entry of ``problem`` (a new one when the object or its plant changed: a Problem and its
    plant are frozen, so the two objects stand for everything a trial depends on)."""
    entry = _PROBLEMS.get(id(problem))
    if entry is not None and entry.problem is problem and entry.plant is problem.plant:
        return entry
    with _LOCK:
        entry = _PROBLEMS.get(id(problem))
        if entry is None or entry.problem is not problem or entry.plant is not problem.plant:
            entry = _PROBLEMS[id(problem)] = _Known(problem, problem.plant, {}, {})
            while len(_PROBLEMS) > 4 * _KEPT:
                _PROBLEMS.popitem(last=False)
    return entry


def exact_flow(problem) -> bool:
    """Whether ``problem``'s fixed-build trials are the plant's exact sampled flow instead of RK4.

    True for a continuous-time plant x' = A(p) x + c(p) + B(p) u + dist w(p): f affine in x with a
    Jacobian free of x, x(t - tau) and t, f(0) free of t, B and w free of x and t, and f free of
    x(t - tau) unless the delay bounds are both 0 (then x(t - tau) = x). Each sample interval is then
    x_{i+1} = Phi x_i + Gamma_0 c_i + Gamma_1 c'_i with Phi = e^{A dT} and its integrals (``_exact_parts``),
    exact for the held input and for the linear hold, whatever the stiffness; the trial does not depend on
    tau, so one build serves every delay.
    """
    entry = _known(problem)
    if entry.exact is None:
        entry.exact = _is_exact(problem)
    return entry.exact


def _is_exact(problem) -> bool:
    """``exact_flow``'s test on the plant's expressions (once per problem)."""
    plant = problem.plant
    if plant.discrete:
        return False
    if max(abs(float(b)) for b in problem.delay_bounds) > 0 and ca.depends_on(plant.f, plant.x_tau):
        return False
    states = ca.vertcat(plant.x, plant.x_tau)
    moving = ca.vertcat(states, plant.t)
    at_zero = ca.substitute(plant.f, states, ca.SX.zeros(states.shape))
    return not (ca.depends_on(ca.jacobian(plant.f, states), moving) or ca.depends_on(at_zero, plant.t)
                or ca.depends_on(plant.B, moving) or ca.depends_on(plant.w, moving))


def _generator() -> str:
    """A digest of the text of ``_GENERATOR_FILES`` (this module, the implicit step, the plant's functions, the
    error estimate's expressions, the packing of the C build's calls, the C templates), part of every trial's cache
    key: a library that other code wrote (another release, or another checkout sharing the user cache folder) under
    the same ``_VERSION`` is never loaded in its place, so whether a trial comes from the cache or is just built
    never changes its numbers. An installation without the sources (bytecode only) keys on ``_VERSION`` and symilc's version
    alone."""
    digest = hashlib.sha256(version().encode())
    try:
        for name in _GENERATOR_FILES:
            digest.update(resources.files("symilc").joinpath(name).read_bytes())
    except OSError:
        return f"sources not found, version {version()}"
    return digest.hexdigest()[:24]


_GENERATOR = _generator()


def trial_key(problem, substeps: int = 6, delay: float | None = None, horizon: bool = True,
              method: ImplicitStep | None = None) -> str:
    """The cache key of a trial: a hash of the plant's expressions, of the code that writes the trial
    (``_generator``), of whether the trial reads ``state_ramp`` (a first-order-held known input, ``_ramped``) and
    of N, dT, T, the delay bounds, the history, ``substeps`` and the build (``delay`` None:
    sweep; a number: fixed at that delay; a fixed build of an ``exact_flow`` problem depends on neither
    ``substeps`` nor the delay).
    ``horizon`` False leaves N and T out: the key of the fixed build's library, which serves every
    horizon at one sample time (its time tables are run-time data). ``method`` None: the RK4 step; a
    ``ImplicitStep``: the implicit step (``symilc.implicit``).

    Computed from the model, never from a built graph; remembered per problem object while nothing
    it depends on changes.
    """
    exact = delay is not None and exact_flow(problem)
    options = (None if exact else int(substeps), None if delay is None or exact else float(delay), bool(horizon),
               None if exact else method)
    entry = _known(problem)
    key = entry.keys.get(options)
    if key is None:
        plant = problem.plant
        exprs = [plant.f, plant.B, plant.w, plant.g, plant.v] + ([] if plant.history is None else [plant.history])
        model = ca.Function("model", [plant.t, plant.x, plant.x_tau, plant.p], exprs).serialize()
        build = "exact" if exact else ("sweep" if delay is None else f"fixed {options[1]!r}")
        parts = [_VERSION, _GENERATOR, ca.__version__, model, f"history {plant.history is not None}",
                 *(["discrete"] if plant.discrete else []), *(["state ramp"] if _ramped(plant) else []),
                 *([f"N {problem.N!r}", f"T {problem.horizon!r}"] if horizon else []), f"dT {problem.sample_time!r}",
                 f"bounds {tuple(map(float, problem.delay_bounds))!r}", *([] if exact else [f"substeps {options[0]}"]),
                 build,
                 *([] if options[3] is None else [f"implicit {method.iterations} {method.accuracy!r} {method.levels}"])]
        key = entry.keys[options] = hashlib.sha256("\n".join(parts).encode()).hexdigest()[:24]
    return key


# --- the trial Functions -------------------------------------------------------------------------------
def trial_function(problem, delay: float | None = None, substeps: int = 6,
                   method: ImplicitStep | None = None) -> ca.Function:
    """The uncompiled trial Function (see the module docstring for its inputs and outputs).

    Parameters
    ----------
    problem : Problem
    delay : float or None
        None: the sweep build, the true delay is the input ``tau``. A number: the fixed build at that delay.
    substeps : int
        Sweep build: uniform RK4 steps per sample interval before the two cut nodes. Fixed build: the
        longest step is dT / substeps.
    method : ImplicitStep, optional
        The implicit Radau IIA step so configured (``symilc.implicit``; both builds); default RK4.

    Returns
    -------
    casadi.Function
    """
    p = check_problem(problem)
    _check_substeps(substeps)
    if p.plant.discrete:
        if delay is None:
            raise SymilcValueError("delay", "is None for a discrete-time plant", "give the delay: d = tau / dT samples")
        return _discrete_trial(p, p.check_delay(delay))
    if delay is None:
        return _sweep_trial(p, int(substeps), method)
    return _fixed_trial(p, int(substeps), p.check_delay(delay), method)


_FIXED_IN = ["u", "x0", "p", "disturbances", "linear_hold", "state_noise", "output_noise", "state_ramp"]
_SWEEP_IN = [*_FIXED_IN[:2], "tau", *_FIXED_IN[2:]]   # the trial Functions' inputs (the module docstring)


def _cut_multiples(plant) -> int:
    """How many echoes k tau mod dT (k = 1 .. this) both builds cut their grid at: 3 when the plant declares a
    history, which may differ from x(0) (the jump at t = 0 reappears in x' at tau, x'' at 2 tau and the third
    derivative at 3 tau), else 2 (where the input's jumps at the samples reappear)."""
    return 3 if plant.history is not None else 2


def _ramped(plant) -> bool:
    """Whether the plant declares a first-order-held known input that enters x' (its trials read ``state_ramp``)."""
    holds = np.array([hold == "foh" for hold in plant.known_holds], dtype=bool)
    return bool(holds.any() and np.any(plant.E[:, holds]))


def _discrete_trial(problem, delay: float, estimate: bool = False) -> ca.Function:
    """A discrete-time plant's trial, the fixed build's signature: x_{i+1} = f(x_i, x_{i-d}, t_i) + B u_i
    + dist w + w_i with d = round(tau / dT), x_j = history(t_j) (default x_0) for j < 0; u is applied per
    sample (``linear_hold`` has no meaning here and is ignored, and so is ``state_ramp``: a discrete plant's
    known inputs are held). ``estimate``: a third output of zeros (the recursion has no integrator error) and an
    input ``decay`` it ignores, so every internal trial has one signature."""
    plant, N, times, dT = problem.plant, problem.N, problem.timepts, problem.sample_time
    fn = plant.functions()
    n, m, r = plant.n, plant.m, plant.r
    d = int(round(delay / dT))
    U, X0, PP = ca.MX.sym("u", m, N + 1), ca.MX.sym("x0", n), ca.MX.sym("p", len(plant.parameters))
    DD, LL = ca.MX.sym("disturbances"), ca.MX.sym("linear_hold")
    W, V, R = ca.MX.sym("state_noise", n, N + 1), ca.MX.sym("output_noise", r, N + 1), ca.MX.sym("state_ramp", n, N + 1)
    past = None if plant.history is None else ca.Function("h", [plant.t, plant.p], [plant.history])
    xs = [X0]
    for i in range(N):
        lag = xs[i - d] if i >= d else (X0 if past is None else past(times[i] - d * dT, PP))
        x = xs[i]
        xs.append(fn.f(times[i], x, lag, PP) + ca.mtimes(fn.B(times[i], x, PP), U[:, i])
                  + DD * fn.w(times[i], x, PP) + W[:, i])
    X_all = ca.horzcat(*xs)
    Y_all = fn.g.map(N + 1)(times[None, :], X_all, PP) + DD * fn.v.map(N + 1)(times[None, :], PP)
    if not estimate:
        return ca.Function("symilc_trial_discrete", [U, X0, PP, DD, LL, W, V, R], [X_all, Y_all + V], _FIXED_IN,
                           ["x", "y"])
    return ca.Function("symilc_trial_discrete", [U, X0, PP, DD, LL, W, V, R, ca.MX.sym("decay")],
                       [X_all, Y_all + V, ca.MX(1, N + 1)], [*_FIXED_IN, "decay"], ["x", "y", "estimate"])


def _check_substeps(substeps) -> None:
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise SymilcValueError("substeps", f"is {substeps!r}", "give a positive integer (RK4 steps per piece)")

def _sweep_trial(problem, substeps: int, method: ImplicitStep | None = None, estimate: bool = False) -> ca.Function:
    """The sweep build: tau an input, a step per sample interval, unrolled with ``mapaccum``; RK4, or with
    ``method`` the implicit Radau IIA step (``_sweep_radau``), its steps graded after every cut over
    ``method.levels`` halvings like the fixed build's (``fixed_grid``). With ``estimate`` an input ``decay`` and a
    third output ``estimate`` (1 x N+1), RK4's accumulated D of ``symilc.stepping`` at every sample (0 for the
    implicit step)."""
    plant = problem.plant
    n, m, r = plant.n, plant.m, plant.r
    N, dT = problem.N, problem.sample_time
    jumps = plant.history is not None                  # a declared history may jump at t = 0 (``_cut_multiples``)
    cuts = _cut_multiples(plant)                       # cut nodes: k tau mod dT, k = 1 .. cuts
    levels = 0 if method is None else method.levels
    stages = (0.5, 1.0) if method is None else NODES   # where a step's stages read x(t - tau), as fractions of it
    per = len(stages)
    inserted = cuts + (cuts + 1) * levels              # nodes inserted into the uniform grid: cuts, graded steps
    S = substeps + inserted                            # steps per sample interval
    L = int(np.ceil(problem.delay_bounds[1] / dT)) + 1  # buffered intervals, enough for tau <= tau2
    seg = 4 * n                                        # per step: x_a, x'_a, x_b, x'_b
    n_p = len(plant.parameters)
    fn = plant.functions()

    # --- per trial: the step offsets in a sample interval and every lookup's segment and weight ----
    tau = ca.SX.sym("tau")
    sigma = tau - dT * ca.floor(tau / dT)
    sigma = ca.if_else(sigma > dT * (1 - 1e-12), 0, sigma)
    starts = [k * dT / substeps for k in range(substeps)]
    nodes = [k * sigma - dT * ca.floor(k * sigma / dT) for k in range(1, cuts + 1)]   # k sigma mod dT
    # graded steps h / 2^levels, ..., h / 2 from every cut (0 and the nodes), a node past dT a step of length 0
    grades = [dT / substeps * (2.0 ** (level - levels) - 2.0 ** -levels) for level in range(1, levels + 1)]
    nodes += [ca.fmin(cut + g, dT) for cut in [0.0, *nodes] for g in grades]
    for node in nodes:  # insert the nodes into the sorted step starts
        bounded = [-np.inf, *starts, np.inf]
        starts = [ca.fmax(bounded[k], ca.fmin(node, bounded[k + 1])) for k in range(len(starts) + 1)]
    lengths = [b - a for a, b in zip(starts, starts[1:] + [dT])]
    starts_v, lengths_v = ca.vertcat(*starts), ca.vertcat(*lengths)
    decay = ca.SX.sym("decay")   # e^(-lambda dT): step j's error estimate weighted h_j/6 e^(-lambda (dT - its end))
    weights_v = ca.vertcat(*[h / 6 * decay ** ((dT - a - h) / dT) for a, h in zip(starts, lengths)])

    tol = 1e-9 * dT

    # one Function finds every lookup's segment (mapped over them: the setup grows with S, not with S^2)
    s, newest, left = ca.SX.sym("s"), ca.SX.sym("newest"), ca.SX.sym("left")
    at, span = ca.SX.sym("starts", S), ca.SX.sym("lengths", S)
    m_int = ca.floor(s / dT)
    within = s - m_int * dT
    wrap = within > dT - tol
    m_int, within = m_int + wrap, within - wrap * dT
    j = ca.sum1(ca.if_else(left, ca.lt(at, within - tol), ca.le(at, within + tol))) - 1  # -1: the interval before
    index = ca.fmin((L + m_int) * S + j, newest)
    interval = ca.floor(index / S)
    jj = index - interval * S
    pick = ca.vertcat(*[ca.eq(jj, k) for k in range(S)])
    length = ca.dot(pick, span)
    theta = ca.if_else(length > 1e-14 * dT, (s - ((interval - L) * dT + ca.dot(pick, at))) / ca.fmax(length, 1e-300), 0)
    # x(t_i + s) from segments up to index ``newest``; a point on a node from the segment starting there, or
    # with ``left`` from the one ending there
    locate = ca.Function("locate", [s, newest, left, at, span], [index, theta, length])

    table = [(-tau, L * S - 1, False)]                # the interval start, before any new step
    for j in range(S):                                # step j's stage q: entry 1 + per j + q; its end from the left
        table += [(starts[j] + c * lengths[j] - tau, L * S + j - 1, c == 1) for c in stages]
    if jumps and method is None:  # RK4's first stage of steps 1 .. S-1 reads from the right of a node
        table += [(starts[j] - tau, L * S + j - 1, False) for j in range(1, S)]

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
    n_look = len(table)
    grid = ca.Function("grid", [tau, x0, p_sym, decay], [starts_v, lengths_v, ca.vertcat(*[e[0] for e in table]),
                                                         ca.vertcat(*history), weights_v])
    tau_m, x0_m, p_m, decay_m = ca.MX.sym("tau"), ca.MX.sym("x0", n), ca.MX.sym("p", n_p), ca.MX.sym("decay")
    starts_m, lengths_m, s_m, history_m, weights_m = grid(tau_m, x0_m, p_m, decay_m)
    index_v, theta_v, hseg_v = (a.T for a in locate.map(n_look)(s_m.T, ca.DM([[e[1] for e in table]]),
                                                                ca.DM([[float(e[2]) for e in table]]),
                                                                starts_m, lengths_m))
    # the buffer entries each lookup gathers: lookup k's segment, seg numbers from fmin(index, L S - 1) seg
    gather_v = ca.vec(ca.repmat((ca.fmin(index_v, L * S - 1) * seg).T, seg, 1) + ca.repmat(ca.DM(range(seg)), 1, n_look))
    at_zero = [] if method is None else [tau_m == 0]   # the implicit step iterates x(t - tau) at tau = 0
    setup = ca.Function("setup", [tau_m, x0_m, p_m, decay_m], [index_v, theta_v, hseg_v, starts_m, lengths_m,
                                                                weights_m, history_m, gather_v, *at_zero])

    # --- one sample interval: S RK4 steps as one SX Function ---------------------------------------
    # Lookups into the buffer are gathered (one parametric read per interval) before the step; a
    # lookup that falls into the interval being computed (tau < dT) picks among its finished steps.
    X = ca.SX.sym("x", n)
    G = ca.SX.sym("gathered", seg, n_look)
    u_i, u_next = ca.SX.sym("u_i", m), ca.SX.sym("u_next", m)
    t_i, w_i, ramp_i = ca.SX.sym("t_i"), ca.SX.sym("w_i", n), ca.SX.sym("ramp_i", n)
    ramped = _ramped(plant)
    idx, th, hs = ca.SX.sym("idx", n_look), ca.SX.sym("theta", n_look), ca.SX.sym("hseg", n_look)
    st, ln, wt = ca.SX.sym("starts", S), ca.SX.sym("lengths", S), ca.SX.sym("weights", S)
    P, dist, lin = ca.SX.sym("p", n_p), ca.SX.sym("dist"), ca.SX.sym("lin")

    def hermite(data, k):
        x_a, d_a, x_b, d_b = data[:n], data[n:2 * n], data[2 * n:3 * n], data[3 * n:]
        t_, h_ = th[k], hs[k]
        return ((2 * t_**3 - 3 * t_**2 + 1) * x_a + (t_**3 - 2 * t_**2 + t_) * h_ * d_a
                + (-2 * t_**3 + 3 * t_**2) * x_b + (t_**3 - t_**2) * h_ * d_b)

    tau_min = problem.delay_bounds[0]

    def delayed(k, finished, latest):
        """x(t_i + offset - tau) for lookup k, whose offset is at most ``latest``.

        Step c starts at or after max(0, c - inserted) dT / substeps, so a lookup can land in it only when
        max(0, c - inserted) dT / substeps <= latest - tau1 (never when tau1 > latest); the other finished
        steps need no test.
        """
        data = G[:, k]
        for c, segment in enumerate(finished):  # idx == L S + c: the c-th finished step of this interval
            if max(0, c - inserted) * dT / substeps <= latest - tau_min + 1e-12 * dT:
                data = ca.if_else(ca.eq(idx[k], L * S + c), segment, data)
        return hermite(data, k)

    def time_terms(offset):
        t_ = t_i + offset
        return t_, u_i + lin * (offset / dT) * (u_next - u_i), w_i + offset * ramp_i if ramped else w_i

    def F(terms, x, xt):
        t_, u_, w_ = terms   # B(x, t) u: B may depend on the state (cse folds a time-only B per stage time)
        return fn.f(t_, x, xt, P) + ca.mtimes(fn.B(t_, x, P), u_) + dist * fn.w(t_, x, P) + w_

    zero = [] if method is None else [ca.SX.sym("zero")]   # tau = 0 (the implicit step only)
    errors = []   # RK4's error estimates of the interval's steps (``embedded_estimate``); none for the implicit step
    if method is None:
        x = X
        d = F(time_terms(0), x, delayed(0, [], 0.0))
        finished = []
        scale = relative_scale(X)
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
            errors.append(embedded_estimate(wt[j], k4, d_new, scale))
            finished.append(ca.vertcat(x, d, x_new, d_new))
            x, d = x_new, d_new
            if jumps and j + 1 < S:         # the next step's first stage, from the right of a node
                d = F(end, x_new, delayed(2 * S + 1 + j, finished, latest))
    else:
        def stage_rhs(q, state, a, h, xt):
            """x' at stage q (-1: the start) of the step from offset a of length h, the delayed state xt there; at
            tau = 0 the delayed state is the stage's own, inside Newton, as in the fixed build."""
            return F(time_terms(a if q < 0 else a + NODES[q] * h), state, ca.if_else(zero[0], state, xt))

        def looked_up(j, done):
            """x(t - tau) at step j's start (from the left, like the previous step's end) and at its stages."""
            latest = min(j + 1, substeps) * dT / substeps
            return [delayed(k, done, latest) for k in (per * j, *range(1 + per * j, 1 + per * (j + 1)))]

        x, finished = _sweep_radau(X, [st[j] for j in range(S)], [ln[j] for j in range(S)], stage_rhs, looked_up,
                                   [u_i, u_next, t_i, w_i, P, dist, lin, ramp_i, *zero], method)
    # k2, k3 and k4, x' share their times and lookups
    outputs = ca.cse([x, ca.vertcat(*finished), interval_estimate(errors)])
    interval = ca.Function("interval", [X, G, u_i, u_next, t_i, w_i, idx, th, hs, st, ln, wt, P, dist, lin, ramp_i,
                                        *zero], outputs)

    # the step of the unrolled trial: gather, integrate, shift the buffer, accumulate the error estimate
    Xm, buf, total, decay = ca.MX.sym("x", n), ca.MX.sym("buf", L * S * seg), ca.MX.sym("estimate"), ca.MX.sym("decay")
    gather = ca.MX.sym("gather", seg * n_look)
    args = [ca.MX.sym(interval.name_in(i), interval.sparsity_in(i)) for i in range(2, interval.n_in())]
    x_end, fresh, part = interval(Xm, ca.reshape(buf[gather], seg, n_look), *args)
    step = ca.Function("step", [Xm, buf, total, *args[:4], gather, *args[4:], decay],
                       [x_end, ca.vertcat(buf[S * seg:], fresh), decay * total + part, x_end])

    # --- the trial --------------------------------------------------------------------------------
    U = ca.MX.sym("u", m, N + 1)
    X0, TAU, PP = ca.MX.sym("x0", n), ca.MX.sym("tau"), ca.MX.sym("p", n_p)
    DIST, LIN = ca.MX.sym("disturbances"), ca.MX.sym("linear_hold")
    W, V, R = ca.MX.sym("state_noise", n, N + 1), ca.MX.sym("output_noise", r, N + 1), ca.MX.sym("state_ramp", n, N + 1)
    DECAY = ca.MX.sym("decay") if estimate else ca.MX(ca.DM(1.0))
    idx0, th0, hs0, st0, ln0, wt0, hist0, gather0, *zero0 = setup(TAU, X0, PP, DECAY)
    times = ca.DM(problem.timepts).T
    trial = step.mapaccum("trial", N, 3, {"base": N})
    _, _, sums, xs = trial(X0, hist0, 0, U[:, :N], U[:, 1:], times[:, :N], W[:, :N], gather0, idx0, th0, hs0, st0,
                           ln0, wt0, PP, DIST, LIN, R[:, :N], *zero0, DECAY)
    X_all = ca.horzcat(X0, xs)
    tt, xx, pp, dd = ca.SX.sym("t"), ca.SX.sym("x", n), ca.SX.sym("p", n_p), ca.SX.sym("d")
    output = ca.Function("output", [tt, xx, pp, dd], [fn.g(tt, xx, pp) + dd * fn.v(tt, pp)]).map(N + 1)
    Y_all = output(times, X_all, PP, DIST) + V
    if not estimate:
        return ca.Function("symilc_trial", [U, X0, TAU, PP, DIST, LIN, W, V, R], [X_all, Y_all], _SWEEP_IN, ["x", "y"])
    return ca.Function("symilc_trial", [U, X0, TAU, PP, DIST, LIN, W, V, R, DECAY], [X_all, Y_all, ca.horzcat(0, sums)],
                       [*_SWEEP_IN, "decay"], ["x", "y", "estimate"])


def _sweep_radau(x: ca.SX, starts: list, lengths: list, rhs, looked_up, inputs: list,
                 method: ImplicitStep) -> tuple[ca.SX, list[ca.SX]]:
    """One sample interval of the sweep build with the implicit Radau IIA step (``implicit.radau_step``), from
    the state ``x``: per step (``starts``, ``lengths``: SX, they move with tau, and a length is 0 where two nodes
    coincide) the Jacobian of x' at the step's start and the simplified Newton iterations of ``method``, as in
    the fixed build.

    ``rhs(q, state, a, h, x_tau)`` is x' at stage q (-1: the step's start) of the step from offset a of length h,
    with the delayed state x_tau there; ``looked_up(j, finished)`` the delayed states at step j's start and
    stages, read from ``finished`` (this interval's finished steps) or the buffer; ``inputs`` the interval's
    other symbols ``rhs`` reads. The step is one Function called S times (never inlined: the interval's C
    grows with S by a call, not by a step). Returns the end state and the steps' segments (x, x' at both ends:
    the collocation polynomial's); a step whose Newton iteration did not converge makes the end state +inf."""
    n = x.numel()
    state, a, h = ca.SX.sym("x", n), ca.SX.sym("a"), ca.SX.sym("h")
    looks = [ca.SX.sym(f"x_tau_{q}", n) for q in range(len(NODES) + 1)]   # at the start and the stages
    z = ca.SX.sym("z", n)
    J = ca.substitute(ca.jacobian(rhs(-1, z, a, h, looks[0]), z), z, state)
    out = radau_step(lambda q, s: rhs(q, s, a, h, looks[q + 1]), J, state, h, method.iterations, method.accuracy)
    step = ca.Function("symilc_radau_step", [state, a, h, *looks, *inputs], list(out), {"never_inline": True})
    finished: list[ca.SX] = []
    for j, (start, length) in enumerate(zip(starts, lengths)):
        x_new, d_a, d_b = step(x, start, length, *looked_up(j, finished), *inputs)
        finished.append(ca.vertcat(x, d_a, x_new, d_b))
        x = x_new
    return x, finished


# --- the fixed build: tau a number, the grid balanced, lookups and time-only terms constant -------
def fixed_grid(sample_time: float, substeps: int, delay: float, multiples: int = 2,
               levels: int = 0) -> tuple[list[float], list[float]]:
    """Step starts and lengths in one sample interval: cut at 0 and at k tau mod dT for k = 1 ..
    ``multiples``; each piece between the cuts in ceil(length / h) equal steps, h = dT / substeps,
    after ``levels`` graded ones from the cut, h / 2^levels, ..., h / 2, where the piece has room
    (``implicit.graded_levels``)."""
    dT, eps = sample_time, 1e-9 * sample_time
    cuts = [0.0]
    for k in range(1, multiples + 1):
        s = math.fmod(k * delay, dT)
        if eps < s < dT - eps and all(abs(s - c) > eps for c in cuts):
            cuts.append(s)
    edges = sorted(cuts) + [dT]
    starts, lengths = [], []
    for a, b in zip(edges, edges[1:]):
        for level in range(levels, 0, -1):   # graded from the cut
            step = dT / substeps / 2**level
            if a + 2 * step >= b:
                break
            starts.append(a)
            lengths.append(step)
            a += step
        k = max(1, math.ceil((b - a) * substeps / dT - 1e-9))
        starts += [a + q * (b - a) / k for q in range(k)]
        lengths += [(b - a) / k] * k
    return starts, lengths


def refinement(problem, substeps: int, levels: int = 0) -> tuple[int, float]:
    """The fewest steps per sample q > ``substeps`` whose fixed grid (the trial's: cut at tau, 2 tau and, with a
    declared history, 3 tau mod dT; ``levels`` graded steps) has its longest step at most half as long as at
    ``substeps``, and the ratio of the two longest steps: what a Richardson estimate of the error at ``substeps``
    compares with. Twice the steps is not always that: where the cuts already split the interval into pieces
    shorter than dT / substeps, 2 substeps can give the same grid (``richardson`` would then see no error)."""
    dT, delay = problem.sample_time, float(problem.delay)
    multiples = _cut_multiples(problem.plant)
    longest = max(fixed_grid(dT, substeps, delay, multiples, levels)[1])
    q = substeps + 1
    while True:   # ends by q = ceil(2 dT / longest): every step is at most dT / q there
        finer = max(fixed_grid(dT, q, delay, multiples, levels)[1])
        if finer <= longest / 2 * (1 + 1e-9):
            return q, finer / longest
        q += 1


def _locate(s: float, j: int, delay: float, dT: float, starts, lengths, left: bool = False) -> tuple[int, int, float]:
    """Where x(t_i + s - tau) is read, for a stage of step j: (lag in intervals, step, Hermite theta).

    A point on a node is read from the step that starts there, or with ``left`` from the step that
    ends there (theta 1): the two differ at t - tau = 0 when the history jumps there, and a step's
    end stages need the left value, its first stage the right one. Lag 0 is the interval being
    computed; a point not yet finished there is extrapolated from the newest finished step."""
    eps = 1e-9 * dT
    target = s - delay
    q = math.floor(target / dT)
    r = target - q * dT
    if r > dT - eps:
        q, r = q + 1, 0.0
    elif r < eps:
        r = 0.0
    seg = max(k for k, a in enumerate(starts) if a <= r + eps)
    if left and abs(r - starts[seg]) <= eps:
        if seg > 0:
            seg, r = seg - 1, starts[seg]
        else:
            q, seg, r = q - 1, len(starts) - 1, dT
    lag = -q
    if lag == 0 and seg >= j:
        if j > 0:
            seg = j - 1
        else:
            lag, seg, r = 1, len(starts) - 1, r + dT
    return lag, seg, (r - starts[seg]) / lengths[seg]


def _hermite(data, theta: float, h: float, n: int):
    """The cubic Hermite interpolant of segment ``data`` = (x_a, x'_a, x_b, x'_b) at a constant theta."""
    t = theta
    coefficients = (2 * t**3 - 3 * t**2 + 1, (t**3 - 2 * t**2 + t) * h, -2 * t**3 + 3 * t**2, (t**3 - t**2) * h)
    terms = [c * data[k * n:(k + 1) * n] for k, c in enumerate(coefficients) if c != 0.0]
    return sum(terms[1:], terms[0])


def _fixed_layout(problem, substeps: int, delay: float, stages: tuple[float, ...] = (0.5, 1.0),
                  levels: int = 0) -> _FixedLayout:
    """The fixed build's grid in one sample interval, its lookups and which time-only terms are tables.

    ``stages``: the fractions of a step where its stages read the right-hand side after the step's
    start (RK4: 1/2 and 1; the implicit step: its nodes), the last one 1 (the step's end); ``levels``
    grades the steps after every cut (``fixed_grid``).

    The grid is cut at the delay's echoes (``_cut_multiples``); where a declared history may jump at t = 0, a
    step's first stage reads the delayed state from the right of a node (``restarts``) where its end stages read
    from the left."""
    plant = problem.plant
    jumps = plant.history is not None
    starts, lengths = fixed_grid(problem.sample_time, substeps, delay, _cut_multiples(plant), levels)
    dT = problem.sample_time
    per = len(stages)
    offsets = [0.0] + [a + c * h for a, h in zip(starts, lengths) for c in stages]  # stage times in an interval
    located = [_locate(s, max(0, (k - 1) // per), delay, dT, starts, lengths, left=k > 0 and k % per == 0)
               for k, s in enumerate(offsets)]
    restarts = {}
    if jumps:  # step j >= 1 starts where step j - 1 ends (stage per j): its own lookup when that reads elsewhere
        for j in range(1, len(starts)):
            right = _locate(starts[j], j, delay, dT, starts, lengths)
            if right != located[per * j]:
                restarts[j] = right
    n_p = len(plant.parameters)
    everything = located + list(restarts.values())
    return _FixedLayout(starts, lengths, offsets, located, restarts, max(lag for lag, _, _ in everything),
                        not plant.state_dependent_B and not (n_p and ca.depends_on(plant.B, plant.p)),
                        not ca.depends_on(plant.w, ca.vertcat(plant.x, plant.p)),
                        not (n_p and ca.depends_on(plant.v, plant.p)))


@dataclass(frozen=True)
class _FixedLayout:
    starts: list[float]
    lengths: list[float]
    offsets: list[float]   # the stage times in an interval
    located: list[tuple]   # per stage time: (lag, step, theta) of its lookup x(t - tau); from the left on a node
    restarts: dict         # step -> the lookup of its first stage, where it differs from the left one
    lags: int
    table_B: bool          # B, w, v depend on t alone: tabulated at the nominal parameters
    table_w: bool
    table_v: bool


def _fixed_parts(problem, substeps: int, delay: float, method: ImplicitStep | None = None) -> _FixedParts:
    """The fixed build's pieces: RK4 on the balanced grid, with ``method`` the implicit Radau IIA steps, or
    the exact flow (``exact_flow``, whatever the method)."""
    if exact_flow(problem):
        return _exact_parts(problem)
    plant = problem.plant
    n, m = plant.n, plant.m
    dT = problem.sample_time
    n_p = len(plant.parameters)
    fn = plant.functions()
    layout = (_fixed_layout(problem, substeps, delay) if method is None else
              _fixed_layout(problem, substeps, delay, NODES, method.levels))
    starts, lengths, offsets, located, lags = layout.starts, layout.lengths, layout.offsets, layout.located, layout.lags
    table_B, table_w = layout.table_B, layout.table_w
    S = len(starts)
    rows = (len(offsets) * n * m if table_B else 0) + (len(offsets) * n if table_w else 0)

    # --- one sample interval ------------------------------------------------------------------------
    X, U0, U1, T, W_i = ca.SX.sym("x", n), ca.SX.sym("u_i", m), ca.SX.sym("u_next", m), ca.SX.sym("t_i"), ca.SX.sym("w_i", n)
    prev = [ca.SX.sym(f"interval_minus_{lag}", 4 * n, S) for lag in range(1, lags + 1)]
    TAB, P, DIST, LIN = ca.SX.sym("table", rows), ca.SX.sym("p", n_p), ca.SX.sym("dist"), ca.SX.sym("lin")
    RAMP, ramped = ca.SX.sym("ramp", n), _ramped(plant)
    finished: list[ca.SX] = []
    lookups: dict[int, ca.SX] = {}

    def delayed(k, x_stage):
        """x(t - tau) at stage time k, or (k a tuple ("restart", j)) at the first stage of step j."""
        if delay == 0:
            return x_stage
        if k not in lookups:
            lag, seg, theta = layout.restarts[k[1]] if isinstance(k, tuple) else located[k]
            data = finished[seg] if lag == 0 else prev[lag - 1][:, seg]
            lookups[k] = _hermite(data, theta, lengths[seg], n)
        return lookups[k]

    forcing: dict[int, ca.SX] = {}

    def rhs(k, x, look=None):
        """x' at stage time k: f + (B u + dist w + w_i + off ramp_i), the bracket once per stage time when w is a
        table (off: the stage's offset in the interval); the delayed state from lookup ``look`` (default: the
        stage time's own)."""
        look = k if look is None else look
        t, off, row = T + offsets[k], offsets[k], 0
        W = W_i + off * RAMP if ramped and off > 0 else W_i
        if table_B:
            B = ca.reshape(TAB[k * n * m:(k + 1) * n * m], n, m)
            row = len(offsets) * n * m
        else:
            B = fn.B(t, x, P)   # a state-dependent B(x, t) (or one with parameters) at the stage's state
        u = U0 + LIN * (off / dT) * (U1 - U0) if off > 0 else U0
        if not table_w:
            return fn.f(t, x, delayed(look, x), P) + (ca.mtimes(B, u) + DIST * fn.w(t, x, P) + W)
        if plant.state_dependent_B:   # B u changes with the stage's state: no bracket to share
            return fn.f(t, x, delayed(look, x), P) + (ca.mtimes(B, u) + DIST * TAB[row + k * n:row + (k + 1) * n] + W)
        if k not in forcing:
            forcing[k] = ca.mtimes(B, u) + DIST * TAB[row + k * n:row + (k + 1) * n] + W
        return fn.f(t, x, delayed(look, x), P) + forcing[k]

    x = X
    # the interval's RK4 error estimates (``embedded_estimate``), step j's weighted h_j/6 w_j, w_j its damping to the
    # interval's end (the per-trial constants, ``symilc_prepare``); none for the implicit step
    estimates, scale = [], relative_scale(X)
    weights = ca.SX.sym("constants", S if method is None else 0)
    if method is None:
        d = rhs(0, x)
        for j, h in enumerate(lengths):
            mid, end = 1 + 2 * j, 2 + 2 * j
            k1 = d
            k2 = rhs(mid, x + h / 2 * k1)
            k3 = rhs(mid, x + h / 2 * k2)
            k4 = rhs(end, x + h * k3)
            x_new = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            d_new = rhs(end, x_new)  # x' at the step's end: u still from this interval
            estimates.append(embedded_estimate(weights[j], k4, d_new, scale))
            finished.append(ca.vertcat(x, d, x_new, d_new))
            # the next step's first stage: the same x', unless the delayed state jumps here (history at t = 0)
            x, d = x_new, (rhs(end, x_new, ("restart", j + 1)) if j + 1 in layout.restarts else d_new)
    else:   # Radau IIA: the step's stages are 1 + 3 j + q; its start is stage 3 j
        for j, h in enumerate(lengths):
            z = ca.SX.sym("z", n)
            J = ca.substitute(ca.jacobian(rhs(3 * j, z), z), z, x)
            x_new, d_a, d_b = radau_step(lambda q, state, j=j: rhs(1 + 3 * j + q, state), J, x, h,
                                         method.iterations, method.accuracy)
            finished.append(ca.vertcat(x, d_a, x_new, d_b))
            x = x_new
    interval = ca.Function("symilc_interval", [X, *prev, U0, U1, TAB, T, W_i, P, DIST, LIN, weights, RAMP],
                           [ca.densify(o) for o in ca.cse([x, ca.horzcat(*finished), interval_estimate(estimates)])])

    # segments [x(a), x'(a), x(b), x'(b)] of the intervals before t = 0
    x0 = ca.SX.sym("x0", n)
    if plant.history is None:
        history = [ca.repmat(ca.vertcat(x0, ca.SX.zeros(n), x0, ca.SX.zeros(n)), 1, S)] * lags
    else:
        h_expr = ca.substitute(plant.history, plant.p, P)
        h_fun = ca.Function("h", [plant.t, P], [ca.vertcat(h_expr, ca.jacobian(h_expr, plant.t))])
        history = [ca.horzcat(*[ca.vertcat(h_fun(-lag * dT + a, P), h_fun(-lag * dT + a + h, P))
                                for a, h in zip(starts, lengths)]) for lag in range(1, lags + 1)]
    history = ca.Function("symilc_history", [x0, P], [ca.densify(h) for h in history])  # the C reads dense segments

    # the tables' rows: B(t), w(t) at the stage times of the interval from t_i
    p0 = plant.nominal_params
    row = ([ca.vec(fn.B(T + off, ca.DM.zeros(n), p0)) for off in offsets] if table_B else []) + \
          ([fn.w(T + off, ca.DM.zeros(n), p0) for off in offsets] if table_w else [])
    terms = ca.Function("symilc_terms", [T], [ca.vertcat(ca.SX(0, 1), *row)])
    decay = ca.SX.sym("decay")   # e^(-lambda dT): w_j = e^(-lambda (dT - the end of step j)), ``symilc.stepping``
    steps = zip(starts, lengths) if method is None else []
    prepare = ca.Function("symilc_prepare", [P, decay],
                          [ca.vertcat(ca.SX(0, 1), *[h / 6 * decay ** ((dT - a - h) / dT) for a, h in steps])])
    return _FixedParts(interval, history, prepare, *_output_parts(problem, layout.table_v), terms, lags, S * 4 * n,
                       rows, weights.numel())


def _output_parts(problem, table_v: bool) -> tuple[ca.Function, ca.Function, int]:
    """One sample's output g(x, t) + dist v(t), v from the table when it depends on t alone (``table_v``);
    the table's v(t); the number of tabulated v entries."""
    plant, fn = problem.plant, problem.plant.functions()
    Xs, Ts, P = ca.SX.sym("x", plant.n), ca.SX.sym("t"), ca.SX.sym("p", len(plant.parameters))
    Vs, DIST = ca.SX.sym("v", plant.r if table_v else 0), ca.SX.sym("dist")
    y = fn.g(Ts, Xs, P) + DIST * (Vs if table_v else fn.v(Ts, P))
    output = ca.Function("symilc_output", [Xs, Ts, Vs, P, DIST], [y])
    v_term = ca.Function("symilc_v_term", [Ts], [fn.v(Ts, plant.nominal_params) if table_v else ca.SX(0, 1)])
    return output, v_term, Vs.numel()


def _flow_matrices(A: ca.MX, dT: float, squarings: int, degree: int = 12) -> tuple[ca.MX, ca.MX, ca.MX]:
    """Phi = e^{A dT}, Gamma_0 = int_0^dT e^{A s} ds and Gamma_1 = int_0^dT e^{A (dT - s)} s ds by scaling
    and squaring: the Taylor series of all three at h = dT / 2^squarings (to ``degree``), then doubled:
    Phi(2h) = Phi^2, Gamma_0(2h) = (I + Phi) Gamma_0, Gamma_1(2h) = (I + Phi) Gamma_1 + h Gamma_0.

    On MX, so that every product is one matrix product in the generated C (a loop), not n^3 scalar lines: the
    degree + 3 squarings products (48 for the 6-state double-mass servo, 12 squarings) written out as scalars are
    most of the build's C and of its compile time, in the C build, its lanes and the derivatives build alike."""
    n = A.shape[0]
    eye = ca.MX.eye(n)
    h = dT / 2.0**squarings
    M = A * h
    term, phi, g0, g1 = eye, eye, h * eye, h * h / 2 * eye
    for k in range(1, degree + 1):
        term = ca.mtimes(term, M) / k                      # M^k / k!
        phi, g0, g1 = phi + term, g0 + h / (k + 1) * term, g1 + h * h / ((k + 1) * (k + 2)) * term
    for _ in range(squarings):
        g1 = ca.mtimes(phi, g1) + g1 + h * g0
        g0 = g0 + ca.mtimes(phi, g0)
        phi = ca.mtimes(phi, phi)
        h *= 2
    return phi, g0, g1


def _exact_parts(problem) -> _FixedParts:
    """The fixed build of an ``exact_flow`` problem: one step per sample interval, the exact flow
    x_{i+1} = Phi x_i + Gamma_0 c_0 + Gamma_1 c_1 of x' = A x + c_0 + c_1 s (c_0 = f(0) + B u_i + dist w + w_i,
    c_1 = lin B (u_{i+1} - u_i) / dT + ramp_i: the linear hold of u and the first-order-held known inputs), with
    Phi, Gamma_0, Gamma_1 computed once per trial from the parameters (``symilc_prepare``; the squarings are chosen
    so that ||A dT|| / 2^s <= 1/8 on the parameter box's corners). The segment [x_i, x'_i, x_{i+1}, x'_{i+1}]
    keeps the build's shape (no lookup reads it)."""
    plant = problem.plant
    n, m, n_p, dT = plant.n, plant.m, len(plant.parameters), problem.sample_time
    fn = plant.functions()
    X, U0, U1, T, W_i = ca.SX.sym("x", n), ca.SX.sym("u_i", m), ca.SX.sym("u_next", m), ca.SX.sym("t_i"), ca.SX.sym("w_i", n)
    prev = ca.SX.sym("interval_minus_1", 4 * n, 1)
    TAB, P, DIST, LIN = ca.SX.sym("table", 0), ca.SX.sym("p", n_p), ca.SX.sym("dist"), ca.SX.sym("lin")
    K, RAMP = ca.SX.sym("constants", 3 * n * n), ca.SX.sym("ramp", n)
    zero = ca.DM.zeros(n)
    A = ca.jacobian(fn.f(0, X, X, P), X)   # x(t - tau) = x where f reads it at all (delay bounds 0)
    B = fn.B(0, zero, P)
    c0 = fn.f(0, zero, zero, P) + ca.mtimes(B, U0) + DIST * fn.w(0, zero, P) + W_i
    c1 = LIN / dT * ca.mtimes(B, U1 - U0) + (RAMP if _ramped(plant) else 0)
    phi, g0, g1 = (ca.reshape(K[k * n * n:(k + 1) * n * n], n, n) for k in range(3))
    x_new = ca.mtimes(phi, X) + ca.mtimes(g0, c0) + ca.mtimes(g1, c1)
    segment = ca.vertcat(X, ca.mtimes(A, X) + c0, x_new, ca.mtimes(A, x_new) + c0 + dT * c1)
    interval = ca.Function("symilc_interval", [X, prev, U0, U1, TAB, T, W_i, P, DIST, LIN, K, RAMP],
                           [ca.densify(x_new), ca.densify(segment), ca.SX(1, 1)])   # exact: no error estimate
    norm = max(float(np.abs(np.array(ca.Function("A", [P], [A])(corner))).sum(axis=0).max())
               for corner in _parameter_corners(plant)) * dT
    squarings = max(0, math.ceil(math.log2(8 * norm))) if norm > 0 else 0
    P_m = ca.MX.sym("p", n_p)
    A_m = ca.Function("symilc_flow_a", [P], [A])(P_m)   # A(p): a few scalar lines; the matrix exponential on MX
    prepare = ca.Function("symilc_prepare", [P_m, ca.MX.sym("decay")],
                          [ca.densify(ca.vertcat(*[ca.vec(a) for a in _flow_matrices(A_m, dT, squarings)]))])
    x0 = ca.SX.sym("x0", n)
    history = ca.Function("symilc_history", [x0, P], [ca.densify(ca.vertcat(x0, ca.SX.zeros(n), x0, ca.SX.zeros(n)))])
    terms = ca.Function("symilc_terms", [T], [ca.SX(0, 1)])
    table_v = not (n_p and ca.depends_on(plant.v, plant.p))
    return _FixedParts(interval, history, prepare, *_output_parts(problem, table_v), terms, 1, 4 * n, 0, 3 * n * n)


def _flat(parts) -> ca.SX:
    return ca.vertcat(*[ca.vec(a) for a in parts])


def _split(flat: ca.SX, like) -> list[ca.SX]:
    """``flat`` cut into dense matrices shaped like ``like`` (column-major, as ``_flat`` stacks them)."""
    cuts = np.cumsum([0] + [a.numel() for a in like]).tolist()
    return [ca.densify(ca.reshape(flat[a:b], x.shape)) for a, b, x in zip(cuts, cuts[1:], like)]


def _tangent(function: ca.Function, wrt: list[int], primal: bool, outputs: int | None = None) -> ca.Function:
    """(inputs, seeds of the inputs ``wrt``) -> ([outputs,] their tangents): CasADi forward mode on SX, of the
    first ``outputs`` outputs (default all)."""
    ins = function.sx_in()
    outs = function.call(ins)[:outputs]
    seeds = [ca.SX.sym(f"d{k}", ins[k].shape) for k in wrt]
    tangents = _split(ca.jtimes(_flat(outs), _flat([ins[k] for k in wrt]), _flat(seeds)), outs)
    return ca.Function(f"{function.name()}_fwd", ins + seeds, ([ca.densify(o) for o in outs] if primal else []) + tangents)


def _adjoint(function: ca.Function, wrt: list[int], outputs: int | None = None) -> ca.Function:
    """(inputs, adjoints of the first ``outputs`` outputs (default all)) -> adjoints of the inputs ``wrt``: CasADi
    reverse mode on SX."""
    ins = function.sx_in()
    outs = function.call(ins)[:outputs]
    seeds = [ca.SX.sym(f"bar{k}", o.shape) for k, o in enumerate(outs)]
    wanted = [ins[k] for k in wrt]
    return ca.Function(f"{function.name()}_rev", ins + seeds,
                       _split(ca.jtimes(_flat(outs), _flat(wanted), _flat(seeds), True), wanted))


def _fixed_derivatives(parts: _FixedParts) -> list[ca.Function]:
    """The tangent and adjoint Functions of the interval (its state and segments, not its error estimate; w.r.t.
    x, the previous segments, u_i, u_next), the history (w.r.t. x0) and one sample's output (w.r.t. x) that the
    template's loops chain."""
    interval = list(range(parts.lags + 1)) + [parts.lags + 1, parts.lags + 2]
    return [_tangent(parts.interval, interval, True, 2), _adjoint(parts.interval, interval, 2),
            _tangent(parts.history, [0], False), _adjoint(parts.history, [0]),
            _tangent(parts.output, [0], False), _adjoint(parts.output, [0])]


@dataclass(frozen=True)
class _FixedParts:
    """The fixed build in pieces: the interval step, the history segments, one sample's output."""

    interval: ca.Function  # (x, segments of the intervals i-1..i-lags, u_i, u_next, table_i, t_i, w_i, p, dist, lin,
                           #  constants, ramp_i) -> (x_{i+1}, the interval's segments, its error estimate)
    history: ca.Function   # (x0, p) -> the segments of the intervals -1..-lags
    prepare: ca.Function   # (p, decay) -> the interval's constants, once per trial (the exact flow's matrices; RK4:
                           #  the weights of its steps' error estimates)
    output: ca.Function    # (x, t, v(t) or empty, p, dist) -> g + dist v
    v_term: ca.Function    # t -> v(t) (empty when v depends on the parameters)
    nv: int                # tabulated v entries per sample
    terms: ca.Function     # t_i -> the table's row of the interval from t_i
    lags: int
    segment: int           # doubles per interval's segments
    rows: int              # time-table entries per interval
    nk: int                # the interval's constants


def _fixed_trial(problem, substeps: int, delay: float, method: ImplicitStep | None = None,
                 estimate: bool = False) -> ca.Function:
    """The fixed build as one MX Function: an explicit loop over the sample intervals; with ``estimate`` an input
    ``decay`` and a third output ``estimate`` (1 x N+1), the accumulated D of ``symilc.stepping`` at every sample."""
    parts = _fixed_parts(problem, substeps, delay, method)
    plant, N, times = problem.plant, problem.N, problem.timepts
    table = np.array(parts.terms.map(N)(times[:N])).T.reshape(N, parts.rows)
    n, m, r = plant.n, plant.m, plant.r
    U, X0, PP = ca.MX.sym("u", m, N + 1), ca.MX.sym("x0", n), ca.MX.sym("p", len(plant.parameters))
    DD, LL = ca.MX.sym("disturbances"), ca.MX.sym("linear_hold")
    W, V, R = ca.MX.sym("state_noise", n, N + 1), ca.MX.sym("output_noise", r, N + 1), ca.MX.sym("state_ramp", n, N + 1)
    history = parts.history.call([X0, PP])
    DECAY = ca.MX.sym("decay")
    constants = parts.prepare(PP, DECAY if estimate else 1.0)
    done: list[ca.MX] = []
    x, xs, sums = X0, [X0], [ca.MX(1, 1)]
    for i in range(N):
        back = [done[i - lag] if i >= lag else history[lag - i - 1] for lag in range(1, parts.lags + 1)]
        x, segment, part = parts.interval(x, *back, U[:, i], U[:, i + 1], table[i], times[i], W[:, i], PP, DD, LL,
                                          constants, R[:, i])
        done.append(segment)
        xs.append(x)
        if estimate:
            sums.append(DECAY * sums[-1] + part)
    X_all = ca.horzcat(*xs)
    Y_all = parts.output.map(N + 1)(X_all, times[None, :], parts.v_term.map(N + 1)(times[None, :]), PP, DD)
    if not estimate:
        return ca.Function("symilc_trial_fixed", [U, X0, PP, DD, LL, W, V, R], [X_all, Y_all + V], _FIXED_IN, ["x", "y"])
    return ca.Function("symilc_trial_fixed", [U, X0, PP, DD, LL, W, V, R, DECAY], [X_all, Y_all + V, ca.horzcat(*sums)],
                       [*_FIXED_IN, "decay"], ["x", "y", "estimate"])


# --- compiling, on disk ------------------------------------------------------------------------------
_COMPILERS: dict[tuple, str | None] = {}


def _compiler(cxx: bool = False) -> str | None:
    """The C (or C++) compiler: $CC / $CXX when set (None when it is not found), else gcc / g++, else
    cc / c++; None when there is none."""
    variable, default, fallback = ("CXX", "g++", "c++") if cxx else ("CC", "gcc", "cc")
    key = (cxx, os.environ.get(variable), os.environ.get("PATH"))
    if key not in _COMPILERS:
        chosen = os.environ.get(variable)
        _COMPILERS[key] = shutil.which(chosen) if chosen else shutil.which(default) or shutil.which(fallback)
    return _COMPILERS[key]


def _machine() -> str:
    """What -march=native compiles for: the CPU's flags (a library built elsewhere is never loaded here)."""
    try:
        with open("/proc/cpuinfo") as info:
            flags = next((line for line in info if line.startswith(("flags", "Features"))), "")
    except OSError:
        flags = platform.processor()
    return f"{sys.platform} {platform.machine()} {flags}"


def _library_key(key: str, compiler: str, flags) -> str:
    return hashlib.sha256("\n".join([key, compiler, " ".join(flags), _machine()]).encode()).hexdigest()[:24]


def _generate(functions) -> str:
    """CasADi's C for one Function or a list of them."""
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator("generated.c")
        for function in functions if isinstance(functions, list) else [functions]:
            generator.add(function)
        generator.generate(tmp + os.sep)
        return (Path(tmp) / "generated.c").read_text()


def compile_function(function: ca.Function, flags: tuple[str, ...] = _SWEEP_FLAGS,
                     key: str | None = None) -> ca.Function | None:
    """``function`` compiled to C with the machine's C compiler and cached on disk.

    Parameters
    ----------
    function : casadi.Function
        Any CasADi Function (a trial, or one derived from it such as ``trial.forward(1)``).
    flags : tuple of str
        Compiler flags.
    key : str, optional
        The cache key; default a hash of the serialized function (which needs the built graph).

    Returns
    -------
    casadi.Function or None
        The compiled Function, or None (callers keep the CasADi VM) when no C compiler is found or
        the compiler fails.
    """
    compiler = _compiler()
    if compiler is None:
        return None
    key = key or hashlib.sha256(function.serialize().encode()).hexdigest()[:24]
    library = cache_dir() / f"{function.name()}_{_library_key(key, compiler, flags)}.so"
    if not trusted(library) and not _compile_source(_generate(function), library, compiler, flags):
        return None
    return ca.external(function.name(), str(library))


def _fixed_source(problem, parts: _FixedParts, derivatives: bool = False) -> str:
    """C for the fixed build: CasADi's code for the pieces and symilc's loop over the intervals
    (independent of N: the time tables are run-time data); with ``derivatives`` also the tangent and
    adjoint loops."""
    pieces = [parts.interval, parts.history, parts.output, parts.terms, parts.v_term, parts.prepare]
    code = _generate(pieces + (_fixed_derivatives(parts) if derivatives else []))
    if derivatives:
        code = "#define SYMILC_DERIVATIVES 1\n" + code
    plant = problem.plant
    values = {"NX": plant.n, "NU": plant.m, "NY": plant.r, "NP": len(plant.parameters), "LAGS": parts.lags,
              "SEG": parts.segment, "ROWS": parts.rows, "NV": parts.nv, "NK": parts.nk}
    driver = _template("fixed_trial.c")
    for name, value in values.items():
        driver = driver.replace(f"@{name}@", str(value))
    return code + "\n" + driver


def _compile_source(code: str, library: Path, compiler: str, flags, libraries=("-lm",),
                    instead: str = "the trial runs on CasADi's virtual machine (slower)") -> bool:
    """``code`` compiled to ``library``, atomically (a concurrent build never sees a half-written file); when the
    compiler fails, a SymilcWarning with its first error line and what runs ``instead``, and False."""
    with build_folder(library.parent) as tmp:
        source = tmp / ("trial.cpp" if compiler == _compiler(cxx=True) else "trial.c")
        source.write_text(code)
        built = tmp / "lib.so"
        result = subprocess.run([compiler, *flags, "-o", str(built), str(source), *libraries],
                                capture_output=True, text=True)
        if result.returncode != 0:
            said = next((line for line in result.stderr.splitlines() if "error" in line),
                        result.stderr.strip().splitlines()[-1] if result.stderr.strip() else f"exit {result.returncode}")
            warnings.warn(f"the compiler {compiler} failed on a trial ({said.strip()[:200]}); {instead}; results "
                          "may differ from a compiled trial's in the last digits", SymilcWarning, stacklevel=2)
            return False
        store_file(built, library)   # its hash recorded: only this library is ever loaded from there
    return True


_MVEC: dict[str, bool] = {}


def _has_mvec(compiler: str) -> bool:
    """Whether ``compiler`` links glibc's vector math library (libmvec): probed once per compiler, so that a
    compile failing for another reason (no memory, a full disk) never silently gives a build without it."""
    if compiler not in _MVEC:
        with tempfile.TemporaryDirectory(prefix="symilc-mvec-") as tmp:
            source = Path(tmp) / "probe.c"
            source.write_text("int main(void) { return 0; }\n")
            _MVEC[compiler] = subprocess.run([compiler, str(source), "-o", str(Path(tmp) / "probe"), "-lmvec", "-lm"],
                                             capture_output=True).returncode == 0
    return _MVEC[compiler]


def _template(name: str) -> str:
    return resources.files("symilc").joinpath(f"templates/{name}").read_text()


def _compile_fixed(code: str, library: Path, compiler: str, lanes: bool) -> bool:
    """The fixed build's C (``_fixed_source``) compiled as C, its independent calls packed (``packed_calls``), or
    with ``lanes`` as C++ in SIMD lanes; both with glibc's vector math where the machine has it (``_has_mvec``),
    else both without it."""
    prelude = _template("vector_math.h") + (_template("simd_lanes.hpp") + _as_lanes(code) if lanes
                                             else _template("scalar_math.h") + packed(code))
    instead = ("the batch runs the C build on every core" if lanes
               else "the trial runs on CasADi's virtual machine (slower)")
    if _has_mvec(compiler):
        return _compile_source(prelude, library, compiler, _FLAGS, ("-lmvec", "-lm", "-pthread"), instead)
    return _compile_source(prelude, library, compiler, (*_FLAGS, "-DSYMILC_NO_MVEC"), ("-lm", "-pthread"), instead)


def _as_lanes(code: str) -> str:
    """The C of a fixed build made fit for casadi_real a vector of doubles (simd_lanes.hpp)."""
    code = re.sub(r"\((a\d+)\?([\w.+-]+):([\w.+-]+)\)", r"symilc_select(\1,\2,\3)", code)  # if_else, lane by lane
    code = re.sub(r"casadi_copy\(0, 0, [^;]*\);", "", code)  # copies of empty matrices (no parameters)
    return code.replace("return x<0 ? -1 : x>0 ? 1 : x;", "return symilc_select(x<0, -1, symilc_select(x>0, 1, x));")


def _load_batch(library: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(library))
    lib.symilc_batch.restype = ctypes.c_int
    lib.symilc_fill.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    lib.symilc_shape.argtypes = [ctypes.c_void_p]
    lib.symilc_batch.argtypes = [ctypes.c_int, ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                 ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    return lib


class FixedTrial:
    """The compiled fixed build: C for single trials, C++ SIMD lanes (one trial per lane) for batches,
    chunks of lanes over every core; the C build on every core when no C++ compiler is found.
    The library does not depend on N: it fills the time tables of one horizon (B(t), w(t) at every
    stage time, v(t) at ``timepts``) once, here, and every call reads them (read-only).
    Thread-safe: every call allocates its own work. A library built with derivatives also runs the
    modes TANGENT (inputs + du, dx0 -> dy) and ADJOINT (inputs + dy -> du, dx0) of ``call_batch``."""

    TRIAL, TANGENT, ADJOINT = 0, 1, 2

    compiled = True

    def __init__(self, library: Path, timepts: np.ndarray):
        self._library = library
        self._scalar = _load_batch(library)
        shape = np.zeros(2, dtype=np.int_)
        self._scalar.symilc_shape(shape.ctypes.data)
        N = timepts.size - 1
        self._tables = [np.ascontiguousarray(timepts, dtype=float), np.empty((N, shape[0])), np.empty((N + 1, shape[1]))]
        self._scalar.symilc_fill(N, *(a.ctypes.data for a in self._tables))
        self._head = (N, self._tables[1].ctypes.data, self._tables[0].ctypes.data, self._tables[2].ctypes.data)
        self._lanes: ctypes.CDLL | None | bool = False  # False: not tried yet
        self._local = threading.local()

    def __reduce__(self):
        """Pickled as its library's path and grid: a worker loads the library from the same compile cache, and only
        when the cache trusts it (``_restore_fixed``)."""
        return _restore_fixed, (self._library, self._tables[0].copy())

    def lanes(self) -> ctypes.CDLL | None:
        """The SIMD build, compiled on first use from the C source kept beside the library."""
        if self._lanes is False:
            with _LOCK:
                if self._lanes is False:
                    self._lanes = None
                    compiler = _compiler(cxx=True)
                    code = None if compiler is None else read_trusted_text(self._library.with_suffix(".c"))
                    if code is not None:
                        library = self._library.with_name(f"{self._library.stem}_lanes.so")
                        if trusted(library) or _compile_fixed(code, library, compiler, lanes=True):
                            self._lanes = _load_batch(library)
        return self._lanes

    def _run(self, lib, mode: int, K: int, args, per_trial, outs, threads: int) -> None:
        pointers = np.array([a.ctypes.data for a in args], dtype=np.uintp)
        results = np.array([a.ctypes.data for a in outs], dtype=np.uintp)
        flags = np.array(per_trial, dtype=np.int_)
        lib.symilc_batch(mode, *self._head, K, pointers.ctypes.data, flags.ctypes.data, results.ctypes.data, threads)

    def call(self, args, *shapes) -> list[np.ndarray]:
        """One trial; the arguments are copied into this thread's buffers (cheaper than their addresses),
        except a read-only array owning its data that is the one this thread's buffer already holds (the
        defaults, the problem's x0, the known inputs' forcing)."""
        local = self._local
        if not hasattr(local, "inputs"):
            local.inputs = [np.empty(a.shape) for a in args]
            local.held = [None] * len(args)
            local.outputs = [np.empty(shape) for shape in shapes]
            local.kept = [np.array([a.ctypes.data for a in local.inputs], dtype=np.uintp),
                          np.zeros(len(args), dtype=np.int_),
                          np.array([a.ctypes.data for a in local.outputs], dtype=np.uintp)]
            local.addresses = [a.ctypes.data for a in local.kept]
        held = local.held
        for k, (buffer, a) in enumerate(zip(local.inputs, args)):
            if a is not held[k]:
                np.copyto(buffer, a)
                held[k] = None if a.flags.writeable or a.base is not None else a   # owned and read-only
        pointers, flags, results = local.addresses
        self._scalar.symilc_batch(self.TRIAL, *self._head, 1, pointers, flags, results, 1)
        return [a.copy() for a in local.outputs]

    def call_batch(self, K: int, args, per_trial, outs, simd: bool = True, mode: int = TRIAL) -> None:
        """K trials (or directions in mode TANGENT / ADJOINT): C-contiguous ``args``, K blocks where
        ``per_trial``; results into the C-contiguous ``outs``."""
        lib = (self.lanes() if simd else None) or self._scalar
        self._run(lib, mode, K, args, per_trial, outs, os.cpu_count() or 1)


# --- compiled trials in memory ---------------------------------------------------------------------------
class CompiledTrial:
    """A trial Function (the sweep build compiled, or either build on CasADi's VM), its batched forms
    (CasADi's threaded map) and a call buffer per thread."""

    def __init__(self, function: ca.Function, compiled: bool):
        self.function = function
        self.compiled = compiled
        self._local = threading.local()
        self._mapped: dict[int, ca.Function] = {}

    def _buffer(self, function: ca.Function, slot):
        buffers = self._local.__dict__.setdefault("buffers", {})
        if slot not in buffers:
            buffers[slot] = function.buffer()
        return buffers[slot]

    def call(self, args, *shapes) -> list[np.ndarray]:
        """One trial: new C-ordered outputs of ``shapes`` (CasADi reads C-ordered (N+1, k) as k x N+1)."""
        outs = [np.empty(shape) for shape in shapes]
        buf, trigger = self._buffer(self.function, None)
        for i, a in enumerate(args):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate(outs):
            buf.set_res(i, memoryview(a))
        trigger()
        return outs

    def call_batch(self, K: int, args, per_trial, outs, simd: bool = True) -> None:
        """K trials: ``args[i]`` holds K blocks when ``per_trial[i]``, else one block shared by all."""
        if K not in self._mapped:
            self._mapped[K] = self.function.map(K, "thread", max(1, os.cpu_count() or 1))
        buf, trigger = self._buffer(self._mapped[K], K)
        kept = [a if per else np.ascontiguousarray(np.broadcast_to(a, (K, *a.shape))) for a, per in zip(args, per_trial)]
        for i, a in enumerate(kept):  # trial k's C-ordered block is the k-th column block of the mapped input
            buf.set_arg(i, memoryview(a.reshape(-1)))
        for i, a in enumerate(outs):
            buf.set_res(i, memoryview(a.reshape(-1)))
        trigger()


_TRIALS: OrderedDict[str, CompiledTrial] = OrderedDict()
_BATCH_DELAYS = 8  # a batch over at most this many distinct delays runs one fixed build per delay


def _library(problem, substeps: int, delay: float | None, compiler: str, derivatives: bool = False,
             method: ImplicitStep | None = None) -> Path:
    """The library file of a build: the sweep build's per horizon, the fixed build's (with or without
    its derivatives, RK4 or the implicit ``method``) for every horizon."""
    if delay is None:
        key = trial_key(problem, substeps, None, method=method)
        return cache_dir() / f"symilc_trial_{_library_key(key, compiler, _SWEEP_FLAGS)}.so"
    key = trial_key(problem, substeps, delay, horizon=False, method=method)
    name = "symilc_fixed_derivatives" if derivatives else "symilc_fixed"
    return cache_dir() / f"{name}_{_library_key(key, compiler, _FLAGS)}.so"


def _compiled_trial(problem, substeps: int, delay: float | None, key: str | None = None,
                    method: ImplicitStep | None = None) -> CompiledTrial | FixedTrial:
    """The trial for ``(problem, substeps, delay)`` (RK4, or the implicit ``method``) from memory, else
    from the disk cache (no graph is built), else built and compiled; on CasADi's VM when no C compiler
    is found."""
    key = key or trial_key(problem, substeps, delay, method=method)
    compiler = _compiler()
    memory_key = f"{key} {compiler}"
    trial = _TRIALS.get(memory_key)
    if trial is None:
        with _LOCK:
            trial = _TRIALS.get(memory_key) or _load_trial(problem, substeps, delay, key, compiler, method)
            _keep(memory_key, trial)
    return trial


def _keep(memory_key: str, trial) -> None:
    """``trial`` kept in memory under ``memory_key``, the oldest dropped beyond _KEPT (caller holds _LOCK)."""
    _TRIALS[memory_key] = trial
    while len(_TRIALS) > _KEPT:
        _TRIALS.popitem(last=False)


def _load_trial(problem, substeps: int, delay: float | None, key: str, compiler: str | None,
                method: ImplicitStep | None = None):
    if problem.plant.discrete:   # a recursion of N steps: CasADi's VM, no compiled build
        return CompiledTrial(_discrete_trial(problem, problem.delay if delay is None else delay, True), False)
    library = None if compiler is None else _library(problem, substeps, delay, compiler, method=method)
    if delay is None:
        if library is not None and trusted(library):
            return CompiledTrial(ca.external("symilc_trial", str(library)), True)
        function = _sweep_trial(problem, substeps, method, estimate=True)
        compiled = compile_function(function, flags=_SWEEP_FLAGS, key=key)
        return CompiledTrial(function, False) if compiled is None else CompiledTrial(compiled, True)
    return (None if compiler is None else _load_fixed(problem, substeps, delay, compiler, method=method)) or \
        CompiledTrial(_fixed_trial(problem, substeps, delay, method, estimate=True), False)


def _restore_fixed(library: Path, timepts: np.ndarray) -> FixedTrial:
    """An unpickled FixedTrial: its library loaded only when the compile cache trusts it."""
    if not trusted(library):
        raise SymilcValueError("compiled trial", f"{str(library)!r} is not a library this machine's compile cache trusts",
                               "build the law where it runs (a study's workers share the machine's compile cache)")
    return FixedTrial(library, timepts)


def _load_fixed(problem, substeps: int, delay: float, compiler: str, derivatives: bool = False,
                method: ImplicitStep | None = None) -> FixedTrial | None:
    """The compiled fixed build from the disk cache, else built; None when the compiler fails."""
    library = _library(problem, substeps, delay, compiler, derivatives, method)
    if not trusted(library):
        code = _fixed_source(problem, _fixed_parts(problem, substeps, delay, method), derivatives)
        store_text(library.with_suffix(".c"), code)  # before the library: whoever sees it can build the lanes
        if not _compile_fixed(code, library, compiler, lanes=False):
            return None
    return FixedTrial(library, problem.timepts)


def fixed_derivatives(problem, substeps: int, delay: float, method: ImplicitStep | None = None) -> FixedTrial | None:
    """The fixed build at ``delay`` (RK4, or the implicit ``method``) compiled with its tangent and adjoint
    loops (``FixedTrial.TANGENT``, ``FixedTrial.ADJOINT``), kept in memory and on disk like the trial;
    None when no C compiler is found (then differentiate ``trial_function(problem, delay)`` on CasADi's VM)."""
    compiler = _compiler()
    if compiler is None or problem.plant.discrete:
        return None
    memory_key = f"{trial_key(problem, substeps, delay, method=method)} {compiler} derivatives"
    with _LOCK:
        trial = _TRIALS.get(memory_key)
        if trial is None:
            trial = _load_fixed(problem, substeps, delay, compiler, derivatives=True, method=method)
            if trial is None:
                return None
            _keep(memory_key, trial)
    return trial


def _trial_for(problem, substeps: int, tau: float, build: str,
               method: ImplicitStep | None = None) -> tuple[CompiledTrial | FixedTrial, bool]:
    """The trial one call at delay ``tau`` runs on, and whether it is the fixed build ("auto": fixed; an
    ``exact_flow`` problem always); ``build`` checked by the caller; RK4, or the implicit ``method``."""
    if build == "sweep" and not problem.plant.discrete and not exact_flow(problem):
        return _compiled_trial(problem, substeps, None, method=method), False
    return _compiled_trial(problem, substeps, tau, method=method), True


# --- the step choice: once per problem, policy and given substeps ------------------------------------
def step_choice(problem, substeps: int | None = None, steps: StepPolicy | None = None) -> StepChoice:
    """The method (RK4, or the implicit Radau IIA step for a stiff plant) and its steps per sample
    interval of ``problem``'s trials (``symilc.stepping``).

    Chosen from the plant's Jacobians along a probe trial (the problem's u_1, x_1(0) and delay, every
    corner of the parameter box) and the probe's own error, against ``steps``; or, with ``substeps``,
    that number checked for stability. Computed once per problem object, policy and ``substeps``.

    Parameters
    ----------
    problem : Problem
    substeps : int, optional
        A number of RK4 steps per sample interval to check instead of choosing one.
    steps : StepPolicy, optional
        The tolerance, the budget and the state limit (default ``StepPolicy()``).

    Returns
    -------
    StepChoice
        The substeps, the stiffness found, the estimated error, ``ok`` and a one-line ``message``.
    """
    if steps is not None and not isinstance(steps, StepPolicy):
        raise SymilcTypeError("steps", f"is a {type(steps).__name__}", "pass a symilc.StepPolicy or None")
    if substeps is not None:
        _check_substeps(substeps)
        substeps = int(substeps)
    p = check_problem(problem)
    choices = _known(p).choices
    choice = choices.get((steps, substeps))  # the fast path: one lookup per trial
    if choice is None:
        choice = choices[(steps, substeps)] = _choose(p, StepPolicy() if steps is None else steps, substeps)
    return choice


def _parameter_corners(plant) -> list[np.ndarray]:
    """The nominal parameters and the corners of their box (each parameter at its ends, the others
    nominal, beyond four parameters)."""
    nominal = np.asarray(plant.nominal_params, dtype=float)
    bounds = [par.bounds for par in plant.parameters]
    if not bounds:
        return [nominal]
    if len(bounds) <= 4:
        grid = np.array(np.meshgrid(*bounds, indexing="ij")).reshape(len(bounds), -1).T
        return [nominal, *grid]
    corners = [nominal]
    for k, (low, high) in enumerate(bounds):
        for value in (low, high):
            corner = nominal.copy()
            corner[k] = value
            corners.append(corner)
    return corners


_PROBE_SUBSTEPS = 6   # the probe's first RK4 steps per sample (within [min_substeps, max_substeps]): the fewer, the
                      # more often its first run blows up on a stiff plant and it measures less of its modes


def _choose(p, policy: StepPolicy, given: int | None) -> StepChoice:
    """Probe trials (fixed build at the problem's delay, u_1, x_1(0), nominal parameters), the Jacobians along
    them and the probe's own error (against the grid that halves its longest step, within max_substeps); a probe
    that blew up is run again at the steps it suggests. A chosen implicit step is then held to the tolerance on
    the probe itself (``_measured_implicit``)."""
    plant, times = p.plant, p.timepts
    if plant.discrete:   # the trial is the recursion x_{i+1} = f(...) itself: there is no integrator step to choose
        return StepChoice(1, False, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, policy, True,
                          "discrete time: the trial is the plant's own recursion, no integrator step")
    corners = _parameter_corners(plant)
    if exact_flow(p):
        return _exact_choice(p, policy, given, corners)
    probe = min(max(policy.min_substeps, _PROBE_SUBSTEPS), policy.max_substeps) if given is None else given
    method = trial_method(policy) if policy.method == "implicit" else None   # the step the probe runs with
    floor = delay_floor(p.sample_time, float(p.delay_bounds[0]))
    if plant.history is None:
        history = lambda t: np.tile(p.x0, (t.size, 1))  # noqa: E731
    else:
        h_fun = ca.Function("history", [plant.t, plant.p], [plant.history])
        history = lambda t: np.array(h_fun.map(t.size)(t[None, :], plant.nominal_params)).T  # noqa: E731
    args = [a for a, _ in _inputs(p, p.u0, None, None, True, "zoh", None, None)]

    def run(substeps: int, method: ImplicitStep | None = None, decay: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        trial = _compiled_trial(p, substeps, p.delay, method=method)
        x, _, accumulated = trial.call([*args, _decay(p, decay)], *_shapes(p))
        return x, accumulated

    def states(substeps: int, method: ImplicitStep | None = None) -> np.ndarray:
        return run(substeps, method)[0]

    for _ in range(3):
        x = states(probe, method)
        back = times - p.delay
        delayed = np.empty_like(x)
        past = back < 0
        if past.any():
            delayed[past] = history(back[past])
        for j in range(plant.n):
            delayed[~past, j] = np.interp(back[~past], times, x[:, j])
        eigs, radii = jacobian_spectra(p, x, delayed, corners)
        decay = decay_rate(eigs)
        scale = 1.0
        finer, ratio = refinement(p, probe)
        if given is None and method is None and np.isfinite(x).all() and finer <= policy.max_substeps:
            modelled = mode_error(modes_of(eigs), p.sample_time, probe, p.N)
            scale = excitation(modelled, x, states(finer), ratio)
        choice = choose_step(p.sample_time, p.N, eigs, radii, times, policy, given, scale, floor)
        chosen = choice_method(choice)
        if given is not None or np.isfinite(x).all() or (choice.substeps, chosen) == (probe, method):
            break
        probe, method = choice.substeps, chosen   # the probe blew up: again with the step it suggests
    if choice.implicit and choice.ok and given is None:
        choice = _measured_implicit(p, choice, states)
    if choice.implicit:
        return choice   # no embedded estimate: the implicit step has its own Richardson check on the probe
    return _measured_rk4(p, choice, given is None, decay, lambda m: run(m, None, decay), states)


def _measured_rk4(problem, choice: StepChoice, chosen: bool, decay: float, run, states) -> StepChoice:
    """The RK4 choice with its trials' calibration (``stepping.probe_calibration``) from the probe's own error
    (Richardson from q steps and the grid that halves q's longest step, ``refinement``; q = m or, where that grid
    passes max_substeps, the largest q whose refinement fits, carried to m by RK4's h^4) and its largest
    accumulated estimate D at q. Where symilc chose m and the probe's own error at m exceeds tolerance / MARGIN
    (what the mode error missed: a fast oscillation driven through a nonlinearity, a growing mode), m grows by the
    h^4 rule (``stepping.rerun_substeps``) within max_substeps, so that the trials need no re-run; where it cannot,
    m goes back to the modes' steps or the probe's first, whichever is more (more steps that still miss the
    tolerance only cost), the message says so and the trials' own estimates flag them. ``run(q)`` gives the
    probe's (x, accumulated D) at q, ``states(q)`` its x."""
    policy, m = choice.policy, choice.substeps
    goal = policy.tolerance / MARGIN
    speed = choice.radius + choice.delayed_radius
    modes = choice
    calibration = probe_calibration(m, decay, m, math.nan, math.nan)   # the mode model alone, until measured
    for _ in range(3):
        q = min(m, policy.max_substeps - 1)   # refinement(q) > q: above this it cannot fit
        finer, ratio = refinement(problem, q)
        while q > 1 and finer > policy.max_substeps:
            q -= 1
            finer, ratio = refinement(problem, q)
        if finer > policy.max_substeps:
            break
        at_q, accumulated = run(q)
        measured = richardson(at_q, states(finer), 4, ratio)
        calibration = probe_calibration(m, decay, q, measured, float(accumulated.max()))
        error = measured * (q / m) ** 4
        need = rerun_substeps(m, error, policy)
        if not chosen or error <= goal or need > policy.max_substeps:
            if chosen and error > goal:   # out of reach: the modes' steps or the probe's first, measured there
                m = min(max(modes.substeps, _PROBE_SUBSTEPS), policy.max_substeps)
                finer, ratio = refinement(problem, m)
                if m != q and finer <= policy.max_substeps:
                    at_m, accumulated = run(m)
                    q, measured = m, richardson(at_m, states(finer), 4, ratio)
                calibration = probe_calibration(m, decay, q, measured, float(accumulated.max()))
                error = measured * (q / m) ** 4
                outcome = (": trials like it are flagged inaccurate by their own error estimate" if modes.ok else
                           "")   # a step the modes refuse runs no trial: none is flagged
                choice = dataclasses.replace(modes, substeps=m, stability=problem.sample_time / m * speed, message=(
                    f"RK4, {m} steps per sample (no step within max_substeps = {policy.max_substeps} meets the "
                    f"tolerance, and more steps only cost; the modes: {modes.message}); the probe trial's own error "
                    f"(Richardson) is {error:.2g} > {goal:g} and would need about {need} steps per sample{outcome}"))
            break
        m = need
        choice = dataclasses.replace(choice, substeps=m, stability=problem.sample_time / m * speed, message=(
            f"RK4, {m} steps per sample (chosen: the probe trial's own error at fewer steps, {error:.2g}, exceeded "
            f"{goal:g}; the modes: {choice.message})"))
    return dataclasses.replace(choice, calibration=calibration)


def _measured_implicit(problem, choice: StepChoice, states) -> StepChoice:
    """The implicit choice held to its tolerance on the probe trial itself: the probe's error at m steps
    by Richardson at order 5 (``stepping.richardson``; from m steps and the grid that halves their longest step,
    ``refinement``, or, where that passes max_substeps, the error at m/2 from m/2 and m, which bounds it without
    trusting the order) must be at most tolerance / MARGIN, else m grows by the order's rule, up to max_substeps.
    This catches what the mode error at the sample times misses (a nonlinear stiff transient between two samples,
    a Newton iteration short of converging)."""
    policy, m = choice.policy, choice.substeps
    goal = policy.tolerance / MARGIN
    speed = choice.radius + choice.delayed_radius
    at = lambda q: dataclasses.replace(choice, substeps=q, stability=problem.sample_time / q * speed)  # noqa: E731
    run = lambda q: states(q, choice_method(at(q)))  # noqa: E731

    def measured_at(q: int) -> float:
        finer, ratio = refinement(problem, q, choice_method(at(q)).levels)
        if finer <= policy.max_substeps:
            return richardson(run(q), run(finer), ORDER, ratio)
        coarse = q // 2    # the error at q/2 from q/2 and q bounds q's without trusting the order
        return richardson(run(coarse), run(q), ORDER) if coarse >= 1 else math.inf

    while True:
        measured = measured_at(m)
        if measured <= goal:
            chosen = at(m)
            why = choice.message.partition("; RK4 would need")   # the reason RK4 was not taken, when it was not
            return dataclasses.replace(chosen, error=max(choice.error, measured), message=(
                f"implicit {NAME} (order {ORDER}, L-stable), {m} steps per sample (chosen): rho(A) = {choice.radius:.4g}, "
                f"rho(A_tau) = {choice.delayed_radius:.4g}, h (rho(A) + rho(A_tau)) = {chosen.stability:.3g}, probe error "
                f"{measured:.2g} (Richardson) <= {policy.tolerance:g} / {MARGIN:g}" + why[1] + why[2]))
        if m >= policy.max_substeps:
            break
        grown = math.ceil(1.2 * m * (measured / goal) ** (1 / ORDER)) if math.isfinite(measured) else 2 * m
        m = min(policy.max_substeps, max(m + 1, grown))
    return dataclasses.replace(at(m), ok=False, error=measured, message=(
        f"the implicit {NAME} step's own error on the probe trial (Richardson) stays above tolerance / {MARGIN:g} = "
        f"{goal:.2g} up to max_substeps = {policy.max_substeps} (last {measured:.2g}"
        f"{'' if math.isfinite(measured) else ': its Newton iteration did not converge or the state overflowed'}); "
        "raise max_substeps or newton_iterations, lower the sample time, or loosen the tolerance"))


def trial_method(policy: StepPolicy, levels: int = 0) -> ImplicitStep:
    """The implicit step under ``policy`` (the ``method`` argument of the builds), its pieces graded over
    ``levels`` (0: not graded)."""
    return ImplicitStep(int(policy.newton_iterations), float(policy.newton_accuracy), int(levels))


def choice_method(choice: StepChoice) -> ImplicitStep | None:
    """The builds' ``method`` argument for a step choice: None for RK4, else the implicit step, graded
    after every cut as the choice says (``StepChoice.graded``)."""
    return trial_method(choice.policy, choice.graded) if choice.implicit else None


class _Jacobians:
    """A = d(f + w)/dx and A_tau = df/dx(t - tau) at many points: the re-check of RK4's stability region
    along the trials (``stepping.stability_along``). ``bound`` gives ||A||_inf + ||A_tau||_inf, compiled
    and mapped over chunks of ``CHUNK`` points; the Jacobians themselves (``__call__``) are needed only
    where that bound is too large, on CasADi's VM."""

    CHUNK = 512

    def __init__(self, problem, safe: float = 0.0):
        plant = problem.plant
        self.safe = safe   # a trial within this in every state entry, parameters in their box, cannot leave
        self.box = parameter_box(plant)
        A, Ad = ca.jacobian(plant.f + plant.w, plant.x), ca.jacobian(plant.f, plant.x_tau)
        inputs = [plant.t, plant.x, plant.x_tau, plant.p]
        self.jacobians = ca.Function("symilc_recheck", inputs, [ca.densify(A), ca.densify(Ad)])
        norm = ca.mmax(ca.sum2(ca.fabs(A))) + ca.mmax(ca.sum2(ca.fabs(Ad)))
        mapped = ca.Function("symilc_recheck_bound", inputs, [norm]).map(self.CHUNK)
        self.bound_function = compile_function(mapped) or mapped
        self.n, self.n_p = plant.n, len(plant.parameters)
        self._local = threading.local()

    def needed(self, x: np.ndarray, params: np.ndarray) -> bool:
        """Whether trials with states ``x`` and parameters ``params`` need the re-check: not when every
        state entry stays within ``safe`` and the parameters in their box (``stepping.safe_radius``)."""
        if not np.abs(x).max() <= self.safe:   # NaN: not inside
            return True
        return bool(params.size) and not (np.all(params >= self.box[0]) and np.all(params <= self.box[1]))

    def bound(self, t, x, xd, p) -> np.ndarray:
        """||A||_inf + ||A_tau||_inf at the points (t (M,), x (M, n), x_tau (M, n), p (M, n_p))."""
        local = self._local
        if not hasattr(local, "buffer"):
            local.buffer = self.bound_function.buffer()
            local.inputs = [np.zeros(self.CHUNK), np.zeros((self.CHUNK, self.n)), np.zeros((self.CHUNK, self.n)),
                            np.zeros((self.CHUNK, self.n_p))]
            local.output = np.zeros(self.CHUNK)
            buf, _ = local.buffer
            for i, a in enumerate(local.inputs):     # a C-ordered (CHUNK, k) is CasADi's k x CHUNK
                buf.set_arg(i, memoryview(a))
            buf.set_res(0, memoryview(local.output))
        trigger = local.buffer[1]
        M = t.size
        out = np.empty(M)
        for a in range(0, M, self.CHUNK):
            b = min(M, a + self.CHUNK)
            for buffer, values in zip(local.inputs, (t, x, xd, p)):
                buffer[:b - a] = values[a:b]
            trigger()
            out[a:b] = local.output[:b - a]
        return out

    def __call__(self, t, x, xd, p):
        """A and A_tau at the points, (M, n, n) each."""
        n, M = self.n, t.size
        A, Ad = self.jacobians.map(M)(t[None, :], x.T, xd.T, p.T)
        # column k n + j of a mapped output is point k's column j
        return tuple(np.array(J).reshape(n, n, M, order="F").transpose(2, 0, 1) for J in (A, Ad))


def _recheck_jacobians(problem, choice: StepChoice) -> _Jacobians | None:
    """What re-checks RK4's stability region along every trial, or None where no trial can leave it: the
    implicit step (A-stable), a discrete plant, a refused choice, Jacobians that depend on neither x nor
    x(t - tau) (the probe saw them at every sample time and corner of the parameter box), and Jacobians
    bounded inside the region for every state (``stepping.jacobian_bound``: interval arithmetic on f
    and w). Where they are so bounded only within a state radius (``stepping.safe_radius``), a trial
    that stays within it is not re-checked either (``_Jacobians.needed``). Decided once per problem
    object and choice."""
    entry = _known(problem)
    kept = entry.rechecks.get(id(choice))
    if kept is not None and kept[0] is choice:
        return kept[1]
    plant = problem.plant
    checker = None
    states = ca.vertcat(plant.x, plant.x_tau)
    if not (plant.discrete or choice.implicit or not choice.ok
            or not ca.depends_on(ca.vertcat(ca.vec(ca.jacobian(plant.f + plant.w, plant.x)),
                                            ca.vec(ca.jacobian(plant.f, plant.x_tau))), states)):
        h = problem.sample_time / choice.substeps
        safe = safe_radius(problem, STABLE / h, choice.policy.state_limit)
        if safe < choice.policy.state_limit:
            checker = _Jacobians(problem, safe if plant.history is None else 0.0)   # a history's values are not x
    with _LOCK:
        entry.rechecks[id(choice)] = (choice, checker)
    return checker


def _exact_choice(p, policy: StepPolicy, given: int | None, corners) -> StepChoice:
    """The StepChoice of an ``exact_flow`` problem: no integrator step (``substeps`` 1, stability 0),
    rho(A) over the parameter corners recorded."""
    plant = p.plant
    A = ca.Function("A", [plant.x, plant.x_tau, plant.p], [ca.jacobian(plant.f, ca.vertcat(plant.x, plant.x_tau))])
    zeros = np.zeros(plant.n)
    radius = 0.0
    for corner in corners:
        J = np.array(A(zeros, zeros, corner))
        radius = max(radius, float(np.abs(np.linalg.eigvals(J[:, :plant.n] + J[:, plant.n:])).max()))
    unused = "" if given is None else f"; the given {given} substeps are not used"
    message = (f"exact: the plant is linear and time-invariant (rho(A) = {radius:.4g}), so every sample interval is "
               f"its matrix exponential, no integrator step{unused}")
    return StepChoice(1, given is None, radius, 0.0, 0.0, 0.0, 1.0, 0.0, policy, True, message, method="exact")


def _rerun_choice(problem, choice: StepChoice, substeps: int) -> StepChoice:
    """``choice`` at ``substeps`` RK4 steps per sample, for trials whose own error estimate at ``choice.substeps``
    exceeded the tolerance (``TrialSimulator._accurate``), its calibration scaled to the new step
    (``TrialCalibration.at``). One object per problem, choice and substeps: what it says holds for every trial
    re-run there, whichever ran first."""
    key = ("rerun", choice.policy, choice.substeps, substeps)
    choices = _known(problem).choices
    if key not in choices:
        speed = choice.radius + choice.delayed_radius
        probe = choice.probe or choice   # a re-run of a re-run names the probe's choice once, not nested
        message = (f"RK4, {substeps} steps per sample (re-run: the trial's own error estimate at {choice.substeps} "
                   f"steps exceeded the tolerance {choice.policy.tolerance:g}; along the probe: {probe.message})")
        choices[key] = dataclasses.replace(choice, substeps=substeps, stability=problem.sample_time / substeps * speed,
                                           message=message, calibration=choice.calibration.at(substeps), probe=probe)
    return choices[key]


_ZEROS: dict[tuple, np.ndarray] = {}
_FLAG = {False: np.zeros(1), True: np.ones(1)}  # the trial's 0/1 inputs (disturbances, linear hold)
for _flag in _FLAG.values():
    _flag.flags.writeable = False


def _nominal(p) -> np.ndarray:
    """The plant's nominal parameters, read-only, once per problem."""
    entry = _known(p)
    if entry.nominal is None:
        nominal = np.array(p.plant.nominal_params, dtype=float)
        nominal.flags.writeable = False
        entry.nominal = nominal
    return entry.nominal


def _known_forcing(p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``p.known_forcing`` and ``p.known_ramp``, read-only, computed once per problem."""
    entry = _known(p)
    if entry.forcing is None:
        forcing = tuple(np.ascontiguousarray(a, dtype=float) for a in (*p.known_forcing, p.known_ramp))
        for a in forcing:
            a.flags.writeable = False
        entry.forcing = forcing
    return entry.forcing


def _zeros(shape: tuple) -> np.ndarray:
    """A read-only array of zeros (the default input and noises), one per shape."""
    if shape not in _ZEROS:
        z = np.zeros(shape)
        z.flags.writeable = False
        _ZEROS[shape] = z
    return _ZEROS[shape]


# --- the public calls --------------------------------------------------------------------------------------
def _samples(value, default, field: str, shape: tuple, fix: str, lead: tuple = ()) -> tuple[np.ndarray, bool]:
    """``value`` as a contiguous float array of ``shape`` (shared) or ``lead + shape`` (per trial).

    ``fix`` is formatted with ``shape`` (the expected one) only when there is an error."""
    if value is None:
        return default, False
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value
    else:
        arr = as_floats(value, field, fix.format(shape=lead + shape))
    if arr.shape == shape:
        per_trial = False
    elif lead and arr.shape == lead + shape:
        per_trial = True
    else:
        raise SymilcValueError(field, f"has shape {arr.shape}", fix.format(shape=lead + shape))
    if not np.isfinite(arr).all():
        raise SymilcValueError(field, "has non-finite entries", "give finite numbers")
    return (arr if arr.flags.c_contiguous else np.ascontiguousarray(arr)), per_trial


def input_hold(hold, stacklevel: int = 2) -> str:
    """``hold``, how the input u goes between samples, checked: one of ``HOLDS``; "linear", the old name of "foh",
    is taken with a DeprecationWarning (``stacklevel`` as for ``warnings.warn``, counted from the caller)."""
    if isinstance(hold, str) and hold in _OLD_HOLDS:
        new = _OLD_HOLDS[hold]
        warnings.warn(f"hold={hold!r} is deprecated and is removed in 0.4.0: use hold={new!r} (the same straight line "
                      "between samples)", DeprecationWarning, stacklevel=stacklevel + 1)
        return new
    if not isinstance(hold, str) or hold not in HOLDS:
        raise SymilcValueError("hold", f"is {hold!r}",
                               "use 'zoh' (u held between samples) or 'foh' (the straight line between samples)")
    return hold


def _inputs(p, u, x0, params, disturbances, hold, state_noise, output_noise, lead=()):
    """The trial's inputs as (array, per trial) pairs, checked (``lead``: the batch's leading axis)."""
    plant, n_s = p.plant, p.N + 1
    given_state, given_output = state_noise, output_noise
    hold = input_hold(hold, stacklevel=5)   # the user's call: simulate -> run -> _common -> here
    u = _samples(u, _zeros((n_s, plant.m)), "u", (n_s, plant.m), "give one row per sample time: {shape}", lead)
    x0 = _samples(x0, None if x0 is not None else np.ascontiguousarray(p.x0, dtype=float), "x0", (plant.n,),
                  "give the initial states, shape {shape}", lead)
    params = _samples(params, None if params is not None else _nominal(p), "params",
                      (len(plant.parameters),), "give the parameter values, shape {shape}", lead)
    state_noise = _samples(state_noise, _zeros((n_s, plant.n)), "state_noise", (n_s, plant.n),
                           "give samples of shape {shape}", lead)
    output_noise = _samples(output_noise, _zeros((n_s, plant.r)), "output_noise", (n_s, plant.r),
                            "give samples of shape {shape}", lead)
    ramp = (_zeros((n_s, plant.n)), False)
    if plant.known_count:   # the known inputs: E r_i held over the interval like w_i, F r_i added to y_i, the ramp
        *levels, slope = _known_forcing(p)
        state_noise, output_noise = ((forcing if given is None else noise + forcing, per_trial)
                                     for given, (noise, per_trial), forcing
                                     in zip((given_state, given_output), (state_noise, output_noise), levels,
                                            strict=True))
        ramp = (slope, False)
    flags = [(_FLAG[bool(disturbances)], False), (_FLAG[hold == "foh"], False)]
    return [u, x0, params, *flags, state_noise, output_noise, ramp]


class TrialSimulator:
    """The trials of one problem (cheap: the compiled functions live in a cache keyed by ``trial_key``,
    the step choice in one keyed by the problem).

    Inputs of the trial Functions: see the module docstring; every call is a fresh, stateless trial.
    ``substeps`` None: symilc chooses them (``step_choice``) against ``steps``; a number: that many,
    checked for stability. A step that cannot be trusted makes every trial a failure that says why,
    without running it.
    """

    def __init__(self, problem, substeps: int | None = None, steps: StepPolicy | None = None):
        self.problem = check_problem(problem)
        self._use(step_choice(self.problem, substeps, steps))
        self.jacobians = _recheck_jacobians(self.problem, self.choice)

    def _use(self, choice: StepChoice) -> None:
        self.choice = choice
        self.substeps = choice.substeps
        self.method = choice_method(choice)
        self.state_limit = choice.policy.state_limit
        self.calibration = choice.calibration
        self.decay = _decay(self.problem, 0.0 if choice.calibration is None else choice.calibration.decay)

    def _at(self, substeps: int) -> TrialSimulator:
        """The same trials re-run at ``substeps`` RK4 steps per sample, because a trial's own error estimate at this
        simulator's exceeded the tolerance (``_rerun_choice``). Not re-checked for stability: more steps than the
        checked run keep every state inside the region that one stayed in."""
        again = object.__new__(TrialSimulator)
        again.problem = self.problem
        again._use(_rerun_choice(self.problem, self.choice, substeps))
        again.jacobians = None
        return again

    @property
    def compiled(self) -> bool:
        """Whether the sweep build (an ``exact_flow`` problem's one build) runs as compiled C (False: the CasADi VM)."""
        return _trial_for(self.problem, self.substeps, self.problem.delay, "sweep", self.method)[0].compiled

    def _common(self, u, x0, params, disturbances, hold, state_noise, output_noise, lead=()):
        return _inputs(self.problem, u, x0, params, disturbances, hold, state_noise, output_noise, lead)

    def run(self, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
            state_noise=None, output_noise=None, build: str = "auto") -> SimulationResult:
        """One trial (see ``simulate``)."""
        p = self.problem
        tau = p.delay if delay is None else p.check_delay(delay)
        args = [a for a, _ in self._common(u, x0, params, disturbances, hold, state_noise, output_noise)]
        if build not in BUILDS:
            raise SymilcValueError("build", f"is {build!r}", f"use one of {', '.join(BUILDS)}")
        if not self.choice.ok:
            return self._refused(args[0], tau)
        return self._single(args, tau, build)

    def _single(self, args: list, tau: float, build: str) -> SimulationResult:
        """One trial from checked inputs (``_inputs``), re-checked and judged by its error estimate (``_accurate``)."""
        p = self.problem
        params = args[2]
        trial, fixed = _trial_for(p, self.substeps, tau, build, self.method)
        x, y, accumulated = trial.call([*args, self.decay] if fixed else [*args[:2], np.array([tau]), *args[2:], self.decay],
                                       *_shapes(p))
        result = _result(p, x, y, args[0], tau, None, self.choice, self.state_limit,
                         None if self.calibration is None else self.calibration.error(float(accumulated.max())))
        if self.jacobians is not None and result.success and self.jacobians.needed(result.x, params):
            result = self._rechecked([result], params[None, :])[0]
        if result.error_estimate is None or not result.success or result.error_estimate <= self.choice.policy.tolerance:
            return result
        return self._accurate([result], accumulated[None], lambda again, rows: [again._single(args, tau, build)])[0]

    def _accurate(self, results: list[SimulationResult], accumulated: np.ndarray, again) -> list[SimulationResult]:
        """``results`` with every trial whose error estimate exceeds the tolerance re-run at the substeps its
        estimate asks for (``stepping.rerun_substeps`` on the rungs m 2^k, within max_substeps, when symilc chose the step),
        else failed naming the estimate, where it passed the tolerance and what to do (``_inaccurate``).
        ``accumulated`` (K, N+1): the trials' accumulated estimates; ``again(simulator, rows)`` runs the trials
        ``rows`` on another simulator and returns their results."""
        c = self.choice
        if not c.estimated:
            return results
        tolerance = c.policy.tolerance
        rows = [k for k, r in enumerate(results) if r.success and not r.error_estimate <= tolerance]
        out = list(results)
        needs: dict[int, list[int]] = {}   # each trial at its own substeps: a trial's result never depends on its batch
        for k in rows:
            needs.setdefault(rerun_substeps(c.substeps, results[k].error_estimate, c.policy, RERUN_RUNG), []).append(k)
        for m, group in sorted(needs.items()):
            if c.chosen and m <= c.policy.max_substeps:
                for k, result in zip(group, again(self._at(m), group), strict=True):
                    out[k] = result
            else:   # the message advises the steps the estimate asks for, not the re-run's rung above them
                for k in group:
                    need = rerun_substeps(c.substeps, results[k].error_estimate, c.policy, None)
                    out[k] = self._inaccurate(results[k], accumulated[k], need)
        return out

    def _inaccurate(self, result: SimulationResult, accumulated: np.ndarray, need: int) -> SimulationResult:
        """The trial's own error estimate exceeds the tolerance (it would need ``need`` steps per sample): a failure
        where symilc chose the step; where the caller gave the substeps (an override: a model's discretisation
        matched to a peer's, a quick look) the trial stands, flagged and saying so."""
        c = self.choice
        policy = c.policy
        t = error_time(c.calibration, accumulated, result.timepts, policy.tolerance)
        where = (f"from t = {t:.4g} on" if t is not None else
                 f"throughout (the probe trial's own error beyond the mode model, {c.calibration.unseen:.2g}, which it "
                 "carries)")
        budget = (f"about {need} steps per sample, more than max_substeps = {policy.max_substeps}"
                  if need > policy.max_substeps else f"about {need} steps per sample")
        how = "chosen" if c.chosen else "given"
        message = (f"trial inaccurate: its error estimate {result.error_estimate:.2g} (relative to 1 + |x|) exceeds "
                   f"the tolerance {policy.tolerance:g} {where}, with {c.substeps} RK4 steps per sample ({how}); it "
                   f"needs {budget}: give more substeps (substeps={need}, --substeps {need}), the implicit step "
                   "(method 'implicit', --method implicit) or a smoother input")
        if not c.chosen:   # the caller's own steps: kept, and the trial says what they cost in accuracy
            message = f"{result.message}; {message}"
        return dataclasses.replace(result, success=result.success and not c.chosen, message=message, inaccurate=True)

    def _rechecked(self, results: list[SimulationResult], params: np.ndarray) -> list[SimulationResult]:
        """``results`` with every trial that left RK4's stability region refused (``stepping.stability_along``)."""
        out = list(results)
        for tau in {r.delay for r in results}:
            rows = [k for k, r in enumerate(results) if r.delay == tau and r.success]
            if not rows:
                continue
            states = np.stack([results[k].x for k in rows])
            first = stability_along(self.problem, self.choice, states, params[rows] if len(params) > 1 else
                                    np.repeat(params, len(rows), axis=0), tau, self.jacobians)
            for k, i in zip(rows, first):
                if i >= 0:
                    out[k] = self._left_region(results[k], int(i))
        return out

    def _left_region(self, result: SimulationResult, i: int) -> SimulationResult:
        """The trial refused: its state left RK4's stability region at sample ``i``."""
        c = self.choice
        t = result.timepts[i]
        need = "" if c.policy.method == "rk4" else "; the implicit step (method 'implicit') has no such bound"
        message = (f"trial refused at t = {t:.4g}: the trajectory left RK4's stability region there (h (rho(A) + "
                   f"rho(A_tau)) > {STABLE} at x({t:.4g}) = {_fmt_vec(result.x[i])}, with {c.substeps} steps per "
                   f"sample chosen along the probe trial); give more substeps{need}")
        nan = np.full_like(result.x, np.nan), np.full_like(result.y, np.nan)
        return SimulationResult(result.timepts, *nan, result.u, result.delay, False, message, c)

    def _refused(self, u, tau: float) -> SimulationResult:
        """The trial not run: its step cannot be trusted (``self.choice.message`` says why)."""
        p = self.problem
        nan = np.full((p.N + 1, p.plant.n), np.nan), np.full((p.N + 1, p.plant.r), np.nan)
        return SimulationResult(_timepts(p), *nan, np.array(u), float(tau), False,
                                f"trial not run: {self.choice.message}", self.choice)

    def run_batch(self, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
                  state_noise=None, output_noise=None, build: str = "auto", simd: bool = True) -> list[SimulationResult]:
        """K trials in one batched call; every argument is per trial (leading axis K) or shared."""
        p = self.problem
        plant = p.plant
        u = as_floats(u, "u", f"give K trials of input samples: shape (K, {p.N + 1}, {plant.m})")
        if u.ndim != 3:
            raise SymilcValueError("u", f"has shape {u.shape}", f"give K trials: shape (K, {p.N + 1}, {plant.m})")
        K = u.shape[0]
        inputs = self._common(u, x0, params, disturbances, hold, state_noise, output_noise, (K,))
        if delay is None:
            taus = np.full(K, p.delay)
        else:
            taus = as_floats(delay, "delay", "give one true delay per trial")
            if taus.shape not in ((), (K,)):
                raise SymilcValueError("delay", f"has shape {taus.shape}", f"give one true delay per trial: shape ({K},)")
            taus = np.broadcast_to(taus, (K,))
        distinct = np.unique(taus)
        for tau in distinct:  # the problem's own check, once per distinct delay
            p.check_delay(float(tau))
        if build not in BUILDS:
            raise SymilcValueError("build", f"is {build!r}", f"use one of {', '.join(BUILDS)}")
        args, per_trial = [a for a, _ in inputs], [f for _, f in inputs]
        if not self.choice.ok:
            return [self._refused(args[0][k] if per_trial[0] else args[0], taus[k]) for k in range(K)]
        return self._batch(args, per_trial, taus, build, simd)

    def _batch(self, args: list, per_trial: list, taus: np.ndarray, build: str, simd: bool) -> list[SimulationResult]:
        """K trials from checked inputs (``_inputs``; K blocks where ``per_trial``), re-checked and judged by their
        error estimates (``_accurate``)."""
        p = self.problem
        plant = p.plant
        K = taus.size
        distinct = np.unique(taus)
        x_all = np.empty((K, p.N + 1, plant.n))
        y_all = np.empty((K, p.N + 1, plant.r))
        sums = np.empty((K, p.N + 1))
        exact = exact_flow(p)   # the trial does not depend on tau: one build for every delay
        if exact or build == "fixed" or plant.discrete or (build == "auto" and distinct.size <= _BATCH_DELAYS):
            groups = ([(distinct[0], slice(None))] if exact or distinct.size == 1
                      else [(tau, np.flatnonzero(taus == tau)) for tau in distinct])
            for tau, rows in groups:  # one fixed build per delay
                whole = isinstance(rows, slice)
                part = [a if whole or not f else a[rows] for a, f in zip(args, per_trial)]
                count = K if whole else rows.size
                outs = (x_all, y_all, sums) if whole else tuple(np.empty((count, *a.shape[1:]))
                                                                 for a in (x_all, y_all, sums))
                _compiled_trial(p, self.substeps, float(tau), method=self.method).call_batch(
                    count, [*(np.ascontiguousarray(a) for a in part), self.decay], [*per_trial, False], outs, simd)
                if not whole:
                    x_all[rows], y_all[rows], sums[rows] = outs
        else:
            delays = np.ascontiguousarray(taus, dtype=float).reshape(K, 1)
            _compiled_trial(p, self.substeps, None, method=self.method).call_batch(
                K, [*args[:2], delays, *args[2:], self.decay], [*per_trial[:2], True, *per_trial[2:], False],
                (x_all, y_all, sums), simd)
        estimates = None if self.calibration is None else trial_errors(self.calibration, sums)
        results = _results(p, x_all, y_all, args[0], per_trial[0], taus, self.choice, self.state_limit, estimates)
        if self.jacobians is not None and self.jacobians.needed(x_all, args[2]):
            results = self._rechecked(results, args[2] if per_trial[2] else args[2][None, :])
        if estimates is None or not (estimates > self.choice.policy.tolerance).any():
            return results

        def again(simulator: TrialSimulator, rows: list[int]) -> list[SimulationResult]:
            picked = [a[rows] if per else a for a, per in zip(args, per_trial)]
            return simulator._batch(picked, per_trial, taus[rows], build, simd)

        return self._accurate(results, sums, again)


def _bound(p, limit: float) -> tuple[np.ndarray, float | None]:
    """The state bound a trial must stay within: the plant's, and ``limit`` on every entry (read-only), and its one
    value when every entry has the same (else None); once per problem and limit."""
    bounds = _known(p).bounds
    if limit not in bounds:
        declared = p.plant.state_bound
        bound = np.full(p.plant.n, float(limit)) if declared is None else np.minimum(declared, limit)
        bound.flags.writeable = False
        bounds[limit] = bound, (float(bound[0]) if (bound == bound[0]).all() else None)
    return bounds[limit]


def _results(p, x_all, y_all, u, u_per_trial: bool, taus, choice: StepChoice, limit: float,
             estimates: np.ndarray | None) -> list[SimulationResult]:
    """SimulationResults of a batch (``estimates``: the trials' error estimates, or None); the check for divergence
    is vectorized over the trials (a NaN makes a trial's max or min NaN, which fails the comparison), the inputs
    copied once for all."""
    bound, top = _bound(p, limit)
    if top is not None:   # one bound for every entry: the extremes of each trial's block decide
        flat = x_all.reshape(x_all.shape[0], -1)
        ok = (flat.max(axis=1) <= top) & (flat.min(axis=1) >= -top)
    else:
        ok = (np.abs(x_all) <= bound).all(axis=(1, 2))   # a NaN compares False, without a warning
    timepts = _timepts(p)
    inputs = np.array(u)   # the results' own copy (views into it)
    make = SimulationResult
    errors = [None] * x_all.shape[0] if estimates is None else estimates.tolist()
    return [make(timepts, x_all[k], y_all[k], inputs[k] if u_per_trial else inputs, float(taus[k]), True,
                 "trial completed", choice, errors[k]) if ok[k]
            else _result(p, x_all[k], y_all[k], inputs[k] if u_per_trial else inputs, float(taus[k]), False, choice,
                         limit, errors[k])
            for k in range(x_all.shape[0])]


_TIMEPTS: dict[tuple, np.ndarray] = {}


_DECAYS: dict[tuple, np.ndarray] = {}


def _decay(p, rate: float) -> np.ndarray:
    """The trial's ``decay`` input: e^(-rate dT), the factor on the accumulated D per sample (``symilc.stepping``);
    read-only, one array per (rate, dT)."""
    key = (float(rate), float(p.sample_time))
    if key not in _DECAYS:
        decay = np.array([math.exp(-key[0] * key[1])])
        decay.flags.writeable = False
        _DECAYS[key] = decay
    return _DECAYS[key]


def _shapes(p) -> tuple[tuple, tuple, tuple]:
    """The C-ordered shapes of a trial's outputs: x (N+1, n), y (N+1, r), the accumulated error estimate (N+1,)."""
    return (p.N + 1, p.plant.n), (p.N + 1, p.plant.r), (p.N + 1,)


def _timepts(p) -> np.ndarray:
    """``p.timepts``, computed once per (N, T)."""
    key = (p.N, p.horizon)
    if key not in _TIMEPTS:
        timepts = p.timepts
        timepts.flags.writeable = False
        _TIMEPTS[key] = timepts
    return _TIMEPTS[key]


def _within(x: np.ndarray, bound: np.ndarray, top: float | None) -> bool:
    """Every entry of x finite and within ``bound`` (per state); with one bound ``top`` for all, the largest |x|
    decides (a NaN makes it NaN, which fails)."""
    if top is not None:
        return bool(np.abs(x).max() <= top)
    return bool((np.abs(x) <= bound).all())   # a NaN compares False, without a warning


def _result(p, x, y, u, delay, ok: bool | None, choice: StepChoice, limit: float,
            estimate: float | None = None) -> SimulationResult:
    """The SimulationResult of one trial (``estimate``: its error estimate, or None); ``ok`` None: check it here.
    A trial stops where its state turns non-finite or leaves the plant's state bound or ``limit``."""
    timepts = _timepts(p)
    bound, top = _bound(p, limit)
    if ok is None:
        ok = _within(x, bound, top)
    if ok:
        return SimulationResult(timepts, x, y, np.array(u), delay, True, "trial completed", choice, estimate)
    bad = ~np.all(np.isfinite(x), axis=1)
    bad |= np.any(np.abs(np.where(np.isfinite(x), x, np.inf)) > bound, axis=1)
    i = int(np.argmax(bad))
    state = x[i]
    if not np.all(np.isfinite(state)):
        what = f"the state turned non-finite ({_fmt_vec(state)})"
        if choice.implicit:   # ``implicit.radau_step`` sets an unconverged step's state to +inf
            what += (f"; the implicit step's Newton iteration did not converge within {choice.policy.newton_iterations} "
                     "iterations there, or the state overflowed: raise newton_iterations or the substeps")
    else:
        j = int(np.argmax(np.abs(state) / bound))
        declared = p.plant.state_bound is not None and p.plant.state_bound[j] <= limit
        name = "the state bound" if declared else "the state limit (StepPolicy.state_limit)"
        what = f"|x_{j + 1}| = {abs(state[j]):.4g} crossed {name} {bound[j]:.4g}"
    x, y = x.copy(), y.copy()
    x[i:] = np.nan
    y[i:] = np.nan
    last = f"; last good state x({timepts[i - 1]:.4g}) = {_fmt_vec(x[i - 1])}" if i > 0 else ""
    return SimulationResult(timepts, x, y, np.array(u), delay, False,
                            f"trial diverged at t = {timepts[i]:.4g}: {what}{last}", choice, estimate)


def _fmt_vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{a:.4g}" for a in v) + "]"


def simulate(problem, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
             state_noise=None, output_noise=None, substeps: int | None = None, build: str = "auto",
             steps: StepPolicy | None = None) -> SimulationResult:
    """One trial of ``problem`` with input samples ``u`` (N+1, m); see the module docstring.

    Parameters
    ----------
    problem : Problem
        The plant and task.
    u : array_like or None
        (N+1, m) input samples u_i, held between samples; None means u_i = 0 at every sample.
    x0 : array_like, optional
        The initial state (default ``problem.x0``).
    delay : float, optional
        The true tau within the delay bounds (default the problem's).
    disturbances : bool
        Add the plant's w and v (default True).
    params : array_like, optional
        The plant parameters (default nominal).
    hold : str
        How u goes between samples: "zoh" (default) held, "foh" the straight line from u_i to u_{i+1} (the words
        of ``Plant.known_input``; "linear", the old name of "foh", is deprecated).
    state_noise, output_noise : array_like, optional
        (N+1, n) added to x' (held per sample) and (N+1, r) added to y.
    substeps : int, optional
        RK4 steps per sample interval (before the cuts at k tau mod dT); default: chosen from the
        plant's stiffness against ``steps`` (``step_choice``). A number given is checked for stability.
    build : str
        "auto" (see the module docstring), "fixed" (the delay compiled in) or "sweep" (the delay an input).
    steps : StepPolicy, optional
        The accuracy the chosen step must meet, its budget and the state limit (default ``StepPolicy()``).

    Returns
    -------
    SimulationResult
        x and y at the sample times, ``success`` and ``message`` (a trial that leaves the state bound
        or ``steps.state_limit`` or turns non-finite stops there; a trial whose step cannot be trusted
        is not run), ``steps`` (the StepChoice). Non-numeric arguments raise a SymilcTypeError naming
        them, wrong shapes or values a SymilcValueError, before the trial runs.
    """
    return _simulator(problem, substeps, steps).run(u, x0, delay, disturbances, params, hold, state_noise,
                                                    output_noise, build)


def simulate_batch(problem, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
                   state_noise=None, output_noise=None, substeps: int | None = None, build: str = "auto",
                   steps: StepPolicy | None = None) -> list[SimulationResult]:
    """K trials in one batched call.

    With up to 8 distinct delays ("auto") or ``build="fixed"`` the fixed build runs (one per distinct
    delay) in SIMD lanes on every core; otherwise the sweep build in CasADi's threaded map.

    Parameters
    ----------
    problem : Problem
        The plant and task.
    u : array_like
        (K, N+1, m) input samples, one row block per trial.
    x0, delay, params, state_noise, output_noise : optional
        As for ``simulate``, per trial ((K, n), (K,), (K, n_p), (K, N+1, .)) or shared when given once.
    disturbances, hold, substeps, build, steps
        As for ``simulate``.

    Returns
    -------
    list of SimulationResult
        One result per trial, in order.
    """
    return simulator(problem, substeps, steps).run_batch(u, x0, delay, disturbances, params, hold, state_noise,
                                                         output_noise, build)


def simulate_jacobian(problem, u, x0=None, delay=None, disturbances: bool = True, params=None, hold: str = "zoh",
                      step: float = 1e-5, substeps: int | None = None, build: str = "auto",
                      steps: StepPolicy | None = None) -> tuple[np.ndarray, np.ndarray]:
    """dy/du and dy/dx0 of one trial at the sample times, by central differences in one batched call.

    Parameters
    ----------
    problem, u, x0, delay, disturbances, params, hold, substeps
        As for ``simulate``: the trial to linearize around.
    step : float
        The relative difference step (scaled by max(1, |entry|)).

    Returns
    -------
    (J_u, J_x0) with J_u[i, :, j, :] = d y_i / d u_j, shape (N+1, r, N+1, m), and
    J_x0 shape (N+1, r, n). The step is ``step`` scaled by max(1, |entry|); the error is
    O(step^2) (about 1e-10 relative) -- checked against CasADi forward AD in the tests. Batched
    differences beat compiled AD here: the derivative of the unrolled trial takes minutes to compile.
    ``build``, ``steps`` as in ``simulate_batch``; the batch runs in the SIMD lanes only from
    ``_JACOBIAN_LANES_FROM`` trial-samples on (in C on every core below: the same results).
    """
    p = check_problem(problem)
    n, m, n_samples = p.plant.n, p.plant.m, p.N + 1
    u = p.input_samples(u)
    x0 = p.x0 if x0 is None else as_vector(x0, "x0", n)
    size = n_samples * m + n
    base = np.concatenate([u.reshape(-1), x0])
    h = step * np.maximum(1.0, np.abs(base))
    shifted = np.concatenate([base + np.diag(h), base - np.diag(h)])  # (2 size, size)
    runs = simulator(p, substeps, steps).run_batch(
        shifted[:, :n_samples * m].reshape(-1, n_samples, m), x0=shifted[:, n_samples * m:], delay=delay,
        disturbances=disturbances, params=params, hold=hold, build=build,
        simd=shifted.shape[0] * n_samples >= _JACOBIAN_LANES_FROM)   # the same bits either way
    failed = [r for r in runs if not r.success]
    if failed:
        raise SymilcValueError("u", f"a perturbed trial failed ({failed[0].message})",
                               "linearize along a trajectory that stays finite and within the state bound")
    y = np.stack([r.y for r in runs])                     # (2 size, N+1, r)
    J = (y[:size] - y[size:]) / (2 * h)[:, None, None]    # (size, N+1, r)
    J_u = J[:n_samples * m].reshape(n_samples, m, n_samples, p.plant.r).transpose(2, 3, 0, 1)
    J_x0 = J[n_samples * m:].transpose(1, 2, 0)
    return J_u, J_x0


def simulator(problem, substeps: int | None = None, steps: StepPolicy | None = None) -> TrialSimulator:
    """The trials of ``problem`` (compiled on first use, kept in a cache keyed by ``trial_key``)."""
    return TrialSimulator(problem, substeps, steps)


def _simulator(problem, substeps, steps) -> TrialSimulator:
    """The TrialSimulator of ``simulate``'s calls, one per problem object, ``substeps`` and ``steps`` (its calls are
    stateless trials: sharing it changes no result, and it saves building one per trial)."""
    if not (isinstance(problem, Problem) and (substeps is None or type(substeps) is int)
            and (steps is None or type(steps) is StepPolicy)):
        return simulator(problem, substeps, steps)   # the checks say what is wrong (or coerce it) every time
    key = (substeps, steps)
    known = _known(problem)
    hit = known.simulators.get(key)
    if hit is None:
        hit = known.simulators[key] = simulator(problem, substeps, steps)
    return hit
