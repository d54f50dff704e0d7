"""The learning gain L(t), an n x r matrix function of time on [0, T].

Structures: ``constant``; ``pwc`` (piecewise constant on K equal segments of [0, T]); ``poly``
(L(t) = sum_k C_k P_k(2t/T - 1), Legendre polynomials P_k of degree <= D); ``samples`` (values at
given times, linear in between, held outside); ``expression`` (a CasADi expression in t, such as a
model's proposed gain). Every structure evaluates vectorized and saves to / loads from JSON.

A gain carries the ``fingerprint`` of the model and task it was designed for (``fingerprint``):
the model's name, hashes of its plant and reference, T, dT and the delay bounds. A gain *file* with
a fingerprint is accepted only for a problem with the same fingerprint unless ``force=True``
(``--force``), which records what differs in ``gain.info["forced"]``. Hand-written files without a
fingerprint are taken as they are.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.polynomial import legendre

from symilc import pointwise
from symilc.errors import SymilcTypeError, SymilcValueError, existing_file, output_file
from symilc.files import read_json, write_text
from symilc.norms import matrix_norms, parse_norm

STRUCTURES = ("constant", "pwc", "poly", "samples", "expression")
MAX_GAIN_BYTES = 1 << 28   # a gain file's size bound (a samples gain of 10^6 times x 10 entries fits)
MAX_INFO_DEPTH = 32        # nesting of a gain's info record


class Gain:
    """L(t) for t in [0, horizon]: ``coefficients`` has shape (K, n, r) (K = 1, segments, degree+1, samples).

    Parameters
    ----------
    structure : str
        One of STRUCTURES: "constant", "pwc" (K equal segments), "poly" (Legendre, degree K - 1),
        "samples" (at ``timepts``, linear in between) or "expression".
    coefficients : array_like
        (K, n, r), or one (n, r) matrix.
    horizon : float
        The T the gain was designed on.
    timepts : array_like, optional
        The K sample times of a "samples" gain.
    expression : str, optional
        The serialized CasADi Function of an "expression" gain (``Gain.from_expression`` makes it).
    info : dict, optional
        How the gain was found (the synthesis' settings and results), kept in its file.
    fingerprint : dict, optional
        The model and task the gain was made for (``Gain.save`` writes it; ``as_gain`` checks it).
    """

    def __init__(self, structure: str, coefficients, horizon: float, timepts=None, expression: str | None = None,
                 info: dict | None = None, fingerprint: dict | None = None):
        if not isinstance(structure, str) or structure not in STRUCTURES:
            raise SymilcValueError("structure", f"{structure!r} is unknown", f"use one of {', '.join(STRUCTURES)}")
        try:
            coeffs = np.asarray(coefficients, dtype=float)
        except (TypeError, ValueError) as exc:
            raise SymilcTypeError("gain coefficients", f"are not numbers ({exc})",
                                  "give finite numbers of shape (K, n, r)") from exc
        if coeffs.ndim == 2:
            coeffs = coeffs[None]
        if coeffs.ndim != 3 or not np.all(np.isfinite(coeffs)):
            raise SymilcValueError("gain coefficients", f"have shape {coeffs.shape} or non-finite entries",
                                   "give finite numbers of shape (K, n, r)")
        if structure == "constant" and coeffs.shape[0] != 1:
            raise SymilcValueError("gain coefficients", f"a constant gain has {coeffs.shape[0]} matrices",
                                   "give one n x r matrix")
        self.structure = structure
        self.coefficients = coeffs
        try:
            self.horizon = float(horizon)
            self.timepts = None if timepts is None else np.asarray(timepts, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise SymilcTypeError("gain horizon or timepts", f"are not numbers ({exc})",
                                  "give the horizon T and the sample times as numbers") from exc
        if not (np.isfinite(self.horizon) and self.horizon > 0):
            raise SymilcValueError("gain horizon", f"is {self.horizon}", "give the horizon T > 0 it was designed on")
        if structure == "samples" and (self.timepts is None or self.timepts.size != coeffs.shape[0]):
            raise SymilcValueError("gain timepts", "do not match the samples", "give one time per sampled matrix")
        if self.timepts is not None:
            if not np.all(np.isfinite(self.timepts)):
                raise SymilcValueError("gain timepts", f"has a non-finite time at index "
                                       f"{int(np.argmin(np.isfinite(self.timepts)))}", "give finite sample times")
            steps = np.diff(self.timepts)
            if np.any(steps <= 0):
                bad = int(np.argmax(steps <= 0)) + 1
                raise SymilcValueError("gain timepts", f"are not strictly increasing: t[{bad}] = {self.timepts[bad]:g} "
                                       f"after t[{bad - 1}] = {self.timepts[bad - 1]:g}",
                                       "give strictly increasing sample times")
        self.expression = expression
        if info is not None and not isinstance(info, dict):
            raise SymilcValueError("gain info", f"is a {type(info).__name__}", "give a dict or None")
        if info is not None and _depth(info) > MAX_INFO_DEPTH:
            raise SymilcValueError("gain info", f"nests deeper than {MAX_INFO_DEPTH} levels",
                                   "keep the record of how the gain was found flat (a dict of numbers and text)")
        self.info = dict(info or {})
        if fingerprint is not None and not isinstance(fingerprint, dict):
            raise SymilcValueError("gain fingerprint", f"is a {type(fingerprint).__name__}",
                                   "give the dict symilc.gain.fingerprint(problem) returns, or None")
        self.fingerprint = None if fingerprint is None else dict(fingerprint)
        self._expr_fn = None
        if structure == "expression":
            if expression is None:
                raise SymilcValueError("gain expression", "is missing", "give the serialized CasADi function")
            try:
                self._expr_fn = ca.Function.deserialize(expression)
            except (RuntimeError, TypeError) as exc:
                raise SymilcValueError("gain expression", "is not a serialized CasADi function",
                                       "write expression gains with Gain.from_expression and Gain.save") from exc

    @property
    def shape(self) -> tuple[int, int]:
        return self.coefficients.shape[1], self.coefficients.shape[2]

    @property
    def is_constant(self) -> bool:
        return self.structure == "constant"

    # --- construction -----------------------------------------------------------------------------
    @classmethod
    def constant(cls, L, horizon: float) -> Gain:
        return cls("constant", np.atleast_2d(np.asarray(L, dtype=float))[None], horizon)

    @classmethod
    def from_expression(cls, expr: ca.SX, t: ca.SX, horizon: float) -> Gain:
        """A gain given as a CasADi expression in the plant's t (constant when it does not depend on t)."""
        if not ca.depends_on(expr, t):
            return cls.constant(np.array(ca.evalf(expr)), horizon)
        fn = ca.Function("L", [t], [expr])
        return cls("expression", np.array(fn(0.0))[None], horizon, expression=fn.serialize())

    # --- evaluation -------------------------------------------------------------------------------
    def evaluate(self, timepts) -> np.ndarray:
        """L at the given times, shape (len(timepts), n, r)."""
        t = np.asarray(timepts, dtype=float).reshape(-1)
        c = self.coefficients
        if self.structure == "constant":
            return np.broadcast_to(c[0], (t.size,) + c.shape[1:]).copy()
        if self.structure == "pwc":
            seg = np.clip((t / self.horizon * c.shape[0]).astype(int), 0, c.shape[0] - 1)
            return c[seg]
        if self.structure == "poly":
            basis = legendre.legvander(np.clip(2.0 * t / self.horizon - 1.0, -1.0, 1.0), c.shape[0] - 1)
            return np.einsum("tk,kij->tij", basis, c)
        if self.structure == "samples":
            flat = c.reshape(c.shape[0], -1)
            out = np.stack([np.interp(t, self.timepts, flat[:, j]) for j in range(flat.shape[1])], axis=1)
            return out.reshape((t.size,) + c.shape[1:])
        values = pointwise.evaluate(self._expr_fn, t.size, t)[0]  # n x (r * len)
        n, r = self.shape
        return values.reshape(n, t.size, r).transpose(1, 0, 2)

    def derivative(self, timepts) -> np.ndarray:
        """dL/dt at the given times, shape (len(timepts), n, r) (zero for constant and pwc; slope of
        the segment for samples, zero outside them; AD for an expression)."""
        t = np.asarray(timepts, dtype=float).reshape(-1)
        c = self.coefficients
        n, r = self.shape
        if self.structure in ("constant", "pwc"):
            return np.zeros((t.size, n, r))
        if self.structure == "poly":
            dc = legendre.legder(c, axis=0) * (2.0 / self.horizon) if c.shape[0] > 1 else np.zeros_like(c)
            basis = legendre.legvander(np.clip(2.0 * t / self.horizon - 1.0, -1.0, 1.0), dc.shape[0] - 1)
            return np.einsum("tk,kij->tij", basis, dc)
        if self.structure == "samples":
            slopes = np.diff(c, axis=0) / np.diff(self.timepts)[:, None, None] if c.shape[0] > 1 else c[:0]
            seg = np.searchsorted(self.timepts, t, side="right") - 1
            inside = (seg >= 0) & (seg < c.shape[0] - 1)
            out = np.zeros((t.size, n, r))
            out[inside] = slopes[seg[inside]]
            return out
        tm = ca.MX.sym("t")
        dfun = ca.Function("dL", [tm], [ca.jacobian(self._expr_fn(tm), tm)])
        values = pointwise.evaluate(dfun, t.size, t)[0]  # (n r) x len, column-major per time
        return values.T.reshape(t.size, r, n).transpose(0, 2, 1)

    def __call__(self, t: float) -> np.ndarray:
        return self.evaluate([t])[0]

    def norm_sup(self, timepts, norm=2) -> float:
        """sup over the given times of ||L(t)|| (``norm`` 2, 1 or inf)."""

        return float(matrix_norms(self.evaluate(timepts), parse_norm(norm)).max())

    # --- persistence ------------------------------------------------------------------------------
    def to_dict(self, problem=None) -> dict:
        """The JSON form; with ``problem`` its fingerprint is recorded, else the gain's own (if any)."""
        stamp = self.fingerprint if problem is None else fingerprint(problem)
        return {"structure": self.structure, "horizon": self.horizon, "shape": list(self.shape),
                "coefficients": self.coefficients.tolist(),
                "timepts": None if self.timepts is None else self.timepts.tolist(),
                "expression": self.expression, "info": self.info, "fingerprint": stamp}

    @classmethod
    def from_dict(cls, data: dict) -> Gain:
        if not isinstance(data, dict):
            raise SymilcValueError("gain file", f"holds a JSON {type(data).__name__}, not an object",
                                   "write gain files with Gain.save or `symilc synthesize -o`")
        try:
            return cls(data["structure"], data["coefficients"], data["horizon"], data.get("timepts"),
                       data.get("expression"), data.get("info"), data.get("fingerprint"))
        except KeyError as exc:
            raise SymilcValueError("gain file", f"lacks the key {exc.args[0]!r}",
                                   "write gain files with Gain.save or `symilc synthesize -o`") from exc

    def save(self, path, problem=None) -> Path:
        """The gain as JSON (``Gain.load`` reads it back), written atomically, with ``problem``'s
        fingerprint when given (else the gain's own); the folder must exist."""
        path = output_file(path, "gain file", (".json",), "gain")
        return write_text(path, json.dumps(self.to_dict(problem), indent=1))

    @classmethod
    def load(cls, path, max_bytes: int = MAX_GAIN_BYTES) -> Gain:
        """A gain file (``save``): at most ``max_bytes`` long and nested at most ``files.MAX_JSON_DEPTH`` deep,
        both checked before it is parsed."""
        fix = "give a JSON file written by Gain.save"
        path = existing_file(path, "gain file", fix)
        return cls.from_dict(read_json(path, "gain file", fix, max_bytes))

    def __repr__(self) -> str:
        n, r = self.shape
        made = "" if not self.fingerprint else f", for {self.fingerprint.get('model')!r}"
        return f"Gain({self.structure}, {n}x{r}, K={self.coefficients.shape[0]}, T={self.horizon:g}{made})"


def _depth(value) -> int:
    """How deeply dicts and lists nest in ``value``, found without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, (dict, list, tuple)):
            deepest = max(deepest, level)
            if level <= MAX_INFO_DEPTH:
                stack.extend((v, level + 1) for v in (item.values() if isinstance(item, dict) else item))
    return deepest


def _digest(*parts) -> str:
    return hashlib.sha256("\n".join(str(p) for p in parts).encode()).hexdigest()[:16]


def fingerprint(problem) -> dict:
    """What a gain is designed for: the model's name, hashes of the plant (f, B, w, g, v, history,
    parameters with bounds) and of y_d, and the task's horizon T, sample time dT and delay bounds."""
    plant = problem.plant
    return {"model": problem.name,
            "plant": _digest(plant.n, plant.m, plant.r, plant.f, plant.B, plant.w, plant.g, plant.v, plant.history,
                             [(q.name, q.nominal, q.bounds) for q in plant.parameters]),
            "reference": _digest(problem.reference), "horizon": problem.horizon,
            "sample_time": problem.sample_time, "delay_bounds": list(problem.delay_bounds)}


def fingerprint_differences(gain: Gain, problem) -> list[str]:
    """What differs between the problem a gain was made for and ``problem`` (empty: same, or no fingerprint)."""
    made = gain.fingerprint
    if not made:
        return []
    here = fingerprint(problem)
    out = []
    for key, what in (("model", "model name"), ("plant", "plant (f, B, w, g, v, history or parameters)"),
                      ("reference", "reference y_d"), ("horizon", "horizon T"), ("sample_time", "sample time dT"),
                      ("delay_bounds", "delay bounds")):
        if key not in made:
            continue
        if key in ("plant", "reference"):
            if made[key] != here[key]:
                out.append(f"{what} differs")
        elif made[key] != here[key]:
            out.append(f"{what}: {made[key]!r} (gain) vs {here[key]!r} (here)")
    return out


def as_gain(value, problem, field: str = "gain", force: bool = False, remake: str | None = None) -> Gain:
    """Any accepted gain form as a ``Gain`` checked against the problem's n x r.

    Parameters
    ----------
    value : Gain, array_like, casadi.SX, callable, str, os.PathLike or None
        A Gain; a constant n x r array; an SX expression in ``problem.plant.t``; a function of t
        returning n x r (sampled at the problem's times); a gain JSON file (``Gain.save``); or None
        for the model's proposed gain.
    problem : Problem
        The problem whose n x r and horizon the gain must fit.
    field : str
        The name errors give the value (default "gain").
    force : bool
        Use a gain file whose fingerprint names another model or task (the differences are kept in
        ``gain.info["forced"]``); without it that is a SymilcValueError saying what differs.
    remake : str, optional
        How the caller makes a gain for this problem, for that error's fix (the CLI: its exact
        ``symilc synthesize ...`` line); default: ``symilc.synthesize``.

    Returns
    -------
    Gain
        The gain L(t) on [0, T]; a SymilcValueError / SymilcTypeError naming ``field`` otherwise.
    """
    n, r = problem.plant.n, problem.plant.r
    if value is None:
        if problem.gain is None:
            raise SymilcValueError(field, f"none given and model {problem.name!r} proposes none",
                                   "pass a gain (e.g. from symilc.synthesize) or --gain FILE")
        value = problem.gain
    if isinstance(value, (str, Path)):
        path, value = value, Gain.load(value)
        differs = fingerprint_differences(value, problem)
        if differs and not force:
            raise SymilcValueError(field, f"{str(path)!r} was made for {value.fingerprint.get('model')!r}, not this "
                                   f"model and task ({'; '.join(differs)})",
                                   f"synthesize a gain for {problem.name!r} ({remake or 'symilc.synthesize(problem)'}), "
                                   "or pass --force (force=True) to use it anyway")
        if differs:
            value.info["forced"] = differs
    if isinstance(value, ca.SX):
        gain = Gain.from_expression(value, problem.plant.t, problem.horizon)
    elif isinstance(value, Gain):
        gain = value
    elif callable(value):
        gain = Gain("samples", np.stack([np.asarray(value(t), dtype=float).reshape(n, r) for t in problem.timepts]),
                    problem.horizon, timepts=problem.timepts)
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise SymilcTypeError(field, f"is a {type(value).__name__}",
                                  "give an n x r array, a Gain, a CasADi expression in t or a file") from exc
        if arr.ndim == 1 and arr.size == n * r:
            arr = arr.reshape(n, r)
        gain = Gain.constant(arr, problem.horizon) if arr.ndim == 2 else Gain(
            "samples", arr, problem.horizon, timepts=problem.timepts)
    return check_fits(gain, problem, field)


def check_fits(gain: Gain, problem, field: str = "gain") -> Gain:
    """``gain`` itself, checked to fit ``problem``: n x r, and a "pwc" or "poly" gain designed on its horizon (the
    check ``as_gain`` ends with; a SymilcValueError naming ``field`` otherwise)."""
    n, r = problem.plant.n, problem.plant.r
    if gain.shape != (n, r):
        raise SymilcValueError(field, f"L is {gain.shape[0]} x {gain.shape[1]}",
                               f"L must be n x r = {n} x {r} for model {problem.name!r}")
    if gain.structure in ("pwc", "poly") and not np.isclose(gain.horizon, problem.horizon, rtol=1e-12):
        raise SymilcValueError(field, f"L(t) was designed on [0, {gain.horizon:g}], the task runs on "
                               f"[0, {problem.horizon:g}]", "synthesize the gain for this problem's horizon")
    return gain


def typed_gain(value, problem, field: str = "gain") -> Gain:
    """The gain argument of a function below the edge: a ``Gain`` (coerced once where verify, learn or the report
    received it) is only checked to fit (``check_fits``); anything else is coerced by ``as_gain`` (a direct call
    is its own edge)."""
    return check_fits(value, problem, field) if isinstance(value, Gain) else as_gain(value, problem, field)
