"""python-control systems as symilc plants (the optional extra ``symilc[control]``).

``Plant.from_control(system, ...)`` takes a continuous-time ``control.StateSpace``, a
``control.TransferFunction`` (converted by ``control.ss``) or a ``control.NonlinearIOSystem`` and returns an
open ``Plant``:

    x' = A x + A_d x(t - tau) + B u + E r,   y = C x + F r          (linear systems)
    x' = updfcn(t, x, [u; r], params) + A_d x(t - tau),   y = outfcn(t, x, [u; r], params)   (nonlinear)

The inputs named in ``known`` become known inputs r (``Plant.known_input``: never learned; held between samples,
or with ``known_hold="foh"`` the straight line between samples), the others the learned input u. The state
delay is not part of a python-control system; it is given separately as the matrix ``delay_matrix`` = A_d.
Uncertain parameters of a linear system are given as systems at a second point:
``parameters={"a": (system_a, nominal, (lower, upper))}`` makes every matrix M(a) = M + a (M_a - M), exact for
families that are affine in the parameter (a gain, a stiffness, 1 / inertia) when ``system_a`` has the same
states as ``system``.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np

from symilc.errors import SymilcTypeError, SymilcValueError


def _control():
    try:
        import control
    except ImportError as exc:   # the optional extra is missing
        raise SymilcTypeError("system", "needs the python-control package",
                              "install the extra: pip install 'symilc[control]'") from exc
    return control


def _indices(system, known) -> list[int]:
    """The input channels named (labels) or numbered in ``known``."""
    labels = list(system.input_labels)
    out = []
    for item in known or ():
        if isinstance(item, str):
            if item not in labels:
                raise SymilcValueError("known", f"names {item!r}, not an input of the system ({labels})",
                                       "name known inputs by the system's input labels or their indices")
            out.append(labels.index(item))
        elif isinstance(item, (int, np.integer)) and not isinstance(item, bool) and 0 <= item < len(labels):
            out.append(int(item))
        else:
            raise SymilcValueError("known", f"has {item!r}", f"give input labels or indices 0..{len(labels) - 1}")
    if len(set(out)) != len(out) or len(out) >= len(labels):
        raise SymilcValueError("known", f"is {known!r}", "name each known input once and leave at least one input u")
    return out


def _holds(system, idx: list[int], known_hold) -> list[str]:
    """The hold of every known input (in the order of ``idx``): ``known_hold`` one hold for all, or {label or
    index: hold} for some (the others "zoh"); each hold is checked by ``Plant.known_input``."""
    if isinstance(known_hold, str):
        return [known_hold] * len(idx)
    if not isinstance(known_hold, dict):
        raise SymilcTypeError("known_hold", f"is a {type(known_hold).__name__}",
                              "give 'zoh' or 'foh' for every known input, or {input label: 'zoh' or 'foh'}")
    labels, holds = list(system.input_labels), ["zoh"] * len(idx)
    for key, hold in known_hold.items():
        where = labels.index(key) if isinstance(key, str) and key in labels else \
            int(key) if isinstance(key, (int, np.integer)) and not isinstance(key, bool) else None
        if where not in idx:
            raise SymilcValueError("known_hold", f"names {key!r}, which is not one of the known inputs",
                                   "give the hold of the inputs named in known= only (by label or index)")
        holds[idx.index(where)] = hold
    return holds


def _matrices(control, system):
    if isinstance(system, control.TransferFunction):
        system = control.ss(system)
    return system, [np.atleast_2d(np.asarray(getattr(system, k), dtype=float)) for k in "ABCD"]


def _known_names(system, idx: list[int]) -> list[str]:
    names = []
    for i in idx:
        label = str(system.input_labels[i])
        name = "".join(c if c.isalnum() or c == "_" else "_" for c in label)
        names.append(name if name.isidentifier() and name not in ("x", "x_tau", "u", "t") else f"r_{i}")
    return names


def from_control(plant_class, system, *, known=(), known_hold="zoh", delay_matrix=None, parameters=None,
                 name: str | None = None):
    """A symilc Plant from a continuous-time python-control system (see the module doc); ``Plant.from_control``
    calls it with ``plant_class`` = symilc.Plant (this module sits below the plant in the import graph).

    Parameters
    ----------
    system : control.StateSpace, control.TransferFunction or control.NonlinearIOSystem
        Continuous time (dt = 0); its outputs are the plant's outputs.
    known : sequence of str or int
        The inputs that are known signals (labels or indices): each becomes a known input of one channel,
        named after its label. The remaining inputs are u, in their order.
    known_hold : str or dict
        How the known inputs run between samples (``Plant.known_input``): "zoh" (default) held, "foh" the
        first-order hold (the straight line between samples, a continuous reference); one hold for all, or
        {label or index: hold} for some of them (the others held).
    delay_matrix : array_like, optional
        A_d (n x n) of the state-delay term A_d x(t - tau) (default none).
    parameters : dict, optional
        Linear systems only: {name: (system at a second point, nominal, (lower, upper))}.
    name : str, optional
        The plant's name (default the system's).

    Returns
    -------
    Plant
        Open: add a state bound or history before building a Problem; give the known inputs' samples in
        ``Problem(known_inputs={name: ...})``.
    """
    control = _control()
    if not isinstance(system, (control.StateSpace, control.TransferFunction, control.NonlinearIOSystem)):
        raise SymilcTypeError("system", f"is a {type(system).__name__}",
                              "give a control.StateSpace, TransferFunction or NonlinearIOSystem")
    if not control.isctime(system, strict=True):
        raise SymilcValueError("system", f"is discrete-time (dt = {system.dt})",
                               "give the continuous-time system (symilc samples it with a held input)")
    linear = isinstance(system, (control.StateSpace, control.TransferFunction))
    if linear:
        system, (A, B, C, D) = _matrices(control, system)
    n, outputs = system.nstates, system.noutputs
    idx = _indices(system, known)
    u_idx = [i for i in range(system.ninputs) if i not in idx]
    plant = plant_class(states=n, inputs=len(u_idx), outputs=outputs, name=name or str(system.name))
    r = [plant.known_input(k, hold=hold)
         for k, hold in zip(_known_names(system, idx), _holds(system, idx, known_hold), strict=True)]
    x, x_tau, u = plant.x, plant.x_tau, plant.u
    inputs = [None] * system.ninputs
    for j, i in enumerate(u_idx):
        inputs[i] = u[j]
    for j, i in enumerate(idx):
        inputs[i] = r[j]
    v_in = ca.vertcat(*inputs)
    delayed = 0 if delay_matrix is None else _delay(delay_matrix, n) @ x_tau
    if linear:
        mats = {k: ca.DM(M) for k, M in zip("ABCD", (A, B, C, D), strict=True)}
        for pname, spec in (parameters or {}).items():
            mats = _vary(plant, control, mats, pname, spec, (A, B, C, D))
        if float(np.max(np.abs(D[:, u_idx]), initial=0.0)) > 0 or ca.depends_on(mats["D"][:, u_idx], plant.p):
            raise SymilcValueError("system", "has a direct feedthrough D from u to y",
                                   "symilc's outputs are y = g(x) + F r: give a strictly proper path from u")
        f = mats["A"] @ x + delayed + mats["B"][:, idx] @ ca.vertcat(*r) if idx else mats["A"] @ x + delayed
        plant.set_dynamics(f=f, B=mats["B"][:, u_idx])
        plant.set_output(g=mats["C"] @ x + (mats["D"][:, idx] @ ca.vertcat(*r) if idx else 0))
        return plant
    if parameters:
        raise SymilcValueError("parameters", "are given for a NonlinearIOSystem",
                               "declare parameters on the returned plant's expressions instead, or pass a linear system")
    with warnings.catch_warnings():   # CasADi's notice on numpy functions of SX values
        warnings.simplefilter("ignore", FutureWarning)
        try:
            rhs = ca.vertcat(system.updfcn(plant.t, x, v_in, system.params))
            out = ca.vertcat(system.outfcn(plant.t, x, v_in, system.params))
        except Exception as exc:   # the user's callables may raise anything on symbolic values
            raise SymilcValueError("system", f"its updfcn/outfcn cannot take CasADi symbols ({type(exc).__name__}: "
                                   f"{exc})", "write them with numpy or casadi functions of x, u") from exc
    B = ca.jacobian(rhs, u)
    if ca.depends_on(B, u) or ca.depends_on(ca.jacobian(out, u), ca.vertcat(x, u)) or ca.depends_on(out, u):
        raise SymilcValueError("system", "is not input-affine in u, or its output depends on u",
                               "symilc takes x' = f(x, t) + B(x, t) u and y = g(x, t)")
    f = ca.substitute(rhs, u, ca.SX.zeros(u.shape)) + delayed
    plant.set_dynamics(f=f, B=B)
    plant.set_output(g=out)
    return plant


def _delay(matrix, n: int) -> ca.DM:
    A_d = np.atleast_2d(np.asarray(matrix, dtype=float))
    if A_d.shape != (n, n) or not np.all(np.isfinite(A_d)):
        raise SymilcValueError("delay_matrix", f"has shape {A_d.shape} or non-finite entries",
                               f"give the {n} x {n} matrix A_d of A_d x(t - tau)")
    return ca.DM(A_d)


def _vary(plant, control, mats, pname, spec, base):
    """``mats`` with every matrix M + p (M_p - M), p a new parameter of ``plant``."""
    try:
        other, nominal, bounds = spec
    except (TypeError, ValueError) as exc:
        raise SymilcTypeError(f"parameters[{pname!r}]", f"is {spec!r}",
                              "give (system at a second point, nominal, (lower, upper))") from exc
    if not isinstance(other, (control.StateSpace, control.TransferFunction)):
        raise SymilcTypeError(f"parameters[{pname!r}]", f"holds a {type(other).__name__}",
                              "give a StateSpace with the same states as the system")
    _, second = _matrices(control, other)
    if any(a.shape != b.shape for a, b in zip(second, base, strict=True)):
        raise SymilcValueError(f"parameters[{pname!r}]", "has matrices of other shapes",
                               "give the same system (same states, inputs, outputs) at a second parameter point")
    p = plant.parameter(pname, nominal, bounds)
    return {k: mats[k] + p * ca.DM(M1 - M0) for k, M1, M0 in zip("ABCD", second, base, strict=True)}
