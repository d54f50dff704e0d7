"""Lifted sensitivities of one trial: products with the Jacobian of the sampled output, through the compiled trial.

A trial maps the input samples and the initial state to the measured outputs at the sample times,

    y = Y(u, x(0); tau, p),     u (N+1, m),  x(0) (n,),  y (N+1, r),

and its lifted Jacobian is J = [J_u, J_x0] = [dY/du, dY/dx(0)] at a point (u, x(0)). Here

    jvp:  dy = J_u du + J_x0 dx0                       (CasADi forward mode)
    vjp:  (du, dx0) = (J_u^T dy, J_x0^T dy)            (CasADi reverse mode)

both through the same trial Function the simulator runs (RK4 with the delay nodes, Hermite lookups),
so they are exact derivatives of the discretised trial, not of the continuous system. The two
derivative Functions are compiled to C (cached on disk like the trial; the CasADi VM when no compiler
is found) and evaluated batched: a leading axis of K directions runs as one threaded ``map`` call.
``dense()`` forms J only by batched products (the cheaper side: N+1 r adjoint or (N+1) m + n tangent
directions); for large N use the products and never form J.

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
from symilc.problem import as_floats, as_vector, check_problem
from symilc.simulation import HOLDS, compile_function, simulate, trial_function

COMPILE_FLAGS = ("-O1", "-fPIC", "-shared")  # -O2 takes 3x longer to build the derivatives for 10% speed
CHUNK = 64  # directions per batched call: bounds the memory of one call at K (N+1) (n + m + r) numbers


def _trial_function(problem, substeps: int) -> ca.Function:
    """The uncompiled (differentiable) trial: (u (m x N+1), x0, tau, p, disturbances, linear_hold, W, V) -> (x, y).

    The sweep build of ``symilc.simulation.trial_function`` (the true delay a runtime input, so one compiled
    derivative serves every delay); nothing else here depends on how the trial is built.
    """
    return trial_function(problem, None, substeps)


class TrialDerivatives:
    """The compiled jvp/vjp Functions of one problem's trial (built once, shared by every linearization).

    jvp: (u, x0, tau, p, disturbances, linear_hold, du, dx0) -> dy;  vjp: (u, x0, tau, p, disturbances,
    linear_hold, dy) -> (du, dx0); CasADi column-major (channel x sample) matrices.
    """

    def __init__(self, problem, substeps: int = 6, compile: bool = True):
        plant = problem.plant
        n, m, r, count = plant.n, plant.m, plant.r, problem.N + 1
        trial = _trial_function(problem, substeps)
        U, X0 = ca.MX.sym("u", m, count), ca.MX.sym("x0", n)
        TAU, P = ca.MX.sym("tau"), ca.MX.sym("p", len(plant.parameters))
        DIST, LIN = ca.MX.sym("disturbances"), ca.MX.sym("linear_hold")
        dU, dX0, dY = ca.MX.sym("du", m, count), ca.MX.sym("dx0", n), ca.MX.sym("dy", r, count)
        _, y = trial(U, X0, TAU, P, DIST, LIN, ca.DM.zeros(n, count), ca.DM.zeros(r, count))
        z, dz = ca.vertcat(ca.vec(U), X0), ca.vertcat(ca.vec(dU), dX0)
        point = [U, X0, TAU, P, DIST, LIN]
        names = ["u", "x0", "tau", "p", "disturbances", "linear_hold"]
        jvp = ca.Function("symilc_jvp", [*point, dU, dX0], [ca.jtimes(y, z, dz)], [*names, "du", "dx0"], ["dy"])
        adj = ca.jtimes(y, z, dY, True)
        vjp = ca.Function("symilc_vjp", [*point, dY], [ca.reshape(adj[:m * count], m, count), adj[m * count:]],
                          [*names, "dy"], ["du", "dx0"])
        self.compiled = False
        if compile:
            cj, cv = compile_function(jvp, COMPILE_FLAGS), compile_function(vjp, COMPILE_FLAGS)
            if cj is not None and cv is not None:
                jvp, vjp, self.compiled = cj, cv, True
        self.jvp, self.vjp = jvp, vjp
        self._maps: dict[tuple[str, int], ca.Function] = {}

    def mapped(self, which: str, K: int) -> ca.Function:
        """``which`` ("jvp" or "vjp") over K directions at once (threaded); shared inputs broadcast."""
        key = (which, K)
        if key not in self._maps:
            fn = getattr(self, which)
            self._maps[key] = fn if K == 1 else fn.map(K, "thread", max(1, os.cpu_count() or 1))
        return self._maps[key]


def trial_derivatives(problem, substeps: int = 6, compile: bool = True) -> TrialDerivatives:
    """The problem's compiled derivative Functions (built on first use, kept on the frozen problem)."""
    check_problem(problem)
    cache = problem.__dict__.setdefault("_derivatives", {})
    key = (substeps, bool(compile))
    if key not in cache:
        cache[key] = TrialDerivatives(problem, substeps, compile)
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
        return [self.u.T, self.x0, self.delay, self.params, 1.0 if self.disturbances else 0.0,
                1.0 if self.hold == "linear" else 0.0]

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

    def _chunks(self, kind: str, K: int):
        """(a, b, the ``kind`` derivative mapped over b - a directions) for directions a..b-1, CHUNK at a time."""
        for a in range(0, K, CHUNK):
            b = min(K, a + CHUNK)
            yield a, b, self.derivatives.mapped(kind, b - a)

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
        dx0 = np.broadcast_to(dx0, (K, n))
        out = np.empty((K, count, r))
        for a, b, fn in self._chunks("jvp", K):
            dy = fn(*self._point(), du[a:b].reshape(-1, m).T, dx0[a:b].T)
            out[a:b] = np.asarray(dy).T.reshape(b - a, count, r)
        return out[0] if single else out

    def vjp(self, dy) -> tuple[np.ndarray, np.ndarray]:
        """(J_u^T dy, J_x0^T dy) for dy (N+1, r) or (K, N+1, r): shapes (.., N+1, m) and (.., n)."""
        count, m, r = self.shape
        n = self.x0.size
        dy, single = self._directions(dy, "dy", r)
        K = dy.shape[0]
        du, dx0 = np.empty((K, count, m)), np.empty((K, n))
        for a, b, fn in self._chunks("vjp", K):
            gu, gx = fn(*self._point(), dy[a:b].reshape(-1, r).T)
            du[a:b] = np.asarray(gu).T.reshape(b - a, count, m)
            dx0[a:b] = np.asarray(gx).T.reshape(b - a, n)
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
                    hold: str = "zoh", substeps: int = 6, compile: bool = True) -> TrialLinearization:
    """The trial of ``problem`` at (u, x0), linearized: J = dy/d(u, x(0)) as products (see the module doc).

    Parameters
    ----------
    problem : symilc.Problem
    u : array (N+1, m), optional
        Input samples of the point (default zero input).
    x0 : array (n,), optional
        Initial state of the point (default ``problem.x0``).
    delay : float, optional
        True delay tau of the trial (default the problem's); any value in the delay bounds.
    params : array, optional
        Plant parameters (default nominal).
    disturbances : bool
        Whether the plant's w and v act (w may depend on x, so it changes J).
    hold : "zoh" | "linear"
    substeps : int
        RK4 steps per sample interval, as in ``simulate``.
    compile : bool
        Compile the derivative Functions to C (cached on disk); False uses the CasADi VM.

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
    if hold not in HOLDS:
        raise SymilcValueError("hold", f"is {hold!r}", f"use one of {', '.join(HOLDS)}")
    sim = simulate(p, u, x0=x0, delay=delay, disturbances=disturbances, params=params, hold=hold, substeps=substeps,
                   build="sweep")  # the build the derivatives are taken of
    if not sim.success:
        raise SymilcValueError("u", f"the trial at the linearization point failed ({sim.message})",
                               "linearize along a trajectory that stays finite and within the state bound")
    return TrialLinearization(p, np.ascontiguousarray(u, dtype=float), np.array(x0, dtype=float), float(delay),
                              np.asarray(params, dtype=float).reshape(-1), bool(disturbances), hold, sim.x, sim.y,
                              trial_derivatives(p, substeps, compile))
