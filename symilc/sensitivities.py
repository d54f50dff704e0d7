"""Lifted sensitivities of one trial: products with the Jacobian of the sampled output, through the compiled trial.

A trial maps the input samples and the initial state to the measured outputs at the sample times,

    y = Y(u, x(0); tau, p),     u (N+1, m),  x(0) (n,),  y (N+1, r),

and its lifted Jacobian is J = [J_u, J_x0] = [dY/du, dY/dx(0)] at a point (u, x(0)). Here

    jvp:  dy = J_u du + J_x0 dx0                       (forward mode)
    vjp:  (du, dx0) = (J_u^T dy, J_x0^T dy)            (reverse mode)

both of the fixed build of ``symilc.simulation`` at the trial's delay (the build ``simulate`` runs for
one delay: RK4 on the balanced grid with the delay nodes, Hermite lookups), so they are exact
derivatives of that discretised trial, not of the continuous system. Compiled, they are the fixed
build's C loop run with CasADi's forward and reverse mode of its small pieces (one sample interval,
the history, one sample's output; ``symilc.simulation.fixed_derivatives``): the tangent runs forward
through the intervals with a tangent ring of the last intervals' segments; the adjoint runs a primal
pass storing every x_i and every interval's segments (O(N) memory) and then backwards through the
intervals, accumulating the adjoints of the segments in a ring. So a product costs a few trials and
memory O(N), at every N; K directions run batched (SIMD lanes, chunks over every core). Without a C
compiler (or ``compile=False``) CasADi's forward and reverse mode of the whole fixed trial on its VM
(for small N). ``dense()`` forms J only by batched products (the cheaper side: N+1 r adjoint or
(N+1) m + n tangent directions); for large N use the products and never form J.

Layout: arrays are sample-major, as everywhere in symilc: ``du[..., i, j]`` is the j-th input at t_i.
Flattened (``dense``, ``operator``) they are row-major over (sample, channel), the layout of
``symilc.lifted.compose_trial_map``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.sparse.linalg import LinearOperator

from symilc.errors import SymilcValueError
from symilc.implicit import ImplicitStep
from symilc.problem import as_floats, as_vector, check_problem
from symilc.simulation import FixedTrial, choice_method, fixed_derivatives, input_hold, simulate, step_choice, trial_function

CHUNK = 64  # directions per call on CasADi's VM: bounds the memory of one call at K (N+1) (n + m + r) numbers
SIMD_DIRECTIONS = 16  # from this many directions on, the compiled products run in SIMD lanes


class TrialDerivatives:
    """jvp and vjp of one problem's fixed trial at one delay (built once, shared by every linearization there).

    ``point`` is (u (N+1, m), x0 (n,), p (n_p,), disturbances (1,), linear_hold (1,)); directions carry a
    leading axis K: jvp(point, du (K, N+1, m), dx0 (K, n)) -> dy (K, N+1, r); vjp(point, dy (K, N+1, r))
    -> (du (K, N+1, m), dx0 (K, n)).
    """

    def __init__(self, problem, delay: float, substeps: int | None = None, compile: bool = True,
                 method: ImplicitStep | None = None):
        plant = problem.plant
        choice = step_choice(problem, substeps)  # None: the steps (and method) simulate chooses
        substeps = choice.substeps
        method = choice_method(choice) if method is None else method
        self._built_from = (problem, float(delay), int(substeps), bool(compile), method)
        self._shape = (problem.N + 1, plant.n, plant.m, plant.r)
        self.library = fixed_derivatives(problem, substeps, delay, method) if compile else None
        self.compiled = self.library is not None
        self._maps: dict[tuple[str, int], ca.Function] = {}
        known = (*problem.known_forcing, problem.known_ramp)   # the known inputs' (E r_i, F r_i, ramp_i)
        if self.compiled:   # the point's known inputs ride on the noise and ramp inputs, as in simulate
            self._noise = [np.ascontiguousarray(a) for a in known]
            return
        n, m, r, count = plant.n, plant.m, plant.r, problem.N + 1
        trial = trial_function(problem, delay, substeps, method)
        U, X0, P = ca.MX.sym("u", m, count), ca.MX.sym("x0", n), ca.MX.sym("p", len(plant.parameters))
        DIST, LIN = ca.MX.sym("disturbances"), ca.MX.sym("linear_hold")
        dU, dX0, dY = ca.MX.sym("du", m, count), ca.MX.sym("dx0", n), ca.MX.sym("dy", r, count)
        _, y = trial(U, X0, P, DIST, LIN, *(ca.DM(a.T) for a in known))
        z, dz = ca.vertcat(ca.vec(U), X0), ca.vertcat(ca.vec(dU), dX0)
        point = [U, X0, P, DIST, LIN]
        adj = ca.jtimes(y, z, dY, True)
        self._vm = {"jvp": ca.Function("symilc_jvp", [*point, dU, dX0], [ca.jtimes(y, z, dz)]),
                    "vjp": ca.Function("symilc_vjp", [*point, dY], [ca.reshape(adj[:m * count], m, count),
                                                                     adj[m * count:]])}

    def __reduce__(self):
        """Pickled as the call that builds it: the compiled library is this process's, a worker loads its own."""
        return trial_derivatives, self._built_from

    def _mapped(self, which: str, K: int) -> ca.Function:
        """The VM's ``which`` ("jvp" or "vjp") over K directions at once (threaded); shared inputs broadcast."""
        key = (which, K)
        if key not in self._maps:
            fn = self._vm[which]
            self._maps[key] = fn if K == 1 else fn.map(K, "thread", max(1, os.cpu_count() or 1))
        return self._maps[key]

    def jvp(self, point, du: np.ndarray, dx0: np.ndarray) -> np.ndarray:
        count, n, m, r = self._shape
        K = du.shape[0]
        out = np.empty((K, count, r))
        if self.compiled:
            shared = [*point, *self._noise]
            self.library.call_batch(K, [*shared, np.ascontiguousarray(du), np.ascontiguousarray(dx0)],
                                    [False] * len(shared) + [True, True], [out], K >= SIMD_DIRECTIONS, FixedTrial.TANGENT)
            return out
        vm_point = [point[0].T, *point[1:]]
        for a in range(0, K, CHUNK):
            b = min(K, a + CHUNK)
            dy = self._mapped("jvp", b - a)(*vm_point, du[a:b].reshape(-1, m).T, dx0[a:b].T)
            out[a:b] = np.asarray(dy).T.reshape(b - a, count, r)
        return out

    def vjp(self, point, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count, n, m, r = self._shape
        K = dy.shape[0]
        du, dx0 = np.empty((K, count, m)), np.empty((K, n))
        if self.compiled:
            shared = [*point, *self._noise]
            self.library.call_batch(K, [*shared, np.ascontiguousarray(dy)], [False] * len(shared) + [True],
                                    [du, dx0], K >= SIMD_DIRECTIONS, FixedTrial.ADJOINT)
            return du, dx0
        vm_point = [point[0].T, *point[1:]]
        for a in range(0, K, CHUNK):
            b = min(K, a + CHUNK)
            gu, gx = self._mapped("vjp", b - a)(*vm_point, dy[a:b].reshape(-1, r).T)
            du[a:b] = np.asarray(gu).T.reshape(b - a, count, m)
            dx0[a:b] = np.asarray(gx).T.reshape(b - a, n)
        return du, dx0


def trial_derivatives(problem, delay: float, substeps: int | None = None, compile: bool = True,
                      method: ImplicitStep | None = None) -> TrialDerivatives:
    """The derivatives of the problem's fixed trial at ``delay`` (built on first use, kept on the frozen problem);
    ``substeps`` None: the steps (and the method, RK4 or implicit) ``simulate`` chooses (``step_choice``);
    ``method``: the implicit step at the given substeps."""
    check_problem(problem)
    choice = step_choice(problem, substeps)
    substeps, method = choice.substeps, choice_method(choice) if method is None else method
    cache = problem.__dict__.setdefault("_derivatives", {})
    key = (float(delay), substeps, bool(compile), method)
    if key not in cache:
        cache[key] = TrialDerivatives(problem, float(delay), substeps, compile, method)
    return cache[key]


@dataclass
class TrialLinearization:
    """J = dy/d(u, x(0)) of one trial at the point (u, x0) for one true delay and parameter vector.

    ``y`` (N+1, r) and ``x`` (N+1, n) are the trial at that point (no per-trial noise). Use ``jvp`` and
    ``vjp`` (batched over a leading axis), ``dense`` when N is small, ``operator`` for scipy solvers.
    """

    problem: object
    u: np.ndarray
    x0: np.ndarray
    delay: float
    params: np.ndarray
    disturbances: bool
    hold: str
    x: np.ndarray
    y: np.ndarray
    derivatives: TrialDerivatives = field(repr=False)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(N+1, m, r), for sizing directions."""
        return self.u.shape[0], self.u.shape[1], self.y.shape[1]

    def _point(self) -> list:
        return [self.u, self.x0, self.params, np.ones(1) if self.disturbances else np.zeros(1),
                np.ones(1) if self.hold == "foh" else np.zeros(1)]

    def _directions(self, value, field: str, width: int) -> tuple[np.ndarray, bool]:
        """``value`` as (K, N+1, width); ``single`` when it had no leading axis."""
        count = self.u.shape[0]
        arr = as_floats(value, field, f"give ({count}, {width}) samples, or (K, {count}, {width}) for K directions")
        single = arr.ndim == 2
        arr = arr[None] if single else arr
        if arr.ndim != 3 or arr.shape[1:] != (count, width) or not np.all(np.isfinite(arr)):
            raise SymilcValueError(field, f"has shape {np.shape(value)} or non-finite entries",
                                   f"give finite ({count}, {width}) samples, or (K, {count}, {width}) for K directions")
        return arr, single

    def jvp(self, du, dx0=None) -> np.ndarray:
        """dy = J_u du + J_x0 dx0 for du (N+1, m) or (K, N+1, m) and dx0 (n,) or (K, n) (None: 0)."""
        count, m, r = self.shape
        n = self.x0.size
        du, single = self._directions(du, "du", m)
        K = du.shape[0]
        dx0 = np.zeros((K, n)) if dx0 is None else as_floats(dx0, "dx0", f"give {n} numbers per direction")
        if dx0.shape not in ((n,), (K, n)) or not np.all(np.isfinite(dx0)):
            raise SymilcValueError("dx0", f"has shape {dx0.shape} or non-finite entries",
                                   f"give {n} finite numbers per direction: ({n},) or ({K}, {n})")
        out = self.derivatives.jvp(self._point(), du, np.broadcast_to(dx0, (K, n)))
        return out[0] if single else out

    def vjp(self, dy) -> tuple[np.ndarray, np.ndarray]:
        """(J_u^T dy, J_x0^T dy) for dy (N+1, r) or (K, N+1, r): shapes (.., N+1, m) and (.., n)."""
        count, m, r = self.shape
        dy, single = self._directions(dy, "dy", r)
        du, dx0 = self.derivatives.vjp(self._point(), dy)
        return (du[0], dx0[0]) if single else (du, dx0)

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """(dy_du, dy_dx0), shapes ((N+1) r, (N+1) m) and ((N+1) r, n), row-major over (sample, channel).

        By reverse mode (one adjoint per output entry) or forward mode (one tangent per input entry),
        whichever needs fewer directions. Memory O(N^2): only for small N.
        """
        count, m, r = self.shape
        n = self.x0.size
        if count * r <= count * m + n:
            du, dx0 = self.vjp(np.eye(count * r).reshape(count * r, count, r))
            return du.reshape(count * r, count * m), dx0
        basis = np.eye(count * m + n)
        dy = self.jvp(basis[:, :count * m].reshape(-1, count, m), basis[:, count * m:])
        J = dy.reshape(count * m + n, count * r).T
        return J[:, :count * m], J[:, count * m:]

    def operator(self, include_x0: bool = False) -> LinearOperator:
        """J_u (or [J_u, J_x0] with ``include_x0``) as a scipy LinearOperator on flattened vectors."""
        count, m, r = self.shape
        n = self.x0.size
        cols = count * m + (n if include_x0 else 0)

        def matvec(v):
            v = np.asarray(v, dtype=float).reshape(-1)
            return self.jvp(v[:count * m].reshape(count, m), v[count * m:] if include_x0 else None).reshape(-1)

        def rmatvec(w):
            gu, gx = self.vjp(np.asarray(w, dtype=float).reshape(count, r))
            return np.concatenate([gu.reshape(-1), gx]) if include_x0 else gu.reshape(-1)

        return LinearOperator((count * r, cols), matvec=matvec, rmatvec=rmatvec, dtype=float)


def linearize_trial(problem, u=None, x0=None, delay=None, params=None, disturbances: bool = True,
                    hold: str = "zoh", substeps: int | None = None, compile: bool = True) -> TrialLinearization:
    """The trial of ``problem`` at (u, x0), linearized: J = dy/d(u, x(0)) as products (see the module doc).

    Parameters
    ----------
    problem : symilc.Problem
    u : array (N+1, m), optional
        Input samples of the point (default zero input).
    x0 : array (n,), optional
        Initial state of the point (default ``problem.x0``).
    delay : float, optional
        True delay tau of the trial (default the problem's); any value in the delay bounds. J is that
        of the fixed build at this delay (the build ``simulate`` runs for one delay).
    params : array, optional
        Plant parameters (default nominal).
    disturbances : bool
        Whether the plant's w and v act (w may depend on x, so it changes J).
    hold : "zoh" | "foh"
        How u goes between samples, as in ``simulate``.
    substeps : int, optional
        RK4 steps per sample interval, as in ``simulate`` (default: its choice, ``step_choice``).
    compile : bool
        Compile the fixed build's tangent and adjoint loops to C (cached on disk); False (or no C
        compiler) uses CasADi's forward and reverse mode of the fixed trial on its VM (small N only).

    Returns
    -------
    TrialLinearization
        With ``y``, ``x`` at the point and ``jvp``, ``vjp``, ``dense``, ``operator``.

    Raises SymilcValueError when the trial at the point fails (non-finite or past the state bound).
    """
    p = check_problem(problem)
    plant = p.plant
    u = p.u0 * 0.0 if u is None else p.input_samples(u)
    x0 = p.x0 if x0 is None else as_vector(x0, "x0", plant.n)
    delay = p.delay if delay is None else p.check_delay(delay)
    params = plant.nominal_params if params is None else as_vector(params, "params", len(plant.parameters))
    hold = input_hold(hold, stacklevel=2)
    sim = simulate(p, u, x0=x0, delay=delay, disturbances=disturbances, params=params, hold=hold, substeps=substeps,
                   build="fixed")  # the build the derivatives are taken of
    if not sim.success:
        raise SymilcValueError("u", f"the trial at the linearization point failed ({sim.message})",
                               "linearize along a trajectory that stays finite and within the state bound")
    return TrialLinearization(p, np.ascontiguousarray(u, dtype=float), np.array(x0, dtype=float), float(delay),
                              np.asarray(params, dtype=float).reshape(-1), bool(disturbances), hold, sim.x, sim.y,
                              trial_derivatives(p, delay, substeps, compile))
