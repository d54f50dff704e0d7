"""Trial by trial on a real machine: measured y_k (and x_k(0)) in, u_{k+1} and x_{k+1}(0) out.

A trial file holds one trial on the problem's sample grid t_i = i dT, i = 0..N:
  CSV: a header ``t,u1..um,y1..yr`` and N+1 rows; the initial state in a first comment line
       ``# x0: 1.0, 0.0``. The y columns of a trial still to be run are left empty.
  NPZ: arrays ``t`` (N+1,), ``u`` (N+1, m), ``y`` (N+1, r) (NaN when not yet measured), ``x0`` (n,).
A plant with known inputs (``Plant.known_input``) gets their samples in columns of their own, after u (CSV:
one column per channel, named after the known input, with the channel number when it has several; NPZ: the
array ``known`` (N+1, q)) and how each runs between samples (CSV: a second comment line
``# known hold: r=foh, d=zoh``; NPZ: the text array ``known_hold``, one entry per channel): "zoh" held, "foh"
the straight line from r_i to r_{i+1} (``Plant.known_input``). The machine applies them so; they are written
for it, never read back.
Workflow: ``write_trial("trial_1.csv", problem, problem.u0, x0=problem.x0)``; run the machine with u
and x(0) from the file; fill in y; ``next_trial(law, "trial_1.csv", "trial_2.csv")``; repeat.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from symilc.errors import SymilcTypeError, SymilcValueError, existing_file, output_file
from symilc.files import atomic_write, read_npz, read_text, write_npz, write_text
from symilc.law_protocol import capabilities
from symilc.problem import as_vector, check_problem
from symilc.results import short

SUFFIXES = (".csv", ".npz")


@dataclass
class Trial:
    """One trial's samples: ``t`` (N+1,), ``u`` (N+1, m), ``y`` (N+1, r) or None, ``x0`` (n,)."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray | None
    x0: np.ndarray

    def __repr__(self) -> str:
        y = "not measured" if self.y is None else f"y {self.y.shape[0]} x {self.y.shape[1]}"
        return f"Trial({self.t.size} samples on [0, {self.t[-1]:g}], u {self.u.shape[0]} x {self.u.shape[1]}, {y}, " \
               f"x0 = {np.round(self.x0, 6).tolist()})"


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise SymilcValueError("trial file", f"{str(path)!r} has the suffix {suffix!r}", "use a .csv or .npz file")
    return suffix


def _columns(arr: np.ndarray) -> np.ndarray:
    """Samples as rows: a scalar or 1-d array becomes one column, more axes are flattened per row."""
    return arr.reshape(-1, 1) if arr.ndim < 2 else arr.reshape(arr.shape[0], int(np.prod(arr.shape[1:])))


CSV_BYTES_PER_CELL = 64   # a trial CSV may hold this many bytes per cell (repr of a float needs 24)
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


def _number(cell: str) -> float:
    """A CSV cell as a float: decimal syntax only (no ``1_000``, no hex, no words but nan and inf)."""
    text = cell.strip()
    if not _NUMBER.fullmatch(text):
        raise ValueError(f"{short(text, 40)!r} is not a decimal number")
    return float(text)


def _check_trial(trial: Trial, problem, path: str, need_y: bool) -> Trial:
    plant, count = problem.plant, problem.N + 1
    where = f"in {path!r}" if path else ""
    fix = f"give N+1 = {count} samples, one per sample time t_i = i dT (dT = {problem.sample_time}, T = {problem.horizon})"
    for name, arr, width in (("t", trial.t.reshape(-1, 1), 1), ("u", trial.u, plant.m), ("y", trial.y, plant.r)):
        if arr is None:
            continue
        if arr.shape[0] != count:
            raise SymilcValueError(f"trial {name}", f"has {arr.shape[0]} samples {where}".strip(), fix)
        if arr.shape[1] != width:
            raise SymilcValueError(f"trial {name}", f"has {arr.shape[1]} columns {where}".strip(),
                                   f"give {width} column(s) for {name}")
    if not np.allclose(trial.t, problem.timepts, rtol=0, atol=1e-6 * problem.sample_time + 1e-12):
        bad = int(np.argmax(np.abs(trial.t - problem.timepts)))
        raise SymilcValueError("trial t", f"row {bad} has t = {trial.t[bad]:.6g} {where}".strip(),
                               f"sample at t_i = i dT: row {bad} must be t = {problem.timepts[bad]:.6g}")
    if trial.x0.shape != (plant.n,) or not np.all(np.isfinite(trial.x0)):
        raise SymilcValueError("trial x0", f"has {trial.x0.size} entries {where}".strip(),
                               f"give the trial's initial state: {plant.n} finite numbers")
    if not np.all(np.isfinite(trial.u)):
        raise SymilcValueError("trial u", f"has non-finite entries {where}".strip(), "give finite input samples")
    if need_y:
        if trial.y is None or not np.all(np.isfinite(trial.y)):
            raise SymilcValueError("trial y", f"is missing or incomplete {where}".strip(),
                                   f"measure the outputs and fill in all {count} rows of y1..y{plant.r}")
    return trial


def read_trial(path, problem, need_y: bool = True) -> Trial:
    """A trial file (CSV or NPZ, see the module doc) checked against the problem's grid and dimensions.

    Parameters
    ----------
    path : str or os.PathLike
        A .csv or .npz file with t, u, y and x0.
    problem : Problem
        The problem whose sample times and dimensions the trial must have.
    need_y : bool
        Whether the measured output y must be present (default True).

    Returns
    -------
    Trial
        The trial's t, u, y (None when absent and not needed) and x0.
    """
    problem = check_problem(problem)
    if not isinstance(path, (str, os.PathLike)):
        raise SymilcTypeError("trial file", f"is a {type(path).__name__}", "give the path of a .csv or .npz trial file")
    path = Path(path)
    suffix = _suffix(path)
    existing_file(path, "trial file", "give a file written by write_trial")
    plant = problem.plant
    fix = "write it with write_trial (arrays t, u, y, x0)"
    count = problem.N + 1
    if suffix == ".npz":
        arrays = read_npz(path, "trial file", fix, {"t": count, "u": count * plant.m, "x0": plant.n,
                                                    "y": count * plant.r}, optional=("y",),
                          fields={name: f"trial {name}" for name in ("t", "u", "y", "x0")})
        t, u, x0 = (np.asarray(arrays[k], dtype=float) for k in ("t", "u", "x0"))   # read_npz admits numbers only
        y = np.asarray(arrays["y"], dtype=float) if "y" in arrays else None
        u = _columns(u)
        if y is not None:
            y = _columns(y)
            if np.all(np.isnan(y)):
                y = None
        return _check_trial(Trial(t.reshape(-1), u, y, x0.reshape(-1)), problem, str(path), need_y)
    text = read_text(path, "trial file", fix, max_bytes=CSV_BYTES_PER_CELL * (count + 8) * (1 + plant.m + plant.r)
                     + (1 << 20))
    lines = text.splitlines()
    x0 = None
    for line in lines:
        if line.startswith("#") and "x0:" in line:
            try:
                x0 = np.array([_number(v) for v in line.split("x0:", 1)[1].split(",")])
            except ValueError as exc:
                raise SymilcValueError("trial x0", f"line {short(line, 80)!r} in {str(path)!r} does not parse ({exc})",
                                       "write it as '# x0: 1.0, 0.0'") from exc
    if x0 is None:
        raise SymilcValueError("trial x0", f"{str(path)!r} has no '# x0: ...' line",
                               "add the trial's initial state as a first line '# x0: 1.0, 0.0'")
    rows = [line for line in lines if line.strip() and not line.lstrip().startswith("#")]
    names = [c.strip() for c in rows[0].split(",")] if rows else []
    want_u = [f"u{j + 1}" for j in range(plant.m)]
    want_y = [f"y{j + 1}" for j in range(plant.r)]
    header = f"give the header t,{','.join(want_u)},{','.join(want_y)}"
    twice = sorted({c for c in names if names.count(c) > 1})
    if twice:
        raise SymilcValueError("trial file", f"{str(path)!r} names the columns {twice} more than once", header)
    missing = [c for c in ["t", *want_u] if c not in names]
    if missing:
        raise SymilcValueError("trial file", f"{str(path)!r} lacks the columns {missing}", header)
    table = np.full((len(rows) - 1, len(names)), np.nan)
    for i, line in enumerate(rows[1:]):
        cells = line.split(",")
        if len(cells) != len(names):
            raise SymilcValueError("trial file", f"data row {i + 1} of {str(path)!r} has {len(cells)} cells",
                                   f"give {len(names)} comma-separated cells per row, as the header")
        try:
            table[i] = [_number(c) if c.strip() else np.nan for c in cells]
        except ValueError as exc:
            raise SymilcValueError("trial file", f"data row {i + 1} of {str(path)!r} is not numeric ({exc})",
                                   "give numbers such as 1000, -0.5 or 1.5e-3 (leave a y cell empty when not yet "
                                   "measured)") from exc
    col = {name: table[:, j] for j, name in enumerate(names)}
    t = col["t"]
    u = np.stack([col[c] for c in want_u], axis=1)
    y = np.stack([col[c] for c in want_y], axis=1) if all(c in names for c in want_y) else None
    if y is not None and np.all(np.isnan(y)):
        y = None
    return _check_trial(Trial(t, u, y, x0), problem, str(path), need_y)


def known_columns(plant) -> list[str]:
    """The CSV column names of the plant's known-input channels: the name, or name1..namek for k channels."""
    return [k.name if k.size == 1 else f"{k.name}{j + 1}" for k in plant.known_inputs for j in range(k.size)]


def known_hold_line(plant) -> str:
    """The CSV comment line that records every known input's hold (``Plant.known_input``)."""
    return "# known hold: " + ", ".join(f"{k.name}={k.hold}" for k in plant.known_inputs)


def write_trial(path, problem, u, x0, y=None) -> Path:
    """Write a trial file (CSV or NPZ by suffix), atomically; ``y`` None leaves the measured columns empty.
    The file's folder is created when it is missing.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write, ending in .csv or .npz.
    problem : Problem
        The problem whose sample times the file lists.
    u : array_like
        (N+1, m) input samples.
    x0 : array_like
        The n numbers of the trial's initial state.
    y : array_like, optional
        (N+1, r) measured outputs.

    Returns
    -------
    Path
        The path written.
    """
    problem = check_problem(problem)
    path = output_file(path, "trial file", SUFFIXES, "trial_1")
    suffix = _suffix(path)
    u = problem.input_samples(u, "trial u")
    x0 = as_vector(x0, "trial x0", problem.plant.n)
    if y is not None:
        y = np.asarray(y, dtype=float)
        y = y.reshape(-1, 1) if y.ndim == 1 else y
        _check_trial(Trial(problem.timepts, u, y, x0), problem, "", True)
    t = problem.timepts
    if suffix == ".npz":
        with atomic_write(path) as fh:
            write_npz(fh, dict(t=t, u=u, x0=x0, y=np.full((t.size, problem.plant.r), np.nan) if y is None else y,
                               **({"known": problem.known, "known_hold": np.array(problem.plant.known_holds)}
                                  if problem.plant.known_count else {})))
        return path
    m, r = problem.plant.m, problem.plant.r
    header = ",".join(["t"] + [f"u{j + 1}" for j in range(m)] + known_columns(problem.plant)
                      + [f"y{j + 1}" for j in range(r)])
    rows = [f"# x0: {', '.join(repr(float(v)) for v in x0)}",
            *([known_hold_line(problem.plant)] if problem.plant.known_count else []), header]
    for i in range(t.size):
        ys = [""] * r if y is None else [repr(float(v)) for v in y[i]]
        rows.append(",".join([repr(float(t[i]))] + [repr(float(v)) for v in (*u[i], *problem.known[i])] + ys))
    write_text(path, "\n".join(rows) + "\n")
    return path


def _measured(law, measured) -> Trial:
    problem = law.problem
    trial = measured if isinstance(measured, Trial) else read_trial(measured, problem, need_y=True)
    if isinstance(measured, Trial):
        _check_trial(trial, problem, "", True)
    return trial


def experiment_files(out) -> list[Path]:
    """Where ``write_experiments`` puts the experiments of the update that writes ``out``: ``<stem>_experiment<j>``."""
    out = Path(out)
    return [out.with_name(f"{out.stem}_experiment{j}{out.suffix}") for j in (1, 2)]


def write_experiments(law, measured, out) -> list[Path]:
    """The extra experiments a law needs before it can update from ``measured`` (the model-free law's two),
    written as trial files next to ``out`` (``experiment_files``), y left empty; their paths.

    Run them on the machine, fill in y, then ``next_trial(law, measured, out, experiments=paths)``.

    Parameters
    ----------
    law : LearningLaw
        A law with ``capabilities(law).extra_trials`` > 0 (the model-free law).
    measured : Trial, str or os.PathLike
        The trial that ran, y filled in.
    out : str or os.PathLike
        The next trial's file; the experiments go next to it as ``<stem>_experiment1``, ``<stem>_experiment2``.

    Returns
    -------
    list of Path
        The experiment files written (u and x(0), y empty).
    """
    if not capabilities(law).extra_trials:
        raise SymilcValueError("law", f"{type(law).__name__} needs no experiments besides the trial",
                               "call next_trial(law, measured, out) directly")
    trial = _measured(law, measured)
    paths = experiment_files(out)
    for path, (u, x0) in zip(paths, law.experiment_inputs(trial.u, trial.y, trial.x0), strict=True):
        write_trial(path, law.problem, u, x0)
    return paths


def next_trial(law, measured, out=None, experiments=None) -> Trial:
    """u_{k+1}, x_{k+1}(0) = law.update(u_k, y_k, x_k(0)) from a measured trial (a file or a Trial).

    Parameters
    ----------
    law : LearningLaw
        The law (it carries the problem the trial must fit).
    measured : Trial, str or os.PathLike
        The trial that ran: a Trial with y, or a file written by ``write_trial`` with y filled in.
    out : str or os.PathLike, optional
        Also write the next trial there (.csv or .npz), y left empty.
    experiments : list of Trial or paths, optional
        For a law that measures its gradient by extra experiments (``capabilities(law).extra_trials``; the
        model-free law): those experiments as run, y filled in (``write_experiments`` writes them to run).

    Returns
    -------
    Trial
        The next trial's t, u and x(0) (y None).
    """
    problem = law.problem
    trial = _measured(law, measured)
    extra = capabilities(law).extra_trials
    if extra and experiments is None:
        raise SymilcValueError("experiments", f"are missing: {type(law).__name__} measures its gradient with {extra} "
                               "experiments besides the trial", "write them with write_experiments(law, measured, out) "
                               "(CLI: learn --measured without --experiments), run them, then pass experiments=")
    if not extra and experiments is not None:
        raise SymilcValueError("experiments", f"are given, but {type(law).__name__} learns from the trial alone",
                               "leave them out")
    if extra:
        runs = [_measured(law, e) for e in experiments]
        u_next, x0_next = law.update(trial.u, trial.y, trial.x0, experiments=[r.y for r in runs])
    else:
        u_next, x0_next = law.update(trial.u, trial.y, trial.x0)
    if out is not None:
        write_trial(out, problem, u_next, x0_next)
    return Trial(problem.timepts, u_next, None, x0_next)
