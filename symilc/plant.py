"""The symbolic delay plant (1).

    x'(t) = f(x(t), x(t - tau), t, p) + B(x(t), t, p) u(t) + w(x(t), t, p)
    y(t)  = g(x(t), t, p) + v(t, p)

The input matrix B may depend on the state x(t) (input-affine plants such as M(q)^-1 in mechanics), not on
x(t - tau): condition (7) takes B at x_d(t + tau_j), where a delayed state would be x_d(t + tau_j - tau)
with the unknown true tau.

Known inputs r (a reference into a feedback loop, a feed-forward, a measured disturbance: ``known_input``)
are signals no law may change. They enter affinely through constant matrices, x' = ... + E r, y = ... + F r;
their samples r_i belong to the task (``Problem(known_inputs=...)``). Between samples each known input is
either held (``hold="zoh"``: r(t) = r_i on [t_i, t_{i+1}), a staircase) or continuous (``hold="foh"``, the
first-order hold: r(t) = r_i + (t - t_i) / dT (r_{i+1} - r_i), the straight line between samples); a
discrete-time plant has no inter-sample time and takes held known inputs only.

``x``, ``x_tau`` (x(t - tau)), ``u``, ``t`` and the uncertain parameters ``p`` are CasADi SX
symbols owned by the plant; the user builds f, B, g, w, v from them.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from symilc import pointwise
from symilc.errors import SymilcTypeError, SymilcValueError
from symilc.frozen import Expression, Frozen

KNOWN_HOLDS = ("zoh", "foh")   # a known input between samples: held, or the first-order hold (linear in t)


@dataclass(frozen=True)
class KnownInput:
    """A known input (``Plant.known_input``): its name, SX symbol, number of channels and hold between samples
    (``KNOWN_HOLDS``: "zoh" held, "foh" the straight line from r_i to r_{i+1})."""

    name: str
    symbol: ca.SX
    size: int
    hold: str


@dataclass(frozen=True)
class Parameter:
    """An uncertain plant parameter: its symbol, nominal value and bounds (lower, upper)."""

    name: str
    symbol: ca.SX
    nominal: float
    bounds: tuple[float, float]


def as_sx(expr, field: str) -> ca.SX:
    """``expr`` as a dense SX column or matrix; numbers and nested lists are accepted."""
    if isinstance(expr, ca.SX):
        return expr
    if isinstance(expr, (ca.MX,)):
        raise SymilcTypeError(field, "is a CasADi MX expression", "build it from the plant's SX symbols")
    try:
        return ca.SX(ca.DM(np.atleast_1d(np.asarray(expr, dtype=float)).tolist()))
    except (TypeError, ValueError, NotImplementedError) as exc:
        raise SymilcTypeError(
            field, f"cannot be read as a CasADi expression ({type(expr).__name__})",
            "pass a casadi.SX expression or numbers") from exc


def _check_name(name) -> None:
    if not isinstance(name, str) or not name:
        raise SymilcValueError("name", f"is {name!r}", "give the plant a non-empty name")


def free_symbols(expr: ca.SX) -> set[str]:
    """Names of the SX symbols an expression depends on."""
    return {s.name() for s in ca.symvar(expr)}


class Plant(Frozen):
    """A nonlinear plant with one uncertain state delay, declared symbolically.

    ``Plant(states=n, inputs=m, outputs=r)``, then ``set_dynamics(f, B, w)`` and
    ``set_output(g, v)``; optional ``parameter(...)``, ``set_state_bound(...)``, ``set_history(...)``.
    The attributes are read-only (only these methods set them), and the plant is frozen -- the
    methods refuse too -- once a Problem is built on it or its compiled ``functions()`` are asked
    for, so a Problem and its compiled trial always describe the plant as it is.

    Parameters
    ----------
    states, inputs, outputs : int
        The dimensions n of x, m of u and r of y (each >= 1).
    name : str
        The plant's name (in reports, fingerprints and messages).
    discrete : bool
        A discrete-time plant x_{i+1} = f(x_i, x_{i-d}, t_i) + B(x_i, t_i) u_i + w(x_i, t_i), y_i = g(x_i, t_i) +
        v(t_i) on the problem's sample grid, with an integer delay d = tau / dT (``plant.x_tau`` stands for
        x_{i-d}; the delay bounds are whole samples). Default False: continuous time.
    """

    x = Expression()
    x_tau = Expression()
    u = Expression()
    t = Expression()
    f = Expression()
    B = Expression()
    w = Expression()
    g = Expression()
    v = Expression()
    history = Expression()
    _DECLARED = ("name", "f", "B", "w", "g", "v", "state_bound", "history")
    _fix = "declare the plant through set_dynamics, set_output, parameter, set_state_bound, set_history"

    def __init__(self, states: int, inputs: int, outputs: int, name: str = "plant", discrete: bool = False):
        for field, value in (("states", states), ("inputs", inputs), ("outputs", outputs)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise SymilcValueError(field, f"is {value!r}", "give a positive integer dimension")
        _check_name(name)
        n, m, r = int(states), int(inputs), int(outputs)
        self._set(n=n, m=m, r=r, name=name, x=ca.SX.sym("x", n), x_tau=ca.SX.sym("x_tau", n), u=ca.SX.sym("u", m),
                  t=ca.SX.sym("t"), parameters=(), f=None, B=None, w=ca.SX.zeros(n, 1), g=None,
                  v=ca.SX.zeros(r, 1), state_bound=None, history=None, frozen=False, _functions=None,
                  known_inputs=(), E=np.zeros((n, 0)), F=np.zeros((r, 0)), _declared={}, discrete=bool(discrete))

    def replace(self, **changes) -> Plant:
        """A new (open) plant with the same symbols and parameters and the given declarations changed.

        Parameters
        ----------
        **changes
            Any of name, f, B, w, g, v (as for ``set_dynamics`` / ``set_output``), state_bound, history;
            None for w, v, state_bound or history removes it. The rest is kept from this plant.

        Returns
        -------
        Plant
            The changed plant, validated like the setters; this plant is unchanged.
        """
        unknown = sorted(set(changes) - set(self._DECLARED))
        if unknown:
            raise SymilcTypeError("replace", f"got unknown field(s) {unknown}", f"change only {', '.join(self._DECLARED)}")
        values = {name: getattr(self, name) for name in self._DECLARED} | self._declared | changes
        _check_name(values["name"])
        new = object.__new__(Plant)
        new._set(**self.__dict__)
        new._set(name=values["name"], frozen=False, _functions=None, state_bound=None, history=None, _declared={})
        if values["f"] is not None:
            new.set_dynamics(values["f"], values["B"], values["w"])
        if values["g"] is not None:
            new.set_output(values["g"], values["v"])
        if values["state_bound"] is not None:
            new.set_state_bound(values["state_bound"])
        if values["history"] is not None:
            new.set_history(values["history"])
        return new

    @classmethod
    def from_control(cls, system, *, known=(), known_hold="zoh", delay_matrix=None, parameters=None,
                     name: str | None = None) -> Plant:
        """A plant from a python-control StateSpace, TransferFunction or NonlinearIOSystem (``symilc.bridge``;
        the optional extra ``symilc[control]``): ``known`` names the inputs that are known signals, ``known_hold``
        their hold ("zoh" or "foh", for all or {label: hold}), ``delay_matrix`` is A_d of A_d x(t - tau),
        ``parameters`` {name: (system at a second point, nominal, bounds)}."""
        from symilc.bridge import from_control

        return from_control(cls, system, known=known, known_hold=known_hold, delay_matrix=delay_matrix,
                            parameters=parameters, name=name)

    @property
    def state_dependent_B(self) -> bool:
        """True when the input matrix B depends on the state x (not on t and the parameters alone)."""
        return self._B is not None and bool(ca.depends_on(self._B, self.x))

    @property
    def is_linear(self) -> bool:
        """True when f is affine in (x, x_tau), B does not depend on x and g is affine in x (t and p may enter
        anywhere): the trial is then affine in (u, x(0)), so its linearization is the same at every point."""
        if self._f is None or self._g is None:
            return False
        states = ca.vertcat(self.x, self.x_tau)
        return not (ca.depends_on(ca.jacobian(self._f, states), states) or self.state_dependent_B
                    or ca.depends_on(ca.jacobian(self._g, self.x), self.x)
                    or ca.depends_on(ca.jacobian(self._w, self.x), self.x))

    @property
    def x_delayed(self) -> ca.SX:
        """Deprecated alias of ``x_tau`` (x(t - tau)), the name before 0.2.0; removed in 0.4.0."""
        warnings.warn("Plant.x_delayed is deprecated since symilc 0.2.0 and will be removed in 0.4.0; "
                      "use plant.x_tau (the same symbol, x(t - tau))", DeprecationWarning, stacklevel=2)
        return self.x_tau

    @property
    def p(self) -> ca.SX:
        """The column of all parameter symbols (empty when there are none)."""
        return ca.vertcat(*[q.symbol for q in self.parameters]) if self.parameters else ca.SX(0, 1)

    @property
    def nominal_params(self) -> np.ndarray:
        return np.array([q.nominal for q in self.parameters], dtype=float)

    @property
    def param_bounds(self) -> np.ndarray:
        """(n_p, 2) array of lower and upper parameter bounds."""
        return np.array([q.bounds for q in self.parameters], dtype=float).reshape(-1, 2)

    def _name_use(self, name: str) -> str | None:
        """What already carries ``name`` ("a parameter's name", "a known input's name", a plant symbol), or None.

        Parameters and known inputs share one namespace: both are symbols of f, B, g, w, v and names in files."""
        if name in {q.name for q in self.parameters}:
            return "a parameter's name"
        if name in {k.name for k in self.known_inputs}:
            return "a known input's name"
        if name in ("x", "x_tau", "u", "t"):
            return f"the plant's symbol plant.{name}"
        return None

    def parameter(self, name: str, nominal: float, bounds: tuple[float, float] | None = None) -> ca.SX:
        """Declare an uncertain parameter; returns its SX symbol for use in f, B, g, w, v."""
        self._require_open("parameter")
        if not isinstance(name, str) or not name.isidentifier():
            raise SymilcValueError("parameter name", f"{name!r} is not an identifier", "use a name like 'a' or 'k_1'")
        taken = self._name_use(name)
        if taken is not None:
            raise SymilcValueError("parameter name", f"{name!r} is already used, as {taken}",
                                   "give the parameter a name of its own, like 'a' or 'k_1'")
        try:
            nominal = float(nominal)
            lo, hi = (nominal, nominal) if bounds is None else (float(bounds[0]), float(bounds[1]))
        except (TypeError, ValueError, IndexError) as exc:
            raise SymilcTypeError(f"parameter {name!r}", f"nominal {nominal!r} or bounds {bounds!r} are not numbers",
                                  "give a number nominal= and bounds=(lower, upper)") from exc
        if not np.isfinite(nominal):
            raise SymilcValueError(f"parameter {name!r} nominal", f"is {nominal}", "give a finite nominal value")
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= nominal <= hi):
            raise SymilcValueError(f"parameter {name!r} bounds", f"({lo}, {hi}) do not hold nominal {nominal}",
                                   "give finite bounds with lower <= nominal <= upper")
        symbol = ca.SX.sym(name)
        self._set(parameters=(*self.parameters, Parameter(name, symbol, nominal, (lo, hi))))
        return symbol

    def known_input(self, name: str, size: int = 1, hold: str = "zoh") -> ca.SX:
        """Declare a known input: a signal of ``size`` channels that no law changes; returns its SX symbol.

        It may enter f and g affinely with constant coefficients (x' = ... + E r, y = ... + F r); its samples are
        the task's (``Problem(known_inputs={name: ...})``). Declare it before ``set_dynamics`` and ``set_output``.

        Parameters
        ----------
        name : str
            An identifier of its own (not a parameter's name, not u1 or y1, the trial files' columns).
        size : int
            Its number of channels.
        hold : str
            How it runs between the samples r_i at t_i = i dT: "zoh" (default) held, r(t) = r_i; "foh" the
            first-order hold, r(t) = r_i + (t - t_i) / dT (r_{i+1} - r_i), the continuous signal through the
            samples (a reference into a feedback loop). A discrete-time plant takes "zoh" only.
        """
        self._require_open("known_input")
        taken = self._name_use(name) if isinstance(name, str) else None
        if taken is not None:
            raise SymilcValueError("known input name", f"{name!r} is already used, as {taken}",
                                   "give the known input a name of its own, like 'r' or 'd_load'")
        if not isinstance(name, str) or not name.isidentifier() or re.fullmatch(r"[uy]\d+", name):
            raise SymilcValueError("known input name", f"{name!r} is not a new identifier",
                                   "give each known input its own name, like 'r' or 'd_load'")
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise SymilcValueError(f"known input {name!r} size", f"is {size!r}", "give a positive number of channels")
        if not isinstance(hold, str) or hold not in KNOWN_HOLDS:
            raise SymilcValueError(f"known input {name!r} hold", f"is {hold!r}",
                                   "use 'zoh' (held between samples) or 'foh' (the straight line between samples)")
        if hold == "foh" and self.discrete:
            raise SymilcValueError(f"known input {name!r} hold", "is 'foh' on a discrete-time plant",
                                   "use hold='zoh': the recursion x_{i+1} = f(x_i, ...) has no time between samples")
        if self._f is not None or self._g is not None:
            raise SymilcValueError("plant.known_input", "comes after set_dynamics or set_output",
                                   "declare the known inputs first, then use their symbols in f and g")
        symbol = ca.SX.sym(name, int(size))
        self._set(known_inputs=(*self.known_inputs, KnownInput(name, symbol, int(size), hold)),
                  E=np.zeros((self.n, self.known_count + int(size))), F=np.zeros((self.r, self.known_count + int(size))))
        return symbol

    @property
    def known_count(self) -> int:
        """The number of known-input channels (all known inputs stacked in declaration order)."""
        return sum(k.size for k in self.known_inputs)

    @property
    def known_holds(self) -> tuple[str, ...]:
        """The hold of every known-input channel, in ``known_symbols``' order ("zoh" or "foh")."""
        return tuple(k.hold for k in self.known_inputs for _ in range(k.size))

    @property
    def known_symbols(self) -> ca.SX:
        return ca.vertcat(*[k.symbol for k in self.known_inputs]) if self.known_inputs else ca.SX(0, 1)

    def _split_known(self, expr: ca.SX, field: str) -> tuple[ca.SX, np.ndarray]:
        """``expr`` = rest + M r with M constant: (rest, M); a SymilcValueError when r enters otherwise."""
        r = self.known_symbols
        rows = expr.shape[0]
        if not self.known_inputs or not ca.depends_on(expr, r):
            return expr, np.zeros((rows, self.known_count))
        M = ca.jacobian(expr, r)
        if ca.depends_on(M, ca.vertcat(r, self.x, self.x_tau, self.t, self.p)):
            raise SymilcValueError(field, "uses a known input other than as a constant times it",
                                   "let the known inputs enter f and g as E r and F r with constant E, F")
        rest = ca.substitute(expr, r, ca.SX.zeros(r.shape))
        return ca.simplify(rest), np.asarray(ca.evalf(M), dtype=float).reshape(rows, self.known_count)

    def check_expression(self, expr, field: str, shape: tuple[int, int], allowed: dict[str, ca.SX]) -> ca.SX:
        """``expr`` as a dense SX of ``shape`` in the ``allowed`` symbols and the declared parameters.

        Parameters
        ----------
        expr : casadi.SX or numbers
            The expression (a 1 x k row is taken as the k x 1 column it stands for).
        field : str
            Its name in the SymilcError raised when the type, shape or symbols are wrong.
        shape : (int, int)
            The shape it must have.
        allowed : dict
            {name in messages: symbol}, e.g. {"plant.t": plant.t}.

        Returns
        -------
        casadi.SX
            The checked, densified expression.
        """
        expr = as_sx(expr, field)
        if expr.shape != shape:
            if shape[1] == 1 and expr.shape == (1, shape[0]):
                expr = expr.T
            else:
                raise SymilcValueError(field, f"has shape {expr.shape}", f"it must be {shape[0]} x {shape[1]}")
        allowed_names = set().union(*(free_symbols(s) for s in allowed.values())) | {
            q.name for q in self.parameters}
        extra = free_symbols(expr) - allowed_names
        if extra:
            raise SymilcValueError(
                field, f"depends on {sorted(extra)}",
                f"it may use only {', '.join(allowed)} and the declared parameters")
        return ca.densify(expr)

    def set_dynamics(self, f, B, w=None) -> None:
        """x' = f(x, x(t - tau), t) + B(x, t) u + w(x, t); f is n x 1, B n x m, w n x 1 (optional).

        B may use plant.x and plant.t (not plant.x_tau: condition (7) evaluates B along x_d at t + tau_j).
        """
        self._require_open("set_dynamics")
        sym = {"plant.x": self.x, "plant.x_tau": self.x_tau, "plant.t": self.t, "the known inputs": self.known_symbols}
        if isinstance(B, ca.SX) and ca.depends_on(B, self.x_tau):
            raise SymilcValueError("B", "depends on plant.x_tau",
                                   "B may use plant.x and plant.t; move the delayed-state terms into f")
        declared = self.check_expression(f, "f", (self.n, 1), sym)
        f, E = self._split_known(declared, "f")
        self._set(_declared={**self._declared, "f": declared}, E=E)
        self._set(f=f,
                  B=self.check_expression(B, "B", (self.n, self.m), {"plant.x": self.x, "plant.t": self.t}),
                  w=(ca.SX.zeros(self.n, 1) if w is None
                     else self.check_expression(w, "w", (self.n, 1), {"plant.x": self.x, "plant.t": self.t})))

    def set_output(self, g, v=None) -> None:
        """y = g(x, t) + v(t); g is r x 1, v r x 1 (optional, may not depend on x)."""
        self._require_open("set_output")
        declared = self.check_expression(g, "g", (self.r, 1), {"plant.x": self.x, "plant.t": self.t,
                                                               "the known inputs": self.known_symbols})
        g, F = self._split_known(declared, "g")
        self._set(_declared={**self._declared, "g": declared}, F=F)
        self._set(g=g,
                  v=(ca.SX.zeros(self.r, 1) if v is None
                     else self.check_expression(v, "v", (self.r, 1), {"plant.t": self.t})))

    def set_state_bound(self, bound) -> None:
        """A trial whose |x_i| exceeds bound_i (a scalar or one per state) counts as divergent."""
        self._require_open("set_state_bound")
        try:
            b = np.broadcast_to(np.asarray(bound, dtype=float), (self.n,)).copy() if np.ndim(bound) == 0 \
                else np.asarray(bound, dtype=float)
        except (TypeError, ValueError) as exc:
            raise SymilcTypeError("state bound", f"is {bound!r}", f"give one positive number or {self.n} numbers") from exc
        if b.shape != (self.n,) or not np.all(b > 0):
            raise SymilcValueError("state bound", f"is {bound!r}",
                                   f"give one positive number or {self.n} positive numbers")
        self._set(state_bound=b)

    def set_history(self, history) -> None:
        """x(t) for t < 0 as an n x 1 expression in plant.t (default: the constant x(0))."""
        self._require_open("set_history")
        self._set(history=self.check_expression(history, "history", (self.n, 1), {"plant.t": self.t}))

    def require_complete(self) -> None:
        if self._f is None or self._B is None:
            raise SymilcValueError("plant", f"{self.name!r} has no dynamics", "call plant.set_dynamics(f=..., B=...)")
        if self._g is None:
            raise SymilcValueError("plant", f"{self.name!r} has no output", "call plant.set_output(g=...)")

    def freeze(self) -> None:
        """Complete the declaration: from now on every method that would change the plant refuses."""
        self.require_complete()
        self._set(frozen=True)

    def _require_open(self, method: str) -> None:
        if self.frozen:
            raise SymilcValueError(f"plant.{method}", f"{self.name!r} is frozen: a Problem or its compiled functions "
                                   "use it", "use plant.replace(...) for a changed copy")

    # compiled functions, all in the (t, x, ..., p) order
    def functions(self) -> PlantFunctions:
        """The plant's compiled CasADi Functions (built once; the plant is frozen from then on)."""
        self.freeze()
        if self._functions is None:
            self._set(_functions=PlantFunctions(self))
        return self._functions


class PlantFunctions:
    """CasADi Functions of a complete plant: f, B, w, g, v and the Jacobians the checks need."""

    def __init__(self, plant: Plant):
        x, xt, t, p = plant.x, plant.x_tau, plant.t, plant.p
        gx = ca.jacobian(plant.g, x)
        self.f = ca.Function("f", [t, x, xt, p], [plant.f], ["t", "x", "x_tau", "p"], ["f"])
        self.B = ca.Function("B", [t, x, p], [plant.B], ["t", "x", "p"], ["B"])
        self.w = ca.Function("w", [t, x, p], [plant.w], ["t", "x", "p"], ["w"])
        self.g = ca.Function("g", [t, x, p], [plant.g], ["t", "x", "p"], ["g"])
        self.v = ca.Function("v", [t, p], [plant.v], ["t", "p"], ["v"])
        self.g_x = ca.Function("g_x", [t, x, p], [gx], ["t", "x", "p"], ["g_x"])
        self.g_t = ca.Function("g_t", [t, x, p], [ca.jacobian(plant.g, t)], ["t", "x", "p"], ["g_t"])
        self.f_x = ca.Function("f_x", [t, x, xt, p], [ca.jacobian(plant.f, x)], ["t", "x", "x_tau", "p"], ["f_x"])
        self.f_xtau = ca.Function("f_xtau", [t, x, xt, p], [ca.jacobian(plant.f, xt)],
                                  ["t", "x", "x_tau", "p"], ["f_xtau"])
        self.v_t = ca.Function("v_t", [t, p], [ca.jacobian(plant.v, t)], ["t", "p"], ["v_t"])

    def input_matrices(self, timepts, states, params) -> np.ndarray:
        """B(x(t_k), t_k; p) at every time, shape (K, n, m); ``states`` (K, n) is ignored where B does not use x."""
        timepts = np.asarray(timepts, dtype=float).reshape(-1)
        K = timepts.size
        n = self.f.size1_out(0)
        states = np.broadcast_to(np.asarray(states, dtype=float), (K, n))
        vals = pointwise.evaluate(self.B, K, timepts, states.T, np.asarray(params, dtype=float))[0]
        return vals.reshape(n, K, -1).transpose(1, 0, 2)
