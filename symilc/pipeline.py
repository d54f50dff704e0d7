"""The analyses a report (or a study) needs, run in order; it returns results and never renders.

    run_analyses(problem, gain=None, ...) -> Analyses

The law is one of the paper's family by name ("paper", "d", "p"; with a zero-phase Q of cutoff
``q_filter`` rad/s if given), built with the gain: ``gain`` if given, else the model's, else the one
``symilc.synthesize`` finds (run only then); or a law object (any law of the capability protocol,
``symilc.law_protocol``), which brings its own gain or none: a law without L (model-based,
inverse-model, model-free) needs no synthesis, and verify takes it along its own fixed point on the
model where it does that (``verification.model_fixed_point``). Then ``symilc.verify`` and
``learn_sweep`` over tau1, mid, tau2 (the distinct ones) at the nominal parameters and at the verification's
worst scenario (its delay and its parameters, ``Coverage.worst``: the scenario the verdict names), with and
without the disturbances (``learning_scenarios``). Every option is checked
before any numerics (a SymilcError naming it). Each analysis ends as one ``Analysis``
record: ``ok`` (its result is in ``result``), ``skipped`` (not asked for, or nothing to run it on;
``reason`` says which) or ``failed`` (``reason`` says why). An analysis fails when it raises a
SymilcError or one of ``NUMERICAL_FAILURES`` (a singular or non-converging linear-algebra step, a
floating-point trap), or when its result says that it could not do its job: a synthesis without
``success``, a verdict that had no desired trajectory x_d to check, learning runs that all failed. Any
other exception is a bug and propagates; so does an ImportError (every import is a hard dependency).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from symilc.errors import SymilcError, SymilcValueError, check_choice
from symilc.gain import Gain, as_gain, typed_gain
from symilc.law_protocol import capabilities
from symilc.laws import LAWS, as_q_filter, make_law
from symilc.learning import as_law, check_iterations, learn_sweep
from symilc.problem import Problem, check_problem, load_problem
from symilc.synthesis import parse_scenarios, parse_structure, synthesize
from symilc.verification import verify

ANALYSES = ("synthesis", "verification", "learning")   # in the order they run
OPTIONAL = ("laws",)   # run only when asked for: the laws side by side (symilc.comparison.compare_laws)
STATUSES = ("ok", "failed", "skipped")
NUMERICAL_FAILURES = (np.linalg.LinAlgError, FloatingPointError)
MODEL_GAIN = "the model's proposed gain"
LAW_GAIN = "the law's own gain"


@dataclass(frozen=True)
class Analysis:
    """What became of one analysis: ``status`` ok | failed | skipped, why (``reason``), and its result.

    A failed analysis may still carry a result (a synthesis that did not converge, a verdict without x_d).
    """

    name: str
    status: str
    reason: str = ""
    result: object = field(default=None, repr=False)

    def __post_init__(self):
        check_choice(self.name, ANALYSES + OPTIONAL, "name")
        check_choice(self.status, STATUSES, "status")


@dataclass(frozen=True)
class Analyses:
    """The problem, the gain the analyses used (``gain_source`` says where it came from), the ``law`` they verified
    and ran, and ``records``, one ``Analysis`` per name in ANALYSES, in that order (``analyses[name]`` is one of
    them). ``success``: no analysis failed; ``message`` names those that did."""

    problem: Problem
    gain: Gain | None
    gain_source: str
    records: dict[str, Analysis]
    law: object = None   # the law verified and run (None: there was no gain to build the paper's law with)

    def __getitem__(self, name: str) -> Analysis:
        return self.records[name]

    def result(self, name: str):
        """The result of analysis ``name`` (None when it has none)."""
        return self.records[name].result

    def reasons(self, status: str) -> dict[str, str]:
        """{name: reason} of the analyses with ``status``."""
        return {r.name: r.reason for r in self.records.values() if r.status == status}

    @property
    def failed(self) -> tuple[Analysis, ...]:
        return tuple(r for r in self.records.values() if r.status == "failed")

    @property
    def success(self) -> bool:
        return not self.failed

    @property
    def message(self) -> str:
        if self.success:
            return "every analysis that was asked for ran"
        return "; ".join(f"{r.name} failed: {r.reason}" for r in self.failed)


def choose_gain(problem: Problem, gain=None, synthesis=None) -> tuple[Gain | None, str]:
    """The gain to analyse and where it comes from: ``gain`` (anything ``as_gain`` accepts), else the
    synthesized one, else the model's; (None, "") when there is none."""
    if gain is not None:
        where = f"read from {os.fspath(gain)}" if isinstance(gain, (str, os.PathLike)) else "given by the caller"
        return typed_gain(gain, problem), where
    if synthesis is not None and getattr(synthesis, "gain", None) is not None:
        return typed_gain(synthesis.gain, problem, "synthesis.gain"), "synthesized"
    if problem.gain is not None:
        return as_gain(None, problem), MODEL_GAIN
    return None, ""


def check_skip(skip) -> set[str]:
    """The analyses named in ``skip`` (a name or names from ANALYSES), else a SymilcValueError naming it."""
    names = {skip} if isinstance(skip, str) else set(skip)
    if names - set(ANALYSES):
        raise SymilcValueError("skip", f"names {sorted(names - set(ANALYSES))}", f"use {', '.join(ANALYSES)}")
    return names


def attempt(name: str, run: Callable[[], object], judge: Callable[[object], str] | None = None) -> Analysis:
    """Run one analysis: ok with its result, or failed with the reason (a SymilcError, a numerical
    failure, or what ``judge(result)`` says is wrong with the result; "" when nothing is)."""
    try:
        result = run()
    except SymilcError as exc:
        return Analysis(name, "failed", f"it could not run: {exc}")
    except NUMERICAL_FAILURES as exc:
        return Analysis(name, "failed", f"a numerical failure ({type(exc).__name__}): {exc}")
    problem = judge(result) if judge is not None else ""
    return Analysis(name, "failed" if problem else "ok", problem, result)


def _judge_synthesis(result) -> str:
    return "" if result.success else str(result.message)


def _judge_learning(sweeps) -> str:
    """A learning analysis whose every run failed (diverged, or ended above its first error) failed."""
    runs = [run for sweep in sweeps for run in sweep.runs]
    if runs and not any(run.success for run in runs):
        return f"every one of the {len(runs)} runs failed (the first: {runs[0].message})"
    return ""


def _judge_verdict(verdict) -> str:
    desired = verdict.results.get("desired")
    if desired is not None and np.size(desired.x) == 0:
        return f"there is no desired trajectory x_d to check (7) along: {desired.message}"
    return ""


def check_law(problem: Problem, law, gain, q_filter, law_options):
    """``law`` checked for ``problem``: a name of the paper's family, returned as it is, or a law object built for it
    (``learning.as_law``), given without ``gain``, ``q_filter`` and ``law_options`` (it carries its own gain and Q);
    else a SymilcError naming the field."""
    if isinstance(law, str):
        if law not in LAWS:
            raise SymilcValueError("law", f"{law!r} is unknown", f"use one of {', '.join(LAWS)}, or a law object")
        return law
    for name, value in (("gain", gain), ("q_filter", q_filter), ("law_options", law_options)):
        if value:
            raise SymilcValueError(name, "is given together with a law object",
                                   "build the law with it, or pass the law by name ('paper', 'd', 'p')")
    return as_law(law, problem)


def run_analyses(model, gain=None, structure: str = "poly:3", scenarios="global", iterations: int = 300,
                 q_filter=None, skip=(), progress: bool | None = None, laws: bool = False, law="paper",
                 law_options=None) -> Analyses:
    """Run what a report shows (see the module docstring) and return an ``Analyses``.

    Parameters
    ----------
    model : Problem or path of a model file
    gain : anything ``symilc.as_gain`` accepts, optional
        The gain to analyse; default the model's, else a synthesized one.
    structure, scenarios : str
        Of the synthesis (``symilc.synthesize``), run only when neither ``gain`` nor the model gives one.
    iterations : int
        Trials per learning run.
    q_filter : float or QFilter, optional
        Zero-phase Q of the paper's law (a cutoff in rad/s).
    skip : str or iterable of str
        Analyses (from ANALYSES) not to run.
    progress : bool, optional
        The learning runs' progress line on stderr (default: only on a terminal).
    laws : bool
        Also compare the laws side by side (the record "laws": ``symilc.comparison.compare_laws`` with the
        chosen gain, Q at ``q_filter`` or 10 rad/s, certified over verify's design points of the box and at the
        verification's worst scenario).
    law : str or law object
        "paper" (default), "d" or "p", built with the chosen gain, ``q_filter`` and ``law_options``; or a law
        object built for ``model`` (then ``gain``, ``q_filter`` and ``law_options`` are not given): its own gain
        is the one analysed, and a law without one is verified and run as it is, with no synthesis.
    law_options : dict, optional
        Further options of the law named by ``law`` (``make_law``'s, e.g. {"lead": 2} for "p").

    Returns
    -------
    Analyses
        The gain used and one ``Analysis`` record per analysis.
    """
    problem = load_problem(model) if isinstance(model, (str, os.PathLike)) else check_problem(model, "model")
    iterations = check_iterations(iterations)
    parse_structure(structure)
    parse_scenarios(problem.plant, scenarios)
    q_filter = as_q_filter(q_filter, problem)
    skip = check_skip(skip)
    law = check_law(problem, law, gain, q_filter, law_options)
    given = None if gain is None else choose_gain(problem, gain)   # coerced once, before any numerics
    records = {name: Analysis(name, "skipped", "skipped on request") for name in skip}

    if isinstance(law, str):
        chosen, source = _gain_of_the_paper_family(problem, given, structure, scenarios, records)
        options = dict(law_options or {}, **({} if q_filter is None else {"q_filter": q_filter}))
        the_law = None if chosen is None else make_law(law, problem, chosen, **options)
    else:
        the_law, chosen = law, capabilities(law).gain
        source = LAW_GAIN if chosen is not None else ""
        q_filter = capabilities(law).q_filter
        records.setdefault("synthesis", Analysis("synthesis", "skipped", "the law brings its own gain" if chosen is not None
                                                 else "the law has no gain L: it learns from the model"))
    if the_law is None:
        why = "there is no gain" + (f" (the synthesis failed: {records['synthesis'].reason})"
                                    if records["synthesis"].status == "failed" else "")
        for name in ("verification", "learning"):
            records.setdefault(name, Analysis(name, "skipped", why))

    def learning():
        delays, params = learning_scenarios(problem, records["verification"].result)
        params = params if params.shape[1] else None   # a plant without parameters: nothing to set
        return [learn_sweep(problem, the_law, iterations=iterations, delays=delays, params=params, disturbances=d,
                            progress=progress) for d in (True, False)]

    if "verification" not in records:
        records["verification"] = attempt("verification", lambda: verify(problem, chosen, law=the_law), _judge_verdict)
    if "learning" not in records:
        records["learning"] = attempt("learning", learning, _judge_learning)
    if laws:
        from symilc.comparison import compare_laws

        cutoff = 10.0 if q_filter is None else q_filter.cutoff
        worst = getattr(getattr(records["verification"].result, "coverage", None), "worst", None)
        at = [] if worst is None else [(worst[0], worst[1])]   # the scenario verify names: its row agrees with verify
        records["laws"] = attempt("laws", lambda: compare_laws(problem, chosen, q_filter=cutoff, iterations=iterations,
                                                               scenarios=at))
    return Analyses(problem, chosen, source, {name: records[name] for name in ANALYSES + OPTIONAL if name in records},
                    the_law)


def learning_scenarios(problem: Problem, verdict=None) -> tuple[list[float], np.ndarray]:
    """The (delays, parameters (runs, n_p)) the report's learning runs take: tau1, mid, tau2 (the distinct ones) at
    the nominal parameters, then the worst scenario of ``verdict`` (``coverage.worst``: the delay and the parameters
    its verdict names) when it is not among them, so that a run confirms (or shows) what the verdict says."""
    tau1, tau2 = problem.delay_bounds
    nominal = problem.plant.nominal_params
    delays = sorted({tau1, 0.5 * (tau1 + tau2), tau2})   # one run per distinct delay (a known delay: one)
    rows = [nominal] * len(delays)
    worst = getattr(getattr(verdict, "coverage", None), "worst", None)
    if worst is not None:
        tau, point = float(worst[0]), np.asarray(worst[1], dtype=float).reshape(nominal.shape)
        if not any(tau == d and np.array_equal(point, p) for d, p in zip(delays, rows, strict=True)):
            delays, rows = [*delays, tau], [*rows, point]
    return delays, np.array(rows, dtype=float).reshape(len(delays), nominal.size)


def _gain_of_the_paper_family(problem, given, structure, scenarios, records) -> tuple[Gain | None, str]:
    """The gain a law of the paper's family runs with and where it comes from: ``given`` (``choose_gain`` of the
    caller's gain, coerced once), else ``choose_gain`` after the synthesis (recorded in ``records``) when the model
    gives none either."""
    if given is not None:
        records.setdefault("synthesis", Analysis("synthesis", "skipped", "a gain was given"))
        return given
    if problem.gain is not None:
        records.setdefault("synthesis", Analysis("synthesis", "skipped", "the model proposes its own gain"))
    if "synthesis" not in records:
        records["synthesis"] = attempt(
            "synthesis", lambda: synthesize(problem, structure=structure, scenarios=scenarios), _judge_synthesis)
    return choose_gain(problem, None, records["synthesis"].result)
