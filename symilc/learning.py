"""The ILC loop: run trial k on the simulator, update (u, x(0)) with a law, repeat; many delays at once.

    trial k:  x_k' = f(x_k, x_k(t - tau), t) + B u_k + w [+ state noise],  y_k = g(x_k) + v [+ output noise]
    update:   (u_{k+1}, x_{k+1}(0)) = law.update(u_k, y_k, x_k(0))

``learn`` runs one true delay; ``learn_sweep`` runs the same learning for many true delays and noise
seeds through the batched simulator. A run stops early (``success`` False, ``message`` naming the
iteration) when a trial's simulation fails or turns non-finite, or when sup|e_k| exceeds
``divergence_factor`` times max(1, sup|e_1|). Disturbances that change every trial: ``noise`` =
(state_std, output_std) adds fresh Gaussian samples, held per sample, to x' and y in every trial, drawn
from an explicit seed (required when the noise is nonzero).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from symilc.errors import SymilcTypeError, SymilcValueError, existing_file
from symilc.files import atomic_write
from symilc.laws import LearningLaw, make_law
from symilc.problem import as_floats, check_problem
from symilc.progress import progress_bar
from symilc.rates import contraction_rate


def _as_law(law, problem, gain=None) -> LearningLaw:
    if isinstance(law, LearningLaw):
        if law.problem is not problem:
            other = law.problem
            same = (other.plant is problem.plant and law.count == problem.N + 1
                    and other.sample_time == problem.sample_time
                    and np.array_equal(law.reference, problem.reference_samples()))
            if not same:
                raise SymilcValueError("law", "was built for another problem (plant, sample grid or reference differ)",
                                       "build the law from the same problem you learn on")
        return law
    if isinstance(law, str):
        return make_law(law, problem, gain)
    raise SymilcTypeError("law", f"is a {type(law).__name__}", "give a law object (e.g. symilc.PaperLaw) or 'paper'|'d'|'p'")


def _check_options(noise, seeds, divergence_factor, checkpoint, checkpoint_every, seed_field: str = "seed") -> float:
    """The run's options checked before the first trial; returns the divergence factor as a float."""
    try:
        factor = float(divergence_factor)
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError("divergence_factor", f"is {divergence_factor!r}", "give a number > 0, e.g. 1e3") from exc
    if not (np.isfinite(factor) and factor > 0):
        raise SymilcValueError("divergence_factor", f"is {factor}", "give a finite number > 0, e.g. 1e3")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, (int, np.integer)) or checkpoint_every < 1:
        raise SymilcValueError("checkpoint_every", f"is {checkpoint_every!r}", "give a positive whole number of iterations")
    for seed in seeds:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise SymilcTypeError(seed_field, f"holds {seed!r}", f"give None or whole numbers, e.g. {seed_field}=0")
    if any(noise) and any(seed is None for seed in seeds):
        raise SymilcValueError(seed_field, "is None while noise is nonzero",
                               f"pass {seed_field}=... so the noise can be reproduced")
    if checkpoint is not None:
        if not isinstance(checkpoint, (str, Path)):
            raise SymilcTypeError("checkpoint", f"is a {type(checkpoint).__name__}", "give a file path (.npz) or None")
        path = Path(checkpoint)
        if path.is_dir() or not path.parent.is_dir():
            raise SymilcValueError("checkpoint", f"{str(path)!r} is a folder or lies in a folder that does not exist",
                                   "give a file path (.npz) in an existing folder")
    return factor


def _as_noise(noise) -> tuple[float, float]:
    if noise is None:
        return 0.0, 0.0
    if isinstance(noise, dict):
        noise = (noise.get("state", 0.0), noise.get("output", 0.0))
    try:
        state, output = (float(v) for v in (noise if np.ndim(noise) else (noise, noise)))
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError("noise", f"is {noise!r}", "give None, a std, or (state_std, output_std)") from exc
    if not (np.isfinite(state) and np.isfinite(output) and state >= 0 and output >= 0):
        raise SymilcValueError("noise", f"is ({state}, {output})", "give non-negative finite standard deviations")
    return state, output


def check_iterations(iterations) -> int:
    """``iterations`` as a positive int (the number of trials of a run), else a SymilcValueError naming it."""
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise SymilcValueError("iterations", f"is {iterations!r}", "give a positive whole number of trials, e.g. 300")
    return int(iterations)


def settled_iteration(error_sup, tol: float) -> int | None:
    """The first iteration (1-based) from which ``error_sup`` (one value per iteration) stays below ``tol``
    (non-finite values are not below), or None when its last value is not."""
    err = np.asarray(error_sup, dtype=float)
    below = np.isfinite(err) & (err < tol)
    if not below.size or not below[-1]:
        return None
    above = np.flatnonzero(~below)
    return int(above[-1] + 2) if above.size else 1


@dataclass
class ILCResult:
    """What one learning run did. Arrays over iterations k = 1..K (index 0 is the first trial).

    ``e`` (K, N+1, r) = y_d - y_k, ``u`` (K, N+1, m) the inputs applied, ``y`` (K, N+1, r) the
    measured outputs, ``x0`` (K, n) the initial states; ``error_sup`` (K,) = max_i ||e_k[i]||_inf,
    ``error_rms`` (K,) = the RMS of all entries of e_k.
    """

    timepts: np.ndarray
    e: np.ndarray
    u: np.ndarray
    y: np.ndarray
    x0: np.ndarray
    delay: float
    success: bool
    message: str
    metadata: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        return int(self.e.shape[0])

    @property
    def error_sup(self) -> np.ndarray:
        return np.max(np.abs(self.e), axis=(1, 2)) if self.e.size else np.zeros(0)

    @property
    def error_rms(self) -> np.ndarray:
        return np.sqrt(np.mean(self.e ** 2, axis=(1, 2))) if self.e.size else np.zeros(0)

    def lambda_norm(self, lam: float) -> np.ndarray:
        """sup_t e^{-lam t} ||e_k(t)||_inf per iteration (the paper's lambda-norm)."""
        weight = np.exp(-float(lam) * self.timepts)
        return np.max(weight[None, :] * np.max(np.abs(self.e), axis=2), axis=1)

    def iterations_to(self, tol: float) -> int | None:
        """The first iteration (1-based) from which sup|e_k| stays below ``tol``, or None."""
        return settled_iteration(self.error_sup, tol)

    def summary(self) -> dict:
        sup = self.error_sup
        return {"success": bool(self.success), "message": self.message, "iterations": self.iterations,
                "delay": self.delay, "error_sup": sup.tolist(), "error_rms": self.error_rms.tolist(),
                "first_error_sup": float(sup[0]) if sup.size else None,
                "final_error_sup": float(sup[-1]) if sup.size else None, **self.metadata}

    # --- persistence --------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """One .npz file: the arrays plus the JSON metadata (delay, success, message, law, ...)."""
        path = Path(path)
        meta = {"delay": self.delay, "success": bool(self.success), "message": self.message, **self.metadata}
        with atomic_write(path) as fh:
            np.savez_compressed(fh, timepts=self.timepts, e=self.e, u=self.u, y=self.y, x0=self.x0,
                                metadata=np.array(json.dumps(meta)))
        return path

    @classmethod
    def load(cls, path) -> ILCResult:
        path = existing_file(path, "result file", "give a file written by ILCResult.save")
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["metadata"]))
                arrays = {k: data[k] for k in ("timepts", "e", "u", "y", "x0")}
        except (KeyError, ValueError, OSError) as exc:
            raise SymilcValueError("result file", f"{str(path)!r} is not an ILCResult ({exc})",
                                   "give a file written by ILCResult.save") from exc
        delay, success, message = meta.pop("delay"), meta.pop("success"), meta.pop("message")
        return cls(delay=delay, success=success, message=message, metadata=meta, **arrays)

    def plot(self, ax=None, label: str | None = None):
        """sup|e_k| against k on a log scale; the title is the run's message."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 3.5))
        k = np.arange(1, self.iterations + 1)
        ax.semilogy(k, self.error_sup, label=label or f"tau = {self.delay:g}")
        ax.set_xlabel("iteration k")
        ax.set_ylabel("sup_t |e_k(t)|")
        ax.grid(True, which="both", alpha=0.3)
        if label is None:
            ax.set_title(self.message, fontsize=8, wrap=True)
        return ax


@dataclass
class SweepResult:
    """The same learning run for many (delay, seed) pairs: ``runs`` in the order of ``delays``/``seeds``."""

    delays: np.ndarray
    seeds: list
    runs: list

    @property
    def error_sup(self) -> np.ndarray:
        """(runs, K) sup|e_k| per run, NaN after a run stopped."""
        K = max(r.iterations for r in self.runs)
        out = np.full((len(self.runs), K), np.nan)
        for j, r in enumerate(self.runs):
            out[j, :r.iterations] = r.error_sup
        return out

    @property
    def success(self) -> bool:
        return all(r.success for r in self.runs)

    def plot(self, ax=None):
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 3.5))
        for r, s in zip(self.runs, self.seeds, strict=True):
            r.plot(ax, label=f"tau = {r.delay:g}" + ("" if s is None else f", seed {s}"))
        ax.legend(fontsize=7)
        return ax


def _verdict(sup: np.ndarray) -> tuple[bool, str]:
    """(success, message) of a run that went all the way: it succeeds only when it ends below its first error.

    A run that ends above both its first error and ten times its smallest one is reported as growing."""
    K, k_min = sup.size, int(np.argmin(sup))
    text = (f"ran {K} iterations: sup|e| {sup[0]:.3g} (k = 1) -> {sup[-1]:.3g} (k = {K}); "
            f"smallest {sup[k_min]:.3g} at k = {k_min + 1}")
    if sup[-1] > max(sup[0], 10.0 * sup[k_min]):
        window = min(50, K - 1)
        rate = contraction_rate(sup[-1 - window:], minimum=1)
        return False, text + (f"; NOT converged: growing by a factor {rate.rate:.3g} per iteration over "
                              f"k = {K - window + rate.start}..{K - window + rate.stop}")
    if K > 1 and not sup[-1] < sup[0]:
        return False, text + "; NOT converged: the last error is not below the first"
    return True, text


def _run(problem, law: LearningLaw, iterations: int, delays, seeds, disturbances: bool, noise, divergence_factor,
         progress, checkpoint, checkpoint_every, simulate_many) -> list[ILCResult]:
    """The loop shared by learn and learn_sweep; ``simulate_many(u, x0, state_noise, output_noise)`` runs a batch."""
    B, count = len(delays), problem.N + 1
    n, m, r = problem.plant.n, problem.plant.m, problem.plant.r
    state_std, output_std = noise
    rngs = [np.random.default_rng(s) for s in seeds]
    u = np.broadcast_to(problem.u0, (B, count, m)).copy()
    x0 = np.broadcast_to(problem.x0, (B, n)).copy()
    E = np.full((B, iterations, count, r), np.nan)
    U, Y, X0 = np.full((B, iterations, count, m), np.nan), np.full_like(E, np.nan), np.full((B, iterations, n), np.nan)
    active = np.ones(B, dtype=bool)
    stop = [None] * B
    done = np.zeros(B, dtype=int)
    bar = progress_bar(iterations, "learn", progress)
    meta = {"law": law.describe(), "problem": problem.name, "disturbances": bool(disturbances),
            "noise": {"state": state_std, "output": output_std}, "divergence_factor": divergence_factor}

    def results() -> list[ILCResult]:
        out = []
        for b in range(B):
            K = done[b]
            sup = np.max(np.abs(E[b, :K]), axis=(1, 2)) if K else np.zeros(0)
            if stop[b] is not None or not K:
                success, message = False, stop[b] or "no trial ran"
            else:
                success, message = _verdict(sup)
            out.append(ILCResult(problem.timepts, E[b, :K], U[b, :K], Y[b, :K], X0[b, :K], float(delays[b]),
                                 success, message, {**meta, "seed": seeds[b]}))
        return out

    first_sup = np.ones(B)
    for k in range(iterations):
        sn = np.stack([g.normal(0.0, state_std, (count, n)) for g in rngs]) if state_std > 0 else None
        on = np.stack([g.normal(0.0, output_std, (count, r)) for g in rngs]) if output_std > 0 else None
        sims = simulate_many(u, x0, sn, on)
        for b in np.flatnonzero(active):
            sim = sims[b]
            y = np.asarray(sim.y, dtype=float).reshape(count, r) if sim.success else None
            e = None if y is None else law.reference - y
            if y is None or not np.all(np.isfinite(e)):
                stop[b] = (f"diverged at iteration {k + 1}: the trial's simulation failed ({sim.message})"
                           if not sim.success else f"diverged at iteration {k + 1}: the measured output is not finite")
                active[b] = False
                continue
            U[b, k], Y[b, k], E[b, k], X0[b, k] = u[b], y, e, x0[b]
            done[b] = k + 1
            sup = float(np.max(np.abs(e)))
            if k == 0:
                first_sup[b] = max(1.0, sup)
            elif sup > divergence_factor * first_sup[b]:
                stop[b] = (f"diverged at iteration {k + 1}: sup|e| = {sup:.3g} exceeds {divergence_factor:g} x "
                           f"max(1, sup|e_1|) = {divergence_factor * first_sup[b]:.3g}")
                active[b] = False
        if not active.any():
            break
        if k + 1 < iterations:
            idx = np.flatnonzero(active)
            u_next, x0_next = law.update(u[idx], Y[idx, k], x0[idx])
            u[idx], x0[idx] = u_next, x0_next
        bar.set_postfix_str(f"sup|e| = {float(np.nanmax(np.abs(E[:, k]))):.3g}", refresh=False)
        bar.update()
        if checkpoint is not None and (k + 1) % checkpoint_every == 0:
            _checkpoint(results(), checkpoint)
    bar.close()
    out = results()
    if checkpoint is not None:
        _checkpoint(out, checkpoint)
    return out


def _checkpoint(runs: list[ILCResult], path) -> None:
    path = Path(path)
    if len(runs) == 1:
        runs[0].save(path)
    else:
        for j, run in enumerate(runs):
            run.save(path.with_name(f"{path.stem}_{j}{path.suffix or '.npz'}"))


def learn(problem, law="paper", iterations: int = 100, delay: float | None = None, disturbances: bool = True,
          seed=None, noise=None, gain=None, divergence_factor: float = 1e3, progress: bool | None = None,
          checkpoint=None, checkpoint_every: int = 25) -> ILCResult:
    """Run ``iterations`` trials of the law on the simulated plant at the true ``delay`` (default: the problem's).

    ``law`` is a law object or "paper" | "d" | "p" (then ``gain`` is its L); ``noise`` adds fresh
    state/output noise every trial, drawn from ``seed`` (required when noise is nonzero); ``checkpoint``
    (a path) saves the result every ``checkpoint_every`` iterations so a long run is never lost.
    """
    from symilc.simulation import simulate

    problem = check_problem(problem)
    iterations = check_iterations(iterations)
    noise = _as_noise(noise)
    divergence_factor = _check_options(noise, [seed], divergence_factor, checkpoint, checkpoint_every)
    law = _as_law(law, problem, gain)
    delay = problem.delay if delay is None else problem.check_delay(delay)

    def simulate_many(u, x0, sn, on):
        return [simulate(problem, u[0], x0=x0[0], delay=delay, disturbances=disturbances,
                         state_noise=None if sn is None else sn[0], output_noise=None if on is None else on[0])]

    return _run(problem, law, iterations, [delay], [seed], disturbances, noise, divergence_factor, progress,
                checkpoint, checkpoint_every, simulate_many)[0]


def learn_sweep(problem, law="paper", iterations: int = 100, delays=None, seeds=None, disturbances: bool = True,
                noise=None, gain=None, divergence_factor: float = 1e3, progress: bool | None = None,
                checkpoint=None, checkpoint_every: int = 25) -> SweepResult:
    """The same learning run for every (delay, seed) pair at once, through ``simulate_batch``.

    ``delays`` (default tau1, mid, tau2) and ``seeds`` are broadcast against each other.
    """
    from symilc.simulation import simulate_batch

    problem = check_problem(problem)
    iterations = check_iterations(iterations)
    tau1, tau2 = problem.delay_bounds
    delays = np.array([tau1, 0.5 * (tau1 + tau2), tau2]) if delays is None else np.atleast_1d(
        as_floats(delays, "delays", "give true delays within delay_bounds"))
    for tau in delays:
        problem.check_delay(tau, "delays")
    seeds = [None] if seeds is None else list(np.atleast_1d(seeds))
    if len(seeds) not in (1, len(delays)) and len(delays) != 1:
        raise SymilcValueError("seeds", f"has {len(seeds)} entries for {len(delays)} delays",
                               "give one seed, or one per delay")
    count = max(len(delays), len(seeds))
    delays = np.broadcast_to(delays, (count,)).copy()
    seeds = [seeds[0]] * count if len(seeds) == 1 else seeds
    noise = _as_noise(noise)
    divergence_factor = _check_options(noise, seeds, divergence_factor, checkpoint, checkpoint_every, "seeds")
    seeds = [None if s is None else int(s) for s in seeds]
    law = _as_law(law, problem, gain)

    def simulate_many(u, x0, sn, on):
        return simulate_batch(problem, u, x0=x0, delay=delays, disturbances=disturbances, state_noise=sn,
                              output_noise=on)

    runs = _run(problem, law, iterations, delays, seeds, disturbances, noise, divergence_factor, progress,
                checkpoint, checkpoint_every, simulate_many)
    return SweepResult(delays, seeds, runs)
