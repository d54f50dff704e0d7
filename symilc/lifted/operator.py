"""Matrix-free spectra and certificates of a lifted map M given as a scipy LinearOperator (large N).

The radius by ARPACK (``arpack_radius``; a Ritz value >= 1 must grow like one before it is believed), else the
power iteration's estimate, marked untrusted; the certificate ||M^k||_2 < (1 - margin)^k
(``Budget.certificate_margin``: the computed map's own error) by a chain of products and eigsh on the Gram
(``operator_first_contractive_power``), or in a time-weighted 2-norm ||W M^k W^-1||_2 < (1 - margin)^k with
W = e^(-lambda t) (``weighted_contractive_power``): W M W^-1 has M's eigenvalues and is far closer to normal when an
error front travels along t, which keeps k bounded in N and makes ARPACK converge where LAPACK on M is off.
Every product count, tolerance and seed comes from the ``Budget`` passed in (its defaults where none is).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from symilc.lifted.budget import Budget, legacy_products
from symilc.lifted.decision import RadiusFact, format_rate, goal_text
from symilc.lifted.dense import norm2


def restricted_operator(M, keep: np.ndarray):
    """P M P^T for the coordinates ``keep`` (a boolean mask), as a LinearOperator."""
    from scipy.sparse.linalg import LinearOperator

    idx = np.flatnonzero(keep)

    def embed(v):
        z = np.zeros(M.shape[0])
        z[idx] = np.asarray(v, dtype=float).reshape(-1)
        return z

    def embed_columns(V):
        Z = np.zeros((M.shape[0], V.shape[1]))
        Z[idx] = V
        return Z

    return LinearOperator((idx.size, idx.size), matvec=lambda v: M.matvec(embed(v))[idx],
                          rmatvec=lambda w: M.rmatvec(embed(w))[idx],
                          matmat=lambda V: M.matmat(embed_columns(np.asarray(V, dtype=float)))[idx], dtype=float)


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


def power_estimate(M, steps: int = Budget.power_steps, seed: int = Budget.seed) -> PowerEstimate:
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


def operator_radius(M, budget: Budget | None = None, products: int | None = None, *, steps: int | None = None,
                    seed: int | None = None) -> tuple[RadiusFact, float, np.ndarray]:
    """(radius, gelfand, history): ``arpack_radius`` (``products``, default ``budget.radius_products``) after
    ``power_estimate`` (``budget.power_steps`` products).

    Deprecated: the old keywords ``steps``, ``seed`` and ``budget=<int>`` (the products) give the old result
    (radius value, source text, gelfand, history) with a DeprecationWarning."""
    old = steps is not None or seed is not None or (isinstance(budget, int) and not isinstance(budget, bool))
    budget, products = legacy_products(budget, products, "operator_radius")
    if old:
        warnings.warn("operator_radius(steps=, seed=, budget=<int>) is deprecated: pass budget=symilc.Budget("
                      "power_steps=..., seed=...) and products=<int>; it returns (RadiusFact, gelfand, history)",
                      DeprecationWarning, stacklevel=2)
        budget = Budget(power_steps=budget.power_steps if steps is None else steps,
                        seed=budget.seed if seed is None else seed)
    power = power_estimate(M, budget.power_steps, budget.seed)
    products = budget.radius_products if products is None else products
    fact = arpack_radius(M, power, products, budget)
    if old:
        return fact.value, fact._source(), power.gelfand, power.history
    return fact, power.gelfand, power.history


def arpack_radius(M, power: PowerEstimate, products: int | None = None, budget: Budget | None = None) -> RadiusFact:
    """ARPACK's largest |eigenvalue| of M (scipy eigs on the operator, the two of largest
    modulus, relative residual ``budget.radius_tol``), else the power iteration's estimate ``power``.

    ARPACK starts from the power iteration's last vector, rich in the dominant eigenvectors, and is asked for
    two eigenvalues, not six: below the top two the spectrum of a long-horizon map crowds (the linear delay
    model's W M W^-1 at N = 2 000: 0.711130 and 0.709312, then an ill-conditioned complex pair near 0.61), and six never
    converged there in 3 000 products; two converge to LAPACK's radius of the formed map (docs/findings.md; the
    power estimates there are off by up to 9e-4 between the two close top eigenvalues). A Ritz value >= 1, a
    divergence claim, must be confirmed: its Ritz vector must grow at that rate over ``budget.confirm_steps`` products
    (a far-from-normal map has Ritz values with tiny residuals far from any eigenvalue: ncv = 120 gave 10.2
    on that map, and 2.93 with residual 3e-15 on the well-posed map at N = 20 000, tau = 0.05). Where ARPACK does
    not converge within ``products`` products (its restarts are capped, so the cost stays linear in N), or its
    value >= 1 is not confirmed, the radius is the power-iteration estimate (method "power iteration", not
    trusted: never a divergence verdict). ``products`` None: ``budget.radius_products``; ``budget=<int>`` (the
    old count of products) is deprecated."""
    budget, products = legacy_products(budget, products, "arpack_radius")
    products = budget.radius_products if products is None else products
    from scipy.sparse.linalg import ArpackNoConvergence, eigs

    size = M.shape[0]
    gelfand = power.gelfand
    if power.zero is not None:
        return RadiusFact(0.0, "power iteration", True, power.zero)
    if size < 3:
        return RadiusFact(gelfand, "power iteration", False, "too small for ARPACK")
    k, ncv = min(2, size - 2), min(size, 60)   # ARPACK: k + 1 < ncv <= size
    start = power.vector if power.vector is not None else np.random.default_rng(budget.seed + 1).standard_normal(size)
    try:
        vals, vecs = eigs(M, k=k, which="LM", ncv=ncv, tol=budget.radius_tol,
                          maxiter=max(1, products // max(ncv - k, 1)), v0=start)
    except ArpackNoConvergence:
        return RadiusFact(gelfand, "power iteration", False, f"ARPACK did not converge in {products} products")
    top = int(np.argmax(np.abs(vals)))
    radius = float(abs(vals[top]))
    if radius >= 1.0:   # a divergence claim: its Ritz vector must grow like it
        growth = _growth(M, vecs[:, top], budget.confirm_steps)
        if abs(growth - radius) > 1e-3 * radius:
            return RadiusFact(gelfand, "power iteration", False, f"ARPACK's {radius:.6g} is not confirmed: its Ritz "
                              f"vector grows at {growth:.6g} per product over {budget.confirm_steps}")
    return RadiusFact(radius, "arpack", True)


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


def operator_norm(M, products: int = Budget.radius_products, tol: float = 1e-12, *,
                  budget: int | None = None) -> float | None:
    """||M||_2 of a LinearOperator: its largest singular value (ARPACK svds on M^T M); None when it does not
    converge within about ``products`` products. Deprecated: ``budget=<int>`` (the products) and a float in
    ``products``'s place (the old order was tol first)."""
    from scipy.sparse.linalg import ArpackNoConvergence, svds

    if isinstance(products, float):
        warnings.warn("operator_norm(M, tol) is deprecated: the second argument is products now; pass tol=...",
                      DeprecationWarning, stacklevel=2)
        products, tol = Budget.radius_products, products
    if budget is not None:
        _, products = legacy_products(budget, None, "operator_norm")

    if min(M.shape) < 2:
        v = M.matvec(np.ones(M.shape[1]))
        return float(np.linalg.norm(v))
    try:
        return float(svds(M, k=1, tol=tol, return_singular_vectors=False, random_state=0,
                          maxiter=max(1, products // 40))[0])
    except ArpackNoConvergence:
        return None


class _Spent(Exception):
    """Raised inside the Gram product when the next product would overrun the certificate's budget."""


class _Expands(Exception):
    """Raised inside the Gram product when some x has ||M^k x|| >= ||x|| (y = M^k x): proof that ||M^k||_2 >= 1."""

    def __init__(self, x: np.ndarray, y: np.ndarray):
        super().__init__()
        self.x, self.y = x, y


def operator_first_contractive_power(M, kmax: int = Budget.kmax, products: int | None = None,
                                     first: bool = True, name: str = "M",
                                     budget: Budget | None = None) -> tuple[int | None, str]:
    """(k, why): the first k <= kmax with ||M^k||_2 < (1 - margin)^k (``first``), else some such k, not necessarily
    the first; k None with the reason when none was found within ``products`` products with M. The margin is
    ``budget.certificate_margin`` (the bound clears 1 by the computed map's own error); "1" below stands for that goal.

    One chain y_j = M^j v advances a product per k: while ||y_j|| >= 1 (||v|| = 1), ||M^j||_2 >= 1 is proved and
    j is passed over. Where the chain has fallen below 1 (``first``; else below ``budget.decayed``) eigsh (ARPACK
    Lanczos, ``budget.gram_vectors`` vectors) on the Gram (M^k)^T M^k decides (the scan stops, whether or not the chain
    has fallen, at the first k where the budget left cannot pay for that basis, 2 k gram_vectors products: no
    k from there on can be certified, so about products / 9 is the most the lower bounds cost): a vector x
    it asks about with ||M^k x|| >= ||x|| rejects k after its k forward products and becomes the chain's v; a
    converged largest
    eigenvalue theta certifies k when sqrt(theta (1 + tol)) < 1 (Lanczos' theta is below the largest, by at most
    its residual; tol 1e-2, then 1e-4 and 1e-10 where that bound is too close to 1: a Gram whose top eigenvalues
    cluster converges slowly). So only the certifying k pays for a converged eigsh, and on a far-from-normal map
    a k costs about one product. ``why`` says up to which k every power is proved not contractive, and how much
    the proving vector grew (``name``: what to call M there). ``products`` None: ``budget.certificate_products``;
    ``budget=<int>`` (the old name of products) is deprecated."""
    budget, products = legacy_products(budget, products, "operator_first_contractive_power")
    products = budget.certificate_products if products is None else products
    found = _scan(M, kmax, products, first, name, budget)
    return found.k, found.why


@dataclass(frozen=True)
class Search:
    """One certificate search: ``k`` (None: not found) and ``why`` in words, ``norm`` the bound certified (or the
    last bound), ``spent`` the products with M, ``limit`` what stopped it without a certificate: "products" (the
    budget of products), "gram basis" (the budget left cannot pay for eigsh's first basis at this k), "kmax"."""

    k: int | None
    why: str
    norm: float | None
    spent: int
    limit: str | None = None
    weight: float = 0.0   # lambda (1/s) of the norm that certified (0: the plain 2-norm)

    def __iter__(self):
        """Deprecated: weighted_contractive_power's old result, unpacked as (k, why, lambda, norm)."""
        warnings.warn("unpacking weighted_contractive_power's result as (k, why, lambda, norm) is deprecated: read "
                      "its fields .k, .why, .weight, .norm", DeprecationWarning, stacklevel=2)
        return iter((self.k, self.why, self.weight, self.norm))


def _scan(M, kmax: int, products: int, first: bool, name: str, budget: Budget | None = None,
          target: float | None = None) -> Search:
    """``operator_first_contractive_power`` as a ``Search``: it certifies ||M^k||_2 < t^k, t = 1 -
    ``budget.certificate_margin`` (the bound clears 1 by the computed map's own error, so rho(M) <= ||M^k||_2^(1/k)
    < t), or t = ``target`` where a target below that is asked for; the description names the bound."""
    budget = Budget() if budget is None else budget
    margin = budget.certificate_margin
    target = 1.0 - margin if target is None or target >= 1.0 - margin else float(target)
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh

    size = M.shape[0]
    spent, v = 0, np.random.default_rng(budget.seed + 3).standard_normal(size)
    v /= np.linalg.norm(v)
    # the chain M^k v is kept as e^log_y y with y a unit vector (``_unit``): a chain that grows through a long
    # transient, or under a steep time weight, would overflow, and a trial's Jacobian refuses a non-finite direction
    y, log_y = v, 0.0
    proved, growth = 0, 1.0   # ||M^i||_2 >= 1 for every i <= proved; growth: the proving vector's ||M^proved v||
    value, bound, k = None, "= ", 0
    lanczos = min(size - 1, budget.gram_vectors)
    for k in range(1, int(kmax) + 1):
        y, step = _unit(M.matvec(y))
        log_y += step
        spent += 1
        grown = float(np.exp(min(log_y, LOG_EDGE)))   # ||M^k v||, held at the float range's edge (no k certifies there)
        lower = grown                      # a proved lower bound on ||M^k||_2
        value, bound = grown, ">= "
        goal = float(target) ** k          # ||M^k||_2 < goal certifies
        # eigsh's first Lanczos basis alone overruns the budget: no k from here on can be certified, and the
        # chain would only extend a lower bound (at N = 20 000 up to kmax: 2 000 products for ">= 1 up to 2 000")
        if size >= 3 and products - spent < 2 * k * lanczos:
            return Search(None, f"not computed beyond k = {k}: eigsh on (M^{k})^T M^{k} needs at least "
                          f"{2 * k * lanczos} products, {products - spent} of the budget of {products} are left"
                          + _proved_text(proved, growth, spent, name), None, spent, "gram basis")
        if grown < goal * (1.0 if first else budget.decayed) or (size < 3 and grown < goal):
            used = [0]

            def gram(x, k=k, used=used, goal=goal):
                if spent + used[0] + 2 * k > products:
                    raise _Spent()
                x = np.asarray(x, dtype=float).reshape(-1)
                z = x
                for _ in range(k):
                    z = M.matvec(z)
                used[0] += k
                if np.linalg.norm(z) >= goal * np.linalg.norm(x) > 0.0:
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
                    for tol in budget.gram_tols:   # loose first; tight only where the loose bound is too close to 1
                        vals, vecs = eigsh(gram_op, k=1, which="LA", v0=start, ncv=lanczos, tol=tol,
                                           maxiter=10 ** 6)   # the budget stops it (_Spent)
                        theta, start = max(float(vals[0]), 0.0), vecs[:, 0]
                        value, bound = float(np.sqrt(theta * (1.0 + tol))), "<= "
                        lower = max(lower, float(np.sqrt(theta)))   # a Rayleigh quotient of (M^k)^T M^k
                        if value < goal or theta >= goal ** 2:
                            break
                    if value >= goal:   # the Ritz vector carries the chain on
                        v = vecs[:, 0] / np.linalg.norm(vecs[:, 0])
                        y, log_y = v, 0.0
                        for _ in range(k):
                            y, step = _unit(M.matvec(y))
                            log_y += step
                        used[0] += k
            except (ArpackNoConvergence, _Spent):
                value, bound = None, "= "
            except _Expands as grew:
                scale = float(np.linalg.norm(grew.x))
                v, (y, log_y) = grew.x / scale, _unit(grew.y / scale)
                value = lower = float(np.exp(min(log_y, LOG_EDGE)))
                bound = ">= "
            spent += used[0]
            if value is not None and value < goal:
                which = "" if first else ", not necessarily the first k"
                return Search(k, f"||{name}^{k}||_2 <= {format_rate(value, 6)} < {_goal_text(target, k, margin)} "
                              f"({spent} products with M{which})", value, spent)
        if lower >= goal and proved == k - 1:
            proved, growth = k, lower
        if spent >= products:
            return Search(None, f"not computed beyond k = {k}: the budget of {products} products with M is spent "
                          f"(||{name}^{k}||_2 {bound}{value if value is None else round(value, 6)})"
                          + _proved_text(proved, growth, spent, name, target, margin), value, spent, "products")
    return Search(None, f"no k <= {kmax} with ||{name}^k||_2 < {_goal_text(target, 'k', margin)}"
                  + _proved_text(proved, growth, spent, name, target, margin), value, spent, "kmax")


LOG_EDGE = 709.0                   # log of the largest ||M^k v|| the scan reports: e^709 is near float's largest
FLOAT_EDGE = float(np.exp(LOG_EDGE))


def _unit(y) -> tuple[np.ndarray, float]:
    """(y / ||y||, log ||y||); a zero y stays zero (log -inf)."""
    y = np.asarray(y, dtype=float).reshape(-1)
    size = float(np.linalg.norm(y))
    return (y / size, float(np.log(size))) if size > 0.0 else (y, -np.inf)


def _goal_text(target: float, k, margin: float = 0.0) -> str:
    """The bound a scan certifies against: "(1 - margin)^k" (``goal_text``), or "t^k" for a target t below it."""
    return goal_text(margin, k) if target == 1.0 - margin else f"{target:.6g}^{k}"


def _proved_text(proved: int, growth: float, spent: int, name: str, target: float = 1.0,
                 margin: float = 0.0) -> str:
    """The lower bounds the scan proved, for ``operator_first_contractive_power``'s reason."""
    if proved < 2:
        return ""
    grows = "past the float range" if growth >= FLOAT_EDGE else f"to {growth:.4g}"
    return (f"; ||{name}^k||_2 >= {_goal_text(target, 'k', margin)} for every k <= {proved} (a unit vector grows "
            f"{grows} at k = {proved}; {spent} products)")


def weighted(M, w: np.ndarray):
    """W M W^-1 for W = diag(w), as a LinearOperator (its transpose W^-1 M^T W)."""
    from scipy.sparse.linalg import LinearOperator

    return LinearOperator(M.shape, matvec=lambda x: w * M.matvec(np.asarray(x, dtype=float).reshape(-1) / w),
                          rmatvec=lambda x: M.rmatvec(w * np.asarray(x, dtype=float).reshape(-1)) / w,
                          matmat=lambda X: w[:, None] * M.matmat(np.asarray(X, dtype=float) / w[:, None]),
                          dtype=float)


def time_weight(lam: float, times: np.ndarray) -> np.ndarray:
    """w = e^(-lambda (t - t_mid)) at ``times`` (t_mid the middle of their span, so w stays within e^(+-lambda T / 2))."""
    times = np.asarray(times, dtype=float)
    return np.exp(-lam * (times - 0.5 * (times.max() + times.min()))) if times.size else np.ones(0)


def time_weights(M, times: np.ndarray, budget: Budget | None = None) -> list[tuple[float, np.ndarray]]:
    """[(lambda, w)], w = ``time_weight(lambda, times)`` at the coordinates' times, for lambda T in ``budget.weight_spans``
    (T the span of ``times``; lambda 0: the plain 2-norm), best first: ordered by the norm a probe chain of
    ``budget.weight_probe`` products from one unit vector reaches under W M W^-1 (the smaller, the shorter the
    transient; the chain is normalized at every product, so only its log-norm grows). The grid's steps are
    about 3, so the best lambda != 0 is refined by factors 3^(+-1/2), then 3^(+-1/4) around the best so far (the
    well-posed map at N = 2 000, tau = 0.05: lambda = 1 /s leaves a transient the power iteration reads as 0.819
    and ARPACK needs 815 products; at 2 /s both give the radius 0.803773, ARPACK in 61). A weight under which one
    product overflows (lambda above the decay rate of the map's anticipating part: W M W^-1 is then unbounded
    in all but name) is left out, except lambda = 0. At most (len(weight_spans) + 4) * weight_probe products."""
    budget = Budget() if budget is None else budget
    times = np.asarray(times, dtype=float)
    T = float(times.max() - times.min()) if times.size else 0.0
    widest = max(abs(span) for span in budget.weight_spans) * (1.0 + 1e-12)

    def probe(lams: list[float]) -> list[tuple[float, float, np.ndarray]]:
        ws = [time_weight(lam, times) for lam in lams]
        logs = _probe_chains(M, ws, budget.weight_probe, budget.seed + 4)   # the same unit start for every lambda
        # overflowed (log inf): unusable, except lambda 0
        return [(log, lam, w) for log, lam, w in zip(logs, lams, ws, strict=True) if log < np.inf or lam == 0.0]

    def order(p):
        return p[0], p[1]

    probes = probe(sorted({span / T for span in budget.weight_spans} if T > 0 else {0.0}))
    best = min(probes, key=order)
    for step in (3.0 ** 0.5, 3.0 ** 0.25):
        if best[1] == 0.0 or not np.isfinite(best[0]):
            break
        probes += probe([lam for lam in (best[1] / step, best[1] * step) if abs(lam) * T <= widest])
        best = min(probes, key=order)
    return [(lam, w) for _, lam, w in sorted(probes, key=order)]


def _probe_chains(M, ws: list[np.ndarray], steps: int, seed: int) -> list[float]:
    """log ||(W M W^-1)^steps v|| for each weight w of ``ws`` (W = diag(w)) from one seeded unit v, normalized at
    every product: ``power_estimate``'s ``log_norm`` (-inf where a chain reaches 0, inf where a product overflows),
    the chains run side by side as the columns of one ``M.matmat`` per step (the compiled trial's SIMD lanes), each
    column the product a single chain would take, bit for bit."""
    v = np.random.default_rng(seed).standard_normal(M.shape[0])
    v /= np.linalg.norm(v)
    logs = [0.0] * len(ws)
    live = list(range(len(ws)))
    V = np.repeat(v[:, None], len(ws), axis=1)
    W = np.column_stack(ws) if ws else np.ones((M.shape[0], 0))
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(int(steps)):
            if not live:
                break
            Y = np.ascontiguousarray((W[:, live] * M.matmat(V / W[:, live])).T)   # a row per live chain
            kept = []
            for row, j in zip(Y, live, strict=True):
                norm = float(np.linalg.norm(row))
                if norm == 0.0 or not np.isfinite(norm):
                    logs[j] = -np.inf if norm == 0.0 else np.inf
                    continue
                logs[j] += np.log(norm)
                row /= norm
                kept.append(j)
            V = Y[[live.index(j) for j in kept]].T
            live = kept
    return logs


def weighted_contractive_power(M, times: np.ndarray, kmax: int = Budget.kmax,
                               products: int | None = None, weights: list | None = None,
                               budget: Budget | None = None, target: float | None = None) -> Search:
    """A ``Search`` (k, why, norm, weight lambda): some k with ||W M^k W^-1||_2 <= norm < (1 - margin)^k,
    W = diag(e^(-lambda (t - t_mid))), t the time of each coordinate (``times``), which certifies convergence:
    rho(M) = rho(W M W^-1) <= ||W M^k W^-1||_2^(1/k).

    The exponentially weighted norm is the lambda-norm of ILC's convergence proofs (the paper's among them), here
    in 2-norm form. A learning transient that travels forward in time (an error front crossing the horizon
    while it grows) makes ||M^k||_2 < 1 only once it has left the horizon, after about as many trials as the
    horizon is long (the well-posed design: k = 66 / 505 / thousands at N = 200 / 2 000 / 20 000); a weight
    that falls along t discounts the front by e^(-lambda) per unit of time it travels, so a k bounded in N
    certifies (8 / 17 / 24 at lambda = 2.28 / 1.73 / 1 /s). The weights are ``time_weights``'s (or ``weights``,
    from it), tried best first by ``operator_first_contractive_power`` with the products left. ``products`` None:
    ``budget.certificate_products``; ``budget=<int>`` (the old name of products) is deprecated, and so is unpacking
    the result as the old (k, why, lambda, norm). The bound must clear 1 by ``budget.certificate_margin`` (the
    computed map's own error): norm < (1 - margin)^k. ``target`` t below 1 - margin asks for more:
    ||W M^k W^-1||_2 <= norm < t^k, which proves rho(M) <= norm^(1/k) < t (a block's radius shown below another
    block's)."""
    budget, products = legacy_products(budget, products, "weighted_contractive_power")
    products = budget.certificate_products if products is None else products
    times = np.asarray(times, dtype=float)
    spent = 0
    if weights is None:
        weights = time_weights(M, times, budget)
        spent = len(weights) * budget.weight_probe
    mid = 0.5 * (times.max() + times.min()) if times.size else 0.0
    reasons, limit = [], "products"
    for lam, w in weights:
        if spent >= products:
            break
        name = f"M_W(lambda = {lam:.4g})" if lam else "M"
        found = _scan(weighted(M, w) if lam else M, kmax, products - spent, False, name, budget, target)
        spent += found.spent
        if found.k is not None:
            where = (f"; M_W = W M W^-1, W = diag(e^(-lambda (t - {mid:.4g}))): rho(M) <= "
                     f"{found.norm ** (1.0 / found.k):.6g}" if lam else "")
            return Search(found.k, found.why + where + f"; {spent} products in all for the certificate", found.norm,
                          spent, None, lam)
        reasons.append(found.why)
        limit = found.limit
    return Search(None, "; ".join(reasons) or f"not computed: the budget of {products} products went on the probes",
                  None, spent, limit)
