"""How many RK4 steps a sample interval needs: the plant's stiffness along a trajectory against a
stated accuracy.

The trial integrates with the classical RK4 method; on a mode x' = mu x its step h multiplies the
state by R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, z = mu h, where the exact flow multiplies by e^z.
So for every eigenvalue mu of the state Jacobian A = d(f + w)/dx at the points of a trajectory,
the error of that mode at unit amplitude, seen at the sample times t_i = i dT with m steps per
sample, is

    E(mu, m) = max_i |R(mu dT / m)^(m i) - e^(mu i dT)|

This is exactly the error of a stiff decaying transient (an initial state off the slow manifold, a
jump of the input or of the history) and it also catches a step outside RK4's stability region
(|R| > 1 on a decaying mode grows without bound). Only the modes that do not grow (Re mu <= 0)
count, here and in rho(A) below: stiffness is about those, and a growing mode (the paper's
unstable example, a finite-time escape) is the plant's own divergence, whose relative error RK4
keeps at about h^4 mu^5 / 120 per unit time at the step the other modes need. The delayed Jacobian
A_tau = df/dx(t - tau) adds to how fast the state can move: the step also keeps
h (rho(A) + rho(A_tau)) within ``STABLE`` = 2.5, inside RK4's stability boundary (2.785 on the
negative real axis, 2.83 on the imaginary one).

E assumes every mode excited at the scale of the state; a trajectory that excites its fast modes
less has a smaller error. So E is scaled by ``excitation``: the error of the probe trajectory itself,
measured by Richardson (the probe at m steps against the probe on the grid that halves its longest step,
|x_m - x_fine| / (1 - r^4), r the ratio of the two longest steps, relative where |x| > 1), over E at m; at
most 1, and 1 when the probe is not finite.

``choose_substeps`` picks the smallest m in [min_substeps, max_substeps] whose step keeps
h (rho(A) + rho(A_tau)) <= STABLE and excitation E <= tolerance / MARGIN (the rest of the tolerance
is left for what E leaves out); when none does, the choice is not ``ok`` and says why.

The implicit step (``symilc.implicit``, Radau IIA of order 5, L-stable) has the same mode error E with
its own stability function R(z) in place of RK4's, and no stability bound: every decaying mode stays
decaying. ``choose_step`` takes it when RK4 would need more than ``max_substeps`` (policy method
"auto"), or always (method "implicit"); its steps are at most tau1 long (``implicit.delay_floor``),
so that the delayed state is read from finished steps, and it counts E at excitation 1 (the probe's
Richardson estimate is RK4's).

Along every trial, ``stability_along`` re-checks RK4's bound h (rho(A) + rho(A_tau)) <= STABLE at the
states the trial visited (the probe only saw its own): a trial that left the region is refused with
the time where it did.

Every RK4 trial also estimates its own error, from what its steps compute anyway. Step j from x with
stages k1 .. k4 gives x_new = x + h/6 (k1 + 2 k2 + 2 k3 + k4), and the next step's first stage
k5 = f(t + h, x_new) (FSAL: the derivative the Hermite nodes store). The weights
(1/6, 1/3, 1/3, 0, 1/6) on (k1, k2, k3, k4, k5) satisfy the order conditions up to order 3
(sum b = 1, sum b c = 1/2, sum b c^2 = 1/3, sum b a c = 1/6) but not sum b a c^2 = 1/12 (they give
7/72): an embedded order-3 companion x3 = x + h/6 (k1 + 2 k2 + 2 k3 + k5). So

    est_j = h/6 max_c |k4_c - k5_c| / (1 + |x_c|)  = |x_new - x3| (relative)

(``embedded_estimate``, x_c at the sample interval's start: no division per step) is the companion's
local error, O(h^4). On a mode x' = mu x, z = mu h, it is
|z^4/72 (1 - z/2)| |x|, while RK4's own local error is |e^z - R(z)| = |z^5/120 + ...| |x|: RK4's error
per step is about (72 est_j)^(5/4) / 120 = C_MODE est_j^(5/4), C_MODE = 72^(5/4)/120 = 1.75. Per
sample interval i the trial sums s_i = sum_j est_j and q_i = sum_j est_j^2 over its steps, and
(s_i^3 q_i)^(1/4) bounds sum_j est_j^(5/4) (Jensen), with equality for equal steps and for one
dominant step, at a multiply-add per step.
A local error is then carried to the later samples by the flow, which damps it at the slowest decay
rate lambda of the Jacobian's modes along the probe (0 when a mode does not decay): every est_j is
weighted by e^(-lambda (t_{i+1} - its step's end)) to the interval's end, and the trial accumulates

    D_{i+1} = e^(-lambda dT) D_i + (s_i^3 q_i)^(1/4),      D_0 = 0,

in its compiled loop; its modelled error at sample i is C_MODE D_i (D, like RK4's error, falls like
h^4). What the embedded pair cannot see -- the quadrature error of forcing that depends on t alone
(for x' = g(t), k4 = k5), the Hermite interpolation of x(t - tau), the delayed coupling's effect on
the decay -- the probe trial measures: its Richardson error e_p at the trials' substeps and its own
largest D_p. The part of e_p that the mode model does not explain, u_p = max(0, e_p - C_MODE D_p),
is either of the kind D sees but larger than the model says (then it scales with D: c_p D_i,
c_p = e_p / D_p), or of the kind D does not see (then a trial of the same plant carries it as it
is). The estimate takes the larger:

    error_i = max(C_MODE D_i + u_p, c_p D_i),

relative to 1 + |x| (the probe's where |x| > 1, ``richardson``). ``trial_errors`` gives its largest
value over a trial; a trial whose estimate exceeds the policy's tolerance is re-run at the substeps
the estimate asks for (``rerun_substeps``: RK4's error falls like h^4, towards tolerance / MARGIN, on the rungs m 2^k),
or fails saying its estimate, where it passed the tolerance and what to do.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from symilc import implicit
from symilc.errors import SymilcValueError

STABLE = 2.5  # |h| (rho(A) + rho(A_tau)) at most this: inside RK4's stability region with a margin
_TINY = 1e-300   # the floor under the interval's (s^3 q) in ``interval_estimate`` (its fourth root, 1e-75, taken off)
C_MODE = 72 ** 1.25 / 120   # RK4's local error per step over est_j^(5/4) on a mode x' = mu x (module docstring)
METHODS = ("auto", "rk4", "implicit")
RERUN_RUNG = 2.0  # a re-run's steps: m 2^k. Each build compiles in time proportional to its steps, as long as
                  # thousands of trials take to run, and a trial whose error grows run by run (a diverging learning
                  # run) would climb every finer rung, one build each
MARGIN = 2.0  # a chosen step keeps E <= tolerance / MARGIN: the rest is left for what E leaves out (the
              # delayed term's forcing, the Hermite interpolation of x(t - tau), input jumps)


@dataclass(frozen=True)
class StepPolicy:
    """What the step choice must meet, and its budget.

    Parameters
    ----------
    tolerance : float
        The error allowed on every mode of the Jacobian along the probe trajectory (unit amplitude,
        at the sample times; the modes that decay or oscillate).
    min_substeps, max_substeps : int
        RK4 steps per sample interval (before the cuts at k tau mod dT) searched over: by default from
        1, so that the tolerance alone decides (a larger minimum buys accuracy the tolerance does not ask
        for); the maximum bounds the compiled trial's size (its compile time grows about linearly: some
        seconds at 128).
    state_limit : float
        A state entry beyond this (in absolute value) stops the trial as diverged, also when the
        plant declares no state bound. The default lies past any physical state, so that a
        divergence can still be measured far out, and stops a trial long before overflow.
    method : str
        "auto" (RK4, or the implicit Radau IIA step when RK4 would need more than ``max_substeps``),
        "rk4" (explicit only: a plant too stiff for it fails with a message) or "implicit" (always
        Radau IIA, ``symilc.implicit``).
    newton_iterations : int
        Simplified Newton steps per implicit step (at least 2: the last one measures convergence,
        which must reach ``tolerance`` / 100 relative to 1 + |x|, or the trial stops there).
    """

    tolerance: float = 1e-8
    min_substeps: int = 1
    max_substeps: int = 128
    state_limit: float = 1e50
    method: str = "auto"
    newton_iterations: int = 4

    def __post_init__(self):
        if not (isinstance(self.tolerance, (int, float)) and 0 < self.tolerance < 1):
            raise SymilcValueError("tolerance", f"is {self.tolerance!r}", "give a number in (0, 1), e.g. 1e-8")
        for name in ("min_substeps", "max_substeps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise SymilcValueError(name, f"is {value!r}", "give a positive whole number of RK4 steps")
        if self.max_substeps < self.min_substeps:
            raise SymilcValueError("max_substeps", f"is {self.max_substeps} < min_substeps {self.min_substeps}",
                                   "give max_substeps >= min_substeps")
        if not (isinstance(self.state_limit, (int, float)) and self.state_limit > 0):
            raise SymilcValueError("state_limit", f"is {self.state_limit!r}", "give a positive number, e.g. 1e50")
        if self.method not in METHODS:
            raise SymilcValueError("method", f"is {self.method!r}", f"use one of {', '.join(METHODS)}")
        iterations = self.newton_iterations
        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 2:
            raise SymilcValueError("newton_iterations", f"is {iterations!r}",
                                   "give a whole number >= 2 (the last Newton step measures convergence)")

    @property
    def newton_accuracy(self) -> float:
        """The last Newton increment an implicit step may leave, relative to 1 + |x|."""
        return self.tolerance / 100


@dataclass(frozen=True)
class StepChoice:
    """The integrator steps of a trial and why: recorded in every SimulationResult.

    Attributes
    ----------
    substeps : the steps per sample interval used (before the cuts at k tau mod dT)
    chosen : True when symilc chose them, False when the caller gave them (then only checked)
    radius, delayed_radius : the largest rho(A) and rho(A_tau) found along the probe trajectory
    stiff_time : the time of the probe where rho(A) is largest
    stability : h (rho(A) + rho(A_tau)) with h = dT / substeps; at most STABLE for a stable RK4 step (the
        stiffness per step; any value for the implicit step)
    excitation : the factor on E measured on the probe (module docstring)
    error : the largest mode error E times the excitation at these substeps
    policy : the StepPolicy it was chosen (or checked) against
    ok : the step is stable and (for a chosen step) E <= tolerance / 2 (``MARGIN``)
    message : one line saying so, or what to change
    method : "rk4" (explicit), "implicit" (Radau IIA, ``symilc.implicit``) or "exact" (the exact sampled
        flow of a linear time-invariant plant, ``simulation.exact_flow``)
    graded : the implicit step's graded levels after every cut (``implicit.graded_levels``; 0 for RK4)
    calibration : what turns a trial's accumulated estimate into its error estimate (``TrialCalibration``);
        None where the trial has no estimate (the implicit step, the exact flow, discrete time)
    probe : for the choice of a re-run (``simulation``'s trials re-run at more steps), the probe's choice it
        started from; None for the probe's own
    """

    substeps: int
    chosen: bool
    radius: float
    delayed_radius: float
    stiff_time: float
    stability: float
    excitation: float
    error: float
    policy: StepPolicy
    ok: bool
    message: str
    method: str = "rk4"
    graded: int = 0
    calibration: TrialCalibration | None = None
    probe: StepChoice | None = None

    @property
    def estimated(self) -> bool:
        """Whether the trials carry their own error estimate (RK4)."""
        return self.calibration is not None

    @property
    def implicit(self) -> bool:
        """Whether the trial takes the implicit Radau IIA step."""
        return self.method == "implicit"


def jacobian_spectra(problem, states: np.ndarray, delayed: np.ndarray, params: list[np.ndarray]):
    """Eigenvalues of A = d(f + w)/dx and spectral radii of A_tau = df/dx(t - tau) at the sample
    times, for every parameter vector in ``params``.

    Returns (eigenvalues (P, N+1, n) complex, delayed radii (P, N+1)), NaN where a state is not
    finite; the eigenvalues of growing modes (Re > 0) are NaN too (module docstring).
    """
    plant = problem.plant
    jac = ca.Function("symilc_jacobians", [plant.t, plant.x, plant.x_tau, plant.p],
                      [ca.jacobian(plant.f + plant.w, plant.x), ca.jacobian(plant.f, plant.x_tau)])
    times = problem.timepts
    n, count = plant.n, times.size
    finite = np.isfinite(states).all(axis=1) & np.isfinite(delayed).all(axis=1)
    safe_x, safe_d = np.where(finite[:, None], states, 0.0), np.where(finite[:, None], delayed, 0.0)
    mapped = jac.map(count)
    eigs, radii = [], []
    for p in params:
        A, Ad = mapped(times[None, :], safe_x.T, safe_d.T, np.asarray(p, dtype=float).reshape(-1, 1))
        # the map stacks the count Jacobians side by side, n x (count n): column k n + j is A_k's column j
        A = np.array(A).reshape(n, n, count, order="F").transpose(2, 0, 1)   # (N+1, n, n)
        Ad = np.array(Ad).reshape(n, n, count, order="F").transpose(2, 0, 1)
        with np.errstate(invalid="ignore", over="ignore"):
            ev = np.linalg.eigvals(np.where(np.isfinite(A), A, 0.0))
            rd = np.abs(np.linalg.eigvals(np.where(np.isfinite(Ad), Ad, 0.0))).max(axis=1)
        ev[ev.real > 0] = np.nan
        ev[~finite] = np.nan
        rd[~finite] = np.nan
        eigs.append(ev)
        radii.append(rd)
    return np.array(eigs), np.array(radii)


def rk4_factor(z: np.ndarray) -> np.ndarray:
    """RK4's R(z): one step's factor on a mode x' = mu x, z = mu h."""
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


FACTORS = {"rk4": rk4_factor, "implicit": implicit.stability_function}


def mode_error(mu: np.ndarray, sample_time: float, substeps: int, samples: int, method: str = "rk4") -> float:
    """The largest E(mu, m) over the modes ``mu`` (module docstring) at m = ``substeps``, over ``samples``
    samples, for the step ``method`` ("rk4" or "implicit")."""
    mu = np.asarray(mu, dtype=complex).ravel()
    mu = mu[np.isfinite(mu)]
    if mu.size == 0:
        return 0.0
    z = mu * sample_time / substeps
    i = np.arange(1, samples + 1)[:, None]
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        R = FACTORS[method](z) ** substeps          # one sample interval
        err = np.abs(R ** i - np.exp(mu * sample_time * i))
    err = np.where(np.isfinite(err), err, np.inf)
    return float(err.max())


def excitation(modes_error: float, x_m: np.ndarray, x_2m: np.ndarray, ratio: float = 0.5) -> float:
    """The probe's measured error over the modelled one ``modes_error`` at m steps (module
    docstring), ``x_2m`` on the grid whose longest step is ``ratio`` times m's: in [0, 1]; 1 when a probe is not
    finite, stays at its initial state, or nothing is modelled."""
    if modes_error <= 0 or not (np.isfinite(x_m).all() and np.isfinite(x_2m).all()):
        return 1.0
    if np.abs(x_2m - x_2m[0]).max() <= 1e-12 * max(1.0, np.abs(x_2m[0]).max()):
        return 1.0  # a probe that stays put says nothing about the modes
    return min(1.0, richardson(x_m, x_2m, 4, ratio) / modes_error)


def richardson(x_m: np.ndarray, x_2m: np.ndarray, order: int, ratio: float = 0.5) -> float:
    """The error of a trial at m steps from the same trial on a grid whose longest step is ``ratio`` times
    as long (2m steps: 1/2), for a method of ``order``: max |x_m - x_2m| / (1 - ratio^order), relative where
    |x| > 1; inf when either is not finite."""
    if not (np.isfinite(x_m).all() and np.isfinite(x_2m).all()):
        return math.inf
    return float((np.abs(x_m - x_2m) / np.maximum(1.0, np.abs(x_2m))).max()) / (1 - ratio**order)


def modes_of(eigs: np.ndarray) -> np.ndarray:
    """The eigenvalues that decide the error: finite, rounded to 4 digits, each once."""
    mu = eigs[np.isfinite(eigs)]
    if mu.size == 0:
        return mu
    scale = np.maximum(np.abs(mu), 1e-300)
    digits = np.round(mu.real / scale, 4) * scale + 1j * np.round(mu.imag / scale, 4) * scale
    return np.unique(digits)


def choose_substeps(sample_time: float, samples: int, eigs: np.ndarray, delayed_radii: np.ndarray,
                    times: np.ndarray, policy: StepPolicy, given: int | None = None,
                    scale: float = 1.0, method: str = "rk4", floor: int = 1) -> StepChoice:
    """The steps per sample for the modes ``eigs`` (P, N+1, n) and delayed radii (P, N+1) found
    along a trajectory at ``times``, the mode error scaled by ``scale`` (``excitation``); ``given``
    checks a caller's number instead of choosing one. ``method`` "rk4" keeps inside RK4's stability
    region; "implicit" (Radau IIA, no stability bound) takes at least ``floor`` steps (the delay bound)."""
    modes = modes_of(eigs)
    radius_t = np.where(np.isfinite(eigs), np.abs(eigs), 0.0).max(axis=(0, 2))   # per sample time
    radius = float(radius_t.max())
    stiff_time = float(times[int(np.argmax(radius_t))])
    delayed = float(np.where(np.isfinite(delayed_radii), delayed_radii, 0.0).max())
    speed = radius + delayed
    explicit = method == "rk4"
    name = "RK4" if explicit else f"implicit {implicit.NAME} (order {implicit.ORDER}, L-stable)"

    def judged(m: int) -> tuple[float, float]:
        return sample_time / m * speed, scale * mode_error(modes, sample_time, m, samples, method)

    def made(m: int, chosen: bool, ok: bool, message: str) -> StepChoice:
        stability, error = judged(m)
        graded = 0 if explicit else implicit.graded_levels(stability)
        return StepChoice(m, chosen, radius, delayed, stiff_time, stability, scale, error, policy, ok, message, method,
                          graded)

    if given is not None:
        m = int(given)
        stability, error = judged(m)
        if not explicit:
            ok = m >= floor
            message = (f"{name}, {m} steps per sample (given): rho(A) = {radius:.4g}, mode error {error:.2g}" if ok else
                       f"{name} with {m} steps per sample (given) has steps longer than the shortest delay: give at "
                       f"least {floor} substeps")
            return made(m, False, ok, message)
        ok = stability <= STABLE
        if ok:
            message = (f"RK4, {m} steps per sample (given): h (rho(A) + rho(A_tau)) = {stability:.3g}, "
                       f"mode error {error:.2g}")
        else:
            message = (f"RK4 with {m} steps per sample (given) is outside its stability region: "
                       f"h (rho(A) + rho(A_tau)) = {stability:.3g} > {STABLE} (rho(A) = {radius:.4g} at "
                       f"t = {stiff_time:.4g}); give at least {math.ceil(sample_time * speed / STABLE)} substeps, "
                       "choose the implicit step (method 'implicit') or leave the choice to symilc")
        return made(m, False, ok, message)

    need = math.ceil(sample_time * speed / STABLE - 1e-12) if explicit else floor
    need = max(policy.min_substeps, need)
    low, found, m = need, None, need
    goal = policy.tolerance / MARGIN
    while m <= policy.max_substeps:          # double until the goal is met, then bisect
        if judged(m)[1] <= goal:
            found = m
            break
        if m == policy.max_substeps:
            break
        low, m = m + 1, min(2 * m, policy.max_substeps)
    if found is not None:
        high = found
        while low < high:
            mid = (low + high) // 2
            if judged(mid)[1] <= goal:
                high = mid
            else:
                low = mid + 1
        stability, error = judged(high)
        message = (f"{name}, {high} steps per sample (chosen): rho(A) = {radius:.4g}, rho(A_tau) = {delayed:.4g}, "
                   f"h (rho(A) + rho(A_tau)) = {stability:.3g}, mode error {error:.2g} <= {policy.tolerance:g} / {MARGIN:g}")
        return made(high, True, True, message)

    m = policy.max_substeps
    stability, error = judged(m)
    if explicit:
        message = (f"the plant is too stiff for explicit RK4 at dT = {sample_time:g}: rho(A) = {radius:.4g} at "
                   f"t = {stiff_time:.4g}, and {m} steps per sample (max_substeps) give a mode error {error:.2g} > "
                   f"tolerance / {MARGIN:g} = {goal:.2g}; lower the sample time, raise max_substeps, loosen the "
                   "tolerance, or choose the implicit step (method 'implicit' or 'auto')")
    elif need > policy.max_substeps:
        message = (f"{name} needs steps no longer than the shortest delay, {need} per sample at dT = {sample_time:g}, "
                   f"more than max_substeps = {policy.max_substeps}; raise max_substeps or lower the sample time")
    else:
        message = (f"{name} with {m} steps per sample (max_substeps) gives a mode error {error:.2g} > tolerance / "
                   f"{MARGIN:g} = {goal:.2g} (rho(A) = {radius:.4g} at t = {stiff_time:.4g}); lower the sample time, "
                   "raise max_substeps or loosen the tolerance")
    return made(m, True, False, message)


def choose_step(sample_time: float, samples: int, eigs: np.ndarray, delayed_radii: np.ndarray,
                times: np.ndarray, policy: StepPolicy, given: int | None = None, scale: float = 1.0,
                floor: int = 1) -> StepChoice:
    """The method and its steps per sample (module docstring): RK4 when it meets the policy within
    ``max_substeps``, else (policy method "auto", no ``given`` substeps) the implicit step; the
    policy's method "rk4" or "implicit" forces one. ``floor``: the implicit step's fewest steps."""
    if policy.method == "implicit":
        return choose_substeps(sample_time, samples, eigs, delayed_radii, times, policy, given, 1.0, "implicit", floor)
    explicit = choose_substeps(sample_time, samples, eigs, delayed_radii, times, policy, given, scale)
    if explicit.ok or policy.method == "rk4" or given is not None:
        return explicit
    stiff = choose_substeps(sample_time, samples, eigs, delayed_radii, times, policy, None, 1.0, "implicit", floor)
    why = (f"; RK4 would need more than {policy.max_substeps} steps per sample (h (rho(A) + rho(A_tau)) = "
           f"{explicit.stability:.3g} at {explicit.substeps}, mode error {explicit.error:.2g})")
    return dataclasses.replace(stiff, message=stiff.message + why)


def relative_scale(x):
    """1 / (1 + |x_c|) per component of the state ``x`` at a sample interval's start: what makes the interval's
    ``embedded_estimate`` relative (a division per component and interval, none per step)."""
    return 1 / (1 + ca.fabs(x))


def embedded_estimate(weight, k4, k5, scale):
    """One RK4 step's error estimate est_j = h/6 max_c |k4_c - k5_c| / (1 + |x_c|) (module docstring), times its
    damping, as a CasADi expression: ``weight`` = h/6 times the damping weight w_j, ``k4`` the step's last stage,
    ``k5`` f at its end state, ``scale`` the interval's ``relative_scale``."""
    return weight * ca.mmax(ca.fabs(k4 - k5) * scale)


def interval_estimate(steps: list):
    """What a sample interval adds to the trial's accumulated D, from its steps' (weighted) ``embedded_estimate``
    ``steps``: (s^3 q)^(1/4) with s = sum_j est_j and q = sum_j est_j^2, which bounds sum_j est_j^(5/4) (Jensen:
    sum est est^(1/4) <= s (q / s)^(1/4)) and equals it for equal steps and for one dominant step (a multiply-add
    per step, two square roots per interval, no pow), through a floor that keeps its derivative finite where it is 0
    (and 0 for no steps: the implicit step)."""
    if not steps:
        return ca.SX(0)
    total, squares = steps[0], steps[0] * steps[0]
    for step in steps[1:]:
        total, squares = total + step, squares + step * step
    # fmax: a zero estimate (a step with nothing to estimate) must not give the fourth root's infinite slope to
    # the derivatives of a trial (CasADi's reverse mode multiplies it by the zero seed: NaN in every adjoint); the
    # floor's own root is taken off again, so that a zero estimate stays exactly 0
    return ca.sqrt(ca.sqrt(ca.fmax(total * total * total * squares, _TINY))) - _TINY ** 0.25


def decay_rate(eigs: np.ndarray) -> float:
    """lambda of the module docstring: the slowest decay -Re mu of the modes ``eigs`` along the probe (growing
    ones NaN, ``jacobian_spectra``), 0 when any mode does not decay or none is known."""
    finite = eigs[np.isfinite(eigs)]
    if finite.size == 0 or finite.size < eigs.size and np.isnan(eigs).any():
        return 0.0
    return max(0.0, float(-finite.real.max()))


@dataclass(frozen=True)
class TrialCalibration:
    """What turns a trial's accumulated D into its error estimate (module docstring), at one step.

    Attributes
    ----------
    substeps : the RK4 steps per sample it holds for
    decay : lambda, the slowest decay rate of the modes along the probe (0: none)
    unseen : u_p, the part of the probe's Richardson error that the mode model does not explain, at these
        substeps (0 when not measured)
    probe_ratio : c_p = e_p / max D_p (0 when not measured)
    """

    substeps: int
    decay: float
    unseen: float = 0.0
    probe_ratio: float = 0.0

    def error(self, accumulated: float) -> float:
        """``errors`` of one largest D, in plain floats (one trial's estimate, without numpy's call costs)."""
        return max(C_MODE * accumulated + self.unseen, self.probe_ratio * accumulated)

    def errors(self, accumulated: np.ndarray) -> np.ndarray:
        """error_i = max(C_MODE D_i + u_p, c_p D_i) for ``accumulated`` D (any shape)."""
        with np.errstate(invalid="ignore", over="ignore"):
            return np.maximum(C_MODE * accumulated + self.unseen, self.probe_ratio * accumulated)

    def at(self, substeps: int) -> TrialCalibration:
        """The same calibration at ``substeps``: u_p falls like h^4 (RK4's error), c_p stays (D falls like h^4)."""
        return TrialCalibration(substeps, self.decay, self.unseen * (self.substeps / substeps) ** 4, self.probe_ratio)


def probe_calibration(substeps: int, decay: float, probe_substeps: int, probe_error: float,
                      probe_accumulated: float) -> TrialCalibration:
    """The calibration at ``substeps`` from the probe's Richardson error and its largest D at ``probe_substeps``;
    without a finite measurement only the mode model (e_p = c_p = 0)."""
    if not (math.isfinite(probe_error) and math.isfinite(probe_accumulated)):
        return TrialCalibration(substeps, decay)
    ratio = probe_error / probe_accumulated if probe_accumulated > 0 else 0.0
    unseen = max(0.0, probe_error - C_MODE * probe_accumulated)
    return TrialCalibration(probe_substeps, decay, unseen, ratio).at(substeps)


def trial_errors(calibration: TrialCalibration, accumulated: np.ndarray) -> np.ndarray:
    """The estimated largest error of every trial (module docstring) from its accumulated D, ``accumulated``
    (K, N+1); NaN where a trial is not finite."""
    return calibration.errors(accumulated.max(axis=1))


def error_time(calibration: TrialCalibration, accumulated: np.ndarray, times: np.ndarray,
               tolerance: float) -> float | None:
    """The first sample time where one trial's own part of its estimate, max(C_MODE D_i, c_p D_i),
    passes ``tolerance``; None when it never does (then the probe's unseen error u_p, which every trial carries,
    is what exceeds it)."""
    with np.errstate(invalid="ignore", over="ignore"):
        own = max(C_MODE, calibration.probe_ratio) * accumulated
    above = np.flatnonzero(~(own <= tolerance))
    return float(times[above[0]]) if above.size else None


def rerun_substeps(substeps: int, error: float, policy: StepPolicy, rung: float | None = 2 ** 0.5) -> int:
    """The RK4 steps per sample for a trial whose estimated error at ``substeps`` is ``error``: RK4's error
    falls like h^4, so m (error / (tolerance / MARGIN))^(1/4), rounded up to m rung^k (few distinct builds to
    compile; the step choice's fine rungs, ``RERUN_RUNG`` for a re-run; None: to the next integer, the number a
    message advises) or to max_substeps; more than ``policy.max_substeps`` when the budget cannot meet it (an
    error not finite: twice max_substeps)."""
    if not math.isfinite(error):
        return 2 * policy.max_substeps
    need = substeps * max(1.0, error / (policy.tolerance / MARGIN)) ** 0.25
    if need > policy.max_substeps or rung is None:
        return math.ceil(need - 1e-9)
    k = max(1, math.ceil(math.log(need / substeps) / math.log(rung) - 1e-9))
    return min(policy.max_substeps, math.ceil(substeps * rung ** k - 1e-9))


def stability_along(problem, choice: StepChoice, states: np.ndarray, params: np.ndarray, delay: float,
                    jacobians) -> np.ndarray:
    """Where RK4's step left its stability region along trials: per trial, the first sample time i
    (or -1) where h (rho(A) + rho(A_tau)) > STABLE at the trial's own state, h = dT / substeps.

    ``states`` (K, N+1, n) are the trials' states, ``params`` (K, n_p) their parameters; the delayed
    state is the linear interpolant of the samples at t_i - tau (the history before 0). ``jacobians``
    maps (t (M,), x (M, n), x_tau (M, n), p (M, n_p)) to the stacked A and A_tau, (M, n, n) each, and
    its ``bound`` to ||A||_inf + ||A_tau||_inf (M,). The cheap bound first (the norms bound the radii),
    the eigenvalues (decaying modes, as in ``jacobian_spectra``) only where it exceeds STABLE; samples
    that are not finite are skipped (the divergence check names them)."""
    K, count, n = states.shape
    dT = problem.sample_time
    h = dT / choice.substeps
    lag = int(math.floor(delay / dT + 1e-9))
    frac = max(0.0, delay / dT - lag)          # t_i - tau lies frac dT before sample i - lag
    start = min(count, lag + (frac > 1e-9))     # the first sample whose t_i - tau >= 0
    delayed = np.empty_like(states)
    if start:
        delayed[:, :start] = _history(problem, problem.timepts[:start] - delay, states[:, 0])
    if start < count:
        delayed[:, start:] = states[:, start - lag:count - lag]
        if frac > 1e-9:
            delayed[:, start:] += frac * (states[:, start - lag - 1:count - lag - 1] - delayed[:, start:])
    t = np.tile(problem.timepts, K)
    x, xd = states.reshape(-1, n), delayed.reshape(-1, n)
    p = np.repeat(params, count, axis=0)
    finite = np.isfinite(x).all(axis=1) & np.isfinite(xd).all(axis=1)
    if not finite.all():
        x, xd = np.where(finite[:, None], x, 0.0), np.where(finite[:, None], xd, 0.0)
    suspect = np.flatnonzero(finite & ~(h * jacobians.bound(t, x, xd, p) <= STABLE))
    if suspect.size:
        A, Ad = jacobians(t[suspect], x[suspect], xd[suspect], p[suspect])
        ev = np.linalg.eigvals(np.where(np.isfinite(A), A, 0.0))
        decaying = np.where(ev.real <= 0, np.abs(ev), 0.0).max(axis=1)
        rd = np.abs(np.linalg.eigvals(np.where(np.isfinite(Ad), Ad, 0.0))).max(axis=1)
        suspect = suspect[h * (decaying + rd) > STABLE]
    first = np.full(K, -1)
    for index in suspect[::-1]:       # the earliest per trial
        first[index // count] = index % count
    return first


def _history(problem, t: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """The history at the times ``t`` < 0 for trials starting at ``x0`` (K, n): (K, len(t), n)."""
    plant = problem.plant
    if plant.history is None:
        return x0[:, None, :]
    h_fun = ca.Function("history", [plant.t, plant.p], [plant.history])
    return np.array(h_fun.map(t.size)(t[None, :], plant.nominal_params)).T[None]


def _interval_mul(a, b):
    products = [x * y if x != 0 and y != 0 else 0.0 for x in a for y in b]   # 0 times an unbounded end is 0
    return min(products), max(products)


def _monotone(fn):
    return lambda a: (float(fn(a[0])), float(fn(a[1])))


_UNBOUNDED = (-math.inf, math.inf)
_INTERVAL_OPS = {
    ca.OP_ASSIGN: lambda a: a,
    ca.OP_ADD: lambda a, b: (a[0] + b[0], a[1] + b[1]),
    ca.OP_SUB: lambda a, b: (a[0] - b[1], a[1] - b[0]),
    ca.OP_MUL: _interval_mul,
    ca.OP_DIV: lambda a, b: _interval_mul(a, (1 / b[1], 1 / b[0])) if b[0] > 0 or b[1] < 0 else _UNBOUNDED,
    ca.OP_INV: lambda a: (1 / a[1], 1 / a[0]) if a[0] > 0 or a[1] < 0 else _UNBOUNDED,
    ca.OP_NEG: lambda a: (-a[1], -a[0]),
    ca.OP_TWICE: lambda a: (2 * a[0], 2 * a[1]),
    ca.OP_SQ: lambda a: ((min(a[0] ** 2, a[1] ** 2) if a[0] * a[1] > 0 else 0.0), max(a[0] ** 2, a[1] ** 2)),
    ca.OP_FABS: lambda a: ((min(abs(a[0]), abs(a[1])) if a[0] * a[1] > 0 else 0.0), max(abs(a[0]), abs(a[1]))),
    ca.OP_SIN: lambda a: (-1.0, 1.0),
    ca.OP_COS: lambda a: (-1.0, 1.0),
    ca.OP_TANH: _monotone(math.tanh),
    ca.OP_ATAN: _monotone(math.atan),
    ca.OP_ERF: _monotone(math.erf),
    ca.OP_EXP: _monotone(lambda v: math.exp(min(v, 700.0)) if v < 700 else math.inf),
    ca.OP_SQRT: lambda a: (math.sqrt(max(a[0], 0.0)), math.sqrt(max(a[1], 0.0))),
    ca.OP_FMIN: lambda a, b: (min(a[0], b[0]), min(a[1], b[1])),
    ca.OP_FMAX: lambda a, b: (max(a[0], b[0]), max(a[1], b[1])),
}


def interval_bounds(function: ca.Function, boxes: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Bounds (lower, upper) of every output entry of the SX ``function`` over its inputs in the boxes
    ``boxes`` (one (lower, upper) pair per input), by interval arithmetic over its instructions; an
    operation without a rule here is unbounded (a safe answer, never a wrong one). Returns one array
    (n_out_entries, 2) per output (column-major entries)."""
    work: dict[int, tuple[float, float]] = {}
    outs = [np.tile([-math.inf, math.inf], (function.nnz_out(k), 1)) for k in range(function.n_out())]
    for k in range(function.n_instructions()):
        op, ins, res = function.instruction_id(k), function.instruction_input(k), function.instruction_output(k)
        if op == ca.OP_CONST:
            value = float(function.instruction_constant(k))
            work[res[0]] = (value, value)
        elif op == ca.OP_INPUT:
            low, high = boxes[ins[0]]
            work[res[0]] = (float(low[ins[1]]), float(high[ins[1]]))
        elif op == ca.OP_OUTPUT:
            outs[res[0]][res[1]] = work[ins[0]]
        else:
            rule = _INTERVAL_OPS.get(op)
            args = [work[i] for i in ins if i >= 0][:2] if rule is not None else []
            try:
                value = rule(*args) if rule is not None else _UNBOUNDED
            except (OverflowError, ZeroDivisionError, TypeError):
                value = _UNBOUNDED
            work[res[0]] = tuple(math.nan if v != v else v for v in value)
            if any(v != v for v in value):   # inf - inf: unbounded
                work[res[0]] = _UNBOUNDED
    return outs


def parameter_box(plant) -> tuple[np.ndarray, np.ndarray]:
    """The parameters' box (lower, upper), widened to hold the nominal values."""
    params = [par.bounds for par in plant.parameters]
    nominal = np.asarray(plant.nominal_params, dtype=float).reshape(-1)
    if not params:
        return nominal, nominal
    return (np.array([min(b[0], v) for b, v in zip(params, nominal)]),
            np.array([max(b[1], v) for b, v in zip(params, nominal)]))


def jacobian_bound(problem, state_bound: float, function: ca.Function | None = None) -> float:
    """An upper bound of ||A||_inf + ||A_tau||_inf over every t in [0, T], every state and delayed state
    within ``state_bound`` (per entry; the plant's own bound where it declares a smaller one) and every
    parameter in its box (``parameter_box``): it bounds rho(A) + rho(A_tau) along any trial that stays
    there. inf where the interval arithmetic of ``interval_bounds`` cannot bound an entry. ``function``:
    the Jacobians' Function from an earlier call (``bound_function``)."""
    plant = problem.plant
    n = plant.n
    limit = np.full(n, float(state_bound)) if plant.state_bound is None else np.minimum(plant.state_bound, state_bound)
    jac = bound_function(plant) if function is None else function
    boxes = [(np.zeros(1), np.full(1, float(problem.horizon))), (-limit, limit), (-limit, limit), parameter_box(plant)]
    total = 0.0
    for entries in interval_bounds(jac, boxes):
        size = np.abs(entries).max(axis=1).reshape(n, n, order="F")   # column-major entries
        total += float(size.sum(axis=1).max())
    return total


def bound_function(plant) -> ca.Function:
    """(t, x, x_tau, p) -> (A, A_tau), dense: what ``jacobian_bound`` bounds."""
    return ca.Function("symilc_bound", [plant.t, plant.x, plant.x_tau, plant.p],
                       [ca.densify(ca.jacobian(plant.f + plant.w, plant.x)), ca.densify(ca.jacobian(plant.f, plant.x_tau))])


def safe_radius(problem, speed: float, state_limit: float, steps: int = 40) -> float:
    """The largest R <= ``state_limit`` (to within a few percent) with ``jacobian_bound(problem, R)`` <=
    ``speed``: every trial whose states stay within R in every entry (and parameters in their box) keeps
    rho(A) + rho(A_tau) <= speed. 0 when no R > 1e-6 does. Bisection in log(R); the bound grows with R."""
    function = bound_function(problem.plant)
    if jacobian_bound(problem, state_limit, function) <= speed:
        return float(state_limit)
    low, high = math.log(1e-6), math.log(state_limit)
    if not jacobian_bound(problem, math.exp(low), function) <= speed:
        return 0.0
    for _ in range(steps):
        mid = (low + high) / 2
        low, high = (mid, high) if jacobian_bound(problem, math.exp(mid), function) <= speed else (low, mid)
    return math.exp(low)
