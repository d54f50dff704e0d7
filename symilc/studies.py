"""Monte Carlo robustness studies: many sampled plants, each judged by its sampled map and/or a learning run.

Sample i (i = 0..samples-1) draws its parameters p_i and its true delay tau_i from its own random
stream, ``SeedSequence(seed).spawn(samples)[i]``, so a sample's values depend on ``seed`` and i
alone, never on how the work is scheduled. For every sample the study records

- ``what="verify"``: the sampled trial-to-trial map M(p_i, tau_i), linearized along x_d and the plant's own
  u_d(p_i) (``symilc.lifted.sampled_map``), as its ``MapVerdict``: ``radius`` is the verdict's rate (the spectral
  radius, or the other modes' when eigenvalue 1 is a family of fixed points), ``converged`` its decision
  (converges or fixed-point family: certified, as in ``symilc verify``), the message column the decision
  otherwise;
- ``what="learn"``: a learning run of ``iterations`` trials on the plant (p_i, tau_i) (with measurement
  noise when ``noise`` is given, from the sample's second stream); ``converged`` is: the run succeeded and
  sup|e_k| reached and stayed below ``tol`` (``iterations_to_tol`` is that first iteration);
- ``what="both"``: both, ``converged`` from the learning run; ``map_converged`` is the sampled map's decision
  (with what="verify" the same as ``converged``, with what="learn" False: not computed), so that a plant whose map
  converges but whose run misses ``tol`` (a Q-filter's floor above it) is told from one that diverges.

Samples are computed in chunks of ``chunk_size`` (one task each: the learning runs of a chunk go through
one ``simulate_batch`` call per iteration, each sampled map through one batched Jacobian call), on a Dask
cluster (a ``LocalCluster`` by default, any cluster by its scheduler address), on a process pool where
Dask is absent, or serially. With ``out``, every finished chunk is written at once to
``out/part-CCCCCC.parquet`` (atomically, stamped with the study's identity) next to ``out/_study.json``
(the settings) and ``out/_study.lock`` (``symilc.study_folder``: one running study per folder); a study
started again with the same settings computes only the missing chunks, and the folder reads as one
table (``pyarrow.parquet.read_table(out)``).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hashlib
import io
import multiprocessing
import os
import pickle
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from symilc.errors import SymilcError, SymilcRunError, SymilcTypeError, SymilcValueError
from symilc.law_protocol import capabilities
from symilc.plant import Plant, free_symbols
from symilc.problem import Problem, check_problem, finite_float
from symilc.progress import progress_bar
from symilc.results import Result, short
from symilc.study_folder import StudyFolder, arrow
from symilc.version import version

WHAT = ("verify", "learn", "both")
RESULT_COLUMNS = ("sample", "delay", "radius", "map_converged", "converged", "iterations_to_tol", "first_error",
                  "final_error", "message")
DISTRIBUTIONS = ("normal", "uniform")


# --- the sampling design --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Distribution:
    """One parameter's law: "normal" (a = mean, b = standard deviation), "uniform" on [a, b], or "constant" a."""

    kind: str
    a: float
    b: float = 0.0

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "normal":
            return float(rng.normal(self.a, self.b))
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        return self.a

    def __str__(self) -> str:
        return f"{self.kind}:{self.a:g}" + ("" if self.kind == "constant" else f",{self.b:g}")


def parse_distribution(value, field: str) -> Distribution:
    """A Distribution from "normal:MU,SIGMA", "uniform:A,B", a tuple ("normal", MU, SIGMA), a number or a Distribution."""
    fix = "give 'normal:MU,SIGMA' (SIGMA >= 0), 'uniform:A,B' (A <= B) or a number"
    if isinstance(value, Distribution):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        if not np.isfinite(value):
            raise SymilcValueError(field, f"is {value}", fix)
        return Distribution("constant", float(value))
    if isinstance(value, str):
        kind, _, rest = value.partition(":")
        numbers = rest.split(",") if rest else []
    elif isinstance(value, (tuple, list)) and value and isinstance(value[0], str):
        kind, numbers = value[0], list(value[1:])
    else:
        raise SymilcTypeError(field, f"is {value!r}", fix)
    if kind not in DISTRIBUTIONS:
        raise SymilcValueError(field, f"names the distribution {kind!r}", fix)
    try:
        a, b = (float(v) for v in numbers)
    except (TypeError, ValueError) as exc:
        raise SymilcValueError(field, f"{value!r} does not give two numbers", fix) from exc
    if not (np.isfinite(a) and np.isfinite(b)) or (kind == "normal" and b < 0) or (kind == "uniform" and a > b):
        raise SymilcValueError(field, f"{value!r} is not a valid {kind} distribution", fix)
    return Distribution(kind, a, b)


def _parameter_distributions(plant: Plant, distributions) -> list[Distribution]:
    """One Distribution per plant parameter (in the plant's order); a parameter not given is uniform on its bounds."""
    if distributions is None:
        distributions = {}
    if not isinstance(distributions, dict):
        raise SymilcTypeError("distributions", f"is a {type(distributions).__name__}",
                              "give a dict {parameter name: 'normal:MU,SIGMA' | 'uniform:A,B' | number}")
    names = [q.name for q in plant.parameters]
    unknown = sorted(set(distributions) - set(names))
    if unknown:
        raise SymilcValueError("distributions", f"names {unknown}, not parameters of {plant.name!r}",
                               f"use the plant's parameter names: {names or 'it has none'}")
    out = []
    for q in plant.parameters:
        if q.name in distributions:
            out.append(parse_distribution(distributions[q.name], f"distributions[{q.name!r}]"))
        else:
            lo, hi = q.bounds
            out.append(Distribution("uniform", lo, hi) if hi > lo else Distribution("constant", q.nominal))
    clash = sorted(set(names) & set(RESULT_COLUMNS))
    if clash:
        raise SymilcValueError("plant parameters", f"{clash} clash with the study's columns",
                               f"rename them: the table's columns {RESULT_COLUMNS} are taken")
    return out


def _parse_delays(delays, problem: Problem) -> tuple[str, float | int]:
    """("uniform", 0) | ("grid", K) | ("fixed", tau): the delay design, checked against the problem's bounds."""
    fix = "give 'uniform', 'grid:K' (K >= 1 evenly spaced delays, sample i takes the (i mod K)-th) or one delay"
    if delays is None or delays == "uniform":
        return "uniform", 0
    if isinstance(delays, str):
        kind, _, count = delays.partition(":")
        if kind == "grid":
            try:
                K = int(count)
            except ValueError as exc:
                raise SymilcValueError("delays", f"{delays!r} does not give a whole K", fix) from exc
            if K < 1:
                raise SymilcValueError("delays", f"{delays!r} has K < 1", fix)
            return "grid", K
        raise SymilcValueError("delays", f"is {delays!r}", fix)
    if isinstance(delays, bool) or not isinstance(delays, (int, float, np.integer, np.floating)):
        raise SymilcTypeError("delays", f"is {delays!r}", fix)
    return "fixed", problem.check_delay(delays, "delays")


def _whole(value, field: str, fix: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise SymilcValueError(field, f"is {value!r}", fix)
    return int(value)


@dataclass(frozen=True)
class StudyPlan:
    """Everything that decides the table (the settings a resumed study must share)."""

    problem: str
    law: dict
    samples: int
    seed: int
    parameters: tuple[str, ...]
    distributions: tuple[Distribution, ...]
    delay_bounds: tuple[float, float]
    delays: tuple[str, float]
    noise: tuple[float, float]
    what: str
    iterations: int
    tol: float
    disturbances: bool
    chunk_size: int

    @property
    def chunks(self) -> list[tuple[int, int]]:
        """[start, stop) sample ranges of the chunks, in order."""
        return [(a, min(a + self.chunk_size, self.samples)) for a in range(0, self.samples, self.chunk_size)]

    def draw(self, i: int) -> tuple[np.ndarray, float]:
        """Sample i's parameters and true delay, from the first child of its own seed sequence."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(i, 0)))
        params = np.array([d.draw(rng) for d in self.distributions], dtype=float)
        kind, value = self.delays
        tau1, tau2 = self.delay_bounds
        if kind == "uniform":
            delay = float(rng.uniform(tau1, tau2))
        elif kind == "grid":
            delay = float(np.linspace(tau1, tau2, int(value))[i % int(value)]) if value > 1 else 0.5 * (tau1 + tau2)
        else:
            delay = float(value)
        return params, delay

    @property
    def build(self) -> str:
        """The simulator build of every trial, fixed by the design, never by what a process ran before: one
        fixed build per delay when the design has at most 8 delays (``simulate_batch``), else the sweep build."""
        kind, value = self.delays
        return "fixed" if kind == "fixed" or (kind == "grid" and value <= 8) else "sweep"

    def noise_seed(self, i: int) -> np.random.SeedSequence:
        """The seed of sample i's measurement noise (the second child of its seed sequence)."""
        return np.random.SeedSequence(self.seed, spawn_key=(i, 1))

    def to_dict(self) -> dict:
        return {"problem": self.problem, "law": self.law, "samples": self.samples, "seed": self.seed,
                "distributions": {n: str(d) for n, d in zip(self.parameters, self.distributions, strict=True)},
                "delay_bounds": list(self.delay_bounds), "delays": list(self.delays), "noise": list(self.noise),
                "what": self.what, "iterations": self.iterations, "tol": self.tol,
                "disturbances": self.disturbances, "chunk_size": self.chunk_size}


# --- what one chunk computes (in a worker) ------------------------------------------------------------------
def _restore(cls, state):
    obj = cls.__new__(cls)
    obj.__dict__.update(state)
    return obj


class _Pickler(pickle.Pickler):
    """Pickles a Plant without its compiled functions (a worker builds its own); a Problem pickles as its own
    ``__getstate__`` says (without the trial derivatives)."""

    def reducer_override(self, obj):
        if type(obj) is Plant:
            return _restore, (Plant, {**obj.__dict__, "_functions": None})
        return NotImplemented


def _payload(problem, law, plan) -> bytes:
    import casadi as ca

    buffer = io.BytesIO()
    with ca.global_pickle_context():
        _Pickler(buffer).dump((problem, law, plan))
    return buffer.getvalue()


_CONTEXTS: dict[str, dict] = {}


def _context(payload: bytes) -> dict:
    """The unpickled (problem, law, plan) and the nominal x_d, once per process and payload."""
    import casadi as ca

    from symilc.desired import desired_trajectory
    from symilc.verification import model_fixed_point

    token = hashlib.sha256(payload).hexdigest()
    if token not in _CONTEXTS:
        with ca.global_unpickle_context():
            problem, law, plan = pickle.loads(payload)
        if len(_CONTEXTS) >= 4:
            _CONTEXTS.pop(next(iter(_CONTEXTS)))
        own = None if plan.what == "learn" else model_fixed_point(problem, law)   # as verify takes it (no x_d)
        desired = None if plan.what == "learn" else own if own is not None else desired_trajectory(problem)
        _CONTEXTS[token] = {"problem": problem, "law": law, "plan": plan, "desired": desired}
    return _CONTEXTS[token]


def _desired_at(problem, base, delay: float, params: np.ndarray):
    """x_d, u_d on the sample grid for the plant (params, delay): the nominal x_d re-used when it cannot depend on p."""
    from symilc.desired import desired_trajectory, resample

    names = {q.name for q in problem.plant.parameters}
    through_g = bool(free_symbols(problem.plant.g) & names)
    if base.method in ("symbolic", "fixed point") or (base.method == "continuation" and not through_g):
        return resample(problem, base, problem.timepts, delay, params=params)
    return desired_trajectory(problem, timepts=problem.timepts, delay=delay, params=params)


def _radius(ctx: dict, params: np.ndarray, delay: float) -> tuple[float, bool, str]:
    """(rate, converges, note) of the sampled map's ``MapVerdict`` at (params, delay); NaN, False and why when
    not computed. The certificate is any k with ||M^k||_2 < 1 (a power of two on the dense path: about log2 k
    products), not the first: verify's scenario maps are certified the same way.
    """
    from symilc.lifted import law_jacobians, sampled_map

    problem, law = ctx["problem"], ctx["law"]
    if not ctx["desired"].success:
        return np.nan, False, f"no x_d: {ctx['desired'].message}"
    desired = _desired_at(problem, ctx["desired"], delay, params)
    if not desired.success:
        return np.nan, False, f"no x_d at these parameters: {desired.message}"
    if "law_jac" not in ctx:   # symilc's own laws are affine: their Jacobians, taken once at the first trial
        ctx["law_jac"] = (law_jacobians(law, problem.u0, problem.reference_samples(), problem.x0)
                          if capabilities(law).affine else None)
    try:
        sm = sampled_map(problem, law, delay, desired, params=params, law_jac=ctx["law_jac"], first_k=False,
                         build=ctx["plan"].build)
    except SymilcValueError as exc:   # a perturbed trial along x_d failed: no linearization there
        return np.nan, False, f"sampled map not computed: {exc}"
    verdict = sm.verdict
    note = "" if verdict.decision.value == "converges" else verdict.decision.value
    return float(verdict.rate), verdict.converges, note


def _learn_chunk(ctx: dict, params: np.ndarray, delays: np.ndarray, seeds: list) -> list:
    """One learning run per sample, all of them through one batched simulation per iteration."""
    from symilc.learning import learn_sweep

    plan = ctx["plan"]
    return learn_sweep(ctx["problem"], ctx["law"], plan.iterations, delays=delays, seeds=seeds, params=params,
                       disturbances=plan.disturbances, noise=plan.noise, progress=False, keep="last",
                       build=plan.build).runs   # the error norms of every iteration are kept whatever trials are


def _run_chunk(payload: bytes, start: int, stop: int) -> dict:
    """The table rows of samples start..stop-1 as columns (numpy arrays, a list of messages)."""
    ctx = _context(payload)
    plan: StudyPlan = ctx["plan"]
    count = stop - start
    draws = [plan.draw(i) for i in range(start, stop)]
    params = np.array([d[0] for d in draws], dtype=float).reshape(count, len(plan.parameters))
    delays = np.array([d[1] for d in draws], dtype=float)
    radius, messages = np.full(count, np.nan), [""] * count
    map_converged = np.zeros(count, dtype=bool)
    to_tol, first, final = np.full(count, np.nan), np.full(count, np.nan), np.full(count, np.nan)
    if plan.what != "learn":
        for j in range(count):
            radius[j], map_converged[j], messages[j] = _radius(ctx, params[j], delays[j])
    converged = map_converged.copy()
    if plan.what != "verify":
        runs = _learn_chunk(ctx, params, delays, [plan.noise_seed(i) for i in range(start, stop)])
        for j, run in enumerate(runs):
            sup = run.error_sup
            k = run.iterations_to(plan.tol)
            converged[j] = bool(run.success and k is not None)
            to_tol[j] = np.nan if k is None else k
            first[j], final[j] = (sup[0], sup[-1]) if sup.size else (np.nan, np.nan)
            if not run.success:
                messages[j] = "; ".join(m for m in (messages[j], run.message) if m)
    columns = {"sample": np.arange(start, stop, dtype=np.int64)}
    columns.update({name: params[:, k] for k, name in enumerate(plan.parameters)})
    columns.update({"delay": delays, "radius": radius, "map_converged": map_converged, "converged": converged,
                    "iterations_to_tol": to_tol,
                    "first_error": first, "final_error": final, "message": messages})
    return columns


def _headline(result: StudyResult) -> str:
    """The study's one-line message: what "converged" counts for its ``what`` (the sampled map, or runs that met
    ``tol``), and with what="both" the map's count beside the runs', so a run that misses ``tol`` on a law's floor is
    not read as a divergence; the notes, with the runs among them that diverged."""
    c, plan = result.columns, result.plan
    p, lo, hi = result.convergence_probability()
    interval = f"(P = {p:.3f}, 95 % Wilson interval [{lo:.3f}, {hi:.3f}])"
    runs = f"runs that met tol {plan.tol:g}: {int(np.sum(c['converged']))} {interval}"
    counts = {"verify": f"converged (sampled map) {int(np.sum(c['converged']))} {interval}", "learn": runs,
              "both": f"sampled map converges: {int(np.sum(c['map_converged']))}; {runs}"}[plan.what]
    notes = [m for m in c["message"] if m]
    diverging = sum("diverge" in m for m in notes)   # a map that diverges, a run that diverged
    said = (f"; {len(notes)} with a note (see the message column)" if notes else "") + \
        (f", {diverging} of them diverging" if diverging else "")
    return f"{len(result)} sampled plants ({plan.what}): {counts}{said}"


# --- where the chunks run ------------------------------------------------------------------------------------
def _dask():
    try:
        import distributed
    except ImportError:
        return None
    return distributed


def _check_scheduler(scheduler) -> None:
    distributed = _dask()
    client = () if distributed is None else (distributed.Client,)
    if not (scheduler is None or isinstance(scheduler, (str, concurrent.futures.Executor, *client))):
        raise SymilcTypeError("scheduler", f"is a {type(scheduler).__name__}",
                              "give None (a LocalCluster), a scheduler address, a dask Client, "
                              "a concurrent.futures Executor, 'processes' or 'serial'")


def _probe_dask(address: str, timeout: float) -> None:
    """A SymilcValueError unless a Dask scheduler answers at the tcp ``address`` within ``timeout`` seconds.

    A Dask scheduler sends its handshake (one length-prefixed msgpack message naming its compression and
    pickle protocol) as soon as a connection opens; distributed's own handshake has no timeout and trusts the
    length prefix, so a service that is not Dask would hang the client or have it allocate what the first
    bytes claim. The probe reads at most ``MAX_HANDSHAKE`` bytes, all within the deadline, then closes.
    """
    import socket
    import struct
    import time
    from urllib.parse import urlsplit

    fix = "give a running Dask scheduler's address, e.g. tcp://host:8786 (or --scheduler processes | serial)"
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme != "tcp":
        return   # tls://, inproc://, ...: distributed's own connect (and its timeout) decides
    try:
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise SymilcValueError("scheduler", f"{address!r} is not a host:port address ({exc})", fix) from exc
    if not host or port is None:
        raise SymilcValueError("scheduler", f"{address!r} has no host and port", fix)
    deadline = time.monotonic() + timeout

    def left() -> float:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError
        return remaining

    def read(sock, count: int) -> bytes:
        data = b""
        while len(data) < count:
            sock.settimeout(left())
            chunk = sock.recv(count - len(data))
            if not chunk:
                raise ConnectionError("the connection was closed")
            data += chunk
        return data

    try:
        with socket.create_connection((host, port), timeout=left()) as sock:
            (size,) = struct.unpack("<Q", read(sock, 8))
            if not 0 < size <= MAX_HANDSHAKE:
                raise ConnectionError(f"its first message claims {size} bytes, not a Dask handshake")
            if b"pickle-protocol" not in read(sock, size):
                raise ConnectionError("its first message is not a Dask handshake")
    except TimeoutError:
        raise SymilcValueError("scheduler", f"nothing answered as a Dask scheduler at {address!r} within "
                               f"{timeout:g} s", fix) from None
    except OSError as exc:   # refused, unreachable, closed, not Dask
        raise SymilcValueError("scheduler", f"no Dask scheduler answers at {address!r} "
                               f"({exc.strerror or exc})", fix) from None


MAX_HANDSHAKE = 1 << 16   # bytes a scheduler's handshake may claim (it is about 100)


def _dask_failure(exc: BaseException, index: int, chunk: tuple[int, int], retries: int) -> SymilcRunError:
    """A failure of the Dask cluster as what it is (a worker lost, the scheduler gone, a task cancelled)."""
    import distributed

    where = f"chunk {index} (samples {chunk[0]}..{chunk[1] - 1})"
    if isinstance(exc, distributed.KilledWorker):
        deaths = exc.args[2] if len(exc.args) > 2 else "?"
        return SymilcRunError(f"Dask workers were lost: every worker that ran {where} died while running it "
                              f"({deaths} allowed failures, distributed.scheduler.allowed-failures; the task "
                              f"was submitted with {retries} retries)")
    if isinstance(exc, (distributed.client.FutureCancelledError, asyncio.CancelledError,
                        concurrent.futures.CancelledError)):
        return SymilcRunError(f"the Dask scheduler cancelled {where} ({type(exc).__name__}: {short(str(exc), 120)}); "
                              "the scheduler or its workers were shut down or restarted")
    if isinstance(exc, (OSError, distributed.comm.CommClosedError, TimeoutError)):
        return SymilcRunError(f"the connection to the Dask scheduler was lost while waiting for {where} "
                              f"({type(exc).__name__}: {short(str(exc), 120)})")
    return SymilcRunError(f"{where} failed on a Dask worker ({type(exc).__name__}: {short(str(exc), 160)}), "
                          f"after {retries} retries")


class _Runner:
    """Runs chunk tasks and yields (chunk index, columns) as they finish; ``close`` stops what it started."""

    RETRIES = 2   # a chunk that raised on a worker is tried again this many times

    def __init__(self, scheduler, workers: int | None, connect_timeout: float):
        self.kind, self.client, self.cluster, self.pool, self.own = "serial", None, None, None, True
        distributed = _dask()
        if scheduler == "serial":
            return
        if isinstance(scheduler, concurrent.futures.Executor):
            self.kind, self.pool, self.own = "pool", scheduler, False
            return
        if scheduler == "processes" or (scheduler is None and distributed is None):
            self.kind = "pool"
            self.pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
            return
        if distributed is None:
            raise SymilcValueError("scheduler", f"{scheduler!r} needs Dask, which is not installed",
                                   "pip install 'dask[distributed]' (a dependency of symilc), or give scheduler='processes' "
                                   "or 'serial'")
        self.kind = "dask"
        if isinstance(scheduler, distributed.Client):
            self.client, self.own = scheduler, False
        elif scheduler is None:
            try:
                self.cluster = distributed.LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                                        processes=True, dashboard_address=None, silence_logs=40)
            except Exception as exc:   # noqa: BLE001 -- a cluster that does not start is the environment's failure
                main = sys.modules.get("__main__")
                script = getattr(main, "__file__", None)
                hint = ("; worker processes import the main script, so a script must call study() under "
                        "`if __name__ == '__main__':`") if script and "symilc" not in Path(script).parts else ""
                raise SymilcValueError("scheduler", f"the local Dask cluster did not start ({type(exc).__name__}: "
                                       f"{short(str(exc), 160)})",
                                       "give scheduler='processes' or 'serial', or a running scheduler's address"
                                       + hint) from exc
            self.client = distributed.Client(self.cluster)
        elif isinstance(scheduler, str):
            _probe_dask(scheduler, connect_timeout)
            try:
                self.client = distributed.Client(scheduler, timeout=f"{connect_timeout}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise SymilcValueError("scheduler", f"no Dask scheduler answers at {scheduler!r} ({exc})",
                                       "give a running scheduler's address, e.g. tcp://host:8786") from exc

    def run(self, payload: bytes, chunks: list[tuple[int, tuple[int, int]]]):
        if self.kind == "serial":
            for index, (start, stop) in chunks:
                yield index, _run_chunk(payload, start, stop)
        elif self.kind == "pool":
            futures = {self.pool.submit(_run_chunk, payload, a, b): index for index, (a, b) in chunks}
            self.pending = list(futures)
            for future in concurrent.futures.as_completed(futures):
                yield futures[future], future.result()
        else:
            import distributed

            run = f"symilc-study-{hashlib.sha256(payload).hexdigest()[:12]}-{uuid.uuid4().hex[:8]}"  # fresh keys per run
            futures = {self.client.submit(_run_chunk, payload, a, b, key=f"{run}-{index}", retries=self.RETRIES): index
                       for index, (a, b) in chunks}
            spans = dict(chunks)
            self.pending = list(futures)
            for future in distributed.as_completed(futures):
                index = futures[future]
                try:
                    columns = future.result()
                except (KeyboardInterrupt, SystemExit, GeneratorExit):
                    raise
                except SymilcError:
                    raise   # symilc's own verdict on its input, raised in the worker
                except BaseException as exc:   # noqa: BLE001 -- the cluster failed: say how, never "interrupted"
                    raise _dask_failure(exc, index, spans[index], self.RETRIES) from exc
                yield index, columns

    def close(self) -> None:
        unfinished = [f for f in getattr(self, "pending", []) if not f.done()]
        if unfinished and self.kind == "dask":
            with contextlib.suppress(Exception):   # the scheduler may be gone already
                self.client.cancel(unfinished)
        for future in unfinished if self.kind == "pool" else []:
            future.cancel()
        if self.kind == "pool" and self.own:
            self.pool.shutdown(wait=True, cancel_futures=True)
        if self.kind == "dask" and self.own:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()


# --- the study's files -------------------------------------------------------------------------------------
def _settings(plan: StudyPlan, problem) -> dict:
    """What a study folder's manifest records: the plan, the problem's fingerprint (plant, y_d, T, dT, delay
    bounds, x_1(0), u_1), symilc's version and the table's columns (parts of another layout are never mixed in)."""
    from symilc.gain import fingerprint

    stamp = fingerprint(problem)
    stamp["start"] = hashlib.sha256(np.ascontiguousarray(problem.x0, dtype=float).tobytes()
                                    + np.ascontiguousarray(problem.u0, dtype=float).tobytes()).hexdigest()[:16]
    return dict(plan.to_dict(), fingerprint=stamp, symilc=version(), columns=list(RESULT_COLUMNS))


# --- the result ----------------------------------------------------------------------------------------------
@dataclass(repr=False)
class StudyResult(Result):
    """The study's table (``columns``: one entry per sample, in sample order) and what produced it.

    Columns: sample, one per plant parameter, delay, radius (NaN with what="learn"), map_converged (the sampled
    map's decision; False with what="learn"), converged (what="verify": the map's; else the run met tol),
    iterations_to_tol, first_error, final_error (NaN with what="verify"), message (why a value is missing
    or a run failed). ``computed`` / ``resumed``: chunks computed now / read back from ``out``.
    """

    columns: dict
    plan: StudyPlan
    out: Path | None = None
    computed: int = 0
    resumed: int = 0
    success: bool = True
    message: str = ""
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.columns["sample"].size)

    def __repr__(self) -> str:
        if not len(self):
            return f"StudyResult(0 samples, success={self.success}: {short(self.message, 60)!r})"
        p, lo, hi = self.convergence_probability()
        return (f"StudyResult({len(self)} samples ({self.plan.what}), P(converge) = {p:.3g} [{lo:.3g}, {hi:.3g}], "
                f"success={self.success}: {short(self.message, 60)!r})")

    @property
    def parameters(self) -> tuple[str, ...]:
        return self.plan.parameters

    def table(self):
        """The table as a pyarrow Table (``pip install 'symilc[study]'``; its ``.to_pandas()`` gives a DataFrame where
        pandas is installed, which symilc does not require)."""
        pa = arrow()
        if pa is None:
            raise SymilcValueError("table", "needs pyarrow, which is not installed", "pip install 'symilc[study]'")
        return pa.table(self.columns)

    def convergence_probability(self, confidence: float = 0.95, method: str = "wilson") -> tuple[float, float, float]:
        """(estimate, low, high): the fraction of converged samples and its binomial confidence interval.

        ``method``: "wilson" (score interval) or "exact" (Clopper-Pearson), as ``scipy.stats.binomtest``.
        A sample whose radius or run could not be computed counts as not converged.
        """
        from scipy.stats import binomtest

        if not 0 < confidence < 1:
            raise SymilcValueError("confidence", f"is {confidence!r}", "give a level in (0, 1), e.g. 0.95")
        if method not in ("wilson", "exact"):
            raise SymilcValueError("method", f"is {method!r}", "use 'wilson' or 'exact'")
        k, n = int(np.sum(self.columns["converged"])), len(self)
        ci = binomtest(k, n).proportion_ci(confidence, method)
        return k / n, float(ci.low), float(ci.high)

    def _badness(self) -> np.ndarray:
        """How bad each sample is: its radius (verify), else its final error; a missing value is worst."""
        value = self.columns["radius"] if self.plan.what == "verify" else self.columns["final_error"]
        bad = np.where(np.isnan(value), np.inf, value)
        if self.plan.what != "verify":
            bad = np.where(self.columns["converged"], bad, np.inf)
        return bad

    def worst(self, count: int = 5) -> list[dict]:
        """The ``count`` worst samples as rows (largest radius with what="verify", else failed runs, then final error)."""
        count = _whole(count, "count", "give a positive number of samples")
        order = np.argsort(-self._badness(), kind="stable")[:count]
        return [{name: (col[j] if name == "message" else col[j].item()) for name, col in self.columns.items()}
                for j in order]

    def scenarios(self, count: int = 5) -> list[dict]:
        """The worst samples as scenarios in the verifier's form: {"delay": tau, "parameters": [p in plant order]}.

        ``verify(problem, gain, parameters=[s["parameters"] for s in ...], delays=[s["delay"] for s in ...])``
        checks them (crossed with the delays); the verdict's own ``scenarios`` entries have this form.
        """
        return [{"delay": row["delay"], "parameters": [row[name] for name in self.parameters]}
                for row in self.worst(count)]

    def summary(self, confidence: float = 0.95) -> dict:
        p, lo, hi = self.convergence_probability(confidence)
        radius = self.columns["radius"]
        finite = radius[np.isfinite(radius)]
        out = {"samples": len(self), "what": self.plan.what, "converged": int(np.sum(self.columns["converged"])),
               "probability": p, "interval": [lo, hi], "confidence": confidence, "method": "wilson",
               "computed_chunks": self.computed, "resumed_chunks": self.resumed,
               "out": None if self.out is None else str(self.out), "worst": self.scenarios(min(5, len(self)))}
        if finite.size:
            out["radius"] = {"min": float(finite.min()), "median": float(np.median(finite)),
                             "p95": float(np.quantile(finite, 0.95)), "max": float(finite.max()),
                             "missing": int(radius.size - finite.size)}
        return out

    def plot(self, ax=None):
        """The radius distribution (what != "learn") or final errors, and that quantity against each parameter and tau.

        ``ax``: None (a new Figure) or a matplotlib Figure to draw into (the panels are its subplots); returns the Figure.
        """
        fig = ax
        import matplotlib.pyplot as plt

        learn_only = self.plan.what == "learn"
        name, value = ("final sup|e|", self.columns["final_error"]) if learn_only else ("radius", self.columns["radius"])
        axes_of = [*self.parameters, "delay"]
        if fig is None:
            fig = plt.figure(figsize=(4 * (1 + len(axes_of)), 3.4), layout="constrained")
        axes = fig.subplots(1, 1 + len(axes_of), squeeze=False)[0]
        finite = value[np.isfinite(value)]
        p, lo, hi = self.convergence_probability()
        axes[0].hist(finite, bins=max(10, min(60, int(np.sqrt(max(finite.size, 1))) * 2)), color="0.4")
        if not learn_only:
            axes[0].axvline(1.0, color="C3", lw=1)
        axes[0].set_xlabel(name)
        axes[0].set_ylabel("samples")
        axes[0].set_title(f"P(converge) = {p:.3f} [{lo:.3f}, {hi:.3f}] (95 %)", fontsize=8)
        ok = self.columns["converged"]
        for ax, column in zip(axes[1:], axes_of, strict=True):
            x = self.columns[column]
            ax.scatter(x[ok], value[ok], s=6, color="C0", label="converged")
            ax.scatter(x[~ok], value[~ok], s=6, color="C3", label="not converged")
            ax.set_xlabel(column)
            ax.set_ylabel(name)
            if learn_only:
                ax.set_yscale("log")
            else:
                ax.axhline(1.0, color="C3", lw=0.6)
        axes[-1].legend(fontsize=7)
        return fig


# --- the entry point -----------------------------------------------------------------------------------------
def _as_law_and_gain(problem, law_or_gain, q_filter):
    from symilc.laws import LearningLaw, make_law

    if isinstance(law_or_gain, LearningLaw):
        if q_filter is not None:
            raise SymilcValueError("q_filter", "is given together with a law object", "build the law with q_filter=...")
        from symilc.learning import as_law

        return as_law(law_or_gain, problem)
    return make_law("paper", problem, law_or_gain, **({} if q_filter is None else {"q_filter": q_filter}))


def study(problem, law_or_gain=None, samples: int = 1000, distributions=None, delays="uniform", noise=None,
          seed: int = 0, what: str = "verify", scheduler=None, out=None, chunk_size: int = 50,
          iterations: int = 300, tol: float = 1e-3, disturbances: bool = True, q_filter=None,
          workers: int | None = None, progress=None, connect_timeout: float = 20.0) -> StudyResult:
    """Judge ``samples`` plants drawn from ``distributions`` and ``delays`` (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The task and plant; its uncertain parameters are the ones sampled.
    law_or_gain : LearningLaw, Gain, array, path or None
        A law object, or the gain of the paper's law (None: the model's gain).
    samples : int
        Number of sampled plants.
    distributions : dict, optional
        {parameter: "normal:MU,SIGMA" | "uniform:A,B" | number}; a parameter not given is uniform on its bounds.
    delays : "uniform" | "grid:K" | float
        True delays: uniform on [tau1, tau2], K evenly spaced ones (sample i takes the (i mod K)-th), or one.
    noise : float or (float, float), optional
        Measurement noise of the learning runs (state std, output std), fresh every trial.
    seed : int
        Root of the per-sample seed sequences.
    what : "verify" | "learn" | "both"
        The sampled map's radius, a learning run of ``iterations`` trials, or both.
    scheduler : None, str, dask Client, Executor, "processes" or "serial"
        Where the chunks run: None a Dask LocalCluster of ``workers`` processes (a process pool without Dask),
        a Dask scheduler address or Client, an Executor, a process pool, or this process.
    out : path, optional
        Folder for the Parquet parts (resumable); None keeps the table in memory only.
    chunk_size : int
        Samples per task.
    iterations, tol, disturbances, q_filter
        Learning runs' length, the error level of ``iterations_to_tol``, the plant's w and v, the law's Q.
    progress : bool or callable(done, total), optional
        A progress bar (default: on a terminal only), or a function called after every chunk.
    connect_timeout : float
        Seconds a scheduler address has to answer as a Dask scheduler (else a SymilcValueError).

    Raises
    ------
    SymilcRunError
        When the Dask cluster fails (workers lost too often, the scheduler gone): the chunks finished
        before it are in ``out``, and the same call resumes.

    Returns
    -------
    StudyResult
        The table and its summaries (``convergence_probability``, ``worst``, ``scenarios``, ``plot``).
    """
    from symilc.learning import as_noise, check_iterations

    problem = check_problem(problem)
    samples = _whole(samples, "samples", "give a positive number of sampled plants, e.g. 1000")
    chunk_size = _whole(chunk_size, "chunk_size", "give a positive number of samples per task, e.g. 50")
    if what not in WHAT:
        raise SymilcValueError("what", f"is {what!r}", f"use one of {', '.join(WHAT)}")
    seed = _whole(seed, "seed", "give a whole number >= 0", minimum=0)
    noise = as_noise(noise)
    if any(noise) and what == "verify":
        raise SymilcValueError("noise", "has no effect on the sampled map (what='verify')",
                               "give what='learn' or 'both', or leave noise out")
    iterations = check_iterations(iterations)
    tol = finite_float(tol, "tol", "give an error level > 0, e.g. 1e-3")
    if tol <= 0:
        raise SymilcValueError("tol", f"is {tol}", "give an error level > 0, e.g. 1e-3")
    if workers is not None:
        workers = _whole(workers, "workers", "give a positive number of worker processes, or None")
    if progress is not None and not isinstance(progress, bool) and not callable(progress):
        raise SymilcTypeError("progress", f"is a {type(progress).__name__}", "give None, a bool or f(done, total)")
    _check_scheduler(scheduler)
    connect_timeout = finite_float(connect_timeout, "connect_timeout", "give seconds > 0, e.g. 20")
    if connect_timeout <= 0:
        raise SymilcValueError("connect_timeout", f"is {connect_timeout}", "give seconds > 0, e.g. 20")
    dists = _parameter_distributions(problem.plant, distributions)
    law = _as_law_and_gain(problem, law_or_gain, q_filter)
    plan = StudyPlan(problem.name, law.describe(), samples, seed, tuple(q.name for q in problem.plant.parameters),
                     tuple(dists), problem.delay_bounds, _parse_delays(delays, problem), noise, what, iterations, tol,
                     bool(disturbances), chunk_size)
    with contextlib.ExitStack() as stack:
        folder = None if out is None else stack.enter_context(StudyFolder(out, _settings(plan, problem)))
        return _study(problem, law, plan, folder, scheduler, workers, progress, connect_timeout)


def _study(problem, law, plan: StudyPlan, folder: StudyFolder | None, scheduler, workers, progress,
           connect_timeout: float) -> StudyResult:
    """The study's chunks: those ``folder`` holds read back, the others computed (and saved there)."""
    samples, what = plan.samples, plan.what
    chunks = plan.chunks
    results: dict[int, dict] = {}
    if folder is not None:
        for index, (a, b) in enumerate(chunks):
            part = folder.load(index, b - a)
            if part is not None:
                results[index] = part
    resumed = len(results)
    todo = [(index, chunk) for index, chunk in enumerate(chunks) if index not in results]
    done = sum(b - a for index, (a, b) in enumerate(chunks) if index in results)
    if todo:
        runner = _Runner(scheduler, workers, connect_timeout)
        bar = progress_bar(samples, "symilc study", None if callable(progress) else progress)
        bar.update(done)
        try:
            for index, columns in runner.run(_payload(problem, law, plan), todo):
                if folder is not None:
                    folder.save(index, columns)
                results[index] = columns
                count = chunks[index][1] - chunks[index][0]
                done += count
                bar.update(count)
                if callable(progress):
                    progress(done, samples)
        finally:
            bar.close()
            runner.close()
    columns = {name: (sum((results[i][name] for i in range(len(chunks))), []) if name == "message" else
                      np.concatenate([np.asarray(results[i][name]) for i in range(len(chunks))]))
               for name in results[0]}
    for name in ("map_converged", "converged"):
        columns[name] = columns[name].astype(bool)
    uncomputed = int(np.sum(np.isnan(columns["radius"]))) if what != "learn" else 0
    result = StudyResult(columns, plan, None if folder is None else folder.folder, len(todo), resumed,
                         success=uncomputed == 0)
    result.message = _headline(result)
    return result
