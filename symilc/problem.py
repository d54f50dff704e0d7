"""The ILC problem: a plant plus its task (reference, horizon, sampling, delay, first trial)."""

from __future__ import annotations

import importlib.util
import sys

import casadi as ca
import numpy as np

from symilc import pointwise
from symilc.errors import SymilcTypeError, SymilcValueError, existing_file
from symilc.frozen import Expression, Frozen
from symilc.plant import Plant, as_sx, free_symbols
from symilc.shipped import closest, model_file, names


def finite_float(value, field: str, fix: str) -> float:
    """``value`` as a finite float, else a SymilcTypeError/SymilcValueError naming ``field``."""
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError(field, f"is {value!r}", fix) from exc
    if not np.isfinite(out):
        raise SymilcValueError(field, f"is {out}", fix)
    return out


def _dividing_sample_times(horizon: float, steps: float) -> str:
    """The sample times T / N with a short decimal form nearest to T / ``steps`` (say, 0.03 s on 10 s:
    '0.03125 (N = 320) or 0.025 (N = 400)'), else T / round(steps)."""
    near = sorted(range(max(1, int(steps / 2)), int(2 * steps) + 2), key=lambda n: abs(n - steps))
    short = [n for n in near if float(f"{horizon / n:.4g}") == horizon / n][:2]
    return " or ".join(f"{horizon / n:g} (N = {n})" for n in (short or [max(1, round(steps))]))


def parse_delay_bounds(bounds, horizon: float, field: str = "delay_bounds") -> tuple[float, float]:
    """(tau1, tau2) checked: two finite numbers with 0 <= tau1 <= tau2 < horizon."""
    try:
        tau1, tau2 = (float(b) for b in bounds)
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError(field, f"is {bounds!r}", "give two numbers (tau1, tau2)") from exc
    if not (np.isfinite(tau1) and np.isfinite(tau2) and 0 <= tau1 <= tau2 < horizon):
        raise SymilcValueError(field, f"({tau1}, {tau2}) violate 0 <= tau1 <= tau2 < T = {horizon}",
                               "give estimated bounds with 0 <= tau1 <= tau2 < horizon")
    return tau1, tau2


def as_vector(value, field: str, size: int) -> np.ndarray:
    """``value`` as ``size`` finite floats (flattened), else a SymilcTypeError/SymilcValueError naming ``field``."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError(field, f"is {value!r}", f"give {size} numbers") from exc
    if arr.size != size:
        raise SymilcValueError(field, f"has {arr.size} entries", f"give exactly {size} numbers")
    if not np.all(np.isfinite(arr)):
        raise SymilcValueError(field, "has non-finite entries", "give finite numbers")
    return arr


def as_floats(value, field: str, fix: str) -> np.ndarray:
    """``value`` as a float array, or a SymilcTypeError naming ``field``."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError(field, f"is a {type(value).__name__} that is not numeric ({exc})", fix) from exc


class Problem(Frozen):
    """Plant + task: y_d(t) on [0, T], sample time dT, delay bounds tau1 <= tau <= tau2 < T, x_1(0), u_1.

    ``reference`` is y_d(t), an r x 1 expression in ``plant.t``. ``gain`` (optional) is the learning
    gain L the model proposes, a constant n x r matrix or an expression in t. ``desired_state``
    (optional) is a known x_d(t), checked against y_d through g. ``u0`` is the first trial's input:
    None (zero), m numbers, an (N+1, m) array of samples, or an expression in t. ``delay`` None means
    the middle of ``delay_bounds``.

    A Problem is frozen: its attributes are read-only and building it freezes its plant.
    ``problem.replace(field=value, ...)`` returns a new, validated Problem with those changes.

    Parameters
    ----------
    plant : Plant
        The plant (frozen by this call).
    reference : casadi.SX or number
        y_d(t), r x 1 in ``plant.t``.
    horizon : float
        T > 0.
    sample_time : float
        dT, with T / dT a whole number N.
    delay_bounds : (float, float)
        tau1 <= tau2 < T.
    delay : float, optional
        The true tau within the bounds (default their middle).
    x0 : array_like, optional
        x_1(0), n numbers (default 0).
    u0 : optional
        u_1: None (zero), m numbers, (N+1, m) samples or an expression in t.
    gain : optional
        The L the model proposes: an n x r matrix or an expression in t.
    desired_state : casadi.SX, optional
        A known x_d(t), n x 1 in ``plant.t``, checked against y_d through g.
    name : str, optional
        The problem's name (default the plant's).
    known_inputs : dict or array, optional
        The samples of the plant's known inputs (``plant.known_input``): {name: (N+1, size) samples or an
        expression in ``plant.t``}, or one (N+1, q) array; held between samples like u, never learned.
    """

    reference = Expression()
    gain = Expression()
    desired_state = Expression()
    _fix = "use problem.replace(field=value) for a changed copy"
    _FIELDS = ("plant", "reference", "horizon", "sample_time", "delay_bounds", "delay", "x0", "u0", "gain",
               "desired_state", "name", "known_inputs")

    def __init__(self, plant: Plant, reference, horizon: float, sample_time: float,
                 delay_bounds: tuple[float, float], delay: float | None = None, x0=None, u0=None,
                 gain=None, desired_state=None, name: str | None = None, known_inputs=None):
        if not isinstance(plant, Plant):
            raise SymilcTypeError("plant", f"is a {type(plant).__name__}", "pass a symilc.Plant")
        plant.freeze()
        t = plant.t
        reference = plant.check_expression(reference, "reference", (plant.r, 1), {"plant.t": t})
        horizon = finite_float(horizon, "horizon", "give the trial length T > 0 in seconds")
        if horizon <= 0:
            raise SymilcValueError("horizon", f"is {horizon}", "give the trial length T > 0 in seconds")
        sample_time = finite_float(sample_time, "sample_time", "give the sample period dT > 0")
        if sample_time <= 0 or sample_time > horizon:
            raise SymilcValueError("sample_time", f"is {sample_time}", "give 0 < dT <= horizon")
        steps = horizon / sample_time
        N = int(round(steps))
        if abs(steps - N) > 1e-9 * max(1.0, steps):
            raise SymilcValueError("sample_time", f"{sample_time:g} does not divide horizon {horizon:g}",
                                   f"choose dT = T / N, e.g. {_dividing_sample_times(horizon, steps)}")
        self._set(plant=plant, name=plant.name if name is None else str(name), reference=reference, horizon=horizon,
                  sample_time=sample_time, N=N, delay_bounds=parse_delay_bounds(delay_bounds, horizon))
        tau1, tau2 = self.delay_bounds
        middle = 0.5 * (tau1 + tau2)
        if plant.discrete:   # whole samples: d1 <= d <= d2
            for field, value in (("delay_bounds", tau1), ("delay_bounds", tau2), ("delay", delay)):
                if value is not None and abs(float(value) / sample_time - round(float(value) / sample_time)) > 1e-9:
                    raise SymilcValueError(field, f"{value} is not a whole number of samples dT = {sample_time:g}",
                                           "give the delays of a discrete-time plant as d dT with whole d")
            middle = round(middle / sample_time) * sample_time
        self._set(delay=self.check_delay(middle if delay is None
                                         else finite_float(delay, "delay", "give the true tau")))
        self._set(x0=np.zeros(plant.n) if x0 is None else as_vector(x0, "x0", plant.n), u0=self._first_input(u0),
                  gain=None if gain is None else self._matrix_in_t(gain, "gain", (plant.n, plant.r)),
                  desired_state=None if desired_state is None else plant.check_expression(
                      desired_state, "desired_state", (plant.n, 1), {"plant.t": t}))
        self._set(known=self._known_samples(known_inputs))
        self._check_reference_finite()
        if desired_state is not None:
            self._check_desired_state()
        # what replace() starts from: the validated values, except that a default following other fields stays
        # a default (delay: the middle of the bounds; name: the plant's; u0: zero, constant or y(t) on any grid)
        first = u0
        if u0 is not None and not isinstance(u0, ca.SX):
            first = self.u0 if np.size(u0) != plant.m else self.u0[0]
        self._set(_arguments={"plant": plant, "reference": reference, "horizon": horizon, "sample_time": sample_time,
                              "delay_bounds": self.delay_bounds, "delay": None if delay is None else self.delay,
                              "x0": self.x0, "u0": first, "gain": self._gain, "desired_state": self._desired_state,
                              "name": name, "known_inputs": known_inputs})

    def __getstate__(self) -> dict:
        """What pickles (a study ships problems and laws to its workers): the problem's fields, not the caches
        derived from them in this process (``_derivatives``, the compiled trial derivatives, which hold the problem
        themselves and which a worker builds again from it)."""
        return {name: value for name, value in self.__dict__.items() if name != "_derivatives"}

    def replace(self, **changes) -> Problem:
        """A new Problem with the given fields changed, validated like the constructor.

        Parameters
        ----------
        **changes
            Any of the constructor's arguments (plant, reference, horizon, sample_time, delay_bounds,
            delay, x0, u0, gain, desired_state, name). Fields not given keep this problem's values;
            ``delay`` and ``name`` given as None (or never given) follow the bounds and the plant.

        Returns
        -------
        Problem
            The changed copy; this problem is unchanged.
        """
        unknown = sorted(set(changes) - set(self._FIELDS))
        if unknown:
            raise SymilcTypeError("replace", f"got unknown field(s) {unknown}", f"change only {', '.join(self._FIELDS)}")
        return Problem(**{**self._arguments, **changes})

    # --- validation helpers -------------------------------------------------------------------
    def check_delay(self, delay: float, field: str = "delay") -> float:
        tau1, tau2 = self.delay_bounds
        delay = finite_float(delay, field, "give a number")
        if not tau1 <= delay <= tau2:
            raise SymilcValueError(field, f"tau = {delay} lies outside the bounds [{tau1}, {tau2}]",
                                   "give a true delay within delay_bounds, or widen the bounds")
        return delay

    def _first_input(self, u0) -> np.ndarray:
        m, n_samples = self.plant.m, self.N + 1
        if u0 is None:
            return np.zeros((n_samples, m))
        if isinstance(u0, ca.SX):
            expr = self.plant.check_expression(u0, "u0", (m, 1), {"plant.t": self.plant.t})
            fun = ca.Function("u0", [self.plant.t], [expr])
            return pointwise.evaluate(fun, n_samples, self.timepts)[0].T.reshape(n_samples, m)
        forms = f"give None, {m} number(s) (held over the trial), ({n_samples}, {m}) samples or an expression in plant.t"
        arr = as_floats(u0, "u0", forms)
        if arr.size == m:
            arr = np.tile(arr.reshape(1, m), (n_samples, 1))
        elif (arr.reshape(-1, 1) if arr.ndim == 1 and m == 1 else arr).shape != (n_samples, m):
            raise SymilcValueError("u0", f"has shape {arr.shape}", forms)
        return self.input_samples(arr, "u0")

    def _known_samples(self, known) -> np.ndarray:
        """The known inputs' samples (N+1, q), q = plant.known_count: from {name: samples or expression in t}
        (every declared known input named once) or one (N+1, q) array; zero when the plant declares none."""
        plant, n_samples = self.plant, self.N + 1
        q = plant.known_count
        if known is None or q == 0:
            if known is not None and np.size(known):
                raise SymilcValueError("known_inputs", "are given for a plant that declares none",
                                       "declare them with plant.known_input(name), or leave known_inputs out")
            if q:
                raise SymilcValueError("known_inputs", f"are missing: the plant declares "
                                       f"{', '.join(k.name for k in plant.known_inputs)}",
                                       "give known_inputs={name: samples (N+1 rows) or an expression in plant.t}")
            return np.zeros((n_samples, 0))
        if not isinstance(known, dict):
            if len(plant.known_inputs) > 1:
                arr = as_floats(known, "known_inputs", f"give a dict {{name: samples}} or ({n_samples}, {q}) samples")
                return self._channel_samples(arr, "known_inputs", q)
            known = {plant.known_inputs[0].name: known}
        names = [k.name for k in plant.known_inputs]
        unknown = sorted(set(known) - set(names))
        missing = [k for k in names if k not in known]
        if unknown or missing:
            raise SymilcValueError("known_inputs", f"name {unknown or missing} (the plant declares {names})",
                                   "give exactly one entry per declared known input")
        columns = []
        for k in plant.known_inputs:
            value, field = known[k.name], f"known_inputs[{k.name!r}]"
            if isinstance(value, ca.SX):
                expr = plant.check_expression(value, field, (k.size, 1), {"plant.t": plant.t})
                fun = ca.Function(k.name, [plant.t], [expr])
                columns.append(pointwise.evaluate(fun, n_samples, self.timepts)[0].T.reshape(n_samples, k.size))
            else:
                arr = as_floats(value, field, f"give ({n_samples}, {k.size}) samples or an expression in plant.t")
                columns.append(self._channel_samples(arr, field, k.size))
        return np.hstack(columns)

    def _channel_samples(self, arr: np.ndarray, field: str, width: int) -> np.ndarray:
        n_samples = self.N + 1
        if arr.ndim == 1 and width == 1:
            arr = arr.reshape(-1, 1)
        if arr.shape == (width, n_samples) and width != n_samples:
            arr = arr.T
        if arr.shape != (n_samples, width) or not np.all(np.isfinite(arr)):
            raise SymilcValueError(field, f"has shape {arr.shape} or non-finite entries",
                                   f"give finite samples, one row per sample time: shape ({n_samples}, {width})")
        return arr

    @property
    def known_forcing(self) -> tuple[np.ndarray, np.ndarray]:
        """(E r_i, F r_i) at every sample, shapes (N+1, n) and (N+1, r): what the known inputs add to x' (over the
        sample interval from t_i, plus ``known_ramp``'s ramp for the first-order-held ones) and to y_i; zeros without
        known inputs."""
        plant = self.plant
        return self.known @ plant.E.T, self.known @ plant.F.T

    @property
    def known_ramp(self) -> np.ndarray:
        """The slope of the first-order-held known inputs' forcing over every sample interval, shape (N+1, n): row i
        is E_foh (r_{i+1} - r_i) / dT, so that over [t_i, t_{i+1}] they add E_foh r_i (in ``known_forcing``) plus
        (t - t_i) times row i to x'; E_foh is E on the channels declared ``hold="foh"`` (``Plant.known_input``).
        The last row (no interval follows t_N) and every row without such inputs are zero."""
        plant = self.plant
        ramp = np.zeros((self.N + 1, plant.n))
        foh = np.array([hold == "foh" for hold in plant.known_holds], dtype=bool)
        if foh.any():
            ramp[:-1] = np.diff(self.known[:, foh], axis=0) @ plant.E[:, foh].T / self.sample_time
        return ramp

    def input_samples(self, u, field: str = "u") -> np.ndarray:
        """``u`` checked as an (N+1, m) array of finite input samples."""
        m, n_samples = self.plant.m, self.N + 1
        arr = as_floats(u, field, f"give one row of {m} numbers per sample time: shape ({n_samples}, {m})")
        if arr.ndim == 1 and m == 1:
            arr = arr.reshape(-1, 1)
        if arr.shape != (n_samples, m):
            raise SymilcValueError(field, f"has shape {arr.shape}",
                                   f"give one row per sample time: shape ({n_samples}, {m})")
        if not np.all(np.isfinite(arr)):
            raise SymilcValueError(field, "has non-finite entries", "give finite input samples")
        return arr

    def _matrix_in_t(self, value, field: str, shape: tuple[int, int]) -> ca.SX:
        expr = as_sx(value, field)
        if expr.shape != shape:
            raise SymilcValueError(field, f"has shape {expr.shape}", f"L must be n x r = {shape[0]} x {shape[1]}")
        extra = free_symbols(expr) - {self.plant.t.name()}
        if extra:
            raise SymilcValueError(field, f"depends on {sorted(extra)}", "L may depend on plant.t only")
        return ca.densify(expr)

    def _check_reference_finite(self) -> None:
        """y_d must be finite on [0, T + tau2] (the law reads it up to T + tau2): the sample times and a fine grid."""
        grid = np.union1d(self.timepts, np.linspace(0.0, self.horizon + self.delay_bounds[1], 1001))
        with np.errstate(all="ignore"):
            yd = pointwise.evaluate(self.reference_fn, grid.size, grid)[0]
        bad = ~np.all(np.isfinite(yd), axis=0)
        if bad.any():
            where = float(grid[int(np.argmax(bad))])
            raise SymilcValueError("reference", f"y_d(t) is not finite at t = {where:.4g} "
                                   f"({np.asarray(yd)[:, int(np.argmax(bad))].tolist()})",
                                   f"give a y_d(t) that is finite on [0, T + tau2] = [0, {grid[-1]:g}]")

    def _check_desired_state(self) -> None:
        fn = self.plant.functions()
        grid = np.linspace(0.0, self.horizon + self.delay_bounds[1], 401)
        xd = pointwise.evaluate(self.desired_state_fn, grid.size, grid)[0]
        y = pointwise.evaluate(fn.g, grid.size, grid, xd, self.plant.nominal_params)[0]
        yd = pointwise.evaluate(self.reference_fn, grid.size, grid)[0]
        mismatch = float(np.max(np.abs(y - yd)))
        scale = max(1.0, float(np.max(np.abs(yd))))
        if not np.isfinite(mismatch) or mismatch > 1e-8 * scale:
            where = grid[int(np.argmax(np.max(np.abs(y - yd), axis=0)))]
            raise SymilcValueError("desired_state", f"g(x_d(t), t) misses y_d(t) by {mismatch:.3g} (at t = {where:.4g})",
                                   "give the x_d whose output is the reference, or leave desired_state out")

    # --- derived quantities ---------------------------------------------------------------------
    @property
    def timepts(self) -> np.ndarray:
        """The sample times t_i = i dT, i = 0..N."""
        return np.linspace(0.0, self.horizon, self.N + 1)

    def _of_time(self, name: str, expr: ca.SX | None) -> ca.Function | None:
        """``expr`` as the CasADi Function ``name``(t) (None when it is not declared)."""
        return None if expr is None else ca.Function(name, [self.plant.t], [expr], ["t"], [name])

    @property
    def reference_fn(self) -> ca.Function:
        return self._of_time("y_d", self._reference)

    @property
    def desired_state_fn(self) -> ca.Function | None:
        return self._of_time("x_d", self._desired_state)

    @property
    def gain_fn(self) -> ca.Function | None:
        return self._of_time("L", self._gain)

    def reference_samples(self, timepts: np.ndarray | None = None) -> np.ndarray:
        """y_d at the given times (default the sample times), shape (len, r)."""
        timepts = self.timepts if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
        return pointwise.evaluate(self.reference_fn, timepts.size, timepts)[0].T.reshape(timepts.size, self.plant.r)

    def __repr__(self) -> str:
        p = self.plant
        return (f"Problem({self.name!r}: n={p.n}, m={p.m}, r={p.r}, T={self.horizon}, dT={self.sample_time}, "
                f"tau in [{self.delay_bounds[0]}, {self.delay_bounds[1]}], true tau={self.delay})")


def check_problem(problem, field: str = "problem") -> Problem:
    """``problem`` itself when it is a Problem; else a SymilcTypeError naming ``field`` (call it at entry points)."""
    if not isinstance(problem, Problem):
        raise SymilcTypeError(field, f"is a {type(problem).__name__}",
                              "pass a symilc.Problem, e.g. symilc.load_problem('seed_example')")
    return problem


def load_model_module(model):
    """The imported module of a model: a shipped model's name or a model file's path (what ``load_problem`` runs).

    A shipped model and a user's model file go through this one loader. Errors name the field ``model``
    and the fix: a missing file (with the closest shipped name when it looks like a typo of one), a file
    that does not import.
    """
    path = model_file(model)
    near = None if path.is_file() else closest(model)
    hint = f"did you mean {near!r}? " if near else ""
    existing_file(path, "model", f"{hint}give the path of a Python file that defines problem(), or a shipped "
                  f"model's name ({', '.join(names())}; symilc models lists them)")
    module_name = f"symilc_model_{path.stem}_{abs(hash(str(path.resolve())))}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise SymilcValueError("model", f"{str(path)!r} is not a Python file", "give a .py file that defines problem()")
    module = importlib.util.module_from_spec(spec)
    try:
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    except Exception as exc:  # the user's code may raise anything; report it as a model error
        sys.modules.pop(module_name, None)
        if isinstance(exc, (SymilcValueError, SymilcTypeError)):
            raise
        raise SymilcValueError("model", f"{str(path)!r} does not import ({type(exc).__name__}: {exc})",
                               "fix the model file so that `python MODEL` runs") from exc
    return module


def load_problem(model) -> Problem:
    """The ``problem()`` of a model: a shipped model's name or a model file's path; clear errors when it cannot.

    Parameters
    ----------
    model : str or os.PathLike
        A shipped model's name (``symilc.shipped.names()``, e.g. ``"wellposed_example"``; ``symilc models``
        lists them) or the path of a Python file that defines ``problem() -> symilc.Problem``.

    Returns
    -------
    Problem
        What the model's ``problem()`` returns.
    """
    path = model_file(model)
    module = load_model_module(model)
    make = getattr(module, "problem", None)
    if not callable(make):
        raise SymilcValueError("model", f"{str(path)!r} has no problem() function",
                               "define `def problem() -> symilc.Problem` in the file")
    try:
        problem = make()
    except (SymilcValueError, SymilcTypeError):
        raise
    except Exception as exc:  # the user's problem() may raise anything: a model error naming it
        raise SymilcValueError("model", f"problem() in {str(path)!r} raised {type(exc).__name__}: {exc}",
                               "fix problem() so that it returns a symilc.Problem") from exc
    if not isinstance(problem, Problem):
        raise SymilcTypeError("model", f"problem() in {str(path)!r} returned a {type(problem).__name__}",
                              "return a symilc.Problem")
    return problem
