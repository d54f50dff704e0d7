"""Command line: ``symilc SUBCOMMAND MODEL ...``; bad input becomes one line and exit status 2."""

from __future__ import annotations

import argparse
import sys

from symilc.errors import SymilcError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="symilc", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_verify(subparsers)
    return parser


def _add_verify(subparsers) -> None:
    sub = subparsers.add_parser("verify", help="check Assumptions 1-4, (7), law (6) and the sampled learning map")
    sub.add_argument("model", help="model file defining problem(), e.g. models/wellposed_example.py")
    sub.add_argument("--gain", help="gain JSON file (Gain.save / symilc synthesize -o); default: the model's L")
    sub.add_argument("--law", choices=("paper", "d", "p"), default="paper", help="law of the sampled-map check")
    sub.add_argument("--q-filter", type=float, metavar="CUTOFF", help="zero-phase Butterworth(4) Q, cutoff in rad/s")
    sub.add_argument("--norm", choices=("2", "1", "inf"), default="2", help="norm of (7) and (6) (default 2)")
    sub.add_argument("--confirm", type=int, default=0, metavar="K", help="iterations of a confirmation learning run")
    sub.add_argument("--json", action="store_true", help="print one JSON object with checks and verdict")
    sub.set_defaults(run=_run_verify)


def _run_verify(args) -> int:
    from symilc.problem import load_problem
    from symilc.verify import verify

    problem = load_problem(args.model)
    ord = {"2": 2, "1": 1, "inf": "inf"}[args.norm]
    verdict = verify(problem, args.gain, law=args.law, q_filter=args.q_filter, ord=ord, confirm=args.confirm)
    print(verdict.to_json() if args.json else verdict.table())
    return verdict.exit_code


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
