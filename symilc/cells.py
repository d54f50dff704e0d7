"""The certificate over cells of the declared box (parameters x delay interval): ``box_certificate``.

The box is cut into cells. Along the delay the cuts include every multiple of the sample time dT (and of dT / 2
with a declared history, ``delay_cuts``): there the input's jumps, repeated through the delay, cross the samples,
and the sampled map's curvature in tau jumps, so a cell holds one smooth piece (the simulator cuts its own grid at
tau mod dT and 2 tau mod dT for the same reason, ``symilc.simulation.fixed_grid``). On each cell the certified
quantity is q(theta) = ||W M(theta)^k W^-1||_2 over the output-relevant coordinates, with W = e^(-lambda t) and k
those of the ``Certificate`` that ``symilc.lifted.decide`` produced for the map at the cell's centre (k doubled
while q there is at least 1/2 and doubling lowers it: any k with q < 1 certifies, and a smaller q leaves room for
the change across the cell), held fixed across the cell. In the cell's scaled coordinates s in [-1, 1]^d
(theta = centre + s * half-width), with G(s) = W M^k W^-1:

    G(s) = G(0) + sum_i s_i g_i + R(s),     g_i = dG/ds_i at the centre (central differences, step ``box_step``),

and q(s) <= max over the 2^d vertices of ||G(0) + sum_i s_i g_i||_2 (exact: the norm of an affine function is
convex, so its largest value on the cube is at a vertex) + sup ||R||. The remainder is ESTIMATED, not bounded:
from the 3^d grid (centre, faces, edges, corners) its Hessian H_ij is read off (H_ii = R(e_i) + R(-e_i), H_ij from
the four points +-e_i +- e_j) together with the largest misfit of that quadratic at the grid points (third and
higher orders), and sup ||R|| is taken as ``box_margin`` x (1/2 sum_ij ||H_ij||_2 + largest misfit). A cell
closes when the bound is below (1 - margin)^k (``Budget.certificate_margin``: the formed maps' own error, the margin
every certificate clears) and the estimate survives ``Budget.box_checks`` interior points off the grid (the caller's
``probes`` inside the cell, the most suspect first, then scrambled Sobol points of the cell): at each, the remainder
G(s) - G(0) - sum_i s_i g_i must stay within the estimated sup ||R||; one that does not refutes the cell, which is
then split along the axis whose own share of that point carries most of the remainder. Otherwise it is split in half
along the coordinate that changes G most, down to ``Budget.box_depth`` splits, within ``box_cells`` cells and
``box_maps`` formed maps. Everything is in the
``BoxCertificate``: the cells, their bounds, the first one that did not close and why, the parameter points the maps
were formed at.

The maps are formed by ``symilc.lifted.maps.formed_map`` on the simulator's sweep build (the delay a run-time input:
one compiled trial serves every delay of the cells); the map at each cell's centre is a full ``sampled_map``, whose
verdict gives the certificate. Only formed (dense) maps and 2-norm certificates are bounded: a matrix-free map, a
worst-case law's error-norm bound and a fixed-point family (its spectral projector moves across the cell) are not,
and the verdict then rests on the worst-point search (``symilc.verification``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import qmc

from symilc.desired import resample
from symilc.errors import SymilcValueError
from symilc.lifted.budget import Budget
from symilc.lifted.decision import Decision, format_rate, goal_text
from symilc.lifted.dense import one_blas_thread
from symilc.lifted.maps import formed_map, sampled_map, uses_operator

BOUNDED = ("2-norm", "weighted 2-norm")
REMAINDER = ("the second-order remainder is estimated from the map on the cell's 3^d grid (its curvature there, "
             "times box_margin), not bounded, and checked at box_checks interior points of each cell ({checks}), a "
             "cell whose check refutes it split: a map that curves much faster inside a cell than on its grid and "
             "its checks can escape the bound")
PROBED = "the worst points of the dense parameter sample inside it, then scrambled Sobol points"
UNPROBED = "scrambled Sobol points"


@dataclass(frozen=True)
class Cell:
    """One cell: ``lo``, ``hi`` per dimension (``BoxCertificate.dims``), its ``depth`` below its root cell, the
    certificate's ``k`` and ``weight`` (lambda of W = e^(-lambda t)) from the map at its centre, the certified
    quantity there (``centre``), its bound over the cell (``bound``: the linear part ``linear`` plus the estimated
    remainder ``remainder``), whether it ``closed`` (bound < (1 - ``Budget.certificate_margin``)^k) and ``why`` not."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    depth: int
    k: int | None = None
    weight: float = 0.0
    centre: float | None = None
    linear: float | None = None
    remainder: float | None = None
    bound: float | None = None
    closed: bool = False
    why: str = ""
    checked: int = 0
    checked_max: float | None = None
    refuted: bool = False

    def where(self, dims) -> str:
        return ", ".join(f"{name} in [{a:.6g}, {b:.6g}]" for name, a, b in zip(dims, self.lo, self.hi, strict=True))

    def to_dict(self, dims) -> dict:
        return {"box": {name: [a, b] for name, a, b in zip(dims, self.lo, self.hi, strict=True)}, "depth": self.depth,
                "k": self.k, "weight": self.weight, "centre": self.centre, "linear": self.linear,
                "remainder": self.remainder, "bound": self.bound, "closed": self.closed, "why": self.why,
                "checked": self.checked, "checked_max": self.checked_max, "refuted": self.refuted}


@dataclass(frozen=True)
class BoxCertificate:
    """The certificate over cells: ``certified`` when every cell closed; ``dims`` ("tau", then the uncertain
    parameters' names) and ``box`` ((lo, hi) per dimension); ``cells``: the closed cells, then the first that did not
    close; ``unexamined``: cells left when it stopped; ``maps``: maps formed; ``points``: the parameter points they
    were formed at; ``why``: why it was not attempted or did not close ("" when certified); ``refuted``: how many
    cells an interior check refuted (each split, or the first that could not be split ends the attempt);
    ``divergent``: the maps formed at a cell's centre that were shown to diverge, {(tau, parameter tuple):
    SampledMap}, keyed as the worst-point search's maps: scenarios of the box that diverge, which the verdict
    counts as it counts the search's."""

    certified: bool
    dims: tuple[str, ...]
    box: tuple[tuple[float, float], ...]
    cells: tuple[Cell, ...] = ()
    unexamined: int = 0
    maps: int = 0
    points: tuple[tuple[float, ...], ...] = ()
    why: str = ""
    rests_on: str = REMAINDER.format(checks=UNPROBED)
    roots: int = 0
    limits: dict = field(default_factory=dict)
    refuted: int = 0
    divergent: dict = field(default_factory=dict, repr=False)

    @property
    def closed(self) -> list[Cell]:
        return [c for c in self.cells if c.closed]

    @property
    def largest(self) -> float | None:
        """The largest bound over the closed cells."""
        return max((c.bound for c in self.closed), default=None)

    @property
    def failing(self) -> Cell | None:
        return next((c for c in self.cells if not c.closed), None)

    def describe(self) -> str:
        box = " x ".join(f"{name} in [{a:.4g}, {b:.4g}]" for name, (a, b) in zip(self.dims, self.box, strict=True))
        split = f"; {self.refuted} cell(s) split where an interior check refuted the estimate" if self.refuted else ""
        if self.certified:
            return (f"certified over the box {box} in {len(self.cells)} cells: ||W M^k W^-1||_2 <= "
                    f"{format_rate(self.largest)} < (1 - margin)^k on every cell (k and W from the certificate at each "
                    f"cell's centre; {self.rests_on}{split})")
        bad = self.failing
        where = f" at {bad.where(self.dims)}" if bad is not None else ""
        return (f"no certificate over the box {box}: {self.why}{where}"
                + (f" ({len(self.closed)} cell(s) closed, {self.unexamined} not examined{split})" if self.cells else ""))

    def to_dict(self) -> dict:
        return {"certified": self.certified, "dims": list(self.dims), "box": [list(b) for b in self.box],
                "cells": len(self.closed), "largest_bound": self.largest, "maps": self.maps,
                "root_cells": self.roots, "unexamined": self.unexamined, "why": self.why, "refuted": self.refuted,
                "rests_on": ("||W M(theta)^k W^-1||_2 <= max over the cell's vertices of the norm of its first-order "
                             "Taylor model at the centre (exact) + the second-order remainder (estimated, and "
                             "checked inside the cell); " + self.rests_on),
                "not_closed": [c.to_dict(self.dims) for c in self.cells if not c.closed],
                "closed": [c.to_dict(self.dims) for c in self.closed], "limits": self.limits,
                "divergent": [{"delay": tau, "parameters": list(pt), "rate": m.verdict.rate}
                              for (tau, pt), m in self.divergent.items()],
                "text": self.describe()}


def delay_cuts(problem) -> list[float]:
    """tau1, tau2 and every multiple of dT between them (with a declared history, every multiple of dT / 2 too),
    each to 12 decimals like ``symilc.verification.delay_grid``: where the sampled map's second derivative in tau
    jumps. An input jump at t_i reappears through the delay as a jump of x'' at t_i + tau, and y(t_j) changes its
    curvature in tau when t_i + tau crosses t_j; a history that differs from x(0) makes x' jump at tau and x'' at
    2 tau, one derivative lower."""
    tau1, tau2 = problem.delay_bounds
    dT = problem.sample_time
    step = dT / 2 if problem.plant.history is not None else dT
    eps = 1e-9 * max(dT, tau2)
    cuts = [float(tau1)]
    for j in range(int(np.floor(tau1 / step)) + 1, int(np.ceil(tau2 / step)) + 1):
        t = round(j * step, 12)
        if tau1 + eps < t < tau2 - eps:
            cuts.append(t)
    return cuts + [float(tau2)]


def box_certificate(problem, law, desired, budget: Budget, law_jac: dict | None = None,
                    build: str = "sweep", known: dict | None = None, compiled=(), probes=None) -> BoxCertificate:
    """The ``BoxCertificate`` of ``law`` on ``problem`` over the box of its uncertain parameters and its delay
    interval (module docstring), along ``desired``; ``law_jac``: an affine law's Jacobians (they do not depend on
    the point); ``build``: the simulator build of the maps it forms; ``known``: maps already formed, {(tau,
    parameter tuple): SampledMap} (the worst-point search's), used where a cell's grid meets them; ``compiled``:
    delays whose fixed build is compiled already (the search's): their maps use it (a trial Jacobian in less than
    half the time of the sweep build's; the two builds' maps agree to about 1e-9); ``probes``: parameter points
    (P, n_p), the most suspect first (verify's dense sample ranked by its cheap quantities,
    ``symilc.parameter_sample.CheapSample.ranked``): those inside a cell are its first interior checks."""
    plant = problem.plant
    tau1, tau2 = problem.delay_bounds
    bounds = plant.param_bounds
    names = [q.name for q in plant.parameters]
    moving = [i for i in range(len(names)) if bounds[i, 1] > bounds[i, 0]]
    dims = (("tau",) if tau2 > tau1 else ()) + tuple(names[i] for i in moving)
    box = (((float(tau1), float(tau2)),) if tau2 > tau1 else ()) + tuple(
        (float(bounds[i, 0]), float(bounds[i, 1])) for i in moving)
    limits = {"box_cells": budget.box_cells, "box_depth": budget.box_depth, "box_maps": budget.box_maps,
              "box_dims": budget.box_dims, "box_step": budget.box_step, "box_margin": budget.box_margin,
              "box_checks": budget.box_checks}

    def refused(why: str) -> BoxCertificate:
        return BoxCertificate(False, dims, box, why=why, limits=limits)

    if plant.discrete:
        return refused("a discrete-time plant: its delays are whole samples, checked one by one")
    if not dims:
        return refused("the box is a single point")
    if len(dims) > budget.box_dims:
        return refused(f"the box has {len(dims)} dimensions, more than box_dims = {budget.box_dims} (a cell costs "
                       "3^d + 2 d maps and box_checks interior checks)")
    if uses_operator(problem, law, "auto", budget):
        return refused("the maps are matrix-free (more than operator_size coordinates): no formed M to bound")
    # the cells' matrices are small (at most operator_size): one BLAS thread runs them fastest, and on a machine
    # whose cores are shared a pool of spinning BLAS threads made a 204 x 204 product 40 times slower; one thread
    # also makes the certificate's digits the machine's, not its core count's (``one_blas_thread``)
    with one_blas_thread():
        return _Cells(problem, law, desired, budget, law_jac, build, dims, box, moving, limits, known or {},
                      compiled, probes).run()


class _Cells:
    """The state of one certificate run: the formed maps by point, the count of maps, the cells."""

    def __init__(self, problem, law, desired, budget, law_jac, build, dims, box, moving, limits, known, compiled,
                 probes=None):
        self.problem, self.law, self.desired, self.budget = problem, law, desired, budget
        self.law_jac, self.build, self.dims, self.box, self.limits = law_jac, build, dims, box, limits
        self.has_tau = dims[:1] == ("tau",)
        self.moving = moving
        self.maps: dict[tuple, tuple] = {}
        self.powers: dict[tuple, tuple[np.ndarray, float]] = {}
        self.count = 0
        self.divergent: dict[tuple, object] = {}
        self.compiled = {round(float(t), 12) for t in compiled}
        self.known = {_rounded(tau, pt): m for (tau, pt), m in known.items()
                      if getattr(m, "method", None) == "dense"}
        count = problem.plant.param_bounds.shape[0]
        self.probes = (np.zeros((0, len(moving))) if probes is None or count == 0 else
                       np.asarray(probes, dtype=float).reshape(-1, count)[:, moving])
        # the same scrambled Sobol points of the scaled cell [-1, 1]^d for every cell
        self.sobol = 2 * qmc.Sobol(len(dims), scramble=True, seed=budget.seed + 7).random_base2(
            int(np.ceil(np.log2(budget.box_checks))))[: budget.box_checks] - 1

    # --- points of the box -----------------------------------------------------------------------
    def scenario(self, theta) -> tuple[float, np.ndarray | None]:
        """(tau, full parameter vector or None) of a point of the box."""
        plant = self.problem.plant
        tau = theta[0] if self.has_tau else self.problem.delay_bounds[0]
        rest = theta[1:] if self.has_tau else theta
        if not plant.parameters:
            return float(tau), None
        p = np.array(plant.nominal_params, dtype=float)   # a parameter with equal bounds stays nominal
        for i, v in zip(self.moving, rest, strict=True):
            p[i] = v
        return float(tau), p

    def near(self, tau, p):
        return resample(self.problem, self.desired, self.problem.timepts, tau, params=p)

    def matrix(self, theta) -> tuple:
        """(M, fixed, silent) at ``theta`` (cached)."""
        key = tuple(float(v) for v in theta)
        if key not in self.maps:
            tau, p = self.scenario(key)
            old = self.known.get(_rounded(tau, () if p is None else p))
            if old is not None:
                self.maps[key] = (old.matrix, old.fixed, old.silent)
                return self.maps[key]
            self.maps[key] = formed_map(self.problem, self.law, tau, self.near(tau, p), p, self.law_jac,
                                        self.build_at(tau))
            self.count += 1
        return self.maps[key]

    def build_at(self, tau: float) -> str:
        return "fixed" if round(float(tau), 12) in self.compiled else self.build

    def power(self, theta, keep, k: int, scale: np.ndarray) -> np.ndarray:
        """G = W M^k W^-1 on the kept coordinates at ``theta`` (cached per k and W)."""
        key = _power_key(theta, keep, k, scale)
        if key not in self.powers:
            M, fixed, silent = self.matrix(theta)
            if not np.array_equal(~(fixed | silent), keep):
                raise _Open("the left-out coordinates (fixed or silent) differ inside the cell from its centre's")
            P, err = _power(M[np.ix_(keep, keep)], k)
            self.powers[key] = ((scale[:, None] * P) / scale[None, :], err * float(np.max(scale) / np.min(scale)))
        return self.powers[key][0]

    def rounding(self, theta, keep, k: int, scale: np.ndarray) -> float:
        """The bound on the rounding of G at ``theta`` (``_power``)."""
        self.power(theta, keep, k, scale)
        return self.powers[_power_key(theta, keep, k, scale)][1]

    def checks(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[float, ...]]:
        """The cell's ``box_checks`` interior check points in its scaled coordinates: first the probes inside it,
        the most suspect first, at most half of them (each with the delay of the Sobol point it takes the place
        of), then the scrambled Sobol points of the cell."""
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        off = int(self.has_tau)
        inside = self.probes[np.all((self.probes >= lo[off:]) & (self.probes <= hi[off:]), axis=1)]
        out = []
        for j, q in enumerate(inside[: (self.budget.box_checks + 1) // 2]):
            s = self.sobol[j].copy()
            s[off:] = np.divide(q - mid[off:], half[off:], out=np.zeros_like(q), where=half[off:] > 0)
            out.append(tuple(float(v) for v in s))
        return out + [tuple(float(v) for v in s) for s in self.sobol[len(out):]]

    # --- the cells ----------------------------------------------------------------------------------
    def roots(self) -> list[tuple[tuple, tuple]]:
        taus = delay_cuts(self.problem) if self.has_tau else [None, None]
        rest = self.box[1:] if self.has_tau else self.box
        out = []
        for a, b in zip(taus[:-1], taus[1:], strict=True):
            lo = ((a,) if self.has_tau else ()) + tuple(r[0] for r in rest)
            hi = ((b,) if self.has_tau else ()) + tuple(r[1] for r in rest)
            out.append((lo, hi))
        return out

    def run(self) -> BoxCertificate:
        b = self.budget
        roots = self.roots()
        stack = [(lo, hi, 0) for lo, hi in reversed(roots)]
        done: list[Cell] = []
        why, refuted = "", 0
        while stack:
            if (len(done) >= b.box_cells
                    or self.count + 3 ** len(self.dims) + 2 * len(self.dims) + b.box_checks > b.box_maps):
                why = (f"the budget ran out (box_cells = {b.box_cells}, box_maps = {b.box_maps}) before every cell "
                       "closed")
                break
            lo, hi, depth = stack.pop()
            cell, split = self.cell(lo, hi, depth)
            refuted += cell.refuted
            if cell.closed:
                done.append(cell)
                continue
            if split is not None and depth < b.box_depth:
                i = split
                mid = 0.5 * (lo[i] + hi[i])
                stack.append((lo[:i] + (mid,) + lo[i + 1:], hi, depth + 1))
                stack.append((lo, hi[:i] + (mid,) + hi[i + 1:], depth + 1))
                continue
            if split is not None:
                cell = _with(cell, why=cell.why + f"; not closed after {b.box_depth} splits (box_depth)")
            done.append(cell)
            why = cell.why
            break
        points = sorted({tuple(self.scenario(key)[1].tolist()) if self.problem.plant.parameters else ()
                         for key in self.maps})
        ok = not why and not stack
        return BoxCertificate(ok, self.dims, self.box, tuple(done), len(stack), self.count, tuple(points),
                              why, REMAINDER.format(checks=PROBED if len(self.probes) else UNPROBED), len(roots),
                              self.limits, refuted, self.divergent)

    def cell(self, lo, hi, depth) -> tuple[Cell, int | None]:
        """One cell's bound: (Cell, the dimension to split along, or None when splitting cannot help)."""
        lo, hi = np.array(lo, float), np.array(hi, float)
        d = lo.size
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        base = Cell(tuple(lo.tolist()), tuple(hi.tolist()), depth)

        def at(s) -> tuple:   # the point of scaled coordinates s; the grid's -1, 0, 1 exactly lo, mid, hi
            return tuple(float(lo[i] if v == -1 else hi[i] if v == 1 else mid[i] + v * half[i])
                         for i, v in enumerate(s))

        try:
            tau, p = self.scenario(at((0,) * d))
            centre_map = self.known.get(_rounded(tau, () if p is None else p))   # the search's map, if it has one
            if centre_map is None:
                centre_map = sampled_map(self.problem, self.law, tau, self.near(tau, p), params=p,
                                         budget=self.budget, law_jac=self.law_jac, first_k=False,
                                         build=self.build_at(tau), method="dense")
                self.count += 1
            self.maps[at((0,) * d)] = (centre_map.matrix, centre_map.fixed, centre_map.silent)
            verdict = centre_map.verdict
            if verdict.decision is Decision.DIVERGES:   # a scenario of the box shown to diverge: the verdict's too
                self.divergent[_rounded(tau, () if p is None else p)] = centre_map
            cert = verdict.facts.certificate
            if verdict.decision is not Decision.CONVERGES or cert is None or cert.kind not in BOUNDED:
                what = (f"a {cert.kind} certificate" if cert is not None and cert.kind not in BOUNDED else
                        f"the map at the cell's centre: {verdict.decision.value}")
                if verdict.decision is Decision.FIXED_POINT_FAMILY:
                    what = "a fixed-point family at the cell's centre (its spectral projector moves across the cell)"
                return _with(base, why=f"{what}: not bounded over cells"), None
            keep = centre_map.keep
            n = self.problem.plant.n
            times = np.concatenate([np.zeros(n), np.repeat(self.problem.timepts, self.problem.plant.m)])[keep]
            scale = np.exp(-cert.weight * times)
            k = int(cert.k)

            def G(s):
                return self.power(at(s), keep, k, scale)

            G0 = G((0,) * d)
            while _fro(G0) >= 0.5 and 2 * k <= self.budget.kmax:   # room for the change across the cell
                k *= 2
                twice = G((0,) * d)
                if not _fro(twice) < _fro(G0):
                    k //= 2
                    break
                G0 = twice
            eta = self.budget.box_step
            grads = []
            for i in range(d):
                e = np.zeros(d)
                e[i] = eta
                grads.append((G(tuple(e)) - G(tuple(-e))) / (2 * eta))
            grid = [s for s in itertools.product((-1, 0, 1), repeat=d) if any(s)]
            R = {s: G(s) - G0 - sum(si * g for si, g in zip(s, grads, strict=True)) for s in grid}
            # the rounding of the powers M^k, the largest on the grid; the differences' rounding: 2 of it / (2 eta)
            rounding = max(self.rounding(at(s), keep, k, scale) for s in [(0,) * d, *grid])
            rounding *= 1 + d / eta
        except SymilcValueError as exc:   # a trial of the cell failed: no linearization there
            return _with(base, why=f"a map of the cell could not be formed: {exc}"), None
        except _Open as exc:
            return _with(base, why=str(exc)), None
        H = np.zeros((d, d), dtype=object)
        for i in range(d):
            unit = tuple(int(j == i) for j in range(d))
            H[i, i] = R[unit] + R[tuple(-v for v in unit)]
            for j in range(i + 1, d):
                pp = tuple(int(q in (i, j)) for q in range(d))
                pm = tuple(1 if q == i else -1 if q == j else 0 for q in range(d))
                H[i, j] = H[j, i] = (R[pp] + R[tuple(-v for v in pp)] - R[pm] - R[tuple(-v for v in pm)]) / 4
        sizes = np.array([[_fro(H[i, j]) for j in range(d)] for i in range(d)])
        misfit = max(_fro(R[s] - 0.5 * sum(s[i] * s[j] * H[i, j] for i in range(d) for j in range(d))) for s in grid)
        remainder = self.budget.box_margin * (0.5 * float(sizes.sum()) + float(misfit)) + float(rounding)
        linear = max(np.linalg.norm(G0 + sum(v * g for v, g in zip(s, grads, strict=True)), 2)
                     for s in itertools.product((-1, 1), repeat=d))
        bound = float(linear + remainder)
        margin = self.budget.certificate_margin   # the formed maps' own error, as for the centre's certificate
        closed = bound < (1.0 - margin) ** k
        cell = _with(base, k=k, weight=float(cert.weight), centre=float(np.linalg.norm(G0, 2)), linear=float(linear),
                     remainder=remainder, bound=bound, closed=closed,
                     why="" if closed else f"the bound {format_rate(bound)} is not below {goal_text(margin, k)}")
        change = [_fro(grads[i]) + 0.5 * sizes[i].sum() for i in range(d)]
        if not cell.closed:
            return cell, int(np.argmax(change))
        # the estimate is put to the test before the cell closes: at interior points off the grid the remainder
        # G(s) - G0 - sum s_i g_i must stay within it (then ||G(s)||_2 <= bound there too)
        def off_model(s) -> float:   # ||G(s) - G0 - sum s_i g_i||_2: the remainder at s
            return float(np.linalg.norm(G(s) - G0 - sum(si * g for si, g in zip(s, grads, strict=True)), 2))

        checks = self.checks(lo, hi)
        try:
            values = [float(np.linalg.norm(G(s), 2)) for s in checks]
            offs = [off_model(s) for s in checks]
            cell = _with(cell, checked=len(checks), checked_max=max(values, default=None))
            bad = next((j for j, off in enumerate(offs) if off > remainder), None)
            if bad is None:
                return cell, int(np.argmax(change))
            s = checks[bad]
            # split along the axis whose own share of s carries the most of the remainder
            along = [off_model(tuple(v if j == i else 0.0 for j, v in enumerate(s))) for i in range(d)]
        except SymilcValueError as exc:
            return _with(cell, closed=False, why=f"a map of the cell's interior could not be formed: {exc}"), None
        except _Open as exc:
            return _with(cell, closed=False, why=str(exc)), None
        where = ", ".join(f"{name} = {v:.6g}" for name, v in zip(self.dims, at(s), strict=True))
        why = (f"the estimate is refuted inside the cell: at {where} the remainder is {offs[bad]:.4g} > its estimate "
               f"{remainder:.4g} (||W M^k W^-1||_2 = {values[bad]:.4g} there, the bound {bound:.4g})")
        return _with(cell, closed=False, refuted=True, why=why), int(np.argmax(along))


class _Open(Exception):
    """A cell that cannot be bounded (not a failure of the plant)."""


def _power_key(theta, keep, k: int, scale) -> tuple:
    return tuple(float(v) for v in theta), k, float(scale[-1]), int(keep.sum())


def _rounded(tau, params) -> tuple:
    return (round(float(tau), 12), tuple(round(float(v), 12) for v in np.ravel(params)))


def _power(M: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """(M^k by binary powering, a bound on its rounding error in the Frobenius norm): each product A B in floating
    point is off by at most size x eps x ||A||_F ||B||_F, and the errors of its factors propagate linearly (with
    their product). A transient that grows ||M^j|| far above 1 before it decays makes this large: the computed M^k
    is then not to be trusted, and the cell does not close on it."""
    unit = M.shape[0] * np.finfo(float).eps
    result, r_err, base, b_err = None, 0.0, M, 0.0
    while True:
        if k & 1:
            if result is None:
                result, r_err = base, b_err
            else:
                a, b = _fro(result), _fro(base)
                result, r_err = result @ base, a * b_err + b * r_err + r_err * b_err + unit * a * b
        k >>= 1
        if not k:
            return result, r_err
        b = _fro(base)
        base, b_err = base @ base, 2 * b * b_err + b_err ** 2 + unit * b * b


def _fro(A) -> float:
    """||A||_F, an upper bound of ||A||_2 that needs no factorization."""
    return float(np.linalg.norm(A))


def _with(cell: Cell, **changes) -> Cell:
    return Cell(**{**cell.__dict__, **changes})
