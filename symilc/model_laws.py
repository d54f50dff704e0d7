"""Model-based learning laws on the lifted trial model J = dy/d(u, x(0)) (``symilc.sensitivities``).

With e_k = y_d - y_k and the update d = (du, c) of the input samples and of x(0) (x_{k+1}(0) - x_k(0) =
P0 c, P0 an orthonormal basis of range B(0), law (6)'s subspace; c = 0 under a fixed reset), the error of
trial k+1 is predicted by e_{k+1} ~ e_k - G d with G = [J_u, J_x0 P0]. The laws:

  norm-optimal (Amann, Owens, Rogers):
      d = argmin ||e_k - G d||_Qe^2 + ||du||_R^2 + R0 ||c||^2 + ||u_k + du||_S^2
      J fixed along the design trajectory (``NormOptimalLaw``) or re-linearized along the last trial,
      (u_k, x_k(0)) (``NewtonLaw``, Gauss-Newton ILC); with the model's trial in place of G d (the
      model-corrected problem), solved on the model by Gauss-Newton steps (``NewtonLaw``, and
      ``NormOptimalLaw(inner=K)``, whose first step is its fixed-J one);
  gradient:  d = beta G^T Qe e_k,  beta = step / ||Qe^(1/2) G||_2^2 (power iteration; matrix-free);
  robust: G_s for every scenario s (true delays across [tau1, tau2] crossed with the parameter vertices)
      and either the worst case  min_d max_s ||e_k - G_s d||_Qe^2 + ... (``robust="worst"``, a second-order
      cone program) or the weighted sum  sum_s w_s ||e_k - G_s d||_Qe^2 + ... (``robust="sum"``, linear);
  constrained: |u_{k+1}| <= u_max and |u_{k+1}[i+1] - u_{k+1}[i]| <= du_max elementwise, the predicted outputs
      |y_k + G_s d| <= y_max elementwise for every scenario s (y_k measured: the model predicts the change),
      and the total input sum_i |u_{k+1}[i]| dT <= u_total_max per input (a QP / SOCP); the constraints at
      their bound after an update are ``last_active`` (``ActiveSet``).

Qe, R, S are diagonal and constant in time: a number or one value per output (Qe) / input (R, S).
The unconstrained updates solve their normal equations
    (sum_s w_s G_s^T Qe G_s + diag(R, R0) + diag(S, 0)) d = sum_s w_s G_s^T Qe e_k - diag(S, 0) (u_k, 0)
by Cholesky on the dense G when it is small, else by conjugate gradients on G v and G^T w (``solver``):
J is never formed then. CG is preconditioned by the local inverse of G along the design trajectory
(``LocalInverse``: M^-1 = P Qe^-1 P^T ~ (G^T Qe G)^-1, P inverting y_{i+1} - y_i ~ dT g_x (A x_i + B u_i)
sample by sample), so its step count does not grow with N. Constrained and worst-case updates solve
with cvxpy + Clarabel on the dense G.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from symilc import pointwise
from symilc.design_model import DesignModel, bound_vector, weight_vector
from symilc.errors import SymilcValueError
from symilc.law_protocol import LawCapabilities
from symilc.laws import LearningLaw
from symilc.model_certificate import ModelCertificate
from symilc.problem import as_floats, as_vector

SOLVERS = ("auto", "dense", "cg")
ROBUST = ("worst", "sum")
DENSE_LIMIT = 1500  # (N+1) max(m, r) up to which "auto" forms G densely


class ModelBasedLaw(DesignModel, ModelCertificate, LearningLaw):
    """Shared machinery of the model-based laws (see the module doc); subclasses set ``_direction``.

    The design model is the problem's plant at the design ``delay`` (default (tau1 + tau2) / 2) and
    ``params`` (default nominal), or every scenario of ``scenarios``. It is a LearningLaw without a
    gain L (``gain`` is None): the loop, the experiment API and the verifier use only ``update``.

    Parameters
    ----------
    problem : symilc.Problem
    Qe, R, S : float or array
        Diagonal weights of e_{k+1} (per output), of u_{k+1} - u_k and of u_{k+1} (per input).
    R0 : float, optional
        Weight of the x(0) step c (default the mean of R).
    initial_state : bool
        Learn x(0) within range B(0) (True: resetting x(0) is allowed) or keep it fixed.
    delay, params : optional
        The design model's delay (default (tau1 + tau2) / 2) and parameters (default nominal).
    point : "auto" | "desired" | "fixed point" | "first" | (u, x0)
        Where J is taken: along x_d, u_d, at the model's own fixed point, at the first trial, or at a given point;
        "auto" (default): the first trial for a plant linear in the state, else x_d, else the fixed point.
    scenarios : None | "vertices" | list of (delay, params)
        Robust design over these models ("vertices": tau1, mid, tau2 x the parameter-box vertices).
    robust : "worst" | "sum"
        Worst case over the scenarios (an SOCP) or their weighted sum (``weights``, default equal).
    u_max, du_max : float or array, optional
        Bounds |u_{k+1}| <= u_max and |u_{k+1}[i+1] - u_{k+1}[i]| <= du_max (a QP / SOCP), per input.
    y_max : float or array, optional
        Bounds on the predicted outputs of trial k+1, |y_k + G d| <= y_max per output (every scenario's G).
    u_total_max : float or array, optional
        Bounds on the total input of trial k+1, sum_i |u_{k+1}[i]| dT <= u_total_max per input.
    solver : "auto" | "dense" | "cg"
        Dense Cholesky, or conjugate gradients on J v and J^T w ("auto": dense up to (N+1) max(m, r) = 1500).
    disturbances : bool
        Include the plant's w and v in the design model (default True).
    weights : array_like, optional
        The scenarios' weights with ``robust="sum"`` (default equal).
    cg_tol, cg_maxiter : optional
        Tolerance and iteration cap of the conjugate gradients (``solver="cg"``).
    substeps : int, optional
        RK4 steps per sample of the design model's trial (default: as ``simulate`` chooses them).
    compile : bool
        Compile the design model's trial and its derivatives to C (default True).
    """

    kind = "model"
    relinearize = False   # J taken at every trial, none fixed at a design point (NewtonLaw)
    inner = 1             # Gauss-Newton steps on the model per update (NormOptimalLaw, NewtonLaw: ``inner``)

    def __init__(self, problem, *, Qe=1.0, R=1e-6, S=0.0, R0=None, initial_state: bool = True, delay=None,
                 params=None, point="auto", disturbances: bool = True, scenarios=None, robust: str = "worst",
                 weights=None, u_max=None, du_max=None, y_max=None, u_total_max=None, solver: str = "auto",
                 cg_tol: float = 1e-10, cg_maxiter: int | None = None, substeps: int | None = None,
                 compile: bool = True):
        from symilc.problem import check_problem

        self._settings = dict(Qe=Qe, R=R, S=S, R0=R0, initial_state=initial_state, delay=delay, params=params,
                             disturbances=disturbances, scenarios=scenarios, robust=robust, weights=weights,
                             u_max=u_max, du_max=du_max, y_max=y_max, u_total_max=u_total_max, solver=solver,
                             cg_tol=cg_tol, cg_maxiter=cg_maxiter, substeps=substeps, compile=compile)
        problem = check_problem(problem)
        self._take_task(problem, initial_state)
        plant = problem.plant
        self.gain, self.q_filter = None, None
        self.Qe = weight_vector(Qe, self.r, "Qe", positive=True)
        self.R = weight_vector(R, self.m, "R", positive=True)
        self.S = weight_vector(S, self.m, "S", positive=False)
        self.R0 = float(np.mean(self.R)) if R0 is None else float(weight_vector(R0, 1, "R0", positive=True)[0])
        self.u_max, self.du_max = bound_vector(u_max, self.m, "u_max"), bound_vector(du_max, self.m, "du_max")
        self.y_max, self.u_total_max = bound_vector(y_max, self.r, "y_max"), bound_vector(u_total_max, self.m, "u_total_max")
        self.last_active: ActiveSet | None = None
        if solver not in SOLVERS:
            raise SymilcValueError("solver", f"is {solver!r}", f"use one of {', '.join(SOLVERS)}")
        if robust not in ROBUST:
            raise SymilcValueError("robust", f"is {robust!r}", f"use one of {', '.join(ROBUST)}")
        self.robust = robust
        self.disturbances, self.substeps, self.compile = bool(disturbances), substeps, bool(compile)
        self.cg_tol = float(cg_tol)
        self.cg_maxiter = cg_maxiter
        self.delay = 0.5 * sum(problem.delay_bounds) if delay is None else problem.check_delay(delay)
        self.params = plant.nominal_params if params is None else as_vector(params, "params", len(plant.parameters))
        self.scenarios = self._scenarios(scenarios, weights)
        self.constrained = any(b is not None for b in (self.u_max, self.du_max, self.y_max, self.u_total_max))
        self.needs_program = self.constrained or (len(self.scenarios) > 1 and robust == "worst")
        dense = self.count * max(self.m, self.r) <= DENSE_LIMIT
        if solver == "cg" and self.needs_program:
            raise SymilcValueError("solver", "is 'cg' for a constrained or worst-case law",
                                   "use solver='auto' or 'dense' (the program needs the dense J)")
        self.dense = self.needs_program or solver == "dense" or (solver == "auto" and dense)
        B0 = np.asarray(plant.functions().B(0.0, problem.x0, self.params))   # B(x, t) at x_1(0)
        if np.linalg.matrix_rank(B0) < self.m:
            raise SymilcValueError("B", "the nominal B(0) has no full column rank (Assumption 3)",
                                   "give a plant whose B(t) has full column rank m")
        self.P0 = np.linalg.qr(B0)[0][:, :self.m] if self.initial_state else np.zeros((self.n, 0))
        self.point = self._point(point)
        self._models = None if self.relinearize else self._linearize(*self.point)
        self._program = None
        self._factor = None   # the Cholesky factor of the normal matrix for the fixed models
        self._gram = None     # (models, sum_s w_s G_s^T Qe G_s): damping changes only the diagonal added to it
        self.cg_info = None   # (steps, relative residual) of the last CG solve

    def _qe(self) -> np.ndarray:
        return np.tile(self.Qe, self.count)

    def _reg(self, damping: float = 1.0) -> np.ndarray:
        """diag(R, R0) damping + diag(S, 0) on d."""
        return np.concatenate([np.tile(damping * self.R + self.S, self.count),
                               np.full(self.P0.shape[1], damping * self.R0)])

    def _s(self) -> np.ndarray:
        return np.concatenate([np.tile(self.S, self.count), np.zeros(self.P0.shape[1])])

    # --- the update -------------------------------------------------------------------------------
    def update(self, u_k, y_k, x0_k) -> tuple[np.ndarray, np.ndarray]:
        """(u_{k+1}, x_{k+1}(0)) from trial k's inputs (N+1, m), measured outputs (N+1, r) and x_k(0) (n,).

        A leading batch axis on all three is allowed (trials are updated independently).
        """
        u = self._check(u_k, "u_k", self.m, "the trial's input samples")
        y = self._check(y_k, "y_k", self.r, "the measured outputs at the sample times")
        x0 = np.asarray(x0_k, dtype=float)
        if x0.shape[-1:] != (self.n,) or x0.shape[:-1] != u.shape[:-2] or y.shape[:-2] != u.shape[:-2]:
            raise SymilcValueError("x0_k", f"has shape {x0.shape} for inputs of shape {u.shape}",
                                   f"give the trial's initial state: {self.n} numbers (one row per trial of a batch)")
        lead = u.shape[:-2]
        U, X0 = u.reshape(-1, self.count * self.m), x0.reshape(-1, self.n)
        E = (self.reference - y).reshape(-1, self.count * self.r)
        if self.solves_on_model:
            D = np.stack([self._model_step(U[b], X0[b], E[b]) for b in range(U.shape[0])])
        else:
            D = self._direction(self._models, E, U)
        u_next = U + D[:, :self.count * self.m]
        x0_next = X0 + D[:, self.count * self.m:] @ self.P0.T
        return u_next.reshape(lead + (self.count, self.m)), x0_next.reshape(lead + (self.n,))

    @property
    def solves_on_model(self) -> bool:
        """The update runs the model's trials at the current input (J re-linearized: NewtonLaw, or ``inner`` > 1):
        not affine in e_k; certified by its linearization at the point (``frozen``)."""
        return self.relinearize or self.inner > 1

    def _model_step(self, u: np.ndarray, x0: np.ndarray, e: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _direction(self, models, E: np.ndarray, U: np.ndarray) -> np.ndarray:
        """d for rows E (K, (N+1) r) of e_k and U (K, (N+1) m) of u_k: A (sum_s w_s G_s^T Qe e - S u)."""
        return self._solve(models, self._rhs(models, E, U))

    def _rhs(self, models, E: np.ndarray, U: np.ndarray) -> np.ndarray:
        S_u = np.hstack([U, np.zeros((U.shape[0], self.P0.shape[1]))]) * self._s()
        return sum(w * self._adjoint(lin, G, E * self._qe()) for lin, w, G in models) - S_u

    def _solve(self, models, rhs: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def capabilities(self) -> LawCapabilities:
        """A model-based law (``symilc.law_protocol``): certified through its affine twin near e = 0 (``local_law``);
        with J fixed and no program, also an exact transpose and its own Jacobians."""
        fixed = not self.solves_on_model and not self.needs_program
        return LawCapabilities(transpose=fixed, program=self.needs_program, jacobians=not self.needs_program,
                               local=True)

    # --- the law's Jacobian, matrix-free (the interface of symilc.laws.LearningLaw) -----------------
    def _frozen_models(self):
        if self.solves_on_model:
            raise SymilcValueError("law", f"is {type(self).__name__} with an inner solve: its J follows the trial",
                                   "take law.frozen(u, x0), the law with J fixed at the point, for its linearization")
        return self._models

    def linear_update(self, du, dy, dx0) -> tuple[np.ndarray, np.ndarray]:
        """The law's Jacobian applied to a change (du, dy, dx0) of (u_k, y_k, x_k(0)) (the law without y_d).

        Exact for the affine laws; matrix-free when the law solves by CG.
        """
        du = self._check(du, "du", self.m, "an input change")
        dy = self._check(dy, "dy", self.r, "an output change")
        dx0 = self._check_x0(dx0, "dx0")
        lead = du.shape[:-2]
        D = self._direction(self._frozen_models(), -dy.reshape(-1, self.count * self.r),
                            du.reshape(-1, self.count * self.m))
        nu = self.count * self.m
        return ((du.reshape(-1, nu) + D[:, :nu]).reshape(du.shape),
                (dx0.reshape(-1, self.n) + D[:, nu:] @ self.P0.T).reshape(lead + (self.n,)))

    def linear_update_transpose(self, wu, wx0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The transpose of ``linear_update`` applied to (wu, wx0), shapes (N+1, m) and (n,).

        Returns
        -------
        (gu, gy, gx0) : wu - S A w, -sum_s w_s Qe G_s A w and wx0, with w = (wu, P0^T wx0) and A the
        inverse of the normal matrix (symmetric).
        """
        wu = self._check(wu, "wu", self.m, "a cotangent of u_{k+1}")
        wx0 = self._check_x0(wx0, "wx0")
        models = self._frozen_models()
        nu = self.count * self.m
        W = np.hstack([wu.reshape(-1, nu), wx0.reshape(-1, self.n) @ self.P0])
        AW = self._solve(models, W)
        gy = -sum(w * self._apply(lin, G, AW) for lin, w, G in models) * self._qe()
        gu = wu.reshape(-1, nu) - (AW * self._s())[:, :nu]
        return gu.reshape(wu.shape), gy.reshape(wu.shape[:-2] + (self.count, self.r)), np.array(wx0, dtype=float)

    def frozen(self, u, x0) -> ModelBasedLaw:
        """This law with J fixed at (u, x0), one step per update (for a law with an inner solve: its linearization
        there; see ``jacobians``)."""
        return NormOptimalLaw(self.problem, **{**self._settings, "point": (u, x0)})  # J at the point, R undamped

    # --- the linearization the verifier composes (the certificate hooks: symilc.model_certificate) ------
    def affine_map(self) -> tuple[np.ndarray, np.ndarray]:
        """(K_e, K_u) with d = K_e vec(e_k) - K_u vec(u_k) for the frozen models (dense; small N only)."""
        models = self._frozen_models()
        eye = np.eye(self.count * self.r)
        K_e = self._direction(models, eye, np.zeros((eye.shape[0], self.count * self.m))).T
        K_u = -self._direction(models, np.zeros((self.count * self.m, self.count * self.r)),
                               np.eye(self.count * self.m)).T
        return K_e, K_u

    def jacobians(self, u, y, x0) -> dict:
        """The law's Jacobians at (u, y, x0) in the layout of ``symilc.lifted.law_jacobians``.

        Exact for the affine laws (J fixed, unconstrained, weighted-sum robust). For NewtonLaw, J is taken
        at (u, x0) and its change is left out: exact where e = y_d - y = 0 and S = 0 (there the dropped terms,
        proportional to e and to d, vanish) -- the point the verifier linearizes at.
        """
        if self.needs_program:
            raise SymilcValueError("law", "is constrained or worst-case robust: its update solves a cone program, "
                                   "so its Jacobian depends on the plant it runs on",
                                   "take law.local_law(u, x0, dy_du, dy_dx0), the affine law it equals near e = 0 "
                                   "(what symilc.verify does)")
        if self.solves_on_model:
            return self.frozen(u, x0).jacobians(u, y, x0)
        K_e, K_u = self.affine_map()
        nu = self.count * self.m
        eye = np.eye(nu)
        return {"u_u": eye - K_u[:nu], "u_y": -K_e[:nu], "u_x0": np.zeros((nu, self.n)),
                "x0_u": -self.P0 @ K_u[nu:], "x0_y": -self.P0 @ K_e[nu:], "x0_x0": np.eye(self.n)}

    def describe(self) -> dict:
        return {"kind": self.kind, "Qe": self.Qe.tolist(), "R": self.R.tolist(), "S": self.S.tolist(), "R0": self.R0,
                "initial_state": self.initial_state, "delay": self.delay, "params": self.params.tolist(),
                "scenarios": [[d, q.tolist(), w] for d, q, w in self.scenarios], "robust": self.robust,
                "u_max": None if self.u_max is None else self.u_max.tolist(),
                "du_max": None if self.du_max is None else self.du_max.tolist(),
                "y_max": None if self.y_max is None else self.y_max.tolist(),
                "u_total_max": None if self.u_total_max is None else self.u_total_max.tolist(), "dense": self.dense,
                "inner": self.inner}

    def __repr__(self) -> str:
        extra = f", {len(self.scenarios)} scenarios ({self.robust})" if len(self.scenarios) > 1 else ""
        bounds = ", constrained" if self.constrained else ""
        inner = f", inner={self.inner}" if self.solves_on_model else ""
        return (f"{type(self).__name__}({self.problem.name!r}, Qe={self.Qe.tolist()}, R={self.R.tolist()}, "
                f"design tau={self.delay:g}{extra}{bounds}{inner}, initial_state={self.initial_state})")


@dataclass(frozen=True)
class ActiveSet:
    """The constraints at their bound after a constrained update: ``active[name]`` lists (sample, channel) pairs
    with |value| >= (1 - tol) bound ("u_max", "du_max", "y_max" per sample and channel; "u_total_max" with
    sample None), and ``slack[name]`` the smallest bound - |value| over that family."""

    active: dict
    slack: dict

    @classmethod
    def of(cls, named, tol: float) -> ActiveSet:
        """From the program's (name, cvxpy expression, bound) triples after a solve."""
        active, slack = {}, {}
        for name, expr, bound in named:
            value = np.abs(np.asarray(expr.value, dtype=float))
            gap = bound - value
            hits = [(None if name == "u_total_max" else int(i), int(j))
                    for i, j in zip(*np.nonzero(value >= (1 - tol) * bound), strict=True)]
            active[name] = sorted(set(active.get(name, [])) | set(hits), key=lambda h: (h[0] or 0, h[1]))
            slack[name] = min(slack.get(name, np.inf), float(np.min(gap)))
        return cls(active, slack)

    @property
    def names(self) -> list[str]:
        """The families with at least one active constraint."""
        return [name for name, hits in self.active.items() if hits]


LATER_DAMPING = 100.0   # a later inner step that decreases f at none of R x 1, 10, 100 is at the model's rounding


@dataclass(frozen=True)
class InnerSolve:
    """What the inner solve of one update did on the model (``NewtonLaw``, ``NormOptimalLaw`` with ``inner`` > 1).

    Attributes
    ----------
    iterations : int
        Gauss-Newton / Levenberg-Marquardt steps taken (each one re-linearizes the model at the new input).
    objective : float
        The model-corrected objective at the update: sum_s w_s ||e_k - (y_s(u_k + d) - y_s(u_k))||_Qe^2
        + ||du||_R^2 + R0 ||c||^2 + ||u_k + du||_S^2 (its value at d = 0 is ``start``).
    start : float
        The objective at d = 0.
    stopped : str
        "converged" (a step decreased the objective by at most ``inner_tol`` of its value), "budget" (``inner``
        steps taken), or "damping" (no step within ``max_damping`` decreased it).
    """

    iterations: int
    objective: float
    start: float
    stopped: str


class NormOptimalLaw(ModelBasedLaw):
    """Norm-optimal ILC with J fixed along the design trajectory (see the module doc).

    Parameters
    ----------
    inner : int
        1 (default): the update above, affine in e_k, J fixed. K > 1: the update solves the model-corrected
        problem f(d) of ``NewtonLaw`` with these weights by at most K Gauss-Newton steps on the model, the first
        one this law's own step with the fixed J (so ``inner=1`` is the law above), every later one with J
        re-linearized at the current u_k + du (``NewtonLaw``'s inner solve: the same code). Unconstrained and
        weighted-sum laws only.
    inner_tol, max_damping : float
        The inner solve's stopping rule and Levenberg-Marquardt damping cap (``NewtonLaw``).
    **options
        The design model, the weights and the bounds: problem, Qe, R, S, R0, initial_state, delay, params, point,
        scenarios, robust, weights, u_max, du_max, y_max, u_total_max, solver, ... as for ``ModelBasedLaw``.
    """

    kind = "noilc"

    def __init__(self, problem, *, inner: int = 1, inner_tol: float = 1e-10, max_damping: float = 1e6, **options):
        if isinstance(inner, bool) or not isinstance(inner, (int, np.integer)) or inner < 1:
            raise SymilcValueError("inner", f"is {inner!r}", "give the number of Gauss-Newton steps per update, >= 1")
        self.inner = int(inner)
        self.inner_tol = float(weight_vector(inner_tol, 1, "inner_tol", positive=True)[0])
        self.max_damping = float(weight_vector(max_damping, 1, "max_damping", positive=True)[0])
        self.last_inner: InnerSolve | None = None
        super().__init__(problem, **options)
        if self.inner > 1 and self.needs_program and not self.relinearize:
            raise SymilcValueError("inner", f"is {inner} for a constrained or worst-case law (a cone program per "
                                   "update)", "use inner=1 with bounds or robust='worst', or robust='sum' without bounds")

    def _direction(self, models, E, U):
        if self.needs_program:
            return np.stack([self._program_step(models, E[b], U[b]) for b in range(E.shape[0])])
        return super()._direction(models, E, U)

    # --- the inner solve of the model-corrected problem (inner > 1, and NewtonLaw) ---------------------
    def _model_step(self, u: np.ndarray, x0: np.ndarray, e: np.ndarray) -> np.ndarray:
        """d for one trial (u, x0, e as flat rows) from the model's trials at (u_k, x_k(0)): a program step with J
        there (a constrained or worst-case NewtonLaw), else the inner solve, its first step with J fixed at the
        design point (``relinearize`` False) or at (u_k, x_k(0))."""
        base = self._trials(u.reshape(self.count, self.m), x0)
        first = self._models if not self.relinearize else self._with_matrices(base)
        if self.needs_program:
            return self._direction(first, e[None], u[None])[0]
        return self._inner_solve(first, [lin for lin, _ in base], e[None], u[None])[0]

    def _objective(self, residuals, d: np.ndarray, U: np.ndarray) -> float:
        """f(d) for one row: the scenarios' weighted fits of the residuals and the penalties on d and u_k + du."""
        nu = self.count * self.m
        fit = sum(w * float(np.sum(self._qe() * r ** 2)) for r, w in residuals)
        u_next = (U + d[:nu]).reshape(self.count, self.m)
        return fit + float(np.sum((self._reg() - self._s()) * d ** 2)) + float(np.sum(self.S * u_next ** 2))

    def _inner_solve(self, models, base: list, E: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Gauss-Newton / Levenberg-Marquardt on f(d) from d = 0 (``NewtonLaw``'s doc): the first step with
        ``models``, each later one with J at the accepted iterate; ``base`` the model's trials at (u_k, x_k(0))."""
        qe, nu = self._qe(), self.count * self.m
        d = np.zeros((1, self.size))
        U_ext = np.hstack([U, np.zeros((1, self.P0.shape[1]))])
        residuals = [(E[0], w) for _, w, _ in models]
        start = f = self._objective(residuals, d[0], U[0])
        stopped, steps = "budget", 0
        for step in range(self.inner):
            fits = sum(w * self._adjoint(lin, G, (r * qe)[None])
                       for (lin, w, G), (r, _) in zip(models, residuals, strict=True))
            rhs = fits - self._reg() * d - self._s() * U_ext
            damping, accepted = 1.0, None
            while accepted is None:
                move = self._solve(models, rhs, damping)
                # the Gauss-Newton model predicts f to fall by rhs . move / 2: below inner_tol f the solve is done
                if damping == 1.0 and 0.5 * float(np.sum(move * rhs)) <= self.inner_tol * f:
                    accepted = "converged"
                    break
                trial = d + move
                try:
                    trials = self._trials(base[0].u + trial[0, :nu].reshape(self.count, self.m),
                                          base[0].x0 + self.P0 @ trial[0, nu:])
                    moved = [(E[0] - (lin.y - b.y).reshape(-1), w) for (lin, w), b in zip(trials, base, strict=True)]
                    value = self._objective(moved, trial[0], U[0])
                except SymilcValueError:   # the model's trial fails there: a shorter step
                    value = np.inf
                if value < f:
                    accepted = (trial, trials, moved, value)
                elif damping * 10 > (self.max_damping if step == 0 else min(self.max_damping, LATER_DAMPING)):
                    if step == 0:
                        self.last_inner = InnerSolve(1, float(value), start, "damping")
                        return trial
                    accepted = False
                else:
                    damping *= 10.0
            if accepted is False or accepted == "converged":
                stopped = "damping" if accepted is False else "converged"
                break
            d, trials, residuals, value = accepted
            steps += 1
            decrease, f = f - value, value
            if decrease <= self.inner_tol * f:
                stopped = "converged"
                break
            if step + 1 < self.inner:
                models = self._with_matrices(trials)
        self.last_inner = InnerSolve(steps, float(f), start, stopped)
        return d

    def _solve(self, models, rhs, damping: float = 1.0):
        """A rhs, A the inverse of sum_s w_s G_s^T Qe G_s + diag(R, R0) damping + diag(S, 0): Cholesky or CG."""
        qe, reg = self._qe(), self._reg(damping)
        fixed = models is self._models and damping == 1.0
        if self.dense:
            factor = self._factor if fixed else None
            if factor is None:
                if self._gram is None or self._gram[0] is not models:
                    self._gram = (models, sum(w * (G.T * qe) @ G for _, w, G in models))
                factor = cho_factor(self._gram[1] + np.diag(reg))
                if fixed:
                    self._factor = factor
            return cho_solve(factor, rhs.T).T

        def normal(d):
            return sum(w * self._adjoint(lin, G, self._apply(lin, G, d) * qe) for lin, w, G in models) + d * reg

        precondition = LocalInverse(self, models[0][0], damping)
        if not precondition.definite:   # relative degree > 1 everywhere: P is zero, so plain CG
            precondition = None
        x, self.cg_info = conjugate_gradients(normal, rhs, self.cg_tol, self.cg_maxiter or 10 * self.size, precondition)
        return x

    def _program_step(self, models, e: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One constrained / worst-case update by cvxpy + Clarabel (parameters: e_k, u_k)."""
        import cvxpy as cp

        if self._program is None or self.relinearize:
            qe = np.sqrt(self._qe())
            nu = self.count * self.m
            d = cp.Variable(self.size)
            e_par, u_par = cp.Parameter(self.count * self.r), cp.Parameter(nu)
            fits = [cp.sum_squares(cp.multiply(qe, e_par - G @ d)) for _, _, G in models]
            weights = [w for _, w, _ in models]
            reg = cp.sum_squares(cp.multiply(np.sqrt(np.tile(self.R, self.count)), d[:nu]))
            reg += self.R0 * cp.sum_squares(d[nu:])
            if np.any(self.S > 0):
                reg += cp.sum_squares(cp.multiply(np.sqrt(np.tile(self.S, self.count)), u_par + d[:nu]))
            constraints = []
            if len(models) > 1 and self.robust == "worst":
                t = cp.Variable()
                constraints += [f <= t for f in fits]
                objective = t + reg
            else:
                objective = sum(w * f for w, f in zip(weights, fits, strict=True)) + reg
            u_next = cp.reshape(u_par + d[:nu], (self.count, self.m), order="C")
            named = []   # (name, expression, bound): the constraints |expression| <= bound, for the active set
            if self.u_max is not None:
                named.append(("u_max", u_next, np.tile(self.u_max, (self.count, 1))))
            if self.du_max is not None:
                named.append(("du_max", u_next[1:] - u_next[:-1], np.tile(self.du_max, (self.count - 1, 1))))
            if self.y_max is not None:
                y_par = cp.Parameter(self.count * self.r)
                for _, _, G in models:
                    named.append(("y_max", cp.reshape(y_par + G @ d, (self.count, self.r), order="C"),
                                  np.tile(self.y_max, (self.count, 1))))
            else:
                y_par = None
            if self.u_total_max is not None:
                named.append(("u_total_max", cp.reshape(cp.sum(cp.abs(u_next), axis=0) * self.problem.sample_time,
                                                        (1, self.m), order="C"), self.u_total_max[None, :]))
            constraints += [cp.abs(x) <= bound for _, x, bound in named]
            self._program = (cp.Problem(cp.Minimize(objective), constraints), d, e_par, u_par, y_par, named)
        program, d, e_par, u_par, y_par, named = self._program
        if y_par is not None:
            y_par.value = self.reference.reshape(-1) - e
        # without bounds and S the program is positively homogeneous in (e_k, d): solve it at unit scale
        scale = float(np.max(np.abs(e))) if not self.constrained and not np.any(self.S > 0) else 1.0
        scale = scale if scale > 0 else 1.0
        e_par.value, u_par.value = e / scale, u
        program.solve(solver="CLARABEL")
        if d.value is None or program.status not in ("optimal", "optimal_inaccurate"):
            raise SymilcValueError("u_max", f"the constrained update has no solution ({program.status})",
                                   "loosen u_max/du_max/y_max/u_total_max: the current input and output must be "
                                   "able to reach the bounds")
        if named:
            self.last_active = ActiveSet.of(named, tol=1e-6)
        return scale * np.asarray(d.value, dtype=float)


class NewtonLaw(NormOptimalLaw):
    """Gauss-Newton (Newton) ILC: each update solves the model-corrected problem on the model, re-linearized.

    With the model's trial y_s(u, x0) (scenario s; one scenario by default) and the measured error e_k, the
    update d = (du, c) minimizes

        f(d) = sum_s w_s ||e_k - (y_s(u_k + du, x_k(0) + P0 c) - y_s(u_k, x_k(0)))||_Qe^2
               + ||du||_R^2 + R0 ||c||^2 + ||u_k + du||_S^2,

    the norm-optimal objective with the model's prediction of e_{k+1} corrected by the measured trial (the
    problem rockit's ILC example solves every trial). ``inner`` Gauss-Newton steps from d = 0 (warm start:
    the last trial's input), each with J re-linearized at the current u_k + du and solved like
    ``NormOptimalLaw`` (Cholesky on the dense J, or conjugate gradients on J v and J^T w: matrix-free). A step
    must decrease f on the model itself, without an extra trial (Levenberg-Marquardt): else R and R0 in the
    step's normal equations are multiplied by 10 and the step solved again, up to ``max_damping`` for the first
    step (which is then taken as it is) and up to 100 for a later one (which then ends the solve: the
    objective has reached the rounding of the model's trials). The solve stops when the Gauss-Newton model
    predicts, or a step achieves, a decrease of f by at most ``inner_tol`` times its value (then no model
    trial is spent on the step), or after ``inner`` steps. ``inner=1`` is the one-step Gauss-Newton ILC
    linearized at the last trial. Every update starts from the given R: stateless; ``last_inner`` says
    what the last update's solve did (``InnerSolve``). Constrained and worst-case laws take one program step.

    Near the fixed point (e = 0, S = 0) the solution's derivative in e_k is that of the one-step law (the
    terms from J's change are proportional to the residual, which vanishes there), so the certificate is the
    same: that of the norm-optimal law linearized at the point (``frozen``).

    Parameters
    ----------
    inner : int
        Gauss-Newton steps per update, at most (default 20: the rockit example converges in fewer).
    **options
        inner_tol (the relative decrease of f below which the solve stops, default 1e-10), max_damping (the
        largest factor on R and R0 in a step's normal equations, default 1e6), problem and the rest: as for
        ``NormOptimalLaw`` (but ``point``: J is taken at every trial).
    """

    kind = "newton"
    relinearize = True

    def __init__(self, problem, *, inner: int = 20, **options):
        super().__init__(problem, inner=inner, **options)

    def _point(self, point):
        return None


@dataclass(frozen=True)
class NormEstimate:
    """The largest eigenvalue of a symmetric positive semidefinite H (here G^T Qe G = ||Qe^(1/2) G||_2^2).

    Attributes
    ----------
    value : float
        The largest Ritz value theta (a lower bound of lambda_max: H's Rayleigh quotient at the Ritz vector).
    bound : float
        theta + ||H y - theta y|| (y the unit Ritz vector): an eigenvalue of H lies within the residual of theta,
        and theta approximates lambda_max, so lambda_max <= ``bound``. Exact (= value) when H was formed.
    products : int
        Products with H spent (0 when H was formed and factored by LAPACK).
    method : str
        "LAPACK" (H formed) or "Lanczos" (ARPACK's on H's products, relative tolerance ``tol``).
    """

    value: float
    bound: float
    products: int
    method: str


def largest_eigenvalue(apply, size: int, tol: float, maxiter: int, seed: int = 0) -> NormEstimate:
    """lambda_max of the symmetric PSD H given by ``apply`` (rows (K, size) -> H rows), converged to ``tol``.

    Lanczos (scipy ``eigsh``, ``which="LA"``) from a seeded random start, at most ``maxiter`` restarts; the
    bound adds the Ritz residual. Small H (size <= 2) is formed from ``size`` products and solved by LAPACK.
    """
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh

    if size <= 2:
        H = apply(np.eye(size))
        top = float(np.linalg.eigvalsh(0.5 * (H + H.T))[-1])
        return NormEstimate(top, top, size, "LAPACK")
    count = [0]

    def matvec(v):
        count[0] += 1
        return apply(np.asarray(v, dtype=float).reshape(1, -1))[0]

    H = LinearOperator((size, size), matvec=matvec, dtype=float)
    v0 = np.random.default_rng(seed).standard_normal(size)
    try:
        vals, vecs = eigsh(H, k=1, which="LA", tol=tol, maxiter=maxiter, v0=v0)
    except ArpackNoConvergence as exc:
        raise SymilcValueError("norm_tol", f"{tol:g}: Lanczos did not reach it in {maxiter} restarts",
                               "loosen norm_tol or raise norm_maxiter") from exc
    y = vecs[:, 0] / np.linalg.norm(vecs[:, 0])
    theta = float(vals[0])
    residual = float(np.linalg.norm(matvec(y) - theta * y))
    return NormEstimate(theta, theta + residual, count[0], "Lanczos")


class GradientLaw(ModelBasedLaw):
    """Gradient ILC d = beta G^T Qe e_k with J fixed along the design trajectory, matrix-free.

    beta = step / s, with s an upper bound of ||Qe^(1/2) G||_2^2 = lambda_max(G^T Qe G): the largest Ritz value
    of a Lanczos run on J v and J^T w converged to the relative tolerance ``norm_tol``, plus its residual
    (``NormEstimate``; exact by LAPACK when the law forms G, ``solver="dense"``). For the exact model the
    error map is I - beta G G^T Qe, whose eigenvalues lie in [1 - beta lambda_max, 1]; so with
    beta lambda_max in [step value / bound, step] within (0, 2) (``certified_step``), ||e_k||_Qe decreases
    monotonically. Other parameters as NormOptimalLaw (R, S, bounds and robust scenarios do not apply).

    Parameters
    ----------
    Qe : float or array
        Diagonal weight of the error (per output).
    step : float
        beta ||Qe^(1/2) G||_2^2 at the bound, in (0, 2).
    norm_tol : float
        Relative tolerance of the Lanczos estimate of ||Qe^(1/2) G||_2^2 (default 1e-8).
    norm_maxiter : int
        Lanczos restarts at most (default 1000).
    beta : float, optional
        The step beta itself (then ``step`` is not used and no norm is estimated), as absolute step sizes
        are given elsewhere (IterativeLearningControl2.jl's GradientILC(beta)).
    power_iterations : int, optional
        Deprecated (a fixed count of power iterations): use norm_tol; given, it warns and caps the restarts.
    **options
        problem, initial_state, delay, params, point, disturbances, substeps, compile: as for ``NormOptimalLaw``.
    """

    kind = "gradient"

    def __init__(self, problem, *, Qe=1.0, step: float = 1.0, beta: float | None = None, norm_tol: float = 1e-8,
                 norm_maxiter: int = 1000, power_iterations: int | None = None, **options):
        unknown = set(options) - {"initial_state", "delay", "params", "point", "disturbances", "solver", "substeps",
                                  "compile"}
        if unknown:
            raise SymilcValueError(sorted(unknown)[0], "does not apply to GradientLaw",
                                   "use Qe, step, norm_tol, initial_state, delay, params, point")
        step = float(as_floats(step, "step", "give a number in (0, 2)"))
        if not 0 < step < 2:
            raise SymilcValueError("step", f"is {step}", "give a number in (0, 2)")
        tol = float(weight_vector(norm_tol, 1, "norm_tol", positive=True)[0])
        if power_iterations is not None:
            import warnings

            warnings.warn("GradientLaw(power_iterations=...) is deprecated: the norm is converged to norm_tol",
                          DeprecationWarning, stacklevel=2)
            norm_maxiter = int(power_iterations)
        self.step = step
        options.setdefault("solver", "cg")
        super().__init__(problem, Qe=Qe, **options)
        if beta is not None:
            self.beta = float(as_floats(beta, "beta", "give a positive step size"))
            if not (np.isfinite(self.beta) and self.beta > 0):
                raise SymilcValueError("beta", f"is {beta!r}", "give a positive step size")
            self.norm = None
            return
        lin, _, G = self._models[0]
        qe = self._qe()
        if G is not None:
            top = float(np.linalg.norm(np.sqrt(qe)[:, None] * G, 2) ** 2)
            self.norm = NormEstimate(top, top, 0, "LAPACK")
        else:
            self.norm = largest_eigenvalue(lambda v: self._adjoint(lin, G, self._apply(lin, G, v) * qe), self.size,
                                           tol, int(norm_maxiter))
        self.beta = self.step / self.norm.bound

    @property
    def certified_step(self) -> tuple[float, float] | None:
        """The interval that holds beta ||Qe^(1/2) G||_2^2: [step value / bound, step], inside (0, 2); None when
        ``beta`` was given (no norm was estimated: the sampled map's certificate is the only one)."""
        if self.norm is None:
            return None
        return self.step * self.norm.value / self.norm.bound, self.step

    def _solve(self, models, rhs):
        return self.beta * rhs

    def describe(self) -> dict:
        norm = self.norm
        return {**super().describe(), "step": None if norm is None else self.step, "beta": self.beta,
                "norm": None if norm is None else norm.value, "norm_bound": None if norm is None else norm.bound,
                "norm_method": None if norm is None else norm.method,
                "norm_products": None if norm is None else norm.products}


class LocalInverse:
    """A preconditioner for H = G^T Qe G + diag(R, R0) damping: M^-1 = P Qe^-1 P^T + eps I ~ H^-1.

    P is a local inverse of G along the linearization's trajectory x_i: from y_{i+1} - y_i ~ dT g_x(x_i)
    (A_i x_i + B(t_i) u_i), with A_i = f_x + f_x_tau there (both at x_i) and K_i = dT g_x B,

        du_i = Gamma_i (e_{i+1} - e_i + dT Lambda_i e_i),   Gamma_i = (K_i^T Qe K_i + R)^-1 K_i^T Qe,
        Lambda_i = -(K_i / dT) (g_x A_i^-1 B_i)^-1    (so P also inverts G's DC gain; 0 where A_i or
                                                       the DC gain is singular, or r != m),
        c = (K_c^T Qe K_c + R0)^-1 K_c^T Qe e_0,      K_c = g_x(x_0) P0,   du_N = 0,

    which is exact for y = C x with C invertible to O(dT^2) per sample. eps I (eps = 1e-8 times the mean
    square of Gamma) keeps M^-1 definite where P is zero (u_N: G never sees it). Where g_x B = 0 at every
    sample (relative degree > 1: y = x1 of a pendulum) Gamma and eps vanish, ``definite`` is False and the
    solve runs plain CG.
    """

    def __init__(self, law: ModelBasedLaw, lin, damping: float = 1.0):
        p = law.problem
        fn, count, n, m, r = p.plant.functions(), law.count, law.n, law.m, law.r
        times, x, params, dT = p.timepts, lin.x.T, lin.params, p.sample_time

        def stacked(f, *args, rows):
            return pointwise.evaluate(f, count, times, *args)[0].reshape(rows, count, -1).transpose(1, 0, 2)

        gx = stacked(fn.g_x, x, params, rows=r)                                            # (count, r, n)
        B = stacked(fn.B, x, params, rows=n)                                               # (count, n, m)
        A = stacked(fn.f_x, x, x, params, rows=n) + stacked(fn.f_xtau, x, x, params, rows=n)
        K = dT * gx @ B                                                                    # (count, r, m)
        KQ = K.transpose(0, 2, 1) * law.Qe
        self.gamma = np.linalg.solve(KQ @ K + np.diag(damping * law.R), KQ)                # (count, m, r)
        self.lam = np.zeros((count, r, r))
        if r == m:
            ok = np.linalg.cond(A) < 1e12
            dc = gx[ok] @ np.linalg.solve(A[ok], B[ok])                                    # g_x A^-1 B
            good = np.linalg.cond(dc) < 1e12
            self.lam[np.flatnonzero(ok)[good]] = -(K[ok][good] / dT) @ np.linalg.inv(dc[good])
        Kc = gx[0] @ law.P0
        KcQ = Kc.T * law.Qe
        self.gamma_c = np.linalg.solve(KcQ @ Kc + damping * law.R0 * np.eye(Kc.shape[1]), KcQ)  # (c, r)
        self.qe, self.dT, self.shape = law.Qe, dT, (count, m, r)
        self.eps = 1e-8 * float(np.mean(self.gamma ** 2))
        self.definite = self.eps > 0   # False where g_x B = 0 at every sample (relative degree > 1): M^-1 = 0

    def _p(self, e: np.ndarray) -> np.ndarray:
        """P e for e (K, count, r) -> (K, size)."""
        count, m, _ = self.shape
        de = np.diff(e, axis=1) + self.dT * np.einsum("irk,jik->jir", self.lam[:-1], e[:, :-1])
        du = np.zeros((e.shape[0], count, m))
        du[:, :-1] = np.einsum("imr,jir->jim", self.gamma[:-1], de)
        return np.hstack([du.reshape(e.shape[0], -1), e[:, 0] @ self.gamma_c.T])

    def _pt(self, d: np.ndarray) -> np.ndarray:
        """P^T d for d (K, size) -> (K, count, r)."""
        count, m, r = self.shape
        du = d[:, :count * m].reshape(-1, count, m)
        z = np.einsum("imr,jim->jir", self.gamma[:-1], du[:, :-1])
        e = np.zeros((d.shape[0], count, r))
        e[:, 1:] += z
        e[:, :-1] += self.dT * np.einsum("irk,jir->jik", self.lam[:-1], z) - z
        e[:, 0] += d[:, count * m:] @ self.gamma_c
        return e

    def __call__(self, d: np.ndarray) -> np.ndarray:
        """M^-1 d for d (K, size)."""
        return self._p(self._pt(d) / self.qe) + self.eps * d


def conjugate_gradients(apply, rhs: np.ndarray, tol: float, maxiter: int, precondition=None) -> np.ndarray:
    """Solve H x = b for every row b of ``rhs`` (K, size) at once; H symmetric positive definite via ``apply``,
    preconditioned by the symmetric positive definite ``precondition`` (~ H^-1; None: the identity).

    Stops when every ||r|| <= tol ||b|| or after ``maxiter`` steps (rows that converged stay put).
    Returns (x, (steps taken, the largest ||r|| / ||b||)).
    """
    x = np.zeros_like(rhs)
    r = rhs.copy()
    z = r if precondition is None else precondition(r)
    p = z.copy()
    rr = np.einsum("ij,ij->i", r, r)
    rz = np.einsum("ij,ij->i", r, z)
    bb = np.maximum(np.einsum("ij,ij->i", rhs, rhs), 1e-300)
    goal = (tol ** 2) * bb
    steps = 0
    for _ in range(maxiter):
        active = rr > goal
        if not active.any():
            break
        Hp = apply(p)
        pHp = np.einsum("ij,ij->i", p, Hp)
        alpha = np.where(active, rz / np.where(pHp > 0, pHp, 1.0), 0.0)
        x += alpha[:, None] * p
        r -= alpha[:, None] * Hp
        z = r if precondition is None else precondition(r)
        rz_new = np.einsum("ij,ij->i", r, z)
        p = z + np.where(active, rz_new / np.where(rz != 0, rz, 1.0), 0.0)[:, None] * p
        rr, rz = np.einsum("ij,ij->i", r, r), rz_new
        steps += 1
    return x, (steps, float(np.sqrt(np.max(rr / bb))) if rr.size else 0.0)


MODEL_LAWS = {"noilc": NormOptimalLaw, "newton": NewtonLaw, "gradient": GradientLaw}


_MOVED = {"compare_laws", "LawComparison", "UNLEARNABLE"}


def __getattr__(name: str):
    """``compare_laws`` and ``LawComparison`` moved to ``symilc.comparison`` (above the laws it compares)."""
    if name in _MOVED:
        import warnings

        from symilc import comparison

        warnings.warn(f"symilc.model_laws.{name} moved to symilc.comparison.{name}", DeprecationWarning, stacklevel=2)
        return getattr(comparison, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
