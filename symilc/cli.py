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
                                description="Write the PDF report of MODEL (plant, verdict, gain, figures, findings).")
    sub.add_argument("model", help="model file defining problem()")
    sub.add_argument("--gain", help="gain JSON file (default: the synthesized gain, else the model's)")
    sub.add_argument("-o", "--output", required=True, help="the PDF to write, e.g. reports/NAME.pdf")
    sub.set_defaults(run=_run_report)


def _run_report(args) -> int:
    from symilc.problem import load_problem
    from symilc.report import write_report

    problem = load_problem(args.model)
    write_report(problem, args.output, gain=args.gain)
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
