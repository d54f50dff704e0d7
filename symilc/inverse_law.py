"""The inverse-model (heuristic) law: u_{k+1} = Q (u_k + gamma L e_k) with L an approximate plant inverse.

The most used ILC design in practice (MATLAB's ILC block, IterativeLearningControl2.jl's ``HeuristicILC``):
L inverts the model's lifted trial map G = dy/du along the design trajectory, non-causally, and Q is the
zero-phase (forward-backward) low-pass ``symilc.QFilter``. symilc's L is the regularized least-squares
inverse of the lifted model,

    L e = argmin_d ||e - G d||^2 + R ||d||^2 = (G^T G + R I)^-1 G^T e,

the norm-optimal step of ``symilc.NormOptimalLaw`` with Qe = 1 and a fixed reset (x(0) is not learned):
G v and G^T w go through the compiled trial, Cholesky on the dense G for small N, conjugate gradients
beyond. G of a sampled plant is strictly lower block triangular (y_0 does not depend on u, u_N acts on
no sample), so G^-1 does not exist; R (small) makes L the pseudo-inverse on the samples the inputs reach.

The last input sample u_N acts on no output sample, so L never corrects it; under Q it would still leak
into the samples before it and leave an eigenvalue 1 in the trial-to-trial map. So u_N repeats u_{N-1}
before and after Q (the operator S): the update is S Q S (u_k + gamma L e_k).

The law is affine, so it is certified like the paper's law by its sampled map on the true plant (the
spectral radius at every declared delay and parameter scenario), and in addition by a norm: with J_u the
true plant's lifted map, u_{k+1} - u_* = S Q S (I - gamma L J_u) (u_k - u_*), so

    ||S Q S (I - gamma L J_u)||_2 < 1   gives monotone convergence of ||u_k - u_*||_2,
    ||I - gamma J_u L||_2 < 1       (without Q) gives monotone convergence of ||e_k||_2,

reported as the sampled map's ``error_norm``. With the exact model and no Q, I - gamma J_u L = (1 - gamma) on
the reached samples: the rate is 1 - gamma.
"""

from __future__ import annotations

import numpy as np

from symilc.errors import SymilcValueError
from symilc.law_protocol import LawCapabilities
from symilc.laws import LearningLaw, as_q_filter
from symilc.model_certificate import reached_norm, reached_samples
from symilc.model_laws import NormOptimalLaw
from symilc.problem import as_floats


class InverseLaw(LearningLaw):
    """u_{k+1} = Q (u_k + gamma L e_k), x_{k+1}(0) = x_k(0), L the regularized inverse of the model's lifted G.

    Parameters
    ----------
    problem : Problem
        The plant and task.
    gamma : float
        The learning rate in (0, 2): with the exact model the error shrinks by (1 - gamma) per trial.
    q_filter : float, QFilter or FirstOrderQFilter, optional
        Q: a cutoff in rad/s (Butterworth(4), forward-backward) or a Q-filter object (default none).
    R : float
        The regularization of the inverse (relative to nothing: G's entries carry the plant's units).
    delay, params, point, disturbances, substeps, compile, solver
        The design model, as for ``NormOptimalLaw`` and with its defaults: the mid delay, nominal parameters,
        ``point="auto"`` (the first trial for a plant linear in the state, else along x_d, else the model's fixed
        point) and the RK4 steps ``simulate`` chooses (``substeps=None``).
    """

    kind = "inverse"

    def __init__(self, problem, *, gamma: float = 0.5, q_filter=None, R: float = 1e-6, delay=None, params=None,
                 point="auto", disturbances: bool = True, substeps: int | None = None, compile: bool = True,
                 solver: str = "auto"):
        gamma = float(as_floats(gamma, "gamma", "give a learning rate in (0, 2)"))
        if not 0 < gamma < 2:
            raise SymilcValueError("gamma", f"is {gamma}", "give a learning rate in (0, 2)")
        self.inverse = NormOptimalLaw(problem, Qe=1.0, R=R, initial_state=False, delay=delay, params=params,
                                      point=point, disturbances=disturbances, substeps=substeps, compile=compile,
                                      solver=solver)
        self._take_task(self.inverse.problem, False)
        self.gamma = gamma
        self.gain = None
        self.q_filter = as_q_filter(q_filter, self.problem)

    # --- L and L^T, through the inverse's exact linear update ---------------------------------------
    def _zeros_u(self, lead: tuple) -> np.ndarray:
        return np.zeros(lead + (self.count, self.m))

    def apply_inverse(self, e: np.ndarray) -> np.ndarray:
        """L e for e (..., N+1, r) -> (..., N+1, m)."""
        lead = e.shape[:-2]
        return self.inverse.linear_update(self._zeros_u(lead), -e, np.zeros(lead + (self.n,)))[0]

    def apply_inverse_transpose(self, w: np.ndarray) -> np.ndarray:
        """L^T w for w (..., N+1, m) -> (..., N+1, r)."""
        return -self.inverse.linear_update_transpose(w, np.zeros(w.shape[:-2] + (self.n,)))[1]

    # --- the law ----------------------------------------------------------------------------------
    @staticmethod
    def _hold_last(z: np.ndarray) -> np.ndarray:
        """z with its last sample replaced by the one before (S z): u_N acts on no output sample."""
        z = np.array(z, dtype=float)
        z[..., -1, :] = z[..., -2, :]
        return z

    @staticmethod
    def _hold_last_transpose(w: np.ndarray) -> np.ndarray:
        """S^T w: the last sample's weight moves onto the one before."""
        w = np.array(w, dtype=float)
        w[..., -2, :] += w[..., -1, :]
        w[..., -1, :] = 0.0
        return w

    def _smooth(self, z: np.ndarray) -> np.ndarray:
        """S Q S z: Q on the samples the plant sees, u_N repeating u_{N-1} before and after it."""
        return self._hold_last(self._filter(self._hold_last(z)))

    def update(self, u_k, y_k, x0_k) -> tuple[np.ndarray, np.ndarray]:
        """(u_{k+1}, x_{k+1}(0)) = (S Q S (u_k + gamma L e_k), x_k(0)); a leading batch axis is allowed."""
        u = self._check(u_k, "u_k", self.m, "the trial's input samples")
        y = self._check(y_k, "y_k", self.r, "the measured outputs at the sample times")
        x0 = self._check_x0(x0_k, "x0_k")
        return self._smooth(u + self.gamma * self.apply_inverse(self.reference - y)), np.array(x0, dtype=float)

    def linear_update(self, du, dy, dx0) -> tuple[np.ndarray, np.ndarray]:
        """(S Q S (du - gamma L dy), dx0): the law's Jacobian applied to a change of (u_k, y_k, x_k(0)), O(N) products."""
        du = self._check(du, "du", self.m, "an input change")
        dy = self._check(dy, "dy", self.r, "an output change")
        dx0 = self._check_x0(dx0, "dx0")
        return self._smooth(du - self.gamma * self.apply_inverse(dy)), np.array(dx0, dtype=float)

    def linear_update_transpose(self, wu, wx0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(S^T Q^T S^T wu, -gamma L^T S^T Q^T S^T wu, wx0): the transpose of ``linear_update``."""
        wu = self._check(wu, "wu", self.m, "a cotangent of u_{k+1}")
        wx0 = self._check_x0(wx0, "wx0")
        gu = self._hold_last_transpose(wu)
        gu = self._hold_last_transpose(gu if self.q_filter is None else self.q_filter.transpose(gu, axis=-2))
        return gu, -self.gamma * self.apply_inverse_transpose(gu), np.array(wx0, dtype=float)

    def lifted(self) -> tuple[np.ndarray, np.ndarray]:
        """(P_u, P_e) = (S Q S, gamma S Q S L) as dense matrices (vec row-major): small N only."""
        Q = np.eye(self.count) if self.q_filter is None else self.q_filter.matrix(self.count)
        S = np.eye(self.count)
        S[-1] = S[-2]
        Qb = np.kron(S @ Q @ S, np.eye(self.m))
        K_e, _ = self.inverse.affine_map()
        return Qb, self.gamma * Qb @ K_e

    @property
    def causal(self) -> bool:
        """Never: L reads the whole error of the trial (that is what inverting the plant's lag takes)."""
        return False

    @property
    def capabilities(self) -> LawCapabilities:
        """An affine law with an exact transpose and a norm certificate (``local_law``); no gain L."""
        return LawCapabilities(transpose=True, affine=True, local=True, q_filter=self.q_filter)

    # --- the certificate --------------------------------------------------------------------------
    def monotone_norm(self, dy_du: np.ndarray) -> float:
        """||S Q S (I - gamma L J_u)||_2 with Q, ||I - gamma J_u L||_2 on the reached samples without (``dy_du``
        the true J_u, dense)."""
        P_u, P_e = self.lifted()
        if self.q_filter is not None:
            return float(np.linalg.norm(P_u - P_e @ dy_du, 2))
        return reached_norm(np.eye(dy_du.shape[0]) - dy_du @ P_e, reached_samples(dy_du))

    def local_law(self, u, x0, dy_du: np.ndarray, dy_dx0: np.ndarray) -> tuple[InverseLaw, float, bool]:
        """(the law itself, its ``monotone_norm`` on the true plant, False): affine, so it is its own local law."""
        return self, self.monotone_norm(dy_du), False

    def describe(self) -> dict:
        return {"kind": self.kind, "gamma": self.gamma, "R": self.inverse.R.tolist(), "delay": self.inverse.delay,
                "params": self.inverse.params.tolist(), "initial_state": False,
                "q_filter": None if self.q_filter is None else self.q_filter.to_dict()}

    def __repr__(self) -> str:
        q = "" if self.q_filter is None else f", Q={self.q_filter}"
        return f"InverseLaw({self.problem.name!r}, gamma={self.gamma:g}, design tau={self.inverse.delay:g}{q})"
