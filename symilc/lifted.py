"""Spectral analysis of lifted trial-to-trial maps z_{k+1} = M z_k (+ const), z = (x_k(0), u_k samples).

Lifted maps of causal learning laws are block-lower-triangular and highly defective, so a plain
LAPACK eigenvalue call is unreliable on them (perturbations of size eps move an eigenvalue of a
Jordan block of size d by eps^(1/d)). Here:

- ``block_structure``: the finest partition of the indices into consecutive blocks in which M is
  block-lower-triangular; the eigenvalues are those of the diagonal blocks (``causal_eigenvalues``).
- ``gelfand_estimate``: (||M^{2K}|| / ||M^K||)^{1/K} by repeated squaring (normalized at every
  squaring, so rounding perturbs the powers relatively, not M itself); it tends to the spectral radius.
- ``first_contractive_power``: the first k with ||M^k||_2 < 1, a certificate of convergence.
- The matrix-free path (``operator_sampled_map``, large N): M as a LinearOperator; its radius by ARPACK and
  its certificate in a time-weighted 2-norm, ||W M^k W^-1||_2 < 1 with W = e^(-lambda t)
  (``weighted_contractive_power``): W M W^-1 has M's eigenvalues and is far closer to normal when an error
  front travels along t, which keeps k bounded in N and makes ARPACK converge where LAPACK on M is off.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from symilc.errors import SymilcValueError, check_choice
from symilc.law_protocol import capabilities

OPERATOR_SIZE = 800       # method="auto": the dense path up to this many coordinates z = (x0, u), else operators
#   (one map, tau = 0.035: formed 2.1 s vs matrix-free 2.6 s at 602 coordinates, 7.9 vs 7.2 s at 902 and 43.6 vs 8.4 s
#   at 1 402 on the well-posed design; 4.2 vs 1.6 s at 902 on the linear model)
PRODUCT_BUDGET = 4000     # products with M the certificate ||M^k||_2 < 1 may spend at least before "not computed"
SAMPLE_PRODUCTS = 60_000_000   # ... or this many samples' worth of products (N + 1 per product), at most:
MAX_PRODUCTS = 40_000          # so its time stays about constant from N = 1 500 to 15 000 and linear beyond
RADIUS_BUDGET = 3000      # products with M ARPACK may spend on the radius before the power iteration's estimate stands
RATE_BUDGET = 600         # ... of those, before the certificate is tried: once ||W M^k W^-1||_2 < 1 has decided the
#   verdict, the radius is only the rate reported, and the rest of RADIUS_BUDGET is spent only where no certificate
#   was found (at N = 20 000 one map spent 3 000 products for a Ritz value that is no eigenvalue, docs/findings.md)
RADIUS_TOL = 1e-10        # ARPACK's relative residual for the radius: above the rounding floor of a product, which
#   grows with the size (9e-13 on the well-posed map at N = 20 000, where 1e-12 never converged)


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


def gelfand_estimate(M, squarings: int = 14) -> tuple[float, np.ndarray]:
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


def _below_one(P: np.ndarray) -> bool:
    """||P||_2 < 1, decided by a Cholesky factorization of I - P^T P (an SVD only when it is too close to call)."""
    S = np.eye(P.shape[1]) - P.T @ P
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return False
    if np.min(np.abs(np.diag(L))) ** 2 > 1e-10 * P.shape[1]:
        return True
    return norm2(P) < 1.0


def contractive_power_of_two(M, kmax: int = 2000) -> int | None:
    """Some k = 2^j <= kmax with ||M^k||_2 < 1 (by repeated squaring: about log2 k products), or None.

    A cheaper certificate than ``first_contractive_power`` when the first such k is not needed."""
    P, k = _square(M).copy(), 1
    while k <= kmax:
        if np.linalg.norm(P) < 1.0:                     # Frobenius >= 2-norm
            return k
        if np.max(np.linalg.norm(P, axis=0)) < 1.0 and _below_one(P):   # a column of norm >= 1: not below 1
            return k
        if not np.all(np.isfinite(P)) or np.linalg.norm(P) > 1e150:
            return None
        P, k = P @ P, 2 * k
    return None


def first_contractive_power(M, kmax: int = 2000) -> int | None:
    """The first k <= kmax with ||M^k||_2 < 1, or None.

    Cheap bounds skip most SVDs: sqrt(||P||_1 ||P||_inf) >= ||P||_2 >= ||P v|| for the unit vector v
    that a few power steps on P^T P (warm-started from the previous power's) produce; the exact 2-norm
    is computed only when that lower bound is below 1.
    """
    M = _square(M)
    P = M.copy()
    v = np.ones(M.shape[0]) / np.sqrt(max(M.shape[0], 1))
    for k in range(1, int(kmax) + 1):
        A = np.abs(P)
        if np.sqrt(A.sum(axis=0).max() * A.sum(axis=1).max()) < 1.0:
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
        if lower < 1.0 and _below_one(P):
            return k
        P = P @ M
    return None


@dataclass
class LiftedAnalysis:
    """Spectral facts of one lifted map M.

    ``spectral_radius``: from the diagonal blocks when the largest block is at most ``small_block``
    (``radius_source`` = "diagonal blocks", ``block_radius``), else the Gelfand estimate ("gelfand";
    ``block_radius`` is then None: a LAPACK call on a large defective block is not to be trusted).
    ``lapack_radius`` (on request) is numpy's eigenvalue call on all of M, kept to show how far off it is.
    """

    spectral_radius: float
    radius_source: str
    block_radius: float | None
    block_sizes: list[int]
    gelfand: float
    gelfand_history: np.ndarray
    lapack_radius: float | None
    norm: float | None
    first_k: int | None
    size: int
    first_k_exact: bool = True
    weight: float = 0.0   # lambda (1/s) of the certificate's norm ||W M^k W^-1||_2, W = e^(-lambda t) (0: ||M^k||_2)

    def certificate(self) -> str:
        """The convergence certificate in words."""
        if self.first_k is None:
            return "no k <= 2000 with ||M^k||_2 < 1"
        if self.weight:
            return (f"||W M^k W^-1||_2 < 1 at k = {self.first_k}, W = diag(e^(-lambda t)), lambda = {self.weight:.4g}"
                    " /s (not necessarily the first k)")
        return (f"||M^k||_2 < 1 from k = {self.first_k}" if self.first_k_exact else
                f"||M^k||_2 < 1 at k = {self.first_k} (not necessarily the first k)")

    @property
    def converges(self) -> bool:
        """Asymptotic convergence of z_{k+1} = M z_k: certified when some ||M^k||_2 < 1."""
        return self.first_k is not None

    @property
    def monotone(self) -> bool | None:
        """Monotonic convergence in the 2-norm: ||M||_2 < 1 (None when the norm was not computed)."""
        return None if self.norm is None else self.norm < 1.0


def analyze(M, kmax: int = 2000, squarings: int = 14, small_block: int = 8, tol: float = 0.0,
            certify: bool = True, lapack: bool = False) -> LiftedAnalysis:
    """Spectral radius (diagonal blocks / Gelfand) and, with ``certify``, the 2-norm and the first contractive power."""
    M = _square(M)
    blocks = block_structure(M, tol)
    sizes = [b - a for a, b in blocks]
    small = max(sizes, default=0) <= small_block
    block_radius = None
    if small:
        eig = causal_eigenvalues(M, blocks)
        block_radius = float(np.max(np.abs(eig))) if eig.size else 0.0
    gelfand, history = gelfand_estimate(M, squarings)
    radius = block_radius if small else gelfand
    lapack = (float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0) if lapack else None
    first_k = first_contractive_power(M, kmax) if certify and (radius < 1.0 or gelfand < 1.0) else None
    return LiftedAnalysis(radius, "diagonal blocks" if small else "gelfand", block_radius, sizes, gelfand, history,
                          lapack, norm2(M) if certify else None, first_k, M.shape[0])


def compose_trial_map(law_jac: dict, dy_du: np.ndarray, dy_dx0: np.ndarray) -> np.ndarray:
    """The trial-to-trial Jacobian of z = (x0, vec u) for z_{k+1} = law(u_k, y(u_k, x0_k), x0_k).

    ``law_jac`` holds the law's Jacobians "u_u", "u_y", "u_x0", "x0_u", "x0_y", "x0_x0" (outputs
    flattened row-major by sample); ``dy_du`` ((N+1) r, (N+1) m) and ``dy_dx0`` ((N+1) r, n) the trial's.
    """
    top = np.hstack([law_jac["x0_x0"] + law_jac["x0_y"] @ dy_dx0, law_jac["x0_u"] + law_jac["x0_y"] @ dy_du])
    bottom = np.hstack([law_jac["u_x0"] + law_jac["u_y"] @ dy_dx0, law_jac["u_u"] + law_jac["u_y"] @ dy_du])
    return np.vstack([top, bottom])


def law_jacobians(law, u: np.ndarray, y: np.ndarray, x0: np.ndarray) -> dict:
    """Jacobians of an affine law ``law.update(u, y, x0) -> (u_next, x0_next)`` from basis vectors.

    Exact for an affine law: column j is update(base + e_j) - update(base). All basis vectors go
    in one call when the law accepts a leading batch axis, else one call each. A law with its own
    ``jacobians(u, y, x0)`` (the model-based laws: exact, also where the law is not affine) gives them itself.
    """
    if capabilities(law).jacobians:
        return law.jacobians(u, y, x0)
    u, y, x0 = (np.asarray(a, dtype=float) for a in (u, y, x0))
    sizes = [u.size, y.size, x0.size]
    total = sum(sizes)
    batch = [np.broadcast_to(a, (total + 1,) + a.shape).copy() for a in (u, y, x0)]
    offset = 1
    for arr, size in zip(batch, sizes, strict=True):
        arr.reshape(total + 1, -1)[offset:offset + size] += np.eye(size)
        offset += size
    try:
        un, xn = law.update(*batch)
        un = np.asarray(un, dtype=float).reshape(total + 1, -1)
        xn = np.asarray(xn, dtype=float).reshape(total + 1, -1)
    except (ValueError, TypeError, IndexError):
        outs = [law.update(batch[0][k], batch[1][k], batch[2][k]) for k in range(total + 1)]
        un = np.stack([np.asarray(o[0], dtype=float).reshape(-1) for o in outs])
        xn = np.stack([np.asarray(o[1], dtype=float).reshape(-1) for o in outs])
    du, dx = (un[1:] - un[0]).T, (xn[1:] - xn[0]).T
    out, offset = {}, 0
    for name, size in zip(("u", "y", "x0"), sizes, strict=True):
        out[f"u_{name}"], out[f"x0_{name}"] = du[:, offset:offset + size], dx[:, offset:offset + size]
        offset += size
    return out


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


@dataclass
class NeutralModes:
    """Eigenvalue 1 of the output-relevant map M: its eigenspace, whether it is semisimple, whether e sees it.

    ``basis`` W spans null(M - I) (``geometric`` columns); ``left`` Y spans null(M^T - I). Eigenvalue 1 is
    semisimple iff Y^T W is invertible (``pairing`` = its smallest singular value; a Jordan chain makes the
    left and right eigenvectors orthogonal). ``projector`` P1 = W (Y^T W)^-1 Y^T is then the spectral
    projector, M^k = P1 + R^k with ``rest`` = the analysis of R = M - P1 (the other eigenvalues).
    ``visibility`` = ||G W|| / ||G|| (0: the error never sees the neutral directions); ``drift`` =
    ||P1 c|| for the affine term c of z_{k+1} = M z_k + c (> 0: the iterates drift along the family).
    """

    geometric: int
    basis: np.ndarray
    left: np.ndarray
    pairing: float
    visibility: float
    projector: np.ndarray | None
    rest: LiftedAnalysis | None
    drift: float | None = None

    @property
    def semisimple(self) -> bool:
        return self.projector is not None

    @property
    def visible(self) -> bool:
        """The error sees the neutral directions: its limit then depends on x_1(0) as well."""
        return self.visibility > NEUTRAL_TOL["visible"]

    @property
    def kind(self) -> str:
        """"fixed-point family" (semisimple, no drift: the iterates converge to a point fixed by z_1) |
        "jordan" (z_k grows like k along the chain) | "drift" (the affine term moves z_k along the family)."""
        if not self.semisimple:
            return "jordan"
        if self.drift is not None and self.drift > NEUTRAL_TOL["drift"]:
            return "drift"
        return "fixed-point family"


NEUTRAL_TOL = {"rank": 1e-7, "pairing": 1e-6, "visible": 1e-5, "drift": 1e-9, "trigger": 1e-5}


def neutral_modes(M: np.ndarray, G: np.ndarray, offset: np.ndarray | None = None,
                  kmax: int = 2000) -> NeutralModes | None:
    """The eigenvalue-1 structure of M (None when 1 is not an eigenvalue within ``NEUTRAL_TOL["rank"]``).

    ``G``: d e / d z = -(dy/dz) (any sign: only ||G W|| matters); ``offset``: the affine term c.
    """
    M = _square(M)
    size = M.shape[0]
    A = M - np.eye(size)
    U, s, Vt = np.linalg.svd(A)
    tol = NEUTRAL_TOL["rank"] * max(1.0, float(s[0]) if s.size else 1.0)
    g = int(np.sum(s < tol))
    if g == 0:
        return None
    W, Y = Vt[-g:].T, U[:, -g:]
    pair = Y.T @ W
    pairing = float(np.linalg.svd(pair, compute_uv=False)[-1])
    scale = float(np.linalg.norm(G, 2)) or 1.0
    visibility = float(np.linalg.norm(G @ W, 2)) / scale
    if pairing <= NEUTRAL_TOL["pairing"]:
        return NeutralModes(g, W, Y, pairing, visibility, None, None)
    P1 = W @ np.linalg.solve(pair, Y.T)
    R = M - P1
    rest = analyze(R, kmax=kmax)
    drift = None if offset is None else float(np.linalg.norm(P1 @ offset))
    return NeutralModes(g, W, Y, pairing, visibility, P1, rest, drift)


def affine_limit(M: np.ndarray, neutral: NeutralModes, offset: np.ndarray, start: np.ndarray) -> np.ndarray:
    """lim z_k of z_{k+1} = M z_k + c from z_1 = ``start`` when 1 is semisimple and P1 c = 0:
    P1 z_1 + (I - R)^-1 (I - P1) c, R = M - P1 (the neutral part of z_1 stays, the rest contracts)."""
    P1 = neutral.projector
    R = M - P1
    return P1 @ start + np.linalg.solve(np.eye(M.shape[0]) - R, offset - P1 @ offset)


@dataclass
class SampledMap:
    """The sampled trial-to-trial map M of a law at one true delay, split into its blocks.

    z = (x_k(0), vec u_k); M = [[A00, A0u], [Au0, Auu]] with A0u = 0 for laws whose x0 update reads
    only e_k(0) (``coupling`` = ||A0u||), so spec M = spec A00 U spec Auu. A00 is I - Itilde L(0) g_x(x_d(0)).
    The analyses use the output-relevant coordinates only (``fixed``/``silent`` masks: see
    ``irrelevant_coordinates``); ``u_analysis`` and ``x0_analysis`` are those parts of M. ``params``: the
    parameters the trial ran with (None: nominal). When M is not certified and has an eigenvalue 1,
    ``neutral`` holds its analysis (``NeutralModes``) and, for a fixed-point family, ``limit`` where the
    linearization says the loop settles from the problem's first trial: "x0" (x_inf(0)), "e_sup" (sup|e_inf|).
    """

    delay: float
    matrix: np.ndarray
    full: LiftedAnalysis
    u_analysis: LiftedAnalysis
    x0_analysis: LiftedAnalysis | None
    coupling: float
    fixed: np.ndarray
    silent: np.ndarray
    params: np.ndarray | None = None
    neutral: NeutralModes | None = None
    limit: dict | None = None
    method: str = "dense"
    certificate: str | None = None
    error_norm: float | None = None   # model-based laws: ||Qe^(1/2) (I - J K) Qe^(-1/2)||_2 (< 1: monotone ||e||_Qe)
    by_norm: bool = False             # a worst-case law: error_norm is the sup over its weights and alone certifies

    @property
    def keep(self) -> np.ndarray:
        return ~(self.fixed | self.silent)

    @property
    def decision(self) -> str:
        """"converges" (some ||M^k||_2 < 1, or the non-neutral part after a fixed-point family is split off),
        "fixed-point family" (converges to a point that depends on x_1(0)), "diverges", "unknown".

        The operator path's radius decides "diverges" only where ARPACK converged: its fallback, the power
        iteration's growth over a few hundred products, measured 0.99 at N = 2 000 where LAPACK on the formed M
        gives 0.934 (a far-from-normal map grows for hundreds of iterations before it contracts).

        A worst-case law (``by_norm``) switches among affine laws as it runs: only sup ||I - J K||_Qe < 1 decides
        ("converges"); M, the map of the worst weights, cannot show divergence of the switching loop ("unknown")."""
        if self.by_norm:
            return "converges" if self.error_norm < 1 else "unknown"
        if self.full.first_k is not None:
            return "converges"
        if self.neutral is not None:
            if self.neutral.kind != "fixed-point family":
                return "diverges"
            rest = self.neutral.rest
            if rest.first_k is not None:
                return "fixed-point family"
            return "diverges" if rest.spectral_radius >= 1 and rest.gelfand >= 1 else "unknown"
        radius, source = self.full.spectral_radius, self.full.radius_source
        if self.radius_estimated:   # a transient can pass for growth
            return "unknown"
        if radius >= 1 and (source == "diagonal blocks" or self.full.gelfand >= 1):
            return "diverges"
        return "unknown"

    @property
    def radius_estimated(self) -> bool:
        """Whether the radius is the power iteration's growth (the operator path where ARPACK did not converge)."""
        return radius_estimated(self.full.radius_source)

    @property
    def rate(self) -> float:
        """The predicted asymptotic rate: the spectral radius, or with a fixed-point family the largest
        modulus among the other eigenvalues; a worst-case law's bound sup ||I - J K||_Qe (``by_norm``)."""
        if self.by_norm:
            return self.error_norm
        if self.neutral is not None and self.neutral.rest is not None and self.neutral.kind == "fixed-point family":
            return self.neutral.rest.spectral_radius
        return self.full.spectral_radius

    def left_out(self, n: int, m: int) -> list[str]:
        """Names of the coordinates left out of the spectrum: "x0[i]" and "u[i][j]"."""
        names = [f"x0[{i}]" for i in range(n)] + [f"u[{i // m}][{i % m}]" for i in range(self.matrix.shape[0] - n)]
        return [nm for nm, out in zip(names, self.fixed | self.silent, strict=True) if out]


def uses_operator(problem, law, method: str = "auto") -> bool:
    """Whether ``sampled_map`` takes the matrix-free path: ``method`` "operator", or "auto" beyond ``OPERATOR_SIZE``
    coordinates for a law with a transpose whose map is neither causal nor a program's."""
    check_choice(method, METHODS, "method")
    size = problem.plant.n + (problem.N + 1) * problem.plant.m
    offers = capabilities(law)
    return method == "operator" or (method == "auto" and size > OPERATOR_SIZE
                                    and offers.transpose and not offers.causal and not offers.program)


def sampled_map(problem, law, delay: float, desired, params=None, kmax: int = 2000,
                law_jac: dict | None = None, first_k: bool = True, build: str = "auto",
                method: str = "auto", products: int | None = None) -> SampledMap:
    """Linearize z_{k+1} = law(u_k, y(u_k, x_k(0)), x_k(0)) along x_d, u_d (``desired`` on the sample grid).

    ``method``: "dense" forms M (below), "operator" never does (``operator_sampled_map``), "auto" the
    dense path up to ``OPERATOR_SIZE`` coordinates, for laws without a transpose and for causal laws
    (their radius needs the diagonal blocks), else operators.

    dy/du, dy/dx0 come from ``symilc.simulate_jacobian`` (the compiled trial from x_d(0) with u_d, without
    w and v; on [0, tau] the simulated history is the plant's, so the point is x_d only as far as the
    history agrees with x_d on [-tau, 0]), the law's Jacobians from basis vectors (exact: the law is affine).
    ``first_k=False`` certifies with some k instead of the first (dense: a power of two, ``contractive_power_of_two``;
    operator: where a growing vector has decayed, ``operator_first_contractive_power``).
    ``build``: the simulator build of the Jacobian's trials ("auto" | "fixed" | "sweep", see ``simulate_batch``).
    ``products``: the operator path's budget of products with M for the certificate (None: ``certificate_budget``).
    """
    from symilc.simulation import simulate_jacobian  # the simulator module owns the trial's derivatives

    n = problem.plant.n
    if uses_operator(problem, law, method):
        return operator_sampled_map(problem, law, delay, desired, params, kmax, first_k, products)
    u_d = problem.input_samples(desired.u, "u_d")
    x0 = desired.x[0]
    jac = simulate_jacobian(problem, u_d, x0=x0, delay=delay, disturbances=False, params=params, build=build)
    dy_du, dy_dx0 = (np.asarray(a, dtype=float) for a in jac[:2])
    count, r, m = problem.N + 1, problem.plant.r, problem.plant.m
    dy_du, dy_dx0 = dy_du.reshape(count * r, count * m), dy_dx0.reshape(count * r, n)  # row-major (sample, channel)
    error_norm, by_norm = None, False
    if capabilities(law).local:   # a model-based law: the affine law its update equals near x_d on this plant
        local, error_norm, by_norm = law.local_law(u_d, x0, dy_du, dy_dx0)
        law, law_jac = local, (law_jac if local is law else None)
    if law_jac is None:   # an affine law's Jacobians do not depend on the point: callers may pass them once
        law_jac = law_jacobians(law, u_d, problem.reference_samples(), x0)
    M = compose_trial_map(law_jac, dy_du, dy_dx0)
    fixed, silent = irrelevant_coordinates(M, np.hstack([dy_dx0, dy_du]))
    keep = ~(fixed | silent)
    kx, ku = keep.copy(), keep.copy()
    kx[n:], ku[:n] = False, False
    sub = lambda mask: M[np.ix_(mask, mask)]  # noqa: E731
    coupling = float(np.max(np.abs(M[np.ix_(kx, ku)]))) if kx.any() and ku.any() else 0.0
    u_part = analyze(sub(ku), certify=False)
    x0_part = analyze(sub(kx), certify=False) if kx.any() else None
    if coupling == 0.0:   # block-triangular: spec M = spec of the parts; certify on the whole
        parts = [a for a in (u_part, x0_part) if a is not None]
        worst = max(parts, key=lambda a: a.spectral_radius)
        Mk = sub(keep)
        block_radii = [a.block_radius for a in parts]
        k, exact = None, True
        if worst.spectral_radius < 1:
            k = None if first_k else contractive_power_of_two(Mk, kmax)
            exact = k is None            # no power of two <= kmax certifies: look at every k
            k = first_contractive_power(Mk, kmax) if exact else k
        full = LiftedAnalysis(worst.spectral_radius, worst.radius_source,
                              None if None in block_radii else max(block_radii),
                              [b for a in parts for b in a.block_sizes], max(a.gelfand for a in parts),
                              worst.gelfand_history, None, norm2(Mk), k, Mk.shape[0], exact)
    else:
        full = analyze(sub(keep), kmax=kmax)
    out = SampledMap(float(delay), M, full, u_part, x0_part, coupling, fixed, silent,
                     None if params is None else np.asarray(params, dtype=float).reshape(-1), error_norm=error_norm,
                     by_norm=by_norm)
    if M is not None and full.first_k is None and abs(full.spectral_radius - 1.0) < NEUTRAL_TOL["trigger"]:
        _split_neutral(out, problem, law, delay, desired, params, np.hstack([dy_dx0, dy_du]), kmax, build)
    return out


def _split_neutral(out: SampledMap, problem, law, delay, desired, params, G: np.ndarray, kmax: int,
                   build: str = "auto") -> None:
    """Fill ``out.neutral`` and, for a fixed-point family, ``out.limit``: where the linearization says
    z_k = (x_k(0), u_k) settles from the problem's first trial, and the error e_inf there."""
    from symilc.simulation import simulate

    n, keep, fixed, M = problem.plant.n, out.keep, out.fixed, out.matrix
    u_d = problem.input_samples(desired.u, "u_d")
    z_d = np.concatenate([desired.x[0], u_d.reshape(-1)])
    trial = simulate(problem, u_d, x0=desired.x[0], delay=delay, disturbances=False, params=params,
                     build=build)   # the build of the Jacobian's trials (one delay: "auto" is "fixed")
    u_next, x0_next = law.update(u_d, trial.y, desired.x[0])
    offset = np.concatenate([np.asarray(x0_next, float).reshape(-1), np.asarray(u_next, float).reshape(-1)]) - z_d
    start = np.concatenate([problem.x0, problem.u0.reshape(-1)]) - z_d
    Mk = M[np.ix_(keep, keep)]
    forced = offset[keep] + M[np.ix_(keep, fixed)] @ start[fixed]   # fixed coordinates keep their first value
    out.neutral = neutral_modes(Mk, G[:, keep], forced, kmax)
    if out.neutral is None or out.neutral.kind != "fixed-point family":
        return
    delta = start.copy()
    delta[keep] = affine_limit(Mk, out.neutral, forced, start[keep])
    e_d = problem.reference_samples() - trial.y
    e_inf = e_d.reshape(-1) - G @ delta   # silent coordinates have zero columns in G
    out.limit = {"x0": (desired.x[0] + delta[:n]).tolist(), "e_sup": float(np.max(np.abs(e_inf))),
                 "e_at_x_d": float(np.max(np.abs(e_d)))}


# --- the matrix-free path: M as a LinearOperator through the trial's J v / J^T w and the law's sparse Jacobian ----


def trial_map_operator(problem, law, delay: float, desired, params=None):
    """(M, J) as scipy LinearOperators: M z = law's Jacobian applied to (du, J (du, dx0), dx0), z = (x0, vec u),
    and J = dy/d(u, x0) of the trial along x_d, u_d (``symilc.sensitivities``: CasADi forward/reverse mode).
    M^T w = (gx0 + J_x0^T gy, gu + J_u^T gy) with (gu, gy, gx0) the law's transpose. O(N) per product."""
    from scipy.sparse.linalg import LinearOperator

    from symilc.sensitivities import linearize_trial

    offers = capabilities(law)
    if not offers.transpose:
        raise SymilcValueError("method", f"'operator' needs a law with linear_update and its transpose "
                               f"({type(law).__name__} has none)", "use method='dense' for this law")
    if offers.causal:
        raise SymilcValueError("method", f"'operator' cannot give the radius of {type(law).__name__}'s causal map: "
                               "it is block-lower-triangular and defective, so its eigenvalues must come from the "
                               "diagonal blocks, which the matrix-free path does not form",
                               "use method='dense' (or 'auto') for this law")
    n, m, count = problem.plant.n, problem.plant.m, problem.N + 1
    u_d = problem.input_samples(desired.u, "u_d")
    lin = linearize_trial(problem, u_d, x0=desired.x[0], delay=delay, params=params, disturbances=False)
    size = n + count * m

    def matvec(z):
        z = np.asarray(z, dtype=float).reshape(-1)
        du, dx0 = z[n:].reshape(count, m), z[:n]
        un, xn = law.linear_update(du, lin.jvp(du, dx0), dx0)
        return np.concatenate([xn, un.reshape(-1)])

    def rmatvec(w):
        w = np.asarray(w, dtype=float).reshape(-1)
        gu, gy, gx0 = law.linear_update_transpose(w[n:].reshape(count, m), w[:n])
        hu, hx0 = lin.vjp(gy)
        return np.concatenate([gx0 + hx0, (gu + hu).reshape(-1)])

    return LinearOperator((size, size), matvec=matvec, rmatvec=rmatvec, dtype=float), lin


def restricted_operator(M, keep: np.ndarray):
    """P M P^T for the coordinates ``keep`` (a boolean mask), as a LinearOperator."""
    from scipy.sparse.linalg import LinearOperator

    idx = np.flatnonzero(keep)

    def embed(v):
        z = np.zeros(M.shape[0])
        z[idx] = np.asarray(v, dtype=float).reshape(-1)
        return z

    return LinearOperator((idx.size, idx.size), matvec=lambda v: M.matvec(embed(v))[idx],
                          rmatvec=lambda w: M.rmatvec(embed(w))[idx], dtype=float)


@dataclass
class PowerEstimate:
    """The power iteration of ``power_estimate``: ``gelfand`` (||M^{2K} v|| / ||M^K v||)^(1/K), ``history`` its
    values for K = 1, 2, 4, ..., ``vector`` the last normalized M^j v (None where M^j v = 0: ``zero`` says at
    which j), ``log_norm`` log ||M^steps v|| (inf where a product overflowed)."""

    gelfand: float
    history: np.ndarray
    vector: np.ndarray | None
    zero: str | None = None
    log_norm: float = -np.inf


def power_estimate(M, steps: int = 400, seed: int = 0) -> PowerEstimate:
    """``steps`` products of M from a seeded random unit v, normalized at each (``PowerEstimate``)."""
    v = np.random.default_rng(seed).standard_normal(M.shape[0])
    logs, log_norm = [0.0], None
    v /= np.linalg.norm(v)
    for j in range(1, int(steps) + 1):
        v = M.matvec(v)
        nv = float(np.linalg.norm(v))
        if nv == 0.0:   # a random v with M^j v = 0: M^j = 0 (with probability 1), nilpotent, radius 0
            return PowerEstimate(0.0, np.zeros(0), None, f"power iteration (M^{j} v = 0 for a random v)")
        if not np.isfinite(nv):
            log_norm = np.inf
            break
        logs.append(logs[-1] + np.log(nv))
        v /= nv
    logs = np.array(logs)
    half = (logs.size - 1) // 2
    gelfand = float(np.exp((logs[-1] - logs[half]) / max(logs.size - 1 - half, 1))) if half else 0.0
    K = 2 ** np.arange(int(np.log2(max(half, 1))) + 1)
    history = np.array([np.exp((logs[2 * k] - logs[k]) / k) for k in K if 2 * k < logs.size])
    return PowerEstimate(gelfand, history, v if np.all(np.isfinite(v)) else None,
                         log_norm=logs[-1] if log_norm is None else log_norm)


def operator_radius(M, steps: int = 400, seed: int = 0,
                    budget: int = RADIUS_BUDGET) -> tuple[float, str, float, np.ndarray]:
    """(radius, source, gelfand, history): ``arpack_radius`` after ``power_estimate`` (``steps`` products)."""
    power = power_estimate(M, steps, seed)
    return (*arpack_radius(M, power, budget, seed), power.gelfand, power.history)


def arpack_radius(M, power: PowerEstimate, budget: int = RADIUS_BUDGET, seed: int = 0) -> tuple[float, str]:
    """(radius, source): ARPACK's largest |eigenvalue| of M (scipy eigs on the operator, the two of largest
    modulus, relative residual ``RADIUS_TOL``), else the power iteration's estimate ``power``.

    ARPACK starts from the power iteration's last vector, rich in the dominant eigenvectors, and is asked for
    two eigenvalues, not six: below the top two the spectrum of a long-horizon map crowds (the linear delay
    model's W M W^-1 at N = 2 000: 0.711130 and 0.709312, then an ill-conditioned complex pair near 0.61), and six never
    converged there in 3 000 products; two converge to LAPACK's radius of the formed map (docs/findings.md; the
    power estimates there are off by up to 9e-4 between the two close top eigenvalues). A Ritz value >= 1, a
    divergence claim, must be confirmed: its Ritz vector must grow at that rate over ``CONFIRM_STEPS`` products
    (a far-from-normal map has Ritz values with tiny residuals far from any eigenvalue: ncv = 120 gave 10.2
    on that map, and 2.93 with residual 3e-15 on the well-posed map at N = 20 000, tau = 0.05). Where ARPACK does
    not converge within ``budget`` products (its restarts are capped, so the cost stays linear in N), or its
    value >= 1 is not confirmed, the radius is the power-iteration estimate (source "power iteration (...)",
    never a divergence verdict)."""
    from scipy.sparse.linalg import ArpackNoConvergence, eigs

    size = M.shape[0]
    gelfand = power.gelfand
    if power.zero is not None:
        return 0.0, power.zero
    if size < 3:
        return gelfand, "power iteration"
    k, ncv = min(2, size - 2), min(size, 60)   # ARPACK: k + 1 < ncv <= size
    start = power.vector if power.vector is not None else np.random.default_rng(seed + 1).standard_normal(size)
    try:
        vals, vecs = eigs(M, k=k, which="LM", ncv=ncv, tol=RADIUS_TOL, maxiter=max(1, budget // max(ncv - k, 1)),
                          v0=start)
    except ArpackNoConvergence:
        return gelfand, f"power iteration (ARPACK did not converge in {budget} products)"
    top = int(np.argmax(np.abs(vals)))
    radius = float(abs(vals[top]))
    if radius >= 1.0:   # a divergence claim: its Ritz vector must grow like it
        growth = _growth(M, vecs[:, top], CONFIRM_STEPS)
        if abs(growth - radius) > 1e-3 * radius:
            return gelfand, (f"power iteration (ARPACK's {radius:.6g} is not confirmed: its Ritz vector grows at "
                             f"{growth:.6g} per product over {CONFIRM_STEPS})")
    return radius, "arpack"


CONFIRM_STEPS = 32   # products (of the real and the imaginary part) that confirm a Ritz value >= 1


def _growth(M, x: np.ndarray, steps: int) -> float:
    """(||M^steps x|| / ||x||)^(1/steps) of a (complex) vector x, M applied to its real and imaginary parts: |theta|
    for an eigenvector of theta, and not for a pseudo-eigenvector of a far-from-normal M (a Ritz value with a
    small residual that is no eigenvalue)."""
    z = np.asarray(x, dtype=complex)
    log = -np.log(np.linalg.norm(z))
    for _ in range(steps):
        z = M.matvec(z.real) + 1j * M.matvec(z.imag)
        norm = float(np.linalg.norm(z))
        if not np.isfinite(norm) or norm == 0.0:
            return 0.0 if norm == 0.0 else np.inf
        log += np.log(norm)
        z /= norm
    return float(np.exp(log / steps))


def radius_estimated(source: str) -> bool:
    """Whether ``operator_radius``'s ``source`` is the power-iteration estimate rather than a converged radius."""
    return source.startswith("power iteration")


def operator_norm(M, tol: float = 1e-12, budget: int = RADIUS_BUDGET) -> float | None:
    """||M||_2 of a LinearOperator: its largest singular value (ARPACK svds on M^T M); None when it does not
    converge within about ``budget`` products."""
    from scipy.sparse.linalg import ArpackNoConvergence, svds

    if min(M.shape) < 2:
        v = M.matvec(np.ones(M.shape[1]))
        return float(np.linalg.norm(v))
    try:
        return float(svds(M, k=1, tol=tol, return_singular_vectors=False, random_state=0,
                          maxiter=max(1, budget // 40))[0])
    except ArpackNoConvergence:
        return None


class _Spent(Exception):
    """Raised inside the Gram product when the next product would overrun the certificate's budget."""


class _Expands(Exception):
    """Raised inside the Gram product when some x has ||M^k x|| >= ||x|| (y = M^k x): proof that ||M^k||_2 >= 1."""

    def __init__(self, x: np.ndarray, y: np.ndarray):
        super().__init__()
        self.x, self.y = x, y


DECAYED = 0.1   # first=False: eigsh is asked about k only where the growing vector's chain has fallen below this
GRAM_VECTORS = 4   # eigsh's Lanczos vectors on the Gram: it asks at least this many Gram products (2 k products each)
GRAM_TOLS = (1e-2, 1e-4, 1e-10)   # eigsh's relative residuals on (M^k)^T M^k: the certificate is sqrt(theta (1 + tol)) < 1


def operator_first_contractive_power(M, kmax: int = 2000, budget: int = PRODUCT_BUDGET,
                                     first: bool = True, name: str = "M") -> tuple[int | None, str]:
    """(k, why): the first k <= kmax with ||M^k||_2 < 1 (``first``), else some such k, not necessarily the first;
    k None with the reason when none was found within ``budget`` products with M.

    One chain y_j = M^j v advances a product per k: while ||y_j|| >= 1 (||v|| = 1), ||M^j||_2 >= 1 is proved and
    j is passed over. Where the chain has fallen below 1 (``first``; else below ``DECAYED``) eigsh (ARPACK
    Lanczos, ``GRAM_VECTORS`` vectors) on the Gram (M^k)^T M^k decides (the scan stops, whether or not the chain
    has fallen, at the first k where the budget left cannot pay for that basis, 2 k GRAM_VECTORS products: no
    k from there on can be certified, so about budget / 9 products is the most the lower bounds cost): a vector x
    it asks about with ||M^k x|| >= ||x|| rejects k after its k forward products and becomes the chain's v; a
    converged largest
    eigenvalue theta certifies k when sqrt(theta (1 + tol)) < 1 (Lanczos' theta is below the largest, by at most
    its residual; tol 1e-2, then 1e-4 and 1e-10 where that bound is too close to 1: a Gram whose top eigenvalues
    cluster converges slowly). So only the certifying k pays for a converged eigsh, and on a far-from-normal map
    a k costs about one product. ``why`` says up to which k every power is proved not contractive, and how much
    the proving vector grew (``name``: what to call M there)."""
    return _scan(M, kmax, budget, first, name)[:2]


def _scan(M, kmax: int, budget: int, first: bool, name: str) -> tuple[int | None, str, float | None, int]:
    """``operator_first_contractive_power`` with the norm it certified (or the last bound) and the products it
    spent."""
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh

    size = M.shape[0]
    spent, v = 0, np.random.default_rng(3).standard_normal(size)
    v /= np.linalg.norm(v)
    y = v
    proved, growth = 0, 1.0   # ||M^i||_2 >= 1 for every i <= proved; growth: the proving vector's ||M^proved v||
    value, bound, k = None, "= ", 0
    lanczos = min(size - 1, GRAM_VECTORS)
    for k in range(1, int(kmax) + 1):
        y = M.matvec(y)
        spent += 1
        grown = float(np.linalg.norm(y))
        lower = grown                      # a proved lower bound on ||M^k||_2
        value, bound = grown, ">= "
        # eigsh's first Lanczos basis alone overruns the budget: no k from here on can be certified, and the
        # chain would only extend a lower bound (at N = 20 000 up to kmax: 2 000 products for ">= 1 up to 2 000")
        if size >= 3 and budget - spent < 2 * k * lanczos:
            return None, (f"not computed beyond k = {k}: eigsh on (M^{k})^T M^{k} needs at least "
                          f"{2 * k * lanczos} products, {budget - spent} of the budget of {budget} are left"
                          + _proved_text(proved, growth, spent, name)), None, spent
        if grown < (1.0 if first else DECAYED) or (size < 3 and grown < 1.0):
            used = [0]

            def gram(x, k=k, used=used):
                if spent + used[0] + 2 * k > budget:
                    raise _Spent()
                x = np.asarray(x, dtype=float).reshape(-1)
                z = x
                for _ in range(k):
                    z = M.matvec(z)
                used[0] += k
                if np.linalg.norm(z) >= np.linalg.norm(x) > 0.0:
                    raise _Expands(x, z)
                for _ in range(k):
                    z = M.rmatvec(z)
                used[0] += k
                return z

            try:
                if size < 3:   # too small for ARPACK: M^k formed from its columns
                    P = np.eye(size)
                    for _ in range(k):
                        P = np.column_stack([M.matvec(c) for c in P.T])
                    used[0] += k * size
                    value = lower = norm2(P)
                    bound = "= "
                else:
                    gram_op, start = LinearOperator((size, size), matvec=gram, dtype=float), v
                    for tol in GRAM_TOLS:   # loose first; tight only where the loose bound is too close to 1
                        vals, vecs = eigsh(gram_op, k=1, which="LA", v0=start, ncv=lanczos, tol=tol,
                                           maxiter=10 ** 6)   # the budget stops it (_Spent)
                        theta, start = max(float(vals[0]), 0.0), vecs[:, 0]
                        value, bound = float(np.sqrt(theta * (1.0 + tol))), "<= "
                        lower = max(lower, float(np.sqrt(theta)))   # a Rayleigh quotient of (M^k)^T M^k
                        if value < 1.0 or theta >= 1.0:
                            break
                    if value >= 1.0:   # the Ritz vector carries the chain on
                        v = vecs[:, 0] / np.linalg.norm(vecs[:, 0])
                        y = v
                        for _ in range(k):
                            y = M.matvec(y)
                        used[0] += k
            except (ArpackNoConvergence, _Spent):
                value, bound = None, "= "
            except _Expands as grew:
                scale = float(np.linalg.norm(grew.x))
                v, y = grew.x / scale, grew.y / scale
                value = lower = float(np.linalg.norm(y))
                bound = ">= "
            spent += used[0]
            if value is not None and value < 1.0:
                which = "" if first else ", not necessarily the first k"
                return k, f"||{name}^{k}||_2 <= {value:.6g} < 1 ({spent} products with M{which})", value, spent
        if lower >= 1.0 and proved == k - 1:
            proved, growth = k, lower
        if spent >= budget:
            return None, (f"not computed beyond k = {k}: the budget of {budget} products with M is spent "
                          f"(||{name}^{k}||_2 {bound}{value if value is None else round(value, 6)})"
                          + _proved_text(proved, growth, spent, name)), value, spent
    return None, f"no k <= {kmax} with ||{name}^k||_2 < 1" + _proved_text(proved, growth, spent, name), value, spent


def _proved_text(proved: int, growth: float, spent: int, name: str) -> str:
    """The lower bounds the scan proved, for ``operator_first_contractive_power``'s reason."""
    if proved < 2:
        return ""
    return (f"; ||{name}^k||_2 >= 1 for every k <= {proved} (a unit vector grows to {growth:.4g} at k = {proved}; "
            f"{spent} products)")


def weighted(M, w: np.ndarray):
    """W M W^-1 for W = diag(w), as a LinearOperator (its transpose W^-1 M^T W)."""
    from scipy.sparse.linalg import LinearOperator

    return LinearOperator(M.shape, matvec=lambda x: w * M.matvec(np.asarray(x, dtype=float).reshape(-1) / w),
                          rmatvec=lambda x: M.rmatvec(w * np.asarray(x, dtype=float).reshape(-1)) / w, dtype=float)


WEIGHT_SPANS = (0.0, 10.0, 30.0, 100.0, 300.0, 1000.0, -10.0, -30.0, -100.0, -300.0, -1000.0)   # lambda T tried:
#   the weights stay within e^(+-500) ~ 1e(+-217), inside double range; lambda < 0 for a front that travels back
#   in time (an anticipating law)
WEIGHT_PROBE = 32    # products per weight of the probe chain that orders them


def time_weight(lam: float, times: np.ndarray) -> np.ndarray:
    """w = e^(-lambda (t - t_mid)) at ``times`` (t_mid the middle of their span, so w stays within e^(+-lambda T / 2))."""
    times = np.asarray(times, dtype=float)
    return np.exp(-lam * (times - 0.5 * (times.max() + times.min()))) if times.size else np.ones(0)


def time_weights(M, times: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """[(lambda, w)], w = ``time_weight(lambda, times)`` at the coordinates' times, for lambda T in ``WEIGHT_SPANS``
    (T the span of ``times``; lambda 0: the plain 2-norm), best first: ordered by the norm a probe chain of
    ``WEIGHT_PROBE`` products from one unit vector reaches under W M W^-1 (the smaller, the shorter the
    transient; the chain is normalized at every product, so only its log-norm grows). The grid's steps are
    about 3, so the best lambda != 0 is refined by factors 3^(+-1/2), then 3^(+-1/4) around the best so far (the
    well-posed map at N = 2 000, tau = 0.05: lambda = 1 /s leaves a transient the power iteration reads as 0.819
    and ARPACK needs 815 products; at 2 /s both give the radius 0.803773, ARPACK in 61). A weight under which one
    product overflows (lambda above the decay rate of the map's anticipating part: W M W^-1 is then unbounded
    in all but name) is left out, except lambda = 0. At most (len(WEIGHT_SPANS) + 4) * WEIGHT_PROBE products."""
    times = np.asarray(times, dtype=float)
    T = float(times.max() - times.min()) if times.size else 0.0
    widest = max(abs(span) for span in WEIGHT_SPANS) * (1.0 + 1e-12)

    def probe(lam: float) -> tuple[float, float, np.ndarray] | None:
        w = time_weight(lam, times)
        with np.errstate(over="ignore", invalid="ignore"):
            chain = power_estimate(weighted(M, w), WEIGHT_PROBE, seed=4)   # the same unit start for every lambda
        log = -np.inf if chain.zero is not None else chain.log_norm
        return (log, lam, w) if log < np.inf or lam == 0.0 else None   # overflowed: unusable, except lambda 0

    def order(p):
        return p[0], p[1]

    probes = [p for lam in sorted({span / T for span in WEIGHT_SPANS} if T > 0 else {0.0}) if (p := probe(lam))]
    best = min(probes, key=order)
    for step in (3.0 ** 0.5, 3.0 ** 0.25):
        if best[1] == 0.0 or not np.isfinite(best[0]):
            break
        probes += [p for lam in (best[1] / step, best[1] * step) if abs(lam) * T <= widest and (p := probe(lam))]
        best = min(probes, key=order)
    return [(lam, w) for _, lam, w in sorted(probes, key=order)]


def weighted_contractive_power(M, times: np.ndarray, kmax: int = 2000, budget: int = PRODUCT_BUDGET,
                               weights: list | None = None) -> tuple[int | None, str, float, float | None]:
    """(k, why, lambda, norm): some k with ||W M^k W^-1||_2 <= norm < 1 for W = diag(e^(-lambda (t - t_mid))), t the time of
    each coordinate (``times``), which certifies convergence: rho(M) = rho(W M W^-1) <= ||W M^k W^-1||_2^(1/k).

    The exponentially weighted norm is the lambda-norm of ILC's convergence proofs (the paper's among them), here
    in 2-norm form. A learning transient that travels forward in time (an error front crossing the horizon
    while it grows) makes ||M^k||_2 < 1 only once it has left the horizon, after about as many trials as the
    horizon is long (the well-posed design: k = 66 / 505 / thousands at N = 200 / 2 000 / 20 000); a weight
    that falls along t discounts the front by e^(-lambda) per unit of time it travels, so a k bounded in N
    certifies (8 / 17 / 24 at lambda = 2.28 / 1.73 / 1 /s). The weights are ``time_weights``'s (or ``weights``,
    from it), tried best first by ``operator_first_contractive_power`` with the products left."""
    times = np.asarray(times, dtype=float)
    spent = 0
    if weights is None:
        weights = time_weights(M, times)
        spent = len(weights) * WEIGHT_PROBE
    mid = 0.5 * (times.max() + times.min()) if times.size else 0.0
    reasons = []
    for lam, w in weights:
        if spent >= budget:
            break
        name = f"M_W(lambda = {lam:.4g})" if lam else "M"
        k, why, value, used = _scan(weighted(M, w) if lam else M, kmax, budget - spent, False, name)
        spent += used
        if k is not None:
            where = (f"; M_W = W M W^-1, W = diag(e^(-lambda (t - {mid:.4g}))): rho(M) <= {value ** (1.0 / k):.6g}"
                     if lam else "")
            return k, why + where + f"; {spent} products in all for the certificate", lam, value
        reasons.append(why)
    return None, "; ".join(reasons) or f"not computed: the budget of {budget} products went on the probes", 0.0, None


def certificate_budget(N: int) -> int:
    """Products with M the operator certificate may spend at N samples: max(PRODUCT_BUDGET, SAMPLE_PRODUCTS /
    (N + 1)), at most MAX_PRODUCTS."""
    return int(min(MAX_PRODUCTS, max(PRODUCT_BUDGET, SAMPLE_PRODUCTS // (N + 1))))


def _unmoved_initial_state(law, n: int, count: int, m: int) -> np.ndarray:
    """The x_k(0) entries the law never moves (for the paper's law: the zero rows of K0 = Itilde L(0)): x0_{k+1}[i]
    reads nothing but x0_k[i] exactly when the transpose of the law's Jacobian sends e_i to zero (n products of
    the law alone, whatever law it is)."""
    zeros = np.zeros((count, m))
    unmoved = np.zeros(n, dtype=bool)
    for i in range(n):
        gu, gy, _ = law.linear_update_transpose(zeros, np.eye(n)[i])
        unmoved[i] = not (np.any(gu) or np.any(gy))
    return unmoved


def operator_sampled_map(problem, law, delay: float, desired, params=None, kmax: int = 2000,
                         first_k: bool = True, products: int | None = None) -> SampledMap:
    """``sampled_map`` without forming M (``method="operator"``): the same fields, ``matrix`` a LinearOperator.

    Coordinates left out as in ``irrelevant_coordinates``: x_k(0) entries the law never moves (rows of
    its gain K0 that are zero) and the coordinates the trial's J has a zero column for (found exactly from
    one J^T w of a random w) that M moves only onto themselves (one product each). The x0 block (n x n)
    and the coupling dx0'/du are formed from n products; the u block's radius by ARPACK cross-checked by
    power iteration; the certificate as in ``operator_first_contractive_power`` (``first_k``) or, for some k,
    ``weighted_contractive_power`` in a time-weighted 2-norm (``certificate`` says which, or why it was not
    computed). Neutral modes are not split here (``neutral`` stays None).
    """
    n = problem.plant.n
    M, lin = trial_map_operator(problem, law, delay, desired, params)
    size = M.shape[0]
    count, m, r = lin.shape
    fixed = np.zeros(size, dtype=bool)
    fixed[:n] = _unmoved_initial_state(law, n, count, m)
    gu, gx = lin.vjp(np.random.default_rng(2).standard_normal((count, r)))
    quiet = np.concatenate([gx, gu.reshape(-1)]) == 0.0          # zero columns of J = dy/dz
    silent = np.zeros(size, dtype=bool)
    for j in np.flatnonzero(quiet & ~fixed):
        col = M.matvec(np.eye(1, size, j).ravel())
        col[j] = 0.0
        if not np.any(col[~(fixed | silent)]):
            silent[j] = True
    keep = ~(fixed | silent)
    kx, ku = keep.copy(), keep.copy()
    kx[n:], ku[:n] = False, False
    coupling, x0_part = 0.0, None
    if kx.any():
        rows = np.stack([M.rmatvec(np.eye(1, size, i).ravel()) for i in np.flatnonzero(kx)])
        coupling = float(np.max(np.abs(rows[:, ku]))) if ku.any() else 0.0
        x0_part = analyze(rows[:, kx], certify=False)
    Mk = restricted_operator(M, keep)
    times = np.concatenate([np.zeros(n), np.repeat(problem.timepts, m)])
    weights = time_weights(Mk, times[keep])   # W M W^-1 has M's spectrum; the best-conditioned goes to ARPACK
    rate, w = weights[0]
    scale = np.ones(size)
    scale[keep] = w
    named = f" on W M W^-1 (lambda = {rate:.4g} /s)" if rate else ""
    Mu = restricted_operator(M, ku)
    op_u = weighted(Mu, scale[ku]) if rate else Mu
    power_u = power_estimate(op_u)
    radius, source = arpack_radius(op_u, power_u, RATE_BUDGET)
    u_part = LiftedAnalysis(radius, source + named, None, [int(ku.sum())], power_u.gelfand, power_u.history, None,
                            None, None, int(ku.sum()))
    op_full = (weighted(Mk, w) if rate else Mk) if coupling != 0.0 else None   # coupled: spec M is not the blocks'
    power_full = power_estimate(op_full) if op_full is not None else None
    radius_full = arpack_radius(op_full, power_full, RATE_BUDGET) if op_full is not None else None

    def worst_of() -> tuple[float, str, float, np.ndarray]:
        if radius_full is not None:
            return radius_full[0], radius_full[1] + named, power_full.gelfand, power_full.history
        parts = [a for a in (u_part, x0_part) if a is not None]
        worst = max(parts, key=lambda a: a.spectral_radius)
        return worst.spectral_radius, worst.radius_source, max(a.gelfand for a in parts), worst.gelfand_history

    worst_radius, worst_source, gel, hist = worst_of()
    budget = certificate_budget(problem.N) if products is None else int(products)
    estimated = radius_estimated(worst_source)   # not a radius: the certificate may still hold
    k, why, lam = None, f"not computed: the spectral radius {worst_radius:.6g} is not below 1", 0.0
    if (worst_radius < 1 or estimated) and first_k:   # the budget, not kmax, bounds k here
        k, why = operator_first_contractive_power(Mk, max(kmax, budget), budget)
    elif worst_radius < 1 or estimated:
        k, why, lam, _ = weighted_contractive_power(Mk, times[keep], max(kmax, budget), budget, weights)
    if k is None:   # no certificate: the verdict rests on the radii, which get the rest of RADIUS_BUDGET
        if radius_estimated(u_part.radius_source):
            radius, source = arpack_radius(op_u, power_u, RADIUS_BUDGET - RATE_BUDGET)
            u_part = replace(u_part, spectral_radius=radius, radius_source=source + named)
        if radius_full is not None and radius_estimated(radius_full[1]):
            radius_full = arpack_radius(op_full, power_full, RADIUS_BUDGET - RATE_BUDGET)
        worst_radius, worst_source, gel, hist = worst_of()
    full = LiftedAnalysis(worst_radius, worst_source, None, [int(keep.sum())], gel, hist, None, operator_norm(Mk),
                          k, int(keep.sum()), first_k or k is None, weight=lam)
    out = SampledMap(float(delay), M, full, u_part, x0_part, coupling, fixed, silent,
                     None if params is None else np.asarray(params, dtype=float).reshape(-1))
    out.method, out.certificate = "operator", why
    return out


METHODS = ("auto", "dense", "operator")
