"""Command line: ``symilc SUBCOMMAND MODEL ...``; bad input becomes one line and exit status 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from symilc.errors import SymilcError, SymilcValueError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="symilc", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_report(subparsers)
    _add_learn(subparsers)
    _add_reproduce(subparsers)
    _add_synthesize(subparsers)
    _add_verify(subparsers)
    _add_study(subparsers)
    return parser


def _add_report(subparsers) -> None:
    sub = subparsers.add_parser("report", help="write the PDF report of a model",
                                description="Run the analyses and write the PDF report of MODEL (plant and task, "
                                            "verdict, gain, figures, what failed).")
    sub.add_argument("model", help="model file defining problem()")
    sub.add_argument("--gain", help="gain JSON file (default: the model's gain, else a synthesized one)")
    sub.add_argument("-o", "--output", required=True, help="the PDF to write, e.g. reports/NAME.pdf")
    sub.add_argument("--structure", default="poly:3", help="structure of a synthesized L (default poly:3)")
    sub.add_argument("--local", action="store_true", help="synthesize for (7) along x_d only, not the global g_x box")
    sub.add_argument("--q-filter", type=float, default=None, metavar="CUTOFF",
                     help="zero-phase Butterworth(4) Q on the paper's law, cutoff in rad/s (default: none)")
    sub.add_argument("--iterations", type=int, default=300, help="learning iterations per run (default 300)")
    sub.add_argument("--skip", action="append", default=[], choices=["verification", "synthesis", "learning"],
                     help="an analysis not to run (repeatable)")
    sub.add_argument("--laws", action="store_true",
                     help="also compare the laws side by side: the paper's with and without Q, D-type, norm-optimal, "
                          "Newton (error norms on one figure, certificates in one table)")
    sub.set_defaults(run=_run_report)


def _run_report(args) -> int:
    """0 when the report was written and every analysis asked for ran, 1 when one failed (the report says
    which and why); bad input raises a SymilcError before any numerics (main: exit 2)."""
    from symilc.report import report_model

    written = report_model(args.model, args.output, gain=args.gain, structure=args.structure,
                           scenarios="vertices" if args.local else "global", iterations=args.iterations,
                           q_filter=args.q_filter, skip=args.skip, laws=args.laws)
    print(f"report written to {written.path}")
    for analysis in written.analyses.failed:
        print(f"symilc report: {analysis.name} failed: {analysis.reason}", file=sys.stderr)
    return 0 if written.success else 1


def _add_verify(subparsers) -> None:
    sub = subparsers.add_parser("verify", help="check Assumptions 1-4, (7), law (6) and the sampled learning map")
    sub.add_argument("model", help="model file defining problem(), e.g. models/wellposed_example.py")
    sub.add_argument("--gain", help="gain JSON file (Gain.save / symilc synthesize -o); default: the model's L")
    sub.add_argument("--law", choices=LAW_CHOICES, default="paper", help="law of the sampled-map check")
    sub.add_argument("--q-filter", type=float, metavar="CUTOFF", help="zero-phase Butterworth(4) Q, cutoff in rad/s")
    _add_model_law_options(sub)
    sub.add_argument("--norm", choices=("2", "1", "inf"), default="2", help="norm of (7) and (6) (default 2)")
    sub.add_argument("--delays", type=float, nargs="+", metavar="TAU",
                     help="true delays of the sampled-map check (default tau1, mid, tau2)")
    sub.add_argument("--confirm", type=int, default=30, metavar="K",
                     help="iterations of the confirmation learning run near x_d (default 30; 0: none)")
    sub.add_argument("--json", action="store_true", help="print one JSON object with checks and verdict")
    sub.set_defaults(run=_run_verify)


def _run_verify(args) -> int:
    from symilc.problem import load_problem
    from symilc.verification import verify

    problem = load_problem(args.model)
    law = _make_law(args, problem) if args.law in MODEL_LAW_CHOICES else _refuse_model_options(args) or args.law
    verdict = verify(problem, args.gain, law=law, q_filter=args.q_filter, delays=args.delays, norm=args.norm,
                     confirm=args.confirm)
    print(verdict.to_json() if args.json else verdict.table())
    return verdict.exit_code


PAPER_LAW_CHOICES = ("paper", "d", "p")
MODEL_LAW_CHOICES = ("noilc", "newton", "gradient")
LAW_CHOICES = PAPER_LAW_CHOICES + MODEL_LAW_CHOICES


def _add_model_law_options(sub) -> None:
    group = sub.add_argument_group("model-based laws (--law noilc|newton|gradient)")
    group.add_argument("--weights", type=float, nargs="+", metavar="W",
                       help="QE R [S]: weights of e_{k+1}, u_{k+1} - u_k and u_{k+1} (default 1 1e-6 0; gradient: QE)")
    group.add_argument("--robust", nargs="?", const="worst", choices=("worst", "sum"),
                       help="design over tau1, mid, tau2 x the parameter vertices: worst case (SOCP) or equal-weight sum")
    group.add_argument("--u-max", type=float, metavar="X", help="bound |u_{k+1}| <= X (constrained update)")
    group.add_argument("--du-max", type=float, metavar="X", help="bound |u_{k+1}[i+1] - u_{k+1}[i]| <= X")
    group.add_argument("--fixed-x0", action="store_true", help="keep x(0) fixed (default: learn it within range B(0))")


def _refuse_model_options(args) -> None:
    """A SymilcValueError when an option of the model-based laws is given with --law paper|d|p."""
    model_options = {"--weights": args.weights, "--robust": args.robust, "--u-max": args.u_max,
                     "--du-max": args.du_max, "--fixed-x0": args.fixed_x0 or None}
    given = [name for name, value in model_options.items() if value is not None]
    if given:
        raise SymilcValueError(given[0], f"does not apply to --law {args.law}",
                               "use it with --law noilc|newton|gradient, or leave it out")


def _make_law(args, problem):
    """The law the options name; options of the other family are refused (exit 2)."""
    if args.law in PAPER_LAW_CHOICES:
        _refuse_model_options(args)
        from symilc.laws import make_law

        return make_law(args.law, problem, args.gain, q_filter=args.q_filter)
    from symilc.model_laws import MODEL_LAWS

    for name, value in (("--gain", args.gain), ("--q-filter", args.q_filter)):
        if value is not None:
            raise SymilcValueError(name, f"does not apply to --law {args.law} (a model-based law has no L or Q)",
                                   "leave it out, or use --law paper|d|p")
    weights = args.weights or []
    if args.law == "gradient":
        extra = {"--robust": args.robust, "--u-max": args.u_max, "--du-max": args.du_max}
        given = [name for name, value in extra.items() if value is not None]
        if given or len(weights) > 1:
            raise SymilcValueError(given[0] if given else "--weights", "does not apply to --law gradient",
                                   "give at most --weights QE; robust and bounds need --law noilc|newton")
        options = {"Qe": weights[0]} if weights else {}
    else:
        if weights and len(weights) not in (2, 3):
            raise SymilcValueError("--weights", f"has {len(weights)} numbers", "give QE R or QE R S")
        options = dict(zip(("Qe", "R", "S"), weights, strict=False))
        options.update(u_max=args.u_max, du_max=args.du_max)
        if args.robust is not None:
            options.update(scenarios="vertices", robust=args.robust)
    return MODEL_LAWS[args.law](problem, initial_state=not args.fixed_x0, **options)


def _add_learn(subparsers) -> None:
    sub = subparsers.add_parser("learn", help="run the learning loop on a model (simulated trials)")
    sub.add_argument("model", help="model file defining problem(), e.g. models/wellposed_example.py")
    sub.add_argument("--gain", help="gain JSON file (Gain.save / symilc synthesize -o); default: the model's L")
    sub.add_argument("--iterations", type=int, default=100, help="number of trials K (default 100)")
    sub.add_argument("--delay", type=float, help="true delay tau within the model's bounds (default: the model's)")
    sub.add_argument("--no-disturbances", action="store_true", help="leave out the plant's w and v")
    sub.add_argument("--law", choices=LAW_CHOICES, default="paper", help="learning law (default paper)")
    sub.add_argument("--q-filter", type=float, metavar="CUTOFF", help="zero-phase Butterworth(4) Q, cutoff in rad/s")
    _add_model_law_options(sub)
    sub.add_argument("--noise", type=float, nargs=2, metavar=("STATE", "OUTPUT"),
                     help="fresh Gaussian noise every trial: state and output standard deviations")
    sub.add_argument("--seed", type=int, default=0, help="seed of the per-trial noise (default 0)")
    sub.add_argument("--save", help="write the ILCResult here (.npz)")
    sub.add_argument("--plot", help="write the error-per-iteration figure here (.png/.pdf)")
    sub.add_argument("--json", action="store_true", help="print one JSON object (error_sup, success, message, ...)")
    sub.add_argument("--measured", metavar="TRIAL",
                     help="real experiment: a measured trial file (.csv/.npz with t, u, y, x0); no simulation")
    sub.add_argument("--next", metavar="FILE", help="with --measured: write the next trial's u and x(0) here")
    sub.set_defaults(run=_run_learn)


def _run_learn(args) -> int:
    import json

    from symilc.learning import learn
    from symilc.problem import load_problem

    problem = load_problem(args.model)
    law = _make_law(args, problem)
    if args.measured is not None:
        return _next_trial(law, args)
    result = learn(problem, law, iterations=args.iterations, delay=args.delay,
                   disturbances=not args.no_disturbances, noise=args.noise, seed=args.seed,
                   progress=False if args.json else None, checkpoint=args.save)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        result.plot().figure.savefig(args.plot, dpi=130)
    if args.json:
        out = result.summary()
        out.pop("law", None)
        out["law"] = args.law
        print(json.dumps(out))
    else:
        print(f"{problem.name}: {law}, true tau = {result.delay:g}")
        print(result.message)
    return 0 if result.success else 1


def _next_trial(law, args) -> int:
    import json

    from symilc.errors import SymilcValueError
    from symilc.experiment import next_trial, read_trial

    if args.next is None:
        raise SymilcValueError("--next", "is missing", "give the file for the next trial: --next trial_2.csv")
    measured = read_trial(args.measured, law.problem)
    trial = next_trial(law, measured, args.next)
    sup = float(abs(law.reference - measured.y).max())
    if args.json:
        print(json.dumps({"measured": args.measured, "next": args.next, "error_sup": [sup], "success": True,
                          "message": f"wrote {args.next}", "x0_next": trial.x0.tolist()}))
    else:
        print(f"measured sup|e| = {sup:.4g}; next trial's u and x(0) = {trial.x0.tolist()} written to {args.next}")
    return 0


def _add_reproduce(subparsers) -> None:
    sub = subparsers.add_parser("reproduce", help="reproduce the paper's figures (reports/)")
    sub.add_argument("what", choices=("seed",), help="seed: the paper's Figures 1-4, measured")
    sub.add_argument("--outdir", default="reports", help="where figures and the JSON summary go (default reports/)")
    sub.add_argument("--iterations", type=int, default=300, help="trials per run (default 300)")
    sub.add_argument("--gain", help="gain JSON for the well-posed model "
                     "(default: per bound set, symilc.synthesize poly:3 with (7) imposed globally)")
    sub.set_defaults(run=_run_reproduce)


def _run_reproduce(args) -> int:
    from symilc.learning import check_iterations
    from symilc.reproduce import reproduce_seed

    summary = reproduce_seed(args.outdir, iterations=check_iterations(args.iterations), gain=args.gain)
    for entry in summary["figures"]:
        print(entry["figure"])
        for line in entry["captions"]:
            print("   ", line)
    print("delay width:", summary["delay_width"]["verdict"])
    return 0


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same directory and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    from symilc.problem import load_problem
    from symilc.synthesis import synthesize

    problem = load_problem(args.model)
    result = synthesize(problem, structure=args.structure, norm=args.norm,
                        scenarios="global" if args.global_ else args.scenarios, domain=_parse_domain(args.domain),
                        rho0_max=args.rho0_max, gain_bound=args.gain_bound, grid=args.grid, box=args.box)
    if result.success and args.output is not None:
        _write_atomic(Path(args.output), json.dumps(result.gain.to_dict(), indent=1))
    if args.json:
        print(json.dumps(dict(result.to_dict(), output=args.output if result.success else None)))
    else:
        print(result.message)
        if result.success and args.output is not None:
            print(f"gain written to {args.output}")
    return 0 if result.success else 1


def _add_synthesize(subparsers) -> None:
    sub = subparsers.add_parser("synthesize", help="synthesize the learning gain L (convex program for the smallest rho)",
                                description="Minimize sup_t ||I - B_L(t) C(t)|| of condition (7) over L; write L as JSON.")
    sub.add_argument("model", help="model file defining problem()")
    sub.add_argument("-o", "--output", help="gain JSON file to write (atomically; only when the solve succeeds)")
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


def _add_study(subparsers) -> None:
    sub = subparsers.add_parser("study", help="Monte Carlo study: sampled plants, each judged by its sampled map or a run",
                                description="Draw plants from parameter distributions and true delays, judge each by "
                                            "the sampled map's radius and/or a learning run, in parallel (Dask).")
    sub.add_argument("model", help="model file defining problem(), e.g. models/uncertain_gain.py")
    sub.add_argument("--gain", help="gain JSON file (Gain.save / symilc synthesize -o); default: the model's L")
    sub.add_argument("--law", choices=("paper", "d", "p"), default="paper", help="learning law (default paper)")
    sub.add_argument("--q-filter", type=float, metavar="CUTOFF", help="zero-phase Butterworth(4) Q, cutoff in rad/s")
    sub.add_argument("--samples", type=int, default=1000, help="number of sampled plants (default 1000)")
    sub.add_argument("--dist", action="append", default=[], metavar="NAME=SPEC",
                     help="a parameter's distribution: NAME=normal:MU,SIGMA | NAME=uniform:A,B | NAME=VALUE "
                          "(repeatable; default: uniform on the parameter's bounds)")
    sub.add_argument("--delays", default="uniform", help="uniform (default) | grid:K | one true delay TAU")
    sub.add_argument("--noise", type=float, nargs=2, metavar=("STATE", "OUTPUT"),
                     help="learning runs: fresh Gaussian noise every trial (state and output standard deviations)")
    sub.add_argument("--what", choices=("verify", "learn", "both"), default="verify",
                     help="verify: the sampled map's radius (default); learn: a learning run; both")
    sub.add_argument("--iterations", type=int, default=100, help="trials per learning run (default 100)")
    sub.add_argument("--tol", type=float, default=1e-3, help="error level of iterations_to_tol (default 1e-3)")
    sub.add_argument("--seed", type=int, default=0, help="root seed of the per-sample streams (default 0)")
    sub.add_argument("--chunk-size", type=int, default=50, help="samples per task (default 50)")
    sub.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler address (default: a LocalCluster), or 'processes' | 'serial'")
    sub.add_argument("--workers", type=int, help="worker processes of the local cluster (default: one per core)")
    sub.add_argument("--out", metavar="DIR", help="folder for the Parquet table; a study started again there resumes")
    sub.add_argument("--plot", help="write the study's figure here (.png/.pdf)")
    sub.add_argument("--json", action="store_true", help="print one JSON object (the summary)")
    sub.set_defaults(run=_run_study)


def _run_study(args) -> int:
    """0 when every sample was computed (whatever it shows); bad input exits 2 before any work."""
    from symilc.laws import make_law
    from symilc.problem import load_problem
    from symilc.studies import study

    distributions = {}
    for item in args.dist:
        name, sep, spec = item.partition("=")
        if not sep or not name:
            raise SymilcValueError("--dist", f"{item!r} has no NAME=", "give NAME=normal:MU,SIGMA or NAME=uniform:A,B")
        try:
            distributions[name] = float(spec)
        except ValueError:
            distributions[name] = spec
    try:
        delays = float(args.delays)
    except ValueError:
        delays = args.delays
    problem = load_problem(args.model)
    law = make_law(args.law, problem, args.gain, **({} if args.q_filter is None else {"q_filter": args.q_filter}))
    try:
        result = study(problem, law, samples=args.samples, distributions=distributions, delays=delays,
                       noise=args.noise, seed=args.seed, what=args.what, scheduler=args.scheduler, out=args.out,
                       chunk_size=args.chunk_size, iterations=args.iterations, tol=args.tol, workers=args.workers,
                       progress=False if args.json else None)
    except KeyboardInterrupt:
        again = " (run the same command again to resume)" if args.out else " (give --out DIR to make a study resumable)"
        print(f"symilc study: interrupted; the chunks finished so far are in {args.out}" if args.out else
              "symilc study: interrupted", again, file=sys.stderr, sep="")
        return 130
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        result.plot().savefig(args.plot, dpi=130)
    print(json.dumps(result.summary()) if args.json else result.message)
    return 0 if result.success else 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except SymilcError as exc:
        print(f"symilc {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
