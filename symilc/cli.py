"""symilc: ILC for nonlinear systems with an uncertain state delay (verify, synthesize, learn, report).

Exit status of every command: 0 = it did what it set out to do, 1 = it ran and the answer is no (what
"no" means is in each command's --help), 2 = bad input or an environment failure, printed as one
line on stderr: "symilc COMMAND: field: problem; fix", 3 = an internal error (a bug in symilc, never a verdict;
printed with its traceback), 130 = interrupted (Ctrl-C), 143 = terminated (SIGTERM; temporary files removed,
previous outputs intact). Every output path is checked before the work starts; a missing output folder is
created; every file written is announced. Where a next step follows, the last line says it:
"next: COMMAND   # why" (``symilc.hints``). ``python -m symilc`` is the same as ``symilc``.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import json
import math
import re
import shlex
import signal
import sys
import threading
import warnings
from pathlib import Path

from symilc.errors import SymilcError, SymilcRunError, SymilcValueError, SymilcWarning, output_file, writable_folder
from symilc.version import version

MODEL_HELP = "a shipped model's name (seed_example, wellposed_example, ...: symilc models lists them) or a model file"
GAIN_HELP = "gain JSON file (symilc synthesize -o / Gain.save); default: the model's L"
FORCE_HELP = "use a --gain file made for another model or task anyway (says what differs)"
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


class _Parser(argparse.ArgumentParser):
    """argparse with symilc's one-line errors (exit 2) and a "did you mean" for a misspelt command, choice or
    option; no option prefixes (``--iteration`` is not ``--iterations``). Subcommand parsers inherit it."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message}{_did_you_mean(message)}; see {self.prog} --help\n")

    def parse_args(self, args=None, namespace=None):
        """As argparse's, but an unknown option is reported by the subcommand it was given to, with the closest
        of that subcommand's options."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            sub = self._subparser(getattr(parsed, "command", None)) or self
            options = [o for action in sub._actions for o in action.option_strings]
            unknown = next((e.split("=")[0] for e in extras if e.startswith("-")), None)
            near = difflib.get_close_matches(unknown, options, n=1, cutoff=0.6) if unknown else []
            hint = f"; did you mean {near[0]}?" if near else ""
            sub.exit(2, f"{sub.prog}: unrecognized arguments: {' '.join(extras)}{hint}; see {sub.prog} --help\n")
        return parsed

    def _subparser(self, name):
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                return action.choices.get(name)
        return None


def _did_you_mean(message: str) -> str:
    """"; did you mean 'X'?" for argparse's "invalid choice: 'Y' (choose from ...)", else ""."""
    found = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if not found:
        return ""
    choices = re.findall(r"'([^']*)'", found.group(2)) or [c.strip() for c in found.group(2).split(",")]
    near = difflib.get_close_matches(found.group(1), choices, n=1, cutoff=0.5)
    return f"; did you mean {near[0]!r}?" if near else ""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="symilc", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"symilc {version()}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = _Parser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bars (they are also off when stderr is not a terminal)")
    for add in (_add_verify, _add_synthesize, _add_learn, _add_trial, _add_report, _add_reproduce, _add_study,
                _add_models, _add_new):
        add(subparsers, common)
    return parser


def _command(subparsers, common, name: str, help: str, description: str, exits: str):
    return subparsers.add_parser(name, help=help, description=description, parents=[common],
                                 epilog="exit status:\n" + exits + "\n  2  bad input or an environment failure "
                                        "(one line on stderr naming the field and the fix)\n"
                                        "  3  an internal error: a bug in symilc, never a verdict (with its traceback)",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)


def _progress(args) -> bool | None:
    """Progress off with --quiet or --json; else on exactly when stderr is a terminal (None)."""
    return False if args.quiet or getattr(args, "json", False) else None


def _note(args, text: str) -> None:
    """A line on stderr (a warning or a stage of a long run); --quiet keeps only warnings."""
    print(f"symilc {args.command}: {text}", file=sys.stderr)


def _hint(args, hint) -> None:
    """The next step (a ``symilc.hints.Hint``), as the last line on stdout; none in --json mode."""
    if hint is not None and not getattr(args, "json", False):
        print(hint)


def _require_gain(args, problem) -> None:
    """No --gain, the model proposes none, and the law needs an L: the same refusal in learn, report and study,
    naming the gain ``symilc synthesize`` proposes and the command that writes it (``hints.missing_gain``)."""
    if getattr(args, "gain", None) is not None or problem.gain is not None:
        return
    from symilc.hints import missing_gain
    from symilc.synthesis import synthesize

    design = synthesize(problem)
    hint = missing_gain(args.model, design, problem.plant.m > problem.plant.r)
    _hint(args, hint)   # the line verify prints in the same situation
    if problem.plant.m > problem.plant.r and not design.meets:
        raise SymilcValueError("--gain", "none given and the model proposes none, and with more inputs than outputs "
                               "no gain L meets (7)", f"run `{hint.command}`: a model-based law needs no gain")
    raise SymilcValueError("--gain", "none given and the model proposes none",
                           f"run `{hint.command}` (it writes the gain symilc proposes), then pass --gain gain.json")


def _problem(args):
    """The command's MODEL loaded, and the options whose bounds come from it checked before any work: --q-filter
    against the Nyquist rate pi / dT (a law without a gain would never build its Q, and the command would run on)."""
    from symilc.problem import load_problem

    problem = load_problem(args.model)
    cutoff = getattr(args, "q_filter", None)
    nyquist = math.pi / problem.sample_time
    if cutoff is not None and not (math.isfinite(cutoff) and 0 < cutoff < nyquist):
        raise SymilcValueError("--q-filter", f"is {cutoff:g} rad/s",
                               f"give a cutoff 0 < CUTOFF < pi/dT = {nyquist:.4g} rad/s (the Nyquist rate at dT = "
                               f"{problem.sample_time:g} s)")
    return problem


def _gain(args, problem):
    """--gain read once and checked against the problem's fingerprint (--force: used anyway, the differences
    printed): the ``Gain`` every later step receives, so the file is read and coerced here only."""
    from symilc.gain import as_gain
    from symilc.hints import command

    if getattr(args, "gain", None) is None:
        return None
    model = getattr(args, "model", None)   # reproduce has none: its problem is fixed
    gain = as_gain(args.gain, problem, "--gain", force=args.force,
                   remake=None if model is None else command("symilc", "synthesize", model, "-o", "gain.json"))
    if gain.info.get("forced"):
        _note(args, f"--force: using {args.gain} although it was made for another model or task: "
                    + "; ".join(gain.info["forced"]))
    return gain


def _add_model(sub, gain_help: str = GAIN_HELP) -> None:
    """The MODEL argument and its --gain / --force (every command that runs a model's law)."""
    sub.add_argument("model", help=MODEL_HELP)
    _add_gain(sub, gain_help)


def _add_gain(sub, gain_help: str) -> None:
    sub.add_argument("--gain", help=gain_help)
    sub.add_argument("--force", action="store_true", help=FORCE_HELP)


def _add_law(sub, law_help: str = "learning law (default paper)") -> None:
    """--law, --q-filter and the model-based laws' options (verify, learn, study)."""
    sub.add_argument("--law", choices=LAW_CHOICES, default="paper", help=law_help)
    sub.add_argument("--q-filter", type=float, metavar="CUTOFF", help="zero-phase Butterworth(4) Q, cutoff in rad/s")
    sub.add_argument("--q-kind", choices=("butterworth", "first-order"), metavar="KIND",
                     help="--q-filter's kind: butterworth (default) or first-order (the zero-order-hold 1/(s/CUTOFF + 1) "
                          "run backward then forward from zero state: HeuristicILC's Q)")
    sub.add_argument("--lead", type=int, metavar="K",
                     help="--law p: read the error K samples ahead (default 1; more: a non-causal lead law)")
    _add_model_law_options(sub)


def _save_plot(result, path) -> None:
    """``result.plot()`` written to ``path`` (checked by ``output_file`` before the run) without a display."""
    import matplotlib

    from symilc.files import save_figure

    matplotlib.use("Agg")
    save_figure(result.plot(), path, dpi=130)


# --- verify ------------------------------------------------------------------------------------------
def _add_verify(subparsers, common) -> None:
    sub = _command(subparsers, common, "verify",
                   "will the learning law converge? Assumptions 1-4, (7), law (6) and the sampled learning map",
                   "Check MODEL's learning law as it runs at every declared parameter scenario and delay.",
                   "  0  certified to converge at every checked scenario (--strict: and the paper's conditions hold and a "
                   "certificate over cells covers the whole box)\n"
                   "  1  shown not to converge, or not certified")
    _add_model(sub, "gain JSON file (Gain.save / symilc synthesize -o); default: the model's L, "
                    "else Assumptions 1-4 only and the gain synthesize would propose")
    _add_law(sub, "law of the sampled-map check")
    sub.add_argument("--norm", choices=("2", "1", "inf"), default="2", help="norm of (7) and (6) (default 2)")
    sub.add_argument("--delays", type=float, nargs="+", metavar="TAU",
                     help="true delays of the sampled-map check, exactly (default tau1, mid, tau2, refined)")
    sub.add_argument("--delay-tol", type=float, default=0.01, metavar="TOL",
                     help="refine the delay grid until neighbouring radii differ by less than TOL (default 0.01)")
    sub.add_argument("--confirm", type=int, default=300, metavar="K",
                     help="at most K iterations of the confirmation (a renormalized perturbation through the real "
                          "loop; default 300; 0: none)")
    sub.add_argument("--start", type=int, default=300, metavar="K",
                     help="at most K trials of the loop from the declared x_1(0), u_1 at the worst converging "
                          "scenario (default 300; 0: not run)")
    sub.add_argument("--strict", action="store_true",
                     help="exit 0 only when the paper's Assumptions 1-4 and (7) hold as well and the decision is "
                          "certified over the whole box")
    sub.add_argument("--max-products", type=int, metavar="P",
                     help="at most P products with M per matrix-free certificate (default 40000; the budget's "
                          "max_products)")
    sub.add_argument("--json", action="store_true", help="print one JSON object (checks, verdict, converges, "
                                                         "paper_conditions, scenarios)")
    sub.set_defaults(run=_run_verify)


def _run_verify(args) -> int:
    from symilc.lifted import Budget
    from symilc.verification import verify

    _check_law_options(args)
    problem = _problem(args)
    gain = _gain(args, problem)
    as_object = args.law in MODEL_LAW_CHOICES or args.lead is not None
    law = _make_law(args, problem, gain) if as_object else args.law
    q_filter = None if as_object else _q_filter(args, problem)   # a law object carries its own Q
    if args.max_products is not None and args.max_products < 1:
        raise SymilcValueError("--max-products", f"is {args.max_products}", "give a number of products >= 1")
    budget = None if args.max_products is None else Budget(max_products=args.max_products)
    verdict = verify(problem, gain, law=law, q_filter=q_filter, delays=args.delays, norm=args.norm,
                     confirm=args.confirm, start=args.start, delay_tol=args.delay_tol, progress=_progress(args),
                     budget=budget)
    print(verdict.to_json() if args.json else verdict.table())
    _hint(args, _after_verify(args, verdict))
    return verdict.exit_code_for(args.strict)


def _after_verify(args, verdict):
    from symilc import hints

    return hints.after_verify(args.model, verdict, _law_options(args))


PAPER_LAW_CHOICES = ("paper", "d", "p")
MODEL_LAW_CHOICES = ("noilc", "newton", "gradient", "inverse", "model-free")
LAW_CHOICES = PAPER_LAW_CHOICES + MODEL_LAW_CHOICES


def _add_model_law_options(sub) -> None:
    group = sub.add_argument_group("model-based and model-free laws (--law noilc|newton|gradient|inverse|model-free)")
    group.add_argument("--weights", type=float, nargs="+", metavar="W",
                       help="QE R [S]: weights of e_{k+1}, u_{k+1} - u_k and u_{k+1} (default 1 1e-6 0); "
                            "gradient: QE; inverse: R, its regularization")
    group.add_argument("--robust", nargs="?", const="worst", choices=("worst", "sum"),
                       help="design over tau1, mid, tau2 x the parameter vertices: worst case (SOCP) or equal-weight sum")
    group.add_argument("--u-max", type=float, metavar="X", help="bound |u_{k+1}| <= X (constrained update)")
    group.add_argument("--du-max", type=float, metavar="X", help="bound |u_{k+1}[i+1] - u_{k+1}[i]| <= X")
    group.add_argument("--y-max", type=float, metavar="X",
                       help="bound the predicted outputs |y_{k+1}| <= X (constrained update; the active ones reported)")
    group.add_argument("--u-total-max", type=float, metavar="X",
                       help="bound the total input sum_i |u_{k+1}[i]| dT <= X per input (constrained update)")
    group.add_argument("--fixed-x0", action="store_true", help="keep x(0) fixed (default: learn it within range B(0))")
    group.add_argument("--gamma", type=float, metavar="G",
                       help="--law inverse: the learning rate in (0, 2) of u_{k+1} = Q (u_k + G L e_k) (default 0.5)")
    group.add_argument("--step", type=float, metavar="B",
                       help="--law model-free: the gradient step beta of u_{k+1} = u_k + B R J R e_k (required); "
                            "--law gradient: the step beta of u_{k+1} = u_k + B G^T Qe e_k (default: 1 / ||Qe^(1/2) G||^2, "
                            "estimated on the model)")
    group.add_argument("--inner", type=int, metavar="K",
                       help="--law newton|noilc: at most K Gauss-Newton steps on the model per update, solving the "
                            "model-corrected problem (newton: default 20; noilc: default 1, its affine step with the "
                            "fixed J; it stops earlier once a step no longer decreases the objective)")


# The laws each option of _add_gain and _add_law applies to: the one place that decides "does not apply to this law"
# (_check_law_options) and the one list of the options that name a law, copied into the next-step hints
# (_law_options). A new law option is one more entry here and one add_argument in _add_law.
CONSTRAINED_LAWS = ("noilc", "newton")   # the laws that solve a program on the model: robust, bounded
LAW_OPTIONS = {
    "--gain": PAPER_LAW_CHOICES, "--force": PAPER_LAW_CHOICES,
    "--q-filter": PAPER_LAW_CHOICES + ("inverse",), "--q-kind": PAPER_LAW_CHOICES + ("inverse",), "--lead": ("p",),
    "--weights": CONSTRAINED_LAWS + ("gradient", "inverse"),
    "--robust": CONSTRAINED_LAWS, "--u-max": CONSTRAINED_LAWS, "--du-max": CONSTRAINED_LAWS,
    "--y-max": CONSTRAINED_LAWS, "--u-total-max": CONSTRAINED_LAWS,
    "--fixed-x0": CONSTRAINED_LAWS + ("gradient",),
    "--gamma": ("inverse",), "--step": ("model-free", "gradient"), "--inner": ("newton", "noilc"),
}
# the options that mean something only beside another: option -> (the other, the fix)
OPTION_NEEDS = {"--q-kind": ("--q-filter", "give the cutoff: --q-filter CUTOFF")}
SYNTHESIS_OPTIONS = {"--structure": PAPER_LAW_CHOICES, "--local": PAPER_LAW_CHOICES}   # report's own gain
# how many numbers --weights takes per law, and what they are
WEIGHTS = {"noilc": ((2, 3), "QE R or QE R S"), "newton": ((2, 3), "QE R or QE R S"), "gradient": ((1,), "QE"),
           "inverse": ((1,), "R (the inverse's regularization)")}


def _given(args, flag: str):
    """The value of option ``flag`` in ``args``, or None when it was not given (or the command has no such option)."""
    value = getattr(args, flag[2:].replace("-", "_"), None)
    return None if value is False else value


def _check_law_options(args, table=LAW_OPTIONS) -> None:
    """A SymilcValueError naming the first option given that does not apply to ``args.law`` (``table``: option ->
    the laws it applies to) or lacks the option it needs (``OPTION_NEEDS``), a --weights of the wrong length for
    the law, or the --step the model-free law needs."""
    if args.law == "model-free" and args.step is None:
        raise SymilcValueError("--step", "is missing", "give the gradient step: --step B (monotone for "
                               "0 < B ||J||^2 < 2; symilc verify --law model-free --step B checks a value)")
    step = getattr(args, "step", None)
    if step is not None and not (math.isfinite(step) and step > 0):
        raise SymilcValueError("--step", f"is {step:g}", "give a positive step size, e.g. --step 500")
    for flag, laws in table.items():
        if _given(args, flag) is not None and args.law not in laws:
            raise SymilcValueError(flag, f"does not apply to --law {args.law}",
                                   f"use it with --law {'|'.join(laws)}, or leave it out")
    for flag, (needed, fix) in OPTION_NEEDS.items():
        if _given(args, flag) is not None and _given(args, needed) is None:
            raise SymilcValueError(flag, f"is given without {needed}", fix)
    if _given(args, "--weights") is not None:
        counts, meaning = WEIGHTS[args.law]
        if len(args.weights) not in counts:
            raise SymilcValueError("--weights", f"has {len(args.weights)} numbers for --law {args.law}",
                                   f"give {meaning}")


def _law_options(args) -> dict:
    """{option: value} of the law the user gave: --law (unless the default) and the LAW_OPTIONS given, for a next
    step that runs the same law (``hints.law_flags`` writes them)."""
    options = {"--law": None if args.law == "paper" else args.law, **{flag: _given(args, flag) for flag in LAW_OPTIONS}}
    return {flag: value for flag, value in options.items() if value is not None}


def _paper_options(args) -> dict:
    """The options of a law of the paper's family besides its gain and Q (``make_law``'s): --lead."""
    return {} if args.lead is None else {"lead": args.lead}


def _law_to_run(args, problem):
    """The law learn and study run: ``_make_law`` with the --gain (a law of the paper's family needs one:
    ``_require_gain``)."""
    if args.law in PAPER_LAW_CHOICES:
        _require_gain(args, problem)
    return _make_law(args, problem, _gain(args, problem))


def _q_filter(args, problem):
    """--q-filter CUTOFF as the law's Q: the cutoff itself (Butterworth(4)) or the --q-kind filter at it."""
    kind = getattr(args, "q_kind", None)
    if kind is None or args.q_filter is None:   # --q-kind alone was refused by _check_law_options
        return args.q_filter
    from symilc.qfilter import make_q_filter

    return make_q_filter(kind, args.q_filter, problem.sample_time)


def _make_law(args, problem, gain):
    """The law the options name, with ``gain`` (from ``_gain``); the options were checked (``_check_law_options``)
    before the command started its work."""
    if args.law in PAPER_LAW_CHOICES:
        from symilc.laws import make_law

        return make_law(args.law, problem, gain, q_filter=_q_filter(args, problem), **_paper_options(args))
    weights = args.weights or []
    if args.law == "inverse":
        from symilc.inverse_law import InverseLaw

        given = {"R": weights[0] if weights else None, "gamma": args.gamma}
        return InverseLaw(problem, q_filter=_q_filter(args, problem), **{k: v for k, v in given.items() if v is not None})
    if args.law == "model-free":
        from symilc.model_free import ModelFreeLaw

        return ModelFreeLaw(problem, step=args.step)
    from symilc.model_laws import MODEL_LAWS

    options = dict(zip(("Qe", "R", "S"), weights, strict=False))
    given = {"u_max": args.u_max, "du_max": args.du_max, "y_max": args.y_max, "u_total_max": args.u_total_max,
             "inner": args.inner}
    options.update({k: v for k, v in given.items() if v is not None})
    if args.law == "gradient" and args.step is not None:
        options["beta"] = args.step   # the absolute step, as model-free's --step
    if args.robust is not None:
        options.update(scenarios="vertices", robust=args.robust)
    return MODEL_LAWS[args.law](problem, initial_state=not args.fixed_x0, **options)


# --- synthesize --------------------------------------------------------------------------------------
def _add_synthesize(subparsers, common) -> None:
    sub = _command(subparsers, common, "synthesize", "synthesize the learning gain L (convex program for the smallest rho)",
                   "Minimize rho* = sup_t ||I - B_L(t) C(t)|| of condition (7) over L; write L as JSON with the "
                   "fingerprint of MODEL and its task.",
                   "  0  a gain meets (7) (rho* <= 1 - Budget.certificate_margin); written to -o when given\n"
                   "  1  no gain of this structure meets (7) (rho* not below 1 - that margin) or the solver failed; nothing "
                   "written")
    sub.add_argument("model", help=MODEL_HELP)
    sub.add_argument("-o", "--output", help="gain JSON file to write (only when the gain meets (7))")
    sub.add_argument("--structure", default="constant", help="constant | pwc:K | pwl:K | poly:D (default constant)")
    sub.add_argument("--norm", default="2", help="2 | 1 | inf (default 2)")
    sub.add_argument("--rho0-max", type=float, default=None, help="bound on rho_0 = ||I - Itilde L(0) g_x(x_d(0))||")
    sub.add_argument("--gain-bound", type=float, default=None, help="bound on ||L(t)||")
    sub.add_argument("--global", dest="global_", action="store_true",
                     help="impose (7) for every g_x over a state domain (the vertices of a g_x box)")
    sub.add_argument("--domain", default=None, help="state box for --global, lo:hi per state, e.g. --domain=-4:4,-4:4")
    sub.add_argument("--box", default="interval", choices=["interval", "samples"],
                     help="how --global bounds g_x over the domain (default interval arithmetic)")
    sub.add_argument("--scenarios", default="vertices", choices=["vertices", "nominal"],
                     help="parameter scenarios without --global (default: nominal and the parameter-box vertices)")
    sub.add_argument("--grid", type=int, default=None, help="number of grid times on [0, T] (default the sample times)")
    sub.add_argument("--json", action="store_true", help="print one JSON object (rho, status, ...)")
    sub.set_defaults(run=_run_synthesize)


def _after_synthesize(args, output):
    from symilc.hints import Hint, command

    if output is None:
        return Hint("write the gain to a file", command("symilc", "synthesize", args.model, "-o", "gain.json"))
    return Hint("verify the law with this gain as it runs", command("symilc", "verify", args.model, "--gain", output))


def _parse_domain(text: str | None):
    if text is None:
        return None
    try:
        domain = [[float(v) for v in part.split(":")] for part in text.split(",")]
        if any(len(pair) != 2 for pair in domain):
            raise ValueError(text)
        return domain
    except ValueError as exc:
        raise SymilcValueError("--domain", f"{text!r} does not parse", "give lo:hi per state, e.g. -4:4,-4:4") from exc


def _run_synthesize(args) -> int:
    from symilc import hints
    from symilc.lifted import format_rate
    from symilc.synthesis import synthesize

    output = None if args.output is None else output_file(args.output, "--output", (".json",), "gain")
    problem = _problem(args)
    result = synthesize(problem, structure=args.structure, norm=args.norm,
                        scenarios="global" if args.global_ else args.scenarios, domain=_parse_domain(args.domain),
                        rho0_max=args.rho0_max, gain_bound=args.gain_bound, grid=args.grid, box=args.box,
                        progress=_progress(args))
    meets = result.meets
    if meets and output is not None:
        result.gain.save(output, problem)
    if args.json:
        print(json.dumps(dict(result.to_dict(), meets=meets, output=str(output) if meets and output else None)))
        return 0 if meets else 1
    print(result.message)
    if meets:
        print(f"gain written to {output}" if output is not None else "no -o given: gain not written")
        _hint(args, _after_synthesize(args, output))
    elif result.success:
        plant = problem.plant
        advice = (f"no structure can: with more inputs than outputs (m = {plant.m} > r = {plant.r}) every L leaves "
                  "I - B_L g_x B an eigenvalue 1; the model-based laws need no (7): "
                  f"`{hints.command('symilc', 'verify', args.model, '--law', 'noilc')}`"
                  if plant.m > plant.r else
                  "try a richer --structure such as pwc:K or poly:D, or narrower parameter or delay bounds")
        print(f"no gain of structure {args.structure} meets condition (7): rho* = {format_rate(result.rho)}, not "
              f"below 1 - {result.margin:.2g}; nothing written ({advice})")
    else:
        print("nothing written: the synthesis did not finish")
    return 0 if meets else 1


# --- learn -------------------------------------------------------------------------------------------
def _add_learn(subparsers, common) -> None:
    sub = _command(subparsers, common, "learn", "run the learning loop on a model (simulated trials)",
                   "Run the learning law on MODEL's simulated plant for --iterations trials; or, with "
                   "--measured and --next, turn one measured trial of a real machine into the next.",
                   "  0  the run met its criterion: the last trial's sup|e_K| <= --tol\n"
                   "     (with --measured: the next trial was written)\n"
                   "  1  it did not (the message says what the run measured: its rate, a floor or growth, and the\n"
                   "     verify command that decides whether the law converges)")
    _add_model(sub)
    sub.add_argument("--iterations", type=int, default=300, help="number of trials K (default 300)")
    sub.add_argument("--tol", type=float, default=1e-3,
                     help="success criterion: sup_t |e_K(t)| <= TOL on the last trial (default 1e-3)")
    sub.add_argument("--delay", type=float, help="true delay tau within the model's bounds (default: the model's)")
    sub.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="a true parameter value within its bounds, as study's --dist NAME=VALUE (repeatable; "
                          "default: the nominal values; the law keeps its nominal model)")
    sub.add_argument("--no-disturbances", action="store_true", help="leave out the plant's w and v")
    _add_law(sub)
    sub.add_argument("--noise", type=float, nargs=2, metavar=("STATE", "OUTPUT"),
                     help="fresh Gaussian noise every trial: state and output standard deviations")
    sub.add_argument("--seed", type=int, default=0, help="seed of the per-trial noise (default 0)")
    sub.add_argument("--substeps", type=int, default=None,
                     help="integrator steps per sample interval (default: chosen from the plant's stiffness; shown)")
    sub.add_argument("--method", choices=("auto", "rk4", "implicit"), default="auto",
                     help="the integrator: RK4, the implicit Radau IIA step for stiff plants, or auto (RK4 unless "
                          "the plant is too stiff for it; default)")
    sub.add_argument("--save", help="write the ILCResult here (.npz)")
    sub.add_argument("--keep", choices=("summary", "last", "all"), default="summary",
                     help="trials the result holds: first, worst and last (default), the last, or all")
    sub.add_argument("--plot", help="write the figure (error norms, y_k vs y_d, u_k) here (.png/.pdf/.svg)")
    sub.add_argument("--json", action="store_true", help="print one JSON object (error_sup, success, message, ...)")
    sub.add_argument("--measured", metavar="TRIAL",
                     help="real experiment: a measured trial file (.csv/.npz with t, u, y, x0); no simulation")
    sub.add_argument("--next", metavar="FILE", help="with --measured: write the next trial's u and x(0) here")
    sub.add_argument("--experiments", nargs="+", metavar="TRIAL",
                     help="with --measured and --law model-free: the law's measured gradient experiments (without "
                          "it, learn writes the experiments to run next to --next)")
    sub.set_defaults(run=_run_learn)


def _measured_prediction(args, result) -> str:
    """What the run itself says when it missed --tol, and the verify command that would decide.

    Reads only what the run measured (the rate of ||e_{k+1} - e_k|| over its geometric phase, symilc.rates), so
    the hint costs nothing next to the run; the sampled map is verify's, run on request."""
    import numpy as np

    from symilc.hints import command, law_flags, word
    from symilc.learning import error_trend
    from symilc.rates import contraction_rate

    change = result.error_change
    rate = contraction_rate(change) if change.size >= 4 else None
    verify = command("symilc", "verify", args.model, "--delays", word(result.delay), *law_flags(_law_options(args)))
    ask = f"`{verify}` decides whether the sampled law converges"
    trend = error_trend(result.error_sup)
    if trend.kind == "rising":   # whatever rate the steps show, the error itself grows: no floor, no convergence
        return f"{trend.growth()}: the law does not converge on this trial; {ask}"
    if rate is None or not np.isfinite(rate.rate):
        return f"too few iterations to measure a rate; run more --iterations, or {ask}"
    measured = f"the run measured a rate of {rate.describe()}"
    if rate.rate < 1 and rate.settled:
        sup = result.error_sup
        if trend.kind == "settled":   # contracting steps, but no longer falling
            return (f"{measured}, but sup|e| has settled near {trend.last:.3g}: the floor of this law's fixed point "
                    "(a Q-filter, noise or disturbances keep it above 0); loosen --tol or raise the Q cutoff; " + ask)
        more = int(np.ceil(np.log(args.tol / max(sup[-1], 1e-300)) / np.log(rate.rate))) if sup[-1] > 0 else 0
        return f"{measured}: about {max(more, 1)} more iterations would reach --tol at that rate; {ask}"
    return f"{measured}; {ask}"


def _run_learn(args) -> int:
    from symilc.learning import learn
    from symilc.simulation import step_choice
    from symilc.stepping import StepPolicy

    if args.measured is not None:
        if args.next is None:
            raise SymilcValueError("--next", "is missing", "give the file for the next trial: --next trial_2.csv")
        output_file(args.next, "--next", (".csv", ".npz"), "trial_2")
    elif args.next is not None:
        raise SymilcValueError("--next", "is given without --measured", "give the measured trial: --measured trial_1.csv")
    if args.experiments is not None and args.measured is None:
        raise SymilcValueError("--experiments", "is given without --measured",
                               "give the measured trial too: --measured trial_1.csv --experiments ...")
    _check_law_options(args)
    save = None if args.save is None else output_file(args.save, "--save", (".npz",), "run")
    plot = None if args.plot is None else output_file(args.plot, "--plot", PLOT_SUFFIXES, "run")
    problem = _problem(args)
    if args.measured is not None and args.param:
        raise SymilcValueError("--param", "is given with --measured", "leave it out: the machine has its own parameters")
    params = _param_values(problem, args.param)
    law = _law_to_run(args, problem)
    if args.measured is not None:
        return _next_trial(law, args)
    policy = StepPolicy(method=args.method)
    steps = step_choice(problem, args.substeps, policy)  # checks --substeps before the run
    result = learn(problem, law, iterations=args.iterations, delay=args.delay, tol=args.tol,
                   disturbances=not args.no_disturbances, noise=args.noise, seed=args.seed,
                   progress=_progress(args), checkpoint=save, keep=args.keep, substeps=args.substeps, steps=policy,
                   params=params)
    message = result.message
    if not result.success and not message.startswith("diverged"):
        message += "; " + _measured_prediction(args, result)
    if plot is not None:
        _save_plot(result, plot)
    if args.json:
        out = result.summary()
        out.update(law=args.law, message=message, tol=args.tol, written=[str(p) for p in (save, plot) if p],
                   substeps=steps.substeps, method=steps.method, steps=steps.message,
                   params=result.metadata["params"], box=_box_text(problem))
        print(json.dumps(out))
    else:
        print(f"{problem.name}: {law}, true tau = {result.delay:g}{_ran_at_text(problem, result)}")
        print(f"simulation: {steps.message}")
        print(message)
        _announce_learn_files(save, plot)
        _hint(args, _after_learn(args, result, problem))
    return 0 if result.success else 1


def _assignments(items, flag: str, fix: str) -> dict[str, str]:
    """NAME=SPEC items of a repeatable option (study's --dist, learn's --param) as {name: spec}."""
    out = {}
    for item in items:
        name, sep, spec = item.partition("=")
        if not sep or not name:
            raise SymilcValueError(flag, f"{item!r} has no NAME=", fix)
        out[name] = spec
    return out


def _param_values(problem, items):
    """learn's --param NAME=VALUE items as the parameter vector (nominal where not given), or None without any."""
    import numpy as np

    given = _assignments(items, "--param", "give NAME=VALUE, e.g. --param b=2.5")
    if not given:
        return None
    names = [q.name for q in problem.plant.parameters]
    values = problem.plant.nominal_params.astype(float).copy()
    for name, spec in given.items():
        if name not in names:
            raise SymilcValueError("--param", f"names {name!r}, which is no parameter of the model",
                                   f"use one of {', '.join(names)}" if names else "leave it out: the model has none")
        try:
            value = float(spec)
        except ValueError:
            raise SymilcValueError("--param", f"{name}={spec!r} is not a number", f"give {name}=VALUE") from None
        q = problem.plant.parameters[names.index(name)]
        if not (np.isfinite(value) and q.bounds[0] <= value <= q.bounds[1]):
            raise SymilcValueError("--param", f"{name} = {spec} lies outside its bounds [{q.bounds[0]:g}, "
                                   f"{q.bounds[1]:g}]", "give a value within the model's bounds, or widen them")
        values[names.index(name)] = value
    return values


def _box_text(problem) -> str:
    """The declared parameter box in words ("b in [0.5, 2.5]"; "" without parameters)."""
    return ", ".join(f"{q.name} in [{q.bounds[0]:g}, {q.bounds[1]:g}]" for q in problem.plant.parameters)


def _nominal_run(problem, result) -> bool:
    ran = result.metadata.get("params") or {}
    return all(ran.get(q.name) == q.nominal for q in problem.plant.parameters)


def _ran_values(result) -> str:
    """"b = 2.5, c = 1": the parameters a run ran at, as given ("" without any)."""
    return ", ".join(f"{name} = {value:g}" for name, value in (result.metadata.get("params") or {}).items())


def _ran_at_text(problem, result) -> str:
    """", b = 1 (nominal; the box b in [0.5, 2.5] is verify's)": the parameters a run ran at ("" without any)."""
    values = _ran_values(result)
    if not values:
        return ""
    return (f", {values} ({'nominal' if _nominal_run(problem, result) else 'set by --param'}; one point of the "
            f"declared box {_box_text(problem)}, which verify and the report cover)")


def _announce_learn_files(save, plot) -> None:
    if save is not None:
        print(f"run saved to {save}")
    if plot is not None:
        print(f"figure written to {plot}")


def _after_learn(args, result, problem):
    """The next step after a simulated learning run: the report on success (saying, for a plant with uncertain
    parameters, that the run was one point of the box and the report's verdict covers the box); verify's cure after
    a divergence; a tolerance the run can meet when its error settled above --tol; more iterations while it is
    still falling or too short to tell."""
    from symilc import hints
    from symilc.learning import error_trend

    law = _law_options(args)
    if result.success:
        at = _ran_values(result)
        return hints.Hint("the run met its tolerance: write the report" + (
            f" (this run was one point, tau = {result.delay:g}, {at}; the report's verdict covers the box "
            f"{_box_text(problem)} and runs its worst scenario)" if at else ""),
                          hints.command("symilc", "report", args.model, *hints.law_flags(law)))
    trend = error_trend(result.error_sup)
    if result.message.startswith("diverged") or trend.kind == "diverged":
        return hints.verify_first(args.model, law, "the run did not converge")
    if trend.kind == "rising":
        return hints.verify_first(args.model, law, f"{trend.growth()}: the run does not converge")
    if trend.kind == "settled":
        tol = hints.nice_above(trend.floor)
        return hints.Hint(f"the error settled near {trend.last:.3g}, above --tol {args.tol:g}: the floor of this law's "
                          "fixed point; a tolerance it can meet", hints.rerun(args.argv, "--tol", tol))
    return hints.Hint("the error is still falling: more iterations" if trend.kind == "falling" else
                      "too few iterations to tell a floor from a rise: more iterations",
                      hints.rerun(args.argv, "--iterations", 2 * args.iterations))


def _next_trial(law, args) -> int:
    from symilc.experiment import next_trial, read_trial, write_experiments
    from symilc.law_protocol import capabilities

    measured = read_trial(args.measured, law.problem)
    sup = float(abs(law.reference - measured.y).max())
    extra = capabilities(law).extra_trials
    if extra and args.experiments is None:
        paths = [str(p) for p in write_experiments(law, measured, args.next)]
        message = (f"measured sup|e| = {sup:.4g}; the law measures its gradient first: run the {extra} experiments "
                   f"{', '.join(paths)} on the machine, fill in y, then add --experiments {' '.join(paths)}")
        print(json.dumps({"measured": args.measured, "experiments": paths, "error_sup": [sup], "success": True,
                          "message": message}) if args.json else message)
        return 0
    trial = next_trial(law, measured, args.next, experiments=args.experiments)
    if args.json:
        print(json.dumps({"measured": args.measured, "next": args.next, "error_sup": [sup], "success": True,
                          "message": f"wrote {args.next}", "x0_next": trial.x0.tolist()}))
    else:
        print(f"measured sup|e| = {sup:.4g}; next trial's u and x(0) = {trial.x0.tolist()} written to {args.next}")
    return 0


# --- trial -------------------------------------------------------------------------------------------
def _add_trial(subparsers, common) -> None:
    sub = _command(subparsers, common, "trial", "write the first trial file of a real experiment",
                   "Write trial 1 of MODEL's task: t, the first input u_1 and x_1(0), with empty y columns "
                   "to fill in from the machine; then: symilc learn MODEL --measured FILE --next trial_2.csv.",
                   "  0  the file was written")
    _add_model(sub, "gain JSON file of the law learn will run on the measured trials (trial 1 does not use it: it "
                    "goes into the next command, checked against the model)")
    _add_law(sub, "the law learn will run on the measured trials (default paper): trial 1 does not depend on it, "
                  "the next command carries it")
    sub.add_argument("-o", "--output", required=True, help="the trial file to write (.csv or .npz)")
    sub.set_defaults(run=_run_trial)


def _run_trial(args) -> int:
    from symilc import hints
    from symilc.experiment import write_trial

    _check_law_options(args)
    path = output_file(args.output, "--output", (".csv", ".npz"), "trial_1")
    problem = _problem(args)
    law = _law_options(args)
    if args.gain is not None:
        _gain(args, problem)   # a gain of another model is refused now, not after the machine ran the trial
    first = ""
    if args.law in PAPER_LAW_CHOICES and args.gain is None and problem.gain is None:
        law["--gain"] = "gain.json"
        first = f"`{hints.command('symilc', 'synthesize', args.model, '-o', 'gain.json')}` (the model proposes no gain), "
    learn = hints.command("symilc", "learn", args.model, *hints.law_flags(law), "--measured", path,
                          "--next", path.with_name(f"trial_2{path.suffix}"))
    write_trial(path, problem, problem.u0, problem.x0)
    print(f"trial 1 of {problem.name!r} ({problem.N + 1} samples, x0 = {problem.x0.tolist()}) written to {path}; "
          f"fill in {'y1' if problem.plant.r == 1 else f'y1..y{problem.plant.r}'}, then: {first}`{learn}`")
    return 0


# --- report ------------------------------------------------------------------------------------------
def _add_report(subparsers, common) -> None:
    sub = _command(subparsers, common, "report", "write the PDF report of a model",
                   "Run the analyses and write the PDF report of MODEL (plant and task, verdict, gain, "
                   "figures, what failed).",
                   "  0  the report was written and every analysis asked for ran\n"
                   "  1  the report was written, but an analysis failed (the PDF and stderr say which and why)")
    _add_model(sub, "gain JSON file (default: the model's gain; without one, give --structure to synthesize one)")
    sub.add_argument("-o", "--output", help="the PDF to write (default reports/MODEL.pdf; a missing folder is created)")
    sub.add_argument("--structure", default=None,
                     help="synthesize L with this structure for the report (constant | pwc:K | pwl:K | poly:D) "
                          "when no --gain is given and the model proposes none")
    sub.add_argument("--local", action="store_true", help="with --structure: (7) along x_d only, not the global g_x box")
    _add_law(sub, "the law the report verifies and runs (default paper); a law without L (noilc, newton, gradient, "
                  "inverse, model-free) is verified along its own fixed point on the model where verify does that")
    sub.add_argument("--iterations", type=int, default=300, help="learning iterations per run (default 300)")
    sub.add_argument("--skip", action="append", default=[], choices=["verification", "synthesis", "learning"],
                     help="an analysis not to run (repeatable)")
    sub.add_argument("--laws", action="store_true",
                     help="also compare the laws side by side: the paper's with and without Q, D-type, norm-optimal, "
                          "Newton, inverse-model and (m = r) model-free (error norms on one figure, certificates and "
                          "trials on the plant in one table)")
    sub.set_defaults(run=_run_report)


def _run_report(args) -> int:
    from symilc.report import report_model

    _check_law_options(args, {**LAW_OPTIONS, **SYNTHESIS_OPTIONS})
    output = output_file(_report_path(args), "--output", (".pdf",), "reports/NAME")
    problem = _problem(args)
    if args.law in PAPER_LAW_CHOICES:   # built by the analyses, with the gain they choose (maybe synthesized)
        if args.structure is None:
            _require_gain(args, problem)
        law, gain, options = args.law, _gain(args, problem), _paper_options(args)
    else:
        law, gain, options = _make_law(args, problem, None), None, {}
    written = report_model(problem, output, gain=gain, law=law, law_options=options,
                           structure=args.structure or "poly:3", scenarios="vertices" if args.local else "global",
                           iterations=args.iterations, q_filter=_q_filter(args, problem) if isinstance(law, str) else None,
                           skip=args.skip, progress=_progress(args), laws=args.laws)
    print(f"report written to {written.path}")
    for analysis in written.analyses.failed:
        _note(args, f"{analysis.name} failed: {analysis.reason}")
    if "learning" in written.analyses.reasons("failed"):
        from symilc.hints import verify_first

        _hint(args, verify_first(args.model, _law_options(args), "every learning run failed"))
    return 0 if written.success else 1


def _report_path(args) -> str:
    """-o, else reports/STEM.pdf: STEM is the shipped model's name or the model file's stem."""
    return args.output if args.output is not None else str(Path("reports") / f"{Path(args.model).stem}.pdf")


# --- reproduce ---------------------------------------------------------------------------------------
def _add_reproduce(subparsers, common) -> None:
    sub = _command(subparsers, common, "reproduce", "reproduce the paper's figures (reports/)",
                   "Run the paper's Section 4 (Figures 1-4) truthfully, then the same on the well-posed model.",
                   "  0  the figures and reproduce_seed.json were written")
    sub.add_argument("what", choices=("seed",), help="seed: the paper's Figures 1-4, measured")
    sub.add_argument("--outdir", default="reports", help="folder for the figures and JSON (default reports/)")
    sub.add_argument("--iterations", type=int, default=300, help="trials per run (default 300)")
    _add_gain(sub, "gain JSON for the well-posed model "
                   "(default: per bound set, symilc.synthesize poly:3 with (7) imposed globally)")
    sub.set_defaults(run=_run_reproduce)


def _run_reproduce(args) -> int:
    from symilc.learning import check_iterations
    from symilc.problem import load_problem
    from symilc.reproduce import reproduce_seed

    writable_folder(args.outdir, "--outdir")
    iterations = check_iterations(args.iterations)
    gain = None if args.gain is None else _gain(args, load_problem("wellposed_example"))
    summary = reproduce_seed(args.outdir, iterations=iterations, gain=gain, progress=_progress(args))
    for entry in summary["figures"]:
        print(entry["figure"])
        for line in entry["captions"]:
            print("   ", line)
    print("delay width:", summary["delay_width"]["verdict"])
    print(f"summary written to {Path(args.outdir) / 'reproduce_seed.json'}")
    return 0


def _add_study(subparsers, common) -> None:
    sub = _command(subparsers, common, "study", "Monte Carlo study: sampled plants, each judged by its sampled map or a run",
                   "Draw plants from parameter distributions and true delays, judge each by the sampled map's radius "
                   "and/or a learning run, in parallel (Dask).",
                   "  0  every sample was computed (whatever it shows)\n  1  some samples could not be computed")
    _add_model(sub)
    _add_law(sub)
    sub.add_argument("--samples", type=int, default=1000, help="number of sampled plants (default 1000)")
    sub.add_argument("--dist", action="append", default=[], metavar="NAME=SPEC",
                     help="a parameter's distribution: NAME=normal:MU,SIGMA | NAME=uniform:A,B | NAME=VALUE "
                          "(repeatable; default: uniform on the parameter's bounds)")
    sub.add_argument("--delays", default="uniform", help="uniform (default) | grid:K | one true delay TAU")
    sub.add_argument("--noise", type=float, nargs=2, metavar=("STATE", "OUTPUT"),
                     help="learning runs: fresh Gaussian noise every trial (state and output standard deviations)")
    sub.add_argument("--what", choices=("verify", "learn", "both"), default="verify",
                     help="verify: the sampled map's radius (default); learn: a learning run; both")
    sub.add_argument("--iterations", type=int, default=300, help="trials per learning run (default 300)")
    sub.add_argument("--tol", type=float, default=1e-3, help="error level of iterations_to_tol (default 1e-3)")
    sub.add_argument("--seed", type=int, default=0, help="root seed of the per-sample streams (default 0)")
    sub.add_argument("--chunk-size", type=int, default=50, help="samples per task (default 50)")
    sub.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler address (default: a LocalCluster), or 'processes' | 'serial'")
    sub.add_argument("--workers", type=int, help="worker processes of the local cluster (default: one per core)")
    sub.add_argument("--connect-timeout", type=float, default=20.0, metavar="SECONDS",
                     help="seconds the --scheduler address has to answer as a Dask scheduler (default 20)")
    sub.add_argument("--out", metavar="DIR", help="folder for the Parquet table; a study started again there resumes")
    sub.add_argument("--plot", help="write the study's figure here (.png/.pdf)")
    sub.add_argument("--json", action="store_true", help="print one JSON object (the summary)")
    sub.set_defaults(run=_run_study)


def _run_study(args) -> int:
    """0 when every sample was computed (whatever it shows); bad input exits 2 before any work."""
    from symilc.studies import study

    distributions = {}
    for name, spec in _assignments(args.dist, "--dist", "give NAME=normal:MU,SIGMA or NAME=uniform:A,B").items():
        try:
            distributions[name] = float(spec)
        except ValueError:
            distributions[name] = spec
    try:
        delays = float(args.delays)
    except ValueError:
        delays = args.delays
    _check_law_options(args)
    plot = None if args.plot is None else output_file(args.plot, "--plot", PLOT_SUFFIXES, "study")
    if args.out is not None:
        writable_folder(Path(args.out).parent, "--out")
    problem = _problem(args)
    law = _law_to_run(args, problem)
    try:
        result = study(problem, law, samples=args.samples, distributions=distributions, delays=delays,
                       noise=args.noise, seed=args.seed, what=args.what, scheduler=args.scheduler, out=args.out,
                       chunk_size=args.chunk_size, iterations=args.iterations, tol=args.tol, workers=args.workers,
                       progress=_progress(args), connect_timeout=args.connect_timeout)
    except SymilcRunError as exc:   # the cluster failed, not the input and not the user: exit 1, say how to go on
        again = (f"; the chunks finished so far are in {args.out}; resume with: {args.invocation}" if args.out else
                 f"; give --out DIR to make the study resumable: {args.invocation} --out DIR")
        print(f"symilc study: {exc.reason}{again}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        again = " (run the same command again to resume)" if args.out else " (give --out DIR to make a study resumable)"
        print(f"symilc study: interrupted; the chunks finished so far are in {args.out}" if args.out else
              "symilc study: interrupted", again, file=sys.stderr, sep="")
        return 130
    if plot is not None:
        _save_plot(result, plot)
    print(json.dumps(result.summary()) if args.json else result.message)
    if plot is not None and not args.json:
        print(f"figure written to {plot}")
    return 0 if result.success else 1


# --- models, new ------------------------------------------------------------------------------------
def _add_models(subparsers, common) -> None:
    sub = _command(subparsers, common, "models", "list the shipped models (usable by name in every command)",
                   "List the models shipped with symilc: each name works wherever a MODEL is asked for.",
                   "  0  the list was printed")
    sub.set_defaults(run=_run_models)


def _run_models(args) -> int:
    from symilc import shipped

    names = shipped.names()
    width = max(map(len, names))
    for name in names:
        print(f"{name.ljust(width)}  {shipped.summary(name)}")
    print(f"(files in {shipped.folder()}; `symilc new FILE` writes a commented model to start your own)")
    return 0


TEMPLATE = "model.py.tmpl"   # in symilc/templates: the commented model `symilc new` writes


def _add_new(subparsers, common) -> None:
    sub = _command(subparsers, common, "new", "write a commented model file to start from",
                   "Write a commented model file (two tanks in cascade with a transport delay) that runs as it is "
                   "and says what every part of a model may contain; edit it into your plant.",
                   "  0  the file was written")
    sub.add_argument("file", help="the model file to write (.py); an existing file is never replaced")
    sub.set_defaults(run=_run_new)


def _run_new(args) -> int:
    from importlib import resources

    from symilc.files import write_text

    path = output_file(args.file, "FILE", (".py",), "my_plant")
    if path.exists():
        raise SymilcValueError("FILE", f"{str(path)!r} exists", "give a new file name, e.g. my_plant.py")
    write_text(path, resources.files("symilc.templates").joinpath(TEMPLATE).read_text(encoding="utf-8"))
    print(f"model written to {path}")
    from symilc.hints import Hint, command

    _hint(args, Hint("check the model and get a proposed gain", command("symilc", "verify", path)))
    return 0


class Terminated(BaseException):
    """SIGTERM arrived: raised in the main thread so that every ``finally`` and temporary-file cleanup runs
    (a BaseException, as KeyboardInterrupt, so that no ``except Exception`` swallows it)."""


def _terminate(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)   # a second SIGTERM must not cut the cleanup short
    raise Terminated


@contextlib.contextmanager
def _signals_and_warnings(command: str):
    """SIGTERM raises ``Terminated`` (SIGINT already raises KeyboardInterrupt); symilc's warnings print as one
    line "symilc COMMAND: warning: ..."; both restored afterwards."""
    def one_line(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, SymilcWarning):
            print(f"symilc {command}: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    with warnings.catch_warnings():
        shown = warnings.showwarning
        warnings.showwarning = one_line
        try:
            yield
        finally:
            if main_thread:
                signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit status (0, 1 as the command's --help says; 2 on bad input; 130 after Ctrl-C,
    143 after SIGTERM, with every temporary file removed and every previous output intact)."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = parser.parse_args(argv)
    args.argv = argv
    args.invocation = shlex.join(["symilc", *argv])
    try:
        with _signals_and_warnings(args.command):
            return int(args.run(args) or 0)
    except BaseException as exc:   # noqa: BLE001 -- every way out becomes one line and an exit status
        from symilc.files import remove_unfinished

        remove_unfinished()   # a signal can land before a write's own cleanup holds its temporary file
        return _failed(args, exc)


def _signal_behind(exc: BaseException) -> BaseException | None:
    """The Terminated or KeyboardInterrupt that ``exc`` is, or arose while handling (a library's cleanup can
    fail when a signal cuts its work short: then its error carries the signal as its context)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, (Terminated, KeyboardInterrupt)):
            return exc
        seen.add(id(exc))
        exc = exc.__context__ or exc.__cause__
    return None


def _failed(args, exc: BaseException) -> int:
    """The exit status (and the line on stderr) of a command that raised ``exc``."""
    behind = _signal_behind(exc)
    if isinstance(behind, Terminated):
        print(f"symilc {args.command}: terminated (SIGTERM); outputs are as they were or complete, temporary "
              "files removed", file=sys.stderr)
        return 143
    if isinstance(behind, KeyboardInterrupt):
        print(f"symilc {args.command}: interrupted", file=sys.stderr)
        return 130
    if isinstance(exc, SymilcError):
        print(f"symilc {args.command}: {exc}", file=sys.stderr)
        return 2
    if isinstance(exc, OSError):   # the environment failed mid-run: a disk full, a file removed, a permission changed
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"symilc {args.command}: {where}{exc.strerror or exc}; check the path, its permissions and free space",
              file=sys.stderr)
        return 2
    if not isinstance(exc, Exception):   # SystemExit, GeneratorExit: not ours to translate
        raise exc
    import traceback  # not the input, not the environment: a bug in symilc, never a verdict

    traceback.print_exception(exc)
    print(f"symilc {args.command}: internal error ({type(exc).__name__}: {exc}); this is not a verdict but a bug "
          "in symilc: please report it with the model", file=sys.stderr)
    return 3


if __name__ == "__main__":
    sys.exit(main())
