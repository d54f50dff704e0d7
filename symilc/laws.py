"""The learning laws, each an affine map (u_k, y_k, x_k(0)) -> (u_{k+1}, x_{k+1}(0)) on the sample grid.

The paper's law (5)+(6), with e_k = y_d - y_k and the NOMINAL model's B:

    u_{k+1}(t) = Q[ u_k(t) + B_L(t) (e_k'(t + tau1) + e_k'(t + tau2)) ],   B_L = (B^T B)^{-1} B^T L     (5)
    x_{k+1}(0) = x_k(0) + Itilde L(0) e_k(0),                             Itilde = B (B^T B)^{-1} B^T (6)

(Q is the identity unless a ``q_filter`` is given; (6) can be switched off for a fixed reset.)

Derivatives from samples (``derivative=``):
  "forward" (default, the faithful scheme): d_j = (e[j+1] - e[j]) / dT located at the hold midpoint
      c_j = t_j + dT/2 (j = 0..N-1); the update of u_i is evaluated at s_i = t_i + dT/2, where the held
      u_i acts. With tau1 = tau2 = 0 it is exactly the classic discrete D-type law
      u_{k+1}[i] = u_k[i] + B_L (e[i+1] - e[i]) / dT (times 2, the two terms of (5)).
  "central": d_j = (e[j+1] - e[j-1]) / (2 dT) located at t_j (one-sided at both ends), update evaluated
      at t_i. The central difference reaches half a sample into the future, so it hides half a sample
      of the law's anticipation; its contraction rates are a discretisation artefact, not a remedy.
  e_k'(s) between located samples: linear interpolation. Past the last located sample (s beyond
  T - dT/2, resp. T): the last located derivative is held.

Also, with the same L (so one gain serves every law): the classic D-type (Arimoto) law
u_{k+1}[i] = u_k[i] + B_L(s_i) e_k'(s_i) (tau1 = tau2 = 0, one term), and the sampled P-type law
u_{k+1}[i] = u_k[i] + B_L(t_i) e_k[i+1] (e[i+1] is the first sample the held u_i moves; e[N] for
i = N). The D- and P-type laws default to a fixed reset (``initial_state=False``), as Arimoto's.

Cost: O(N) time and memory per trial. The differences and the interpolation at t + tau_j are sparse
(scipy.sparse) operators with a few entries per row, B_L a product per sample, Q a recursion; one code
path serves one trial and a batch (a leading axis). ``linear_update`` and ``linear_update_transpose``
apply the law's Jacobian and its transpose (the matrix-free verifier); ``lifted`` forms the dense
lifted matrices, for small N only.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp

from symilc.condition import nominal_input_matrix
from symilc.desired import desired_trajectory
from symilc.errors import SymilcTypeError, SymilcValueError
from symilc.gain import Gain, typed_gain
from symilc.law_protocol import LawCapabilities
from symilc.norms import left_inverse
from symilc.problem import parse_delay_bounds
from symilc.qfilter import QFilter, ZeroPhaseFilter

DERIVATIVES = ("forward", "central")


def shift_matrix(located: int, queries: int, offset: float) -> sp.csr_array:
    """Sparse W (queries x located): (W v)[i] = v linearly interpolated at index position i + offset, held past the ends."""
    pos = np.clip(np.arange(queries) + float(offset), 0.0, located - 1.0)
    lo = np.minimum(np.floor(pos).astype(int), max(located - 2, 0))
    frac = pos - lo
    rows = np.arange(queries)
    if located == 1:
        return sp.csr_array((np.ones(queries), (rows, lo)), shape=(queries, located))
    W = sp.csr_array((np.concatenate([1.0 - frac, frac]), (np.tile(rows, 2), np.concatenate([lo, lo + 1]))),
                     shape=(queries, located))
    W.eliminate_zeros()   # an integer offset weighs one neighbour 0: stored, it would read as a dependence
    return W


def _bands(rows: int, cols: int, bands: dict[int, float]) -> sp.csr_array:
    """Sparse rows x cols matrix with the constant value bands[k] on the k-th diagonal."""
    parts = [(np.arange(max(0, -k), min(rows, cols - k)), k, v) for k, v in bands.items()]
    data = np.concatenate([np.full(i.size, v) for i, _, v in parts])
    return sp.csr_array((data, (np.concatenate([i for i, _, _ in parts]), np.concatenate([i + k for i, k, _ in parts]))),
                        shape=(rows, cols))


def forward_differences(count: int, sample_time: float) -> sp.csr_array:
    """Sparse (count-1) x count matrix of (e[j+1] - e[j]) / dT."""
    return _bands(count - 1, count, {1: 1.0 / sample_time, 0: -1.0 / sample_time})


def central_differences(count: int, sample_time: float) -> sp.csr_array:
    """Sparse count x count matrix of (e[j+1] - e[j-1]) / (2 dT), one-sided forward at j = 0 and backward at j = N."""
    D = sp.lil_array(_bands(count, count, {1: 0.5 / sample_time, -1: -0.5 / sample_time}))
    D[0, :2] = np.array([-1.0, 1.0]) / sample_time
    D[count - 1, count - 2:] = np.array([-1.0, 1.0]) / sample_time
    return sp.csr_array(D)


def along_time(op, v: np.ndarray) -> np.ndarray:
    """A (rows x count) matrix applied along the time axis (second to last) of (..., count, width) samples."""
    v = np.asarray(v, dtype=float)
    moved = np.moveaxis(v, -2, 0)
    out = op @ moved.reshape(moved.shape[0], -1)
    return np.moveaxis(np.asarray(out).reshape((op.shape[0],) + moved.shape[1:]), 0, -2)


def as_q_filter(q_filter, problem) -> ZeroPhaseFilter | None:
    """None, a Q-filter (``QFilter``, ``FirstOrderQFilter``), or a cutoff in rad/s (a 4th-order Butterworth at the
    problem's sample time)."""
    if isinstance(q_filter, ZeroPhaseFilter):
        if not np.isclose(q_filter.sample_time, problem.sample_time, rtol=1e-12, atol=0.0):
            raise SymilcValueError("q_filter", f"runs at dT = {q_filter.sample_time:g}, the problem's samples at "
                                   f"dT = {problem.sample_time:g}", "build the filter with the problem's sample_time")
        return q_filter
    if q_filter is None:
        return None
    if isinstance(q_filter, (int, float, np.integer, np.floating)) and not isinstance(q_filter, bool):
        return QFilter(float(q_filter), problem.sample_time, order=4)
    raise SymilcTypeError("q_filter", f"is a {type(q_filter).__name__}",
                          "give None, a cutoff in rad/s, a symilc.QFilter or a symilc.FirstOrderQFilter")


class LearningLaw:
    """Base of the laws: u_{k+1} = Q[u_k + Gamma_i (D e_k)_i], x_{k+1}(0) = x_k(0) + K0 e_k(0).

    Subclasses set the sparse (N+1) x (N+1) operator ``D`` on the error samples and the evaluation
    times ``eval_times`` of Gamma_i = B_L(s_i). ``update`` accepts one trial or a batch (leading axis).

    Parameters
    ----------
    problem : Problem
        The plant and task the law runs on.
    gain : optional
        L (anything ``as_gain`` accepts; default the model's gain).
    q_filter : float or QFilter, optional
        The Q of every update: a cutoff in rad/s (Butterworth(4)) or a QFilter (default none).
    initial_state : bool
        Learn x(0) by (6) (default True).
    """

    kind = "base"

    def __init__(self, problem, gain=None, *, q_filter=None, initial_state: bool = True):
        self.gain: Gain = typed_gain(gain, problem)
        self.q_filter = as_q_filter(q_filter, problem)
        self._take_task(problem, initial_state)
        plant = problem.plant
        self.params = plant.nominal_params
        # a state-dependent B(x, t) is taken along the nominal x_d, found once
        self._desired = desired_trajectory(problem) if plant.state_dependent_B else None
        self.itilde = left_inverse(self.nominal_B(np.array([0.0])), [0.0])[1][0]
        self.x0_gain = self.itilde @ self.gain(0.0) if self.initial_state else np.zeros((self.n, self.r))
        self.D = self.derivative_operator()
        self.Gamma = self.learning_matrix(self.eval_times())

    def _take_task(self, problem, initial_state: bool) -> None:
        """What every law keeps of its task: the problem, n, m, r, count = N + 1, the y_d samples and
        whether x(0) is learned (subclasses without a gain, such as the model-based laws, call this alone)."""
        self.problem = problem
        plant = problem.plant
        self.n, self.m, self.r = plant.n, plant.m, plant.r
        self.count = problem.N + 1
        self.reference = problem.reference_samples()
        self.initial_state = bool(initial_state)

    # --- pieces -----------------------------------------------------------------------------------
    def nominal_B(self, times: np.ndarray) -> np.ndarray:
        """The nominal model's B at the given times, shape (len, n, m) (a state-dependent B along x_d)."""
        return nominal_input_matrix(self.problem, times, self._desired)

    def learning_matrix(self, times: np.ndarray) -> np.ndarray:
        """B_L(s) = (B^T B)^{-1} B^T L(s) at the given times, shape (len, m, r)."""
        return left_inverse(self.nominal_B(times), times)[0] @ self.gain.evaluate(times)

    def derivative_operator(self) -> sp.csr_array:  # pragma: no cover - abstract
        raise NotImplementedError

    def eval_times(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    # --- the update -------------------------------------------------------------------------------
    def _check(self, value, field: str, width: int, what: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.ndim >= 1 and arr.shape[-1] != width and width == 1:
            arr = arr[..., None]
        if arr.ndim < 2 or arr.shape[-2:] != (self.count, width):
            raise SymilcValueError(field, f"has shape {arr.shape}",
                                   f"give {what}: shape ({self.count}, {width}), one row per sample time t_i = i dT")
        return arr

    def _check_x0(self, value, field: str) -> np.ndarray:
        x0 = np.asarray(value, dtype=float)
        if x0.shape[-1:] != (self.n,):
            raise SymilcValueError(field, f"has shape {x0.shape}", f"give the trial's initial state: {self.n} numbers")
        return x0

    def _filter(self, u: np.ndarray) -> np.ndarray:
        return u if self.q_filter is None else self.q_filter(u, axis=-2)

    def update(self, u_k, y_k, x0_k) -> tuple[np.ndarray, np.ndarray]:
        """(u_{k+1}, x_{k+1}(0)) from trial k's input samples (N+1, m), measured outputs (N+1, r), x_k(0) (n,).

        Affine in (u_k, y_k, x0_k); a leading batch axis on all three is allowed.
        """
        u = self._check(u_k, "u_k", self.m, "the trial's input samples")
        y = self._check(y_k, "y_k", self.r, "the measured outputs at the sample times")
        x0 = self._check_x0(x0_k, "x0_k")
        e = self.reference - y
        u_next = self._filter(u + np.einsum("imr,...ir->...im", self.Gamma, along_time(self.D, e)))
        x0_next = x0 + np.einsum("nr,...r->...n", self.x0_gain, e[..., 0, :])
        return u_next, x0_next

    def linear_update(self, du, dy, dx0) -> tuple[np.ndarray, np.ndarray]:
        """The law's Jacobian applied to a change (du, dy, dx0) of (u_k, y_k, x_k(0)), O(N).

        Returns
        -------
        (du_next, dx0_next) : Q[du - Gamma D dy] and dx0 - K0 dy[0] (the law without y_d).
        """
        du = self._check(du, "du", self.m, "an input change")
        dy = self._check(dy, "dy", self.r, "an output change")
        dx0 = self._check_x0(dx0, "dx0")
        du_next = self._filter(du - np.einsum("imr,...ir->...im", self.Gamma, along_time(self.D, dy)))
        return du_next, dx0 - np.einsum("nr,...r->...n", self.x0_gain, dy[..., 0, :])

    def linear_update_transpose(self, wu, wx0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The transpose of ``linear_update`` applied to (wu, wx0), shapes (N+1, m) and (n,), O(N).

        Returns
        -------
        (gu, gy, gx0) : Q^T wu, -D^T Gamma^T Q^T wu - e_0 (K0^T wx0), and wx0.
        """
        wu = self._check(wu, "wu", self.m, "a cotangent of u_{k+1}")
        wx0 = self._check_x0(wx0, "wx0")
        gu = wu if self.q_filter is None else self.q_filter.transpose(wu, axis=-2)
        gy = -along_time(self.D.T, np.einsum("imr,...im->...ir", self.Gamma, gu))
        gy[..., 0, :] -= np.einsum("nr,...n->...r", self.x0_gain, wx0)
        return gu, gy, wx0.copy()

    @property
    def capabilities(self) -> LawCapabilities:
        """The law protocol's optional parts (``symilc.law_protocol``): an affine law with an exact transpose."""
        return LawCapabilities(transpose=True, causal=self.causal, affine=True, gain=self.gain, q_filter=self.q_filter)

    @property
    def causal(self) -> bool:
        """u_{k+1}[i] reads e_k only up to sample i + 1 (no Q, D reaching at most one sample ahead), so the
        trial-to-trial map is block-lower-triangular and its eigenvalues are those of its diagonal blocks."""
        D = self.D.tocoo()
        ahead = (D.col - D.row)[D.data != 0]   # the structure is where D is nonzero, not what sparse stores
        return self.q_filter is None and (ahead.size == 0 or int(np.max(ahead)) <= 1)

    def lifted(self) -> tuple[np.ndarray, np.ndarray]:
        """(P_u, P_e) with vec(u_{k+1}) = P_u vec(u_k) + P_e vec(e_k), vec row-major over (N+1, m) / (N+1, r).

        Dense ((N+1) m)^2 matrices: for small N only (the verifier's dense path and tests).
        """
        Q = np.eye(self.count) if self.q_filter is None else self.q_filter.matrix(self.count)
        Qb = np.kron(Q, np.eye(self.m))
        G = np.zeros((self.count * self.m, self.count * self.r))
        for i in range(self.count):
            G[i * self.m:(i + 1) * self.m, i * self.r:(i + 1) * self.r] = self.Gamma[i]
        return Qb, Qb @ G @ np.kron(self.D.toarray(), np.eye(self.r))

    def describe(self) -> dict:
        return {"kind": self.kind, "gain": self.gain.to_dict(), "initial_state": self.initial_state,
                "q_filter": None if self.q_filter is None else self.q_filter.to_dict(), **self._options()}

    def _options(self) -> dict:
        return {}

    def __repr__(self) -> str:
        q = "" if self.q_filter is None else f", Q={self.q_filter}"
        return f"{type(self).__name__}({self.problem.name!r}, {self.gain}{q}, initial_state={self.initial_state})"


class DifferenceLaw(LearningLaw):
    """The laws on e_k' from sample differences: u_{k+1} = Q[u_k + B_L(s) sum_j e_k'(s + shift_j)] (+ (6)).

    ``derivative`` "forward" or "central" (module docstring); ``shifts`` the times added to s.
    """

    def __init__(self, problem, gain=None, *, q_filter=None, initial_state: bool = True, derivative: str = "forward",
                 shifts: tuple[float, ...] = (0.0,)):
        if derivative not in DERIVATIVES:
            raise SymilcValueError("derivative", f"is {derivative!r}", f"use one of {', '.join(DERIVATIVES)}")
        self.derivative = derivative
        self.shifts = tuple(float(s) for s in shifts)
        super().__init__(problem, gain, q_filter=q_filter, initial_state=initial_state)

    def eval_times(self) -> np.ndarray:
        dT = self.problem.sample_time
        return self.problem.timepts + (0.5 * dT if self.derivative == "forward" else 0.0)

    def derivative_operator(self) -> sp.csr_array:
        count, dT = self.count, self.problem.sample_time
        if self.derivative == "forward":
            diff = forward_differences(count, dT)
        else:
            diff = central_differences(count, dT)
        return sp.csr_array(sum(shift_matrix(diff.shape[0], count, tau / dT) @ diff for tau in self.shifts))

    def _options(self) -> dict:
        return {"derivative": self.derivative}


class PaperLaw(DifferenceLaw):
    """The paper's anticipatory law (5)+(6) with the estimated bounds (tau1, tau2) (default: the problem's).

    Parameters
    ----------
    problem, gain, q_filter, initial_state
        As for ``LearningLaw``.
    derivative : str
        "forward" or "central" differences of e_k (module docstring).
    delay_bounds : (float, float), optional
        The (tau1, tau2) the law anticipates with (default the problem's).
    """

    kind = "paper"

    def __init__(self, problem, gain=None, *, q_filter=None, initial_state: bool = True, derivative: str = "forward",
                 delay_bounds: tuple[float, float] | None = None):
        shifts = parse_delay_bounds(problem.delay_bounds if delay_bounds is None else delay_bounds, problem.horizon)
        super().__init__(problem, gain, q_filter=q_filter, initial_state=initial_state, derivative=derivative,
                         shifts=shifts)

    @property
    def capabilities(self) -> LawCapabilities:
        """As ``LearningLaw``'s, anticipating by (tau1, tau2): the frozen-time factor r(w) applies."""
        return replace(super().capabilities, anticipation=self.shifts)

    def _options(self) -> dict:
        return {"derivative": self.derivative, "delay_bounds": list(self.shifts)}


class DTypeLaw(DifferenceLaw):
    """Arimoto's classic D-type law u_{k+1} = Q[u_k + B_L e_k'] (no anticipation, one term).

    Parameters
    ----------
    problem, gain, q_filter, derivative
        As for ``PaperLaw``.
    initial_state : bool
        Learn x(0) by (6) (default False: the classic law keeps x(0)).
    """

    kind = "d"

    def __init__(self, problem, gain=None, *, q_filter=None, initial_state: bool = False, derivative: str = "forward"):
        super().__init__(problem, gain, q_filter=q_filter, initial_state=initial_state, derivative=derivative)


class PTypeLaw(LearningLaw):
    """The sampled P-type law u_{k+1}[i] = Q[u_k[i] + B_L(t_i) e_k[i + lead]] (e[N] held for i + lead > N).

    ``lead`` = 1 (default) reads the first sample the held u_i moves; a lead of a few samples more is the
    non-causal "lead" design of heuristic ILC, which compensates the plant's lag (its map is then no longer
    block-lower-triangular: ``causal`` is False).

    Parameters
    ----------
    problem, gain, q_filter
        As for ``LearningLaw``.
    initial_state : bool
        Learn x(0) by (6) (default False).
    lead : int
        Samples ahead the error is read, >= 1.
    """

    kind = "p"

    def __init__(self, problem, gain=None, *, q_filter=None, initial_state: bool = False, lead: int = 1):
        if isinstance(lead, bool) or not isinstance(lead, (int, np.integer)) or lead < 1:
            raise SymilcValueError("lead", f"is {lead!r}", "give a whole number of samples >= 1")
        self.lead = int(lead)
        super().__init__(problem, gain, q_filter=q_filter, initial_state=initial_state)

    def eval_times(self) -> np.ndarray:
        return self.problem.timepts

    def derivative_operator(self) -> sp.csr_array:
        return shift_matrix(self.count, self.count, float(self.lead))

    def _options(self) -> dict:
        return {"lead": self.lead}


LAWS = {"paper": PaperLaw, "d": DTypeLaw, "p": PTypeLaw}


def make_law(kind: str, problem, gain=None, **options) -> LearningLaw:
    """A law by name: "paper" (5)+(6), "d" (classic D-type), "p" (P-type).

    Parameters
    ----------
    kind : str
        "paper" (``PaperLaw``), "d" (``DTypeLaw``) or "p" (``PTypeLaw``).
    problem : Problem
        The problem the law learns.
    gain : optional
        Anything ``as_gain`` accepts; None means the model's gain.
    **options
        Passed to the law's constructor (e.g. ``q_filter=10.0``).

    Returns
    -------
    LearningLaw
        The law; an unknown ``kind`` is a SymilcValueError naming "law".
    """
    if kind not in LAWS:
        raise SymilcValueError("law", f"{kind!r} is unknown", f"use one of {', '.join(LAWS)}")
    return LAWS[kind](problem, gain, **options)
