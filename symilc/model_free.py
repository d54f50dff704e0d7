"""The model-free gradient law: the gradient J^T e_k measured on the plant by two extra experiments.

Huo et al.'s model-free gradient ILC (IterativeLearningControl2.jl's ``ModelFreeILC``) needs no model at
all, which on real hardware is the reason to choose it. With R the time reversal of the samples
((R v)[i] = v[N - i]), every update runs, besides trial k itself,

    experiment 1:  u_hat = the time mean of u_k (per input), held over the trial     -> y_hat
    experiment 2:  u_tilde = u_hat + alpha R e_k                                      -> y_tilde

and then u_{k+1} = u_k + (beta / alpha) R (y_tilde - y_hat), x_{k+1}(0) = x_k(0) (a fixed reset).
y_tilde - y_hat = J alpha R e_k + O(alpha^2) with J the plant's lifted map at u_hat, so the step is
beta R J R e_k; for a time-invariant linear plant R J R = J^T exactly (J is lower triangular Toeplitz), so
the law is gradient ILC on the true plant: u_{k+1} = u_k + beta J^T e_k, monotone in ||e||_2 for
0 < beta ||J||_2^2 < 2. It needs as many inputs as outputs (alpha R e_k is applied as an input).

Each update costs 2 experiments on the plant (``capabilities().extra_trials``): ``learn`` runs them on the
simulated plant and counts them (``ILCResult.metadata["experiments"]``), ``next_trial`` writes them as trial
files for a real machine and takes their measurements back.

Its certificate is that of the affine law it equals near the fixed point on the true plant (``local_law``):
u_{k+1} = u_k + beta R J R e_k with J the true plant's lifted map along x_d, u_d (exact for time-invariant
linear plants; otherwise J is taken along u_d instead of at the constant u_hat), and the error-map norm
||I - beta J R J R||_2 on the samples the inputs reach.
"""

from __future__ import annotations

import numpy as np

from symilc.errors import SymilcValueError
from symilc.law_protocol import LawCapabilities
from symilc.laws import LearningLaw
from symilc.model_certificate import reached_norm, reached_samples
from symilc.problem import as_floats, check_problem

EXPERIMENTS = 2   # extra experiments per update: the mean input and the mean input plus the reversed error


def _positive(value, field: str, what: str) -> float:
    x = float(as_floats(value, field, f"give {what}"))
    if not (np.isfinite(x) and x > 0):
        raise SymilcValueError(field, f"is {x}", f"give {what}")
    return x


class ModelFreeLaw(LearningLaw):
    """u_{k+1} = u_k + (beta / alpha) R (y_tilde - y_hat) from two experiments per update (module doc).

    Parameters
    ----------
    problem : Problem
        The plant and task (m = r: as many inputs as outputs).
    step : float
        beta, the gradient step (monotone for the exact linear plant when 0 < beta ||J||_2^2 < 2).
    perturbation : float
        alpha, the scale of the reversed error applied in the second experiment (default 1).
    """

    kind = "model-free"

    def __init__(self, problem, *, step: float, perturbation: float = 1.0):
        problem = check_problem(problem)
        self._take_task(problem, False)
        if self.m != self.r:
            raise SymilcValueError("law", f"model-free needs as many inputs as outputs (m = {self.m}, r = {self.r})",
                                   "use a model-based law (noilc, newton, gradient) for this plant")
        self.step = _positive(step, "step", "the gradient step beta > 0")
        self.perturbation = _positive(perturbation, "perturbation", "the perturbation scale alpha > 0")
        self.gain, self.q_filter = None, None

    @property
    def capabilities(self) -> LawCapabilities:
        """Certified through its affine twin (``local_law``); each update needs ``EXPERIMENTS`` extra trials."""
        return LawCapabilities(local=True, extra_trials=EXPERIMENTS)

    @property
    def causal(self) -> bool:
        """Never: the reversed error makes u_{k+1}[i] read e_k at every sample."""
        return False

    # --- the experiments ----------------------------------------------------------------------------
    def experiment_inputs(self, u_k, y_k, x0_k) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(u_hat, x0_k), (u_hat + alpha R e_k, x0_k)]: the two experiments of the update from trial k (batch ok)."""
        u = self._check(u_k, "u_k", self.m, "the trial's input samples")
        y = self._check(y_k, "y_k", self.r, "the measured outputs at the sample times")
        x0 = self._check_x0(x0_k, "x0_k")
        mean = np.broadcast_to(np.mean(u, axis=-2, keepdims=True), u.shape).copy()
        reversed_error = np.flip(self.reference - y, axis=-2)
        return [(mean, np.array(x0, dtype=float)), (mean + self.perturbation * reversed_error, np.array(x0, dtype=float))]

    def update(self, u_k, y_k, x0_k, experiments=None) -> tuple[np.ndarray, np.ndarray]:
        """(u_{k+1}, x_{k+1}(0)) from trial k and the measured outputs [y_hat, y_tilde] of its two experiments.

        ``experiments`` is required: the law learns from them, not from a model (``experiment_inputs`` says what
        to run; ``symilc.learn`` and ``symilc.next_trial`` run or ask for them).
        """
        u = self._check(u_k, "u_k", self.m, "the trial's input samples")
        self._check(y_k, "y_k", self.r, "the measured outputs at the sample times")
        x0 = self._check_x0(x0_k, "x0_k")
        if experiments is None or len(experiments) != EXPERIMENTS:
            raise SymilcValueError("experiments", "are missing" if experiments is None else
                                   f"are {len(experiments)} outputs", f"give the measured outputs of the law's "
                                   f"{EXPERIMENTS} experiments (law.experiment_inputs says what to run)")
        y_hat, y_tilde = (self._check(y, "experiments", self.r, "an experiment's measured outputs") for y in experiments)
        change = np.flip(y_tilde - y_hat, axis=-2)
        return u + (self.step / self.perturbation) * change, np.array(x0, dtype=float)

    # --- the certificate ----------------------------------------------------------------------------
    def reversed_map(self, dy_du: np.ndarray) -> np.ndarray:
        """R J R for the lifted J (count r x count m, vec row-major): the gradient the experiments measure."""
        count = self.count
        order = np.arange(count)[::-1]
        rows = (order[:, None] * self.r + np.arange(self.r)).reshape(-1)
        cols = (order[:, None] * self.m + np.arange(self.m)).reshape(-1)
        return dy_du[np.ix_(rows, cols)]

    def local_law(self, u, x0, dy_du: np.ndarray, dy_dx0: np.ndarray) -> tuple[GradientTwin, float, bool]:
        """(the affine law u + beta R J R e, ||I - beta J R J R||_2 on the reached samples, False)."""
        K = self.step * self.reversed_map(dy_du)
        norm = reached_norm(np.eye(dy_du.shape[0]) - dy_du @ K, reached_samples(dy_du))
        return GradientTwin(self, K), norm, False

    def describe(self) -> dict:
        return {"kind": self.kind, "step": self.step, "perturbation": self.perturbation, "initial_state": False,
                "experiments_per_update": EXPERIMENTS}

    def __repr__(self) -> str:
        return f"ModelFreeLaw({self.problem.name!r}, step={self.step:g}, perturbation={self.perturbation:g})"


class GradientTwin:
    """The affine law u_{k+1} = u_k + K (y_d - y_k), x_{k+1}(0) = x_k(0), with K = beta R J R (dense): the model-free
    law near its fixed point on the plant whose J it was given."""

    def __init__(self, law: ModelFreeLaw, K: np.ndarray):
        self.law, self.K = law, K

    @property
    def capabilities(self) -> LawCapabilities:
        return LawCapabilities(affine=True)

    def update(self, u_k, y_k, x0_k) -> tuple[np.ndarray, np.ndarray]:
        law = self.law
        u = law._check(u_k, "u_k", law.m, "the trial's input samples")
        e = law.reference - law._check(y_k, "y_k", law.r, "the measured outputs")
        step = np.einsum("ij,...j->...i", self.K, e.reshape(e.shape[:-2] + (-1,))).reshape(u.shape)
        return u + step, np.array(law._check_x0(x0_k, "x0_k"), dtype=float)
