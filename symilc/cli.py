"""Command line: ``symilc SUBCOMMAND MODEL ...``; bad input becomes one line and exit status 2."""

from __future__ import annotations

import argparse
import sys

from symilc.errors import SymilcError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="symilc", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_report(subparsers)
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
    sub.set_defaults(run=_run_report)


def _run_report(args) -> int:
    from symilc.report import report_model

    report_model(args.model, args.output, gain=args.gain, structure=args.structure,
                 scenarios="vertices" if args.local else "global", iterations=args.iterations,
                 q_filter=args.q_filter, skip=args.skip)
    return 0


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
