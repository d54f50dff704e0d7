"""Dense spectra and certificates of a formed lifted map M (small N).

Lifted maps of causal learning laws are block-lower-triangular and highly defective, so a plain
LAPACK eigenvalue call is unreliable on them (perturbations of size eps move an eigenvalue of a
Jordan block of size d by eps^(1/d)). Here:

- ``block_structure``: the finest partition of the indices into consecutive blocks in which M is
  block-lower-triangular; the eigenvalues are those of the diagonal blocks (``causal_eigenvalues``).
- ``gelfand_estimate``: (||M^{2K}|| / ||M^K||)^{1/K} by repeated squaring (normalized at every
  squaring, so rounding perturbs the powers relatively, not M itself); it tends to the spectral radius.
- ``first_contractive_power``: the first k with ||M^k||_2 < (1 - margin)^k, a certificate of convergence
  (``Budget.certificate_margin``: the bound must clear 1 by the computed M's own error).
- ``neutral_modes``: the eigenvalue-1 structure (a family of fixed points, a Jordan block, a drift).

Defaults of the numerical knobs are ``Budget``'s (one place); ``analyze`` and ``neutral_modes`` take the Budget.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from symilc.errors import SymilcValueError
from symilc.lifted.budget import Budget, legacy_budget
from symilc.lifted.decision import Certificate, NeutralFact, RadiusFact, clears_margin, goal_text


def one_blas_thread() -> threadpool_limits:
    """A context in which BLAS and LAPACK run on one thread (the caller's limits come back on exit).

    A verdict's numbers must not depend on the machine's cores, on ``OPENBLAS_NUM_THREADS`` or on the limits a
    caller set: a product or an eigenvalue split over two threads sums in another order than on one (the n > m
    plant's sampled map at N = 60 gives the radius 0.7853553390592715 on one thread and ...729 on two), and a
    threshold on the last digits (the ties of the worst scenario, ARPACK converging within its budget of products,
    a condition number proving a block's radius) then turns them into another method or another scenario. One
    thread is also the fastest on the formed maps' sizes (at most ``Budget.operator_size``) where cores are shared.
    """
    return threadpool_limits(limits=1, user_api="blas")


def on_one_blas_thread(function):
    """``function`` run inside ``one_blas_thread()`` (its name, signature and docstring kept): the entry points whose
    numbers a verdict reads (``verify``, ``sampled_map``), so a map computed by a study or a comparison has the
    digits verify's has."""
    @functools.wraps(function)
    def wrapped(*args, **kwargs):
        with one_blas_thread():
            return function(*args, **kwargs)

    return wrapped


def _square(M) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or not np.all(np.isfinite(M)):
        raise SymilcValueError("M", f"has shape {M.shape} or non-finite entries", "give a finite square matrix")
    return M


def norm2(M) -> float:
    """The spectral norm ||M||_2 (largest singular value)."""
    M = _square(M)
    return float(np.linalg.norm(M, 2)) if M.size else 0.0


def block_structure(M, tol: float = 0.0) -> list[tuple[int, int]]:
    """Consecutive index blocks [start, stop) making M block-lower-triangular, as fine as possible.

    An entry |M[i, j]| > tol * max|M| with j > i forbids a block boundary in (i, j].
    """
    M = _square(M)
    size = M.shape[0]
    if size == 0:
        return []
    scale = float(np.max(np.abs(M))) or 1.0
    big = np.abs(np.triu(M, 1)) > tol * scale
    reach = np.where(big.any(axis=1), size - 1 - np.argmax(big[:, ::-1], axis=1), np.arange(size))
    reach = np.maximum.accumulate(reach)
    blocks, start = [], 0
    for i in range(size):
        if reach[i] <= i:
            blocks.append((start, i + 1))
            start = i + 1
    return blocks


def causal_eigenvalues(M, blocks=None, tol: float = 0.0) -> np.ndarray:
    """Eigenvalues of M from its diagonal blocks (exact for a block-lower-triangular M)."""
    M = _square(M)
    blocks = block_structure(M, tol) if blocks is None else blocks
    parts = [np.linalg.eigvals(M[a:b, a:b]) for a, b in blocks]
    return np.concatenate(parts) if parts else np.zeros(0)


def conditioned_radius(M, tol: float) -> tuple[float, float] | None:
    """(radius, error bound) of M from LAPACK's eigenvalues when their condition numbers prove it to ``tol``
    (relative), else None.

    The computed eigenvalues are exact for a matrix within about eps ||M|| of M, so lambda_i is off by at most
    e_i = eps ||M||_F / s_i to first order, s_i = |y_i^H x_i| / (||y_i|| ||x_i||) the cosine of its left and right
    eigenvectors (LAPACK's own error bound, EPS * ANORM / RCONDE, Users' Guide section 4.8). The radius is proved
    when every |lambda_i| + e_i stays within ``tol`` max|lambda| of the largest |lambda|: a defective or nearly
    defective M (s_i near 0: a Jordan block, whose eigenvalues rounding moves by eps^(1/d)) fails that, and its
    radius must come from elsewhere."""
    import scipy.linalg

    M = _square(M)
    if M.size == 0:
        return 0.0, 0.0
    vals, left, right = scipy.linalg.eig(M, left=True, right=True)
    cosines = np.abs(np.sum(left.conj() * right, axis=0)) / (np.linalg.norm(left, axis=0)
                                                            * np.linalg.norm(right, axis=0))
    with np.errstate(divide="ignore"):
        errors = np.finfo(float).eps * float(np.linalg.norm(M)) / cosines
    radius = float(np.max(np.abs(vals)))
    reach = float(np.max(np.abs(vals) + errors))
    if not np.isfinite(reach) or reach - radius > tol * max(radius, np.finfo(float).tiny):
        return None
    return radius, reach - radius


def gelfand_estimate(M, squarings: int = Budget.squarings) -> tuple[float, np.ndarray]:
    """(||M^{2K}|| / ||M^K||)^{1/K} for K = 2^(squarings-1), and the estimates for K = 1, 2, 4, ...

    Frobenius norms (every norm has the same limit, the spectral radius; this one needs no SVD);
    each power is renormalized, so no overflow. 0 for a nilpotent M.
    """
    M = _square(M)
    if M.size == 0:
        return 0.0, np.zeros(0)
    n0 = float(np.linalg.norm(M))
    if n0 == 0.0:
        return 0.0, np.zeros(0)
    P, logs = M / n0, [np.log(n0)]
    for _ in range(int(squarings)):
        P = P @ P
        nrm = float(np.linalg.norm(P))
        if nrm == 0.0:
            return 0.0, np.zeros(0)
        logs.append(2 * logs[-1] + np.log(nrm))
        P = P / nrm
    if len(logs) < 2:
        return 0.0, np.zeros(0)
    logs = np.array(logs)
    K = 2.0 ** np.arange(len(logs) - 1)
    estimates = np.exp((logs[1:] - logs[:-1]) / K)
    return float(estimates[-1]), estimates


def _below(P: np.ndarray, goal: float) -> bool:
    """||P||_2 < ``goal``, decided by a Cholesky factorization of goal^2 I - P^T P (an SVD only when it is too close
    to call)."""
    S = goal * goal * np.eye(P.shape[1]) - P.T @ P
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return False
    if np.min(np.abs(np.diag(L))) ** 2 > 1e-10 * P.shape[1]:
        return True
    return norm2(P) < goal


def contractive_power_of_two(M, kmax: int = Budget.kmax, margin: float = Budget.certificate_margin) -> int | None:
    """Some k = 2^j <= kmax with ||M^k||_2 < (1 - ``margin``)^k (by repeated squaring: about log2 k products), or None.

    A cheaper certificate than ``first_contractive_power`` when the first such k is not needed. ``margin``: how far
    below 1 the bound must be (``Budget.certificate_margin``, the computed M's own error): a certificate proves a rate
    rho(M) <= 1 - margin."""
    P, k = _square(M).copy(), 1
    while k <= kmax:
        goal = (1.0 - margin) ** k
        if np.linalg.norm(P) < goal:                     # Frobenius >= 2-norm
            return k
        if np.max(np.linalg.norm(P, axis=0)) < goal and _below(P, goal):   # a column of norm >= goal: not below it
            return k
        if not np.all(np.isfinite(P)) or np.linalg.norm(P) > 1e150:
            return None
        P, k = P @ P, 2 * k
    return None


def first_contractive_power(M, kmax: int = Budget.kmax, margin: float = Budget.certificate_margin) -> int | None:
    """The first k <= kmax with ||M^k||_2 < (1 - ``margin``)^k, or None.

    ``margin`` (``Budget.certificate_margin``): the computed M's own error, which the bound must clear, so that the
    certificate proves a rate rho(M) <= 1 - margin (a norm of 1 - 6e-16 is rounding, not a contraction).
    Cheap bounds skip most SVDs: sqrt(||P||_1 ||P||_inf) >= ||P||_2 >= ||P v|| for the unit vector v
    that a few power steps on P^T P (warm-started from the previous power's) produce; the exact 2-norm
    is computed only when that lower bound is below the goal.
    """
    M = _square(M)
    P = M.copy()
    v = np.ones(M.shape[0]) / np.sqrt(max(M.shape[0], 1))
    for k in range(1, int(kmax) + 1):
        goal = (1.0 - margin) ** k
        A = np.abs(P)
        if np.sqrt(A.sum(axis=0).max() * A.sum(axis=1).max()) < goal:
            return k
        for _ in range(4):
            w = P.T @ (P @ v)
            nw = np.linalg.norm(w)
            if nw == 0.0 or not np.isfinite(nw):
                break
            v = w / nw
        lower = np.linalg.norm(P @ v)
        if not np.isfinite(lower) or lower > 1e150:
            return None
        if lower < goal and _below(P, goal):
            return k
        P = P @ M
    return None


@dataclass(frozen=True)
class LiftedAnalysis:
    """Spectral facts of one lifted map M (or a part of it).

    ``radius``: a ``RadiusFact``: from the diagonal blocks when the largest block is at most ``Budget.small_block``
    (method "diagonal blocks", ``block_radius``), else the Gelfand estimate ("gelfand"; ``block_radius`` is then
    None: a LAPACK call on a large defective block is not to be trusted); on the matrix-free path ARPACK's value or
    the power iteration's estimate. ``lapack_radius`` (on request) is numpy's eigenvalue call on all of M, kept to
    show how far off it is. ``first_k``: a k with ||M^k||_2 < 1 (``first_k_exact``: the first one; ``weight``
    lambda > 0: in the weighted norm ||W M^k W^-1||_2, W = e^(-lambda t)), ``certified_norm`` its bound where one
    was computed, ``kmax`` the largest power the search looked at; ``blocks``: M is block-lower-triangular and
    first_k certifies its u block (the x0 block, n x n, is certified formed), which bounds its spectrum below 1.
    ``margin``: the ``Budget.certificate_margin`` the certificate search cleared 1 by (so "monotone" too).
    """

    radius: RadiusFact
    block_radius: float | None
    block_sizes: list[int]
    gelfand: float
    gelfand_history: np.ndarray
    lapack_radius: float | None
    norm: float | None
    first_k: int | None
    size: int
    first_k_exact: bool = True
    weight: float = 0.0
    kmax: int = Budget.kmax
    certified_norm: float | None = None
    blocks: bool = False   # block-lower-triangular: first_k certifies the u block, the x0 block is certified formed
    margin: float = Budget.certificate_margin

    @property
    def spectral_radius(self) -> float:
        return self.radius.value

    @property
    def radius_source(self) -> str:
        """The radius's method and note, for people."""
        return self.radius.method + (f" ({self.radius.note})" if self.radius.note else "")

    @property
    def certificate_fact(self) -> Certificate | None:
        """The typed certificate, or None."""
        if self.first_k is None:
            return None
        if self.blocks:
            return Certificate("diagonal blocks", int(self.first_k), self.certified_norm, float(self.weight),
                               bool(self.first_k_exact), self.margin)
        return Certificate("weighted 2-norm" if self.weight else "2-norm", int(self.first_k), self.certified_norm,
                           float(self.weight), bool(self.first_k_exact), self.margin)

    def certificate(self) -> str:
        """The convergence certificate in words (the search's limit when there is none)."""
        cert = self.certificate_fact
        return (f"no k <= {self.kmax} with ||M^k||_2 < {goal_text(self.margin, 'k')}" if cert is None else
                cert.describe())

    @property
    def converges(self) -> bool:
        """Asymptotic convergence of z_{k+1} = M z_k: certified when some ||M^k||_2 < (1 - margin)^k."""
        return self.first_k is not None

    @property
    def monotone(self) -> bool | None:
        """Monotonic convergence in the 2-norm: ||M||_2 <= 1 - margin (None when the norm was not computed)."""
        return None if self.norm is None else clears_margin(self.norm, self.margin)


def _block_radius(M: np.ndarray, blocks: list[tuple[int, int]], budget: Budget) -> tuple[float, str] | None:
    """(radius, note) from the diagonal blocks: LAPACK on blocks up to ``budget.small_block``, and on larger ones
    where ``conditioned_radius`` proves their radius to ``budget.eig_tol``; None where a large block fails that."""
    radius, bound = 0.0, 0.0
    for a, b in blocks:
        if b - a <= budget.small_block:
            eig = np.linalg.eigvals(M[a:b, a:b])
            radius = max(radius, float(np.max(np.abs(eig))) if eig.size else 0.0)
            continue
        found = conditioned_radius(M[a:b, a:b], budget.eig_tol)
        if found is None:
            return None
        radius, bound = max(radius, found[0]), max(bound, found[1])
    largest = max((b - a for a, b in blocks), default=0)
    note = (f"LAPACK on a {largest} x {largest} block, proved by its eigenvalues' condition numbers to {bound:.1e}"
            if largest > budget.small_block else "")
    return radius, note


def analyze(M, budget: Budget | None = None, tol: float = 0.0, certify: bool = True, lapack: bool = False, *,
            kmax: int | None = None, squarings: int | None = None, small_block: int | None = None) -> LiftedAnalysis:
    """Spectral radius (diagonal blocks: LAPACK on the small ones, and on the large ones where their eigenvalues'
    condition numbers prove it, ``conditioned_radius``; else the Gelfand estimate) and, with ``certify``, the 2-norm
    and the first contractive power up to ``budget.kmax``. ``kmax``, ``squarings``, ``small_block`` (or an int
    ``budget``, kmax's old place) are deprecated: they replace those fields of the Budget."""
    budget = legacy_budget(budget, "analyze", kmax=kmax, squarings=squarings, small_block=small_block)
    M = _square(M)
    blocks = block_structure(M, tol)
    sizes = [b - a for a, b in blocks]
    found = _block_radius(M, blocks, budget)
    block_radius = None if found is None else found[0]
    gelfand, history = gelfand_estimate(M, budget.squarings)
    radius = (RadiusFact(gelfand, "gelfand", True) if found is None else
              RadiusFact(found[0], "diagonal blocks", True, found[1]))
    lapack = (float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0) if lapack else None
    first_k = (first_contractive_power(M, budget.kmax, budget.certificate_margin)
               if certify and (radius.value < 1.0 or gelfand < 1.0) else None)
    return LiftedAnalysis(radius, block_radius, sizes, gelfand, history, lapack, norm2(M) if certify else None,
                          first_k, M.shape[0], kmax=budget.kmax, margin=budget.certificate_margin)


def compose_trial_map(law_jac: dict, dy_du: np.ndarray, dy_dx0: np.ndarray) -> np.ndarray:
    """The trial-to-trial Jacobian of z = (x0, vec u) for z_{k+1} = law(u_k, y(u_k, x0_k), x0_k).

    ``law_jac`` holds the law's Jacobians "u_u", "u_y", "u_x0", "x0_u", "x0_y", "x0_x0" (outputs
    flattened row-major by sample); ``dy_du`` ((N+1) r, (N+1) m) and ``dy_dx0`` ((N+1) r, n) the trial's.
    """
    top = np.hstack([law_jac["x0_x0"] + law_jac["x0_y"] @ dy_dx0, law_jac["x0_u"] + law_jac["x0_y"] @ dy_du])
    bottom = np.hstack([law_jac["u_x0"] + law_jac["u_y"] @ dy_dx0, law_jac["u_u"] + law_jac["u_y"] @ dy_du])
    return np.vstack([top, bottom])


def irrelevant_coordinates(M: np.ndarray, G: np.ndarray, tol: float = 0.0,
                           fixed_tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates of z that cannot matter for the error e = y_d - G z: (fixed, silent) boolean masks.

    fixed: row j of M is e_j^T (z_j never changes, e.g. x_k(0) under a fixed reset); silent: z_j
    reaches neither the output (G[:, j] = 0) nor any other kept coordinate (M[i, j] = 0, i != j),
    e.g. the last input sample under a zero-order hold. Their eigenvalues (M[j, j]) are left out of
    the output-relevant spectrum; the rule is applied until nothing changes. The zeros are
    structural, hence exact in Jacobians by differences or AD: ``tol`` is absolute (default 0);
    a fixed row is e_j up to the rounding of (x + 1) - x in the law's basis differences (``fixed_tol``).
    """
    size = M.shape[0]
    scale = gscale = float(tol)
    eye = np.eye(size)
    fixed = np.all(np.abs(M - eye) <= fixed_tol, axis=1)
    keep = ~fixed
    silent = np.zeros(size, dtype=bool)
    quiet_out = np.all(np.abs(G) <= gscale, axis=0)
    off = np.abs(M - np.diag(np.diag(M))) > scale
    while True:
        reach = off[keep].any(axis=0)        # columns read by some kept row other than their own
        new = keep & quiet_out & ~reach
        if not new.any():
            return fixed, silent
        silent |= new
        keep &= ~new


@dataclass(frozen=True)
class NeutralModes:
    """Eigenvalue 1 of the output-relevant map M: its eigenspace, whether it is semisimple, whether e sees it.

    ``basis`` W spans null(M - I) (``geometric`` columns); ``left`` Y spans null(M^T - I). Eigenvalue 1 is
    semisimple iff Y^T W is invertible (``pairing`` = its smallest singular value; a Jordan chain makes the
    left and right eigenvectors orthogonal). ``projector`` P1 = W (Y^T W)^-1 Y^T is then the spectral
    projector, M^k = P1 + R^k with ``rest`` = the analysis of R = M - P1 (the other eigenvalues).
    ``visibility`` = ||G W|| / ||G|| (0: the error never sees the neutral directions; ``visible`` above
    ``Budget.neutral_visible``); ``drift`` = ||P1 c|| for the affine term c of z_{k+1} = M z_k + c (> 0: the
    iterates drift along the family). ``kind``: "fixed-point family" (semisimple, no drift: the iterates converge
    to a point fixed by z_1) | "jordan" (z_k grows like k along the chain) | "drift" (the affine term moves z_k
    along the family, above ``Budget.neutral_drift``). ``coordinates``: the boolean mask over the sampled map's
    z = (x_k(0), vec u_k) of the coordinates that ``basis``, ``left`` and ``projector`` act on (the kept coordinates
    of a formed map; the kept x0 coordinates of the matrix-free path's x0 block); None: every coordinate of the matrix
    given to ``neutral_modes``.
    """

    geometric: int
    basis: np.ndarray
    left: np.ndarray
    pairing: float
    visibility: float
    projector: np.ndarray | None
    rest: LiftedAnalysis | None
    drift: float | None
    visible: bool
    kind: str
    coordinates: np.ndarray | None = None

    @property
    def semisimple(self) -> bool:
        return self.projector is not None

    @property
    def fact(self) -> NeutralFact:
        rest = self.rest
        return NeutralFact(self.kind, self.geometric, self.visible, None if rest is None else rest.radius,
                           None if rest is None else rest.certificate_fact)


def neutral_modes(M: np.ndarray, G: np.ndarray, offset: np.ndarray | None = None,
                  budget: Budget | None = None) -> NeutralModes | None:
    """The eigenvalue-1 structure of M (None when 1 is not an eigenvalue within ``budget.neutral_rank``).

    ``G``: d e / d z = -(dy/dz) (any sign: only ||G W|| matters); ``offset``: the affine term c.
    """
    budget = Budget() if budget is None else budget
    M = _square(M)
    size = M.shape[0]
    A = M - np.eye(size)
    U, s, Vt = np.linalg.svd(A)
    tol = budget.neutral_rank * max(1.0, float(s[0]) if s.size else 1.0)
    g = int(np.sum(s < tol))
    if g == 0:
        return None
    W, Y = Vt[-g:].T, U[:, -g:]
    pair = Y.T @ W
    pairing = float(np.linalg.svd(pair, compute_uv=False)[-1])
    scale = float(np.linalg.norm(G, 2)) or 1.0
    visibility = float(np.linalg.norm(G @ W, 2)) / scale
    visible = visibility > budget.neutral_visible
    if pairing <= budget.neutral_pairing:
        return NeutralModes(g, W, Y, pairing, visibility, None, None, None, visible, "jordan")
    P1 = W @ np.linalg.solve(pair, Y.T)
    R = M - P1
    rest = analyze(R, budget)
    drift = None if offset is None else float(np.linalg.norm(P1 @ offset))
    kind = "drift" if drift is not None and drift > budget.neutral_drift else "fixed-point family"
    return NeutralModes(g, W, Y, pairing, visibility, P1, rest, drift, visible, kind)


def affine_limit(M: np.ndarray, neutral: NeutralModes, offset: np.ndarray, start: np.ndarray) -> np.ndarray:
    """lim z_k of z_{k+1} = M z_k + c from z_1 = ``start`` when 1 is semisimple and P1 c = 0:
    P1 z_1 + (I - R)^-1 (I - P1) c, R = M - P1 (the neutral part of z_1 stays, the rest contracts)."""
    P1 = neutral.projector
    R = M - P1
    return P1 @ start + np.linalg.solve(np.eye(M.shape[0]) - R, offset - P1 @ offset)
