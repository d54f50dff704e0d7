"""The certificate hooks of the model-based laws: the affine law an update equals near e = 0 on a true plant,
its error map I - J_true K and that map's weighted norm (< 1: ||e_k||_Qe decreases monotonically).

A mixin of ``symilc.model_laws.ModelBasedLaw``: it reads the law's frozen models, its weights and bounds and
``affine_map``; ``symilc.lifted.sampled_map`` calls ``local_law`` (the ``local`` capability).
"""

from __future__ import annotations

import copy

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize
from scipy.special import softmax

from symilc.errors import SymilcValueError


def reached_samples(*blocks: np.ndarray) -> np.ndarray:
    """The error samples some column of the blocks of J_true reaches (its nonzero rows)."""
    return np.any(np.hstack(blocks) != 0, axis=1)


def reached_norm(E: np.ndarray, reached=None) -> float:
    """||E||_2 on the error samples ``reached`` (a mask; default all), 0 where none is reached."""
    W = E if reached is None else E[np.ix_(reached, reached)]
    return float(np.linalg.norm(W, 2)) if W.size else 0.0


class ModelCertificate:
    """Certificate hooks of a model-based law (the module doc)."""

    def error_map(self, dy_du: np.ndarray, dy_dx0: np.ndarray, u=None, x0=None) -> np.ndarray:
        """E = I - G_true K_e: e_{k+1} - e_* = E (e_k - e_*) on the true plant (J_true = [dy_du, dy_dx0]) when S = 0.

        A law with an inner solve (NewtonLaw, ``inner`` > 1) takes its J at (u, x0) (the point of the true plant's J).
        """
        if self.solves_on_model:
            return self.frozen(u, x0).error_map(dy_du, dy_dx0)
        K_e, _ = self.affine_map()
        G_true = np.hstack([dy_du, dy_dx0 @ self.P0])
        return np.eye(dy_du.shape[0]) - G_true @ K_e

    def local_law(self, u, x0, dy_du: np.ndarray, dy_dx0: np.ndarray) -> tuple[ModelCertificate, float, bool]:
        """The affine law this law's update equals near (u, e = 0) on a true plant J_true = [dy_du, dy_dx0].

        Returns (law, error_norm, by_norm): ``error_norm`` = ||Qe^(1/2) (I - J_true K) Qe^(-1/2)||_2 of that law,
        and ``by_norm`` True when only that norm (< 1) certifies the real update (the worst case, below).

        - Affine laws (unconstrained, weighted sum): the law itself.
        - Bounds: for u strictly inside them and e small, the unconstrained minimizer is feasible and so solves
          the convex program: the law without bounds. A u on or outside a bound raises SymilcValueError.
        - Worst case over the scenarios (S = 0): at every e the program's saddle point makes the update the
          weighted-sum law of some weights lambda in the simplex (KKT), so e_{k+1} = (I - J_true K_lambda(e_k)) e_k;
          sup_lambda of the norm < 1 then gives monotone convergence of ||e_k||_Qe whatever lambda the program
          picks. The sup is searched (``worst_weights``); the weighted-sum law at the maximizer is returned.
        """
        if self.solves_on_model:   # near the fixed point: the one-step law with J at the point (NewtonLaw's doc)
            return self.frozen(u, x0).local_law(u, x0, dy_du, dy_dx0)
        law = self
        if self.constrained:
            self._check_inside(np.asarray(u, dtype=float).reshape(self.count, self.m))
            law = self._twin()
        if not law.needs_program:
            return law, law.error_norm(dy_du, dy_dx0), False
        if np.any(self.S > 0):
            raise SymilcValueError("S", "is positive in a worst-case design: the update then depends on u_k as well, "
                                   "so no certificate on e alone covers it", "verify with S = 0 or robust='sum'")
        G_true = np.hstack([dy_du, dy_dx0 @ self.P0])
        norm, weights = law.worst_weights(G_true)
        return law._twin(weights), norm, True

    def _check_inside(self, u: np.ndarray) -> None:
        """SymilcValueError unless u lies strictly inside the bounds (where the bounded update is the unbounded one)."""
        total = np.sum(np.abs(u), axis=0, keepdims=True) * self.problem.sample_time
        checks = [("u_max", np.abs(u), self.u_max, "|u_d|", "input"),
                  ("du_max", np.abs(np.diff(u, axis=0)), self.du_max, "|u_d[i+1] - u_d[i]|", "input"),
                  ("y_max", np.abs(self.reference), self.y_max, "|y_d|", "output"),
                  ("u_total_max", total, self.u_total_max, "sum |u_d| dT", "input")]
        for field, value, bound, what, channel in checks:
            if bound is None or value.size == 0:
                continue
            slack = bound - value
            if np.min(slack) <= 1e-9 * np.max(bound):
                i, j = np.unravel_index(np.argmin(slack), slack.shape)
                raise SymilcValueError(field, f"max {what} = {value[i, j]:.4g} (sample {i}, {channel} {j}) reaches the "
                                       f"bound {bound[j]:.4g}: the bounded law cannot follow u_d there, so e = 0 is "
                                       "not its fixed point", f"loosen {field}, or verify the law without bounds")

    def _twin(self, weights=None) -> ModelCertificate:
        """This law without bounds and, with ``weights``, as the weighted sum over its scenarios (same models)."""
        twin = copy.copy(self)
        twin.u_max = twin.du_max = twin.y_max = twin.u_total_max = None
        twin.constrained = False
        if weights is not None:
            twin.robust = "sum"
            twin.scenarios = [(d, q, float(w)) for (d, q, _), w in zip(self.scenarios, weights, strict=True)]
            twin._models = [(lin, float(w), G) for (lin, _, G), w in zip(self._models, weights, strict=True)]
        twin.needs_program = twin.constrained or (len(twin.scenarios) > 1 and twin.robust == "worst")
        twin._settings = {**self._settings, "u_max": None, "du_max": None, "y_max": None, "u_total_max": None,
                          "robust": twin.robust,
                          "weights": None if weights is None else [w for *_, w in twin.scenarios]}
        twin._program = twin._factor = twin._gram = None
        return twin

    def worst_weights(self, G_true: np.ndarray, refine: int = 20) -> tuple[float, np.ndarray]:
        """max over lambda in the simplex of ||Qe^(1/2) (I - G_true K_lambda) Qe^(-1/2)||_2 and its maximizer, with
        K_lambda = (sum_s lambda_s G_s^T Qe G_s + diag(R, R0))^-1 sum_s lambda_s G_s^T Qe.

        Searched over the vertices, the edge midpoints and the centroid, then by Nelder-Mead on softmax weights
        from the best of those (``refine`` evaluations per scenario): a lower bound of the sup that is exact at
        the points tried.
        """
        qe = self._qe()
        normal = [(G.T * qe) @ G for _, _, G in self._models]
        rhs = [G.T * qe for _, _, G in self._models]
        reg = np.diag(self._reg())
        eye, reached = np.eye(G_true.shape[0]), reached_samples(G_true)

        def norm(lam: np.ndarray) -> float:
            K = cho_solve(cho_factor(sum(a * H for a, H in zip(lam, normal, strict=True)) + reg),
                          sum(a * b for a, b in zip(lam, rhs, strict=True)))
            return self.weighted_norm(eye - G_true @ K, reached)

        s = len(normal)
        corners = np.eye(s)
        candidates = [*corners, *[(corners[i] + corners[j]) / 2 for i in range(s) for j in range(i)], np.full(s, 1 / s)]
        values = [norm(c) for c in candidates]
        best = int(np.argmax(values))
        lam, value = candidates[best], values[best]
        if s > 1:
            found = minimize(lambda z: -norm(softmax(z)), np.log(lam + 1e-3), method="Nelder-Mead",
                             options={"maxfev": refine * s, "xatol": 1e-4, "fatol": 1e-8})
            if -found.fun > value:
                lam, value = softmax(found.x), float(-found.fun)
        return value, lam

    def weighted_norm(self, E: np.ndarray, reached=None) -> float:
        """||Qe^(1/2) E Qe^(-1/2)||_2 on the error samples ``reached`` (a mask; default all): < 1 means ||e_k||_Qe
        decreases monotonically. A sample no input or x(0) step reaches (a zero row of J_true: e(0) under a fixed
        reset) keeps its value from trial to trial, so it is left out: the others form an invariant subspace."""
        q = np.sqrt(self._qe())
        return reached_norm(q[:, None] * E / q[None, :], reached)

    def error_norm(self, dy_du: np.ndarray, dy_dx0: np.ndarray) -> float:
        """``weighted_norm`` of ``error_map`` on the error samples the true plant's input and x(0) steps reach."""
        return self.weighted_norm(self.error_map(dy_du, dy_dx0), reached_samples(dy_du, dy_dx0 @ self.P0))
