"""``Budget``: every size, product count, tolerance, power and seed the verdict's numerics use, in one frozen object.

``verify(..., budget=Budget(...))`` passes it down to every sampled map, so a run is steered by its arguments and
the messages quote the budget that ran. ``Budget()`` holds the defaults; ``dataclasses.replace`` (or
``Budget(max_products=...)``) makes a changed copy. The comments give the measurement behind each default.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, replace

from symilc.errors import SymilcTypeError, SymilcValueError

ZERO_ALLOWED = ("dense_seeds",)   # 0: the map search takes no seeds from the dense parameter sample
#: The relative step of the central differences that form a map's trial Jacobian (``symilc.simulate_jacobian``'s
#: ``step``; a test holds the two equal).
DIFFERENCE_STEP = 1e-5
#: The relative error of a formed map's entries: the central differences' truncation, step^2 (for third derivatives
#: of the trial of order one; the tests check about 1e-10 against CasADi's forward AD) and their rounding, eps / step.
ENTRY_ERROR = DIFFERENCE_STEP ** 2 + 2.0 ** -52 / DIFFERENCE_STEP
#: The most coordinates method "auto" forms a map with (``Budget.operator_size``'s default).
FORMED_SIZE = 800
#: ``Budget.certificate_margin``'s default: the error of ||M||_2 on the largest formed map, from its entries'
#: (an entrywise relative error d moves the 2-norm by at most d ||M||_F <= d sqrt(size) ||M||_2) and from the
#: norm's own floating point (size x eps ||M||_2), at ||M||_2 = 1: 3.5e-9.
CERTIFICATE_MARGIN = math.sqrt(FORMED_SIZE) * ENTRY_ERROR + FORMED_SIZE * 2.0 ** -52


@dataclass(frozen=True)
class Budget:
    """The verdict's budgets and tolerances (frozen; ``dataclasses.replace`` makes a changed copy).

    Parameters
    ----------
    operator_size : int
        method "auto" forms M up to this many coordinates z = (x0, u) and goes matrix-free beyond (one map at
        tau = 0.035: formed 2.1 s vs matrix-free 2.6 s at 602 coordinates, 43.6 vs 8.4 s at 1 402).
    kmax : int
        The largest power k a dense certificate ||M^k||_2 < (1 - certificate_margin)^k looks at.
    certificate_margin : float
        How far below 1 a contraction certificate must be: ||(W) M^k (W^-1)||_2 <= (1 - certificate_margin)^k (every
        bound of a certificate: dense, matrix-free, over cells, a worst-case law's error norm), which proves a rate
        rho(M) <= 1 - certificate_margin. The computed M is not the map: its entries carry the central differences'
        error (``ENTRY_ERROR`` = step^2 + eps / step = 1.2e-10 relative at the step 1e-5), which moves ||M||_2 by up
        to sqrt(size) times that, and a norm of the k-th power by about k times the error of one power (plus the
        product's rounding, k size eps). The default, ``CERTIFICATE_MARGIN`` = sqrt(800) x 1.2e-10 + 800 eps =
        3.5e-9, covers both on the largest formed map (800 coordinates); the matrix-free products are AD, exact to
        their rounding (9e-13 at 40 004 coordinates). A rate within the margin of 1 is no certificate and no
        divergence: it is neutral, and the eigenvalue-1 analysis (``neutral_*``) decides. Must stay below
        ``neutral_trigger``, so that every such map gets that analysis. verify's rows of the paper's (7), (6) and
        the frozen-time factor pass at most 1 - certificate_margin too, fail from 1 + certificate_margin on, and are unknown
        within it of 1.
    squarings, small_block : int
        Repeated squarings of the dense Gelfand estimate; diagonal blocks up to ``small_block`` give the radius by
        LAPACK.
    eig_tol : float
        A larger diagonal block gives its radius by LAPACK when its eigenvalues' condition numbers prove it to this
        relative error (``lifted.dense.conditioned_radius``; a defective block fails: the Gelfand estimate then).
    certificate_products, sample_products, max_products : int
        Products with M the matrix-free certificate may spend: max(certificate_products, sample_products / (N + 1)),
        at most max_products (so its time stays about constant from N = 1 500 to 15 000 and linear beyond).
    radius_products, rate_products : int
        ARPACK's products on a radius before the power estimate stands; of those, what it gets before the
        certificate is tried (once a certificate decides, the radius is only the reported rate).
    power_steps, confirm_steps, weight_probe : int
        Products of the power estimate; products that confirm a Ritz value >= 1; products per time weight of the
        probe that ranks the weights.
    radius_tol : float
        ARPACK's relative residual (above the rounding floor of a product: 9e-13 at 40 004 coordinates).
    gram_tols : tuple of float
        eigsh's residuals on (M^k)^T M^k, loose first.
    decayed : float
        The chain's norm below which eigsh is asked about k when any k will do.
    gram_vectors : int
        eigsh's Lanczos basis on the Gram.
    neutral_rank, neutral_pairing, neutral_visible, neutral_drift, neutral_trigger : float
        The eigenvalue-1 analysis: rank of M - I, left/right pairing, visibility in e, drift, and how close to 1 a
        radius must be for it to run.
    weight_spans : tuple of float
        The lambda T tried for the time weight W = e^(-lambda t) (within e^(+-500): double range).
    max_vertices, max_delays : int
        ``symilc.verify``: every vertex of the parameter box up to this many; the delay refinement's cap.
    clearly_divergent : float
        Radii above it count as equal for the delay refinement.
    confirm_tol : float
        The confirmation's relative agreement with the predicted rate.
    start_tol, start_window, start_divergence : float, int, float
        The run from the declared x_1(0), u_1: it has entered the certified neighbourhood once, for
        ``start_window`` trials in a row, its step d_{k+1} = z_{k+2} - z_{k+1} agrees with the certified map's
        prediction M d_k to ``start_tol`` relative (the linearization then governs the loop); it diverges when
        sup|e_k| exceeds ``start_divergence`` x max(1, sup|e_1|) or a trial fails.
    param_grid, refine_steps, max_corners, tau_per_sample : int
        The worst-point search over the box: points per parameter on each axis through the worst point (at least 2,
        its bounds); rounds of
        the finite-difference (parabolic) refinement from the worst points; corners of the stack-up search; delays
        per sample time on the delay grid.
    box_cells, box_depth, box_maps, box_dims : int
        The certificate over cells of the box (``symilc.cells``): at most ``box_cells`` cells examined, a cell split
        at most ``box_depth`` times below its root cell, at most ``box_maps`` formed maps (each one trial Jacobian), and
        only for boxes of at most ``box_dims`` dimensions (the delay and the uncertain parameters): a cell costs
        up to 3^d + 2 d maps and ``box_checks`` more, a cell is begun only while that many are left (a check that
        refutes it costs d more, which may pass ``box_maps`` by d).
    box_step, box_margin : float
        The central-difference step of a cell's derivatives at its centre, as a fraction of its half-width; the
        factor on the estimated second-order remainder (the largest curvature seen on the cell's grid counts
        ``box_margin`` times).
    box_checks : int
        Interior points of each cell where the certified quantity is evaluated before the cell may close (the
        parameter sample's worst points inside the cell, then scrambled Sobol points of the cell): where one
        refutes the cell's estimated remainder, the cell splits instead of closing.
    dense_points, dense_seeds : int
        The dense sample of the parameter box (``dense_points`` scrambled Sobol points) over which verify
        evaluates the cheap per-point quantities, (7)'s rho, the initial-state factor (6) and the frozen-time
        factor; the ``dense_seeds`` worst points of each quantity (apart by at least half an axis-grid step) seed
        the sampled-map search (0: none; the search alone then looks), and the sample's worst points inside a cell
        are its first interior checks.
    seed : int
        The power estimate's start; ARPACK's start without one, the quiet-column test, the scan, the probe, the
        stack-up corners, the dense parameter sample and the cells' interior checks use seed + 1, + 2, + 3, + 4, + 5,
        + 6, + 7; the parameter design's Latin hypercube and the samples of Assumption 2's bounds use seed itself.
    """

    operator_size: int = FORMED_SIZE
    kmax: int = 2000
    certificate_margin: float = CERTIFICATE_MARGIN
    squarings: int = 14
    small_block: int = 8
    eig_tol: float = 1e-8
    certificate_products: int = 4000
    sample_products: int = 60_000_000
    max_products: int = 40_000
    radius_products: int = 3000
    rate_products: int = 600
    power_steps: int = 400
    confirm_steps: int = 32
    weight_probe: int = 32
    radius_tol: float = 1e-10
    gram_tols: tuple[float, ...] = (1e-2, 1e-4, 1e-10)
    decayed: float = 0.1
    gram_vectors: int = 4
    neutral_rank: float = 1e-7
    neutral_pairing: float = 1e-6
    neutral_visible: float = 1e-5
    neutral_drift: float = 1e-9
    neutral_trigger: float = 1e-5
    weight_spans: tuple[float, ...] = (0.0, 10.0, 30.0, 100.0, 300.0, 1000.0, -10.0, -30.0, -100.0, -300.0, -1000.0)
    max_vertices: int = 16
    max_delays: int = 17
    clearly_divergent: float = 2.0
    confirm_tol: float = 0.10
    start_tol: float = 0.05
    start_window: int = 3
    start_divergence: float = 1e3
    param_grid: int = 5
    refine_steps: int = 3
    max_corners: int = 64
    tau_per_sample: int = 4
    box_cells: int = 32
    box_depth: int = 5
    box_maps: int = 120
    box_dims: int = 3
    box_step: float = 1e-3
    box_margin: float = 2.0
    box_checks: int = 4
    dense_points: int = 256
    dense_seeds: int = 3
    seed: int = 0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "seed":
                ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
            elif isinstance(value, tuple):
                ok = len(value) > 0 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            elif f.type == "int":
                least = 0 if f.name in ZERO_ALLOWED else 1
                ok = isinstance(value, int) and not isinstance(value, bool) and value >= least
            else:
                ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
            if not ok:
                raise SymilcValueError(f"budget.{f.name}", f"is {value!r}",
                                       "give a positive number (a seed or dense_seeds: an integer >= 0; a tuple: "
                                       "numbers)")
        if self.param_grid < 2:   # the axis grid runs from a parameter's lower to its upper bound
            raise SymilcValueError("budget.param_grid", f"is {self.param_grid}",
                                   "give at least 2 points (a parameter's lower and upper bound)")
        if not self.certificate_margin < self.neutral_trigger:   # a rate within the margin gets the neutral analysis
            raise SymilcValueError("budget.certificate_margin", f"{self.certificate_margin!r} is not below "
                                   f"neutral_trigger = {self.neutral_trigger!r}",
                                   "give a margin below neutral_trigger (or raise neutral_trigger)")
        if self.rate_products > self.radius_products:
            raise SymilcValueError("budget.rate_products", f"{self.rate_products} exceeds radius_products = "
                                   f"{self.radius_products}", "give rate_products <= radius_products")

    def certificate_budget(self, N: int) -> int:
        """Products with M the matrix-free certificate may spend at N samples: max(certificate_products,
        sample_products / (N + 1)), at most max_products."""
        return int(min(self.max_products, max(self.certificate_products, self.sample_products // (N + 1))))

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}


def checked_margin(value, field: str = "margin") -> float:
    """``value`` as a margin below 1 a "< 1" must clear (``Budget.certificate_margin``'s kind): a float in [0, 1),
    else an error naming ``field``."""
    fix = f"give a number in [0, 1), e.g. the default {CERTIFICATE_MARGIN:.2g} (Budget.certificate_margin)"
    try:
        margin = float(value)
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError(field, f"is {value!r}", fix) from exc
    if not 0.0 <= margin < 1.0:
        raise SymilcValueError(field, f"is {margin!r}", fix)
    return margin


def as_budget(value) -> Budget:
    """``value`` as a Budget: None gives the defaults; a Budget passes; anything else is named."""
    if value is None:
        return Budget()
    if isinstance(value, Budget):
        return value
    raise SymilcValueError("budget", f"is a {type(value).__name__}", "give symilc.Budget(...) or leave it out")


def legacy_products(budget, products: int | None, caller: str) -> tuple[Budget, int | None]:
    """(Budget, products) of a function whose ``budget=`` was once the count of products with M.

    An int ``budget`` is that old keyword: it becomes ``products`` with a DeprecationWarning (the Budget is then
    the defaults); anything else goes through ``as_budget``. Giving both an int budget and products is named."""
    if isinstance(budget, int) and not isinstance(budget, bool):
        if products is not None:
            raise SymilcValueError(f"{caller}(budget=...)", f"is the old count of products ({budget}) and "
                                   f"products={products} is given too", "give products=<int> alone")
        warnings.warn(f"{caller}(budget=<int>) is deprecated: pass products={budget} (budget= takes a "
                      "symilc.Budget now)", DeprecationWarning, stacklevel=3)
        return Budget(), budget
    return as_budget(budget), products


def legacy_budget(budget, caller: str, **old) -> Budget:
    """The Budget of a function whose budget fields were once keywords (``old``: e.g. kmax=2000, None where not
    given; an int ``budget`` in kmax's old position counts as kmax): each given one replaces its Budget field,
    with a DeprecationWarning."""
    if isinstance(budget, int) and not isinstance(budget, bool) and old.get("kmax") is None:
        old["kmax"], budget = budget, None
    given = {name: value for name, value in old.items() if value is not None}
    budget = as_budget(budget)
    if given:
        spelled = ", ".join(f"{name}={value!r}" for name, value in given.items())
        warnings.warn(f"{caller}({spelled}) is deprecated: pass budget=symilc.Budget({spelled})",
                      DeprecationWarning, stacklevel=3)
        budget = replace(budget, **given)
    return budget
